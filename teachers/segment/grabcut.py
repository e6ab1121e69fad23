"""Stand-in segmenter ``grabcut``: OpenCV GrabCut initialised from each box."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from teachers.base import MaskSet, Option, SegmentRequest, Segmenter, place
from teachers.segment.simple import ellipse_mask

# The smallest crop cap accepted: a smaller one leaves GrabCut a handful of pixels per box, no
# colour model to speak of. (A thin box whose crop would shrink to nothing gets the ellipse, flagged.)
MIN_SIDE = 16


class GrabCutSegmenter(Segmenter):
    """GrabCut on a crop around each box (margin ``margin`` x box size), downscaled so that its
    long side is at most ``max_side`` pixels. A mask under ``min_fraction`` of the box counts
    as collapsed: the ellipse is used instead and the instance is flagged.

    Scale matters: GrabCut's smoothness term outweighs its colour term on small crops, which then
    collapse to background. On MOT17-mini (88 pedestrians, many ~30 x 100 px) a 160 px cap
    flagged 81 boxes, no cap 69; upscaling every crop to 320 px flagged 50 but blurred the
    synthetic demo's sharp edges (its MAE rose from 0.57 m to 0.83 m), so crops are only ever
    shrunk. Crowded real scenes stay hard for GrabCut: the fallback flag says where it gave up.

    The boxes of the frames of one call (``segment_many``: a window's) are cut in ``threads``
    threads (OpenCV releases the GIL; each box seeds its own thread's RNG, so the masks do not
    depend on the number of threads or the order).
    """

    name = "grabcut"
    description = "STAND-IN: OpenCV GrabCut from the box, ellipse fallback when the mask collapses"
    stand_in = True
    options = {
        "iterations": Option(int, 3, "GrabCut iterations per box", min=1),
        "margin": Option(float, 0.25, "context around the box, as a fraction of its size", min=0.0),
        "max_side": Option(int, 400, "downscale each crop so its long side is at most this (pixels)", min=MIN_SIDE),
        "min_fraction": Option(float, 0.15, "below this fraction of the box the mask has collapsed", min=0.0, max=1.0),
        "threads": Option(int, 2, "boxes cut side by side", min=1, affects_labels=False),
    }

    def _one(self, image: np.ndarray, region: tuple[int, int, int, int], box: np.ndarray) -> tuple[np.ndarray, bool]:
        x0, y0, x1, y1 = region
        bw, bh = x1 - x0, y1 - y0
        if bw < 3 or bh < 3:
            return ellipse_mask(region, box), True
        c = self.config
        h, w = image.shape[:2]
        mx, my = int(round(bw * c["margin"])), int(round(bh * c["margin"]))
        cx0, cy0, cx1, cy1 = max(0, x0 - mx), max(0, y0 - my), min(w, x1 + mx), min(h, y1 + my)
        crop = image[cy0:cy1, cx0:cx1]
        factor = min(1.0, c["max_side"] / max(crop.shape[:2]))
        if factor < 1 and min(round(crop.shape[0] * factor), round(crop.shape[1] * factor)) < 1:
            return ellipse_mask(region, box), True  # a thin box's crop would shrink to nothing
        small = cv2.resize(crop, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA) if factor < 1 else crop
        sh, sw = small.shape[:2]
        rx0, ry0 = int((x0 - cx0) * factor), int((y0 - cy0) * factor)
        rx1, ry1 = min(sw, int(np.ceil((x1 - cx0) * factor))), min(sh, int(np.ceil((y1 - cy0) * factor)))
        rect = (rx0, ry0, max(1, rx1 - rx0), max(1, ry1 - ry0))
        mask = np.zeros((sh, sw), np.uint8)
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        cv2.setRNGSeed(0)  # GrabCut's k-means init draws from OpenCV's RNG: same crop, same mask, in any order
        try:
            cv2.grabCut(np.ascontiguousarray(small[:, :, ::-1]), mask, rect, bgd, fgd, c["iterations"], cv2.GC_INIT_WITH_RECT)
        except cv2.error:
            return ellipse_mask(region, box), True
        fg = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.uint8)
        fg = cv2.resize(fg, (cx1 - cx0, cy1 - cy0), interpolation=cv2.INTER_NEAREST)
        out = fg[y0 - cy0 : y1 - cy0, x0 - cx0 : x1 - cx0].astype(bool)
        if out.sum() < c["min_fraction"] * bw * bh:
            return ellipse_mask(region, box), True
        return out, False

    def _segment(self, request: SegmentRequest) -> MaskSet:
        return self._segment_many([request])[0]

    def _segment_many(self, requests: list[SegmentRequest]) -> list[MaskSet]:
        jobs = [(request, i) for request in requests for i in range(len(request))]
        threads = min(int(self.config["threads"]), len(jobs))
        if threads > 1:
            # a pool per call: starting threads costs microseconds, and none outlives the call
            with ThreadPoolExecutor(threads, thread_name_prefix="grabcut") as pool:
                results = list(pool.map(lambda job: self._box(*job), jobs))
        else:
            results = [self._box(*job) for job in jobs]
        out, start = [], 0
        for request in requests:
            done = results[start : start + len(request)]
            start += len(request)
            out.append(MaskSet([mask for mask, _ in done], np.array([fell for _, fell in done], dtype=bool)))
        return out

    def _box(self, request: SegmentRequest, i: int) -> tuple[np.ndarray, bool]:
        """Box ``i``'s mask over its region, and whether it fell back to the ellipse."""
        own = request.box_region(i)  # GrabCut's rectangle is the box, whatever region is asked for
        mask, fell_back = self._one(request.image, own, request.boxes[i])
        return place(mask, own, request.region_of(i)), fell_back
