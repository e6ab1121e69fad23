"""Reading shards from Python or a notebook: ``labelgen.open_shard(path)``.

Every consumer (this reader, the training Datasets, ``export-coco``, ``preview``, ``inspect``)
opens a shard through :func:`open_shard`, which checks its structure first
(:func:`labelgen.shard.validate.structure_errors`: schema version, required attributes, groups
and datasets with their dtypes and shapes, attributes that parse, frame offsets that add up);
a file that fails becomes one :class:`~labelgen.errors.ShardError` naming the file and the
problem. Reads after the open go through :func:`read_dataset`, so an HDF5 read failure later
(a checksum mismatch, a corrupt compressed chunk, a truncated file) is also a ShardError naming
the file and the dataset, never a bare ``OSError``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from labelgen.errors import ShardError
from labelgen.shard.hdf5 import open_hdf5
from labelgen.shard.encoding import decode_feature  # noqa: F401 - readers take it from here too
from labelgen.shard.hdf5 import H5_READ_ERRORS, read_dataset
from labelgen.shard.layout import structure_errors
from schemas import GENERIC_PROFILE
from teachers.base import DepthKind



def check_open(path: Path, h5: h5py.File) -> None:
    """Raise one ShardError if the open file ``h5`` fails the structural check."""
    errors = structure_errors(h5, complete=False)
    if errors:
        more = f" (and {len(errors) - 1} more; `labelgen validate {path}` lists them)" if len(errors) > 1 else ""
        raise ShardError(f"{path}: not a valid shard: {errors[0]}{more}")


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

    def __init__(self, path: Path, check: bool = True) -> None:
        self.path = Path(path)
        self._file = open_hdf5(self.path)
        if check:
            try:
                check_open(self.path, self._file)
            except ShardError:
                self._file.close()
                raise
        self._instances: Table | None = None
        self._frames: Table | None = None
        self._attrs: dict[str, Any] | None = None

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

    def _raw_attrs(self) -> dict[str, Any]:
        """Root attributes decoded to Python values (JSON ones still strings), read once."""
        if self._attrs is None:
            out: dict[str, Any] = {}
            try:
                for key in self._file.attrs.keys():
                    value = self._file.attrs[key]
                    if isinstance(value, bytes):
                        value = value.decode()
                    if isinstance(value, np.generic):
                        value = value.item()
                    out[key] = value
            except (*H5_READ_ERRORS, UnicodeDecodeError) as exc:
                raise ShardError(f"{self.path}: cannot read the root attributes: {exc}") from None
            self._attrs = out
        return self._attrs

    @property
    def attrs(self) -> dict[str, Any]:
        """Root attributes (a fresh dict); ``teachers`` decoded from JSON."""
        out = dict(self._raw_attrs())
        if isinstance(out.get("teachers"), str):
            try:
                out["teachers"] = json.loads(out["teachers"])
            except ValueError as exc:
                raise ShardError(f"{self.path}: attribute teachers is not valid JSON: {exc}") from None
        return out

    def _attr(self, key: str) -> Any:
        attrs = self._raw_attrs()
        if key not in attrs:
            raise ShardError(f"{self.path}: attribute {key} is missing")
        return attrs[key]

    @property
    def sequence(self) -> str:
        return str(self._raw_attrs().get("sequence", self.path.stem))

    @property
    def depth_kind(self) -> DepthKind:
        value = self._attr("depth_kind")
        try:
            return DepthKind(value)
        except ValueError:
            kinds = ", ".join(k.value for k in DepthKind)
            raise ShardError(f"{self.path}: attribute depth_kind {value!r} is not one of {kinds}") from None

    @property
    def norm(self) -> tuple[float, float]:
        try:
            return float(self._attr("depth_norm_low")), float(self._attr("depth_norm_high"))
        except (TypeError, ValueError):
            raise ShardError(f"{self.path}: attributes depth_norm_low/high are not numbers") from None

    def read(self, name: str, selection: Any = ()) -> np.ndarray:
        """``name`` (e.g. ``instances/class``) read through :func:`read_dataset`."""
        return read_dataset(self._file, name, selection)

    def _table(self, group: str) -> Table:
        if group not in self._file or not isinstance(self._file[group], h5py.Group):
            raise ShardError(f"{self.path}: no group '{group}'")
        return Table({key: np.asarray(self.read(f"{group}/{key}")) for key in self._file[group].keys()})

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
        if "frames/frame" not in self._file:
            raise ShardError(f"{self.path}: no dataset frames/frame")
        return int(self._file["frames/frame"].shape[0])

    @property
    def num_instances(self) -> int:
        if "instances/frame" not in self._file:
            raise ShardError(f"{self.path}: no dataset instances/frame")
        return int(self._file["instances/frame"].shape[0])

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
        return self.read("depth", index).astype(np.float32)

    @property
    def feature_names(self) -> list[str]:
        return list(self._file["features"].keys()) if "features" in self._file else []

    def feature_stride(self, name: str) -> float:
        try:
            return float(self._file[f"features/{name}"].attrs["stride"])
        except (KeyError, TypeError, ValueError, *H5_READ_ERRORS):
            raise ShardError(f"{self.path}: features/{name} has no readable stride attribute") from None

    def features(self, name: str, index: int) -> np.ndarray:
        """(C, h, w) float32 feature map ``name`` of frame row ``index``, decoded from whatever
        ``--feature-dtype`` stored (:func:`decode_feature`)."""
        if name not in self.feature_names:
            raise ShardError(f"{self.path}: no feature '{name}' (has: {', '.join(self.feature_names) or 'none'})")
        return decode_feature(self._file, f"features/{name}", index)

    @property
    def profile(self) -> str:
        """The labelling profile's name (``default`` for every schema v1 shard)."""
        return str(self._raw_attrs().get("profile", GENERIC_PROFILE))

    @property
    def has_clips(self) -> bool:
        """Whether the shard holds training clips and per-clip targets (``clips/``, ``trainer/``:
        the clip part of the layout, e.g. ``--profile deptr-mot``'s)."""
        return "clips" in self.h5

    @property
    def clip_rows(self) -> np.ndarray:
        """(C, L) int32 frame rows of every training clip (deptr-mot shards)."""
        if "clips/rows" not in self._file:
            raise ShardError(f"{self.path}: no training clips (profile {self.profile}; clips are written by --profile deptr-mot)")
        return self.read("clips/rows")

    @property
    def trainer_inputs(self) -> list[str]:
        """Names of the trainer inputs this shard holds targets for (deptr-mot), e.g. ['480x2048', 'native']."""
        raw = self._raw_attrs().get("trainer_inputs")
        if not isinstance(raw, str):
            return []
        try:
            names = json.loads(raw)
        except ValueError:
            names = None
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ShardError(f"{self.path}: attribute trainer_inputs is not a JSON list of names: {raw!r:.60}")
        return names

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
            f"depth_kind={self._raw_attrs().get('depth_kind')}, profile={self.profile}, features={self.feature_names})"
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
        try:
            height, width = (int(v) for v in self.group.attrs["input_hw"])
        except (KeyError, TypeError, ValueError, *H5_READ_ERRORS):
            raise ShardError(f"{self.shard.path}: trainer/{self.name} has no readable input_hw (height, width)") from None
        return height, width

    @property
    def targets(self) -> Table:
        """Columns ``clip``, ``slot``, ``instance`` (row in instances) and ``depth`` (the trainer's target).

        Indices outside the clip table, the clip or the instance table are a ShardError."""
        if self._targets is None:
            where = f"trainer/{self.name}/targets"
            if "targets" not in self.group or not isinstance(self.group["targets"], h5py.Group):
                raise ShardError(f"{self.shard.path}: no group {where}")
            cols = {k: read_dataset(self.group, f"targets/{k}") for k in ("clip", "slot", "instance", "depth")}
            rows = self.shard.clip_rows
            limits = {"clip": rows.shape[0], "slot": rows.shape[1] if rows.ndim == 2 else 0,
                      "instance": self.shard.num_instances}
            for key, limit in limits.items():
                values = cols[key]
                if values.size and (values.min() < 0 or values.max() >= limit):
                    raise ShardError(f"{self.shard.path}: {where}/{key} holds values outside 0..{limit - 1}")
            self._targets = Table(cols)
        return self._targets

    @property
    def mask_area(self) -> np.ndarray:
        """(N,) int32 full-frame mask pixels of every instance at this input."""
        return read_dataset(self.group, "mask_area")

    def clip_targets(self, clip: int) -> Table:
        """The target rows of clip ``clip``, in (slot, instance) order."""
        clips = self.targets["clip"]
        lo, hi = np.searchsorted(clips, [clip, clip + 1])
        return self.targets.rows(int(lo), int(hi))

    def feature_names(self, kind: str = "aligned") -> list[str]:
        """Maps stored as ``aligned`` (loss-ready) or ``features`` (raw)."""
        return list(self.group[kind].keys()) if kind in self.group else []

    def feature(self, name: str, row: int, kind: str = "aligned") -> np.ndarray:
        """Map ``name`` of frame row ``row``: (c, h, w) float32, decoded from whatever
        ``--feature-dtype`` stored (:func:`decode_feature`)."""
        if name not in self.feature_names(kind):
            raise ShardError(
                f"{self.shard.path}: trainer input {self.name} has no {kind} feature {name!r} "
                f"(has: {', '.join(self.feature_names(kind)) or 'none'})"
            )
        return decode_feature(self.group, f"{kind}/{name}", row)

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


def shard_image_size(attrs: Mapping[str, Any], path: str | Path) -> tuple[int, int]:
    """(width, height) in pixels from a shard's ``image_size`` attribute."""
    size = attrs.get("image_size")
    if size is None or len(size) != 2:
        raise ShardError(f"{path}: attribute image_size (width, height) is missing or malformed")
    return int(size[0]), int(size[1])


def open_shard(path: str | Path, check: bool = True) -> Shard:
    """Open a shard for reading (see schemas/shard_v2.md for the layout; v1 shards read the same).

    With ``check`` (the default, and what every labelgen consumer uses) the file's structure is
    checked first (:func:`labelgen.shard.validate.structure_errors`: reads attributes, shapes and
    the frame offsets, a few milliseconds); any problem is one ShardError naming the file and the
    problem. ``check=False`` skips it (for repairing a broken file with ``shard.h5``); the reads
    still raise ShardError, not KeyError or OSError. Values are not range-checked on open: that
    is ``labelgen validate`` (``--deep`` for every chunk).
    """
    return Shard(Path(path), check=check)
