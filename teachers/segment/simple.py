"""Stand-in segmenters ``box`` and ``ellipse``: masks from the box geometry alone."""

from __future__ import annotations

import numpy as np

from teachers.base import MaskSet, SegmentRequest, Segmenter, place


def ellipse_mask(region: tuple[int, int, int, int], box: np.ndarray) -> np.ndarray:
    """Pixels of ``region`` whose centres lie inside the ellipse inscribed in ``box`` (x, y, w, h)."""
    x0, y0, x1, y1 = region
    bx, by, bw, bh = (float(v) for v in box)
    cx, cy, rx, ry = bx + bw / 2, by + bh / 2, max(bw / 2, 1e-6), max(bh / 2, 1e-6)
    xs = (np.arange(x0, x1) + 0.5 - cx) / rx
    ys = (np.arange(y0, y1) + 0.5 - cy) / ry
    return ys[:, None] ** 2 + xs[None, :] ** 2 <= 1.0


class BoxSegmenter(Segmenter):
    """The whole box: reproduces box-averaged depth, the baseline the paper argues against."""

    name = "box"
    description = "STAND-IN: the whole box as the mask (box-averaged depth baseline)"
    stand_in = True

    def _segment(self, request: SegmentRequest) -> MaskSet:
        masks = []
        for i in range(len(request)):
            x0, y0, x1, y1 = own = request.box_region(i)
            masks.append(place(np.ones((y1 - y0, x1 - x0), bool), own, request.region_of(i)))
        return MaskSet.empty_flags(masks)


class EllipseSegmenter(Segmenter):
    """The ellipse inscribed in the box: drops the corners, where background lives."""

    name = "ellipse"
    description = "STAND-IN: the ellipse inscribed in the box"
    stand_in = True

    def _segment(self, request: SegmentRequest) -> MaskSet:
        return MaskSet.empty_flags(
            [ellipse_mask(request.region_of(i), request.boxes[i]) for i in range(len(request))]
        )
