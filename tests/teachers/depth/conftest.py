"""Shared by the transformers depth teachers' tests: offline hub access, one tiny Depth Anything folder."""

from __future__ import annotations

from pathlib import Path

import pytest

import hf_tiny  # noqa: E402  (tests/teachers is on sys.path, see tests/conftest.py)


@pytest.fixture(autouse=True)
def offline(monkeypatch: pytest.MonkeyPatch) -> None:
    """No test may reach the Hugging Face hub (also labelgen's default)."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="session")
def tiny_da_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny random Depth Anything model folder (config.json + safetensors, no processor config)."""
    from transformers import DepthAnythingForDepthEstimation

    folder = tmp_path_factory.mktemp("tiny-da")
    return hf_tiny.save(DepthAnythingForDepthEstimation, hf_tiny.depth_anything_config(), folder)
