"""The label job: sequence -> windows -> depth teacher -> segmenter -> labels -> shard.

``run_dataset`` is what ``labelgen run`` calls; ``label_sequence`` does one sequence and is
handy from a notebook.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import time
from dataclasses import MISSING, asdict, dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from labelgen import __version__
from labelgen import fingerprint as fp
from labelgen.atomic import clean_up_dead_runs
from labelgen.errors import ConfigError, LabelgenError, ShardError
from labelgen.lock import ShardLock, ShardLocked, describe_holder, is_locked, lock_path
from labelgen.mot import BoxFilter, Sequence, discover
from labelgen.profiles import all_profiles, check_options_read, get_profile
from labelgen.profiles import deptr_mot
from labelgen.profiles.default import LABELS_ON
from labelgen.profiles.deptr_mot import DEFAULT_FEATURES, DEFAULT_INPUTS, PROFILE, DeptrSettings
from labelgen.shard.hdf5 import open_hdf5
from labelgen.shard.writer import COMPRESSIONS, FEATURE_DTYPES, ShardWriter
from labelgen.clips import plan_training_clips
from labelgen.windows import Stitcher, check_window_stride, plan_label_windows
from schemas import CURRENT_VERSION
from teachers import registry
from teachers.base import DepthTeacher, Segmenter

log = logging.getLogger("labelgen")


@dataclass(frozen=True)
class RunConfig:
    """Everything that decides a shard's content (hashed into ``config_hash``)."""

    depth: str = "groundplane"
    segmenter: str = "occluder"
    window: int = 8
    stride: int = 4
    features: tuple[str, ...] = ()
    save_depth: bool = False
    keep_overlaps: bool = False
    depth_compression: str = "gzip"
    feature_compression: str = "none"
    feature_dtype: str = "float16"
    box_filter: BoxFilter = field(default_factory=BoxFilter)
    # "default": labelgen's windows and the official VDA conventions; "deptr-mot": the DepTR-MOT
    # trainer's own online supervision, per clip (labelgen.profiles.deptr_mot). The fields below
    # are the deptr-mot profile's; ``window``/``stride``/``keep_overlaps`` are the default profile's.
    profile: str = "default"
    clip_length: int = 4
    clip_interval: int = 2
    trainer_inputs: tuple[str, ...] = DEFAULT_INPUTS
    feature_format: str = "loss-ready"

    def __post_init__(self) -> None:
        for value in (self.depth_compression, self.feature_compression):
            if value not in COMPRESSIONS:
                raise ConfigError(f"unknown compression {value!r}; choose from {', '.join(COMPRESSIONS)}")
        if self.feature_dtype not in FEATURE_DTYPES:
            raise ConfigError(f"unknown feature dtype {self.feature_dtype!r}; choose from {', '.join(FEATURE_DTYPES)}")
        profile = get_profile(self.profile)
        profile.check(self)  # its ranges, before any teacher loads
        check_options_read(profile, all_profiles(), self, self.given())

    def given(self) -> list[str]:
        """The fields set to something other than their default (what a Python caller gave)."""
        defaults = RunConfig.__dataclass_fields__
        out = []
        for name, f in defaults.items():
            default = f.default_factory() if f.default_factory is not MISSING else f.default  # type: ignore[misc]
            if getattr(self, name) != default:
                out.append(name)
        return out

    def deptr_settings(self) -> DeptrSettings:
        """The deptr-mot profile's settings; features default to those of layer_2..layer_4 the
        depth teacher offers (the alignment loss's maps; none for the stand-ins)."""
        features = tuple(self.features)
        if not features:
            depth_cls, depth_opts = registry.resolve(registry.DEPTH, self.depth)
            offered = depth_cls.resolve(depth_opts).features  # type: ignore[attr-defined]
            features = tuple(f for f in DEFAULT_FEATURES if f in offered)
        return DeptrSettings(
            clip_length=self.clip_length,
            clip_interval=self.clip_interval,
            inputs=tuple(self.trainer_inputs),
            feature_format=self.feature_format,
            features=features,
            save_depth=self.save_depth,
        )

    def config_hash(self) -> str:
        """Stable SHA-256 over the typed, defaulted teacher options and the run settings."""
        depth_cls, depth_opts = registry.resolve(registry.DEPTH, self.depth)
        seg_cls, seg_opts = registry.resolve(registry.SEGMENTER, self.segmenter)
        profile: dict = {"profile": self.profile}
        if self.profile == PROFILE:
            settings = self.deptr_settings()
            profile |= {
                "clip_length": settings.clip_length,
                "clip_interval": settings.clip_interval,
                "trainer_inputs": list(settings.inputs),
                "feature_format": settings.feature_format,
                "features": list(settings.features),
            }
        payload = profile | {
            "schema_version": CURRENT_VERSION,
            "depth": [depth_cls.name, _hashed_options(depth_cls, depth_opts)],
            "segmenter": [seg_cls.name, _hashed_options(seg_cls, seg_opts)],
            "window": self.window,
            "stride": self.stride,
            "features": list(self.features),
            "save_depth": self.save_depth,
            "keep_overlaps": self.keep_overlaps,
            "depth_compression": self.depth_compression,
            "feature_compression": self.feature_compression,
            "feature_dtype": self.feature_dtype,
            "box_filter": self.box_filter.describe(),
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def check_features(features: tuple[str, ...], teacher: str, offered: Mapping[str, float]) -> None:
    """A ConfigError naming --features unless the depth teacher ``teacher`` offers each of ``features``."""
    unknown = [name for name in features if name not in offered]
    if unknown:
        raise ConfigError(
            f"--features {','.join(features)}: depth teacher '{teacher}' offers no feature {', '.join(unknown)}; "
            f"it offers: {', '.join(offered) or 'none'}"
        )


def _hashed_options(cls: type, options: dict) -> dict[str, str]:
    """A teacher's options as the config hash sees them: those that change labels (not batch sizes)."""
    return {k: str(v) for k, v in options.items() if cls.options[k].affects_labels}


@dataclass
class SequenceResult:
    name: str
    status: str  # "done", "skipped", "failed"
    reason: str = ""
    path: Path | None = None
    frames: int = 0
    instances: int = 0
    flagged: int = 0  # empty-mask or segmenter-fallback instances
    seconds: float = 0.0
    # Why a shard already on disk was redone: "config" (written with another configuration),
    # "inputs" (its inputs changed), "invalid" (unreadable, incomplete, another schema); "" if none.
    replaced: str = ""
    # Degenerate labels the shard holds (labelgen.health: a constant teacher, a clamp, frozen tracks).
    warnings: list[str] = field(default_factory=list)


@dataclass
class RunSummary:
    results: list[SequenceResult] = field(default_factory=list)

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.results)

    @property
    def instances(self) -> int:
        return sum(r.instances for r in self.results)

    @property
    def flagged(self) -> int:
        return sum(r.flagged for r in self.results)

    @property
    def frames(self) -> int:
        return sum(r.frames for r in self.results)

    def replaced(self, why: str) -> int:
        """Shards written by this run over one on disk, for the reason ``why`` (see SequenceResult)."""
        return sum(r.status == "done" and r.replaced == why for r in self.results)


