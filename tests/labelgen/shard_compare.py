"""Comparing two shards in tests: identical, or equal up to where the label paths round differently."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest


def shard_contents(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Every dataset of a shard by path, and its root attributes."""
    data: dict[str, np.ndarray] = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, obj: data.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
        attrs = {k: f.attrs[k] for k in f.attrs}
    return data, attrs


def assert_same_shard(a: Path, b: Path) -> None:
    """Every dataset identical, the normalisation constants equal to 1e-6, the same window fits."""
    data_a, attrs_a = shard_contents(a)
    data_b, attrs_b = shard_contents(b)
    assert sorted(data_a) == sorted(data_b)
    for name in data_a:
        np.testing.assert_array_equal(data_a[name], data_b[name], err_msg=name)
    assert attrs_a["depth_norm_low"] == pytest.approx(attrs_b["depth_norm_low"], abs=1e-6)
    assert attrs_a["depth_norm_high"] == pytest.approx(attrs_b["depth_norm_high"], abs=1e-6)
    for key in ("window_scale", "window_shift"):
        np.testing.assert_array_equal(attrs_a[key], attrs_b[key])


#: The columns computed from the depth on the image grid, which the two paths resize to float
#: rounding of each other: labels within 1e-5 relative; the histograms, masses in [0, 1] that
#: move with the quantiles over bins a tenth of the normalised depth range, within 1e-4.
LABEL_TOLERANCES = {"instances/depth": 1e-5, "instances/depth_median": 1e-5}


def assert_same_labels(host: Path, device: Path) -> None:
    """The device path's shard: the host's, the label columns equal to float rounding."""
    data_h, attrs_h = shard_contents(host)
    data_d, attrs_d = shard_contents(device)
    assert sorted(data_h) == sorted(data_d)
    for name in data_h:
        if name in LABEL_TOLERANCES:
            np.testing.assert_allclose(data_d[name], data_h[name], rtol=LABEL_TOLERANCES[name], atol=0, err_msg=name)
        elif name == "instances/depth_hist":
            np.testing.assert_allclose(data_d[name], data_h[name], rtol=0, atol=1e-4, err_msg=name)
        else:
            np.testing.assert_array_equal(data_d[name], data_h[name], err_msg=name)
    for key in ("depth_norm_low", "depth_norm_high"):
        assert attrs_d[key] == pytest.approx(attrs_h[key], rel=1e-6)
    for key in ("window_scale", "window_shift"):
        np.testing.assert_array_equal(attrs_d[key], attrs_h[key])
