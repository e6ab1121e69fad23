"""The shards of the bundled samples are the ones this labelgen has always written (tests/data/golden/,
made by tests/labelgen/golden.py): both profiles, every dataset and attribute, bit for bit (the
network's float sums allowed their last bits: 1e-6 relative). A change that moves code keeps them;
one that changes labels on purpose regenerates them and says why."""

from __future__ import annotations

import numpy as np
import pytest

import golden

NAMES = ("mot17-default", "demo-default", "demo-deptr")
#: Written by the random-weight network (torch's float sums): their last bits may differ by machine.
NETWORK = ("data/trainer/native/features/", "data/trainer/native/aligned/", "data/trainer/native/targets/depth",
           "data/instances/depth", "data/instances/depth_median", "data/instances/depth_hist")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    return golden.label_samples(tmp_path_factory.mktemp("golden"))


@pytest.mark.parametrize("name", NAMES)
def test_the_sample_shards_are_unchanged(written, name):
    now = golden.contents(written[name])
    with np.load(golden.GOLDEN / f"{name}.npz") as reference:
        assert sorted(now) == sorted(reference.files)
        for key in reference.files:
            want, got = reference[key], now[key]
            assert got.dtype == want.dtype and got.shape == want.shape, key
            if name == "demo-deptr" and key.startswith(NETWORK) or key.startswith("root/depth_norm") or key.startswith("root/teacher_depth"):
                np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7, err_msg=key)
            else:
                np.testing.assert_array_equal(got, want, err_msg=key)
