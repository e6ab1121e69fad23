"""The real 4-frame MOT17-02 copy in tests/data/MOT17-mini: exact counts (read-only use)."""

from __future__ import annotations

import numpy as np
import pytest

from labelgen.errors import DataError
from labelgen.mot import BoxFilter, Sequence, discover

SEQ = "MOT17-02-FRCNN"


@pytest.fixture
def seq_dir(mot17_mini):
    return mot17_mini / "train" / SEQ


@pytest.fixture
def seq(seq_dir) -> Sequence:
    return Sequence.open(seq_dir)


def test_discovery_of_the_root_split_and_sequence(mot17_mini, seq_dir):
    assert discover(mot17_mini) == [seq_dir]
    assert discover(mot17_mini / "train") == [seq_dir]
    assert discover(seq_dir) == [seq_dir]


def test_metadata(seq):
    assert seq.name == SEQ and seq.split == "train" and seq.has_gt
    assert seq.size == (1920, 1080) and seq.info.frame_rate == 30.0
    assert seq.numbering == "name"
    assert [p.name for p in seq.image_paths] == ["000001.jpg", "000002.jpg", "000003.jpg", "000004.jpg"]
    np.testing.assert_array_equal(seq.frame_numbers, [1, 2, 3, 4])


def test_seqlength_600_vs_4_frames_is_a_problem_not_an_error(seq, seq_dir):
    assert seq.num_frames == 4 and seq.info.seq_length == 600
    s = seq.summary()
    assert (s["frames_on_disk"], s["seq_length"]) == (4, 600)
    assert s["problems"] == [
        f"{seq_dir / 'seqinfo.ini'}:5: seqLength=600 but only 4 images in img1/ (processing the 4 that exist)"
    ]
    assert [f.frame for f in seq.frames()] == [1, 2, 3, 4]


def test_strict_refuses_the_seqlength_mismatch(seq_dir):
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir, strict=True)
    assert err.value.path == seq_dir / "seqinfo.ini"
    assert str(err.value) == (
        f"{seq_dir / 'seqinfo.ini'}:5: seqLength=600 but only 4 images in img1/ "
        "(processing the 4 that exist) (--strict)"
    )


def test_row_counts_and_classes(seq):
    assert seq.rows_total == 156
    assert seq.rows_kept == 88
    assert seq.drops.counts == {"ignore flag": 68}
    assert seq.classes_seen == {1: 88, 2: 12, 4: 12, 7: 28, 8: 8, 9: 8}
    assert seq.classes_kept == {1: 88}
    s = seq.summary()
    assert s["classes_seen"] == {
        "pedestrian (1)": 88,
        "person_on_vehicle (2)": 12,
        "bicycle (4)": 12,
        "static_person (7)": 28,
        "distractor (8)": 8,
        "occluder (9)": 8,
    }
    assert s["classes_kept"] == {"pedestrian (1)": 88}
    assert s["frames_with_boxes"] == 4


def test_22_boxes_per_frame_sorted_by_id_inside_the_image(seq):
    frames = list(seq.frames())
    assert [f.frame for f in frames] == [1, 2, 3, 4]
    for f in frames:
        b = f.boxes
        assert len(b) == 22
        assert np.all(np.diff(b.track_id) > 0)
        assert set(b.cls.tolist()) == {1}
        assert np.all(b.xywh[:, 2:] > 0)
        assert np.all(b.xywh[:, 0] >= 0) and np.all(b.xywh[:, 0] + b.xywh[:, 2] <= 1920)
        assert np.all(b.xywh[:, 1] >= 0) and np.all(b.xywh[:, 1] + b.xywh[:, 3] <= 1080)
        assert np.all((b.visibility >= 0) & (b.visibility <= 1))
    assert not any(f.boxes.clipped.any() for f in frames)  # no kept pedestrian crosses the border


def test_keep_ignored_and_class_filter(seq_dir):
    everything = Sequence.open(seq_dir, BoxFilter(keep_ignored=True))
    assert everything.rows_kept == 156 and everything.drops.counts == {}
    assert everything.classes_kept == {1: 88, 2: 12, 4: 12, 7: 28, 8: 8, 9: 8}
    assert [len(f.boxes) for f in everything.frames()] == [39, 39, 39, 39]
    # the occluder track 4 (class 9) starts at y=-1: clipped to the image top in every frame
    for f in everything.frames():
        clipped = f.boxes.track_id[f.boxes.clipped].tolist()
        assert clipped == [4]
        assert f.boxes.xywh[f.boxes.clipped][0].tolist() == [1585, 0, 335, 577]
    peds = Sequence.open(seq_dir, BoxFilter(keep_ignored=True, classes=frozenset({1})))
    assert peds.rows_kept == 88 and peds.drops.counts.get("class filter") == 68


def test_first_image_is_1920x1080_rgb_uint8(seq):
    image = seq.frame_at(0).load_image()
    assert image.shape == (1080, 1920, 3) and image.dtype == np.uint8
    assert 20 < float(image.mean()) < 235  # a real photo, not a grey fill
