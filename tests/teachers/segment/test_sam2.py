"""The ``sam2`` and ``edgetam`` segmenters on tiny random models loaded through their own offline path."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

import hf_tiny  # noqa: E402  (tests/teachers is on sys.path under pytest's default import mode)

from labelgen.errors import ConfigError  # noqa: E402
from teachers.base import SegmentRequest, sha256_dir  # noqa: E402
from teachers.registry import build_segmenter  # noqa: E402
from teachers.imaging import IMAGENET_MEAN, IMAGENET_STD  # noqa: E402
from teachers.segment.repvit import REPVIT_M1, REPVIT_MODEL_TYPE  # noqa: E402
from teachers.segment.repvit_model import RepVitBackbone, RepVitBackboneConfig, edgetam_config  # noqa: E402
from teachers.segment.sam2 import EdgeTamSegmenter, Sam2Segmenter, preprocess, prompt_boxes, upsample_crop  # noqa: E402

S = hf_tiny.SAM_INPUT
CLASSES = {"sam2": Sam2Segmenter, "edgetam": EdgeTamSegmenter}


@pytest.fixture(autouse=True)
def offline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="module")
def model_dirs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return hf_tiny.save_segmenters(tmp_path_factory.mktemp("sam"))


@pytest.fixture(scope="module", params=["sam2", "edgetam"])
def segmenter(request: pytest.FixtureRequest, model_dirs: dict[str, Path]) -> Sam2Segmenter:
    return CLASSES[request.param](model=str(model_dirs[request.param]), box_batch=64)


def make_request(n: int, h: int = 90, w: int = 160, seed: int = 0) -> SegmentRequest:
    """``n`` random boxes clipped to an (h, w) frame, regions = their integer pixel extent."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    x0 = rng.uniform(-10, w - 5, n)
    y0 = rng.uniform(-10, h - 5, n)
    x1 = np.minimum(x0 + rng.uniform(4, w / 2, n), w)
    y1 = np.minimum(y0 + rng.uniform(4, h / 2, n), h)
    x0, y0 = np.maximum(x0, 0), np.maximum(y0, 0)
    boxes = np.stack([x0, y0, x1 - x0, y1 - y0], axis=1).astype(np.float32)
    regions = np.stack([np.floor(x0), np.floor(y0), np.ceil(x1), np.ceil(y1)], axis=1).astype(np.int32)
    return SegmentRequest(
        image=image,
        boxes=boxes,
        regions=regions,
        track_ids=np.arange(1, n + 1, dtype=np.int32),
        image_path=Path("000001.jpg"),
        sequence_dir=Path("seq"),
    )


def test_preprocess_resizes_to_the_square_input_and_normalises() -> None:
    image = np.zeros((48, 80, 3), dtype=np.uint8)
    image[..., :] = (0, 100, 255)
    pixels = preprocess(image, S, "cpu")
    assert tuple(pixels.shape) == (1, 3, S, S) and pixels.dtype == torch.float32
    want = (np.array([0, 100, 255]) / 255.0 - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)
    np.testing.assert_allclose(pixels[0].numpy().reshape(3, -1), np.repeat(want[:, None], S * S, 1), atol=1e-5)


def test_preprocess_resize_uses_half_pixel_bilinear() -> None:
    """A horizontal ramp 0, 4, 8, ... upsampled 64 -> 256: interior values follow x_src = (x + 0.5) / 4 - 0.5."""
    ramp = np.broadcast_to((np.arange(64) * 4).astype(np.uint8)[None, :, None], (64, 64, 3)).copy()
    pixels = preprocess(ramp, S, "cpu")[0, 0].numpy() * IMAGENET_STD[0] + IMAGENET_MEAN[0]
    x = np.arange(4, S - 4)
    np.testing.assert_allclose(pixels[100, x], 4 * ((x + 0.5) / 4 - 0.5) / 255.0, atol=1e-5)


def test_prompt_boxes_are_corners_rescaled_to_the_square() -> None:
    boxes = np.array([[10, 20, 30, 40], [0, 0, 1920, 1080]], dtype=np.float32)
    got = prompt_boxes(boxes, 1080, 1920, 1024)
    want = [[10 * 1024 / 1920, 20 * 1024 / 1080, 40 * 1024 / 1920, 60 * 1024 / 1080], [0, 0, 1024, 1024]]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert got.dtype == np.float32


