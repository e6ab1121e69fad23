"""A whole dataset: find the sequences, decide what is to be done, hand the jobs to an executor.

:func:`run_dataset` (what ``labelgen run`` calls): discovery and ingestion, the job array's share,
what each shard on disk needs (:mod:`labelgen.run.freshness`), the profile's skip rules, then the
executor (:mod:`labelgen.run.executor`). Every check that can fail does so before a teacher loads.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

from labelgen.atomic import clean_up_dead_runs
from labelgen.errors import ConfigError
from labelgen.lock import ShardLock, ShardLocked, is_locked, remove_unheld_locks
from labelgen.mot import Sequence
from labelgen.run.config import RayOptions, RunConfig, RunOptions
from labelgen.run.executor import FrameProgress, get_executor
from labelgen.run.freshness import check_out_dir, record_hashes, shard_state
from labelgen.run.plan import assess, open_sequences
from labelgen.run.job import RunContext, RunSummary, SequenceJob, SequenceResult, locked_result, log_redo
from labelgen.run.split import check_shard
from teachers import registry

log = logging.getLogger("labelgen")


def run_options(options: RunOptions | None = None, **changes: Any) -> RunOptions:
    """``options`` (default: :class:`RunOptions`) with ``changes``; an unknown name is a ConfigError.
    ``ray_address``, ``workers``, ``gpus_per_worker``, ``cpus_per_worker`` and ``runtime_env`` go to
    ``options.ray``."""
    options = options or RunOptions()
    ray = {key: changes.pop(key) for key in ("workers", "gpus_per_worker", "cpus_per_worker", "runtime_env") if key in changes}
    if "ray_address" in changes:
        ray["address"] = changes.pop("ray_address")
    unknown = sorted(set(changes) - RunOptions.names())
    if unknown:
        raise ConfigError(f"run_dataset: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(RunOptions.names()))}")
    if ray:
        changes["ray"] = dataclasses.replace(options.ray, **ray)
    return dataclasses.replace(options, **changes)


def run_dataset(root: Path, out_dir: Path, config: RunConfig, options: RunOptions | None = None, *,
                summary: RunSummary | None = None, **changes: Any) -> RunSummary:
    """Label every sequence under ``root`` into ``out_dir/<sequence folder>.h5``.

    ``config`` decides the shards' content; ``options`` (:class:`RunOptions`, or its fields as
    keywords: ``run_dataset(root, out, config, force=True, progress=False)``) how the run goes.

    A shard on disk is skipped when it is complete and valid, was written with the same
    ``config_hash`` and records the same input fingerprint (:mod:`labelgen.fingerprint`); otherwise
    it is redone and the log says why. Sequences the profile has nothing to label in (no gt, no
    box left after the filters, deptr-mot: too short for a clip) are skipped with the reason, and
    a run that labels nothing at all is a ConfigError saying why unless ``allow_empty``. Each shard
    is decided and written under its lock (:mod:`labelgen.lock`). ``shard=(i, n)`` labels task
    ``i`` of ``n``'s share (:mod:`labelgen.run.split`); ``executor="ray"`` labels on Ray actors.
    ``summary`` (optional) is filled as results come, so that a caller interrupted midway still
    has what was done.
    """
    from tqdm.auto import tqdm

    given = set(changes) | (set() if options is None else {
        f.name for f in dataclasses.fields(RunOptions) if getattr(options, f.name) != getattr(RunOptions(), f.name)})
    options = run_options(options, **changes)
    executor = get_executor(options, given)
    depth_cls, depth_opts = registry.resolve(registry.DEPTH, config.depth)
    check_features(config.features, depth_cls.name, depth_cls.resolve(depth_opts).features)  # type: ignore[attr-defined]
    config.stored_features()  # the profile's feature rules, before anything runs
    shard = check_shard(options.shard) if options.shard is not None else None
    if options.executor != "local":  # the workers may run elsewhere, in another folder
        root, out_dir = Path(root).absolute(), Path(out_dir).absolute()
    out_dir = Path(out_dir)
    config_hash = config.config_hash()
    summary = summary if summary is not None else RunSummary()
    seqs = open_sequences(Path(root), out_dir, config, options, shard, summary)
    check_out_dir(out_dir)
    clean_up_dead_runs(out_dir)
    stale = remove_unheld_locks(out_dir)
    if stale:
        log.info("removed %d lock file%s no run holds (left by a killed run) in %s", len(stale),
                 "" if len(stale) == 1 else "s", out_dir)
    jobs = _decide(seqs, out_dir, config, config_hash, options, summary)
    for result in summary.results:
        if result.status == "skipped":
            log.info("skip %s: %s", result.name, result.reason)
    # (a job-array task whose share is empty has no results: not an error)
    nothing = not jobs and summary.results and not any(r.status == "failed" or r.path is not None for r in summary.results)
    if nothing and not options.allow_empty:
        raise ConfigError(_nothing_to_label(summary, config))
    for job in jobs:
        log_redo(job.seq, job.first)
    if not jobs:
        return summary
    warning = registry.stand_in_warning(depth_cls, registry.resolve(registry.SEGMENTER, config.segmenter)[0],
                                        [job.seq for job in jobs])
    if warning is not None:
        log.warning("%s", warning)
    ctx = RunContext(out_dir, config, config_hash, options)
    total = sum(job.seq.num_frames for job in jobs)
    with tqdm(total=total, unit="frame", disable=not options.progress, dynamic_ncols=True) as bar:
        first = len(summary.results)
        done = executor.run(ctx, jobs, FrameProgress(bar, jobs), summary.results.append)  # as they come
    summary.results[first:] = done  # in the jobs' order
    return summary


def check_features(features: tuple[str, ...], teacher: str, offered: Any) -> None:
    """A ConfigError naming --features unless the depth teacher ``teacher`` offers each of ``features``."""
    unknown = [name for name in features if name not in offered]
    if unknown:
        raise ConfigError(
            f"--features {','.join(features)}: depth teacher '{teacher}' offers no feature {', '.join(unknown)}; "
            f"it offers: {', '.join(offered) or 'none'}"
        )


def _decide(seqs: list[Sequence], out_dir: Path, config: RunConfig, config_hash: str, options: RunOptions,
            summary: RunSummary) -> list[SequenceJob]:
    """What each sequence needs (:func:`labelgen.run.plan.assess`): skipped (the profile's rules, a
    current shard), locked (another run writes it), failed (its inputs cannot be fingerprinted),
    a first --verify-images run's hashes recorded, or a job."""
    jobs: list[SequenceJob] = []
    recorded = 0
    for item in assess(seqs, out_dir, config, config_hash, options, summary):
        seq, target, fingerprint, state = item.seq, item.target, item.fingerprint, item.state
        if item.error is not None:
            if not options.keep_going:
                raise item.error
            reason = f"cannot fingerprint the inputs: {item.error}"
            log.error("failed %s: %s", seq.name, reason)
            summary.results.append(SequenceResult(seq.name, "failed", reason))
        elif state.record_hashes and not options.force and _record_hashes(target, fingerprint, config_hash):
            recorded += 1
            summary.results.append(SequenceResult(
                seq.name, "skipped", "up to date; its image content hashes recorded (first --verify-images run)", target))
        elif state.current and not options.force:
            summary.results.append(SequenceResult(seq.name, "skipped", state.reason, target))
        elif not options.wait_for_locks and is_locked(target):
            summary.results.append(locked_result(seq, target))
        else:
            jobs.append(SequenceJob(seq, fingerprint, state))
    if recorded:
        log.info("--verify-images: recorded the content hashes of %d shard(s) whose images' names, sizes and times "
                 "are unchanged, instead of relabelling them", recorded)
    return jobs


def _record_hashes(target: Path, fingerprint: dict, config_hash: str) -> bool:
    """Write the content-hashed ``fingerprint`` into the shard ``target`` under its lock, if it is still
    the shard that lacked them; False when another run holds it or it changed meanwhile."""
    lock = ShardLock(target)
    try:
        lock.acquire()
    except ShardLocked:
        return False
    try:
        if not shard_state(target, config_hash, fingerprint, True).record_hashes:
            return False
        record_hashes(target, fingerprint)
        return True
    finally:
        lock.release()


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


__all__ = ["RayOptions", "run_dataset", "run_options"]
