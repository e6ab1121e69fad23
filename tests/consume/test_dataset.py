"""ShardWindowDataset and collate_windows: windows, every label against h5py, workers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from consume_shards import read_all, write_images, write_shard
from labelgen.dataset import ShardWindowDataset, collate_windows, plan_training_windows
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
def test_plan_training_windows(frames, window, stride, short, expected):
    assert plan_training_windows(frames, window, stride, short) == expected


def test_plan_training_windows_rejects_bad_settings():
    with pytest.raises(ConfigError, match="window and stride must be >= 1"):
        plan_training_windows(5, 0, 1)
    with pytest.raises(ConfigError, match="short-sequence policy 'pad'"):
        plan_training_windows(5, 2, 1, "pad")


@pytest.mark.parametrize("window, stride, short", [(2, 1, "whole"), (4, 2, "whole"), (4, 2, "skip")])
def test_windows_stay_inside_sequences(shard_set, window, stride, short):
    ds = ShardWindowDataset(shard_set.shards, window, stride, short=short)
    expected = [
        (seq, start, length)
        for seq, frames in (("SEQ-A", 7), ("SEQ-B", 3), ("SEQ-C", 1))
        for start, length in plan_training_windows(frames, window, stride, short)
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
        assert target["features"][name].dtype == torch.float32  # decoded, whatever the storage encoding
        np.testing.assert_array_equal(target["features"][name].numpy(), shard["features"][name][row].astype(np.float32))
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
    from labelgen.pipeline import DefaultProfile, RunConfig, run_dataset

    config = RunConfig(depth="groundplane", segmenter="ellipse", save_depth=True, profile=DefaultProfile(window=2, stride=1))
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


# --- target_format="dfine" ---------------------------------------------------------------------

DFINE_KEYS = {
    "labels", "boxes", "image_id", "area", "iscrowd", "orig_size", "depth", "depth_valid",
    "track_ids", "sequence", "frame", "frame_index", "image_path", "features", "depth_map",
}


def test_dfine_targets_match_the_shard(shard_set):
    from labelgen.export import coco_dict

    shards = [read_all(p) for p in shard_set.shards]
    first_id = np.cumsum([1] + [len(s["frames"]["frame"]) for s in shards])  # every frame counts, shard order
    coco_ids = {(im["sequence"], im["frame"]): im["id"] for im in coco_dict(shard_set.shards)["images"]}
    ds = ShardWindowDataset(shard_set.shards, 2, 1, target_format="dfine", features=("layer_2",), depth_maps=True)
    seen = set()
    for i in range(len(ds)):
        shard_no, _ = ds.window_rows(i)
        shard = shards[shard_no]
        for t in ds[i]["frames"]:
            assert set(t) == DFINE_KEYS
            row = t["frame_index"]
            start, count = int(shard["frames"]["instance_start"][row]), int(shard["frames"]["instance_count"][row])
            width, height = (int(v) for v in shard["attrs"]["image_size"])
            x, y, w, h = shard["box"][start:start + count].astype(np.float64).T
            assert t["labels"].dtype == torch.int64
            np.testing.assert_array_equal(t["labels"].numpy(), shard["class"][start:start + count])
            assert t["boxes"].dtype == torch.float32 and t["boxes"].shape == (count, 4)
            want = np.clip(np.stack([(x + w / 2) / width, (y + h / 2) / height, w / width, h / height], 1), 0, 1)
            np.testing.assert_allclose(t["boxes"].numpy(), want, rtol=1e-6)
            assert t["image_id"].dtype == torch.int64 and t["image_id"].tolist() == [first_id[shard_no] + row]
            assert t["image_id"].item() == coco_ids[(t["sequence"], t["frame"])]  # as export-coco numbers them
            assert t["area"].dtype == torch.float32
            np.testing.assert_allclose(t["area"].numpy(), w * h, rtol=1e-6)
            assert t["iscrowd"].dtype == torch.int64 and t["iscrowd"].tolist() == [0] * count
            assert t["orig_size"].tolist() == [width, height]  # [w, h], as D-FINE
            depth = shard["depth"][start:start + count]
            assert t["depth"].dtype == torch.float32 and t["depth"].shape == (count, 1)
            np.testing.assert_array_equal(t["depth"].numpy()[:, 0], depth)
            np.testing.assert_array_equal(t["depth_valid"].numpy(), np.isfinite(depth))
            np.testing.assert_array_equal(t["track_ids"].numpy(), shard["track_id"][start:start + count])
            np.testing.assert_array_equal(t["features"]["layer_2"].numpy(), shard["features"]["layer_2"][row])
            np.testing.assert_array_equal(t["depth_map"].numpy(), shard["depth_maps"][row].astype(np.float32))
            assert t["image_path"] == shard["frames"]["image"][row] and t["frame"] == shard["frames"]["frame"][row]
            seen.add(t["image_id"].item())
    assert any(not np.isfinite(s["depth"]).all() for s in shards)  # the check above met invalid depths
    _, targets = collate_windows([ds[0], ds[7], ds[len(ds) - 1]])  # SEQ-A rows 0-1, SEQ-B rows 1-2, SEQ-C row 0
    assert [t["image_id"].item() for t in targets] == [1, 2, 9, 10, 11]
    assert seen == set(range(1, 12))


def test_dfine_label_map(shard_set):
    ds = ShardWindowDataset(shard_set.shards, 2, 1, target_format="dfine", label_map={1: 0, 2: 1, 7: 2})
    shard = read_all(shard_set.shards[0])
    for t in ds[0]["frames"] + ds[3]["frames"]:
        start, count = int(shard["frames"]["instance_start"][t["frame_index"]]), len(t["labels"])
        want = [{1: 0, 2: 1, 7: 2}[c] for c in shard["class"][start:start + count]]
        assert t["labels"].tolist() == want and t["labels"].dtype == torch.int64
    with pytest.raises(ConfigError, match=r"SEQ-A\.h5: class 7 is not in label_map \(it maps \[1, 2\]\)"):
        ShardWindowDataset(shard_set.shards, target_format="dfine", label_map={1: 0, 2: 1})
    with pytest.raises(ConfigError, match="label_map applies to target_format='dfine'"):
        ShardWindowDataset(shard_set.shards, label_map={1: 0})
    with pytest.raises(ConfigError, match="unknown target_format 'coco'"):
        ShardWindowDataset(shard_set.shards, target_format="coco")


# --- augmentation through the dataset ------------------------------------------------------------

COORD_SIZE = (80, 60)  # (width, height) pixels
COORD_GRID = (10, 14)  # (h, w) feature cells
COORD_DEPTH = (12, 16)  # (h, w) depth map cells
# (x, y, w, h), class, depth; Crop(20, 10, 40, 30) keeps tracks 1, 3, 5 (4 only touches its edge)
COORD_BOXES = np.array(
    [[25, 15, 10, 10], [0, 0, 10, 8], [10, 5, 20, 20], [60, 20, 15, 10], [50, 30, 25, 25], [70, 45, 8, 10]], np.float32
)
COORD_CLASSES = np.array([1, 2, 7, 1, 2, 1], np.int32)
COORD_DEPTHS = np.array([5, np.nan, 12, 20, 30, 40], np.float32)


def cell_centres(cells: tuple[int, int], size=COORD_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """(h, w) image x and y of each cell centre of a grid covering the whole image."""
    (h, w), (width, height) = cells, size
    return np.meshgrid((np.arange(w) + 0.5) * width / w, (np.arange(h) + 0.5) * height / h, indexing="xy")


@pytest.fixture(scope="module")
def coord_shard(tmp_path_factory):
    """A 6-frame shard whose every frame holds the same six boxes, features encoding each cell's
    image x / y centre, a depth map encoding its x centre, and PNG images with red = x, green = y."""
    from labelgen.labels import QUANTILES, InstanceLabels
    from labelgen.mot.boxes import Boxes
    from labelgen.shard.writer import ShardWriter

    root = tmp_path_factory.mktemp("coord")
    seq_dir, path, frames = root / "COORD", root / "COORD.h5", 6
    width, height = COORD_SIZE
    y, x = np.mgrid[0:height, 0:width]
    (seq_dir / "img1").mkdir(parents=True)
    features = np.stack(cell_centres(COORD_GRID)).astype(np.float32)
    depth_map = cell_centres(COORD_DEPTH)[0].astype(np.float32)
    n = len(COORD_BOXES)
    with ShardWriter(path, frames) as writer:
        for frame in range(1, frames + 1):
            cv2.imwrite(str(seq_dir / f"img1/{frame:06d}.png"), np.stack([np.zeros_like(x), y, x], -1).astype(np.uint8))
            boxes = Boxes(
                track_id=np.arange(1, n + 1, dtype=np.int32), xywh=COORD_BOXES.copy(), cls=COORD_CLASSES.copy(),
                visibility=np.linspace(0.1, 0.9, n).astype(np.float32), clipped=np.zeros(n, bool),
            )
            labels = InstanceLabels(
                depth=COORD_DEPTHS.copy(), depth_median=COORD_DEPTHS + 1,
                mask_pixels=np.arange(10, 10 + n, dtype=np.int32),
                quantiles=np.repeat(COORD_DEPTHS[:, None], QUANTILES, 1) + np.linspace(-2, 2, QUANTILES, dtype=np.float32),
                flags=np.array([0, 1, 2, 4, 0, 1], np.uint8),
            )
            writer.add_frame(frame, f"img1/{frame:06d}.png", boxes, labels, depth=depth_map, features={"grid": (features, 5.7)})
        attrs = {
            "sequence": "COORD", "dataset": "TEST/train", "window": 2, "stride": 1,
            "window_scale": np.ones(frames), "window_shift": np.zeros(frames),
            "image_size": np.asarray(COORD_SIZE, np.int64),
            "teachers": {"depth": {"name": "test", "stand_in": True, "options": {}}},
            "labelgen_version": "0.1.0", "config_hash": "test", "input_fingerprint": "{\"version\": 1}", "source": str(seq_dir),
        }
        return writer.finish(attrs, DepthKind.METRIC, (5.0, 40.0))


def test_crop_drops_boxes_with_every_per_instance_column(coord_shard):
    from labelgen.augment import Crop

    shard = read_all(coord_shard)
    kept = [0, 2, 4]  # rows of tracks 1, 3, 5 (worked out by hand from COORD_BOXES)
    want_boxes = np.array([[5, 5, 10, 10], [0, 0, 10, 15], [30, 20, 10, 10]], np.float32)
    ds = ShardWindowDataset(coord_shard, 2, 2, features=("grid",), depth_maps=True, augment=Crop(20, 10, 40, 30))
    for t in ds[1]["frames"]:
        start = int(shard["frames"]["instance_start"][t["frame_index"]])
        rows = [start + k for k in kept]
        np.testing.assert_allclose(t["boxes"].numpy(), want_boxes, atol=1e-5)
        x, y, w, h = want_boxes.T
        want_cxcywh = np.stack([(x + w / 2) / 40, (y + h / 2) / 30, w / 40, h / 30], 1)  # over the output size
        np.testing.assert_allclose(t["boxes_cxcywh"].numpy(), want_cxcywh, atol=1e-6)
        for key, column in COLUMNS.items():
            if key != "boxes":
                np.testing.assert_array_equal(t[key].numpy(), shard[column][rows], err_msg=key)  # depth unchanged
        np.testing.assert_array_equal(t["depth_norm"].numpy(), normalise(shard["depth"][rows], 5.0, 40.0, DepthKind.METRIC))
        assert t["size"].tolist() == [30, 40] and t["orig_size"].tolist() == [60, 80]
        assert tuple(t["features"]["grid"].shape) == (2, 5, 7) and tuple(t["depth_map"].shape) == (6, 8)
    dfine = ShardWindowDataset(coord_shard, 1, 1, target_format="dfine", augment=Crop(20, 10, 40, 30))
    t = dfine[0]["frames"][0]
    assert t["track_ids"].tolist() == [1, 3, 5] and t["labels"].tolist() == [1, 7, 2]
    np.testing.assert_allclose(t["area"].numpy(), [100, 400, 625])  # the shard boxes' area, in original pixels
    assert t["iscrowd"].tolist() == [0, 0, 0] and t["depth_valid"].tolist() == [True, True, True]
    np.testing.assert_array_equal(t["depth"].numpy()[:, 0], [5, 12, 30])
    np.testing.assert_allclose(t["boxes"].numpy()[1], [5 / 40, 7.5 / 30, 10 / 40, 15 / 30], atol=1e-6)
    assert t["orig_size"].tolist() == [80, 60]


def test_augmented_windows_stay_aligned_with_one_draw_per_window(coord_shard):
    from labelgen.augment import Compose, HorizontalFlip, RandomCrop, Resize

    augment = Compose([RandomCrop(scale=(0.5, 0.9)), HorizontalFlip(0.5), Resize((64, 48))])
    ds = ShardWindowDataset(
        coord_shard, 3, 1, images=True, depth_maps=True, features=("grid",), augment=augment, seed=5, image_dtype="float32"
    )
    draws = set()
    for i in range(len(ds)):
        frames = ds[i]["frames"]
        first = frames[0]
        for t in frames[1:]:  # the same draw for every frame of the window
            torch.testing.assert_close(t["image"], first["image"], rtol=0, atol=0)
            torch.testing.assert_close(t["boxes"], first["boxes"], rtol=0, atol=0)
            torch.testing.assert_close(t["features"]["grid"], first["features"]["grid"], rtol=0, atol=0)
            torch.testing.assert_close(t["depth_map"], first["depth_map"], rtol=0, atol=0)
            assert t["track_ids"].tolist() == first["track_ids"].tolist()
        # What was drawn: a crop, maybe a mirror, the resize; the geometry below is worked out by hand.
        steps = ds.plan(i).steps
        crop, flip = steps[0], len(steps) == 3
        draws.add((crop, flip))
        kx, ky = 64 / crop.width, 48 / crop.height  # output pixels per source pixel

        def to_source(u, v):
            return crop.x0 + (64 - u if flip else u) / kx, crop.y0 + v / ky

        lo = np.array([crop.x0, crop.y0], np.float64)
        hi = lo + [crop.width, crop.height]
        a, b = np.clip(COORD_BOXES[:, :2], lo, hi), np.clip(COORD_BOXES[:, :2] + COORD_BOXES[:, 2:], lo, hi)
        keep = np.all(b > a, axis=1)
        ua, ub = (a[keep, 0] - crop.x0) * kx, (b[keep, 0] - crop.x0) * kx
        if flip:
            ua, ub = 64 - ub, 64 - ua
        va, vb = (a[keep, 1] - crop.y0) * ky, (b[keep, 1] - crop.y0) * ky
        np.testing.assert_allclose(first["boxes"].numpy(), np.stack([ua, va, ub - ua, vb - va], 1), atol=1e-4)
        assert first["track_ids"].tolist() == list(np.flatnonzero(keep) + 1)
        image = first["image"].numpy() * 255  # red / green: source x / y of each output pixel
        grid, depth_map = first["features"]["grid"].float().numpy(), first["depth_map"].numpy()
        assert first["image"].shape == (3, 48, 64) and grid.shape == (2, 8, 11) and depth_map.shape == (10, 13)
        for box in first["boxes"].numpy():
            cu, cv = box[0] + box[2] / 2, box[1] + box[3] / 2
            sx, sy = to_source(cu, cv)
            # the image pixel, feature cell and depth cell under the box centre encode its source position
            assert abs(image[0, int(cv), int(cu)] - sx) <= 1 / kx + 1 and abs(image[1, int(cv), int(cu)] - sy) <= 1 / ky + 1
            fx, fy = grid[:, int(cv * 8 / 48), int(cu * 11 / 64)]
            assert abs(fx - sx) <= max(80 / 14, crop.width / 11) and abs(fy - sy) <= max(60 / 10, crop.height / 8)
            assert abs(depth_map[int(cv * 10 / 48), int(cu * 13 / 64)] - sx) <= max(80 / 16, crop.width / 13)
    assert len(draws) == len(ds) == 4 and {flip for _, flip in draws} == {True, False}  # a draw per window
    again = ShardWindowDataset(coord_shard, 3, 1, features=("grid",), augment=augment, seed=5)
    loader = DataLoader(again, batch_size=1, num_workers=1, collate_fn=collate_windows)
    for i, (_, targets) in enumerate(loader):  # seeded: the same draw in a worker as here
        torch.testing.assert_close(targets[0]["boxes"], ds[i]["frames"][0]["boxes"])
        torch.testing.assert_close(targets[0]["features"]["grid"], ds[i]["frames"][0]["features"]["grid"])
    again.set_epoch(1)
    assert [again.plan(i) for i in range(len(again))] != [ds.plan(i) for i in range(len(ds))]


def test_augment_errors(shard_set, coord_shard):
    from labelgen.augment import Crop, Resize

    with pytest.raises(ConfigError, match="pass either resize or augment"):
        ShardWindowDataset(coord_shard, images=True, resize=(40, 30), augment=Resize((40, 30)))
    with pytest.raises(ConfigError, match="augment must be a labelgen.augment transform"):
        ShardWindowDataset(coord_shard, augment=lambda frame: frame)
    with pytest.raises(ConfigError, match=r"Crop\(x0=0, y0=0, width=70, height=10\) does not fit in a 64 x 48 image"):
        ShardWindowDataset([coord_shard, shard_set.shards[0]], augment=Crop(0, 0, 70, 10))