def dataset_label(seq: Sequence) -> str:
    """``MOT17/train``: the dataset folder's name and the split (folder names on disk, ``.`` resolved)."""
    path = seq.path.resolve()
    root = path.parent.parent if seq.split else path.parent
    return f"{root.name}/{seq.split}" if seq.split else root.name


@dataclass(frozen=True)
class ShardState:
    """What a rerun finds under a shard's final name.

    ``current``: complete, valid, same configuration and same inputs (skip it). Otherwise
    ``reason`` says why it is (re)done, and ``replaced`` is the SequenceResult.replaced kind
    ("" when there is no shard yet).
    """

    current: bool
    reason: str = ""
    replaced: str = ""


def _attr_text(value: object) -> str | None:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return value if isinstance(value, str) else None


def shard_state(
    path: Path, config_hash: str, fingerprint: dict | None = None, verify_images: bool = False
) -> ShardState:
    """Is the shard under ``path`` current for ``config_hash`` and the input ``fingerprint``
    (:func:`labelgen.fingerprint.sequence_fingerprint`; None: compare the configuration only)?

    A shard is current only when it opens, has this labelgen's schema version, was written with
    the same configuration, records an input fingerprint equal to ``fingerprint`` and follows
    its schema (``labelgen validate``); the reason otherwise is a phrase such as
    "gt/gt.txt changed".
    """
    path = Path(path)
    if not path.exists():
        return ShardState(False)
    try:
        f = open_hdf5(path)
    except ShardError as exc:
        return ShardState(False, str(exc), "invalid")
    with f:
        version = f.attrs.get("schema_version")
        if version is None or "instances" not in f:
            return ShardState(False, f"{path.name} is not a complete labelgen shard", "invalid")
        if int(version) != CURRENT_VERSION:
            return ShardState(
                False, f"{path.name} has schema version {int(version)}, this labelgen writes {CURRENT_VERSION}", "invalid"
            )
        if _attr_text(f.attrs.get("config_hash")) != config_hash:
            return ShardState(False, f"{path.name} was written with another configuration (config_hash differs)", "config")
        recorded = f.attrs.get(fp.ATTRIBUTE)
    if fingerprint is not None:
        if recorded is None:
            return ShardState(False, f"{path.name} records no input fingerprint (written by an older labelgen)", "invalid")
        old = fp.decode(recorded)
        if old is None:
            return ShardState(False, f"{path.name}: its input fingerprint is unreadable", "invalid")
        changes = fp.differences(old, fingerprint, verify_images)
        if changes:
            return ShardState(False, "; ".join(changes), "inputs")
    from labelgen.shard.validate import validate_shard

    errors = validate_shard(path)
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        return ShardState(False, f"{path.name} does not follow its schema: {errors[0]}{more}", "invalid")
    return ShardState(True, "shard is up to date (same configuration and inputs; --force redoes it)")


