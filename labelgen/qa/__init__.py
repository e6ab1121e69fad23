"""Label QA: ``labelgen qa SHARDS... --out REPORT_DIR`` (see docs/qa.md).

:func:`run_qa` streams over the shards one at a time (memory bounded by the largest shard's
instance table plus fixed-size aggregates), writes ``report.html`` (self-contained: figures
and thumbnails embedded as base64 PNG) and ``summary.json`` (no NaN: missing values are
null), and checks the ``--fail-on`` rules and the default gates (degenerate labels, defined once in
:mod:`labelgen.health`). The metric names are defined once, in :data:`labelgen.qa.metrics.METRICS`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from labelgen import health
from labelgen.qa.aggregate import DatasetQA, Rule, RuleResult, check_rules, default_rules, parse_rules, with_default_gates
from labelgen.qa.metrics import CRITERIA, METRICS, FEATURE_FRAMES, TOP_K, Metric, SequenceQA, analyse_shard
from labelgen.shard.reader import ImageRoot

__all__ = ["METRICS", "Metric", "QAResult", "Rule", "default_rules", "parse_rules", "run_qa", "metrics_help",
           "default_gates_help"]


@dataclass
class QAResult:
    datasets: list[DatasetQA]
    rules: list[RuleResult]
    report: Path
    summary: Path
    summary_data: dict
    seconds: float

    @property
    def verdict(self) -> str:
        if not self.rules:
            return "none"
        return "pass" if all(r.passed for r in self.rules) else "fail"

    @property
    def violations(self):
        return [v for r in self.rules for v in r.violations]

    def verdict_line(self) -> str:
        """``FAIL (1 of 5 default gate(s) broken, 0 of 2 --fail-on rule(s) broken)`` and the like."""
        if not self.rules:
            return "no rules (--no-default-gates and no --fail-on)"
        parts = []
        for default, what in ((True, "default gate(s)"), (False, "--fail-on rule(s)")):
            mine = [r for r in self.rules if r.rule.default == default]
            if mine:
                parts.append(f"{sum(not r.passed for r in mine)} of {len(mine)} {what} broken")
        return f"{self.verdict.upper()} ({', '.join(parts)})"


def metrics_help(width: int = 100) -> str:
    """The metric list for ``labelgen qa --help``."""
    import textwrap

    lines = []
    for section in dict.fromkeys(m.section for m in METRICS.values()):
        lines.append(f"  {section}:")
        for m in METRICS.values():
            if m.section == section:
                lines.append(f"    {m.name:<23} {m.description}")
                lines += textwrap.wrap(m.how, width, initial_indent=" " * 30, subsequent_indent=" " * 30)
    return "\n".join(lines)


def default_gates_help() -> str:
    """The default gates, one line each, for ``labelgen qa --help`` and the report."""
    return "\n".join(f"    {str(rule):<27} {health.GATE_MEANING[rule.metric]}" for rule in default_rules())


def run_qa(
    shards: Sequence[str | Path],
    out_dir: str | Path,
    rules: Sequence[Rule] | str | None = None,
    *,
    image_root: ImageRoot = None,
    thumbnails: int = TOP_K,
    feature_frames: int = FEATURE_FRAMES,
    progress: Callable[[SequenceQA], None] | None = None,
    default_gates: bool = True,
) -> QAResult:
    """QA of ``shards`` into ``out_dir/report.html`` and ``out_dir/summary.json``.

    ``rules``: parsed rules or the ``--fail-on`` text; ``default_gates``: also apply the default
    gates (:func:`default_rules`: they fail degenerate labels), after the given rules. ``thumbnails``: outliers per criterion
    drawn as a crop of their frame (images found through each shard's ``source`` attribute or
    ``image_root``). A shard that cannot be opened is a ShardError (nothing is written).
    """
    from labelgen import __version__
    from labelgen.atomic import atomic_write
    from labelgen.qa import figures as figs
    from labelgen.qa.html import build_html

    started = time.perf_counter()
    figs.require_matplotlib()
    if isinstance(rules, str) or rules is None:
        rules = parse_rules(rules)
    rules = with_default_gates(list(rules), default_gates)
    datasets: dict[str, DatasetQA] = {}
    for path in shards:
        qa, values = analyse_shard(path, feature_frames=feature_frames)
        datasets.setdefault(qa.dataset, DatasetQA(qa.dataset)).add(qa, values)
        del values
        if progress is not None:
            progress(qa)
    ordered = list(datasets.values())
    for ds in ordered:
        ds.finish()
    results = check_rules(list(rules), ordered)

    figures: dict[str, dict[str, bytes | None]] = {}
    thumbs: dict[tuple, tuple[bytes | None, str]] = {}
    cache = figs.image_cache()
    for ds in ordered:
        figures[ds.name] = {"temporal": figs.temporal(ds), "seams": figs.seams(ds), "geometry": figs.geometry(ds),
                            "masks": figs.masks(ds)}
        for name in CRITERIA:
            for i, record in enumerate(ds.outliers[name].items()):
                if i < thumbnails:
                    thumbs[(ds.name, name, i)] = figs.thumbnail(record, cache, image_root)
                else:
                    thumbs[(ds.name, name, i)] = (None, f"beyond --thumbnails {thumbnails}")
    verdict = "none" if not results else ("pass" if all(r.passed for r in results) else "fail")
    meta = {"version": __version__, "generated": time.strftime("%Y-%m-%d %H:%M:%S"), "shards": [str(p) for p in shards],
            "default_gates": default_gates}
    html = build_html(ordered, results, figures, thumbs, verdict=verdict, meta=meta)
    summary = summary_dict(ordered, results, verdict, meta)
    text = json.dumps(summary, indent=1, allow_nan=False)
    out_dir = Path(out_dir)
    report, summary_path = out_dir / "report.html", out_dir / "summary.json"
    with atomic_write(report) as partial:
        partial.write_text(html, encoding="utf-8")
    with atomic_write(summary_path) as partial:
        partial.write_text(text, encoding="utf-8")
    return QAResult(ordered, results, report, summary_path, summary, time.perf_counter() - started)


def _outlier_json(record: dict) -> dict:
    return {k: v for k, v in record.items() if k != "source"}


def summary_dict(datasets: list[DatasetQA], results: list[RuleResult], verdict: str, meta: dict) -> dict:
    """Everything the report shows, as JSON-safe values (null where a metric does not apply)."""
    return {
        "labelgen_version": meta["version"],
        "generated": meta["generated"],
        "verdict": verdict,
        "shards": meta["shards"],
        "default_gates": {"applied": bool(meta.get("default_gates", True)),
                          "rules": [str(r) for r in default_rules()],
                          "meaning": {str(r): health.GATE_MEANING[r.metric] for r in default_rules()}},
        "rules": [{"rule": str(r.rule), "default_gate": r.rule.default, "passed": r.passed, "checked": r.checked,
                   "worst": r.worst, "worst_where": r.worst_where, "violations": [v.as_dict() for v in r.violations]}
                  for r in results],
        "metrics": {m.name: {"section": m.section, "description": m.description, "how": m.how} for m in METRICS.values()},
        "datasets": [
            {
                "name": ds.name, "profiles": sorted(ds.profiles), "depth_kinds": sorted(ds.kinds),
                "sequences_count": len(ds.sequences), "frames": ds.frames, "instances": ds.instances,
                "metrics": ds.metrics, "per_class": ds.per_class(), "features": ds.features_table(),
                "worst_tracks": [{k: v for k, v in t.items() if k not in ("frames", "depth_norm")} for t in ds.worst_tracks.items()],
                "outliers": {name: [_outlier_json(r) for r in ds.outliers[name].items()] for name in CRITERIA},
                "sequences": [
                    {"sequence": q.sequence, "path": q.path, "profile": q.profile, "depth_kind": q.depth_kind,
                     "teachers": q.teachers, "stand_in_teachers": q.stand_ins, "frames": q.frames, "instances": q.instances,
                     "tracks": q.tracks, "metrics": q.metrics, "counts": q.counts,
                     "per_class": {str(k): v for k, v in q.per_class.items()}, "worst_tracks": q.worst_tracks,
                     "worst_frames": q.worst_frames, "windows": q.windows, "features": q.features, "notes": q.notes,
                     "health": q.health, "problems": q.problems}
                    for q in ds.sequences
                ],
            }
            for ds in datasets
        ],
    }
