"""COCO-with-depth export of shards.

``export_coco(shards, out_file)`` writes one COCO detection file for all shards:

* ``images``: ``id`` (1-based, in shard then frame order), ``file_name`` =
  ``<sequence>/<frames.image>`` (e.g. ``MOT17-02-FRCNN/img1/000001.jpg``, relative to the
  split folder), ``width``, ``height`` (pixels), ``frame`` (gt frame number), ``sequence``.
* ``annotations``: ``id``, ``image_id``, ``bbox`` (x, y, w, h pixels), ``area`` (w * h),
  ``iscrowd`` 0, ``category_id`` (the gt class), ``track_id``, ``visibility``, ``depth`` (units
  of the sequence's ``depth_kind``), ``depth_norm`` ([0, 1], 0 = near), ``flags`` (bit flags of
  the shard). A depth without a valid value (NaN in the shard) is ``null``.
* ``categories``: one per class present, named after ``labelgen.mot.boxes.MOT_CLASSES``.
* ``info.sequences``: per sequence its ``depth_kind``, ``depth_norm_low``/``high`` and shard,
  since depth units differ between sequences labelled by different teachers.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from labelgen.atomic import atomic_write
from labelgen.errors import ConfigError
from labelgen.mot.boxes import MOT_CLASSES
from labelgen.shard.reader import Shard, image_size, open_shard

def category_name(cls: int) -> str:
    return MOT_CLASSES.get(int(cls), f"class_{int(cls)}")


def _finite_or_none(values: np.ndarray) -> list[float | None]:
    return [v if np.isfinite(v) else None for v in values.tolist()]


def coco_dict(shard_paths: Iterable[str | Path]) -> dict[str, Any]:
    """The COCO-with-depth dictionary of ``shard_paths`` (see the module docstring)."""
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    classes: set[int] = set()
    sequences: dict[str, dict[str, Any]] = {}
    paths = [Path(p) for p in shard_paths]
    if not paths:
        raise ConfigError("export-coco needs at least one shard")
    for path in paths:
        with open_shard(path) as shard:
            if shard.sequence in sequences:
                raise ConfigError(
                    f"{path}: sequence {shard.sequence} is also in {sequences[shard.sequence]['shard']}; "
                    "file names would collide"
                )
            sequences[shard.sequence] = _sequence_info(shard)
            _add_shard(shard, images, annotations, classes)
    return {
        "info": {"description": "labelgen COCO-with-depth export", "sequences": sequences},
        "images": images,
        "annotations": annotations,
        "categories": [{"id": c, "name": category_name(c), "supercategory": "mot"} for c in sorted(classes)],
    }


def _sequence_info(shard: Shard) -> dict[str, Any]:
    low, high = shard.norm
    return {
        "shard": str(shard.path),
        "dataset": shard.attrs.get("dataset"),
        "depth_kind": shard.depth_kind.value,
        "depth_norm_low": low if np.isfinite(low) else None,
        "depth_norm_high": high if np.isfinite(high) else None,
    }


def _add_shard(shard: Shard, images: list[dict], annotations: list[dict], classes: set[int]) -> None:
    width, height = image_size(shard.attrs, shard.path)
    frames = shard.frames
    inst = shard.instances
    depth_norm = shard.normalised_depth(inst["depth"])
    for row in range(shard.num_frames):
        image_id = len(images) + 1
        images.append({
            "id": image_id,
            "file_name": f"{shard.sequence}/{frames['image'][row]}",
            "width": width,
            "height": height,
            "frame": int(frames["frame"][row]),
            "sequence": shard.sequence,
        })
        start = int(frames["instance_start"][row])
        stop = start + int(frames["instance_count"][row])
        boxes = inst["box"][start:stop]
        depth = _finite_or_none(inst["depth"][start:stop])
        norm = _finite_or_none(depth_norm[start:stop])
        for k, i in enumerate(range(start, stop)):
            cls = int(inst["class"][i])
            classes.add(cls)
            x, y, w, h = boxes[k].tolist()
            annotations.append({
                "id": len(annotations) + 1,
                "image_id": image_id,
                "bbox": [x, y, w, h],
                "area": w * h,
                "iscrowd": 0,
                "category_id": cls,
                "track_id": int(inst["track_id"][i]),
                "visibility": float(inst["visibility"][i]),
                "depth": depth[k],
                "depth_norm": norm[k],
                "flags": int(inst["flags"][i]),
            })


def write_json_atomic(data: Any, out_file: str | Path) -> Path:
    """Write ``data`` as JSON to a temp file beside ``out_file``, then rename it into place."""
    out = Path(out_file)
    with atomic_write(out) as partial, open(partial, "w", encoding="utf-8") as f:
        json.dump(data, f, allow_nan=False)
    return out


def export_coco(shard_paths: Iterable[str | Path], out_file: str | Path) -> dict[str, Any]:
    """Write the COCO-with-depth file of ``shard_paths`` to ``out_file``; returns the dictionary."""
    coco = coco_dict(shard_paths)
    write_json_atomic(coco, out_file)
    return coco
