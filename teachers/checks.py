"""Shape and dtype checks for the small records that cross module boundaries.

Messages read like ``boxes: expected (N, 4) float32, got (3, 5) float64``. Where a record may
hold a torch tensor (outputs a teacher keeps on its device), the same checks apply to it, dtype
by name (``torch.float32`` is float32), without importing torch here.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

Dim = int | str | None  # an int must match; a str names a dimension that must agree across arrays; None is free


def _fmt_shape(shape: Sequence[Dim]) -> str:
    return "(" + ", ".join("?" if d is None else str(d) for d in shape) + ("," if len(shape) == 1 else "") + ")"


def is_tensor(value: object) -> bool:
    """True for a torch tensor (checked by its type's module: torch need not be imported)."""
    return type(value).__module__.split(".")[0] == "torch" and hasattr(value, "shape") and hasattr(value, "dtype")


def check_array(
    name: str,
    value: object,
    shape: Sequence[Dim],
    dtype: np.dtype | type | Sequence[np.dtype | type],
    dims: dict[str, int] | None = None,
    tensor: bool = False,
) -> np.ndarray:
    """Check that ``value`` is an ndarray of ``shape`` and ``dtype``; return it.

    ``dims`` collects named dimensions so that several arrays can be required to agree
    (for instance every per-instance array has the same N). With ``tensor`` a torch tensor of
    that shape and dtype passes too (on any device).
    """
    dtypes = tuple(np.dtype(d) for d in (dtype if isinstance(dtype, (list, tuple)) else [dtype]))
    want = f"{_fmt_shape(shape)} {'/'.join(str(d) for d in dtypes)}"
    if tensor and is_tensor(value):
        got_dtype = str(value.dtype).removeprefix("torch.")  # type: ignore[attr-defined]
        got = f"{tuple(value.shape)} {got_dtype} tensor"  # type: ignore[attr-defined]
        if len(value.shape) != len(shape) or got_dtype not in {d.name for d in dtypes}:  # type: ignore[attr-defined]
            raise ValueError(f"{name}: expected {want}, got {got}")
    elif not isinstance(value, np.ndarray):
        kinds = "ndarray or tensor" if tensor else "ndarray"
        raise ValueError(f"{name}: expected {want} {kinds}, got {type(value).__name__}")
    else:
        got = f"{tuple(value.shape)} {value.dtype}"
        if value.ndim != len(shape) or value.dtype not in dtypes:
            raise ValueError(f"{name}: expected {want}, got {got}")
    if dims is None:
        dims = {}
    for want_dim, got_dim in zip(shape, (int(d) for d in value.shape)):  # type: ignore[attr-defined]
        if want_dim is None:
            continue
        if isinstance(want_dim, str):
            seen = dims.setdefault(want_dim, got_dim)
            if seen != got_dim:
                raise ValueError(f"{name}: expected {want} with {want_dim}={seen}, got {got}")
        elif want_dim != got_dim:
            raise ValueError(f"{name}: expected {want}, got {got}")
    return value
