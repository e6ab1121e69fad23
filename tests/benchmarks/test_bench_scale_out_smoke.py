"""benchmarks/bench_scale_out.py runs end to end on 30 sequences (its Ray parts are the Ray tests'
runs, tests/labelgen/run/test_ray.py): each figure line is printed, with its ratio."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_bench_scale_out_prints_the_driver_start_figures() -> None:
    done = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "bench_scale_out.py"), "--sequences", "30", "--skip-ray",
         "--stat-latency-ms", "0.2"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    out = done.stdout
    assert re.search(r"^open 30 sequences .*: [\d.]+ s", out, re.M), out
    assert re.search(r"this disk: 1 thread\(s\) [\d.]+ s \(1\.00x\), .*8 thread\(s\) [\d.]+ s \([\d.]+x\) \[default\]", out), out
    assert "each stat 0.2 ms slower (a network file system, simulated)" in out
    assert re.search(r"rerun, every shard current, validates each shard .*: [\d.]+ s", out), out
    assert re.search(r"rerun, every shard current, shards known valid .*: [\d.]+ s", out), out
    assert re.search(r"^labelgen status on 30 sequences: [\d.]+ s", out, re.M), out
