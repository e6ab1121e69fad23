"""Sequence: frame numbering per dataset family, box filters, clipping, frames() and summary()."""

from __future__ import annotations

import types
from pathlib import Path

import numpy as np
import pytest

from labelgen.errors import DataError
from labelgen.mot import Boxes, BoxFilter, Sequence
from labelgen.mot import images as images_module
from labelgen.mot import sequence as sequence_module
from conftest import frame_colour


def row(frame, tid, x=1, y=1, w=10, h=10, flag=1, cls=1, vis=1.0):
    return (frame, tid, x, y, w, h, flag, cls, vis)


# ---------------------------------------------------------------- dataset families


def test_mot17_six_digit_names_nine_columns(tmp_path, make_sequence):
    rows = [
        row(1, 1, cls=1, vis=0.9),
        row(1, 2, flag=0, cls=7),  # static person, ignore flag
        row(2, 1, cls=1, vis=0.5),
        row(2, 3, cls=2, vis=0.2),
        row(3, 4, flag=0, cls=8),
    ]
    seq = Sequence.open(make_sequence(tmp_path, "MOT17-02-FRCNN", 3, gt_rows=rows, split="train"))
    assert [p.name for p in seq.image_paths] == ["000001.jpg", "000002.jpg", "000003.jpg"]
    assert seq.numbering == "name"
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2, 3])
    assert seq.split == "train" and seq.name == "MOT17-02-FRCNN" and seq.has_gt
    assert seq.rows_total == 5 and seq.rows_kept == 3
    assert seq.drops.counts == {"ignore flag": 2}
    assert seq.problems == []  # the ignore flag is normal data, not a problem
    assert seq.classes_seen == {1: 2, 2: 1, 7: 1, 8: 1}
    assert seq.classes_kept == {1: 2, 2: 1}
    b = seq.boxes(2)
    assert b.track_id.tolist() == [1, 3]
    assert b.cls.tolist() == [1, 2]  # class stored
    np.testing.assert_allclose(b.visibility, [0.5, 0.2])
    assert len(seq.boxes(3)) == 0


def test_keep_ignored_keeps_flag_zero_rows(tmp_path, make_sequence):
    rows = [row(1, 1), row(1, 2, flag=0, cls=7), row(2, 3, flag=0, cls=8)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 2, gt_rows=rows), BoxFilter(keep_ignored=True))
    assert seq.rows_kept == 3 and seq.drops.counts == {}
    assert seq.boxes(1).cls.tolist() == [1, 7]
    assert seq.boxes(2).track_id.tolist() == [3]


def test_class_filter(tmp_path, make_sequence):
    rows = [row(1, 1, cls=1), row(1, 2, cls=2), row(1, 3, cls=7), row(1, 4, cls=1, flag=0)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 1, gt_rows=rows), BoxFilter(classes=frozenset({1, 7})))
    assert seq.boxes(1).track_id.tolist() == [1, 3]
    # the ignore flag is applied before the class filter; each row is counted once
    assert seq.drops.counts == {"ignore flag": 1, "class filter": 1}
    assert seq.classes_seen == {1: 2, 2: 1, 7: 1} and seq.classes_kept == {1: 1, 7: 1}


def test_min_visibility_keeps_rows_at_the_threshold(tmp_path, make_sequence):
    rows = [row(1, 1, vis=0.0), row(1, 2, vis=0.249), row(1, 3, vis=0.25), row(1, 4, vis=1.0)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 1, gt_rows=rows), BoxFilter(min_visibility=0.25))
    assert seq.boxes(1).track_id.tolist() == [3, 4]
    assert seq.drops.counts == {"visibility": 2}


def test_min_size_uses_the_clipped_box(tmp_path, make_sequence):
    rows = [
        row(1, 1, x=1, y=1, w=8, h=20),  # kept: exactly 8 wide
        row(1, 2, x=1, y=1, w=7.5, h=20),  # too narrow
        row(1, 3, x=1, y=1, w=20, h=7),  # too short
        row(1, 4, x=-12, y=1, w=20, h=20),  # 20 wide, but only 8 inside the image: kept
        row(1, 5, x=-13, y=1, w=20, h=20),  # 7 inside: too small
        row(1, 6, x=60, y=1, w=20, h=20),  # 4 inside (image is 64 wide): too small
    ]
    seq = Sequence.open(make_sequence(tmp_path, "S", 1, 64, 48, gt_rows=rows), BoxFilter(min_size=8))
    assert seq.boxes(1).track_id.tolist() == [1, 4]
    assert seq.drops.counts == {"too small": 4}


