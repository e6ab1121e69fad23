"""Depth teacher ``vertical-ramp``: a STAND-IN whose pseudo-depth depends on the image row only."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from teachers.base import DepthKind, DepthPrediction, DepthTeacher, Option, WindowInput
from teachers.errors import ConfigError


class VerticalRampDepth(DepthTeacher):
    """Pseudo-depth ``far`` at the top row falling to ``near`` at the bottom row, shaped by
    ``gamma``: ``near + (far - near) * (1 - (row + 0.5) / height) ** gamma``.

    It ignores the pixels entirely (no model, nothing learnt): a plugin example, and a cheap
    teacher to test a pipeline with, never labels to train on.
    """

    # Declarations: the registry and the engine read these from the class, before building it.
    name = "vertical-ramp"  # must equal the entry point's NAME (depth.vertical-ramp)
    description = "STAND-IN (example plugin): pseudo-depth from the image row alone, far at the top, near at the bottom"
    stand_in = True  # not a real model: labelgen warns when it labels real data
    kind = DepthKind.PSEUDO  # larger = farther, no unit
    frames_are_independent = True  # a frame's depth depends on that frame alone
    options = {
        "near": Option(float, 2.0, "pseudo-depth of the bottom row", min=0.0, min_exclusive=True, max=1000.0),
        "far": Option(float, 50.0, "pseudo-depth of the top row (> near)", min=0.0, min_exclusive=True, max=1000.0),
        "gamma": Option(float, 1.0, "shape of the ramp (1: linear in the row)", min=0.0, min_exclusive=True, max=10.0),
    }

    @classmethod
    def check_options(cls, given, require=True):
        # The base types, range-checks and defaults each option; a rule between two options goes
        # here, so that a spec is refused when it is resolved (config time), not only when built.
        config = super().check_options(given, require)
        if not config["far"] > config["near"]:
            raise ConfigError(f"teacher '{cls.name}': option far={config['far']:g} must be > near={config['near']:g}")
        return config

    def _predict(self, window: WindowInput, features: Sequence[str] = ()) -> DepthPrediction:
        # The base class's predict() has checked the window and the features (this teacher offers
        # none) and checks what is returned: one (T, H, W) float32 map per frame, of kind `kind`.
        t, height, width, _ = window.images.shape
        c = self.config
        rows = 1.0 - (np.arange(height, dtype=np.float64) + 0.5) / height
        column = (c["near"] + (c["far"] - c["near"]) * rows ** c["gamma"]).astype(np.float32)
        depth = np.broadcast_to(column[None, :, None], (t, height, width)).copy()
        return DepthPrediction(depth, self.kind)
