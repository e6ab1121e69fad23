"""``depth-anything-v2`` takes its input size from the model folder's preprocessor_config.json when
``input_size`` is not given (its resize rule, filter and statistics stay the official ones)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

import hf_tiny  # noqa: E402  (tests/teachers is on sys.path under pytest's default import mode)

from labelgen.errors import ConfigError  # noqa: E402
from teachers.base import WindowInput  # noqa: E402
from teachers.depth.depth_anything_v2 import DEFAULT_INPUT_SIZE, DepthAnythingV2Teacher, processor_input_size  # noqa: E402
from teachers.imaging import network_size  # noqa: E402
from teachers.registry import build_depth  # noqa: E402


@pytest.fixture(scope="module")
def bare_dir(tiny_da_dir: Path) -> Path:
    return tiny_da_dir


def with_processor(bare: Path, target: Path, size) -> Path:
    shutil.copytree(bare, target)
    hf_tiny.write_processor_config(
        target, "DPTImageProcessor", size=size, keep_aspect_ratio=True, ensure_multiple_of=14, resample=3,
        image_mean=hf_tiny.IMAGENET_MEAN, image_std=hf_tiny.IMAGENET_STD,
    )
    return target


def network_input_shape(teacher: DepthAnythingV2Teacher, h: int = 60, w: int = 100) -> tuple[int, int]:
    seen: list[tuple[int, int]] = []
    hook = teacher.model.register_forward_pre_hook(
        lambda _m, args, kwargs: seen.append(tuple(kwargs["pixel_values"].shape[2:])), with_kwargs=True
    )
    try:
        images = np.random.default_rng(0).integers(0, 256, (1, h, w, 3), dtype=np.uint8)
        teacher.predict(WindowInput(images, [Path("000001.jpg")], [1], Path("seq")))
    finally:
        hook.remove()
    return seen[0]


def test_the_preprocessor_size_is_the_default_input_size(bare_dir: Path, tmp_path: Path) -> None:
    folder = with_processor(bare_dir, tmp_path / "m", {"height": 42, "width": 42})
    teacher = build_depth(f"depth-anything-v2:model={folder},batch=1")
    assert teacher.input_size == 42
    assert teacher.provenance()["options"]["input_size"] == 42  # what was used
    assert network_input_shape(teacher) == network_size(60, 100, 42) == (42, 70)  # the official rule at 42


def test_an_explicit_input_size_wins(bare_dir: Path, tmp_path: Path) -> None:
    folder = with_processor(bare_dir, tmp_path / "m", {"height": 42, "width": 42})
    teacher = DepthAnythingV2Teacher(model=str(folder), input_size=56, batch=1)
    assert teacher.input_size == 56 and network_input_shape(teacher) == network_size(60, 100, 56) == (56, 98)


def test_without_a_preprocessor_config_the_default_is_518(bare_dir: Path) -> None:
    assert processor_input_size(bare_dir) is None
    assert DepthAnythingV2Teacher(model=str(bare_dir), batch=1).input_size == DEFAULT_INPUT_SIZE == 518


@pytest.mark.parametrize(
    ("size", "expected"),
    [
        ({"height": 518, "width": 518}, 518),
        ({"height": 70, "width": 42}, 42),
        ({"shortest_edge": 56}, 56),
        (28, 28),
        (None, None),
        ({}, None),
    ],
)
def test_processor_input_size_reads_the_short_side(tmp_path: Path, size, expected) -> None:
    (tmp_path / "preprocessor_config.json").write_text(json.dumps({"size": size}))
    assert processor_input_size(tmp_path) == expected


@pytest.mark.parametrize("size", [{"height": 7, "width": 7}, "big", {"height": 4.5, "width": 518}])
def test_a_bad_preprocessor_size_is_a_config_error(tmp_path: Path, size) -> None:
    (tmp_path / "preprocessor_config.json").write_text(json.dumps({"size": size}))
    with pytest.raises(ConfigError, match="pass input_size=... explicitly"):
        processor_input_size(tmp_path)
