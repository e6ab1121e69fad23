"""Decoding every image of a sequence, to find corrupt, truncated and mis-sized ones before a run does.

``labelgen datasets`` decodes only each sequence's first image unless given ``--check-images``;
then :func:`check_images` decodes them all, in a thread pool (OpenCV releases the GIL while it
reads and decodes), with the same :func:`labelgen.mot.images.load_rgb` and the same size check
against ``seqinfo.ini`` that the label job uses, so an image it passes is one the job can read.
"""

from __future__ import annotations

import os
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from labelgen.errors import DataError
from labelgen.mot.images import load_rgb
from labelgen.mot.sequence import Problem, Sequence


def default_workers() -> int:
    """Decoding threads when none are asked for: one per CPU, at most 32."""
    return max(1, min(32, os.cpu_count() or 1))


def _check_one(path: Path, size: tuple[int, int]) -> Problem | None:
    try:
        load_rgb(path, size)
    except DataError as exc:
        return Problem(exc.reason, path)
    return None


def check_images(
    seq: Sequence, workers: int | None = None, progress: bool = False, limit: int | None = None
) -> list[Problem]:
    """One :class:`Problem` per image of ``seq`` that cannot be read, is corrupt or truncated, or
    differs in size from ``seqinfo.ini``, in image order; an empty list when every image is fine.

    ``workers``: decoding threads (default :func:`default_workers`); ``progress``: a tqdm bar on
    stderr; ``limit``: check only the first ``limit`` images.
    """
    paths = seq.image_paths if limit is None else seq.image_paths[:limit]
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    from tqdm import tqdm

    bar = tqdm(total=len(paths), desc=f"decoding {seq.name}", unit="img", file=sys.stderr, disable=not progress, leave=False)
    found: list[Problem] = []
    try:
        if workers == 1 or len(paths) <= 1:
            results = (_check_one(path, seq.size) for path in paths)
            for problem in results:
                bar.update()
                if problem is not None:
                    found.append(problem)
        else:
            pool = ThreadPoolExecutor(max_workers=min(workers, len(paths)), thread_name_prefix="check-images")
            try:
                for problem in pool.map(_check_one, paths, [seq.size] * len(paths)):
                    bar.update()
                    if problem is not None:
                        found.append(problem)
            finally:  # on Ctrl-C, drop the queued images instead of decoding them all first
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        bar.close()
    return found
