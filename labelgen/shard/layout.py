"""The structure of a shard, checked against its schema (schemas/shard_v<N>.json): what every
reader relies on (:func:`structure_errors`). ``labelgen validate`` adds the contents and the deep
checks (:mod:`labelgen.shard.contents`); :mod:`labelgen.shard.validate` runs them all.

The file opens as HDF5, its schema version is known, every required attribute, group and dataset
is there with the right type, dtype and shape (a profile's own parts when the shard is that
profile's: the schema's entries marked with its name, a plugin profile's ``schema_section``),
the attributes parse (JSON ``teachers`` and ``trainer_inputs``, ``depth_kind`` a known kind,
``image_size`` two positive ints, ``profile`` a known profile), and the frame table adds up;
the clip part (``clips/``, ``trainer/``) is every complete clip of L frames K apart, its
``trainer_inputs`` naming the ``trainer/`` groups. It reads attributes, shapes and the (F,)
frame offsets only, so :func:`labelgen.shard.reader.open_shard` runs it on every open.
"""

from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

from labelgen.errors import ConfigError
from labelgen.shard.encoding import ENCODING_SIDES, FEATURE_ENCODING_DTYPES, SIDES, side_path
from labelgen.profiles.registry import profile_names, profile_schema
from schemas import GENERIC_PROFILE, load_schema

# What h5py raises on a damaged file: OSError for failed reads (checksum, filter, truncation),
# KeyError for links it cannot follow, RuntimeError / ValueError / TypeError for garbage metadata.
READ_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError)

DEPTH_KINDS = ("metric", "relative_disparity", "pseudo")
# A profile's own parts of the layout (the schema's entries that name the profiles writing them, a
# plugin profile's schema_section) are required by ``validate`` in every shard of that profile; a
# reader (``open_shard``) requires them all once any is present, and otherwise reads the generic part.
# The root attributes a reader needs (``open_shard``): the others (provenance such as
# config_hash, labelgen_version, input_fingerprint, source, dataset) are required by
# ``validate`` only, so a shard written before one was added still reads; any attribute that
# is present must still have its type.
READER_ATTRS = ("schema_version", "depth_kind", "depth_norm_low", "depth_norm_high", "image_size")
READER_PROFILE_ATTRS = ("clip_length", "clip_interval", "trainer_inputs")


_FREE = "__free__"  # key in dims listing the dimension names free per dataset


def why(exc: BaseException) -> str:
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


def decode_attr(value: object) -> object:
    if isinstance(value, bytes):
        return value.decode()
    return value


