"""ShardWindowDataset and collate_windows: windows, every label against h5py, workers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from consume_shards import read_all, write_images, write_shard
from labelgen.dataset import ShardWindowDataset, collate_windows, window_starts
from labelgen.errors import ConfigError, ShardError
from labelgen.labels import normalise
from labelgen.shard.validate import validate_shard
from teachers.base import DepthKind

COLUMNS = {  # sample key -> shard column
    "boxes": "box", "track_ids": "track_id", "classes": "class", "visibility": "visibility", "depth": "depth",
    "depth_median": "depth_median", "depth_hist": "depth_hist", "mask_pixels": "mask_pixels", "flags": "flags",
}


def test_helper_shards_follow_the_schema(shard_set):
    for path in shard_set.shards:
        assert validate_shard(path) == []


@pytest.mark.parametrize(
    "frames, window, stride, short, expected",
    [
        (7, 2, 1, "whole", [(0, 2), (1, 2), (2, 2), (3, 2), (4, 2), (5, 2)]),
        (7, 4, 2, "whole", [(0, 4), (2, 4)]),  # frame 6 starts no window: (7 - 4) % 2 != 0
        (8, 4, 2, "whole", [(0, 4), (2, 4), (4, 4)]),
        (3, 4, 2, "whole", [(0, 3)]),
        (3, 4, 2, "skip", []),
        (4, 4, 2, "skip", [(0, 4)]),
        (0, 2, 1, "whole", []),
        (5, 1, 3, "whole", [(0, 1), (3, 1)]),
    ],
)
def test_window_starts(frames, window, stride, short, expected):
    assert window_starts(frames, window, stride, short) == expected


def test_window_starts_rejects_bad_settings():
    with pytest.raises(ConfigError, match="window and stride must be >= 1"):
        window_starts(5, 0, 1)
    with pytest.raises(ConfigError, match="short-sequence policy 'pad'"):
        window_starts(5, 2, 1, "pad")


@pytest.mark.parametrize("window, stride, short", [(2, 1, "whole"), (4, 2, "whole"), (4, 2, "skip")])
def test_windows_stay_inside_sequences(shard_set, window, stride, short):
    ds = ShardWindowDataset(shard_set.shards, window, stride, short=short)
    expected = [
        (seq, start, length)
        for seq, frames in (("SEQ-A", 7), ("SEQ-B", 3), ("SEQ-C", 1))
        for start, length in window_starts(frames, window, stride, short)
    ]
    got = []
    for i in range(len(ds)):
        sample = ds[i]
        rows = [f["frame_index"] for f in sample["frames"]]
        assert rows == list(range(rows[0], rows[0] + len(rows)))
        assert {f["sequence"] for f in sample["frames"]} == {sample["sequence"]}
        got.append((sample["sequence"], rows[0], len(rows)))
    assert got == expected


def check_frame(target: dict, shard: dict, row: int, features: tuple[str, ...], depth_map: bool = True) -> None:
    """Every label of one frame target equals the shard's rows, read independently."""
    frames = shard["frames"]
    start, count = int(frames["instance_start"][row]), int(frames["instance_count"][row])
    assert target["frame"] == frames["frame"][row]
    assert target["image_path"] == frames["image"][row]
    for key, column in COLUMNS.items():
        want = shard[column][start:start + count]
        got = target[key].numpy()
        assert got.shape == want.shape, key
        np.testing.assert_array_equal(got, want, err_msg=key)  # NaN == NaN here
    low, high = shard["attrs"]["depth_norm_low"], shard["attrs"]["depth_norm_high"]
    kind = DepthKind(shard["attrs"]["depth_kind"])
    np.testing.assert_array_equal(target["depth_norm"].numpy(), normalise(shard["depth"][start:start + count], low, high, kind))
    width, height = shard["attrs"]["image_size"]
    x, y, w, h = shard["box"][start:start + count].T
    np.testing.assert_allclose(
        target["boxes_cxcywh"].numpy(), np.stack([(x + w / 2) / width, (y + h / 2) / height, w / width, h / height], 1), rtol=1e-6
    )
    assert target["orig_size"].tolist() == [height, width]
    assert set(target["features"]) == set(features)
    for name in features:
        assert target["features"][name].dtype == torch.float16
        np.testing.assert_array_equal(target["features"][name].numpy(), shard["features"][name][row])
    assert ("depth_map" in target) == depth_map
    if depth_map:
        np.testing.assert_array_equal(target["depth_map"].numpy(), shard["depth_maps"][row].astype(np.float32))


@pytest.mark.parametrize("window, stride", [(2, 1), (4, 2)])
def test_dataloader_with_workers_yields_exactly_the_shard(shard_set, window, stride):
    shards = {p.stem: read_all(p) for p in shard_set.shards}  # h5py files closed again before forking
    ds = ShardWindowDataset(shard_set.shards, window, stride, features=("layer_2", "layer_3"), depth_maps=True)
    ds[0]  # a handle opened in the parent must not leak into the workers
    loader = DataLoader(ds, batch_size=3, num_workers=2, collate_fn=collate_windows)
    seen = []
    for images, targets in loader:
        assert images is None
        for target in targets:
            check_frame(target, shards[target["sequence"]], target["frame_index"], ("layer_2", "layer_3"))
            seen.append((target["sequence"], target["frame_index"]))
    expected = []
    for i in range(len(ds)):
        shard, rows = ds.window_rows(i)
        expected += [(ds.shards[shard].sequence, row) for row in rows]
    assert seen == expected
    assert set(ds._files) == {0}  # only the parent's own ds[0] handle; workers opened their own
    ds.close()


