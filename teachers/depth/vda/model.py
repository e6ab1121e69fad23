"""The Video Depth Anything network: a DINOv2 ViT encoder and a DPT head with temporal attention.

Written for labelgen from the architecture of the official release (DepthAnything/Video-Depth-Anything,
Apache-2.0); module paths and parameter names follow the released checkpoints
``video_depth_anything_{vits,vitb,vitl}.pth`` and ``metric_video_depth_anything_{vits,vitb,vitl}.pth``
exactly, so those state dicts load with ``strict=True``. The metric checkpoints use the same
architecture; they differ only in what the output means (metres instead of relative disparity)
and in how the long-video mode aligns windows (see :mod:`teachers.depth.vda.long_video`).

Data flow for a clip (B, T, 3, H, W), H and W multiples of 14, T <= 32:

* encoder: 14x14 patches, the 37x37 position embeddings resized bicubically to the patch grid,
  transformer blocks; the outputs of four blocks (``CONFIGS[size].taps``), layer-normed, are kept;
* reassemble (per frame): 1x1 projection to ``out_channels[i]`` and resampling to strides
  3.5, 7, 14 and 28 input pixels -> ``layer_1`` .. ``layer_4``;
* temporal fusion: attention along time at every spatial position (``motion_modules``) on
  ``layer_3``, ``layer_4`` and on the two coarsest fusion outputs, then RefineNet-style fusion
  up to stride 3.5, a conv head, upsampling to (H, W) and a ReLU -> depth (B, T, H, W).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from teachers.imaging import PATCH

MAX_FRAMES = 32  # length of the temporal position encodings: the most frames one forward takes
FEATURE_NAMES = ("layer_1", "layer_2", "layer_3", "layer_4")
_PRETRAIN_GRID = 37  # 518 / 14: the patch grid the position embeddings were trained on
_TEMPORAL_HEADS = 8
_HEAD_HIDDEN = 32  # channels of the last conv block
_MICRO_BATCH = 4  # frames per pass through the high-resolution head stages (bounds memory)


@dataclass(frozen=True)
class VDAConfig:
    """Hyper-parameters of one released model size."""

    embed_dim: int
    depth: int  # transformer blocks
    num_heads: int
    taps: tuple[int, int, int, int]  # blocks whose outputs feed the head (0-based)
    features: int  # channels of the fusion path
    out_channels: tuple[int, int, int, int]  # channels of layer_1 .. layer_4


CONFIGS: dict[str, VDAConfig] = {
    "vits": VDAConfig(384, 12, 6, (2, 5, 8, 11), 64, (48, 96, 192, 384)),
    "vitb": VDAConfig(768, 12, 12, (2, 5, 8, 11), 128, (96, 192, 384, 768)),
    "vitl": VDAConfig(1024, 24, 16, (4, 11, 17, 23), 256, (256, 512, 1024, 1024)),
}


# --------------------------------------------------------------------------- encoder


class PatchEmbed(nn.Module):
    """(N, 3, H, W) -> (N, H/14 * W/14, D) patch tokens, row-major."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=PATCH, stride=PATCH)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class SelfAttention(nn.Module):
    """Multi-head self-attention over the tokens of one image, fused qkv projection."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        n, length, dim = x.shape
        qkv = self.qkv(x).view(n, length, 3, self.num_heads, dim // self.num_heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(n, length, dim))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class LayerScale(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class EncoderBlock(nn.Module):
    """Pre-norm transformer block with layer scale."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = SelfAttention(dim, num_heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, 4 * dim)
        self.ls2 = LayerScale(dim)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class DinoV2Encoder(nn.Module):
    """DINOv2 ViT with patch 14, one class token, no register tokens."""

    def __init__(self, config: VDAConfig) -> None:
        super().__init__()
        dim = config.embed_dim
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, _PRETRAIN_GRID**2 + 1, dim))
        self.mask_token = nn.Parameter(torch.zeros(1, dim))  # training-time only; part of the checkpoints
        self.patch_embed = PatchEmbed(dim)
        self.blocks = nn.ModuleList(EncoderBlock(dim, config.num_heads) for _ in range(config.depth))
        self.norm = nn.LayerNorm(dim, eps=1e-6)

    def position_embedding(self, rows: int, cols: int) -> Tensor:
        """(1, 1 + rows * cols, D) position embeddings for a rows x cols patch grid.

        The released models were run with DINOv2's resampling: bicubic, driven by the scale factor
        (rows + 0.1) / 37 (not by the output size), which fixes the sampling positions; kept as is.
        """
        grid = self.pos_embed.shape[1] - 1
        if rows == cols and rows * cols == grid:
            return self.pos_embed
        pos = self.pos_embed.float()
        side = math.sqrt(grid)
        dim = pos.shape[-1]
        patch = pos[:, 1:].reshape(1, int(side), int(side), dim).permute(0, 3, 1, 2)
        patch = F.interpolate(
            patch, scale_factor=((rows + 0.1) / side, (cols + 0.1) / side), mode="bicubic", align_corners=False
        )
        if patch.shape[-2:] != (rows, cols):
            raise RuntimeError(f"position embedding resampled to {tuple(patch.shape[-2:])}, expected {(rows, cols)}")
        patch = patch.permute(0, 2, 3, 1).reshape(1, rows * cols, dim)
        return torch.cat([pos[:, :1], patch], dim=1).to(self.pos_embed.dtype)

    def forward(self, x: Tensor, taps: tuple[int, ...]) -> list[Tensor]:
        """(N, 3, H, W) -> the layer-normed patch tokens (N, H/14 * W/14, D) after each block in ``taps``."""
        n, _, height, width = x.shape
        tokens = self.patch_embed(x)
        tokens = torch.cat([self.cls_token.expand(n, -1, -1).to(tokens.dtype), tokens], dim=1)
        tokens = tokens + self.position_embedding(height // PATCH, width // PATCH).to(tokens.dtype)
        taken = []
        for index, block in enumerate(self.blocks):
            tokens = block(tokens)
            if index in taps:
                taken.append(self.norm(tokens)[:, 1:])
        return taken


# --------------------------------------------------------------------------- temporal attention


class SinusoidalPositions(nn.Module):
    """Additive position encodings along time, (1, MAX_FRAMES, C); stored in the checkpoints."""

    def __init__(self, dim: int, max_len: int = MAX_FRAMES) -> None:
        super().__init__()
        position = torch.arange(max_len, dtype=torch.float32)[:, None]
        inv_freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
        table = torch.zeros(1, max_len, dim)
        table[0, :, 0::2] = torch.sin(position * inv_freq)
        table[0, :, 1::2] = torch.cos(position * inv_freq)
        self.register_buffer("pe", table)

    def forward(self, x: Tensor) -> Tensor:
        """x (N, T, C) -> x plus the encodings of positions 0 .. T-1."""
        return x + self.pe[:, : x.shape[1]].to(x.dtype)


class TemporalAttention(nn.Module):
    """Self-attention along time, independently at every spatial position.

    Position encodings are added before the q/k/v projections (so values see them too).
    """

    def __init__(self, dim: int, num_heads: int = _TEMPORAL_HEADS) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(dim, dim, bias=False)
        self.to_v = nn.Linear(dim, dim, bias=False)
        self.to_out = nn.ModuleList([nn.Linear(dim, dim)])
        self.pos_encoder = SinusoidalPositions(dim)

    def forward(self, x: Tensor, frames: int) -> Tensor:
        """x (B*T, P, C) tokens of P positions per frame -> same shape."""
        bt, positions, dim = x.shape
        batch = bt // frames
        seq = x.view(batch, frames, positions, dim).transpose(1, 2).reshape(batch * positions, frames, dim)
        seq = self.pos_encoder(seq)

        def heads(t: Tensor) -> Tensor:
            return t.view(batch * positions, frames, self.num_heads, dim // self.num_heads).transpose(1, 2)

        out = F.scaled_dot_product_attention(heads(self.to_q(seq)), heads(self.to_k(seq)), heads(self.to_v(seq)))
        out = self.to_out[0](out.transpose(1, 2).reshape(batch * positions, frames, dim))
        return out.view(batch, positions, frames, dim).transpose(1, 2).reshape(bt, positions, dim)


class GEGLU(nn.Module):
    """Linear to 2 * hidden, then value * gelu(gate)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.proj = nn.Linear(dim, 2 * hidden)

    def forward(self, x: Tensor) -> Tensor:
        value, gate = self.proj(x).chunk(2, dim=-1)
        return value * F.gelu(gate)


class GatedFeedForward(nn.Module):
    def __init__(self, dim: int, mult: int = 4) -> None:
        super().__init__()
        # net.1 is the (training-only) dropout slot; the checkpoints name the layers net.0 and net.2
        self.net = nn.ModuleList([GEGLU(dim, mult * dim), nn.Identity(), nn.Linear(mult * dim, dim)])

    def forward(self, x: Tensor) -> Tensor:
        for layer in self.net:
            x = layer(x)
        return x


class TemporalBlock(nn.Module):
    """Two pre-norm temporal attention layers and a GEGLU feed-forward, all residual."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.attention_blocks = nn.ModuleList(TemporalAttention(dim) for _ in range(2))
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(2))
        self.ff = GatedFeedForward(dim)
        self.ff_norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor, frames: int) -> Tensor:
        for attention, norm in zip(self.attention_blocks, self.norms):
            x = x + attention(norm(x), frames)
        return x + self.ff(self.ff_norm(x))


