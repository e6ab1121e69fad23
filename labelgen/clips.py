"""Training clips as the DepTR-MOT trainer samples them: L frames, K apart, one clip per start.

A clip starting at frame position ``p`` (0-based row in the sequence's sorted frames) holds the
positions ``p, p + K, ..., p + (L - 1) K``; one clip starts at every ``p`` with a complete clip,
``p = 0 .. F - (L - 1) K - 1``. No padding, no repetition at the end: a sequence of F <= (L - 1) K
frames has no clip, and a frame belongs to up to L clips (tests/data/parity/deptr/SPEC.md (b)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labelgen.errors import ConfigError

DEFAULT_LENGTH = 4  # window_len of the authors' config
DEFAULT_INTERVAL = 2  # window_interval


@dataclass(frozen=True)
class TrainingClip:
    """Clip ``number`` (= its start position) and the frame rows it holds, in order."""

    number: int
    rows: tuple[int, ...]


def plan_training_clips(num_frames: int, length: int = DEFAULT_LENGTH, interval: int = DEFAULT_INTERVAL) -> list[TrainingClip]:
    """Every complete clip of ``length`` frames ``interval`` apart over ``num_frames`` frames."""
    if length < 1 or interval < 1:
        raise ConfigError(f"clip length and interval must be >= 1, got length={length}, interval={interval}")
    span = (length - 1) * interval
    return [
        TrainingClip(start, tuple(range(start, start + span + 1, interval)))
        for start in range(max(0, num_frames - span))
    ]


def last_clip_of_row(clips: list[TrainingClip], num_frames: int) -> np.ndarray:
    """(num_frames,) int64: the last clip holding each frame row, -1 for rows in no clip."""
    last = np.full(num_frames, -1, np.int64)
    for clip in clips:
        last[list(clip.rows)] = clip.number
    return last
