"""The VDA parity vectors in tests/data/parity/vda and the weight recipe of their README.

Shared by the VDA tests; ``state_dict()`` builds the recipe weights for the ViT-S model.
"""

from __future__ import annotations

import functools
import hashlib
from collections import OrderedDict
from pathlib import Path

import pytest

PARITY_DIR = Path(__file__).resolve().parents[1] / "data" / "parity" / "vda"  # tests/data: the repository's copy
RECIPE_SHA256 = "c9fc65582ee91fcf30ce7efa9ddf5531bd5e25b993a4792106bd832a2b9bf384"
_TRANSPOSED = ("head.resize_layers.0.weight", "head.resize_layers.1.weight")  # stored as (in, out, kh, kw)


def parity_dir() -> Path:
    """The parity folder; skips the calling test when the shared folder is absent."""
    if not (PARITY_DIR / "state_dict_vits.tsv").is_file():
        pytest.skip(f"VDA parity vectors not found at {PARITY_DIR.resolve()}")
    return PARITY_DIR


def entries() -> list[tuple[int, str, tuple[int, ...]]]:
    """(index, key, shape) of every state-dict entry, in checkpoint order."""
    rows = (parity_dir() / "state_dict_vits.tsv").read_text().splitlines()[1:]
    out = []
    for row in rows:
        index, key, shape = row.split("\t")
        out.append((int(index), key, tuple(int(s) for s in shape.split("x"))))
    return out


def _tensor(index: int, key: str, shape: tuple[int, ...]):
    import torch

    x = torch.randn(shape, generator=torch.Generator().manual_seed(index), dtype=torch.float32)
    if len(shape) == 1 and key.endswith((".weight", ".gamma")):
        return 1 + 0.1 * x
    if len(shape) == 1 and key.endswith(".bias"):
        return 0.02 * x
    if key.endswith(".weight") and len(shape) >= 2:
        fan_in = shape[0] * shape[2] * shape[3] if key in _TRANSPOSED else _prod(shape[1:])
        return x / fan_in**0.5
    return 0.02 * x


def _prod(values: tuple[int, ...]) -> int:
    out = 1
    for v in values:
        out *= v
    return out


@functools.lru_cache(maxsize=1)
def state_dict() -> "OrderedDict[str, object]":
    """The recipe weights (29,080,193 float32 numbers), built once per test session."""
    return OrderedDict((key, _tensor(i, key, shape)) for i, key, shape in entries())


def recipe_sha256(sd) -> str:
    digest = hashlib.sha256()
    for tensor in sd.values():
        digest.update(tensor.contiguous().numpy().tobytes())
    return digest.hexdigest()


def within_tolerance(actual, expected) -> float:
    """max|a - b| / max|b|; the parity bound is 1e-4."""
    import numpy as np

    a = np.asarray(actual, dtype=np.float64)
    b = np.asarray(expected, dtype=np.float64)
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.abs(a - b).max() / np.abs(b).max())
