"""How feature maps are stored (schemas/shard_v2.md, "Feature encodings"): each encoding's HDF5
dtype, and the conversions: float32 keeps teacher maps exact (parity checks); float16 (the default)
halves them; bfloat16 (float32's upper 16 bits, rounded to nearest even, in a uint16 dataset)
keeps float32's range; int8 quarters them, with a float32 scale per (frame, channel) in
``<group>_scale/<name>`` beside the data; int8-token adds a float16 step per (frame, position) in
``<group>_step/<name>``, for a fixed error relative to each token (about a third of float16's
bytes with ``--feature-compression gzip``). Readers decode every one to float32
(:func:`decode_feature`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from labelgen.errors import ShardError
from labelgen.shard.hdf5 import H5_READ_ERRORS, file_name_of, read_dataset

# Feature encodings (schemas/shard_v2.md, "Feature encodings"): the HDF5 dtype of each.
FEATURE_ENCODING_DTYPES = {"float16": "float16", "float32": "float32", "bfloat16": "uint16", "int8": "int8",
                           "int8-token": "int8"}
#: The encoding names (the CLI's --feature-dtype choices).
FEATURE_DTYPES = tuple(FEATURE_ENCODING_DTYPES)
#: The HDF5 dtype each feature encoding is stored as.
FEATURE_STORAGE = {name: np.dtype(stored) for name, stored in FEATURE_ENCODING_DTYPES.items()}
INT8_MAX = 127  # symmetric int8: values -127..127 (-128 unused), value = q * scale
#: int8-token's step, relative to the token's RMS over its channel-normalised values: the error
#: per token is then about 0.8% of its norm (0.0275 / sqrt(12)), which moved the trainer's cosine
#: alignment loss by < 1e-3 relative down to a loss of 0.026 (benchmarks/bench_feature_bytes.py).
TOKEN_STEP = 0.0275
_FLOAT16_TINY = float(np.finfo(np.float16).tiny)  # smallest normal float16: a step never underflows


@dataclass(frozen=True)
class Side:
    """A dataset an encoding stores beside each map: ``attr`` names it on the map, at
    ``<group><suffix>/<name>``; ``over`` the map axes it has one value per: "channels" (F, c) or
    "positions" (F, h, w)."""

    attr: str
    suffix: str
    dtype: np.dtype
    over: str

    def shape(self, map_shape: tuple[int, ...]) -> tuple[int, ...]:
        """Its shape for a (F, c, h, w) map."""
        return (map_shape[0], map_shape[1]) if self.over == "channels" else (map_shape[0], *map_shape[2:])


_SCALE = Side("scale", "_scale", np.dtype(np.float32), "channels")
_STEP = Side("step", "_step", np.dtype(np.float16), "positions")
#: The side datasets of each encoding (those not listed have none), in decoding order.
ENCODING_SIDES: dict[str, tuple[Side, ...]] = {"int8": (_SCALE,), "int8-token": (_SCALE, _STEP)}
#: Every kind of side dataset.
SIDES = (_SCALE, _STEP)


def side_path(dataset: str, side: Side) -> str:
    """``<group><suffix>/<name>``: where the ``side`` values of feature dataset ``<group>/<name>`` live."""
    group, _, name = dataset.strip("/").rpartition("/")
    return f"{group}{side.suffix}/{name}"


def feature_scale_path(dataset: str) -> str:
    """``<group>_scale/<name>``: where the int8 scales of feature dataset ``<group>/<name>`` live."""
    return side_path(dataset, _SCALE)


def bfloat16_bits(data: np.ndarray) -> np.ndarray:
    """float32 values -> uint16 bfloat16 bit patterns: the upper 16 bits of each float32, rounded
    to nearest even (not truncated); NaN stays NaN (quiet, sign kept), values beyond bfloat16's
    largest finite number round to +-inf as IEEE rounding does."""
    bits = np.ascontiguousarray(data, dtype=np.float32).view(np.uint32)
    rounded = (bits + (np.uint32(0x7FFF) + ((bits >> np.uint32(16)) & np.uint32(1)))) >> np.uint32(16)
    out = rounded.astype(np.uint16)
    nan = np.isnan(data)
    if nan.any():
        out[nan] = ((bits[nan] >> np.uint32(16)) | np.uint32(0x0040)).astype(np.uint16)
    return out


def int8_quantise(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A (C, h, w) map -> int8 (C, h, w) and float32 scales (C,): symmetric per channel,
    ``scale = max|x| / 127`` over the channel (1 for an all-zero channel, stored as zeros),
    ``q = round(x / scale)`` (to nearest even), so ``|x - q * scale| <= scale / 2``.
    Non-finite values have no int8 code: a ValueError."""
    x = np.asarray(data, dtype=np.float32)
    if x.ndim < 1:
        raise ValueError(f"an int8 feature map needs a channel axis first, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{int(np.count_nonzero(~np.isfinite(x)))} non-finite values: int8 cannot store them "
                         "(use --feature-dtype float16, bfloat16 or float32)")
    peak = np.abs(x).reshape(x.shape[0], -1).max(axis=1) if x.size else np.zeros(x.shape[0], np.float32)
    scale = np.where(peak > 0, peak / np.float32(INT8_MAX), np.float32(1)).astype(np.float32)
    q = np.clip(np.rint(x / scale.reshape(-1, *([1] * (x.ndim - 1)))), -INT8_MAX, INT8_MAX).astype(np.int8)
    return q, scale


