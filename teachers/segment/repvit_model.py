"""RepViT-M1, EdgeTAM's image encoder, as a transformers backbone built without timm (the model
module of :mod:`teachers.segment.repvit`; it imports torch and transformers at the top).

The module tree and parameter names follow timm's ``repvit_m1`` ``features_only`` model (legacy
RepVGG depthwise blocks), wrapped as ``timm_model`` like transformers' TimmWrapperModel, so EdgeTAM
checkpoints load unchanged. Importing this module registers :class:`RepVitBackboneConfig` and
:class:`RepVitBackbone` with transformers' Auto classes under :data:`~teachers.segment.repvit.REPVIT_MODEL_TYPE`
(so an EdgeTAM config naming that backbone type builds it); every class is top level, importable
and picklable by name.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from transformers import AutoConfig, AutoModel, EdgeTamConfig, PreTrainedConfig, PreTrainedModel
from transformers.modeling_outputs import BaseModelOutput

from teachers.segment.repvit import REPVIT_M1, REPVIT_MODEL_TYPE, edgetam_config_dict

__all__ = ["RepVitBackboneConfig", "RepVitBackbone", "RepVitFeatures", "edgetam_config"]


class RepVitBackboneConfig(PreTrainedConfig):
    model_type = REPVIT_MODEL_TYPE
    embed_dim: list[int] | tuple[int, ...] = tuple(REPVIT_M1["embed_dim"])
    depth: list[int] | tuple[int, ...] = tuple(REPVIT_M1["depth"])
    mlp_ratio: int = 2
    kernel_size: int = 3
    in_chans: int = 3
    initializer_range: float = 0.02


class ConvNorm(nn.Sequential):
    def __init__(self, cin: int, cout: int, kernel: int = 1, stride: int = 1, groups: int = 1) -> None:
        super().__init__()
        self.add_module("c", nn.Conv2d(cin, cout, kernel, stride, (kernel - 1) // 2, groups=groups, bias=False))
        self.add_module("bn", nn.BatchNorm2d(cout))


class RepVggDw(nn.Module):
    """Depthwise k x k conv-BN + depthwise 1 x 1 conv-BN + identity (RepViT's legacy token mixer)."""

    def __init__(self, dim: int, kernel: int) -> None:
        super().__init__()
        self.conv = ConvNorm(dim, dim, kernel, groups=dim)
        self.conv1 = ConvNorm(dim, dim, 1, groups=dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x) + self.conv1(x) + x


class SqueezeExcite(nn.Module):
    """Channel gate from the spatial mean, reduced to dim / 4 channels rounded to a multiple of 8."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        reduced = max(8, int(dim / 4 + 4) // 8 * 8)
        self.fc1 = nn.Conv2d(dim, reduced, 1)
        self.fc2 = nn.Conv2d(reduced, dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scale = self.fc2(torch.relu(self.fc1(x.mean((2, 3), keepdim=True))))
        return x * torch.sigmoid(scale)


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.conv1 = ConvNorm(dim, hidden)
        self.act = nn.GELU()
        self.conv2 = ConvNorm(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.act(self.conv1(x)))


class Block(nn.Module):
    def __init__(self, dim: int, ratio: int, kernel: int, use_se: bool) -> None:
        super().__init__()
        self.token_mixer = RepVggDw(dim, kernel)
        self.se = SqueezeExcite(dim) if use_se else nn.Identity()
        self.channel_mixer = Mlp(dim, dim * ratio)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.se(self.token_mixer(x))
        return x + self.channel_mixer(x)


class Stem(nn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv1 = ConvNorm(cin, cout // 2, 3, 2)
        self.act1 = nn.GELU()
        self.conv2 = ConvNorm(cout // 2, cout, 3, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.act1(self.conv1(x)))


class Downsample(nn.Module):
    """Block, stride-2 depthwise conv, 1 x 1 channel change, residual MLP: halves h and w."""

    def __init__(self, cin: int, cout: int, ratio: int, kernel: int) -> None:
        super().__init__()
        self.pre_block = Block(cin, ratio, kernel, use_se=False)
        self.spatial_downsample = ConvNorm(cin, cin, kernel, 2, groups=cin)
        self.channel_downsample = ConvNorm(cin, cout)
        self.ffn = Mlp(cout, cout * ratio)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.channel_downsample(self.spatial_downsample(self.pre_block(x)))
        return x + self.ffn(x)


class Stage(nn.Module):
    def __init__(self, cin: int, cout: int, depth: int, ratio: int, kernel: int, downsample: bool) -> None:
        super().__init__()
        self.downsample = Downsample(cin, cout, ratio, kernel) if downsample else nn.Identity()
        self.blocks = nn.Sequential(*(Block(cout, ratio, kernel, use_se=i % 2 == 0) for i in range(depth)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(self.downsample(x))


class RepVitFeatures(nn.Module):
    """Stem (stride 4) then one stage per entry of embed_dim (strides 4, 8, 16, 32)."""

    def __init__(self, cfg: RepVitBackboneConfig) -> None:
        super().__init__()
        dims, depths = list(cfg.embed_dim), list(cfg.depth)
        self.stem = Stem(cfg.in_chans, dims[0])
        self.num_stages = len(dims)
        for i, (dim, depth) in enumerate(zip(dims, depths)):
            cin = dims[max(i - 1, 0)]
            self.add_module(f"stages_{i}", Stage(cin, dim, depth, cfg.mlp_ratio, cfg.kernel_size, i > 0))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        out = []
        for i in range(self.num_stages):
            x = getattr(self, f"stages_{i}")(x)
            out.append(x)
        return out


class RepVitBackbone(PreTrainedModel):
    config_class = RepVitBackboneConfig
    main_input_name = "pixel_values"
    input_modalities = ("image",)

    def __init__(self, config: RepVitBackboneConfig) -> None:
        super().__init__(config)
        self.timm_model = RepVitFeatures(config)
        self.post_init()

    def forward(self, pixel_values: torch.Tensor, **_: Any) -> BaseModelOutput:
        """(B, 3, S, S) -> last_hidden_state: list of (B, C_i, S / 2^(i+2), S / 2^(i+2))."""
        return BaseModelOutput(last_hidden_state=self.timm_model(pixel_values))


AutoConfig.register(REPVIT_MODEL_TYPE, RepVitBackboneConfig, exist_ok=True)
AutoModel.register(RepVitBackboneConfig, RepVitBackbone, exist_ok=True)


def edgetam_config(config: "EdgeTamConfig | dict[str, Any] | None" = None) -> EdgeTamConfig:
    """An EdgeTamConfig with this module's RepViT-M1 backbone, from an EdgeTamConfig, a
    ``config.json`` dict, or (None) transformers' default ``EdgeTamConfig()``
    (:func:`teachers.segment.repvit.edgetam_config_dict` says which backbones are accepted)."""
    config = EdgeTamConfig() if config is None else config
    raw = config if isinstance(config, dict) else config.to_dict()
    return EdgeTamConfig.from_dict(edgetam_config_dict(raw))
