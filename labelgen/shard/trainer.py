"""The ``trainer/<input>`` group of a shard with training clips (the deptr-mot profile's part of the
layout, schemas/shard_v2.md): per-clip targets, per-frame mask areas, raw or loss-ready features."""

from __future__ import annotations

import contextlib
from typing import Any, Callable, ContextManager, Iterator

import h5py
import numpy as np

from labelgen.shard.encoding import FEATURE_DTYPES
from labelgen.shard.storage import CHECKSUM, feature_dataset, put, write_feature


def cat(parts: list[np.ndarray], dtype: Any, tail: tuple[int, ...] = ()) -> np.ndarray:
    """The parts concatenated in ``dtype``, or an empty (0, *tail) array."""
    return np.concatenate(parts).astype(dtype) if parts else np.zeros((0, *tail), dtype)


@contextlib.contextmanager
def no_guard() -> Iterator[None]:
    yield


class TrainerInputWriter:
    """The ``trainer/<input>`` group of a deptr-mot shard (see schemas/shard_v2.md): per-clip
    targets, per-frame mask areas, and per-frame raw or loss-ready features at one trainer input."""

    def __init__(self, file: h5py.File, name: str, hw: tuple[int, int], num_frames: int, num_clips: int,
                 clip_length: int, depth_compression: dict[str, Any], feature_compression: dict[str, Any],
                 feature_dtype: str = "float16", *, guard: Callable[[], ContextManager[None]] = no_guard) -> None:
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
            ds = self._datasets[key] = feature_dataset(
                self._group, key, self._num_frames, shape, self._feature_compression, self._feature_dtype
            )
        return ds

    def add_feature(self, row: int, name: str, data: np.ndarray, stride: float) -> None:
        """Raw teacher map (C, h, w) of frame ``row``, stored in the writer's feature dtype."""
        with self._guard():
            ds = self._feature(f"features/{name}", data.shape)
            ds.attrs["stride"] = float(stride)
            write_feature(ds, row, data, self._feature_dtype, f"trainer/{self.name}/features/{name}")

    def add_aligned(self, row: int, name: str, data: np.ndarray, detector_stride: int, source_channels: int) -> None:
        """Loss-ready map (c, h, w) of frame ``row``: resampled to the detector map at ``detector_stride``."""
        with self._guard():
            ds = self._feature(f"aligned/{name}", data.shape)
            ds.attrs["detector_stride"] = int(detector_stride)
            ds.attrs["source_channels"] = int(source_channels)
            write_feature(ds, row, data, self._feature_dtype, f"trainer/{self.name}/aligned/{name}")

    def add_clip_depth(self, clip: int, slot: int, depth: np.ndarray) -> None:
        """The depth ``y`` (H, W) of ``slot`` of ``clip`` at this input (``--save-depth``)."""
        shape = (self._num_clips, self._clip_length, *depth.shape)
        with self._guard():
            ds = self._dataset("depth", shape, (1, 1, *depth.shape), self._depth_compression, np.dtype(np.float16))
            ds[clip, slot] = depth.astype(np.float16)

    def finish(self) -> None:
        with self._guard():
            targets = self._group.create_group("targets")
            put(targets, "clip", cat(self._clip, np.int32))
            put(targets, "slot", cat(self._slot, np.int32))
            put(targets, "instance", cat(self._instance, np.int64))
            put(targets, "depth", cat(self._target, np.float32))
            put(self._group, "mask_area", cat(self._mask_area, np.int32))
            del targets

    def _release(self) -> None:
        """Drop every h5py object (before the file is closed after a failure)."""
        self._datasets = {}
        self._group = None
