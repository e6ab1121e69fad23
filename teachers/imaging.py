"""Image preprocessing shared by the ViT teachers (Video Depth Anything, Depth Anything V2).

cv2/numpy/torch only: torchvision does not install beside the CPU torch this project pins.
"""

from __future__ import annotations

import cv2
import numpy as np

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406])
IMAGENET_STD = np.array([0.229, 0.224, 0.225])
PATCH = 14  # DINOv2 patch size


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
