"""Clean failure (issue 9): a full disk, a file-size limit and stop signals give one line and a
documented exit status, leave no temp file and no half-written shard, and a rerun finishes the
job with the same shards; temp files of runs killed outright are removed at the next start.

The ``labelgen run`` tests run the real command in a subprocess: a segfault, a signal exit or a
leaked file would go unseen in-process.
"""

from __future__ import annotations

import errno
import json
import os
import random
import resource
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

from labelgen.atomic import (
    Interrupted,
    StorageError,
    clean_up_dead_runs,
    remove_stale_partials,
    signals_deferred,
    stop_signals_interrupt,
    storage_errno,
)
from labelgen.shard.validate import validate_shard
from teachers.base import DepthKind

REPO = Path(__file__).resolve().parents[2]
STOPS = {"SIGINT": 130, "SIGTERM": 143, "SIGHUP": 129}
# tests/sleepy_teachers: a stand-in segmenter that sleeps a fixed time per frame and, with this
# variable set to a file name, appends a line there per frame segmented (how far a run is).
PROGRESS_ENV = "LABELGEN_TEST_PROGRESS"


@pytest.fixture(scope="module")
def big_shard_root(tmp_path_factory) -> Path:
    """One sequence whose shard with uncompressed depth maps is ~3.7 MB (24 frames 320x240)."""
    from labelgen.synthetic import make_demo_sequence

    root = tmp_path_factory.mktemp("storage")
    make_demo_sequence(root, num_frames=24, width=320, height=240, num_people=6, seed=1)
    return root


@pytest.fixture(scope="module")
def two_sequence_root(tmp_path_factory) -> Path:
    """Two sequences of 16 frames: with the sleepy segmenter (:func:`_slow`) each shard takes at least
    16 x its sleep per frame, however fast the machine, long enough to kill it mid-shard."""
    from labelgen.synthetic import make_demo_sequence

    root = tmp_path_factory.mktemp("kills")
    for seed, name in ((1, "DEMO-01"), (2, "DEMO-02")):
        make_demo_sequence(root, num_frames=16, width=320, height=240, num_people=6, seed=seed, name=name)
    return root


BIG = ["--depth", "file", "--segmenter", "box", "--save-depth", "--depth-compression", "none"]
FRAMES = 16  # per sequence of two_sequence_root


def _slow(seconds: float) -> list[str]:
    """A run slow in wall time, not CPU: the segmenter (tests/sleepy_teachers) sleeps ``seconds`` per frame."""
    return ["--depth", "file", "--segmenter", f"sleepy_teachers.segment:SleepySegmenter:seconds={seconds}", "--save-depth"]


SLOW = _slow(0.02)  # a shard takes >= 0.32 s: the repeated kills, whose every outcome is checked


def _default_signals() -> None:
    """In the child: the stop signals at their defaults (a background pytest ignores SIGINT)."""
    for name in STOPS:
        signal.signal(getattr(signal, name), signal.SIG_DFL)


def _command(root: Path, out: Path, options: list[str]) -> list[str]:
    return [sys.executable, "-m", "labelgen.cli", "run", str(root), "--out", str(out), *options]


def _env(progress: Path | None = None) -> dict[str, str]:
    """The child's environment: tests/ on PYTHONPATH (for sleepy_teachers), and the progress file."""
    env = {k: v for k, v in os.environ.items() if k != PROGRESS_ENV}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO / "tests"), os.environ.get("PYTHONPATH")) if p)
    if progress is not None:
        env[PROGRESS_ENV] = str(progress)
    return env


def _frames_done(progress: Path) -> int:
    """How many frames the run writing ``progress`` has segmented so far."""
    try:
        return progress.read_text(encoding="utf-8").count("\n")
    except FileNotFoundError:
        return 0


def _run(root: Path, out: Path, options: list[str], preexec=_default_signals) -> subprocess.CompletedProcess:
    return subprocess.run(
        _command(root, out, options), cwd=REPO, capture_output=True, text=True, timeout=300, preexec_fn=preexec,
        env=_env(),
    )


