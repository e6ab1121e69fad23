"""Video Depth Anything's input and output transforms, with cv2/numpy/torch only (no torchvision).

Input, as the official video inference does it: frames much wider than 16:9 first get a smaller
input size (:func:`effective_input_size`); then each RGB frame, scaled to [0, 1], is resized
bicubically (cv2) keeping its aspect ratio so that both sides are at least the input size and
multiples of 14 (:func:`network_size`), normalised with the ImageNet mean and std, and put
channels-first. Output: depth maps are resized back to the frame size bilinearly with
``align_corners=True``.

:func:`prepare_frames` does the input transform on the CPU with cv2 (the official code's own
steps); :func:`prepare_frames_on_device` uploads the uint8 frames and does it on the device with
torch (:func:`teachers.imaging.normalised_input_torch`: a cv2-matched bicubic, not
``F.interpolate(mode="bicubic")``). The two agree to float32 rounding: max |difference| of the
normalised inputs <= 2.2e-6 (relative to max |input|: <= 8e-7) on the VDA parity frames and on
1080p MOT17 frames, up- and downscaled; ``F.interpolate``'s bicubic would differ by up to 2.5e-4
(7.8e-5 relative) on the 1080p frames.

The DepTR-MOT trainer feeds VDA differently (``deptr-mot`` profile, tests/data/parity/deptr/SPEC.md
(c)): its own input frames in [0, 1], not normalised, resized by VDA's forward to the nearest
multiples of 14 (:func:`trainer_network_input`).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from teachers.imaging import PATCH, network_size, normalised_input, normalised_input_torch
from teachers.transfer import to_device

__all__ = [
    "effective_input_size",
    "network_size",
    "prepare_frames",
    "prepare_frames_on_device",
    "resize_depth_align_corners",
    "trainer_network_input",
]

_WIDEST_RATIO = 1.78  # frames with a longer/shorter side ratio above this get a smaller input size


def effective_input_size(height: int, width: int, input_size: int = 518) -> int:
    """The input size the official video inference uses for frames of height x width.

    Above a 1.78 aspect ratio it is scaled by 1.777 / ratio and rounded to a multiple of 14
    (the official guard against memory use on very wide videos).
    """
    ratio = max(height, width) / min(height, width)
    if ratio > _WIDEST_RATIO:
        input_size = int(input_size * 1.777 / ratio)
        input_size = round(input_size / PATCH) * PATCH
    return input_size


def prepare_frames(frames: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """RGB uint8 frames (T, H, W, 3) -> normalised float32 network input (T, 3, h, w) for size (h, w)."""
    return torch.from_numpy(normalised_input(frames, size))


def prepare_frames_on_device(frames: np.ndarray, size: tuple[int, int], device: torch.device | str) -> torch.Tensor:
    """:func:`prepare_frames` on ``device``: the uint8 frames uploaded (pinned, non-blocking on
    CUDA), then [0, 1], the cv2-matched bicubic resize and the normalisation there."""
    return normalised_input_torch(to_device(frames, device), size)


def resize_depth_align_corners(depth: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Depth (T, h, w) -> float32 (T, H, W) for size (H, W): bilinear, align_corners=True."""
    return F.interpolate(depth[:, None].float(), size=size, mode="bilinear", align_corners=True)[:, 0]


def trainer_network_input(images: torch.Tensor) -> torch.Tensor:
    """DepTR-MOT's VDA input: (T, 3, H, W) float in [0, 1] -> (T, 3, h, w) with h, w = H, W rounded
    to the nearest multiple of 14 (Python ``round``: ties to even), resized bilinearly with
    ``align_corners=True``; no ImageNet normalisation. Unchanged when H, W are already multiples."""
    height, width = images.shape[-2:]
    size = (round(height / PATCH) * PATCH, round(width / PATCH) * PATCH)
    if size == (height, width):
        return images
    return F.interpolate(images, size=size, mode="bilinear", align_corners=True)
