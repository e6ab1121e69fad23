"""Video Depth Anything network, preprocessing and long-video inference against the official parity vectors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import vda_recipe  # noqa: E402  (tests/teachers is on sys.path under pytest's default import mode)

from teachers.depth.vda.long_video import fit_keyframe_scale_shift, infer_video_depth, vda_window_starts  # noqa: E402
from teachers.depth.vda.model import CONFIGS, VideoDepthAnything  # noqa: E402
from teachers.depth.vda.preprocess import effective_input_size, network_size, prepare_frames  # noqa: E402

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def vits() -> VideoDepthAnything:
    model = VideoDepthAnything.from_config("vits")
    model.load_state_dict(vda_recipe.state_dict())
    return model.eval()


def _meta_state(size: str) -> dict[str, tuple[int, ...]]:
    with torch.device("meta"):
        model = VideoDepthAnything.from_config(size)
    return {key: tuple(t.shape) for key, t in model.state_dict().items()}


def test_recipe_weights_match_readme_hash() -> None:
    assert vda_recipe.recipe_sha256(vda_recipe.state_dict()) == vda_recipe.RECIPE_SHA256


def test_vits_state_dict_equals_released_keys_in_order() -> None:
    expected = [(key, shape) for _, key, shape in vda_recipe.entries()]
    assert len(expected) == 351
    assert list(_meta_state("vits").items()) == expected


def test_vitb_and_vitl_state_dict_shapes() -> None:
    vitb, vitl = _meta_state("vitb"), _meta_state("vitl")
    assert list(vitb) == [key for _, key, _ in vda_recipe.entries()]  # same depth, same keys as vits
    assert len(vitl) == 351 + 12 * 14  # 12 more encoder blocks of 14 tensors
    assert vitb["pretrained.pos_embed"] == (1, 1370, 768)
    assert vitb["head.projects.0.weight"] == (96, 768, 1, 1)
    assert vitb["head.resize_layers.0.weight"] == (96, 96, 4, 4)
    assert vitb["head.scratch.layer4_rn.weight"] == (128, 768, 3, 3)
    assert vitb["head.motion_modules.1.temporal_transformer.transformer_blocks.0.ff.net.0.proj.weight"] == (6144, 768)
    assert vitb["head.scratch.output_conv1.weight"] == (64, 128, 3, 3)
    assert vitl["pretrained.blocks.23.attn.qkv.weight"] == (3072, 1024)
    assert vitl["head.projects.3.weight"] == (1024, 1024, 1, 1)
    assert vitl["head.resize_layers.3.weight"] == (1024, 1024, 3, 3)
    assert vitl["head.motion_modules.0.temporal_transformer.proj_in.weight"] == (1024, 1024)
    block = "head.motion_modules.3.temporal_transformer.transformer_blocks.0"
    assert vitl[f"{block}.attention_blocks.1.pos_encoder.pe"] == (1, 32, 256)
    assert vitl["head.scratch.output_conv2.0.weight"] == (32, 128, 3, 3)


def test_unknown_size_lists_known_sizes() -> None:
    with pytest.raises(ValueError, match="vitg.*vits, vitb, vitl"):
        VideoDepthAnything.from_config("vitg")
    assert set(CONFIGS) == {"vits", "vitb", "vitl"}


def test_clip_parity_depth_and_layers(vits: VideoDepthAnything) -> None:
    root = vda_recipe.parity_dir()
    clip = torch.from_numpy(np.load(root / "clip_input.npy"))
    expected = np.load(root / "clip_expected.npz")
    with torch.inference_mode():
        depth, feats = vits(clip, return_features=True)
        plain = vits(clip)
    assert depth.shape == (1, 4, 98, 168) and depth.dtype == torch.float32
    assert torch.equal(plain, depth)
    assert vda_recipe.within_tolerance(depth, expected["depth"]) <= 1e-4
    for name in ("layer_1", "layer_2", "layer_3", "layer_4"):
        assert vda_recipe.within_tolerance(feats[name], expected[name]) <= 1e-4, name


def test_long_video_parity(vits: VideoDepthAnything) -> None:
    root = vda_recipe.parity_dir()
    frames = np.load(root / "video_frames.npy")
    depth = infer_video_depth(vits, frames, input_size=70, device="cpu", fp32=True)
    assert depth.shape == (40, 70, 126) and depth.dtype == np.float32
    assert vda_recipe.within_tolerance(depth, np.load(root / "video_expected.npy")) <= 1e-4


def test_clip_longer_than_32_frames_is_refused(vits: VideoDepthAnything) -> None:
    with pytest.raises(ValueError, match="at most 32 frames"):
        vits(torch.zeros(1, 33, 3, 14, 14))
    with pytest.raises(ValueError, match="multiples of 14"):
        vits(torch.zeros(1, 2, 3, 20, 14))


@pytest.mark.parametrize(
    "height, width, input_size, expected",
    [
        (70, 126, 70, (70, 126)),  # the parity video: 1.8 > 1.78, reduced size rounds back to 70
        (480, 640, 518, (518, 686)),
        (1080, 1920, 518, (518, 924)),  # 16:9 is below the 1.78 limit
        (375, 1242, 518, (280, 924)),  # KITTI: input size 518 -> 280
        (640, 480, 518, (686, 518)),
    ],
)
def test_network_size(height: int, width: int, input_size: int, expected: tuple[int, int]) -> None:
    assert network_size(height, width, effective_input_size(height, width, input_size)) == expected


def test_prepare_frames_normalises_channels_first() -> None:
    frames = np.full((2, 28, 42, 3), 255, dtype=np.uint8)
    frames[1] = 0
    out = prepare_frames(frames, (14, 28))
    assert out.shape == (2, 3, 14, 28) and out.dtype == torch.float32
    mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
    np.testing.assert_allclose(out[0, :, 5, 5].numpy(), (1 - mean) / std, rtol=1e-6)
    np.testing.assert_allclose(out[1, :, 5, 5].numpy(), -mean / std, rtol=1e-6)


def test_fit_keyframe_scale_shift_and_vda_window_starts() -> None:
    rng = np.random.default_rng(0)
    pred = rng.random((2, 5, 7), dtype=np.float32)
    scale, shift = fit_keyframe_scale_shift(pred, 3 * pred + 0.5)
    assert scale == pytest.approx(3, rel=1e-4) and shift == pytest.approx(0.5, abs=1e-4)
    assert fit_keyframe_scale_shift(np.ones((2, 3), np.float32), np.zeros((2, 3), np.float32)) == (1.0, 0.0)
    assert list(vda_window_starts(40)) == [0, 22]
    assert list(vda_window_starts(44)) == [0, 22]
    assert list(vda_window_starts(45)) == [0, 22, 44]


def test_importing_the_package_and_adapter_does_not_import_torch() -> None:
    code = (
        "import sys, labelgen, teachers.depth.vda, teachers.depth.vda.adapter\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
        "from teachers.depth.vda.model import VideoDepthAnything\n"
        "assert VideoDepthAnything.__name__ == 'VideoDepthAnything'\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)
