"""Any transformers ``AutoModelForDepthEstimation`` checkpoint folder as a per-frame depth teacher.

``hf-depth:model=DIR`` loads DPT, Depth Anything (V1/V2, relative or metric), ZoeDepth, GLPN and
other depth-estimation checkpoints offline (a local folder, or a hub id already in the local
Hugging Face cache, as :mod:`teachers.hf` resolves it).

Preprocessing is ours (numpy/torch, no transformers image processor and no torchvision at run
time) and follows the folder's ``preprocessor_config.json`` the way the slow (PIL-backend)
transformers processors compute it; the class named by ``image_processor_type`` (or, without
one, the model type) picks the rules:

* ``DPTImageProcessor`` (DPT, Depth Anything V1/V2): resize to ``size`` {height, width}; with
  ``keep_aspect_ratio`` one scale for both sides, the one of the two target scales closer to 1;
  each side then rounded to the nearest multiple of ``ensure_multiple_of`` (ties to even). The
  resize is PIL's (``resample`` code: 0 nearest, 1 lanczos, 2 bilinear, 3 bicubic, 4 box,
  5 hamming, 6/7 Pillow 13's MKS2013/MKS2021) on 8-bit RGB, reproduced bit for bit by
  :func:`pil_resize` in integer torch operations (PIL's separable filters, antialiased when
  shrinking, 22-bit fixed-point taps, 8-bit intermediate between the passes, Pillow 13's choice
  of pass order). cv2 is not used for this resize: no cv2 mode computes PIL's antialiased
  downscale (INTER_CUBIC has a = -0.75 and no antialiasing), which changes 8-bit pixels by tens
  of levels on textured frames. Then ``rescale_factor`` (in float64, cast to float32), then
  ``(x - image_mean) / image_std`` in float32, then with ``do_pad`` and ``size_divisor`` zero
  padding centred (extra pixel at the bottom/right) to multiples of ``size_divisor``.
* ``ZoeDepthImageProcessor``: rescale first, then with ``do_pad`` reflect padding of
  ``int(sqrt(H / 2) * 3)`` rows above and below (``int(sqrt(W / 2) * 3)`` columns left and
  right), then the same size rule on the padded frame, resized with
  ``torch.nn.functional.interpolate(..., align_corners=True)`` (bilinear or bicubic, as the
  processor does; other ``resample`` codes are refused), then normalised.
* ``GLPNImageProcessor``: both sides floored to multiples of ``size_divisor`` (at least one
  ``size_divisor``), PIL resize as above, rescale, normalise only with ``do_normalize``.

Everything runs on the teacher's device (uint8 frames uploaded). The integer resize is exact on
any device; on CUDA the float steps (ZoeDepth's interpolate) may differ from the CPU by float32
rounding. On 2 CPU cores the exact PIL resize of a 1080p frame to 518 x 924 takes about 0.25 s
(PIL itself: 0.02 s), small beside a CPU forward pass of the model.

A key missing from the JSON takes the processor class's default (ZoeDepth's
``ensure_multiple_of`` defaults to 32, the value of the published checkpoints and of
transformers 4; transformers 5's class attribute says 1/32). ``size`` as ``{"shortest_edge": N}``
(no slow DPT/ZoeDepth processor accepts it) means one scale taking the frame's short side to N,
then the multiple rule. A side the rule would round to 0 is raised to ``ensure_multiple_of`` (the
processors fail there). The ``size`` option overrides the target: the target's short side
becomes ``size``, its long side scaled with it (rounded), so a square target becomes ``size`` x
``size``. A folder without ``preprocessor_config.json`` is a ConfigError even with ``size``: the
normalisation and resize rules cannot be guessed safely.

The predicted depth is taken back to the frame: where the processor padded, it is first resized
(bilinear, ``align_corners=False``) to the padded canvas and the padding cut off (for ZoeDepth
the canvas is the reflect-padded frame, as in ZoeDepth's own post-processing, which resizes
bicubically; for DPT padding it is the network input), then resized bilinearly with
``align_corners=False`` (the half-pixel convention of transformers' post-processing, which uses
bicubic) to the frame's (H, W). Output (T, H, W) float32. No dense features are offered (any
feature name is a ConfigError): the neck layouts and strides differ between the families.

The depth kind (``kind=auto``) comes from ``config.json``, read without building the teacher
(:meth:`HfDepthTeacher.resolve`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Mapping

import numpy as np

from teachers.errors import ConfigError
from teachers.base import DepthContract, DepthKind, DepthPrediction, DepthTeacher, Option, WindowInput
from teachers.hf import load_pretrained, resolve_model_dir

NAME = "hf-depth"
PROCESSOR_FILE = "preprocessor_config.json"
IMAGENET_STANDARD = (0.5, 0.5, 0.5)  # transformers' IMAGENET_STANDARD_MEAN / _STD
KINDS = ("auto", DepthKind.RELATIVE_DISPARITY.value, DepthKind.METRIC.value)

# --- PIL's resampling, exactly (Pillow's libImaging/Resample.c and Geometry.c) ---

PRECISION_BITS = 32 - 8 - 2  # Pillow's fixed-point precision of 8-bit resampling
NEAREST, LANCZOS, BILINEAR, BICUBIC, BOX, HAMMING, MKS2013, MKS2021 = range(8)
RESAMPLE_NAMES = {
    NEAREST: "nearest", LANCZOS: "lanczos", BILINEAR: "bilinear", BICUBIC: "bicubic", BOX: "box", HAMMING: "hamming",
    MKS2013: "mks2013", MKS2021: "mks2021",
}
_F32_054, _F32_046 = float(np.float32(0.54)), float(np.float32(0.46))  # Pillow's 0.54f, 0.46f


def _box(x: np.ndarray) -> np.ndarray:
    return np.where((x > -0.5) & (x <= 0.5), 1.0, 0.0)


def _bilinear(x: np.ndarray) -> np.ndarray:
    x = np.abs(x)
    return np.where(x < 1.0, 1.0 - x, 0.0)


def _bicubic(x: np.ndarray) -> np.ndarray:
    a = -0.5
    x = np.abs(x)
    near = ((a + 2.0) * x - (a + 3.0)) * x * x + 1
    far = (((x - 5) * x + 8) * x - 4) * a
    return np.where(x < 1.0, near, np.where(x < 2.0, far, 0.0))


def _sinc(x: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        xp = x * math.pi
        return np.where(x == 0.0, 1.0, np.sin(xp) / xp)


def _lanczos(x: np.ndarray) -> np.ndarray:
    return np.where((-3.0 <= x) & (x < 3.0), _sinc(x) * _sinc(x / 3), 0.0)


def _hamming(x: np.ndarray) -> np.ndarray:
    x = np.abs(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        xp = x * math.pi
        inner = np.sin(xp) / xp * (_F32_054 + _F32_046 * np.cos(xp))
    return np.where(x == 0.0, 1.0, np.where(x >= 1.0, 0.0, inner))


def _mks2013(x: np.ndarray) -> np.ndarray:
    x = np.abs(x)
    return np.select(
        [x < 0.5, x < 1.5, x < 2.5],
        [
            17.0 / 16.0 - 7.0 / 4.0 * (x * x),
            (1.0 - x) * (7.0 / 4.0 - x),
            -1.0 / 8.0 * ((x - 5.0 / 2.0) * (x - 5.0 / 2.0)),
        ],
        0.0,
    )


def _mks2021(x: np.ndarray) -> np.ndarray:
    x = np.abs(x)
    return np.select(
        [x < 0.5, x < 1.5, x < 2.5, x < 3.5, x < 4.5],
        [
            577.0 / 576.0 - 239.0 / 144.0 * (x * x),
            35.0 / 36.0 * (x - 1.0) * (x - 239.0 / 140.0),
            1.0 / 6.0 * (x - 2.0) * (65.0 / 24.0 - x),
            1.0 / 36.0 * (x - 3.0) * (x - 15.0 / 4.0),
            -1.0 / 288.0 * ((x - 9.0 / 2.0) * (x - 9.0 / 2.0)),
        ],
        0.0,
    )


_FILTERS = {
    BOX: (_box, 0.5), BILINEAR: (_bilinear, 1.0), HAMMING: (_hamming, 1.0), BICUBIC: (_bicubic, 2.0),
    LANCZOS: (_lanczos, 3.0), MKS2013: (_mks2013, 2.5), MKS2021: (_mks2021, 4.5),
}


def pil_taps(in_size: int, out_size: int, resample: int) -> tuple[np.ndarray, np.ndarray]:
    """Source indices (out_size, k) int64 and fixed-point weights (out_size, k) int32 of PIL's
    resampling filter ``resample`` along one axis (Pillow's ``precompute_coeffs`` and
    ``normalize_coeffs_8bpc``: filter support widened by the scale when shrinking, taps
    normalised to sum 1 in float64, then rounded half away from zero to 22-bit fixed point)."""
    if resample not in _FILTERS:
        raise ValueError(f"no PIL filter for resample={resample}")
    fn, base_support = _FILTERS[resample]
    scale = float(in_size) / out_size
    filterscale = max(scale, 1.0)
    support = base_support * filterscale
    ksize = int(math.ceil(support)) * 2 + 1
    center = (np.arange(out_size, dtype=np.float64) + 0.5) * scale
    xmin = np.maximum(np.trunc(center - support + 0.5), 0).astype(np.int64)
    xmax = np.minimum(np.trunc(center + support + 0.5).astype(np.int64), in_size)
    count = xmax - xmin
    taps = np.arange(ksize)
    used = taps[None, :] < count[:, None]
    # Pillow's filter((x + xmin - center + 0.5) * (1 / filterscale)), in the same order of operations
    offsets = (taps[None, :] + xmin[:, None]).astype(np.float64) - center[:, None] + 0.5
    weights = np.where(used, fn(offsets * (1.0 / filterscale)), 0.0)
    total = np.zeros(out_size)
    for j in range(ksize):  # sequential, as Pillow sums them (numpy's pairwise sum may differ in the last ulp)
        total = total + weights[:, j]
    weights = np.where(total[:, None] != 0.0, weights / np.where(total == 0.0, 1.0, total)[:, None], weights)
    scaled = weights * float(1 << PRECISION_BITS)
    fixed = np.trunc(np.where(weights < 0, scaled - 0.5, scaled + 0.5)).astype(np.int32)
    index = np.minimum(xmin[:, None] + taps[None, :], in_size - 1)
    return index, np.where(used, fixed, 0).astype(np.int32)


def pil_nearest_index(in_size: int, out_size: int) -> np.ndarray:
    """Source index of each output pixel of PIL's NEAREST resize (an affine transform whose
    source coordinate starts at half a step and is accumulated step by step, then truncated)."""
    step = float(in_size) / out_size
    position = 0.0 + step * 0.5
    out = np.empty(out_size, dtype=np.int64)
    for i in range(out_size):
        out[i] = -1 if position < 0.0 else int(position)
        position += step
    return np.clip(out, 0, in_size - 1)


def _resample_axis(x: Any, axis: int, out_size: int, resample: int) -> Any:
    """One 8-bit pass of PIL's resampling along ``axis`` of an int32 tensor of 0..255 values."""
    import torch

    in_size = int(x.shape[axis])
    device = x.device
    if resample == NEAREST:
        return x.index_select(axis, torch.from_numpy(pil_nearest_index(in_size, out_size)).to(device))
    index, weights = pil_taps(in_size, out_size, resample)
    shape = [1] * x.dim()
    shape[axis] = out_size
    acc = None
    for j in range(index.shape[1]):
        if not weights[:, j].any():
            continue
        taps = x.index_select(axis, torch.from_numpy(index[:, j]).to(device))
        taps.mul_(torch.from_numpy(weights[:, j]).to(device).view(shape))
        acc = taps if acc is None else acc.add_(taps)
    if acc is None:  # every weight 0 (cannot happen for a positive filter sum)
        acc = torch.zeros_like(x.index_select(axis, torch.from_numpy(index[:, 0]).to(device)))
    # int32 like Pillow's accumulators (wrap-around is harmless: the final sums fit by design);
    # Pillow's clip8 is an arithmetic shift (floor) and a clamp to 0..255
    acc.add_(1 << (PRECISION_BITS - 1))
    return acc.bitwise_right_shift_(PRECISION_BITS).clamp_(0, 255)


