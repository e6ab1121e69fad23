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
from typing import Any, Callable, ContextManager, Iterator

import h5py
import numpy as np

from labelgen.atomic import (
    StorageError, fsync_dir, fsync_file, partial_path, signals_deferred, storage_errno, storage_message, track_partial,
    untrack_partial,
)
from labelgen.errors import ConfigError, ShardError
from labelgen.labels import HIST_BINS, QUANTILES, InstanceLabels, histograms
from labelgen.mot.boxes import Boxes
from labelgen.shard.layout import FEATURE_ENCODING_DTYPES, feature_scale_path
from schemas import CURRENT_VERSION, GENERIC_PROFILE
from teachers.base import DepthKind

log = logging.getLogger("labelgen")

# The HDF5 compressions a shard's depth and feature maps may use (both ship with h5py: no plugin
# needed), with their h5py dataset options. The one list of names: RunConfig and the CLI's
# --depth-compression / --feature-compression choices use COMPRESSIONS.
_COMPRESSION_KWARGS: dict[str, dict[str, Any]] = {
    "none": {},
    "gzip": {"compression": "gzip", "compression_opts": 1, "shuffle": True},
    "lzf": {"compression": "lzf", "shuffle": True},
}
COMPRESSIONS = tuple(_COMPRESSION_KWARGS)
# How feature maps are stored (schemas/shard_v2.md, "Feature encodings"): float32 keeps teacher maps
# exact (parity checks); float16 (the default) halves them; bfloat16 (float32's upper 16 bits,
# rounded to nearest even, in a uint16 dataset) keeps float32's range; int8 quarters them, with a
# float32 scale per (frame, channel) in ``<group>_scale/<name>`` beside the data.
FEATURE_DTYPES = tuple(FEATURE_ENCODING_DTYPES)
#: The HDF5 dtype each feature encoding is stored as (the validator's table).
FEATURE_STORAGE = {name: np.dtype(stored) for name, stored in FEATURE_ENCODING_DTYPES.items()}
INT8_MAX = 127  # symmetric int8: values -127..127 (-128 unused), value = q * scale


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


def _cat(parts: list[np.ndarray], dtype: Any, tail: tuple[int, ...] = ()) -> np.ndarray:
    return np.concatenate(parts).astype(dtype) if parts else np.zeros((0, *tail), dtype)


#: Options of every dataset the writer creates: HDF5's checksum of each chunk, checked on read.
CHECKSUM = {"fletcher32": True}


def _put(parent: h5py.Group | h5py.File, name: str, data: np.ndarray, dtype: Any = None) -> None:
    """A dataset written at once, chunked (HDF5 filters need chunks) and checksummed."""
    parent.create_dataset(name, data=data, dtype=dtype, chunks=True, **CHECKSUM)


def _strings(values: list[str]) -> tuple[np.ndarray, Any]:
    """Fixed-length UTF-8 strings: HDF5 filters (the checksum) refuse variable-length ones."""
    encoded = [v.encode("utf-8") for v in values]
    dtype = h5py.string_dtype("utf-8", max([len(b) for b in encoded] + [1]))
    return np.asarray(encoded, dtype=dtype), dtype


@contextlib.contextmanager
def _no_guard() -> Iterator[None]:
    yield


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


def _feature_dataset(parent: h5py.Group | h5py.File, key: str, num_frames: int, shape: tuple[int, ...],
                     compression: dict[str, Any], encoding: str) -> h5py.Dataset:
    """Feature dataset ``key`` (num_frames, *shape) of ``encoding``, one frame per chunk, with its
    ``encoding`` attribute; for int8 also its (num_frames, C) float32 scale dataset (one frame
    per chunk, named by the data's ``scale`` attribute, an absolute path)."""
    ds = parent.create_dataset(key, (num_frames, *shape), FEATURE_STORAGE[encoding], chunks=(1, *shape),
                               **compression, **CHECKSUM)
    ds.attrs["encoding"] = encoding
    if encoding == "int8":
        # <group>_scale/<name> beside the data's group: features/layer_2 -> features_scale/layer_2,
        # trainer/native/aligned/layer_2 -> trainer/native/aligned_scale/layer_2
        scale = parent.create_dataset(feature_scale_path(key), (num_frames, shape[0]), np.float32, chunks=(1, shape[0]),
                                      **CHECKSUM)
        ds.attrs["scale"] = scale.name
    return ds


