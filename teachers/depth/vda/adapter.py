"""The ``vda`` depth teacher: Video Depth Anything (ViT-S/B/L, relative or metric) on labelgen windows.

Two modes decide how a sequence is covered:

* ``mode=engine`` (default): every window the engine passes (its own window B and stride S,
  B <= 32) is one independent forward of the network. For the relative models the engine then
  aligns windows by a least-squares scale and shift over their overlapping frames and blends
  them; the metric models are not rescaled.
* ``mode=official``: the official long-video algorithm (:mod:`teachers.depth.vda.long_video`). Its
  contract (:meth:`VideoDepthAnythingTeacher.resolve`) has ``aligns_windows`` and
  ``required_window = (32, 22)``; the engine calls
  :meth:`start_sequence` once per sequence and passes windows of exactly 32 frames starting at
  0, 22, 44, ... (the last one padded by repeating the last frame). The adapter substitutes
  keyframes into each window's input, fits the official scale and shift, cross-fades, and returns
  every window already aligned, with the official final values for the frames it shares with the
  previous window, so that "the latest window wins" reproduces the official output. To match the
  official coverage the engine must keep issuing windows while the start is before the last frame
  (official: ``range(0, n, 22)``), not only until a window reaches the end.

Depth is resized to the frame size on the device; depth and the requested feature maps are copied
back to the host once per window, at the end (pinned memory, non-blocking, one synchronisation on
CUDA: :mod:`teachers.transfer`). ``predict(..., keep_on_device=True)`` returns them
as device tensors instead. ``preprocess=device`` (the default on CUDA) uploads the uint8 frames
and resizes and normalises them there, with a bicubic that matches the official cv2 one to float32
rounding (:mod:`teachers.depth.vda.preprocess`). Feature maps ``layer_1`` .. ``layer_4`` are the DPT
reassemble maps (before the temporal modules), at strides 3.5, 7, 14, 28 network-input pixels,
float16 on CUDA and float32 on CPU; in official mode the slots whose input is a keyframe get
the features of their own frames. Preprocessing follows the official video inference (see
:mod:`teachers.depth.vda.preprocess`), including the smaller input size for frames wider than 16:9.
"""

from __future__ import annotations

import dataclasses
import pickle
import re
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Mapping

import numpy as np

from teachers.errors import ConfigError
from teachers.base import (
    DepthContract,
    DepthKind,
    DepthPrediction,
    DepthTeacher,
    FeatureMap,
    Option,
    TrainerClip,
    WindowInput,
)
from teachers.imaging import PREPROCESS_OPTION, preprocess_on_device

if TYPE_CHECKING:
    import torch

    from teachers.depth.vda.model import VideoDepthAnything

_SIZES = ("vits", "vitb", "vitl")
_EMBED_DIM_TO_SIZE = {384: "vits", 768: "vitb", 1024: "vitl"}
_LISTED = 5  # how many offending keys an error message names per kind


