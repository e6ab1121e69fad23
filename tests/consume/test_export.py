"""COCO-with-depth export: every image and annotation against the shard, the CLI command."""

from __future__ import annotations

import json
import math
import shutil

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from consume_shards import read_all, write_shard
from labelgen.cli import main
from labelgen.errors import ConfigError
from labelgen.export import INVALID_DEPTH, coco_dict, export_coco
from labelgen.labels import normalise
from labelgen.mot.boxes import MOT_CLASSES
from teachers.base import DepthKind


def check_round_trip(coco: dict, shard_paths) -> None:
    shards = [read_all(p) for p in shard_paths]
    images = iter(coco["images"])
    annotations = iter(coco["annotations"])
    classes = set()
    for shard in shards:
        attrs, frames = shard["attrs"], shard["frames"]
        sequence = attrs["sequence"]
        kind = DepthKind(attrs["depth_kind"])
        norm = normalise(shard["depth"], attrs["depth_norm_low"], attrs["depth_norm_high"], kind)
        for row in range(frames["frame"].size):
            image = next(images)
            assert image == {
                "id": image["id"], "file_name": f"{sequence}/{frames['image'][row]}",
                "width": int(attrs["image_size"][0]), "height": int(attrs["image_size"][1]),
                "frame": int(frames["frame"][row]), "sequence": sequence,
            }
            start = int(frames["instance_start"][row])
            for i in range(start, start + int(frames["instance_count"][row])):
                ann = next(annotations)
                assert ann["image_id"] == image["id"]
                np.testing.assert_array_equal(np.float32(ann["bbox"]), shard["box"][i])
                x, y, w, h = ann["bbox"]
                assert ann["area"] == pytest.approx(w * h)
                assert ann["iscrowd"] == 0
                assert ann["category_id"] == shard["class"][i]
                assert ann["track_id"] == shard["track_id"][i]
                assert ann["flags"] == shard["flags"][i]
                assert np.float32(ann["visibility"]) == shard["visibility"][i]
                assert "depth_kind" not in ann  # per sequence, in info.sequences
                if not math.isfinite(shard["depth"][i]):
                    assert ann["depth_valid"] is False and ann["depth"] == INVALID_DEPTH == 0.0
                else:
                    assert ann["depth_valid"] is True
                    assert np.float32(ann["depth"]) == shard["depth"][i]
                if math.isnan(norm[i]) or not math.isfinite(shard["depth"][i]):
                    assert ann["depth_norm_valid"] is False and ann["depth_norm"] == 0.0
                else:
                    assert ann["depth_norm_valid"] is True and ann["depth_valid"] is True
                    assert np.float32(ann["depth_norm"]) == norm[i]
                classes.add(int(shard["class"][i]))
    assert next(images, None) is None and next(annotations, None) is None
    assert [im["id"] for im in coco["images"]] == list(range(1, len(coco["images"]) + 1))
    assert [a["id"] for a in coco["annotations"]] == list(range(1, len(coco["annotations"]) + 1))
    assert coco["categories"] == [{"id": c, "name": MOT_CLASSES[c], "supercategory": "mot"} for c in sorted(classes)]


def assert_no_null(value, where="coco") -> None:
    """No None (JSON null) and no non-finite float anywhere in ``value``."""
    assert value is not None, f"null at {where}"
    if isinstance(value, dict):
        for key, item in value.items():
            assert_no_null(item, f"{where}[{key!r}]")
    elif isinstance(value, list):
        for k, item in enumerate(value):
            assert_no_null(item, f"{where}[{k}]")
    elif isinstance(value, float):
        assert math.isfinite(value), f"{value} at {where}"


