"""The self-contained HTML report: standard library only (html.escape and string building),
figures and thumbnails embedded as base64 PNG, one file that opens from disk."""

from __future__ import annotations

import base64
import shlex
from html import escape
from typing import Iterable

from labelgen import health
from labelgen.qa.aggregate import DatasetQA, RuleResult, default_rules
from labelgen.qa.metrics import CRITERIA, GEOMETRY_WEAK, METRICS, SequenceQA
from labelgen.qa.style import CSS

THUMBS_SHOWN = 8  # outlier cards shown per criterion; the rest (and a table of all) fold out


def _img(data: bytes, alt: str, cls: str = "fig") -> str:
    return f'<img class="{cls}" alt="{escape(alt)}" src="data:image/png;base64,{base64.b64encode(data).decode("ascii")}">'


def _fmt(metric: str, value: float | None) -> str:
    return escape(METRICS[metric].format(value))


class _Broken:
    """Which (scope, name, metric) a rule broke, for red cells."""

    def __init__(self, results: list[RuleResult]) -> None:
        self._set = {(v.scope, v.name, v.rule.metric) for r in results for v in r.violations}

    def __call__(self, scope: str, name: str, metric: str) -> bool:
        return (scope, name, metric) in self._set


def _table(headers: list[tuple[str, bool]], rows: Iterable[str]) -> str:
    """``headers``: (text, numeric); a metric name as text becomes its short label, the name in a tooltip."""
    head = ""
    for h, num in headers:
        cls = ' class="n"' if num else ""
        if h in METRICS:
            head += f'<th{cls} title="{escape(h)}: {escape(METRICS[h].how)}">{escape(METRICS[h].short)}</th>'
        else:
            head += f"<th{cls}>{escape(h)}</th>"
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _metric_rows(ds: DatasetQA, metrics: list[str], broken: _Broken, lead: list[str], lead_of) -> list[str]:
    """A pooled dataset row, then one row per sequence: the lead cells, then each metric."""
    rows = []
    pooled = [("dataset", ds.name, ds.metrics, "pooled", lead_of(None))] if len(ds.sequences) > 1 else []
    for scope, name, values, cls, extra in pooled + [
        ("sequence", q.sequence, q.metrics, "", lead_of(q)) for q in ds.sequences
    ]:
        cells = "".join(extra)
        for m in metrics:
            bad = " bad" if broken(scope, name, m) else ""
            cells += f'<td class="n{bad}">{_fmt(m, values.get(m))}</td>'
        rows.append(f'<tr class="{cls}">{cells}</tr>')
    return rows


def _teacher_cell(q: SequenceQA | None, ds: DatasetQA, role: str) -> str:
    if q is None:
        names = sorted({(s.teachers.get(role, {}).get("name", "?"), bool(s.teachers.get(role, {}).get("stand_in")))
                        for s in ds.sequences})
        return "<td>" + ", ".join(escape(n) + (' <span class="tag standin">STAND-IN</span>' if si else "") for n, si in names) + "</td>"
    t = q.teachers.get(role)
    if t is None:
        return "<td>(not recorded)</td>"
    opts = ",".join(f"{k}={v}" for k, v in t.get("options", {}).items() if v is not None)
    tag = ' <span class="tag standin">STAND-IN</span>' if t.get("stand_in") else ""
    title = f' title="{escape(opts)}"' if opts else ""
    return f"<td{title}>{escape(t['name'])}{tag}</td>"


def _kpis(ds: DatasetQA, broken: _Broken) -> str:
    keys = ["instances", "frames", "empty_mask_rate", "no_depth_rate", "label_spread", "saturated_rate",
            "temporal_change_p95", "track_change_ratio",
            "boundary_jump_ratio" if not ds.any_clips else "clip_spread_p95", "geometry_corr_median",
            "mask_fill_median", "mean_median_gap_p95"]
    out = []
    for k in keys:
        bad = " bad" if broken("dataset", ds.name, k) else ""
        out.append(f'<div class="kpi{bad}"><div class="v">{_fmt(k, ds.metrics.get(k))}</div>'
                   f'<div class="l" title="{escape(METRICS[k].how)}">{escape(METRICS[k].description)}<br><code>{k}</code></div></div>')
    return f'<div class="cards">{"".join(out)}</div>'