def test_box_filter_describe():
    assert BoxFilter().describe() == {"keep_ignored": False, "classes": None, "min_visibility": 0.0, "min_size": 0.0}
    assert BoxFilter(True, frozenset({7, 1}), 0.5, 4).describe()["classes"] == [1, 7]


def test_dancetrack_eight_digit_names(tmp_path, make_sequence):
    rows = [row(f, t) for f in (1, 2, 3) for t in (1, 2)]
    seq = Sequence.open(make_sequence(tmp_path, "dancetrack0001", 3, digits=8, gt_rows=rows))
    assert [p.name for p in seq.image_paths] == ["00000001.jpg", "00000002.jpg", "00000003.jpg"]
    assert seq.numbering == "name"
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2, 3])
    assert seq.rows_kept == 6 and seq.drops.counts == {}
    assert seq.classes_seen == {1: 6} == seq.classes_kept
    assert [f.boxes.track_id.tolist() for f in seq.frames()] == [[1, 2]] * 3


def test_sportsmot_id_zero_and_spaces_after_commas(tmp_path, make_sequence):
    text = "1, 0, 10, 20, 30, 20, 1, 1, 1\n1, 1, 5, 5, 8, 8, 1, 1, 1\n2, 0, 11, 21, 30, 20, 1, 1, 1\n"
    seq = Sequence.open(make_sequence(tmp_path, "v_-6Os86HzwCs_c001", 2, gt_text=text))
    assert seq.rows_kept == 3 and seq.drops.counts == {}
    b1 = seq.boxes(1)
    assert b1.track_id.tolist() == [0, 1]  # id 0 is a real track
    np.testing.assert_array_equal(b1.xywh[0], [10, 20, 30, 20])
    assert seq.boxes(2).track_id.tolist() == [0]


def test_quadtrack_zero_based_names_are_numbered_from_zero(tmp_path, make_sequence):
    rows = [row(1, 1, x=100, w=50), row(2, 1, x=110, w=50), row(3, 1, x=2040, w=30)]
    seq_dir = make_sequence(tmp_path, "quad-01", 3, 2048, 480, first_index=0, gt_rows=rows)
    seq = Sequence.open(seq_dir)
    assert seq.numbering == "name"
    assert seq.size == (2048, 480)
    assert [p.name for p in seq.image_paths] == ["000000.jpg", "000001.jpg", "000002.jpg"]
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2, 3])
    frames = list(seq.frames())
    assert [(f.index, f.frame, f.image_path.name) for f in frames] == [
        (0, 1, "000000.jpg"),
        (1, 2, "000001.jpg"),
        (2, 3, "000002.jpg"),
    ]
    np.testing.assert_array_equal(frames[0].boxes.xywh, [[100, 1, 50, 10]])  # gt frame 1 -> 000000.jpg
    np.testing.assert_array_equal(frames[2].boxes.xywh, [[2040, 1, 8, 10]])  # clipped at 2048
    assert frames[2].boxes.clipped.tolist() == [True]
    assert frames[0].load_image().shape == (480, 2048, 3)
    assert seq.drops.counts == {} and seq.problems == []
    assert seq.notes == ["image numbers start at 0 (000000.jpg): frame = image number + 1"]
    assert seq.summary()["numbering"] == "name" and seq.summary()["size"] == "2048x480"


def test_zero_based_names_with_a_gap_keep_the_gap(tmp_path, make_sequence):
    # A frame's number is its own: 000003.jpg is frame 4 in a 0-based sequence, whatever its position.
    seq = Sequence.open(
        make_sequence(tmp_path, "S", 3, image_names=[0, 1, 3], gt_rows=[row(3, 1), row(4, 2)])
    )
    assert seq.numbering == "name"
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2, 4])
    assert seq.frame_at(2).frame == 4 and seq.frame_at(2).image_path.name == "000003.jpg"
    assert seq.frame_at(2).boxes.track_id.tolist() == [2]
    assert seq.drops.counts == {"no image for frame": 1}  # gt frame 3 (000002.jpg) is not on disk


