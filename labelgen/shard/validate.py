"""``labelgen validate``: check a shard against its schema (schemas/shard_v<N>.json).

Three levels, each including the one before (schemas/shard_v2.md, "Validation"):

* **structure** (:func:`structure_errors`): what every reader relies on. The file opens as
  HDF5, its schema version is known, every required attribute, group and dataset is there
  with the right type, dtype and shape, the attributes parse (JSON ``teachers`` and
  ``trainer_inputs``, ``depth_kind`` a known kind, ``image_size`` two positive ints), and the
  frame table adds up (``instance_count`` sums to the instance rows, ``instance_start`` is its
  running sum; deptr-mot: the clip table is every complete clip of L frames K apart and
  ``trainer_inputs`` names the ``trainer/`` groups). It reads attributes, shapes and the (F,)
  frame offsets only, so :func:`labelgen.shard.reader.open_shard` runs it on every open.
* **contents** (``labelgen validate``, the default): invariants over the instance and frame
  tables: ordering, duplicates, frames strictly increasing, histogram sums, flag bits, boxes
  finite and within the image, track ids >= 0, the normalisation defined wherever labels are
  (a NaN normalisation with finite labels is an error), the deptr-mot clip targets.
* **deep** (``labelgen validate --deep``): every chunk of every dataset is read (so a checksum
  mismatch, a corrupt gzip chunk or a truncated chunk is found), and values are checked
  against each other and against plausible ranges (:func:`deep_errors`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from labelgen.errors import ShardError
from labelgen.shard.hdf5 import open_hdf5
from labelgen.labels import FLAG_EMPTY_MASK, FLAG_NAMES
from schemas import load_schema

# What h5py raises on a damaged file: OSError for failed reads (checksum, filter, truncation),
# KeyError for links it cannot follow, RuntimeError / ValueError / TypeError for garbage metadata.
READ_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError)

DEPTH_KINDS = ("metric", "relative_disparity", "pseudo")
PROFILES = ("default", "deptr-mot")
# deptr-mot parts of a v2 layout: required by ``validate`` in every deptr-mot shard; a reader
# (``open_shard``) requires them all once any is present, and otherwise reads the generic part.
PROFILE_ATTRS = ("clip_length", "clip_interval", "trainer_inputs", "feature_format")
PROFILE_GROUPS = ("clips", "trainer")
# The root attributes a reader needs (``open_shard``): the others (provenance such as
# config_hash, labelgen_version, input_fingerprint, source, dataset) are required by
# ``validate`` only, so a shard written before one was added still reads; any attribute that
# is present must still have its type.
READER_ATTRS = ("schema_version", "depth_kind", "depth_norm_low", "depth_norm_high", "image_size")
READER_PROFILE_ATTRS = ("clip_length", "clip_interval", "trainer_inputs")
KNOWN_FLAGS = sum(FLAG_NAMES)  # every bit labelgen.labels defines (0-2); any other is an error

# --deep plausibility limits (schemas/shard_v2.md, "Validation")
METRIC_MAX = 1e4  # metres: a metric depth d must satisfy 0 < d < METRIC_MAX (labels), 0 <= d (maps)
VALUE_MAX = 1e6  # |d| of relative disparity and pseudo depth
RELATIVE_SLACK = 0.05  # stitched relative disparity may dip below 0 by this fraction of depth_norm_high
HIST_TOLERANCE = 1e-3  # float32 histogram rows sum to 1 within this
BLOCK_BYTES = 64 << 20  # --deep reads datasets in blocks of whole chunks of about this size

_FREE = "__free__"  # key in dims listing the dimension names free per dataset


def _why(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text if isinstance(exc, OSError) else f"{type(exc).__name__}: {text}"


def _dtype_ok(ds: h5py.Dataset, want: str | list[str]) -> bool:
    if isinstance(want, list):
        return any(_dtype_ok(ds, w) for w in want)
    if want == "str":
        return h5py.check_string_dtype(ds.dtype) is not None
    return ds.dtype == np.dtype(want)


def _shape_ok(name: str, shape: tuple[int, ...], want: list, dims: dict[str, Any], errors: list[str]) -> None:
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


def _decode(value: object) -> object:
    if isinstance(value, bytes):
        return value.decode()
    return value


def _is_int(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


_TYPE_OK = {
    "int": _is_int,
    "float": lambda v: _is_int(v) or isinstance(v, (float, np.floating)),
    "str": lambda v: isinstance(v, str),
    "json": lambda v: isinstance(v, str),
    "float_array": lambda v: isinstance(v, np.ndarray) and v.dtype.kind == "f" and v.ndim == 1,
    "int_array": lambda v: isinstance(v, np.ndarray) and v.dtype.kind in "iu" and v.ndim == 1,
}


def _teachers_problem(value: Any) -> str | None:
    if not isinstance(value, dict):
        return f"expected a JSON object {{role: {{name, stand_in, options}}}}, got {type(value).__name__}"
    for role, spec in value.items():
        if not isinstance(spec, dict) or not isinstance(spec.get("name"), str):
            return f"teacher {role!r} must be an object with a string 'name'"
        for key in ("options", "checkpoints"):
            if key in spec and not isinstance(spec[key], dict):
                return f"teacher {role!r}: {key} must be an object"
        if any(not isinstance(v, str) for v in spec.get("checkpoints", {}).values()):
            return f"teacher {role!r}: checkpoints must map paths to SHA-256 strings"
    return None


def _attr_problem(name: str, value: Any) -> str | None:
    """Rules beyond the type, by attribute name (None: fine)."""
    if name == "depth_kind" and value not in DEPTH_KINDS:
        return f"{value!r} is not one of {list(DEPTH_KINDS)}"
    if name == "profile" and value not in PROFILES:
        return f"{value!r} is not one of {list(PROFILES)}"
    if name in ("image_size", "input_hw") and (value.shape != (2,) or np.any(value <= 0)):
        return f"expected two positive ints, got {value.tolist()!r:.60}"
    if name in ("window", "stride", "clip_length", "clip_interval") and value < 1:
        return f"must be >= 1, got {value}"
    if name == "teachers":
        return _teachers_problem(json.loads(value))
    if name == "trainer_inputs":
        names = json.loads(value)
        if not isinstance(names, list) or not names or any(not isinstance(n, str) for n in names):
            return f"expected a non-empty JSON list of input names, got {value!r:.60}"
    return None


def _check_attr(label: str, value: object, spec: dict, errors: list[str], name: str | None = None) -> None:
    kind = spec["type"]
    value = _decode(value)
    if not _TYPE_OK[kind](value):
        shown = value.tolist() if isinstance(value, np.ndarray) else value
        errors.append(f"attribute {label}: expected {kind}, got {type(value).__name__} {shown!r:.60}")
        return
    if kind == "json":
        try:
            json.loads(value)  # type: ignore[arg-type]
        except ValueError:
            errors.append(f"attribute {label}: not valid JSON: {value!r:.60}")
            return
    if "enum" in spec and value not in spec["enum"]:
        errors.append(f"attribute {label}: {value!r} is not one of {spec['enum']}")
        return
    problem = _attr_problem(name or label, value)
    if problem:
        errors.append(f"attribute {label}: {problem}")


def _check_dataset(full: str, ds: object, dspec: dict, dims: dict[str, Any], errors: list[str]) -> None:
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
            _check_attr(f"{full}:{attr}", ds.attrs[attr], aspec, errors, name=attr)
    for attr, aspec in dspec.get("optional_attributes", {}).items():
        if attr in ds.attrs:
            _check_attr(f"{full}:{attr}", ds.attrs[attr], aspec, errors, name=attr)


def _check_subgroup(path: str, group: object, spec: dict, dims: dict[str, Any], errors: list[str]) -> None:
    """One ``any_group`` member (e.g. trainer/480x2048) against its template."""
    if not isinstance(group, h5py.Group):
        errors.append(f"{path}: expected a group, got a dataset")
        return
    for key, aspec in spec.get("attributes", {}).items():
        if key not in group.attrs:
            errors.append(f"{path}: missing attribute {key}")
        else:
            _check_attr(f"{path}:{key}", group.attrs[key], aspec, errors, name=key)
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
            if not isinstance(group[sub], h5py.Group):
                errors.append(f"{path}/{sub}: expected a group, got a dataset")
                continue
            for name, ds in group[sub].items():
                _check_dataset(f"{path}/{sub}/{name}", ds, dspec, dims, errors)


# ---------------------------------------------------------------------------------- structure


def structure_errors(f: h5py.File, complete: bool = True) -> list[str]:
    """What every reader relies on (see the module docstring), as messages (empty = fine).

    ``complete=False`` (the readers): of the root attributes only those a reader uses
    (:data:`READER_ATTRS`) are required, and a deptr-mot shard's profile parts (``clips/``,
    ``trainer/``, ``clip_length`` ...) only when one of them is present, so that a file carrying
    only the generic layout reads as a generic shard; ``validate`` requires them all. Never
    raises: an unreadable file or object is one more message.
    """
    errors: list[str] = []
    try:
        _structure(f, complete, errors)
    except READ_ERRORS as exc:
        errors.append(f"cannot read the file's layout: {_why(exc)}")
    return errors


def _root_attrs(f: h5py.File, errors: list[str]) -> dict[str, Any]:
    attrs: dict[str, Any] = {}
    manager = f.attrs
    for key in manager.keys():
        try:
            attrs[key] = _decode(manager[key])
        except READ_ERRORS as exc:
            errors.append(f"attribute {key}: cannot read: {_why(exc)}")
    return attrs


def _structure(f: h5py.File, complete: bool, errors: list[str]) -> None:
    attrs = _root_attrs(f, errors)
    version = attrs.get("schema_version")
    if version is None:
        errors.append("missing root attribute schema_version: not a labelgen shard")
        return
    if not _is_int(version):
        errors.append(f"attribute schema_version: expected int, got {version!r:.60}")
        return
    try:
        schema = load_schema(int(version))
    except ValueError as exc:
        errors.append(str(exc))
        return
    profile = attrs.get("profile", "default")
    profile = profile if profile in PROFILES else "default"  # a bad value is reported below
    has_parts = any(k in attrs for k in PROFILE_ATTRS) or any(g in f for g in PROFILE_GROUPS)
    need_parts = complete or has_parts

    def required(spec: dict) -> bool:
        profiles = spec.get("profiles")
        if profiles is not None:
            return profile in profiles and need_parts
        return not spec.get("optional")

    for key, spec in schema["attributes"].items():
        if key in attrs:
            _check_attr(key, attrs[key], spec, errors)
        elif required(spec) and (complete or key in READER_ATTRS or key in READER_PROFILE_ATTRS):
            errors.append(f"missing root attribute {key}")
    dims: dict[str, Any] = dict(schema["dimensions"])
    dims[_FREE] = tuple(schema.get("free_dimensions", ("C", "h", "w")))
    for group, gspec in schema["groups"].items():
        if group not in f:
            if required(gspec):
                errors.append(f"missing group {group}")
            continue
        node = f[group]
        if not isinstance(node, h5py.Group):
            errors.append(f"{group}: expected a group, got a dataset")
            continue
        if "any_group" in gspec:
            for name, sub in node.items():
                _check_subgroup(f"{group}/{name}", sub, gspec["any_group"], dims, errors)
        for name, dspec in gspec.get("datasets", {}).items():
            full = f"{group}/{name}"
            if name not in node:
                errors.append(f"missing dataset {full}")
            else:
                _check_dataset(full, node[name], dspec, dims, errors)
        if "any_dataset" in gspec:
            for name, ds in node.items():
                _check_dataset(f"{group}/{name}", ds, gspec["any_dataset"], dims, errors)
    for name, dspec in schema["datasets"].items():
        if name in f:
            _check_dataset(name, f[name], dspec, dims, errors)
        elif not dspec.get("optional"):
            errors.append(f"missing dataset {name}")
    if "feature_encodings" in schema:
        _structure_feature_encodings(f, errors)
    if errors:
        return
    _structure_counts(f, errors)
    if profile == "deptr-mot" and "clips" in f and not errors:
        _structure_clips(f, attrs, errors)


# Feature encodings (schemas/shard_v2.md, "Feature encodings"): the HDF5 dtype of each.
FEATURE_ENCODING_DTYPES = {"float16": "float16", "float32": "float32", "bfloat16": "uint16", "int8": "int8"}


def _feature_groups(f: h5py.File, suffix: str = "") -> list[str]:
    """The groups present among ``features`` and ``trainer/<input>/features|aligned`` with
    ``suffix`` appended: "" the feature maps, "_scale" their int8 scales."""
    found = [f"features{suffix}"] if isinstance(f.get(f"features{suffix}"), h5py.Group) else []
    trainer = f.get("trainer")
    if isinstance(trainer, h5py.Group):
        for name, sub in trainer.items():
            if isinstance(sub, h5py.Group):
                found += [f"trainer/{name}/{kind}{suffix}" for kind in ("features", "aligned")
                          if isinstance(sub.get(f"{kind}{suffix}"), h5py.Group)]
    return found


def feature_scale_path(dataset: str) -> str:
    """``<group>_scale/<name>``: where the int8 scales of feature dataset ``<group>/<name>`` live."""
    group, _, name = dataset.strip("/").rpartition("/")
    return f"{group}_scale/{name}"


def _structure_feature_encodings(f: h5py.File, errors: list[str]) -> None:
    """Every feature map's ``encoding`` agrees with its dtype (uint16 and int8 need one); every
    int8 map names its scale dataset ``/<group>_scale/<name>``, which is float32 (F, c) with the
    map's F and c; every scale dataset belongs to an int8 map."""
    expected_scales: set[str] = set()
    for group in _feature_groups(f):
        for name, ds in f[group].items():
            full = f"{group}/{name}"
            if not isinstance(ds, h5py.Dataset) or ds.ndim != 4:
                continue  # reported by the schema check
            encoding = _decode(ds.attrs.get("encoding"))
            stored = str(ds.dtype)
            if encoding is None:
                if stored not in ("float16", "float32"):
                    errors.append(f"{full}: dtype {stored} needs an encoding attribute (bfloat16 for uint16, int8 for int8)")
                    continue
                encoding = stored
            if encoding not in FEATURE_ENCODING_DTYPES:
                continue  # reported by the attribute check
            if FEATURE_ENCODING_DTYPES[encoding] != stored:
                errors.append(f"{full}: encoding {encoding} is stored as {FEATURE_ENCODING_DTYPES[encoding]}, got dtype {stored}")
                continue
            if encoding != "int8":
                continue
            want = feature_scale_path(full)
            expected_scales.add(want)
            scale_attr = _decode(ds.attrs.get("scale"))
            if scale_attr is None:
                errors.append(f"{full}: an int8 map needs a scale attribute (/{want})")
            elif not isinstance(scale_attr, str) or scale_attr.lstrip("/") != want:
                errors.append(f"{full}: attribute scale must be /{want}, got {scale_attr!r:.60}")
            if want not in f:
                errors.append(f"{full}: its scale dataset {want} is missing")
                continue
            scale = f[want]
            if not isinstance(scale, h5py.Dataset):
                errors.append(f"{want}: expected a dataset, got a group")
            elif scale.dtype != np.float32:
                errors.append(f"{want}: expected dtype float32, got {scale.dtype}")
            elif scale.shape != ds.shape[:2]:
                errors.append(f"{want}: expected shape {ds.shape[:2]} (F, c) of {full}, got {scale.shape}")
    for group in _feature_groups(f, "_scale"):
        for name in f[group]:
            if f"{group}/{name}" not in expected_scales:
                errors.append(f"{group}/{name}: a scale dataset without an int8 map {group.removesuffix('_scale')}/{name}")


