"""The Ray executor (labelgen/run/ray.py) on a local cluster of two CPU workers.

It writes the same shards as the local executor; a failing sequence does not stop the others; a
worker killed mid-sequence (as the OOM killer would) has its sequence started again on a fresh one,
and the shards still match; a plugin reaches the workers through ``--ray-runtime-env``. The tests
share one local cluster (``ray.init(num_cpus=2)``), shut down after them, and are bounded: a hang
dumps the stacks and ends the test process.
"""

from __future__ import annotations

import faulthandler
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.pipeline import DefaultProfile, RunConfig, run_dataset
from labelgen.synthetic import make_demo_sequence

RAY_TIMEOUT_S = 300  # the whole Ray module: cluster start, every run, shutdown
TESTS = Path(__file__).resolve().parents[2]
EXAMPLE_PLUGIN = TESTS.parent / "examples" / "plugin" / "src"


def _make_root(root: Path, names_frames: list[tuple[str, int]]) -> Path:
    for seed, (name, frames) in enumerate(names_frames):
        make_demo_sequence(root, num_frames=frames, width=96, height=72, num_people=3, seed=seed + 1, name=name)
    return root


# -- before any Ray starts in this process --------------------------------------------------


def test_a_runtime_env_that_is_not_json_is_one_error_before_anything_runs(tmp_path):
    bad = tmp_path / "env.json"
    bad.write_text("{py_modules: [x]}")
    res = CliRunner().invoke(main, ["run", str(tmp_path), "--out", str(tmp_path / "out"), "--executor", "ray",
                                    "--ray-runtime-env", str(bad)])
    assert res.exit_code == 2 and f"--ray-runtime-env {bad}: not JSON" in res.output, res.output
    assert not (tmp_path / "out").exists()


def test_a_ray_address_nobody_answers_is_exit_2_in_bounded_time(tmp_path, monkeypatch):
    """No cluster at host:port: one line naming the address within the connect timeout (shortened here;
    30 s by default), not Ray's endless retries. Run where this process has no Ray started."""
    import socket

    import labelgen.run.ray as ray_module

    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        pytest.skip("a Ray instance is running in this process")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    root = _make_root(tmp_path / "data", [("W-A", 4)])
    monkeypatch.setattr(ray_module, "CONNECT_TIMEOUT", 2.0)
    started = time.monotonic()
    res = CliRunner().invoke(main, ["run", str(root), "--out", str(tmp_path / "out"), "--executor", "ray",
                                    "--ray-address", f"127.0.0.1:{port}"])
    took = time.monotonic() - started
    assert res.exit_code == 2, res.output
    assert f"--ray-address 127.0.0.1:{port}: no Ray cluster answers there within 2 s" in res.output
    assert took < 15, took
    assert not ray.is_initialized()


# -- Ray ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    faulthandler.dump_traceback_later(RAY_TIMEOUT_S, exit=True)  # bounded: a hang ends the run, with stacks
    context = ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=100 * 1024**2,
                       _node_ip_address="127.0.0.1")  # this machine only
    ray.gcs_address = context.address_info["gcs_address"]  # for drivers in other processes (127.0.0.1:port)
    try:
        yield ray
    finally:
        ray.shutdown()
        faulthandler.cancel_dump_traceback_later()


def _start_driver(ray: object, args: list[str]) -> subprocess.Popen:
    """``labelgen run ARGS`` in its own process, a second driver of the test's cluster (as a job
    joins a multi-node cluster: --ray-address host:port, the runtime env at the job's start)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, "-m", "labelgen", "run", *args, "--executor", "ray",
                             "--ray-address", ray.gcs_address, "--cpus-per-worker", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=TESTS.parent)


def _finish(proc: subprocess.Popen, timeout: float = 180) -> subprocess.CompletedProcess:
    """The driver's exit and output; stopped by its pid whatever happens."""
    try:
        output, _ = proc.communicate(timeout=timeout)
    finally:
        proc.kill()
        proc.wait(10)
    return subprocess.CompletedProcess(proc.args, proc.returncode, output)


def _driver(ray: object, args: list[str], timeout: float = 180) -> subprocess.CompletedProcess:
    return _finish(_start_driver(ray, args), timeout)


