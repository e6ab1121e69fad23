"""vda-random: the real VDA code with seeded random weights, always labelled a stand-in."""

from __future__ import annotations

import numpy as np
import pytest

from teachers import registry
from teachers.base import TrainerClip, WindowInput


@pytest.fixture(scope="module")
def teacher():
    return registry.build_depth("vda-random:seed=3,input_size=56", "cpu")


def test_it_is_a_stand_in_with_no_checkpoint(teacher):
    record = teacher.provenance()
    assert record["name"] == "vda-random" and record["stand_in"] is True
    assert "checkpoints" not in record and record["options"]["seed"] == 3
    assert record["class"] == "teachers.depth.vda.random_weights:RandomVideoDepthAnything"
    assert "checkpoint" not in teacher.options and "metric" not in teacher.options


def test_one_seed_one_network_another_seed_another(teacher, tmp_path):
    images = np.random.default_rng(0).integers(0, 255, (2, 56, 70, 3), np.uint8)
    window = WindowInput(images, [tmp_path / "a.jpg", tmp_path / "b.jpg"], [1, 2], tmp_path)
    first = teacher.predict(window, ("layer_2",))
    again = registry.build_depth("vda-random:seed=3,input_size=56", "cpu").predict(window, ("layer_2",))
    other = registry.build_depth("vda-random:seed=4,input_size=56", "cpu").predict(window, ("layer_2",))
    np.testing.assert_array_equal(first.depth, again.depth)
    assert not np.allclose(first.depth, other.depth)
    assert first.depth.shape == (2, 56, 70) and first.features["layer_2"].data.shape[:2] == (2, 96)


def test_the_random_state_of_the_caller_is_left_alone():
    import torch

    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    registry.build_depth("vda-random", "cpu")
    np.testing.assert_array_equal(torch.rand(3).numpy(), expected.numpy())


def test_trainer_clips_run(teacher, tmp_path):
    clip = TrainerClip(np.random.default_rng(1).random((4, 3, 42, 56), dtype=np.float32), [tmp_path / "x.jpg"] * 4,
                       [1, 3, 5, 7], tmp_path)
    prediction = teacher.predict_trainer_clip(clip, ("layer_4",))
    assert prediction.depth.shape == (4, 42, 56) and np.all(prediction.depth >= 0)
