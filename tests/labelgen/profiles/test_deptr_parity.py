"""The deptr-mot profile against what the DepTR-MOT training code computes online (tests/data/parity/deptr).

Every array within ``max|a - b| <= 1e-4 * max|b|`` (SPEC.md, Tolerance).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import deptr_fixture
from vda_recipe import within_tolerance

from labelgen import open_shard
from labelgen.alignment import loss_ready_for_input
from labelgen.labels import FLAG_EMPTY_MASK
from labelgen.profiles.deptr_mot import trainer_boxes, trainer_frames
from labelgen.shard.validate import validate_shard
from teachers.base import TrainerClip
from teachers.depth.vda.preprocess import trainer_network_input

BOUND = 1e-4
CLIPS = (1, 2)
DENSE_CLIPS = (1,)  # tests/data keeps clip 2's dense arrays (input, vit_input, depth, layers) out: tests/data/README.md


@pytest.fixture(scope="module")
def expected():
    return deptr_fixture.expected()


@pytest.fixture(scope="module")
def frames() -> dict[int, np.ndarray]:
    """gt frame number -> (H, W, 3) uint8 RGB of the parity video."""
    paths = sorted((deptr_fixture.parity_dir() / "frames").glob("*.png"))
    return {int(p.stem): cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths}


@pytest.fixture(scope="module")
def vda(vda_checkpoint: Path):
    from teachers.depth.vda.adapter import VideoDepthAnythingTeacher

    return VideoDepthAnythingTeacher(checkpoint=vda_checkpoint)


@pytest.mark.parametrize("clip", DENSE_CLIPS)
def test_trainer_input_and_vit_input(clip: int, expected, frames) -> None:
    images = np.stack([frames[int(f)] for f in expected[f"clip{clip}_frames"]])
    batch = trainer_frames(images, (270, 480))
    assert within_tolerance(batch, expected[f"clip{clip}_input"][0]) <= BOUND
    vit = trainer_network_input(torch.from_numpy(batch)).numpy()
    assert vit.shape == expected[f"clip{clip}_vit_input"].shape == (4, 3, 266, 476)
    assert within_tolerance(vit, expected[f"clip{clip}_vit_input"]) <= BOUND


def test_trainer_frames_stretch_matches_torch_bilinear(frames) -> None:
    """Epochs 0-71: the collate's bilinear resize (align_corners=False) to 480x2048."""
    image = frames[1][None]
    got = trainer_frames(image, (480, 2048))
    reference = torch.nn.functional.interpolate(
        torch.from_numpy(image.astype(np.float32) / 255).permute(0, 3, 1, 2), size=(480, 2048), mode="bilinear",
        align_corners=False,
    )
    assert got.shape == (1, 3, 480, 2048)
    assert np.array_equal(got, reference.numpy())


@pytest.mark.parametrize("clip", DENSE_CLIPS)
def test_clip_depth_and_features(clip: int, expected, vda) -> None:
    batch = expected[f"clip{clip}_input"][0]
    frames = [int(f) for f in expected[f"clip{clip}_frames"]]
    prediction = vda.predict_trainer_clip(
        TrainerClip(batch, [Path(f"{f:06d}.png") for f in frames], frames, Path(".")), deptr_fixture.FEATURES
    )
    assert within_tolerance(prediction.depth, expected[f"clip{clip}_depth"][0]) <= BOUND
    for name in deptr_fixture.FEATURES:
        assert within_tolerance(prediction.features[name].data, expected[f"clip{clip}_{name}"]) <= BOUND


@pytest.mark.parametrize("clip", CLIPS)
def test_trainer_boxes(clip: int, expected) -> None:
    gt = np.loadtxt(deptr_fixture.parity_dir() / "gt.txt", delimiter=",", dtype=np.float64)
    key = {(int(r[0]), int(r[1])): r[2:6] for r in gt}
    rows = np.array([key[(int(f), int(t))] for f, t in zip(expected[f"clip{clip}_inst_frame"], expected[f"clip{clip}_inst_track_id"])])
    cxcywh, prompt = trainer_boxes(rows.astype(np.float32), (480, 270), (270, 480))
    assert within_tolerance(cxcywh, expected[f"clip{clip}_inst_box_cxcywh_norm"]) <= BOUND
    assert within_tolerance(prompt, expected[f"clip{clip}_inst_prompt_box_xyxy"]) <= BOUND


