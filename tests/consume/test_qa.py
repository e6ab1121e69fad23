"""``labelgen qa``: the report's numbers against values computed here independently, injected
faults caught by their criterion and by --fail-on, a report that parses, and bad input."""

from __future__ import annotations

import base64
import json
import shutil
from html.parser import HTMLParser
from pathlib import Path

import cv2
import h5py
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.health import DEFAULT_GATES, MIN_TRACK_LABELS
from labelgen.labels import FLAG_CLIPPED, FLAG_EMPTY_MASK, FLAG_SEGMENTER_FALLBACK
from labelgen.pipeline import DeptrMotProfile, RunConfig, run_dataset
from labelgen.qa.metrics import METRICS
from labelgen.qa.stats import Reservoir, TopK, spearman
from labelgen.synthetic import make_demo_sequence, truth_labels

RULES = "empty_mask_rate>0.05,boundary_jump_ratio>3,track_change_ratio>4"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo sequence (exact depth and masks) labelled with exact depth, in both profiles."""
    root = tmp_path_factory.mktemp("qa_demo")
    seq_dir = make_demo_sequence(root / "data")
    run_dataset(root / "data", root / "default", RunConfig(depth="file", segmenter="file"), progress=False)
    run_dataset(root / "data", root / "deptr", RunConfig(depth="file", segmenter="file", profile=DeptrMotProfile(trainer_inputs=("native",))), progress=False)
    return {"root": root, "seq_dir": seq_dir, "default": root / "default" / "DEMO-01.h5",
            "deptr": root / "deptr" / "DEMO-01.h5"}


def qa(args: list[str]):
    return CliRunner().invoke(main, ["qa", *args])


def load_summary(out: Path) -> dict:
    def no_constant(name):
        raise AssertionError(f"summary.json holds {name}")

    return json.loads((out / "summary.json").read_text(), parse_constant=no_constant)


def sequence(summary: dict, name: str) -> dict:
    hits = [q for ds in summary["datasets"] for q in ds["sequences"] if q["sequence"] == name]
    assert len(hits) == 1, name
    return hits[0]


@pytest.fixture(scope="module")
def demo_report(demo, tmp_path_factory):
    out = tmp_path_factory.mktemp("qa_report")
    result = qa([str(demo["default"]), "--out", str(out), "--fail-on", RULES])
    assert result.exit_code == 0, result.output
    assert "verdict: PASS" in result.output
    return out, load_summary(out)


# -- independent computations ------------------------------------------------------------------


def read_table(path: Path) -> tuple[pd.DataFrame, dict]:
    with h5py.File(path, "r") as f:
        inst = {k: f[f"instances/{k}"][()] for k in ("frame", "track_id", "depth", "depth_median", "mask_pixels", "flags", "class")}
        box = f["instances/box"][()]
        attrs = {k: f.attrs[k] for k in ("depth_norm_low", "depth_norm_high", "image_size")}
    df = pd.DataFrame(inst)
    df[["x", "y", "w", "h"]] = box
    low, high = float(attrs["depth_norm_low"]), float(attrs["depth_norm_high"])
    df["norm"] = np.clip((df["depth"].astype(np.float64) - low) / (high - low), 0, 1)  # metric: larger = farther
    return df, attrs


def per_track_change(df: pd.DataFrame) -> pd.Series:
    """Mean |change of depth_norm| per track over consecutive frames (the demo has every frame)."""
    out = {}
    for track, g in df.sort_values("frame").groupby("track_id"):
        consecutive = np.diff(g["frame"].to_numpy()) == 1
        out[track] = np.abs(np.diff(g["norm"].to_numpy()))[consecutive].mean()
    return pd.Series(out)


def frame_corr(g: pd.DataFrame, depth: str = "depth") -> float:
    ranks_bottom = (g["y"] + g["h"]).rank(method="average")
    ranks_near = (-g[depth]).rank(method="average")
    return float(np.corrcoef(ranks_bottom, ranks_near)[0, 1])


# -- the demo: numbers match ----------------------------------------------------------------


def test_demo_numbers_match_independent_values(demo, demo_report):
    _, summary = demo_report
    q = sequence(summary, "DEMO-01")
    m = q["metrics"]
    df, attrs = read_table(demo["default"])
    assert m["instances"] == len(df) == 216 and m["frames"] == 24
    assert m["empty_mask_rate"] == pytest.approx(np.mean((df["flags"] & FLAG_EMPTY_MASK) != 0))
    assert m["no_depth_rate"] == pytest.approx(np.mean(~np.isfinite(df["depth"])))
    # temporal: from the exact truth (mean true depth over the visible mask), not the shard
    truth = truth_labels(demo["seq_dir"])
    df["truth"] = [truth[(f, t)] for f, t in zip(df["frame"], df["track_id"])]
    low, high = float(attrs["depth_norm_low"]), float(attrs["depth_norm_high"])
    exact = df.assign(norm=np.clip((df["truth"] - low) / (high - low), 0, 1))
    changes = per_track_change(exact)
    assert m["track_change_max"] == pytest.approx(changes.max(), abs=2e-6)
    assert m["track_change_ratio"] == pytest.approx(changes.max() / max(changes.median(), 1e-3), rel=1e-3)
    steps = [np.abs(np.diff(g.sort_values("frame")["norm"].to_numpy())) for _, g in exact.groupby("track_id")]
    assert m["temporal_change_mean"] == pytest.approx(np.concatenate(steps).mean(), abs=2e-6)
    worst = q["worst_tracks"][0]
    assert worst["track"] == changes.idxmax() and worst["steps"] == 23
    for track in q["worst_tracks"]:
        assert track["mean_change"] == pytest.approx(changes[track["track"]], abs=2e-6)
    # seams: exact depth has none (per-frame depth: 24 frames in 3 windows of 8 side by side)
    assert q["windows"]["windows"] == 3 and q["windows"]["boundaries"] == 2
    assert 0.5 < m["boundary_jump_ratio"] < 2 and m["window_scale_min"] == 1.0
    # geometry: every frame's rank correlation, computed from the truth and pandas ranks
    corr = {int(f): frame_corr(g, "truth") for f, g in df.groupby("frame")}
    assert m["geometry_corr_median"] == pytest.approx(np.median(list(corr.values())))
    assert len(q["worst_frames"]) == 20
    for frame in q["worst_frames"]:
        assert frame["corr"] == pytest.approx(corr[frame["frame"]]), frame
    assert min(corr.values()) < 1.0 and q["worst_frames"][0]["corr"] == pytest.approx(min(corr.values()))
    # mask fill: mask pixels over the box's pixel region (floor(x) <= c < ceil(x + w))
    width, height = (int(v) for v in attrs["image_size"])
    cols = np.clip(np.ceil(df["x"] + df["w"]), 0, width) - np.clip(np.floor(df["x"]), 0, width)
    rows = np.clip(np.ceil(df["y"] + df["h"]), 0, height) - np.clip(np.floor(df["y"]), 0, height)
    assert m["mask_fill_median"] == pytest.approx(np.median(df["mask_pixels"] / (cols * rows)))
    gap = np.abs(df["depth"] - df["depth_median"]) / (high - low)
    assert m["mean_median_gap_p95"] == pytest.approx(np.quantile(gap, 0.95), rel=1e-5)
    assert m["stand_in_teachers"] == 2 and q["stand_in_teachers"] == ["depth", "segmenter"]
    assert m["feature_nonfinite"] is None and m["clip_spread_p95"] is None
    # one sequence: the dataset's pooled values are the sequence's
    pooled = summary["datasets"][0]["metrics"]
    for name in ("empty_mask_rate", "temporal_change_mean", "temporal_change_p95", "geometry_corr_median", "mask_fill_median"):
        assert pooled[name] == pytest.approx(m[name]), name


def test_summary_json_is_complete_and_nan_free(demo_report):
    _, summary = demo_report
    assert summary["verdict"] == "pass"
    # the --fail-on rules, then the default gates (applied with them)
    assert [r["rule"] for r in summary["rules"]] == RULES.split(",") + summary["default_gates"]["rules"]
    assert [r["default_gate"] for r in summary["rules"]] == [False] * 3 + [True] * len(DEFAULT_GATES)
    assert summary["default_gates"]["applied"] is True
    assert summary["default_gates"]["rules"] == [f"{m}{op}{t:g}" for m, op, t in DEFAULT_GATES]
    assert set(summary["metrics"]) == set(METRICS)
    q = summary["datasets"][0]["sequences"][0]
    assert set(q["metrics"]) == set(METRICS)
    assert set(summary["datasets"][0]["metrics"]) == set(METRICS)
    for name, records in summary["datasets"][0]["outliers"].items():
        for r in records:
            assert {"sequence", "frame", "track", "value", "shard"} <= set(r), name


class _Collector(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.open: list[str] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.images.append(dict(attrs)["src"])
        elif tag in ("section", "table", "div", "main", "details"):
            self.open.append(tag)

    def handle_endtag(self, tag):
        if tag in ("section", "table", "div", "main", "details"):
            assert self.open and self.open.pop() == tag, f"unbalanced </{tag}>"

    def handle_data(self, data):
        self.text.append(data)


def parse_report(path: Path) -> _Collector:
    parser = _Collector()
    parser.feed(path.read_text(encoding="utf-8"))
    parser.close()
    assert parser.open == []
    return parser


def test_html_parses_and_every_image_decodes(demo_report):
    out, _ = demo_report
    page = parse_report(out / "report.html")
    assert len(page.images) >= 4 + 20  # the figures, and thumbnails (the demo's source folder exists)
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert data.startswith(PNG_MAGIC)
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.size
    text = " ".join(page.text)
    for words in ("Coverage", "Temporal consistency", "Window seams", "Geometry sanity", "Mask quality", "Outliers",
                  "Feature maps", "STAND-IN", "PASS", "labelgen preview"):
        assert words in text, words
    assert "http://" not in (out / "report.html").read_text() and "https://" not in (out / "report.html").read_text()


# -- injected faults ----------------------------------------------------------------------


def inject(src: Path, dst: Path, name: str, edit) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        f.attrs["sequence"] = name
        f.attrs["dataset"] = f"inject/{name}"
        edit(f)
    return dst


def test_injected_faults_are_caught_by_their_criterion_and_fail_on(demo, demo_report, tmp_path):
    low_high = {}

    def seam(f):  # +2 m from frame 9 on: row 8 starts window 2 (per-frame depth: windows of 8 side by side)
        depth = f["instances/depth"][()]
        depth[f["instances/frame"][()] >= 9] += 2.0
        f["instances/depth"][...] = depth
        low_high["span"] = float(f.attrs["depth_norm_high"] - f.attrs["depth_norm_low"])

    def shuffle(f):  # track 1's labels in a random order
        depth, track = f["instances/depth"][()], f["instances/track_id"][()]
        rows = np.flatnonzero(track == 1)
        depth[rows] = depth[np.random.default_rng(0).permutation(rows)]
        f["instances/depth"][...] = depth

    def empty(f):  # 30 % of the masks lost
        flags, pixels = f["instances/flags"][()], f["instances/mask_pixels"][()]
        lost = np.random.default_rng(1).choice(flags.size, int(0.3 * flags.size), replace=False)
        flags[lost] |= 1
        pixels[lost] = 0
        f["instances/flags"][...] = flags
        f["instances/mask_pixels"][...] = pixels

    shards = [inject(demo["default"], tmp_path / f"{n}.h5", n, fn) for n, fn in (("SEAM", seam), ("SHUFFLE", shuffle), ("EMPTY", empty))]
    out = tmp_path / "report"
    result = qa([str(demo["default"]), *map(str, shards), "--out", str(out), "--fail-on", RULES, "--thumbnails", "2"])
    assert result.exit_code == 1, result.output
    assert f"verdict: FAIL (0 of {len(DEFAULT_GATES)} default gate(s) broken, 3 of 3 --fail-on rule(s) broken)" in result.output
    summary = load_summary(out)
    broken = {(v["metric"], v["name"]) for r in summary["rules"] for v in r["violations"]}
    assert ("boundary_jump_ratio", "SEAM") in broken
    assert ("track_change_ratio", "SHUFFLE") in broken
    assert ("empty_mask_rate", "EMPTY") in broken
    assert not [v for v in broken if v[1] in ("DEMO-01", "data/train")], broken
    for metric, name in (("boundary_jump_ratio", "SEAM"), ("track_change_ratio", "SHUFFLE"), ("empty_mask_rate", "EMPTY")):
        line = next(v for v in result.output.splitlines() if v.startswith(f"rule broken: {metric}") and f"sequence {name} " in v)
        assert f"{name}.h5" in line
    clean = sequence(summary, "DEMO-01")["metrics"]
    # the seam: a spike at the boundary, and the outliers are the 9 tracks' first frame after it
    s = sequence(summary, "SEAM")["metrics"]
    assert s["boundary_jump_ratio"] > 10 * clean["boundary_jump_ratio"]
    assert s["boundary_jump_p95"] == pytest.approx(2.0 / low_high["span"], rel=0.05)
    seam_ds = next(ds for ds in summary["datasets"] if ds["name"] == "inject/SEAM")
    assert {r["frame"] for r in seam_ds["outliers"]["boundary_jump"][:9]} == {9}
    assert {r["frame"] for r in seam_ds["outliers"]["temporal_step"][:9]} == {9}
    # the shuffled track: the worst track, by far
    shuffled = sequence(summary, "SHUFFLE")
    assert shuffled["worst_tracks"][0]["track"] == 1
    df, _ = read_table(shards[1])
    changes = per_track_change(df)
    assert shuffled["metrics"]["track_change_max"] == pytest.approx(changes[1], rel=1e-5)
    assert shuffled["metrics"]["track_change_ratio"] > 4 > clean["track_change_ratio"]
    # the empty masks: exactly the injected share, and the outliers list empty masks
    e = sequence(summary, "EMPTY")
    assert e["metrics"]["empty_mask_rate"] == pytest.approx(int(0.3 * 216) / 216)
    empty_ds = next(ds for ds in summary["datasets"] if ds["name"] == "inject/EMPTY")
    # one record per track (the demo has 9, each with some of the 64 lost masks): its largest box
    records = empty_ds["outliers"]["empty_mask"]
    assert len(records) == 9 and len({r["track"] for r in records}) == 9
    assert all(r["flags"] & FLAG_EMPTY_MASK for r in records)
    parse_report(out / "report.html")  # still a valid page, with the broken cells marked
    assert 'class="n bad"' in (out / "report.html").read_text()


# -- deptr-mot -------------------------------------------------------------------------------


def test_deptr_mot_shard_reports_clip_spread_instead_of_seams(demo, tmp_path):
    out = tmp_path / "report"
    result = qa([str(demo["deptr"]), "--out", str(out), "--fail-on", "boundary_jump_p95>0.1", "--thumbnails", "1"])
    assert result.exit_code == 0, result.output
    assert "rule boundary_jump_p95>0.1: not checked" in result.output
    summary = load_summary(out)
    q = sequence(summary, "DEMO-01")
    assert q["profile"] == "deptr-mot"
    assert q["metrics"]["boundary_jump_mean"] is None and q["windows"] is None
    assert any("no stitched windows" in n for n in q["notes"])
    with h5py.File(demo["deptr"], "r") as f:
        inst = f["trainer/native/targets/instance"][()]
        target = f["trainer/native/targets/depth"][()].astype(np.float64)
        area = f["trainer/native/mask_area"][()]
        span = float(f.attrs["depth_norm_high"] - f.attrs["depth_norm_low"])
    keep = area[inst] > 0
    spreads = pd.Series(target[keep]).groupby(inst[keep]).agg(lambda v: (v.max() - v.min()) / span if len(v) >= 2 else np.nan)
    assert q["metrics"]["clip_spread_p95"] == pytest.approx(np.nanquantile(spreads, 0.95), abs=1e-7)
    # the labels are the mean of each box's clip targets, exact depth here: as in the default profile
    df, _ = read_table(demo["deptr"])
    assert q["metrics"]["track_change_max"] == pytest.approx(per_track_change(df).max(), abs=1e-6)
    assert "no stitched windows" in (out / "report.html").read_text()
    parse_report(out / "report.html")
    gated = qa([str(demo["deptr"]), "--out", str(tmp_path / "r2"), "--fail-on", "clip_spread_p95>=0", "--thumbnails", "0"])
    assert gated.exit_code == 1 and "rule broken: clip_spread_p95>=0" in gated.output


# -- feature maps, and the random consume shards (NaN depths, flags, 1-frame sequences) --------------


def test_feature_maps_norms_and_nonfinite(shard_set, tmp_path):
    out = tmp_path / "report"
    result = qa([str(p) for p in shard_set.shards] + ["--out", str(out), "--image-root", str(shard_set.split)])
    assert result.exit_code == 0, result.output
    summary = load_summary(out)
    q = sequence(summary, "SEQ-A")
    layers = {f["layer"]: f for f in q["features"]}
    assert set(layers) == {"layer_2", "layer_3"}
    with h5py.File(shard_set.shards[0], "r") as f:
        maps = f["features/layer_2"][()].astype(np.float32)  # 7 frames, all read
        df = pd.DataFrame({"flags": f["instances/flags"][()], "depth": f["instances/depth"][()]})
    norms = np.sqrt((maps.astype(np.float64) ** 2).sum(axis=1)).mean(axis=(1, 2))
    assert layers["layer_2"]["norm_mean"] == pytest.approx(norms.mean(), rel=1e-6)
    assert layers["layer_2"]["frames_read"] == 7 and layers["layer_2"]["nan"] == 0
    assert q["metrics"]["feature_nonfinite"] == 0
    assert q["metrics"]["empty_mask_rate"] == pytest.approx(np.mean((df["flags"] & FLAG_EMPTY_MASK) != 0))
    assert q["metrics"]["no_depth_rate"] == pytest.approx(np.mean(~np.isfinite(df["depth"])))
    parse_report(out / "report.html")
    broken = tmp_path / "NANFEAT.h5"
    shutil.copy(shard_set.shards[0], broken)
    with h5py.File(broken, "r+") as f:
        f.attrs["sequence"] = "NANFEAT"
        block = f["features/layer_3"][0]
        block[0, 0, :2] = [np.nan, np.inf]
        f["features/layer_3"][0] = block
    result = qa([str(broken), "--out", str(tmp_path / "r2"), "--fail-on", "feature_nonfinite>0", "--thumbnails", "0"])
    assert result.exit_code == 1
    assert "rule broken: feature_nonfinite>0: feature_nonfinite = 2 in sequence NANFEAT" in result.output


# -- bad input ---------------------------------------------------------------------------------


def one_error_line(result) -> str:
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


def test_bad_input_is_one_error_line(demo, tmp_path):
    out = str(tmp_path / "out")
    assert "no such file" in one_error_line(qa([str(tmp_path / "missing.h5"), "--out", out]))
    text = tmp_path / "text.h5"
    text.write_text("not a shard")
    assert "text.h5" in one_error_line(qa([str(text), "--out", out]))
    with h5py.File(tmp_path / "bare.h5", "w") as f:
        f.attrs["x"] = 1
    assert "not a valid shard" in one_error_line(qa([str(tmp_path / "bare.h5"), "--out", out]))
    (tmp_path / "empty_dir").mkdir()
    assert "holds no *.h5" in one_error_line(qa([str(tmp_path / "empty_dir"), "--out", out]))
    line = one_error_line(qa([str(demo["default"]), "--out", out, "--fail-on", "empty_rate>0.1"]))
    assert "unknown metric 'empty_rate'" in line and "empty_mask_rate" in line and "boundary_jump_p95" in line
    assert "cannot read rule" in one_error_line(qa([str(demo["default"]), "--out", out, "--fail-on", "empty_mask_rate"]))
    assert "is a file" in one_error_line(qa([str(demo["default"]), "--out", str(text)]))
    assert not (tmp_path / "out").exists()  # nothing written on bad input


def test_help_lists_every_metric():
    result = CliRunner().invoke(main, ["qa", "--help"])
    assert result.exit_code == 0
    for name, metric in METRICS.items():
        assert name in result.output
        assert metric.description in result.output
    assert "qa" in CliRunner().invoke(main, ["--help"]).output


# -- the streaming helpers --------------------------------------------------------------------


def test_reservoir_topk_and_spearman():
    res = Reservoir(capacity=1000, seed=0)
    for chunk in np.array_split(np.arange(100_000, dtype=np.float64), 37):
        res.add(chunk)
    assert res.seen == 100_000 and not res.exact
    assert res.median() == pytest.approx(50_000, rel=0.08)
    small = Reservoir(capacity=1000)
    small.add(np.array([3.0, np.nan, 1.0, 2.0]))
    assert small.exact and small.median() == 2.0
    top = TopK(3)
    for v in [5, 1, 9, 7, 3, 9]:
        top.push(v, {"v": v})
    assert [r["v"] for r in top.items()] == [9, 9, 7]
    # one record per key, its best; a key pushed out comes back only with a better record
    keyed = TopK(3, key=lambda r: r["track"])
    for v, track in [(5, 1), (9, 1), (7, 2), (1, 3), (8, 1), (6, 4), (2, 3), (4, 5), (10, 3), (9.5, 2)]:
        keyed.push(v, {"v": v, "track": track})
    assert [(r["track"], r["v"]) for r in keyed.items()] == [(3, 10), (2, 9.5), (1, 9)]
    ties = TopK(2, key=lambda r: r["track"])
    for v, track, n in [(1, 1, "a"), (1, 1, "b"), (1, 2, "c"), (1, 3, "d")]:
        ties.push(v, {"track": track, "n": n})
    assert [r["n"] for r in ties.items()] == ["a", "c"]  # ties: first seen
    a, b = np.array([1.0, 2, 2, 5, 3]), np.array([2.0, 1, 4, 4, 9])
    ref = np.corrcoef(pd.Series(a).rank(), pd.Series(b).rank())[0, 1]
    assert spearman(a, b) == pytest.approx(ref)
    assert spearman(np.ones(4), np.arange(4.0)) is None


def test_disparity_flips_the_geometry_sign(demo, demo_report, tmp_path):
    """relative_disparity is larger = nearer: the same scene as inverse depth scores the same."""
    from labelgen.qa.metrics import analyse_shard

    def to_disparity(f):
        for key in ("depth", "depth_median"):
            f[f"instances/{key}"][...] = 1.0 / f[f"instances/{key}"][()]
        low, high = float(f.attrs["depth_norm_low"]), float(f.attrs["depth_norm_high"])
        f.attrs["depth_kind"] = "relative_disparity"
        f.attrs["depth_norm_low"], f.attrs["depth_norm_high"] = 1.0 / high, 1.0 / low

    shard = inject(demo["default"], tmp_path / "DISP.h5", "DISP", to_disparity)
    qa_disp, _ = analyse_shard(shard)
    metric = sequence(demo_report[1], "DEMO-01")["metrics"]
    assert qa_disp.depth_kind == "relative_disparity"
    assert qa_disp.metrics["geometry_corr_median"] == pytest.approx(metric["geometry_corr_median"]) == 1.0
    assert [f["frame"] for f in qa_disp.worst_frames[:1]] == [sequence(demo_report[1], "DEMO-01")["worst_frames"][0]["frame"]]


# -- degenerate labels: the default gates (labelgen.health) ------------------------------------------

README_RULES = "empty_mask_rate>0.05,boundary_jump_p95>0.1"  # the README's gate, which passed degenerate labels before
CLAMP_MM = 6000  # the clamped case: every depth beyond 6 m reads 6 m (most of the demo's people)


@pytest.fixture(scope="module")
def degenerate(demo, tmp_path_factory):
    """Degenerate labels as a broken teacher makes them: the demo's depth maps edited on disk (all
    zeros, one constant, clamped at 6 m) and labelled with the `file` teacher, and the demo
    shard with every track's label frozen at its first value. name -> shard."""
    root = tmp_path_factory.mktemp("qa_degenerate")

    def relabel(name: str, edit, depth: str = "file") -> Path:
        data = root / name / "data"
        shutil.copytree(demo["root"] / "data", data)
        for png in sorted((data / "train" / "DEMO-01" / "depth").glob("*.png")):
            raw = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
            cv2.imwrite(str(png), edit(raw).astype(np.uint16))
        run_dataset(data, root / name / "shards", RunConfig(depth=depth, segmenter="file"), progress=False)
        shard = root / name / "shards" / "DEMO-01.h5"
        with h5py.File(shard, "r+") as f:
            f.attrs["sequence"] = name
        return shard

    def freeze(f):  # every track keeps its first label
        depth, median, track = f["instances/depth"][()], f["instances/depth_median"][()], f["instances/track_id"][()]
        for t in np.unique(track):
            rows = np.flatnonzero(track == t)
            depth[rows], median[rows] = depth[rows[0]], median[rows[0]]
        f["instances/depth"][...] = depth
        f["instances/depth_median"][...] = median

    return {
        "ZERO": relabel("ZERO", np.zeros_like, "file:kind=pseudo"),  # 0 is a value for pseudo depth
        "NODEPTH": relabel("NODEPTH", np.zeros_like),  # metric 0 = no reading: no label at all
        "CONST": relabel("CONST", lambda d: np.full_like(d, 5000)),
        "CLAMP": relabel("CLAMP", lambda d: np.minimum(d, CLAMP_MM)),
        "FROZEN": inject(demo["default"], root / "FROZEN.h5", "FROZEN", freeze),
    }