def _check_feature_scales(f: h5py.File) -> list[str]:
    """The int8 scales (small: F x c float32 per map) are finite and > 0 (structure checked their layout)."""
    errors: list[str] = []
    for group in _feature_groups(f, "_scale"):
        for name in f[group]:
            values = _read(f, f"{group}/{name}", errors)
            if values is None:
                continue
            bad = ~(np.isfinite(values) & (values > 0))
            if bad.any():
                rows = np.flatnonzero(bad.any(axis=1)) if values.ndim == 2 else np.zeros(1, int)
                errors.append(
                    f"{group}/{name}: {int(bad.sum())} int8 scales are not finite and > 0 "
                    f"(frame rows {', '.join(str(r) for r in rows[:5])}{' ...' if rows.size > 5 else ''})"
                )
    return errors


def _structure_counts(f: h5py.File, errors: list[str]) -> None:
    """The frame table adds up: every reader slices instances with it."""
    n = f["instances/frame"].shape[0]
    count = _read(f, "frames/instance_count", errors)
    start = _read(f, "frames/instance_start", errors)
    if count is None or start is None:
        return
    if np.any(count < 0):
        errors.append("frames/instance_count has negative counts")
    if int(count.sum()) != n:
        errors.append(f"frames/instance_count sums to {int(count.sum())}, instances has {n} rows")
    if count.size and (start[0] != 0 or np.any(start[1:] != start[:-1] + count[:-1])):
        errors.append("frames/instance_start is not the running sum of instance_count")
    try:
        f["frames/image"].asstr()[()]
    except READ_ERRORS as exc:
        errors.append(f"frames/image: cannot read the image names: {_why(exc)}")


