"""``validate`` accepts what the writer writes and rejects broken shards, saying why."""

import shutil

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.pipeline import DefaultProfile, RunConfig, run_dataset
from labelgen.shard.validate import validate_shard


@pytest.fixture(scope="module")
def good_shard(demo_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("shards")
    run_dataset(demo_root, out, RunConfig(depth="file", segmenter="ellipse", save_depth=True, profile=DefaultProfile(window=4, stride=2)), progress=False)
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
        # the on-disk contract (schemas/shard_v2.md): bits 0-2 are defined, bit 3 (8) is not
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


# --- levels: structure (every open), contents (validate), deep (validate --deep) ----------------


def copy_of(good_shard, tmp_path, name="x.h5"):
    path = tmp_path / name
    shutil.copy(good_shard, path)
    return path


def damage_gzip_chunk(path, name="depth", index=0):
    with h5py.File(path, "r") as f:
        info = f[name].id.get_chunk_info(index)
    data = bytearray(path.read_bytes())
    data[info.byte_offset + info.size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def test_good_shard_is_valid_deep(good_shard):
    assert validate_shard(good_shard, deep=True) == []


def test_deep_reads_every_chunk(good_shard, tmp_path):
    path = copy_of(good_shard, tmp_path)
    damage_gzip_chunk(path, index=3)
    assert validate_shard(path) == []  # the default level reads no depth map
    errors = validate_shard(path, deep=True)
    assert len(errors) == 1 and errors[0].startswith("depth: cannot read every chunk (rows 3..3: "), errors


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda f: f["instances/depth"].__setitem__(0, 8.4e19), "instances/depth: 1 metric labels outside (0, 10000) m"),
        (lambda f: f["instances/depth_median"].__setitem__(0, -3.0), "instances/depth_median: 1 metric labels outside"),
        (lambda f: f["depth"].__setitem__((0, 0, 0), -5.0), "depth: 1 metric depth outside [0, 10000) m"),
        (lambda f: f["depth"].__setitem__((1, 0, 0), np.inf), "depth: 1 infinite values"),
        (lambda f: f["instances/visibility"].__setitem__(0, 7.0), "instances/visibility: values must be finite and in [0, 1]"),
        (lambda f: f["instances/depth_hist"].__setitem__(0, np.zeros(10, np.float32)), "rows with a finite label do not sum to 1"),
    ],
)
def test_deep_range_and_consistency_checks(good_shard, tmp_path, edit, message):
    path = copy_of(good_shard, tmp_path)
    with h5py.File(path, "r+") as f:
        edit(f)
    errors = validate_shard(path, deep=True)
    assert any(message in e for e in errors), errors


def test_nan_label_where_the_mask_had_depth_is_a_deep_error(good_shard, tmp_path):
    path = copy_of(good_shard, tmp_path)
    with h5py.File(path, "r+") as f:
        row = int(np.flatnonzero(f["instances/mask_pixels"][()] > 0)[0])
        f["instances/depth"][row] = np.nan
    assert validate_shard(path) == []  # allowed by the default level (NaN = no valid depth)
    errors = validate_shard(path, deep=True)
    assert any("1 non-finite labels where mask_pixels > 0" in e for e in errors), errors


@pytest.mark.parametrize("low, high, why", [(np.nan, 30.0, "NaN or high < low"), (4.0, 4.0, "high == low"), (9.0, 3.0, "high < low")])
def test_an_undefined_normalisation_with_finite_labels_is_an_error(good_shard, tmp_path, low, high, why):
    path = copy_of(good_shard, tmp_path)
    with h5py.File(path, "r+") as f:
        f.attrs["depth_norm_low"], f.attrs["depth_norm_high"] = low, high
    errors = validate_shard(path)
    assert any(why in e and "depth_norm is NaN for every instance" in e for e in errors), errors


def test_an_undefined_normalisation_without_valid_depth_is_fine(good_shard, tmp_path):
    path = copy_of(good_shard, tmp_path)
    with h5py.File(path, "r+") as f:
        n = f["instances/depth"].shape[0]
        f["instances/depth"][...] = np.full(n, np.nan, np.float32)
        f["instances/depth_median"][...] = np.full(n, np.nan, np.float32)
        f["instances/depth_hist"][...] = np.zeros((n, 10), np.float32)
        f["instances/mask_pixels"][...] = np.zeros(n, np.int32)
        f["instances/flags"][...] = f["instances/flags"][()] | 1  # on-disk bit 0: empty mask (shard_v2.md)
        f.attrs["depth_norm_low"] = f.attrs["depth_norm_high"] = np.nan
        del f["depth"]  # maps with no valid pixel would be consistent too; simpler without
    assert validate_shard(path) == []
    assert validate_shard(path, deep=True) == []


def test_readers_need_only_what_they_read(good_shard, tmp_path):
    """Provenance attributes (config_hash, labelgen_version, ...) are required by validate, not
    by open_shard: a shard written before one was added still reads. Present ones must still
    have their type."""
    from labelgen.errors import ShardError
    from labelgen.shard.reader import open_shard

    path = copy_of(good_shard, tmp_path)
    with h5py.File(path, "r+") as f:
        del f.attrs["config_hash"], f.attrs["labelgen_version"]
    assert "missing root attribute config_hash" in validate_shard(path)
    with open_shard(path) as shard:
        assert shard.instances.num_rows > 0
    with h5py.File(path, "r+") as f:
        f.attrs["labelgen_version"] = 3
    with pytest.raises(ShardError, match="attribute labelgen_version: expected str"):
        open_shard(path)


def test_validate_deep_command(good_shard, tmp_path):
    path = copy_of(good_shard, tmp_path)
    damage_gzip_chunk(path)
    runner = CliRunner()
    fast = runner.invoke(main, ["validate", str(path)])
    assert fast.exit_code == 0 and fast.output.startswith("ok")
    deep = runner.invoke(main, ["validate", "--deep", str(good_shard), str(path)])
    assert deep.exit_code == 1, deep.output
    assert f"ok      {good_shard}" in deep.output and f"INVALID {path}" in deep.output
    assert "depth: cannot read every chunk" in deep.output


def test_validate_never_raises_on_garbage(tmp_path):
    for name, content in {"empty.h5": b"", "zeros.h5": bytes(4096), "text.h5": b"\x89HDF\r\n\x1a\n" + bytes(100)}.items():
        path = tmp_path / name
        path.write_bytes(content)
        errors = validate_shard(path, deep=True)
        assert errors and "cannot open as HDF5" in errors[0], errors
    assert "cannot open as HDF5" in validate_shard(tmp_path)[0]  # a folder


def test_schema_v1_files_are_checked_against_v1_and_read(good_shard, tmp_path):
    from labelgen.shard.reader import open_shard

    path = copy_of(good_shard, tmp_path)
    with h5py.File(path, "r+") as f:  # a v1 file: no profile, no v2-only attributes
        f.attrs["schema_version"] = 1
        for key in ("profile", "input_fingerprint"):
            if key in f.attrs:
                del f.attrs[key]
    assert validate_shard(path) == []
    assert validate_shard(path, deep=True) == []
    with open_shard(path) as shard:
        assert shard.profile == "default" and shard.instances.num_rows > 0