def shard_copy(src, dst, **attrs):
    """A copy of shard ``src`` at ``dst`` with root attributes ``attrs`` set (None: deleted)."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for key, value in attrs.items():
            if value is None:
                del f.attrs[key]
            else:
                f.attrs[key] = value
    return dst


def test_export_round_trips(shard_set, tmp_path):
    out = tmp_path / "sub" / "coco.json"
    written = export_coco(shard_set.shards, out)
    coco = json.loads(out.read_text())  # strict JSON: NaN would not parse back as null
    assert coco == json.loads(json.dumps(written))
    assert_no_null(coco)
    assert any(not a["depth_valid"] for a in coco["annotations"])  # the helper writes NaN depths
    assert sorted(coco["info"]["sequences"]) == ["SEQ-A", "SEQ-B", "SEQ-C"]
    assert coco["info"]["sequences"]["SEQ-A"] == {
        "shard": str(shard_set.shards[0]), "dataset": "TEST/train", "depth_kind": "metric",
        "profile": "default", "depth_norm_valid": True, "depth_norm_low": 5.0, "depth_norm_high": 35.0,
    }
    assert coco["info"]["depth_kind"] == "metric" and coco["info"]["profile"] == "default"
    check_round_trip(coco, shard_set.shards)
    assert [p.name for p in out.parent.iterdir()] == ["coco.json"]


def test_real_mot17_file_names(mot17_mini, tmp_path):
    from labelgen.pipeline import DefaultProfile, RunConfig, run_dataset

    config = RunConfig(depth="groundplane", segmenter="ellipse", profile=DefaultProfile(window=2, stride=1))
    path = run_dataset(mot17_mini, tmp_path, config, progress=False).results[0].path
    coco = coco_dict([path])
    assert [im["file_name"] for im in coco["images"]] == [f"MOT17-02-FRCNN/img1/{k:06d}.jpg" for k in range(1, 5)]
    assert all((mot17_mini / "train" / im["file_name"]).is_file() for im in coco["images"])
    assert len(coco["annotations"]) == 88
    assert coco["categories"] == [{"id": 1, "name": "pedestrian", "supercategory": "mot"}]
    check_round_trip(coco, [path])


def test_duplicate_sequences_and_no_shards(shard_set, tmp_path):
    copy = write_shard(tmp_path / "again.h5", "SEQ-A", 2)
    with pytest.raises(ConfigError, match="sequence SEQ-A is also in"):
        coco_dict([shard_set.shards[0], copy])
    with pytest.raises(ConfigError, match="at least one shard"):
        coco_dict([])


def test_cli_export_coco(shard_set, tmp_path):
    out = tmp_path / "coco.json"
    result = CliRunner().invoke(main, ["export-coco", str(shard_set.split.parent.parent / "shards"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "3 categories from 3 sequences" in result.output
    check_round_trip(json.loads(out.read_text()), shard_set.shards)


def test_cli_export_coco_failure_leaves_no_file(shard_set, tmp_path):
    bad = tmp_path / "broken.h5"
    bad.write_bytes(b"not hdf5")
    out = tmp_path / "coco.json"
    result = CliRunner().invoke(main, ["export-coco", str(shard_set.shards[0]), str(bad), "--out", str(out)])
    assert result.exit_code == 2
    assert "error:" in result.output and "cannot open as HDF5" in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.h5"]


def test_nan_depths_give_placeholders_and_flags_no_null(shard_set, tmp_path):
    path = shard_copy(shard_set.shards[0], tmp_path / "SEQ-A.h5")
    with h5py.File(path, "r+") as f:  # more NaN depths, and an infinite one
        depth = f["instances/depth"][()]
        depth[::3] = np.nan
        depth[1] = np.inf
        f["instances/depth"][...] = depth
    out = tmp_path / "coco.json"
    export_coco([path], out)
    text = out.read_text()
    assert "null" not in text and "NaN" not in text and "Infinity" not in text
    coco = json.loads(text)
    assert_no_null(coco)
    anns = coco["annotations"]
    assert len(anns) == depth.size
    expected_valid = np.isfinite(depth)
    assert not expected_valid.all() and expected_valid.any()
    assert [a["depth_valid"] for a in anns] == expected_valid.tolist()
    assert [a["depth_norm_valid"] for a in anns] == expected_valid.tolist()
    for a, d in zip(anns, depth):
        assert isinstance(a["depth"], float) and isinstance(a["depth_norm"], float)
        if not np.isfinite(d):
            assert a["depth"] == 0.0 and a["depth_norm"] == 0.0
        else:
            assert np.float32(a["depth"]) == d and 0.0 <= a["depth_norm"] <= 1.0
    assert any("depth_valid false" in note for note in coco["info"]["notes"])
    check_round_trip(coco, [path])


def test_unknown_normalisation_constants(shard_set, tmp_path):
    path = shard_copy(shard_set.shards[1], tmp_path / "SEQ-B.h5", depth_norm_low=np.nan)
    coco = coco_dict([path])
    assert_no_null(coco)
    seq = coco["info"]["sequences"]["SEQ-B"]
    assert seq["depth_norm_valid"] is False
    assert "depth_norm_low" not in seq and seq["depth_norm_high"] == 35.0
    anns = coco["annotations"]
    assert any(a["depth_valid"] for a in anns)
    assert all(a["depth_norm_valid"] is False and a["depth_norm"] == 0.0 for a in anns)
    assert [a["depth_valid"] for a in anns] == np.isfinite(read_all(path)["depth"]).tolist()
    assert any("no depth normalisation constants for SEQ-B" in note for note in coco["info"]["notes"])
    check_round_trip(coco, [path])


def test_profile_recorded_and_v1_default(shard_set, tmp_path):
    tagged = shard_copy(shard_set.shards[0], tmp_path / "SEQ-A.h5", profile="deptr-mot")
    coco = coco_dict([tagged])
    assert coco["info"]["sequences"]["SEQ-A"]["profile"] == "deptr-mot"
    assert coco["info"]["profile"] == "deptr-mot" and coco["info"]["depth_kind"] == "metric"
    assert not any("mixed" in note for note in coco["info"]["notes"])
    # with an untagged (schema v1) shard, the profiles differ
    coco = coco_dict([tagged, shard_set.shards[1]])
    assert coco["info"]["sequences"]["SEQ-B"]["profile"] == "default"
    assert coco["info"]["profile"] == "mixed" and coco["info"]["depth_kind"] == "metric"
    notes = [n for n in coco["info"]["notes"] if n.startswith("profile is 'mixed'")]
    assert len(notes) == 1 and "default: SEQ-B" in notes[0] and "deptr-mot: SEQ-A" in notes[0]


def test_mixed_depth_kinds_noted(shard_set, tmp_path):
    disparity = write_shard(tmp_path / "SEQ-D.h5", "SEQ-D", 2, kind=DepthKind.RELATIVE_DISPARITY, seed=5)
    coco = coco_dict([shard_set.shards[0], disparity])
    assert_no_null(coco)
    info = coco["info"]
    assert info["sequences"]["SEQ-A"]["depth_kind"] == "metric"
    assert info["sequences"]["SEQ-D"]["depth_kind"] == "relative_disparity"
    assert info["depth_kind"] == "mixed" and info["profile"] == "default"
    notes = [n for n in info["notes"] if n.startswith("depth_kind is 'mixed'")]
    assert len(notes) == 1
    assert "metric: SEQ-A" in notes[0] and "relative_disparity: SEQ-D" in notes[0]
    assert "not comparable" in notes[0]
    check_round_trip(coco, [shard_set.shards[0], disparity])


def test_file_names_follow_the_folder_and_are_checked_under_the_image_root(mot17_mini, tmp_path):
    """A folder renamed from its seqinfo name: file names still exist under the split folder."""
    import shutil

    from labelgen.pipeline import DefaultProfile, RunConfig, run_dataset

    split = tmp_path / "data" / "train"
    shutil.copytree(mot17_mini / "train" / "MOT17-02-FRCNN", split / "MOT17-02")
    config = RunConfig(depth="groundplane", segmenter="ellipse", profile=DefaultProfile(window=2, stride=1))
    path = run_dataset(split, tmp_path / "shards", config, progress=False).results[0].path
    assert path.name == "MOT17-02.h5"
    coco = coco_dict([path])
    assert coco["images"][0]["file_name"] == "MOT17-02/img1/000001.jpg"
    assert all((split / im["file_name"]).is_file() for im in coco["images"])
    assert coco_dict([path], image_root=split)["images"] == coco["images"]
    with pytest.raises(ConfigError) as err:  # a root that does not hold the images
        coco_dict([path], image_root=tmp_path)
    assert str(err.value) == (
        f"{path}: 4 of 4 images are not under {tmp_path}: first {tmp_path / 'MOT17-02' / 'img1' / '000001.jpg'}; "
        "pass --image-root, the folder containing MOT17-02/"
    )
    shutil.rmtree(split)  # shards moved away from their images: exported, not checked, and said so
    coco = coco_dict([path])
    assert any("file names not checked" in note for note in coco["info"]["notes"])
    result = CliRunner().invoke(main, ["export-coco", str(path), "--out", str(tmp_path / "c.json")])
    assert result.exit_code == 0 and "warning: " in result.output and "file names not checked" in result.output


def test_cli_export_coco_out_must_be_json(shard_set, tmp_path):
    result = CliRunner().invoke(main, ["export-coco", str(shard_set.shards[0]), "--out", str(tmp_path / "c.h5")])
    assert result.exit_code == 2
    assert f"error: --out {tmp_path / 'c.h5'}: the file is written as JSON; give a name ending in .json" in result.output