def test_one_based_names_with_a_gap_keep_the_gap(tmp_path, make_sequence):
    rows = [row(1, 1), row(2, 1), row(3, 1), row(4, 1)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 3, image_names=[1, 2, 4], gt_rows=rows))
    assert seq.numbering == "name"
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2, 4])
    assert [(f.index, f.frame, f.image_path.name) for f in seq.frames()] == [
        (0, 1, "000001.jpg"),
        (1, 2, "000002.jpg"),
        (2, 4, "000004.jpg"),
    ]
    assert seq.frame_at(2).boxes.track_id.tolist() == [1]
    # gt frame 3 has no image: dropped and reported, not shifted onto 000004.jpg
    assert seq.drops.counts == {"no image for frame": 1}
    assert seq.summary()["problems"] == [
        f"{seq.path / 'gt' / 'gt.txt'}:3: frame number has no image (images cover frames up to 4), row dropped"
    ]


def test_non_numeric_names_use_position(tmp_path, make_sequence):
    seq = Sequence.open(make_sequence(tmp_path, "S", 3, image_names=["frame_b", "frame_a", "frame_c"]))
    assert seq.numbering == "position"
    assert [p.name for p in seq.image_paths] == ["frame_a.jpg", "frame_b.jpg", "frame_c.jpg"]
    assert seq.notes == [
        "image names carry no frame numbers ('frame_a.jpg', 'frame_b.jpg' and 1 more): frame k is the k-th image "
        "in sorted order"
    ]


def test_unpadded_numbers_of_unequal_width_are_numbered_by_value(tmp_path, make_sequence):
    rows = [row(2, 1), row(10, 2)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 3, image_names=["1", "2", "10"], gt_rows=rows))
    assert seq.numbering == "name"
    assert [p.name for p in seq.image_paths] == ["1.jpg", "2.jpg", "10.jpg"]
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2, 10])
    assert seq.boxes(10).track_id.tolist() == [2] and seq.frame_at(2).boxes.track_id.tolist() == [2]


def test_unpadded_single_digit_names_are_fine(tmp_path, make_sequence):
    seq = Sequence.open(make_sequence(tmp_path, "S", 3, image_names=["1", "2", "3"]))
    assert seq.numbering == "name"
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2, 3])


def test_other_files_in_the_image_dir_are_left_out_and_listed(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2)
    (seq_dir / "img1" / "Thumbs.db").write_bytes(b"x")
    (seq_dir / "img1" / "notes.txt").write_text("hi")
    (seq_dir / "img1" / "000009.jpg.bak").write_bytes(b"x")
    (seq_dir / "img1" / "sub.jpg").mkdir()
    seq = Sequence.open(seq_dir)
    assert [p.name for p in seq.image_paths] == ["000001.jpg", "000002.jpg"]
    assert [str(p) for p in seq.problems] == [
        f"{seq_dir / 'img1'}: left out 4 file(s) that are not images of the naming pattern ######.jpg: "
        "'000009.jpg.bak', 'Thumbs.db', 'notes.txt', 'sub.jpg/'"
    ]


def _clutter(img: Path) -> None:
    """What real folders hold: a copy, macOS resource forks, Windows thumbnails."""
    (img / "000001 (copy).jpg").write_bytes((img / "000001.jpg").read_bytes())
    (img / "._000001.jpg").write_bytes(b"\x00\x05\x16\x07 resource fork")
    (img / "._000002.jpg").write_bytes(b"\x00\x05\x16\x07 resource fork")
    (img / "thumbs.db").write_bytes(b"x")


def test_stray_files_never_shift_a_label_onto_another_image(tmp_path, make_sequence):
    rows = [row(1, 1, x=1), row(2, 2, x=2), row(3, 3, x=3), row(4, 4, x=4)]
    seq_dir = make_sequence(tmp_path, "S", 4, gt_rows=rows)
    _clutter(seq_dir / "img1")
    seq = Sequence.open(seq_dir)
    assert seq.numbering == "name" and seq.pattern == "######.jpg"
    assert [(f.frame, f.image_path.name, f.boxes.track_id.tolist()) for f in seq.frames()] == [
        (1, "000001.jpg", [1]), (2, "000002.jpg", [2]), (3, "000003.jpg", [3]), (4, "000004.jpg", [4]),
    ]
    for frame in seq.frames():  # each label on its own image: the image's colour is its position's
        np.testing.assert_allclose(frame.load_image()[0, 0], frame_colour(frame.frame - 1)[:3], atol=3)
    assert [str(p) for p in seq.problems] == [
        f"{seq_dir / 'img1'}: left out 4 file(s) that are not images of the naming pattern ######.jpg: "
        "'._000001.jpg', '._000002.jpg', '000001 (copy).jpg', 'thumbs.db'"
    ]
    with pytest.raises(DataError, match="left out 4 file"):
        Sequence.open(seq_dir, strict=True)