@pytest.mark.parametrize("region", [(0, 0, 1920, 1080), (0, 0, 7, 5), (1900, 1070, 1920, 1080), (500, 300, 811, 777),
                                    (100, 100, 100, 140)])
def test_upsample_crop_equals_the_full_interpolation_cropped(region) -> None:
    low = torch.randn(64, 64, generator=torch.Generator().manual_seed(0))
    full = torch.nn.functional.interpolate(low[None, None], (1080, 1920), mode="bilinear", align_corners=False)[0, 0]
    x0, y0, x1, y1 = region
    got = upsample_crop(low, (1080, 1920), region)
    assert tuple(got.shape) == (y1 - y0, x1 - x0)
    torch.testing.assert_close(got, full[y0:y1, x0:x1], rtol=0, atol=1e-5)


def test_masks_are_cropped_to_regions(segmenter: Sam2Segmenter) -> None:
    request = make_request(12)
    masks = segmenter.segment(request)
    masks.check_against(request)  # one bool mask per box, shaped like its region
    assert not masks.fallback.any()
    assert any(m.any() for m in masks.masks) and not all(m.all() for m in masks.masks)


def test_matches_the_transformers_model_and_sam2_postprocessing(segmenter: Sam2Segmenter) -> None:
    """Same logits as Sam2Model/EdgeTamModel fed the same pixels and boxes, then upsampled like
    Sam2ImageProcessor.post_process_masks (bilinear to the original size, threshold 0)."""
    request = make_request(6, seed=1)
    h, w = request.image.shape[:2]
    x, y, bw, bh = request.boxes.T.astype(np.float64)
    boxes = np.stack([x * S / w, y * S / h, (x + bw) * S / w, (y + bh) * S / h], axis=1)
    with torch.no_grad():
        out = segmenter.model(
            pixel_values=preprocess(request.image, S, "cpu"),
            input_boxes=torch.tensor(boxes, dtype=torch.float32)[None],
            multimask_output=False,
        )
        full = torch.nn.functional.interpolate(out.pred_masks[0], (h, w), mode="bilinear", align_corners=False)[:, 0]
    logits = segmenter.segment_logits(request)
    masks = segmenter.segment(request).masks
    for i, (got, mask) in enumerate(zip(logits, masks)):
        x0, y0, x1, y1 = request.region_of(i)
        want = full[i, y0:y1, x0:x1].numpy()
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
        sure = np.abs(want) > 1e-3
        np.testing.assert_array_equal(mask[sure], want[sure] > 0)


@pytest.mark.parametrize("name", ["sam2", "edgetam"])
def test_batched_prompt_equals_one_box_at_a_time(name: str, model_dirs: dict[str, Path]) -> None:
    request = make_request(60, seed=2)
    batched = CLASSES[name](model=str(model_dirs[name]), box_batch=64)
    single = CLASSES[name](model=str(model_dirs[name]), box_batch=1)
    chunked = CLASSES[name](model=str(model_dirs[name]), box_batch=7)
    reference = single.segment_logits(request)
    for other in (batched, chunked):
        for got, want in zip(other.segment_logits(request), reference):
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    for got, want, logits in zip(batched.segment(request).masks, single.segment(request).masks, reference):
        sure = np.abs(logits) > 1e-3
        np.testing.assert_array_equal(got[sure], want[sure])


def test_full_hd_frame_with_many_boxes(segmenter: Sam2Segmenter) -> None:
    request = make_request(60, h=1080, w=1920, seed=4)
    masks = segmenter.segment(request)
    masks.check_against(request)


def test_no_boxes_gives_no_masks(segmenter: Sam2Segmenter) -> None:
    request = make_request(0)
    masks = segmenter.segment(request)
    masks.check_against(request)
    assert masks.masks == []