class TemporalTransformer(nn.Module):
    """GroupNorm, token projection, one temporal block, projection back, residual."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = nn.GroupNorm(num_groups=32, num_channels=channels, eps=1e-6, affine=True)
        self.proj_in = nn.Linear(channels, channels)
        self.transformer_blocks = nn.ModuleList([TemporalBlock(channels)])
        self.proj_out = nn.Linear(channels, channels)

    def forward(self, x: Tensor, frames: int) -> Tensor:
        """x (B*T, C, h, w), frames grouped per clip -> same shape."""
        bt, channels, height, width = x.shape
        tokens = self.norm(x).permute(0, 2, 3, 1).reshape(bt, height * width, channels)
        tokens = self.proj_in(tokens)
        for block in self.transformer_blocks:
            tokens = block(tokens, frames)
        tokens = self.proj_out(tokens)
        return tokens.view(bt, height, width, channels).permute(0, 3, 1, 2) + x


class MotionModule(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.temporal_transformer = TemporalTransformer(channels)

    def forward(self, x: Tensor, frames: int) -> Tensor:
        return self.temporal_transformer(x, frames)


# --------------------------------------------------------------------------- DPT head


class ResidualConvUnit(nn.Module):
    """x + conv(relu(conv(relu(x))))."""

    def __init__(self, features: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, kernel_size=3, padding=1)
        self.conv2 = nn.Conv2d(features, features, kernel_size=3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class FusionBlock(nn.Module):
    """Adds a refined skip map, refines, upsamples (bilinear, align_corners=True), projects 1x1."""

    def __init__(self, features: int) -> None:
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, kernel_size=1)
        self.resConfUnit1 = ResidualConvUnit(features)
        self.resConfUnit2 = ResidualConvUnit(features)

    def forward(self, x: Tensor, skip: Tensor | None = None, size: tuple[int, int] | None = None) -> Tensor:
        if skip is not None:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        size = size if size is not None else (2 * x.shape[-2], 2 * x.shape[-1])
        x = F.interpolate(x, size=size, mode="bilinear", align_corners=True)
        return self.out_conv(x)


class Scratch(nn.Module):
    """The head's fusion path: per-level 3x3 convs to ``features``, four fusion blocks, output convs."""

    def __init__(self, in_channels: tuple[int, int, int, int], features: int) -> None:
        super().__init__()
        self.layer1_rn = nn.Conv2d(in_channels[0], features, kernel_size=3, padding=1, bias=False)
        self.layer2_rn = nn.Conv2d(in_channels[1], features, kernel_size=3, padding=1, bias=False)
        self.layer3_rn = nn.Conv2d(in_channels[2], features, kernel_size=3, padding=1, bias=False)
        self.layer4_rn = nn.Conv2d(in_channels[3], features, kernel_size=3, padding=1, bias=False)
        self.refinenet1 = FusionBlock(features)
        self.refinenet2 = FusionBlock(features)
        self.refinenet3 = FusionBlock(features)
        self.refinenet4 = FusionBlock(features)
        self.output_conv1 = nn.Conv2d(features, features // 2, kernel_size=3, padding=1)
        self.output_conv2 = nn.Sequential(
            nn.Conv2d(features // 2, _HEAD_HIDDEN, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(_HEAD_HIDDEN, 1, kernel_size=1),
            nn.ReLU(),
        )


class TemporalDPTHead(nn.Module):
    """Reassembles the encoder taps into four maps and fuses them (with temporal attention) to depth."""

    def __init__(self, config: VDAConfig) -> None:
        super().__init__()
        c1, c2, c3, c4 = config.out_channels
        self.projects = nn.ModuleList(nn.Conv2d(config.embed_dim, c, kernel_size=1) for c in config.out_channels)
        self.resize_layers = nn.ModuleList(
            [
                nn.ConvTranspose2d(c1, c1, kernel_size=4, stride=4),
                nn.ConvTranspose2d(c2, c2, kernel_size=2, stride=2),
                nn.Identity(),
                nn.Conv2d(c4, c4, kernel_size=3, stride=2, padding=1),
            ]
        )
        self.scratch = Scratch(config.out_channels, config.features)
        self.motion_modules = nn.ModuleList(
            MotionModule(c) for c in (c3, c4, config.features, config.features)
        )

    def reassemble(self, tokens: list[Tensor], rows: int, cols: int) -> list[Tensor]:
        """Four (N, rows * cols, D) token maps -> layer_1 .. layer_4, (N, out_channels[i], h_i, w_i)."""
        maps = []
        for x, project, resize in zip(tokens, self.projects, self.resize_layers):
            grid = x.transpose(1, 2).reshape(x.shape[0], x.shape[2], rows, cols)
            maps.append(resize(project(grid)))
        return maps

    def forward(self, maps: list[Tensor], frames: int, rows: int, cols: int) -> Tensor:
        """Reassembled maps of B*T frames (clips of ``frames``) -> float32 depth (B*T, 1, 14 * rows, 14 * cols)."""
        layer_1, layer_2, layer_3, layer_4 = maps
        temporal = self.motion_modules
        s = self.scratch
        layer_3 = temporal[0](layer_3, frames)
        layer_4 = temporal[1](layer_4, frames)
        rn_1, rn_2 = s.layer1_rn(layer_1), s.layer2_rn(layer_2)
        rn_3, rn_4 = s.layer3_rn(layer_3), s.layer4_rn(layer_4)
        path_4 = temporal[2](s.refinenet4(rn_4, size=tuple(rn_3.shape[-2:])), frames)
        path_3 = temporal[3](s.refinenet3(path_4, rn_3, size=tuple(rn_2.shape[-2:])), frames)
        outputs = []
        for i in range(0, path_3.shape[0], _MICRO_BATCH):
            part = slice(i, i + _MICRO_BATCH)
            path_2 = s.refinenet2(path_3[part], rn_2[part], size=tuple(rn_1.shape[-2:]))
            path_1 = s.refinenet1(path_2, rn_1[part])
            out = F.interpolate(
                s.output_conv1(path_1),
                size=(rows * PATCH, cols * PATCH),
                mode="bilinear",
                align_corners=True,
            )
            with torch.autocast(device_type=out.device.type, enabled=False):
                outputs.append(s.output_conv2(out.float()))  # the last convs always run in float32
        return torch.cat(outputs)


# --------------------------------------------------------------------------- the model


class VideoDepthAnything(nn.Module):
    """Video Depth Anything for one model size; ``forward`` takes a normalised clip."""

    def __init__(self, config: VDAConfig) -> None:
        super().__init__()
        self.config = config
        self.pretrained = DinoV2Encoder(config)
        self.head = TemporalDPTHead(config)

    @classmethod
    def from_config(cls, size: str) -> "VideoDepthAnything":
        """The architecture of a released size: ``vits``, ``vitb`` or ``vitl`` (relative and metric alike)."""
        if size not in CONFIGS:
            raise ValueError(f"unknown Video Depth Anything size {size!r}; known sizes: {', '.join(CONFIGS)}")
        return cls(CONFIGS[size])

    def reassemble(self, images: Tensor) -> list[Tensor]:
        """Normalised images (N, 3, H, W) -> layer_1 .. layer_4 (N, C_i, h_i, w_i); frame by frame."""
        _, _, height, width = images.shape
        if height % PATCH or width % PATCH:
            raise ValueError(f"input height and width must be multiples of {PATCH}, got {height}x{width}")
        tokens = self.pretrained(images, self.config.taps)
        return self.head.reassemble(tokens, height // PATCH, width // PATCH)

    def forward(self, clip: Tensor, return_features: bool = False) -> Tensor | tuple[Tensor, dict[str, Tensor]]:
        """Normalised clip (B, T, 3, H, W) -> depth (B, T, H, W) float32, >= 0.

        With ``return_features`` also returns {"layer_1": ..., "layer_4": ...}, each (B*T, C_i, h_i, w_i),
        the reassembled maps before any temporal module (so they depend on their own frame only).
        """
        batch, frames, _, height, width = clip.shape
        if frames > MAX_FRAMES:
            raise ValueError(f"a clip has at most {MAX_FRAMES} frames (the temporal encodings' length), got {frames}")
        maps = self.reassemble(clip.flatten(0, 1))
        out = self.head(maps, frames, height // PATCH, width // PATCH)
        depth = F.relu(F.interpolate(out, size=(height, width), mode="bilinear", align_corners=True))
        depth = depth.squeeze(1).unflatten(0, (batch, frames))
        if return_features:
            return depth, dict(zip(FEATURE_NAMES, maps))
        return depth
