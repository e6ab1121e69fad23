"""The DepTR-MOT feature-alignment target maps and its two teacher losses, as fixed functions.

The trainer's cosine alignment loss (SPEC.md (g)) compares each detector map (256 channels at
strides 8, 16, 32 of its input) with a teacher map resampled by two parameter-free linear maps:
a 1-D linear interpolation along channels (``align_corners=True``) to 48 / 96 / 192 channels,
then a bilinear resize (``align_corners=True``) to the detector map's height and width. Because
both are fixed, the ``deptr-mot`` profile can store teacher maps already resampled
("loss-ready"), exactly what the loss would compute from the raw maps.

The losses here are labelgen's own implementation of the paper's (Eqs. 5-6) as the authors'
code computes them: :func:`depth_target_loss` and :func:`cosine_alignment_loss`.

torch is imported where a function uses it, so that the table :data:`DEPTR_ALIGNMENT` (what the
deptr-mot profile checks its options against) costs no torch import.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Mapping, Sequence

if TYPE_CHECKING:
    import torch

# teacher feature -> (detector map stride, channels it is squeezed to)
DEPTR_ALIGNMENT: Mapping[str, tuple[int, int]] = {"layer_2": (8, 48), "layer_3": (16, 96), "layer_4": (32, 192)}


def detector_map_size(input_hw: tuple[int, int], stride: int) -> tuple[int, int]:
    """(h, w) of a detector map at ``stride`` for an input of ``input_hw``: ceil(H / s), ceil(W / s)
    (480x2048 -> 60x256, 30x128, 15x64; 1080x1920 -> 135x240, 68x120, 34x60)."""
    return math.ceil(input_hw[0] / stride), math.ceil(input_hw[1] / stride)


def resample_channels(maps: torch.Tensor, channels: int) -> torch.Tensor:
    """(N, C, h, w) -> (N, channels, h, w): linear interpolation along C, align_corners=True."""
    import torch.nn.functional as F

    n, c, h, w = maps.shape
    flat = maps.permute(0, 2, 3, 1).reshape(n * h * w, 1, c)
    out = F.interpolate(flat, size=channels, mode="linear", align_corners=True)
    return out.reshape(n, h, w, channels).permute(0, 3, 1, 2).contiguous()


def loss_ready(maps: torch.Tensor, channels: int, size: tuple[int, int]) -> torch.Tensor:
    """Teacher maps (N, C, h, w) -> (N, channels, *size): what the alignment loss compares with."""
    import torch.nn.functional as F

    squeezed = resample_channels(maps, channels)
    return F.interpolate(squeezed, size=size, mode="bilinear", align_corners=True)


def loss_ready_for_input(name: str, maps: torch.Tensor, input_hw: tuple[int, int]) -> torch.Tensor:
    """:func:`loss_ready` with the channels and detector map size of feature ``name`` at a trainer input."""
    stride, channels = DEPTR_ALIGNMENT[name]
    return loss_ready(maps, channels, detector_map_size(input_hw, stride))


def cosine_alignment_loss(detector_maps: Sequence[torch.Tensor], teacher_maps: Sequence[torch.Tensor]) -> torch.Tensor:
    """Mean over scales of 1 - mean cosine similarity (over channels) between the detector maps
    (N, 256, h_i, w_i), squeezed along channels, and loss-ready teacher maps (N, c_i, h_i, w_i)."""
    import torch
    import torch.nn.functional as F

    if len(detector_maps) != len(teacher_maps) or not detector_maps:
        raise ValueError(f"expected as many detector as teacher maps (>= 1), got {len(detector_maps)} and {len(teacher_maps)}")
    losses = []
    for det, teacher in zip(detector_maps, teacher_maps):
        if det.shape[-2:] != teacher.shape[-2:]:
            raise ValueError(f"detector map {tuple(det.shape)} and teacher map {tuple(teacher.shape)} differ in size")
        squeezed = resample_channels(det, teacher.shape[1])
        losses.append(1 - F.cosine_similarity(squeezed, teacher.to(squeezed.dtype), dim=1).mean())
    return torch.stack(losses).mean()


def depth_target_loss(predicted: torch.Tensor, target: torch.Tensor, scale: float = 25.0) -> torch.Tensor:
    """The authors' instance-depth loss: ``mse(predicted * scale, target) / M / scale`` over the M
    matched boxes ((M,) or (M, 1) each); 0 when there is none."""
    import torch.nn.functional as F

    predicted = predicted.reshape(-1)
    target = target.reshape(-1).to(predicted.dtype)
    if predicted.shape != target.shape:
        raise ValueError(f"expected as many predictions as targets, got {predicted.shape[0]} and {target.shape[0]}")
    if predicted.numel() == 0:
        return predicted.sum() * 0
    return F.mse_loss(predicted * scale, target) / predicted.numel() / scale
