"""The ``groundplane`` stand-in: its horizon and camera height fitted per sequence from the gt boxes
(people PERSON_HEIGHT tall on flat ground), explicit options bypassing the fit, the fallbacks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from teachers.base import SequenceInfo, WindowInput
from teachers.depth.groundplane import PERSON_HEIGHT, GroundPlaneDepth, fit_ground
from teachers.errors import ConfigError

WIDTH, HEIGHT = 1920, 1080


def ground_boxes(
    horizon: float, camera_height: float, n: int = 3000, seed: int = 0, sitting: float = 0.1, occluded: float = 0.2
) -> SequenceInfo:
    """People standing uniformly on the ground seen by a level pinhole camera (focal = image width),
    heights 1.7 +- 4%, boxes +- 1 px; a share ``sitting`` of them 50-75% of that height, a share
    ``occluded`` with visibility < 0.5 and heights wrong by -60%..+30%; boxes cut at the image
    border are flagged clipped (their heads, at the top, are cut)."""
    rng = np.random.default_rng(seed)
    f, v_h = float(WIDTH), horizon * HEIGHT
    near = f * camera_height / (HEIGHT - v_h)  # feet on the bottom row
    far = f * camera_height / (max(0.0, v_h) + 0.02 * HEIGHT - v_h)  # feet on the top row, or near the horizon
    z = np.sqrt(rng.uniform(near**2, far**2, n))  # uniform over the ground in view
    tall = PERSON_HEIGHT * rng.normal(1, 0.04, n)
    sit = rng.random(n) < sitting
    tall[sit] *= rng.uniform(0.5, 0.75, sit.sum())
    foot = v_h + f * camera_height / z + rng.normal(0, 1, n)
    h = f * tall / z + rng.normal(0, 1, n)
    visibility = rng.uniform(0.5, 1, n)
    occ = rng.random(n) < occluded
    visibility[occ] = rng.uniform(0, 0.5, occ.sum())
    h[occ] *= rng.uniform(0.4, 1.3, occ.sum())
    w = 0.4 * h
    x = rng.uniform(-0.5 * w, WIDTH - 0.5 * w)
    top = foot - h
    x0, y0, x1, y1 = np.clip(x, 0, WIDTH), np.clip(top, 0, HEIGHT), np.clip(x + w, 0, WIDTH), np.clip(foot, 0, HEIGHT)
    clipped = (x0 != x) | (y0 != top) | (x1 != x + w) | (y1 != foot)
    ok = (x1 > x0 + 1) & (y1 > y0 + 1)
    boxes = np.stack([x0, y0, x1 - x0, y1 - y0], 1)[ok].astype(np.float32)
    return SequenceInfo(Path("synthetic"), (WIDTH, HEIGHT), boxes, clipped[ok], visibility[ok].astype(np.float32))


def subset(info: SequenceInfo, keep: np.ndarray) -> SequenceInfo:
    return SequenceInfo(info.path, info.image_size, info.boxes[keep], info.clipped[keep], info.visibility[keep])


def line_boxes(foot: np.ndarray, h: np.ndarray, visibility: float = 1.0) -> SequenceInfo:
    """Unclipped boxes with the given foot rows and heights."""
    boxes = np.stack([np.full_like(foot, 100.0), foot - h, 0.4 * h, h], 1).astype(np.float32)
    return SequenceInfo(Path("s"), (WIDTH, HEIGHT), boxes, np.zeros(len(foot), bool), np.full(len(foot), visibility, np.float32))


def reference_map(width: int, height: int, horizon: float, camera_height: float, focal: float = 1.0, max_depth: float = 80.0):
    """The groundplane map as it was computed before the fit existed (fixed horizon, camera height)."""
    rows = np.arange(height, dtype=np.float64) + 0.5
    below = rows - horizon * height
    with np.errstate(divide="ignore"):
        depth = np.where(below > 0, focal * width * camera_height / below, np.inf)
    return np.repeat(np.minimum(depth, max_depth).astype(np.float32)[:, None], width, axis=1)


def saturated(teacher: GroundPlaneDepth, info: SequenceInfo) -> float:
    """Share of ``info``'s boxes whose mean depth over their pixel region is the clamp."""
    width, height = info.image_size
    depth = teacher.depth_map(width, height)
    x, y, w, h = info.boxes.T.astype(np.float64)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.ceil(x + w).astype(int).clip(0, width), np.ceil(y + h).astype(int).clip(0, height)
    means = [depth[b:t, a:c].mean() for a, b, c, t in zip(x0, y0, x1, y1)]
    clamp = np.float32(teacher.ground.clamp(teacher.config["focal"], width, height))
    return float(np.mean(np.asarray(means) == clamp))