def is_int(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


_TYPE_OK = {
    "int": is_int,
    "float": lambda v: is_int(v) or isinstance(v, (float, np.floating)),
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
    if name == "profile" and value not in profile_names():
        return (f"{value!r} is not a known profile (known: {', '.join(profile_names())}; a plugin's shards validate "
                "where the plugin is installed)")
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
    value = decode_attr(value)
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


def read_or_report(f: h5py.File, name: str, errors: list[str]) -> np.ndarray | None:
    try:
        return f[name][()]
    except READ_ERRORS as exc:
        errors.append(f"{name}: cannot read: {why(exc)}")
        return None



# ---------------------------------------------------------------------------------- structure


def structure_errors(f: h5py.File, complete: bool = True) -> list[str]:
    """What every reader relies on (see the module docstring), as messages (empty = fine).

    ``complete=False`` (the readers): of the root attributes only those a reader uses
    (:data:`READER_ATTRS`) are required, and a profile's own parts (e.g. deptr-mot's ``clips/``,
    ``trainer/``, ``clip_length`` ...) only when one of them is present, so that a file carrying
    only the generic layout reads as a generic shard; ``validate`` requires them all. Never
    raises: an unreadable file or object is one more message.
    """
    errors: list[str] = []
    try:
        _structure(f, complete, errors)
    except READ_ERRORS as exc:
        errors.append(f"cannot read the file's layout: {why(exc)}")
    return errors


def _root_attrs(f: h5py.File, errors: list[str]) -> dict[str, Any]:
    attrs: dict[str, Any] = {}
    manager = f.attrs
    for key in manager.keys():
        try:
            attrs[key] = decode_attr(manager[key])
        except READ_ERRORS as exc:
            errors.append(f"attribute {key}: cannot read: {why(exc)}")
    return attrs


def _structure(f: h5py.File, complete: bool, errors: list[str]) -> None:
    attrs = _root_attrs(f, errors)
    version = attrs.get("schema_version")
    if version is None:
        errors.append("missing root attribute schema_version: not a labelgen shard")
        return
    if not is_int(version):
        errors.append(f"attribute schema_version: expected int, got {version!r:.60}")
        return
    try:
        schema = load_schema(int(version))
    except ValueError as exc:
        errors.append(str(exc))
        return
    profile = attrs.get("profile", GENERIC_PROFILE)
    profile = profile if profile in profile_names() else GENERIC_PROFILE  # a bad value is reported below
    schema = with_profile_section(schema, profile)
    parts = profile_parts(schema)
    has_parts = any(k in attrs for k in parts["attributes"]) or any(g in f for g in parts["groups"])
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
    if "clips" in f and not errors:
        _structure_clips(f, attrs, errors)


def with_profile_section(schema: dict, profile: str) -> dict:
    """``schema`` with the plugin profile ``profile``'s section merged in, each of its entries marked
    as that profile's (:func:`labelgen.profiles.registry.profile_schema`); the built-ins' sections
    are in the schema file already."""
    try:
        section = profile_schema(profile)
    except ConfigError:
        return schema  # a broken plugin: using it says so; its shards get the generic checks
    if not section:
        return schema
    merged = {key: dict(value) if isinstance(value, dict) else value for key, value in schema.items()}
    for kind in ("attributes", "groups", "datasets"):
        for name, spec in section.get(kind, {}).items():
            merged.setdefault(kind, {})[name] = dict(spec) | {"profiles": [profile]}
    return merged


def profile_parts(schema: dict) -> dict[str, tuple[str, ...]]:
    """The root attributes and groups of ``schema`` that belong to a profile (entries naming ``profiles``)."""
    return {kind: tuple(name for name, spec in schema.get(kind, {}).items() if "profiles" in spec)
            for kind in ("attributes", "groups")}


def feature_groups(f: h5py.File, suffix: str = "") -> list[str]:
    """The groups present among ``features`` and ``trainer/<input>/features|aligned`` with
    ``suffix`` appended: "" the feature maps, "_scale" / "_step" their encodings' side datasets."""
    found = [f"features{suffix}"] if isinstance(f.get(f"features{suffix}"), h5py.Group) else []
    trainer = f.get("trainer")
    if isinstance(trainer, h5py.Group):
        for name, sub in trainer.items():
            if isinstance(sub, h5py.Group):
                found += [f"trainer/{name}/{kind}{suffix}" for kind in ("features", "aligned")
                          if isinstance(sub.get(f"{kind}{suffix}"), h5py.Group)]
    return found


def _structure_feature_encodings(f: h5py.File, errors: list[str]) -> None:
    """Every feature map's ``encoding`` agrees with its dtype (uint16 and int8 need one); every
    map of an encoding with side datasets (int8: scale; int8-token: scale and step) names each
    ``/<group><suffix>/<name>`` by its attribute, of the side's dtype and shape (F, c) or (F, h, w)
    with the map's F, c, h, w; every side dataset belongs to a map that needs it."""
    expected: set[str] = set()
    for group in feature_groups(f):
        for name, ds in f[group].items():
            full = f"{group}/{name}"
            if not isinstance(ds, h5py.Dataset) or ds.ndim != 4:
                continue  # reported by the schema check
            encoding = decode_attr(ds.attrs.get("encoding"))
            stored = str(ds.dtype)
            if encoding is None:
                if stored not in ("float16", "float32"):
                    errors.append(f"{full}: dtype {stored} needs an encoding attribute (bfloat16 for uint16, int8 or "
                                  "int8-token for int8)")
                    continue
                encoding = stored
            if encoding not in FEATURE_ENCODING_DTYPES:
                continue  # reported by the attribute check
            if FEATURE_ENCODING_DTYPES[encoding] != stored:
                errors.append(f"{full}: encoding {encoding} is stored as {FEATURE_ENCODING_DTYPES[encoding]}, got dtype {stored}")
                continue
            for side in ENCODING_SIDES.get(encoding, ()):
                want = side_path(full, side)
                expected.add(want)
                _check_side(f, ds, full, encoding, side, want, errors)
    for side in SIDES:
        for group in feature_groups(f, side.suffix):
            for name in f[group]:
                if f"{group}/{name}" not in expected:
                    errors.append(f"{group}/{name}: a {side.attr} dataset without a map {group.removesuffix(side.suffix)}/{name} "
                                  f"that needs it")


def _check_side(f: h5py.File, ds: h5py.Dataset, full: str, encoding: str, side: Any, want: str, errors: list[str]) -> None:
    attr = decode_attr(ds.attrs.get(side.attr))
    if attr is None:
        errors.append(f"{full}: an {encoding} map needs a {side.attr} attribute (/{want})")
    elif not isinstance(attr, str) or attr.lstrip("/") != want:
        errors.append(f"{full}: attribute {side.attr} must be /{want}, got {attr!r:.60}")
    if want not in f:
        errors.append(f"{full}: its {side.attr} dataset {want} is missing")
        return
    values = f[want]
    shape = side.shape(ds.shape)
    if not isinstance(values, h5py.Dataset):
        errors.append(f"{want}: expected a dataset, got a group")
    elif values.dtype != side.dtype:
        errors.append(f"{want}: expected dtype {side.dtype}, got {values.dtype}")
    elif values.shape != shape:
        errors.append(f"{want}: expected shape {shape} ({'F, c' if side.over == 'channels' else 'F, h, w'}) of {full}, "
                      f"got {values.shape}")


def check_feature_scales(f: h5py.File) -> list[str]:
    """The int8 scales and int8-token steps (small: one value per frame and channel or position)
    are finite and > 0 (structure checked their layout)."""
    errors: list[str] = []
    for side in SIDES:
        for group in feature_groups(f, side.suffix):
            for name in f[group]:
                values = read_or_report(f, f"{group}/{name}", errors)
                if values is None:
                    continue
                bad = ~(np.isfinite(values) & (values > 0))
                if bad.any():
                    rows = np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1)) if values.ndim >= 2 else np.zeros(1, int)
                    errors.append(
                        f"{group}/{name}: {int(bad.sum())} of its {side.attr}s are not finite and > 0 "
                        f"(frame rows {', '.join(str(r) for r in rows[:5])}{' ...' if rows.size > 5 else ''})"
                    )
    return errors


def _structure_counts(f: h5py.File, errors: list[str]) -> None:
    """The frame table adds up: every reader slices instances with it."""
    n = f["instances/frame"].shape[0]
    count = read_or_report(f, "frames/instance_count", errors)
    start = read_or_report(f, "frames/instance_start", errors)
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
        errors.append(f"frames/image: cannot read the image names: {why(exc)}")


def _structure_clips(f: h5py.File, attrs: dict[str, Any], errors: list[str]) -> None:
    """The clip part (deptr-mot's): the clip table and the trainer inputs, which the trainer indexes with."""
    length, interval = int(attrs["clip_length"]), int(attrs["clip_interval"])
    rows = read_or_report(f, "clips/rows", errors)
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


