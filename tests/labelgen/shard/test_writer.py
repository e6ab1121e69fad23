"""The shard writer: temp name, rename on completion, no partial file on error."""

import numpy as np
import pytest

from labelgen.labels import QUANTILES, InstanceLabels
from labelgen.mot.boxes import Boxes
from labelgen.shard.storage import compression_kwargs
from labelgen.shard.writer import ShardWriter
from teachers.base import DepthKind


def one_box_labels():
    boxes = Boxes(np.array([3], np.int32), np.array([[1, 2, 3, 4]], np.float32), np.array([1], np.int32), np.array([1.0], np.float32), np.array([False]))
    labels = InstanceLabels(np.array([2.0], np.float32), np.array([2.0], np.float32), np.array([5], np.int32), np.full((1, QUANTILES), 2.0, np.float32), np.zeros(1, np.uint8))
    return boxes, labels


def test_partial_file_exists_only_while_writing(tmp_path):
    path = tmp_path / "seq.h5"
    writer = ShardWriter(path, num_frames=1)
    assert writer.partial_path.exists() and writer.partial_path.name.startswith(".seq.h5.")
    assert not path.exists()
    writer.add_frame(1, "img1/000001.jpg", *one_box_labels())
    writer.finish({}, DepthKind.METRIC, (1.0, 3.0))
    assert path.exists() and not writer.partial_path.exists()


def test_error_removes_the_partial_file(tmp_path):
    path = tmp_path / "seq.h5"
    with pytest.raises(RuntimeError):
        with ShardWriter(path, num_frames=2) as writer:
            writer.add_frame(1, "img1/000001.jpg", *one_box_labels())
            raise RuntimeError("teacher crashed")
    assert list(tmp_path.iterdir()) == []


def test_finish_refuses_a_missing_frame(tmp_path):
    with pytest.raises(ValueError, match="expects 2 frames, got 1"):
        with ShardWriter(tmp_path / "seq.h5", num_frames=2) as writer:
            writer.add_frame(1, "img1/000001.jpg", *one_box_labels())
            writer.finish({}, DepthKind.METRIC, (1.0, 3.0))
    assert list(tmp_path.iterdir()) == []


def test_unknown_compression():
    with pytest.raises(ValueError, match="unknown compression 'zstd'"):
        compression_kwargs("zstd")


def test_unwritable_output_is_a_clear_error(tmp_path):
    from labelgen.errors import ShardError

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(ShardError, match="cannot create the shard file"):
        ShardWriter(blocker / "seq.h5", num_frames=1)


# -- checksums, fsync, failure paths (issue 9) -------------------------------------------------

import os  # noqa: E402

import h5py  # noqa: E402

from labelgen.atomic import atomic_write  # noqa: E402


def _full_shard(path, depth_compression="gzip"):
    """A shard with every kind of dataset the writer makes: labels, depth, features, and a
    deptr-mot trainer input (targets, mask areas, raw and loss-ready features, clip depth)."""
    rng = np.random.default_rng(0)
    with ShardWriter(path, num_frames=2, depth_compression=depth_compression) as writer:
        writer.set_clips(np.array([[0, 1]], np.int32))
        trainer = writer.trainer_input("native", (24, 32))
        for row in range(2):
            boxes, labels = one_box_labels()
            trainer.add_targets(0, row, row, np.array([2.0], np.float32))
            trainer.add_mask_area(row, np.array([5], np.int32))
            trainer.add_feature(row, "layer_2", rng.random((4, 3, 4)).astype(np.float32), 8.0)
            trainer.add_aligned(row, "layer_2", rng.random((2, 3, 4)).astype(np.float32), 8, 4)
            trainer.add_clip_depth(0, row, rng.random((24, 32)).astype(np.float32) * 10)
            writer.add_frame(
                row + 1, f"img1/{row + 1:06d}.jpg", boxes, labels, depth=rng.random((24, 32)).astype(np.float32) * 10 + 1,
                features={"layer_4": (rng.random((4, 3, 4)).astype(np.float32), 14.0)},
            )
        writer.finish({}, DepthKind.METRIC, (1.0, 3.0))
    return path


def test_every_dataset_is_chunked_and_checksummed(tmp_path):
    path = _full_shard(tmp_path / "seq.h5")
    seen = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            seen[name] = (obj.chunks, obj.fletcher32)

    with h5py.File(path) as f:
        f.visititems(visit)
    assert {"instances/depth", "frames/image", "depth", "features/layer_4", "clips/rows", "trainer/native/targets/depth",
            "trainer/native/mask_area", "trainer/native/features/layer_2", "trainer/native/aligned/layer_2",
            "trainer/native/depth"} <= set(seen)
    assert {name for name, (chunks, checksum) in seen.items() if chunks is None or not checksum} == set()