def int8_token_quantise(data: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A (C, h, w) map -> int8 (C, h, w), float32 channel scales (C,), float16 token steps (h, w).

    Each channel is divided by its RMS over the map (``scale``; 1 for an all-zero channel), so an
    outlier channel costs no other channel its precision; then each token (position) gets a step
    of :data:`TOKEN_STEP` times its RMS over the normalised channels, or more where a value would
    need more than 127 steps, so a high-norm token costs no other token its precision:
    ``value = q * scale[c] * step[y, x]``, error per token about ``TOKEN_STEP / sqrt(12)`` of its RMS.
    Non-finite values: a ValueError."""
    x = np.asarray(data, dtype=np.float32)
    if x.ndim != 3:
        raise ValueError(f"an int8-token feature map is (C, h, w), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{int(np.count_nonzero(~np.isfinite(x)))} non-finite values: int8-token cannot store them "
                         "(use --feature-dtype float16, bfloat16 or float32)")
    rms = np.sqrt(np.mean(np.square(x, dtype=np.float64), axis=(1, 2))).astype(np.float32)
    scale = np.where(rms > 0, rms, np.float32(1)).astype(np.float32)
    y = x / scale[:, None, None]
    token_rms = np.sqrt(np.mean(np.square(y, dtype=np.float64), axis=0)).astype(np.float32)
    peak = np.abs(y).max(axis=0) if y.size else np.zeros(y.shape[1:], np.float32)
    step = np.maximum(np.float32(TOKEN_STEP) * token_rms, peak / np.float32(INT8_MAX))
    # float16 as stored (rounded up, so no value needs more than 127 steps), never below its tiny
    step = np.where(step > 0, np.maximum(step, _FLOAT16_TINY), np.float32(1)).astype(np.float16)
    step = np.where(step.astype(np.float32) * INT8_MAX < peak, np.nextafter(step, np.float16(np.inf)), step)
    q = np.clip(np.rint(y / step.astype(np.float32)), -INT8_MAX, INT8_MAX).astype(np.int8)
    return q, scale, step


def encode_feature(data: np.ndarray, encoding: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A (C, h, w) map as stored under ``encoding`` (one of FEATURE_DTYPES): the data, and its
    side values by attribute (:data:`ENCODING_SIDES`: int8's (C,) float32 ``scale``, int8-token's
    ``scale`` and (h, w) float16 ``step``; none for the others). :func:`decode_feature` is the inverse."""
    if encoding == "bfloat16":
        return bfloat16_bits(data), {}
    if encoding == "int8":
        q, scale = int8_quantise(data)
        return q, {"scale": scale}
    if encoding == "int8-token":
        q, scale, step = int8_token_quantise(data)
        return q, {"scale": scale, "step": step}
    if encoding in FEATURE_STORAGE:
        return np.asarray(data).astype(FEATURE_STORAGE[encoding], copy=False), {}  # no copy when already stored type
    raise ValueError(f"unknown feature dtype {encoding!r}; choose from {', '.join(FEATURE_DTYPES)}")


def bfloat16_to_float32(bits: np.ndarray) -> np.ndarray:
    """uint16 bfloat16 bit patterns -> float32 (exact: bfloat16 is float32's upper half)."""
    return (np.asarray(bits, np.uint16).astype(np.uint32) << np.uint32(16)).view(np.float32)


def _encoding(ds: h5py.Dataset) -> str:
    """A feature dataset's encoding: its ``encoding`` attribute, else (shards written before the
    attribute existed) its dtype, which is then float16 or float32."""
    value = ds.attrs.get("encoding")
    if isinstance(value, bytes):
        value = value.decode()
    return str(value) if value is not None else str(ds.dtype)


def _frame_rows(selection: Any) -> tuple[Any, tuple[Any, ...]]:
    """A selection split into its frame-axis part and the rest."""
    parts = selection if isinstance(selection, tuple) else (selection,)
    return (parts[0], parts[1:]) if parts else (slice(None), ())


def decode_feature(h5: h5py.Group, name: str, selection: Any = ()) -> np.ndarray:
    """Feature map dataset ``name`` under ``h5`` (e.g. ``features/layer_2`` of the file, or
    ``aligned/layer_2`` of a ``trainer/<input>`` group) at ``selection``, decoded to float32
    whatever its encoding (schemas/shard_v2.md, "Feature encodings"): float16 and float32 as
    stored, bfloat16 (uint16 bits) shifted into float32's upper half, int8 times its per-frame
    per-channel scale (the dataset named by its ``scale`` attribute), int8-token times its scale
    and then its per-position step (``step``), in float32. ``selection`` indexes the
    (F, C, h, w) dataset; its first part picks frames (an int, a slice or a list of rows).
    Every reader of feature maps (``Shard.features``, ``TrainerTargets.feature``, the training
    Datasets) goes through here; failures are ShardErrors naming the file and the dataset."""
    full = f"{h5.name.rstrip('/')}/{name}".lstrip("/")
    try:
        ds = h5[name]
        encoding = _encoding(ds) if isinstance(ds, h5py.Dataset) else None
    except KeyError:
        raise ShardError(f"{file_name_of(h5)}: no dataset {full}") from None
    except (*H5_READ_ERRORS, UnicodeDecodeError) as exc:
        raise ShardError(f"{file_name_of(h5)}: cannot read the attributes of {full}: {exc}") from None
    if encoding in ("float16", "float32"):
        return np.asarray(read_dataset(h5, name, selection), dtype=np.float32)
    if encoding == "bfloat16":
        return bfloat16_to_float32(read_dataset(h5, name, selection))
    if encoding not in ENCODING_SIDES:
        raise ShardError(f"{file_name_of(h5)}: {full} has an unknown feature encoding {encoding!r} (dtype {ds.dtype})")
    rows, rest = _frame_rows(selection)
    out = read_dataset(h5, name, rows).astype(np.float32)
    for side in ENCODING_SIDES[encoding]:
        values = _side_values(h5, ds, full, side, rows, out.shape)
        out *= values[..., None, None] if side.over == "channels" else np.expand_dims(values, -3)
    if rest:
        out = out[rest] if np.ndim(rows) == 0 and not isinstance(rows, slice) else out[(slice(None), *rest)]
    return out


def _side_values(h5: h5py.Group, ds: h5py.Dataset, full: str, side: Side, rows: Any, shape: tuple[int, ...]) -> np.ndarray:
    """The float32 ``side`` values (scales or steps) of map ``full`` at ``rows``, checked: their
    shape matches the map's ``shape`` as read, and they are finite and > 0."""
    try:
        path = ds.attrs[side.attr]
        path = path.decode() if isinstance(path, bytes) else str(path)
    except (KeyError, *H5_READ_ERRORS, UnicodeDecodeError):
        raise ShardError(f"{file_name_of(h5)}: {_encoding(ds)} feature {full} has no readable {side.attr} attribute") from None
    values = np.asarray(read_dataset(h5.file, path, rows), dtype=np.float32)
    where = f"{file_name_of(h5)}: {path.lstrip('/')} (the {side.attr}s of {full})"
    want = shape[:-2] if side.over == "channels" else (*shape[:-3], *shape[-2:])
    if values.shape != want:
        raise ShardError(f"{where} has shape {values.shape} where the map's frames and {side.over} are {want}")
    if not np.all(np.isfinite(values) & (values > 0)):
        raise ShardError(f"{where} must be finite and > 0, got {values[~(np.isfinite(values) & (values > 0))][:3].tolist()}")
    return values
