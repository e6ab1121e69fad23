"""Scale-out (issue 10, item 5): ``--shard I/N`` for job arrays and ``--executor ray``.

The shards of a job array cover every sequence exactly once whatever N; a local Ray cluster of
two CPU workers writes the same shards as the local executor, and a failing sequence there does
not stop the others. The Ray tests share one local cluster (``ray.init(num_cpus=2)``), shut down
after them, and are bounded: a hang dumps the stacks and ends the test process.
"""

from __future__ import annotations

import faulthandler
import random
import re
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from labelgen.cli import main
from labelgen.errors import ConfigError
from labelgen.run.config import RayOptions, RunOptions
from labelgen.run.executor import get_executor
from labelgen.run.split import assign_shards, hash_shard, parse_shard, shard_key
from labelgen.pipeline import DefaultProfile, RunConfig, run_dataset
from labelgen.synthetic import make_demo_sequence

RAY_TIMEOUT_S = 240  # the whole Ray module: cluster start, both runs, shutdown


def _make_root(root: Path, names_frames: list[tuple[str, int]]) -> Path:
    for seed, (name, frames) in enumerate(names_frames):
        make_demo_sequence(root, num_frames=frames, width=96, height=72, num_people=3, seed=seed + 1, name=name)
    return root


# -- --shard parsing ---------------------------------------------------------------------------


@pytest.mark.parametrize("text, expected", [("0/1", (0, 1)), ("2/3", (2, 3)), (" 1 / 4 ", (1, 4)), ("9/10", (9, 10))])
def test_parse_shard(text, expected):
    assert parse_shard(text) == expected


@pytest.mark.parametrize("text, says", [
    ("3/2", "I must be 0..1"),
    ("2/2", "I must be 0..1"),  # 0-based: the last task of 2 is 1/2
    ("-1/2", "I must be 0..1"),
    ("0/0", "N must be at least 1"),
    ("a/b", "I/N"),
    ("1", "I/N"),
    ("1/2/3", "I/N"),
    ("", "I/N"),
])
def test_parse_shard_errors_name_the_rule(text, says):
    with pytest.raises(ConfigError) as err:
        parse_shard(text)
    message = str(err.value)
    assert message.startswith(f"--shard {text}:") and says in message
    assert "0 <= I < N" in message and "SLURM_ARRAY_TASK_ID" in message


def test_run_dataset_checks_the_shard(tmp_path):
    with pytest.raises(ConfigError, match="I must be 0..1"):
        run_dataset(tmp_path / "nothing", tmp_path / "out", RunConfig(), shard=(3, 2), progress=False)
    with pytest.raises(ConfigError, match="I/N"):
        run_dataset(tmp_path / "nothing", tmp_path / "out", RunConfig(), shard=(1, 2, 3), progress=False)


def test_cli_shard_error_is_one_line_exit_2(tmp_path):
    root = _make_root(tmp_path / "data", [("A", 4)])
    res = CliRunner().invoke(main, ["run", str(root), "--out", str(tmp_path / "out"), "--shard", "3/2"])
    assert res.exit_code == 2, res.output
    assert "--shard 3/2: I must be 0..1" in res.output
    assert not (tmp_path / "out").exists()  # refused before anything ran


# -- the split ---------------------------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(
    names=st.lists(st.text(alphabet="abcdefXYZ0123456789-_/.", min_size=1, max_size=12), min_size=0, max_size=40, unique=True),
    seed=st.integers(0, 2**32 - 1),
    count=st.integers(1, 9),
)
def test_shards_cover_every_sequence_exactly_once(names, seed, count):
    rng = random.Random(seed)
    items = [(name, rng.choice([0, 1, 5, 24, 600, rng.randint(0, 3000)])) for name in names]
    tasks = assign_shards(items, count)
    assert len(tasks) == len(items) and all(0 <= t < count for t in tasks)
    # Each task selects its own share: together they are every item, once.
    shares = [[name for (name, _), t in zip(items, tasks) if t == i] for i in range(count)]
    assert sorted(n for share in shares for n in share) == sorted(names)
    # The same split whatever order the items come in (another machine lists folders differently).
    shuffled = items[:]
    rng.shuffle(shuffled)
    again = dict(zip([name for name, _ in shuffled], assign_shards(shuffled, count)))
    assert again == dict(zip(names, tasks))
    # Balanced by frames: greedy longest-first keeps the spread within the longest sequence.
    loads = [sum(f for (_, f), t in zip(items, tasks) if t == i) for i in range(count)]
    assert max(loads) - min(loads) <= max([f for _, f in items], default=0)


