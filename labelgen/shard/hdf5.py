"""Opening an existing HDF5 file and reading its datasets, the one way: errors name the file."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from labelgen.errors import ShardError

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _why(path: Path, exc: OSError) -> str:
    """A one-line reason for an HDF5 open failure, without HDF5's multi-line internals."""
    if not path.exists():
        return "no such file"
    if path.is_dir():
        return "is a folder, not a shard file"
    try:
        with open(path, "rb") as handle:
            head = handle.read(8)
    except OSError as err:
        return f"cannot read it: {err.strerror or err}"
    if not head:
        return "empty file (0 bytes)"
    if head != HDF5_SIGNATURE:
        return "not an HDF5 file (no HDF5 signature at its start)"
    detail = re.sub(r"\s+", " ", str(exc)).strip()
    detail = re.sub(r"\(file read failed: .*\)", "", detail).strip()
    return f"corrupt or truncated HDF5 file ({detail[:160]})"


def open_hdf5(path: str | Path, mode: str = "r") -> h5py.File:
    """``h5py.File(path, mode)``, or a :class:`ShardError` naming ``path`` ("<path>: cannot open
    as HDF5: <why>", one line) when it is missing, a folder, not HDF5 or truncated. Every place
    that opens an existing shard goes through here (the reader, ``validate``, the pipeline's
    up-to-date check); the writer creates its files itself."""
    try:
        return h5py.File(path, mode)
    except OSError as exc:  # FileNotFoundError, IsADirectoryError, not HDF5, truncated
        raise ShardError(f"{path}: cannot open as HDF5: {_why(Path(os.fspath(path)), exc)}") from None


# h5py's errors for an object or chunk it cannot read (see labelgen.shard.layout.READ_ERRORS)
H5_READ_ERRORS = (OSError, RuntimeError)


def file_name_of(h5: h5py.Group) -> str:
    try:
        return h5.file.filename
    except (ValueError, RuntimeError):  # a closed file
        return "<closed shard>"


def read_dataset(h5: h5py.Group, name: str, selection: Any = ()) -> np.ndarray:
    """``h5[name][selection]`` (strings decoded), any HDF5 failure a ShardError naming the file
    and the dataset: a checksum mismatch, a corrupt gzip chunk, a truncated file."""
    full = f"{h5.name.rstrip('/')}/{name}".lstrip("/")
    try:
        ds = h5[name]
    except KeyError:
        raise ShardError(f"{file_name_of(h5)}: no dataset {full}") from None
    except H5_READ_ERRORS as exc:
        raise ShardError(f"{file_name_of(h5)}: cannot open dataset {full}: {exc}") from None
    if not isinstance(ds, h5py.Dataset):
        raise ShardError(f"{file_name_of(h5)}: {full} is a group, not a dataset")
    try:
        return ds.asstr()[selection] if h5py.check_string_dtype(ds.dtype) else ds[selection]
    except H5_READ_ERRORS as exc:
        raise ShardError(f"{file_name_of(h5)}: cannot read {full}: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ShardError(f"{file_name_of(h5)}: cannot read {full}: {exc}") from None