def test_many_left_out_files_are_listed_once_with_a_count(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2)
    for k in range(9):  # more resource forks than images: hidden files never count
        (seq_dir / "img1" / f"._{k:06d}.jpg").write_bytes(b"x")
    seq = Sequence.open(seq_dir)
    assert len(seq.problems) == 1
    assert str(seq.problems[0]).endswith(
        "left out 9 file(s) that are not images of the naming pattern ######.jpg: '._000000.jpg', '._000001.jpg', "
        "'._000002.jpg', '._000003.jpg', '._000004.jpg' and 4 more"
    )


def test_two_images_with_one_number_are_an_error_naming_both(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, image_names=["000001", "000002", "0000001"])
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    assert str(err.value) == f"{seq_dir / 'img1'}: images '0000001.jpg' and '000001.jpg' both have frame number 1"


def test_names_with_a_fixed_prefix_are_numbered_by_the_number_that_varies(tmp_path, make_sequence):
    names = [f"cam1_v2_{k:05d}" for k in (1, 2, 4)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 3, image_names=names, gt_rows=[row(4, 7)]))
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2, 4])
    assert seq.pattern == "cam1_v2_#####.jpg" and seq.frame_at(2).boxes.track_id.tolist() == [7]


def test_names_that_vary_in_two_numbers_are_an_error(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, image_names=["cam1_000001", "cam2_000002"])
    with pytest.raises(DataError, match="image names differ in more than one number"):
        Sequence.open(seq_dir)


def test_a_broken_image_link_is_named(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_rows=[row(1, 1), row(3, 1)])
    (seq_dir / "img1" / "000003.jpg").symlink_to(tmp_path / "gone.jpg")
    seq = Sequence.open(seq_dir)
    assert f"{seq_dir / 'img1' / '000003.jpg'}: cannot read image: broken symbolic link" in [str(p) for p in seq.problems]
    assert seq.drops.counts == {"no image for frame": 1}


def test_an_unlistable_image_folder_is_one_error(tmp_path, make_sequence):
    import os

    if os.geteuid() == 0:
        pytest.skip("root lists any folder")
    seq_dir = make_sequence(tmp_path, "S", 2)
    (seq_dir / "img1").chmod(0o000)
    try:
        with pytest.raises(DataError, match="cannot list the image folder: Permission denied"):
            Sequence.open(seq_dir)
    finally:
        (seq_dir / "img1").chmod(0o755)


def test_a_gt_path_that_is_a_folder_is_an_error_not_a_test_split(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2)
    (seq_dir / "gt" / "gt.txt").mkdir(parents=True)
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    assert str(err.value) == (
        f"{seq_dir / 'gt' / 'gt.txt'}: gt file is not a file (a folder?): labels need a gt.txt with one box per line"
    )


def test_a_gt_link_to_nothing_is_an_error(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2)
    (seq_dir / "gt").mkdir()
    (seq_dir / "gt" / "gt.txt").symlink_to(tmp_path / "gone.txt")
    with pytest.raises(DataError, match="gt file is a broken symbolic link"):
        Sequence.open(seq_dir)


# ---------------------------------------------------------------- test splits and seqLength


def test_test_split_without_gt(tmp_path, make_sequence):
    seq = Sequence.open(make_sequence(tmp_path, "MOT17-01-FRCNN", 2, split="test"))
    assert seq.split == "test" and not seq.has_gt and seq.gt_path is None
    assert seq.rows_total == 0 and seq.problems == []
    assert [len(f.boxes) for f in seq.frames()] == [0, 0]
    s = seq.summary()
    assert s["has_gt"] is False and s["rows_total"] == 0 and s["frames_on_disk"] == 2 and s["problems"] == []


def test_split_is_empty_outside_a_split_folder(tmp_path, make_sequence):
    assert Sequence.open(make_sequence(tmp_path, "S", 1, split="sequences")).split == ""


