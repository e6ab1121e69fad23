"""What a large job costs before and around the labelling: the driver's start, Ray's, a lost worker.

Prints, on this machine:

1. the driver's start on N small sequences (default 1,000): opening them, fingerprinting their
   inputs and checking their shards (serial against the driver's thread pool), a rerun that finds
   every shard current, and ``labelgen status``;
2. Ray's start-up overhead: the same small dataset labelled by ``labelgen run`` locally and with
   ``--executor ray`` (a local Ray instance started by the run), whole processes;
3. a killed worker: one Ray worker SIGKILLed mid-sequence (tests/sleepy_teachers ``DyingSegmenter``,
   shipped to the workers with ``--ray-runtime-env``), ``--retries 1``: the run's outcome, and
   whether its shards equal a local run's.

Run: ``python benchmarks/bench_scale_out.py [--sequences 1000] [--skip-ray]``. Parts 2 and 3 need
the ``ray`` extra.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import logging
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from labelgen.pipeline import DefaultProfile, RunConfig, run_dataset
from labelgen.run import plan
from labelgen.run.config import RunOptions
from labelgen.run.job import RunSummary
from labelgen.run.status import job_status
from labelgen.synthetic import make_demo_sequence

REPO = Path(__file__).resolve().parents[1]
CONFIG = RunConfig(depth="file", segmenter="box", profile=DefaultProfile(window=4, stride=4))
RUN_ARGS = ["--depth", "file", "--segmenter", "box", "--window", "4", "--stride", "4"]


def make_root(root: Path, count: int, frames: int) -> None:
    """``count`` sequences of ``frames`` frames: one made, the others copies under their own names."""
    make_demo_sequence(root, num_frames=frames, width=64, height=48, num_people=2, seed=1, name="SEQ-0000")
    first = root / "train" / "SEQ-0000"
    for k in range(1, count):
        name = f"SEQ-{k:04d}"
        shutil.copytree(first, root / "train" / name)
        ini = root / "train" / name / "seqinfo.ini"
        ini.write_text(ini.read_text().replace("SEQ-0000", name))


def timed(call) -> tuple[float, object]:
    start = time.perf_counter()
    value = call()
    return time.perf_counter() - start, value


@contextlib.contextmanager
def _slow_stat(latency: float):
    """os.stat (what pathlib's stat, exists and is_file call) ``latency`` seconds slower: the round
    trip of a network file system, as a sleep (which lets other threads run, as I/O does)."""
    if not latency:
        yield
        return
    real = os.stat

    def stat(*args, **kwargs):
        time.sleep(latency)
        return real(*args, **kwargs)

    os.stat = stat
    try:
        yield
    finally:
        os.stat = real


def driver_start(root: Path, out: Path, count: int, stat_latency: float) -> None:
    options = RunOptions()
    seconds, seqs = timed(lambda: plan.open_sequences(root, out, CONFIG, options, None, RunSummary()))
    print(f"open {len(seqs)} sequences (discover, seqinfo, gt): {seconds:.2f} s ({1000 * seconds / len(seqs):.2f} ms each)")
    out.mkdir(parents=True, exist_ok=True)
    default_threads = plan.FINGERPRINT_THREADS
    for latency in (0.0, stat_latency):
        rows = []
        for threads in sorted({1, 2, 4, 8, default_threads}):
            plan.FINGERPRINT_THREADS = threads
            with _slow_stat(latency):
                seconds, _ = timed(lambda: plan.assess(seqs, out, CONFIG, CONFIG.config_hash(), options, RunSummary(),
                                                       save_cache=False))
            rows.append((threads, seconds))
        where = "this disk" if not latency else f"each stat {1000 * latency:g} ms slower (a network file system, simulated)"
        print(f"fingerprint + shard check of {len(seqs)} sequences, {where}: " + ", ".join(
            f"{t} thread(s) {sec:.2f} s ({rows[0][1] / sec:.2f}x)" + (" [default]" if t == default_threads else "")
            for t, sec in rows))
        if not stat_latency:
            break
    plan.FINGERPRINT_THREADS = default_threads
    seconds, summary = timed(lambda: run_dataset(root, out, CONFIG, progress=False))
    print(f"first run (labels {summary.frames} frames of {count} sequences): {seconds:.1f} s")
    for what in ("validates each shard (its tables)", "shards known valid by size, times, inode"):
        seconds, summary = timed(lambda: run_dataset(root, out, CONFIG, progress=False))
        assert summary.count("skipped") == count, summary.results[:3]
        print(f"rerun, every shard current, {what}: {seconds:.2f} s start to exit ({1000 * seconds / count:.1f} ms each)")
    seconds, status = timed(lambda: job_status(root, out, CONFIG))
    assert status.complete
    print(f"labelgen status on {count} sequences: {seconds:.2f} s")


def _command(root: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "labelgen", "run", str(root), "--out", str(out), *extra]


def _wall(cmd: list[str], env: dict | None = None) -> tuple[float, subprocess.CompletedProcess]:
    start = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=REPO)
    if res.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)} exited {res.returncode}:\n{res.stderr[-3000:]}")
    return time.perf_counter() - start, res


def ray_overhead(tmp: Path, repeats: int) -> None:
    root = tmp / "small"
    for k in range(8):
        make_demo_sequence(root, num_frames=12, width=160, height=120, num_people=4, seed=k + 1, name=f"R-{k}")
    local, ray = [], []
    for r in range(repeats):
        local.append(_wall(_command(root, tmp / f"local{r}", *RUN_ARGS))[0])
        ray.append(_wall(_command(root, tmp / f"ray{r}", *RUN_ARGS, "--executor", "ray", "--workers", "2",
                                  "--cpus-per-worker", "1"))[0])
    a, b = min(local), min(ray)
    print(f"8 sequences x 12 frames, whole processes, best of {repeats}: local {a:.1f} s, "
          f"--executor ray (2 workers, starts Ray) {b:.1f} s: +{b - a:.1f} s ({b / a:.2f}x)")


def killed_worker(tmp: Path) -> None:
    sys.path.insert(0, str(REPO / "tests"))
    import sleepy_teachers.segment as sleepy

    root = tmp / "kill"
    for k in range(3):
        make_demo_sequence(root, num_frames=10, width=96, height=72, num_people=3, seed=k + 1, name=f"K-{k}")
    segmenter = "sleepy_teachers.segment:DyingSegmenter:seconds=0.02,die_at=4"
    args = ["--depth", "file", "--segmenter", segmenter, "--window", "4", "--stride", "2"]
    marker = tmp / "died"
    env = {**os.environ, "PYTHONPATH": str(REPO / "tests"), sleepy.DIE_ONCE_ENV: str(marker)}
    marker.write_text("reference\n")  # the local reference run: nobody dies
    _wall(_command(root, tmp / "k-local", *args), env)
    marker.unlink()
    runtime_env = tmp / "env.json"
    runtime_env.write_text(json.dumps({"py_modules": [str(REPO / "tests" / "sleepy_teachers")],
                                       "env_vars": {sleepy.DIE_ONCE_ENV: str(marker)}}))
    seconds, res = _wall(_command(root, tmp / "k-ray", *args, "--executor", "ray", "--workers", "2",
                                  "--cpus-per-worker", "1", "--retries", "1", "--ray-runtime-env", str(runtime_env),
                                  "--summary-json", str(tmp / "k.json")), env)
    summary = json.loads((tmp / "k.json").read_text())
    statuses = [r["status"] for r in summary["results"]]
    retries = re.findall(r"retry \S+ \(attempt \d of \d\)", res.stderr)
    same = all(_same_shard(tmp / "k-local" / f"K-{k}.h5", tmp / "k-ray" / f"K-{k}.h5") for k in range(3))
    left = sorted(p.name for p in (tmp / "k-ray").iterdir() if p.name.startswith(".") and "labelgen" not in p.name)
    print(f"killed worker ({marker.read_text().split()[1]} of one sequence), --retries 1: exit {res.returncode}, "
          f"{statuses.count('done')}/{len(statuses)} done, {len(retries)} retry, shards equal to local: {same}, "
          f"files left: {left or 'none'}, {seconds:.1f} s")


def _same_shard(a: Path, b: Path) -> bool:
    with h5py.File(a) as fa, h5py.File(b) as fb:
        names: list[str] = []
        fa.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        return all(np.array_equal(fa[n][()], fb[n][()], equal_nan=fa[n].dtype.kind == "f") for n in names)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=1000)
    parser.add_argument("--frames", type=int, default=4, help="frames per sequence of the start-up part")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--skip-ray", action="store_true")
    parser.add_argument("--stat-latency-ms", type=float, default=0.5,
                        help="also time the fingerprinting with this much added to each stat call (0: not)")
    args = parser.parse_args()
    logging.getLogger("labelgen").setLevel(logging.ERROR)
    print(f"{os.cpu_count()} CPUs; local disk")
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        seconds, _ = timed(lambda: make_root(tmp / "many", args.sequences, args.frames))
        print(f"made {args.sequences} sequences of {args.frames} frames (64x48) in {seconds:.1f} s")
        driver_start(tmp / "many", tmp / "many-out", args.sequences, args.stat_latency_ms / 1000)
        if args.skip_ray:
            return
        if importlib.util.find_spec("ray") is None:
            print('Ray parts skipped: pip install "labelgen[ray]"')
            return
        ray_overhead(tmp, args.repeats)
        killed_worker(tmp)


if __name__ == "__main__":
    main()
