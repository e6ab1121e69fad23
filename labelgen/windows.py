"""Sliding windows over a sequence, and cross-window depth stitching.

Windows (the paper's B frames every S frames):

* ``cover`` policy (the engine's default): windows start at 0, S, 2S, ... and the last one is
  moved back so that it ends exactly at the last frame; every frame is covered, every window
  holds B real frames (fewer only if the sequence is shorter than B).
* ``pad`` policy (for teachers with ``required_window``, e.g. VDA's official mode): windows
  start at 0, S, 2S, ... while the start is a frame of the sequence, and a window running past
  the end is padded by repeating the last frame, as the official long-video code does.

Stitching: where windows overlap and the depth kind is relative (affine-invariant), each new
window is mapped onto the frames already stitched by a least-squares scale and shift fitted
over the overlapping frames (sampled on a fixed, regular grid of ``FIT_GRID`` x ``FIT_GRID``
pixels of each frame: two parameters need no more), then the overlap is cross-faded linearly
from the old values to the new. Metric and pseudo kinds are not rescaled (scale 1, shift 0) but
still cross-faded.
A teacher with ``aligns_windows`` stitches itself: the latest window's value wins.

The depth maps may be host arrays or tensors (a teacher that keeps its outputs on its device):
the stitch then stays on that device, only the fit's grid samples come to the host, and the
arithmetic is numpy's float32 arithmetic, so both give the same values.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from labelgen.errors import ConfigError
from teachers.base import DepthKind, DepthPrediction
from teachers.checks import is_tensor


@dataclass(frozen=True)
class Window:
    """Frames ``indices`` (0-based positions, last one repeated if padded) of one teacher call."""

    number: int
    indices: tuple[int, ...]
    finalizes_before: int  # after this window, every frame with index < this is final

    @property
    def start(self) -> int:
        return self.indices[0]


def check_window_stride(window: int, stride: int) -> None:
    """A ConfigError unless windows of ``window`` frames every ``stride`` frames cover every frame."""
    if window < 1 or stride < 1:
        raise ConfigError(f"window and stride must be >= 1, got window={window}, stride={stride}")
    if stride > window:
        raise ConfigError(f"stride {stride} > window {window} would skip frames")


def plan_label_windows(num_frames: int, window: int, stride: int, policy: str = "cover") -> list[Window]:
    """The label engine's teacher calls over a sequence: windows of ``window`` frames every
    ``stride`` frames covering all ``num_frames`` frames (``policy`` "cover" or "pad", above).
    Not the training Dataset's windows, :func:`labelgen.dataset.plan_training_windows`."""
    check_window_stride(window, stride)
    if num_frames < 1:
        return []
    if policy == "cover":
        if num_frames <= window:
            starts = [0]
        else:
            last = num_frames - window
            starts = list(range(0, last, stride)) + [last]
        spans = [tuple(range(s, min(s + window, num_frames))) for s in starts]
    elif policy == "pad":
        starts = list(range(0, num_frames, stride))
        spans = [tuple(min(i, num_frames - 1) for i in range(s, s + window)) for s in starts]
    else:
        raise ValueError(f"unknown window policy {policy!r}")
    windows = []
    for number, span in enumerate(spans):
        final = starts[number + 1] if number + 1 < len(starts) else num_frames
        windows.append(Window(number, span, final))
    return windows


