"""Image preprocessing shared by the ViT teachers (Video Depth Anything, Depth Anything V2).

cv2/numpy/torch only: torchvision does not install beside the CPU torch this project pins. The
host path (:func:`normalised_input`) is cv2 on float32 frames; :func:`normalised_input_torch` is
the same computation on a tensor's device (uint8 frames uploaded, resized and normalised there),
matching the cv2 path to float32 rounding. torch is imported only inside those functions.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from teachers.base import Option

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406])
IMAGENET_STD = np.array([0.229, 0.224, 0.225])
PATCH = 14  # DINOv2 patch size, in pixels: the one patch-size constant of the ViT teachers (VDA, DAv2)


#: The ``preprocess`` option of the teachers that can prepare their input either way.
PREPROCESS_OPTION = Option(
    str,
    "auto",
    "where frames are resized and normalised: cpu (cv2, the official steps), device (uint8 frames "
    "uploaded, torch on the device; equal to cpu within 2.2e-6), auto (device on CUDA, cpu otherwise)",
    choices=("auto", "cpu", "device"),
)


def preprocess_on_device(choice: str, device: Any) -> bool:
    """Whether ``preprocess=choice`` prepares the frames on ``device`` (``auto``: on CUDA only)."""
    return choice == "device" or (choice == "auto" and str(device).startswith("cuda"))


def multiple_of(value: float, multiple: int, minimum: int) -> int:
    """``value`` rounded to the nearest multiple of ``multiple`` (ties to even), rounded up
    instead if that falls below ``minimum``."""
    out = int(np.round(value / multiple) * multiple)
    if out < minimum:
        out = int(np.ceil(value / multiple) * multiple)
    return out


def network_size(height: int, width: int, input_size: int = 518) -> tuple[int, int]:
    """(h, w) network input for a height x width frame: aspect kept, both sides >= input_size
    (the lower-bound rule of the Depth Anything transforms), multiples of 14."""
    scale = max(input_size / height, input_size / width)
    return multiple_of(scale * height, PATCH, input_size), multiple_of(scale * width, PATCH, input_size)


def normalised_input(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(T, H, W, 3) uint8 RGB -> (T, 3, h, w) float32 for size (h, w): [0, 1], cv2 bicubic
    resize, ImageNet mean/std (computed in float64, then cast, as the official code does)."""
    height, width = size
    out = np.empty((len(frames), 3, height, width), dtype=np.float32)
    for i, frame in enumerate(frames):
        image = cv2.resize(frame.astype(np.float32) / 255.0, (width, height), interpolation=cv2.INTER_CUBIC)
        out[i] = ((image - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)
    return out


# --- the same preprocessing as torch operations on any device (CUDA or CPU tensors) ---


def cubic_taps(out_len: int, in_len: int) -> tuple[np.ndarray, np.ndarray]:
    """Source indices (out_len, 4) int64 and weights (out_len, 4) float32 of cv2's INTER_CUBIC
    along one axis (a = -0.75, half-pixel centres, edge pixels repeated beyond the border).

    As the cv2 build this project pins computes them: the source coordinate and its fraction in
    float64, the four Keys weights in float64, then cast to float32 (the weights of
    ``cv2.resize(np.eye(n, dtype=np.float32), ...)`` agree within 1.2e-7).
    """
    scale = 1.0 / (out_len / in_len)
    position = (np.arange(out_len, dtype=np.float64) + 0.5) * scale - 0.5
    start = np.floor(position)
    x = position - start
    a = -0.75
    w0 = ((a * (x + 1) - 5 * a) * (x + 1) + 8 * a) * (x + 1) - 4 * a
    w1 = ((a + 2) * x - (a + 3)) * x * x + 1
    w2 = ((a + 2) * (1 - x) - (a + 3)) * (1 - x) * (1 - x) + 1
    weights = np.stack([w0, w1, w2, 1 - w0 - w1 - w2], axis=1).astype(np.float32)
    index = np.clip(start.astype(np.int64)[:, None] + np.arange(-1, 3)[None, :], 0, in_len - 1)
    return index, weights


def resize_cubic_torch(images: Any, size: tuple[int, int]) -> Any:
    """(T, H, W, C) float32 tensor -> (T, h, w, C) for size (h, w): cv2.INTER_CUBIC on the tensor's device.

    Separable like cv2 (rows resized horizontally first, then combined vertically), four gathered
    taps per axis with :func:`cubic_taps`; matches ``cv2.resize(..., interpolation=cv2.INTER_CUBIC)``
    of each frame to float32 rounding (max |difference| 2e-6 on [0, 1] images of 1080p MOT17 frames
    and on the VDA parity frames, up- and downscaled). ``torch.nn.functional.interpolate(mode=
    "bicubic")`` does not: it computes the source coordinates in float32, off by up to an ulp of
    the coordinate (1.2e-4 pixel at x = 1900), which is up to 2.5e-4 after normalisation.
    """
    import torch

    height, width = size
    source_height, source_width = int(images.shape[1]), int(images.shape[2])
    device = images.device
    out = images
    if source_width != width:
        index, weights = (torch.from_numpy(v).to(device) for v in cubic_taps(width, source_width))
        rows = images.index_select(2, index[:, 0]) * weights[:, 0, None]
        for k in range(1, 4):
            rows += images.index_select(2, index[:, k]) * weights[:, k, None]
        out = rows
    if source_height != height:
        index, weights = (torch.from_numpy(v).to(device) for v in cubic_taps(height, source_height))
        rows = out
        out = rows.index_select(1, index[:, 0]) * weights[:, 0, None, None]
        for k in range(1, 4):
            out += rows.index_select(1, index[:, k]) * weights[:, k, None, None]
    return out


def normalised_input_torch(frames: Any, size: tuple[int, int], chunk: int = 8) -> Any:
    """:func:`normalised_input` as torch operations on the frames' device.

    ``frames`` (T, H, W, 3) uint8 tensor (uploaded as uint8: a quarter of the float bytes) ->
    (T, 3, h, w) float32 on the same device: [0, 1], cv2-matched bicubic resize
    (:func:`resize_cubic_torch`), ImageNet mean/std in float32 (the CPU path computes that step
    in float64 and casts: the two differ by float32 rounding, <= 2.2e-6 on the parity and MOT17
    frames). ``chunk`` frames are converted to float at a time, which bounds the float32
    working memory (8 frames of 1080p: 200 MB).
    """
    import torch

    count = int(frames.shape[0])
    height, width = size
    device = frames.device
    out = torch.empty((count, 3, height, width), dtype=torch.float32, device=device)
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32, device=device)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32, device=device)
    for start in range(0, count, chunk):
        images = frames[start : start + chunk].to(torch.float32) / 255.0
        images = resize_cubic_torch(images, size)
        out[start : start + chunk] = ((images - mean) / std).permute(0, 3, 1, 2)
    return out