# --- the fit ---


@pytest.mark.parametrize("horizon, camera_height", [(-0.3, 8.0), (-1.0, 15.0), (0.35, 2.5)])
def test_the_fit_recovers_the_camera_despite_outliers_and_clipped_boxes(horizon, camera_height):
    info = ground_boxes(horizon, camera_height)
    assert info.clipped.any()  # the case is there (30% of the boxes with the horizon above the image)
    ground = fit_ground(info)
    assert ground.source == "gt boxes" and ground.fallback is None
    assert ground.horizon == pytest.approx(horizon, abs=0.03)  # fraction of the image height
    assert ground.camera_height == pytest.approx(camera_height, rel=0.03)
    assert 1000 <= ground.inliers < ground.boxes < len(info)  # clipped and low-visibility left out, outliers trimmed


def test_a_high_camera_saturates_most_boxes_by_default_and_few_when_fitted():
    info = ground_boxes(-0.3, 8.0)
    default = GroundPlaneDepth(horizon=0.4, camera_height=1.6, max_depth=80)  # the defaults before the fit
    default.begin_sequence(info)
    fitted = GroundPlaneDepth()
    fitted.begin_sequence(info)
    assert saturated(default, info) > 0.8  # measured 0.86
    assert saturated(fitted, info) < 0.02  # measured 0.0
    assert fitted.ground.horizon == pytest.approx(-0.3, abs=0.015)


def test_clipped_boxes_are_left_out_of_the_fit():
    info = ground_boxes(-0.3, 8.0, seed=1)
    cut = info.boxes.copy()
    cut[info.clipped, 3] *= 0.2  # what a clipped box's height says is anything
    spoiled = SequenceInfo(info.path, info.image_size, cut, info.clipped, info.visibility)
    assert fit_ground(spoiled) == fit_ground(info) == fit_ground(subset(info, ~info.clipped))


def test_visible_boxes_are_preferred_when_enough_remain():
    foot = np.linspace(300, 1000, 40)
    good = line_boxes(foot, (foot - 200) * 0.5)  # horizon row 200, camera height 3.4
    bad = line_boxes(foot, (foot - 200) * 0.5 * np.linspace(0.3, 2.0, 40), visibility=0.2)
    both = SequenceInfo(
        Path("s"), (WIDTH, HEIGHT), np.concatenate([good.boxes, bad.boxes]),
        np.zeros(80, bool), np.concatenate([good.visibility, bad.visibility]),
    )
    assert fit_ground(both) == fit_ground(good)
    assert fit_ground(good).horizon == pytest.approx(200 / HEIGHT, abs=1e-5)
    assert fit_ground(good).camera_height == pytest.approx(PERSON_HEIGHT / 0.5, rel=1e-5)
    # fewer than 10 visible ones (or no visibility: MOT15's -1): every unclipped box is used
    few = subset(both, np.r_[np.arange(9), np.arange(40, 80)])
    assert fit_ground(few).boxes == 49
    no_visibility = SequenceInfo(good.path, good.image_size, good.boxes, good.clipped, np.full(40, -1, np.float32))
    assert fit_ground(no_visibility) == fit_ground(good)


def test_the_fit_is_deterministic_on_large_sequences():
    info = ground_boxes(-0.3, 8.0, n=6000, seed=4)  # more boxes than Theil-Sen's pairs are taken over
    assert fit_ground(info) == fit_ground(info)


# --- explicit options bypass the fit ---


@pytest.mark.parametrize("options", [
    {"horizon": 0.4, "camera_height": 1.6, "max_depth": 80.0},
    {"horizon": 0.5, "camera_height": 2.0, "focal": 1.5, "max_depth": 50.0},
    {"horizon": -0.3, "camera_height": 8.0, "max_depth": 80.0},
])
def test_explicit_options_give_exactly_the_fixed_model(options):
    teacher = GroundPlaneDepth(**options)
    teacher.begin_sequence(ground_boxes(0.2, 3.0))  # boxes that fit another camera
    expected = reference_map(64, 48, **options)
    np.testing.assert_array_equal(teacher.depth_map(64, 48), expected)
    window = WindowInput(np.zeros((2, 48, 64, 3), np.uint8), [Path("a.jpg"), Path("b.jpg")], [1, 2], Path("."))
    np.testing.assert_array_equal(teacher.predict(window).depth, np.stack([expected, expected]))
    assert teacher.provenance()["fitted"] == {
        "horizon": options["horizon"], "camera_height": options["camera_height"], "source": "options",
        "max_depth": options["max_depth"],
    }


