"""Stand-in depth teacher ``file``: precomputed per-frame depth maps read from disk."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from labelgen.errors import DataError, ConfigError
from teachers.base import DepthKind, DepthPrediction, DepthTeacher, Option, WindowInput


class FileDepth(DepthTeacher):
    """Depth maps at ``<sequence>/<dir>/<image stem>.npy`` (float32) or ``.png`` (16-bit).

    Stored values are multiplied by ``scale`` (default 0.001: millimetre PNGs to metres; use
    ``scale=1`` for ``.npy`` files already in metres).
    """

    name = "file"
    description = "STAND-IN: precomputed depth maps (sensor depth or cached teacher output) from <sequence>/<dir>/"
    stand_in = True
    frames_are_independent = True
    options = {
        "dir": Option(str, "depth", "folder inside each sequence holding <image stem>.npy or .png"),
        "scale": Option(float, 0.001, "multiplier applied to stored values (0.001: mm PNG -> m)"),
        "kind": Option(str, "metric", "what the values mean", choices=tuple(k.value for k in DepthKind)),
    }

    def __init__(self, device: str = "cpu", **options) -> None:
        super().__init__(device, **options)
        self.kind = DepthKind(options["kind"])
        self.dir = options["dir"]
        self.scale = float(options["scale"])

    def _read(self, sequence_dir: Path, image_path: Path) -> np.ndarray:
        folder = Path(sequence_dir) / self.dir
        npy, png = folder / f"{image_path.stem}.npy", folder / f"{image_path.stem}.png"
        if npy.is_file():
            try:
                depth = np.load(npy)
            except (OSError, ValueError) as exc:
                raise DataError(f"cannot read depth map: {exc}", npy) from None
        elif png.is_file():
            depth = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
            if depth is None:
                raise DataError("cannot decode depth PNG", png)
            if depth.dtype != np.uint16 or depth.ndim != 2:
                raise DataError(f"depth PNG must be single-channel 16-bit, got {depth.dtype} {depth.shape}", png)
        else:
            raise DataError(f"missing depth map for {image_path.name} (looked for .npy and .png)", npy.with_suffix(""))
        if depth.ndim != 2:
            raise DataError(f"depth map must be 2-D (h, w), got shape {depth.shape}", npy)
        return depth.astype(np.float32) * np.float32(self.scale)

    def predict(self, window: WindowInput, features: Sequence[str] = ()) -> DepthPrediction:
        if features:
            raise ConfigError(f"depth teacher 'file' offers no features (asked for {', '.join(features)})")
        maps = [self._read(window.sequence_dir, Path(p)) for p in window.image_paths]
        shapes = {m.shape for m in maps}
        if len(shapes) > 1:
            raise DataError(f"depth maps of one sequence differ in size: {sorted(shapes)}", window.sequence_dir / self.dir)
        return DepthPrediction(np.stack(maps), self.kind)