def test_shard_is_valid_v2(deptr_parity_shard: Path) -> None:
    assert validate_shard(deptr_parity_shard) == []
    with open_shard(deptr_parity_shard) as shard:
        assert shard.attrs["schema_version"] == 2
        assert shard.profile == "deptr-mot"
        assert shard.trainer_inputs == ["native"]
        assert shard.clip_rows.tolist() == [[0, 2, 4, 6], [1, 3, 5, 7]]  # the authors' two windows of 8 frames


@pytest.mark.parametrize("clip", CLIPS)
def test_shard_targets_features_and_depth(clip: int, deptr_parity_shard: Path, expected) -> None:
    with open_shard(deptr_parity_shard) as shard:
        trainer = shard.trainer("native")
        assert trainer.input_hw == (270, 480)
        rows = trainer.clip_targets(clip - 1)
        inst = shard.instances
        assert np.array_equal(inst["frame"][rows["instance"]], expected[f"clip{clip}_inst_frame"])
        assert np.array_equal(inst["track_id"][rows["instance"]], expected[f"clip{clip}_inst_track_id"])
        assert within_tolerance(rows["depth"], expected[f"clip{clip}_inst_target"]) <= BOUND
        assert np.array_equal(trainer.mask_area[rows["instance"]], expected[f"clip{clip}_inst_mask_area"])
        if clip not in DENSE_CLIPS:
            return
        frame_rows = shard.clip_rows[clip - 1]
        for name in deptr_fixture.FEATURES:
            raw = np.stack([trainer.feature(name, r, "features") for r in frame_rows])
            assert within_tolerance(raw, expected[f"clip{clip}_{name}"]) <= BOUND
            ready = np.stack([trainer.feature(name, r, "aligned") for r in frame_rows])
            reference = loss_ready_for_input(name, torch.from_numpy(expected[f"clip{clip}_{name}"]), (270, 480)).numpy()
            assert within_tolerance(ready, reference) <= BOUND
        saved = trainer.group["depth"][clip - 1].astype(np.float32)  # float16 on disk: for inspection
        assert within_tolerance(saved, expected[f"clip{clip}_depth"][0]) <= 1e-3


def test_instance_table_is_the_mean_of_clip_targets(deptr_parity_shard: Path) -> None:
    with open_shard(deptr_parity_shard) as shard:
        trainer = shard.trainer("native")
        targets = trainer.targets
        sums = np.bincount(targets["instance"], weights=targets["depth"], minlength=shard.instances.num_rows)
        counts = np.bincount(targets["instance"], minlength=shard.instances.num_rows)
        assert counts.min() == 1  # every frame of 8 is in exactly one of the two clips
        assert np.allclose(shard.instances["depth"], sums / counts, rtol=1e-5)
        assert np.array_equal(shard.instances["mask_pixels"], trainer.mask_area)


def test_empty_mask_target_is_zero(expected) -> None:
    from labelgen.profiles.deptr_mot import FrameMasks
    from teachers.base import MaskSet

    masks = FrameMasks.from_masks(MaskSet([np.zeros((4, 5), bool), np.ones((4, 5), bool)], np.zeros(2, bool)))
    depth = np.full((4, 5), 2.0, np.float32)
    targets = masks.targets(depth)
    assert targets[0] == expected["edge_empty_mask_target"].item() == 0.0
    assert targets[1] == pytest.approx(2.0 * 20 / (20 + 1e-6))
    labels = masks.labels(depth, np.zeros(2, bool))
    assert labels.flags[0] & FLAG_EMPTY_MASK and labels.depth[0] == 0 and np.isnan(labels.depth_median[0])
