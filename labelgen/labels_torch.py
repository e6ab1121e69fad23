"""The per-instance soft labels of :func:`labelgen.labels.compute_labels` as torch operations.

Same inputs and the same result (:class:`labelgen.labels.InstanceLabels`), computed where the
depth lives: on CUDA the depth map and the masks stay on the device and only the labels, one
(N, 3 + QUANTILES) float64 block, come back (pinned, non-blocking: :mod:`teachers.transfer`).
On CPU tensors the same code runs (that is what the parity tests check against the numpy path).

How, without a Python loop over instances or a per-instance sort:

1. Every instance's region pixels are laid end to end (instance-major, row-major inside the
   region, as the cropped masks are): ``seg`` (P,) names the instance of each, ``lin`` its pixel
   in the frame, P = the sum of the region areas.
2. One ``torch.sort`` of an int64 key, ``instance << 32 | order-preserving bits of the value``
   (invalid depth as +inf), orders the pixels by instance and, inside an instance, by value.
3. A selection of pixels (the mask's valid pixels, the pixels left after the overlaps are
   resolved, the box's valid pixels for an empty mask) is a bool vector over that order; its
   inclusive cumsum is non-decreasing, so the k-th selected value of instance i is at
   ``searchsorted(cumsum, base_i + k + 1)``: the median and the QUANTILES quantiles of every
   instance are gathers, with numpy's linear interpolation (in float64, as numpy does it).
4. Overlaps: "nearest instance wins" is a scatter of each claiming instance's rank (by median
   nearness, ties to the instance listed first, as :func:`labelgen.labels.resolve_overlaps`)
   with ``amax`` into a frame-sized owner map.

Means are float64 sums over float32 depth, as ``values.mean(dtype=np.float64)``. On the parity
tests' random and demo frames the result equals the numpy path's bit for bit.

Cost: about 25 passes over the P region pixels plus one sort of P int64 keys, a few dozen kernel
launches on CUDA. On a CPU this is slower than the numpy path (which sorts each instance's own
pixels only): 1080p, 40 boxes, 1.0 M region pixels, on this project's 2-core machine ~100-125 ms
against ~9-10 ms. Use it where the depth is on a GPU; on a CPU keep
:func:`labelgen.labels.compute_labels`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from labelgen.labels import (
    FLAG_CLIPPED,
    FLAG_EMPTY_MASK,
    FLAG_SEGMENTER_FALLBACK,
    QUANTILES,
    InstanceLabels,
    valid_depth,
)
from teachers.base import DepthKind, MaskSet
from teachers.transfer import host_arrays

if TYPE_CHECKING:
    import torch

__all__ = ["PaddedMasks", "compute_labels_torch", "labels_disagreement", "norm_sample_torch", "resize_depth_torch"]

_PROBS = np.linspace(0.0, 1.0, QUANTILES)  # the numpy path's probabilities, bit for bit


@dataclass
class PaddedMasks:
    """N masks as one padded bool tensor: ``data[i, :h_i, :w_i]`` is instance i's mask over its
    region (h_i x w_i); the padding is ignored. ``fallback`` (N,) bool as in :class:`MaskSet`."""

    data: "torch.Tensor"
    fallback: np.ndarray


def _device_of(depth: Any, device: "torch.device | str | None") -> "torch.device":
    import torch

    if device is not None:
        return torch.device(device)
    if isinstance(depth, torch.Tensor):
        return depth.device
    return torch.device("cpu")


def _as_tensor(value: Any, device: "torch.device") -> "torch.Tensor":
    import torch

    from teachers.transfer import to_device

    if isinstance(value, torch.Tensor):
        return value.to(device)
    return to_device(np.asarray(value), device)


def _empty_labels() -> InstanceLabels:
    return InstanceLabels(
        np.zeros(0, np.float32),
        np.zeros(0, np.float32),
        np.zeros(0, np.int32),
        np.zeros((0, QUANTILES), np.float32),
        np.zeros(0, np.uint8),
    )


def _flat_masks(
    masks: "MaskSet | PaddedMasks", n: int, heights: np.ndarray, widths: np.ndarray,
    seg: "torch.Tensor", rows: "torch.Tensor", cols: "torch.Tensor", device: "torch.device",
) -> "torch.Tensor":
    """Every instance's mask over its region, flattened and laid end to end: (P,) bool on ``device``."""
    import torch

    if isinstance(masks, PaddedMasks):
        data = masks.data
        if data.ndim != 3 or data.shape[0] != n or (n and (data.shape[1] < heights.max() or data.shape[2] < widths.max())):
            raise ValueError(
                f"PaddedMasks.data: expected (N={n}, >= {heights.max() if n else 0}, >= {widths.max() if n else 0}) "
                f"bool, got {tuple(data.shape)}"
            )
        return data.to(device=device, dtype=torch.bool)[seg, rows, cols]
    if len(masks.masks) != n:
        raise ValueError(f"MaskSet: expected {n} masks, got {len(masks.masks)}")
    for i, mask in enumerate(masks.masks):
        if tuple(mask.shape) != (int(heights[i]), int(widths[i])):
            raise ValueError(
                f"MaskSet.masks[{i}]: expected shape {(int(heights[i]), int(widths[i]))} of its region, "
                f"got {tuple(mask.shape)}"
            )
    if all(isinstance(m, torch.Tensor) for m in masks.masks):
        parts = [m.reshape(-1).to(device=device, dtype=torch.bool) for m in masks.masks]
        return torch.cat(parts) if parts else torch.zeros(0, dtype=torch.bool, device=device)
    flat = np.concatenate([m.astype(bool, copy=False).ravel() for m in host_arrays(masks.masks)])
    return _as_tensor(flat, device)


