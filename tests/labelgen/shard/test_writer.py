"""The shard writer: temp name, rename on completion, no partial file on error."""

import numpy as np
import pytest

from labelgen.labels import QUANTILES, InstanceLabels
from labelgen.mot.boxes import Boxes
from labelgen.shard.writer import ShardWriter, compression_kwargs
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
