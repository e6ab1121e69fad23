"""``validate`` accepts what the writer writes and rejects broken shards, saying why."""

import shutil

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.pipeline import RunConfig, run_dataset
from labelgen.shard.validate import validate_shard


@pytest.fixture(scope="module")
def good_shard(demo_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("shards")
    run_dataset(demo_root, out, RunConfig(depth="file", segmenter="ellipse", window=4, stride=2, save_depth=True), progress=False)
    return out / "DEMO-01.h5"


def broken(good_shard, tmp_path, edit):
    path = tmp_path / "broken.h5"
    shutil.copy(good_shard, path)
    with h5py.File(path, "r+") as f:
        edit(f)
    return validate_shard(path)


def test_good_shard_is_valid(good_shard):
    assert validate_shard(good_shard) == []


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda f: f["instances"].__delitem__("depth"), "missing dataset instances/depth"),
        (lambda f: f.attrs.__delitem__("config_hash"), "missing root attribute config_hash"),
        (lambda f: f.attrs.__setitem__("depth_kind", "inches"), "depth_kind: 'inches' is not one of"),
        (lambda f: f.attrs.__setitem__("teachers", "{not json"), "teachers: not valid JSON"),
        (lambda f: f.attrs.__setitem__("schema_version", 99), "no schema for shard version 99"),
        (lambda f: (f["instances"].__delitem__("flags"), f["instances"].create_dataset("flags", data=np.zeros(f["instances/frame"].shape, np.int64))), "instances/flags: expected dtype uint8, got int64"),
        (lambda f: (f["instances"].__delitem__("depth_hist"), f["instances"].create_dataset("depth_hist", data=np.zeros((f["instances/frame"].shape[0], 9), np.float32))), "instances/depth_hist: dimension B=9 disagrees with B=10"),
        (lambda f: f["instances/track_id"].__setitem__(slice(0, 2), np.array([9, 1], np.int32)), "not sorted by (frame, track_id)"),
        (lambda f: f["frames/instance_count"].__setitem__(0, 0), "instance_start is not the running sum"),
        (lambda f: f["instances/depth_hist"].__setitem__(0, np.full(10, 0.5, np.float32)), "depth_hist rows must be non-negative and sum to 1"),
        (lambda f: f["instances/flags"].__setitem__(0, 8), "flags uses bits other than 0-2"),
        (lambda f: f["instances/mask_pixels"].__setitem__(0, 0), "bit 0 (empty mask) must be set exactly where mask_pixels == 0"),
        (lambda f: f["depth"].attrs, None),  # a no-op edit stays valid
    ],
)
def test_broken_shards_are_rejected(good_shard, tmp_path, edit, message):
    errors = broken(good_shard, tmp_path, edit)
    if message is None:
        assert errors == []
    else:
        assert any(message in e for e in errors), errors


def test_not_hdf5(tmp_path):
    path = tmp_path / "x.h5"
    path.write_text("hello")
    assert "cannot open as HDF5" in validate_shard(path)[0]


def test_validate_command_exit_codes(good_shard, tmp_path):
    runner = CliRunner()
    ok = runner.invoke(main, ["validate", str(good_shard)])
    assert ok.exit_code == 0 and "ok" in ok.output
    bad = tmp_path / "bad.h5"
    shutil.copy(good_shard, bad)
    with h5py.File(bad, "r+") as f:
        del f["frames/image"]
    res = runner.invoke(main, ["validate", str(good_shard), str(bad)])
    assert res.exit_code == 1
    assert "INVALID" in res.output and "missing dataset frames/image" in res.output
