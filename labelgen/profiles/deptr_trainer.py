"""The DepTR-MOT trainer's conventions, as its training code applies them online
(tests/data/parity/deptr/SPEC.md, with file:line): its input frames, its box prompts and box
targets, its per-instance depth target. Used by the ``deptr-mot`` profile (which writes them) and
by :mod:`labelgen.integrations.deptr` (which feeds them to the trainer).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from labelgen.errors import ConfigError
from labelgen.labels import (
    FLAG_CLIPPED,
    FLAG_EMPTY_MASK,
    FLAG_SEGMENTER_FALLBACK,
    QUANTILES,
    InstanceLabels,
    median_of_sorted,
    quantiles_of_sorted,
)
from teachers.base import MaskSet

#: The authors train epochs 0-71 at 480x2048 and 72-79 at native size: both by default.
DEFAULT_INPUTS = ("480x2048", "native")
TARGET_EPS = 1e-6  # the authors' denominator guard
_SIZE = re.compile(r"^(\d+)x(\d+)$")
#: The largest trainer input: each side, and the pixels of a frame (a 4-frame clip at 16.8 MP is
#: already ~0.8 GB of float32 input before the teacher runs).
MAX_INPUT_SIDE = 8192
MAX_INPUT_PIXELS = 4096 * 4096


@dataclass(frozen=True)
class TrainerInput:
    """One trainer input size: ``name`` ("480x2048" = H x W, or "native") and its (H, W) for a sequence."""

    name: str
    height: int
    width: int

    @property
    def hw(self) -> tuple[int, int]:
        return self.height, self.width


def check_input_name(name: str) -> str:
    """``native`` or ``HxW`` (height x width, as the authors' ``base_size: [480, 2048]``), else ConfigError."""
    match = _SIZE.match(name)
    if name != "native" and (match is None or min(int(match[1]), int(match[2])) < 1):
        raise ConfigError(f"trainer input {name!r}: expected HxW in pixels (e.g. 480x2048) or 'native'")
    if match is not None:
        height, width = int(match[1]), int(match[2])
        if max(height, width) > MAX_INPUT_SIDE or height * width > MAX_INPUT_PIXELS:
            raise ConfigError(
                f"trainer input {name!r} is too large: at most {MAX_INPUT_SIDE} pixels a side and "
                f"{MAX_INPUT_PIXELS / 1e6:.1f} MP (the authors train at 480x2048 and native 1080x1920)"
            )
    return name


def resolve_input(name: str, image_size: tuple[int, int]) -> TrainerInput:
    """The trainer input ``name`` for frames of ``image_size`` = (width, height)."""
    check_input_name(name)
    if name == "native":
        return TrainerInput(name, image_size[1], image_size[0])
    height, width = (int(v) for v in name.split("x"))
    return TrainerInput(name, height, width)


def trainer_frames(images: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """(T, H, W, 3) uint8 RGB -> (T, 3, h, w) float32 in [0, 1] at ``hw``: value / 255, then the
    collate's bilinear resize (``align_corners=False``, no antialias) if the size differs."""
    import torch
    import torch.nn.functional as F

    tensor = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div(255)
    if tuple(tensor.shape[-2:]) != tuple(hw):
        tensor = F.interpolate(tensor, size=hw, mode="bilinear", align_corners=False)
    return tensor.numpy()


def trainer_boxes(xywh: np.ndarray, image_size: tuple[int, int], hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """gt boxes (N, 4) x, y, w, h in image pixels -> (cxcywh normalised to the trainer input and
    clamped to [0, 1], prompt boxes x0, y0, x1, y1 in trainer-input pixels), both (N, 4) float32.

    As the authors' collate and segmenter prompt do: xyxy clamped to the image, scaled by
    (w / W, h / H), to cxcywh divided by (w, h), clamped; the prompt is that box back in pixels.
    """
    width, height = image_size
    out_h, out_w = hw
    box = xywh.astype(np.float32)
    xyxy = np.concatenate([box[:, :2], box[:, :2] + box[:, 2:]], axis=1)
    xyxy[:, 0::2] = np.clip(xyxy[:, 0::2], 0, width)
    xyxy[:, 1::2] = np.clip(xyxy[:, 1::2], 0, height)
    if (out_h, out_w) != (height, width):
        xyxy[:, 0::2] *= np.float32(out_w / width)
        xyxy[:, 1::2] *= np.float32(out_h / height)
    size = np.array([out_w, out_h, out_w, out_h], np.float32)
    cxcywh = np.concatenate([(xyxy[:, :2] + xyxy[:, 2:]) / 2, xyxy[:, 2:] - xyxy[:, :2]], axis=1) / size
    cxcywh = np.clip(cxcywh, 0, 1).astype(np.float32)
    prompt = np.concatenate([cxcywh[:, :2] - cxcywh[:, 2:] / 2, cxcywh[:, :2] + cxcywh[:, 2:] / 2], axis=1) * size
    return cxcywh, prompt.astype(np.float32)


@dataclass
class FrameMasks:
    """A frame's full-frame masks at one trainer input, kept as crops to each mask's bounding box."""

    slices: list[tuple[slice, slice] | None]  # None = empty mask
    crops: list[np.ndarray]
    area: np.ndarray  # (N,) int32
    fallback: np.ndarray  # (N,) bool

    @classmethod
    def from_masks(cls, masks: MaskSet) -> "FrameMasks":
        slices: list[tuple[slice, slice] | None] = []
        crops, area = [], []
        for mask in masks.masks:
            rows = np.flatnonzero(mask.any(axis=1))
            if rows.size == 0:
                slices.append(None)
                crops.append(np.zeros((0, 0), bool))
                area.append(0)
                continue
            cols = np.flatnonzero(mask.any(axis=0))
            window = (slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1))
            crop = mask[window]
            slices.append(window)
            crops.append(crop)
            area.append(int(np.count_nonzero(crop)))
        return cls(slices, crops, np.asarray(area, np.int32), masks.fallback.astype(bool))

    def targets(self, depth: np.ndarray) -> np.ndarray:
        """(N,) float32 ``sum(mask * depth) / (sum(mask) + 1e-6)`` for depth (H, W); 0 for empty masks."""
        out = np.zeros(len(self.crops), np.float32)
        for i, (window, crop) in enumerate(zip(self.slices, self.crops)):
            if window is not None:
                total = depth[window][crop].sum(dtype=np.float64)
                out[i] = total / (float(self.area[i]) + TARGET_EPS)
        return out

    def labels(self, depth: np.ndarray, clipped: np.ndarray) -> InstanceLabels:
        """The instance-table labels over the same pixels: the target, median and quantiles; an
        empty mask keeps the trainer's 0 target, with NaN median/quantiles and the empty flag."""
        n = len(self.crops)
        median = np.full(n, np.nan, np.float32)
        quantiles = np.full((n, QUANTILES), np.nan, np.float32)
        flags = np.zeros(n, np.uint8)
        flags[self.fallback] |= FLAG_SEGMENTER_FALLBACK
        flags[clipped] |= FLAG_CLIPPED
        for i, (window, crop) in enumerate(zip(self.slices, self.crops)):
            if window is None:
                flags[i] |= FLAG_EMPTY_MASK
                continue
            values = np.sort(depth[window][crop])
            median[i] = median_of_sorted(values)
            quantiles[i] = quantiles_of_sorted(values)
        return InstanceLabels(self.targets(depth), median, self.area.copy(), quantiles, flags)
