"""Stand-in depth teacher ``groundplane``: geometric pseudo-depth of a flat ground seen by a level camera."""

from __future__ import annotations

import numpy as np

from teachers.base import DepthKind, DepthPrediction, DepthTeacher, Option, WindowInput


class GroundPlaneDepth(DepthTeacher):
    """Row-only pseudo-depth: a pinhole camera at height ``camera_height`` looking level at flat
    ground, focal length ``focal`` x image width. Row v below the horizon row gets depth
    ``f * camera_height / (v - horizon)``; rows at or above the horizon get ``max_depth``.
    Ignores the image content entirely: deterministic and free, but no instance detail.
    """

    name = "groundplane"
    description = "STAND-IN: flat-ground camera model, depth grows toward the horizon row (kind pseudo)"
    stand_in = True
    frames_are_independent = True
    kind = DepthKind.PSEUDO
    options = {
        "horizon": Option(float, 0.4, "horizon row as a fraction of the image height", min=0.0, max=1.0, max_exclusive=True),
        "camera_height": Option(float, 1.6, "camera height above the ground (pseudo-metres)", min=0.0, min_exclusive=True),
        "focal": Option(float, 1.0, "focal length as a fraction of the image width", min=0.0, min_exclusive=True),
        "max_depth": Option(float, 80.0, "depth at and above the horizon", min=0.0, min_exclusive=True),
    }

    def __init__(self, device: str = "cpu", **options) -> None:
        super().__init__(device, **options)
        self._cache: dict[tuple[int, int], np.ndarray] = {}

    def depth_map(self, width: int, height: int) -> np.ndarray:
        """(height, width) float32 pseudo-depth."""
        key = (width, height)
        if key not in self._cache:
            c = self.config
            horizon = c["horizon"] * height
            rows = np.arange(height, dtype=np.float64) + 0.5
            below = rows - horizon
            with np.errstate(divide="ignore"):
                depth = np.where(below > 0, c["focal"] * width * c["camera_height"] / below, np.inf)
            column = np.minimum(depth, c["max_depth"]).astype(np.float32)
            self._cache[key] = np.repeat(column[:, None], width, axis=1)
        return self._cache[key]

    def _predict(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        t, h, w, _ = window.images.shape
        return DepthPrediction(np.repeat(self.depth_map(w, h)[None], t, axis=0), self.kind)