def labels_of(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    with h5py.File(path, "r") as f:
        return f["instances/depth"][()].astype(np.float64), f["instances/track_id"][()], dict(f.attrs)


def broken_gates(summary: dict, sequence_name: str) -> set[str]:
    return {v["metric"] for r in summary["rules"] for v in r["violations"]
            if r["default_gate"] and v["scope"] == "sequence" and v["name"] == sequence_name}


EXPECTED_GATES = {
    "ZERO": {"teacher_depth_range", "label_spread", "saturated_rate", "constant_track_rate"},
    "NODEPTH": {"no_depth_rate"},
    "CONST": {"teacher_depth_range", "label_spread", "saturated_rate", "constant_track_rate"},
    "CLAMP": {"saturated_rate", "constant_track_rate"},
    "FROZEN": {"constant_track_rate"},
}


@pytest.mark.parametrize("name", list(EXPECTED_GATES))
def test_default_gates_fail_degenerate_labels_even_with_fail_on(degenerate, name, tmp_path):
    out = tmp_path / "report"
    result = qa([str(degenerate[name]), "--out", str(out), "--fail-on", README_RULES, "--thumbnails", "0"])
    assert result.exit_code == 1, result.output
    assert "verdict: FAIL (" in result.output and "default gate(s) broken" in result.output
    summary = load_summary(out)
    assert summary["verdict"] == "fail"
    assert broken_gates(summary, name) == EXPECTED_GATES[name]
    for metric in EXPECTED_GATES[name]:
        rule = next(r["rule"] for r in summary["rules"] if r["default_gate"] and r["rule"].startswith(metric))
        assert f"default gate broken: {rule}: {metric} = " in result.output and f"in sequence {name} " in result.output
    q = sequence(summary, name)
    assert q["problems"] and all(f"degenerate labels: {name}: {line}" in result.output for line in q["problems"])
    # --no-default-gates: the old behaviour, the README's gate passes them (except the metric zeros,
    # whose masks are all empty: no valid depth in them)
    old = qa([str(degenerate[name]), "--out", str(tmp_path / "old"), "--fail-on", README_RULES, "--thumbnails", "0",
              "--no-default-gates"])
    if name == "NODEPTH":
        assert old.exit_code == 1 and "rule broken: empty_mask_rate>0.05" in old.output
    else:
        assert old.exit_code == 0 and "verdict: PASS" in old.output, old.output
    old_summary = load_summary(tmp_path / "old")
    assert old_summary["default_gates"]["applied"] is False
    assert not any(r["default_gate"] for r in old_summary["rules"])


def test_degenerate_values_match_independent_ones(degenerate, demo, tmp_path):
    out = tmp_path / "report"
    shards = [demo["default"], *degenerate.values()]
    result = qa([*map(str, shards), "--out", str(out), "--thumbnails", "0"])
    assert result.exit_code == 1
    summary = load_summary(out)
    m = {name: sequence(summary, name)["metrics"] for name in degenerate}
    # the teacher's range: the shard's new attributes
    for name in ("ZERO", "CONST", "CLAMP"):
        _, _, attrs = labels_of(degenerate[name])
        assert m[name]["teacher_depth_range"] == pytest.approx(attrs["teacher_depth_max"] - attrs["teacher_depth_min"])
    assert m["ZERO"]["teacher_depth_range"] == 0.0 and m["CONST"]["teacher_depth_range"] == 0.0
    assert m["CLAMP"]["teacher_depth_range"] > 1.0
    assert m["NODEPTH"]["teacher_depth_range"] is None and m["NODEPTH"]["no_depth_rate"] == 1.0  # no finite depth
    # the clamp: the share of labels equal to the largest one, counted with pandas
    depth, track, _ = labels_of(degenerate["CLAMP"])
    assert depth.max() == pytest.approx(CLAMP_MM / 1000, rel=1e-6)  # 6000 mm x 0.001 in float32
    at_clamp = pd.Series(depth).eq(depth.max()).mean()
    assert 0.5 < at_clamp < 1.0
    assert m["CLAMP"]["saturated_rate"] == pytest.approx(at_clamp)
    assert sequence(summary, "CLAMP")["health"]["saturated_value"] == pytest.approx(CLAMP_MM / 1000)
    assert any(p.startswith(f"{100 * at_clamp:.0f}% of labels equal the largest label value 6 (a clamp")
               for p in sequence(summary, "CLAMP")["problems"])
    const_tracks = pd.Series(depth).groupby(track).agg(lambda v: len(v) >= MIN_TRACK_LABELS and v.max() == v.min())
    assert m["CLAMP"]["constant_track_rate"] == pytest.approx(const_tracks.mean())
    # the healthy demo: spread from numpy, nothing saturated or frozen
    depth, track, attrs = labels_of(demo["default"])
    p5, median, p95 = np.quantile(depth, [0.05, 0.5, 0.95])
    healthy = sequence(summary, "DEMO-01")["metrics"]
    assert healthy["label_spread"] == pytest.approx((p95 - p5) / abs(median))
    assert healthy["saturated_rate"] == 0.0 and healthy["constant_track_rate"] == 0.0
    assert healthy["teacher_depth_range"] == pytest.approx(attrs["teacher_depth_max"] - attrs["teacher_depth_min"])
    assert sequence(summary, "DEMO-01")["problems"] == []
    assert m["ZERO"]["label_spread"] == 0.0 and m["CONST"]["saturated_rate"] == 1.0 and m["FROZEN"]["constant_track_rate"] == 1.0
    assert m["FROZEN"]["label_spread"] > 0.1  # frozen tracks still differ from each other
    # dataset values: the smallest range and spread, the largest saturation, constant tracks pooled
    ds = next(d for d in summary["datasets"] if d["name"] == "data/train")
    members = [q["metrics"] for q in ds["sequences"]]
    assert len(members) == 5  # the demo, ZERO, NODEPTH, CONST, CLAMP (FROZEN is inject/FROZEN)
    assert ds["metrics"]["teacher_depth_range"] == 0.0
    assert ds["metrics"]["saturated_rate"] == 1.0 and ds["metrics"]["label_spread"] == 0.0
    tested = sum(q["health"]["tracks_tested"] for q in ds["sequences"])
    constant = sum(q["health"]["constant_tracks"] for q in ds["sequences"])
    assert ds["metrics"]["constant_track_rate"] == pytest.approx(constant / tested)
    assert {v["name"] for r in summary["rules"] for v in r["violations"] if v["scope"] == "sequence"} == set(degenerate)
    # the page: the health table, the problems, which rules are default gates
    html = (out / "report.html").read_text()
    parse_report(out / "report.html")
    for words in ("Label health", "Degenerate labels", "default gate", "teacher range", "saturated", "constant tracks",
                  "all teacher depth is 0", "--no-default-gates"):
        assert words in html, words
    for name in ("teacher_depth_range", "label_spread", "saturated_rate", "constant_track_rate"):
        assert f"<code>{name}</code>" in html, name


def test_healthy_labels_pass_the_default_gates(demo, shard_set, tmp_path):
    result = qa([str(demo["default"]), str(demo["deptr"]), "--out", str(tmp_path / "r"), "--thumbnails", "0"])
    assert result.exit_code == 0, result.output
    assert f"verdict: PASS (0 of {len(DEFAULT_GATES)} default gate(s) broken)" in result.output
    summary = load_summary(tmp_path / "r")
    assert summary["verdict"] == "pass"
    assert all(r["checked"] > 0 for r in summary["rules"]), summary["rules"]  # every gate had a value to check
    assert "degenerate labels" not in result.output
    # no rules at all: only with --no-default-gates and no --fail-on
    none = qa([str(demo["default"]), "--out", str(tmp_path / "n"), "--thumbnails", "0", "--no-default-gates"])
    assert none.exit_code == 0 and "verdict: no rules" in none.output
    assert load_summary(tmp_path / "n")["verdict"] == "none" and load_summary(tmp_path / "n")["rules"] == []


def test_shards_without_the_teacher_range_are_not_checked_for_it(degenerate, tmp_path):
    """Shards of earlier builds lack teacher_depth_min/max: that gate is not checked, the labels still fail."""
    old = tmp_path / "OLD.h5"
    shutil.copy(degenerate["ZERO"], old)
    with h5py.File(old, "r+") as f:
        del f.attrs["teacher_depth_min"], f.attrs["teacher_depth_max"]
        f.attrs["sequence"] = "OLD"
    result = qa([str(old), "--out", str(tmp_path / "r"), "--thumbnails", "0"])
    assert result.exit_code == 1
    assert "default gate teacher_depth_range<=0: not checked" in result.output
    summary = load_summary(tmp_path / "r")
    assert sequence(summary, "OLD")["metrics"]["teacher_depth_range"] is None
    assert broken_gates(summary, "OLD") == {"label_spread", "saturated_rate", "constant_track_rate"}
    assert any(p.startswith("labels do not vary (spread 0): all 216 usable labels equal 0")
               for p in sequence(summary, "OLD")["problems"])


def test_help_lists_the_default_gates():
    result = CliRunner().invoke(main, ["qa", "--help"])
    assert result.exit_code == 0
    assert "--no-default-gates" in result.output and "Default gates" in result.output
    for metric, op, threshold in DEFAULT_GATES:
        assert f"{metric}{op}{threshold:g}" in result.output
    for name in ("saturated_rate", "label_spread", "constant_track_rate", "teacher_depth_range"):
        assert name in result.output


# -- flagged: empty mask or segmenter fallback, as `labelgen run` counts ------------------------------


def test_flagged_rate_counts_empty_masks_and_fallbacks_not_clipped_boxes(shard_set, tmp_path):
    out = tmp_path / "report"
    result = qa([str(p) for p in shard_set.shards] + ["--out", str(out), "--thumbnails", "0"])
    assert result.exit_code == 0, result.output
    summary = load_summary(out)
    all_flags = []
    for path in shard_set.shards:
        with h5py.File(path, "r") as f:
            flags = f["instances/flags"][()]
            name = str(f.attrs["sequence"])
        all_flags.append(flags)
        doubtful = (flags & (FLAG_EMPTY_MASK | FLAG_SEGMENTER_FALLBACK)) != 0
        m = sequence(summary, name)["metrics"]
        assert m["flagged_rate"] == pytest.approx(doubtful.mean())
        assert m["clipped_rate"] == pytest.approx(((flags & FLAG_CLIPPED) != 0).mean())
    pooled = np.concatenate(all_flags)
    ds = summary["datasets"][0]["metrics"]
    assert ds["flagged_rate"] == pytest.approx(np.mean((pooled & (FLAG_EMPTY_MASK | FLAG_SEGMENTER_FALLBACK)) != 0))
    only_clipped = np.mean(pooled == FLAG_CLIPPED)
    assert only_clipped > 0 and ds["flagged_rate"] < np.mean(pooled != 0)  # clipped alone is not flagged
    assert "empty mask or segmenter fallback" in summary["metrics"]["flagged_rate"]["description"]
    assert "clipped_rate" in summary["metrics"]["flagged_rate"]["how"]


# -- the outlier galleries: distinct tracks ----------------------------------------------------------


def test_outlier_galleries_show_distinct_tracks(demo, tmp_path):
    from labelgen.qa.metrics import CRITERIA, analyse_shard

    def jumpy(f):  # track 1's label jumps by 3 m every other frame: it holds the largest steps
        depth, track = f["instances/depth"][()], f["instances/track_id"][()]
        rows = np.flatnonzero(track == 1)
        depth[rows[1::2]] += 3.0
        f["instances/depth"][...] = depth
        f.attrs["dataset"] = "inject/JUMPY"

    shards = [inject(demo["default"], tmp_path / f"{n}.h5", n, jumpy) for n in ("JUMPY-A", "JUMPY-B")]
    # without one record per track, track 1 would fill the gallery
    df, _ = read_table(shards[0])
    steps = [(d, t) for t, g in df.sort_values("frame").groupby("track_id")
             for d in np.abs(np.diff(g["norm"].to_numpy()))]
    top = sorted(steps, key=lambda s: -s[0])[:20]
    assert sum(t == 1 for _, t in top) >= 15
    qa_a, _ = analyse_shard(shards[0])
    for name in CRITERIA:
        tracks = [r["track"] for r in qa_a.outliers[name]]
        assert len(tracks) == len(set(tracks)), (name, tracks)
    temporal = qa_a.outliers["temporal_step"]
    assert temporal[0]["track"] == 1 and len(temporal) == 9  # each of the 9 tracks once, track 1 first
    assert temporal[0]["value"] == pytest.approx(max(d for d, t in steps if t == 1), rel=1e-5)
    # the dataset level: at most one record per (sequence, track)
    out = tmp_path / "report"
    result = qa([*map(str, shards), "--out", str(out), "--thumbnails", "2"])
    assert result.exit_code == 0, result.output
    ds = next(d for d in load_summary(out)["datasets"] if d["name"] == "inject/JUMPY")
    for name, records in ds["outliers"].items():
        keys = [(r["sequence"], r["track"]) for r in records]
        assert len(keys) == len(set(keys)), (name, keys)
    worst = ds["outliers"]["temporal_step"]
    assert {(r["sequence"], r["track"]) for r in worst[:2]} == {("JUMPY-A", 1), ("JUMPY-B", 1)}
    assert len(worst) == 18