def _structure_clips(f: h5py.File, attrs: dict[str, Any], errors: list[str]) -> None:
    """deptr-mot: the clip table and the trainer inputs, which the trainer indexes with."""
    length, interval = int(attrs["clip_length"]), int(attrs["clip_interval"])
    rows = _read(f, "clips/rows", errors)
    if rows is None:
        return
    num_frames = f["frames/frame"].shape[0]
    expected = np.arange(max(0, num_frames - (length - 1) * interval))[:, None] + interval * np.arange(length)[None]
    if rows.shape != expected.shape or np.any(rows != expected):
        bad = rows.size and (rows.min() < 0 or rows.max() >= num_frames)
        why = f" (frame rows outside 0..{num_frames - 1})" if bad else ""
        errors.append(
            f"clips/rows is not every complete clip of {length} frames {interval} apart over {num_frames} frames{why}"
        )
    names = json.loads(attrs["trainer_inputs"])
    groups = sorted(f["trainer"].keys()) if "trainer" in f else []
    if sorted(names) != groups:
        errors.append(f"attribute trainer_inputs {names!r} does not list the groups of trainer/ ({', '.join(groups)})")


# ---------------------------------------------------------------------------------- contents


def _read(f: h5py.File, name: str, errors: list[str]) -> np.ndarray | None:
    try:
        return f[name][()]
    except READ_ERRORS as exc:
        errors.append(f"{name}: cannot read: {_why(exc)}")
        return None


