"""benchmarks/bench_standins.py runs end to end on a short sequence: its table has a row per
segmenter asked for, with a ratio, the whole-process line (torch not imported), and its peak-RSS
rows at three lengths (~40 s here)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_bench_standins_prints_ratios_and_peak_rss(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "bench_standins.py"), "--frames", "8", "--people", "6",
         "--repeats", "1", "--pairs", "1", "--segmenters", "box,file", "--data", str(tmp_path / "data"), "--rss-lengths", "1,2,3"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    out = done.stdout
    assert "8 frames 1920x1080" in out and "JPEG decoder simplejpeg" in out
    for name in ("box", "file", "  (+ masks)"):
        assert re.search(rf"^{re.escape(name)}\s+[\d.]*\s+[\d.]+\s+[\d.]+", out, re.M), out
    assert re.search(r"^as whole processes .* ratio [\d.]+ \([\d.]+-[\d.]+\); torch imported: False; importing labelgen.cli [\d.]+ s", out, re.M), out
    assert re.search(r"^peak RSS \(MB\)\s+8\s+16\s+24\s+growth", out, re.M), out
    for row in ("labels only (file + box)", "--save-depth (file + box)", "features layer_2..4 + --save-depth"):
        assert re.search(rf"^{re.escape(row)}\s+\d+\s+\d+\s+\d+\s+-?[\d.]+%", out, re.M), out
