"""Discovery: a dataset root with split folders, one split folder, one sequence; seqmaps."""

from __future__ import annotations

from pathlib import Path

import pytest

from labelgen.errors import DataError
from labelgen.mot import Sequence, discover, read_seqmap

ROW = [(1, 1, 0, 0, 10, 10, 1, 1, 1)]


@pytest.fixture
def dataset(tmp_path, make_sequence) -> Path:
    """root/{train,val,test}/...: train and val have gt, test has none; plus clutter."""
    root = tmp_path / "MOT17"
    make_sequence(root, "MOT17-04-FRCNN", 1, gt_rows=ROW, split="train")
    make_sequence(root, "MOT17-02-FRCNN", 1, gt_rows=ROW, split="train")
    make_sequence(root, "MOT17-09-FRCNN", 1, gt_rows=ROW, split="val")
    make_sequence(root, "MOT17-01-FRCNN", 1, split="test")
    make_sequence(root, "MOT17-03-FRCNN", 1, split="test")
    (root / "train" / "README.txt").write_text("not a sequence")
    (root / "train" / "scratch").mkdir()  # a folder without seqinfo.ini, img1/ or gt/
    (root / "seqmaps").mkdir()  # a non-split folder at the root is not searched
    return root


def names(paths: list[Path]) -> list[str]:
    return [f"{p.parent.name}/{p.name}" for p in paths]