def pil_resize(images: Any, size: tuple[int, int], resample: int) -> Any:
    """(B, C, H, W) integer tensor of 0..255 -> (B, C, h, w) int32: ``PIL.Image.resize`` of each
    8-bit image to (h, w) with filter ``resample``, bit for bit as Pillow 13 computes it.

    Two separable passes with an 8-bit intermediate; an axis whose size does not change is left
    alone. Pillow 13 runs the vertical pass first when the height shrinks by more than twice as
    many pixels as the width does (``H - h > 2 * (W - w)``), the horizontal pass first otherwise;
    Pillow 12 and older always ran the horizontal pass first, so in the vertical-first cases their
    output can differ from this one by 1 level in a few pixels.
    """
    import torch

    height, width = size
    out = images.to(dtype=torch.int32)
    in_height, in_width = int(out.shape[2]), int(out.shape[3])
    if (in_height, in_width) == (height, width):
        return out
    if resample == NEAREST:
        return _resample_axis(_resample_axis(out, 3, width, NEAREST), 2, height, NEAREST)
    vertical_first = in_height - height > 0 and in_height - height > (in_width - width) * 2
    for axis in ((2, 3) if vertical_first else (3, 2)):
        target = height if axis == 2 else width
        if int(out.shape[axis]) != target:
            out = _resample_axis(out, axis, target, resample)
    return out


