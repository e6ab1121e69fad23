"""benchmarks/bench_clip_dataset.py runs end to end, tiny (8 frames 320x180, trainer input 112x224):
a row per storage with clips/s and its parts, and the workers a GPU needs (~30 s here)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")

REPO = Path(__file__).resolve().parents[2]


def test_bench_clip_dataset_prints_throughput_and_workers(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "bench_clip_dataset.py"), "--frames", "8", "--image-size", "320x180",
         "--trainer-input", "112x224", "--repeats", "1", "--data", str(tmp_path)],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    out = done.stdout
    assert "8 frames 320x180 JPEG -> trainer input 112x224" in out, out
    for label in ("float16", "int8-token + gzip"):
        assert re.search(rf"^{re.escape(label)}\s+[\d.]+\s+[\d.]+\s+[\d.]+\s+[\d.]+\s+[\d.]+\s+[\d.]+\s+[\d.]+$", out, re.M), out
        assert re.search(rf"^  {re.escape(label)}: one worker gives [\d.]+x of it; \d+ DataLoader worker\(s\)", out, re.M), out
