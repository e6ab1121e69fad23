"""Training-time access to shards: a PyTorch ``Dataset`` of frame windows, and its collate.

The sample layout (the keys of each frame in the ``labelgen`` and ``dfine`` target formats), the
augmentation and the per-process opening of shards are described in docs/training_datasets.md.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from labelgen.augment import Plan, Transform, resize_image
from labelgen.errors import ConfigError, ShardError
from labelgen.shard.reader import ImageRoot, find_sequence_dir, shard_image_size
from labelgen.labels import normalise
from labelgen.mot.images import load_rgb
from labelgen.shard.reader import decode_feature, open_shard, read_dataset
from teachers.base import DepthKind

LABEL_COLUMNS = (
    "frame", "track_id", "box", "class", "visibility", "depth", "depth_median", "mask_pixels", "depth_hist", "flags",
)
SHORT_POLICIES = ("whole", "skip")
IMAGE_DTYPES = ("uint8", "float32")
TARGET_FORMATS = ("labelgen", "dfine")


def plan_training_windows(num_frames: int, window: int, stride: int, short: str = "whole") -> list[tuple[int, int]]:
    """(start row, length) of each training window over a sequence of ``num_frames`` shard rows:
    full windows only, every ``stride`` rows (a short sequence is one whole window or skipped).
    Not the label engine's windows, :func:`labelgen.windows.plan_label_windows`."""
    if window < 1 or stride < 1:
        raise ConfigError(f"window and stride must be >= 1, got window={window}, stride={stride}")
    if short not in SHORT_POLICIES:
        raise ConfigError(f"unknown short-sequence policy {short!r}; choose from {', '.join(SHORT_POLICIES)}")
    if num_frames < window:
        return [(0, num_frames)] if short == "whole" and num_frames > 0 else []
    return [(s, window) for s in range(0, num_frames - window + 1, stride)]


def read_frame_labels(h5: h5py.File, start: int, count: int) -> dict[str, np.ndarray]:
    """The ``instances`` rows [start, start + count) of an open shard, one array per column."""
    return {name: read_dataset(h5, f"instances/{name}", slice(start, start + count)) for name in LABEL_COLUMNS}


def _warn_undefined_norm(shard) -> None:
    """Say so when the shard's normalisation gives ``depth_norm`` NaN for labels that are finite
    (NaN constants, or high == low from a constant depth): ``labelgen validate`` rejects it."""
    depth = shard.read("instances/depth")
    finite = np.isfinite(depth)
    if not finite.any():
        return
    low, high = shard.norm
    if not np.all(np.isfinite(normalise(depth[finite][:1].astype(np.float32), low, high, shard.depth_kind))):
        warnings.warn(
            f"{shard.path}: depth_norm_low/high = ({low:.4g}, {high:.4g}) give depth_norm NaN for every "
            f"instance although {int(finite.sum())} labels are finite (`labelgen validate` rejects this shard)",
            stacklevel=4,
        )


@dataclass(frozen=True)
class ShardIndex:
    """What a dataset keeps of one shard: small, picklable, no open file."""

    path: Path
    sequence: str
    depth_kind: DepthKind
    norm: tuple[float, float]  # (depth_norm_low, depth_norm_high)
    image_size: tuple[int, int]  # (width, height) pixels
    frame: np.ndarray  # (F,) int32 gt frame numbers
    image: tuple[str, ...]  # (F,) image paths relative to the sequence folder
    instance_start: np.ndarray  # (F,) int64
    instance_count: np.ndarray  # (F,) int64
    classes: tuple[int, ...]  # gt classes present, sorted
    feature_names: tuple[str, ...]
    has_depth: bool
    source: str | None  # sequence folder at labelling time (``source`` attribute), if recorded

    @classmethod
    def read(cls, path: str | Path) -> "ShardIndex":
        with open_shard(path) as shard:
            return cls.of(shard)

    @classmethod
    def of(cls, shard: Any) -> "ShardIndex":
        """The index of an open :class:`labelgen.shard.reader.Shard` (every training dataset's: this
        one's, :class:`labelgen.integrations.deptr.DeptrClipDataset`'s)."""
        attrs = shard.attrs
        frames = shard.frames
        for key in ("depth_kind", "depth_norm_low", "depth_norm_high"):
            if key not in attrs:
                raise ShardError(f"{shard.path}: attribute {key} is missing")
        _warn_undefined_norm(shard)
        return cls(
            path=shard.path,
            sequence=shard.sequence,
            depth_kind=shard.depth_kind,
            norm=shard.norm,
            image_size=shard_image_size(attrs, shard.path),
            frame=frames["frame"],
            image=tuple(str(s) for s in frames["image"]),
            instance_start=frames["instance_start"],
            instance_count=frames["instance_count"],
            classes=tuple(int(c) for c in np.unique(shard.read("instances/class"))),
            feature_names=tuple(shard.feature_names),
            has_depth=shard.has_depth,
            source=attrs.get("source"),
        )

    @property
    def num_frames(self) -> int:
        return int(self.frame.shape[0])


