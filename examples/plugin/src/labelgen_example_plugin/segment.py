"""Segmenter ``centre-box``: a STAND-IN mask, the centred part of each box."""

from __future__ import annotations

import numpy as np

from teachers.base import MaskSet, Option, SegmentRequest, Segmenter, place


class CentreBoxSegmenter(Segmenter):
    """The centred ``fraction`` of each box's width and height (at least one pixel): drops the
    box's border, where the background usually is. Box geometry only, no model."""

    name = "centre-box"  # must equal the entry point's NAME (segmenter.centre-box)
    description = "STAND-IN (example plugin): the centred part of each box as its mask"
    stand_in = True
    options = {
        "fraction": Option(float, 0.6, "kept share of the box's width and height", min=0.0, min_exclusive=True, max=1.0),
    }

    def _segment(self, request: SegmentRequest) -> MaskSet:
        # One boolean mask per box, on that box's region (request.region_of(i)); the base class's
        # segment() checks the shapes.
        keep = self.config["fraction"]
        masks = []
        for i in range(len(request)):
            own = x0, y0, x1, y1 = request.box_region(i)
            mask = np.zeros((y1 - y0, x1 - x0), bool)
            if mask.size:
                h, w = mask.shape
                kh, kw = max(1, round(h * keep)), max(1, round(w * keep))
                top, left = (h - kh) // 2, (w - kw) // 2
                mask[top : top + kh, left : left + kw] = True
            masks.append(place(mask, own, request.region_of(i)))
        return MaskSet.empty_flags(masks)
