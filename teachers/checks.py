"""Shape and dtype checks for the small records that cross module boundaries.

Messages read like ``boxes: expected (N, 4) float32, got (3, 5) float64``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

Dim = int | str | None  # an int must match; a str names a dimension that must agree across arrays; None is free


def _fmt_shape(shape: Sequence[Dim]) -> str:
    return "(" + ", ".join("?" if d is None else str(d) for d in shape) + ("," if len(shape) == 1 else "") + ")"


def check_array(
    name: str,
    value: object,
    shape: Sequence[Dim],
    dtype: np.dtype | type | Sequence[np.dtype | type],
    dims: dict[str, int] | None = None,
) -> np.ndarray:
    """Check that ``value`` is an ndarray of ``shape`` and ``dtype``; return it.

    ``dims`` collects named dimensions so that several arrays can be required to agree
    (for instance every per-instance array has the same N).
    """
    dtypes = tuple(np.dtype(d) for d in (dtype if isinstance(dtype, (list, tuple)) else [dtype]))
    want = f"{_fmt_shape(shape)} {'/'.join(str(d) for d in dtypes)}"
    if not isinstance(value, np.ndarray):
        raise ValueError(f"{name}: expected {want} ndarray, got {type(value).__name__}")
    got = f"{tuple(value.shape)} {value.dtype}"
    if value.ndim != len(shape) or value.dtype not in dtypes:
        raise ValueError(f"{name}: expected {want}, got {got}")
    if dims is None:
        dims = {}
    for axis, (want_dim, got_dim) in enumerate(zip(shape, value.shape)):
        if want_dim is None:
            continue
        if isinstance(want_dim, str):
            seen = dims.setdefault(want_dim, got_dim)
            if seen != got_dim:
                raise ValueError(f"{name}: expected {want} with {want_dim}={seen}, got {got}")
        elif want_dim != got_dim:
            raise ValueError(f"{name}: expected {want}, got {got}")
    return value