def test_split_balances_frames_and_is_longest_first():
    items = [("train/a", 100), ("train/b", 90), ("train/c", 60), ("train/d", 50), ("train/e", 40), ("train/f", 10)]
    tasks = assign_shards(items, 2)
    loads = [sum(f for (_, f), t in zip(items, tasks) if t == i) for i in range(2)]
    # 100 -> 0, 90 -> 1, 60 -> 1 (150), 50 -> 0 (150), 40 -> 0 (tie: lowest index), 10 -> 1
    assert tasks == [0, 1, 1, 0, 0, 1] and loads == [190, 160]
    assert assign_shards(items[::-1], 2) == tasks[::-1]  # by length and key, not by position
    # Items without frames (no gt) spread by count rather than piling onto one task.
    zeros = assign_shards([(f"test/{i}", 0) for i in range(6)], 3)
    assert sorted(zeros) == [0, 0, 1, 1, 2, 2]


def test_hash_shard_is_stable():
    # A fixed value: the task of a sequence that does not open never depends on the machine.
    assert [hash_shard("train/MOT17-02-FRCNN", n) for n in (1, 2, 3, 7)] == [
        int.from_bytes(__import__("hashlib").sha256(b"train/MOT17-02-FRCNN").digest()[:8], "big") % n for n in (1, 2, 3, 7)
    ]
    assert shard_key(Path("/d/train/X"), Path("/d")) == "train/X"
    assert shard_key(Path("/d/train/X"), Path("/d/train/X")) == "X"  # ROOT is the sequence


def test_run_dataset_shards_label_every_sequence_once(tmp_path):
    frames = [("S1", 12), ("S2", 4), ("S3", 8), ("S4", 6), ("S5", 4)]
    root = _make_root(tmp_path / "data", frames)
    # A sequence that cannot be opened is reported by exactly one task too.
    bad = root / "train" / "BROKEN"
    (bad / "img1").mkdir(parents=True)
    (bad / "seqinfo.ini").write_text("[Sequence]\nname=BROKEN\nseqLength=notanumber\n")
    everything = {name for name, _ in frames} | {"BROKEN"}
    for count in (1, 2, 3, 7):
        seen: list[str] = []
        out = tmp_path / f"out{count}"
        for index in range(count):
            summary = run_dataset(root, out, RunConfig(), shard=(index, count), progress=False)
            seen += [r.name for r in summary.results]
            assert {r.status for r in summary.results if r.name != "BROKEN"} <= {"done"}
        assert sorted(seen) == sorted(everything), count
        assert sorted(p.stem for p in out.glob("*.h5")) == sorted(name for name, _ in frames)


# -- executor options --------------------------------------------------------------------------


@pytest.mark.parametrize("executor, device, options, message", [
    ("spark", "cpu", RayOptions(), "--executor spark: choose from local, ray"),
    ("local", "cpu", RayOptions(workers=2), "--workers is not read by --executor local; it needs --executor ray"),
    ("local", "cpu", RayOptions(address="auto"), "--ray-address is not read by --executor local; it needs --executor ray"),
    ("local", "cuda", RayOptions(gpus_per_worker=1), "--gpus-per-worker is not read by --executor local; it needs --executor ray"),
    ("ray", "cpu", RayOptions(gpus_per_worker=1), "--gpus-per-worker needs --device cuda"),
    ("ray", "cuda", RayOptions(gpus_per_worker=0), "must be more than 0"),
    ("ray", "cpu", RayOptions(workers=0), "--workers 0: must be at least 1"),
])
def test_executor_option_errors(executor, device, options, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        get_executor(RunOptions(device=device, executor=executor, ray=options))


def test_missing_ray_is_one_config_error_with_the_pip_command(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(ConfigError, match=re.escape('pip install "labelgen[ray]"')):
        run_dataset(tmp_path / "data", tmp_path / "out", RunConfig(), executor="ray", progress=False)
    res = CliRunner().invoke(main, ["run", str(tmp_path), "--out", str(tmp_path / "out"), "--executor", "ray"])
    assert res.exit_code == 2 and "--executor ray needs Ray" in res.output


def test_local_executor_does_not_import_ray(tmp_path):
    import subprocess

    root = _make_root(tmp_path / "data", [("A", 4)])
    code = (
        "import sys; from labelgen.pipeline import RunConfig, run_dataset; "
        f"s = run_dataset({str(root)!r}, {str(tmp_path / 'out')!r}, RunConfig(), progress=False); "
        "assert s.count('done') == 1; assert 'ray' not in sys.modules, 'ray imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


# -- Ray ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    faulthandler.dump_traceback_later(RAY_TIMEOUT_S, exit=True)  # bounded: a hang ends the run, with stacks
    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=100 * 1024**2)
    try:
        yield ray
    finally:
        ray.shutdown()
        faulthandler.cancel_dump_traceback_later()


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
    assert [n for n in names if not n.startswith(".labelgen")] == ["F-A.h5", "F-C.h5", "F-D.h5"]  # no temp file, no lock left