def write_seqmap(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "seqmap.txt"
    path.write_text(text, encoding="utf-8")
    return path


def test_dataset_root_with_splits(dataset):
    assert names(discover(dataset)) == [
        "train/MOT17-02-FRCNN",
        "train/MOT17-04-FRCNN",
        "val/MOT17-09-FRCNN",
        "test/MOT17-01-FRCNN",
        "test/MOT17-03-FRCNN",
    ]


def test_test_split_sequences_are_listed_and_have_no_gt(dataset):
    tests = [p for p in discover(dataset) if p.parent.name == "test"]
    assert [p.name for p in tests] == ["MOT17-01-FRCNN", "MOT17-03-FRCNN"]
    for path in tests:
        seq = Sequence.open(path)
        assert seq.split == "test" and not seq.has_gt and seq.summary()["has_gt"] is False


def test_one_split_folder(dataset):
    assert names(discover(dataset / "train")) == ["train/MOT17-02-FRCNN", "train/MOT17-04-FRCNN"]
    assert names(discover(dataset / "test")) == ["test/MOT17-01-FRCNN", "test/MOT17-03-FRCNN"]


def test_one_sequence_folder(dataset):
    seq_dir = dataset / "val" / "MOT17-09-FRCNN"
    assert discover(seq_dir) == [seq_dir]
    assert discover(str(seq_dir)) == [seq_dir]


def test_folder_of_sequences_without_split_names(tmp_path, make_sequence):
    root = tmp_path / "dancetrack_subset"
    make_sequence(root, "dancetrack0002", 1, digits=8, gt_rows=ROW)
    make_sequence(root, "dancetrack0001", 1, digits=8, gt_rows=ROW)
    assert [p.name for p in discover(root)] == ["dancetrack0001", "dancetrack0002"]


def test_broken_sequence_folder_is_listed_then_fails_on_open(tmp_path, make_sequence):
    root = tmp_path / "train"
    make_sequence(root, "GOOD", 1, gt_rows=ROW)
    broken = make_sequence(root, "BROKEN", 1, gt_rows=ROW, write_seqinfo=False)  # img1/ and gt/ only
    assert [p.name for p in discover(root)] == ["BROKEN", "GOOD"]
    with pytest.raises(DataError) as err:
        Sequence.open(broken)
    assert err.value.path == broken / "seqinfo.ini"


def test_missing_root(tmp_path):
    root = tmp_path / "nowhere"
    with pytest.raises(DataError) as err:
        discover(root)
    assert str(err.value) == f"{root}: dataset root does not exist or is not a folder"


def test_root_that_is_a_file(tmp_path):
    root = tmp_path / "file.txt"
    root.write_text("x")
    with pytest.raises(DataError, match="does not exist or is not a folder"):
        discover(root)


def test_no_sequences_found(tmp_path):
    (tmp_path / "train" / "empty").mkdir(parents=True)
    with pytest.raises(DataError) as err:
        discover(tmp_path)
    assert err.value.path == tmp_path
    assert str(err.value).startswith(f"{tmp_path}: no sequences found")


# ---------------------------------------------------------------- restriction


def test_seqmap_restricts_keeping_split_then_name_order(tmp_path, dataset):
    seqmap = write_seqmap(tmp_path, "name\nMOT17-09-FRCNN\nMOT17-02-FRCNN\n")
    assert names(discover(dataset, seqmap=seqmap)) == ["train/MOT17-02-FRCNN", "val/MOT17-09-FRCNN"]


def test_seqmap_and_sequences_together_intersect(tmp_path, dataset):
    seqmap = write_seqmap(tmp_path, "name\nMOT17-09-FRCNN\nMOT17-02-FRCNN\n")
    assert names(discover(dataset, seqmap=seqmap, sequences=["MOT17-02-FRCNN"])) == ["train/MOT17-02-FRCNN"]


def test_header_only_seqmap_is_an_error(tmp_path, dataset):
    seqmap = write_seqmap(tmp_path, "name\n\n")
    with pytest.raises(DataError, match="seqmap lists no sequences"):
        discover(dataset, seqmap=seqmap)


def test_seqmap_tolerates_bom_crlf_blank_lines_and_spaces(tmp_path, dataset):
    path = tmp_path / "seqmap.txt"
    path.write_bytes("\ufeffName \r\n\r\n  MOT17-01-FRCNN  \r\n\r\nMOT17-01-FRCNN\r\n".encode("utf-8"))
    assert read_seqmap(path) == ["MOT17-01-FRCNN", "MOT17-01-FRCNN"]
    assert names(discover(dataset, seqmap=path)) == ["test/MOT17-01-FRCNN"]  # listed twice, selected once


def test_seqmap_unknown_sequence_names_seqmap_and_line(tmp_path, dataset):
    seqmap = write_seqmap(tmp_path, "name\nMOT17-02-FRCNN\nMOT17-99-FRCNN\n")
    with pytest.raises(DataError) as err:
        discover(dataset, seqmap=seqmap)
    assert (err.value.path, err.value.line) == (seqmap, 3)
    assert str(err.value) == f"{seqmap}:3: sequence 'MOT17-99-FRCNN' not found under {dataset}"


def test_seqmap_unknown_sequence_line_counts_blank_lines(tmp_path, dataset):
    seqmap = write_seqmap(tmp_path, "name\n\nMOT17-02-FRCNN\n\n\nMOT17-99-FRCNN\n")
    with pytest.raises(DataError) as err:
        discover(dataset, seqmap=seqmap)
    assert err.value.line == 6
    assert str(err.value).startswith(f"{seqmap}:6: sequence 'MOT17-99-FRCNN' not found")


@pytest.mark.parametrize("text", ["sequence\nMOT17-02-FRCNN\n", "MOT17-02-FRCNN\n", "", "\nname\nMOT17-02-FRCNN\n"])
def test_bad_seqmap_header(tmp_path, dataset, text):
    seqmap = write_seqmap(tmp_path, text)
    with pytest.raises(DataError) as err:
        discover(dataset, seqmap=seqmap)
    assert (err.value.path, err.value.line) == (seqmap, 1)
    assert str(err.value) == f"{seqmap}:1: a seqmap starts with the header line 'name'"


def test_missing_seqmap(tmp_path, dataset):
    seqmap = tmp_path / "nope.txt"
    with pytest.raises(DataError) as err:
        discover(dataset, seqmap=seqmap)
    assert err.value.path == seqmap
    assert str(err.value).startswith(f"{seqmap}: cannot read seqmap:")


def test_sequences_restrict(dataset):
    assert names(discover(dataset, sequences=["MOT17-04-FRCNN", "MOT17-01-FRCNN"])) == [
        "train/MOT17-04-FRCNN",
        "test/MOT17-01-FRCNN",
    ]
    assert len(discover(dataset, sequences=[])) == 5  # an empty list is no restriction


def test_sequences_unknown_name_names_root(dataset):
    with pytest.raises(DataError) as err:
        discover(dataset, sequences=["MOT17-02-FRCNN", "MOT17-13-FRCNN"])
    assert err.value.path == dataset and err.value.line is None
    assert str(err.value) == f"{dataset}: sequence 'MOT17-13-FRCNN' (from --sequences) not found"


def test_sequences_match_folder_names_within_one_split(dataset):
    assert names(discover(dataset / "test", sequences=["MOT17-03-FRCNN"])) == ["test/MOT17-03-FRCNN"]
    with pytest.raises(DataError, match="'MOT17-02-FRCNN' \\(from --sequences\\) not found"):
        discover(dataset / "test", sequences=["MOT17-02-FRCNN"])


def test_same_name_in_two_splits_selects_both(tmp_path, make_sequence):
    root = tmp_path / "root"
    make_sequence(root, "seq-a", 1, gt_rows=ROW, split="train")
    make_sequence(root, "seq-a", 1, split="test")
    make_sequence(root, "seq-b", 1, split="test")
    assert names(discover(root, sequences=["seq-a"])) == ["train/seq-a", "test/seq-a"]