class ShardWindowDataset(Dataset):
    """Windows of ``window`` consecutive frames every ``stride`` frames over one or many shards.

    ``features`` names feature maps every shard must hold. With ``images=True`` each frame's
    image is read from ``image_root/<sequence>/<image>`` (``image_root``: split folder, or a
    mapping sequence name -> sequence folder), else from the shard's ``source`` folder.
    ``target_format`` is ``"labelgen"`` or ``"dfine"``; ``label_map`` (dfine only) maps gt class
    -> label and must cover every class of every shard. ``augment`` is a
    :mod:`labelgen.augment` transform drawn once per window (``seed``: see :meth:`set_epoch`);
    it replaces ``resize`` (end it with ``Resize``). See the module docstring for the sample layout.
    """

    def __init__(
        self,
        shards: str | Path | Sequence[str | Path],
        window: int = 2,
        stride: int = 1,
        *,
        short: str = "whole",
        features: Sequence[str] = (),
        depth_maps: bool = False,
        images: bool = False,
        image_root: ImageRoot = None,
        resize: tuple[int, int] | None = None,
        image_dtype: str = "uint8",
        target_format: str = "labelgen",
        label_map: Mapping[int, int] | None = None,
        augment: Transform | None = None,
        seed: int | None = None,
    ) -> None:
        paths = [shards] if isinstance(shards, (str, Path)) else list(shards)
        if not paths:
            raise ConfigError("ShardWindowDataset needs at least one shard")
        if image_dtype not in IMAGE_DTYPES:
            raise ConfigError(f"unknown image_dtype {image_dtype!r}; choose from {', '.join(IMAGE_DTYPES)}")
        if resize is not None and (len(resize) != 2 or min(resize) < 1):
            raise ConfigError(f"resize must be (width, height) >= 1, got {resize!r}")
        if resize is not None and not images:
            raise ConfigError("resize applies to images: pass images=True with it")
        if target_format not in TARGET_FORMATS:
            raise ConfigError(f"unknown target_format {target_format!r}; choose from {', '.join(TARGET_FORMATS)}")
        if label_map is not None and target_format != "dfine":
            raise ConfigError(f"label_map applies to target_format='dfine', got target_format={target_format!r}")
        if augment is not None and not isinstance(augment, Transform):
            raise ConfigError(f"augment must be a labelgen.augment transform (e.g. Compose([...])), got {augment!r}")
        if augment is not None and resize is not None:
            raise ConfigError("pass either resize or augment: end augment with Resize((width, height)) instead")
        self.window, self.stride = window, stride
        self.features = tuple(features)
        self.depth_maps = depth_maps
        self.images = images
        self.resize = tuple(resize) if resize is not None else None
        self.image_dtype = image_dtype
        self.target_format = target_format
        self.label_map = None if label_map is None else {int(k): int(v) for k, v in label_map.items()}
        self.augment = augment
        self.seed = seed
        self.epoch = 0
        self.shards = [ShardIndex.read(p) for p in paths]
        self.sequence_dirs: list[Path | None] = []
        for idx in self.shards:
            missing = [f for f in self.features if f not in idx.feature_names]
            if missing:
                raise ShardError(
                    f"{idx.path}: no feature {', '.join(missing)} (has: {', '.join(idx.feature_names) or 'none'})"
                )
            if depth_maps and not idx.has_depth:
                raise ShardError(f"{idx.path}: no depth maps (the shard was written without --save-depth)")
            unmapped = [c for c in idx.classes if self.label_map is not None and c not in self.label_map]
            if unmapped:
                raise ConfigError(
                    f"{idx.path}: class {unmapped[0]} is not in label_map (it maps {sorted(self.label_map)})"
                )
            if augment is not None:
                augment.plan(idx.image_size, 0)  # a Crop that does not fit fails here, not in a worker
            seq_dir = find_sequence_dir(idx.sequence, idx.source, image_root) if images else None
            if images and seq_dir is None:
                raise ConfigError(
                    f"{idx.path}: cannot find the images of sequence {idx.sequence}: pass image_root "
                    f"(a folder containing {idx.sequence}/, or a mapping to the sequence folder)"
                )
            self.sequence_dirs.append(seq_dir)
        # image_id of each shard's first frame: every frame of every shard, in the order given.
        self.first_image_id = np.cumsum([1] + [idx.num_frames for idx in self.shards])[:-1]
        rows = [
            (s, start, length)
            for s, idx in enumerate(self.shards)
            for start, length in plan_training_windows(idx.num_frames, window, stride, short)
        ]
        self._windows = np.asarray(rows, np.int64).reshape(-1, 3)  # (windows, 3): shard, start, length
        self._files: dict[int, h5py.File] = {}
        self._labels: dict[int, dict[str, np.ndarray]] = {}  # per process: a shard's whole instance table
        self._pid: int | None = None

    def __len__(self) -> int:
        return int(self._windows.shape[0])

    def set_epoch(self, epoch: int) -> None:
        """With ``seed``, window i of epoch e draws its augmentation from (seed, e, i). DataLoader
        workers copy the dataset when an epoch's iterator starts, so call this before; workers
        kept alive across epochs (``persistent_workers=True``) keep the epoch they started with."""
        self.epoch = int(epoch)

    def window_rows(self, index: int) -> tuple[int, list[int]]:
        """(shard number, frame rows) of window ``index``."""
        shard, start, length = (int(v) for v in self._windows[index])
        return shard, list(range(start, start + length))

    def plan(self, index: int) -> Plan | None:
        """The augmentation plan of window ``index`` (None without ``augment``); the same for
        the same (seed, epoch, index) when seeded, a fresh draw otherwise."""
        if self.augment is None:
            return None
        shard, _ = self.window_rows(index)
        rng = np.random.default_rng(None if self.seed is None else (self.seed, self.epoch, index))
        return self.augment.plan(self.shards[shard].image_size, rng)

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"window {index} out of range (dataset has {len(self)})")
        shard, rows = self.window_rows(index)
        h5 = self._file(shard)
        plan = self.plan(index)
        return {
            "sequence": self.shards[shard].sequence,
            "shard": str(self.shards[shard].path),
            "frames": [self._frame(shard, h5, row, plan) for row in rows],
        }

    def _file(self, shard: int) -> h5py.File:
        """This process's handle of shard ``shard``, opened on first use."""
        pid = os.getpid()
        if self._pid != pid:
            # Handles inherited through fork belong to the parent: never read through them.
            self._files = {}
            self._labels = {}
            self._pid = pid
        h5 = self._files.get(shard)
        if h5 is None:
            idx = self.shards[shard]
            opened = open_shard(idx.path)  # checked again: the file may have been replaced since __init__
            then = (idx.num_frames, int(idx.instance_count.sum()))
            now = (opened.num_frames, opened.num_instances)
            if now != then:
                opened.close()
                raise ShardError(
                    f"{idx.path}: changed since the dataset was built ({then[0]} frames, {then[1]} instances "
                    f"then; {now[0]} frames, {now[1]} instances now): build the dataset again"
                )
            h5 = opened.h5
            self._files[shard] = h5
        return h5

    def _frame(self, shard: int, h5: h5py.File, row: int, plan: Plan | None) -> dict[str, Any]:
        idx = self.shards[shard]
        start, count = int(idx.instance_start[row]), int(idx.instance_count[row])
        lab = {name: column[start:start + count] for name, column in self._label_table(shard, h5).items()}
        if count and np.any(lab["frame"] != idx.frame[row]):
            raise ShardError(f"{idx.path}: instance rows {start}..{start + count} are not all frame {idx.frame[row]}")
        boxes, size = lab["box"], idx.image_size  # boxes in the pixels of an image of ``size``
        if plan is not None:
            boxes, keep = plan.boxes(boxes)
            lab = {name: column[keep] for name, column in lab.items()}  # "box" stays in original pixels
            size = plan.out_size
        out: dict[str, Any] = {
            "sequence": idx.sequence,
            "frame": int(idx.frame[row]),
            "frame_index": row,
            "image_path": idx.image[row],
            "track_ids": torch.from_numpy(lab["track_id"].astype(np.int64)),
        }
        if self.target_format == "dfine":
            out.update(self._dfine_targets(shard, row, lab, boxes, size))
        else:
            out.update(self._labelgen_targets(idx, lab, boxes, size))
        out["features"] = {name: self._map(decode_feature(h5, f"features/{name}", row), plan) for name in self.features}
        if self.depth_maps:
            out["depth_map"] = self._map(read_dataset(h5, "depth", row).astype(np.float32), plan)
        if self.images:
            out["image"] = self._image(shard, row, plan)
        return out

    def _labelgen_targets(
        self, idx: ShardIndex, lab: dict[str, np.ndarray], boxes: np.ndarray, size: tuple[int, int]
    ) -> dict[str, Any]:
        (width, height), (out_w, out_h) = idx.image_size, size
        if self.resize is not None:
            out_w, out_h = self.resize
        return {
            "orig_size": torch.tensor([height, width]),
            "size": torch.tensor([out_h, out_w]),
            "boxes": torch.from_numpy(boxes),
            "boxes_cxcywh": torch.from_numpy(_cxcywh(boxes, size)),
            "classes": torch.from_numpy(lab["class"].astype(np.int64)),
            "visibility": torch.from_numpy(lab["visibility"]),
            "depth": torch.from_numpy(lab["depth"]),
            "depth_norm": torch.from_numpy(normalise(lab["depth"], *idx.norm, idx.depth_kind)),
            "depth_median": torch.from_numpy(lab["depth_median"]),
            "depth_hist": torch.from_numpy(lab["depth_hist"]),
            "mask_pixels": torch.from_numpy(lab["mask_pixels"]),
            "flags": torch.from_numpy(lab["flags"]),
        }

    def _dfine_targets(
        self, shard: int, row: int, lab: dict[str, np.ndarray], boxes: np.ndarray, size: tuple[int, int]
    ) -> dict[str, Any]:
        width, height = self.shards[shard].image_size
        classes = lab["class"].astype(np.int64)
        if self.label_map is not None:  # covers every class: checked in __init__
            classes = np.asarray([self.label_map[int(c)] for c in classes], np.int64)
        depth = lab["depth"].astype(np.float32)
        return {
            "labels": torch.from_numpy(classes),
            "boxes": torch.from_numpy(np.clip(_cxcywh(boxes, size), 0.0, 1.0)),
            "image_id": torch.tensor([int(self.first_image_id[shard]) + row], dtype=torch.int64),
            "area": torch.from_numpy((lab["box"][:, 2] * lab["box"][:, 3]).astype(np.float32)),
            "iscrowd": torch.zeros(len(classes), dtype=torch.int64),
            "orig_size": torch.tensor([width, height], dtype=torch.int64),
            "depth": torch.from_numpy(depth[:, None]),
            "depth_valid": torch.from_numpy(np.isfinite(depth)),
        }

    @staticmethod
    def _map(values: np.ndarray, plan: Plan | None) -> torch.Tensor:
        tensor = torch.from_numpy(values)
        return tensor if plan is None else plan.resample(tensor)

    def _image(self, shard: int, row: int, plan: Plan | None) -> torch.Tensor:
        seq_dir = self.sequence_dirs[shard]
        assert seq_dir is not None  # checked in __init__
        image = load_rgb(seq_dir / self.shards[shard].image[row], self.shards[shard].image_size)
        if self.resize is not None:
            image = resize_image(image, self.resize)
        tensor = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))
        if plan is not None:
            tensor = plan.image(tensor)
        return tensor.float().div_(255.0) if self.image_dtype == "float32" else tensor

    def _label_table(self, shard: int, h5: h5py.File) -> dict[str, np.ndarray]:
        """Shard ``shard``'s instance columns, read once per process: labels are small (~80 bytes
        per instance) and one read beats ten small HDF5 reads per frame."""
        table = self._labels.get(shard)
        if table is None:
            table = read_frame_labels(h5, 0, h5["instances/frame"].shape[0])
            self._labels[shard] = table
        return table

    def close(self) -> None:
        """Close the shards this process opened."""
        if self._pid == os.getpid():
            for h5 in self._files.values():
                h5.close()
        self._files = {}
        self._labels = {}

    def __getstate__(self) -> dict[str, Any]:
        # Open handles do not pickle (spawned workers); each process opens its own.
        state = self.__dict__.copy()
        state["_files"] = {}
        state["_labels"] = {}
        state["_pid"] = None
        return state


