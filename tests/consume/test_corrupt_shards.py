"""Corrupt shards x every consumer: one clear error naming the file, never a traceback, never a
silent success on a file whose structure is broken; ``validate`` (``--deep`` where only data
chunks are damaged) reports INVALID for every one.

Two valid base shards are written by the pipeline on the demo sequence (``file`` depth and
masks): a default-profile one with ``--save-depth`` (gzip depth maps) and a feature map added,
and a deptr-mot one (native trainer input, clip depths saved). Each case below damages a copy.

Kinds of case:

* ``structure``: what every reader relies on is broken (truncations, zeroed header, missing or
  mistyped datasets and attributes, attributes that do not parse, offsets that do not add up,
  a broken clip table). Every consumer must refuse it with one ShardError / ``error:`` line,
  and ``validate`` must say INVALID.
* ``content``: the layout is readable but an invariant fails (a NaN normalisation, unsorted
  rows, a box beyond the image, targets pointing nowhere). ``validate`` says INVALID; the
  consumers may read it (each case says which must refuse) but never raise a traceback.
* ``data``: bytes inside raw data chunks are damaged. With HDF5's fletcher32 checksum (the
  writer's default) or gzip, the chunk's read fails, and a consumer reading it must give a
  ShardError naming the file and the dataset; without a checksum, an uncompressed flip reads
  back as a wrong value that only ``validate --deep``'s range checks see. ``validate --deep``
  must say INVALID either way.
"""

from __future__ import annotations

import dataclasses
import functools
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.dataset import ShardWindowDataset
from labelgen.errors import ShardError
from labelgen.export import export_coco
from labelgen.pipeline import DeptrMotProfile, RunConfig, run_dataset
from labelgen.shard.reader import open_shard
from labelgen.shard.validate import validate_shard

pytest.importorskip("matplotlib")

FEATURE = "layer_4"
CONSUMERS = ("open_shard", "dataset", "export_coco", "preview", "inspect")
ALL_CONSUMERS = (*CONSUMERS, "validate", "validate_deep")


# ------------------------------------------------------------------------------- base shards