def _contents(path: Path) -> dict:
    """Every dataset and attribute of a shard, but timing and where-it-ran attributes."""
    skip = re.compile(r"(time|seconds|created|host|pid|elapsed|fps)", re.I)
    out: dict = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
            out.update({f"{name}@{k}": v for k, v in obj.attrs.items() if not skip.search(k)})

        f.visititems(visit)
        out.update({f"@{k}": v for k, v in f.attrs.items() if not skip.search(k)})
    return out


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=np.asarray(a).dtype.kind == "f")
    return a == b


class _Bar:
    """Stands in for tqdm: records what the run reports."""

    instances: list["_Bar"] = []

    def __init__(self, total=None, **kwargs):
        self.total, self.n = total, 0
        _Bar.instances.append(self)

    def update(self, n=1):
        self.n += n

    def set_description(self, *args, **kwargs):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_ray_writes_the_same_shards_as_the_local_executor(ray_cluster, tmp_path, monkeypatch):
    import tqdm.auto

    root = _make_root(tmp_path / "data", [("R-A", 10), ("R-B", 6), ("R-C", 8)])
    config = RunConfig(save_depth=True, profile=DefaultProfile(window=4, stride=2))
    local = run_dataset(root, tmp_path / "local", config, progress=False)
    monkeypatch.setattr(tqdm.auto, "tqdm", _Bar)
    _Bar.instances.clear()
    remote = run_dataset(root, tmp_path / "ray", config, executor="ray", workers=2)
    assert [r.status for r in local.results] == ["done"] * 3
    assert [(r.name, r.status, r.frames, r.instances) for r in remote.results] == [
        (r.name, r.status, r.frames, r.instances) for r in local.results
    ]
    assert _Bar.instances[-1].n == _Bar.instances[-1].total == 24  # every frame reached the driver's bar
    for name in ("R-A", "R-B", "R-C"):
        a, b = _contents(tmp_path / "local" / f"{name}.h5"), _contents(tmp_path / "ray" / f"{name}.h5")
        assert sorted(a) == sorted(b)
        different = [key for key in a if not _same(a[key], b[key])]
        assert not different, (name, different)
    assert not [p.name for p in (tmp_path / "ray").iterdir() if p.name.startswith(".") and "partial" in p.name or p.suffix == ".lock"]
    # Freshness as locally: a second run finds every shard current and starts no worker.
    again = run_dataset(root, tmp_path / "ray", config, executor="ray", workers=2, progress=False)
    assert [r.status for r in again.results] == ["skipped"] * 3


def test_ray_failing_sequence_does_not_stop_the_others(ray_cluster, tmp_path):
    root = _make_root(tmp_path / "data", [("F-A", 6), ("F-BAD", 8), ("F-C", 6), ("F-D", 4)])
    (root / "train" / "F-BAD" / "img1" / "000003.jpg").write_bytes(b"not a jpeg")
    summary = run_dataset(root, tmp_path / "out", RunConfig(), executor="ray", workers=2, progress=False)
    status = {r.name: r for r in summary.results}
    assert {n: r.status for n, r in status.items()} == {"F-A": "done", "F-BAD": "failed", "F-C": "done", "F-D": "done"}
    assert "000003.jpg" in status["F-BAD"].reason
    names = sorted(p.name for p in (tmp_path / "out").iterdir() if p.name != ".labelgen-hashes.json")
    # no temp file, no lock left; the failure's record for `labelgen status`
    assert [n for n in names if not n.startswith(".labelgen")] == [".F-BAD.h5.failed.json", "F-A.h5", "F-C.h5", "F-D.h5"]


