"""Reruns trust a shard only when it is current by content; one writer per shard; --out checked early.

Each test edits a private copy of the demo data (``demo_root`` is shared by the session).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from labelgen import fingerprint as fp
from labelgen.cli import main
from labelgen.errors import ConfigError
from labelgen.lock import ShardLock, lock_path
from labelgen.pipeline import DefaultProfile, RunConfig, run_dataset
from labelgen.shard.validate import validate_shard
from labelgen.synthetic import make_demo_sequence
from teachers import registry
from teachers.base import Option
from teachers.depth.file import FileDepth

CONFIG = RunConfig(depth="file", segmenter="box", profile=DefaultProfile(window=4, stride=2))
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def data(demo_root, tmp_path) -> Path:
    """A private copy of the demo root (train/DEMO-01), modification times kept."""
    return Path(shutil.copytree(demo_root, tmp_path / "data"))


@pytest.fixture
def labelled(caplog):
    """run_dataset with progress off and the labelgen log captured."""
    caplog.set_level(logging.INFO, logger="labelgen")

    def run(root, out, config=CONFIG, **kwargs):
        caplog.clear()
        return run_dataset(root, out, config, progress=False, **kwargs)

    return run


def _only(summary):
    assert len(summary.results) == 1, summary.results
    return summary.results[0]


def _bump_mtime(path: Path) -> None:
    """Make sure a rewrite shows in the modification time even on a coarse-clock filesystem."""
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))


# --- freshness by content ------------------------------------------------------------------------


def test_unchanged_inputs_are_skipped(data, tmp_path, labelled):
    out = tmp_path / "out"
    assert _only(labelled(data, out)).status == "done"
    shard = out / "DEMO-01.h5"
    stamp = shard.stat().st_mtime_ns
    again = _only(labelled(data, out))
    assert again.status == "skipped" and "up to date (same configuration and inputs" in again.reason
    assert shard.stat().st_mtime_ns == stamp
    with h5py.File(shard) as f:
        recorded = json.loads(f.attrs[fp.ATTRIBUTE])
    seq_dir = data / "train" / "DEMO-01"
    assert recorded["source"] == str(seq_dir.resolve())
    assert recorded["gt/gt.txt"] == hashlib.sha256((seq_dir / "gt" / "gt.txt").read_bytes()).hexdigest()
    assert recorded["images"]["count"] == 10 and recorded["images"]["dir"] == "img1"
    assert recorded["teachers"]["depth"]["inputs"]["dir"]["path"] == "depth"
    assert validate_shard(shard) == []
    # Nothing but the shard is left in the output folder (no lock or probe file), and the cache
    # that remembers it was validated (so the next rerun does not read its tables again).
    assert sorted(p.name for p in out.iterdir()) == [fp.CACHE_NAME, "DEMO-01.h5"]


def test_edited_gt_is_redone_and_the_log_says_gt_changed(data, tmp_path, labelled, caplog):
    out = tmp_path / "out"
    labelled(data, out)
    gt = data / "train" / "DEMO-01" / "gt" / "gt.txt"
    lines = gt.read_text().splitlines()
    fields = lines[0].split(",")
    fields[2] = f"{float(fields[2]) + 7:.2f}"  # move the first box 7 px right
    gt.write_text("\n".join([",".join(fields)] + lines[1:]) + "\n")
    result = _only(labelled(data, out))
    assert result.status == "done" and result.replaced == "inputs"
    assert "DEMO-01: gt/gt.txt changed; redoing" in caplog.text
    with h5py.File(out / "DEMO-01.h5") as f:
        assert f["instances/box"][0, 0] == pytest.approx(float(fields[2]), abs=1e-3)
    assert _only(labelled(data, out)).status == "skipped"


def test_rewritten_file_depth_map_is_redone(data, tmp_path, labelled, caplog):
    out = tmp_path / "out"
    labelled(data, out)
    with h5py.File(out / "DEMO-01.h5") as f:
        before = f["instances/depth"][()]
    depth_png = data / "train" / "DEMO-01" / "depth" / "000003.png"
    farther = cv2.imread(str(depth_png), cv2.IMREAD_UNCHANGED).astype(np.int64) + 2000  # 2 m farther
    cv2.imwrite(str(depth_png), np.clip(farther, 0, 65535).astype(np.uint16))
    _bump_mtime(depth_png)
    result = _only(labelled(data, out))
    assert result.status == "done" and result.replaced == "inputs"
    assert "depth teacher 'file': dir=depth changed" in caplog.text
    with h5py.File(out / "DEMO-01.h5") as f:
        after, frame = f["instances/depth"][()], f["instances/frame"][()]
    assert np.all(after[frame == 3] > before[frame == 3] + 1.0)
    np.testing.assert_array_equal(after[frame != 3], before[frame != 3])


def test_changed_seq_length_is_redone(data, tmp_path, labelled, caplog):
    out = tmp_path / "out"
    labelled(data, out)
    ini = data / "train" / "DEMO-01" / "seqinfo.ini"
    ini.write_text(ini.read_text().replace("seqLength=10", "seqLength=8"))
    result = _only(labelled(data, out))
    assert result.status == "done" and result.frames == 8
    assert "DEMO-01: seqinfo.ini changed" in caplog.text
    with h5py.File(out / "DEMO-01.h5") as f:
        assert f["frames/frame"].shape == (8,)


def test_touched_images_are_redone_unless_their_contents_are_verified(data, tmp_path, labelled, caplog):
    out = tmp_path / "out"
    assert _only(labelled(data, out, verify_images=True)).status == "done"
    image = data / "train" / "DEMO-01" / "img1" / "000005.jpg"
    _bump_mtime(image)  # same bytes, new modification time
    assert _only(labelled(data, out, verify_images=True)).status == "skipped"
    # Same size and modification time, other bytes: only the content hash sees it.
    stat = image.stat()
    raw = bytearray(image.read_bytes())
    raw[-3] ^= 0x01  # inside the JPEG entropy data, before the EOI marker
    image.write_bytes(bytes(raw))
    os.utime(image, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    result = _only(labelled(data, out, verify_images=True))
    assert result.status == "done" and "image contents changed in img1/" in caplog.text
    # Without --verify-images the modification times decide.
    _bump_mtime(image)
    result = _only(labelled(data, out))
    assert result.status == "done" and "images changed in img1/ (names, sizes or modification times)" in caplog.text


def test_a_moved_dataset_is_redone_naming_the_old_source(data, tmp_path, labelled, caplog):
    out = tmp_path / "out"
    labelled(data, out)
    moved = data.rename(tmp_path / "moved")
    assert _only(labelled(moved, out)).status == "done"
    assert f"source folder changed (the shard was written from {(data / 'train' / 'DEMO-01').resolve()})" in caplog.text
    with h5py.File(out / "DEMO-01.h5") as f:
        assert f.attrs["source"] == str((moved / "train" / "DEMO-01").resolve())


@pytest.mark.parametrize(
    "edit, said",
    [
        (lambda f: f.attrs.__delitem__(fp.ATTRIBUTE), "records no input fingerprint"),
        (lambda f: f.attrs.__setitem__("schema_version", 1), "has schema version 1, this labelgen writes 2"),
        (lambda f: f.attrs.__setitem__(fp.ATTRIBUTE, "{not json"), "input fingerprint is unreadable"),
        (lambda f: f["frames"].__delitem__("instance_count"), "does not follow its schema: missing dataset frames/instance_count"),
    ],
)
def test_a_shard_without_a_fingerprint_or_of_another_schema_is_redone(data, tmp_path, labelled, caplog, edit, said):
    out = tmp_path / "out"
    labelled(data, out)
    with h5py.File(out / "DEMO-01.h5", "r+") as f:
        edit(f)
    result = _only(labelled(data, out))
    assert result.status == "done" and result.replaced == "invalid"
    assert said in caplog.text and "redoing" in caplog.text
    assert validate_shard(out / "DEMO-01.h5") == []


class CheckpointFileDepth(FileDepth):
    """The ``file`` depth teacher with a checkpoint option, as a real teacher has."""

    name = "ckpt-file"
    options = dict(FileDepth.options) | {"checkpoint": Option(Path, None, "a checkpoint file (only fingerprinted)")}


def test_a_replaced_checkpoint_at_the_same_path_is_redone(data, tmp_path, labelled, caplog, monkeypatch):
    monkeypatch.setitem(
        registry._ENTRIES, (registry.DEPTH, "ckpt-file"),
        registry.Entry("ckpt-file", registry.DEPTH, f"{__name__}:CheckpointFileDepth"),
    )
    checkpoint = tmp_path / "weights.pth"
    checkpoint.write_bytes(b"weights v1" * 1000)
    config = RunConfig(depth=f"ckpt-file:checkpoint={checkpoint}", segmenter="box", profile=DefaultProfile(window=4, stride=2))
    out = tmp_path / "out"
    assert _only(labelled(data, out, config)).status == "done"
    with h5py.File(out / "DEMO-01.h5") as f:
        inputs = json.loads(f.attrs[fp.ATTRIBUTE])["teachers"]["depth"]["inputs"]
    assert inputs["checkpoint"] == {
        "kind": "model", "path": str(checkpoint), "sha256": hashlib.sha256(checkpoint.read_bytes()).hexdigest(),
    }
    assert _only(labelled(data, out, config)).status == "skipped"
    # Replaced by another file of the same size, modification time restored: still found.
    stat = checkpoint.stat()
    (tmp_path / "new.pth").write_bytes(b"weights v2" * 1000)
    os.replace(tmp_path / "new.pth", checkpoint)
    os.utime(checkpoint, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    result = _only(labelled(data, out, config))
    assert result.status == "done" and result.replaced == "inputs"
    assert f"depth teacher 'ckpt-file': checkpoint={checkpoint} changed (sha256" in caplog.text


def test_the_checkpoint_hash_cache(tmp_path, monkeypatch):
    calls = []
    real = fp.sha256_file
    monkeypatch.setattr(fp, "sha256_file", lambda path, *a: calls.append(Path(path)) or real(path, *a))
    checkpoint = tmp_path / "model.pth"
    checkpoint.write_bytes(b"a" * 4096)
    cache_file = tmp_path / fp.CACHE_NAME
    cache = fp.HashCache(cache_file)
    digest = cache.sha256(checkpoint)
    assert digest == hashlib.sha256(b"a" * 4096).hexdigest()
    assert cache.sha256(checkpoint) == digest and len(calls) == 1  # in memory
    cache.save()
    assert fp.HashCache(cache_file).sha256(checkpoint) == digest and len(calls) == 1  # from the cache file
    # Rewritten in place, same size, same modification time: the inode change time gives it away.
    stat = checkpoint.stat()
    time.sleep(0.01)
    checkpoint.write_bytes(b"b" * 4096)
    os.utime(checkpoint, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert fp.HashCache(cache_file).sha256(checkpoint) == hashlib.sha256(b"b" * 4096).hexdigest() and len(calls) == 2
    # A model folder hashes as teachers.base.sha256_dir does (the provenance's checkpoint hash).
    from teachers.base import sha256_dir

    model = tmp_path / "model"
    (model / "sub").mkdir(parents=True)
    (model / "config.json").write_text("{}")
    (model / "sub" / "weights.safetensors").write_bytes(b"w" * 100)
    assert cache.sha256_dir(model) == sha256_dir(model)
    # A broken cache file is ignored, not an error.
    cache_file.write_text("{broken")
    assert fp.HashCache(cache_file).sha256(checkpoint) == hashlib.sha256(b"b" * 4096).hexdigest()


# --- collisions ----------------------------------------------------------------------------------


def _refuse(*args, **kwargs):
    raise AssertionError("a teacher was built")


@pytest.fixture
def no_teachers(monkeypatch):
    """Fail the test if any teacher is built."""
    monkeypatch.setattr(registry, "build_depth", _refuse)
    monkeypatch.setattr(registry, "build_segmenter", _refuse)


def test_one_name_in_two_splits_is_an_error_before_anything_runs(data, tmp_path, monkeypatch):
    val = Path(shutil.copytree(data / "train" / "DEMO-01", data / "val" / "DEMO-01"))
    gt = val / "gt" / "gt.txt"
    gt.write_text("\n".join(gt.read_text().splitlines()[:20]) + "\n")  # the other half: other boxes
    out = tmp_path / "out"
    with monkeypatch.context() as patch:
        patch.setattr(registry, "build_depth", _refuse)
        patch.setattr(registry, "build_segmenter", _refuse)
        with pytest.raises(ConfigError) as info:
            run_dataset(data, out, CONFIG, progress=False)
    message = str(info.value)
    assert str(data / "train" / "DEMO-01") in message and str(data / "val" / "DEMO-01") in message
    assert str(out / "DEMO-01.h5") in message and "its own --out" in message
    assert not out.exists()
    # What the message advises: each split into its own --out, neither overwrites the other.
    assert run_dataset(data / "train", out / "train", CONFIG, progress=False).instances == 60
    assert run_dataset(data / "val", out / "val", CONFIG, progress=False).instances == 20
    with h5py.File(out / "train" / "DEMO-01.h5") as f:
        assert f["instances/depth"].shape == (60,) and f.attrs["dataset"] == "data/train"
    with h5py.File(out / "val" / "DEMO-01.h5") as f:
        assert f["instances/depth"].shape == (20,) and f.attrs["dataset"] == "data/val"


# --- --out checked first -------------------------------------------------------------------------


def test_out_that_is_a_file_is_a_config_error_before_teachers_load(data, tmp_path, no_teachers):
    out = tmp_path / "shards"
    out.write_text("not a folder")
    with pytest.raises(ConfigError, match=f"--out {out}: exists and is not a folder"):
        run_dataset(data, out, CONFIG, progress=False)
    with pytest.raises(ConfigError, match=f"--out {out / 'sub'}: cannot create the output folder"):
        run_dataset(data, out / "sub", CONFIG, progress=False)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_unwritable_out_is_a_config_error_before_teachers_load(data, tmp_path, no_teachers):
    out = tmp_path / "shards"
    out.mkdir()
    out.chmod(0o500)
    try:
        with pytest.raises(ConfigError, match=f"--out {out}: cannot write in the output folder"):
            run_dataset(data, out, CONFIG, progress=False)
    finally:
        out.chmod(0o700)


def test_cli_out_that_is_a_file_is_one_line_and_exit_2(data, tmp_path):
    out = tmp_path / "shards"
    out.write_text("not a folder")
    res = CliRunner().invoke(main, ["run", str(data), "--out", str(out), "--depth", "file", "--segmenter", "box"])
    assert res.exit_code == 2, res.output
    assert f"error: --out {out}: exists and is not a folder" in res.output
    assert ".partial" not in res.output and "Traceback" not in res.output and "DEMO-01" not in res.output


# --- one writer per shard ------------------------------------------------------------------------

HOLDER = """
import sys, time
from labelgen.lock import ShardLock
with ShardLock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def _hold_in_subprocess(shard: Path, seconds: float) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(shard), str(seconds)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_shard_locked_by_another_process_is_skipped_naming_it(data, tmp_path, labelled):
    out = tmp_path / "out"
    out.mkdir()
    proc = _hold_in_subprocess(out / "DEMO-01.h5", 60)
    try:
        result = _only(labelled(data, out))
        assert result.status == "locked"
        assert f"DEMO-01.h5 is locked by pid {proc.pid} on host {socket.gethostname()} since " in result.reason
        assert "--wait" in result.reason
        assert not (out / "DEMO-01.h5").exists()
    finally:
        proc.kill()  # SIGKILL: the OS releases the lock
        proc.wait(10)
    assert _only(labelled(data, out)).status == "done"
    assert not lock_path(out / "DEMO-01.h5").exists()


