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


class ShardWriter:
    """Streams the frames of one sequence into ``path`` (see schemas/shard_v1.md).

    Call :meth:`add_frame` once per frame in order, then :meth:`finish`; use as a context
    manager so that an exception removes the partial file.
    """

    def __init__(
        self, path: Path, num_frames: int, depth_compression: str = "gzip", feature_compression: str = "none"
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
        self._cols = _Columns()
        self._frame_numbers: list[int] = []
        self._images: list[str] = []
        self._counts: list[int] = []
        self._depth_ds: h5py.Dataset | None = None
        self._feature_ds: dict[str, h5py.Dataset] = {}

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
                    f"features/{name}", (self.num_frames, *data.shape), np.float16,
                    chunks=(1, *data.shape), **self._feature_compression,
                )
                ds.attrs["stride"] = float(stride)
                self._feature_ds[name] = ds
            ds[index] = data.astype(np.float16)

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
        root = self._file.attrs
        root["schema_version"] = CURRENT_VERSION
        root["depth_kind"] = kind.value
        root["depth_norm_low"] = float(low)
        root["depth_norm_high"] = float(high)
        for key, value in attrs.items():
            root[key] = json.dumps(value, sort_keys=True) if isinstance(value, dict) else value
        self._file.close()
        os.replace(self.partial_path, self.path)
        return self.path
