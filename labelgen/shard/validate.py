"""``labelgen validate``: check a shard against its schema (schemas/shard_v<N>.json)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from schemas import load_schema


def _dtype_ok(ds: h5py.Dataset, want: str) -> bool:
    if want == "str":
        return h5py.check_string_dtype(ds.dtype) is not None
    return ds.dtype == np.dtype(want)


def _shape_ok(name: str, shape: tuple[int, ...], want: list, dims: dict[str, int], errors: list[str]) -> None:
    if len(shape) != len(want):
        errors.append(f"{name}: expected {len(want)} dimensions {tuple(want)}, got shape {shape}")
        return
    for got, sym in zip(shape, want):
        if isinstance(sym, int):
            if got != sym:
                errors.append(f"{name}: expected shape {tuple(want)}, got {shape}")
        elif sym in ("C", "h", "w"):
            continue  # free per dataset
        else:
            seen = dims.setdefault(sym, got)
            if seen != got:
                errors.append(f"{name}: dimension {sym}={got} disagrees with {sym}={seen} elsewhere")


def _check_attr(key: str, value: object, spec: dict, errors: list[str]) -> None:
    kind = spec["type"]
    if isinstance(value, bytes):
        value = value.decode()
    ok = {
        "int": lambda v: isinstance(v, (int, np.integer)),
        "float": lambda v: isinstance(v, (float, np.floating, int, np.integer)),
        "str": lambda v: isinstance(v, str),
        "json": lambda v: isinstance(v, str),
        "float_array": lambda v: isinstance(v, np.ndarray) and v.dtype.kind == "f",
        "int_array": lambda v: isinstance(v, np.ndarray) and v.dtype.kind in "iu",
    }[kind](value)
    if not ok:
        errors.append(f"attribute {key}: expected {kind}, got {type(value).__name__} {value!r:.60}")
        return
    if kind == "json":
        try:
            json.loads(value)  # type: ignore[arg-type]
        except ValueError:
            errors.append(f"attribute {key}: not valid JSON")
    if "enum" in spec and value not in spec["enum"]:
        errors.append(f"attribute {key}: {value!r} is not one of {spec['enum']}")


def validate_shard(path: Path) -> list[str]:
    """Every way ``path`` departs from its schema, as messages (empty = valid)."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        return [f"cannot open as HDF5: {exc}"]
    with f:
        errors: list[str] = []
        version = f.attrs.get("schema_version")
        if version is None:
            return ["missing root attribute schema_version: not a labelgen shard"]
        try:
            schema = load_schema(int(version))
        except ValueError as exc:
            return [str(exc)]
        for key, spec in schema["attributes"].items():
            if key not in f.attrs:
                errors.append(f"missing root attribute {key}")
            else:
                _check_attr(key, f.attrs[key], spec, errors)
        dims: dict[str, int] = dict(schema["dimensions"])
        for group, gspec in schema["groups"].items():
            if group not in f:
                if not gspec.get("optional"):
                    errors.append(f"missing group {group}")
                continue
            if "datasets" in gspec:
                for name, dspec in gspec["datasets"].items():
                    full = f"{group}/{name}"
                    if full not in f:
                        errors.append(f"missing dataset {full}")
                        continue
                    ds = f[full]
                    if not _dtype_ok(ds, dspec["dtype"]):
                        errors.append(f"{full}: expected dtype {dspec['dtype']}, got {ds.dtype}")
                    _shape_ok(full, ds.shape, dspec["shape"], dims, errors)
            if "any_dataset" in gspec:
                dspec = gspec["any_dataset"]
                for name, ds in f[group].items():
                    full = f"{group}/{name}"
                    if not _dtype_ok(ds, dspec["dtype"]):
                        errors.append(f"{full}: expected dtype {dspec['dtype']}, got {ds.dtype}")
                    _shape_ok(full, ds.shape, dspec["shape"], dims, errors)
                    for attr in dspec.get("attributes", {}):
                        if attr not in ds.attrs:
                            errors.append(f"{full}: missing attribute {attr}")
        for name, dspec in schema["datasets"].items():
            if name in f:
                ds = f[name]
                if not _dtype_ok(ds, dspec["dtype"]):
                    errors.append(f"{name}: expected dtype {dspec['dtype']}, got {ds.dtype}")
                _shape_ok(name, ds.shape, dspec["shape"], dims, errors)
            elif not dspec.get("optional"):
                errors.append(f"missing dataset {name}")
        if errors:
            return errors
        errors += _check_contents(f)
        return errors


def _check_contents(f: h5py.File) -> list[str]:
    """Invariants beyond types and shapes: ordering, offsets, histogram sums, flags."""
    errors: list[str] = []
    inst = {k: f[f"instances/{k}"][()] for k in f["instances"]}
    frames = {k: f[f"frames/{k}"][()] for k in ("frame", "instance_start", "instance_count")}
    n = inst["frame"].shape[0]
    order = np.lexsort((inst["track_id"], inst["frame"]))
    if np.any(order != np.arange(n)):
        errors.append("instances are not sorted by (frame, track_id)")
    key = np.stack([inst["frame"], inst["track_id"]], 1)
    if n and np.unique(key, axis=0).shape[0] != n:
        errors.append("instances has duplicate (frame, track_id) rows")
    start, count = frames["instance_start"], frames["instance_count"]
    if count.size and (start[0] != 0 or np.any(start[1:] != start[:-1] + count[:-1])):
        errors.append("frames/instance_start is not the running sum of instance_count")
    if int(count.sum()) != n:
        errors.append(f"frames/instance_count sums to {int(count.sum())}, instances has {n} rows")
    elif np.any(np.repeat(frames["frame"], count) != inst["frame"]):
        errors.append("instances/frame disagrees with the frame rows that point to it")
    if np.any(np.diff(frames["frame"]) <= 0):
        errors.append("frames/frame is not strictly increasing")
    hist = inst["depth_hist"]
    sums = hist.sum(1)
    if np.any(hist < -1e-6) or np.any((np.abs(sums - 1) > 1e-3) & (np.abs(sums) > 1e-6)):
        errors.append("instances/depth_hist rows must be non-negative and sum to 1 (or 0 without valid depth)")
    if np.any(inst["flags"] & ~np.uint8(0b111)):
        errors.append("instances/flags uses bits other than 0-2")
    empty = (inst["flags"] & 1).astype(bool)
    if np.any(empty != (inst["mask_pixels"] == 0)):
        errors.append("instances/flags bit 0 (empty mask) must be set exactly where mask_pixels == 0")
    box = inst["box"]
    if n and (np.any(box[:, 2:] <= 0) or np.any(box[:, :2] < 0)):
        errors.append("instances/box has non-positive width/height or negative x/y")
    size = f.attrs.get("image_size")
    if n and size is not None and len(size) == 2:
        if np.any(box[:, 0] + box[:, 2] > size[0] + 1e-3) or np.any(box[:, 1] + box[:, 3] > size[1] + 1e-3):
            errors.append("instances/box extends beyond image_size")
    scales = f.attrs.get("window_scale")
    shifts = f.attrs.get("window_shift")
    if scales is not None and shifts is not None and len(scales) != len(shifts):
        errors.append("window_scale and window_shift have different lengths")
    return errors
