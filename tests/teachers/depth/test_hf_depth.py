"""The ``hf-depth`` teacher: any transformers depth checkpoint, its own preprocessing, its depth kind.

Tiny random DPT, Depth Anything (relative, metric), ZoeDepth and GLPN checkpoints are saved in tmp
folders with their preprocessor_config.json; nothing is downloaded.
"""

from __future__ import annotations

import json
import shutil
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
from teachers.depth.hf_depth import (  # noqa: E402
    HfDepthTeacher,
    Layout,
    Preprocessing,
    depth_to_frame,
    kind_from_config,
    pil_resize,
    preprocess,
)
from teachers.registry import build_depth  # noqa: E402

H, W = 60, 100  # test frames


def frames(t: int = 3, h: int = H, w: int = W, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (t, h, w, 3), dtype=np.uint8)


def window(images: np.ndarray) -> WindowInput:
    t = len(images)
    return WindowInput(images, [Path(f"{i:06d}.jpg") for i in range(t)], list(range(1, t + 1)), Path("seq"))


# name -> (model class, config factory, image_processor_type, processor settings, expected kind)
CHECKPOINTS = {
    "dpt": (
        "DPTForDepthEstimation", hf_tiny.dpt_config, "DPTImageProcessor",
        {"size": {"height": 32, "width": 32}, "keep_aspect_ratio": False, "ensure_multiple_of": 1, "resample": 3},
        DepthKind.RELATIVE_DISPARITY,
    ),
    "da-relative": (
        "DepthAnythingForDepthEstimation", hf_tiny.depth_anything_config, "DPTImageProcessor",
        {"size": {"height": 42, "width": 42}, "keep_aspect_ratio": True, "ensure_multiple_of": 14, "resample": 3,
         "image_mean": hf_tiny.IMAGENET_MEAN, "image_std": hf_tiny.IMAGENET_STD, "do_pad": False},
        DepthKind.RELATIVE_DISPARITY,
    ),
    # DPT's size_divisor padding: 42 x 70 centred in 56 x 84
    "da-padded": (
        "DepthAnythingForDepthEstimation", hf_tiny.depth_anything_config, "DPTImageProcessor",
        {"size": {"height": 42, "width": 42}, "keep_aspect_ratio": True, "ensure_multiple_of": 14, "resample": 2,
         "image_mean": hf_tiny.IMAGENET_MEAN, "image_std": hf_tiny.IMAGENET_STD, "do_pad": True, "size_divisor": 28},
        DepthKind.RELATIVE_DISPARITY,
    ),
    "da-metric": (
        "DepthAnythingForDepthEstimation", hf_tiny.depth_anything_metric_config, "DPTImageProcessor",
        {"size": {"height": 42, "width": 42}, "keep_aspect_ratio": True, "ensure_multiple_of": 14, "resample": 3,
         "image_mean": hf_tiny.IMAGENET_MEAN, "image_std": hf_tiny.IMAGENET_STD},
        DepthKind.METRIC,
    ),
    "zoedepth": (
        "ZoeDepthForDepthEstimation", hf_tiny.zoedepth_config, "ZoeDepthImageProcessor",
        {"size": {"height": 64, "width": 96}, "keep_aspect_ratio": True, "ensure_multiple_of": 32, "resample": 2,
         "do_pad": True},
        DepthKind.METRIC,
    ),
    "glpn": (
        "GLPNForDepthEstimation", hf_tiny.glpn_config, "GLPNImageProcessor", {"size_divisor": 32}, DepthKind.METRIC
    ),
}


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import transformers

    root = tmp_path_factory.mktemp("hf_depth")
    saved: dict[tuple[str, str], Path] = {}
    out = {}
    for name, (model_class, config, processor_type, settings, _) in CHECKPOINTS.items():
        key = (model_class, config.__name__)
        folder = root / name
        if key in saved:  # same weights, another preprocessor config
            shutil.copytree(saved[key], folder, ignore=shutil.ignore_patterns("preprocessor_config.json"))
        else:
            save = hf_tiny.save_varied if model_class.startswith("DepthAnything") else hf_tiny.save
            saved[key] = save(getattr(transformers, model_class), config(), folder)
        out[name] = hf_tiny.write_processor_config(folder, processor_type, **settings)
    return out