def _flip_byte_in_chunk(path, dataset, chunk=0):
    with h5py.File(path) as f:
        info = f[dataset].id.get_chunk_info(chunk)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        byte = fh.read(1)[0]
        fh.seek(-1, os.SEEK_CUR)
        fh.write(bytes([byte ^ 0x5A]))


def test_a_flipped_byte_in_instances_depth_is_an_error_on_read(tmp_path):
    path = _full_shard(tmp_path / "seq.h5")
    with h5py.File(path) as f:
        assert f["instances/depth"][()].tolist() == [2.0, 2.0]
    _flip_byte_in_chunk(path, "instances/depth")
    with h5py.File(path) as f, pytest.raises(OSError, match="filter"):
        f["instances/depth"][()]


def test_a_flipped_byte_in_a_gzip_depth_map_is_an_error_on_read(tmp_path):
    path = _full_shard(tmp_path / "seq.h5", depth_compression="gzip")
    _flip_byte_in_chunk(path, "depth", chunk=1)
    with h5py.File(path) as f:
        assert f["depth"].compression == "gzip"
        f["depth"][0]  # the other frame's chunk is intact
        with pytest.raises(OSError, match="filter"):
            f["depth"][1]


def test_image_names_are_checksummed_strings_that_read_back_as_str(tmp_path):
    path = tmp_path / "seq.h5"
    with ShardWriter(path, num_frames=2) as writer:
        writer.add_frame(1, "img1/000001.jpg", *one_box_labels())
        writer.add_frame(2, "img1/bild_ä_0002.jpg", *one_box_labels())
        writer.finish({}, DepthKind.METRIC, (1.0, 3.0))
    with h5py.File(path) as f:
        assert h5py.check_string_dtype(f["frames/image"].dtype).encoding == "utf-8" and f["frames/image"].fletcher32
        assert list(f["frames/image"].asstr()[()]) == ["img1/000001.jpg", "img1/bild_ä_0002.jpg"]


def test_finish_fsyncs_the_shard_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    import labelgen.shard.writer as writer_module

    calls = []
    real_replace = os.replace
    monkeypatch.setattr(writer_module, "fsync_file", lambda p: calls.append(("fsync", os.path.basename(p))))
    monkeypatch.setattr(writer_module, "fsync_dir", lambda p: calls.append(("fsync_dir", str(p))))
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append(("replace", os.path.basename(a))), real_replace(a, b)))
    writer = ShardWriter(tmp_path / "seq.h5", num_frames=1)
    writer.add_frame(1, "img1/000001.jpg", *one_box_labels())
    writer.finish({}, DepthKind.METRIC, (1.0, 3.0))
    partial = writer.partial_path.name
    assert calls == [("fsync", partial), ("replace", partial), ("fsync_dir", str(tmp_path))]


def test_atomic_write_fsyncs_renames_and_removes_its_temp_file_on_error(tmp_path, monkeypatch):
    import labelgen.atomic as atomic

    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(atomic.os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    with atomic_write(tmp_path / "a.json") as partial:
        partial.write_text("{}")
    assert (tmp_path / "a.json").read_text() == "{}" and len(synced) == 2  # the file, then the folder
    with pytest.raises(RuntimeError):
        with atomic_write(tmp_path / "b.json") as partial:
            partial.write_text("half")
            raise RuntimeError("crash")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_a_bad_option_leaves_no_temp_file(tmp_path):
    with pytest.raises(ValueError, match="unknown feature dtype"):
        ShardWriter(tmp_path / "seq.h5", num_frames=1, feature_dtype="int4")
    assert list(tmp_path.iterdir()) == []


def test_a_file_hdf5_cannot_close_is_released_and_deleted(tmp_path, monkeypatch):
    """If HDF5 keeps failing to close (its last writes fail), abort points its descriptor at a
    scratch file in memory, so the space of the deleted file comes back, and deletes the file."""
    if not hasattr(os, "memfd_create") or not os.path.isdir("/proc/self/fd"):
        pytest.skip("needs Linux (memfd_create, /proc)")
    writer = ShardWriter(tmp_path / "seq.h5", num_frames=2)
    writer.add_frame(1, "img1/000001.jpg", *one_box_labels())
    fd = int(writer._file.id.get_vfd_handle())
    real_close = h5py.File.close

    def failing_close(self):
        raise RuntimeError("Can't decrement id ref count (unable to extend file properly, errno = 28)")

    monkeypatch.setattr(h5py.File, "close", failing_close)
    writer.abort()
    assert not writer.partial_path.exists()
    assert os.readlink(f"/proc/self/fd/{fd}").startswith("/memfd:labelgen-discarded-shard")
    monkeypatch.setattr(h5py.File, "close", real_close)
    writer._file.close()
    assert not writer._file.id.valid
