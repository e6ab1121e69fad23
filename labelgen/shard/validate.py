"""``labelgen validate``: check a shard against its schema (schemas/shard_v<N>.json)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from schemas import load_schema


def _dtype_ok(ds: h5py.Dataset, want: str | list[str]) -> bool:
    if isinstance(want, list):
        return any(_dtype_ok(ds, w) for w in want)
    if want == "str":
        return h5py.check_string_dtype(ds.dtype) is not None
    return ds.dtype == np.dtype(want)


_FREE = "__free__"  # key in dims listing the dimension names free per dataset


def _shape_ok(name: str, shape: tuple[int, ...], want: list, dims: dict[str, int], errors: list[str]) -> None:
    if len(shape) != len(want):
        errors.append(f"{name}: expected {len(want)} dimensions {tuple(want)}, got shape {shape}")
        return
    for got, sym in zip(shape, want):
        if isinstance(sym, int):
            if got != sym:
                errors.append(f"{name}: expected shape {tuple(want)}, got {shape}")
        elif sym in dims.get(_FREE, ("C", "h", "w")):
            continue  # free per dataset (v1: C channels; v2: c channels, C clips)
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
        profile = f.attrs.get("profile", "default")
        profile = profile.decode() if isinstance(profile, bytes) else profile
        for key, spec in schema["attributes"].items():
            if key not in f.attrs:
                if profile in spec.get("profiles", [profile]):
                    errors.append(f"missing root attribute {key}")
            else:
                _check_attr(key, f.attrs[key], spec, errors)
        dims: dict = dict(schema["dimensions"])
        dims[_FREE] = tuple(schema.get("free_dimensions", ("C", "h", "w")))
        for group, gspec in schema["groups"].items():
            if group not in f:
                if not gspec.get("optional") or profile in gspec.get("profiles", []):
                    errors.append(f"missing group {group}")
                continue
            if "any_group" in gspec:
                for name, sub in f[group].items():
                    _check_subgroup(f"{group}/{name}", sub, gspec["any_group"], dims, errors)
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
        if profile == "deptr-mot" and not errors:
            errors += _check_trainer_contents(f)
        return errors


def _check_dataset(full: str, ds: object, dspec: dict, dims: dict[str, int], errors: list[str]) -> None:
    if not isinstance(ds, h5py.Dataset):
        errors.append(f"{full}: expected a dataset, got a group")
        return
    if not _dtype_ok(ds, dspec["dtype"]):
        errors.append(f"{full}: expected dtype {dspec['dtype']}, got {ds.dtype}")
    _shape_ok(full, ds.shape, dspec["shape"], dims, errors)
    for attr, aspec in dspec.get("attributes", {}).items():
        if attr not in ds.attrs:
            errors.append(f"{full}: missing attribute {attr}")
        else:
            _check_attr(f"{full}:{attr}", ds.attrs[attr], aspec, errors)


def _check_subgroup(path: str, group: object, spec: dict, dims: dict[str, int], errors: list[str]) -> None:
    """One ``any_group`` member (e.g. trainer/480x2048) against its template."""
    if not isinstance(group, h5py.Group):
        errors.append(f"{path}: expected a group")
        return
    for key, aspec in spec.get("attributes", {}).items():
        if key not in group.attrs:
            errors.append(f"{path}: missing attribute {key}")
        else:
            _check_attr(f"{path}:{key}", group.attrs[key], aspec, errors)
    for name, dspec in spec.get("datasets", {}).items():
        if name not in group:
            errors.append(f"missing dataset {path}/{name}")
        else:
            _check_dataset(f"{path}/{name}", group[name], dspec, dims, errors)
    local = dict(dims)  # h, w of optional maps are free per dataset; C, L, F, N must agree
    for name, dspec in spec.get("optional_datasets", {}).items():
        if name in group:
            _check_dataset(f"{path}/{name}", group[name], dspec, local, errors)
    for sub, dspec in spec.get("any_dataset_in", {}).items():
        if sub in group:
            for name, ds in group[sub].items():
                _check_dataset(f"{path}/{sub}/{name}", ds, dspec, dims, errors)


def _check_trainer_contents(f: h5py.File) -> list[str]:
    """deptr-mot invariants: the clip table follows (L, K), every target points at a box of the
    frame its (clip, slot) names, every frame's boxes have one target per clip holding it, and
    the targets are finite and non-negative (0 exactly for an empty mask)."""
    errors: list[str] = []
    length, interval = int(f.attrs["clip_length"]), int(f.attrs["clip_interval"])
    rows = f["clips/rows"][()]
    num_frames = f["frames/frame"].shape[0]
    expected = np.arange(max(0, num_frames - (length - 1) * interval))[:, None] + interval * np.arange(length)[None]
    if rows.shape != expected.shape or np.any(rows != expected):
        errors.append(f"clips/rows is not every complete clip of {length} frames {interval} apart over {num_frames} frames")
        return errors
    try:
        names = json.loads(f.attrs["trainer_inputs"])
    except (TypeError, ValueError):
        return ["attribute trainer_inputs: not a JSON list"]
    if not isinstance(names, list) or sorted(map(str, names)) != sorted(f["trainer"].keys()):
        errors.append(f"attribute trainer_inputs {names!r} does not list the groups of trainer/ ({', '.join(f['trainer'])})")
        return errors
    count = f["frames/instance_count"][()]
    start = f["frames/instance_start"][()]
    row_of_instance = np.repeat(np.arange(num_frames), count)
    per_clip = count[rows].sum()
    fmt = f.attrs["feature_format"]
    for name in names:
        g = f[f"trainer/{name}"]
        clip, slot = g["targets/clip"][()], g["targets/slot"][()]
        inst, depth = g["targets/instance"][()], g["targets/depth"][()]
        where = f"trainer/{name}"
        if clip.size != per_clip:
            errors.append(f"{where}/targets has {clip.size} rows, the clips hold {per_clip} boxes")
            continue
        if np.any((clip < 0) | (clip >= rows.shape[0])) or np.any((slot < 0) | (slot >= length)) or np.any(
            (inst < 0) | (inst >= row_of_instance.size)
        ):
            errors.append(f"{where}/targets: clip, slot or instance out of range")
            continue
        if np.any(row_of_instance[inst] != rows[clip, slot]):
            errors.append(f"{where}/targets: an instance is not a box of the frame its (clip, slot) names")
        want = np.concatenate([np.arange(start[r], start[r] + count[r]) for r in rows.ravel()]) if per_clip else inst
        if np.any(inst != want):
            errors.append(f"{where}/targets: rows are not every box of every (clip, slot), in order")
        if not np.all(np.isfinite(depth)) or np.any(depth < 0):
            errors.append(f"{where}/targets/depth: values must be finite and >= 0")
        area = g["mask_area"][()]
        height, width = (int(v) for v in g.attrs["input_hw"])
        if np.any(area < 0) or np.any(area > height * width):
            errors.append(f"{where}/mask_area: values must lie in [0, {height * width}]")
        elif np.any((area[inst] == 0) & (depth != 0)):
            errors.append(f"{where}/targets/depth: an empty mask must give 0, as the trainer computes")
        for sub, allowed in (("aligned", ("loss-ready", "both")), ("features", ("raw", "both"))):
            if sub in g and len(g[sub]) and fmt not in allowed:
                errors.append(f"{where}: holds {sub}/ maps, which feature_format {fmt} does not write")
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