class VideoDepthAnythingTeacher(DepthTeacher):
    """Video Depth Anything from a released checkpoint, run by labelgen's own implementation."""

    name = "vda"
    description = "Video Depth Anything (official checkpoints; relative disparity or metric depth)"
    options: ClassVar[Mapping[str, Option]] = {
        "checkpoint": Option(
            Path, None, "a Video Depth Anything .pth file: video_depth_anything_{vits,vitb,vitl}.pth or "
            "metric_video_depth_anything_*.pth", required=True,
        ),
        "size": Option(str, "vits", "encoder size of the checkpoint", choices=_SIZES),
        "metric": Option(bool, False, "a metric checkpoint: depth in metres instead of relative disparity"),
        "input_size": Option(int, 518, "lower bound of the network input's sides, in pixels (rounded to 14)", min=14),
        "mode": Option(
            str,
            "engine",
            "engine: independent windows, aligned by the engine; official: the official long-video algorithm",
            choices=("engine", "official"),
        ),
        "preprocess": PREPROCESS_OPTION,
    }
    max_window = 32
    feature_strides: ClassVar[Mapping[str, float]] = {
        "layer_1": 3.5,
        "layer_2": 7.0,
        "layer_3": 14.0,
        "layer_4": 28.0,
    }

    @classmethod
    def resolve(cls, options: Mapping[str, Any]) -> DepthContract:
        """Metric depth for a ``metric`` checkpoint, relative disparity otherwise; ``mode=official``
        aligns its windows itself and needs windows of 32 frames 22 apart."""
        official = (options.get("mode") or cls.options["mode"].default) == "official"
        return dataclasses.replace(
            super().resolve(options),
            kind=DepthKind.METRIC if options.get("metric") else DepthKind.RELATIVE_DISPARITY,
            aligns_windows=official,
            required_window=(32, 22) if official else None,
        )

    def __init__(self, device: str = "cpu", **options: Any) -> None:
        super().__init__(device, **options)  # options checked (and defaulted) by Teacher
        config = self.config

        import torch

        from teachers.depth.vda.long_video import LongVideoAligner

        self._torch_device = torch.device(device)
        self.preprocess_on_device = preprocess_on_device(config["preprocess"], self._torch_device)
        self._input_size = int(config["input_size"])
        self._official = config["mode"] == "official"
        self._aligner = LongVideoAligner(metric=bool(config.get("metric", False)))
        self._model = self._build_model()

    def _build_model(self) -> "VideoDepthAnything":
        """The network on the teacher's device, from the released checkpoint (``checkpoint``)."""
        checkpoint = check_checkpoint_path(self.config["checkpoint"], self.name)
        self.model_dir = checkpoint  # hashed for the provenance by Teacher.checkpoint_hashes
        return _load_model(checkpoint, self.config["size"], self._torch_device)

    def start_sequence(self) -> None:
        self._aligner.reset()

    def _predict(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        """Depth (T, H, W) float32 at the frame size, and the requested feature maps (T, C, h, w)."""
        from teachers.transfer import to_host

        depth, maps = self._predict_tensors(window, features)
        host = to_host({"depth": depth} | {f"feature:{name}": fmap for name, fmap in maps.items()})
        depth_array = host.pop("depth")
        if self._official:  # the long-video state lives on the host
            depth_array = self._aligner.align(depth_array)
        out = {name: FeatureMap(data=host[f"feature:{name}"], stride=self.feature_strides[name]) for name in maps}
        return DepthPrediction(depth=np.ascontiguousarray(depth_array, dtype=np.float32), kind=self.kind, features=out)

    def _predict_on_device(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        """:meth:`_predict` without the copy back: depth (T, H, W) float32 and the requested feature
        maps (T, C, h, w; float16 on CUDA, float32 on CPU) as tensors on the teacher's device.

        In ``mode=official`` the cross-window alignment runs on the host (:mod:`teachers.depth.vda.long_video`),
        so there the depth makes a round trip; in ``mode=engine`` nothing leaves the device.
        """
        from teachers.transfer import to_device, to_host

        depth, maps = self._predict_tensors(window, features)
        if self._official:
            depth = to_device(self._aligner.align(to_host([depth])[0]), self._torch_device)
        return DepthPrediction(
            depth=depth.float().contiguous(),
            kind=self.kind,
            features={name: FeatureMap(data=maps[name], stride=self.feature_strides[name]) for name in maps},
        )

    def _predict_tensors(
        self, window: WindowInput, features: tuple[str, ...]
    ) -> "tuple[torch.Tensor, dict[str, torch.Tensor]]":
        """One window on the device: raw depth (T, H, W) float32 (not yet aligned in official mode)
        and the requested maps in their output dtype, all device tensors."""
        import torch

        from teachers.transfer import to_device
        from teachers.depth.vda.long_video import inference_autocast, run_window
        from teachers.depth.vda.preprocess import (
            effective_input_size,
            network_size,
            prepare_frames,
            prepare_frames_on_device,
        )

        height, width = window.images.shape[1:3]
        size = network_size(height, width, effective_input_size(height, width, self._input_size))
        if self.preprocess_on_device:
            inputs = prepare_frames_on_device(window.images, size, self._torch_device)
        else:
            inputs = to_device(prepare_frames(window.images, size).numpy(), self._torch_device)
        substituted = self._official and self._aligner.previous_input is not None
        run_inputs = self._aligner.prepare(inputs) if self._official else inputs
        depth, maps = run_window(self._model, run_inputs, (height, width), host=False)
        if features and substituted:
            # slots 0 and 1 ran on keyframes (frame 0 and an earlier frame): give them their own frames' maps
            with torch.inference_mode(), inference_autocast(self._torch_device):
                own = dict(zip(maps, self._model.reassemble(inputs[:2])))
            maps = {name: torch.cat([own[name], maps[name][2:]]) for name in maps}
        dtype = self._feature_dtype()
        return depth, {name: maps[name].to(dtype) for name in features}

    def _predict_trainer_clip(self, clip: TrainerClip, features: tuple[str, ...]) -> DepthPrediction:
        """Depth (T, H, W) at the trainer's input size, as DepTR-MOT computes it online.

        One forward over the whole clip of trainer input frames (T, 3, H, W) in [0, 1]
        (:func:`teachers.depth.vda.preprocess.trainer_network_input`), the head's output resized back
        to (H, W) bilinearly (align_corners=True) and clamped at 0; features are the per-frame
        reassemble maps at the network input's patch grid (strides as in ``feature_strides``).
        """
        from teachers.transfer import to_device, to_host
        from teachers.depth.vda.long_video import run_window
        from teachers.depth.vda.preprocess import trainer_network_input

        height, width = clip.images.shape[2:]
        inputs = trainer_network_input(to_device(clip.images, self._torch_device))
        depth, maps = run_window(self._model, inputs, (height, width), host=False)
        dtype = self._feature_dtype()
        host = to_host({"depth": depth.clamp(min=0)} | {f"feature:{name}": maps[name].to(dtype) for name in features})
        return DepthPrediction(
            depth=np.ascontiguousarray(host.pop("depth"), dtype=np.float32),
            kind=self.kind,
            features={
                name: FeatureMap(data=host[f"feature:{name}"], stride=self.feature_strides[name]) for name in features
            },
        )

    def _feature_dtype(self) -> "torch.dtype":
        """Feature maps leave the teacher as float16 on CUDA (half the bytes to copy), float32 on CPU."""
        import torch

        return torch.float16 if self._torch_device.type == "cuda" else torch.float32


# How every torch.save file since torch 1.6 begins (a zip archive), and how the legacy format does
# (a protocol-2 pickle of torch's magic number).
_ZIP_MAGIC = b"PK\x03\x04"
_LEGACY_MAGIC = pickle.dumps(0x1950A86A20F9469CFC6C, protocol=2)
_WEIGHTS_ONLY = "is not a state dict of tensors; labelgen loads weights only"


def check_checkpoint_path(path: Path | str, owner: str) -> Path:
    """``path`` as a Path, or a ConfigError saying in one line why it cannot be a checkpoint file."""
    path = Path(path).expanduser()
    where = f"teacher '{owner}': checkpoint {path}"
    if path.is_dir():
        raise ConfigError(f"{where} is a directory, expected a .pth file")
    if not path.exists():
        raise ConfigError(f"{where} does not exist")
    if not path.is_file():
        raise ConfigError(f"{where} is not a regular file, expected a .pth file")
    return path


def _short_reason(exc: BaseException) -> str:
    """" (first sentence of the message)" of torch's RuntimeError/OSError, unless it is torch's
    weights_only advice; "" for others (a KeyError '101' from bad bytes says nothing)."""
    if not isinstance(exc, (RuntimeError, OSError)) or not str(exc).strip():
        return ""
    text = str(exc).strip().splitlines()[0]
    text = text.split(". ")[0].rstrip(".")
    return "" if "weights_only" in text else f" ({text[:160]})"


def load_state_dict(path: Path, owner: str) -> "dict[str, torch.Tensor]":
    """The state dict in the checkpoint ``path``, loaded with ``weights_only=True`` (no code runs).

    Every problem is one ConfigError line naming the file: a directory, an empty file, a file
    that is not a torch checkpoint at all (text, random bytes, a zip of something else), a
    truncated or corrupt one, and a pickle that needs code or holds anything but tensors
    ("not a state dict of tensors; labelgen loads weights only"). torch's own advice to retry
    with ``weights_only=False`` is never relayed: that would run code from the file.
    """
    import torch

    path = check_checkpoint_path(path, owner)
    where = f"teacher '{owner}': checkpoint {path}"
    try:
        with open(path, "rb") as handle:
            head = handle.read(len(_LEGACY_MAGIC))
    except OSError as exc:
        raise ConfigError(f"{where} cannot be read: {exc.strerror or exc}") from None
    if not head:
        raise ConfigError(f"{where} is empty, expected a .pth file")
    if head.startswith(_ZIP_MAGIC):
        try:
            with zipfile.ZipFile(path) as archive:
                names = archive.namelist()
        except (zipfile.BadZipFile, OSError, ValueError):
            raise ConfigError(f"{where} is truncated or corrupt (a zip archive that cannot be read)") from None
        if not any(name.count("/") == 1 and name.endswith("/data.pkl") for name in names):
            raise ConfigError(f"{where} is not a PyTorch checkpoint (a zip archive without data.pkl)")
    elif not head.startswith(_LEGACY_MAGIC):
        if head[0] == 0x80 and len(head) > 1 and 2 <= head[1] <= 5:  # PROTO opcode: a plain pickle
            raise ConfigError(f"{where} {_WEIGHTS_ONLY} (a plain Python pickle, not a torch.save file)")
        raise ConfigError(f"{where} is not a PyTorch checkpoint (not a file written by torch.save)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:  # the weights-only unpickler refused something
        needs = re.search(r"GLOBAL ([\w.]+)", str(exc))
        what = f" (loading it would run code: {needs.group(1)})" if needs else ""
        raise ConfigError(f"{where} {_WEIGHTS_ONLY}{what}") from None
    except Exception as exc:  # noqa: BLE001 - torch raises RuntimeError, EOFError, KeyError, ... on bad bytes
        raise ConfigError(f"{where} is truncated or corrupt{_short_reason(exc)}") from None
    if not isinstance(state, Mapping):
        raise ConfigError(f"{where} {_WEIGHTS_ONLY} (it holds an object of type {type(state).__name__})")
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise ConfigError(f"{where} {_WEIGHTS_ONLY} (its entry {key!r} is of type {type(value).__name__}, not a tensor)")
    return dict(state)


def _load_model(path: Path, size: str, device: "torch.device") -> "VideoDepthAnything":
    """Build the ``size`` network and load the checkpoint at ``path`` into it, checking every key and shape."""
    import torch

    from teachers.depth.vda.model import VideoDepthAnything

    state = load_state_dict(path, "vda")
    with torch.device("meta"):
        model = VideoDepthAnything.from_config(size)
    expected = model.state_dict()
    missing = [key for key in expected if key not in state]
    unexpected = [key for key in state if key not in expected]
    mismatched = [
        f"{key} {tuple(state[key].shape)} (expected {tuple(shape.shape)})"
        for key, shape in expected.items()
        if key in state and state[key].shape != shape.shape
    ]
    if missing or unexpected or mismatched:
        problems = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", mismatched)):
            if keys:
                more = f" and {len(keys) - _LISTED} more" if len(keys) > _LISTED else ""
                problems.append(f"{len(keys)} {label}: {', '.join(keys[:_LISTED])}{more}")
        message = f"teacher 'vda': checkpoint {path} does not match size={size}: " + "; ".join(problems)
        embed = state.get("pretrained.pos_embed")
        guess = _EMBED_DIM_TO_SIZE.get(int(embed.shape[-1])) if embed is not None and embed.ndim == 3 else None
        if guess is not None and guess != size:
            message += f" (it looks like a size={guess} checkpoint)"
        raise ConfigError(message)
    model.load_state_dict(state, assign=True)
    return model.float().to(device).eval()
