"""How a shard's datasets are created: the compressions its maps may use, the checksum every dataset
carries, the feature datasets of each encoding (:mod:`labelgen.shard.encoding`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from labelgen.errors import ConfigError
from labelgen.shard.encoding import ENCODING_SIDES, FEATURE_DTYPES, FEATURE_STORAGE, encode_feature, side_path

# The HDF5 compressions a shard's depth and feature maps may use (both ship with h5py: no plugin
# needed), with their h5py dataset options. The one list of names: RunConfig and the CLI's
# --depth-compression / --feature-compression choices use COMPRESSIONS.
_COMPRESSION_KWARGS: dict[str, dict[str, Any]] = {
    "none": {},
    "gzip": {"compression": "gzip", "compression_opts": 1, "shuffle": True},
    "lzf": {"compression": "lzf", "shuffle": True},
}
COMPRESSIONS = tuple(_COMPRESSION_KWARGS)


@dataclass(frozen=True)
class Storage:
    """How a shard stores its maps: HDF5 compression of depth maps and of feature maps (one of
    :data:`COMPRESSIONS`), and the feature encoding (one of :data:`FEATURE_DTYPES`)."""

    depth_compression: str = "gzip"
    feature_compression: str = "none"
    feature_dtype: str = "float16"

    def __post_init__(self) -> None:
        for value in (self.depth_compression, self.feature_compression):
            if value not in COMPRESSIONS:
                raise ConfigError(f"unknown compression {value!r}; choose from {', '.join(COMPRESSIONS)}")
        if self.feature_dtype not in FEATURE_DTYPES:
            raise ConfigError(f"unknown feature dtype {self.feature_dtype!r}; choose from {', '.join(FEATURE_DTYPES)}")


def compression_kwargs(name: str) -> dict[str, Any]:
    """h5py dataset options for a compression name (one of :data:`COMPRESSIONS`)."""
    if name in _COMPRESSION_KWARGS:
        return dict(_COMPRESSION_KWARGS[name])
    raise ValueError(f"unknown compression {name!r}; choose from {', '.join(COMPRESSIONS)}")


#: Options of every dataset the writer creates: HDF5's checksum of each chunk, checked on read.
CHECKSUM = {"fletcher32": True}


def put(parent: h5py.Group | h5py.File, name: str, data: np.ndarray, dtype: Any = None) -> None:
    """A dataset written at once, chunked (HDF5 filters need chunks) and checksummed."""
    parent.create_dataset(name, data=data, dtype=dtype, chunks=True, **CHECKSUM)


def strings(values: list[str]) -> tuple[np.ndarray, Any]:
    """Fixed-length UTF-8 strings: HDF5 filters (the checksum) refuse variable-length ones."""
    encoded = [v.encode("utf-8") for v in values]
    dtype = h5py.string_dtype("utf-8", max([len(b) for b in encoded] + [1]))
    return np.asarray(encoded, dtype=dtype), dtype


def feature_dataset(parent: h5py.Group | h5py.File, key: str, num_frames: int, shape: tuple[int, ...],
                     compression: dict[str, Any], encoding: str) -> h5py.Dataset:
    """Feature dataset ``key`` (num_frames, *shape) of ``encoding``, one frame per chunk, with its
    ``encoding`` attribute, and the side datasets the encoding needs (int8: the (num_frames, C)
    float32 scales; int8-token: those and the (num_frames, h, w) float16 steps), one frame per
    chunk, each named by an attribute of the data (an absolute path)."""
    ds = parent.create_dataset(key, (num_frames, *shape), FEATURE_STORAGE[encoding], chunks=(1, *shape),
                               **compression, **CHECKSUM)
    ds.attrs["encoding"] = encoding
    for side in ENCODING_SIDES.get(encoding, ()):
        # <group><suffix>/<name> beside the data's group: features/layer_2 -> features_scale/layer_2,
        # trainer/native/aligned/layer_2 -> trainer/native/aligned_step/layer_2
        rows = side.shape((num_frames, *shape))
        values = parent.create_dataset(side_path(key, side), rows, side.dtype, chunks=(1, *rows[1:]),
                                       **compression, **CHECKSUM)
        ds.attrs[side.attr] = values.name
    return ds


def write_feature(ds: h5py.Dataset, row: int, data: np.ndarray, encoding: str, where: str) -> None:
    """Frame ``row`` of feature dataset ``ds`` (and of its side datasets)."""
    try:
        stored, sides = encode_feature(data, encoding)
    except ValueError as exc:
        raise ValueError(f"{where} of frame row {row}: {exc}") from None
    ds[row] = stored
    for attr, values in sides.items():
        ds.file[ds.attrs[attr]][row] = values
