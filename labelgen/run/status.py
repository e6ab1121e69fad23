"""``labelgen status``: the state of every sequence of a job, from what is on disk.

For a Slurm array or several Ray drivers writing one ``--out``, no process knows the whole job:
the state is read from the files every run leaves there (the shards and their input
fingerprints, the locks, the failure records ``.<name>.h5.failed.json``), with the same
configuration and filters as ``labelgen run``. Each sequence is one of:

* ``done``: its shard is current (same configuration and inputs);
* ``stale``: a shard is there but would be redone (and why: the reasons ``run`` prints);
* ``missing``: no shard yet;
* ``failed``: no current shard, and the last attempt failed (its error, host, time);
* ``locked``: a run is writing it now (which pid on which host, since when);
* ``skipped``: nothing to label in it (no gt, no box left, too short for the profile).

Nothing is written: not the shards, not the hash cache.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from labelgen.lock import describe_holder, is_locked, lock_path
from labelgen.run.config import RunConfig, RunOptions
from labelgen.run.freshness import read_failure
from labelgen.run.job import RunSummary
from labelgen.run.plan import assess, open_sequences
from labelgen.run.split import check_shard

STATES = ("done", "stale", "missing", "failed", "locked", "skipped")


@dataclass(frozen=True)
class SequenceStatus:
    name: str
    state: str  # one of STATES
    detail: str = ""
    shard: str | None = None


@dataclass(frozen=True)
class JobStatus:
    sequences: list[SequenceStatus]

    def count(self, state: str) -> int:
        return sum(s.state == state for s in self.sequences)

    @property
    def complete(self) -> bool:
        """Every sequence with something to label is done and current."""
        return all(s.state in ("done", "skipped") for s in self.sequences)

    def as_dict(self) -> dict:
        return {"complete": self.complete, "totals": {state: self.count(state) for state in STATES},
                "sequences": [asdict(s) for s in self.sequences]}


def job_status(root: Path, out_dir: Path, config: RunConfig, options: RunOptions | None = None) -> JobStatus:
    """The state of every sequence under ``root`` (this task's share with ``options.shard``) for a run
    of ``config`` into ``out_dir`` (see the module docstring)."""
    options = options or RunOptions()
    out_dir = Path(out_dir)
    shard = check_shard(options.shard) if options.shard is not None else None
    summary = RunSummary()
    seqs = open_sequences(Path(root), out_dir, config, options, shard, summary)
    out: list[SequenceStatus] = [SequenceStatus(r.name, "failed", f"cannot open: {r.reason}") for r in summary.results]
    summary.results.clear()
    found = assess(seqs, out_dir, config, config.config_hash(), options, summary, save_cache=False)
    out += [SequenceStatus(r.name, "skipped", r.reason) for r in summary.results]
    for item in found:
        out.append(_state(item))
    order = {seq.name: k for k, seq in enumerate(seqs)}
    out.sort(key=lambda s: order.get(s.name, -1))
    return JobStatus(out)


def _state(item) -> SequenceStatus:
    seq, target, state = item.seq, item.target, item.state
    shown = str(target)
    if item.error is not None:
        return SequenceStatus(seq.name, "failed", f"cannot fingerprint the inputs: {item.error}", shown)
    if is_locked(target):
        return SequenceStatus(seq.name, "locked", f"being written by {describe_holder(lock_path(target))}", shown)
    if state.current:
        return SequenceStatus(seq.name, "done", "", shown)
    failure = read_failure(target)
    if failure is not None:
        where = f" (attempt {failure.get('attempts', 1)}, pid {failure.get('pid')} on {failure.get('host')} at {failure.get('time')})"
        return SequenceStatus(seq.name, "failed", failure["reason"] + where, shown)
    if target.exists():
        return SequenceStatus(seq.name, "stale", state.reason, shown)
    return SequenceStatus(seq.name, "missing", "", shown)
