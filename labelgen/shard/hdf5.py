"""Opening an existing HDF5 file, the one way: errors name the file."""

from __future__ import annotations

from pathlib import Path

import h5py

from labelgen.errors import ShardError


def open_hdf5(path: str | Path, mode: str = "r") -> h5py.File:
    """``h5py.File(path, mode)``, or a :class:`ShardError` naming ``path`` ("<path>: cannot open
    as HDF5: <why>") when it is missing, a folder, not HDF5 or truncated. Every place that opens
    an existing shard goes through here (the reader, ``validate``, the pipeline's up-to-date check);
    the writer creates its files itself."""
    try:
        return h5py.File(path, mode)
    except OSError as exc:  # FileNotFoundError, IsADirectoryError, not HDF5, truncated
        raise ShardError(f"{path}: cannot open as HDF5: {exc}") from None