def shard_is_current(path: Path, config_hash: str, fingerprint: dict | None = None) -> bool:
    """A complete, valid shard under ``path`` written with the same configuration (and, given a
    ``fingerprint``, from the same inputs)."""
    return shard_state(path, config_hash, fingerprint).current


def check_out_dir(out_dir: Path) -> None:
    """Create ``out_dir`` if needed and make sure files can be written in it, before any teacher
    loads: a file, or a folder that cannot be created or written, is one ConfigError naming it."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot create the output folder: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(dir=out_dir, prefix=".labelgen-write-test-")
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot write in the output folder: {exc.strerror or exc}") from None
    os.close(fd)
    Path(probe).unlink(missing_ok=True)


def shard_name(seq: Sequence) -> str:
    """The shard file name of a sequence: ``<name>.h5`` (its seqinfo.ini name)."""
    return f"{seq.name}.h5"


def check_collisions(seqs: list[Sequence], out_dir: Path) -> None:
    """Two sequences that would write the same ``OUT/<name>.h5`` are a ConfigError naming both
    folders, raised before anything runs.

    Shards stay ``OUT/<name>.h5`` whatever the root holds (rather than ``OUT/<split>/<name>.h5``
    for roots with several splits): a shard's path then never depends on which other folders
    the root happens to contain (adding a ``val/`` beside ``train/`` would otherwise move every
    shard and orphan the ones on disk), the single-split layout the README, the Makefile, the
    tests and every consumer use is the only layout, and the rare root that holds one name in
    two splits (half-train / half-val MOT17) is labelled one split per ``--out``, which the
    error says.
    """
    seen: dict[str, Sequence] = {}
    for seq in seqs:
        name = shard_name(seq)
        other = seen.setdefault(name, seq)
        if other is not seq:
            raise ConfigError(
                f"sequences {other.path} and {seq.path} would both write {Path(out_dir) / name}; "
                "label each split into its own --out (e.g. labelgen run ROOT/train --out OUT/train)"
            )


def check_window(teacher: DepthTeacher, window: int, stride: int) -> tuple[int, int, str]:
    """The (window, stride, policy) to plan the sequence's windows with, from the teacher's contract,
    or a ConfigError naming --window/--stride before any frame is read. (Each call's window is
    checked again by :meth:`DepthTeacher.predict`.)"""
    contract = teacher.contract
    check_window_stride(window, stride)  # before per-frame teachers replace the stride
    if contract.required_window is not None:
        need = contract.required_window
        if (window, stride) != need:
            raise ConfigError(
                f"depth teacher '{teacher.name}' in this mode runs windows of {need[0]} with stride {need[1]}; "
                f"got --window {window} --stride {stride}"
            )
        return window, stride, "pad" if contract.aligns_windows else "cover"
    if window > contract.max_window:
        raise ConfigError(
            f"--window {window} is longer than depth teacher '{teacher.name}' accepts (at most {contract.max_window} frames)"
        )
    if contract.frames_are_independent:
        # Each frame's depth depends on that frame alone: overlapping windows would predict
        # the shared frames again and blend identical maps. Windows side by side (the shard
        # records this stride).
        return window, window, "cover"
    return window, stride, "cover"




def label_device(labels_on: str, teacher_device: str) -> str | None:
    """The torch device the engine computes labels on (``Job.label_device``), None for the host."""
    if labels_on not in LABELS_ON:
        raise ConfigError(f"unknown --labels-on {labels_on!r}; choose from {', '.join(LABELS_ON)}")
    if labels_on == "host" or (labels_on == "auto" and not str(teacher_device).startswith("cuda")):
        return None
    return str(teacher_device)


def _teacher_fingerprint(
    seq: Sequence, depth_teacher: DepthTeacher, segmenter: Segmenter, cache: fp.HashCache | None = None, verify: bool = False
) -> dict:
    """The input fingerprint of ``seq`` for teachers already built (their options as configured)."""
    teachers = {"depth": (type(depth_teacher), depth_teacher.config), "segmenter": (type(segmenter), segmenter.config)}
    return fp.sequence_fingerprint(seq, teachers, cache, verify)


def _common_attrs(
    seq: Sequence, depth_teacher: DepthTeacher, segmenter: Segmenter, config_hash: str, input_fingerprint: str | None = None
) -> dict:
    """The root attributes every profile records."""
    if input_fingerprint is None:
        input_fingerprint = fp.encode(_teacher_fingerprint(seq, depth_teacher, segmenter))
    return {
        "sequence": seq.name,
        "source": str(seq.path.resolve()),
        "dataset": dataset_label(seq),
        "image_size": np.asarray(seq.size, np.int64),
        "teachers": {"depth": depth_teacher.provenance(), "segmenter": segmenter.provenance()},
        "labelgen_version": __version__,
        "config_hash": config_hash,
        fp.ATTRIBUTE: input_fingerprint,
    }


def label_sequence(
    seq: Sequence,
    depth_teacher: DepthTeacher,
    segmenter: Segmenter,
    config: RunConfig,
    out_path: Path,
    config_hash: str = "",
    on_frame: Callable[[], None] | None = None,
    decode_workers: int = 2,
    input_fingerprint: str | None = None,
    overlap: bool = True,
    labels_on: str = "auto",
) -> SequenceResult:
    """Label every frame of ``seq`` and write the shard ``out_path`` (temp file, then rename).

    The default profile runs :mod:`labelgen.engine`: with ``overlap`` the teacher works on the
    next window while the current one is stitched, segmented, labelled and written, and
    ``decode_workers`` threads decode the next window's images (0: the decode stage's own
    thread); without, the same stages run one after another in this thread (same shard).
    ``labels_on`` (:data:`LABELS_ON`) says where the labels are computed: ``device`` keeps the
    depth and masks on the depth teacher's device (labels equal to the host's to float
    rounding). An exception of any stage is raised here with a note naming the sequence and the stage.
    ``input_fingerprint`` is the recorded :mod:`labelgen.fingerprint` text (computed from ``seq``
    and the teachers when None). It takes no lock: :func:`run_dataset` holds the shard's lock
    around it.
    """
    started = time.perf_counter()
    if input_fingerprint is None:
        input_fingerprint = fp.encode(_teacher_fingerprint(seq, depth_teacher, segmenter))
    depth_teacher.begin_sequence(seq.teacher_info())  # before the provenance is read: it may record a per-sequence fit
    if config.profile == PROFILE:
        instances, flagged = deptr_mot.label_sequence(
            seq, depth_teacher, segmenter, config.deptr_settings(), out_path,
            _common_attrs(seq, depth_teacher, segmenter, config_hash, input_fingerprint),
            (config.depth_compression, config.feature_compression, config.feature_dtype), on_frame, decode_workers,
        )
        return SequenceResult(
            seq.name, "done", path=out_path, frames=seq.num_frames, instances=instances,
            flagged=flagged, seconds=time.perf_counter() - started, warnings=label_warnings(out_path),
        )
    window, stride, policy = check_window(depth_teacher, config.window, config.stride)
    from labelgen import engine

    contract = depth_teacher.contract  # features it lacks are refused by its predict(), at the first window
    job = engine.Job(
        seq, depth_teacher, segmenter, plan_label_windows(seq.num_frames, window, stride, policy),
        Stitcher(contract.kind, teacher_aligns=contract.aligns_windows),
        features=tuple(config.features),
        feature_strides={name: contract.features[name] for name in config.features if name in contract.features},
        save_depth=config.save_depth, keep_overlaps=config.keep_overlaps,
        label_device=label_device(labels_on, depth_teacher.device),
    )
    with ShardWriter(
        out_path, seq.num_frames, config.depth_compression, config.feature_compression, config.feature_dtype
    ) as writer:
        totals = engine.run(job, writer, on_frame, overlap=overlap, decode_workers=decode_workers)
        with totals.clock("finish"):
            writer.finish(
                _common_attrs(seq, depth_teacher, segmenter, config_hash, input_fingerprint) | {
                    "window": window,
                    "stride": stride,
                    "window_scale": np.asarray(job.stitcher.scales, np.float64),
                    "window_shift": np.asarray(job.stitcher.shifts, np.float64),
                    "label_device": job.label_device or "host",
                } | totals.norm.value_range(),
                depth_teacher.kind,
                totals.norm.constants(),
            )
    instances, flagged = totals.instances, totals.flagged
    return SequenceResult(
        seq.name, "done", path=out_path, frames=seq.num_frames, instances=instances,
        flagged=flagged, seconds=time.perf_counter() - started, warnings=label_warnings(out_path),
    )


def label_warnings(path: Path) -> list[str]:
    """What is degenerate about the labels of the shard just written (:mod:`labelgen.health`, the
    definition ``labelgen qa``'s default gates use): one line each, empty when healthy."""
    from labelgen.health import label_health, usable_labels
    from labelgen.shard.reader import open_shard

    with open_shard(path) as shard:
        inst = shard.instances
        usable = usable_labels(inst["depth"], inst["flags"], empty_is_placeholder=shard.profile == PROFILE)
        attrs = shard.attrs
        teacher_range = (attrs.get("teacher_depth_min"), attrs.get("teacher_depth_max"))
        health = label_health(inst["depth"], usable, inst["track_id"], teacher_range)
    return health.problems()


def run_dataset(
    root: Path,
    out_dir: Path,
    config: RunConfig,
    *,
    device: str = "cpu",
    seqmap: Path | None = None,
    sequences: list[str] | None = None,
    strict: bool = False,
    force: bool = False,
    progress: bool = True,
    keep_going: bool = True,
    decode_workers: int = 2,
    verify_images: bool = False,
    wait_for_locks: bool = False,
    shard: tuple[int, int] | None = None,
    executor: str = "local",
    ray_address: str | None = None,
    workers: int | None = None,
    gpus_per_worker: float | None = None,
    labels_on: str = "auto",
    allow_empty: bool = False,
) -> RunSummary:
    """Label every sequence under ``root`` into ``out_dir/<sequence>.h5``.

    Sequences without gt are skipped with a message. A shard on disk is skipped when it is
    complete and valid, was written with the same ``config_hash`` and records the same input
    fingerprint (:mod:`labelgen.fingerprint`: gt.txt, seqinfo.ini, the image list, the teachers'
    checkpoints and files, the source folder; ``verify_images`` also hashes the image contents);
    otherwise it is redone and the log says why ("MOT17-02: gt/gt.txt changed; redoing").
    ``force`` redoes every shard. Two sequences that would write the same shard, and an
    ``out_dir`` that is a file or cannot be written, are ConfigErrors before any teacher loads.

    Each shard is decided and written under its lock (:mod:`labelgen.lock`): a shard another
    process is writing is skipped with a message naming that process, or with
    ``wait_for_locks`` waited for (and then skipped if that run left it current). With
    ``keep_going`` a failing sequence is reported and the others still run.

    ``shard=(i, n)`` labels only task ``i`` (0-based) of ``n``'s share of the sequences, for job
    arrays; ``executor="ray"`` labels them on Ray actors (``ray_address``, ``workers``,
    ``gpus_per_worker``). Both are described in :mod:`labelgen.executors`. ``labels_on`` is
    :func:`label_sequence`'s.

    A run with nothing to label (every sequence without gt, or with no box left after the filters)
    is a ConfigError saying why, unless ``allow_empty``. Options the profile does not read
    (``labels_on`` under deptr-mot), a negative ``decode_workers`` and an output path that is a
    folder where a shard goes are ConfigErrors before any teacher loads.
    """
    from tqdm.auto import tqdm

    from labelgen import executors

    label_device(labels_on, device)  # an unknown choice is refused before anything runs
    if isinstance(decode_workers, bool) or not isinstance(decode_workers, int) or decode_workers < 0:
        raise ConfigError(f"decode_workers (--decode-workers) {decode_workers!r}: must be a whole number >= 0 (0: no threads)")
    given = [name for name, value, default in (("labels_on", labels_on, "auto"),) if value != default]
    check_options_read(get_profile(config.profile), all_profiles(), config, given)
    depth_cls, depth_opts = registry.resolve(registry.DEPTH, config.depth)
    check_features(config.features, depth_cls.name, depth_cls.resolve(depth_opts).features)  # type: ignore[attr-defined]
    ray_options = executors.RayOptions(ray_address, workers, gpus_per_worker)
    executors.check_executor(executor, device, ray_options)
    if shard is not None:
        shard = executors.check_shard(shard)
    if executor == "ray":  # the workers may run elsewhere, in another folder
        root, out_dir = Path(root).absolute(), Path(out_dir).absolute()
    out_dir = Path(out_dir)
    config_hash = config.config_hash()
    paths = discover(root, seqmap, sequences)
    summary = RunSummary()
    seqs: list[Sequence] = []
    unopened: list[tuple[Path, LabelgenError]] = []
    for path in paths:
        try:
            seqs.append(Sequence.open(path, config.box_filter, strict=strict))
        except LabelgenError as exc:
            if not keep_going:
                raise
            unopened.append((path, exc))
    check_collisions([s for s in seqs if s.has_gt], out_dir)
    if shard is not None:
        seqs, unopened = _select_shard(Path(root), seqs, unopened, shard)
    for path, exc in unopened:
        log.error("%s", exc)
        summary.results.append(SequenceResult(path.name, "failed", str(exc)))
    check_out_dir(out_dir)
    clean_up_dead_runs(out_dir)
    teachers = {
        "depth": registry.resolve(registry.DEPTH, config.depth),
        "segmenter": registry.resolve(registry.SEGMENTER, config.segmenter),
    }
    cache = fp.HashCache(out_dir / fp.CACHE_NAME)
    todo: list[tuple[Sequence, dict, ShardState]] = []
    for seq in seqs:
        for problem in seq.problems:
            log.warning("%s", problem)
        for note in seq.notes:
            log.info("%s: %s", seq.name, note)
        target = out_dir / shard_name(seq)
        if target.exists() and not target.is_file():
            raise ConfigError(f"{target}: is a folder (or another non-file) where the shard of {seq.path} goes; move it away")
        if not seq.has_gt:
            summary.results.append(SequenceResult(seq.name, "skipped", "no gt/gt.txt (test split?): labels need boxes"))
            continue
        if seq.rows_kept == 0:
            dropped = ", ".join(f"{n} {why}" for why, n in seq.drops.counts.items())
            summary.results.append(SequenceResult(
                seq.name, "skipped", f"no gt boxes left after filtering ({seq.rows_total} rows: {dropped or 'none'})"
            ))
            continue
        if config.profile == PROFILE and not plan_training_clips(seq.num_frames, config.clip_length, config.clip_interval):
            summary.results.append(SequenceResult(
                seq.name, "skipped",
                f"{seq.num_frames} frames hold no clip of {config.clip_length} frames {config.clip_interval} apart "
                "(the trainer samples none either)",
            ))
            continue
        try:
            fingerprint = fp.sequence_fingerprint(seq, teachers, cache, verify_images)
        except OSError as exc:  # e.g. an image deleted or unreadable since the folder was listed
            if not keep_going:
                raise
            reason = f"cannot fingerprint the inputs: {exc}"
            log.error("failed %s: %s", seq.name, reason)
            summary.results.append(SequenceResult(seq.name, "failed", reason))
            continue
        state = shard_state(target, config_hash, fingerprint, verify_images)
        if state.current and not force:
            summary.results.append(SequenceResult(seq.name, "skipped", state.reason, target))
            continue
        if not wait_for_locks and is_locked(target):
            summary.results.append(_locked(seq, target))
            continue
        todo.append((seq, fingerprint, state))
    cache.save()
    for result in summary.results:
        if result.status == "skipped":
            log.info("skip %s: %s", result.name, result.reason)
    # (a job-array task whose share is empty has no results: not an error)
    if not allow_empty and not todo and summary.results and not any(r.status == "failed" or r.path is not None for r in summary.results):
        raise ConfigError(_nothing_to_label(summary, config))
    for seq, _, state in todo:
        _log_redo(seq, state)
    if not todo:
        return summary
    ctx = _RunContext(
        out_dir, config, config_hash, device, force, verify_images, wait_for_locks, decode_workers, keep_going, labels_on,
    )
    jobs = [_Job(seq, fingerprint, state) for seq, fingerprint, state in todo]

    def warn_stand_ins(depth_teacher, segmenter) -> None:
        warning = registry.stand_in_warning(depth_teacher, segmenter, [job.seq for job in jobs])
        if warning is not None:
            log.warning("%s", warning)

    if executor == "ray":
        warn_stand_ins(teachers["depth"][0], teachers["segmenter"][0])
    total = sum(job.seq.num_frames for job in jobs)
    if executor == "ray":
        with tqdm(total=total, unit="frame", disable=not progress, dynamic_ncols=True) as bar:
            summary.results += executors.run_ray(ctx, jobs, ray_options, bar)
        return summary
    depth_teacher, segmenter = _build_teachers(config, device)
    warn_stand_ins(depth_teacher, segmenter)
    with tqdm(total=total, unit="frame", disable=not progress, dynamic_ncols=True) as bar:
        summary.results += executors.label_locally(ctx, jobs, (depth_teacher, segmenter), bar)
    return summary


@dataclass(frozen=True)
class _RunContext:
    """What labelling one sequence of a run needs besides the sequence and the teachers (sent
    to every worker of :mod:`labelgen.executors`)."""

    out_dir: Path
    config: RunConfig
    config_hash: str
    device: str = "cpu"
    force: bool = False
    verify_images: bool = False
    wait_for_locks: bool = False
    decode_workers: int = 2
    keep_going: bool = True
    labels_on: str = "auto"


@dataclass(frozen=True)
class _Job:
    """A sequence to label, its input fingerprint, and what the run found on disk for it."""

    seq: Sequence
    fingerprint: dict
    first: ShardState


def _build_teachers(config: RunConfig, device: str) -> tuple[DepthTeacher, Segmenter]:
    """The run's teachers, built from their specs on ``device`` (a CUDA device torch cannot see
    is a ConfigError)."""
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"--device {device}: this torch ({torch.__version__}) sees no CUDA GPU")
    return registry.build_depth(config.depth, device), registry.build_segmenter(config.segmenter, device)