def fit_overlap_scale_shift(source: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Least-squares ``s, t`` minimising ``sum((s * source + t - target) ** 2)`` over finite pixels:
    the :class:`Stitcher`'s fit of a new window onto the frames already stitched where they
    overlap (float64, centred; a constant source gives scale 1). Not VDA's official float32 fit,
    :func:`teachers.depth.vda.long_video.fit_keyframe_scale_shift`."""
    valid = np.isfinite(source) & np.isfinite(target)
    x = source[valid].astype(np.float64)
    y = target[valid].astype(np.float64)
    if x.size < 2:
        return 1.0, 0.0
    x_mean, y_mean = x.mean(), y.mean()
    var = np.mean((x - x_mean) ** 2)
    if var <= 1e-12 * max(1.0, x_mean**2):
        return 1.0, float(y_mean - x_mean)
    scale = float(np.mean((x - x_mean) * (y - y_mean)) / var)
    return scale, float(y_mean - scale * x_mean)


#: Rows and columns of the regular grid of pixels the stitch's scale and shift are fitted on.
FIT_GRID = 64


def grid_indices(shape: tuple[int, ...], grid: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of a regular ``grid`` x ``grid`` sample of an (h, w) map (all of them
    along a side shorter than ``grid``), as :func:`labelgen.labels.norm_sample` samples."""
    h, w = shape[-2:]
    return np.linspace(0, h - 1, min(grid, h)).astype(int), np.linspace(0, w - 1, min(grid, w)).astype(int)


def _grid_samples(groups: list[list], grid: int | None) -> list[np.ndarray]:
    """Per group of maps, their pixels on the fit grid (all of them when ``grid`` is None), stacked,
    on the host (tensors: sampled on their device, one copy back for every group)."""
    if not is_tensor(groups[0][0]):
        if grid is None:
            return [np.stack(maps) for maps in groups]
        rows, cols = np.ix_(*grid_indices(groups[0][0].shape, grid))
        return [np.stack([m[rows, cols] for m in maps]) for maps in groups]
    import torch

    from teachers.transfer import to_host

    stacked = [torch.stack(maps) for maps in groups]
    if grid is not None:
        device, shape = stacked[0].device, tuple(stacked[0].shape)
        rows, cols = (torch.from_numpy(v).to(device) for v in grid_indices(shape, grid))
        stacked = [s[:, rows][:, :, cols] for s in stacked]
    return to_host(stacked)


def _scaled(raw, scale: float, shift: float):
    """``raw * scale + shift`` in float32 arithmetic (a host array or a tensor)."""
    scale, shift = np.float32(scale), np.float32(shift)
    if is_tensor(raw):
        return raw * float(scale) + float(shift)
    return (raw * scale + shift).astype(np.float32, copy=False)


def _blended(old, new, alpha: np.float32):
    """``(1 - alpha) * old + alpha * new`` in float32 arithmetic (host arrays or tensors)."""
    if is_tensor(old):
        return old * float(1 - alpha) + new * float(alpha)
    return (1 - alpha) * old + alpha * new


@dataclass
class FinalFrame:
    """A frame whose depth no later window will change."""

    index: int
    depth: np.ndarray  # (h, w) float32, teacher resolution, stitched (a tensor if the teacher's was)
    features: dict[str, np.ndarray]  # name -> (C, h_s, w_s) (tensors if the teacher's were)


@dataclass
class Stitcher:
    """Turns per-window predictions into one consistently scaled depth per frame."""

    kind: DepthKind
    teacher_aligns: bool = False
    fit_grid: int | None = FIT_GRID  # None: fit on every pixel of the overlap
    scales: list[float] = field(default_factory=list)
    shifts: list[float] = field(default_factory=list)
    _depth: dict[int, np.ndarray] = field(default_factory=dict)
    _features: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)

    def add(self, window: Window, prediction: DepthPrediction) -> Iterator[FinalFrame]:
        """Fold a window in; yield the frames that are final after it, in order."""
        if prediction.depth.shape[0] != len(window.indices):
            raise ValueError(
                f"depth teacher returned {prediction.depth.shape[0]} maps for a window of {len(window.indices)} frames"
            )
        first_slot = {}
        for slot, index in enumerate(window.indices):
            first_slot.setdefault(index, slot)
        overlap = [i for i in first_slot if i in self._depth]
        raw = {i: prediction.depth[slot] for i, slot in first_slot.items()}
        scale, shift = 1.0, 0.0
        if overlap and self.kind.is_relative and not self.teacher_aligns:
            source, target = _grid_samples([[raw[i] for i in overlap], [self._depth[i] for i in overlap]], self.fit_grid)
            scale, shift = fit_overlap_scale_shift(source, target)
        self.scales.append(scale)
        self.shifts.append(shift)
        for position, index in enumerate(overlap):
            new = _scaled(raw[index], scale, shift)
            if self.teacher_aligns:
                self._depth[index] = new
            else:
                alpha = np.float32((position + 1) / (len(overlap) + 1))
                self._depth[index] = _blended(self._depth[index], new, alpha)
        for index, slot in first_slot.items():
            if index not in self._depth:
                # scale 1 and shift 0: nothing to apply, the prediction itself
                self._depth[index] = raw[index] if scale == 1.0 and shift == 0.0 else _scaled(raw[index], scale, shift)
            if index not in self._features:
                self._features[index] = {name: f.data[slot] for name, f in prediction.features.items()}
        for index in sorted(i for i in self._depth if i < window.finalizes_before):
            yield FinalFrame(index, self._depth.pop(index), self._features.pop(index, {}))