# --- the checkpoint's preprocessing ---


def _round_half_even(value: float) -> float:
    return float(np.round(value))


def constrain_to_multiple(value: float, multiple: float) -> int:
    """``value`` to the nearest multiple of ``multiple`` (ties to even), truncated to an int as the
    processors do; a result of 0 is raised to one ``multiple`` (at least 1 pixel)."""
    out = int(_round_half_even(value / multiple) * multiple)
    return out if out > 0 else max(1, int(math.ceil(multiple)))


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"teacher '{NAME}': cannot read {what} {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"teacher '{NAME}': {what} {path} is not a JSON object")
    return data


_FAMILIES = {"DPTImageProcessor": "dpt", "ZoeDepthImageProcessor": "zoedepth", "GLPNImageProcessor": "glpn"}
_FAMILY_OF_MODEL = {"dpt": "dpt", "depth_anything": "dpt", "zoedepth": "zoedepth", "glpn": "glpn"}
_DEFAULTS: dict[str, dict[str, Any]] = {  # the processor classes' defaults, for keys a JSON leaves out
    "dpt": {
        "do_resize": True, "size": {"height": 384, "width": 384}, "keep_aspect_ratio": False,
        "ensure_multiple_of": 1, "resample": BICUBIC, "do_rescale": True, "rescale_factor": 1 / 255,
        "do_normalize": True, "image_mean": IMAGENET_STANDARD, "image_std": IMAGENET_STANDARD,
        "do_pad": False, "size_divisor": None,
    },
    "zoedepth": {
        "do_resize": True, "size": {"height": 384, "width": 512}, "keep_aspect_ratio": True,
        "ensure_multiple_of": 32, "resample": BILINEAR, "do_rescale": True, "rescale_factor": 1 / 255,
        "do_normalize": True, "image_mean": IMAGENET_STANDARD, "image_std": IMAGENET_STANDARD, "do_pad": True,
        "size_divisor": None,
    },
    "glpn": {
        "do_resize": True, "size_divisor": 32, "resample": BILINEAR, "do_rescale": True,
        "rescale_factor": 1 / 255, "do_normalize": False,
        "image_mean": IMAGENET_STANDARD, "image_std": IMAGENET_STANDARD,
    },
}


