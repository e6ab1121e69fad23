"""The ``depth-anything-v2`` teacher on a tiny random model loaded through its own offline path."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

import hf_tiny  # noqa: E402  (tests/teachers is on sys.path under pytest's default import mode)

from labelgen.errors import ConfigError  # noqa: E402
from teachers.base import DepthKind, WindowInput, sha256_dir  # noqa: E402
from teachers.depth.depth_anything_v2 import DepthAnythingV2Teacher, preprocess  # noqa: E402
from teachers.imaging import IMAGENET_MEAN, IMAGENET_STD, network_size  # noqa: E402
from teachers.registry import build_depth  # noqa: E402

INPUT = 42  # tiny network short side (3 patches of 14)


@pytest.fixture(scope="module")
def model_dir(tiny_da_dir: Path) -> Path:
    return tiny_da_dir


@pytest.fixture(scope="module")
def teacher(model_dir: Path) -> DepthAnythingV2Teacher:
    return DepthAnythingV2Teacher(model=str(model_dir), input_size=INPUT, batch=2)


def window(images: np.ndarray) -> WindowInput:
    t = len(images)
    return WindowInput(images, [Path(f"{i:06d}.jpg") for i in range(t)], list(range(1, t + 1)), Path("seq"))


def frames(t: int = 3, h: int = 60, w: int = 100, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (t, h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    ("hw", "size", "expected"),
    [
        ((1080, 1920), 518, (518, 924)),  # 1920 * 518/1080 = 920.9 -> 924
        ((480, 640), 518, (518, 686)),  # upscaled so the short side reaches 518
        ((640, 480), 518, (686, 518)),
        ((50, 100), 518, (518, 1036)),
        ((518, 924), 518, (518, 924)),  # already valid: unchanged
        ((100, 1000), 518, (518, 5180)),
        ((60, 100), 42, (42, 70)),
    ],
)
def test_network_size_keeps_aspect_with_a_lower_bound(hw, size, expected) -> None:
    h, w = network_size(*hw, size)
    assert (h, w) == expected
    assert h % 14 == 0 and w % 14 == 0 and min(h, w) >= size


def test_preprocess_normalises_with_imagenet_stats() -> None:
    images = np.zeros((2, 30, 50, 3), dtype=np.uint8)
    images[..., :] = (10, 128, 250)
    pixels = preprocess(images, INPUT)
    assert pixels.shape == (2, 3, 42, 70) and pixels.dtype == np.float32
    want = (np.array([10, 128, 250]) / 255.0 - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)
    np.testing.assert_allclose(pixels.mean(axis=(0, 2, 3)), want, atol=1e-5)
    np.testing.assert_allclose(pixels.std(axis=(0, 2, 3)), 0, atol=1e-5)


def test_preprocess_matches_the_transformers_dpt_processor_with_da2_settings() -> None:
    """Same tensor as DPTImageProcessor configured like the DA-V2 checkpoints, where no resampling is needed;
    same network size where the two resize rules agree (downscaling)."""
    pytest.importorskip("PIL")
    from transformers.models.dpt.image_processing_pil_dpt import DPTImageProcessorPil

    processor = DPTImageProcessorPil(
        do_resize=True,
        size={"height": 518, "width": 518},
        keep_aspect_ratio=True,
        ensure_multiple_of=14,
        resample=3,  # bicubic
        do_rescale=True,
        rescale_factor=1 / 255,
        do_normalize=True,
        image_mean=list(IMAGENET_MEAN),
        image_std=list(IMAGENET_STD),
        do_pad=False,
    )
    image = np.random.default_rng(1).integers(0, 256, (518, 924, 3), dtype=np.uint8)
    theirs = processor(images=image, return_tensors="np")["pixel_values"]
    np.testing.assert_allclose(preprocess(image[None], 518), theirs, atol=1e-5)
    big = np.zeros((1080, 1920, 3), dtype=np.uint8)
    assert processor(images=big, return_tensors="np")["pixel_values"].shape[2:] == network_size(1080, 1920, 518)


def test_predict_shapes_kind_and_features(teacher: DepthAnythingV2Teacher) -> None:
    images = frames(t=3, h=60, w=100)
    pred = teacher.predict(window(images), features=list(teacher.feature_strides))
    assert pred.kind is DepthKind.RELATIVE_DISPARITY
    assert pred.depth.shape == (3, 60, 100) and pred.depth.dtype == np.float32
    assert np.isfinite(pred.depth).all()
    net_h, net_w = network_size(60, 100, INPUT)
    fusion = hf_tiny.depth_anything_config().fusion_hidden_size
    assert set(pred.features) == {"neck_1", "neck_2", "neck_3", "neck_4"}
    for name, fmap in pred.features.items():
        assert fmap.stride == teacher.feature_strides[name]
        assert fmap.data.shape == (3, fusion, round(net_h / fmap.stride), round(net_w / fmap.stride))
        assert fmap.data.dtype == np.float32
    assert teacher.predict(window(images)).features == {}


def test_matches_the_transformers_model_fed_directly(teacher: DepthAnythingV2Teacher) -> None:
    images = frames(t=2, h=60, w=100, seed=3)
    pred = teacher.predict(window(images), features=["neck_1", "neck_4"])
    model = teacher.model
    pixels = torch.from_numpy(preprocess(images, INPUT))
    with torch.no_grad():
        disparity = model(pixel_values=pixels).predicted_depth
        want = torch.nn.functional.interpolate(disparity[:, None], (60, 100), mode="bilinear", align_corners=True)
        ph, pw = pixels.shape[2] // 14, pixels.shape[3] // 14
        fused = model.neck(model.backbone(pixels).feature_maps, ph, pw)  # coarse (path_4) to fine (path_1)
    np.testing.assert_allclose(pred.depth, want[:, 0].numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(pred.features["neck_4"].data, fused[0].numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(pred.features["neck_1"].data, fused[3].numpy(), rtol=1e-5, atol=1e-6)


def test_batching_does_not_change_the_result(model_dir: Path, teacher: DepthAnythingV2Teacher) -> None:
    images = frames(t=3, seed=5)
    one = DepthAnythingV2Teacher(model=str(model_dir), input_size=INPUT, batch=1).predict(window(images))
    np.testing.assert_allclose(teacher.predict(window(images)).depth, one.depth, rtol=1e-4, atol=1e-6)


def test_keep_on_device_returns_the_same_maps_as_tensors(teacher: DepthAnythingV2Teacher) -> None:
    images = window(frames(t=2, seed=6))
    host = teacher.predict(images, ("neck_1", "neck_3"))
    kept = teacher.predict(images, ("neck_1", "neck_3"), keep_on_device=True)
    assert isinstance(kept.depth, torch.Tensor) and kept.depth.dtype == torch.float32
    np.testing.assert_array_equal(kept.depth.numpy(), host.depth)
    for name in ("neck_1", "neck_3"):
        assert isinstance(kept.features[name].data, torch.Tensor)
        np.testing.assert_array_equal(kept.features[name].data.numpy(), host.features[name].data)


def test_device_preprocessing_matches_the_cv2_steps(model_dir: Path, teacher: DepthAnythingV2Teacher) -> None:
    assert not teacher.preprocess_on_device  # auto on a CPU: cv2, the official steps
    on_device = DepthAnythingV2Teacher(model=str(model_dir), input_size=INPUT, preprocess="device")
    assert on_device.preprocess_on_device
    images = frames(t=2, seed=7)
    cpu_input = teacher._network_input(images).numpy()
    device_input = on_device._network_input(images).numpy()
    assert cpu_input.shape == device_input.shape and np.abs(cpu_input - device_input).max() <= 2.2e-6
    want, got = teacher.predict(window(images)), on_device.predict(window(images))
    np.testing.assert_allclose(got.depth, want.depth, rtol=1e-4, atol=1e-5)
    with pytest.raises(ConfigError, match="option preprocess='gpu' must be one of auto, cpu, device"):
        DepthAnythingV2Teacher(model=str(model_dir), preprocess="gpu")


def test_unknown_feature_is_a_config_error(teacher: DepthAnythingV2Teacher) -> None:
    with pytest.raises(ConfigError, match="offers no feature neck_9; it offers: neck_1, neck_2, neck_3, neck_4"):
        teacher.predict(window(frames(t=1)), features=["neck_9"])


def test_registry_spec_and_provenance(model_dir: Path) -> None:
    built = build_depth(f"depth-anything-v2:model={model_dir},input_size={INPUT},batch=4")
    assert isinstance(built, DepthAnythingV2Teacher) and built.batch == 4
    record = built.provenance()
    assert record["name"] == "depth-anything-v2" and record["options"]["input_size"] == INPUT
    assert record["checkpoints"] == {str(model_dir): sha256_dir(model_dir)}


def test_missing_model_dir_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        DepthAnythingV2Teacher(model=str(tmp_path / "nope" / "model"), input_size=INPUT, batch=1)
    with pytest.raises(ConfigError, match="no config.json"):
        DepthAnythingV2Teacher(model=str(tmp_path), input_size=INPUT, batch=1)


def test_uncached_hub_id_is_a_clear_error_offline() -> None:
    with pytest.raises(ConfigError, match="not in the local Hugging Face cache"):
        DepthAnythingV2Teacher(model="labelgen-tests/no-such-model", input_size=INPUT, batch=1)


def test_cached_hub_id_loads_offline(model_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    import huggingface_hub.constants

    repo = tmp_path / "models--labelgen-tests--tiny-da2"
    commit = "0" * 40
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    shutil.copytree(model_dir, repo / "snapshots" / commit)
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path))
    built = DepthAnythingV2Teacher(model="labelgen-tests/tiny-da2", input_size=INPUT, batch=1)
    assert built.model_dir == repo / "snapshots" / commit
    assert built.predict(window(frames(t=1))).depth.shape == (1, 60, 100)


def test_weights_that_do_not_fit_are_an_error(model_dir: Path, tmp_path: Path) -> None:
    from safetensors.torch import load_file, save_file

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text((model_dir / "config.json").read_text())
    weights = load_file(model_dir / "model.safetensors")
    weights.pop(next(k for k in weights if k.startswith("head.")))
    save_file(weights, bad / "model.safetensors", metadata={"format": "pt"})
    with pytest.raises(ConfigError, match="1 missing"):
        DepthAnythingV2Teacher(model=str(bad), input_size=INPUT, batch=1)


def test_importing_the_module_imports_neither_torch_nor_transformers() -> None:
    code = "import sys, labelgen, teachers.depth.depth_anything_v2\nassert not {'torch', 'transformers'} & set(sys.modules)"
    subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[3], check=True)
