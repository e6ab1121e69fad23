"""``labelgen run`` with the transformers teachers (tiny random models) on the synthetic sequence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")

import hf_tiny  # noqa: E402  (tests/teachers is on sys.path under pytest's default import mode)
from click.testing import CliRunner  # noqa: E402

from labelgen import open_shard  # noqa: E402  (imports labelgen before teachers)
from labelgen.cli import main  # noqa: E402
from labelgen.shard.validate import validate_shard  # noqa: E402
from teachers.base import sha256_dir  # noqa: E402


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from transformers import DepthAnythingForDepthEstimation, EdgeTamModel, Sam2Model

    root = tmp_path_factory.mktemp("hf_models")
    return {
        "depth": hf_tiny.save(DepthAnythingForDepthEstimation, hf_tiny.depth_anything_config(), root / "da2"),
        "sam2": hf_tiny.save(Sam2Model, hf_tiny.sam2_config(), root / "sam2"),
        "edgetam": hf_tiny.save(EdgeTamModel, hf_tiny.edgetam_config(), root / "edgetam"),
    }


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