def _label_job(
    ctx: _RunContext,
    job: _Job,
    depth_teacher: DepthTeacher,
    segmenter: Segmenter,
    on_frame: Callable[[], None] | None = None,
) -> SequenceResult:
    """One sequence of a run, as every executor labels it: take the shard's lock (skip the
    shard if another run holds it, or wait with ``--wait``), decide again under the lock, label
    it, release the lock. A LabelgenError is the sequence's failure (raised without
    ``keep_going``); a ConfigError or an OSError (storage) stops the run."""
    seq, fingerprint, first = job.seq, job.fingerprint, job.first
    target = ctx.out_dir / shard_name(seq)
    lock = ShardLock(
        target, wait=ctx.wait_for_locks,
        on_wait=lambda holder, name=seq.name: log.info("%s: waiting for the shard's lock, held by %s", name, holder),
    )
    try:
        lock.acquire()
    except ShardLocked as exc:
        result = _locked(seq, target, exc.holder)
        log.info("skip %s: %s", result.name, result.reason)
        return result
    try:
        # Decided again under the lock: another run may have written it meanwhile.
        state = shard_state(target, ctx.config_hash, fingerprint, ctx.verify_images)
        if state.current and not ctx.force:
            result = SequenceResult(seq.name, "skipped", state.reason + " (written by another run meanwhile)", target)
            log.info("skip %s: %s", result.name, result.reason)
            return result
        if state != first:
            _log_redo(seq, state)
        if state.current:  # and --force
            state = ShardState(False, "up to date, redone as asked (--force)")
        result = label_sequence(
            seq, depth_teacher, segmenter, ctx.config, target, ctx.config_hash, on_frame,
            ctx.decode_workers, fp.encode(fingerprint), labels_on=ctx.labels_on,
        )
        result.replaced, result.reason = state.replaced, state.reason
        log.info(
            "done %s: %d frames, %d instances (%d flagged) in %.1fs",
            seq.name, result.frames, result.instances, result.flagged, result.seconds,
        )
        for warning in result.warnings:
            log.warning("%s: degenerate labels: %s", seq.name, warning)
    except ConfigError:
        raise
    except LabelgenError as exc:
        if not ctx.keep_going:
            raise
        log.error("failed %s: %s", seq.name, exc)
        result = SequenceResult(seq.name, "failed", str(exc))
    finally:
        lock.release()
    return result


