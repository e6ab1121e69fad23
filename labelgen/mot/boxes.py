"""The per-frame box record, and the box filters applied at ingestion."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from teachers.checks import check_array
from labelgen.errors import ConfigError

# MOT17/MOT20 gt classes (column 8).
MOT_CLASSES = {
    1: "pedestrian",
    2: "person_on_vehicle",
    3: "car",
    4: "bicycle",
    5: "motorbike",
    6: "non_mot_vehicle",
    7: "static_person",
    8: "distractor",
    9: "occluder",
    10: "occluder_on_ground",
    11: "occluder_full",
    12: "reflection",
    13: "crowd",
}


@dataclass
class Boxes:
    """N ground-truth boxes of one frame.

    ``xywh`` (N, 4) float32: left, top, width, height in image pixels (after clipping);
    ``track_id`` (N,) int32; ``cls`` (N,) int32; ``visibility`` (N,) float32 in [0, 1];
    ``clipped`` (N,) bool: the box was cut to the image.
    """

    track_id: np.ndarray
    xywh: np.ndarray
    cls: np.ndarray
    visibility: np.ndarray
    clipped: np.ndarray

    def __post_init__(self) -> None:
        dims: dict[str, int] = {}
        check_array("Boxes.track_id", self.track_id, ("N",), np.int32, dims)
        check_array("Boxes.xywh", self.xywh, ("N", 4), np.float32, dims)
        check_array("Boxes.cls", self.cls, ("N",), np.int32, dims)
        check_array("Boxes.visibility", self.visibility, ("N",), np.float32, dims)
        check_array("Boxes.clipped", self.clipped, ("N",), np.bool_, dims)

    def __len__(self) -> int:
        return int(self.xywh.shape[0])

    @classmethod
    def empty(cls) -> "Boxes":
        return cls(
            track_id=np.zeros(0, np.int32),
            xywh=np.zeros((0, 4), np.float32),
            cls=np.zeros(0, np.int32),
            visibility=np.zeros(0, np.float32),
            clipped=np.zeros(0, bool),
        )

    def regions(self, width: int, height: int) -> np.ndarray:
        """(N, 4) int32 x0, y0, x1, y1: the half-open pixel region each box covers.

        A pixel column ``c`` belongs to a box when ``floor(x) <= c < ceil(x + w)`` (same for
        rows); MOT coordinates are used as 0-based pixel coordinates, as most MOT tooling does.
        """
        return pixel_regions(self.xywh, width, height)


def pixel_regions(xywh: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 4) int32 x0, y0, x1, y1 of (N, 4) boxes, as :meth:`Boxes.regions` defines them."""
    with np.errstate(over="ignore"):  # x + w of a huge box is inf, and then clipped like any other
        x0 = np.floor(xywh[:, 0])
        y0 = np.floor(xywh[:, 1])
        x1 = np.ceil(xywh[:, 0] + xywh[:, 2])
        y1 = np.ceil(xywh[:, 1] + xywh[:, 3])
    out = np.stack([x0, y0, x1, y1], axis=1)
    out = np.clip(out, 0, np.array([width, height, width, height], dtype=np.float64))
    return out.astype(np.int32)


@dataclass(frozen=True)
class BoxFilter:
    """Which gt rows to keep, and how gt.txt is read. Defaults: drop flag 0 (ignore), keep every class,
    require the 9 MOT gt columns."""

    keep_ignored: bool = False  # keep rows whose flag (column 7) is 0
    classes: frozenset[int] | None = None  # None keeps all classes
    min_visibility: float = 0.0  # keep rows with visibility >= this
    min_size: float = 0.0  # keep rows whose clipped width and height are >= this (pixels)
    # The fewest gt.txt columns accepted (6 to 9): a 6-8 column file has its missing flag, class
    # and visibility read as 1; by default such a file is an error, not silently all flag 1, class 1.
    gt_columns: int = 9

    def __post_init__(self) -> None:
        for name in ("min_visibility", "min_size"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"box filter: {name}={value!r} must be a finite number >= 0")
        if self.min_visibility > 1:
            raise ConfigError(
                f"box filter: min_visibility={self.min_visibility!r} must be in [0, 1] (gt visibility is a fraction; "
                "above 1 no box is kept)"
            )
        if self.gt_columns not in (6, 7, 8, 9):
            raise ConfigError(f"box filter: gt_columns={self.gt_columns!r} must be 6, 7, 8 or 9")

    def describe(self) -> dict:
        out = {
            "keep_ignored": self.keep_ignored,
            "classes": sorted(self.classes) if self.classes is not None else None,
            "min_visibility": self.min_visibility,
            "min_size": self.min_size,
        }
        if self.gt_columns != 9:  # only when set, so the configuration hash of existing shards stays
            out["gt_columns"] = self.gt_columns
        return out


@dataclass
class DropCounts:
    """Rows dropped at ingestion, by reason (the summary prints these)."""

    counts: dict[str, int] = field(default_factory=dict)

    def add(self, reason: str, n: int = 1) -> None:
        if n:
            self.counts[reason] = self.counts.get(reason, 0) + int(n)

    @property
    def total(self) -> int:
        return sum(self.counts.values())