def _write_feature(ds: h5py.Dataset, row: int, data: np.ndarray, encoding: str, where: str) -> None:
    """Frame ``row`` of feature dataset ``ds`` (and of its scales for int8)."""
    try:
        stored, scale = encode_feature(data, encoding)
    except ValueError as exc:
        raise ValueError(f"{where} of frame row {row}: {exc}") from None
    ds[row] = stored
    if scale is not None:
        ds.file[ds.attrs["scale"]][row] = scale


class TrainerInputWriter:
    """The ``trainer/<input>`` group of a deptr-mot shard (see schemas/shard_v2.md): per-clip
    targets, per-frame mask areas, and per-frame raw or loss-ready features at one trainer input."""

    def __init__(self, file: h5py.File, name: str, hw: tuple[int, int], num_frames: int, num_clips: int,
                 clip_length: int, depth_compression: dict[str, Any], feature_compression: dict[str, Any],
                 feature_dtype: str = "float16", *, guard: Callable[[], ContextManager[None]] = _no_guard) -> None:
        self.name = name
        self._guard = guard  # the owning ShardWriter's: storage failures abort the whole shard
        with self._guard():
            self._group = file.create_group(f"trainer/{name}")
            self._group.attrs["input_hw"] = np.asarray(hw, np.int64)
        self._num_frames, self._num_clips, self._clip_length = num_frames, num_clips, clip_length
        self._depth_compression, self._feature_compression = depth_compression, feature_compression
        if feature_dtype not in FEATURE_DTYPES:
            raise ValueError(f"unknown feature dtype {feature_dtype!r}; choose from {', '.join(FEATURE_DTYPES)}")
        self._feature_dtype = feature_dtype
        self._clip: list[np.ndarray] = []
        self._slot: list[np.ndarray] = []
        self._instance: list[np.ndarray] = []
        self._target: list[np.ndarray] = []
        self._mask_area: list[np.ndarray] = []
        self._datasets: dict[str, h5py.Dataset] = {}

    def add_targets(self, clip: int, slot: int, first_instance: int, targets: np.ndarray) -> None:
        """Targets (n,) float32 of the n boxes of the frame at ``slot`` of ``clip``, whose instance
        rows start at ``first_instance``. Call in (clip, slot) order."""
        n = targets.shape[0]
        self._clip.append(np.full(n, clip, np.int32))
        self._slot.append(np.full(n, slot, np.int32))
        self._instance.append(np.arange(first_instance, first_instance + n, dtype=np.int64))
        self._target.append(targets.astype(np.float32))

    def add_mask_area(self, row: int, area: np.ndarray) -> None:
        """Mask pixels (n,) of frame ``row``'s boxes at this input; call in row order."""
        if row != len(self._mask_area):
            raise ValueError(f"trainer input {self.name}: mask areas of row {row} after {len(self._mask_area)} rows")
        self._mask_area.append(area.astype(np.int32))

    def _dataset(self, key: str, shape: tuple[int, ...], chunk: tuple[int, ...], compression: dict[str, Any],
                 dtype: np.dtype) -> h5py.Dataset:
        ds = self._datasets.get(key)
        if ds is None:
            ds = self._datasets[key] = self._group.create_dataset(
                key, shape, dtype, chunks=chunk, **compression, **CHECKSUM
            )
        return ds

    def _feature(self, key: str, shape: tuple[int, ...]) -> h5py.Dataset:
        ds = self._datasets.get(key)
        if ds is None:
            ds = self._datasets[key] = _feature_dataset(
                self._group, key, self._num_frames, shape, self._feature_compression, self._feature_dtype
            )
        return ds

    def add_feature(self, row: int, name: str, data: np.ndarray, stride: float) -> None:
        """Raw teacher map (C, h, w) of frame ``row``, stored in the writer's feature dtype."""
        with self._guard():
            ds = self._feature(f"features/{name}", data.shape)
            ds.attrs["stride"] = float(stride)
            _write_feature(ds, row, data, self._feature_dtype, f"trainer/{self.name}/features/{name}")

    def add_aligned(self, row: int, name: str, data: np.ndarray, detector_stride: int, source_channels: int) -> None:
        """Loss-ready map (c, h, w) of frame ``row``: resampled to the detector map at ``detector_stride``."""
        with self._guard():
            ds = self._feature(f"aligned/{name}", data.shape)
            ds.attrs["detector_stride"] = int(detector_stride)
            ds.attrs["source_channels"] = int(source_channels)
            _write_feature(ds, row, data, self._feature_dtype, f"trainer/{self.name}/aligned/{name}")

    def add_clip_depth(self, clip: int, slot: int, depth: np.ndarray) -> None:
        """The depth ``y`` (H, W) of ``slot`` of ``clip`` at this input (``--save-depth``)."""
        shape = (self._num_clips, self._clip_length, *depth.shape)
        with self._guard():
            ds = self._dataset("depth", shape, (1, 1, *depth.shape), self._depth_compression, np.dtype(np.float16))
            ds[clip, slot] = depth.astype(np.float16)

    def finish(self) -> None:
        with self._guard():
            targets = self._group.create_group("targets")
            _put(targets, "clip", _cat(self._clip, np.int32))
            _put(targets, "slot", _cat(self._slot, np.int32))
            _put(targets, "instance", _cat(self._instance, np.int64))
            _put(targets, "depth", _cat(self._target, np.float32))
            _put(self._group, "mask_area", _cat(self._mask_area, np.int32))
            del targets

    def _release(self) -> None:
        """Drop every h5py object (before the file is closed after a failure)."""
        self._datasets = {}
        self._group = None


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
            _put(self._file, "clips/rows", self._clip_rows)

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
                    ds = _feature_dataset(
                        self._file, f"features/{name}", self.num_frames, data.shape, self._feature_compression,
                        self._feature_dtype,
                    )
                    ds.attrs["stride"] = float(stride)
                    self._feature_ds[name] = ds
                _write_feature(ds, index, data, self._feature_dtype, f"features/{name}")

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
        quantiles = _cat(c.quantiles, np.float32, (QUANTILES,))
        low, high = norm
        with self._guard():
            for name, data in (
                ("frame", _cat(c.frame, np.int32)),
                ("track_id", _cat(c.track_id, np.int32)),
                ("box", _cat(c.box, np.float32, (4,))),
                ("class", _cat(c.cls, np.int32)),
                ("visibility", _cat(c.visibility, np.float32)),
                ("depth", _cat(c.depth, np.float32)),
                ("depth_median", _cat(c.depth_median, np.float32)),
                ("mask_pixels", _cat(c.mask_pixels, np.int32)),
                ("depth_hist", histograms(quantiles, low, high, kind).reshape(-1, HIST_BINS)),
                ("flags", _cat(c.flags, np.uint8)),
            ):
                _put(self._file, f"instances/{name}", data)
            counts = np.asarray(self._counts, np.int64)
            _put(self._file, "frames/frame", np.asarray(self._frame_numbers, np.int32))
            _put(self._file, "frames/image", *_strings(self._images))
            _put(self._file, "frames/instance_start", np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64))
            _put(self._file, "frames/instance_count", counts)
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