def _select_shard(
    root: Path, seqs: list[Sequence], unopened: list[tuple[Path, LabelgenError]], shard: tuple[int, int]
) -> tuple[list[Sequence], list[tuple[Path, LabelgenError]]]:
    """Task ``shard[0]`` of ``shard[1]``'s share (:func:`labelgen.executors.assign_shards`):
    balanced by the frames to label; a sequence that did not open goes by a hash of its path."""
    from labelgen import executors

    index, count = shard
    keys = [executors.shard_key(seq.path, root) for seq in seqs]
    frames = [seq.num_frames if seq.has_gt and seq.rows_kept else 0 for seq in seqs]
    tasks = executors.assign_shards(list(zip(keys, frames)), count)
    mine = [seq for seq, task in zip(seqs, tasks) if task == index]
    mine_unopened = [
        (path, exc) for path, exc in unopened if executors.hash_shard(executors.shard_key(path, root), count) == index
    ]
    log.info(
        "shard %d/%d: %d of %d sequences (%d of %d frames to label)", index, count, len(mine) + len(mine_unopened),
        len(seqs) + len(unopened), sum(f for f, t in zip(frames, tasks) if t == index), sum(frames),
    )
    return mine, mine_unopened


def _nothing_to_label(summary: RunSummary, config: RunConfig) -> str:
    """Why a run has nothing to label, for its error."""
    reasons: dict[str, int] = {}
    for result in summary.results:
        reasons[result.reason] = reasons.get(result.reason, 0) + 1
    listed = "; ".join(f"{n} x {why}" if n > 1 else why for why, n in reasons.items()) or "no sequences"
    active = config.box_filter.describe()
    filters = [f"--classes {','.join(map(str, active['classes']))}"] if active["classes"] is not None else []
    filters += [f"--min-visibility {active['min_visibility']:g}"] if active["min_visibility"] else []
    filters += [f"--min-size {active['min_size']:g}"] if active["min_size"] else []
    hint = f" (filters: {' '.join(filters)})" if filters else ""
    return (f"nothing to label in {len(summary.results)} sequence(s){hint}: {listed}; "
            "--allow-empty accepts a run that labels nothing")


def _log_redo(seq: Sequence, state: ShardState) -> None:
    if state.current:
        log.info("%s: up to date, redone as asked (--force)", seq.name)
    elif state.reason:
        log.info("%s: %s; %s", seq.name, state.reason, "replacing it" if state.replaced == "config" else "redoing")


def _locked(seq: Sequence, target: Path, holder: str | None = None) -> SequenceResult:
    holder = holder or describe_holder(lock_path(target))
    return SequenceResult(
        seq.name, "skipped",
        f"{target.name} is locked by {holder}: another labelgen run is writing it (--wait waits for it)",
        target,
    )


def summary_dict(summary: RunSummary) -> dict:
    return {"results": [asdict(r) | {"path": str(r.path) if r.path else None} for r in summary.results]}
