"""RepViT-M1, EdgeTAM's image encoder, built without timm.

transformers builds EdgeTAM's backbone through timm, which cannot be used here (timm and
transformers' timm support both need torchvision), and the default ``EdgeTamConfig()`` asks for
it under a misspelt key (``archirecture``), so timm would build a ResNet-50 instead. This module
carries a RepViT-M1 feature backbone with timm's parameter names (so EdgeTAM checkpoints load
unchanged) and swaps it into EdgeTAM configs.
"""

from __future__ import annotations

import functools
from typing import Any

from teachers.errors import ConfigError

REPVIT_MODEL_TYPE = "labelgen_repvit"
REPVIT_M1 = {"embed_dim": [48, 96, 192, 384], "depth": [2, 2, 14, 2]}


@functools.cache
def repvit_types() -> tuple[type, type]:
    """(config class, model class) of the RepViT feature backbone, registered with transformers' Auto classes.

    Built on first use so that importing this module stays free of torch/transformers. The module
    tree and parameter names follow timm's ``repvit_m1`` ``features_only`` model (legacy RepVGG
    depthwise blocks), wrapped as ``timm_model`` like transformers' TimmWrapperModel.
    """
    import torch
    from torch import nn
    from transformers import AutoConfig, AutoModel, PreTrainedConfig, PreTrainedModel
    from transformers.modeling_outputs import BaseModelOutput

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
    return RepVitBackboneConfig, RepVitBackbone


def edgetam_config_dict(config: dict[str, Any]) -> dict[str, Any]:
    """An EdgeTAM ``config.json`` dict with its timm RepViT-M1 backbone replaced by this module's RepViT.

    Works on the dict so that timm-wrapper sub-configs are never parsed (transformers' TimmWrapperConfig
    may need timm just to be read). A timm backbone naming ``repvit_m1`` (or ``repvit_m1.<tag>``), features
    0-3, is replaced; so is a missing one (EdgeTAM's intent). transformers' default config stores
    ``architecture="resnet50"`` with the intended name under the misspelt key ``archirecture``: that name
    is honoured. Anything else is a ConfigError.
    """
    vision = dict(config.get("vision_config") or {})
    timm = vision.get("backbone_config") or {}
    if timm.get("model_type") != REPVIT_MODEL_TYPE:
        kind = timm.get("model_type", "timm_wrapper")
        architecture = str(timm.get("architecture", "repvit_m1"))
        if architecture == "resnet50" and timm.get("archirecture"):
            architecture = str(timm["archirecture"])
        args = timm.get("model_args") or {"features_only": True, "out_indices": [0, 1, 2, 3]}
        channels = list(vision.get("backbone_channel_list") or REPVIT_M1["embed_dim"][::-1])
        if (
            kind != "timm_wrapper"
            or architecture.split(".")[0] != "repvit_m1"
            or not args.get("features_only")
            or list(args.get("out_indices", [])) != [0, 1, 2, 3]
            or channels != REPVIT_M1["embed_dim"][::-1]
        ):
            raise ConfigError(
                f"teacher 'edgetam': vision backbone {kind}:{architecture} ({args}, channels {channels}) is not "
                "supported; only RepViT-M1 features (timm out_indices 0-3) are built, without timm"
            )
        vision["backbone_config"] = {"model_type": REPVIT_MODEL_TYPE, **REPVIT_M1, "in_chans": args.get("in_chans", 3)}
    return {**config, "vision_config": vision}


def edgetam_config(config: Any = None) -> Any:
    """An EdgeTamConfig (default: transformers' ``EdgeTamConfig()``) with this module's RepViT-M1 backbone."""
    from transformers import EdgeTamConfig

    repvit_types()
    config = EdgeTamConfig() if config is None else config
    return EdgeTamConfig.from_dict(edgetam_config_dict(config.to_dict()))
