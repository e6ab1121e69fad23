"""The DepTR-MOT parity vectors of tests/data/parity/deptr as a MOT sequence labelgen can read.

``parity_sequence(root)`` lays out ``root/train/DEPTR-PARITY`` with the 8 frames (img1/*.png),
the gt rows, a seqinfo.ini and the given per-box masks in the ``file`` segmenter's npz format.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

PARITY_DIR = Path(__file__).resolve().parents[2] / "data" / "parity" / "deptr"  # tests/data: the repository's copy, trimmed
NAME = "DEPTR-PARITY"
FEATURES = ("layer_2", "layer_3", "layer_4")


def parity_dir() -> Path:
    """The parity folder; skips the calling test when the shared folder is absent."""
    if not (PARITY_DIR / "expected.npz").is_file():
        pytest.skip(f"DepTR-MOT parity vectors not found at {PARITY_DIR.resolve()}")
    return PARITY_DIR


def expected() -> "np.lib.npyio.NpzFile":
    return np.load(parity_dir() / "expected.npz")


def parity_sequence(root: Path) -> Path:
    """Write the parity video as ``root/train/DEPTR-PARITY``; returns the sequence folder."""
    src = parity_dir()
    seq = root / "train" / NAME
    (seq / "img1").mkdir(parents=True)
    (seq / "gt").mkdir()
    (seq / "masks").mkdir()
    frames = sorted((src / "frames").glob("*.png"))
    for frame in frames:
        shutil.copy(frame, seq / "img1" / frame.name)
    shutil.copy(src / "gt.txt", seq / "gt" / "gt.txt")
    (seq / "seqinfo.ini").write_text(
        f"[Sequence]\nname={NAME}\nimDir=img1\nframeRate=30\nseqLength={len(frames)}\n"
        "imWidth=480\nimHeight=270\nimExt=.png\n"
    )
    masks = np.load(src / "masks.npz")
    for frame in frames:
        key = f"f{frame.stem}"
        np.savez(seq / "masks" / f"{frame.stem}.npz", masks=masks[f"{key}_masks"], track_ids=masks[f"{key}_track_ids"])
    return seq
