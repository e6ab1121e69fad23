"""What a run over a dataset finds, before anything is labelled: its sequences (this task's share),
opened, and what each needs (the profile's skip rules, the shard on disk, another run's lock).
:func:`labelgen.run.driver.run_dataset` acts on it; ``labelgen status`` reports it.
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from labelgen import fingerprint as fp
from labelgen.errors import ConfigError, LabelgenError
from labelgen.mot import Sequence, discover
from labelgen.run.config import RunConfig, RunOptions
from labelgen.run.freshness import ShardState, check_collisions, shard_name, shard_state
from labelgen.run.job import RunSummary, SequenceResult
from labelgen.run.split import select_shard
from teachers import registry

log = logging.getLogger("labelgen")

#: Threads fingerprinting the sequences of a run (stat calls, small files: the disk's, not the CPU's).
FINGERPRINT_THREADS = 8


def open_sequences(root: Path, out_dir: Path, config: RunConfig, options: RunOptions,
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


@dataclass(frozen=True)
class Assessed:
    """A sequence the profile has something to label in, and what its shard on disk needs."""

    seq: Sequence
    target: Path
    fingerprint: dict | None  # None when its inputs could not be fingerprinted (``error``)
    state: ShardState | None
    error: OSError | None = None


def assess(seqs: list[Sequence], out_dir: Path, config: RunConfig, config_hash: str, options: RunOptions,
           summary: RunSummary, save_cache: bool = True) -> list[Assessed]:
    """The sequences of ``seqs`` to consider, each with its input fingerprint and shard state; those
    the profile has nothing to label in go to ``summary`` as skipped. The fingerprints and states
    are found in :data:`FINGERPRINT_THREADS` threads (the first sequence alone first, so a
    checkpoint is hashed once and then found in the cache)."""
    teachers = {
        "depth": registry.resolve(registry.DEPTH, config.depth),
        "segmenter": registry.resolve(registry.SEGMENTER, config.segmenter),
    }
    cache = fp.HashCache(out_dir / fp.CACHE_NAME)
    todo: list[Sequence] = []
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
        else:
            todo.append(seq)

    def one(seq: Sequence) -> Assessed:
        target = out_dir / shard_name(seq)
        try:
            fingerprint = fp.sequence_fingerprint(seq, teachers, cache, options.verify_images)
        except OSError as exc:  # e.g. an image deleted or unreadable since the folder was listed
            return Assessed(seq, target, None, None, exc)
        state = shard_state(target, config_hash, fingerprint, options.verify_images, cache)
        return Assessed(seq, target, fingerprint, state)

    assessed = [one(seq) for seq in todo[:1]]
    with ThreadPoolExecutor(FINGERPRINT_THREADS, thread_name_prefix="labelgen-fingerprint") as pool:
        assessed += list(pool.map(one, todo[1:]))
    if save_cache:
        cache.save()
    return assessed