def test_spawned_workers(shard_set):
    ds = ShardWindowDataset(shard_set.shards[1], 2, 1, features=("layer_3",), depth_maps=True)
    ds[0]
    shard = read_all(shard_set.shards[1])
    loader = DataLoader(ds, batch_size=2, num_workers=1, collate_fn=collate_windows, multiprocessing_context="spawn")
    targets = [t for _, batch in loader for t in batch]
    assert [t["frame_index"] for t in targets] == [0, 1, 1, 2]
    for target in targets:
        check_frame(target, shard, target["frame_index"], ("layer_3",))


def test_collate_shapes_with_images(shard_set):
    ds = ShardWindowDataset(shard_set.shards, 2, 1, images=True, image_root=shard_set.split, features=("layer_2",))
    batch = [ds[i] for i in (0, 1, 6)]  # two windows of SEQ-A, then SEQ-B's first
    images, targets = collate_windows(batch)
    assert images.shape == (6, 3, 48, 64) and images.dtype == torch.uint8
    assert [(t["window_index"], t["window_offset"]) for t in targets] == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    assert [(t["sequence"], t["frame"]) for t in targets] == [
        ("SEQ-A", 1), ("SEQ-A", 2), ("SEQ-A", 2), ("SEQ-A", 3), ("SEQ-B", 1), ("SEQ-B", 2)
    ]
    # write_images puts red = 10 * frame: the right file was decoded, as RGB
    assert [int(images[i, 0, 10, 10]) // 5 * 5 for i in range(6)] == [10, 20, 20, 30, 10, 20]
    assert int(images[:, 2].max()) <= 3
    assert all("image" not in t for t in targets)
    storages = {t["boxes"].untyped_storage().data_ptr() for t in targets}
    assert len(storages) == 1  # one storage per key and batch: cheap to send from workers
    check_frame(targets[5], read_all(shard_set.shards[1]), 1, ("layer_2",), depth_map=False)


def test_resize_float_images_and_source_attribute(shard_set):
    ds = ShardWindowDataset(shard_set.shards[0], 2, 2, images=True, resize=(32, 20), image_dtype="float32")
    images, targets = collate_windows([ds[0], ds[1]])  # SEQ-A has a ``source`` attribute: no image_root needed
    assert images.shape == (4, 3, 20, 32) and images.dtype == torch.float32
    assert 0.0 <= float(images.min()) and float(images.max()) <= 1.0
    assert targets[0]["size"].tolist() == [20, 32] and targets[0]["orig_size"].tolist() == [48, 64]


def test_images_of_different_sizes_stay_a_list(shard_set, tmp_path):
    big = write_shard(tmp_path / "BIG.h5", "BIG", 2, size=(80, 40), seed=9)
    write_images(tmp_path / "split" / "BIG", 2, size=(80, 40))
    ds = ShardWindowDataset(
        [shard_set.shards[2], big], 2, 1, images=True,
        image_root={"SEQ-C": shard_set.split / "SEQ-C", "BIG": tmp_path / "split" / "BIG"},
    )
    images, targets = collate_windows([ds[0], ds[1]])
    assert isinstance(images, list) and [tuple(im.shape) for im in images] == [(3, 48, 64), (3, 40, 80), (3, 40, 80)]
    assert len(targets) == 3


def test_bad_input_is_a_clear_error(shard_set, tmp_path):
    with pytest.raises(ShardError, match=r"no feature layer_9 \(has: layer_2, layer_3\)"):
        ShardWindowDataset(shard_set.shards, features=("layer_9",))
    bare = write_shard(tmp_path / "BARE.h5", "BARE", 2, features={}, depth=False)
    with pytest.raises(ShardError, match="no depth maps"):
        ShardWindowDataset(bare, depth_maps=True)
    with pytest.raises(ShardError, match=r"no feature layer_2 \(has: none\)"):
        ShardWindowDataset(bare, features=("layer_2",))
    with pytest.raises(ConfigError, match="cannot find the images of sequence SEQ-B"):
        ShardWindowDataset(shard_set.shards[1], images=True)
    with pytest.raises(ConfigError, match="resize applies to images"):
        ShardWindowDataset(shard_set.shards, resize=(32, 24))
    with pytest.raises(ConfigError, match="unknown image_dtype"):
        ShardWindowDataset(shard_set.shards, image_dtype="float16")
    with pytest.raises(ShardError, match="cannot open as HDF5"):
        ShardWindowDataset(tmp_path / "missing.h5")
    with pytest.raises(IndexError):
        ShardWindowDataset(shard_set.shards[2])[1]


def test_real_mot17_shard_through_the_loader(mot17_mini, tmp_path):
    from labelgen.pipeline import RunConfig, run_dataset

    config = RunConfig(depth="groundplane", segmenter="ellipse", window=2, stride=1, save_depth=True)
    result = run_dataset(mot17_mini, tmp_path, config, progress=False).results[0]
    ds = ShardWindowDataset(
        result.path, 4, 2, images=True, image_root=mot17_mini / "train", resize=(480, 270), depth_maps=True
    )
    shard = read_all(result.path)
    assert len(ds) == 1
    images, targets = collate_windows([ds[0]])
    assert images.shape == (4, 3, 270, 480)
    assert sum(len(t["boxes"]) for t in targets) == 88
    for t in targets:
        check_frame(t, shard, t["frame_index"], ())
