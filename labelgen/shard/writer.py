"""Writing one shard: frames stream in, the file appears under its final name only when complete.

The shard is written to ``.<name>.h5.<pid>.partial`` in the output directory and renamed
(atomically, same filesystem) after the last frame; any error deletes the partial file.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from labelgen.atomic import partial_path
from labelgen.errors import ShardError
from labelgen.labels import HIST_BINS, QUANTILES, InstanceLabels, histograms
from labelgen.mot.boxes import Boxes
from schemas import CURRENT_VERSION
from teachers.base import DepthKind

COMPRESSIONS = ("none", "gzip", "lzf")
FEATURE_DTYPES = ("float16", "float32")  # float32 keeps teacher maps exact (parity checks); float16 halves them
DEFAULT_PROFILE = "default"


def compression_kwargs(name: str) -> dict[str, Any]:
    """h5py dataset options for a compression name. ``gzip`` and ``lzf`` both ship with h5py."""
    if name == "none":
        return {}
    if name == "gzip":
        return {"compression": "gzip", "compression_opts": 1, "shuffle": True}
    if name == "lzf":
        return {"compression": "lzf", "shuffle": True}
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


class TrainerInputWriter:
    """The ``trainer/<input>`` group of a deptr-mot shard (see schemas/shard_v2.md): per-clip
    targets, per-frame mask areas, and per-frame raw or loss-ready features at one trainer input."""

    def __init__(self, file: h5py.File, name: str, hw: tuple[int, int], num_frames: int, num_clips: int,
                 clip_length: int, depth_compression: dict[str, Any], feature_compression: dict[str, Any],
                 feature_dtype: str = "float16") -> None:
        self.name = name
        self._group = file.create_group(f"trainer/{name}")
        self._group.attrs["input_hw"] = np.asarray(hw, np.int64)
        self._num_frames, self._num_clips, self._clip_length = num_frames, num_clips, clip_length
        self._depth_compression, self._feature_compression = depth_compression, feature_compression
        self._feature_dtype = np.dtype(feature_dtype)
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
            ds = self._datasets[key] = self._group.create_dataset(key, shape, dtype, chunks=chunk, **compression)
        return ds

    def add_feature(self, row: int, name: str, data: np.ndarray, stride: float) -> None:
        """Raw teacher map (C, h, w) of frame ``row``."""
        ds = self._dataset(
            f"features/{name}", (self._num_frames, *data.shape), (1, *data.shape), self._feature_compression, self._feature_dtype
        )
        ds.attrs["stride"] = float(stride)
        ds[row] = data.astype(self._feature_dtype)

    def add_aligned(self, row: int, name: str, data: np.ndarray, detector_stride: int, source_channels: int) -> None:
        """Loss-ready map (c, h, w) of frame ``row``: resampled to the detector map at ``detector_stride``."""
        ds = self._dataset(
            f"aligned/{name}", (self._num_frames, *data.shape), (1, *data.shape), self._feature_compression, self._feature_dtype
        )
        ds.attrs["detector_stride"] = int(detector_stride)
        ds.attrs["source_channels"] = int(source_channels)
        ds[row] = data.astype(self._feature_dtype)

    def add_clip_depth(self, clip: int, slot: int, depth: np.ndarray) -> None:
        """The depth ``y`` (H, W) of ``slot`` of ``clip`` at this input (``--save-depth``)."""
        shape = (self._num_clips, self._clip_length, *depth.shape)
        ds = self._dataset("depth", shape, (1, 1, *depth.shape), self._depth_compression, np.dtype(np.float16))
        ds[clip, slot] = depth.astype(np.float16)

    def finish(self) -> None:
        targets = self._group.create_group("targets")
        targets["clip"] = _cat(self._clip, np.int32)
        targets["slot"] = _cat(self._slot, np.int32)
        targets["instance"] = _cat(self._instance, np.int64)
        targets["depth"] = _cat(self._target, np.float32)
        self._group["mask_area"] = _cat(self._mask_area, np.int32)


class ShardWriter:
    """Streams the frames of one sequence into ``path`` (see schemas/shard_v2.md).

    Call :meth:`add_frame` once per frame in order, then :meth:`finish`; use as a context
    manager so that an exception removes the partial file.
    """

    def __init__(
        self, path: Path, num_frames: int, depth_compression: str = "gzip", feature_compression: str = "none",
        feature_dtype: str = "float16",
    ) -> None:
        self.path = Path(path)
        self.partial_path = partial_path(self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = h5py.File(self.partial_path, "w")
        except OSError as exc:
            raise ShardError(f"{self.partial_path}: cannot create the shard file: {exc}") from None
        self.num_frames = num_frames
        # Measured (benchmarks/): gzip shrinks float16 depth maps ~40x, but float16 features only
        # ~15% while reading them ~10x slower, and the trainer reads features every step.
        self._depth_compression = compression_kwargs(depth_compression)
        self._feature_compression = compression_kwargs(feature_compression)
        if feature_dtype not in FEATURE_DTYPES:
            raise ValueError(f"unknown feature dtype {feature_dtype!r}; choose from {', '.join(FEATURE_DTYPES)}")
        self._feature_dtype = feature_dtype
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
        if exc_type is not None or self._file.id.valid:
            self.abort()

    def abort(self) -> None:
        """Close and delete the partial file (nothing appears under the final name)."""
        if self._file.id.valid:
            self._file.close()
        self.partial_path.unlink(missing_ok=True)

    def set_clips(self, rows: np.ndarray) -> None:
        """The deptr-mot clip table: (C, L) int32 frame rows of every clip (clip number = row)."""
        self._clip_rows = np.asarray(rows, np.int32)
        self._file["clips/rows"] = self._clip_rows

    def trainer_input(self, name: str, hw: tuple[int, int]) -> TrainerInputWriter:
        """A writer for the ``trainer/<name>`` group (after :meth:`set_clips`)."""
        if self._clip_rows is None:
            raise ValueError("set_clips before trainer_input")
        writer = TrainerInputWriter(
            self._file, name, hw, self.num_frames, *self._clip_rows.shape, self._depth_compression,
            self._feature_compression, self._feature_dtype,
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
        if depth is not None:
            if self._depth_ds is None:
                self._depth_ds = self._file.create_dataset(
                    "depth", (self.num_frames, *depth.shape), np.float16, chunks=(1, *depth.shape), **self._depth_compression
                )
            self._depth_ds[index] = depth.astype(np.float16)
        for name, (data, stride) in (features or {}).items():
            ds = self._feature_ds.get(name)
            if ds is None:
                ds = self._file.create_dataset(
                    f"features/{name}", (self.num_frames, *data.shape), self._feature_dtype,
                    chunks=(1, *data.shape), **self._feature_compression,
                )
                ds.attrs["stride"] = float(stride)
                self._feature_ds[name] = ds
            ds[index] = data.astype(self._feature_dtype)

    def finish(
        self,
        attrs: dict[str, Any],
        kind: DepthKind,
        norm: tuple[float, float],
    ) -> Path:
        """Write the instance table and root attributes, close, and rename into place."""
        if len(self._frame_numbers) != self.num_frames:
            raise ValueError(f"shard expects {self.num_frames} frames, got {len(self._frame_numbers)}")
        c = self._cols
        quantiles = _cat(c.quantiles, np.float32, (QUANTILES,))
        low, high = norm
        g = self._file.create_group("instances")
        g["frame"] = _cat(c.frame, np.int32)
        g["track_id"] = _cat(c.track_id, np.int32)
        g["box"] = _cat(c.box, np.float32, (4,))
        g["class"] = _cat(c.cls, np.int32)
        g["visibility"] = _cat(c.visibility, np.float32)
        g["depth"] = _cat(c.depth, np.float32)
        g["depth_median"] = _cat(c.depth_median, np.float32)
        g["mask_pixels"] = _cat(c.mask_pixels, np.int32)
        g["depth_hist"] = histograms(quantiles, low, high, kind).reshape(-1, HIST_BINS)
        g["flags"] = _cat(c.flags, np.uint8)
        f = self._file.create_group("frames")
        counts = np.asarray(self._counts, np.int64)
        f["frame"] = np.asarray(self._frame_numbers, np.int32)
        f.create_dataset("image", data=np.asarray(self._images, dtype=object), dtype=h5py.string_dtype())
        f["instance_start"] = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        f["instance_count"] = counts
        for trainer in self._trainer:
            trainer.finish()
        root = self._file.attrs
        root["schema_version"] = CURRENT_VERSION
        root["profile"] = DEFAULT_PROFILE
        root["depth_kind"] = kind.value
        root["depth_norm_low"] = float(low)
        root["depth_norm_high"] = float(high)
        for key, value in attrs.items():
            root[key] = json.dumps(value, sort_keys=True) if isinstance(value, (dict, list)) else value
        self._file.close()
        os.replace(self.partial_path, self.path)
        return self.path