@pytest.fixture(scope="module")
def teachers(checkpoints: dict[str, Path]) -> dict[str, HfDepthTeacher]:
    return {name: build_depth(f"hf-depth:model={folder},batch=2") for name, folder in checkpoints.items()}


# --- loading and predicting ---


@pytest.mark.parametrize("name", list(CHECKPOINTS))
def test_each_family_loads_through_the_registry_and_predicts(name: str, checkpoints, teachers) -> None:
    teacher = teachers[name]
    assert isinstance(teacher, HfDepthTeacher) and teacher.batch == 2 and teacher.stand_in is False
    assert teacher.kind is CHECKPOINTS[name][4]
    pred = teacher.predict(window(frames(t=3)))  # batches of 2 and 1
    assert pred.kind is teacher.kind
    assert pred.depth.shape == (3, H, W) and pred.depth.dtype == np.float32
    assert np.isfinite(pred.depth).all() and pred.features == {}
    assert pred.depth.std() > 0  # not a constant map: the resize and crop are exercised
    record = teacher.provenance()
    assert record["name"] == "hf-depth" and record["stand_in"] is False
    assert record["checkpoints"] == {str(checkpoints[name]): sha256_dir(checkpoints[name])}


@pytest.mark.parametrize("name", ["da-relative", "da-padded", "zoedepth", "dpt"])
def test_predict_equals_the_model_fed_directly(name: str, teachers) -> None:
    """Our tensor into the transformers model, then the documented resize back (written out here)."""
    teacher = teachers[name]
    images = frames(t=2, seed=4)
    pixels, layout = preprocess(images, teacher.preprocessing)
    with torch.no_grad():
        depth = teacher.model(pixel_values=pixels).predicted_depth[:, None]
    if layout.canvas is not None:
        depth = torch.nn.functional.interpolate(depth, layout.canvas, mode="bilinear", align_corners=False)
        top, left, h, w = layout.content
        depth = depth[:, :, top : top + h, left : left + w]
    want = torch.nn.functional.interpolate(depth, (H, W), mode="bilinear", align_corners=False)[:, 0].numpy()
    np.testing.assert_allclose(teacher.predict(window(images)).depth, want, rtol=1e-6, atol=1e-7)


def test_padding_layouts(teachers) -> None:
    padded = teachers["da-padded"].preprocessing.layout(H, W)
    assert padded == Layout((56, 84), (56, 84), (7, 7, 42, 70), (0, 0), (42, 70))
    zoe = teachers["zoedepth"].preprocessing.layout(H, W)  # reflect pad int(sqrt(30)*3)=16, int(sqrt(50)*3)=21
    assert zoe.reflect == (16, 21) and zoe.canvas == (92, 142) and zoe.content == (16, 21, H, W)
    assert zoe.network == (64, 96)
    pixels, _ = preprocess(frames(t=1), teachers["da-padded"].preprocessing)
    assert pixels.shape == (1, 3, 56, 84)
    assert (pixels[..., :7, :] == 0).all() and (pixels[..., -7:, :] == 0).all() and (pixels[..., :7] == 0).all()


def test_depth_to_frame_crops_the_padding_before_resizing() -> None:
    """A depth map whose padded border is 0 and content 1 comes back all 1."""
    depth = torch.zeros(1, 56, 84)
    depth[:, 7:49, 7:77] = 1.0
    layout = Layout((56, 84), (56, 84), (7, 7, 42, 70), (0, 0), (42, 70))
    out = depth_to_frame(depth, layout, (H, W))
    assert out.shape == (1, H, W) and out.dtype == torch.float32
    np.testing.assert_array_equal(out.numpy(), 1.0)


def test_batching_does_not_change_the_result(checkpoints, teachers) -> None:
    images = frames(t=3, seed=5)
    one = HfDepthTeacher(model=str(checkpoints["da-padded"]), batch=1).predict(window(images))
    np.testing.assert_allclose(teachers["da-padded"].predict(window(images)).depth, one.depth, rtol=1e-5, atol=1e-6)


