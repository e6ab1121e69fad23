"""benchmarks/gpu_check.py --cpu-smoke: the GPU check's own code path (vda + sam2 teacher rows, labels
numpy vs torch, teachers-only vs the pipeline with labels on host and on device, and the deptr-mot profile) runs tiny on the CPU and exits 0 (~20 s here)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")

REPO = Path(__file__).resolve().parents[2]


def test_gpu_check_cpu_smoke_exits_0() -> None:
    done = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "gpu_check.py"), "--cpu-smoke"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    out = done.stdout
    for case in ("vda-s predict, preprocess=cpu", "vda-s predict, preprocess=device", "sam2 segment() per frame",
                 "sam2 segment_many, batch=2", "labels numpy (CPU)", "labels torch (cpu)", "teachers only (vda + sam2)",
                 "pipeline, labels on host", "pipeline, labels on device",
                 "pipeline, --profile deptr-mot"):
        assert case in out, out
    assert "FAILED" not in out and "masks == segment(): identical" in out
    assert "counts/flags equal" in out and "mask pixels/flags equal" in out
