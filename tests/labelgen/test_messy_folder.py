"""A cluttered copy of a real MOT folder, as users have them: stray copies, macOS resource forks,
Windows thumbnails, a folder renamed from its seqinfo name, an odd seqinfo. Nothing may be silently
wrong: every label lands on its own image, every message names the file, nothing is written
outside --out."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.shard.reader import open_shard
from shard_compare import shard_contents

SEQ = "MOT17-02-FRCNN"
ARGS = ["--depth", "groundplane", "--segmenter", "ellipse", "--window", "2", "--stride", "1"]


def clutter(sequence: Path) -> None:
    img = sequence / "img1"
    shutil.copy(img / "000001.jpg", img / "000001 (copy).jpg")
    for k in (1, 2, 3):
        (img / f"._{k:06d}.jpg").write_bytes(b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        ")
    (img / "Thumbs.db").write_bytes(b"\xd0\xcf\x11\xe0")
    (img / ".DS_Store").write_bytes(b"\x00\x00\x00\x01Bud1")
    (sequence / "gt" / "gt (old).txt").write_text("1,1,1,1,1,1,1,1,1\n")


@pytest.fixture
def messy(mot17_mini, tmp_path) -> Path:
    split = tmp_path / "MOT17" / "train"
    shutil.copytree(mot17_mini / "train" / SEQ, split / "MOT17-02")  # renamed: seqinfo still says MOT17-02-FRCNN
    clutter(split / "MOT17-02")
    return split


def test_a_cluttered_renamed_copy_labels_exactly_as_the_clean_folder(mot17_mini, messy, tmp_path):
    runner = CliRunner()
    clean = runner.invoke(main, ["run", str(mot17_mini), "--out", str(tmp_path / "clean"), *ARGS])
    assert clean.exit_code == 0, clean.output
    res = runner.invoke(main, ["run", str(messy), "--out", str(tmp_path / "out"), *ARGS])
    assert res.exit_code == 0, res.output
    seq = messy / "MOT17-02"
    # every problem named once, with its file (and line)
    assert f"{seq / 'seqinfo.ini'}:2: name=MOT17-02-FRCNN differs from the folder name MOT17-02" in res.output
    assert (f"{seq / 'img1'}: left out 6 file(s) that are not images of the naming pattern ######.jpg: "
            "'.DS_Store', '._000001.jpg', '._000002.jpg', '._000003.jpg', '000001 (copy).jpg' and 1 more") in res.output
    # the shard is named after the folder, written inside --out only
    assert sorted(p.name for p in (tmp_path / "out").glob("*.h5")) == ["MOT17-02.h5"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["MOT17", "clean", "out"]
    labels, _ = shard_contents(tmp_path / "out" / "MOT17-02.h5")
    reference, _ = shard_contents(tmp_path / "clean" / f"{SEQ}.h5")
    assert sorted(labels) == sorted(reference)
    for name in reference:  # the same labels on the same images, row for row
        np.testing.assert_array_equal(labels[name], reference[name], err_msg=name)
    with open_shard(tmp_path / "out" / "MOT17-02.h5") as shard:
        assert shard.sequence == "MOT17-02" and shard.attrs["dataset"] == "MOT17/train"
        assert list(shard.frames["image"]) == [f"img1/{k:06d}.jpg" for k in range(1, 5)]
    coco = runner.invoke(main, ["export-coco", str(tmp_path / "out"), "--out", str(tmp_path / "out" / "coco.json")])
    assert coco.exit_code == 0, coco.output
    datasets = runner.invoke(main, ["datasets", str(messy)])
    assert "numbered by name (######.jpg)" in datasets.output and "left out 6 file(s)" in datasets.output


@pytest.mark.parametrize("line, message", [
    ("name=../../x", "seqinfo.ini:2: name='../../x' is not a single safe file name: it contains '/' (a path, not a name)"),
    ("name=sub/seq", "seqinfo.ini:2: name='sub/seq' is not a single safe file name: it contains '/' (a path, not a name)"),
    ("imDir=/abs/img1", "seqinfo.ini:3: imDir='/abs/img1' is an absolute path: it must name a folder inside the sequence folder"),
    ("imDir=../img1", "seqinfo.ini:3: imDir='../img1' goes up with '..'"),
])
def test_a_seqinfo_that_would_put_a_path_elsewhere_fails_that_sequence_in_one_line(messy, tmp_path, line, message):
    ini = messy / "MOT17-02" / "seqinfo.ini"
    key = line.split("=")[0]
    ini.write_text("".join(line + "\n" if row.startswith(key + "=") else row
                           for row in ini.read_text().splitlines(keepends=True)))
    res = CliRunner().invoke(main, ["run", str(messy), "--out", str(tmp_path / "out"), *ARGS])
    assert res.exit_code == 1, res.output  # the sequence failed (named), the run went on
    assert message in res.output and "Traceback" not in res.output
    written = [p for p in tmp_path.rglob("*") if p.is_file() and "MOT17" not in p.parts]
    assert written == []  # nothing outside the data, nothing in --out


def test_degenerate_labels_are_warned_about_at_the_end_of_the_sequence(mot17_mini, tmp_path):
    res = CliRunner().invoke(main, ["run", str(mot17_mini), "--out", str(tmp_path), "--segmenter", "ellipse",
                                    "--depth", "groundplane:horizon=0.7,max_depth=80"])
    assert res.exit_code == 0, res.output
    assert ("warning  MOT17-02-FRCNN: degenerate labels: 95% of labels equal the largest label value 80 (a clamp, "
            "e.g. groundplane's max_depth: check the teacher's range options)") in res.output
    healthy = CliRunner().invoke(main, ["run", str(mot17_mini), "--out", str(tmp_path / "fitted"), "--segmenter", "ellipse"])
    assert healthy.exit_code == 0 and "degenerate labels" not in healthy.output
