"""Fixtures for the MOT ingestion tests: tiny generated sequences on disk.

``make_sequence(root, name, n_frames, width, height, gt_rows=... | gt_text=..., ...)`` writes a
MOTChallenge-style sequence folder (``seqinfo.ini``, ``img1/*.jpg``, ``gt/gt.txt``) and returns
its path. Images are small solid-colour JPEGs, one colour per frame, so a test can tell frames
apart after decoding.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Sequence as Seq

import cv2
import numpy as np
import pytest

MOT17_MINI = Path(__file__).resolve().parents[2] / "data" / "MOT17-mini"  # tests/data, in the repository


def frame_colour(i: int) -> tuple[int, int, int]:
    """The RGB colour of the i-th written image (0-based position); far apart so JPEG can't blur them."""
    return ((40 * i + 30) % 256, (200 - 50 * i) % 256, (90 + 70 * i) % 256)


def write_image(path: Path, width: int, height: int, rgb: tuple[int, int, int] = (100, 150, 200)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.empty((height, width, 3), np.uint8)
    image[:] = rgb[::-1]  # cv2 writes BGR
    assert cv2.imwrite(str(path), image), path
    return path


def gt_line(row: object) -> str:
    if isinstance(row, str):
        return row
    return ",".join(str(v) for v in row)  # type: ignore[union-attr]


def _make_sequence(
    root: Path,
    name: str = "SEQ-01",
    n_frames: int = 3,
    width: int = 64,
    height: int = 48,
    gt_rows: Iterable[object] | None = None,
    gt_text: str | None = None,
    *,
    first_index: int = 1,
    digits: int = 6,
    ext: str = ".jpg",
    seqinfo: dict[str, object] | None = None,
    write_seqinfo: bool = True,
    image_names: Seq[int | str] | None = None,
    image_size: tuple[int, int] | None = None,
    split: str | None = None,
) -> Path:
    """Write a sequence folder ``root[/split]/name`` and return its path.

    ``gt_rows``: tuples/lists joined with commas, or ready-made line strings; ``gt_text``: the raw
    file text. Neither: no ``gt/`` folder (a test-split sequence). ``seqinfo``: overrides of the
    ``[Sequence]`` keys; a value of ``None`` leaves the key out. ``image_names``: explicit image
    numbers (zero-padded to ``digits``) or stems, instead of ``first_index .. first_index+n-1``.
    ``image_size``: the size actually written, if it should differ from what seqinfo says.
    """
    assert gt_rows is None or gt_text is None, "give gt_rows or gt_text, not both"
    seq_dir = Path(root) / split / name if split else Path(root) / name
    seq_dir.mkdir(parents=True, exist_ok=True)
    names = list(image_names) if image_names is not None else list(range(first_index, first_index + n_frames))
    stems = [n if isinstance(n, str) else str(n).zfill(digits) for n in names]
    w, h = image_size or (width, height)
    for i, stem in enumerate(stems):
        write_image(seq_dir / "img1" / f"{stem}{ext}", w, h, frame_colour(i))
    if write_seqinfo:
        keys: dict[str, object] = {
            "name": name,
            "imDir": "img1",
            "frameRate": 30,
            "seqLength": len(stems),
            "imWidth": width,
            "imHeight": height,
            "imExt": ext,
        }
        keys.update(seqinfo or {})
        body = "".join(f"{k}={v}\n" for k, v in keys.items() if v is not None)
        (seq_dir / "seqinfo.ini").write_text("[Sequence]\n" + body, encoding="utf-8")
    if gt_rows is not None:
        gt_text = "".join(gt_line(r) + "\n" for r in gt_rows)
    if gt_text is not None:
        (seq_dir / "gt").mkdir(exist_ok=True)
        (seq_dir / "gt" / "gt.txt").write_text(gt_text, encoding="utf-8")
    return seq_dir


@pytest.fixture
def make_sequence():
    """The sequence-folder factory (see :func:`_make_sequence`); pass ``tmp_path`` as the root."""
    return _make_sequence


@pytest.fixture
def write_jpeg():
    """``write_jpeg(path, width, height, rgb=...)``: one solid-colour image (format from the suffix)."""
    return write_image


@pytest.fixture
def colour_of():
    """``colour_of(i)``: the RGB colour make_sequence gives the i-th image of a sequence."""
    return frame_colour


@pytest.fixture
def mot17_mini() -> Path:
    """The real 4-frame MOT17 copy in tests/data (read-only); skips the test when absent."""
    root = MOT17_MINI.resolve()
    if not (root / "train" / "MOT17-02-FRCNN" / "seqinfo.ini").is_file():
        pytest.skip(f"real test data not found at {root}")
    return root
