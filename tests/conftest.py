"""Fixtures shared by the whole suite."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# Test helpers shared across folders (vda_recipe, deptr_fixture): importable from every test.
for helpers in ("teachers", "labelgen/profiles"):
    if str(REPO / "tests" / helpers) not in sys.path:
        sys.path.insert(0, str(REPO / "tests" / helpers))
SHARED = REPO.parent / "shared"
MOT17_MINI = SHARED / "data" / "MOT17-mini"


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
    """A ViT-S Video Depth Anything checkpoint with the parity recipe weights (../shared/parity/vda)."""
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

    from labelgen.pipeline import RunConfig, run_dataset

    root = tmp_path_factory.mktemp("deptr_parity")
    deptr_fixture.parity_sequence(root)
    config = RunConfig(
        depth=f"vda:checkpoint={vda_checkpoint}",
        segmenter="file:format=npz",
        profile="deptr-mot",
        trainer_inputs=("native",),
        feature_format="both",
        feature_dtype="float32",
        save_depth=True,
    )
    summary = run_dataset(root, root / "shards", config, progress=False, keep_going=False)
    assert [r.status for r in summary.results] == ["done"], summary
    return root / "shards" / f"{deptr_fixture.NAME}.h5"


def pytest_sessionstart(session: pytest.Session) -> None:
    # Locally a missing ../shared only skips the tests that read it; in CI that would hide the
    # parity and real-data tests, so there it is an error.
    if os.environ.get("CI") and not SHARED.is_dir():
        raise pytest.UsageError(f"CI run without the shared test data at {SHARED}: parity and real-data tests would be skipped")