def _gone(pid: int, within: float = 20.0) -> bool:
    """True once process ``pid`` has exited (Ray reaps its workers a moment after ray.kill)."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def _runtime_env(path: Path, env: dict) -> Path:
    path.write_text(json.dumps(env))
    return path


def test_a_worker_killed_mid_sequence_is_retried_and_the_shards_match_a_local_run(ray_cluster, tmp_path):
    """The first worker to reach its 3rd frame is SIGKILLed there (tests/sleepy_teachers DyingSegmenter);
    with --retries 1 its sequence runs again on a fresh worker: exit 0, every shard done, the same
    shards as a local run, no temp file or lock left, the progress bar at the frames labelled once,
    and every worker process the run started gone afterwards."""
    import sleepy_teachers.segment as sleepy

    root = _make_root(tmp_path / "data", [("K-A", 8), ("K-B", 6), ("K-C", 5)])
    segmenter = "sleepy_teachers.segment:DyingSegmenter:seconds=0.02,die_at=3"
    args = ["--depth", "file", "--segmenter", segmenter, "--window", "4", "--stride", "2"]
    marker, pids = tmp_path / "died", tmp_path / "pids"
    # The local reference: the same teacher, the marker already there, so nobody dies.
    marker.write_text("reference run\n")
    os.environ[sleepy.DIE_ONCE_ENV] = str(marker)
    try:
        res = CliRunner().invoke(main, ["run", str(root), "--out", str(tmp_path / "local"), *args])
    finally:
        del os.environ[sleepy.DIE_ONCE_ENV]
    assert res.exit_code == 0, res.output
    marker.unlink()
    env = _runtime_env(tmp_path / "env.json", {
        "py_modules": [str(TESTS / "sleepy_teachers")],  # the test teacher reaches the workers as a plugin would
        "env_vars": {sleepy.DIE_ONCE_ENV: str(marker), sleepy.PIDS_ENV: str(pids)},
    })
    res = _driver(ray_cluster, [str(root), "--out", str(tmp_path / "ray"), *args, "--workers", "2", "--retries", "1",
                                "--ray-runtime-env", str(env), "--summary-json", str(tmp_path / "run.json")])
    assert res.returncode == 0, res.stdout
    died_pid, died_at = marker.read_text().split()
    assert died_at == "000003.jpg"
    summary = json.loads((tmp_path / "run.json").read_text())
    assert [r["status"] for r in summary["results"]] == ["done"] * 3
    retried = re.findall(r"retry (K-[ABC]) \(attempt 2 of 2\): its Ray worker died", res.stdout)
    assert len(retried) == 1, res.stdout
    assert re.search(r"100%\|\S+\| 19/19 ", res.stdout), res.stdout  # the bar: each frame once, the retry's too
    for name in ("K-A", "K-B", "K-C"):
        a, b = _contents(tmp_path / "local" / f"{name}.h5"), _contents(tmp_path / "ray" / f"{name}.h5")
        assert sorted(a) == sorted(b)
        assert not [key for key in a if not _same(a[key], b[key])], name
    assert sorted(p.name for p in (tmp_path / "ray").iterdir() if not p.name.startswith(".labelgen")) == [
        "K-A.h5", "K-B.h5", "K-C.h5"]  # no temp file, lock or failure record left
    started = [int(line) for line in pids.read_text().split()]
    # the two workers, and the one that replaced the dead if it was ready before the other took the retry
    assert int(died_pid) in started and len(started) in (2, 3), started
    assert all(_gone(pid) for pid in started), started
    status = CliRunner().invoke(main, ["status", str(root), "--out", str(tmp_path / "ray"), *args])
    assert status.exit_code == 0, status.output


def test_a_sequence_whose_workers_keep_dying_fails_after_its_retries(ray_cluster, tmp_path):
    """--retries 0: the killed worker's sequence is reported failed (a record for `labelgen status`),
    the others are done, the exit status is 1."""
    import sleepy_teachers.segment as sleepy

    root = _make_root(tmp_path / "data", [("D-A", 6), ("D-B", 4)])
    segmenter = "sleepy_teachers.segment:DyingSegmenter:seconds=0.02,die_at=2"
    args = ["--depth", "file", "--segmenter", segmenter, "--window", "4"]
    env = _runtime_env(tmp_path / "env.json", {"py_modules": [str(TESTS / "sleepy_teachers")],
                                               "env_vars": {sleepy.DIE_ONCE_ENV: str(tmp_path / "died")}})
    res = _driver(ray_cluster, [str(root), "--out", str(tmp_path / "out"), *args, "--workers", "1", "--retries", "0",
                                "--ray-runtime-env", str(env)])
    assert res.returncode == 1, res.stdout
    assert "failed D-A: its Ray worker died" in res.stdout and "(after 1 attempt)" in res.stdout
    assert (tmp_path / "out" / "D-B.h5").is_file() and not (tmp_path / "out" / "D-A.h5").exists()
    status = CliRunner().invoke(main, ["status", str(root), "--out", str(tmp_path / "out"), *args, "--json"])
    assert status.exit_code == 1, status.output
    states = {s["name"]: s for s in json.loads(status.output)["sequences"]}
    assert states["D-B"]["state"] == "done" and states["D-A"]["state"] == "failed"
    assert "its Ray worker died" in states["D-A"]["detail"] and "attempt 1" in states["D-A"]["detail"]


def test_two_drivers_on_one_out_label_each_sequence_once_and_status_shows_all_done(ray_cluster, tmp_path):
    """Two jobs started together on one cluster and one --out (--wait: a shard the other is writing
    is waited for, then found current): both exit 0, each sequence is done by exactly one of them,
    the shards are complete, and `labelgen status` says every sequence is done."""
    names = ["T-A", "T-B", "T-C", "T-D"]
    root = _make_root(tmp_path / "data", [(name, 8) for name in names])  # >= 1.6 s each: the two jobs overlap
    args = ["--depth", "file", "--segmenter", "sleepy_teachers.segment:SleepySegmenter:seconds=0.2",
            "--window", "4", "--stride", "2"]
    env = _runtime_env(tmp_path / "env.json", {"py_modules": [str(TESTS / "sleepy_teachers")]})
    out = tmp_path / "out"
    drivers = [_start_driver(ray_cluster, [str(root), "--out", str(out), *args, "--workers", "1", "--wait",
                                           "--ray-runtime-env", str(env), "--summary-json", str(tmp_path / f"{k}.json")])
               for k in range(2)]
    results = [_finish(proc) for proc in drivers]
    assert [r.returncode for r in results] == [0, 0], "\n".join(r.stdout for r in results)
    done_by, meanwhile = {name: [] for name in names}, 0
    for k in range(2):
        for record in json.loads((tmp_path / f"{k}.json").read_text())["results"]:
            assert record["status"] in ("done", "skipped"), record
            if record["status"] == "done":
                done_by[record["name"]].append(k)
            meanwhile += "written by another run meanwhile" in record["reason"]
    assert all(len(who) == 1 for who in done_by.values()), done_by
    assert meanwhile >= 1  # one job waited for a shard the other was writing: they did overlap
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".labelgen")) == [f"{n}.h5" for n in names]
    status = CliRunner().invoke(main, ["status", str(root), "--out", str(out), *args, "--json"])
    assert status.exit_code == 0, status.output
    assert {s["name"]: s["state"] for s in json.loads(status.output)["sequences"]} == {n: "done" for n in names}


def test_the_example_plugin_reaches_the_workers_through_the_runtime_env(ray_cluster, tmp_path, monkeypatch):
    """examples/plugin, not installed: on the driver's path only, the workers cannot load it; with
    --ray-runtime-env {"py_modules": [...]} (a path relative to the file) they do."""
    monkeypatch.setenv("PYTHONPATH", str(EXAMPLE_PLUGIN))  # the driver's, not the workers'
    root = _make_root(tmp_path / "data", [("P-A", 4)])
    args = ["--depth", "labelgen_example_plugin.depth:VerticalRampDepth",
            "--segmenter", "labelgen_example_plugin.segment:CentreBoxSegmenter", "--workers", "1"]
    res = _driver(ray_cluster, [str(root), "--out", str(tmp_path / "without"), *args])
    assert res.returncode == 2, res.stdout
    assert "error: on a Ray worker: depth teacher labelgen_example_plugin.depth:VerticalRampDepth: cannot import" in res.stdout
    assert "through --ray-runtime-env" in res.stdout
    (tmp_path / "conf").mkdir()
    env = _runtime_env(tmp_path / "conf" / "env.json",
                       {"py_modules": [os.path.relpath(EXAMPLE_PLUGIN / "labelgen_example_plugin", tmp_path / "conf")]})
    res = _driver(ray_cluster, [str(root), "--out", str(tmp_path / "with"), *args, "--ray-runtime-env", str(env)])
    assert res.returncode == 0, res.stdout
    with h5py.File(tmp_path / "with" / "P-A.h5") as f:
        assert json.loads(f.attrs["teachers"])["depth"]["name"] == "vertical-ramp"