def test_seqlength_larger_than_images_is_a_problem_frames_still_processed(tmp_path, make_sequence):
    rows = [row(1, 1), row(2, 1)]
    seq_dir = make_sequence(tmp_path, "S", 2, gt_rows=rows, seqinfo={"seqLength": 10})
    seq = Sequence.open(seq_dir)
    assert seq.num_frames == 2 and seq.info.seq_length == 10
    assert seq.summary()["problems"] == [
        f"{seq_dir / 'seqinfo.ini'}:5: seqLength=10 but only 2 images in img1/ (processing the 2 that exist)"
    ]
    assert [len(f.boxes) for f in seq.frames()] == [1, 1]
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir, strict=True)
    assert err.value.path == seq_dir / "seqinfo.ini" and err.value.line == 5
    assert str(err.value).endswith("(processing the 2 that exist) (--strict)")


def test_seqlength_smaller_than_images_processes_the_first_seqlength(tmp_path, make_sequence):
    rows = [row(1, 1), row(2, 1), row(3, 1), row(4, 1)]
    seq_dir = make_sequence(tmp_path, "S", 4, gt_rows=rows, seqinfo={"seqLength": 2})
    seq = Sequence.open(seq_dir)
    assert [p.name for p in seq.image_paths] == ["000001.jpg", "000002.jpg"]
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2])
    assert seq.summary()["problems"][0] == (
        f"{seq_dir / 'seqinfo.ini'}:5: seqLength=2 but 4 images in img1/ (processing the first 2)"
    )
    assert seq.drops.counts == {"no image for frame": 2}
    with pytest.raises(DataError, match=r"seqinfo\.ini:5: seqLength=2 but 4 images"):
        Sequence.open(seq_dir, strict=True)


def test_no_problems_means_strict_opens(tmp_path, make_sequence):
    seq = Sequence.open(make_sequence(tmp_path, "S", 2, gt_rows=[row(1, 1)]), strict=True)
    assert seq.problems == []


# ---------------------------------------------------------------- boxes


def test_clipping_sets_flag_and_clips_coordinates(tmp_path, make_sequence):
    rows = [
        row(1, 1, x=10, y=10, w=20, h=20),  # inside
        row(1, 2, x=-5.5, y=-3, w=20, h=10),  # over the left/top edge
        row(1, 3, x=50, y=40, w=30, h=30),  # over the right/bottom edge (64x48)
        row(1, 4, x=-10, y=-10, w=100, h=100),  # over every edge
        row(1, 5, x=0, y=0, w=64, h=48),  # exactly the image: not clipped
    ]
    seq = Sequence.open(make_sequence(tmp_path, "S", 1, 64, 48, gt_rows=rows))
    b = seq.boxes(1)
    assert b.track_id.tolist() == [1, 2, 3, 4, 5]
    np.testing.assert_allclose(
        b.xywh,
        [[10, 10, 20, 20], [0, 0, 14.5, 7], [50, 40, 14, 8], [0, 0, 64, 48], [0, 0, 64, 48]],
    )
    assert b.clipped.tolist() == [False, True, True, True, False]
    assert b.xywh.dtype == np.float32 and b.track_id.dtype == np.int32 and b.cls.dtype == np.int32
    assert b.visibility.dtype == np.float32 and b.clipped.dtype == np.bool_


def test_outside_and_zero_area_boxes_are_dropped_and_counted(tmp_path, make_sequence):
    rows = [
        row(1, 1),
        row(1, 2, x=64, y=0, w=10, h=10),  # starts at the right edge
        row(1, 3, x=-20, y=0, w=20, h=10),  # ends at the left edge
        row(1, 4, x=0, y=100, w=10, h=10),  # below
        row(1, 5, x=5, y=5, w=0, h=10),  # zero width
        row(1, 6, x=5, y=5, w=10, h=0),  # zero height
    ]
    seq = Sequence.open(make_sequence(tmp_path, "S", 1, 64, 48, gt_rows=rows))
    assert seq.boxes(1).track_id.tolist() == [1]
    assert seq.drops.counts == {"outside image or zero area": 5}
    assert seq.rows_kept == 1 and seq.summary()["dropped"] == {"outside image or zero area": 5}