def _family(processor: Mapping[str, Any], model_type: str, path: Path) -> str:
    declared = processor.get("image_processor_type") or processor.get("feature_extractor_type")
    if declared:
        base = str(declared).replace("FeatureExtractor", "ImageProcessor")
        for suffix in ("Pil", "Fast"):
            base = base.removesuffix(suffix)
        if base in _FAMILIES:
            return _FAMILIES[base]
        raise ConfigError(
            f"teacher '{NAME}': {path} names image processor {declared!r}, whose preprocessing hf-depth does not "
            f"reproduce; supported: {', '.join(_FAMILIES)} (and their Pil/Fast variants)"
        )
    if model_type in _FAMILY_OF_MODEL:
        return _FAMILY_OF_MODEL[model_type]
    raise ConfigError(
        f"teacher '{NAME}': {path} names no image_processor_type and model type {model_type!r} has no known "
        f"processor; supported: {', '.join(_FAMILIES)}"
    )


@dataclass(frozen=True)
class Preprocessing:
    """A checkpoint's preprocessing, read from its ``preprocessor_config.json``."""

    family: str  # "dpt" | "zoedepth" | "glpn"
    do_resize: bool
    target: tuple[int, int] | None  # (height, width) target of the size rule, or None
    shortest_edge: int | None
    keep_aspect_ratio: bool
    ensure_multiple_of: float
    resample: int
    do_rescale: bool
    rescale_factor: float
    do_normalize: bool
    image_mean: tuple[float, ...]
    image_std: tuple[float, ...]
    do_pad: bool
    size_divisor: int | None

    @classmethod
    def from_dict(
        cls, processor: Mapping[str, Any], model_type: str = "", size: int = 0, where: Path | str = ""
    ) -> "Preprocessing":
        """The rules for ``processor`` (a preprocessor_config.json's contents); ``size`` > 0 overrides
        the target size (see the module docstring)."""
        where = Path(where) if where else Path(PROCESSOR_FILE)
        family = _family(processor, model_type, where)
        values = dict(_DEFAULTS[family])
        # a null value means the class default, except size_divisor, where null means "no padding"
        values.update({k: v for k, v in processor.items() if k in values and (v is not None or k == "size_divisor")})

        def bad(key: str, why: str) -> ConfigError:
            return ConfigError(f"teacher '{NAME}': {where}: {key}={values.get(key)!r} {why}")

        target, shortest = None, None
        if family != "glpn":
            raw = values["size"]
            if isinstance(raw, int) and not isinstance(raw, bool):
                raw = {"height": raw, "width": raw}
            if isinstance(raw, dict) and raw.get("height") and raw.get("width"):
                target = (int(raw["height"]), int(raw["width"]))
            elif isinstance(raw, dict) and raw.get("shortest_edge"):
                shortest = int(raw["shortest_edge"])
            elif values["do_resize"]:
                raise bad("size", "must be {height, width} or {shortest_edge}")
            if size > 0:
                if target is not None:
                    short = min(target)
                    target = (size, size) if target[0] == target[1] else (
                        (size, int(round(target[1] * size / short))) if target[0] == short
                        else (int(round(target[0] * size / short)), size)
                    )
                else:
                    shortest = size
        elif size > 0:
            raise ConfigError(
                f"teacher '{NAME}': option size={size} does not apply to {where} (GLPN resizes each side down to "
                "a multiple of size_divisor; it has no target size); leave size=0"
            )
        resample = values["resample"]
        if isinstance(resample, bool) or not isinstance(resample, int) or resample not in RESAMPLE_NAMES:
            codes = ", ".join(f"{code} {name}" for code, name in RESAMPLE_NAMES.items())
            raise bad("resample", f"must be a PIL resampling code ({codes})")
        if family == "zoedepth" and resample not in (BILINEAR, BICUBIC) and values["do_resize"]:
            raise bad("resample", "must be 2 (bilinear) or 3 (bicubic) for ZoeDepthImageProcessor")
        multiple = values.get("ensure_multiple_of", 1) or 1
        if isinstance(multiple, bool) or not isinstance(multiple, (int, float)) or not multiple > 0:
            raise bad("ensure_multiple_of", "must be a number > 0")
        multiple = float(multiple)
        stats = {}
        for key in ("image_mean", "image_std"):
            try:
                stats[key] = tuple(float(v) for v in np.broadcast_to(np.asarray(values[key], dtype=np.float64), (3,)))
            except (TypeError, ValueError):
                raise bad(key, "must be a number or 3 numbers (one per RGB channel)") from None
        divisor = values.get("size_divisor")
        if divisor is not None and (isinstance(divisor, bool) or not isinstance(divisor, int) or divisor < 1):
            raise bad("size_divisor", "must be a whole number >= 1 or null")
        if family == "glpn" and divisor is None:
            divisor = 32
        return cls(
            family=family,
            do_resize=bool(values["do_resize"]),
            target=target,
            shortest_edge=shortest,
            keep_aspect_ratio=bool(values.get("keep_aspect_ratio", False)),
            ensure_multiple_of=multiple,
            resample=int(resample),
            do_rescale=bool(values["do_rescale"]),
            rescale_factor=float(values["rescale_factor"]),
            do_normalize=bool(values["do_normalize"]),
            image_mean=stats["image_mean"],
            image_std=stats["image_std"],
            do_pad=bool(values.get("do_pad", False)),
            size_divisor=divisor,
        )

    @classmethod
    def from_folder(cls, model_dir: Path, size: int = 0) -> "Preprocessing":
        """The rules of a model folder's ``preprocessor_config.json`` (a ConfigError naming the folder
        when it has none)."""
        path = Path(model_dir) / PROCESSOR_FILE
        if not path.is_file():
            raise ConfigError(
                f"teacher '{NAME}': model folder {model_dir} has no {PROCESSOR_FILE}; hf-depth preprocesses frames "
                "as the checkpoint's own image processor does and will not guess its resize and normalisation "
                f"(copy {PROCESSOR_FILE} from the checkpoint's hub repository into the folder)"
            )
        model_type = str(_read_json(Path(model_dir) / "config.json", "model config").get("model_type", ""))
        return cls.from_dict(_read_json(path, "preprocessor config"), model_type, size, path)

    def resized_size(self, height: int, width: int) -> tuple[int, int]:
        """(h, w) the resize step produces for a height x width input (the padded frame for ZoeDepth)."""
        if not self.do_resize:
            return height, width
        if self.family == "glpn":
            divisor = int(self.size_divisor or 32)
            return max(divisor, height // divisor * divisor), max(divisor, width // divisor * divisor)
        if self.target is not None:
            scale_h, scale_w = self.target[0] / height, self.target[1] / width
            if self.keep_aspect_ratio:
                if abs(1 - scale_w) < abs(1 - scale_h):
                    scale_h = scale_w
                else:
                    scale_w = scale_h
        else:
            scale_h = scale_w = float(self.shortest_edge) / min(height, width)  # type: ignore[arg-type]
        return (
            constrain_to_multiple(scale_h * height, self.ensure_multiple_of),
            constrain_to_multiple(scale_w * width, self.ensure_multiple_of),
        )

    def layout(self, height: int, width: int) -> "Layout":
        """Where a height x width frame lands in the network input (sizes and padding)."""
        if self.family == "zoedepth" and self.do_pad:
            pad_h, pad_w = int(np.sqrt(height / 2) * 3), int(np.sqrt(width / 2) * 3)
            canvas = (height + 2 * pad_h, width + 2 * pad_w)
            return Layout(self.resized_size(*canvas), canvas, (pad_h, pad_w, height, width), (pad_h, pad_w))
        resized = self.resized_size(height, width)
        if self.family == "dpt" and self.do_pad and self.size_divisor:
            divisor = self.size_divisor
            net = tuple(int(math.ceil(s / divisor) * divisor) for s in resized)
            top, left = (net[0] - resized[0]) // 2, (net[1] - resized[1]) // 2
            return Layout((net[0], net[1]), (net[0], net[1]), (top, left, resized[0], resized[1]), (0, 0), resized)
        return Layout(resized, None, None, (0, 0), resized)


@dataclass(frozen=True)
class Layout:
    """The geometry of one frame size through the preprocessing.

    ``network`` is the (h, w) the model sees. ``canvas`` (None when nothing is padded) is the
    padded image the depth map covers, at the resolution the padding was added: the frame's own
    for ZoeDepth, the network input's for DPT; ``content`` (top, left, h, w) is the frame's part
    of that canvas. ``reflect`` is ZoeDepth's (rows, columns) of reflect padding of the frame;
    ``resized`` the size of the resized frame before DPT's zero padding.
    """

    network: tuple[int, int]
    canvas: tuple[int, int] | None
    content: tuple[int, int, int, int] | None
    reflect: tuple[int, int] = (0, 0)
    resized: tuple[int, int] | None = None


def preprocess(frames: np.ndarray, prep: Preprocessing, device: Any = "cpu") -> tuple[Any, Layout]:
    """(T, H, W, 3) uint8 RGB -> ((T, 3, h, w) float32 tensor on ``device``, its :class:`Layout`),
    as the checkpoint's slow transformers processor computes it (see the module docstring)."""
    import torch

    height, width = int(frames.shape[1]), int(frames.shape[2])
    layout = prep.layout(height, width)
    frames = np.ascontiguousarray(frames)
    if not frames.flags.writeable:  # torch.from_numpy wants a writeable array
        frames = frames.copy()
    x = torch.from_numpy(frames).to(device).permute(0, 3, 1, 2)
    mean = torch.tensor(prep.image_mean, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(prep.image_std, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)

    def rescaled(values: Any) -> Any:
        if prep.do_rescale:  # float64 product, then float32, as transformers' rescale
            return (values.to(torch.float64) * prep.rescale_factor).to(torch.float32)
        return values.to(torch.float32)

    if prep.family == "zoedepth":
        x = rescaled(x)
        if prep.do_pad:
            pad_h, pad_w = layout.reflect
            x = torch.nn.functional.pad(x, (pad_w, pad_w, pad_h, pad_h), mode="reflect")
        if prep.do_resize:
            mode = "bilinear" if prep.resample == BILINEAR else "bicubic"
            x = torch.nn.functional.interpolate(x, layout.network, mode=mode, align_corners=True)
    else:
        if prep.do_resize:
            x = pil_resize(x, layout.resized or layout.network, prep.resample)
        x = rescaled(x)
    if prep.do_normalize:
        x = (x - mean) / std
    if layout.canvas is not None and prep.family == "dpt":
        top, left, h, w = layout.content  # type: ignore[misc]
        net_h, net_w = layout.network
        x = torch.nn.functional.pad(x, (left, net_w - w - left, top, net_h - h - top), value=0.0)
    return x.contiguous(), layout


def depth_to_frame(depth: Any, layout: Layout, size: tuple[int, int]) -> Any:
    """(T, h, w) predicted depth -> (T, H, W) float32 on the frame: padding cut off (after a
    bilinear resize to the padded canvas), then bilinear, ``align_corners=False``."""
    import torch

    out = depth.float()
    if out.dim() == 4:
        out = out[:, 0]
    out = out[:, None]
    if layout.canvas is not None:
        if tuple(out.shape[2:]) != layout.canvas:
            out = torch.nn.functional.interpolate(out, layout.canvas, mode="bilinear", align_corners=False)
        top, left, h, w = layout.content  # type: ignore[misc]
        out = out[:, :, top : top + h, left : left + w]
    if tuple(out.shape[2:]) != tuple(size):
        out = torch.nn.functional.interpolate(out, size, mode="bilinear", align_corners=False)
    return out[:, 0]


# --- the depth kind, from config.json ---


def kind_from_config(config: Mapping[str, Any], where: Path | str = "config.json") -> DepthKind:
    """What a checkpoint's ``predicted_depth`` means, from its config.json: Depth Anything by its
    ``depth_estimation_type`` (relative -> relative disparity, metric -> metres; absent = relative,
    the transformers default), DPT (MiDaS-style inverse depth) relative disparity, ZoeDepth and
    GLPN metric. Any other model type is a ConfigError asking for ``kind=`` explicitly."""
    model_type = str(config.get("model_type", ""))
    if model_type == "depth_anything":
        kind = str(config.get("depth_estimation_type") or "relative")
        if kind == "relative":
            return DepthKind.RELATIVE_DISPARITY
        if kind == "metric":
            return DepthKind.METRIC
        raise ConfigError(
            f"teacher '{NAME}': {where}: depth_estimation_type={kind!r} is neither 'relative' nor 'metric'; "
            "pass kind=relative_disparity or kind=metric"
        )
    if model_type == "dpt":
        return DepthKind.RELATIVE_DISPARITY
    if model_type in ("zoedepth", "glpn"):
        return DepthKind.METRIC
    raise ConfigError(
        f"teacher '{NAME}': cannot tell what the depth of model type {model_type or '(none)'!r} in {where} means; "
        "pass kind=relative_disparity (inverse depth up to scale and shift) or kind=metric (metres)"
    )


class HfDepthTeacher(DepthTeacher):
    """Per-frame depth from any transformers depth-estimation checkpoint; ``_predict`` returns
    (T, H, W) float32 in the units of ``self.kind``."""

    name = NAME
    description = (
        "any transformers depth-estimation checkpoint (DPT, Depth Anything, ZoeDepth, GLPN), with its own preprocessing"
    )
    kind = DepthKind.RELATIVE_DISPARITY  # resolved per options from the checkpoint (resolve)
    options: ClassVar[Mapping[str, Option]] = {
        "model": Option(
            str, None, "local model dir or cached hub id", required=True,
            check=bool, check_text="a non-empty path or hub id",
        ),
        "kind": Option(
            str, "auto", "what the depth means: auto (from config.json), relative_disparity or metric", choices=KINDS
        ),
        "size": Option(int, 0, "target short side of the resize (pixels); 0 = the preprocessor config's", min=0),
        "batch": Option(int, 8, "frames per forward pass", min=1, affects_labels=False),
    }
    feature_strides: ClassVar[Mapping[str, float]] = {}

    @classmethod
    def resolve(cls, options: Mapping[str, Any]) -> DepthContract:
        """The declarations, with the depth kind for these options: ``kind`` when given, else from
        the model folder's config.json (:func:`kind_from_config`). Reads JSON only: imports neither
        torch nor transformers."""
        kind = options.get("kind") or "auto"
        if kind not in KINDS:
            raise ConfigError(f"teacher '{NAME}': option kind={kind!r} must be one of {', '.join(KINDS)}")
        if kind == "auto":
            model = options.get("model")
            if not model:
                raise ConfigError(f"teacher '{NAME}': option model=STR is required (local model dir or cached hub id)")
            path = resolve_model_dir(str(model), NAME) / "config.json"
            kind = kind_from_config(_read_json(path, "model config"), path)
        return dataclasses.replace(super().resolve(options), kind=DepthKind(kind))

    def __init__(self, device: str = "cpu", **options: Any) -> None:
        super().__init__(device, **options)  # the contract (kind) resolved by DepthTeacher
        self.batch = int(self.config["batch"])
        self.model_dir = resolve_model_dir(str(self.config["model"]), self.name)
        self.preprocessing = Preprocessing.from_folder(self.model_dir, int(self.config["size"]))
        from transformers import AutoModelForDepthEstimation

        self.model = load_pretrained(AutoModelForDepthEstimation, self.model_dir, self.name)
        self.model.to(device).eval()

    def _predict(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        from teachers.transfer import to_host

        (depth,) = to_host([self._predict_tensor(window)])
        return DepthPrediction(depth=np.ascontiguousarray(depth, dtype=np.float32), kind=self.kind)

    def _predict_on_device(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        """:meth:`_predict` with the depth left on the device (a tensor)."""
        return DepthPrediction(depth=self._predict_tensor(window), kind=self.kind)

    def _predict_tensor(self, window: WindowInput) -> Any:
        """Depth (T, H, W) float32 at the frame size, a device tensor."""
        import torch

        height, width = window.images.shape[1:3]
        on_cuda = torch.device(self.device).type == "cuda"
        depths: list[Any] = []
        for start in range(0, len(window.images), self.batch):
            with torch.inference_mode():
                pixels, layout = preprocess(window.images[start : start + self.batch], self.preprocessing, self.device)
                with torch.autocast("cuda", dtype=torch.float16, enabled=on_cuda):
                    predicted = self.model(pixel_values=pixels).predicted_depth
                depths.append(depth_to_frame(predicted, layout, (height, width)))
        return torch.cat(depths).float().contiguous()
