"""Reading shards from Python or a notebook: ``labelgen.open_shard(path)``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from labelgen.errors import ShardError
from teachers.base import DepthKind


class Table(Mapping[str, np.ndarray]):
    """Aligned columns (a dict of equal-length arrays); ``to_pandas()`` gives a DataFrame.

    Multi-column arrays (``box`` (N, 4), ``depth_hist`` (N, 10)) stay whole here and become
    one object column per row in pandas, or split with ``to_pandas(split=True)`` into
    ``box_x, box_y, box_w, box_h`` and ``depth_hist_0 .. depth_hist_9``.
    """

    def __init__(self, columns: dict[str, np.ndarray]) -> None:
        self._columns = columns

    def __getitem__(self, key: str) -> np.ndarray:
        return self._columns[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._columns)

    def __len__(self) -> int:
        return len(self._columns)

    @property
    def num_rows(self) -> int:
        return len(next(iter(self._columns.values()))) if self._columns else 0

    def rows(self, start: int, stop: int) -> "Table":
        return Table({k: v[start:stop] for k, v in self._columns.items()})

    def to_pandas(self, split: bool = True):
        import pandas as pd

        data: dict[str, Any] = {}
        for key, value in self._columns.items():
            if value.ndim == 1:
                data[key] = value
            elif split and key == "box":
                for j, name in enumerate("xywh"):
                    data[f"box_{name}"] = value[:, j]
            elif split:
                for j in range(value.shape[1]):
                    data[f"{key}_{j}"] = value[:, j]
            else:
                data[key] = list(value)
        return pd.DataFrame(data)

    def __repr__(self) -> str:
        cols = ", ".join(f"{k}{tuple(v.shape)}" for k, v in self._columns.items())
        return f"Table({self.num_rows} rows: {cols})"


class Shard:
    """An open shard. Tables are read whole on first use; depth and features per frame."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self._file = h5py.File(self.path, "r")
        except (OSError, FileNotFoundError) as exc:
            raise ShardError(f"{self.path}: cannot open as HDF5: {exc}") from None
        self._instances: Table | None = None
        self._frames: Table | None = None

    def close(self) -> None:
        if self._file.id.valid:
            self._file.close()

    def __enter__(self) -> "Shard":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def h5(self) -> h5py.File:
        """The underlying h5py file, for anything this API does not cover."""
        return self._file

    @property
    def attrs(self) -> dict[str, Any]:
        """Root attributes; ``teachers`` decoded from JSON."""
        out: dict[str, Any] = {}
        for key, value in self._file.attrs.items():
            if isinstance(value, bytes):
                value = value.decode()
            if isinstance(value, np.generic):
                value = value.item()
            out[key] = value
        if isinstance(out.get("teachers"), str):
            out["teachers"] = json.loads(out["teachers"])
        return out

    @property
    def sequence(self) -> str:
        return str(self.attrs.get("sequence", self.path.stem))

    @property
    def depth_kind(self) -> DepthKind:
        return DepthKind(self.attrs["depth_kind"])

    @property
    def norm(self) -> tuple[float, float]:
        a = self.attrs
        return float(a["depth_norm_low"]), float(a["depth_norm_high"])

    def _table(self, group: str) -> Table:
        if group not in self._file:
            raise ShardError(f"{self.path}: no group '{group}'")
        cols: dict[str, np.ndarray] = {}
        for key, ds in self._file[group].items():
            value = ds.asstr()[()] if h5py.check_string_dtype(ds.dtype) else ds[()]
            cols[key] = np.asarray(value)
        return Table(cols)

    @property
    def instances(self) -> Table:
        if self._instances is None:
            self._instances = self._table("instances")
        return self._instances

    @property
    def frames(self) -> Table:
        if self._frames is None:
            self._frames = self._table("frames")
        return self._frames

    @property
    def num_frames(self) -> int:
        return int(self._file["frames/frame"].shape[0])

    def instances_df(self):
        """Instances as a pandas DataFrame, with ``depth_norm`` (0 = near, 1 = far) added."""
        df = self.instances.to_pandas()
        df["depth_norm"] = self.normalised_depth(self.instances["depth"])
        return df

    def frames_df(self):
        return self.frames.to_pandas()

    def normalised_depth(self, depth: np.ndarray) -> np.ndarray:
        from labelgen.labels import normalise

        low, high = self.norm
        return normalise(np.asarray(depth, np.float32), low, high, self.depth_kind)

    def frame_index(self, frame: int) -> int:
        """Row of gt frame number ``frame`` in ``frames``."""
        hits = np.flatnonzero(self.frames["frame"] == frame)
        if hits.size == 0:
            raise KeyError(f"{self.path}: no frame {frame}")
        return int(hits[0])

    def frame_instances(self, index: int) -> Table:
        """The instance rows of the frame at row ``index`` of ``frames``."""
        start = int(self.frames["instance_start"][index])
        count = int(self.frames["instance_count"][index])
        return self.instances.rows(start, start + count)

    @property
    def has_depth(self) -> bool:
        return "depth" in self._file

    def depth(self, index: int) -> np.ndarray:
        """(h, w) float32 stitched depth of frame row ``index`` (needs ``--save-depth``)."""
        if not self.has_depth:
            raise ShardError(f"{self.path}: no depth maps (the shard was written without --save-depth)")
        return self._file["depth"][index].astype(np.float32)

    @property
    def feature_names(self) -> list[str]:
        return list(self._file["features"].keys()) if "features" in self._file else []

    def feature_stride(self, name: str) -> float:
        return float(self._file[f"features/{name}"].attrs["stride"])

    def features(self, name: str, index: int) -> np.ndarray:
        """(C, h, w) float16 feature map ``name`` of frame row ``index``."""
        if name not in self.feature_names:
            raise ShardError(f"{self.path}: no feature '{name}' (has: {', '.join(self.feature_names) or 'none'})")
        return self._file[f"features/{name}"][index]

    @property
    def profile(self) -> str:
        """The labelling profile: ``default`` (also every schema v1 shard) or ``deptr-mot``."""
        return str(self.attrs.get("profile", "default"))

    @property
    def clip_rows(self) -> np.ndarray:
        """(C, L) int32 frame rows of every training clip (deptr-mot shards)."""
        if "clips/rows" not in self._file:
            raise ShardError(f"{self.path}: no training clips (profile {self.profile}; clips are written by --profile deptr-mot)")
        return self._file["clips/rows"][()]

    @property
    def trainer_inputs(self) -> list[str]:
        """Names of the trainer inputs this shard holds targets for (deptr-mot), e.g. ['480x2048', 'native']."""
        raw = self.attrs.get("trainer_inputs")
        return list(json.loads(raw)) if isinstance(raw, str) else []

    def trainer(self, name: str) -> "TrainerTargets":
        """The per-clip targets and features of trainer input ``name``."""
        if name not in self.trainer_inputs or f"trainer/{name}" not in self._file:
            raise ShardError(
                f"{self.path}: no trainer input {name!r} (has: {', '.join(self.trainer_inputs) or 'none'})"
            )
        return TrainerTargets(self, self._file[f"trainer/{name}"])

    def __repr__(self) -> str:
        return (
            f"Shard({self.path.name}: {self.num_frames} frames, {self.instances.num_rows} instances, "
            f"depth_kind={self.attrs.get('depth_kind')}, profile={self.profile}, features={self.feature_names})"
        )