def test_regions_are_integer_half_open_pixel_ranges(tmp_path, make_sequence):
    rows = [row(1, 1, x=1.2, y=2.7, w=3.1, h=4.0), row(1, 2, x=60.5, y=40, w=10, h=10), row(1, 3, x=0, y=0, w=1, h=1)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 1, 64, 48, gt_rows=rows))
    regions = seq.boxes(1).regions(64, 48)
    assert regions.dtype == np.int32 and regions.shape == (3, 4)
    # floor(x) .. ceil(x + w), clipped to the image
    assert regions.tolist() == [[1, 2, 5, 7], [60, 40, 64, 48], [0, 0, 1, 1]]


def test_regions_clip_to_the_size_passed():
    boxes = Boxes(
        track_id=np.array([1], np.int32),
        xywh=np.array([[-2.5, 3.5, 100, 100]], np.float32),
        cls=np.ones(1, np.int32),
        visibility=np.ones(1, np.float32),
        clipped=np.zeros(1, bool),
    )
    assert boxes.regions(20, 10).tolist() == [[0, 3, 20, 10]]
    assert Boxes.empty().regions(20, 10).shape == (0, 4)


def test_boxes_checks_dtypes_and_lengths():
    good = dict(
        track_id=np.zeros(2, np.int32),
        xywh=np.zeros((2, 4), np.float32),
        cls=np.zeros(2, np.int32),
        visibility=np.zeros(2, np.float32),
        clipped=np.zeros(2, bool),
    )
    assert len(Boxes(**good)) == 2
    with pytest.raises(ValueError, match=r"Boxes.xywh: expected \(N, 4\) float32, got \(2, 4\) float64"):
        Boxes(**{**good, "xywh": np.zeros((2, 4))})
    with pytest.raises(ValueError, match=r"Boxes.cls: .*N=2"):
        Boxes(**{**good, "cls": np.zeros(3, np.int32)})


def test_frames_yield_boxes_sorted_by_track_id(tmp_path, make_sequence):
    rows = [row(2, 9), row(1, 7), row(2, 3), row(1, 2), row(2, 5), row(1, 11), row(1, 0)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 3, gt_rows=rows))
    got = [(f.frame, f.boxes.track_id.tolist()) for f in seq.frames()]
    assert got == [(1, [0, 2, 7, 11]), (2, [3, 5, 9]), (3, [])]
    assert seq.summary()["frames_with_boxes"] == 2


def test_box_values_follow_their_track_after_sorting(tmp_path, make_sequence):
    rows = [row(1, 9, x=9, vis=0.9, cls=2), row(1, 3, x=3, vis=0.3, cls=7)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 1, gt_rows=rows))
    b = seq.boxes(1)
    assert b.track_id.tolist() == [3, 9]
    assert b.xywh[:, 0].tolist() == [3, 9] and b.cls.tolist() == [7, 2]
    np.testing.assert_allclose(b.visibility, [0.3, 0.9])


def test_boxes_of_a_frame_without_any(tmp_path, make_sequence):
    seq = Sequence.open(make_sequence(tmp_path, "S", 2, gt_rows=[row(1, 1)]))
    empty = seq.boxes(2)
    assert len(empty) == 0 and empty.xywh.shape == (0, 4) and empty.xywh.dtype == np.float32
    assert len(seq.boxes(99)) == 0


def test_frames_are_lazy_nothing_decoded_until_load_image(tmp_path, make_sequence, monkeypatch):
    seq_dir = make_sequence(tmp_path, "S", 3, gt_rows=[row(f, 1) for f in (1, 2, 3)])
    for p in (seq_dir / "img1").iterdir():
        p.write_bytes(b"garbage, not an image")  # every image corrupt

    decoded = []
    real_imdecode = images_module.cv2.imdecode

    def counting_imdecode(*args, **kwargs):
        decoded.append(1)
        return real_imdecode(*args, **kwargs)

    monkeypatch.setattr(images_module.cv2, "imdecode", counting_imdecode)
    loads = []
    real_load = sequence_module.load_rgb
    monkeypatch.setattr(sequence_module, "load_rgb", lambda *a, **k: (loads.append(a[0]), real_load(*a, **k))[1])

    seq = Sequence.open(seq_dir)
    iterator = seq.frames()
    assert isinstance(iterator, types.GeneratorType)
    frames = list(iterator)
    assert [len(f.boxes) for f in frames] == [1, 1, 1]
    assert seq.summary()["frames_on_disk"] == 3
    assert loads == [] and decoded == []
    with pytest.raises(DataError) as err:
        frames[1].load_image()
    assert err.value.path == seq_dir / "img1" / "000002.jpg"
    assert loads == [seq_dir / "img1" / "000002.jpg"]


