"""Stand-in segmenter ``file``: precomputed instance maps (also how mask annotations are used)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from labelgen.errors import DataError
from teachers.base import MaskSet, Option, SegmentRequest, Segmenter


class FileSegmenter(Segmenter):
    """Instance maps at ``<sequence>/<dir>/<image stem>.png``: 16-bit, pixel value = track id, 0 = none."""

    name = "file"
    description = "STAND-IN: precomputed 16-bit instance maps (value = track id) from <sequence>/<dir>/"
    stand_in = True
    options = {"dir": Option(str, "masks", "folder inside each sequence holding <image stem>.png")}

    def segment(self, request: SegmentRequest) -> MaskSet:
        path = Path(request.sequence_dir) / self.config["dir"] / f"{Path(request.image_path).stem}.png"
        if not path.is_file():
            raise DataError(f"missing instance map for {Path(request.image_path).name}", path)
        ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if ids is None:
            raise DataError("cannot decode instance map PNG", path)
        if ids.ndim != 2 or ids.dtype not in (np.uint16, np.uint8):
            raise DataError(f"instance map must be single-channel 8/16-bit, got {ids.dtype} {ids.shape}", path)
        h, w = request.image.shape[:2]
        if ids.shape != (h, w):
            raise DataError(f"instance map is {ids.shape[1]}x{ids.shape[0]}, image is {w}x{h}", path)
        masks = []
        for i in range(len(request)):
            x0, y0, x1, y1 = request.region_of(i)
            masks.append(ids[y0:y1, x0:x1] == int(request.track_ids[i]))
        return MaskSet.empty_flags(masks)
