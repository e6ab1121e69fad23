"""check_array: host arrays always, torch tensors where a record allows them."""

from __future__ import annotations

import numpy as np
import pytest

from teachers.checks import check_array, is_tensor

torch = pytest.importorskip("torch")


def test_an_array_of_the_wrong_shape_or_dtype_is_named_in_the_message() -> None:
    with pytest.raises(ValueError, match=r"boxes: expected \(N, 4\) float32, got \(3, 5\) float64"):
        check_array("boxes", np.zeros((3, 5)), ("N", 4), np.float32)
    dims: dict[str, int] = {}
    check_array("a", np.zeros(3, np.int32), ("N",), np.int32, dims)
    with pytest.raises(ValueError, match="with N=3, got"):
        check_array("b", np.zeros(4, np.int32), ("N",), np.int32, dims)


def test_a_tensor_passes_only_where_allowed_and_is_checked_the_same_way() -> None:
    value = torch.zeros((2, 3, 4), dtype=torch.float32)
    assert is_tensor(value) and not is_tensor(np.zeros(1)) and not is_tensor(3)
    with pytest.raises(ValueError, match=r"depth: expected \(T, \?, \?\) float32 ndarray, got Tensor"):
        check_array("depth", value, ("T", None, None), np.float32)
    assert check_array("depth", value, ("T", None, None), np.float32, tensor=True) is value
    with pytest.raises(ValueError, match=r"depth: expected \(T, \?, \?\) float32, got \(2, 3, 4\) float16 tensor"):
        check_array("depth", value.half(), ("T", None, None), np.float32, tensor=True)
    with pytest.raises(ValueError, match=r"got \(2, 3, 4\) float32 tensor"):
        check_array("mask", value, (2, 3, 5), np.float32, tensor=True)
    dims = {"T": 5}
    with pytest.raises(ValueError, match="with T=5"):
        check_array("depth", value, ("T", None, None), np.float32, dims, tensor=True)
    check_array("mask", torch.zeros((2, 2), dtype=torch.bool), (2, 2), np.bool_, tensor=True)
