"""Per-instance soft depth labels (Eq. 4 of DepTR-MOT): depth averaged over the instance mask.

All on the image grid: the frame's depth map is resized to image resolution (bilinear) and
every mask is a boolean crop of its box's pixel region (so a mask never leaves its box).

Overlaps: a pixel claimed by several masks belongs only to the nearest of those instances,
nearer meaning a smaller median depth (or a larger median disparity) over the instance's own
mask. ``keep_overlaps=True`` turns this off.

Histogram: ``depth_hist`` is the instance's depth distribution over 10 equal bins spanning
the sequence's normalisation range [depth_norm_low, depth_norm_high] (values beyond it fall in
the end bins), in the direction "near -> far" for every depth kind. The range is known only
when the sequence is done, so each instance keeps ``QUANTILES`` quantiles of its depth and the
histogram is read off their piecewise-linear CDF at the end (error below 1 / (QUANTILES - 1)).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from teachers.checks import check_array
from teachers.base import DepthKind, MaskSet

HIST_BINS = 10
QUANTILES = 65  # 0, 1/64, ..., 1

FLAG_EMPTY_MASK = 1 << 0  # no mask pixel left: label is the median depth over the box
FLAG_SEGMENTER_FALLBACK = 1 << 1  # the segmenter used its fallback (e.g. GrabCut -> ellipse)
FLAG_CLIPPED = 1 << 2  # the gt box was clipped to the image
FLAG_NAMES = {FLAG_EMPTY_MASK: "empty_mask", FLAG_SEGMENTER_FALLBACK: "segmenter_fallback", FLAG_CLIPPED: "clipped"}
#: What "flagged" means everywhere (run summary, inspect, qa, demo): the label itself is doubtful,
#: its mask was empty or the segmenter fell back. A clipped box is counted apart: its label is fine.
FLAGGED = FLAG_EMPTY_MASK | FLAG_SEGMENTER_FALLBACK
FLAGGED_MEANING = "empty mask or segmenter fallback"


def count_flagged(flags: np.ndarray) -> int:
    """Instances whose flags say their label is doubtful (:data:`FLAGGED`)."""
    return int(np.count_nonzero(np.asarray(flags) & FLAGGED))

NORM_PERCENTILES = (2.0, 98.0)


@dataclass
class InstanceLabels:
    """Labels of N instances of one frame; all arrays have N rows.

    ``depth`` and ``depth_median`` (N,) float32 in the teacher's units; ``mask_pixels`` (N,)
    int32; ``quantiles`` (N, QUANTILES) float32 of the pixels the label used; ``flags`` (N,) uint8.
    """

    depth: np.ndarray
    depth_median: np.ndarray
    mask_pixels: np.ndarray
    quantiles: np.ndarray
    flags: np.ndarray

    def __post_init__(self) -> None:
        dims: dict[str, int] = {}
        check_array("InstanceLabels.depth", self.depth, ("N",), np.float32, dims)
        check_array("InstanceLabels.depth_median", self.depth_median, ("N",), np.float32, dims)
        check_array("InstanceLabels.mask_pixels", self.mask_pixels, ("N",), np.int32, dims)
        check_array("InstanceLabels.quantiles", self.quantiles, ("N", QUANTILES), np.float32, dims)
        check_array("InstanceLabels.flags", self.flags, ("N",), np.uint8, dims)


def resize_depth_to_image(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """(h, w) float32 -> (height, width) float32, bilinear; unchanged if already that size."""
    if depth.shape == (height, width):
        return depth.astype(np.float32, copy=False)
    return cv2.resize(depth.astype(np.float32, copy=False), (width, height), interpolation=cv2.INTER_LINEAR)


@functools.lru_cache(maxsize=32)
def _linear_taps(source: int, target: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """OpenCV's INTER_LINEAR sampling of one axis, ``source`` -> ``target`` samples: for each
    target sample the two source samples and their float32 weights (centres aligned, clamped at
    the edges). The positions are computed in float64, as OpenCV does for float images."""
    position = (np.arange(target) + 0.5) * (1.0 / (target / source)) - 0.5
    first = np.floor(position).astype(np.int64)
    frac = position - first
    frac[first < 0] = 0.0
    first[first < 0] = 0
    beyond = first >= source - 1
    frac[beyond] = 0.0
    first[beyond] = source - 1
    second = np.minimum(first + 1, source - 1)
    taps = (first, second, (1.0 - frac).astype(np.float32), frac.astype(np.float32))
    for array in taps:
        array.flags.writeable = False
    return taps


def resize_depth_regions(
    depth: np.ndarray, width: int, height: int, regions: np.ndarray, crops: bool | None = None
) -> np.ndarray:
    """:func:`resize_depth_to_image` computed only where it is read: inside ``regions`` ((N, 4) int32
    x0, y0, x1, y1 on the (height, width) grid, as :func:`compute_labels` takes them).

    Returns an (height, width) float32 map equal to ``resize_depth_to_image(depth, width, height)`` (to
    float32 rounding, ~1e-7 relative) on every pixel of every region and 0 elsewhere. Each region
    is interpolated separably from the teacher-resolution rows and columns it needs. Per region
    that costs a fixed ~25 us plus ~2 ns per pixel, against ~0.5 ns per pixel of the whole frame
    for OpenCV's full resize (measured on a 2-core x86 machine, 1080p): when the regions would
    cost more (:func:`crops_are_cheaper`), the whole map is resized instead, giving the same values;
    ``crops`` True or False makes that choice.
    """
    if crops is None:
        crops = crops_are_cheaper(regions, width, height)
    if not crops or depth.shape == (height, width):
        return resize_depth_to_image(depth, width, height)
    depth = depth.astype(np.float32, copy=False)
    col0, col1, col_w0, col_w1 = _linear_taps(depth.shape[1], width)
    row0, row1, row_w0, row_w1 = _linear_taps(depth.shape[0], height)
    out = np.zeros((height, width), np.float32)
    for x0, y0, x1, y1 in regions.tolist():
        if x1 <= x0 or y1 <= y0:
            continue
        r0, r1 = row0[y0:y1], row1[y0:y1]
        low, high = int(r0[0]), int(r1[-1]) + 1
        rows = depth[low:high]
        # Horizontal pass on the source rows the region needs, then vertical: OpenCV's order.
        across = rows[:, col0[x0:x1]] * col_w0[x0:x1] + rows[:, col1[x0:x1]] * col_w1[x0:x1]
        view = out[y0:y1, x0:x1]
        np.multiply(across[r0 - low], row_w0[y0:y1, None], out=view)
        view += across[r1 - low] * row_w1[y0:y1, None]
    return out


def crops_are_cheaper(regions: np.ndarray, width: int, height: int) -> bool:
    """Whether :func:`resize_depth_regions` should interpolate the regions one by one rather
    than resize the whole frame: a region costs about as much as 50,000 pixels of a full resize
    plus 4 per pixel of its own (see :func:`resize_depth_regions`)."""
    if regions.shape[0] == 0:
        return True
    areas = (regions[:, 2] - regions[:, 0]).astype(np.int64) * (regions[:, 3] - regions[:, 1]).astype(np.int64)
    return 50_000 * regions.shape[0] + 4 * int(np.clip(areas, 0, None).sum()) < width * height


def valid_depth(values: np.ndarray, kind: DepthKind) -> np.ndarray:
    """Which depth values count: finite, and positive for metric depth (0 = no sensor reading)."""
    ok = np.isfinite(values)
    if kind is DepthKind.METRIC:
        ok &= values > 0
    return ok


def resolve_overlaps(
    masks: list[np.ndarray], regions: np.ndarray, nearness: np.ndarray
) -> list[np.ndarray]:
    """Give each contested pixel only to the nearest instance claiming it.

    ``nearness`` (N,): larger = nearer (NaN = unknown, treated as farthest). Ties keep the
    instance listed first.
    """
    n = len(masks)
    if n < 2:
        return masks
    boxes = regions.astype(np.int64)
    # Only instances whose regions meet another's can lose pixels; the rest keep their mask
    # (the same object), and the ownership map spans just the contested ones.
    meets = (
        (boxes[:, None, 0] < boxes[None, :, 2]) & (boxes[None, :, 0] < boxes[:, None, 2])
        & (boxes[:, None, 1] < boxes[None, :, 3]) & (boxes[None, :, 1] < boxes[:, None, 3])
    )
    np.fill_diagonal(meets, False)
    contested = np.flatnonzero(meets.any(axis=1))
    resolved = list(masks)
    if contested.size == 0:
        return resolved
    ox0, oy0 = boxes[contested, 0].min(), boxes[contested, 1].min()
    ox1, oy1 = boxes[contested, 2].max(), boxes[contested, 3].max()
    owner = np.full((oy1 - oy0, ox1 - ox0), -1, dtype=np.int32)
    key = np.where(np.isfinite(nearness), nearness, -np.inf)[contested]
    # Paint farthest first so that nearer instances overwrite; stable order breaks ties.
    for i in contested[np.lexsort((-contested, key))]:
        x0, y0, x1, y1 = (int(v) for v in boxes[i])
        view = owner[y0 - oy0:y1 - oy0, x0 - ox0:x1 - ox0]
        np.copyto(view, i, where=masks[i])
    for i in contested:
        x0, y0, x1, y1 = (int(v) for v in boxes[i])
        resolved[i] = masks[i] & (owner[y0 - oy0:y1 - oy0, x0 - ox0:x1 - ox0] == i)
    return resolved


def compute_labels(
    depth: np.ndarray,
    kind: DepthKind,
    regions: np.ndarray,
    masks: MaskSet,
    clipped: np.ndarray,
    keep_overlaps: bool = False,
) -> InstanceLabels:
    """Soft labels of one frame.

    ``depth`` (H, W) float32 on the image grid; ``regions`` (N, 4) int32 x0, y0, x1, y1;
    ``masks`` cropped to the regions; ``clipped`` (N,) bool.
    """
    n = regions.shape[0]
    crops = [depth[y0:y1, x0:x1] for x0, y0, x1, y1 in regions.tolist()]
    own = [m & valid_depth(c, kind) for m, c in zip(masks.masks, crops)]
    # Each instance's valid values, sorted once: the median that decides overlaps, and (when
    # the overlap resolution takes none of its pixels) every statistic below.
    ordered: list[np.ndarray | None] = [_sorted(c[m]) for m, c in zip(own, crops)]
    if not keep_overlaps and n > 1:
        medians = np.array([median_of_sorted(v) if v.size else np.nan for v in ordered])
        nearness = medians if kind.nearer_is_larger else -medians
        resolved = resolve_overlaps(own, regions, nearness)
        for i, (before, after) in enumerate(zip(own, resolved)):
            if after is not before and np.count_nonzero(after) != ordered[i].size:
                ordered[i] = None  # lost pixels to a nearer instance: sorted again below
        own = resolved
    out_depth = np.zeros(n, np.float32)
    out_median = np.zeros(n, np.float32)
    out_pixels = np.zeros(n, np.int32)
    out_q = np.zeros((n, QUANTILES), np.float32)
    flags = np.zeros(n, np.uint8)
    flags[masks.fallback] |= FLAG_SEGMENTER_FALLBACK
    flags[clipped] |= FLAG_CLIPPED
    for i in range(n):
        values = ordered[i]
        if values is None:
            values = _sorted(crops[i][own[i]])  # one sort gives the median and every quantile
        out_pixels[i] = values.size
        if values.size:
            out_depth[i] = values.mean(dtype=np.float64)
            out_median[i] = median_of_sorted(values)
        else:
            flags[i] |= FLAG_EMPTY_MASK
            values = _sorted(crops[i][valid_depth(crops[i], kind)])
            if values.size == 0:  # no valid depth in the whole box
                out_depth[i] = out_median[i] = np.nan
                out_q[i] = np.nan
                continue
            out_depth[i] = out_median[i] = median_of_sorted(values)
        out_q[i] = quantiles_of_sorted(values)
    return InstanceLabels(out_depth, out_median, out_pixels, out_q, flags)


def _sorted(gathered: np.ndarray) -> np.ndarray:
    """``gathered`` (a fresh copy, from boolean indexing) sorted in place: one copy fewer than np.sort."""
    gathered.sort()
    return gathered


def median_of_sorted(ascending: np.ndarray) -> float:
    """np.median of a sorted 1-D array (mean of the two middle values when the size is even)."""
    n = ascending.size
    return float(ascending[n // 2]) if n % 2 else float((ascending[n // 2 - 1] + np.float64(ascending[n // 2])) / 2)


_PROBS = np.linspace(0.0, 1.0, QUANTILES)


def quantiles_of_sorted(ascending: np.ndarray) -> np.ndarray:
    """np.quantile(values, linspace(0, 1, QUANTILES)) (linear method) of a sorted 1-D array."""
    position = _PROBS * (ascending.size - 1)
    low = np.floor(position).astype(np.int64)
    high = np.minimum(low + 1, ascending.size - 1)
    frac = position - low
    return (ascending[low] * (1 - frac) + ascending[high] * frac).astype(np.float32)


def histograms(quantiles: np.ndarray, low: float, high: float, kind: DepthKind) -> np.ndarray:
    """(N, QUANTILES) quantiles -> (N, HIST_BINS) float32 normalised histograms over [low, high].

    Bins run near -> far: for disparity (larger = nearer) the first bin is the largest values.
    Rows without valid depth are all zero.
    """
    n = quantiles.shape[0]
    out = np.zeros((n, HIST_BINS), np.float32)
    if n == 0 or not high > low:
        return out
    norm = (quantiles.astype(np.float64) - low) / (high - low)
    if kind.nearer_is_larger:
        norm = 1.0 - norm[:, ::-1]
    norm = np.clip(norm, 0.0, 1.0)
    probs = np.linspace(0.0, 1.0, QUANTILES)
    edges = np.linspace(0.0, 1.0, HIST_BINS + 1)[1:-1]
    for i in np.flatnonzero(np.isfinite(norm).all(axis=1)):
        # CDF at each inner edge: the fraction of values below it, interpolated between the
        # quantiles (np.interp takes the last of equal quantiles: q[j] <= edge < q[j + 1]).
        cdf = np.interp(edges, norm[i], probs, left=0.0, right=1.0)
        out[i] = np.diff(np.concatenate([[0.0], cdf, [1.0]]))
    return out


def norm_sample(depth: np.ndarray, kind: DepthKind, grid: int = 64) -> np.ndarray:
    """Up to grid x grid valid depth values on a regular grid: the sample for normalisation."""
    h, w = depth.shape
    ys = np.linspace(0, h - 1, min(grid, h)).astype(int)
    xs = np.linspace(0, w - 1, min(grid, w)).astype(int)
    sample = depth[np.ix_(ys, xs)].ravel()
    return sample[valid_depth(sample, kind)].astype(np.float32)


#: Values the pooled normalisation sample of one sequence may hold (32 MiB of float32): 2048
#: frames of a 64 x 64 grid. Longer sequences keep every 2nd, 4th, ... frame's sample.
NORM_SAMPLE_BUDGET = 1 << 23


class NormSampler:
    """A sequence's normalisation sample, frame after frame, in bounded memory.

    :meth:`add` takes each frame's :func:`norm_sample` in order. While the pool fits in
    ``budget`` values every frame is kept (the constants are those of every frame); past it, the
    pool is thinned to every other kept frame and from then on only every ``every``-th frame is
    added (``every`` doubling each time), so the pool stays a regular subsample of the whole
    sequence and memory does not grow with its length.
    """

    def __init__(self, budget: int = NORM_SAMPLE_BUDGET) -> None:
        self.budget = budget
        self.samples: list[np.ndarray] = []
        self.every = 1  # frames between kept samples
        self._seen = 0
        self._size = 0

    def add(self, sample: np.ndarray) -> None:
        if self._seen % self.every == 0:
            self.samples.append(sample)
            self._size += sample.size
            while self._size > self.budget and len(self.samples) > 1:
                self.samples = self.samples[::2]
                self.every *= 2
                self._size = sum(s.size for s in self.samples)
        self._seen += 1

    def constants(self) -> tuple[float, float]:
        """:func:`norm_constants` of the pool."""
        return norm_constants(self.samples)

    def value_range(self) -> dict[str, float]:
        """The root attributes ``teacher_depth_min`` / ``teacher_depth_max``: the smallest and largest
        finite teacher depth of the pool (NaN if none), before any widening: equal when the teacher's
        depth is constant (0 and 0 for a checkpoint that outputs nothing)."""
        pooled = np.concatenate(self.samples) if self.samples else np.zeros(0, np.float32)
        finite = pooled[np.isfinite(pooled)]
        low, high = (float(finite.min()), float(finite.max())) if finite.size else (float("nan"), float("nan"))
        return {"teacher_depth_min": low, "teacher_depth_max": high}


def norm_constants(samples: list[np.ndarray]) -> tuple[float, float]:
    """Robust (low, high) = percentiles NORM_PERCENTILES of the pooled samples (NaN if none).

    A (nearly) constant depth would give high == low and no normalisation at all; the range is
    then widened symmetrically (by 1e-3 of the value, at least 1e-6), so a constant depth maps to
    0.5 and its histograms to the middle bins instead of NaN and empty histograms.
    """
    pooled = np.concatenate(samples) if samples else np.zeros(0, np.float32)
    if pooled.size == 0:
        return float("nan"), float("nan")
    low, high = (float(v) for v in np.percentile(pooled, NORM_PERCENTILES))
    if not high > low:
        pad = max(1e-6, 1e-3 * abs(low))
        low, high = low - pad, high + pad
    return low, high


def normalise(depth: np.ndarray, low: float, high: float, kind: DepthKind) -> np.ndarray:
    """Labels mapped to [0, 1] (0 = near, 1 = far for every kind), clipped: the paper's eta."""
    if not high > low:
        return np.full_like(depth, np.nan, dtype=np.float32)
    norm = (depth.astype(np.float64) - low) / (high - low)
    if kind.nearer_is_larger:
        norm = 1.0 - norm
    return np.clip(norm, 0.0, 1.0).astype(np.float32)
