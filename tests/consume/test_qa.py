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
from labelgen.labels import FLAG_EMPTY_MASK
from labelgen.pipeline import RunConfig, run_dataset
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
    run_dataset(root / "data", root / "deptr", RunConfig(profile="deptr-mot", depth="file", segmenter="file",
                                                         trainer_inputs=("native",)), progress=False)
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
    assert [r["rule"] for r in summary["rules"]] == RULES.split(",")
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
    assert "verdict: FAIL (3 of 3 rule(s) broken)" in result.output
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
    assert len(empty_ds["outliers"]["empty_mask"]) == 20 and all(r["flags"] & FLAG_EMPTY_MASK for r in empty_ds["outliers"]["empty_mask"])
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
