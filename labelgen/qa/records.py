"""What one shard's QA is reduced to: the bounds that keep it small, the outlier criteria, and
the two records (:class:`SequenceQA`, :class:`ShardValues`).

Below both :mod:`labelgen.qa.analysis` (which fills the records) and :mod:`labelgen.qa.metrics`
(which names the metrics and re-exports all of this), so neither imports the other's importer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

TOP_K = 20  # outliers kept per criterion (per sequence and per dataset)
WORST_TRACKS = 5  # track series kept for the "worst tracks over time" plot
WORST_FRAMES = 20  # weakest geometry frames listed per sequence
MIN_TRACK_STEPS = 3  # a track needs this many steps to be ranked by its mean change
MIN_GEOMETRY_INSTANCES = 3  # a frame needs this many usable labels for a rank correlation
GEOMETRY_WEAK = 0.5  # a sequence whose median per-frame correlation is below this is listed as weak
RATIO_FLOOR = 1e-3  # denominators of the ratio metrics are at least this (normalised units)
FEATURE_FRAMES = 8  # frames per shard whose feature maps are read

#: Outlier criteria: name -> (title, what the value is, larger-is-worse)
CRITERIA: dict[str, tuple[str, str, bool]] = {
    "temporal_step": ("largest frame-to-frame change", "|delta depth_norm| from the track's previous frame", True),
    "boundary_jump": ("largest change across a window boundary", "|delta depth_norm| across the boundary", True),
    "clip_spread": ("largest spread across clips (deptr-mot)", "max - min clip target / norm range", True),
    "geometry": ("most out of place in 'lower is nearer'", "|rank of bottom - rank of nearness| / (n - 1) in its frame", True),
    "mask_fill": ("smallest mask for its box", "mask pixels / box area", False),
    "mean_median_gap": ("largest mean-median gap over the mask", "|depth - depth_median| / norm range", True),
    "empty_mask": ("largest boxes with an empty mask", "box area in pixels", True),
}


def track_key(record: dict) -> tuple:
    """The outlier galleries keep one record per track: (shard, sequence, track)."""
    return record.get("shard"), record.get("sequence"), record.get("track")


@dataclass
class ShardValues:
    """Per-instance arrays of one shard for the dataset aggregate (dropped after it)."""

    steps: np.ndarray  # |delta depth_norm| of every step
    step_offset: np.ndarray  # the step's position in its window region (0 = across a boundary; -1: no windows)
    track_means: np.ndarray  # per-track mean change (tracks with >= MIN_TRACK_STEPS steps)
    corr: np.ndarray  # per-frame rank correlations
    fill: np.ndarray  # mask fill of non-empty instances
    fill_class: np.ndarray  # their class
    gap: np.ndarray  # mean-median gaps
    spread: np.ndarray  # deptr-mot clip spreads


@dataclass
class SequenceQA:
    """Everything the report says about one shard (scalars and bounded lists)."""

    path: str
    sequence: str
    dataset: str
    profile: str
    clips: bool  # the shard holds training clips (the clip part of the layout: deptr-mot's)
    depth_kind: str
    teachers: dict[str, dict]  # role -> {name, stand_in, options}
    source: str
    image_size: tuple[int, int]
    frames: int
    instances: int
    tracks: int
    counts: dict[str, int]  # instance counts by flag, flagged and no_depth, for pooling
    sums: dict[str, float]  # sums and counts of the pooled means (and of constant_track_rate)
    metrics: dict[str, float | None]
    per_class: dict[int, dict[str, Any]]
    worst_tracks: list[dict]  # {track, steps, mean_change, max_change, frames, depth_norm}
    worst_frames: list[dict]  # {frame, corr, instances}
    windows: dict | None  # {starts (frame numbers), scale, shift, boundaries} or None
    features: list[dict]
    outliers: dict[str, list[dict]]
    notes: list[str] = field(default_factory=list)
    health: dict[str, Any] = field(default_factory=dict)  # labelgen.health.LabelHealth.as_dict()
    problems: list[str] = field(default_factory=list)  # LabelHealth.problems(): degenerate findings, with their cause

    @property
    def stand_ins(self) -> list[str]:
        return [role for role, t in self.teachers.items() if t.get("stand_in")]