def test_wait_waits_for_the_holder(data, tmp_path, labelled, caplog):
    out = tmp_path / "out"
    out.mkdir()
    proc = _hold_in_subprocess(out / "DEMO-01.h5", 1.0)
    try:
        started = time.monotonic()
        result = _only(labelled(data, out, wait_for_locks=True))
        assert result.status == "done" and time.monotonic() - started > 0.5
        assert f"DEMO-01: waiting for the shard's lock, held by pid {proc.pid}" in caplog.text
    finally:
        proc.kill()
        proc.wait(10)


def _make_root(root: Path, count: int) -> list[str]:
    names = [f"SEQ-{i}" for i in range(count)]
    for i, name in enumerate(names):
        make_demo_sequence(root, num_frames=10, width=160, height=120, num_people=6, seed=i, name=name)
    return names


def _cli(root: Path, out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "labelgen.cli", "run", str(root), "--out", str(out), "--depth", "file",
            "--segmenter", "box", "--window", "4", *args]


def _wait_all(procs: list[subprocess.Popen], timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    for proc in procs:
        proc.wait(max(1.0, deadline - time.monotonic()))


def _leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.startswith("."))


@pytest.mark.slow  # three `labelgen run` processes (about 20 s on 2 cores)
def test_concurrent_runs_write_every_shard_once(tmp_path):
    names = _make_root(tmp_path / "data", 3)
    out = tmp_path / "out"
    out.mkdir()
    procs: list[subprocess.Popen] = []
    logs = [tmp_path / f"run{k}.log" for k in range(3)]
    try:
        # Hold the first shard so that all three runs are waiting at the same point, then let go.
        with ShardLock(out / "SEQ-0.h5"):
            for k, log_file in enumerate(logs):
                with open(log_file, "w") as handle:
                    procs.append(subprocess.Popen(
                        _cli(tmp_path / "data", out, "--stride", "2", "--wait", "--summary-json", str(tmp_path / f"run{k}.json")),
                        stdout=handle, stderr=subprocess.STDOUT, cwd=REPO,
                    ))
            deadline = time.monotonic() + 60
            while not all("SEQ-0: waiting for the shard's lock" in f.read_text() for f in logs):
                assert time.monotonic() < deadline, [f.read_text() for f in logs]
                assert all(p.poll() is None for p in procs), [f.read_text() for f in logs]
                time.sleep(0.05)
        _wait_all(procs)
    finally:
        for proc in procs:
            proc.kill()
    for proc, log_file in zip(procs, logs):
        assert proc.returncode == 0, log_file.read_text()
        assert f"held by pid {os.getpid()} on host {socket.gethostname()}" in log_file.read_text()
    results = [r for k in range(3) for r in json.loads((tmp_path / f"run{k}.json").read_text())["results"]]
    for name in names:
        mine = [r for r in results if r["name"] == name]
        assert [r["status"] for r in mine].count("done") == 1, mine
        assert all(r["status"] == "skipped" and "up to date" in r["reason"] for r in mine if r["status"] != "done")
        assert validate_shard(out / f"{name}.h5") == []
    assert _leftovers(out) == []
    status = subprocess.run([sys.executable, "-m", "labelgen", "status", str(tmp_path / "data"), "--out", str(out),
                             "--depth", "file", "--segmenter", "box", "--window", "4", "--stride", "2", "--json"],
                            capture_output=True, text=True, timeout=120, cwd=REPO)
    assert status.returncode == 0, status.stdout + status.stderr
    assert json.loads(status.stdout)["totals"]["done"] == len(names)