def _outliers(ds: DatasetQA, thumbs: dict[tuple, tuple[bytes | None, str]]) -> str:
    parts = []
    for name, (title, what, _) in CRITERIA.items():
        records = ds.outliers[name].items()
        if not records:
            continue
        cards, rows = [], []
        for i, r in enumerate(records):
            data, why = thumbs.get((ds.name, name, i), (None, "no thumbnail"))
            value = f"{r['value']:.4g}" if r["value"] is not None else "n/a"
            where = f"{r['sequence']} · f{r['frame']} · #{r['track']}"
            cmd = f"labelgen preview {shlex.quote(r['shard'])} --frame {r['frame']} --out preview.png"
            pic = _img(data, where, "") if data else f'<div class="noimg">{escape(why)}</div>'
            cards.append(f'<div class="thumb" title="{escape(r["detail"])}">{pic}<b>{escape(where)}</b><br>{escape(value)}</div>')
            rows.append(f"<tr><td class='n'>{i + 1}</td><td>{escape(r['sequence'])}</td><td class='n'>{r['frame']}</td>"
                        f"<td class='n'>{r['track']}</td><td class='n'>{r['class']}</td><td class='n'>{escape(value)}</td>"
                        f"<td>{escape(r['detail'])}</td><td><code>{escape(cmd)}</code></td></tr>")
        shown = cards[:THUMBS_SHOWN]
        more = cards[THUMBS_SHOWN:]
        table = _table([("#", True), ("sequence", False), ("frame", True), ("track", True), ("class", True), ("value", True),
                        ("detail", False), ("draw it", False)], rows)
        parts.append(
            f"<h4>{escape(title)} <small>({escape(what)})</small></h4><div class='grid'>{''.join(shown)}</div>"
            f"<details><summary>all {len(records)} with their (sequence, frame, track) and preview commands</summary>"
            f"<div class='grid'>{''.join(more)}</div>{table}</details>"
        )
    return "".join(parts) or '<p class="note">No outliers: the tables hold no instances to rank.</p>'


def _lead(ds: DatasetQA, q: SequenceQA | None) -> list[str]:
    """The first cells of every metric row: the sequence (None: the pooled dataset) and its tracks."""
    if q is None:
        return [f"<td>all {len(ds.sequences)} (pooled)</td>", f'<td class="n">{sum(s.tracks for s in ds.sequences):,}</td>']
    return [f'<td title="{escape(q.path)}">{escape(q.sequence)}</td>', f'<td class="n">{q.tracks:,}</td>']


def _metric_table(ds: DatasetQA, broken: _Broken, extra: list[tuple[str, bool]], metrics: list[str], lead_of) -> str:
    """A metric table: sequence, tracks, the ``extra`` lead columns (cells from ``lead_of``), then ``metrics``."""
    return _table([("sequence", False), ("tracks", True)] + extra + [(m, True) for m in metrics],
                  _metric_rows(ds, metrics, broken, [], lead_of))


def _coverage_part(ds: DatasetQA, broken: _Broken) -> list[str]:
    cov = ["frames", "instances", "instances_per_frame", "empty_mask_rate", "fallback_rate", "flagged_rate", "clipped_rate",
           "no_depth_rate", "stand_in_teachers"]

    def cov_lead(q):
        return _lead(ds, q) + [_teacher_cell(q, ds, "depth"), _teacher_cell(q, ds, "segmenter")]

    return ["<h3>Coverage</h3>", _metric_table(ds, broken, [("depth", False), ("segmenter", False)], cov, cov_lead)]


def _health_part(ds: DatasetQA, broken: _Broken) -> list[str]:
    """Label health: degenerate labels (labelgen.health)."""
    h = ["<h3>Label health <small>degenerate labels: a constant or all-zero teacher, a clamp, frozen tracks</small></h3>"]
    sick = [(q, line) for q in ds.sequences for line in q.problems]
    if sick:
        h.append('<p class="note warn"><b>Degenerate labels</b>:</p><ul class="viol">' + "".join(
            f"<li><b>{escape(q.sequence)}</b>: {escape(line)}</li>" for q, line in sick[:100]) + "</ul>")
    else:
        h.append('<p class="note">No degenerate labels found (labelgen.health: teacher depth not constant, labels '
                 "vary, no clamp holds most of them, tracks not frozen).</p>")
    hea = ["teacher_depth_range", "label_spread", "saturated_rate", "constant_track_rate"]

    def hea_lead(q):
        if q is None:
            return _lead(ds, q) + ["<td></td>", f'<td class="n">{sum(s.health.get("tracks_tested", 0) for s in ds.sequences):,}</td>']
        value, side = q.health.get("saturated_value"), q.health.get("saturated_side")
        extreme = "-" if value is None else f"{side} {value:.6g}"
        return _lead(ds, q) + [f"<td>{escape(extreme)}</td>", f'<td class="n">{q.health.get("tracks_tested", 0):,}</td>']

    h.append(_metric_table(ds, broken, [("saturated at", False), ("tracks tested", True)], hea, hea_lead))
    return h


