"""Fixtures shared by the whole suite."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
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


def pytest_sessionstart(session: pytest.Session) -> None:
    # Locally a missing ../shared only skips the tests that read it; in CI that would hide the
    # parity and real-data tests, so there it is an error.
    if os.environ.get("CI") and not SHARED.is_dir():
        raise pytest.UsageError(f"CI run without the shared test data at {SHARED}: parity and real-data tests would be skipped")
