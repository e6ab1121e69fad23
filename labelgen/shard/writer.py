"""Writing one shard: frames stream in, the file appears under its final name only when complete.

The shard is written to ``.<name>.h5.<pid>.partial`` in the output directory, fsynced, and renamed
(atomically, same filesystem) after the last frame, then the folder is fsynced; any error or
interrupt deletes the partial file.

Every dataset is chunked and carries HDF5's fletcher32 checksum filter (built into HDF5, no
plugin), so a flipped byte on disk is an ``OSError`` when its chunk is read, never a wrong label.

A full disk, a quota or a file-size limit (ENOSPC, EDQUOT, EFBIG) is a
:class:`labelgen.atomic.StorageError` naming the shard, raised after the partial file is
closed and deleted. The writer's file has no raw-data chunk cache (every write is a whole
chunk anyway): with one, HDF5 defers chunk writes, and freeing a dataset whose deferred write
failed crashes the process.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

from labelgen.atomic import (
    StorageError, fsync_dir, fsync_file, partial_path, signals_deferred, storage_errno, storage_message, track_partial,
    untrack_partial,
)
from labelgen.errors import ShardError
from labelgen.labels import HIST_BINS, QUANTILES, InstanceLabels, histograms
from labelgen.mot.boxes import Boxes
from labelgen.shard.encoding import FEATURE_DTYPES
from labelgen.shard.storage import CHECKSUM, compression_kwargs, feature_dataset, put, strings, write_feature
from labelgen.shard.trainer import TrainerInputWriter, cat
from schemas import CURRENT_VERSION, GENERIC_PROFILE
from teachers.base import DepthKind

log = logging.getLogger("labelgen")

@dataclass
class _Columns:
    frame: list[np.ndarray] = field(default_factory=list)
    track_id: list[np.ndarray] = field(default_factory=list)
    box: list[np.ndarray] = field(default_factory=list)
    cls: list[np.ndarray] = field(default_factory=list)
    visibility: list[np.ndarray] = field(default_factory=list)
    depth: list[np.ndarray] = field(default_factory=list)
    depth_median: list[np.ndarray] = field(default_factory=list)
    mask_pixels: list[np.ndarray] = field(default_factory=list)
    quantiles: list[np.ndarray] = field(default_factory=list)
    flags: list[np.ndarray] = field(default_factory=list)


class ShardWriter:
    """Streams the frames of one sequence into ``path`` (see schemas/shard_v2.md).

    Call :meth:`add_frame` once per frame in order, then :meth:`finish`; use as a context
    manager so that an exception (or an interrupt) removes the partial file. A full disk or a
    size limit raises :class:`labelgen.atomic.StorageError` with the partial file already gone.
    """

    def __init__(
        self, path: Path, num_frames: int, depth_compression: str = "gzip", feature_compression: str = "none",
        feature_dtype: str = "float16",
    ) -> None:
        self.path = Path(path)
        self.partial_path = partial_path(self.path)
        self.num_frames = num_frames
        # Measured (benchmarks/): gzip shrinks float16 depth maps ~40x, but float16 features only
        # ~15% while reading them ~10x slower, and the trainer reads features every step.
        self._depth_compression = compression_kwargs(depth_compression)
        self._feature_compression = compression_kwargs(feature_compression)
        if feature_dtype not in FEATURE_DTYPES:
            raise ValueError(f"unknown feature dtype {feature_dtype!r}; choose from {', '.join(FEATURE_DTYPES)}")
        self._feature_dtype = feature_dtype
        self._file: h5py.File | None = None
        self._inode: tuple[int, int] | None = None
        track_partial(self.partial_path)  # removed on the way out of a stop signal, wherever it lands
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # No raw-data chunk cache: see the module docstring (a failed deferred write crashes).
            # libver v110: chunk indexes of the small fixed-size datasets are compact (a labels-only
            # shard is ~1.0 kB per frame instead of ~1.7) and file metadata is checksummed too;
            # readable by HDF5 >= 1.10 (2017), which every h5py 3 wheel bundles.
            self._file = h5py.File(self.partial_path, "w", rdcc_nbytes=0, libver=("v110", "latest"))
            st = os.stat(self.partial_path)
            self._inode = (st.st_dev, st.st_ino)
        except OSError as exc:
            self._close_quietly()
            self._unlink_partial()
            code = storage_errno(exc)
            if code is not None:
                raise StorageError(code, self.path, storage_message(code, self.path, "cannot create the shard")) from None
            raise ShardError(f"{self.partial_path}: cannot create the shard file: {exc}") from None
        except BaseException:  # e.g. a stop signal while HDF5 creates the file
            self._close_quietly()
            self._unlink_partial()
            raise
        self._cols = _Columns()
        self._frame_numbers: list[int] = []
        self._images: list[str] = []
        self._counts: list[int] = []
        self._depth_ds: h5py.Dataset | None = None
        self._feature_ds: dict[str, h5py.Dataset] = {}
        self._clip_rows: np.ndarray | None = None
        self._trainer: list[TrainerInputWriter] = []

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None or self._is_open():
            self.abort()

    def _is_open(self) -> bool:
        try:
            return self._file is not None and bool(self._file.id.valid)
        except Exception:  # noqa: BLE001 - a broken file id: treat as open, abort() copes
            return True

    def abort(self) -> None:
        """Close and delete the partial file (nothing appears under the final name). Never
        raises: it runs while another error is on its way out, after HDF5 may have failed."""
        with signals_deferred():
            self._release()
            self._close_quietly()
            self._unlink_partial()

    def _release(self) -> None:
        """Drop every h5py dataset and group this writer holds, so that none is freed after
        the file is closed (or after a failed close)."""
        self._depth_ds = None
        self._feature_ds = {}
        for trainer in self._trainer:
            trainer._release()

    def _close_quietly(self) -> None:
        """Close the file whatever state HDF5 is in. A close that cannot flush (the storage is
        full) may fail, and HDF5 then keeps the file open; a second try usually succeeds. If it
        still holds it, its descriptor is pointed at a scratch file in memory, so that the last
        writes go nowhere, the close can finish and the disk space of the deleted file comes back."""
        file = self._file
        if file is None:
            return
        for _ in range(2):
            try:
                if not file.id.valid:
                    return
                file.close()
            except Exception as exc:  # noqa: BLE001 - HDF5 raises OSError, RuntimeError, ValueError
                log.debug("closing %s after a failure: %s", self.partial_path, exc)
        try:
            still_open = bool(file.id.valid)
        except Exception:  # noqa: BLE001
            still_open = False
        if still_open and self._divert_to_scratch(file):
            try:
                file.close()
            except Exception as exc:  # noqa: BLE001
                log.debug("closing %s on a scratch file: %s", self.partial_path, exc)

    def _divert_to_scratch(self, file: h5py.File) -> bool:
        try:
            if file.driver != "sec2" or self._inode is None:
                return False
            fd = int(file.id.get_vfd_handle())
            st = os.fstat(fd)
            if (st.st_dev, st.st_ino) != self._inode:  # not our file's descriptor any more
                return False
            # An anonymous in-memory file takes HDF5's last writes and its final truncate (both
            # small: metadata; the truncate is sparse); /dev/null, where there is none, takes
            # the writes but not the truncate, so HDF5 then keeps its (empty) handle.
            sink = os.memfd_create("labelgen-discarded-shard") if hasattr(os, "memfd_create") else os.open(os.devnull, os.O_RDWR)
            try:
                os.dup2(sink, fd)
            finally:
                os.close(sink)
        except Exception as exc:  # noqa: BLE001
            log.debug("cannot release %s: %s", self.partial_path, exc)
            return False
        return True

    def _unlink_partial(self) -> None:
        try:
            self.partial_path.unlink(missing_ok=True)
        except OSError as exc:
            log.warning("cannot remove the temp file %s: %s", self.partial_path, exc)
        else:
            untrack_partial(self.partial_path)

    @contextlib.contextmanager
    def _guard(self) -> Iterator[None]:
        """Turn a full disk or a size limit into one StorageError, after removing the partial file
        (other shards would fail the same way: the caller should stop, not go on)."""
        try:
            yield
        except (OSError, RuntimeError) as exc:
            code = storage_errno(exc)
            if code is None or isinstance(exc, StorageError):
                raise
            message = storage_message(code, self.path, "cannot write the shard")
            self.abort()
            raise StorageError(code, self.path, message + "; its temp file was removed") from None

    def set_clips(self, rows: np.ndarray) -> None:
        """The deptr-mot clip table: (C, L) int32 frame rows of every clip (clip number = row)."""
        self._clip_rows = np.asarray(rows, np.int32)
        with self._guard():
            put(self._file, "clips/rows", self._clip_rows)

    def trainer_input(self, name: str, hw: tuple[int, int]) -> TrainerInputWriter:
        """A writer for the ``trainer/<name>`` group (after :meth:`set_clips`)."""
        if self._clip_rows is None:
            raise ValueError("set_clips before trainer_input")
        writer = TrainerInputWriter(
            self._file, name, hw, self.num_frames, *self._clip_rows.shape, self._depth_compression,
            self._feature_compression, self._feature_dtype, guard=self._guard,
        )
        self._trainer.append(writer)
        return writer

    def add_frame(
        self,
        frame: int,
        image: str,
        boxes: Boxes,
        labels: InstanceLabels,
        depth: np.ndarray | None = None,
        features: dict[str, tuple[np.ndarray, float]] | None = None,
    ) -> None:
        """One frame: its boxes and labels (same N), and optionally depth (h, w) and features
        ``name -> ((C, h, w), stride)``."""
        index = len(self._frame_numbers)
        if index >= self.num_frames:
            raise ValueError(f"shard for {self.num_frames} frames got a frame more")
        n = len(boxes)
        if labels.depth.shape[0] != n:
            raise ValueError(f"frame {frame}: {n} boxes but {labels.depth.shape[0]} labels")
        c = self._cols
        c.frame.append(np.full(n, frame, np.int32))
        c.track_id.append(boxes.track_id)
        c.box.append(boxes.xywh)
        c.cls.append(boxes.cls)
        c.visibility.append(boxes.visibility)
        c.depth.append(labels.depth)
        c.depth_median.append(labels.depth_median)
        c.mask_pixels.append(labels.mask_pixels)
        c.quantiles.append(labels.quantiles)
        c.flags.append(labels.flags)
        self._frame_numbers.append(int(frame))
        self._images.append(image)
        self._counts.append(n)
        with self._guard():
            if depth is not None:
                if self._depth_ds is None:
                    self._depth_ds = self._file.create_dataset(
                        "depth", (self.num_frames, *depth.shape), np.float16, chunks=(1, *depth.shape),
                        **self._depth_compression, **CHECKSUM,
                    )
                self._depth_ds[index] = depth.astype(np.float16)
            for name, (data, stride) in (features or {}).items():
                ds = self._feature_ds.get(name)
                if ds is None:
                    ds = feature_dataset(
                        self._file, f"features/{name}", self.num_frames, data.shape, self._feature_compression,
                        self._feature_dtype,
                    )
                    ds.attrs["stride"] = float(stride)
                    self._feature_ds[name] = ds
                write_feature(ds, index, data, self._feature_dtype, f"features/{name}")

    def finish(
        self,
        attrs: dict[str, Any],
        kind: DepthKind,
        norm: tuple[float, float],
    ) -> Path:
        """Write the instance table and root attributes, close, fsync, and rename into place."""
        if len(self._frame_numbers) != self.num_frames:
            raise ValueError(f"shard expects {self.num_frames} frames, got {len(self._frame_numbers)}")
        c = self._cols
        quantiles = cat(c.quantiles, np.float32, (QUANTILES,))
        low, high = norm
        with self._guard():
            for name, data in (
                ("frame", cat(c.frame, np.int32)),
                ("track_id", cat(c.track_id, np.int32)),
                ("box", cat(c.box, np.float32, (4,))),
                ("class", cat(c.cls, np.int32)),
                ("visibility", cat(c.visibility, np.float32)),
                ("depth", cat(c.depth, np.float32)),
                ("depth_median", cat(c.depth_median, np.float32)),
                ("mask_pixels", cat(c.mask_pixels, np.int32)),
                ("depth_hist", histograms(quantiles, low, high, kind).reshape(-1, HIST_BINS)),
                ("flags", cat(c.flags, np.uint8)),
            ):
                put(self._file, f"instances/{name}", data)
            counts = np.asarray(self._counts, np.int64)
            put(self._file, "frames/frame", np.asarray(self._frame_numbers, np.int32))
            put(self._file, "frames/image", *strings(self._images))
            put(self._file, "frames/instance_start", np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64))
            put(self._file, "frames/instance_count", counts)
            for trainer in self._trainer:
                trainer.finish()
            root = self._file.attrs
            root["schema_version"] = CURRENT_VERSION
            root["profile"] = GENERIC_PROFILE  # the profile's own name comes with attrs
            root["depth_kind"] = kind.value
            root["depth_norm_low"] = float(low)
            root["depth_norm_high"] = float(high)
            for key, value in attrs.items():
                root[key] = json.dumps(value, sort_keys=True) if isinstance(value, (dict, list)) else value
            del root
            self._release()
            self._file.close()
            fsync_file(self.partial_path)  # the data is on disk before the name says it is complete
            os.replace(self.partial_path, self.path)
            untrack_partial(self.partial_path)
        fsync_dir(self.path.parent)
        return self.path
