"""labelgen.integrations.deptr against the DepTR-MOT parity vectors (tests/data/parity/deptr).

Arrays agree within ``max|a - b| <= 1e-4 * max|b|`` (SPEC.md, Tolerance).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

import deptr_fixture
from vda_recipe import within_tolerance

from labelgen.alignment import loss_ready, loss_ready_for_input
from labelgen.errors import ConfigError, ShardError
from labelgen.integrations.deptr import DeptrClipDataset, alignment_loss_from_ready, collate, phase_input
from labelgen.pipeline import DeptrMotProfile, RunConfig, run_dataset

BOUND = 1e-4
CLIPS = (1, 2)
DENSE_CLIPS = (1,)  # tests/data keeps clip 2's dense arrays (input, layers) out: tests/data/README.md
NATIVE_HW = (270, 480)
ALIGNED_SHAPES = {"layer_2": (48, 34, 60), "layer_3": (96, 17, 30), "layer_4": (192, 9, 15)}  # ceil(270/s) x ceil(480/s)


@pytest.fixture(scope="module")
def expected():
    return deptr_fixture.expected()


@pytest.fixture(scope="module")
def raw(deptr_parity_shard: Path) -> DeptrClipDataset:
    return DeptrClipDataset(deptr_parity_shard, trainer_input="native", features="raw")


@pytest.fixture(scope="module")
def aligned(deptr_parity_shard: Path) -> DeptrClipDataset:
    return DeptrClipDataset(deptr_parity_shard, trainer_input="native", features="aligned")


@pytest.mark.parametrize("clip", CLIPS)
def test_clip_sample_matches_the_authors_dataloader_and_targets(clip: int, raw: DeptrClipDataset, expected) -> None:
    sample = raw[clip - 1]
    assert sample["clip"] == clip - 1 and len(raw) == 2
    assert [t["frame"] for t in sample["targets"]] == expected[f"clip{clip}_frames"].tolist()
    assert sample["images"].dtype == torch.float32 and sample["images"].shape == (4, 3, *NATIVE_HW)
    if clip in DENSE_CLIPS:
        assert within_tolerance(sample["images"].numpy(), expected[f"clip{clip}_input"][0]) <= BOUND
    targets = sample["targets"]
    boxes = torch.cat([t["boxes"] for t in targets]).numpy()
    depth = torch.cat([t["depth"] for t in targets]).numpy()
    assert depth.shape == (168, 1) and depth.dtype == np.float32
    assert np.array_equal(torch.cat([t["track_ids"] for t in targets]).numpy(), expected[f"clip{clip}_inst_track_id"])
    assert within_tolerance(boxes, expected[f"clip{clip}_inst_box_cxcywh_norm"]) <= BOUND
    assert within_tolerance(depth[:, 0], expected[f"clip{clip}_inst_target"]) <= BOUND
    for name in deptr_fixture.FEATURES if clip in DENSE_CLIPS else ():
        assert within_tolerance(sample["features"][name].numpy(), expected[f"clip{clip}_{name}"]) <= BOUND
    assert "layer_1" not in sample["features"]  # not stored in this shard


@pytest.mark.parametrize("clip", DENSE_CLIPS)
def test_loss_ready_features_match_the_resampled_expected_layers(clip: int, aligned: DeptrClipDataset, expected) -> None:
    features = aligned[clip - 1]["features"]
    for name in deptr_fixture.FEATURES:
        reference = loss_ready_for_input(name, torch.from_numpy(expected[f"clip{clip}_{name}"]), NATIVE_HW)
        assert features[name].shape == (4, *ALIGNED_SHAPES[name])
        assert within_tolerance(features[name].numpy(), reference.numpy()) <= BOUND
        # Their loss resamples depth_fea along channels, then to the detector map size: on
        # loss-ready maps both are the identity, so their criterion can take them unchanged.
        channels, height, width = ALIGNED_SHAPES[name]
        assert torch.equal(loss_ready(features[name], channels, (height, width)), features[name])


def test_target_dict_is_dfine_format(raw: DeptrClipDataset, expected) -> None:
    target = raw[1]["targets"][2]  # frame 6
    n = len(target["boxes"])
    assert target["frame"] == 6 and target["frame_index"] == 5
    assert target["image_id"].tolist() == [6] and target["image_id"].dtype == torch.int64
    assert target["labels"].dtype == torch.int64 and target["labels"].tolist() == [1] * n
    assert target["orig_size"].tolist() == [480, 270] and target["orig_size"].dtype == torch.int64
    assert target["iscrowd"].dtype == torch.int64 and not target["iscrowd"].any()
    assert target["area"].dtype == torch.float32 and target["area"].shape == (n,)
    assert target["boxes_fmt"] == "cxcywh" and target["image_path"].endswith("img1/000006.png")
    assert Path(target["image_path"]).is_file()
    assert target["depth_valid"].dtype == torch.bool and target["depth_valid"].all()


def test_label_map(deptr_parity_shard: Path) -> None:
    ds = DeptrClipDataset(deptr_parity_shard, trainer_input="native", images=False, features=None, label_map={1: 0})
    assert ds[0]["targets"][0]["labels"].unique().tolist() == [0]
    with pytest.raises(ConfigError, match=str(deptr_parity_shard)):
        DeptrClipDataset(deptr_parity_shard, trainer_input="native", label_map={2: 0})


@pytest.mark.parametrize("features", ["aligned", "raw"])
def test_collate_shapes_through_a_dataloader(deptr_parity_shard: Path, features: str) -> None:
    ds = DeptrClipDataset(deptr_parity_shard, trainer_input="native", features=features)
    images, targets, depths, depth_fea = next(iter(DataLoader(ds, batch_size=2, num_workers=2, collate_fn=collate)))
    assert images.shape == (8, 3, *NATIVE_HW) and images.dtype == torch.float32
    assert len(targets) == len(depths) == 8
    assert [t["frame"] for t in targets] == [1, 3, 5, 7, 2, 4, 6, 8]  # clip by clip, as [B, T] flattened
    assert all(d.shape == (42, 1) and d is t["depth"] for d, t in zip(depths, targets))
    assert len(depth_fea) == 4 and depth_fea[0] is None
    raw_shapes = {"layer_2": (96, 38, 68), "layer_3": (192, 19, 34), "layer_4": (384, 10, 17)}
    shapes = ALIGNED_SHAPES if features == "aligned" else raw_shapes
    for i, name in enumerate(deptr_fixture.FEATURES, start=1):
        assert depth_fea[i].shape == (8, *shapes[name]) and depth_fea[i].dtype == torch.float32


def test_collate_without_images_or_features(deptr_parity_shard: Path) -> None:
    ds = DeptrClipDataset(deptr_parity_shard, trainer_input="native", images=False, features=None)
    batch = collate([ds[0]])
    assert batch.images is None and batch.depth_fea is None and len(batch.targets) == 4
    moved = batch.to("meta")  # a move that shows (on CPU, "cpu" is a no-op): the Nones stay None
    assert moved.images is None and moved.depth_fea is None
    assert all(d.device.type == "meta" for d in moved.depths)
    assert moved.targets[0]["image_path"] == batch.targets[0]["image_path"]


def test_batch_to_moves_every_tensor_and_keeps_the_rest(raw: DeptrClipDataset) -> None:
    """``DeptrBatch.to``: every tensor of the batch (images, each target's tensors, depths, the
    loaded feature maps) on the device, shapes and dtypes kept, the rest (strings, numbers, the
    unloaded map's None) as it was, the batch itself unchanged, a tensor held twice moved once.
    The "meta" device makes the move visible without a GPU."""
    batch = collate([raw[0], raw[1]])
    moved = batch.to(torch.device("meta"), non_blocking=True)

    def same_but_meta(before: torch.Tensor, after: torch.Tensor) -> None:
        assert before.device.type == "cpu" and after.device.type == "meta"
        assert after.shape == before.shape and after.dtype == before.dtype

    same_but_meta(batch.images, moved.images)
    assert len(moved.targets) == len(batch.targets) == len(moved.depths) == 8
    tensors = 0
    for before, after in zip(batch.targets, moved.targets):
        assert after.keys() == before.keys()
        for key, value in before.items():
            if isinstance(value, torch.Tensor):
                same_but_meta(value, after[key])
                tensors += 1
            else:  # image_path, boxes_fmt, frame, frame_index: kept as they are
                assert after[key] == value and type(after[key]) is type(value), key
    assert tensors == 8 * 9  # per target: boxes, labels, image_id, area, iscrowd, orig_size, depth, depth_valid, track_ids
    for before, after in zip(batch.depths, moved.depths):
        same_but_meta(before, after)
    # depths[i] is targets[i]["depth"] in the batch: moved once, still one tensor on the device
    assert all(d is t["depth"] for d, t in zip(moved.depths, moved.targets))
    assert len(moved.depth_fea) == 4 and batch.depth_fea[0] is None and moved.depth_fea[0] is None
    for before, after in zip(batch.depth_fea[1:], moved.depth_fea[1:]):
        same_but_meta(before, after)


def test_alignment_loss_from_ready_is_the_loss_on_raw_maps(aligned: DeptrClipDataset, raw: DeptrClipDataset) -> None:
    ready, native = collate([aligned[0]]), collate([raw[0]])
    torch.manual_seed(0)
    fea = [torch.randn(4, 256, h, w) for _, h, w in ALIGNED_SHAPES.values()]
    loss = alignment_loss_from_ready(fea, ready.depth_fea)
    from_raw = alignment_loss_from_ready(
        fea, [None] + [loss_ready_for_input(n, native.depth_fea[i], NATIVE_HW) for i, n in enumerate(deptr_fixture.FEATURES, 1)]
    )
    assert loss.shape == () and 0 < loss.item() < 2
    assert loss.item() == pytest.approx(from_raw.item(), abs=1e-5)
    with pytest.raises(ValueError, match="aligned"):
        alignment_loss_from_ready(fea, [None] * 4)


def test_phase_input() -> None:
    assert [phase_input(e) for e in (-1, 0, 71, 72, 79)] == ["480x2048"] * 3 + ["native"] * 2
    assert phase_input(9, stop_epoch=10, base="544x960") == "544x960"
    assert phase_input(10, stop_epoch=10, base="544x960") == "native"
    with pytest.raises(ConfigError, match="960"):
        phase_input(0, base="960")


@pytest.fixture(scope="module")
def empty_mask_shard(tmp_path_factory, vda_checkpoint: Path) -> tuple[Path, int, int]:
    """A demo sequence labelled deptr-mot whose frame 3 has no mask for track 2: (shard, frame, track)."""
    from labelgen.synthetic import make_demo_sequence

    root = tmp_path_factory.mktemp("deptr_empty")
    seq = make_demo_sequence(root, num_frames=9, width=96, height=64, num_people=4, seed=3)
    path = seq / "masks" / "000003.png"
    instance_map = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert (instance_map == 2).any()
    instance_map[instance_map == 2] = 0
    cv2.imwrite(str(path), instance_map)
    config = RunConfig(depth=f"vda:checkpoint={vda_checkpoint}", segmenter="file", profile=DeptrMotProfile(trainer_inputs=("native",)))
    summary = run_dataset(root, root / "shards", config, progress=False, keep_going=False)
    assert [r.status for r in summary.results] == ["done"], summary
    return root / "shards" / "DEMO-01.h5", 3, 2


def test_empty_mask_row_is_kept_with_a_zero_target(empty_mask_shard: tuple[Path, int, int]) -> None:
    shard, frame, track = empty_mask_shard
    ds = DeptrClipDataset(shard, trainer_input="native")
    seen = 0
    for i in range(len(ds)):  # frame 3 (row 2) is in clips 0 and 2, slots 1 and 0
        for target in ds[i]["targets"]:
            if target["frame"] != frame:
                assert target["depth_valid"].all()
                continue
            hit = target["track_ids"] == track
            assert hit.sum() == 1 and len(target["boxes"]) == len(target["depth"])  # the row is kept
            assert target["depth"][hit].item() == 0.0 and not target["depth_valid"][hit].item()
            assert (target["depth"][~hit] > 0).all() and target["depth_valid"][~hit].all()
            seen += 1
    assert seen == 2


def test_errors_name_the_file(tmp_path: Path, demo_root: Path, deptr_parity_shard: Path, empty_mask_shard) -> None:
    summary = run_dataset(demo_root, tmp_path / "default", RunConfig(), progress=False, keep_going=False)
    default_shard = summary.results[0].path
    with pytest.raises(ShardError, match=f"{default_shard}.*profile 'default'"):
        DeptrClipDataset(default_shard)
    with pytest.raises(ShardError, match=f"{deptr_parity_shard}.*no trainer input '480x2048' \\(has: native\\)"):
        DeptrClipDataset(deptr_parity_shard)
    loss_ready_only = empty_mask_shard[0]
    with pytest.raises(ShardError, match=f"{loss_ready_only}.*no raw feature layer_2"):
        DeptrClipDataset(loss_ready_only, trainer_input="native", features="raw")
    missing = tmp_path / "absent.h5"
    with pytest.raises(ShardError, match=str(missing)):
        DeptrClipDataset(missing)
    with pytest.raises(ConfigError, match="features"):
        DeptrClipDataset(deptr_parity_shard, trainer_input="native", features="both")


def test_batch_of_different_sizes_is_refused(deptr_parity_shard: Path, empty_mask_shard) -> None:
    parity = DeptrClipDataset(deptr_parity_shard, trainer_input="native", features=None)
    demo = DeptrClipDataset(empty_mask_shard[0], trainer_input="native", features=None)
    with pytest.raises(ConfigError, match="input size"):
        collate([parity[0], demo[0]])
