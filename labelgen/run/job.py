"""One sequence of a run, as every executor labels it: lock -> decide -> profile.label -> result.

:func:`label_job` takes the shard's lock (skips the shard when another run holds it, or waits
with ``--wait``), decides again under the lock whether the shard is current, labels it through
the profile (:meth:`labelgen.profiles.base.Profile.label`) and releases the lock. It knows no
executor: the local one calls it in this process, the Ray one in its actors.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from labelgen import fingerprint as fp
from labelgen.errors import ConfigError, LabelgenError
from labelgen.lock import ShardLock, ShardLocked, describe_holder, lock_path
from labelgen.mot import Sequence
from labelgen.profiles.base import LabelTask
from labelgen.run.config import RunConfig, RunOptions
from labelgen.run.freshness import ShardState, clear_failure, record_failure, shard_name, shard_state
from teachers import registry
from teachers.base import DepthTeacher, Segmenter

log = logging.getLogger("labelgen")


@dataclass
class SequenceResult:
    name: str
    status: str  # "done", "skipped" (nothing to do), "locked" (another run writes it), "failed"
    reason: str = ""
    path: Path | None = None
    frames: int = 0
    instances: int = 0
    flagged: int = 0  # labelgen.labels.count_flagged: empty-mask or segmenter-fallback instances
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


def summary_dict(summary: RunSummary) -> dict:
    return {"results": [asdict(r) | {"path": str(r.path) if r.path else None} for r in summary.results]}


@dataclass(frozen=True)
class RunContext:
    """What labelling one sequence of a run needs besides the sequence and the teachers (sent to
    every worker of an executor)."""

    out_dir: Path
    config: RunConfig
    config_hash: str
    options: RunOptions = field(default_factory=RunOptions)


@dataclass(frozen=True)
class SequenceJob:
    """A sequence to label, its input fingerprint, and what the run found on disk for it."""

    seq: Sequence
    fingerprint: dict
    first: ShardState


def build_teachers(config: RunConfig, device: str) -> tuple[DepthTeacher, Segmenter]:
    """The run's teachers, built from their specs on ``device`` (a CUDA device torch cannot see
    is a ConfigError)."""
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"--device {device}: this torch ({torch.__version__}) sees no CUDA GPU")
    return registry.build_depth(config.depth, device), registry.build_segmenter(config.segmenter, device)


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
) -> SequenceResult:
    """Label every frame of ``seq`` with built teachers and write the shard ``out_path`` (temp file,
    then rename), under ``config``'s profile; no lock (:func:`label_job` holds it).

    The default profile runs :mod:`labelgen.engine`: with ``overlap`` the teacher works on the next
    window while the current one is stitched, segmented, labelled and written, and
    ``decode_workers`` threads decode the next window's images; without, the same stages run one
    after another in this thread (same shard). An exception of any stage is raised here with a
    note naming the sequence and the stage. ``input_fingerprint`` is the recorded
    :mod:`labelgen.fingerprint` text (computed from ``seq`` and the teachers when None).
    """
    if input_fingerprint is None:
        teachers = {"depth": (type(depth_teacher), depth_teacher.config), "segmenter": (type(segmenter), segmenter.config)}
        input_fingerprint = fp.encode(fp.sequence_fingerprint(seq, teachers))
    task = LabelTask(
        seq, depth_teacher, segmenter, Path(out_path),
        features=config.profile.stored_features(config.features, depth_teacher.contract.features),
        save_depth=config.save_depth, storage=config.storage, config_hash=config_hash,
        input_fingerprint=input_fingerprint, on_frame=on_frame, decode_workers=decode_workers, overlap=overlap,
    )
    outcome = config.profile.label(task)
    return SequenceResult(
        seq.name, "done", path=outcome.path, frames=outcome.frames, instances=outcome.instances,
        flagged=outcome.flagged, seconds=outcome.seconds, warnings=list(outcome.warnings),
    )


def label_job(
    ctx: RunContext,
    job: SequenceJob,
    depth_teacher: DepthTeacher,
    segmenter: Segmenter,
    on_frame: Callable[[], None] | None = None,
) -> SequenceResult:
    """One sequence of a run (see the module docstring). A LabelgenError is the sequence's failure
    (raised without ``keep_going``); a ConfigError or an OSError (storage) stops the run."""
    seq, fingerprint, first = job.seq, job.fingerprint, job.first
    options = ctx.options
    target = ctx.out_dir / shard_name(seq)
    lock = ShardLock(
        target, wait=options.wait_for_locks,
        on_wait=lambda holder, name=seq.name: log.info("%s: waiting for the shard's lock, held by %s", name, holder),
    )
    try:
        lock.acquire()
    except ShardLocked as exc:
        result = locked_result(seq, target, exc.holder)
        log.info("skip %s: %s", result.name, result.reason)
        return result
    try:
        # Decided again under the lock: another run may have written it meanwhile.
        state = shard_state(target, ctx.config_hash, fingerprint, options.verify_images)
        if state.current and not options.force:
            result = SequenceResult(seq.name, "skipped", state.reason + " (written by another run meanwhile)", target)
            log.info("skip %s: %s", result.name, result.reason)
            return result
        if state != first:
            log_redo(seq, state)
        if state.current:  # and --force
            state = ShardState(False, "up to date, redone as asked (--force)")
        result = label_sequence(
            seq, depth_teacher, segmenter, ctx.config, target, ctx.config_hash, on_frame,
            options.decode_workers, fp.encode(fingerprint),
        )
        clear_failure(target)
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
        if not options.keep_going:
            raise
        log.error("failed %s: %s", seq.name, exc)
        record_failure(target, str(exc))
        result = SequenceResult(seq.name, "failed", str(exc))
    finally:
        lock.release()
    return result


def log_redo(seq: Sequence, state: ShardState) -> None:
    if state.current:
        log.info("%s: up to date, redone as asked (--force)", seq.name)
    elif state.reason:
        log.info("%s: %s; %s", seq.name, state.reason, "replacing it" if state.replaced == "config" else "redoing")


def locked_result(seq: Sequence, target: Path, holder: str | None = None) -> SequenceResult:
    holder = holder or describe_holder(lock_path(target))
    return SequenceResult(
        seq.name, "locked",
        f"{target.name} is locked by {holder}: another labelgen run is writing it (--wait waits for it)",
        target,
    )
