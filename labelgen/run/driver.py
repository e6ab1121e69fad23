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

from labelgen import fingerprint as fp
from labelgen.atomic import clean_up_dead_runs
from labelgen.errors import ConfigError, LabelgenError
from labelgen.lock import is_locked
from labelgen.mot import Sequence, discover
from labelgen.run.config import RayOptions, RunConfig, RunOptions
from labelgen.run.executor import get_executor
from labelgen.run.freshness import check_collisions, check_out_dir, shard_name, shard_state
from labelgen.run.job import RunContext, RunSummary, SequenceJob, SequenceResult, locked_result, log_redo
from labelgen.run.split import check_shard, select_shard
from teachers import registry

log = logging.getLogger("labelgen")


def run_options(options: RunOptions | None = None, **changes: Any) -> RunOptions:
    """``options`` (default: :class:`RunOptions`) with ``changes``; an unknown name is a ConfigError.
    ``ray_address``, ``workers`` and ``gpus_per_worker`` go to ``options.ray``."""
    options = options or RunOptions()
    ray = {key: changes.pop(key) for key in ("workers", "gpus_per_worker") if key in changes}
    if "ray_address" in changes:
        ray["address"] = changes.pop("ray_address")
    unknown = sorted(set(changes) - RunOptions.names())
    if unknown:
        raise ConfigError(f"run_dataset: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(RunOptions.names()))}")
    if ray:
        changes["ray"] = dataclasses.replace(options.ray, **ray)
    return dataclasses.replace(options, **changes)


def run_dataset(root: Path, out_dir: Path, config: RunConfig, options: RunOptions | None = None,
                **changes: Any) -> RunSummary:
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
    """
    from tqdm.auto import tqdm

    options = run_options(options, **changes)
    executor = get_executor(options)
    depth_cls, depth_opts = registry.resolve(registry.DEPTH, config.depth)
    check_features(config.features, depth_cls.name, depth_cls.resolve(depth_opts).features)  # type: ignore[attr-defined]
    config.stored_features()  # the profile's feature rules, before anything runs
    shard = check_shard(options.shard) if options.shard is not None else None
    if options.executor != "local":  # the workers may run elsewhere, in another folder
        root, out_dir = Path(root).absolute(), Path(out_dir).absolute()
    out_dir = Path(out_dir)
    config_hash = config.config_hash()
    summary = RunSummary()
    seqs = _open_sequences(Path(root), out_dir, config, options, shard, summary)
    check_out_dir(out_dir)
    clean_up_dead_runs(out_dir)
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
        summary.results += executor.run(ctx, jobs, bar)
    return summary


def check_features(features: tuple[str, ...], teacher: str, offered: Any) -> None:
    """A ConfigError naming --features unless the depth teacher ``teacher`` offers each of ``features``."""
    unknown = [name for name in features if name not in offered]
    if unknown:
        raise ConfigError(
            f"--features {','.join(features)}: depth teacher '{teacher}' offers no feature {', '.join(unknown)}; "
            f"it offers: {', '.join(offered) or 'none'}"
        )


def _open_sequences(root: Path, out_dir: Path, config: RunConfig, options: RunOptions,
                    shard: tuple[int, int] | None, summary: RunSummary) -> list[Sequence]:
    """The sequences of this run (this task's share), opened; those that do not open are failures."""
    seqs: list[Sequence] = []
    unopened: list[tuple[Path, LabelgenError]] = []
    for path in discover(root, options.seqmap, list(options.sequences) if options.sequences else None):
        try:
            seqs.append(Sequence.open(path, config.box_filter, strict=options.strict))
        except LabelgenError as exc:
            if not options.keep_going:
                raise
            unopened.append((path, exc))
    check_collisions([s for s in seqs if s.has_gt], out_dir)
    if shard is not None:
        seqs, unopened = select_shard(root, seqs, unopened, shard)
    for path, exc in unopened:
        log.error("%s", exc)
        summary.results.append(SequenceResult(path.name, "failed", str(exc)))
    return seqs


def _decide(seqs: list[Sequence], out_dir: Path, config: RunConfig, config_hash: str, options: RunOptions,
            summary: RunSummary) -> list[SequenceJob]:
    """What each sequence needs: skipped (the profile's rules, a current shard, another run's lock),
    failed (its inputs cannot be fingerprinted), or a job."""
    teachers = {
        "depth": registry.resolve(registry.DEPTH, config.depth),
        "segmenter": registry.resolve(registry.SEGMENTER, config.segmenter),
    }
    cache = fp.HashCache(out_dir / fp.CACHE_NAME)
    jobs: list[SequenceJob] = []
    for seq in seqs:
        for problem in seq.problems:
            log.warning("%s", problem)
        for note in seq.notes:
            log.info("%s: %s", seq.name, note)
        target = out_dir / shard_name(seq)
        if target.exists() and not target.is_file():
            raise ConfigError(f"{target}: is a folder (or another non-file) where the shard of {seq.path} goes; move it away")
        reason = config.profile.skip_reason(seq)
        if reason is not None:
            summary.results.append(SequenceResult(seq.name, "skipped", reason))
            continue
        try:
            fingerprint = fp.sequence_fingerprint(seq, teachers, cache, options.verify_images)
        except OSError as exc:  # e.g. an image deleted or unreadable since the folder was listed
            if not options.keep_going:
                raise
            reason = f"cannot fingerprint the inputs: {exc}"
            log.error("failed %s: %s", seq.name, reason)
            summary.results.append(SequenceResult(seq.name, "failed", reason))
            continue
        state = shard_state(target, config_hash, fingerprint, options.verify_images)
        if state.current and not options.force:
            summary.results.append(SequenceResult(seq.name, "skipped", state.reason, target))
            continue
        if not options.wait_for_locks and is_locked(target):
            summary.results.append(locked_result(seq, target))
            continue
        jobs.append(SequenceJob(seq, fingerprint, state))
    cache.save()
    return jobs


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