def test_keep_on_device_returns_the_same_depth_as_a_tensor(teachers) -> None:
    images = window(frames(t=2, seed=6))
    host = teachers["da-padded"].predict(images)
    kept = teachers["da-padded"].predict(images, keep_on_device=True)
    assert isinstance(kept.depth, torch.Tensor) and kept.depth.dtype == torch.float32 and kept.features == {}
    np.testing.assert_array_equal(kept.depth.numpy(), host.depth)


def test_no_features_and_unknown_ones_are_refused(teachers) -> None:
    teacher = teachers["da-relative"]
    assert dict(teacher.contract.features) == {}
    with pytest.raises(ConfigError, match="offers no feature neck_1"):
        teacher.predict(window(frames(t=1)), features=["neck_1"])


# --- the preprocessing against transformers' slow (PIL-backend) processors ---


def slow_processor(processor_type: str, settings: dict):
    """transformers' PIL-backend processor (what ``DPTImageProcessor`` etc. fall back to without
    torchvision, and the "slow" processors of transformers 4)."""
    pytest.importorskip("PIL")
    if processor_type == "DPTImageProcessor":
        from transformers.models.dpt.image_processing_pil_dpt import DPTImageProcessorPil as cls
    elif processor_type == "ZoeDepthImageProcessor":
        from transformers.models.zoedepth.image_processing_pil_zoedepth import ZoeDepthImageProcessorPil as cls
    else:
        from transformers.models.glpn.image_processing_pil_glpn import GLPNImageProcessorPil as cls
    return cls(**settings)


DA_STATS = {"image_mean": hf_tiny.IMAGENET_MEAN, "image_std": hf_tiny.IMAGENET_STD}


def processor_settings(height: int, width: int, keep: bool, multiple: int, resample: int, **more) -> dict:
    size = {"height": height, "width": width}
    return {"size": size, "keep_aspect_ratio": keep, "ensure_multiple_of": multiple, "resample": resample, **more}


def dpt(height: int, width: int, keep: bool = False, multiple: int = 1, resample: int = 3, **more) -> tuple:
    return "DPTImageProcessor", processor_settings(height, width, keep, multiple, resample, **more)


def zoe(height: int, width: int, keep: bool = True, multiple: int = 32, resample: int = 2, **more) -> tuple:
    return "ZoeDepthImageProcessor", processor_settings(height, width, keep, multiple, resample, **more)


PROCESSOR_CASES = [
    dpt(518, 518, keep=True, multiple=14, resample=3, **DA_STATS),  # Depth Anything V2's published file
    dpt(42, 42, keep=True, multiple=14, resample=2),
    dpt(64, 64, keep=False, multiple=1, resample=3),  # dpt-large's: square, no aspect, 0.5 stats
    dpt(48, 80, keep=False, multiple=32, resample=2),
    dpt(64, 64, keep=True, multiple=32, resample=1),  # lanczos
    dpt(40, 40, keep=True, multiple=1, resample=0),  # nearest
    dpt(48, 48, keep=True, multiple=14, resample=3, do_pad=True, size_divisor=32),
    dpt(40, 40, do_rescale=False, do_normalize=False),
    zoe(64, 96, resample=2, do_pad=True),
    zoe(64, 96, resample=3, do_pad=False),
    zoe(50, 70, keep=False, multiple=1, resample=2, **DA_STATS),
    ("GLPNImageProcessor", {"size_divisor": 32}),
]
IMAGE_SIZES = [(60, 100), (37, 53), (100, 60), (130, 210)]  # up- and downscaled, both orientations


@pytest.mark.parametrize(("processor_type", "settings"), PROCESSOR_CASES)
def test_preprocessing_equals_the_slow_transformers_processor(processor_type: str, settings: dict) -> None:
    """Bit for bit: same network-input size and the same float32 values (our PIL-exact resize)."""
    processor = slow_processor(processor_type, settings)
    prep = Preprocessing.from_dict({"image_processor_type": processor_type, **settings})
    for i, (h, w) in enumerate(IMAGE_SIZES):
        image = frames(t=1, h=h, w=w, seed=10 + i)[0]
        theirs = processor(images=image, return_tensors="np")["pixel_values"]
        ours, layout = preprocess(image[None], prep)
        assert ours.shape == theirs.shape and tuple(ours.shape[2:]) == layout.network, (h, w)
        np.testing.assert_array_equal(ours.numpy(), theirs, err_msg=f"{h}x{w}")


