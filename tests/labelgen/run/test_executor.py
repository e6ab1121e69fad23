"""Executors (labelgen/run/executor.py): the options each reads, the frame progress, Ray only when asked."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.errors import ConfigError
from labelgen.pipeline import RunConfig, run_dataset
from labelgen.run.config import RayOptions, RunOptions
from labelgen.run.executor import get_executor
from labelgen.synthetic import make_demo_sequence


def _make_root(root: Path, names_frames: list[tuple[str, int]]) -> Path:
    for seed, (name, frames) in enumerate(names_frames):
        make_demo_sequence(root, num_frames=frames, width=96, height=72, num_people=3, seed=seed + 1, name=name)
    return root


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




def test_retries_are_refused_by_the_local_executor_but_read_by_ray():
    with pytest.raises(ConfigError, match=re.escape("--retries is not read by --executor local")):
        get_executor(RunOptions(retries=1), given={"retries"})
    get_executor(RunOptions(retries=1))  # at its default (not given): nothing to refuse
    pytest.importorskip("ray")
    assert get_executor(RunOptions(executor="ray", retries=3), given={"retries"}).name == "ray"


class _Bar:
    def __init__(self, total):
        self.total, self.n = total, 0

    def update(self, n):
        self.n += n

    def refresh(self):
        pass


def _jobs(*frames: int) -> list:
    from types import SimpleNamespace

    return [SimpleNamespace(seq=SimpleNamespace(num_frames=n, name=f"S{k}")) for k, n in enumerate(frames)]


def test_frame_progress_counts_only_frames_labelled():
    from labelgen.run.executor import FrameProgress
    from labelgen.run.job import SequenceResult

    jobs = _jobs(10, 6, 4)
    bar = _Bar(20)
    progress = FrameProgress(bar, jobs)
    progress.advance(0, 3)
    progress.advance(0, 50)  # never more than the sequence has
    assert bar.n == 10
    progress.finished(0, SequenceResult("S0", "done", ""))
    assert (bar.n, bar.total) == (10, 20)
    progress.advance(1, 4)
    progress.restart(1)  # its worker died: the retry starts from 0
    assert bar.n == 10
    progress.advance(1, 2)
    progress.finished(1, SequenceResult("S1", "failed", "bad image"))  # a failure is not counted as done
    assert (bar.n, bar.total) == (10, 14)
    progress.finished(2, SequenceResult("S2", "locked", "held by another run"))
    assert (bar.n, bar.total) == (10, 10)
