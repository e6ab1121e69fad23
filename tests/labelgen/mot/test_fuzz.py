"""Property-based tests of ingestion (issue 9): gt.txt lines, seqinfo.ini contents and box geometry.

Whatever the input, the outcome is one of: a :class:`DataError` naming the file (and, for a bad
gt line, its line number), or a sequence whose dropped rows are all counted under a documented
reason (``DROP_REASONS``) and whose every kept box lies inside the image with positive area, in
float32 as stored and in the pixel regions the labels are computed over. Never another exception.
"""

from __future__ import annotations

import math
import os
import string
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from labelgen.cli import main
from labelgen.errors import DataError
from labelgen.mot import Boxes, BoxFilter, Sequence, check_images, read_seqinfo
from labelgen.mot.gt import INT32_MAX, read_gt
from labelgen.mot.seqinfo import MAX_FRAMES, MAX_SIDE, REQUIRED_KEYS
from labelgen.mot.sequence import DROP_REASONS

W, H, N_FRAMES = 64, 48, 4
# LABELGEN_FUZZ_SCALE=20 runs 20 times the examples (a longer hunt; the suite's default stays ~15 s).
SCALE = float(os.environ.get("LABELGEN_FUZZ_SCALE", "1"))


def examples(n: int) -> int:
    return max(1, int(n * SCALE))