def test_a_saved_processor_file_reads_as_the_processor() -> None:
    """The preprocessor_config.json transformers writes for a processor gives the same tensor."""
    processor = slow_processor("DPTImageProcessor", PROCESSOR_CASES[0][1])
    image = frames(t=1, h=37, w=53)[0]
    prep = Preprocessing.from_dict(json.loads(processor.to_json_string()))
    theirs = processor(images=image, return_tensors="np")["pixel_values"]
    np.testing.assert_array_equal(preprocess(image[None], prep)[0].numpy(), theirs)


def test_pil_resize_is_bit_exact_for_every_filter() -> None:
    PIL = pytest.importorskip("PIL")
    from PIL import Image

    pillow_13 = int(PIL.__version__.split(".")[0]) >= 13
    filters = range(8) if pillow_13 else range(6)  # 6, 7: MKS2013 / MKS2021 (Pillow 13)
    rng = np.random.default_rng(7)
    for resample in filters:
        for _ in range(12):
            in_h, in_w, h, w = (int(v) for v in rng.integers(5, 90, 4))
            if not pillow_13 and in_h - h > 0 and in_h - h > 2 * (in_w - w):
                continue  # Pillow 13's vertical-first case; older Pillow runs horizontal first
            image = rng.integers(0, 256, (in_h, in_w, 3), dtype=np.uint8)
            want = np.asarray(Image.fromarray(image).resize((w, h), resample=resample))
            got = pil_resize(torch.from_numpy(image).permute(2, 0, 1)[None], (h, w), resample)[0].permute(1, 2, 0)
            np.testing.assert_array_equal(got.numpy(), want, err_msg=f"resample={resample} {in_h}x{in_w}->{h}x{w}")


DA_518 = {"size": {"height": 518, "width": 518}, "keep_aspect_ratio": True, "ensure_multiple_of": 14}


@pytest.mark.parametrize(
    ("settings", "size", "hw", "expected"),
    [
        (DA_518, 0, (1080, 1920), (518, 924)),
        (DA_518, 0, (480, 640), (518, 686)),
        # the scale closest to 1 wins: 518/100 = 5.18 over 518/60 (not a lower bound on the short side)
        (DA_518, 0, (60, 100), (308, 518)),
        (DA_518, 266, (1080, 1920), (266, 476)),
        ({"size": {"height": 384, "width": 384}}, 0, (1080, 1920), (384, 384)),
        ({"size": {"shortest_edge": 42}, "keep_aspect_ratio": True, "ensure_multiple_of": 14}, 0, (60, 100), (42, 70)),
    ],
)
def test_network_size_rule(settings: dict, size: int, hw, expected) -> None:
    prep = Preprocessing.from_dict({"image_processor_type": "DPTImageProcessor", **settings}, size=size)
    assert prep.layout(*hw).network == expected


def test_zoedepth_size_rule_and_size_override() -> None:
    settings = {"image_processor_type": "ZoeDepthImageProcessor", "size": {"height": 384, "width": 512}}
    settings["ensure_multiple_of"] = 32
    layout = Preprocessing.from_dict(settings).layout(480, 640)
    assert layout.reflect == (46, 53) and layout.canvas == (572, 746) and layout.network == (384, 512)
    assert Preprocessing.from_dict(settings, size=192).target == (192, 256)  # the target's shape kept