def test_edgetam_config_repairs_the_transformers_default() -> None:
    """transformers' EdgeTamConfig() names RepViT-M1 under a misspelt key and so asks timm for a ResNet-50;
    edgetam_config() gives it this module's RepViT-M1 at the widths its vision neck expects."""
    from transformers import EdgeTamConfig

    default = EdgeTamConfig()
    config = edgetam_config(default)
    backbone = config.vision_config.backbone_config
    assert backbone.model_type == REPVIT_MODEL_TYPE
    assert list(backbone.embed_dim) == REPVIT_M1["embed_dim"] and list(backbone.depth) == REPVIT_M1["depth"]
    assert list(config.vision_config.backbone_channel_list) == REPVIT_M1["embed_dim"][::-1]


def test_edgetam_rejects_backbones_it_cannot_build() -> None:
    from transformers import EdgeTamConfig, EdgeTamVisionConfig, TimmWrapperConfig

    timm = TimmWrapperConfig(architecture="resnet50", model_args={"features_only": True, "out_indices": [0, 1, 2, 3]})
    with pytest.raises(ConfigError, match="resnet50"):
        edgetam_config(EdgeTamConfig(vision_config=EdgeTamVisionConfig(backbone_config=timm)))


def test_repvit_m1_features_have_edgetam_shapes() -> None:
    config_class, model_class = RepVitBackboneConfig, RepVitBackbone
    model = model_class(config_class()).eval()
    with torch.no_grad():
        features = model(torch.zeros(1, 3, 128, 128)).last_hidden_state
    assert [tuple(f.shape) for f in features] == [(1, 48, 32, 32), (1, 96, 16, 16), (1, 192, 8, 8), (1, 384, 4, 4)]


def test_repvit_matches_timm_when_timm_is_importable() -> None:
    timm = pytest.importorskip("timm", reason="timm needs torchvision, which this project does not install")
    reference = timm.create_model("repvit_m1", pretrained=False, features_only=True, out_indices=(0, 1, 2, 3)).eval()
    config_class, model_class = RepVitBackboneConfig, RepVitBackbone
    ours = model_class(config_class()).eval()
    assert list(ours.timm_model.state_dict()) == list(reference.state_dict())
    ours.timm_model.load_state_dict(reference.state_dict())
    x = torch.randn(1, 3, 128, 128)
    with torch.no_grad():
        for got, want in zip(ours(x).last_hidden_state, reference(x)):
            torch.testing.assert_close(got, want)


@pytest.mark.parametrize(
    "timm_backbone",
    [
        # as the converted EdgeTAM checkpoints store it (TimmWrapperConfig.to_dict adds the labels)
        {"architecture": "repvit_m1", "num_classes": 1000, "label_names": ["tench"] * 1000},
        # without labels: TimmWrapperConfig itself would need timm to read this one
        {"architecture": "repvit_m1.dist_in1k"},
        # as transformers' default EdgeTamConfig() saves it
        {"architecture": "resnet50", "archirecture": "repvit_m1", "num_classes": 2, "label_names": ["a", "b"]},
    ],
)
def test_edgetam_loads_a_timm_wrapper_checkpoint(timm_backbone: dict, tmp_path: Path) -> None:
    """A checkpoint whose config names a timm RepViT-M1 loads into the built-in RepViT with every weight used."""
    from transformers import EdgeTamConfig, EdgeTamModel, EdgeTamVisionConfig

    config_class = RepVitBackboneConfig
    vision = EdgeTamVisionConfig(
        backbone_config=config_class(),
        backbone_channel_list=REPVIT_M1["embed_dim"][::-1],
        backbone_feature_sizes=hf_tiny.SAM_FEATURE_SIZES,
        fpn_hidden_size=32,
    )
    config = EdgeTamConfig(vision_config=vision, **hf_tiny.prompt_and_decoder(32))
    ours = hf_tiny.save(EdgeTamModel, config, tmp_path / "ours")
    hub = tmp_path / "hub"
    hub.mkdir()
    (hub / "model.safetensors").write_bytes((ours / "model.safetensors").read_bytes())
    saved = json.loads((ours / "config.json").read_text())
    saved["vision_config"]["backbone_config"] = {
        "model_type": "timm_wrapper",
        "model_args": {"in_chans": 3, "features_only": True, "out_indices": [0, 1, 2, 3]},
        **timm_backbone,
    }
    (hub / "config.json").write_text(json.dumps(saved))
    request = make_request(4, seed=6)
    want = EdgeTamSegmenter(model=str(ours), box_batch=64).segment_logits(request)
    got = EdgeTamSegmenter(model=str(hub), box_batch=64).segment_logits(request)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)


