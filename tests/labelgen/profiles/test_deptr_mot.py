"""The deptr-mot profile's mechanics: clips, trainer inputs, stand-in teachers, the CLI, validation."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from labelgen import open_shard
from labelgen.cli import main
from labelgen.clips import last_clip_of_row, plan_training_clips
from labelgen.errors import ConfigError
from labelgen.pipeline import DeptrMotProfile, RunConfig, run_dataset
from labelgen.profiles.deptr_mot import resolve_input, trainer_boxes
from labelgen.shard.validate import validate_shard
from teachers.base import SegmentRequest
from teachers.segment.grabcut import GrabCutSegmenter
from teachers.segment.simple import BoxSegmenter


def test_clips_follow_the_authors_sampling() -> None:
    clips = plan_training_clips(10, 4, 2)
    assert [c.rows for c in clips] == [(0, 2, 4, 6), (1, 3, 5, 7), (2, 4, 6, 8), (3, 5, 7, 9)]
    assert plan_training_clips(7, 4, 2)[0].rows == (0, 2, 4, 6) and len(plan_training_clips(7, 4, 2)) == 1
    assert plan_training_clips(6, 4, 2) == []  # T <= (L - 1) K: no clip, as the authors' dataset
    last = last_clip_of_row(clips, 10)
    assert last.tolist() == [0, 1, 2, 3, 2, 3, 2, 3, 2, 3]
    with pytest.raises(ConfigError, match="length and interval"):
        plan_training_clips(10, 0, 2)


def test_trainer_input_names() -> None:
    assert resolve_input("native", (1920, 1080)).hw == (1080, 1920)
    assert resolve_input("480x2048", (1920, 1080)).hw == (480, 2048)
    for bad in ("2048", "480x", "0x10", "big"):
        with pytest.raises(ConfigError, match="expected HxW"):
            resolve_input(bad, (1920, 1080))
    with pytest.raises(ConfigError, match="repeat"):
        RunConfig(depth="groundplane", segmenter="ellipse", profile=DeptrMotProfile(trainer_inputs=("native", "native")))
    with pytest.raises(ConfigError, match="no loss-ready form"):
        RunConfig(depth="groundplane", segmenter="ellipse", profile="deptr-mot", features=("layer_1",))


def test_trainer_boxes_stretch() -> None:
    """A 1920x1080 box at 480x2048: scaled per axis, normalised, and the prompt back in pixels."""
    cxcywh, prompt = trainer_boxes(np.array([[960, 540, 192, 108]], np.float32), (1920, 1080), (480, 2048))
    assert np.allclose(cxcywh, [[0.55, 0.55, 0.1, 0.1]])
    assert np.allclose(prompt, [[1024, 240, 1228.8, 288]])


@pytest.mark.parametrize("segmenter", [BoxSegmenter(), GrabCutSegmenter(iterations=1, margin=0.25, max_side=400, min_fraction=0.15)])
def test_box_segmenters_with_full_frame_regions(segmenter) -> None:
    """Full-frame regions (the deptr-mot request) get the mask of the box placed in the frame."""
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    image[20:50, 30:45] = 250
    boxes = np.array([[28.5, 18.2, 19.0, 33.0]], np.float32)
    own = np.array([[28, 18, 48, 52]], np.int32)
    def request(regions):
        return SegmentRequest(image, boxes, regions, np.array([1], np.int32), Path("a.png"), Path("."))
    cut = segmenter.segment(request(own))
    full = segmenter.segment(request(np.array([[0, 0, 80, 60]], np.int32)))
    assert full.masks[0].shape == (60, 80)
    assert np.array_equal(full.masks[0][18:52, 28:48], cut.masks[0])
    assert not full.masks[0][:18].any() and not full.masks[0][:, 48:].any()


def test_stand_ins_on_mot17_mini_write_valid_v2(mot17_mini: Path, tmp_path: Path) -> None:
    """The acceptance run: --profile deptr-mot on the real 4-frame sample (clips of 2 frames, 1 apart)."""
    out = tmp_path / "shards"
    args = [
        "run", str(mot17_mini), "--out", str(out), "--profile", "deptr-mot", "--depth", "groundplane",
        "--segmenter", "ellipse", "--clip-length", "2", "--clip-interval", "1",
    ]  # fmt: skip
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    shard_path = out / "MOT17-02-FRCNN.h5"
    assert validate_shard(shard_path) == []
    with open_shard(shard_path) as shard:
        assert shard.trainer_inputs == ["480x2048", "native"]
        assert shard.clip_rows.tolist() == [[0, 1], [1, 2], [2, 3]]
        stretch, native = shard.trainer("480x2048"), shard.trainer("native")
        assert stretch.input_hw == (480, 2048) and native.input_hw == (1080, 1920)
        # 22 boxes per frame, 3 clips of 2 frames
        assert stretch.targets.num_rows == native.targets.num_rows == 3 * 2 * 22
        for trainer in (stretch, native):  # groundplane: finite, positive pseudo-depth under every box
            assert np.all(np.isfinite(trainer.targets["depth"])) and np.all(trainer.targets["depth"] > 0)
        assert (stretch.mask_area < native.mask_area).all()  # 480x2048 has half the pixels of 1080x1920
        assert shard.attrs["teachers"]["depth"]["stand_in"] is True
    result = CliRunner().invoke(main, ["inspect", str(shard_path)])
    assert "profile deptr-mot: 3 clips of 2 frames 1 apart" in result.output
    assert "trainer      480x2048 (480x2048): 132 clip targets" in result.output


def test_too_short_sequences_are_skipped(demo_root: Path, tmp_path: Path) -> None:
    config = RunConfig(depth="file", segmenter="file", profile=DeptrMotProfile(clip_length=6, clip_interval=2, trainer_inputs=("native",)))
    with pytest.raises(ConfigError, match="nothing to label in 1 sequence"):
        run_dataset(demo_root, tmp_path, config, progress=False)
    summary = run_dataset(demo_root, tmp_path, config, progress=False, allow_empty=True)
    assert [r.status for r in summary.results] == ["skipped"]
    assert "hold no clip of 6 frames 2 apart" in summary.results[0].reason


def test_depth_reading_segmenter_is_refused(demo_root: Path, tmp_path: Path) -> None:
    config = RunConfig(depth="file", segmenter="occluder", profile=DeptrMotProfile(trainer_inputs=("native",)))
    with pytest.raises(ConfigError, match="reads the frame's depth"):
        run_dataset(demo_root, tmp_path, config, progress=False, keep_going=False)


def test_real_teacher_without_trainer_path_is_refused(demo_root: Path, tmp_path: Path, monkeypatch) -> None:
    from teachers.depth.groundplane import GroundPlaneDepth

    monkeypatch.setattr(GroundPlaneDepth, "frames_are_independent", False)
    config = RunConfig(depth="groundplane", segmenter="file", profile=DeptrMotProfile(trainer_inputs=("native",)))
    with pytest.raises(ConfigError, match="does not support the deptr-mot profile"):
        run_dataset(demo_root, tmp_path, config, progress=False)
    assert not list(tmp_path.iterdir())  # refused before anything was written


def test_exact_depth_gives_exact_targets(demo_root: Path, tmp_path: Path) -> None:
    """file depth + file masks at native size: every target is the masked mean of the metre map."""
    config = RunConfig(depth="file", segmenter="file", profile=DeptrMotProfile(trainer_inputs=("native",)))
    summary = run_dataset(demo_root, tmp_path, config, progress=False, keep_going=False)
    path = summary.results[0].path
    assert validate_shard(path) == []
    seq = demo_root / "train" / "DEMO-01"
    import cv2

    with open_shard(path) as shard:
        trainer = shard.trainer("native")
        targets, inst = trainer.targets, shard.instances
        for k in range(0, targets.num_rows, 7):
            row = int(targets["instance"][k])
            frame_row = int(shard.clip_rows[targets["clip"][k], targets["slot"][k]])
            stem = Path(shard.frames["image"][frame_row]).stem
            depth = cv2.imread(str(seq / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) * np.float32(0.001)
            ids = cv2.imread(str(seq / "masks" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
            mask = ids == inst["track_id"][row]
            want = depth[mask].sum(dtype=np.float64) / (mask.sum() + 1e-6)
            assert targets["depth"][k] == pytest.approx(want, rel=1e-5)


def _copy(src: Path, dst: Path) -> Path:
    shutil.copy(src, dst)
    return dst


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda f: f["clips/rows"].__setitem__((0, 1), 3), "clips/rows is not every complete clip"),
        (lambda f: f["trainer/native/targets/instance"].__setitem__(0, 100), "not a box of the frame"),
        (lambda f: f["trainer/native/targets/depth"].__setitem__(0, np.nan), "finite and >= 0"),
        (lambda f: f.attrs.__setitem__("trainer_inputs", '["480x2048"]'), "does not list the groups"),
        (lambda f: f["trainer/native/mask_area"].__setitem__(0, 0), "an empty mask must give 0"),
        (lambda f: f.attrs.__delitem__("clip_length"), "missing root attribute clip_length"),
        (lambda f: f.attrs.__setitem__("feature_format", "raw"), "does not write"),
    ],
)
def test_validate_catches_broken_deptr_shards(deptr_parity_shard: Path, tmp_path: Path, corrupt, message: str) -> None:
    path = _copy(deptr_parity_shard, tmp_path / "bad.h5")
    with h5py.File(path, "r+") as f:
        if "feature_format" in message or "does not write" in message:
            del f["trainer/native/features"]
        corrupt(f)
    errors = validate_shard(path)
    assert any(message in e for e in errors), errors