@pytest.mark.slow  # two `labelgen run` processes (about 15 s on 2 cores)
def test_concurrent_runs_with_two_configs_leave_whole_shards_and_say_what_they_replaced(tmp_path):
    names = _make_root(tmp_path / "data", 4)
    out = tmp_path / "out"
    out.mkdir()
    hashes = {stride: RunConfig(depth="file", segmenter="box", profile=DefaultProfile(window=4, stride=stride)).config_hash() for stride in (1, 2)}
    procs: list[subprocess.Popen] = []
    try:
        with ShardLock(out / "SEQ-0.h5"):  # held by this test: both runs skip it, naming this process
            for stride in (1, 2):
                procs.append(subprocess.Popen(
                    _cli(tmp_path / "data", out, "--stride", str(stride)), stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT, text=True, cwd=REPO,
                ))
            outputs = [proc.communicate(timeout=120)[0] for proc in procs]
    finally:
        for proc in procs:
            proc.kill()
    for proc, output in zip(procs, outputs):
        assert proc.returncode == 4, output  # EXIT_LOCKED: a shard was left to its other writer
        assert f"locked   SEQ-0: SEQ-0.h5 is locked by pid {os.getpid()} on host {socket.gethostname()} since" in output
    assert not (out / "SEQ-0.h5").exists()
    written = {}
    for name in names[1:]:
        path = out / f"{name}.h5"
        assert validate_shard(path) == []
        with h5py.File(path) as f:  # each shard is one configuration's, whole
            # (per-frame file depth runs windows side by side whatever --stride asked for: the
            # configuration is told by its hash, not by the stride the windows ran with)
            by_hash = {h: stride for stride, h in hashes.items()}
            assert f.attrs["config_hash"] in by_hash and int(f.attrs["stride"]) == 4
            written[name] = by_hash[f.attrs["config_hash"]]
    assert _leftovers(out) == []
    # A later run with stride 1 says how many shards of the other configuration it replaced.
    res = subprocess.run(_cli(tmp_path / "data", out, "--stride", "1"), capture_output=True, text=True, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stdout + res.stderr
    others = sum(stride == 2 for stride in written.values())
    if others:
        assert f"replaced {others} shard(s) written with another configuration" in res.stdout
    else:
        assert "replaced" not in res.stdout
    assert f"sequences: {1 + others} done, {len(names) - 1 - others} skipped" in res.stdout  # SEQ-0 is new
    for name in names:
        with h5py.File(out / f"{name}.h5") as f:
            assert f.attrs["config_hash"] == hashes[1]


def test_the_first_verify_images_run_records_content_hashes_instead_of_relabelling(data, tmp_path, labelled, caplog):
    """Shards written without --verify-images hold no content hashes: the first run with it hashes
    the images and writes the hashes into the shard (names, sizes and times unchanged), labels
    nothing, and says so; from then on the contents decide."""
    out = tmp_path / "out"
    assert _only(labelled(data, out)).status == "done"
    shard = out / "DEMO-01.h5"
    with h5py.File(shard) as f:
        labels_before = f["instances/depth"][()]
        assert "content" not in json.loads(f.attrs[fp.ATTRIBUTE])["images"]
    inode = shard.stat().st_ino
    result = _only(labelled(data, out, verify_images=True))
    assert result.status == "skipped" and "recorded the content hashes of 1 shard(s)" in caplog.text
    assert shard.stat().st_ino != inode  # replaced whole (copy, change, rename), never edited in place
    assert validate_shard(shard) == [] and sorted(p.name for p in out.iterdir() if p.suffix == ".partial") == []
    with h5py.File(shard) as f:
        assert np.array_equal(f["instances/depth"][()], labels_before, equal_nan=True)
        assert json.loads(f.attrs[fp.ATTRIBUTE])["images"]["content"]
    assert _only(labelled(data, out, verify_images=True)).status == "skipped"
    assert "recorded the content hashes" not in caplog.text
    image = data / "train" / "DEMO-01" / "img1" / "000004.jpg"
    stat = image.stat()
    raw = bytearray(image.read_bytes())
    raw[-3] ^= 0x01
    image.write_bytes(bytes(raw))
    os.utime(image, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # only the recorded hash can tell
    result = _only(labelled(data, out, verify_images=True))
    assert result.status == "done" and "image contents changed in img1/" in caplog.text


def test_a_lock_file_nobody_holds_is_removed_even_when_its_shard_is_skipped(data, tmp_path, labelled, caplog):
    """A killed run's .X.h5.lock outlives it when the next run skips X (current) without taking its lock:
    the run removes every lock file no process holds, and keeps those that are held."""
    out = tmp_path / "out"
    assert _only(labelled(data, out)).status == "done"
    left = lock_path(out / "DEMO-01.h5")
    left.write_text("pid 999999 on host gone since 2026-01-01\n")  # what a SIGKILLed run leaves
    held = ShardLock(out / "OTHER.h5")
    held.acquire()  # a live run writing another shard of this folder
    try:
        assert _only(labelled(data, out)).status == "skipped"
        assert not left.exists() and lock_path(out / "OTHER.h5").exists()
        assert "removed 1 lock file no run holds" in caplog.text, caplog.text
    finally:
        held.release()
    assert not lock_path(out / "OTHER.h5").exists()


def test_a_shard_validated_once_is_not_read_again_until_it_changes(data, tmp_path, labelled, caplog, monkeypatch):
    """A rerun validates each current shard once and remembers it by its size, times and inode
    (the output folder's hash cache); a shard edited in place has a new stamp and is validated again."""
    import labelgen.shard.validate as validate_module

    calls = []
    real = validate_module.validate_shard
    monkeypatch.setattr(validate_module, "validate_shard", lambda path, deep=False: calls.append(path) or real(path, deep))
    out = tmp_path / "out"
    assert _only(labelled(data, out)).status == "done"
    calls.clear()
    assert _only(labelled(data, out)).status == "skipped" and len(calls) == 1
    assert _only(labelled(data, out)).status == "skipped" and len(calls) == 1  # known valid: not read again
    with h5py.File(out / "DEMO-01.h5", "a") as f:  # damaged in place
        del f["instances/depth"]
    result = _only(labelled(data, out))
    assert result.status == "done" and len(calls) > 1 and "does not follow its schema" in caplog.text