def _cxcywh(boxes: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(N, 4) x, y, w, h pixels -> (N, 4) float32 centre x, centre y, w, h over ``size`` = (width, height)."""
    width, height = size
    x, y, w, h = boxes.T
    return np.stack([(x + w / 2) / width, (y + h / 2) / height, w / width, h / height], axis=1).astype(np.float32)


def _pack(tensors: list[torch.Tensor]) -> list[torch.Tensor]:
    """The same values as views of one new storage (so a worker ships one segment, not many)."""
    flat = torch.cat([t.reshape(-1) for t in tensors])
    return [view.view(t.shape) for view, t in zip(flat.split([t.numel() for t in tensors]), tensors)]


def collate_windows(batch: list[dict[str, Any]]) -> tuple[torch.Tensor | list[torch.Tensor] | None, list[dict[str, Any]]]:
    """A batch of windows -> (images, targets) over its B·T frames, window by window.

    ``images`` is a (B·T, 3, H, W) tensor when every image has the same size, else a list of
    (3, H, W) tensors, or None when the dataset loads no images. ``targets`` holds one dict per
    frame (the frame dict without ``image``), with ``window_index`` (which window of the batch)
    and ``window_offset`` (position in that window) added. The label tensors of one key are
    views of one storage per batch: DataLoader workers then pass a few shared-memory segments
    per batch instead of one per tensor (2-3x less transfer overhead for labels).
    """
    images: list[torch.Tensor] = []
    targets: list[dict[str, Any]] = []
    for w, sample in enumerate(batch):
        for t, frame in enumerate(sample["frames"]):
            target = dict(frame)
            image = target.pop("image", None)
            if image is not None:
                images.append(image)
            target["window_index"] = w
            target["window_offset"] = t
            targets.append(target)
    if targets:
        for key in [k for k, v in targets[0].items() if isinstance(v, torch.Tensor)]:
            tensors = [target[key] for target in targets]
            if len({t.dtype for t in tensors}) == 1:
                for target, packed in zip(targets, _pack(tensors)):
                    target[key] = packed
    if not images:
        return None, targets
    if len(images) != len(targets):
        raise ValueError(f"{len(images)} of {len(targets)} frames have an image; mix no image-less samples")
    if all(im.shape == images[0].shape for im in images):
        return torch.stack(images), targets
    return images, targets