class TrainerTargets:
    """One ``trainer/<input>`` group of a deptr-mot shard (schemas/shard_v2.md)."""

    def __init__(self, shard: Shard, group: h5py.Group) -> None:
        self.shard = shard
        self.group = group
        self.name = group.name.rsplit("/", 1)[-1]
        self._targets: Table | None = None

    @property
    def input_hw(self) -> tuple[int, int]:
        """(height, width) of the trainer's input frames."""
        height, width = (int(v) for v in self.group.attrs["input_hw"])
        return height, width

    @property
    def targets(self) -> Table:
        """Columns ``clip``, ``slot``, ``instance`` (row in instances) and ``depth`` (the trainer's target)."""
        if self._targets is None:
            self._targets = Table({k: ds[()] for k, ds in self.group["targets"].items()})
        return self._targets

    @property
    def mask_area(self) -> np.ndarray:
        """(N,) int32 full-frame mask pixels of every instance at this input."""
        return self.group["mask_area"][()]

    def clip_targets(self, clip: int) -> Table:
        """The target rows of clip ``clip``, in (slot, instance) order."""
        clips = self.targets["clip"]
        lo, hi = np.searchsorted(clips, [clip, clip + 1])
        return self.targets.rows(int(lo), int(hi))

    def feature_names(self, kind: str = "aligned") -> list[str]:
        """Maps stored as ``aligned`` (loss-ready) or ``features`` (raw)."""
        return list(self.group[kind].keys()) if kind in self.group else []

    def feature(self, name: str, row: int, kind: str = "aligned") -> np.ndarray:
        """Map ``name`` of frame row ``row``: (c, h, w) as stored (float16 or float32)."""
        if name not in self.feature_names(kind):
            raise ShardError(
                f"{self.shard.path}: trainer input {self.name} has no {kind} feature {name!r} "
                f"(has: {', '.join(self.feature_names(kind)) or 'none'})"
            )
        return self.group[f"{kind}/{name}"][row]

    def __repr__(self) -> str:
        return f"TrainerTargets({self.name}: input {self.input_hw}, {self.targets.num_rows} targets)"


ImageRoot = str | Path | Mapping[str, str | Path] | None


def find_sequence_dir(sequence: str, source: str | None, image_root: ImageRoot = None) -> Path | None:
    """The folder holding ``sequence``'s images, or None if it cannot be found.

    ``image_root`` is a split folder containing ``<sequence>/`` or a mapping sequence name ->
    sequence folder; without it (or if the sequence is not there) the shard's ``source``
    attribute (the sequence folder at labelling time) is used when it still exists.
    """
    if isinstance(image_root, Mapping):
        given = image_root.get(sequence)
        if given is not None and Path(given).is_dir():
            return Path(given)
    elif image_root is not None and (Path(image_root) / sequence).is_dir():
        return Path(image_root) / sequence
    if source and Path(source).is_dir():
        return Path(source)
    return None


def image_size(attrs: Mapping[str, Any], path: str | Path) -> tuple[int, int]:
    """(width, height) in pixels from a shard's ``image_size`` attribute."""
    size = attrs.get("image_size")
    if size is None or len(size) != 2:
        raise ShardError(f"{path}: attribute image_size (width, height) is missing or malformed")
    return int(size[0]), int(size[1])


def open_shard(path: str | Path) -> Shard:
    """Open a shard for reading (see schemas/shard_v2.md for the layout; v1 shards read the same)."""
    return Shard(Path(path))