def test_without_max_depth_the_clamp_sits_above_the_farthest_feet():
    info = ground_boxes(-0.3, 8.0)
    teacher = GroundPlaneDepth(horizon=-0.3, camera_height=8.0)  # the camera given, the clamp fitted
    teacher.begin_sequence(info)
    ground = teacher.ground
    height = info.image_size[1]
    foot = (info.boxes[:, 1] + info.boxes[:, 3])[~info.clipped]
    far = np.quantile(foot, 0.01, method="lower")
    assert ground.clamp_row * height == pytest.approx(-0.3 * height + (far + 0.3 * height) / 2, abs=1e-3)
    clamp = ground.clamp(1.0, *info.image_size)
    depth_far = 1.0 * info.image_size[0] * 8.0 / (far + 0.3 * height)
    assert clamp == pytest.approx(2 * depth_far, rel=1e-5)  # twice the ground depth under the farthest feet
    depth = teacher.depth_map(*info.image_size)[:, 0]
    assert depth.max() <= np.float32(clamp) and np.all(np.diff(depth) <= 0)  # nearer downwards, within the clamp
    low = GroundPlaneDepth(horizon=0.3, camera_height=8.0)  # a horizon in the image: rows above it get the clamp
    low.begin_sequence(info)
    column = low.depth_map(*info.image_size)[:, 0]
    assert column[0] == column.max() == np.float32(low.ground.clamp(1.0, *info.image_size))
    assert teacher.provenance()["fitted"]["max_depth"] == pytest.approx(clamp, abs=1e-3)


def test_one_given_option_is_kept_and_the_other_fitted():
    info = ground_boxes(-0.3, 8.0, seed=2)
    ground = fit_ground(info, horizon=-0.3)
    assert ground.horizon == -0.3 and ground.fitted == ("camera_height",)
    assert ground.camera_height == pytest.approx(8.0, rel=0.03)
    ground = fit_ground(info, camera_height=8.0)
    assert ground.camera_height == 8.0 and ground.fitted == ("horizon",)
    assert ground.horizon == pytest.approx(-0.3, abs=0.015)


def test_the_horizon_option_may_lie_above_the_image():
    assert GroundPlaneDepth(horizon=-0.3).config["horizon"] == -0.3
    assert GroundPlaneDepth(horizon="-10").config["horizon"] == -10.0
    for bad in (-10.5, 1.0):
        with pytest.raises(ConfigError, match=rf"option horizon={bad} must be in \[-10, 1\)"):
            GroundPlaneDepth(horizon=bad)


def test_the_listing_says_the_defaults_are_fitted():
    for key in ("horizon", "camera_height"):
        option = GroundPlaneDepth.options[key]
        assert option.default is None and "fitted per sequence from the gt boxes" in option.help
    assert GroundPlaneDepth().config == {"horizon": None, "camera_height": None, "focal": 1.0, "max_depth": None}
    assert "fitted per sequence above the farthest gt feet" in GroundPlaneDepth.options["max_depth"].help


# --- fallbacks, provenance ---


def test_without_a_sequence_record_the_old_defaults_stand():
    teacher = GroundPlaneDepth()
    np.testing.assert_array_equal(teacher.depth_map(40, 100), reference_map(40, 100, 0.4, 1.6))
    fitted = teacher.provenance()["fitted"]
    assert (fitted["horizon"], fitted["camera_height"], fitted["source"]) == (0.4, 1.6, "defaults")
    assert "no SequenceInfo" in fitted["fallback"]
    teacher.begin_sequence(ground_boxes(-0.3, 8.0))
    assert teacher.provenance()["fitted"]["source"] == "gt boxes"
    teacher.begin_sequence()  # the next sequence without a record: back to the defaults
    assert teacher.provenance()["fitted"]["source"] == "defaults"
    np.testing.assert_array_equal(teacher.depth_map(40, 100), reference_map(40, 100, 0.4, 1.6))


FOOT = np.linspace(500, 1000, 30)