# No example database: nothing is written into the repository (.hypothesis/), each run draws afresh.
FUZZ = settings(max_examples=examples(150), deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    """One 64x48, 4-frame sequence folder; each example rewrites only its gt.txt (or seqinfo.ini)."""
    import cv2

    seq_dir = tmp_path_factory.mktemp("fuzz") / "FUZZ"
    (seq_dir / "img1").mkdir(parents=True)
    (seq_dir / "gt").mkdir()
    for i in range(1, N_FRAMES + 1):
        assert cv2.imwrite(str(seq_dir / "img1" / f"{i:06d}.jpg"), np.full((H, W, 3), 40 * i, np.uint8))
    (seq_dir / "gt" / "gt.txt").write_text("")
    return seq_dir


GOOD_SEQINFO = f"[Sequence]\nname=FUZZ\nimDir=img1\nframeRate=30\nseqLength={N_FRAMES}\nimWidth={W}\nimHeight={H}\nimExt=.jpg\n"


def write_gt(seq_dir: Path, text: str) -> Path:
    """The template with a good seqinfo.ini (the seqinfo test rewrites it) and this gt.txt."""
    (seq_dir / "seqinfo.ini").write_text(GOOD_SEQINFO)
    gt = seq_dir / "gt" / "gt.txt"
    gt.write_text(text, encoding="utf-8")
    return gt


# ---------------------------------------------------------------- strategies

def _float_text(x: float) -> str:
    """The shortest text that reads back as exactly ``x`` ('nan', 'inf', '1e-07', '5.0', '1.7e+308')."""
    return repr(float(x))


finite = st.floats(allow_nan=False, allow_infinity=False)
any_float = st.floats(allow_nan=True, allow_infinity=True)
near_edges = st.sampled_from([0.0, -1e-9, 1e-9, 1e-7, 0.5, W - 1e-9, W, W + 1e-9, H - 1e-7, H, 1.0 - 1e-12])
coordinate = st.one_of(
    st.integers(-2 * W, 2 * W).map(float),
    st.floats(-2.0 * W, 2.0 * W),
    near_edges,
    st.sampled_from([1e15, -1e15, 1e300, -1e300, 1.7e308, -1.7e308]),
)
size = st.one_of(
    st.integers(-5, W + 5).map(float),
    st.floats(-10.0, 2.0 * W),
    st.sampled_from([0.0, 1e-12, 1e-9, 1e-7, 1e-3, 0.5, 1e15, 1e300, 1.7e308, -0.0, -1e-9]),
)
garbage_cell = st.one_of(
    st.sampled_from(["", " ", "abc", "nan", "inf", "-inf", "1e400", "-1e400", "1_0", "0x1f", "--1", "1e", ".", "١", "\t"]),
    st.text(alphabet=string.printable.replace("\n", "").replace("\r", "").replace(",", ""), max_size=4),
)
integer_cell = st.one_of(
    st.integers(-3, 8),
    st.integers(-(2**40), 2**40),
    st.sampled_from([INT32_MAX, INT32_MAX + 1, -INT32_MAX - 2, 10**20]),
).map(str)


@st.composite
def structured_row(draw) -> list[str]:
    """frame,id,x,y,w,h,flag,class,visibility[,extra] with plausible and implausible numbers."""
    cells = [
        draw(st.one_of(st.integers(-1, N_FRAMES + 2).map(str), integer_cell)),
        draw(st.one_of(st.integers(-2, 6).map(str), integer_cell)),
        _float_text(draw(coordinate)),
        _float_text(draw(coordinate)),
        _float_text(draw(size)),
        _float_text(draw(size)),
        draw(st.one_of(st.sampled_from(["0", "1", "1", "1"]), integer_cell, st.just("0.98"))),
        draw(st.one_of(st.integers(-1, 13).map(str), integer_cell)),
        _float_text(draw(st.one_of(st.floats(-1.0, 1.0), any_float))),
    ]
    if draw(st.integers(0, 9)) == 0:
        cells.append("-1")  # MOT15-style trailing column
    if draw(st.integers(0, 5)) == 0:
        cells = cells[: draw(st.integers(0, len(cells)))]  # missing fields
    if cells and draw(st.integers(0, 5)) == 0:
        cells[draw(st.integers(0, len(cells) - 1))] = draw(garbage_cell)
    if draw(st.integers(0, 7)) == 0:
        cells = [f" {c} " for c in cells]  # SportsMOT-style spaces
    return cells


random_row = st.lists(st.one_of(garbage_cell, integer_cell, any_float.map(_float_text)), max_size=12)
line = st.one_of(
    structured_row().map(",".join),
    structured_row().map(",".join),
    random_row.map(",".join),
    st.sampled_from(["", "   ", "# comment", "  # frame,id,x,y,w,h"]),
)
gt_text = st.tuples(st.lists(line, max_size=14), st.sampled_from(["\n", "\r\n"]), st.booleans()).map(
    lambda t: t[1].join(t[0]) + (t[1] if t[2] else "")
)
box_filter = st.builds(
    BoxFilter,
    keep_ignored=st.booleans(),
    classes=st.one_of(st.none(), st.frozensets(st.integers(-1, 13), max_size=3)),
    min_visibility=st.sampled_from([0.0, 0.0, 0.5]),
    min_size=st.sampled_from([0.0, 0.0, 2.0]),
    gt_columns=st.sampled_from([6, 7, 8, 9, 9]),
)


# ---------------------------------------------------------------- what a kept box must satisfy


def assert_boxes_inside(boxes: Boxes, width: int, height: int) -> None:
    xywh = boxes.xywh.astype(np.float64)
    assert np.all(np.isfinite(xywh))
    x, y, w, h = xywh.T
    assert np.all(x >= 0) and np.all(y >= 0), xywh
    assert np.all(w > 0) and np.all(h > 0), xywh
    # float32 rounding of a box that ends on the edge may overshoot it by an ulp, no more
    assert np.all(x + w <= width * (1 + 1e-6)) and np.all(y + h <= height * (1 + 1e-6)), xywh
    regions = boxes.regions(width, height)
    x0, y0, x1, y1 = regions.T
    assert np.all(x0 >= 0) and np.all(y0 >= 0) and np.all(x1 <= width) and np.all(y1 <= height), regions
    assert np.all(x1 > x0) and np.all(y1 > y0), (regions, boxes.xywh)
    assert np.all(boxes.track_id >= 0)
    assert np.unique(boxes.track_id).size == len(boxes)


def check_sequence(seq: Sequence, text_lines: int) -> None:
    assert seq.rows_total == text_lines
    assert seq.rows_kept + seq.drops.total == seq.rows_total
    assert set(seq.drops.counts) <= set(DROP_REASONS), seq.drops.counts
    kept = 0
    for frame in seq.frames():
        assert_boxes_inside(frame.boxes, W, H)
        kept += len(frame.boxes)
    assert kept == seq.rows_kept
    for problem in seq.problems:
        assert problem.path.exists()


def data_lines(text: str) -> int:
    import re

    return sum(1 for s in re.split(r"\r\n|\r|\n", text) if s.strip() and not s.lstrip().startswith("#"))


# ---------------------------------------------------------------- gt.txt


@FUZZ
@given(text=gt_text, flt=box_filter)
def test_gt_text_gives_a_located_error_or_clean_boxes(template, text, flt):
    gt = write_gt(template, text)
    try:
        seq = Sequence.open(template, flt)
    except DataError as err:
        assert err.path == gt, str(err)
        assert err.line is not None and 1 <= err.line <= len(text.splitlines()) + 1, str(err)
        assert str(err).startswith(f"{gt}:{err.line}: ")
        return
    check_sequence(seq, data_lines(text))


@FUZZ
@given(rows=st.lists(structured_row(), min_size=1, max_size=10))
def test_read_gt_values_are_exactly_the_text(tmp_path_factory, rows):
    """What read_gt accepts it returns unchanged: integers stay integers within int32, no value invented."""
    path = tmp_path_factory.getbasetemp() / "read_gt_fuzz.txt"
    text = "\n".join(",".join(r) for r in rows) + "\n"
    path.write_text(text, encoding="utf-8")
    try:
        table = read_gt(path)
    except DataError as err:
        assert err.path == path and err.line is not None and 1 <= err.line <= len(rows)
        return
    rows = [r for r in rows if ",".join(r).strip() and not ",".join(r).lstrip().startswith("#")]
    assert len(table) == len(rows)
    for i, cells in enumerate(rows):
        values = [float(c) for c in cells]
        assert table.frame[i] == values[0] and table.track_id[i] == values[1]
        assert abs(table.frame[i]) <= INT32_MAX and abs(table.track_id[i]) <= INT32_MAX
        np.testing.assert_array_equal(table.xywh[i], values[2:6])
        assert table.flag[i] == (values[6] if len(values) > 6 else 1)
        assert table.cls[i] == (values[7] if len(values) > 7 else 1)
        assert table.visibility[i] == (values[8] if len(values) > 8 else 1)


@settings(FUZZ, max_examples=examples(40))
@given(text=gt_text)
def test_datasets_command_never_shows_a_traceback(template, text):
    gt = write_gt(template, text)
    res = CliRunner().invoke(main, ["datasets", str(template), "--gt-columns", "6"])
    assert res.exit_code in (0, 2), res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    if res.exit_code == 2:
        assert f"error: {gt}:" in res.output


# ---------------------------------------------------------------- box geometry


@FUZZ
@given(
    boxes=st.lists(st.tuples(coordinate, coordinate, size, size), min_size=1, max_size=12),
    keep_ignored=st.booleans(),
)
def test_box_geometry_kept_exactly_when_a_pixel_remains(template, boxes, keep_ignored):
    """Each row in its own frame slot and id: the only reasons left are geometric."""
    rows = [(1 + i % N_FRAMES, i, *b, 1, 1, 1) for i, b in enumerate(boxes)]
    text = "".join(",".join(_float_text(float(v)) if isinstance(v, float) else str(v) for v in r) + "\n" for r in rows)
    write_gt(template, text)
    seq = Sequence.open(template, BoxFilter(keep_ignored=keep_ignored))
    check_sequence(seq, len(rows))
    assert set(seq.drops.counts) <= {"negative size", "outside image or zero area"}
    for frame, tid, x, y, w, h, *_ in rows:
        x, y, w, h = (float(_float_text(v)) for v in (x, y, w, h))  # what the file says
        kept = tid in seq.boxes(frame).track_id.tolist()
        if w < 0 or h < 0:
            assert not kept
            continue
        x0, x1 = np.clip([x, x + w], 0, W)
        y0, y1 = np.clip([y, y + h], 0, H)
        if not (x1 - x0 >= 1 and y1 - y0 >= 1):
            continue  # slivers: kept or dropped, check_sequence asserted a kept one has a pixel
        assert kept, (x, y, w, h)
        b = seq.boxes(frame)
        stored = b.xywh[b.track_id.tolist().index(tid)]
        np.testing.assert_allclose(stored, [x0, y0, x1 - x0, y1 - y0], rtol=1e-6, atol=1e-4)


@FUZZ
@given(
    xywh=st.lists(st.tuples(*[st.floats(width=32, allow_nan=False, allow_infinity=False)] * 4), max_size=8),
    width=st.integers(1, MAX_SIDE),
    height=st.integers(1, MAX_SIDE),
)
def test_regions_never_leave_the_image(xywh, width, height):
    n = len(xywh)
    boxes = Boxes(
        track_id=np.arange(n, dtype=np.int32),
        xywh=np.asarray(xywh, np.float32).reshape(n, 4),
        cls=np.ones(n, np.int32),
        visibility=np.ones(n, np.float32),
        clipped=np.zeros(n, bool),
    )
    r = boxes.regions(width, height)
    assert r.dtype == np.int32 and r.shape == (n, 4)
    assert np.all(r >= 0) and np.all(r[:, [0, 2]] <= width) and np.all(r[:, [1, 3]] <= height)


# ---------------------------------------------------------------- seqinfo.ini

value = st.one_of(
    st.integers(-5, 5000).map(str),
    st.sampled_from(["30", "1920", "1e3", "1e30", "1e400", "nan", "inf", "-1", "0", "2.5", "0x10", "", " ", "%(x)s",
                     ".jpg", "jpg", "img1", str(MAX_SIDE), str(MAX_SIDE + 1), str(MAX_FRAMES + 1)]),
    st.text(alphabet=string.printable.replace("\n", "").replace("\r", ""), max_size=8),
)
ini_line = st.one_of(
    st.tuples(st.sampled_from(REQUIRED_KEYS + ("imwidth", "extra")), st.sampled_from(["=", ": ", " = "]), value).map("".join),
    st.sampled_from(["[Sequence]", "[sequence]", "[Other]", "[DEFAULT]", "", "; comment", "# comment", "no equals sign", "  continued"]),
    st.text(alphabet=string.printable.replace("\n", "").replace("\r", ""), max_size=12),
)


@st.composite
def seqinfo_text(draw) -> str:
    lines = []
    if draw(st.integers(0, 4)):
        lines.append("[Sequence]")
    good = {"name": "FUZZ", "imDir": "img1", "frameRate": "30", "seqLength": str(N_FRAMES), "imWidth": str(W),
            "imHeight": str(H), "imExt": ".jpg"}
    for key in REQUIRED_KEYS:
        if draw(st.integers(0, 3)):
            lines.append(f"{key}={good[key] if draw(st.booleans()) else draw(value)}")
    for _ in range(draw(st.integers(0, 3))):
        lines.insert(draw(st.integers(0, len(lines))), draw(ini_line))
    return "\n".join(lines) + "\n"


@FUZZ
@given(text=seqinfo_text())
def test_seqinfo_is_valid_or_a_named_error(tmp_path_factory, text):
    path = tmp_path_factory.getbasetemp() / "seqinfo_fuzz.ini"
    path.write_text(text, encoding="utf-8")
    try:
        info = read_seqinfo(path)
    except DataError as err:
        assert err.path == path, str(err)
        assert err.line is None or 1 <= err.line <= len(text.splitlines()) + 1
        return
    assert math.isfinite(info.frame_rate) and info.frame_rate > 0
    assert isinstance(info.seq_length, int) and 1 <= info.seq_length <= MAX_FRAMES
    assert isinstance(info.width, int) and 1 <= info.width <= MAX_SIDE
    assert isinstance(info.height, int) and 1 <= info.height <= MAX_SIDE
    assert info.im_ext.startswith(".")


@FUZZ
@given(data=st.binary(max_size=200))
def test_seqinfo_bytes_are_valid_or_a_named_error(tmp_path_factory, data):
    path = tmp_path_factory.getbasetemp() / "seqinfo_bytes.ini"
    path.write_bytes(b"[Sequence]\n" + data)
    try:
        read_seqinfo(path)
    except DataError as err:
        assert err.path == path


@settings(FUZZ, max_examples=examples(100))
@given(text=seqinfo_text())
def test_sequence_with_a_fuzzed_seqinfo_opens_or_fails_clearly(template, text):
    """Through Sequence.open and the image check: an error naming a file of the sequence, or a
    sequence whose images are either fine or each reported (e.g. a size seqinfo.ini got wrong)."""
    write_gt(template, "1,1,5,5,20,20,1,1,1\n4,2,60,40,10,10,1,1,1\n")
    (template / "seqinfo.ini").write_text(text, encoding="utf-8")
    try:
        seq = Sequence.open(template)
    except DataError as err:
        assert err.path is not None and template in (err.path, *err.path.parents), str(err)
        return
    problems = check_images(seq, workers=2)
    assume(seq.num_frames > 0)
    if seq.size == (W, H):
        assert problems == []
    else:
        assert len(problems) == seq.num_frames
        assert all("but seqinfo.ini says" in p.message for p in problems)
    for frame in seq.frames():
        assert_boxes_inside(frame.boxes, *seq.size)