def _order_key(values: "torch.Tensor") -> "torch.Tensor":
    """float32 -> int64 in [0, 2**32) with the same order (for non-NaN values)."""
    import torch

    bits = values.contiguous().view(torch.int32).to(torch.int64)
    return torch.where(bits >= 0, bits + (1 << 31), -1 - bits)


class _Sorted:
    """The pixels of all instances, grouped by instance and sorted by value inside each; invalid
    pixels hold +inf, so they come last in their instance."""

    def __init__(self, values: "torch.Tensor", seg: "torch.Tensor", offsets: "torch.Tensor", ends: "torch.Tensor") -> None:
        import torch

        key, order = torch.sort((seg << 32) | _order_key(values))
        self.order = order
        self.seg = key >> 32
        self.values = values.index_select(0, order)
        self.offsets, self.ends = offsets, ends
        self.last = int(values.shape[0]) - 1

    def take(self, flat: "torch.Tensor") -> "torch.Tensor":
        """A per-pixel vector (in region order) in the sorted order."""
        return flat.index_select(0, self.order)

    def counts(self, selected: "torch.Tensor") -> tuple["torch.Tensor", "torch.Tensor", "torch.Tensor"]:
        """(inclusive cumsum of the (P,) bool selection in sorted order, per-instance cumsum
        before the instance's first pixel, per-instance count)."""
        import torch

        cumsum = torch.cumsum(selected, 0, dtype=torch.int64)
        padded = torch.cat([cumsum.new_zeros(1), cumsum])
        base = padded.index_select(0, self.offsets)
        return cumsum, base, padded.index_select(0, self.ends) - base

    def kth(self, cumsum: "torch.Tensor", base: "torch.Tensor", k: "torch.Tensor") -> "torch.Tensor":
        """The k-th (0-based; k of shape (N,) or (N, Q)) selected value of each instance, as float64;
        garbage where k is out of range (the caller masks those)."""
        import torch

        target = (base.view(-1, *([1] * (k.ndim - 1))) + k + 1).reshape(-1)
        position = torch.searchsorted(cumsum, target).clamp_(max=self.last)
        return self.values.index_select(0, position).view(k.shape).to(torch.float64)

    def median(self, cumsum: "torch.Tensor", base: "torch.Tensor", count: "torch.Tensor") -> "torch.Tensor":
        """np.median of each instance's selection (float64; NaN where it is empty)."""
        import torch

        high = self.kth(cumsum, base, count // 2)
        low = self.kth(cumsum, base, torch.clamp((count - 1) // 2, min=0))
        return torch.where(count > 0, (low + high) / 2, torch.full_like(high, float("nan")))


def compute_labels_torch(
    depth: "np.ndarray | torch.Tensor",
    kind: DepthKind,
    regions: "np.ndarray | torch.Tensor",
    masks: "MaskSet | PaddedMasks",
    clipped: np.ndarray,
    keep_overlaps: bool = False,
    device: "torch.device | str | None" = None,
) -> InstanceLabels:
    """:func:`labelgen.labels.compute_labels` on ``device`` (default: the depth tensor's device, or CPU).

    ``depth`` (H, W) float32 on the image grid, a host array (uploaded) or a tensor (moved to
    ``device`` if it is elsewhere); ``regions`` (N, 4) int x0, y0, x1, y1 inside the image;
    ``masks`` a :class:`MaskSet` whose masks (cropped to the regions) are bool arrays or bool
    tensors (on ``device`` they are used where they are), or a :class:`PaddedMasks`;
    ``clipped`` (N,) bool. Returns host arrays, equal to the numpy path's up to float rounding.
    """
    import torch

    from teachers.transfer import to_host

    dev = _device_of(depth, device)
    box = np.asarray(host_arrays([regions])[0], dtype=np.int64).reshape(-1, 4)
    n = box.shape[0]
    if n == 0:
        return _empty_labels()
    depth_t = _as_tensor(depth, dev)
    if depth_t.ndim != 2:
        raise ValueError(f"depth: expected (H, W), got {tuple(depth_t.shape)}")
    depth_t = depth_t.to(torch.float32)
    height, width = (int(s) for s in depth_t.shape)
    x0, y0, x1, y1 = box.T
    if (x0 < 0).any() or (y0 < 0).any() or (x1 > width).any() or (y1 > height).any() or (x1 < x0).any() or (y1 < y0).any():
        raise ValueError(f"regions: every x0 <= x1 <= {width} and y0 <= y1 <= {height} from 0, got {box.tolist()}")
    heights, widths = y1 - y0, x1 - x0
    areas = heights * widths
    total = int(areas.sum())
    flags = np.zeros(n, np.uint8)
    flags[np.asarray(masks.fallback, dtype=bool)] |= FLAG_SEGMENTER_FALLBACK
    flags[np.asarray(clipped, dtype=bool)] |= FLAG_CLIPPED
    if total == 0:  # every region is empty: no pixel, no valid depth
        nan = np.full(n, np.nan, np.float32)
        return InstanceLabels(nan, nan.copy(), np.zeros(n, np.int32), np.full((n, QUANTILES), np.nan, np.float32),
                              flags | FLAG_EMPTY_MASK)
    ends_host = np.cumsum(areas)
    offsets_host = ends_host - areas
    # pixel i of instance s (region order) is frame pixel base_s + i + (i // w_s) * (W - w_s)
    per_instance = np.stack([offsets_host, ends_host, widths, y0 * width + x0 - offsets_host, areas])
    offsets, ends, gwidth, gbase, gareas = _as_tensor(np.ascontiguousarray(per_instance, dtype=np.int64), dev)
    seg = torch.repeat_interleave(torch.arange(n, device=dev), gareas, output_size=total)
    index = torch.arange(total, device=dev)
    seg_width = gwidth.index_select(0, seg)
    local = index - offsets.index_select(0, seg)
    rows = torch.div(local, seg_width, rounding_mode="floor")
    lin = gbase.index_select(0, seg) + index + rows * (width - seg_width)

    mask = _flat_masks(masks, n, heights, widths, seg, rows, local - rows * seg_width, dev)
    values = depth_t.reshape(-1).index_select(0, lin)
    invalid = ~torch.isfinite(values)
    if kind is DepthKind.METRIC:
        invalid |= values <= 0
    values = values.masked_fill(invalid, float("inf"))
    ranked = _Sorted(values, seg, offsets, ends)
    del seg, index, seg_width, local, rows, values
    valid_s = ranked.values != float("inf")
    own_s = ranked.take(mask) & valid_s
    seg_s = ranked.seg

    resolved_s = own_s
    if not keep_overlaps and n > 1:
        cumsum, base, count = ranked.counts(own_s)
        medians = ranked.median(cumsum, base, count)
        nearness = medians if kind.nearer_is_larger else -medians
        key = torch.where(torch.isfinite(nearness), nearness, torch.full_like(nearness, -float("inf")))
        # numpy: lexsort((-arange(n), key)), painted in that order, the last painter wins
        descending = torch.arange(n - 1, -1, -1, device=dev)
        order = descending[torch.sort(key[descending], stable=True).indices]
        rank = torch.empty(n, dtype=torch.int32, device=dev)
        rank[order] = torch.arange(n, dtype=torch.int32, device=dev)
        pixel_rank = rank.index_select(0, seg_s).masked_fill_(~own_s, -1)
        lin_s = ranked.take(lin)
        owner = torch.full((height * width,), -1, dtype=torch.int32, device=dev)
        owner.scatter_reduce_(0, lin_s, pixel_rank, reduce="amax", include_self=True)
        resolved_s = own_s & (owner.index_select(0, lin_s) == pixel_rank)

    _, _, kept = ranked.counts(resolved_s)
    empty = kept == 0
    selected = torch.where(empty.index_select(0, seg_s), valid_s, resolved_s)
    cumsum, base, count = ranked.counts(selected)
    median = ranked.median(cumsum, base, count)
    sums = torch.zeros(n, dtype=torch.float64, device=dev)
    sums.index_add_(0, seg_s, ranked.values.to(torch.float64).masked_fill_(~selected, 0.0))
    mean = sums / count.clamp(min=1)
    label = torch.where(empty, median, mean)
    last = (count - 1).clamp(min=0)
    position = torch.from_numpy(_PROBS).to(dev)[None, :] * last.to(torch.float64)[:, None]
    low = torch.floor(position).to(torch.int64)
    high = torch.minimum(low + 1, last[:, None])
    frac = position - low
    quantiles = ranked.kth(cumsum, base, low) * (1 - frac) + ranked.kth(cumsum, base, high) * frac
    # no valid depth in the whole box: NaN label, median and quantiles
    values_block = torch.cat([label[:, None], median[:, None], quantiles], dim=1)
    values_block = values_block.masked_fill((count == 0)[:, None], float("nan"))
    block = torch.cat([kept.to(torch.float64)[:, None], values_block], dim=1)
    (host,) = to_host([block])  # the only copy back: (N, 3 + QUANTILES) float64

    kept_host = host[:, 0].astype(np.int32)
    flags[kept_host == 0] |= FLAG_EMPTY_MASK
    return InstanceLabels(
        host[:, 1].astype(np.float32),
        host[:, 2].astype(np.float32),
        kept_host,
        np.ascontiguousarray(host[:, 3:], dtype=np.float32),
        flags,
    )


def labels_disagreement(got: InstanceLabels, want: InstanceLabels, rtol: float = 1e-5) -> str | None:
    """Where ``got`` (this module's) and ``want`` (:func:`labelgen.labels.compute_labels` on the
    same inputs) differ beyond float rounding, in words; None when they agree: labels, medians
    and quantiles within ``rtol`` (NaN where the other is NaN), mask pixels and flags equal."""
    if got.depth.shape != want.depth.shape:
        return f"{got.depth.shape[0]} instances, host {want.depth.shape[0]}"
    for name in ("mask_pixels", "flags"):
        a, b = getattr(got, name), getattr(want, name)
        if not np.array_equal(a, b):
            i = int(np.flatnonzero(a != b)[0])
            return f"{name} of instance {i}: {a[i]} (host {b[i]})"
    for name in ("depth", "depth_median", "quantiles"):
        a, b = getattr(got, name), getattr(want, name)
        if not np.allclose(a, b, rtol=rtol, atol=0, equal_nan=True):
            worst = np.nanmax(np.abs(a.astype(np.float64) - b) / np.maximum(np.abs(b), 1e-30))
            return f"{name}: up to {worst:.1e} relative (allowed {rtol:g})"
    return None


# --- the other per-frame steps of the label job, on the device ---


def _linear_taps(out_len: int, in_len: int) -> tuple[np.ndarray, np.ndarray]:
    """Source indices (out_len, 2) and weights (out_len, 2) float32 of cv2.INTER_LINEAR along one
    axis: half-pixel centres, the coordinate in float64, clamped to the edge pixels."""
    scale = 1.0 / (out_len / in_len)
    position = (np.arange(out_len, dtype=np.float64) + 0.5) * scale - 0.5
    start = np.floor(position)
    frac = position - start
    start = start.astype(np.int64)
    low_edge = start < 0
    frac[low_edge], start[low_edge] = 0.0, 0
    high_edge = start >= in_len - 1
    frac[high_edge], start[high_edge] = 0.0, in_len - 1
    index = np.stack([start, np.minimum(start + 1, in_len - 1)], axis=1)
    weights = np.stack([1.0 - frac, frac], axis=1).astype(np.float32)
    return index, weights


def resize_depth_torch(depth: "torch.Tensor", width: int, height: int) -> "torch.Tensor":
    """:func:`labelgen.labels.resize_depth_to_image` on the tensor's device: (h, w) -> (height, width) float32,
    cv2's bilinear (half-pixel centres, no antialiasing), unchanged if already that size."""
    import torch

    depth = depth.to(torch.float32)
    if tuple(depth.shape) == (height, width):
        return depth
    out = depth
    if depth.shape[1] != width:
        index, weights = (torch.from_numpy(v).to(depth.device) for v in _linear_taps(width, int(depth.shape[1])))
        out = out[:, index[:, 0]] * weights[:, 0] + out[:, index[:, 1]] * weights[:, 1]
    if depth.shape[0] != height:
        index, weights = (torch.from_numpy(v).to(depth.device) for v in _linear_taps(height, int(depth.shape[0])))
        out = out[index[:, 0]] * weights[:, 0, None] + out[index[:, 1]] * weights[:, 1, None]
    return out


def norm_sample_torch(depth: "torch.Tensor", kind: DepthKind, grid: int = 64) -> np.ndarray:
    """:func:`labelgen.labels.norm_sample` of a device tensor: only the grid x grid sample comes back."""
    import torch

    from teachers.transfer import to_host

    h, w = (int(s) for s in depth.shape)
    ys = torch.from_numpy(np.linspace(0, h - 1, min(grid, h)).astype(np.int64)).to(depth.device)
    xs = torch.from_numpy(np.linspace(0, w - 1, min(grid, w)).astype(np.int64)).to(depth.device)
    (sample,) = to_host([depth.to(torch.float32)[ys][:, xs].reshape(-1)])
    return sample[valid_depth(sample, kind)].astype(np.float32)