def test_unsupported_processor_and_bad_settings_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="image processor 'DepthProImageProcessor'.*supported: DPTImageProcessor"):
        Preprocessing.from_dict({"image_processor_type": "DepthProImageProcessor"})
    with pytest.raises(ConfigError, match="resample=9 must be a PIL resampling code"):
        Preprocessing.from_dict({"image_processor_type": "DPTImageProcessor", "resample": 9})
    with pytest.raises(ConfigError, match="must be 2 \\(bilinear\\) or 3 \\(bicubic\\)"):
        Preprocessing.from_dict({"image_processor_type": "ZoeDepthImageProcessor", "resample": 1})
    with pytest.raises(ConfigError, match="size=64 does not apply"):
        Preprocessing.from_dict({"image_processor_type": "GLPNImageProcessor"}, size=64)
    # no image_processor_type: the model type decides
    assert Preprocessing.from_dict({}, model_type="zoedepth").family == "zoedepth"
    assert Preprocessing.from_dict({"feature_extractor_type": "DPTFeatureExtractor"}).family == "dpt"


# --- the depth kind ---


def test_kind_auto_from_config_without_loading(checkpoints) -> None:
    for name, folder in checkpoints.items():
        assert HfDepthTeacher.resolve({"model": str(folder), "kind": "auto"}).kind is CHECKPOINTS[name][4]
    assert kind_from_config({"model_type": "depth_anything"}) is DepthKind.RELATIVE_DISPARITY  # transformers' default
    assert kind_from_config({"model_type": "depth_anything", "depth_estimation_type": "metric"}) is DepthKind.METRIC


def test_kind_override(checkpoints) -> None:
    teacher = build_depth(f"hf-depth:model={checkpoints['dpt']},kind=metric")
    assert teacher.kind is DepthKind.METRIC
    assert teacher.predict(window(frames(t=1))).kind is DepthKind.METRIC
    given = {"model": "/no/such/dir", "kind": "relative_disparity"}  # no config read
    assert HfDepthTeacher.resolve(given).kind is DepthKind.RELATIVE_DISPARITY


def test_unknown_model_type_needs_an_explicit_kind(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "depth_pro"}))
    with pytest.raises(ConfigError, match="model type 'depth_pro'.*pass kind=relative_disparity.*or kind=metric"):
        HfDepthTeacher.resolve({"model": str(tmp_path), "kind": "auto"})
    with pytest.raises(ConfigError, match="pass kind="):
        HfDepthTeacher(model=str(tmp_path))
    assert HfDepthTeacher.resolve({"model": str(tmp_path), "kind": "metric"}).kind is DepthKind.METRIC
    with pytest.raises(ConfigError, match="option kind='inches' must be one of auto, relative_disparity, metric"):
        build_depth(f"hf-depth:model={tmp_path},kind=inches")


# --- clear errors ---


def test_missing_model_dir_and_files_are_config_errors(tmp_path: Path, checkpoints) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        HfDepthTeacher(model=str(tmp_path / "nope" / "model"))
    with pytest.raises(ConfigError, match="no config.json"):
        HfDepthTeacher(model=str(tmp_path))
    with pytest.raises(ConfigError, match="option model=STR is required"):
        build_depth("hf-depth")
    bare = tmp_path / "bare"
    shutil.copytree(checkpoints["dpt"], bare, ignore=shutil.ignore_patterns("preprocessor_config.json"))
    with pytest.raises(ConfigError, match=f"model folder {bare} has no preprocessor_config.json"):
        HfDepthTeacher(model=str(bare))
    with pytest.raises(ConfigError, match="has no preprocessor_config.json"):
        HfDepthTeacher(model=str(bare), size=32)  # a size alone does not tell the normalisation


def test_importing_the_module_imports_neither_torch_nor_transformers() -> None:
    code = "import sys, teachers.depth.hf_depth\nassert not {'torch', 'transformers'} & set(sys.modules), sorted(sys.modules)"
    subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[3], check=True)


def test_resolving_the_kind_imports_neither_torch_nor_transformers(checkpoints) -> None:
    code = (
        "import sys\nfrom teachers.depth.hf_depth import HfDepthTeacher\n"
        f"print(HfDepthTeacher.resolve({{'model': {str(checkpoints['zoedepth'])!r}}}).kind.value)\n"
        "assert not {'torch', 'transformers'} & set(sys.modules)"
    )
    root = Path(__file__).resolve().parents[3]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "metric"
