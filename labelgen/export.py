"""COCO-with-depth export of shards.

``export_coco(shards, out_file)`` writes one COCO detection file for all shards. The file holds
no ``null`` and no NaN anywhere (the JSON writer runs with ``allow_nan=False``), so a loader
that reads ``depth`` from every annotation (the DepTR-MOT trainer builds its dataset this way)
always gets a number; validity is carried by explicit boolean fields instead.

* ``images``: ``id`` (1-based, in shard then frame order), ``file_name`` =
  ``<sequence folder>/<frames.image>`` (e.g. ``MOT17-02-FRCNN/img1/000001.jpg``, relative to the
  split folder: the folder named by the shard's ``source``, whatever its seqinfo.ini says),
  ``width``, ``height`` (pixels), ``frame`` (gt frame number), ``sequence``. Every ``file_name``
  is checked to exist under the image root (``image_root``, else each shard's source's parent
  folder); one that does not is an error naming it. Without an image root on this machine (the
  shards were moved) the names are not checked, and ``info.notes`` says so.
* ``annotations``: ``id``, ``image_id``, ``bbox`` (x, y, w, h pixels), ``area`` (w * h),
  ``iscrowd`` 0, ``category_id`` (the gt class), ``track_id``, ``visibility``, ``flags`` (bit
  flags of the shard), and

  - ``depth``: the soft depth label, in the units of the sequence's ``depth_kind``;
    ``depth_valid``: false where the shard's depth is not finite (NaN: no mask pixel with a
    depth), and then ``depth`` is ``0.0`` (:data:`INVALID_DEPTH`), a placeholder, never a
    depth: a loader must mask the depth loss with ``depth_valid``.
  - ``depth_norm``: the depth mapped to [0, 1] (0 = near, 1 = far for every kind) with the
    sequence's normalisation constants; ``depth_norm_valid``: false where it is undefined,
    and then ``depth_norm`` is ``0.0``. It is undefined wherever ``depth_valid`` is false *and*
    for every annotation of a sequence whose constants are unknown (NaN, or high <= low; see
    ``info.sequences``), so the two flags can differ: ``depth_norm_valid`` implies
    ``depth_valid``, not the reverse.

  The depth kind is *not* repeated per annotation (it would add a string to every one of
  possibly millions of annotations): an annotation's kind is
  ``info.sequences[images[image_id].sequence].depth_kind``, or ``info.depth_kind`` when that
  is not ``"mixed"``.
* ``categories``: one per class present, named after ``labelgen.mot.boxes.MOT_CLASSES``.
* ``info.sequences``: per sequence (depth units differ between sequences labelled by different
  teachers) its ``shard`` (path), ``dataset`` (omitted when the shard does not record it),
  ``depth_kind``, ``profile`` (the shard's labelling profile, root attribute ``profile``;
  schema v1 shards lack it and count as ``"default"``), ``depth_norm_valid`` (true when both
  constants are finite and high > low) and ``depth_norm_low`` / ``depth_norm_high``, each
  present only when finite (omitted, not null, when unknown).
* ``info.depth_kind`` / ``info.profile``: the value every sequence shares, or ``"mixed"`` when
  they differ; ``info.notes`` (a list of strings, possibly empty) then says which sequences
  have which value, and also counts annotations with ``depth_valid`` / ``depth_norm_valid``
  false and names sequences without normalisation constants.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from labelgen.atomic import atomic_write
from labelgen.errors import ConfigError, ShardError
from labelgen.mot.boxes import MOT_CLASSES
from labelgen.shard.reader import Shard, open_shard, shard_image_size

INVALID_DEPTH = 0.0  # ``depth`` / ``depth_norm`` written where the value is not valid
MIXED = "mixed"  # info.depth_kind / info.profile when sequences differ


def category_name(cls: int) -> str:
    return MOT_CLASSES.get(int(cls), f"class_{int(cls)}")


def _valid_values(values: np.ndarray) -> tuple[list[float], list[bool]]:
    """(values with non-finite ones replaced by INVALID_DEPTH, finite mask) as Python lists."""
    values = np.asarray(values)
    valid = np.isfinite(values)
    return np.where(valid, values, INVALID_DEPTH).tolist(), valid.tolist()


def sequence_folder(shard: Shard) -> str:
    """The name of the folder the shard's images are in: its ``source``'s (the folder labelled),
    else its ``sequence`` attribute."""
    source = shard.attrs.get("source")
    return Path(str(source)).name if source else shard.sequence


def _check_file_names(shard: Shard, folder: str, image_root: Path | None, notes: list[str]) -> None:
    """A ConfigError naming the first image of ``shard`` missing under the image root (``image_root``,
    else the parent of the shard's source folder); a note when there is no image root to check."""
    source = shard.attrs.get("source")
    root = Path(image_root) if image_root is not None else (Path(str(source)).parent if source else None)
    if root is None or not root.is_dir():
        notes.append(f"{shard.path}: file names not checked: no image root (pass --image-root, the folder "
                     f"containing {folder}/)")
        return
    names = [str(n) for n in shard.frames["image"]]
    missing = [n for n in names if not (root / folder / n).is_file()]
    if missing:
        raise ConfigError(
            f"{shard.path}: {len(missing)} of {len(names)} images are not under {root}: first "
            f"{root / folder / missing[0]}; pass --image-root, the folder containing {folder}/"
        )


def coco_dict(shard_paths: Iterable[str | Path], image_root: str | Path | None = None) -> dict[str, Any]:
    """The COCO-with-depth dictionary of ``shard_paths`` (see the module docstring); ``image_root``
    is the split folder the ``file_name``s are relative to (checked)."""
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    classes: set[int] = set()
    sequences: dict[str, dict[str, Any]] = {}
    paths = [Path(p) for p in shard_paths]
    if not paths:
        raise ConfigError("export-coco needs at least one shard")
    if image_root is not None and not Path(image_root).is_dir():
        raise ConfigError(f"--image-root {image_root}: no such folder")
    notes: list[str] = []
    folders: dict[str, Path] = {}
    for path in paths:
        with open_shard(path) as shard:  # checked: a broken shard is one ShardError naming it
            folder = sequence_folder(shard)
            if shard.sequence in sequences or folder in folders:
                other = sequences[shard.sequence]["shard"] if shard.sequence in sequences else folders[folder]
                raise ConfigError(f"{path}: sequence {folder} is also in {other}; file names would collide")
            folders[folder] = path
            _check_file_names(shard, folder, image_root, notes)
            sequences[shard.sequence] = _sequence_info(shard)
            _add_shard(shard, folder, images, annotations, classes)
    info: dict[str, Any] = {
        "description": "labelgen COCO-with-depth export",
        "depth_kind": _agreed(sequences, "depth_kind", "depth kinds", notes,
                              "depth values are not comparable across these sequences; read each "
                              "annotation's kind from info.sequences[<image sequence>].depth_kind"),
        "profile": _agreed(sequences, "profile", "labelling profiles", notes,
                           "labels were produced under different profiles"),
        "notes": notes,
        "sequences": sequences,
    }
    no_norm = [name for name, seq in sequences.items() if not seq["depth_norm_valid"]]
    if no_norm:
        notes.append(
            f"no depth normalisation constants for {', '.join(no_norm)}: depth_norm_valid is false "
            "for all their annotations"
        )
    bad_depth = sum(not a["depth_valid"] for a in annotations)
    bad_norm = sum(not a["depth_norm_valid"] for a in annotations)
    if bad_depth or bad_norm:
        notes.append(
            f"{bad_depth} of {len(annotations)} annotations have depth_valid false and {bad_norm} have "
            f"depth_norm_valid false; their depth / depth_norm is the placeholder {INVALID_DEPTH}"
        )
    return {
        "info": info,
        "images": images,
        "annotations": annotations,
        "categories": [{"id": c, "name": category_name(c), "supercategory": "mot"} for c in sorted(classes)],
    }


def _agreed(sequences: dict[str, dict[str, Any]], key: str, what: str, notes: list[str], why: str) -> str:
    """The ``key`` every sequence shares, else MIXED with a note on which sequence has which."""
    groups: dict[str, list[str]] = {}
    for name, seq in sequences.items():
        groups.setdefault(seq[key], []).append(name)
    if len(groups) == 1:
        return next(iter(groups))
    listed = "; ".join(f"{value}: {', '.join(names)}" for value, names in sorted(groups.items()))
    notes.append(f"{key} is {MIXED!r}: the sequences have different {what} ({listed}); {why}")
    return MIXED


def _sequence_info(shard: Shard) -> dict[str, Any]:
    low, high = shard.norm
    out: dict[str, Any] = {"shard": str(shard.path)}
    dataset = shard.attrs.get("dataset")
    if dataset is not None:
        out["dataset"] = str(dataset)
    out["depth_kind"] = shard.depth_kind.value
    out["profile"] = shard.profile
    out["depth_norm_valid"] = bool(np.isfinite(low) and np.isfinite(high) and high > low)
    if np.isfinite(low):
        out["depth_norm_low"] = low
    if np.isfinite(high):
        out["depth_norm_high"] = high
    return out


def _add_shard(shard: Shard, folder: str, images: list[dict], annotations: list[dict], classes: set[int]) -> None:
    width, height = shard_image_size(shard.attrs, shard.path)
    frames = shard.frames
    inst = shard.instances
    # open_shard checked this already; an export must never invent or drop annotations
    count, start = np.asarray(frames["instance_count"]), np.asarray(frames["instance_start"])
    expected_start = np.concatenate([[0], np.cumsum(count)[:-1]]) if count.size else count
    if int(count.sum()) != inst.num_rows or np.any(count < 0) or np.any(start != expected_start):
        raise ShardError(
            f"{shard.path}: frames/instance_count sums to {int(count.sum())} (offsets in instance_start), "
            f"instances has {inst.num_rows} rows: refusing to export"
        )
    for column in ("box", "visibility"):  # written as plain numbers: a NaN would make invalid JSON
        if not np.all(np.isfinite(inst[column])):
            raise ShardError(f"{shard.path}: instances/{column} holds non-finite values: refusing to export")
    raw = np.asarray(inst["depth"])
    depth, depth_valid = _valid_values(raw)
    # normalise clips +-inf to 0 / 1: a depth_norm is valid only where the depth is
    norm, norm_valid = _valid_values(np.where(np.isfinite(raw), shard.normalised_depth(raw), np.nan))
    for row in range(shard.num_frames):
        image_id = len(images) + 1
        images.append({
            "id": image_id,
            "file_name": f"{folder}/{frames['image'][row]}",
            "width": width,
            "height": height,
            "frame": int(frames["frame"][row]),
            "sequence": shard.sequence,
        })
        start = int(frames["instance_start"][row])
        stop = start + int(frames["instance_count"][row])
        for i in range(start, stop):
            cls = int(inst["class"][i])
            classes.add(cls)
            x, y, w, h = inst["box"][i].tolist()
            annotations.append({
                "id": len(annotations) + 1,
                "image_id": image_id,
                "bbox": [x, y, w, h],
                "area": w * h,
                "iscrowd": 0,
                "category_id": cls,
                "track_id": int(inst["track_id"][i]),
                "visibility": float(inst["visibility"][i]),
                "depth": depth[i],
                "depth_valid": depth_valid[i],
                "depth_norm": norm[i],
                "depth_norm_valid": norm_valid[i],
                "flags": int(inst["flags"][i]),
            })


def write_json_atomic(data: Any, out_file: str | Path) -> Path:
    """Write ``data`` as JSON to a temp file beside ``out_file``, then rename it into place."""
    out = Path(out_file)
    with atomic_write(out) as partial, open(partial, "w", encoding="utf-8") as f:
        json.dump(data, f, allow_nan=False)
    return out


def export_coco(shard_paths: Iterable[str | Path], out_file: str | Path, image_root: str | Path | None = None) -> dict[str, Any]:
    """Write the COCO-with-depth file of ``shard_paths`` to ``out_file``; returns the dictionary."""
    coco = coco_dict(shard_paths, image_root)
    write_json_atomic(coco, out_file)
    return coco
