"""The ``vda`` depth teacher: options, checkpoint checks, predict() in engine and official mode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import vda_recipe  # noqa: E402  (tests/teachers is on sys.path under pytest's default import mode)

from labelgen.errors import ConfigError  # noqa: E402
from teachers.base import DepthKind, WindowInput, sha256_file  # noqa: E402
from teachers.registry import resolve  # noqa: E402
from teachers.depth.vda.adapter import VideoDepthAnythingTeacher  # noqa: E402


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("vda") / "video_depth_anything_vits.pth"
    torch.save(vda_recipe.state_dict(), path)
    return path


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    return np.load(vda_recipe.parity_dir() / "video_frames.npy")


@pytest.fixture(scope="module")
def engine(checkpoint: Path) -> VideoDepthAnythingTeacher:
    return VideoDepthAnythingTeacher(checkpoint=checkpoint, size="vits", input_size=70)


def _window(images: np.ndarray, first: int = 0) -> WindowInput:
    count = len(images)
    return WindowInput(
        images=np.ascontiguousarray(images),
        image_paths=[Path(f"{first + i:06d}.jpg") for i in range(count)],
        frames=list(range(first + 1, first + count + 1)),
        sequence_dir=Path("seq"),
    )


def test_options_parse_through_the_registry(checkpoint: Path) -> None:
    cls, options = resolve("depth", f"vda:checkpoint={checkpoint},size=vitl,metric=yes,mode=official,input_size=280")
    assert cls is VideoDepthAnythingTeacher
    assert options == dict(
        checkpoint=checkpoint, size="vitl", metric=True, input_size=280, mode="official", preprocess="auto"
    )
    with pytest.raises(ConfigError, match="size"):
        resolve("depth", "vda:size=vith")


def test_missing_checkpoint_option_and_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="checkpoint=PATH is required"):
        VideoDepthAnythingTeacher()
    missing = tmp_path / "nope.pth"
    with pytest.raises(ConfigError, match=str(missing)):
        VideoDepthAnythingTeacher(checkpoint=missing)


def test_checkpoint_with_wrong_keys_is_named(tmp_path: Path) -> None:
    state = dict(vda_recipe.state_dict())
    state["pretrained.norm.scale"] = state.pop("pretrained.norm.weight")  # renamed
    del state["head.scratch.output_conv2.2.bias"]  # dropped
    path = tmp_path / "bad.pth"
    torch.save(state, path)
    with pytest.raises(ConfigError) as info:
        VideoDepthAnythingTeacher(checkpoint=path)
    message = str(info.value)
    assert str(path) in message
    assert "2 missing: pretrained.norm.weight, head.scratch.output_conv2.2.bias" in message
    assert "1 unexpected: pretrained.norm.scale" in message


def test_checkpoint_of_another_size_is_refused(checkpoint: Path) -> None:
    with pytest.raises(ConfigError, match=r"wrong shape: pretrained.cls_token .*size=vits checkpoint"):
        VideoDepthAnythingTeacher(checkpoint=checkpoint, size="vitb")


def test_provenance_records_checkpoint_hash(engine: VideoDepthAnythingTeacher, checkpoint: Path) -> None:
    assert engine.checkpoint_hashes() == {str(checkpoint): sha256_file(checkpoint)}
    record = engine.provenance()
    assert record["name"] == "vda" and record["options"]["checkpoint"] == str(checkpoint)
    assert engine.kind is DepthKind.RELATIVE_DISPARITY and not engine.aligns_windows
    assert engine.required_window is None and engine.max_window == 32


def test_predict_returns_depth_and_features(engine: VideoDepthAnythingTeacher, frames: np.ndarray) -> None:
    pred = engine.predict(_window(frames[:3]), features=("layer_2", "layer_3", "layer_4"))
    assert pred.depth.shape == (3, 70, 126) and pred.depth.dtype == np.float32
    assert pred.kind is DepthKind.RELATIVE_DISPARITY
    assert sorted(pred.features) == ["layer_2", "layer_3", "layer_4"]
    shapes = {name: fmap.data.shape for name, fmap in pred.features.items()}
    assert shapes == {"layer_2": (3, 96, 10, 18), "layer_3": (3, 192, 5, 9), "layer_4": (3, 384, 3, 5)}
    assert {name: fmap.stride for name, fmap in pred.features.items()} == {"layer_2": 7.0, "layer_3": 14.0, "layer_4": 28.0}
    assert all(fmap.data.dtype == np.float32 for fmap in pred.features.values())


def test_engine_window_is_the_official_first_window(engine: VideoDepthAnythingTeacher, frames: np.ndarray) -> None:
    # frames 0..23 of the official output come from the first window alone
    pred = engine.predict(_window(frames[:32]))
    expected = np.load(vda_recipe.parity_dir() / "video_expected.npy")
    assert vda_recipe.within_tolerance(pred.depth[:24], expected[:24]) <= 1e-4


def test_bad_windows_and_features_are_refused(engine: VideoDepthAnythingTeacher) -> None:
    tiny = np.zeros((33, 14, 14, 3), dtype=np.uint8)
    with pytest.raises(ConfigError, match="at most 32 frames, got 33"):
        engine.predict(_window(tiny))
    with pytest.raises(ConfigError, match="offers no feature depth_tokens"):
        engine.predict(_window(tiny[:2]), features=("depth_tokens",))


def test_official_mode_over_padded_windows_is_the_official_video(checkpoint: Path, frames: np.ndarray) -> None:
    teacher = VideoDepthAnythingTeacher(checkpoint=checkpoint, input_size=70, mode="official")
    assert teacher.aligns_windows and teacher.required_window == (32, 22)
    with pytest.raises(ConfigError, match="exactly 32 frames"):
        teacher.predict(_window(frames[:8]))
    teacher.start_sequence()
    depth = np.zeros((40, 70, 126), dtype=np.float32)
    layer_4: dict[int, np.ndarray] = {}
    for start in (0, 22):  # what the engine passes: 32 frames at 0, 22, the last padded with the last frame
        indices = np.minimum(np.arange(start, start + 32), len(frames) - 1)
        pred = teacher.predict(_window(frames[indices], start), features=("layer_4",))
        assert pred.depth.shape == (32, 70, 126)
        end = min(start + 32, len(frames))
        depth[start:end] = pred.depth[: end - start]  # the latest window wins
        layer_4[start] = pred.features["layer_4"].data
    assert vda_recipe.within_tolerance(depth, np.load(vda_recipe.parity_dir() / "video_expected.npy")) <= 1e-4
    # slots 0, 1 of the second window ran on keyframes; their features are still those of frames 22, 23
    assert vda_recipe.within_tolerance(layer_4[22][:2], layer_4[0][22:24]) <= 1e-4


def test_metric_checkpoint_gives_metric_kind(checkpoint: Path) -> None:
    teacher = VideoDepthAnythingTeacher(checkpoint=checkpoint, metric=True)
    assert teacher.kind is DepthKind.METRIC


# --- checkpoint files that are not checkpoints: one line each, never torch's weights_only advice ---


class _NotATensor:
    """A class a pickle has to import (and so run code) to load."""


def _bad_checkpoints(tmp_path: Path) -> dict[str, Path]:
    import pickle

    paths = {name: tmp_path / f"{name}.pth" for name in (
        "directory", "text", "random", "empty", "plain_pickle", "pickled_object", "dict_of_ints", "truncated", "zip",
    )}
    paths["directory"].mkdir()
    paths["text"].write_text("hello, this is not a checkpoint\n")
    noise = np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)
    noise[0] = 0x13  # not a zip (PK) or pickle (0x80) header
    paths["random"].write_bytes(noise.tobytes())
    paths["empty"].write_bytes(b"")
    paths["plain_pickle"].write_bytes(pickle.dumps(_NotATensor()))
    torch.save(_NotATensor(), paths["pickled_object"])
    torch.save({"pretrained.cls_token": 1, "note": "hello"}, paths["dict_of_ints"])
    torch.save({"weight": torch.zeros(1000)}, tmp_path / "whole.pth")
    whole = (tmp_path / "whole.pth").read_bytes()
    paths["truncated"].write_bytes(whole[: len(whole) // 2])
    import zipfile

    with zipfile.ZipFile(paths["zip"], "w") as archive:
        archive.writestr("weights/readme.txt", "not torch")
    return paths


@pytest.mark.parametrize(
    "kind, expected",
    [
        ("directory", "is a directory, expected a .pth file"),
        ("text", "is not a PyTorch checkpoint (not a file written by torch.save)"),
        ("random", "is not a PyTorch checkpoint (not a file written by torch.save)"),
        ("empty", "is empty, expected a .pth file"),
        ("plain_pickle", "is not a state dict of tensors; labelgen loads weights only (a plain Python pickle"),
        ("pickled_object", "is not a state dict of tensors; labelgen loads weights only (loading it would run code: "),
        ("dict_of_ints", "is not a state dict of tensors; labelgen loads weights only (its entry 'pretrained.cls_token' "
                         "is of type int, not a tensor)"),
        ("truncated", "is truncated or corrupt"),
        ("zip", "is not a PyTorch checkpoint (a zip archive without data.pkl)"),
    ],
)
def test_bad_checkpoint_files_are_one_clear_line(tmp_path: Path, kind: str, expected: str) -> None:
    path = _bad_checkpoints(tmp_path)[kind]
    with pytest.raises(ConfigError) as info:
        VideoDepthAnythingTeacher(checkpoint=path)
    message = str(info.value)
    assert message.startswith(f"teacher 'vda': checkpoint {path} {expected}"), message
    assert "\n" not in message
    assert "weights_only" not in message and "Weights only" not in message and "trust" not in message


def test_pickled_object_names_the_code_it_would_run(tmp_path: Path) -> None:
    path = _bad_checkpoints(tmp_path)["pickled_object"]
    with pytest.raises(ConfigError, match=r"would run code: [\w.]*_NotATensor\)$"):
        VideoDepthAnythingTeacher(checkpoint=path)


def test_a_legacy_torch_file_still_loads(tmp_path: Path) -> None:
    from teachers.depth.vda.adapter import load_state_dict

    path = tmp_path / "legacy.pth"
    torch.save({"a": torch.ones(2)}, path, _use_new_zipfile_serialization=False)
    assert torch.equal(load_state_dict(path, "vda")["a"], torch.ones(2))


def test_options_are_checked_by_the_base_class(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"^teacher 'vda': unknown option\(s\) sise; known: checkpoint, size,"):
        VideoDepthAnythingTeacher(checkpoint=tmp_path / "x.pth", sise="vits")
    with pytest.raises(ConfigError, match=r"^teacher 'vda': option mode='fast' must be one of engine, official$"):
        VideoDepthAnythingTeacher(checkpoint=tmp_path / "x.pth", mode="fast")
    with pytest.raises(ConfigError, match=r"^teacher 'vda': option input_size=13 must be >= 14$"):
        VideoDepthAnythingTeacher(checkpoint=tmp_path / "x.pth", input_size=13)
    with pytest.raises(ConfigError, match=r"^teacher 'vda': option metric='maybe' must be true or false"):
        VideoDepthAnythingTeacher(checkpoint=tmp_path / "x.pth", metric="maybe")


# --- transformers model folders (sam2, edgetam, depth-anything-v2) ---


def test_hf_model_that_is_a_file_is_one_clear_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from teachers.hf import resolve_model_dir

    weights = tmp_path / "models" / "model.safetensors"
    weights.parent.mkdir()
    weights.write_bytes(b"\0" * 16)
    monkeypatch.chdir(tmp_path)
    # absolute, and relative in the shape of a hub id (was: "not in the local Hugging Face cache")
    for given in (weights, Path("models/model.safetensors")):
        with pytest.raises(ConfigError) as info:
            resolve_model_dir(str(given), "sam2")
        assert str(info.value) == (
            f"teacher 'sam2': model {given} is a file, expected a transformers model folder "
            "(config.json and *.safetensors); pass the folder that holds it"
        )


def test_hf_folder_without_config_is_one_clear_line(tmp_path: Path) -> None:
    from teachers.hf import resolve_model_dir

    with pytest.raises(ConfigError) as info:
        resolve_model_dir(str(tmp_path), "depth-anything-v2")
    assert str(info.value) == (
        f"teacher 'depth-anything-v2': model directory {tmp_path} has no config.json "
        "(expected a transformers model folder: config.json and *.safetensors)"
    )


def test_hf_load_errors_never_relay_weights_only_advice(tmp_path: Path) -> None:
    from teachers.hf import load_pretrained

    class Loader:
        @staticmethod
        def from_pretrained(*args, **kwargs):
            raise OSError(
                "Weights only load failed. In PyTorch 2.6, we changed the default value of the `weights_only` "
                "argument in `torch.load` from `False` to `True`. Re-running `torch.load` with `weights_only` set "
                "to `False` will likely succeed, but it can result in arbitrary code execution."
            )

    with pytest.raises(ConfigError) as info:
        load_pretrained(Loader, tmp_path, "sam2")
    assert str(info.value) == (
        f"teacher 'sam2': cannot load a model from {tmp_path}: "
        "a weights file is not a state dict of tensors; labelgen loads weights only"
    )


# --- preprocessing on the device (here: CPU tensors, the same code as on CUDA) ---


def _mot17_frames() -> np.ndarray:
    import cv2

    mot17 = Path(__file__).resolve().parents[2] / "data" / "MOT17-mini"  # the suite's copy (tests/data)
    paths = sorted((mot17 / "train" / "MOT17-02-FRCNN" / "img1").glob("*.jpg"))[:2]
    if not paths:
        pytest.skip("MOT17-mini frames not found")
    return np.stack([cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths])


def test_device_preprocessing_matches_the_cv2_path(frames: np.ndarray) -> None:
    """uint8 frames resized and normalised by torch equal the official cv2 float32 path to float32
    rounding (documented bound: 2.2e-6 absolute), up- and downscaled, on the parity and 1080p frames."""
    from teachers.imaging import normalised_input
    from teachers.depth.vda.preprocess import effective_input_size, network_size, prepare_frames_on_device

    mot17 = _mot17_frames()
    cases = [(frames[:4], 70), (frames[:4], 98), (frames[:2], 518), (mot17, 518), (mot17, 280), (mot17[:1], 1100)]
    for images, input_size in cases:
        height, width = images.shape[1:3]
        size = network_size(height, width, effective_input_size(height, width, input_size))
        want = normalised_input(images, size)
        got = prepare_frames_on_device(images, size, "cpu")
        assert got.dtype == torch.float32 and tuple(got.shape) == want.shape
        assert float(np.abs(got.numpy() - want).max()) <= 2.5e-6, (images.shape, size)


def test_preprocess_option(checkpoint: Path) -> None:
    assert not VideoDepthAnythingTeacher(checkpoint=checkpoint, input_size=70).preprocess_on_device  # auto on CPU
    assert VideoDepthAnythingTeacher(checkpoint=checkpoint, preprocess="device").preprocess_on_device
    assert not VideoDepthAnythingTeacher(checkpoint=checkpoint, preprocess="cpu").preprocess_on_device
    with pytest.raises(ConfigError, match=r"option preprocess='gpu' must be one of auto, cpu, device"):
        resolve("depth", f"vda:checkpoint={checkpoint},preprocess=gpu")


def test_device_preprocessing_keeps_the_parity(checkpoint: Path, frames: np.ndarray, engine) -> None:
    teacher = VideoDepthAnythingTeacher(checkpoint=checkpoint, input_size=70, preprocess="device")
    pred = teacher.predict(_window(frames[:32]), features=("layer_4",))
    expected = np.load(vda_recipe.parity_dir() / "video_expected.npy")
    assert vda_recipe.within_tolerance(pred.depth[:24], expected[:24]) <= 1e-4
    reference = engine.predict(_window(frames[:32]), features=("layer_4",))
    assert vda_recipe.within_tolerance(pred.depth, reference.depth) <= 1e-5
    assert vda_recipe.within_tolerance(pred.features["layer_4"].data, reference.features["layer_4"].data) <= 1e-5


def test_device_preprocessing_with_a_resize_matches_the_cpu_path(checkpoint: Path, frames: np.ndarray) -> None:
    cpu = VideoDepthAnythingTeacher(checkpoint=checkpoint, input_size=98, preprocess="cpu")
    device = VideoDepthAnythingTeacher(checkpoint=checkpoint, input_size=98, preprocess="device")
    a = cpu.predict(_window(frames[:4]), features=("layer_2",))
    b = device.predict(_window(frames[:4]), features=("layer_2",))
    assert a.depth.shape == b.depth.shape == (4, 70, 126)
    assert vda_recipe.within_tolerance(b.depth, a.depth) <= 1e-5
    assert vda_recipe.within_tolerance(b.features["layer_2"].data, a.features["layer_2"].data) <= 1e-5


def test_official_mode_with_device_preprocessing_is_the_official_video(checkpoint: Path, frames: np.ndarray) -> None:
    teacher = VideoDepthAnythingTeacher(checkpoint=checkpoint, input_size=70, mode="official", preprocess="device")
    teacher.start_sequence()
    depth = np.zeros((40, 70, 126), dtype=np.float32)
    for start in (0, 22):
        indices = np.minimum(np.arange(start, start + 32), len(frames) - 1)
        pred = teacher.predict(_window(frames[indices], start))
        end = min(start + 32, len(frames))
        depth[start:end] = pred.depth[: end - start]
    assert vda_recipe.within_tolerance(depth, np.load(vda_recipe.parity_dir() / "video_expected.npy")) <= 1e-4


def test_keep_on_device_is_predict_without_the_copy(engine: VideoDepthAnythingTeacher, frames: np.ndarray) -> None:
    window = _window(frames[:3])
    kept = engine.predict(window, features=("layer_3",), keep_on_device=True)
    depth, maps = kept.depth, {name: fmap.data for name, fmap in kept.features.items()}
    assert isinstance(depth, torch.Tensor) and depth.dtype == torch.float32 and tuple(depth.shape) == (3, 70, 126)
    assert sorted(maps) == ["layer_3"] and isinstance(maps["layer_3"], torch.Tensor)
    assert maps["layer_3"].dtype == torch.float32 and kept.features["layer_3"].stride == 14
    pred = engine.predict(window, features=("layer_3",))
    np.testing.assert_array_equal(depth.numpy(), pred.depth)
    np.testing.assert_array_equal(maps["layer_3"].numpy(), pred.features["layer_3"].data)


def test_transfer_helpers_round_trip_on_cpu() -> None:
    from teachers.transfer import to_device, to_host

    array = np.arange(12, dtype=np.float32).reshape(3, 4)
    tensor = to_device(array, "cpu")
    assert tensor.device.type == "cpu"
    np.testing.assert_array_equal(tensor.numpy(), array)
    out = to_host({"a": tensor, "b": tensor[:1]}, dtype=torch.float16)
    assert sorted(out) == ["a", "b"] and out["a"].dtype == np.float16
    np.testing.assert_array_equal(out["b"], array[:1].astype(np.float16))
    (only,) = to_host([tensor])
    np.testing.assert_array_equal(only, array)
