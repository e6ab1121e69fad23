"""The label QA metrics: their definitions (:data:`METRICS`, the one place that names them), and
:func:`analyse_shard`, the pass over one shard that computes them (:mod:`labelgen.qa.analysis`).

Every metric is computed per sequence (one shard) and per dataset (the shards sharing a
``dataset`` attribute), from the instance tables only (and a bounded sample of feature maps).
A shard is read, reduced to a :class:`SequenceQA` (scalars and bounded lists: at most
``TOP_K`` outliers per criterion, ``WORST_TRACKS`` track series, ``WORST_FRAMES`` frames) plus
the per-instance arrays of a :class:`ShardValues`, which the dataset aggregate
(:mod:`labelgen.qa.aggregate`) folds into fixed histograms and bounded reservoirs and drops.
Those records, the bounds and the outlier :data:`CRITERIA` live in :mod:`labelgen.qa.records`
(below the analysis, which fills them) and are importable from here.

Conventions: ``depth_norm`` is the shard's normalised label (0 = near, 1 = far for every depth
kind, clipped to [0, 1]: the paper's eta, what a trainer sees). A label is *usable* when it is
finite and, in a deptr-mot shard, not the placeholder 0 of an empty mask
(:func:`labelgen.health.usable_labels`). A *step* is one track's change between two consecutive
frame rows where both labels are usable. "Degenerate" (the health section, the default gates)
is defined once, in :mod:`labelgen.health`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from labelgen import health
from labelgen.labels import FLAGGED_MEANING
from labelgen.qa.analysis import analyse, window_regions
from labelgen.qa.records import (
    CRITERIA, FEATURE_FRAMES, GEOMETRY_WEAK, MIN_GEOMETRY_INSTANCES, MIN_TRACK_STEPS, RATIO_FLOOR, TOP_K, WORST_FRAMES,
    WORST_TRACKS, SequenceQA, ShardValues, track_key,
)
from labelgen.shard.reader import open_shard

__all__ = [
    "CRITERIA", "FEATURE_FRAMES", "GEOMETRY_WEAK", "METRICS", "MIN_GEOMETRY_INSTANCES", "MIN_TRACK_STEPS", "RATIO_FLOOR",
    "TOP_K", "WORST_FRAMES", "WORST_TRACKS", "Metric", "SequenceQA", "ShardValues", "analyse_shard", "track_key",
    "window_regions",
]


@dataclass(frozen=True)
class Metric:
    """One metric usable in ``--fail-on``: ``name`` is what a rule names."""

    name: str
    section: str  # coverage, health, temporal, seams, geometry, mask, features
    description: str
    how: str
    fmt: str = ".3g"
    dataset: str = "pooled"  # how the dataset value is formed: pooled over its instances, or sum / max / min of its sequences
    label: str = ""  # short column header in the report

    @property
    def short(self) -> str:
        return self.label or self.name.replace("_", " ")

    def format(self, value: float | None) -> str:
        if value is None:
            return "n/a"
        if self.fmt == "%":
            return f"{100 * value:.1f}%"
        if self.fmt == "d":
            return f"{int(round(value)):,}"
        return format(value, self.fmt)


_M = Metric
#: name -> Metric: every number a ``--fail-on`` rule can test, with what it means and how it is computed.
METRICS: dict[str, Metric] = {
    m.name: m
    for m in (
        _M("frames", "coverage", "frames in the shard", "rows of frames/", "d", "sum"),
        _M("instances", "coverage", "instances (labelled boxes)", "rows of instances/", "d", "sum"),
        _M("instances_per_frame", "coverage", "instances per frame", "instances / frames", ".2f", label="per frame"),
        _M("empty_mask_rate", "coverage", "share of instances whose mask was empty",
           "flag bit 0 (default: the label is the box median; deptr-mot: the label is 0)", "%", label="empty mask"),
        _M("fallback_rate", "coverage", "share of instances where the segmenter used its fallback",
           "flag bit 1 (e.g. GrabCut collapsed to the ellipse)", "%", label="fallback"),
        _M("clipped_rate", "coverage", "share of boxes clipped to the image", "flag bit 2", "%", label="clipped"),
        _M("flagged_rate", "coverage", f"share of instances flagged: {FLAGGED_MEANING}",
           "flag bit 0 or 1 (labelgen.labels.FLAGGED, what `labelgen run` counts as flagged); clipped boxes are "
           "counted apart in clipped_rate", "%", label="flagged"),
        _M("no_depth_rate", "coverage", "share of instances without a usable label",
           "depth is NaN (no valid depth in the box), or in deptr-mot the placeholder 0 of an empty mask "
           "(a default gate fails a sequence where none is usable)", "%", label="no depth"),
        _M("stand_in_teachers", "coverage", "teachers marked as CPU stand-ins",
           "count of roles in the `teachers` attribute with stand_in: true (dataset: the largest)", "d", "max", label="stand-ins"),
        _M("teacher_depth_range", "health", "range of the teacher's depth (0: constant, e.g. all zeros)",
           "teacher_depth_max - teacher_depth_min shard attributes: the largest and smallest finite teacher depth of the "
           "normalisation sample, before widening (null in shards of earlier builds, or when no depth was finite); "
           "dataset: the smallest", ".4g", "min", label="teacher range"),
        _M("label_spread", "health", "relative spread of the labels (0: every label equal)",
           f"(p95 - p5) / max(|median|, {health.TINY:g}) of the usable labels, in the teacher's units "
           f"(null below {health.MIN_LABELS} usable labels); dataset: the smallest", ".3g", "min", label="spread"),
        _M("saturated_rate", "health", "share of labels at one extreme value (a clamp)",
           f"usable labels equal (to {health.SAME_RTOL:g} relative) to the largest usable label, or to the smallest, "
           "whichever holds more, counted when at least 2 do (e.g. groundplane's max_depth); dataset: the largest",
           "%", "max", label="saturated"),
        _M("constant_track_rate", "health", "share of tracks whose label never changes",
           f"tracks with >= {health.MIN_TRACK_LABELS} usable labels that span at most {health.SAME_RTOL:g} of their "
           "magnitude, over those tracks (dataset: pooled over its tracks; null when no track has that many)", "%",
           label="constant tracks"),
        _M("temporal_change_mean", "temporal", "mean frame-to-frame change of a track's normalised label",
           "mean |depth_norm[t] - depth_norm[t-1]| over all steps (same track, consecutive frame rows)", ".4f", label="mean change"),
        _M("temporal_change_p95", "temporal", "95th percentile of the frame-to-frame change",
           "95th percentile of |delta depth_norm| over all steps", ".4f", label="p95 change"),
        _M("track_change_max", "temporal", "mean change of the jitteriest track",
           f"largest per-track mean |delta depth_norm| (tracks with >= {MIN_TRACK_STEPS} steps)", ".4f", "max", label="worst track"),
        _M("track_change_ratio", "temporal", "how much the jitteriest track stands out",
           f"track_change_max / median per-track mean |delta depth_norm| (denominator >= {RATIO_FLOOR:g})", ".2f", label="worst / median track"),
        _M("boundary_jump_mean", "seams", "mean change across window boundaries",
           "mean |delta depth_norm| over steps from the last frame of one window's region to the first of the next "
           "(default profile; windows rebuilt from window, stride and the stored window count)", ".4f", label="boundary mean"),
        _M("boundary_jump_p95", "seams", "95th percentile of the change across window boundaries",
           "95th percentile of |delta depth_norm| over the boundary steps", ".4f", label="boundary p95"),
        _M("boundary_jump_ratio", "seams", "seam artefact: boundary change vs within-window change",
           f"boundary_jump_mean / mean |delta depth_norm| of the other steps (denominator >= {RATIO_FLOOR:g}); "
           "about 1 without seams", ".2f", label="boundary / within"),
        _M("window_scale_min", "seams", "smallest stored per-window scale",
           "min of the window_scale attribute (<= 0: a window was flipped when stitched)", ".3g", "min", label="min window scale"),
        _M("clip_spread_p95", "seams", "deptr-mot: spread of a box's targets across the clips that hold it",
           "95th percentile over instances in >= 2 clips of (max - min) clip target at the first trainer input, "
           "in units of the normalisation range; empty masks left out", ".4f", label="clip spread p95"),
        _M("geometry_corr_median", "geometry", "'lower in the image is nearer' (ground-level scenes)",
           f"median over frames (>= {MIN_GEOMETRY_INSTANCES} usable labels) of the Spearman rank correlation between "
           "box bottom y + h and nearness (-depth; +disparity for relative_disparity); +1 = perfectly consistent", ".3f", label="median corr"),
        _M("geometry_negative_rate", "geometry", "share of frames where lower boxes are farther",
           "frames with a negative rank correlation / frames with one", "%", label="frames < 0"),
        _M("mask_fill_median", "mask", "median mask pixels / box area",
           "mask_pixels / pixel area of the box (default: its pixel region; deptr-mot: the box scaled to the first "
           "trainer input, where full-frame masks may exceed it), non-empty masks", ".3f", label="fill median"),
        _M("mask_fill_p05", "mask", "5th percentile of mask pixels / box area (collapsed masks)",
           "5th percentile of the same ratio", ".3f", label="fill p05"),
        _M("mean_median_gap_p95", "mask", "95th percentile of |mean - median| of the depth over the mask",
           "|depth - depth_median| / (depth_norm_high - depth_norm_low), non-empty masks; large where the mask holds "
           "two depths (background or an occluder leaked in)", ".4f", label="mean-median gap p95"),
        _M("feature_nonfinite", "features", "NaN or Inf values in the sampled feature maps",
           f"count over up to {FEATURE_FRAMES} evenly spaced frames per shard, every stored layer", "d", "sum", label="NaN/Inf"),
    )
}


def analyse_shard(path: str | Path, feature_frames: int = FEATURE_FRAMES) -> tuple[SequenceQA, ShardValues]:
    """Read one shard's instance tables (and a sample of its feature maps) and compute its QA."""
    with open_shard(path) as shard:
        return analyse(shard, feature_frames)