def _partials(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.glob(".*.partial")) if folder.is_dir() else []


def _error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("error:")]


def _assert_clean_storage_failure(result: subprocess.CompletedProcess, out: Path, what: str) -> None:
    assert result.returncode >= 0 and result.returncode != 139, f"crashed: {result.returncode}\n{result.stderr}"
    assert result.returncode == 3, result.stderr
    errors = _error_lines(result.stderr)
    assert len(errors) == 1 and what in errors[0] and "DEMO-01.h5" in errors[0], result.stderr
    assert "Traceback" not in result.stderr and "Segmentation" not in result.stderr
    assert _partials(out) == [] and not (out / "DEMO-01.h5").exists()


# -- disk full, file-size limit ----------------------------------------------------------------


@pytest.mark.skipif(not hasattr(signal, "SIGXFSZ"), reason="no RLIMIT_FSIZE / SIGXFSZ on this platform")
def test_a_file_size_limit_is_one_line_exit_3_no_temp_file_and_a_rerun_succeeds(big_shard_root, tmp_path):
    out = tmp_path / "out"

    def limited() -> None:
        _default_signals()
        resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write returns EFBIG instead of killing

    result = _run(big_shard_root, out, BIG, limited)
    _assert_clean_storage_failure(result, out, "file size limit reached")
    assert "ulimit -f" in result.stderr
    again = _run(big_shard_root, out, BIG)
    assert again.returncode == 0, again.stderr
    assert validate_shard(out / "DEMO-01.h5") == [] and _partials(out) == []


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 2 MB tmpfs (root only); yields (folder, remount(size))."""
    if not sys.platform.startswith("linux") or os.geteuid() != 0:
        pytest.skip("a small tmpfs needs Linux and root (mount -t tmpfs); the RLIMIT_FSIZE test covers the path")
    folder = tmp_path / "tmpfs"
    folder.mkdir()
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(folder)], capture_output=True, text=True)
    except FileNotFoundError:
        pytest.skip("no mount command")
    if mounted.returncode != 0:
        pytest.skip(f"mount -t tmpfs failed here: {mounted.stderr.strip()}")

    def remount(size: str) -> None:
        subprocess.run(["mount", "-o", f"remount,size={size}", str(folder)], check=True)

    try:
        yield folder, remount
    finally:
        subprocess.run(["umount", str(folder)], capture_output=True)


def test_a_full_disk_is_one_line_exit_3_frees_the_space_and_a_rerun_succeeds(big_shard_root, small_tmpfs):
    folder, remount = small_tmpfs
    out = folder / "out"
    result = _run(big_shard_root, out, BIG)
    _assert_clean_storage_failure(result, out, "disk full")
    assert shutil.disk_usage(folder).used < 64_000  # the temp file no longer holds the disk
    remount("64m")
    again = _run(big_shard_root, out, BIG)
    assert again.returncode == 0, again.stderr
    assert validate_shard(out / "DEMO-01.h5") == [] and _partials(out) == []


def _write_until_full(path: Path, frames: int = 40):
    from labelgen.labels import QUANTILES, InstanceLabels
    from labelgen.mot.boxes import Boxes
    from labelgen.shard.writer import ShardWriter

    boxes = Boxes(np.array([3], np.int32), np.array([[1, 2, 3, 4]], np.float32), np.array([1], np.int32),
                  np.array([1.0], np.float32), np.array([False]))
    labels = InstanceLabels(np.array([2.0], np.float32), np.array([2.0], np.float32), np.array([5], np.int32),
                            np.full((1, QUANTILES), 2.0, np.float32), np.zeros(1, np.uint8))
    rng = np.random.default_rng(0)
    with ShardWriter(path, frames, depth_compression="none") as writer:
        for i in range(frames):
            writer.add_frame(i + 1, f"img1/{i + 1:06d}.jpg", boxes, labels, depth=rng.random((240, 320)).astype(np.float32))
        writer.finish({}, DepthKind.METRIC, (1.0, 3.0))


def test_a_full_disk_in_process_raises_storage_error_and_releases_the_file(small_tmpfs):
    """The Python API: an OSError (errno ENOSPC) naming the shard, the temp file gone and its
    space back while the process still runs (HDF5 no longer holds it open)."""
    folder, _ = small_tmpfs
    with pytest.raises(StorageError, match="DEMO.h5: cannot write the shard: disk full") as caught:
        _write_until_full(folder / "DEMO.h5")
    assert caught.value.errno == errno.ENOSPC and isinstance(caught.value, OSError)
    assert list(folder.iterdir()) == [] and shutil.disk_usage(folder).used < 64_000


@pytest.mark.skipif(not hasattr(signal, "SIGXFSZ"), reason="no RLIMIT_FSIZE on this platform")
def test_a_file_size_limit_in_process_raises_storage_error(tmp_path):
    if signal.getsignal(signal.SIGXFSZ) != signal.SIG_IGN:
        pytest.skip("SIGXFSZ is not ignored in this process (Python ignores it by default)")
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, hard))
    try:
        with pytest.raises(StorageError, match="file size limit reached") as caught:
            _write_until_full(tmp_path / "DEMO.h5")
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert caught.value.errno == errno.EFBIG and list(tmp_path.iterdir()) == []


def test_storage_errno_reads_h5py_errors_and_their_text():
    assert storage_errno(OSError(errno.ENOSPC, "No space left on device")) == errno.ENOSPC
    assert storage_errno(RuntimeError("Can't decrement id ref count (unable to extend file properly, errno = 27, "
                                      "error message = 'File too large')")) == errno.EFBIG
    assert storage_errno(OSError(errno.EACCES, "Permission denied")) is None
    assert storage_errno(ValueError("errno = 28")) is None


# -- temp files of dead runs -------------------------------------------------------------------


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_remove_stale_partials_removes_only_dead_runs_files(tmp_path):
    dead = _dead_pid()
    stale = [tmp_path / f".A.h5.{dead}.partial", tmp_path / f".B.json.{dead}.partial"]
    mine = tmp_path / f".C.h5.{os.getpid()}.partial"
    others = [tmp_path / "A.h5", tmp_path / ".A.h5.lock", tmp_path / "x.partial", tmp_path / f".D.h5.{dead}.partial.bak"]
    for path in [*stale, mine, *others]:
        path.write_bytes(b"x" * 10)
    assert remove_stale_partials(tmp_path) == sorted(stale)
    assert sorted(tmp_path.iterdir()) == sorted([mine, *others])
    assert remove_stale_partials(tmp_path / "missing") == []


def test_a_partial_whose_shard_lock_is_held_is_kept(tmp_path):
    """A run on another host sharing the folder: its pid means nothing here, its lock does."""
    from labelgen.lock import ShardLock

    partial = tmp_path / f".A.h5.{_dead_pid()}.partial"
    partial.write_bytes(b"x")
    with ShardLock(tmp_path / "A.h5"):
        assert remove_stale_partials(tmp_path) == []
    assert remove_stale_partials(tmp_path) == [partial]


def test_clean_up_dead_runs_says_what_it_removed(tmp_path, caplog):
    dead = _dead_pid()
    for name in ("A", "B"):
        (tmp_path / f".{name}.h5.{dead}.partial").write_bytes(b"x" * 1000)
    with caplog.at_level("WARNING", logger="labelgen"):
        assert len(clean_up_dead_runs(tmp_path)) == 2
    assert "removed 2 temp files of dead runs" in caplog.text and f".A.h5.{dead}.partial" in caplog.text
    caplog.clear()
    assert clean_up_dead_runs(tmp_path) == [] and caplog.text == ""


# -- signals -----------------------------------------------------------------------------------


def test_a_signal_during_cleanup_waits_for_the_cleanup():
    with stop_signals_interrupt():
        with pytest.raises(Interrupted) as caught:
            with signals_deferred():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)
                finished = True  # not interrupted inside
        assert finished and caught.value.signum == signal.SIGTERM and caught.value.exit_code == 143
        with pytest.raises(Interrupted, match="interrupted by SIGHUP"):
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.05)


def test_a_signal_that_comes_during_a_weakref_callback_is_not_lost(capfd):
    """Python runs the handler wherever the main thread is; in a weakref callback (an object freed
    mid-run) its exception is "ignored": the signal is delivered again, outside it."""
    import weakref

    class Thing:
        pass

    steps = []

    def callback(_ref):
        steps.append("callback")
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(10_000):  # the handler runs here, where an exception cannot propagate
            pass
        steps.append("not interrupted")  # (the handler would not have run inside)

    with stop_signals_interrupt():
        with pytest.raises(Interrupted, match="interrupted by SIGTERM"):
            thing = Thing()
            ref = weakref.ref(thing, callback)
            del thing  # frees it: the callback runs
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                time.sleep(0.01)
    assert steps == ["callback"] and ref() is None  # the handler ran inside the callback
    assert "Exception ignored" not in capfd.readouterr().err


def test_a_signal_in_a_writers_constructor_leaves_no_temp_file(tmp_path, monkeypatch):
    from labelgen.shard import writer as writer_module

    real = h5py.File

    def create_then_interrupted(*args, **kwargs):  # the signal lands once HDF5 has created the file
        real(*args, **kwargs).close()
        raise Interrupted(signal.SIGTERM)

    monkeypatch.setattr(writer_module.h5py, "File", create_then_interrupted)
    with pytest.raises(Interrupted):
        writer_module.ShardWriter(tmp_path / "A.h5", 3)
    assert _partials(tmp_path) == []


def test_a_signal_before_a_writer_is_entered_leaves_no_temp_file(tmp_path):
    """Between the constructor and ``__enter__`` no context manager owns the temp file yet: the
    way out of the interrupt removes it."""
    from labelgen.shard.writer import ShardWriter

    with pytest.raises(Interrupted):
        with stop_signals_interrupt():
            ShardWriter(tmp_path / "A.h5", 3)  # created, never entered: as if the signal came right here
            assert _partials(tmp_path) == [f".A.h5.{os.getpid()}.partial"]
            raise Interrupted(signal.SIGHUP)
    assert _partials(tmp_path) == []


def test_an_ignored_signal_stays_ignored():
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup
    try:
        with stop_signals_interrupt():
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.05)
    finally:
        signal.signal(signal.SIGHUP, previous)


def _start(root: Path, out: Path, options: list[str], progress: Path) -> subprocess.Popen:
    return subprocess.Popen(
        _command(root, out, options), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=_default_signals, env=_env(progress),
    )


def _kill_while_writing(
    root: Path, out: Path, signum: int, frames: int, options: list[str] = SLOW,
) -> tuple[subprocess.Popen, str, float | None, int]:
    """Start a run, wait until it writes a shard (a temp file appears) and its segmenter has done
    ``frames`` frames (0: as the shard starts), send ``signum``. Returns the process, its stderr,
    when (``time.time()``) the signal was sent (``None`` if the run had ended before) and how many
    frames the run had segmented when it ended."""
    progress = out.parent / f"progress-{out.name}-{time.monotonic_ns()}.txt"  # this run's own
    proc = _start(root, out, options, progress)
    deadline = time.monotonic() + 120
    while (not _partials(out) or _frames_done(progress) < frames) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    sent_at = None
    if proc.poll() is None:
        sent_at = time.time()
        proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=120)
    return proc, stderr, sent_at, _frames_done(progress)


def _assert_no_half_written_shard(out: Path) -> None:
    for shard in out.glob("*.h5"):
        assert validate_shard(shard) == [], shard


@pytest.mark.parametrize("name", list(STOPS))
def test_a_stop_signal_removes_the_temp_file_and_exits_128_plus_signal(name, two_sequence_root, tmp_path):
    """The signal comes once the first shard's temp file exists and its first frame is segmented:
    mid-shard, with >= 15 x 0.1 s of sleeping left in it, so no machine finishes it first."""
    out = tmp_path / "out"
    summary = tmp_path / "run.json"
    proc, stderr, sent_at, done = _kill_while_writing(two_sequence_root, out, getattr(signal, name), 1,
                                                      [*_slow(0.1), "--summary-json", str(summary)])
    assert sent_at is not None, "the run ended before the signal"
    assert 1 <= done < FRAMES and list(out.glob("*.h5")) == [], f"the signal did not land mid-shard ({done} frames)"
    assert proc.returncode == STOPS[name], stderr
    assert f"interrupted by {name}" in stderr and "Traceback" not in stderr and "Aborted" not in stderr
    assert _partials(out) == []
    _assert_no_half_written_shard(out)
    # The summary is written on the way out too, marked as interrupted, with where it ran.
    record = json.loads(summary.read_text())
    assert record["interrupted"] is True and record["pid"] == proc.pid and record["host"] == socket.gethostname()
    assert record["task"] is None and not [r for r in record["results"] if r["status"] == "done"]


def _tables(out: Path) -> dict[str, dict[str, np.ndarray]]:
    tables = {}
    for shard in sorted(out.glob("*.h5")):
        with h5py.File(shard) as f:
            tables[shard.name] = {
                f"{group}/{key}": f[group][key][()] for group in ("instances", "frames") for key in f[group]
            } | {"depth": f["depth"][()]}
    return tables


@dataclass
class Uninterrupted:
    tables: dict[str, dict[str, np.ndarray]]  # the shards' contents
    frames: int  # frames the segmenter did in the whole run


@pytest.fixture(scope="module")
def uninterrupted(two_sequence_root, tmp_path_factory) -> Uninterrupted:
    out = tmp_path_factory.mktemp("uninterrupted")
    progress = out.parent / f"progress-{out.name}.txt"
    proc = _start(two_sequence_root, out, SLOW, progress)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert _frames_done(progress) == 2 * FRAMES, stderr
    return Uninterrupted(_tables(out), _frames_done(progress))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["SIGKILL", "SIGTERM", "SIGHUP"])
def test_repeated_kills_leave_no_half_written_shard_and_a_rerun_matches_an_uninterrupted_run(
    name, two_sequence_root, uninterrupted, tmp_path,
):
    signum = getattr(signal, name)
    rng = random.Random(signum)
    out = tmp_path / "out"
    landed = 0
    # As the first shard starts, then twice at a random frame of the run, counted by the segmenter
    # (so whatever this machine's speed; after the last frame it lands at the very end, and a run
    # left fewer frames by an earlier kill may finish first).
    for frames in (0, *(rng.randint(1, uninterrupted.frames) for _ in range(2))):
        proc, stderr, sent_at, _ = _kill_while_writing(two_sequence_root, out, signum, frames)
        _assert_no_half_written_shard(out)
        if sent_at is None:
            assert proc.returncode == 0, stderr
            for shard in out.glob("*.h5"):  # it finished first: give the next signal work to interrupt
                shard.unlink()
            continue
        landed += 1
        if signum == signal.SIGKILL:
            assert proc.returncode == -signal.SIGKILL
            left = _partials(out)
            assert sorted(p.name for p in remove_stale_partials(out)) == left
        elif proc.returncode in (0, -signum):
            # The signal came after labelgen had finished: -signum once it had given the signal
            # back to its default action, 0 once the process was inside its exit (the kernel then
            # drops signals, though poll() still says it runs). Either way every shard is complete,
            # and the last one was written before the signal was sent (a signal lost mid-run fails).
            shards = sorted(out.glob("*.h5"))
            assert [p.name for p in shards] == sorted(uninterrupted.tables), stderr
            assert max(p.stat().st_mtime for p in shards) <= sent_at, stderr
        else:
            assert proc.returncode == 128 + signum and f"interrupted by {name}" in stderr, stderr
        assert _partials(out) == []
    assert landed >= 1
    rerun = _run(two_sequence_root, out, SLOW)
    assert rerun.returncode == 0, rerun.stderr
    tables = _tables(out)
    assert tables.keys() == uninterrupted.tables.keys()
    for shard, columns in uninterrupted.tables.items():
        assert tables[shard].keys() == columns.keys()
        for key, value in columns.items():
            np.testing.assert_array_equal(tables[shard][key], value, err_msg=f"{shard} {key}")
