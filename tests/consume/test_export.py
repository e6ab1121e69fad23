"""COCO-with-depth export: every image and annotation against the shard, the CLI command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from consume_shards import read_all, write_shard
from labelgen.cli import main
from labelgen.errors import ConfigError
from labelgen.export import coco_dict, export_coco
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
                if math.isnan(shard["depth"][i]):
                    assert ann["depth"] is None and ann["depth_norm"] is None
                else:
                    assert np.float32(ann["depth"]) == shard["depth"][i]
                    assert np.float32(ann["depth_norm"]) == norm[i]
                classes.add(int(shard["class"][i]))
    assert next(images, None) is None and next(annotations, None) is None
    assert [im["id"] for im in coco["images"]] == list(range(1, len(coco["images"]) + 1))
    assert [a["id"] for a in coco["annotations"]] == list(range(1, len(coco["annotations"]) + 1))
    assert coco["categories"] == [{"id": c, "name": MOT_CLASSES[c], "supercategory": "mot"} for c in sorted(classes)]


def test_export_round_trips(shard_set, tmp_path):
    out = tmp_path / "sub" / "coco.json"
    written = export_coco(shard_set.shards, out)
    coco = json.loads(out.read_text())  # strict JSON: NaN would not parse back as null
    assert coco == json.loads(json.dumps(written))
    assert any(a["depth"] is None for a in coco["annotations"])  # the helper writes NaN depths
    assert sorted(coco["info"]["sequences"]) == ["SEQ-A", "SEQ-B", "SEQ-C"]
    assert coco["info"]["sequences"]["SEQ-A"]["depth_kind"] == "metric"
    check_round_trip(coco, shard_set.shards)
    assert [p.name for p in out.parent.iterdir()] == ["coco.json"]


def test_real_mot17_file_names(mot17_mini, tmp_path):
    from labelgen.pipeline import RunConfig, run_dataset

    config = RunConfig(depth="groundplane", segmenter="ellipse", window=2, stride=1)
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
