"""The label QA metrics: their definitions (:data:`METRICS`, the one place that names them) and
the pass over one shard that computes them.

Every metric is computed per sequence (one shard) and per dataset (the shards sharing a
``dataset`` attribute), from the instance tables only (and a bounded sample of feature maps).
A shard is read, reduced to a :class:`SequenceQA` (scalars and bounded lists: at most
``TOP_K`` outliers per criterion, ``WORST_TRACKS`` track series, ``WORST_FRAMES`` frames) plus
the per-instance arrays of a :class:`ShardValues`, which the dataset aggregate
(:mod:`labelgen.qa.aggregate`) folds into fixed histograms and bounded reservoirs and drops.

Conventions: ``depth_norm`` is the shard's normalised label (0 = near, 1 = far for every depth
kind, clipped to [0, 1]: the paper's eta, what a trainer sees). A label is *usable* when it is
finite and, in a deptr-mot shard, not the placeholder 0 of an empty mask
(:func:`labelgen.health.usable_labels`). A *step* is one track's change between two consecutive
frame rows where both labels are usable. "Degenerate" (the health section, the default gates)
is defined once, in :mod:`labelgen.health`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labelgen import health
from labelgen.errors import ShardError
from labelgen.labels import FLAG_EMPTY_MASK, FLAG_NAMES, FLAGGED_MEANING, count_flagged
from labelgen.mot.boxes import pixel_regions
from labelgen.qa.stats import TopK, average_ranks, first_per_group, json_float, pearson
from labelgen.shard.reader import Shard, decode_feature, open_shard, shard_image_size

TOP_K = 20  # outliers kept per criterion (per sequence and per dataset)
WORST_TRACKS = 5  # track series kept for the "worst tracks over time" plot
WORST_FRAMES = 20  # weakest geometry frames listed per sequence
MIN_TRACK_STEPS = 3  # a track needs this many steps to be ranked by its mean change
MIN_GEOMETRY_INSTANCES = 3  # a frame needs this many usable labels for a rank correlation
GEOMETRY_WEAK = 0.5  # a sequence whose median per-frame correlation is below this is listed as weak
RATIO_FLOOR = 1e-3  # denominators of the ratio metrics are at least this (normalised units)
FEATURE_FRAMES = 8  # frames per shard whose feature maps are read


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


# -- one shard -------------------------------------------------------------------------------------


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


def _teachers(shard: Shard) -> dict[str, dict]:
    raw = shard.attrs.get("teachers")
    if isinstance(raw, str):  # a JSON string that did not parse as a dict
        try:
            raw = json.loads(raw)
        except ValueError:
            raw = {}
    if not isinstance(raw, dict):
        return {}
    out = {}
    for role, t in raw.items():
        if isinstance(t, dict):
            out[str(role)] = {"name": str(t.get("name", "?")), "stand_in": bool(t.get("stand_in", False)),
                              "options": t.get("options", {}) if isinstance(t.get("options"), dict) else {}}
    return out


def window_regions(num_frames: int, window: int, stride: int, count: int) -> list[int] | None:
    """Start rows of the ``count`` stored windows over ``num_frames`` frames (each window's region
    runs to the next one's start), rebuilt as labelgen.windows plans them, or None."""
    from labelgen.errors import ConfigError
    from labelgen.windows import plan_label_windows

    for policy in ("cover", "pad"):
        try:
            planned = plan_label_windows(num_frames, window, stride, policy)
        except (ConfigError, ValueError):
            return None
        if len(planned) == count:
            return [w.start for w in planned]
    return None


def _record(shard: Shard, seq: str, dataset: str, source: str, inst, frame_rows: np.ndarray, image_names: np.ndarray,
            i: int, value: float, norm: np.ndarray, detail: str = "") -> dict:
    box = [float(v) for v in inst["box"][i]]
    return {
        "value": json_float(value), "sequence": seq, "dataset": dataset, "frame": int(inst["frame"][i]),
        "track": int(inst["track_id"][i]), "class": int(inst["class"][i]), "box": box,
        "depth": json_float(inst["depth"][i]), "depth_norm": json_float(norm[i]), "flags": int(inst["flags"][i]),
        "detail": detail, "shard": str(shard.path), "source": source, "image": str(image_names[frame_rows[i]]),
    }


def analyse_shard(path: str | Path, feature_frames: int = FEATURE_FRAMES) -> tuple[SequenceQA, ShardValues]:
    """Read one shard's instance tables (and a sample of its feature maps) and compute its QA."""
    with open_shard(path) as shard:
        return _analyse(shard, feature_frames)


def _analyse(shard: Shard, feature_frames: int) -> tuple[SequenceQA, ShardValues]:
    attrs = shard.attrs
    seq = shard.sequence
    dataset = str(attrs.get("dataset", "(no dataset attribute)"))
    profile = shard.profile
    deptr = shard.has_clips  # the clip part (deptr-mot): per-clip targets, empty masks at the trainer's 0
    kind = shard.depth_kind
    low, high = shard.norm
    span = high - low if np.isfinite(high - low) and high > low else np.nan
    width, height = shard_image_size(attrs, shard.path)
    inst = shard.instances
    frames = shard.frames
    counts_per_frame = np.asarray(frames["instance_count"], np.int64)
    num_frames = int(counts_per_frame.size)
    n = inst.num_rows
    if int(counts_per_frame.sum()) != n:
        raise ShardError(f"{shard.path}: frames/instance_count sums to {int(counts_per_frame.sum())}, not the {n} instances")
    frame_rows = np.repeat(np.arange(num_frames), counts_per_frame)
    image_names = np.asarray(frames["image"])
    depth = np.asarray(inst["depth"], np.float64)
    median = np.asarray(inst["depth_median"], np.float64)
    flags = np.asarray(inst["flags"], np.uint8)
    track = np.asarray(inst["track_id"], np.int64)
    cls = np.asarray(inst["class"], np.int64)
    box = np.asarray(inst["box"], np.float64).reshape(-1, 4)
    mask_pixels = np.asarray(inst["mask_pixels"], np.float64)
    norm = shard.normalised_depth(inst["depth"]).astype(np.float64)
    empty = (flags & FLAG_EMPTY_MASK) != 0
    usable = health.usable_labels(depth, flags, empty_is_placeholder=deptr, norm=norm)
    teachers = _teachers(shard)
    source = str(attrs.get("source", ""))
    notes: list[str] = []

    counts = {name: int(np.count_nonzero(flags & bit)) for bit, name in FLAG_NAMES.items()}
    counts["flagged"] = count_flagged(flags)
    counts["no_depth"] = int(np.count_nonzero(~usable))
    teacher_range = None
    if "teacher_depth_min" in attrs and "teacher_depth_max" in attrs:
        teacher_range = (attrs["teacher_depth_min"], attrs["teacher_depth_max"])
    label_health = health.label_health(depth, usable, track, teacher_range)
    metrics: dict[str, float | None] = {
        "frames": float(num_frames), "instances": float(n),
        "instances_per_frame": n / num_frames if num_frames else None,
        "empty_mask_rate": counts["empty_mask"] / n if n else None,
        "fallback_rate": counts["segmenter_fallback"] / n if n else None,
        "clipped_rate": counts["clipped"] / n if n else None,
        "flagged_rate": counts["flagged"] / n if n else None,
        "no_depth_rate": counts["no_depth"] / n if n else None,
        "stand_in_teachers": float(sum(t["stand_in"] for t in teachers.values())),
        "teacher_depth_range": label_health.teacher_depth_range,
        "label_spread": label_health.label_spread,
        "saturated_rate": label_health.saturated_rate,
        "constant_track_rate": label_health.constant_track_rate,
    }
    outliers = {name: TopK(TOP_K, key=track_key) for name in CRITERIA}

    def rec(i: int, value: float, detail: str = "") -> dict:
        return _record(shard, seq, dataset, source, inst, frame_rows, image_names, i, value, norm, detail)

    # -- temporal: steps of each track between consecutive frame rows --------------------------
    order = np.lexsort((frame_rows, track))
    t_o, r_o, v_o, u_o = track[order], frame_rows[order], norm[order], usable[order]
    step_mask = (t_o[1:] == t_o[:-1]) & (r_o[1:] == r_o[:-1] + 1) & u_o[1:] & u_o[:-1]
    steps = np.abs(v_o[1:] - v_o[:-1])[step_mask]
    step_at = order[1:][step_mask]  # the instance after the step
    step_row = r_o[1:][step_mask]
    step_track = t_o[1:][step_mask]
    metrics["temporal_change_mean"] = float(steps.mean()) if steps.size else None
    metrics["temporal_change_p95"] = float(np.quantile(steps, 0.95)) if steps.size else None
    worst_tracks: list[dict] = []
    track_means = np.zeros(0)
    if steps.size:
        ids, inverse = np.unique(step_track, return_inverse=True)
        n_steps = np.bincount(inverse)
        sums = np.bincount(inverse, weights=steps)
        maxes = np.zeros(ids.size)
        np.maximum.at(maxes, inverse, steps)
        ranked = n_steps >= MIN_TRACK_STEPS
        track_means = sums[ranked] / n_steps[ranked]
        if track_means.size:
            worst = float(track_means.max())
            metrics["track_change_max"] = worst
            metrics["track_change_ratio"] = worst / max(float(np.median(track_means)), RATIO_FLOOR)
            r_ids, r_n, r_max = ids[ranked], n_steps[ranked], maxes[ranked]
            for j in np.argsort(-track_means, kind="stable")[:WORST_TRACKS]:
                rows = np.flatnonzero(track == r_ids[j])
                worst_tracks.append({
                    "sequence": seq, "track": int(r_ids[j]), "steps": int(r_n[j]), "mean_change": float(track_means[j]),
                    "max_change": float(r_max[j]), "frames": inst["frame"][rows].astype(int).tolist(),
                    "depth_norm": [json_float(v) if usable[k] else None for k, v in zip(rows, norm[rows])],
                })
        for j in first_per_group(np.argsort(-steps, kind="stable"), step_track, TOP_K):
            outliers["temporal_step"].push(steps[j], rec(int(step_at[j]), steps[j], f"frame row {int(step_row[j])} vs the one before"))
    for key in ("track_change_max", "track_change_ratio"):
        metrics.setdefault(key, None)

    # -- window seams ---------------------------------------------------------------------------
    step_offset = np.full(steps.size, -1, np.int64)
    windows = None
    for key in ("boundary_jump_mean", "boundary_jump_p95", "boundary_jump_ratio", "window_scale_min", "clip_spread_p95"):
        metrics[key] = None
    spread = np.zeros(0)
    if not deptr:
        scale = np.asarray(attrs.get("window_scale", []), np.float64).ravel()
        shift = np.asarray(attrs.get("window_shift", []), np.float64).ravel()
        if scale.size:
            metrics["window_scale_min"] = json_float(np.nanmin(scale)) if np.isfinite(scale).any() else None
        try:
            starts = window_regions(num_frames, int(attrs.get("window", 0)), int(attrs.get("stride", 0)), scale.size)
        except (TypeError, ValueError):
            starts = None
        if starts is None:
            notes.append(f"window seams: {scale.size} stored windows do not match window {attrs.get('window')} / "
                         f"stride {attrs.get('stride')} over {num_frames} frames; boundaries unknown")
        else:
            region_starts = np.unique(np.asarray(starts, np.int64))
            owner = np.searchsorted(region_starts, step_row, side="right") - 1
            step_offset = step_row - region_starts[owner]
            numbers = np.asarray(frames["frame"], np.int64)
            windows = {"starts": [int(numbers[s]) for s in starts], "scale": [json_float(v) for v in scale],
                       "shift": [json_float(v) for v in shift], "boundaries": int(max(region_starts.size - 1, 0))}
            at = step_offset == 0
            if region_starts.size < 2:
                notes.append("window seams: one window covers the sequence, so there is no boundary")
            elif at.any():
                jumps = steps[at]
                within = steps[~at]
                metrics["boundary_jump_mean"] = float(jumps.mean())
                metrics["boundary_jump_p95"] = float(np.quantile(jumps, 0.95))
                base = float(within.mean()) if within.size else 0.0
                metrics["boundary_jump_ratio"] = float(jumps.mean()) / max(base, RATIO_FLOOR)
                idx = np.flatnonzero(at)
                for j in first_per_group(idx[np.argsort(-jumps, kind="stable")], step_track, TOP_K):
                    outliers["boundary_jump"].push(steps[j], rec(int(step_at[j]), steps[j], "first frame of a window's region"))
    else:
        notes.append("window seams: a clip shard (deptr-mot) has one teacher call per training clip and no stitched "
                     "windows, so no window seams; "
                     "the spread of each box's targets across the clips that hold it is reported instead")
        spread = _clip_spread(shard, n, span)
        if spread.size:
            has = np.isfinite(spread)
            if has.any():
                metrics["clip_spread_p95"] = float(np.quantile(spread[has], 0.95))
                idx = np.flatnonzero(has)
                for j in first_per_group(idx[np.argsort(-spread[has], kind="stable")], track, TOP_K):
                    outliers["clip_spread"].push(spread[j], rec(int(j), spread[j], "across its clips"))
            spread = spread[has]

    # -- geometry: box bottom vs nearness, per frame ------------------------------------------
    nearness = depth if kind.nearer_is_larger else -depth
    box_ok = np.all(np.isfinite(box), axis=1)
    bottom = box[:, 1] + box[:, 3]
    starts_i = np.asarray(frames["instance_start"], np.int64)
    corrs: list[float] = []
    corr_frames: list[tuple[float, int, int]] = []
    for row in np.flatnonzero(counts_per_frame >= MIN_GEOMETRY_INSTANCES):
        lo = int(starts_i[row])
        idx = np.arange(lo, lo + int(counts_per_frame[row]))
        idx = idx[usable[idx] & box_ok[idx]]
        if idx.size < MIN_GEOMETRY_INSTANCES:
            continue
        rb, rn = average_ranks(bottom[idx]), average_ranks(nearness[idx])
        corr = pearson(rb, rn)
        if corr is None:
            continue
        corrs.append(corr)
        corr_frames.append((corr, int(frames["frame"][row]), int(idx.size)))
        displacement = np.abs(rb - rn) / (idx.size - 1)
        for k in np.argsort(-displacement, kind="stable")[:3]:
            if displacement[k] > 0 and outliers["geometry"].would_keep(displacement[k]):
                outliers["geometry"].push(displacement[k], rec(int(idx[k]), displacement[k], f"frame corr {corr:+.2f}"))
    corr_arr = np.asarray(corrs, np.float64)
    metrics["geometry_corr_median"] = float(np.median(corr_arr)) if corr_arr.size else None
    metrics["geometry_negative_rate"] = float(np.mean(corr_arr < 0)) if corr_arr.size else None
    worst_frames = [{"frame": f, "corr": c, "instances": k} for c, f, k in sorted(corr_frames)[:WORST_FRAMES]]

    # -- mask quality -----------------------------------------------------------------------
    safe_box = np.where(box_ok[:, None], box, 0.0)
    if deptr and shard.trainer_inputs:
        in_h, in_w = shard.trainer(shard.trainer_inputs[0]).input_hw
        area = safe_box[:, 2] * safe_box[:, 3] * (in_w / width) * (in_h / height)
    else:
        reg = pixel_regions(safe_box.astype(np.float32), width, height).astype(np.float64)
        area = (reg[:, 2] - reg[:, 0]) * (reg[:, 3] - reg[:, 1])
    has_mask = (mask_pixels > 0) & (area > 0) & ~empty
    fill = np.where(has_mask, mask_pixels / np.where(area > 0, area, 1.0), np.nan)
    fills = fill[has_mask]
    metrics["mask_fill_median"] = float(np.median(fills)) if fills.size else None
    metrics["mask_fill_p05"] = float(np.quantile(fills, 0.05)) if fills.size else None
    for j in first_per_group(np.flatnonzero(has_mask)[np.argsort(fills, kind="stable")], track, TOP_K):
        outliers["mask_fill"].push(-fill[j], rec(int(j), fill[j], f"{int(mask_pixels[j])} px of {area[j]:.0f}"))
    gap_ok = has_mask & np.isfinite(depth) & np.isfinite(median)
    gap = np.abs(depth - median)[gap_ok] / span if np.isfinite(span) else np.zeros(0)
    metrics["mean_median_gap_p95"] = float(np.quantile(gap, 0.95)) if gap.size else None
    if gap.size:
        idx = np.flatnonzero(gap_ok)
        for k in first_per_group(np.argsort(-gap, kind="stable"), track[idx], TOP_K):
            j = int(idx[k])
            outliers["mean_median_gap"].push(gap[k], rec(j, gap[k], f"mean {depth[j]:.4g} vs median {median[j]:.4g}"))
    box_area = safe_box[:, 2] * safe_box[:, 3]
    for j in first_per_group(np.flatnonzero(empty)[np.argsort(-box_area[empty], kind="stable")], track, TOP_K):
        outliers["empty_mask"].push(box_area[j], rec(int(j), box_area[j], f"{box[j, 2]:.0f}x{box[j, 3]:.0f} px box"))
    per_class: dict[int, dict[str, Any]] = {}
    for c in np.unique(cls).tolist():
        sel = cls == c
        f_c = fill[sel & has_mask]
        per_class[int(c)] = {
            "instances": int(sel.sum()), "empty_mask_rate": float(np.mean(empty[sel])),
            "fill_median": json_float(np.median(f_c)) if f_c.size else None,
            "fill_p05": json_float(np.quantile(f_c, 0.05)) if f_c.size else None,
            "fill_p95": json_float(np.quantile(f_c, 0.95)) if f_c.size else None,
        }

    # -- feature maps ---------------------------------------------------------------------------
    features = _feature_stats(shard, num_frames, feature_frames)
    nonfinite = sum(f["nan"] + f["inf"] for f in features)
    metrics["feature_nonfinite"] = float(nonfinite) if features else None

    sums = {
        "steps_sum": float(steps.sum()), "steps_n": int(steps.size),
        "boundary_sum": float(steps[step_offset == 0].sum()), "boundary_n": int(np.count_nonzero(step_offset == 0)),
        "within_sum": float(steps[step_offset > 0].sum()), "within_n": int(np.count_nonzero(step_offset > 0)),
        "constant_tracks": label_health.constant_tracks, "tracks_tested": label_health.tracks_tested,
    }
    qa = SequenceQA(
        path=str(shard.path), sequence=seq, dataset=dataset, profile=profile, clips=deptr, depth_kind=kind.value, teachers=teachers,
        source=source, image_size=(width, height), frames=num_frames, instances=n,
        tracks=int(np.unique(track).size), counts=counts, sums=sums, metrics={k: json_float(v) for k, v in metrics.items()},
        per_class=per_class, worst_tracks=worst_tracks, worst_frames=worst_frames, windows=windows,
        features=features, outliers={k: v.items() for k, v in outliers.items()}, notes=notes,
        health=label_health.as_dict(), problems=label_health.problems(),
    )
    values = ShardValues(steps=steps, step_offset=step_offset, track_means=track_means, corr=corr_arr,
                         fill=fills, fill_class=cls[has_mask], gap=gap, spread=spread)
    return qa, values


def _clip_spread(shard: Shard, n: int, span: float) -> np.ndarray:
    """(N,) max - min of each instance's clip targets at the first trainer input, in units of
    the normalisation range; NaN for instances in fewer than 2 clips or with an empty mask."""
    out = np.full(n, np.nan)
    names = shard.trainer_inputs
    if not names or not np.isfinite(span):
        return out
    trainer = shard.trainer(names[0])
    targets = trainer.targets
    area = np.asarray(trainer.mask_area)
    instance = np.asarray(targets["instance"], np.int64)
    value = np.asarray(targets["depth"], np.float64)
    keep = (area[instance] > 0) & np.isfinite(value)
    instance, value = instance[keep], value[keep]
    if instance.size == 0:
        return out
    order = np.argsort(instance, kind="stable")
    instance, value = instance[order], value[order]
    starts = np.flatnonzero(np.concatenate([[True], instance[1:] != instance[:-1]]))
    counts = np.diff(np.concatenate([starts, [instance.size]]))
    spread = (np.maximum.reduceat(value, starts) - np.minimum.reduceat(value, starts)) / span
    ids = instance[starts]
    several = counts >= 2
    out[ids[several]] = spread[several]
    return out


def _feature_stats(shard: Shard, num_frames: int, sample: int) -> list[dict]:
    """Per stored layer: mean per-cell L2 norm (over channels) and NaN/Inf counts over up to
    ``sample`` evenly spaced frames."""
    layers: list[tuple[str, str]] = [(f"features/{name}", name) for name in shard.feature_names]
    for inp in shard.trainer_inputs:
        group = f"trainer/{inp}"
        for kind in ("aligned", "features"):
            if f"{group}/{kind}" in shard.h5:
                layers += [(f"{group}/{kind}/{name}", f"{inp} {kind} {name}") for name in shard.h5[f"{group}/{kind}"].keys()]
    if not layers or num_frames == 0 or sample <= 0:
        return []
    rows = np.unique(np.linspace(0, num_frames - 1, min(sample, num_frames)).round().astype(int))
    out = []
    for dataset, label in layers:
        norms, nan, inf = [], 0, 0
        shape = tuple(shard.h5[dataset].shape)
        dtype = str(shard.h5[dataset].attrs.get("encoding", shard.h5[dataset].dtype))
        for row in rows:
            if row >= shape[0]:
                continue
            x = decode_feature(shard.h5, dataset, int(row))  # float32 whatever the stored encoding
            nan += int(np.count_nonzero(np.isnan(x)))
            inf += int(np.count_nonzero(np.isinf(x)))
            x = np.where(np.isfinite(x), x, 0.0).reshape(x.shape[0], -1) if x.ndim >= 2 else np.where(np.isfinite(x), x, 0.0)[None]
            norms.append(float(np.sqrt((x.astype(np.float64) ** 2).sum(axis=0)).mean()))
        out.append({
            "layer": label, "shape": list(shape), "dtype": dtype, "frames_read": len(norms),
            "norm_mean": json_float(np.mean(norms)) if norms else None, "norm_min": json_float(np.min(norms)) if norms else None,
            "norm_max": json_float(np.max(norms)) if norms else None, "nan": nan, "inf": inf,
        })
    return out
