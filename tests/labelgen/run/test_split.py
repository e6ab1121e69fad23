"""``--shard I/N`` and ``--shard slurm`` (labelgen/run/split.py): which sequences a job-array task labels.

The shards of a job array cover every sequence exactly once whatever N, on any machine; a Slurm
array task finds its place from the SLURM_ARRAY_TASK_* variables, for any index range.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from labelgen.cli import main
from labelgen.errors import ConfigError
from labelgen.pipeline import RunConfig, run_dataset
from labelgen.run.split import assign_shards, hash_shard, parse_shard, shard_key, slurm_shard
from labelgen.synthetic import make_demo_sequence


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




# -- --shard slurm -----------------------------------------------------------------------------


def _slurm(task: int, low: int, high: int, step: int | None = None) -> dict[str, str]:
    env = {"SLURM_ARRAY_TASK_ID": str(task), "SLURM_ARRAY_TASK_MIN": str(low), "SLURM_ARRAY_TASK_MAX": str(high)}
    if step is not None:
        env["SLURM_ARRAY_TASK_STEP"] = str(step)
    return env


@pytest.mark.parametrize("low, high, step", [(0, 7, None), (1, 8, None), (0, 30, 3), (5, 5, None), (10, 19, 1)])
def test_slurm_tasks_of_any_array_range_are_the_shards_0_to_n_minus_1(low, high, step):
    ids = range(low, high + 1, step or 1)
    shards = [slurm_shard(_slurm(task, low, high, step)) for task in ids]
    assert shards == [(k, len(ids)) for k in range(len(ids))]


@pytest.mark.parametrize("env, says", [
    ({}, "SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN, SLURM_ARRAY_TASK_MAX not set: not a Slurm array task"),
    ({"SLURM_ARRAY_TASK_ID": "3", "SLURM_ARRAY_TASK_MIN": "0"}, "SLURM_ARRAY_TASK_MAX not set"),
    (_slurm(4, 0, 30, 3), "task 4 is not one of 0..30 step 3"),
    (_slurm(9, 0, 7), "task 9 is not one of 0..7 step 1"),
    ({**_slurm(1, 0, 7), "SLURM_ARRAY_TASK_ID": "one"}, "not whole numbers (SLURM_ARRAY_TASK_ID='one'"),
])
def test_slurm_shard_outside_a_slurm_array_says_what_is_missing(env, says):
    with pytest.raises(ConfigError) as err:
        slurm_shard(env)
    assert str(err.value).startswith("--shard slurm: ") and says in str(err.value)


def test_cli_shard_slurm_labels_this_tasks_share(tmp_path, monkeypatch):
    root = _make_root(tmp_path / "data", [("A", 6), ("B", 4), ("C", 5)])
    seen = []
    for task in (1, 2, 3):  # sbatch --array=1-3
        monkeypatch.setenv("SLURM_ARRAY_TASK_ID", str(task))
        monkeypatch.setenv("SLURM_ARRAY_TASK_MIN", "1")
        monkeypatch.setenv("SLURM_ARRAY_TASK_MAX", "3")
        summary = tmp_path / f"task{task}.json"
        res = CliRunner().invoke(main, ["run", str(root), "--out", str(tmp_path / "out"), "--shard", "slurm",
                                        "--summary-json", str(summary)])
        assert res.exit_code == 0, res.output
        assert f"shard {task - 1}/3: " in res.output
        seen += [r["name"] for r in json.loads(summary.read_text())["results"] if r["status"] == "done"]
    assert sorted(seen) == ["A", "B", "C"]  # each sequence by exactly one task of the array
    monkeypatch.delenv("SLURM_ARRAY_TASK_ID")
    res = CliRunner().invoke(main, ["run", str(root), "--out", str(tmp_path / "out"), "--shard", "slurm"])
    assert res.exit_code == 2 and "--shard slurm: SLURM_ARRAY_TASK_ID not set" in res.output