def _temporal_part(ds: DatasetQA, figures: dict[str, bytes | None], broken: _Broken) -> list[str]:
    h = ["<h3>Temporal consistency <small>frame-to-frame change of each track's normalised label</small></h3>"]
    if figures.get("temporal"):
        h.append(_img(figures["temporal"], "temporal consistency"))
    tmp = ["temporal_change_mean", "temporal_change_p95", "track_change_max", "track_change_ratio"]

    def tmp_lead(q):
        if q is None:
            tracks = ds.worst_tracks.items()
            worst = f"{tracks[0]['sequence']} #{tracks[0]['track']}" if tracks else "-"
        else:
            worst = f"#{q.worst_tracks[0]['track']} ({q.worst_tracks[0]['steps']} steps)" if q.worst_tracks else "-"
        return _lead(ds, q) + [f"<td>{escape(worst)}</td>"]

    h.append(_metric_table(ds, broken, [("jitteriest track", False)], tmp, tmp_lead))
    return h


def _seams_part(ds: DatasetQA, figures: dict[str, bytes | None], broken: _Broken) -> list[str]:
    deptr = ds.any_clips
    h = ["<h3>Window seams</h3>"]
    for note in sorted({n for q in ds.sequences for n in q.notes if n.startswith("window seams")}):
        h.append(f'<p class="note">{escape(note)}</p>')
    if figures.get("seams"):
        h.append(_img(figures["seams"], "window seams"))
    seam = ["clip_spread_p95"] if ds.all_clips else \
        ["boundary_jump_mean", "boundary_jump_p95", "boundary_jump_ratio", "window_scale_min"] + (["clip_spread_p95"] if deptr else [])

    def seam_lead(q):
        if q is None:
            return _lead(ds, q) + ["<td></td>"]
        w = q.windows
        text = f"{w['windows']} windows, {w['boundaries']} boundaries" if w else ("clips" if q.clips else "-")
        return _lead(ds, q) + [f"<td>{escape(text)}</td>"]

    h.append(_metric_table(ds, broken, [("windows", False)], seam, seam_lead))
    return h


def _geometry_part(ds: DatasetQA, figures: dict[str, bytes | None], broken: _Broken) -> list[str]:
    h = ["<h3>Geometry sanity <small>ground-level scenes: lower in the image is nearer</small></h3>"]
    if figures.get("geometry"):
        h.append(_img(figures["geometry"], "geometry"))
    weak = [q for q in ds.sequences if q.metrics.get("geometry_corr_median") is not None
            and q.metrics["geometry_corr_median"] < GEOMETRY_WEAK]
    if weak:
        h.append(f'<p class="note warn"><b>Weak geometry</b> (median per-frame correlation below {GEOMETRY_WEAK}): '
                 + ", ".join(f"{escape(q.sequence)} ({q.metrics['geometry_corr_median']:+.2f})" for q in weak)
                 + ". Expected for top-down or non-ground scenes; otherwise the depth teacher is suspect.</p>")
    geo = ["geometry_corr_median", "geometry_negative_rate"]

    def geo_lead(q):
        if q is None:
            return _lead(ds, q) + ["<td></td>"]
        frames = ", ".join(f"{f['frame']} ({f['corr']:+.2f})" for f in q.worst_frames[:4]) or "-"
        return _lead(ds, q) + [f"<td>{escape(frames)}</td>"]

    h.append(_metric_table(ds, broken, [("weakest frames (corr)", False)], geo, geo_lead))
    return h


