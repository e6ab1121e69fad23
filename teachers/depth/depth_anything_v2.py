"""Depth Anything V2 (per-frame relative disparity) through transformers.

The model is loaded with ``AutoModelForDepthEstimation.from_pretrained`` from a local model
directory or from a hub id already in the local Hugging Face cache: loading is offline unless
``HF_HUB_OFFLINE`` is set to a false value (``0``/``false``/``no``/``off``).

Preprocessing follows the official Depth Anything V2 ``infer_image``: RGB scaled to [0, 1],
resized keeping the aspect ratio so that both sides are at least ``input_size`` and multiples
of 14 (cv2 bicubic), ImageNet mean/std. The predicted disparity is resized back to the frame
size with bilinear ``align_corners=True`` interpolation. ``preprocess=device`` (the default on
CUDA) uploads the uint8 frames and does those steps there with the cv2-matched bicubic of
:func:`teachers.imaging.normalised_input_torch` (equal to the cv2 path within 2.2e-6).

``input_size`` not given: the short side of the ``size`` in the model folder's
``preprocessor_config.json`` (518 for the published checkpoints: ``{"height": 518, "width":
518}``; ``{"shortest_edge": N}`` and a bare number are read too), or 518 when the folder has no
such file or it names no size. Only that number is taken from the file: the resize rule, filter
and statistics stay the official ones above (``hf-depth`` follows the file in full).

Features are the four outputs of the DPT neck's fusion stage, named after the official
``path_1``..``path_4``: ``neck_4`` is the coarsest (stride 14) and ``neck_1`` the finest
(stride 1.75, the map the depth head reads). Each has ``fusion_hidden_size`` channels.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from teachers.errors import ConfigError
from teachers.base import DepthKind, DepthPrediction, DepthTeacher, FeatureMap, Option, WindowInput
from teachers.hf import load_pretrained, resolve_model_dir
from teachers.imaging import (
    PATCH, PREPROCESS_OPTION, network_size, normalised_input, normalised_input_torch, preprocess_on_device,
)


DEFAULT_INPUT_SIZE = 518  # the official input size, used when the model folder names none


def processor_input_size(model_dir: Path) -> int | None:
    """The short side of the ``size`` in ``model_dir``'s ``preprocessor_config.json``, or None when
    the folder has no such file or the file names no size. A file that cannot be read, or a size
    that is not a whole number >= 14, is a ConfigError."""
    path = Path(model_dir) / "preprocessor_config.json"
    if not path.is_file():
        return None
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"teacher '{DepthAnythingV2Teacher.name}': cannot read {path}: {exc}") from None
    raw = config.get("size") if isinstance(config, dict) else None
    if isinstance(raw, dict):
        sides = [raw[k] for k in ("height", "width") if raw.get(k) is not None]
        if not sides and raw.get("shortest_edge") is not None:
            sides = [raw["shortest_edge"]]
    else:
        sides = [] if raw is None else [raw]
    if not sides:
        return None
    if any(isinstance(v, bool) or not isinstance(v, int) for v in sides) or min(sides) < PATCH:
        raise ConfigError(
            f"teacher '{DepthAnythingV2Teacher.name}': {path}: size={raw!r} must give a whole-number short side "
            f">= {PATCH}; pass input_size=... explicitly"
        )
    return int(min(sides))


def preprocess(images: np.ndarray, input_size: int) -> np.ndarray:
    """(T, H, W, 3) uint8 RGB -> (T, 3, h, w) float32 network input (see teachers.imaging.network_size)."""
    return normalised_input(images, network_size(images.shape[1], images.shape[2], input_size))


class DepthAnythingV2Teacher(DepthTeacher):
    """Per-frame Depth Anything V2; ``_predict`` returns (T, H, W) float32 relative disparity."""

    name = "depth-anything-v2"
    description = "Depth Anything V2 (transformers), per-frame relative disparity, DPT neck features"
    kind = DepthKind.RELATIVE_DISPARITY
    options: ClassVar[Mapping[str, Option]] = {
        "model": Option(
            str, "depth-anything/Depth-Anything-V2-Small-hf", "local model dir or cached hub id",
            check=bool, check_text="a non-empty path or hub id",
        ),
        "input_size": Option(
            int, None, "lower bound on the network input's short side (pixels); "
            f"default: the preprocessor config's size, else {DEFAULT_INPUT_SIZE}", min=PATCH,
        ),
        "batch": Option(int, 8, "frames per forward pass", min=1, affects_labels=False),
        "preprocess": PREPROCESS_OPTION,
    }
    # Network-input pixels per cell of each fusion output (patch 14; reassemble x4, x2, x1, x0.5).
    feature_strides: ClassVar[Mapping[str, float]] = {
        "neck_1": PATCH / 8,
        "neck_2": PATCH / 4,
        "neck_3": PATCH / 2,
        "neck_4": float(PATCH),
    }

    def __init__(self, device: str = "cpu", **options: Any) -> None:
        super().__init__(device, **options)
        from transformers import AutoModelForDepthEstimation

        self.batch = int(self.config["batch"])
        self.model_dir = resolve_model_dir(str(self.config["model"]), self.name)
        if self.config["input_size"] is None:
            # recorded in the provenance as used (the folder's hash covers the file it came from)
            self.config["input_size"] = processor_input_size(self.model_dir) or DEFAULT_INPUT_SIZE
        self.input_size = int(self.config["input_size"])
        self.model = load_pretrained(AutoModelForDepthEstimation, self.model_dir, self.name)
        self.model.to(device).eval()
        self.preprocess_on_device = preprocess_on_device(self.config["preprocess"], device)

    def _network_input(self, images: np.ndarray) -> Any:
        """(T, H, W, 3) uint8 -> the (T, 3, h, w) float32 network input, on the teacher's device."""
        import torch

        size = network_size(images.shape[1], images.shape[2], self.input_size)
        if self.preprocess_on_device:
            from teachers.transfer import to_device

            return normalised_input_torch(to_device(images, self.device), size)
        return torch.from_numpy(normalised_input(images, size)).to(self.device)

    def _predict(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        from teachers.transfer import to_host

        depth, maps = self._predict_tensors(window, features)
        host = to_host({"depth": depth} | {f"feature:{name}": maps[name] for name in features})
        return DepthPrediction(
            depth=np.ascontiguousarray(host.pop("depth"), dtype=np.float32),
            kind=self.kind,
            features={name: FeatureMap(host[f"feature:{name}"], self.feature_strides[name]) for name in features},
        )

    def _predict_on_device(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        """:meth:`_predict` with depth and features left on the device (tensors)."""
        depth, maps = self._predict_tensors(window, features)
        return DepthPrediction(
            depth=depth, kind=self.kind,
            features={name: FeatureMap(maps[name], self.feature_strides[name]) for name in features},
        )

    def _predict_tensors(self, window: WindowInput, features: tuple[str, ...]) -> tuple[Any, dict[str, Any]]:
        """Disparity (T, H, W) float32 at the frame size and the requested fusion maps (T, C, h, w),
        device tensors."""
        import torch

        height, width = window.images.shape[1:3]
        order = ("neck_4", "neck_3", "neck_2", "neck_1")  # fusion-stage output order, coarse to fine
        captured: list[Sequence[Any]] = []
        hook = self.model.neck.register_forward_hook(lambda _m, _i, out: captured.append(out))
        depths: list[Any] = []
        feats: dict[str, list[Any]] = {name: [] for name in features}
        on_cuda = torch.device(self.device).type == "cuda"
        try:
            for start in range(0, len(window.images), self.batch):
                pixels = self._network_input(window.images[start : start + self.batch])
                with torch.inference_mode(), torch.autocast("cuda", dtype=torch.float16, enabled=on_cuda):
                    disparity = self.model(pixel_values=pixels).predicted_depth
                    disparity = torch.nn.functional.interpolate(
                        disparity.float()[:, None], (height, width), mode="bilinear", align_corners=True
                    )[:, 0]
                depths.append(disparity)
                fused = captured.pop()
                for name in features:
                    feats[name].append(fused[order.index(name)])
        finally:
            hook.remove()
        return torch.cat(depths).float(), {name: torch.cat(parts) for name, parts in feats.items()}
