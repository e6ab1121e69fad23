"""How feature maps are stored (schemas/shard_v2.md, "Feature encodings"): each encoding's HDF5
dtype, and the conversions: float32 keeps teacher maps exact (parity checks); float16 (the default)
halves them; bfloat16 (float32's upper 16 bits, rounded to nearest even, in a uint16 dataset)
keeps float32's range; int8 quarters them, with a float32 scale per (frame, channel) in
``<group>_scale/<name>`` beside the data. Readers decode every one to float32
(:func:`labelgen.shard.reader.decode_feature`)."""

from __future__ import annotations

from typing import Any

import h5py
import numpy as np

from labelgen.errors import ShardError
from labelgen.shard.hdf5 import H5_READ_ERRORS, file_name_of, read_dataset

# Feature encodings (schemas/shard_v2.md, "Feature encodings"): the HDF5 dtype of each.
FEATURE_ENCODING_DTYPES = {"float16": "float16", "float32": "float32", "bfloat16": "uint16", "int8": "int8"}
#: The encoding names (the CLI's --feature-dtype choices).
FEATURE_DTYPES = tuple(FEATURE_ENCODING_DTYPES)
#: The HDF5 dtype each feature encoding is stored as.
FEATURE_STORAGE = {name: np.dtype(stored) for name, stored in FEATURE_ENCODING_DTYPES.items()}
INT8_MAX = 127  # symmetric int8: values -127..127 (-128 unused), value = q * scale


def feature_scale_path(dataset: str) -> str:
    """``<group>_scale/<name>``: where the int8 scales of feature dataset ``<group>/<name>`` live."""
    group, _, name = dataset.strip("/").rpartition("/")
    return f"{group}_scale/{name}"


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


def encode_feature(data: np.ndarray, encoding: str) -> tuple[np.ndarray, np.ndarray | None]:
    """A (C, h, w) map as stored under ``encoding`` (one of FEATURE_DTYPES): the data, and the
    (C,) float32 scales for int8 (None otherwise). :func:`labelgen.shard.reader.decode_feature`
    is the inverse."""
    if encoding == "bfloat16":
        return bfloat16_bits(data), None
    if encoding == "int8":
        return int8_quantise(data)
    if encoding in FEATURE_STORAGE:
        return np.asarray(data).astype(FEATURE_STORAGE[encoding], copy=False), None  # no copy when already stored type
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
    per-channel scale (the dataset named by its ``scale`` attribute). ``selection`` indexes the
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
    if encoding != "int8":
        raise ShardError(f"{file_name_of(h5)}: {full} has an unknown feature encoding {encoding!r} (dtype {ds.dtype})")
    rows, rest = _frame_rows(selection)
    try:
        scale_name = ds.attrs["scale"]
        scale_name = scale_name.decode() if isinstance(scale_name, bytes) else str(scale_name)
    except (KeyError, *H5_READ_ERRORS, UnicodeDecodeError):
        raise ShardError(f"{file_name_of(h5)}: int8 feature {full} has no readable scale attribute") from None
    data = read_dataset(h5, name, rows)
    scale = np.asarray(read_dataset(h5.file, scale_name, rows), dtype=np.float32)
    where = f"{file_name_of(h5)}: {scale_name.lstrip('/')} (the scales of {full})"
    if scale.shape != data.shape[:-2]:
        raise ShardError(f"{where} has shape {scale.shape} where the map's frames and channels are {data.shape[:-2]}")
    if not np.all(np.isfinite(scale) & (scale > 0)):
        raise ShardError(f"{where} must be finite and > 0, got {scale[~(np.isfinite(scale) & (scale > 0))][:3].tolist()}")
    out = data.astype(np.float32) * scale[..., None, None]
    if rest:
        out = out[rest] if np.ndim(rows) == 0 and not isinstance(rows, slice) else out[(slice(None), *rest)]
    return out
