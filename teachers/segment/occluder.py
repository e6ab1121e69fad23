"""Stand-in segmenter ``occluder``: cheap depth-aware masks (needs a depth teacher's map)."""

from __future__ import annotations

import numpy as np

from teachers.base import DepthKind, MaskSet, Option, SegmentRequest, Segmenter
from teachers.segment.simple import ellipse_mask


def _robust_mode(values: np.ndarray, bins: int = 32) -> float:
    """The centre of the fullest histogram bin between the 5th and 95th percentiles."""
    lo, hi = np.percentile(values, [5, 95])
    if not hi > lo:
        return float(np.median(values))
    counts, edges = np.histogram(values, bins=bins, range=(lo, hi))
    k = int(np.argmax(counts))
    return float((edges[k] + edges[k + 1]) / 2)


class OccluderSegmenter(Segmenter):
    """For each box: take the robust depth mode of its central ellipse as the instance's depth,
    keep box pixels within ``tolerance`` (relative) of it, and drop pixels that a nearer box
    claims (inside that box and near that box's own mode). No appearance model at all.
    """

    name = "occluder"
    description = "STAND-IN: depth-aware masks: keep pixels near the box's depth mode, drop pixels nearer boxes claim"
    stand_in = True
    uses_depth = True
    options = {
        "tolerance": Option(
            float, 0.15, "keep pixels within this relative distance of the box's depth mode", min=0.0, min_exclusive=True
        ),
        "core": Option(
            float, 0.5, "size of the central ellipse used for the mode, as a fraction of the box",
            min=0.0, max=1.0, min_exclusive=True,
        ),
    }

    def _segment(self, request: SegmentRequest) -> MaskSet:
        # request.depth is set: Segmenter.segment refuses a request without it (uses_depth)
        depth, kind, tol = request.depth, request.depth_kind, self.config["tolerance"]
        n = len(request)
        regions = [request.region_of(i) for i in range(n)]
        crops, modes, near = [], np.zeros(n), []
        for i in range(n):
            x0, y0, x1, y1 = regions[i]
            crop = depth[y0:y1, x0:x1]
            bx, by, bw, bh = (float(v) for v in request.boxes[i])
            k = self.config["core"]
            core_box = np.array([bx + bw * (1 - k) / 2, by + bh * (1 - k) / 2, bw * k, bh * k])
            core = ellipse_mask((x0, y0, x1, y1), core_box) & np.isfinite(crop)
            values = crop[core] if core.any() else crop[np.isfinite(crop)]
            modes[i] = _robust_mode(values) if values.size else np.nan
            band = tol * max(abs(modes[i]), 1e-6)
            near.append(np.abs(crop - modes[i]) <= band)
            crops.append(crop)
        nearness = modes if kind is DepthKind.RELATIVE_DISPARITY else -modes
        masks = []
        for i in range(n):
            mask = near[i].copy()
            x0, y0, x1, y1 = regions[i]
            for j in np.flatnonzero(nearness > nearness[i]):
                a0, b0, a1, b1 = regions[j]
                ix0, iy0, ix1, iy1 = max(x0, a0), max(y0, b0), min(x1, a1), min(y1, b1)
                if ix0 >= ix1 or iy0 >= iy1:
                    continue
                claimed = near[j][iy0 - b0 : iy1 - b0, ix0 - a0 : ix1 - a0]
                mask[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0] &= ~claimed
            masks.append(mask)
        return MaskSet.empty_flags(masks)
