"""Shards for the consuming side: three sequences of 7, 3 and 1 frames with features."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from consume_shards import write_images, write_shard

FRAMES = {"SEQ-A": 7, "SEQ-B": 3, "SEQ-C": 1}


@dataclass
class ShardSet:
    split: Path  # split folder with SEQ-A/, SEQ-B/, SEQ-C/ (images)
    shards: list[Path]  # SEQ-A, SEQ-B, SEQ-C; only SEQ-A's ``source`` attribute exists


@pytest.fixture(scope="session")
def shard_set(tmp_path_factory) -> ShardSet:
    root = tmp_path_factory.mktemp("consume")
    split = root / "data" / "train"
    shards = []
    for seed, (name, frames) in enumerate(FRAMES.items()):
        seq_dir = write_images(split / name, frames)
        source = seq_dir if name == "SEQ-A" else None
        shards.append(write_shard(root / "shards" / f"{name}.h5", name, frames, source=source, seed=seed))
    return ShardSet(split, shards)
