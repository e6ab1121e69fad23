"""``labelgen run`` with the real teachers (tiny random transformers models, VDA recipe weights) on the synthetic sequence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")

import hf_tiny  # noqa: E402  (tests/teachers is on sys.path under pytest's default import mode)
from click.testing import CliRunner  # noqa: E402

from labelgen import open_shard  # noqa: E402
from labelgen.cli import main  # noqa: E402
from labelgen.shard.validate import validate_shard  # noqa: E402
from teachers.base import sha256_dir, sha256_file  # noqa: E402


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from transformers import DepthAnythingForDepthEstimation

    root = tmp_path_factory.mktemp("hf_models")
    depth = hf_tiny.save(DepthAnythingForDepthEstimation, hf_tiny.depth_anything_config(), root / "da2")
    return {"depth": depth, **hf_tiny.save_segmenters(root)}


@pytest.mark.parametrize("segmenter", ["sam2", "edgetam"])
def test_run_writes_valid_shards_with_hf_teachers(
    segmenter: str, models: dict[str, Path], demo_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    out = tmp_path / "shards"
    args = [
        "run", str(demo_root), "--out", str(out),
        "--depth", f"depth-anything-v2:model={models['depth']},input_size=42,batch=2",
        "--segmenter", f"{segmenter}:model={models[segmenter]},box_batch=4",
        "--window", "4", "--stride", "2", "--features", "neck_1,neck_4",
    ]  # fmt: skip
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    shard_path = out / "DEMO-01.h5"
    assert validate_shard(shard_path) == []
    with open_shard(shard_path) as shard:
        assert shard.depth_kind.value == "relative_disparity"
        assert shard.instances.num_rows > 0
        assert np.isfinite(shard.instances["depth"]).all()
        assert sorted(shard.feature_names) == ["neck_1", "neck_4"]
        assert shard.feature_stride("neck_1") == 1.75 and shard.feature_stride("neck_4") == 14.0
        assert shard.features("neck_4", 0).shape[0] == hf_tiny.depth_anything_config().fusion_hidden_size
        teachers = shard.attrs["teachers"]
        assert teachers["depth"]["checkpoints"] == {str(models["depth"]): sha256_dir(models["depth"])}
        assert teachers["segmenter"]["name"] == segmenter
        assert teachers["segmenter"]["checkpoints"] == {str(models[segmenter]): sha256_dir(models[segmenter])}


@pytest.mark.parametrize("mode, window, stride", [("engine", 4, 2), ("official", 32, 22)])
def test_run_with_vda_and_sam2_stores_vda_features(
    mode: str, window: int, stride: int, vda_checkpoint: Path, models: dict[str, Path], demo_root: Path,
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    out = tmp_path / "shards"
    args = [
        "run", str(demo_root), "--out", str(out),
        "--depth", f"vda:checkpoint={vda_checkpoint},size=vits,input_size=70,mode={mode}",
        "--segmenter", f"sam2:model={models['sam2']}",
        "--window", str(window), "--stride", str(stride), "--features", "layer_2,layer_3,layer_4", "--save-depth",
    ]  # fmt: skip
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    shard_path = out / "DEMO-01.h5"
    assert validate_shard(shard_path) == []
    with open_shard(shard_path) as shard:
        assert shard.depth_kind.value == "relative_disparity"
        assert shard.num_frames == 10
        # 160x120 frames at input_size 70 -> a 70x98 network input (multiples of 14, aspect kept)
        assert {n: shard.h5[f"features/{n}"].shape for n in shard.feature_names} == {
            "layer_2": (10, 96, 10, 14), "layer_3": (10, 192, 5, 7), "layer_4": (10, 384, 3, 4),
        }
        assert [shard.feature_stride(n) for n in ("layer_2", "layer_3", "layer_4")] == [7.0, 14.0, 28.0]
        assert shard.depth(0).shape == (120, 160)
        teachers = shard.attrs["teachers"]
        assert teachers["depth"]["checkpoints"] == {str(vda_checkpoint): sha256_file(vda_checkpoint)}
        assert teachers["depth"]["stand_in"] is False and teachers["segmenter"]["stand_in"] is False
        expected_windows = 4 if mode == "engine" else 1  # engine: starts 0, 2, 4, 6; official: range(0, 10, 22)
        assert len(shard.attrs["window_scale"]) == expected_windows


@pytest.mark.parametrize("mode, window, stride", [("engine", 4, 2), ("official", 32, 22)])
def test_labels_on_the_device_equal_the_host_labels_with_vda_and_sam2(
    mode: str, window: int, stride: int, vda_checkpoint: Path, models: dict[str, Path], demo_root: Path,
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``--labels-on device`` on CPU tensors: VDA's depth and features and SAM 2's masks stay
    tensors through stitch, segment and label; the shard is the host path's to float rounding."""
    from shard_compare import assert_same_labels

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    shards = {}
    for labels_on in ("host", "device"):
        out = tmp_path / labels_on
        args = [
            "run", str(demo_root), "--out", str(out), "--labels-on", labels_on,
            "--depth", f"vda:checkpoint={vda_checkpoint},size=vits,input_size=70,mode={mode}",
            "--segmenter", f"sam2:model={models['sam2']},batch=3",
            "--window", str(window), "--stride", str(stride), "--features", "layer_2,layer_4", "--save-depth",
        ]  # fmt: skip
        result = CliRunner().invoke(main, args, catch_exceptions=False)
        assert result.exit_code == 0, result.output
        shards[labels_on] = out / "DEMO-01.h5"
        assert validate_shard(shards[labels_on]) == []
    assert_same_labels(shards["host"], shards["device"])
