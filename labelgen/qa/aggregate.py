"""Dataset aggregates (bounded: fixed histograms, reservoirs, top-k), ``--fail-on`` rules and the
default gates (:data:`labelgen.health.DEFAULT_GATES`, always applied unless turned off)."""

from __future__ import annotations

import operator
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from labelgen.errors import ConfigError
from labelgen.health import DEFAULT_GATES
from labelgen.qa.metrics import CRITERIA, METRICS, RATIO_FLOOR, TOP_K, WORST_TRACKS, SequenceQA, ShardValues, track_key
from labelgen.qa.stats import BINS, Reservoir, TopK, histogram, json_float

MAX_WINDOW_SERIES = 8  # sequences whose per-window scale/shift are plotted per dataset
MAX_OFFSETS = 64  # step positions within a window region kept for the seam profile


class DatasetQA:
    """The sequences of one ``dataset`` attribute, folded in one at a time."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.sequences: list[SequenceQA] = []
        self.counts: dict[str, int] = {}
        self.sums: dict[str, float] = {}
        self.frames = 0
        self.instances = 0
        self.hist = {k: np.zeros(len(BINS["step"]) - 1, np.int64) for k in ("step", "boundary", "within", "gap", "spread")}
        self.hist["corr"] = np.zeros(len(BINS["corr"]) - 1, np.int64)
        self.fill_hist: dict[int, np.ndarray] = {}
        self.res = {k: Reservoir(seed=i) for i, k in enumerate(("step", "boundary", "corr", "fill", "gap", "spread", "track"))}
        self.fill_res: dict[int, Reservoir] = {}
        self.offset_sum = np.zeros(MAX_OFFSETS)
        self.offset_n = np.zeros(MAX_OFFSETS, np.int64)
        self.worst_tracks = TopK(WORST_TRACKS)
        self.window_series = TopK(MAX_WINDOW_SERIES)
        self.outliers = {name: TopK(TOP_K, key=track_key) for name in CRITERIA}  # one record per (sequence, track)
        self.features: dict[str, dict] = {}
        self.metrics: dict[str, float | None] = {}
        self.profiles: set[str] = set()
        self.kinds: set[str] = set()
        self.clip_sequences = 0  # sequences whose shards hold training clips (the clip part: deptr-mot's)

    @property
    def any_clips(self) -> bool:
        """Some sequence's shard holds training clips (their seams are clip spreads, not window boundaries)."""
        return self.clip_sequences > 0

    @property
    def all_clips(self) -> bool:
        return self.clip_sequences == len(self.sequences) > 0

    def add(self, qa: SequenceQA, values: ShardValues) -> None:
        # The per-sequence series were merged into the bounded top-k here; the kept summary drops them.
        for track in qa.worst_tracks:
            self.worst_tracks.push(track["mean_change"], track)
        if qa.windows is not None:
            scale = np.asarray([v for v in qa.windows["scale"] if v is not None], np.float64)
            shift = np.asarray([v for v in qa.windows["shift"] if v is not None], np.float64)
            variation = (np.ptp(scale) if scale.size else 0.0) + (np.ptp(shift) if shift.size else 0.0)
            self.window_series.push(variation, {"sequence": qa.sequence, **qa.windows})
        for name, records in qa.outliers.items():
            larger = CRITERIA[name][2]
            for r in records:
                self.outliers[name].push(r["value"] if larger else -r["value"], r)
        for f in qa.features:
            agg = self.features.setdefault(f["layer"], {"layer": f["layer"], "shards": 0, "frames_read": 0, "nan": 0,
                                                         "inf": 0, "norm_sum": 0.0, "norm_min": None, "norm_max": None})
            agg["shards"] += 1
            agg["frames_read"] += f["frames_read"]
            agg["nan"] += f["nan"]
            agg["inf"] += f["inf"]
            if f["norm_mean"] is not None:
                agg["norm_sum"] += f["norm_mean"] * f["frames_read"]
                agg["norm_min"] = f["norm_min"] if agg["norm_min"] is None else min(agg["norm_min"], f["norm_min"])
                agg["norm_max"] = f["norm_max"] if agg["norm_max"] is None else max(agg["norm_max"], f["norm_max"])
        brief_tracks = [{k: v for k, v in t.items() if k not in ("frames", "depth_norm")} for t in qa.worst_tracks]
        kept = SequenceQA(**{**qa.__dict__, "worst_tracks": brief_tracks, "windows": _windows_brief(qa.windows),
                             "outliers": {}})
        self.sequences.append(kept)
        self.frames += qa.frames
        self.instances += qa.instances
        self.profiles.add(qa.profile)
        self.kinds.add(qa.depth_kind)
        self.clip_sequences += int(qa.clips)
        for k, v in qa.counts.items():
            self.counts[k] = self.counts.get(k, 0) + v
        for k, v in qa.sums.items():
            self.sums[k] = self.sums.get(k, 0) + v
        boundary = values.step_offset == 0
        within = values.step_offset > 0
        self.hist["step"] += histogram(values.steps, BINS["step"])
        self.hist["boundary"] += histogram(values.steps[boundary], BINS["step"])
        self.hist["within"] += histogram(values.steps[within], BINS["step"])
        self.hist["gap"] += histogram(values.gap, BINS["step"])
        self.hist["spread"] += histogram(values.spread, BINS["step"])
        self.hist["corr"] += histogram(values.corr, BINS["corr"])
        self.res["step"].add(values.steps)
        self.res["boundary"].add(values.steps[boundary])
        self.res["corr"].add(values.corr)
        self.res["fill"].add(values.fill)
        self.res["gap"].add(values.gap)
        self.res["spread"].add(values.spread)
        self.res["track"].add(values.track_means)
        for c in np.unique(values.fill_class).tolist():
            sel = values.fill_class == c
            self.fill_hist.setdefault(int(c), np.zeros(len(BINS["fill"]) - 1, np.int64))
            self.fill_hist[int(c)] += histogram(values.fill[sel], BINS["fill"])
            self.fill_res.setdefault(int(c), Reservoir(20_000, seed=100 + int(c))).add(values.fill[sel])
        has = values.step_offset >= 0
        offsets = np.minimum(values.step_offset[has], MAX_OFFSETS - 1)
        np.add.at(self.offset_sum, offsets, values.steps[has])
        np.add.at(self.offset_n, offsets, 1)

    def finish(self) -> None:
        """Dataset values of every metric: pooled counts and means, quantiles of the pooled
        values (exact up to the reservoirs' 100,000 values, a uniform sample beyond)."""
        n, frames = self.instances, self.frames
        c, s, r = self.counts, self.sums, self.res
        seqs = [q.metrics for q in self.sequences]

        def extreme(key: str, fn) -> float | None:
            vals = [m[key] for m in seqs if m.get(key) is not None]
            return json_float(fn(vals)) if vals else None

        m: dict[str, Any] = {
            "frames": float(frames), "instances": float(n),
            "instances_per_frame": n / frames if frames else None,
            "empty_mask_rate": c.get("empty_mask", 0) / n if n else None,
            "fallback_rate": c.get("segmenter_fallback", 0) / n if n else None,
            "clipped_rate": c.get("clipped", 0) / n if n else None,
            "flagged_rate": c.get("flagged", 0) / n if n else None,
            "no_depth_rate": c.get("no_depth", 0) / n if n else None,
            "stand_in_teachers": extreme("stand_in_teachers", max),
            "teacher_depth_range": extreme("teacher_depth_range", min),
            "label_spread": extreme("label_spread", min),
            "saturated_rate": extreme("saturated_rate", max),
            "constant_track_rate": s["constant_tracks"] / s["tracks_tested"] if s.get("tracks_tested") else None,
            "temporal_change_mean": s["steps_sum"] / s["steps_n"] if s.get("steps_n") else None,
            "temporal_change_p95": r["step"].quantile(0.95),
            "track_change_max": extreme("track_change_max", max),
            "track_change_ratio": None,
            "boundary_jump_mean": s["boundary_sum"] / s["boundary_n"] if s.get("boundary_n") else None,
            "boundary_jump_p95": r["boundary"].quantile(0.95),
            "boundary_jump_ratio": None,
            "window_scale_min": extreme("window_scale_min", min),
            "clip_spread_p95": r["spread"].quantile(0.95),
            "geometry_corr_median": r["corr"].median(),
            "geometry_negative_rate": None,
            "mask_fill_median": r["fill"].median(),
            "mask_fill_p05": r["fill"].quantile(0.05),
            "mean_median_gap_p95": r["gap"].quantile(0.95),
            "feature_nonfinite": float(sum(f["nan"] + f["inf"] for f in self.features.values())) if self.features else None,
        }
        if m["track_change_max"] is not None and r["track"].seen:
            m["track_change_ratio"] = m["track_change_max"] / max(r["track"].median(), RATIO_FLOOR)
        if m["boundary_jump_mean"] is not None:
            base = s["within_sum"] / s["within_n"] if s.get("within_n") else 0.0
            m["boundary_jump_ratio"] = m["boundary_jump_mean"] / max(base, RATIO_FLOOR)
        frames_with_corr = int(self.hist["corr"].sum())
        if frames_with_corr:
            negative = int(self.hist["corr"][: (len(BINS["corr"]) - 1) // 2].sum())  # bins below 0
            m["geometry_negative_rate"] = negative / frames_with_corr
        assert set(m) == set(METRICS), set(METRICS) ^ set(m)
        self.metrics = {k: json_float(v) for k, v in m.items()}

    def features_table(self) -> list[dict]:
        out = []
        for f in self.features.values():
            mean = f["norm_sum"] / f["frames_read"] if f["frames_read"] and f["norm_min"] is not None else None
            out.append({"layer": f["layer"], "shards": f["shards"], "frames_read": f["frames_read"], "norm_mean": json_float(mean),
                        "norm_min": f["norm_min"], "norm_max": f["norm_max"], "nan": f["nan"], "inf": f["inf"]})
        return out

    def per_class(self) -> list[dict]:
        rows: dict[int, dict] = {}
        for q in self.sequences:
            for cls, v in q.per_class.items():
                row = rows.setdefault(cls, {"class": cls, "instances": 0, "empty": 0.0})
                row["instances"] += v["instances"]
                row["empty"] += v["empty_mask_rate"] * v["instances"]
        out = []
        for cls in sorted(rows):
            row = rows[cls]
            res = self.fill_res.get(cls)
            out.append({
                "class": cls, "instances": row["instances"],
                "empty_mask_rate": row["empty"] / row["instances"] if row["instances"] else None,
                "fill_p05": res.quantile(0.05) if res else None, "fill_p25": res.quantile(0.25) if res else None,
                "fill_median": res.median() if res else None, "fill_p75": res.quantile(0.75) if res else None,
                "fill_p95": res.quantile(0.95) if res else None, "with_mask": res.seen if res else 0,
            })
        return out


def _windows_brief(windows: dict | None) -> dict | None:
    if windows is None:
        return None
    scale = [v for v in windows["scale"] if v is not None]
    shift = [v for v in windows["shift"] if v is not None]
    return {"windows": len(windows["starts"]), "boundaries": windows["boundaries"],
            "scale_min": min(scale) if scale else None, "scale_max": max(scale) if scale else None,
            "shift_min": min(shift) if shift else None, "shift_max": max(shift) if shift else None}


# -- --fail-on rules ---------------------------------------------------------------------------

_OPS = {">=": operator.ge, "<=": operator.le, ">": operator.gt, "<": operator.lt}
_RULE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(>=|<=|>|<)\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")


@dataclass(frozen=True)
class Rule:
    """``metric op threshold``: broken where the metric's value satisfies the comparison.
    ``default``: one of the default gates (:func:`default_rules`), not a ``--fail-on`` rule."""

    metric: str
    op: str
    threshold: float
    default: bool = field(default=False, compare=False)

    def __str__(self) -> str:
        return f"{self.metric}{self.op}{self.threshold:g}"

    def broken(self, value: float | None) -> bool:
        return value is not None and _OPS[self.op](value, self.threshold)


def default_rules() -> list[Rule]:
    """The default gates: :data:`labelgen.health.DEFAULT_GATES` as rules (they fail degenerate labels)."""
    return [Rule(metric, op, float(threshold), default=True) for metric, op, threshold in DEFAULT_GATES]


def with_default_gates(rules: list[Rule], default_gates: bool = True) -> list[Rule]:
    """``rules`` (the ``--fail-on`` ones) followed by the default gates that none of them repeats."""
    rules = list(rules)
    if not default_gates:
        return rules
    given = {(r.metric, r.op, r.threshold) for r in rules}
    return rules + [r for r in default_rules() if (r.metric, r.op, r.threshold) not in given]


def parse_rules(text: str | None) -> list[Rule]:
    """``"empty_mask_rate>0.05,boundary_jump_p95>0.1"`` -> rules; ConfigError naming the bad part."""
    if text is None:
        return []
    rules = []
    for part in text.split(","):
        if not part.strip():
            raise ConfigError(f"--fail-on {text!r}: empty rule (rules are METRIC>VALUE, separated by commas)")
        match = _RULE.match(part)
        if not match:
            raise ConfigError(f"--fail-on: cannot read rule {part.strip()!r}: write METRIC OP VALUE with OP one of "
                              "> >= < <=, e.g. empty_mask_rate>0.05")
        name, op, value = match.groups()
        if name not in METRICS:
            raise ConfigError(f"--fail-on: unknown metric {name!r}; known metrics: {', '.join(METRICS)}")
        rules.append(Rule(name, op, float(value)))
    return rules


@dataclass
class Violation:
    rule: Rule
    value: float
    scope: str  # "sequence" or "dataset"
    name: str  # the sequence (or dataset) name
    dataset: str
    shard: str = ""

    def line(self) -> str:
        fmt = METRICS[self.rule.metric].format(self.value)
        how = {"pooled": "all its sequences pooled", "sum": "summed over its sequences",
               "max": "the largest of its sequences", "min": "the smallest of its sequences"}
        where = f"sequence {self.name} (dataset {self.dataset}, {self.shard})" if self.scope == "sequence" \
            else f"dataset {self.name} ({how.get(METRICS[self.rule.metric].dataset, 'all its sequences')})"
        what = "default gate broken" if self.rule.default else "rule broken"
        return f"{what}: {self.rule}: {self.rule.metric} = {fmt} in {where}"

    def as_dict(self) -> dict:
        return {"rule": str(self.rule), "default_gate": self.rule.default, "metric": self.rule.metric, "value": self.value,
                "scope": self.scope, "name": self.name, "dataset": self.dataset, "shard": self.shard}


@dataclass
class RuleResult:
    rule: Rule
    violations: list[Violation] = field(default_factory=list)
    checked: int = 0  # sequences and datasets with a value for the metric
    worst: float | None = None
    worst_where: str = ""

    @property
    def passed(self) -> bool:
        return not self.violations


def check_rules(rules: list[Rule], datasets: list[DatasetQA]) -> list[RuleResult]:
    """Every rule against every sequence and every dataset (n/a values are not checked)."""
    results = []
    for rule in rules:
        res = RuleResult(rule)
        larger_bad = rule.op in (">", ">=")
        for ds in datasets:
            scopes = [("dataset", ds.name, ds.metrics, "")] + [("sequence", q.sequence, q.metrics, q.path) for q in ds.sequences]
            for scope, name, metrics, shard in scopes:
                value = metrics.get(rule.metric)
                if value is None:
                    continue
                res.checked += 1
                if res.worst is None or (value > res.worst if larger_bad else value < res.worst):
                    res.worst, res.worst_where = value, f"{scope} {name}"
                if rule.broken(value):
                    res.violations.append(Violation(rule, value, scope, name, ds.name, shard))
        results.append(res)
    return results