@pytest.fixture(scope="module")
def bases(demo_root, tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("corrupt_bases")
    summary = run_dataset(
        demo_root, out / "default", RunConfig(depth="file", segmenter="file", save_depth=True), progress=False
    )
    assert [r.status for r in summary.results] == ["done"], summary
    default = out / "default.h5"
    shutil.copy(out / "default" / "DEMO-01.h5", default)
    with h5py.File(default, "r+") as f:  # a feature map as the writer stores one: one frame per chunk
        frames = f["frames/frame"].shape[0]
        values = np.random.default_rng(0).normal(0, 1, (frames, 8, 6, 8)).astype(np.float16)
        checksum = {"fletcher32": True} if f["instances/depth"].fletcher32 else {}
        ds = f.create_dataset(f"features/{FEATURE}", data=values, chunks=(1, 8, 6, 8), **checksum)
        ds.attrs["stride"] = 16.0
    config = RunConfig(depth="file", segmenter="file", save_depth=True, profile=DeptrMotProfile(trainer_inputs=("native",)))
    summary = run_dataset(demo_root, out / "deptr", config, progress=False)
    assert [r.status for r in summary.results] == ["done"], summary
    plain = without_checksums(default, out / "plain.h5")
    return {"default": default, "deptr": out / "deptr" / "DEMO-01.h5", "plain": plain}


def without_checksums(src: Path, dst: Path) -> Path:
    """A copy of ``src`` as a writer without HDF5 checksums writes it: tables contiguous, maps
    chunked and gzip-compressed as before, no fletcher32 anywhere."""
    with h5py.File(src, "r") as a, h5py.File(dst, "w") as b:
        b.attrs.update(a.attrs)

        def copy(name: str, obj) -> None:
            if isinstance(obj, h5py.Group):
                b.require_group(name).attrs.update(obj.attrs)
                return
            chunked = obj.compression is not None or obj.ndim >= 3
            ds = b.create_dataset(
                name, data=obj[()], dtype=obj.dtype, chunks=obj.chunks if chunked else None,
                compression=obj.compression if chunked else None,
            )
            ds.attrs.update(obj.attrs)

        a.visititems(copy)
    return dst


def test_base_shards_are_valid_and_read(bases, tmp_path):
    for name, path in bases.items():
        assert validate_shard(path) == [], name
        assert validate_shard(path, deep=True) == [], name
        for consumer in ALL_CONSUMERS:
            assert run_consumer(consumer, name, path, tmp_path) == "ok", (name, consumer)


# ------------------------------------------------------------------------------- damage
# Each damage function takes the copy's path. ``edit`` wraps an in-HDF5 change (h5py, r+); the
# others damage the bytes on disk, as a disk fault would.


def edit(change: Callable[[h5py.File], object]) -> Callable[[Path], None]:
    def apply(path: Path) -> None:
        with h5py.File(path, "r+") as f:
            change(f)
    return apply


def truncate(size: Callable[[int], int]) -> Callable[[Path], None]:
    def apply(path: Path) -> None:
        data = path.read_bytes()
        path.write_bytes(data[: size(len(data))])
    return apply


def zero_header(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[:512] = bytes(512)
    path.write_bytes(bytes(data))


def not_hdf5(path: Path) -> None:
    path.write_text("frame,id,x,y,w,h\n1,1,0,0,10,10\n")


def replace(name: str, data: Callable[[h5py.File], np.ndarray], **kwargs) -> Callable[[Path], None]:
    """Dataset ``name`` rewritten with ``data(f)`` (its attributes kept)."""
    def change(f: h5py.File) -> None:
        value = data(f)
        attrs = dict(f[name].attrs)
        del f[name]
        ds = f.create_dataset(name, data=value, **kwargs)
        for key, v in attrs.items():
            ds.attrs[key] = v
    return edit(change)


def set_attr(key: str, value: object, where: str = "/") -> Callable[[Path], None]:
    return edit(lambda f: f[where].attrs.__setitem__(key, value))


def del_attr(key: str, where: str = "/") -> Callable[[Path], None]:
    return edit(lambda f: f[where].attrs.__delitem__(key))


def delete(name: str) -> Callable[[Path], None]:
    return edit(lambda f: f.__delitem__(name))


def setitem(name: str, index, value) -> Callable[[Path], None]:
    def change(f: h5py.File) -> None:
        data = f[name][()]
        data[index] = value(data) if callable(value) else value
        f[name][...] = data
    return edit(change)


def element_offset(path: Path, name: str, index: int) -> tuple[int, bool]:
    """(file offset of the first byte of row ``index`` of dataset ``name``, whether its chunk is
    compressed: then the offset is a byte in the middle of the chunk instead)."""
    with h5py.File(path, "r") as f:
        ds = f[name]
        row_bytes = int(np.prod(ds.shape[1:], dtype=np.int64)) * ds.dtype.itemsize
        if ds.chunks is None:
            return ds.id.get_offset() + index * row_bytes, False
        rows = ds.chunks[0]
        info = ds.id.get_chunk_info_by_coord((index - index % rows,) + (0,) * (ds.ndim - 1))
        if ds.compression:
            return info.byte_offset + info.size // 2, True
        return info.byte_offset + (index % rows) * row_bytes, False


def flip(name: str, index: Callable[[h5py.File], int] | int = 0, byte: int = 0, xor: int = 0xFF,
         set_to: int | None = None) -> Callable[[Path], None]:
    """Byte ``byte`` of row ``index`` of ``name`` damaged on disk (XOR ``xor``, or ``set_to``);
    in a compressed chunk, a byte in its middle."""
    def apply(path: Path) -> None:
        with h5py.File(path, "r") as f:
            row = index(f) if callable(index) else index
        offset, compressed = element_offset(path, name, row)
        offset += 0 if compressed else byte
        data = bytearray(path.read_bytes())
        data[offset] = set_to if set_to is not None else data[offset] ^ xor
        path.write_bytes(bytes(data))
    return apply


def first_labelled(f: h5py.File) -> int:
    """Row of the first instance with mask pixels and a finite positive depth."""
    depth, pixels = f["instances/depth"][()], f["instances/mask_pixels"][()]
    return int(np.flatnonzero(np.isfinite(depth) & (depth > 0) & (pixels > 0))[0])


@edit
def swap_first_tracks(f: h5py.File) -> None:
    count = f["frames/instance_count"][()]
    row = int(np.flatnonzero(count >= 2)[0])
    start = int(f["frames/instance_start"][row])
    ids = f["instances/track_id"][()]
    ids[start], ids[start + 1] = ids[start + 1], ids[start]
    f["instances/track_id"][...] = ids


@edit
def nan_label_with_mask(f: h5py.File) -> None:
    depth = f["instances/depth"][()]
    depth[first_labelled(f)] = np.nan
    f["instances/depth"][...] = depth


@edit
def depth_a_group(f: h5py.File) -> None:
    del f["instances/depth"]
    f["instances"].create_group("depth")


@edit
def constant_normalisation(f: h5py.File) -> None:
    f.attrs["depth_norm_high"] = f.attrs["depth_norm_low"]


# ------------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class Case:
    name: str
    base: str  # "default" or "deptr"
    damage: Callable[[Path], None]
    kind: str  # "structure", "content", "deep" (a value only --deep checks) or "data"
    message: str  # part of what validate (and, for structure, open_shard) says
    refuse: tuple[str, ...] = ()  # consumers that must refuse it (data: when the chunk is checksummed)
    dataset: str = ""  # data cases: the damaged dataset


def structure(name: str, damage, message: str, base: str = "default") -> Case:
    return Case(name, base, damage, "structure", message, refuse=CONSUMERS)


def content(name: str, damage, message: str, refuse: tuple[str, ...] = (), base: str = "default") -> Case:
    return Case(name, base, damage, "content", message, refuse=refuse)


def data(name: str, damage, dataset: str, readers: tuple[str, ...], message: str, base: str = "default") -> Case:
    """``readers``: the consumers that read the damaged chunk: they must refuse it when the
    chunk carries a checksum or is compressed (then its read fails)."""
    return Case(name, base, damage, "data", message, refuse=readers, dataset=dataset)


CASES = [
    # truncations: HDF5 records the file's end, so any cut is found on open
    structure("truncated-to-0-bytes", truncate(lambda n: 0), "cannot open as HDF5"),
    structure("truncated-to-8-bytes", truncate(lambda n: 8), "cannot open as HDF5"),
    structure("truncated-to-100-bytes", truncate(lambda n: 100), "truncated file"),
    structure("truncated-to-half", truncate(lambda n: n // 2), "truncated file"),
    structure("truncated-by-1-byte", truncate(lambda n: n - 1), "truncated file"),
    structure("deptr-truncated-to-3/4", truncate(lambda n: 3 * n // 4), "truncated file", base="deptr"),
    structure("zeroed-header", zero_header, "cannot open as HDF5"),
    structure("not-hdf5-at-all", not_hdf5, "cannot open as HDF5"),
    # missing / mistyped datasets and groups
    structure("missing-instances/depth", delete("instances/depth"), "missing dataset instances/depth"),
    structure("missing-frames/image", delete("frames/image"), "missing dataset frames/image"),
    structure("missing-group-frames", delete("frames"), "missing group frames"),
    structure("flags-int64", replace("instances/flags", lambda f: f["instances/flags"][()].astype(np.int64)),
              "instances/flags: expected dtype uint8, got int64"),
    structure("depth_hist-9-bins", replace("instances/depth_hist", lambda f: f["instances/depth_hist"][:, :9]),
              "dimension B=9 disagrees with B=10"),
    structure("box-3-columns", replace("instances/box", lambda f: f["instances/box"][:, :3]), "instances/box"),
    structure("depth-a-group", depth_a_group, "instances/depth: expected a dataset, got a group"),
    structure("track_id-rows-short", replace("instances/track_id", lambda f: f["instances/track_id"][:-3]),
              "instances/track_id: dimension N="),
    structure("depth-maps-float32", replace("depth", lambda f: f["depth"][()].astype(np.float32), chunks=True),
              "depth: expected dtype float16"),
    structure("feature-without-stride", del_attr("stride", f"features/{FEATURE}"),
              f"features/{FEATURE}: missing attribute stride"),
    structure("feature-frames-disagree", replace(f"features/{FEATURE}", lambda f: f[f"features/{FEATURE}"][:-1]),
              f"features/{FEATURE}: dimension F="),
    # attributes
    structure("missing-depth_kind", del_attr("depth_kind"), "missing root attribute depth_kind"),
    structure("depth_kind-banana", set_attr("depth_kind", "banana"), "depth_kind: 'banana' is not one of"),
    structure("teachers-bad-json", set_attr("teachers", "{not json"), "teachers: not valid JSON"),
    structure("teachers-not-an-object", set_attr("teachers", "[1, 2]"), "teachers: expected a JSON object"),
    structure("teachers-role-without-name", set_attr("teachers", '{"depth": {"options": {}}}'),
              "with a string 'name'"),
    structure("missing-image_size", del_attr("image_size"), "missing root attribute image_size"),
    structure("image_size-3-values", set_attr("image_size", np.array([160, 120, 3])), "expected two positive ints"),
    structure("image_size-floats", set_attr("image_size", np.array([160.0, 120.0])), "image_size: expected int_array"),
    structure("depth_norm_low-a-string", set_attr("depth_norm_low", "low"), "depth_norm_low: expected float"),
    structure("missing-depth_norm_high", del_attr("depth_norm_high"), "missing root attribute depth_norm_high"),
    structure("config_hash-an-int", set_attr("config_hash", 7), "config_hash: expected str"),
    structure("profile-banana", set_attr("profile", "banana"), "profile: 'banana' is not a known profile (known: default, deptr-mot"),
    structure("schema_version-99", set_attr("schema_version", 99), "no schema for shard version 99"),
    structure("schema_version-a-string", set_attr("schema_version", "2"), "schema_version: expected int"),
    structure("missing-schema_version", del_attr("schema_version"), "not a labelgen shard"),
    # offsets that do not add up (export-coco once wrote 671 annotations from a 668-row shard)
    structure("instance_count-3-too-many", setitem("frames/instance_count", -1, lambda c: c[-1] + 3),
              "frames/instance_count sums to"),
    structure("instance_count-1-too-few", setitem("frames/instance_count", 0, lambda c: c[0] - 1),
              "frames/instance_count sums to"),
    structure("instance_start-shifted", setitem("frames/instance_start", 1, lambda s: s[1] + 1),
              "instance_start is not the running sum"),
    structure("instance_count-byte-flipped", flip("frames/instance_count", 2, byte=0, xor=0x10),
              "frames/instance_count"),
    # deptr-mot layouts
    structure("deptr-clip-row-out-of-range", setitem("clips/rows", (0, 0), 999), "frame rows outside", base="deptr"),
    structure("deptr-clip-rows-swapped", setitem("clips/rows", slice(0, 2), lambda r: r[1::-1]),
              "clips/rows is not every complete clip", base="deptr"),
    structure("deptr-clip-rows-float", replace("clips/rows", lambda f: f["clips/rows"][()].astype(np.float32)),
              "clips/rows: expected dtype int32", base="deptr"),
    structure("deptr-clips-group-deleted", delete("clips"), "missing group clips", base="deptr"),
    structure("deptr-trainer_inputs-names-a-missing-input", set_attr("trainer_inputs", '["480x2048"]'),
              "does not list the groups of trainer/", base="deptr"),
    structure("deptr-trainer_inputs-bad-json", set_attr("trainer_inputs", "[native"),
              "trainer_inputs: not valid JSON", base="deptr"),
    structure("deptr-missing-targets/instance", delete("trainer/native/targets/instance"),
              "missing dataset trainer/native/targets/instance", base="deptr"),
    structure("deptr-missing-clip_length", del_attr("clip_length"), "missing root attribute clip_length", base="deptr"),
    structure("deptr-clip_interval-0", set_attr("clip_interval", 0), "clip_interval: must be >= 1", base="deptr"),
    structure("deptr-missing-input_hw", del_attr("input_hw", "trainer/native"),
              "trainer/native: missing attribute input_hw", base="deptr"),
    # readable layout, broken invariants: validate refuses, consumers never crash
    content("nan-normalisation", set_attr("depth_norm_low", np.nan), "depth_norm is NaN for every instance"),
    content("constant-depth-normalisation", constant_normalisation, "high == low"),
    content("instances-unsorted", swap_first_tracks, "not sorted by (frame, track_id)"),
    content("box-nan", setitem("instances/box", (0, 2), np.nan), "instances/box has non-finite coordinates"),
    content("track_id-negative", setitem("instances/track_id", 0, -5), "negative ids"),
    content("frames-not-increasing", setitem("frames/frame", slice(0, 2), lambda fr: fr[1::-1]),
            "frames/frame is not strictly increasing"),
    content("depth_hist-sums-to-half", setitem("instances/depth_hist", 0, np.full(10, 0.05, np.float32)),
            "depth_hist rows must be non-negative and sum to 1"),
    content("deptr-target-depth-negative", setitem("trainer/native/targets/depth", 0, -1.0),
            "targets/depth: values must be finite and >= 0", base="deptr"),
    content("deptr-target-instance-out-of-range", setitem("trainer/native/targets/instance", 0, 10**6),
            "clip, slot or instance out of range", refuse=("open_shard", "inspect"), base="deptr"),
    # a value only --deep range-checks
    Case("nan-label-where-mask-pixels", "default", nan_label_with_mask, "deep",
         "non-finite labels where mask_pixels > 0"),
    # damaged bytes inside data chunks
    data("instances/depth-exponent-flipped", flip("instances/depth", first_labelled, byte=3, xor=0x20),
         "instances/depth", CONSUMERS, "instances/depth"),  # 5 m -> 9e19 m without a checksum
    data("instances/box-exponent-flipped", flip("instances/box", 0, byte=3, xor=0x20),
         "instances/box", CONSUMERS, "instances/box"),
    data("gzip-depth-map-chunk-flipped", flip("depth", 0), "depth", ("open_shard", "dataset", "preview"),
         "depth: cannot read every chunk"),
    data("feature-chunk-made-infinite", flip(f"features/{FEATURE}", 0, byte=1, set_to=0x7C),
         f"features/{FEATURE}", ("open_shard", "dataset"), f"features/{FEATURE}"),
    data("deptr-gzip-clip-depth-chunk-flipped", flip("trainer/native/depth", 0), "trainer/native/depth",
         (), "trainer/native/depth: cannot read every chunk", base="deptr"),  # no consumer reads y maps
]
# The data cases again on a shard without checksums (as written before fletcher32): a flip in
# an uncompressed chunk then reads back as a wrong value, which only --deep's ranges catch.
CASES += [
    dataclasses.replace(case, name=f"{case.name}-no-checksum", base="plain")
    for case in CASES
    if case.kind == "data" and case.base == "default"
]
CASE = {case.name: case for case in CASES}
assert len(CASES) >= 30 and len(CASE) == len(CASES)


# ------------------------------------------------------------------------------- consumers


@functools.lru_cache(maxsize=None)
def corrupt(case_name: str, root: str, base: str) -> Path:
    case = CASE[case_name]
    path = Path(root) / f"{case_name.replace('/', '_')}.h5"
    shutil.copy(base, path)
    case.damage(path)
    return path


def checksummed(path_of_base: Path, dataset: str) -> bool:
    """Whether damaging ``dataset`` is a read error (HDF5 checksum or a compressed chunk)."""
    if not dataset:
        return False
    with h5py.File(path_of_base, "r") as f:
        ds = f[dataset]
        return bool(ds.fletcher32 or ds.compression)


def _api(fn: Callable[[], object], path: Path) -> str:
    """"ok" (with the warnings given, if any) or "error: <the ShardError>"."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fn()
        except ShardError as exc:
            assert str(path) in str(exc), f"the error does not name the file: {exc}"
            assert "\n" not in str(exc), exc
            return f"error: {exc}"
    said = [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
    return "ok" + "".join(f" (warning: {text})" for text in said)


def _cli(args: list[str], path: Path, out: Path | None = None) -> str:
    result = CliRunner().invoke(main, args)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        import traceback

        raise AssertionError(
            f"{args[0]} raised {result.exception!r}:\n" + "".join(traceback.format_exception(*result.exc_info))
        )
    if result.exit_code == 0:
        return "ok"
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}: "), result.stderr
    if out is not None:
        assert not out.exists(), "a failed command left its output behind"
    return lines[0]


def _validate_cli(path: Path, deep: bool) -> str:
    result = CliRunner().invoke(main, ["validate", str(path), *(["--deep"] if deep else [])])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    if result.exit_code == 0:
        assert result.output.startswith("ok"), result.output
        return "ok"
    assert result.exit_code == 1 and result.output.startswith(f"INVALID {path}"), result.output
    return "invalid: " + " | ".join(line.strip() for line in result.output.splitlines()[1:])


def _read_everything(path: Path) -> None:
    with open_shard(path) as shard:
        inst, frames = shard.instances, shard.frames
        shard.normalised_depth(inst["depth"])
        for row in range(shard.num_frames):
            shard.frame_instances(row)
            if shard.has_depth:
                shard.depth(row)
            for name in shard.feature_names:
                shard.features(name, row)
        assert frames.num_rows == shard.num_frames
        if shard.profile == "deptr-mot":
            shard.clip_rows
            for name in shard.trainer_inputs:
                trainer = shard.trainer(name)
                trainer.input_hw, trainer.mask_area, trainer.clip_targets(0)
                for kind in ("aligned", "features"):
                    for feature in trainer.feature_names(kind):
                        for row in range(shard.num_frames):
                            trainer.feature(feature, row, kind)


def _dataset(path: Path, base: str) -> None:
    kwargs = {"features": (FEATURE,), "depth_maps": True} if base in ("default", "plain") else {}
    ds = ShardWindowDataset([path], window=2, stride=1, **kwargs)
    try:
        for i in range(len(ds)):
            ds[i]
    finally:
        ds.close()


def run_consumer(consumer: str, base: str, path: Path, tmp: Path) -> str:
    if consumer == "open_shard":
        return _api(lambda: _read_everything(path), path)
    if consumer == "dataset":
        return _api(lambda: _dataset(path, base), path)
    if consumer == "export_coco":
        out = tmp / f"{path.stem}.json"
        outcome = _api(lambda: export_coco([path], out), path)
        assert out.exists() == (outcome == "ok")
        return outcome
    if consumer == "preview":
        out = tmp / f"{path.stem}.png"
        return _cli(["preview", str(path), "--out", str(out)], path, out)
    if consumer == "inspect":
        return _cli(["inspect", str(path)], path)
    if consumer in ("validate", "validate_deep"):
        return _validate_cli(path, consumer == "validate_deep")
    raise AssertionError(consumer)


@pytest.fixture(scope="module")
def outcome(bases, tmp_path_factory):
    root = tmp_path_factory.mktemp("corrupt")
    out = tmp_path_factory.mktemp("corrupt_out")

    @functools.lru_cache(maxsize=None)
    def get(case_name: str, consumer: str) -> str:
        case = CASE[case_name]
        path = corrupt(case_name, str(root), str(bases[case.base]))
        return run_consumer(consumer, case.base, path, out)

    return get


def must_refuse(case: Case, bases: dict[str, Path]) -> tuple[str, ...]:
    if case.kind == "data":
        return case.refuse if checksummed(bases[case.base], case.dataset) else ()
    return case.refuse


# ------------------------------------------------------------------------------- tests


@pytest.mark.parametrize("consumer", CONSUMERS)
@pytest.mark.parametrize("case_name", list(CASE))
def test_consumer_gives_one_clear_error(case_name, consumer, outcome, bases):
    """No traceback anywhere (run_consumer fails on one); a refusal naming the file where the
    case demands it; the structural problem itself in open_shard's message."""
    case = CASE[case_name]
    result = outcome(case_name, consumer)
    if consumer in must_refuse(case, bases):
        assert result.startswith("error:"), f"{consumer} accepted {case_name} silently"
        if case.kind == "structure" and consumer == "open_shard":
            assert case.message in result, result
        if case.kind == "data":  # the failed read names its dataset
            assert f"cannot read {case.dataset}" in result, result


@pytest.mark.parametrize("case_name", list(CASE))
def test_validate_reports_every_corrupt_shard(case_name, outcome, bases):
    """validate --deep says INVALID for every case, naming the problem; the default validate
    for every structure and content case, and for every data case whose damage a consumer hit
    in the tables it reads too (maps and features are read by --deep only)."""
    case = CASE[case_name]
    deep = outcome(case_name, "validate_deep")
    assert deep.startswith("invalid"), f"validate --deep passes {case_name}"
    assert case.message in deep, deep
    fast = outcome(case_name, "validate")
    if case.kind in ("structure", "content"):
        assert fast.startswith("invalid"), f"validate passes {case_name}"
        assert case.message in fast, fast
    rejected = [c for c in CONSUMERS if outcome(case_name, c).startswith("error")]
    table = case.dataset.startswith(("instances/", "frames/"))
    if rejected and (case.kind != "data" or table):
        assert fast.startswith("invalid"), (case_name, rejected, fast)


@pytest.mark.parametrize("case_name", ["nan-normalisation", "constant-depth-normalisation"])
def test_dataset_warns_about_an_undefined_normalisation(case_name, outcome):
    """The Dataset reads such a shard (depth_norm NaN, as export-coco marks depth_norm_valid
    false) but says why, once, when it is built."""
    result = outcome(case_name, "dataset")
    assert result.startswith("ok (warning: ") and "give depth_norm NaN for every instance" in result, result


def test_export_refuses_a_count_that_disagrees_with_the_rows(outcome):
    message = outcome("instance_count-3-too-many", "export_coco")
    assert "frames/instance_count sums to" in message and "instances has" in message


def test_dataset_notices_a_shard_replaced_after_it_was_built(bases, tmp_path):
    path = tmp_path / "DEMO-01.h5"
    shutil.copy(bases["default"], path)
    ds = ShardWindowDataset([path], window=2, stride=1)
    with h5py.File(path, "r+") as f:  # the last frame's boxes dropped: a consistent, smaller shard
        count = f["frames/instance_count"][()]
        keep = int(count[:-1].sum())
        for name in list(f["instances"]):
            value = f[f"instances/{name}"][:keep]
            del f[f"instances/{name}"]
            f.create_dataset(f"instances/{name}", data=value)
        count[-1] = 0
        f["frames/instance_count"][...] = count
    with pytest.raises(ShardError, match="changed since the dataset was built"):
        ds[0]


def test_open_shard_check_false_still_gives_shard_errors(bases, tmp_path):
    path = tmp_path / "x.h5"
    shutil.copy(bases["default"], path)
    with h5py.File(path, "r+") as f:
        f.attrs["depth_kind"] = "banana"
        f.attrs["teachers"] = "{not json"
        del f["instances/depth"]
    with pytest.raises(ShardError, match=r"x\.h5: not a valid shard: .*\(and \d+ more; `labelgen validate"):
        open_shard(path)
    with open_shard(path, check=False) as shard:
        with pytest.raises(ShardError, match="teachers is not valid JSON"):
            shard.attrs
        with pytest.raises(ShardError, match="depth_kind 'banana' is not one of"):
            shard.depth_kind
        with pytest.raises(ShardError, match="no dataset instances/depth"):
            shard.read("instances/depth")