def _masks_part(ds: DatasetQA, figures: dict[str, bytes | None], broken: _Broken) -> list[str]:
    h = ["<h3>Mask quality</h3>"]
    if figures.get("masks"):
        h.append(_img(figures["masks"], "mask quality"))
    h.append('<p class="note">The shard stores the depth mean and median over the <i>mask</i> '
             "(<code>depth</code>, <code>depth_median</code>), not the box median, so \"where the mask mattered\" is "
             "measured by the mean-median gap over the mask: large when the mask's pixels hold two depths.</p>")
    cls_rows = []
    for r in ds.per_class():
        cells = [str(r["class"]), str(r["instances"]), str(r["with_mask"])] + [
            "n/a" if r[k] is None else (f"{100 * r[k]:.1f}%" if k == "empty_mask_rate" else f"{r[k]:.3f}")
            for k in ("empty_mask_rate", "fill_p05", "fill_median", "fill_p95")]
        cls_rows.append("<tr>" + "".join(f'<td class="n">{escape(c)}</td>' for c in cells) + "</tr>")
    h.append(_table([("class", True), ("instances", True), ("with a mask", True), ("empty mask", True), ("fill p05", True),
                     ("fill median", True), ("fill p95", True)], cls_rows))
    mask = ["mask_fill_median", "mask_fill_p05", "mean_median_gap_p95"]
    h.append(_metric_table(ds, broken, [], mask, lambda q: _lead(ds, q)))
    return h


def _features_part(ds: DatasetQA) -> list[str]:
    h = ["<h3>Feature maps</h3>"]
    feats = ds.features_table()
    if not feats:
        return h + ['<p class="note">No feature maps stored in these shards.</p>']
    rows = []
    for f in feats:
        bad = ' class="n bad"' if f["nan"] or f["inf"] else ' class="n"'
        cells = [f"<td>{escape(f['layer'])}</td>", f'<td class="n">{f["shards"]}</td>', f'<td class="n">{f["frames_read"]}</td>']
        cells += [f'<td class="n">{"n/a" if f[k] is None else f"{f[k]:.4g}"}</td>' for k in ("norm_mean", "norm_min", "norm_max")]
        cells += [f"<td{bad}>{f['nan']}</td>", f"<td{bad}>{f['inf']}</td>"]
        rows.append("<tr>" + "".join(cells) + "</tr>")
    h.append(_table([("layer", False), ("shards", True), ("frames read", True), ("mean cell norm", True),
                     ("min (frame)", True), ("max (frame)", True), ("NaN", True), ("Inf", True)], rows))
    return h


def _dataset_section(ds: DatasetQA, k: int, figures: dict[str, bytes | None], thumbs, broken: _Broken) -> str:
    """One dataset's section: its KPIs, then one part per QA section (parts joined by newlines)."""
    h = [f'<section id="ds{k}"><h2>{escape(ds.name)} <small>{len(ds.sequences)} sequence(s) · profile '
         f'{escape(", ".join(sorted(ds.profiles)))} · depth kind {escape(", ".join(sorted(ds.kinds)))}</small></h2>',
         _kpis(ds, broken)]
    h += _coverage_part(ds, broken)
    h += _health_part(ds, broken)
    h += _temporal_part(ds, figures, broken)
    h += _seams_part(ds, figures, broken)
    h += _geometry_part(ds, figures, broken)
    h += _masks_part(ds, figures, broken)
    h.append("<h3>Outliers <small>the worst instances by each criterion; <code>labelgen preview</code> draws their frame</small></h3>")
    h.append(_outliers(ds, thumbs))
    h += _features_part(ds)
    h.append("</section>")
    return "\n".join(h)