def _tables(f: h5py.File, errors: list[str]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None:
    inst = {k: _read(f, f"instances/{k}", errors) for k in f["instances"]}
    frames = {k: _read(f, f"frames/{k}", errors) for k in ("frame", "instance_start", "instance_count")}
    if any(v is None for v in (*inst.values(), *frames.values())):
        return None
    return inst, frames  # type: ignore[return-value]


def content_errors(f: h5py.File) -> list[str]:
    """The default ``validate`` checks beyond :func:`structure_errors` (run on a file that passes it)."""
    errors: list[str] = []
    try:
        tables = _tables(f, errors)
        if tables is None:
            return errors
        errors += _check_contents(f, *tables)
        errors += _check_feature_scales(f)
        profile = _decode(f.attrs.get("profile", "default"))
        if profile == "deptr-mot" and "clips" in f and "trainer" in f:
            errors += _check_trainer_contents(f)
    except READ_ERRORS as exc:
        errors.append(f"cannot read: {_why(exc)}")
    return errors


def _norm(f: h5py.File) -> tuple[float, float, str]:
    return float(f.attrs["depth_norm_low"]), float(f.attrs["depth_norm_high"]), str(_decode(f.attrs["depth_kind"]))


def _check_contents(f: h5py.File, inst: dict[str, np.ndarray], frames: dict[str, np.ndarray]) -> list[str]:
    """Invariants beyond types and shapes: ordering, histogram sums, flags, boxes, normalisation."""
    from labelgen.labels import normalise
    from teachers.base import DepthKind

    errors: list[str] = []
    n = inst["frame"].shape[0]
    order = np.lexsort((inst["track_id"], inst["frame"]))
    if np.any(order != np.arange(n)):
        errors.append("instances are not sorted by (frame, track_id)")
    key = np.stack([inst["frame"], inst["track_id"]], 1)
    if n and np.unique(key, axis=0).shape[0] != n:
        errors.append("instances has duplicate (frame, track_id) rows")
    if np.any(inst["track_id"] < 0):
        errors.append("instances/track_id has negative ids")
    count = frames["instance_count"]
    if np.any(np.repeat(frames["frame"], count) != inst["frame"]):
        errors.append("instances/frame disagrees with the frame rows that point to it")
    if np.any(np.diff(frames["frame"]) <= 0):
        errors.append("frames/frame is not strictly increasing")
    hist = inst["depth_hist"]
    sums = hist.sum(1)
    if (
        not np.all(np.isfinite(hist))
        or np.any(hist < -1e-6)
        or np.any((np.abs(sums - 1) > HIST_TOLERANCE) & (np.abs(sums) > 1e-6))
    ):
        errors.append("instances/depth_hist rows must be non-negative and sum to 1 (or 0 without valid depth)")
    if np.any(inst["flags"] & ~np.uint8(KNOWN_FLAGS)):
        errors.append(f"instances/flags uses bits other than 0-{KNOWN_FLAGS.bit_length() - 1}")
    if np.any(inst["mask_pixels"] < 0):
        errors.append("instances/mask_pixels has negative counts")
    empty = (inst["flags"] & FLAG_EMPTY_MASK).astype(bool)
    if np.any(empty != (inst["mask_pixels"] == 0)):
        errors.append("instances/flags bit 0 (empty mask) must be set exactly where mask_pixels == 0")
    box = inst["box"]
    if n and not np.all(np.isfinite(box)):
        errors.append("instances/box has non-finite coordinates")
    elif n and (np.any(box[:, 2:] <= 0) or np.any(box[:, :2] < 0)):
        errors.append("instances/box has non-positive width/height or negative x/y")
    size = f.attrs["image_size"]
    if n and np.all(np.isfinite(box)):
        if np.any(box[:, 0] + box[:, 2] > size[0] + 1e-3) or np.any(box[:, 1] + box[:, 3] > size[1] + 1e-3):
            errors.append("instances/box extends beyond image_size")
    scales, shifts = f.attrs["window_scale"], f.attrs["window_shift"]
    if len(scales) != len(shifts):
        errors.append("window_scale and window_shift have different lengths")
    elif not (np.all(np.isfinite(scales)) and np.all(np.isfinite(shifts))):
        errors.append("window_scale / window_shift hold non-finite values")
    low, high, kind = _norm(f)
    finite = np.isfinite(inst["depth"])
    if finite.any():
        probe = normalise(inst["depth"][finite][:1].astype(np.float32), low, high, DepthKind(kind))
        if not np.all(np.isfinite(probe)):
            why = "high == low, as a constant depth gives" if low == high else "NaN or high < low"
            errors.append(
                f"depth_norm_low/high = ({low:.6g}, {high:.6g}) ({why}): depth_norm is NaN for every instance "
                f"although {int(finite.sum())} labels are finite"
            )
    return errors


def _check_trainer_contents(f: h5py.File) -> list[str]:
    """deptr-mot invariants: every target points at a box of the frame its (clip, slot) names,
    every frame's boxes have one target per clip holding it, and the targets are finite and
    non-negative (0 exactly for an empty mask). The clip table itself is part of the structure."""
    errors: list[str] = []
    length = int(f.attrs["clip_length"])
    rows = f["clips/rows"][()]
    num_frames = f["frames/frame"].shape[0]
    names = json.loads(_decode(f.attrs["trainer_inputs"]))
    count = f["frames/instance_count"][()]
    start = f["frames/instance_start"][()]
    row_of_instance = np.repeat(np.arange(num_frames), count)
    per_clip = count[rows].sum()
    fmt = _decode(f.attrs["feature_format"])
    for name in names:
        g = f[f"trainer/{name}"]
        where = f"trainer/{name}"
        cols = {k: _read(f, f"{where}/targets/{k}", errors) for k in ("clip", "slot", "instance", "depth")}
        area = _read(f, f"{where}/mask_area", errors)
        if any(v is None for v in cols.values()) or area is None:
            continue
        clip, slot, inst, depth = cols["clip"], cols["slot"], cols["instance"], cols["depth"]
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
        height, width = (int(v) for v in g.attrs["input_hw"])
        if np.any(area < 0) or np.any(area > height * width):
            errors.append(f"{where}/mask_area: values must lie in [0, {height * width}]")
        elif np.any((area[inst] == 0) & (depth != 0)):
            errors.append(f"{where}/targets/depth: an empty mask must give 0, as the trainer computes")
        for sub, allowed in (("aligned", ("loss-ready", "both")), ("features", ("raw", "both"))):
            if sub in g and len(g[sub]) and fmt not in allowed:
                errors.append(f"{where}: holds {sub}/ maps, which feature_format {fmt} does not write")
    return errors


# ---------------------------------------------------------------------------------- deep


def _datasets(f: h5py.File) -> list[tuple[str, h5py.Dataset]]:
    found: list[tuple[str, h5py.Dataset]] = []
    f.visititems(lambda name, obj: found.append((name, obj)) if isinstance(obj, h5py.Dataset) else None)
    return found


def _blocks(ds: h5py.Dataset) -> list[slice]:
    """Row ranges of whole chunks (about BLOCK_BYTES each) covering ``ds``'s first axis."""
    rows = ds.shape[0]
    per_row = max(1, int(np.prod(ds.shape[1:], dtype=np.int64)) * ds.dtype.itemsize)
    step = max(1, BLOCK_BYTES // per_row)
    if ds.chunks:
        step = max(ds.chunks[0], step // ds.chunks[0] * ds.chunks[0])
    return [slice(i, min(i + step, rows)) for i in range(0, rows, step)]


class _MapCheck:
    """Range checks of one dense map dataset, block by block; one message per problem."""

    def __init__(self, name: str, what: str, kind: str, high: float) -> None:
        self.name, self.what, self.kind = name, what, kind
        self.slack = RELATIVE_SLACK * abs(high) if np.isfinite(high) else 0.0
        self.problems: dict[str, int] = {}

    def add(self, block: np.ndarray) -> None:
        values = block.astype(np.float32, copy=False)
        if self.what == "features":
            self._count("non-finite values", ~np.isfinite(values))
            return
        self._count("infinite values", np.isinf(values))
        finite = values[np.isfinite(values)]
        if self.kind == "metric":
            self._count(f"metric depth outside [0, {METRIC_MAX:g}) m", (finite < 0) | (finite >= METRIC_MAX))
        elif self.kind == "relative_disparity":
            self._count(f"relative disparity below 0 (beyond {self.slack:.3g}) or above {VALUE_MAX:g}",
                        (finite < -self.slack) | (finite > VALUE_MAX))
        else:
            self._count(f"pseudo depth beyond +-{VALUE_MAX:g}", np.abs(finite) > VALUE_MAX)

    def _count(self, problem: str, hits: np.ndarray) -> None:
        k = int(np.count_nonzero(hits))
        if k:
            self.problems[problem] = self.problems.get(problem, 0) + k

    def messages(self) -> list[str]:
        return [f"{self.name}: {k} {problem}" for problem, k in self.problems.items()]


def _map_kind(name: str) -> str | None:
    parts = name.split("/")
    if name == "depth" or (parts[0] == "trainer" and parts[-1] == "depth" and len(parts) == 3):
        return "depth"
    if parts[0] == "features" or (parts[0] == "trainer" and len(parts) == 4 and parts[2] in ("aligned", "features")):
        return "features"
    return None


def deep_errors(f: h5py.File) -> list[str]:
    """``validate --deep``: every chunk of every dataset read, and values checked (schemas/shard_v2.md).

    * every dataset is read whole, in blocks of chunks: an unreadable chunk (checksum mismatch,
      corrupt gzip stream, truncated data) is an error naming the dataset and its rows;
    * labels (``instances/``): ``depth`` and ``depth_median`` finite wherever ``mask_pixels``
      > 0 (deptr-mot: ``depth`` finite everywhere, 0 for an empty mask); finite labels within
      the kind's range: metric 0 < d < 1e4 m; relative disparity >= -5 % of depth_norm_high
      (stitched windows may dip below 0) and <= 1e6; pseudo |d| <= 1e6; ``depth_hist`` rows sum to
      1 wherever the label is finite (0 where it is not); ``visibility`` finite in [0, 1];
      ``mask_pixels`` at most the image's pixels (default profile); metric normalisation
      constants within [0, 1e4);
    * depth maps (``depth``, ``trainer/<input>/depth``): no infinite value; finite values
      within the kind's range (metric: [0, 1e4) m, 0 and NaN meaning no reading);
    * feature maps (``features/``, ``trainer/<input>/aligned|features``): finite (bfloat16
      decoded first; int8 maps are finite by construction, their scales are checked by contents).
    """
    errors: list[str] = []
    try:
        low, high, kind = _norm(f)
        for name, ds in _datasets(f):
            errors += _read_every_chunk(name, ds, kind, high)
        tables = _tables(f, [])
        if tables is not None:
            errors += _check_labels(f, tables[0], low, high, kind)
    except READ_ERRORS as exc:
        errors.append(f"cannot read: {_why(exc)}")
    return errors


def _read_every_chunk(name: str, ds: h5py.Dataset, kind: str, high: float) -> list[str]:
    if ds.shape is None:
        return []  # an empty (null dataspace) dataset: nothing to read
    if ds.ndim == 0 or ds.shape[0] == 0:
        try:
            ds[()]
        except READ_ERRORS as exc:
            return [f"{name}: cannot read: {_why(exc)}"]
        return []
    bfloat16 = ds.dtype == np.uint16 and _decode(ds.attrs.get("encoding")) == "bfloat16"
    what = _map_kind(name) if ds.dtype.kind == "f" or bfloat16 else None
    check = _MapCheck(name, what, kind, high) if what else None
    bad: list[str] = []
    blocks = _blocks(ds)
    step = ds.chunks[0] if ds.chunks else 1
    for rows in blocks:
        try:
            parts = [ds[rows]]
        except READ_ERRORS:  # find the chunks at fault, one chunk row at a time
            parts = []
            for i in range(rows.start, rows.stop, step):
                part = slice(i, min(i + step, rows.stop))
                try:
                    parts.append(ds[part])
                except READ_ERRORS as exc:
                    bad.append(f"rows {part.start}..{part.stop - 1}: {_why(exc)}")
        if check is not None:
            for block in parts:
                check.add((block.astype(np.uint32) << np.uint32(16)).view(np.float32) if bfloat16 else block)
    out = check.messages() if check is not None else []
    if bad:
        chunks = -(-ds.shape[0] // step)
        more = f" ({len(bad)} of {chunks} chunk rows; first: {bad[0]})" if len(bad) > 1 else f" ({bad[0]})"
        out.insert(0, f"{name}: cannot read every chunk{more}")
    return out


def _label_range(kind: str, high: float) -> tuple[str, Any]:
    if kind == "metric":
        return f"outside (0, {METRIC_MAX:g}) m", lambda d: (d <= 0) | (d >= METRIC_MAX)
    if kind == "relative_disparity":
        slack = RELATIVE_SLACK * abs(high) if np.isfinite(high) else 0.0
        return (f"below 0 (beyond {slack:.3g}) or above {VALUE_MAX:g}",
                lambda d: (d < -slack) | (d > VALUE_MAX))
    return f"beyond +-{VALUE_MAX:g}", lambda d: np.abs(d) > VALUE_MAX


def _check_labels(f: h5py.File, inst: dict[str, np.ndarray], low: float, high: float, kind: str) -> list[str]:
    errors: list[str] = []
    deptr = _decode(f.attrs.get("profile", "default")) == "deptr-mot"
    depth, median, pixels = inst["depth"], inst["depth_median"], inst["mask_pixels"]
    has_mask = pixels > 0
    for col, values in (("depth", depth), ("depth_median", median)):
        bad = has_mask & ~np.isfinite(values)
        if bad.any():
            errors.append(f"instances/{col}: {int(bad.sum())} non-finite labels where mask_pixels > 0 (the depth was valid)")
    if deptr:
        if not np.all(np.isfinite(depth)):
            errors.append("instances/depth: deptr-mot labels must be finite (0 for an empty mask)")
        elif np.any(~has_mask & (depth != 0)):
            errors.append("instances/depth: deptr-mot labels must be 0 for an empty mask (flag bit 0), as the trainer")
    labelled = has_mask if deptr else np.isfinite(depth)  # rows with a real label (deptr: 0 for empty)
    what, outside = _label_range(kind, high)
    for col, values in (("depth", depth), ("depth_median", median)):
        rows = labelled & np.isfinite(values)
        k = int(np.count_nonzero(outside(values[rows].astype(np.float64))))
        if k:
            errors.append(f"instances/{col}: {k} {kind} labels {what}")
    sums = inst["depth_hist"].sum(1)
    missing = labelled & np.isfinite(depth) & (np.abs(sums - 1) > HIST_TOLERANCE)
    if missing.any():
        errors.append(
            f"instances/depth_hist: {int(missing.sum())} rows with a finite label do not sum to 1 "
            "(all-zero histograms: the normalisation range is empty)"
        )
    stray = ~np.isfinite(depth) & (np.abs(sums) > 1e-6)
    if stray.any():
        errors.append(f"instances/depth_hist: {int(stray.sum())} rows without a finite label are not all zero")
    vis = inst["visibility"]
    if not np.all(np.isfinite(vis)) or np.any((vis < 0) | (vis > 1)):
        errors.append("instances/visibility: values must be finite and in [0, 1]")
    width, height = (int(v) for v in f.attrs["image_size"])
    if not deptr and np.any(pixels > width * height):
        errors.append(f"instances/mask_pixels: counts above the image's {width * height} pixels")
    if kind == "metric":
        for key, value in (("depth_norm_low", low), ("depth_norm_high", high)):
            if np.isfinite(value) and not 0 <= value < METRIC_MAX:
                errors.append(f"attribute {key}: {value:.6g} m is outside [0, {METRIC_MAX:g}) m")
    return errors


# ---------------------------------------------------------------------------------- entry point


def validate_shard(path: str | Path, deep: bool = False) -> list[str]:
    """Every way ``path`` departs from its schema, as messages (empty = valid).

    ``deep=True`` (``labelgen validate --deep``) also reads every chunk of every dataset and
    checks value ranges and cross-dataset consistency (:func:`deep_errors`). Never raises for a
    bad file.
    """
    path = Path(path)
    try:
        f = open_hdf5(path)
    except ShardError as exc:
        return [str(exc)]
    with f:
        errors = structure_errors(f)
        if errors:
            return errors
        errors += content_errors(f)
        if deep:
            errors += deep_errors(f)
        return errors
