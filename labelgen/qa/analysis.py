"""The pass over one shard that computes its QA (the metrics of :data:`labelgen.qa.metrics.METRICS`,
with the conventions stated there): :class:`_ShardAnalysis` reads the shard's instance tables once
and computes one report section per method, into a :class:`SequenceQA` and a :class:`ShardValues`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from labelgen import health
from labelgen.errors import ShardError
from labelgen.labels import FLAG_EMPTY_MASK, FLAG_NAMES, count_flagged
from labelgen.mot.boxes import pixel_regions
from labelgen.qa.records import (
    CRITERIA, MIN_GEOMETRY_INSTANCES, MIN_TRACK_STEPS, RATIO_FLOOR, TOP_K, WORST_FRAMES, WORST_TRACKS, SequenceQA,
    ShardValues, track_key,
)
from labelgen.qa.reads import clip_spread, feature_stats, teacher_roles
from labelgen.qa.stats import TopK, average_ranks, first_per_group, json_float, pearson
from labelgen.shard.reader import Shard, shard_image_size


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


class _ShardAnalysis:
    """One shard's QA. ``__init__`` reads the tables; :meth:`run` calls the section methods in the
    order their metrics appear in ``metrics`` (and so in summary.json), then builds the records."""

    def __init__(self, shard: Shard, feature_frames: int) -> None:
        attrs = self.attrs = shard.attrs
        self.shard = shard
        self.feature_frames = feature_frames
        self.seq = shard.sequence
        self.dataset = str(attrs.get("dataset", "(no dataset attribute)"))
        self.profile = shard.profile
        self.deptr = shard.has_clips  # the clip part (deptr-mot): per-clip targets, empty masks at the trainer's 0
        self.kind = shard.depth_kind
        low, high = shard.norm
        self.span = high - low if np.isfinite(high - low) and high > low else np.nan
        self.width, self.height = shard_image_size(attrs, shard.path)
        inst = self.inst = shard.instances
        frames = self.frames = shard.frames
        self.counts_per_frame = np.asarray(frames["instance_count"], np.int64)
        self.num_frames = int(self.counts_per_frame.size)
        n = self.n = inst.num_rows
        total = int(self.counts_per_frame.sum())
        if total != n:
            raise ShardError(f"{shard.path}: frames/instance_count sums to {total}, not the {n} instances")
        self.frame_rows = np.repeat(np.arange(self.num_frames), self.counts_per_frame)
        self.image_names = np.asarray(frames["image"])
        self.depth = np.asarray(inst["depth"], np.float64)
        self.median = np.asarray(inst["depth_median"], np.float64)
        self.flags = np.asarray(inst["flags"], np.uint8)
        self.track = np.asarray(inst["track_id"], np.int64)  # (N,)
        self.cls = np.asarray(inst["class"], np.int64)
        self.box = np.asarray(inst["box"], np.float64).reshape(-1, 4)  # (N, 4) x, y, w, h in pixels
        self.box_ok = np.all(np.isfinite(self.box), axis=1)
        self.mask_pixels = np.asarray(inst["mask_pixels"], np.float64)
        self.norm = shard.normalised_depth(inst["depth"]).astype(np.float64)
        self.empty = (self.flags & FLAG_EMPTY_MASK) != 0
        self.usable = health.usable_labels(self.depth, self.flags, empty_is_placeholder=self.deptr, norm=self.norm)
        self.teachers = teacher_roles(shard)
        self.source = str(attrs.get("source", ""))
        self.notes: list[str] = []
        self.metrics: dict[str, float | None] = {}
        self.outliers = {name: TopK(TOP_K, key=track_key) for name in CRITERIA}

    def run(self) -> tuple[SequenceQA, ShardValues]:
        self.coverage()
        self.temporal()
        self.seams()
        self.geometry()
        self.masks()
        self.features()
        return self.result()

    def _rec(self, i: int, value: float, detail: str = "") -> dict:
        """An outlier record for instance row ``i``."""
        inst = self.inst
        box = [float(v) for v in inst["box"][i]]
        return {
            "value": json_float(value), "sequence": self.seq, "dataset": self.dataset, "frame": int(inst["frame"][i]),
            "track": int(inst["track_id"][i]), "class": int(inst["class"][i]), "box": box,
            "depth": json_float(inst["depth"][i]), "depth_norm": json_float(self.norm[i]), "flags": int(inst["flags"][i]),
            "detail": detail, "shard": str(self.shard.path), "source": self.source,
            "image": str(self.image_names[self.frame_rows[i]]),
        }

    def coverage(self) -> None:
        """Coverage (flag counts and rates) and label health."""
        attrs, flags, n, num_frames = self.attrs, self.flags, self.n, self.num_frames
        counts = self.counts = {name: int(np.count_nonzero(flags & bit)) for bit, name in FLAG_NAMES.items()}
        counts["flagged"] = count_flagged(flags)
        counts["no_depth"] = int(np.count_nonzero(~self.usable))
        teacher_range = None
        if "teacher_depth_min" in attrs and "teacher_depth_max" in attrs:
            teacher_range = (attrs["teacher_depth_min"], attrs["teacher_depth_max"])
        label_health = self.label_health = health.label_health(self.depth, self.usable, self.track, teacher_range)
        self.metrics.update({
            "frames": float(num_frames), "instances": float(n),
            "instances_per_frame": n / num_frames if num_frames else None,
            "empty_mask_rate": counts["empty_mask"] / n if n else None,
            "fallback_rate": counts["segmenter_fallback"] / n if n else None,
            "clipped_rate": counts["clipped"] / n if n else None,
            "flagged_rate": counts["flagged"] / n if n else None,
            "no_depth_rate": counts["no_depth"] / n if n else None,
            "stand_in_teachers": float(sum(t["stand_in"] for t in self.teachers.values())),
            "teacher_depth_range": label_health.teacher_depth_range,
            "label_spread": label_health.label_spread,
            "saturated_rate": label_health.saturated_rate,
            "constant_track_rate": label_health.constant_track_rate,
        })

    def temporal(self) -> None:
        """Steps of each track between consecutive frame rows: their spread, the jitteriest tracks."""
        metrics, track, norm, usable = self.metrics, self.track, self.norm, self.usable
        order = np.lexsort((self.frame_rows, track))
        t_o, r_o, v_o, u_o = track[order], self.frame_rows[order], norm[order], usable[order]
        step_mask = (t_o[1:] == t_o[:-1]) & (r_o[1:] == r_o[:-1] + 1) & u_o[1:] & u_o[:-1]
        steps = self.steps = np.abs(v_o[1:] - v_o[:-1])[step_mask]
        self.step_at = order[1:][step_mask]  # the instance after the step
        self.step_row = r_o[1:][step_mask]
        step_track = self.step_track = t_o[1:][step_mask]
        metrics["temporal_change_mean"] = float(steps.mean()) if steps.size else None
        metrics["temporal_change_p95"] = float(np.quantile(steps, 0.95)) if steps.size else None
        self.worst_tracks: list[dict] = []
        self.track_means = np.zeros(0)
        if steps.size:
            ids, inverse = np.unique(step_track, return_inverse=True)
            n_steps = np.bincount(inverse)
            sums = np.bincount(inverse, weights=steps)
            maxes = np.zeros(ids.size)
            np.maximum.at(maxes, inverse, steps)
            ranked = n_steps >= MIN_TRACK_STEPS
            track_means = self.track_means = sums[ranked] / n_steps[ranked]
            if track_means.size:
                worst = float(track_means.max())
                metrics["track_change_max"] = worst
                metrics["track_change_ratio"] = worst / max(float(np.median(track_means)), RATIO_FLOOR)
                self._worst_tracks(ids[ranked], n_steps[ranked], maxes[ranked])
            for j in first_per_group(np.argsort(-steps, kind="stable"), step_track, TOP_K):
                self.outliers["temporal_step"].push(
                    steps[j], self._rec(int(self.step_at[j]), steps[j], f"frame row {int(self.step_row[j])} vs the one before"))
        for key in ("track_change_max", "track_change_ratio"):
            metrics.setdefault(key, None)

    def _worst_tracks(self, r_ids: np.ndarray, r_n: np.ndarray, r_max: np.ndarray) -> None:
        """The series of the ``WORST_TRACKS`` ranked tracks with the largest mean change."""
        for j in np.argsort(-self.track_means, kind="stable")[:WORST_TRACKS]:
            rows = np.flatnonzero(self.track == r_ids[j])
            self.worst_tracks.append({
                "sequence": self.seq, "track": int(r_ids[j]), "steps": int(r_n[j]), "mean_change": float(self.track_means[j]),
                "max_change": float(r_max[j]), "frames": self.inst["frame"][rows].astype(int).tolist(),
                "depth_norm": [json_float(v) if self.usable[k] else None for k, v in zip(rows, self.norm[rows])],
            })

    def seams(self) -> None:
        """Window seams (stitched windows), or in a clip shard the spread across its clips."""
        self.step_offset = np.full(self.steps.size, -1, np.int64)
        self.windows = None
        for key in ("boundary_jump_mean", "boundary_jump_p95", "boundary_jump_ratio", "window_scale_min", "clip_spread_p95"):
            self.metrics[key] = None
        self.spread = np.zeros(0)
        if not self.deptr:
            self._window_seams()
        else:
            self.notes.append("window seams: a clip shard (deptr-mot) has one teacher call per training clip and no stitched "
                              "windows, so no window seams; "
                              "the spread of each box's targets across the clips that hold it is reported instead")
            self._clip_spreads()

    def _window_seams(self) -> None:
        attrs, steps, num_frames = self.attrs, self.steps, self.num_frames
        scale = np.asarray(attrs.get("window_scale", []), np.float64).ravel()
        shift = np.asarray(attrs.get("window_shift", []), np.float64).ravel()
        if scale.size:
            self.metrics["window_scale_min"] = json_float(np.nanmin(scale)) if np.isfinite(scale).any() else None
        try:
            starts = window_regions(num_frames, int(attrs.get("window", 0)), int(attrs.get("stride", 0)), scale.size)
        except (TypeError, ValueError):
            starts = None
        if starts is None:
            self.notes.append(f"window seams: {scale.size} stored windows do not match window {attrs.get('window')} / "
                              f"stride {attrs.get('stride')} over {num_frames} frames; boundaries unknown")
            return
        region_starts = np.unique(np.asarray(starts, np.int64))
        owner = np.searchsorted(region_starts, self.step_row, side="right") - 1
        step_offset = self.step_offset = self.step_row - region_starts[owner]
        numbers = np.asarray(self.frames["frame"], np.int64)
        self.windows = {"starts": [int(numbers[s]) for s in starts], "scale": [json_float(v) for v in scale],
                        "shift": [json_float(v) for v in shift], "boundaries": int(max(region_starts.size - 1, 0))}
        at = step_offset == 0
        if region_starts.size < 2:
            self.notes.append("window seams: one window covers the sequence, so there is no boundary")
        elif at.any():
            jumps = steps[at]
            within = steps[~at]
            self.metrics["boundary_jump_mean"] = float(jumps.mean())
            self.metrics["boundary_jump_p95"] = float(np.quantile(jumps, 0.95))
            base = float(within.mean()) if within.size else 0.0
            self.metrics["boundary_jump_ratio"] = float(jumps.mean()) / max(base, RATIO_FLOOR)
            idx = np.flatnonzero(at)
            for j in first_per_group(idx[np.argsort(-jumps, kind="stable")], self.step_track, TOP_K):
                self.outliers["boundary_jump"].push(
                    steps[j], self._rec(int(self.step_at[j]), steps[j], "first frame of a window's region"))

    def _clip_spreads(self) -> None:
        spread = clip_spread(self.shard, self.n, self.span)
        if spread.size:
            has = np.isfinite(spread)
            if has.any():
                self.metrics["clip_spread_p95"] = float(np.quantile(spread[has], 0.95))
                idx = np.flatnonzero(has)
                for j in first_per_group(idx[np.argsort(-spread[has], kind="stable")], self.track, TOP_K):
                    self.outliers["clip_spread"].push(spread[j], self._rec(int(j), spread[j], "across its clips"))
            spread = spread[has]
        self.spread = spread

    def geometry(self) -> None:
        """Per frame: the rank correlation of box bottom with nearness ('lower is nearer')."""
        box, usable, frames = self.box, self.usable, self.frames
        nearness = self.depth if self.kind.nearer_is_larger else -self.depth
        box_ok = self.box_ok
        bottom = box[:, 1] + box[:, 3]
        starts_i = np.asarray(frames["instance_start"], np.int64)
        corrs: list[float] = []
        corr_frames: list[tuple[float, int, int]] = []
        for row in np.flatnonzero(self.counts_per_frame >= MIN_GEOMETRY_INSTANCES):
            lo = int(starts_i[row])
            idx = np.arange(lo, lo + int(self.counts_per_frame[row]))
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
            geometry = self.outliers["geometry"]
            for k in np.argsort(-displacement, kind="stable")[:3]:
                if displacement[k] > 0 and geometry.would_keep(displacement[k]):
                    geometry.push(displacement[k], self._rec(int(idx[k]), displacement[k], f"frame corr {corr:+.2f}"))
        corr_arr = self.corr_arr = np.asarray(corrs, np.float64)
        self.metrics["geometry_corr_median"] = float(np.median(corr_arr)) if corr_arr.size else None
        self.metrics["geometry_negative_rate"] = float(np.mean(corr_arr < 0)) if corr_arr.size else None
        self.worst_frames = [{"frame": f, "corr": c, "instances": k} for c, f, k in sorted(corr_frames)[:WORST_FRAMES]]

    def masks(self) -> None:
        """Mask fill (mask pixels / box area), the mean-median gap over the mask, empty masks, per class."""
        box, depth, median, track, outliers = self.box, self.depth, self.median, self.track, self.outliers
        mask_pixels = self.mask_pixels
        safe_box = np.where(self.box_ok[:, None], box, 0.0)
        if self.deptr and self.shard.trainer_inputs:
            in_h, in_w = self.shard.trainer(self.shard.trainer_inputs[0]).input_hw
            area = safe_box[:, 2] * safe_box[:, 3] * (in_w / self.width) * (in_h / self.height)
        else:
            reg = pixel_regions(safe_box.astype(np.float32), self.width, self.height).astype(np.float64)
            area = (reg[:, 2] - reg[:, 0]) * (reg[:, 3] - reg[:, 1])
        has_mask = self.has_mask = (mask_pixels > 0) & (area > 0) & ~self.empty
        fill = np.where(has_mask, mask_pixels / np.where(area > 0, area, 1.0), np.nan)
        fills = self.fills = fill[has_mask]
        self.metrics["mask_fill_median"] = float(np.median(fills)) if fills.size else None
        self.metrics["mask_fill_p05"] = float(np.quantile(fills, 0.05)) if fills.size else None
        for j in first_per_group(np.flatnonzero(has_mask)[np.argsort(fills, kind="stable")], track, TOP_K):
            outliers["mask_fill"].push(-fill[j], self._rec(int(j), fill[j], f"{int(mask_pixels[j])} px of {area[j]:.0f}"))
        gap_ok = has_mask & np.isfinite(depth) & np.isfinite(median)
        gap = self.gap = np.abs(depth - median)[gap_ok] / self.span if np.isfinite(self.span) else np.zeros(0)
        self.metrics["mean_median_gap_p95"] = float(np.quantile(gap, 0.95)) if gap.size else None
        if gap.size:
            idx = np.flatnonzero(gap_ok)
            for k in first_per_group(np.argsort(-gap, kind="stable"), track[idx], TOP_K):
                j = int(idx[k])
                outliers["mean_median_gap"].push(gap[k], self._rec(j, gap[k], f"mean {depth[j]:.4g} vs median {median[j]:.4g}"))
        box_area = safe_box[:, 2] * safe_box[:, 3]
        empty = self.empty
        for j in first_per_group(np.flatnonzero(empty)[np.argsort(-box_area[empty], kind="stable")], track, TOP_K):
            outliers["empty_mask"].push(box_area[j], self._rec(int(j), box_area[j], f"{box[j, 2]:.0f}x{box[j, 3]:.0f} px box"))
        self.per_class = self._per_class(fill)

    def _per_class(self, fill: np.ndarray) -> dict[int, dict[str, Any]]:
        """class -> instances, empty-mask rate and fill quantiles (``fill``: (N,), NaN without a mask)."""
        per_class: dict[int, dict[str, Any]] = {}
        for c in np.unique(self.cls).tolist():
            sel = self.cls == c
            f_c = fill[sel & self.has_mask]
            per_class[int(c)] = {
                "instances": int(sel.sum()), "empty_mask_rate": float(np.mean(self.empty[sel])),
                "fill_median": json_float(np.median(f_c)) if f_c.size else None,
                "fill_p05": json_float(np.quantile(f_c, 0.05)) if f_c.size else None,
                "fill_p95": json_float(np.quantile(f_c, 0.95)) if f_c.size else None,
            }
        return per_class

    def features(self) -> None:
        self.feature_list = feature_stats(self.shard, self.num_frames, self.feature_frames)
        nonfinite = sum(f["nan"] + f["inf"] for f in self.feature_list)
        self.metrics["feature_nonfinite"] = float(nonfinite) if self.feature_list else None

    def result(self) -> tuple[SequenceQA, ShardValues]:
        steps, step_offset, label_health = self.steps, self.step_offset, self.label_health
        sums = {
            "steps_sum": float(steps.sum()), "steps_n": int(steps.size),
            "boundary_sum": float(steps[step_offset == 0].sum()), "boundary_n": int(np.count_nonzero(step_offset == 0)),
            "within_sum": float(steps[step_offset > 0].sum()), "within_n": int(np.count_nonzero(step_offset > 0)),
            "constant_tracks": label_health.constant_tracks, "tracks_tested": label_health.tracks_tested,
        }
        qa = SequenceQA(
            path=str(self.shard.path), sequence=self.seq, dataset=self.dataset, profile=self.profile, clips=self.deptr,
            depth_kind=self.kind.value, teachers=self.teachers, source=self.source, image_size=(self.width, self.height),
            frames=self.num_frames, instances=self.n, tracks=int(np.unique(self.track).size), counts=self.counts, sums=sums,
            metrics={k: json_float(v) for k, v in self.metrics.items()}, per_class=self.per_class,
            worst_tracks=self.worst_tracks, worst_frames=self.worst_frames, windows=self.windows, features=self.feature_list,
            outliers={k: v.items() for k, v in self.outliers.items()}, notes=self.notes,
            health=label_health.as_dict(), problems=label_health.problems(),
        )
        values = ShardValues(steps=steps, step_offset=step_offset, track_means=self.track_means, corr=self.corr_arr,
                             fill=self.fills, fill_class=self.cls[self.has_mask], gap=self.gap, spread=self.spread)
        return qa, values


def analyse(shard: Shard, feature_frames: int) -> tuple[SequenceQA, ShardValues]:
    """One open shard's QA (see :func:`labelgen.qa.metrics.analyse_shard`)."""
    return _ShardAnalysis(shard, feature_frames).run()