def build_html(datasets: list[DatasetQA], results: list[RuleResult], figures: dict[str, dict[str, bytes | None]],
               thumbs: dict[tuple, tuple[bytes | None, str]], *, verdict: str, meta: dict) -> str:
    broken = _Broken(results)
    n_seq = sum(len(d.sequences) for d in datasets)
    frames = sum(d.frames for d in datasets)
    instances = sum(d.instances for d in datasets)
    label = {"pass": "PASS", "fail": "FAIL", "none": "NO RULES"}[verdict]
    gates_on = bool(meta.get("default_gates", True))
    out = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>labelgen QA: {escape(label)} ({n_seq} sequences)</title><style>{CSS}</style></head><body>",
        '<header class="top"><div class="inner">', f'<div class="verdict {verdict}">{escape(label)}</div>',
        "<div><h1>labelgen label QA</h1>",
        f'<div class="meta">{len(datasets)} dataset(s) · {n_seq} sequence(s) · {frames:,} frames · {instances:,} instances'
        f' · labelgen {escape(meta["version"])} · {escape(meta["generated"])}</div></div></div></header><main>',
    ]
    sec = ['<section id="verdict"><h2>Verdict</h2>']
    if results:
        rows = []
        for r in results:
            tag = '<span class="tag ok">PASS</span>' if r.passed else '<span class="tag fail">FAIL</span>'
            if not r.checked:
                tag = '<span class="tag na">N/A</span>'
            worst = _fmt(r.rule.metric, r.worst)
            kind = "default gate" if r.rule.default else "--fail-on"
            meaning = health.GATE_MEANING[r.rule.metric] if r.rule.default else METRICS[r.rule.metric].description
            rows.append(f"<tr><td><code>{escape(str(r.rule))}</code></td><td>{kind}</td><td>{tag}</td>"
                        f"<td class='n'>{r.checked}</td><td class='n'>{len(r.violations)}</td><td class='n'>{worst}</td>"
                        f"<td>{escape(r.worst_where)}</td><td>{escape(meaning)}</td></tr>")
        sec.append(_table([("rule", False), ("from", False), ("result", False), ("checked", True), ("broken in", True),
                           ("worst value", True), ("where", False), ("breaking it means", False)], rows))
        if gates_on:
            sec.append('<p class="note">Default gates (<code>labelgen.health</code>) fail degenerate labels and are applied '
                       "with or without <code>--fail-on</code>; <code>--no-default-gates</code> turns them off.</p>")
        else:
            sec.append('<p class="note warn">Default gates turned off (<code>--no-default-gates</code>): degenerate labels '
                       "(a constant or all-zero teacher, a clamp, frozen tracks) are not gated.</p>")
        violations = [v for r in results for v in r.violations]
        if violations:
            items = "".join(f"<li>{escape(v.line())}</li>" for v in violations[:100])
            more = f"<li>... and {len(violations) - 100} more (summary.json lists all)</li>" if len(violations) > 100 else ""
            sec.append(f'<ul class="viol">{items}{more}</ul>')
        for r in results:
            if not r.checked:
                sec.append(f'<p class="note warn">Rule <code>{escape(str(r.rule))}</code> could not be checked: no sequence has '
                           f"a value for {escape(r.rule.metric)} (e.g. window seams in deptr-mot shards, teacher_depth_range in shards "
                           f"of earlier builds, constant_track_rate without tracks of {health.MIN_TRACK_LABELS} usable labels).</p>")
    else:
        sec.append('<p class="note">No rules: <code>--no-default-gates</code> and no <code>--fail-on</code>, so the report '
                   "describes the labels and gates nothing. Example: <code>--fail-on "
                   "\"empty_mask_rate&gt;0.05,boundary_jump_ratio&gt;3\"</code>.</p>")
    stand = sorted({f"{role} {q.teachers[role]['name']}" for d in datasets for q in d.sequences for role in q.stand_ins})
    if stand:
        sec.append(f'<p class="note warn"><b>Stand-in teachers in use:</b> {escape(", ".join(stand))}: CPU stand-ins, not '
                   "the paper's models (fine for a smoke test, not as training supervision); the coverage tables mark "
                   "them per sequence.</p>")
    nav = " ".join(f'<a href="#ds{k}">{escape(d.name)}</a>' for k, d in enumerate(datasets))
    sec.append(f'<nav>Datasets: {nav} <a href="#metrics">metric definitions</a></nav></section>')
    out += sec
    for k, ds in enumerate(datasets):
        out.append(_dataset_section(ds, k, figures.get(ds.name, {}), thumbs, broken))
    gates = {}
    for rule in default_rules():
        gates.setdefault(rule.metric, []).append(str(rule))
    rows = [f"<tr><td><code>{escape(m.name)}</code></td><td>{escape(m.section)}</td><td>{escape(m.description)}</td>"
            f"<td>{escape(m.how)}</td><td>{escape(m.dataset)}</td><td><code>{escape(', '.join(gates.get(m.name, [])))}</code></td></tr>"
            for m in METRICS.values()]
    out.append('<section id="metrics"><h2>Metric definitions <small>usable in --fail-on "NAME&gt;VALUE,..."; '
               "evaluated on every sequence and every dataset (pooled)</small></h2>"
               + _table([("name", False), ("section", False), ("meaning", False), ("how it is computed", False),
                        ("dataset value", False), ("default gate", False)], rows)
               + "</section>")
    out.append(f'<p style="color:#6b7487;font-size:12.5px">Shards: {escape(", ".join(meta["shards"][:20]))}'
               f'{" ..." if len(meta["shards"]) > 20 else ""}</p></main></body></html>')
    return "\n".join(out)
