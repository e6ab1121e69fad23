"""Which sequences a job-array task labels (``--shard I/N``).

**Shards of a job array.** ``--shard I/N`` is 0-based: tasks ``0/N`` .. ``N-1/N`` together label
every sequence exactly once (Slurm: ``--array=0-<N-1>`` and ``--shard
$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT``). The split (:func:`assign_shards`) balances the
frames to label and depends only on each sequence's path relative to ROOT and its frame count:
sequences sorted longest first (ties by path), each to the task with the fewest frames so far
(ties: fewest sequences, then lowest index). Every task discovers the same list, so every task
computes the same split, on any machine. A sequence that cannot be opened has no frame count: it
goes to task ``sha256(path) mod N``, which reports it failed. The tasks must see the same dataset
and options (ROOT, ``--sequences``/``--seqmap``, filters); a sequence added between tasks may move
others, which the shards' locks and freshness make harmless (a shard already written is skipped,
one being written is skipped or waited for), and a rerun of the array labels what is left.
"""

from __future__ import annotations

import hashlib
import heapq
import logging
import os
from pathlib import Path
from typing import Mapping

from labelgen.errors import ConfigError, LabelgenError
from labelgen.mot import Sequence

log = logging.getLogger("labelgen")

_SHARD_RULE = (
    "--shard takes I/N with 0 <= I < N (0-based: --shard 0/N .. --shard N-1/N cover every sequence once), or "
    "slurm in a Slurm array task (the task's place in its --array range, from SLURM_ARRAY_TASK_ID/MIN/MAX)"
)


def check_shard(shard: tuple[int, int], text: str | None = None) -> tuple[int, int]:
    """``shard`` as (index, count) if 0 <= index < count, else a ConfigError stating the rule."""
    shown = text if text is not None else "/".join(str(v) for v in shard) if isinstance(shard, tuple) else repr(shard)
    try:
        index, count = shard
    except (TypeError, ValueError):
        raise ConfigError(f"--shard {shown}: {_SHARD_RULE}") from None
    if isinstance(index, bool) or isinstance(count, bool) or not isinstance(index, int) or not isinstance(count, int):
        raise ConfigError(f"--shard {shown}: {_SHARD_RULE}")
    if count < 1:
        raise ConfigError(f"--shard {shown}: N must be at least 1; {_SHARD_RULE}")
    if not 0 <= index < count:
        raise ConfigError(f"--shard {shown}: I must be 0..{count - 1}; {_SHARD_RULE}")
    return index, count


SLURM_VARIABLES = ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_MAX", "SLURM_ARRAY_TASK_STEP")


def slurm_shard(environ: Mapping[str, str] | None = None) -> tuple[int, int]:
    """(I, N) of this Slurm array task, for any index range (``--array=1-8``, ``0-30:3``): task IDs
    MIN, MIN + STEP, ... MAX are tasks 0 .. N-1. A ConfigError naming what is missing or wrong
    outside a Slurm array (a ``%`` throttle does not change the IDs)."""
    environ = os.environ if environ is None else environ
    missing = [name for name in SLURM_VARIABLES[:3] if name not in environ]
    if missing:
        raise ConfigError(
            f"--shard slurm: {', '.join(missing)} not set: not a Slurm array task (sbatch --array=...); "
            "or give --shard I/N"
        )
    try:
        task, low, high = (int(environ[name]) for name in SLURM_VARIABLES[:3])
        step = int(environ.get("SLURM_ARRAY_TASK_STEP", "1") or 1)
    except ValueError:
        shown = ", ".join(f"{n}={environ.get(n)!r}" for n in SLURM_VARIABLES if n in environ)
        raise ConfigError(f"--shard slurm: the Slurm array variables are not whole numbers ({shown})") from None
    if step < 1 or high < low or not low <= task <= high or (task - low) % step:
        raise ConfigError(
            f"--shard slurm: task {task} is not one of {low}..{high} step {step} (SLURM_ARRAY_TASK_ID/MIN/MAX/STEP)"
        )
    return check_shard(((task - low) // step, (high - low) // step + 1), f"slurm (task {task} of {low}-{high}:{step})")


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> (I, N), checked (:func:`check_shard`); ``"slurm"``: :func:`slurm_shard`."""
    if str(text).strip().lower() == "slurm":
        return slurm_shard()
    parts = str(text).strip().split("/")
    if len(parts) != 2:
        raise ConfigError(f"--shard {text}: {_SHARD_RULE}")
    try:
        index, count = (int(p.strip()) for p in parts)
    except ValueError:
        raise ConfigError(f"--shard {text}: {_SHARD_RULE}") from None
    return check_shard((index, count), text)


def shard_key(path: Path, root: Path) -> str:
    """A sequence's key in the split: its folder relative to ROOT, '/'-separated (the folder's
    name when ROOT is the sequence itself)."""
    path, root = Path(path), Path(root)
    try:
        rel = path.relative_to(root).as_posix()
    except ValueError:
        rel = path.name
    return rel if rel not in ("", ".") else path.name


def hash_shard(key: str, count: int) -> int:
    """The task of a sequence that has no frame count: ``sha256(key) mod count``."""
    return int.from_bytes(hashlib.sha256(key.encode("utf-8")).digest()[:8], "big") % count


def assign_shards(items: list[tuple[str, int]], count: int) -> list[int]:
    """The task (0..count-1) of each (key, frames) item: longest first, ties by key, each to the
    task with the fewest frames so far (then the fewest items, then the lowest index).

    Depends only on the items (not their order, nor the machine); keys must be unique.
    """
    if count < 1:
        raise ConfigError(f"--shard: N must be at least 1; {_SHARD_RULE}")
    order = sorted(range(len(items)), key=lambda k: (-int(items[k][1]), items[k][0]))
    heap = [(0, 0, task) for task in range(count)]  # (frames, items, task)
    out = [0] * len(items)
    for k in order:
        frames, n, task = heapq.heappop(heap)
        out[k] = task
        heapq.heappush(heap, (frames + max(int(items[k][1]), 0), n + 1, task))
    return out


def select_shard(
    root: Path, seqs: list[Sequence], unopened: list[tuple[Path, LabelgenError]], shard: tuple[int, int]
) -> tuple[list[Sequence], list[tuple[Path, LabelgenError]]]:
    """Task ``shard[0]`` of ``shard[1]``'s share (:func:`assign_shards`): balanced by the frames to
    label; a sequence that did not open goes by a hash of its path."""
    index, count = shard
    keys = [shard_key(seq.path, root) for seq in seqs]
    frames = [seq.num_frames if seq.has_gt and seq.rows_kept else 0 for seq in seqs]
    tasks = assign_shards(list(zip(keys, frames)), count)
    mine = [seq for seq, task in zip(seqs, tasks) if task == index]
    mine_unopened = [
        (path, exc) for path, exc in unopened if hash_shard(shard_key(path, root), count) == index
    ]
    log.info(
        "shard %d/%d: %d of %d sequences (%d of %d frames to label)", index, count, len(mine) + len(mine_unopened),
        len(seqs) + len(unopened), sum(f for f, t in zip(frames, tasks) if t == index), sum(frames),
    )
    return mine, mine_unopened