@pytest.mark.parametrize("info, reason", [
    (line_boxes(FOOT[:9], (FOOT[:9] - 400) * 0.5), "9 usable gt boxes (not clipped at the image border), fewer than 10"),
    (line_boxes(FOOT, 800 - 0.5 * FOOT), "fitted slope -0.5 is not > 0"),
    (line_boxes(np.full(30, 700.0), np.linspace(50, 90, 30)), "foot rows do not spread"),
    # boxes reaching below the image (a record the pipeline would not make): the line meets 0 at row 1200
    (line_boxes(FOOT + 800, (FOOT - 400) * 0.5), "fitted horizon 1.111 of the image height is at or below the image's bottom"),
    (line_boxes(FOOT, (FOOT + 20_000) * 0.05), "fitted horizon -18.52 of the image height is above -10"),
    (SequenceInfo(Path("s"), (8, 6), np.zeros((0, 4), np.float32), np.zeros(0, bool), np.zeros(0, np.float32)),
     "0 usable gt boxes"),
])
def test_a_failed_fit_falls_back_and_says_why(info, reason):
    teacher = GroundPlaneDepth()
    teacher.begin_sequence(info)
    fitted = teacher.provenance()["fitted"]
    assert reason in fitted["fallback"]
    assert (fitted["horizon"], fitted["camera_height"], fitted["source"]) == (0.4, 1.6, "defaults")
    np.testing.assert_array_equal(teacher.depth_map(40, 100), reference_map(40, 100, 0.4, 1.6))


def test_all_clipped_boxes_fall_back():
    info = ground_boxes(-0.3, 8.0, n=50)
    clipped = SequenceInfo(info.path, info.image_size, info.boxes, np.ones(len(info), bool), info.visibility)
    assert "0 usable gt boxes" in fit_ground(clipped).fallback


def test_provenance_records_the_fitted_values_and_each_sequence_gets_its_own():
    teacher = GroundPlaneDepth()
    teacher.begin_sequence(ground_boxes(-0.3, 8.0))
    record = teacher.provenance()
    json.dumps(record)  # stored in the shard
    fitted = record["fitted"]
    assert fitted["source"] == "gt boxes" and fitted["fitted"] == ["horizon", "camera_height"]
    assert fitted["horizon"] == teacher.ground.horizon and fitted["camera_height"] == teacher.ground.camera_height
    assert fitted["boxes"] >= fitted["inliers"] > 0
    assert record["options"]["horizon"] is None
    first = teacher.depth_map(64, 48).copy()
    # the recorded values, given as options, reproduce the map at the frames' own size
    again = GroundPlaneDepth(horizon=fitted["horizon"], camera_height=fitted["camera_height"], max_depth=fitted["max_depth"])
    np.testing.assert_allclose(again.depth_map(*info_size(teacher)), teacher.depth_map(*info_size(teacher)), rtol=1e-6)
    teacher.begin_sequence(ground_boxes(0.35, 2.5))  # the next sequence: refitted, the map cache reset
    assert teacher.provenance()["fitted"]["horizon"] == pytest.approx(0.35, abs=0.03)
    assert not np.array_equal(teacher.depth_map(64, 48), first)


# --- real data ---


def info_size(teacher: GroundPlaneDepth) -> tuple[int, int]:
    return teacher.sequence.image_size


def test_mot17_mini_fit(mot17_mini):
    from labelgen.mot.sequence import Sequence

    info = Sequence.open(mot17_mini / "train" / "MOT17-02-FRCNN").teacher_info()
    assert len(info) == 88 and info.image_size == (1920, 1080)
    fitted, default = GroundPlaneDepth(), GroundPlaneDepth(horizon=0.4, camera_height=1.6, max_depth=80)
    fitted.begin_sequence(info)
    default.begin_sequence(info)
    ground = fitted.ground
    assert ground.source == "gt boxes" and ground.boxes == 43  # the unclipped boxes with visibility >= 0.5
    # An eye-level camera: the heads of standing people are near the horizon (camera height ~ theirs).
    assert 0.39 <= ground.horizon <= 0.44 and 1.5 <= ground.camera_height <= 1.9
    # Measured: 0 of 88 boxes at the clamp fitted, 3 of 88 with the hand-set defaults (80 is just above
    # the two farthest people, 42-43 px tall, whose own height puts them at 1920 * 1.7 / h = 76-78).
    assert saturated(fitted, info) == 0.0
    assert 0 < saturated(default, info) <= 0.05
