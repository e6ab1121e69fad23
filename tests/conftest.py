"""Fixtures shared by the whole suite."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# Test helpers shared across folders (vda_recipe, shard_compare, deptr_fixture): importable from every test.
for helpers in ("teachers", "labelgen", "labelgen/profiles"):
    if str(REPO / "tests" / helpers) not in sys.path:
        sys.path.insert(0, str(REPO / "tests" / helpers))
# The suite's data lives in the repository (tests/data/README.md: provenance, what was trimmed); the
# originals are the project's shared material, ../shared/ in its workspace, which no test reads.
TEST_DATA = REPO / "tests" / "data"
SHARED = TEST_DATA  # the former name of the data root
MOT17_MINI = TEST_DATA / "MOT17-mini"


@pytest.fixture(scope="session")
def mot17_mini() -> Path:
    """The real 4-frame MOT17 sample (read-only)."""
    if not MOT17_MINI.is_dir():
        pytest.skip(f"shared data not found at {MOT17_MINI}")
    return MOT17_MINI


@pytest.fixture(scope="session")
def demo_root(tmp_path_factory) -> Path:
    """A small synthetic dataset root (train/DEMO-01) with exact depth and instance maps."""
    from labelgen.synthetic import make_demo_sequence

    root = tmp_path_factory.mktemp("demo")
    make_demo_sequence(root, num_frames=10, width=160, height=120, num_people=6, seed=3)
    return root


@pytest.fixture(scope="session")
def vda_checkpoint(tmp_path_factory) -> Path:
    """A ViT-S Video Depth Anything checkpoint with the parity recipe weights (tests/data/parity/vda)."""
    import torch
    import vda_recipe

    path = tmp_path_factory.mktemp("vda") / "video_depth_anything_vits.pth"
    torch.save(vda_recipe.state_dict(), path)
    return path


@pytest.fixture(scope="session")
def deptr_parity_shard(tmp_path_factory, vda_checkpoint) -> Path:
    """The deptr-mot shard of the DepTR-MOT parity video (native 480x270 input, the given masks,
    raw and loss-ready features in float32, clip depths saved)."""
    import deptr_fixture

    from labelgen.pipeline import DeptrMotProfile, RunConfig, run_dataset

    root = tmp_path_factory.mktemp("deptr_parity")
    deptr_fixture.parity_sequence(root)
    config = RunConfig(depth=f"vda:checkpoint={vda_checkpoint}", segmenter="file:format=npz", feature_dtype="float32", save_depth=True, profile=DeptrMotProfile(trainer_inputs=("native",), feature_format="both"))
    summary = run_dataset(root, root / "shards", config, progress=False, keep_going=False)
    assert [r.status for r in summary.results] == ["done"], summary
    return root / "shards" / f"{deptr_fixture.NAME}.h5"


def pytest_sessionstart(session: pytest.Session) -> None:
    # tests/data ships with the repository, so a missing or altered file is a broken checkout (a git-lfs
    # pointer, an end-of-line conversion, a partial copy), not a reason to skip the tests that read it.
    problems = _test_data_problems()
    if problems:
        raise pytest.UsageError(
            f"tests/data is incomplete or altered ({len(problems)} file(s)), checked against {TEST_DATA / 'SHA256SUMS'}:\n  "
            + "\n  ".join(problems[:10])
        )


def _test_data_problems() -> list[str]:
    import hashlib

    manifest = TEST_DATA / "SHA256SUMS"
    if not manifest.is_file():
        return [f"{manifest}: missing"]
    problems = []
    for row in manifest.read_text().splitlines():
        if not row.strip():
            continue
        digest, name = row.split(maxsplit=1)
        path = TEST_DATA / name.lstrip("*")
        if not path.is_file():
            problems.append(f"{path}: missing")
        elif hashlib.sha256(path.read_bytes()).hexdigest() != digest:
            problems.append(f"{path}: content differs from the manifest")
    return problems