def test_registry_spec_and_provenance(model_dirs: dict[str, Path]) -> None:
    for name, directory in model_dirs.items():
        built = build_segmenter(f"{name}:model={directory},box_batch=3")
        assert isinstance(built, CLASSES[name]) and built.box_batch == 3 and built.input_size == S
        record = built.provenance()
        assert record["name"] == name and record["checkpoints"] == {str(directory): sha256_dir(directory)}


def test_bad_model_or_options_are_clear_errors(tmp_path: Path, model_dirs: dict[str, Path]) -> None:
    for cls in CLASSES.values():
        with pytest.raises(ConfigError, match="does not exist"):
            cls(model=str(tmp_path / "missing" / "dir"), box_batch=8)
        with pytest.raises(ConfigError, match="not in the local Hugging Face cache"):
            cls(model="labelgen-tests/no-such-sam", box_batch=8)
    with pytest.raises(ConfigError, match="box_batch"):
        Sam2Segmenter(model=str(model_dirs["sam2"]), box_batch=0)


def test_importing_the_module_imports_neither_torch_nor_transformers() -> None:
    code = "import sys, labelgen, teachers.segment.sam2\nassert not {'torch', 'transformers'} & set(sys.modules)"
    subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[3], check=True)


# --- segment_many: the image encoder batched over frames ---


@pytest.mark.parametrize("name", ["sam2", "edgetam"])
def test_segment_many_equals_one_segment_call_per_frame(name: str, model_dirs: dict[str, Path]) -> None:
    """Three frames (one without boxes) through one batched encoder call, and in batches of 2, give
    the masks of three segment() calls, bit for bit."""
    requests = [make_request(9, seed=10), make_request(0, seed=11), make_request(14, seed=12)]
    requests.append(make_request(5, h=120, w=100, seed=13))  # another frame size in the same batch
    single = CLASSES[name](model=str(model_dirs[name]), box_batch=64)
    want = [single.segment(request) for request in requests]
    for batch, box_batch in ((4, 64), (2, 4), (1, 64)):
        many = CLASSES[name](model=str(model_dirs[name]), box_batch=box_batch, batch=batch)
        assert many.batch == batch
        got = many.segment_many(requests)
        assert len(got) == len(requests)
        for request, g, w in zip(requests, got, want):
            g.check_against(request)
            assert not g.fallback.any()
            assert len(g.masks) == len(w.masks)
            for a, b in zip(g.masks, w.masks):
                np.testing.assert_array_equal(a, b)
    assert any(m.any() for m in want[0].masks)
    assert many.segment_many([]) == []


def test_keep_on_device_gives_bool_tensors(model_dirs: dict[str, Path]) -> None:
    segmenter = Sam2Segmenter(model=str(model_dirs["sam2"]), batch=2)
    requests = [make_request(3, seed=20), make_request(4, seed=21)]
    on_device = segmenter.segment_many(requests, keep_on_device=True)
    for request, kept, host in zip(requests, on_device, segmenter.segment_many(requests)):
        masks = kept.masks
        assert [tuple(m.shape) for m in masks] == [(y1 - y0, x1 - x0) for x0, y0, x1, y1 in request.regions.tolist()]
        assert all(isinstance(m, torch.Tensor) and m.dtype == torch.bool and m.device.type == "cpu" for m in masks)
        assert not kept.fallback.any()
        for m, h in zip(masks, host.masks):
            np.testing.assert_array_equal(m.numpy(), h)


def test_batch_option_is_checked(model_dirs: dict[str, Path]) -> None:
    with pytest.raises(ConfigError, match="batch=0 must be >= 1"):
        Sam2Segmenter(model=str(model_dirs["sam2"]), batch=0)
    built = build_segmenter(f"sam2:model={model_dirs['sam2']},batch=8")
    assert built.batch == 8