def test_frame_at_matches_frames(tmp_path, make_sequence):
    seq = Sequence.open(make_sequence(tmp_path, "S", 3, gt_rows=[row(2, 4)]))
    f = seq.frame_at(1)
    assert (f.index, f.frame, f.image_path.name, f.size) == (1, 2, "000002.jpg", (64, 48))
    assert f.boxes.track_id.tolist() == [4]
    assert [x.index for x in seq.frames()] == [0, 1, 2]


# ---------------------------------------------------------------- summary


def test_summary(tmp_path, make_sequence):
    rows = [row(1, 1, cls=1), row(1, 2, cls=14), row(2, 1, flag=0, cls=9), row(2, 2, w=-1)]
    seq_dir = make_sequence(
        tmp_path, "folder", 2, 64, 48, gt_rows=rows, split="val", seqinfo={"name": "MOT20-01", "frameRate": 25}
    )
    s = Sequence.open(seq_dir).summary()
    assert s == {
        "name": "folder",  # the folder's name, not seqinfo.ini's (reported below)
        "path": str(seq_dir),
        "split": "val",
        "frames_on_disk": 2,
        "seq_length": 2,
        "size": "64x48",
        "frame_rate": 25.0,
        "numbering": "name",
        "pattern": "######.jpg",
        "has_gt": True,
        "rows_total": 4,
        "rows_kept": 2,
        "dropped": {"negative size": 1, "ignore flag": 1},
        "classes_seen": {"pedestrian (1)": 2, "occluder (9)": 1, "14 (14)": 1},
        "classes_kept": {"pedestrian (1)": 1, "14 (14)": 1},
        "frames_with_boxes": 1,
        "problems": [
            f"{seq_dir / 'seqinfo.ini'}:2: name=MOT20-01 differs from the folder name folder: the shard, the logs "
            "and COCO file names use the folder name",
            f"{seq_dir / 'gt' / 'gt.txt'}:4: negative box width or height, row dropped",
        ],
        "notes": [],
    }


def test_empty_name_in_seqinfo_falls_back_to_the_folder(tmp_path, make_sequence):
    seq = Sequence.open(make_sequence(tmp_path, "folder-name", 1, seqinfo={"name": ""}))
    assert seq.name == "folder-name"


def test_one_based_names_starting_after_one_are_reported_not_shifted(tmp_path, make_sequence):
    rows = [row(2, 1), row(3, 1)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 2, image_names=[2, 3], gt_rows=rows))
    assert seq.numbering == "name"
    assert [f.frame for f in seq.frames()] == [2, 3]
    assert seq.rows_kept == 2
    assert any("images start at 000002.jpg, not at frame 1" in p for p in seq.summary()["problems"])


def test_duplicates_are_found_among_rows_still_kept(tmp_path, make_sequence):
    # the first row of (1, 5) has a negative size and is dropped for that: the second is no duplicate
    rows = [row(1, 5, w=-3), row(1, 5)]
    seq = Sequence.open(make_sequence(tmp_path, "S", 1, gt_rows=rows))
    assert seq.drops.counts == {"negative size": 1}
    assert seq.rows_kept == 1


def test_negative_visibility_is_kept_unless_a_threshold_is_asked(tmp_path, make_sequence):
    rows = [row(1, 1, vis=-1), row(1, 2, vis=0.5)]  # MOT15-style gt writes -1
    path = make_sequence(tmp_path, "S", 1, gt_rows=rows)
    assert Sequence.open(path).rows_kept == 2
    assert Sequence.open(path, BoxFilter(min_visibility=0.1)).rows_kept == 1


def test_image_names_beyond_int32_frame_numbers_are_an_error(tmp_path, make_sequence):
    # Millisecond timestamps as names would be stored as wrapped int32 frame numbers.
    seq_dir = make_sequence(tmp_path, "S", 2, image_names=[1609459200123, 1609459200156], gt_rows=[row(1, 1)])
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    assert err.value.path == seq_dir / "img1"
    assert "image names are numbers up to 1609459200156 (timestamps?)" in str(err.value)
