"""gt.txt: parsing (fast path, located errors) and the row-level quirks Sequence drops and reports."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labelgen.errors import ConfigError, DataError
from labelgen.mot import BoxFilter, Sequence
from labelgen.mot import gt as gt_module
from labelgen.mot.gt import read_gt


def write_gt(tmp_path: Path, text: str | bytes) -> Path:
    path = tmp_path / "gt.txt"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


# ---------------------------------------------------------------- parsing


def test_nine_columns_parse_into_typed_arrays(tmp_path):
    path = write_gt(tmp_path, "1,1,912,484,97,109,0,7,1.0\n2,3,10.5,20.25,30,40,1,1,0.75\n")
    table = read_gt(path)
    assert len(table) == 2 and table.path == path
    assert table.frame.dtype == np.int64 and table.track_id.dtype == np.int64
    assert table.flag.dtype == np.int64 and table.cls.dtype == np.int64 and table.line.dtype == np.int64
    assert table.xywh.dtype == np.float64 and table.xywh.shape == (2, 4)
    assert table.visibility.dtype == np.float64
    np.testing.assert_array_equal(table.frame, [1, 2])
    np.testing.assert_array_equal(table.track_id, [1, 3])
    np.testing.assert_array_equal(table.xywh, [[912, 484, 97, 109], [10.5, 20.25, 30, 40]])
    np.testing.assert_array_equal(table.flag, [0, 1])
    np.testing.assert_array_equal(table.cls, [7, 1])
    np.testing.assert_array_equal(table.visibility, [1.0, 0.75])
    np.testing.assert_array_equal(table.line, [1, 2])


def test_six_columns_default_flag_class_visibility_to_one(tmp_path):
    table = read_gt(write_gt(tmp_path, "1,1,0,0,10,10\n2,1,1,1,10,10\n"))
    np.testing.assert_array_equal(table.flag, [1, 1])
    np.testing.assert_array_equal(table.cls, [1, 1])
    np.testing.assert_array_equal(table.visibility, [1.0, 1.0])


def test_seven_and_eight_columns_default_only_what_is_missing(tmp_path):
    t7 = read_gt(write_gt(tmp_path, "1,1,0,0,10,10,0\n"))
    assert (t7.flag[0], t7.cls[0], t7.visibility[0]) == (0, 1, 1.0)
    t8 = read_gt(write_gt(tmp_path, "1,1,0,0,10,10,1,7\n"))
    assert (t8.flag[0], t8.cls[0], t8.visibility[0]) == (1, 7, 1.0)


def test_extra_columns_are_ignored(tmp_path):
    # MOT15/16-style trailing world coordinates.
    table = read_gt(write_gt(tmp_path, "1,2,3,4,5,6,1,1,0.5,-1\n"))
    assert (table.frame[0], table.track_id[0], table.visibility[0]) == (1, 2, 0.5)


def test_spaces_after_commas_sportsmot(tmp_path):
    table = read_gt(write_gt(tmp_path, "1, 0, 10, 20, 30, 40, 1, 1, 1\n2, 5, 11.5, 21, 31, 41, 1, 1, 1\n"))
    np.testing.assert_array_equal(table.track_id, [0, 5])
    np.testing.assert_array_equal(table.xywh[1], [11.5, 21, 31, 41])


def test_blank_lines_are_skipped_but_line_numbers_kept(tmp_path):
    table = read_gt(write_gt(tmp_path, "\n1,1,0,0,5,5,1,1,1\n\n   \n2,1,0,0,5,5,1,1,1\n\n"))
    np.testing.assert_array_equal(table.line, [2, 5])


def test_comment_lines_do_not_shift_line_numbers(tmp_path):
    # numpy's parser skips '#' lines; the line numbers must stay aligned with the rows.
    path = write_gt(tmp_path, "# frame,id,x,y,w,h,flag,class,vis\n1,1,0,0,5,5,1,1,1\n  # note\n2,1,0,0,5,5,1,1,1\n")
    table = read_gt(path)
    assert len(table) == 2 and table.line.shape == (2,)
    np.testing.assert_array_equal(table.frame, [1, 2])
    np.testing.assert_array_equal(table.line, [2, 4])


def test_only_comment_lines_is_an_empty_table(tmp_path):
    assert len(read_gt(write_gt(tmp_path, "# frame,id,x,y,w,h\n# nothing yet\n"))) == 0


def test_error_after_a_comment_line_names_the_right_line(tmp_path):
    path = write_gt(tmp_path, "# header\n1,1,0,0,5,5,1,1,1\n2,1.5,0,0,5,5,1,1,1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert str(err.value) == f"{path}:3: track id must be an integer: '2,1.5,0,0,5,5,1,1,1'"


def test_problem_after_a_comment_line_names_the_right_line(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_text="# header\n1,1,0,0,5,5,1,1,1\n2,1,0,0,-5,5,1,1,1\n")
    seq = Sequence.open(seq_dir)
    assert seq.summary()["problems"] == [f"{seq_dir / 'gt' / 'gt.txt'}:3: negative box width or height, row dropped"]


def test_crlf_and_bom(tmp_path):
    path = write_gt(tmp_path, "\ufeff1,1,0,0,5,5,1,1,1\r\n2,1,0,0,5,5,1,1,1\r\n".encode("utf-8"))
    table = read_gt(path)
    np.testing.assert_array_equal(table.frame, [1, 2])
    np.testing.assert_array_equal(table.line, [1, 2])


@pytest.mark.parametrize("text", ["", "\n\n", "  \n\t\n"])
def test_empty_file_gives_an_empty_table(tmp_path, text):
    table = read_gt(write_gt(tmp_path, text))
    assert len(table) == 0
    assert table.xywh.shape == (0, 4) and table.line.shape == (0,)


def test_too_few_columns_first_line(tmp_path):
    path = write_gt(tmp_path, "1,1,10,10,5\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert (err.value.path, err.value.line) == (path, 1)
    assert str(err.value).startswith(f"{path}:1: expected at least 6 comma-separated columns")
    assert "got 5: '1,1,10,10,5'" in str(err.value)


def test_too_few_columns_in_every_line_fast_path_accepts_then_diagnoses(tmp_path):
    # Every line has 5 columns: numpy parses it fine, the column check must still refuse it.
    path = write_gt(tmp_path, "1,1,10,10,5\n2,1,10,10,5\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert (err.value.path, err.value.line) == (path, 1)
    assert "expected at least 6" in str(err.value)


def test_too_few_columns_later_line(tmp_path):
    path = write_gt(tmp_path, "1,1,0,0,5,5,1,1,1\n\n2,1,0,0,5,5,1,1,1\n3,1,0,0\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert err.value.line == 4
    assert str(err.value).startswith(f"{path}:4: expected at least 6 comma-separated columns")
    assert "got 4" in str(err.value)


def test_non_number_cell_names_line_and_cell(tmp_path):
    path = write_gt(tmp_path, "1,1,0,0,5,5,1,1,1\n2,1,0,abc,5,5,1,1,1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert str(err.value) == f"{path}:2: column 4 is not a number: 'abc'"


def test_empty_cell_is_not_a_number(tmp_path):
    path = write_gt(tmp_path, "1,1,0,0,5,5,1,1,1\n2,1,0,0,5,5,,1,1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert str(err.value) == f"{path}:2: column 7 is not a number: ''"


def test_inconsistent_column_count(tmp_path):
    path = write_gt(tmp_path, "1,1,0,0,5,5,1,1,1\n2,1,0,0,5,5,1,1,1\n3,1,0,0,5,5,1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert (err.value.path, err.value.line) == (path, 3)
    assert str(err.value) == f"{path}:3: got 7 columns, expected 9 like the first line: '3,1,0,0,5,5,1'"


@pytest.mark.parametrize("cell", ["nan", "inf", "-inf"])
def test_non_finite_cell(tmp_path, cell):
    path = write_gt(tmp_path, f"1,1,0,0,5,5,1,1,1\n2,1,0,0,{cell},5,1,1,1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert str(err.value) == f"{path}:2: column 5 is not a finite number: '2,1,0,0,{cell},5,1,1,1'"


def test_fractional_frame_or_id(tmp_path):
    path = write_gt(tmp_path, "1,1,0,0,5,5,1,1,1\n1.5,1,0,0,5,5,1,1,1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert str(err.value) == f"{path}:2: frame must be an integer: '1.5,1,0,0,5,5,1,1,1'"
    path = write_gt(tmp_path, "1,1,0,0,5,5,1,1,1\n\n2,2.5,0,0,5,5,1,1,1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert str(err.value) == f"{path}:3: track id must be an integer: '2,2.5,0,0,5,5,1,1,1'"


def test_integer_valued_floats_are_fine(tmp_path):
    table = read_gt(write_gt(tmp_path, "1.0,2.000,0,0,5,5,1,1,1\n"))
    assert (table.frame[0], table.track_id[0]) == (1, 2)


def test_not_utf8_is_a_read_error(tmp_path):
    path = write_gt(tmp_path, b"1,1,0,0,5,5,1,1,1\n\xff\xfe,\x80\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert err.value.path == path
    assert str(err.value).startswith(f"{path}: cannot read gt file:")


def test_missing_file_is_a_read_error(tmp_path):
    path = tmp_path / "nope.txt"
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert err.value.path == path and "cannot read gt file" in str(err.value)


def test_parse_error_through_sequence_names_gt_file(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_text="1,1,0,0,5,5,1,1,1\n2,1,x,0,5,5,1,1,1\n")
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    assert str(err.value) == f"{seq_dir / 'gt' / 'gt.txt'}:2: column 3 is not a number: 'x'"


def test_100k_rows_parse_on_the_fast_path(tmp_path, monkeypatch):
    n = 100_000
    rng = np.random.default_rng(0)
    frame = np.arange(n) // 100 + 1
    track = np.arange(n) % 100
    xywh = np.round(rng.uniform(0, 500, (n, 4)), 2)
    vis = np.round(rng.uniform(0, 1, n), 3)
    lines = [
        f"{f},{t},{x:.2f},{y:.2f},{w:.2f},{h:.2f},{t % 2},{t % 13 + 1},{v:.3f}"
        for f, t, (x, y, w, h), v in zip(frame.tolist(), track.tolist(), xywh.tolist(), vis.tolist())
    ]
    path = write_gt(tmp_path, "\n".join(lines) + "\n")

    def no_slow_path(*args, **kwargs):
        raise AssertionError("a valid file must not need the line-by-line diagnosis")

    monkeypatch.setattr(gt_module, "_diagnose", no_slow_path)
    table = read_gt(path)
    assert len(table) == n
    np.testing.assert_array_equal(table.frame, frame)
    np.testing.assert_array_equal(table.track_id, track)
    np.testing.assert_allclose(table.xywh, xywh)
    np.testing.assert_array_equal(table.flag, track % 2)
    np.testing.assert_array_equal(table.cls, track % 13 + 1)
    np.testing.assert_allclose(table.visibility, vis)
    np.testing.assert_array_equal(table.line, np.arange(1, n + 1))


def test_bad_line_deep_in_a_large_file_is_located(tmp_path):
    lines = [f"{i // 50 + 1},{i % 50},0,0,5,5,1,1,1" for i in range(20_000)]
    lines[15_321] = "307,21,0,0,5,oops,1,1,1"
    path = write_gt(tmp_path, "\n".join(lines) + "\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert str(err.value) == f"{path}:15322: column 6 is not a number: 'oops'"


# ---------------------------------------------------------------- rows dropped by Sequence


def open_seq(tmp_path, make_sequence, rows, n_frames=3, **kwargs) -> Sequence:
    return Sequence.open(make_sequence(tmp_path, "S", n_frames, gt_rows=rows), **kwargs)


def gt_of(seq: Sequence) -> str:
    return str(seq.path / "gt" / "gt.txt")


def test_negative_width_or_height_dropped_counted_and_reported(tmp_path, make_sequence):
    rows = [
        (1, 1, 0, 0, 10, 10, 1, 1, 1),
        (1, 2, 0, 0, -10, 10, 1, 1, 1),  # line 2
        (2, 1, 0, 0, 10, 10, 1, 1, 1),
        (2, 2, 5, 5, 10, -1, 1, 1, 1),  # line 4
    ]
    seq = open_seq(tmp_path, make_sequence, rows)
    assert seq.rows_total == 4 and seq.rows_kept == 2
    assert seq.drops.counts == {"negative size": 2}
    assert seq.summary()["dropped"] == {"negative size": 2}
    assert seq.summary()["problems"] == [f"{gt_of(seq)}:2: negative box width or height, row dropped (2 rows)"]
    assert seq.problems[0].line == 2 and seq.problems[0].count == 2
    assert seq.boxes(1).track_id.tolist() == [1] and seq.boxes(2).track_id.tolist() == [1]


def test_single_negative_row_problem_has_no_count_suffix(tmp_path, make_sequence):
    rows = [(1, 1, 0, 0, 10, 10, 1, 1, 1), (1, 2, 0, 0, 10, -3, 1, 1, 1)]
    seq = open_seq(tmp_path, make_sequence, rows)
    assert seq.summary()["problems"] == [f"{gt_of(seq)}:2: negative box width or height, row dropped"]


@pytest.mark.parametrize("bad_frame", [0, -3])
def test_frame_below_one_dropped_counted_and_reported(tmp_path, make_sequence, bad_frame):
    rows = [(1, 1, 0, 0, 10, 10, 1, 1, 1), (2, 1, 0, 0, 10, 10, 1, 1, 1), (bad_frame, 7, 0, 0, 10, 10, 1, 1, 1)]
    seq = open_seq(tmp_path, make_sequence, rows)
    assert seq.rows_kept == 2
    assert seq.drops.counts == {"frame < 1": 1}
    assert seq.summary()["problems"] == [
        f"{gt_of(seq)}:3: frame number < 1 (gt frames are 1-based), row dropped"
    ]


def test_frame_beyond_last_image_dropped_counted_and_reported(tmp_path, make_sequence):
    rows = [
        (1, 1, 0, 0, 10, 10, 1, 1, 1),
        (3, 1, 0, 0, 10, 10, 1, 1, 1),
        (4, 1, 0, 0, 10, 10, 1, 1, 1),  # line 3: 3 images only
        (9, 1, 0, 0, 10, 10, 1, 1, 1),
    ]
    seq = open_seq(tmp_path, make_sequence, rows, n_frames=3)
    assert seq.rows_kept == 2
    assert seq.drops.counts == {"no image for frame": 2}
    assert seq.summary()["problems"] == [
        f"{gt_of(seq)}:3: frame number has no image (images cover frames up to 3), row dropped (2 rows)"
    ]
    assert [f.frame for f in seq.frames()] == [1, 2, 3]


def test_strict_turns_a_gt_problem_into_an_error_with_line(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_rows=[(1, 1, 0, 0, 5, 5, 1, 1, 1), (0, 1, 0, 0, 5, 5, 1, 1, 1)])
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir, strict=True)
    assert (err.value.path, err.value.line) == (seq_dir / "gt" / "gt.txt", 2)
    assert str(err.value) == (
        f"{seq_dir / 'gt' / 'gt.txt'}:2: frame number < 1 (gt frames are 1-based), row dropped (--strict)"
    )


def test_duplicate_frame_and_id_keeps_first_drops_later(tmp_path, make_sequence):
    rows = [
        (1, 5, 1, 1, 10, 10, 1, 1, 1),  # line 1: kept
        (1, 6, 2, 2, 10, 10, 1, 1, 1),
        (2, 5, 3, 3, 10, 10, 1, 1, 1),  # same id, other frame: not a duplicate
        (1, 5, 20, 20, 5, 5, 1, 1, 1),  # line 4: duplicate of line 1
        (1, 5, 30, 30, 5, 5, 1, 1, 1),  # line 5: duplicate of line 1
    ]
    seq = open_seq(tmp_path, make_sequence, rows)
    assert seq.rows_total == 5 and seq.rows_kept == 3
    assert seq.drops.counts == {"duplicate (frame, id)": 2}
    assert seq.summary()["problems"] == [
        f"{gt_of(seq)}:4: duplicate (frame, track id), later row dropped (2 rows)"
    ]
    b = seq.boxes(1)
    assert b.track_id.tolist() == [5, 6]
    np.testing.assert_array_equal(b.xywh[0], [1, 1, 10, 10])  # the first occurrence's box
    assert seq.boxes(2).track_id.tolist() == [5]


def test_empty_gt_file_is_a_problem_with_zero_rows(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_text="")
    seq = Sequence.open(seq_dir)
    assert seq.has_gt
    assert seq.rows_total == 0 and seq.rows_kept == 0
    assert seq.summary()["problems"] == [
        f"{seq_dir / 'gt' / 'gt.txt'}: gt file is empty: no boxes, so no labels for this sequence"
    ]
    assert seq.summary()["frames_with_boxes"] == 0 and seq.summary()["dropped"] == {}
    assert [len(f.boxes) for f in seq.frames()] == [0, 0]
    with pytest.raises(DataError, match=r"gt\.txt: gt file is empty.*\(--strict\)"):
        Sequence.open(seq_dir, strict=True)


def test_every_drop_reason_is_counted_once(tmp_path, make_sequence):
    # A row that qualifies for several reasons is counted under the first only.
    rows = [
        (1, 1, 0, 0, 10, 10, 1, 1, 1),
        (0, 2, 0, 0, -1, 10, 0, 1, 1),  # negative size (also frame 0, flag 0)
        (9, 3, 0, 0, 10, 10, 0, 1, 1),  # no image (also flag 0)
        (1, 4, 0, 0, 10, 10, 0, 1, 1),  # ignore flag
    ]
    seq = open_seq(tmp_path, make_sequence, rows)
    assert seq.drops.counts == {"negative size": 1, "no image for frame": 1, "ignore flag": 1}
    assert seq.drops.total == 3 == seq.rows_total - seq.rows_kept


# ---------------------------------------------------------------- column counts (issue 9, item 11)


def gt_path_of(seq_dir: Path) -> Path:
    return seq_dir / "gt" / "gt.txt"


def test_six_column_gt_is_an_error_naming_file_line_and_the_opt_in(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_text="1,1,0,0,10,10\n2,1,1,1,10,10\n")
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    path = gt_path_of(seq_dir)
    assert (err.value.path, err.value.line) == (path, 1)
    assert str(err.value) == (
        f"{path}:1: expected at least 9 comma-separated columns (frame,id,x,y,w,h,flag,class,visibility), "
        "got 6: '1,1,0,0,10,10'; a 6-column file (det-style or a truncated export) has no flag/class/visibility: "
        "pass --gt-columns 6 (BoxFilter(gt_columns=6)) to read the missing columns as 1"
    )


def test_six_column_gt_is_read_as_flag_class_visibility_one_when_asked(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_text="1,1,0,0,10,10\n2,1,1,1,10,10\n")
    seq = Sequence.open(seq_dir, BoxFilter(gt_columns=6))
    assert seq.rows_kept == 2 and seq.classes_seen == {1: 2}
    assert seq.boxes(2).visibility.tolist() == [1.0]


@pytest.mark.parametrize("ncols, missing", [(7, "class/visibility"), (8, "visibility")])
def test_seven_and_eight_column_gt_need_the_opt_in_too(tmp_path, make_sequence, ncols, missing):
    line = ",".join(["1", "1", "0", "0", "10", "10", "1", "3"][:ncols])
    seq_dir = make_sequence(tmp_path, "S", 1, gt_text=f"# exported\n{line}\n")
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    assert err.value.line == 2
    assert f"got {ncols}: {line!r}; a {ncols}-column file" in str(err.value) and f"has no {missing}:" in str(err.value)
    assert f"--gt-columns {ncols}" in str(err.value)
    seq = Sequence.open(seq_dir, BoxFilter(gt_columns=ncols))
    assert seq.rows_kept == 1
    assert seq.boxes(1).cls.tolist() == [3 if ncols == 8 else 1]


def test_gt_columns_is_a_minimum_nine_columns_still_read_fully(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 1, gt_rows=[(1, 1, 0, 0, 10, 10, 1, 7, 0.5)])
    seq = Sequence.open(seq_dir, BoxFilter(gt_columns=6))
    assert seq.boxes(1).cls.tolist() == [7] and seq.boxes(1).visibility.tolist() == [0.5]


def test_a_short_line_among_nine_column_lines_names_that_line(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_text="1,1,0,0,10,10,1,1,1\n2,1,0,0,10,10\n")
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    assert err.value.line == 2 and "got 6 columns, expected 9 like the first line" in str(err.value)


def test_mot15_style_ten_columns_with_minus_ones_still_work(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_text="1,1,1367,3,73,25,1,-1,-1,-1\n2,1,1,1,10,10,1,-1,-1,-1\n", width=1920, height=1080)
    seq = Sequence.open(seq_dir)
    assert seq.rows_kept == 2 and seq.classes_seen == {-1: 2}
    assert seq.boxes(1).visibility.tolist() == [-1.0]


@pytest.mark.parametrize("value", [5, 10, 0, 6.5])
def test_box_filter_gt_columns_is_checked(value):
    with pytest.raises(ConfigError, match=r"gt_columns=.* must be 6, 7, 8 or 9"):
        BoxFilter(gt_columns=value)


@pytest.mark.parametrize("name, value", [("min_size", -1.0), ("min_size", float("nan")), ("min_visibility", float("inf"))])
def test_box_filter_sizes_are_checked(name, value):
    with pytest.raises(ConfigError, match=f"{name}=.* must be a finite number >= 0"):
        BoxFilter(**{name: value})


def test_gt_columns_only_enters_the_description_when_set():
    assert "gt_columns" not in BoxFilter().describe()  # existing shards keep their configuration hash
    assert BoxFilter(gt_columns=6).describe()["gt_columns"] == 6


def test_cli_datasets_six_columns_error_and_opt_in(tmp_path, make_sequence):
    from click.testing import CliRunner

    from labelgen.cli import main

    seq_dir = make_sequence(tmp_path, "S", 2, gt_text="1,1,0,0,10,10\n")
    res = CliRunner().invoke(main, ["datasets", str(tmp_path)])
    assert res.exit_code == 2
    assert f"error: {gt_path_of(seq_dir)}:1: expected at least 9 comma-separated columns" in res.output
    assert "--gt-columns 6" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(main, ["datasets", str(tmp_path), "--gt-columns", "6"])
    assert res.exit_code == 0, res.output
    assert "1 total, 1 kept in 1 frames" in res.output
    res = CliRunner().invoke(main, ["datasets", str(tmp_path), "--gt-columns", "5"])
    assert res.exit_code == 2 and "--gt-columns" in res.output


def test_cli_run_takes_gt_columns_too(tmp_path, make_sequence):
    from click.testing import CliRunner

    from labelgen.cli import main

    make_sequence(tmp_path / "data", "S", 3, gt_text="1,1,5,5,20,20\n2,1,5,5,20,20\n3,1,5,5,20,20\n")
    args = ["run", str(tmp_path / "data"), "--out", str(tmp_path / "out"), "--depth", "groundplane", "--segmenter", "box"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code != 0 and "expected at least 9 comma-separated columns" in res.output
    assert not (tmp_path / "out" / "S.h5").exists()
    res = CliRunner().invoke(main, args + ["--gt-columns", "6"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "out" / "S.h5").is_file()


# ---------------------------------------------------------------- values that would be silently wrong


def test_fractional_flag_is_an_error_not_a_silent_zero(tmp_path):
    # det.txt's confidence where the flag goes: int() would make 0.98 an ignore flag.
    path = write_gt(tmp_path, "1,-1,10,10,5,5,0.98,-1,-1,-1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert str(err.value) == f"{path}:1: flag must be an integer (a detection file's confidence?): '1,-1,10,10,5,5,0.98,-1,-1,-1'"


def test_fractional_class_is_an_error(tmp_path):
    path = write_gt(tmp_path, "1,1,10,10,5,5,1,1,1\n2,1,10,10,5,5,1,2.5,1\n")
    with pytest.raises(DataError, match=r"gt\.txt:2: class must be an integer"):
        read_gt(path)


@pytest.mark.parametrize("column, name", [(0, "frame"), (1, "track id"), (7, "class")])
@pytest.mark.parametrize("value", ["2147483648", "-3000000000", "1e20"])
def test_values_beyond_int32_are_errors_not_wrapped(tmp_path, column, name, value):
    cells = ["1", "1", "0", "0", "5", "5", "1", "1", "1"]
    cells[column] = value
    path = write_gt(tmp_path, "1,2,0,0,5,5,1,1,1\n" + ",".join(cells) + "\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert err.value.line == 2 and f"{name} " in str(err.value) and "is out of range (at most 2147483647 in magnitude)" in str(err.value)


@pytest.mark.parametrize("cell", ["1_0", "\u0661", "0x10", "1d5"])
def test_numbers_python_would_take_but_numpy_refuses_are_located(tmp_path, cell):
    path = write_gt(tmp_path, f"1,1,0,0,5,5,1,1,1\n2,1,0,0,{cell},5,1,1,1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert str(err.value) == f"{path}:2: column 5 is not a number: {cell!r}"


def test_form_feed_does_not_shift_line_numbers(tmp_path):
    # str.splitlines() would count \f and \x1c as line breaks; an editor does not.
    path = write_gt(tmp_path, "1,1,0,0,5,5,1,1,1\f\n2,1,0,0,5,5,1,1,1\n3,1,x,0,5,5,1,1,1\n")
    with pytest.raises(DataError) as err:
        read_gt(path)
    assert err.value.line == 3


def test_negative_track_id_dropped_counted_and_reported(tmp_path, make_sequence):
    rows = [(1, 1, 0, 0, 10, 10, 1, 1, 1), (1, -1, 0, 0, 10, 10, 1, 1, 1), (2, -1, 5, 5, 10, 10, 1, 1, 1), (2, 0, 1, 1, 5, 5, 1, 1, 1)]
    seq = open_seq(tmp_path, make_sequence, rows)
    assert seq.drops.counts == {"negative track id": 2}
    assert seq.summary()["problems"] == [
        f"{gt_of(seq)}:2: negative track id (gt ids are >= 0; -1 marks an untracked detection), row dropped (2 rows)"
    ]
    assert seq.boxes(2).track_id.tolist() == [0]


def test_duplicates_are_exact_even_for_large_ids(tmp_path, make_sequence):
    # The old (frame << 32) + id key made frame 1, id 2**32 - 1 ... collide; ids are now compared as pairs.
    rows = [(1, 2147483647, 0, 0, 10, 10, 1, 1, 1), (2, 2147483647, 0, 0, 10, 10, 1, 1, 1), (1, 0, 0, 0, 10, 10, 1, 1, 1)]
    seq = open_seq(tmp_path, make_sequence, rows)
    assert seq.rows_kept == 3 and seq.drops.counts == {}


@pytest.mark.parametrize(
    "box",
    [
        (5, 5, 1e-7, 10),  # float32 rounds 5 + 1e-7 back to 5: no pixel column
        (64 - 1e-9, 5, 10, 10),  # starts a hair left of the right edge
        (5, 48, 10, 10),  # on the bottom edge
    ],
)
def test_slivers_without_a_pixel_are_dropped_as_zero_area(tmp_path, make_sequence, box):
    rows = [(1, 1, 0, 0, 10, 10, 1, 1, 1), (1, 2, *box, 1, 1, 1)]
    seq = open_seq(tmp_path, make_sequence, rows)
    assert seq.drops.counts == {"outside image or zero area": 1}
    assert seq.boxes(1).track_id.tolist() == [1]
