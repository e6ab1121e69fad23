"""``labelgen status`` (labelgen/run/status.py): a job's state read from --out alone.

Every state from what runs leave on disk (shards, locks, failure records), for the whole job or
one task's share; exit 0 only when every sequence with something to label is current; nothing
written.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.lock import ShardLock
from labelgen.run.freshness import failure_path
from labelgen.synthetic import make_demo_sequence

ARGS = ["--depth", "file", "--segmenter", "box", "--window", "4"]


@pytest.fixture()
def root(tmp_path) -> Path:
    root = tmp_path / "data"
    for seed, (name, frames) in enumerate([("S-A", 8), ("S-B", 6), ("S-C", 5), ("S-D", 4)]):
        make_demo_sequence(root, num_frames=frames, width=96, height=72, num_people=3, seed=seed + 1, name=name)
    return root


def _run(root: Path, out: Path, *args: str) -> str:
    res = CliRunner().invoke(main, ["run", str(root), "--out", str(out), *ARGS, *args])
    assert res.exit_code in (0, 1), res.output
    return res.output


def _status(root: Path, out: Path, *args: str) -> tuple[int, dict]:
    res = CliRunner().invoke(main, ["status", str(root), "--out", str(out), *ARGS, *args, "--json"])
    assert res.exit_code in (0, 1), res.output
    return res.exit_code, json.loads(res.stdout)  # (the log goes to stderr)


def _states(report: dict) -> dict[str, str]:
    return {s["name"]: s["state"] for s in report["sequences"]}


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.iterdir()} if folder.exists() else {}


def test_a_half_finished_array_shows_the_missing_tasks_share(root, tmp_path):
    out = tmp_path / "out"
    _run(root, out, "--shard", "0/2")  # task 1 of 2 never ran
    code, report = _status(root, out)
    assert code == 1 and not report["complete"]
    states = _states(report)
    assert sorted(states.values()) == ["done", "done", "missing", "missing"]
    assert report["totals"] == {"done": 2, "stale": 0, "missing": 2, "failed": 0, "locked": 0, "skipped": 0}
    # The finished task's share is complete; the other's is all missing.
    code, mine = _status(root, out, "--shard", "0/2")
    assert code == 0 and set(_states(mine).values()) == {"done"}
    code, theirs = _status(root, out, "--shard", "1/2")
    assert code == 1 and set(_states(theirs).values()) == {"missing"}
    assert sorted([*_states(mine), *_states(theirs)]) == sorted(states)  # the same split as run's
    _run(root, out, "--shard", "1/2")
    assert _status(root, out)[0] == 0


def test_every_state_with_its_detail_and_the_table(root, tmp_path):
    out = tmp_path / "out"
    (root / "train" / "S-D" / "gt" / "gt.txt").unlink()  # nothing to label
    _run(root, out)
    (out / "S-A.h5").unlink()  # missing
    image = root / "train" / "S-B" / "img1" / "000002.jpg"
    image.write_bytes(b"not a jpeg")  # S-B fails at its next run
    (out / "S-B.h5").unlink()
    _run(root, out)
    (out / "S-A.h5").unlink()
    with ShardLock(out / "S-C.h5"):  # a run writing S-C now (this process)
        code, report = _status(root, out)
        res = CliRunner().invoke(main, ["status", str(root), "--out", str(out), *ARGS])
    assert code == 1
    detail = {s["name"]: s["detail"] for s in report["sequences"]}
    assert _states(report) == {"S-A": "missing", "S-B": "failed", "S-C": "locked", "S-D": "skipped"}
    assert "000002.jpg" in detail["S-B"] and f"pid {os.getpid()} on {socket.gethostname()}" in detail["S-B"]
    assert f"being written by pid {os.getpid()} on host {socket.gethostname()}" in detail["S-C"]
    assert "gt" in detail["S-D"]
    lines = res.output.splitlines()
    assert lines[-1] == f"0 done, 0 stale, 1 missing, 1 failed, 1 locked, 1 skipped -> {out}"
    assert any(line.startswith("failed   S-B ") for line in lines) and res.exit_code == 1
    # Fixed and rerun: the failure record goes, the job is complete (S-D has nothing to label).
    make_demo_sequence(root, num_frames=6, width=96, height=72, num_people=3, seed=2, name="S-B")
    _run(root, out)
    assert not failure_path(out / "S-B.h5").exists()
    code, report = _status(root, out)
    assert code == 0 and report["complete"] and _states(report)["S-D"] == "skipped"


def test_stale_says_why_as_run_does(root, tmp_path):
    out = tmp_path / "out"
    _run(root, out)
    code, report = _status(root, out, "--stride", "2")
    assert code == 1 and set(_states(report).values()) == {"stale"}
    assert all("configuration" in s["detail"] for s in report["sequences"]), report
    image = root / "train" / "S-A" / "img1" / "000001.jpg"
    os.utime(image, ns=(image.stat().st_atime_ns, image.stat().st_mtime_ns + 10**9))
    code, report = _status(root, out)
    detail = {s["name"]: s["detail"] for s in report["sequences"]}
    assert _states(report)["S-A"] == "stale" and "image" in detail["S-A"], detail
    assert [s for s, state in _states(report).items() if state == "done"] == ["S-B", "S-C", "S-D"]


def test_status_writes_nothing(root, tmp_path):
    out = tmp_path / "out"
    _run(root, out, "--shard", "1/2")
    before = _snapshot(out)
    _status(root, out)
    _status(root, out, "--stride", "2")
    assert _snapshot(out) == before
    assert not (tmp_path / "never").exists() and _status(root, tmp_path / "never")[0] == 1
    assert not (tmp_path / "never").exists()


def test_status_refuses_what_run_refuses(root, tmp_path):
    res = CliRunner().invoke(main, ["status", str(root), "--out", str(tmp_path / "out"), "--clip-length", "4"])
    assert res.exit_code == 2 and "--clip-length" in res.output and "deptr-mot" in res.output, res.output
    res = CliRunner().invoke(main, ["status", str(root), "--out", str(tmp_path / "out"), "--shard", "2/2"])
    assert res.exit_code == 2 and "--shard 2/2: I must be 0..1" in res.output
