"""labelgen.health: the one definition of degenerate labels, on arrays."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest

import labelgen.health as health
from labelgen.health import (
    DEFAULT_GATES, MAX_CONSTANT_TRACK_RATE, MAX_SATURATED_RATE, MIN_LABEL_SPREAD, MIN_TRACK_LABELS, LabelHealth,
    label_health, usable_labels,
)
from labelgen.labels import FLAG_CLIPPED, FLAG_EMPTY_MASK, FLAG_SEGMENTER_FALLBACK


def tracks(n_tracks: int, per_track: int) -> np.ndarray:
    return np.repeat(np.arange(1, n_tracks + 1), per_track)


def healthy(n_tracks: int = 10, per_track: int = 20, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """People at 3..15 m walking about: each track drifts a little each frame."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(3, 15, n_tracks)
    drift = rng.normal(0, 0.05, (n_tracks, per_track)).cumsum(axis=1)
    return (start[:, None] + drift).ravel(), tracks(n_tracks, per_track)


def health_of(depth, track, teacher=None, usable=None) -> LabelHealth:
    depth = np.asarray(depth, np.float64)
    return label_health(depth, np.isfinite(depth) if usable is None else usable, track, teacher)


def gates(h: LabelHealth) -> set[str]:
    return {metric for metric, _, _ in h.broken()}


def test_healthy_labels_break_nothing():
    depth, track = healthy()
    h = health_of(depth, track, (0.5, 60.0))
    assert h.problems() == [] and h.broken() == []
    p5, median, p95 = np.quantile(depth, [0.05, 0.5, 0.95])
    assert h.label_spread == pytest.approx((p95 - p5) / median)
    assert h.label_spread > 100 * MIN_LABEL_SPREAD
    assert h.saturated_rate == 0.0 and h.saturated_value is None  # no two labels share an extreme
    assert h.tracks_tested == 10 and h.constant_tracks == 0 and h.constant_track_rate == 0.0
    assert h.teacher_depth_range == pytest.approx(59.5) and h.no_depth_rate == 0.0
    assert not h.all_equal


def test_all_zero_teacher():
    depth = np.zeros(200)
    h = health_of(depth, tracks(10, 20), (0.0, 0.0))
    assert gates(h) == {"teacher_depth_range", "label_spread", "saturated_rate", "constant_track_rate"}
    assert h.teacher_depth_range == 0.0 and h.label_spread == 0.0 and h.saturated_rate == 1.0
    assert h.constant_track_rate == 1.0 and h.all_equal
    problems = h.problems()
    assert len(problems) == 1, problems  # the consequences (equal labels, constant tracks) are implied
    assert problems[0].startswith("all teacher depth is 0") and "checkpoint" in problems[0]


def test_constant_teacher_names_its_value():
    h = health_of(np.full(50, 7.25), tracks(5, 10), (7.25, 7.25))
    assert "teacher_depth_range" in gates(h)
    assert h.problems() == [h.problems()[0]] and "one constant value (7.25)" in h.problems()[0]


def test_constant_labels_without_teacher_range():
    """Shards of earlier builds lack teacher_depth_min/max: the labels alone say it."""
    h = health_of(np.full(60, 12.5), tracks(6, 10))
    assert h.teacher_depth_range is None
    assert gates(h) == {"label_spread", "saturated_rate", "constant_track_rate"}
    assert h.label_spread == 0.0 and h.saturated_value == 12.5
    assert h.problems() == ["labels do not vary (spread 0): all 60 usable labels equal 12.5: "
                            "check the depth teacher (a constant output)"]


def test_constant_labels_at_the_teachers_clamp_name_the_clamp():
    h = health_of(np.full(40, 80.0), tracks(4, 10), (9.5, 80.0))
    assert len(h.problems()) == 1 and "the teacher's largest depth (a clamp" in h.problems()[0]


def test_seventy_percent_at_a_clamp():
    depth, track = healthy(n_tracks=10, per_track=20, seed=1)
    clamp = 80.0
    depth = depth * 4  # 12..60 m
    rng = np.random.default_rng(2)
    at = rng.choice(depth.size, 140, replace=False)  # 70 %, spread over every track
    depth[at] = clamp
    h = health_of(depth, track, (depth.min(), clamp))
    assert h.saturated_rate == pytest.approx(0.70) and h.saturated_value == clamp and h.saturated_side == "largest"
    assert "saturated_rate" in gates(h)
    assert any(p.startswith("70% of labels equal the largest label value 80 (a clamp") for p in h.problems()), h.problems()
    # within the relative tolerance counts as the same value, just beyond it does not
    near = depth.copy()
    near[at[:10]] = clamp * (1 - 0.5 * health.SAME_RTOL)
    assert health_of(near, track).saturated_rate == pytest.approx(0.70)
    beyond = depth.copy()
    beyond[at[:100]] = clamp * (1 - 10 * health.SAME_RTOL)
    assert health_of(beyond, track).saturated_rate == pytest.approx(0.20)  # 40 of 200 left at the clamp
    # the threshold: just under half at the clamp is not degenerate
    under = depth.copy()
    under[at[:41]] = rng.uniform(12, 60, 41)
    h_under = health_of(under, track)
    assert h_under.saturated_rate == pytest.approx(99 / 200) and "saturated_rate" not in gates(h_under)


def test_saturation_at_the_smallest_value():
    depth, track = healthy(seed=3)
    depth[: int(0.6 * depth.size)] = 0.1  # a floor clamp
    h = health_of(depth, track)
    assert h.saturated_side == "smallest" and h.saturated_value == pytest.approx(0.1) and h.saturated_rate == pytest.approx(0.6)
    assert "smallest label value 0.1" in " ".join(h.problems())


def test_nearly_constant_labels_have_a_tiny_spread():
    rng = np.random.default_rng(4)
    depth = 0.5 + rng.normal(0, 1e-5, 300)  # a broken teacher: constant plus noise
    h = health_of(depth, tracks(30, 10), (0.49, 0.51))
    assert 0 < h.label_spread < MIN_LABEL_SPREAD and not h.all_equal
    assert gates(h) == {"label_spread"}
    assert h.problems()[0].startswith("labels barely vary (spread ")


def test_constant_tracks():
    depth, track = healthy(n_tracks=10, per_track=8, seed=5)
    frozen = track <= 7  # 7 of the 10 tracks keep their first label
    first = {t: depth[np.flatnonzero(track == t)[0]] for t in range(1, 11)}
    depth = np.where(frozen, [first[t] for t in track], depth)
    h = health_of(depth, track, (1.0, 20.0))
    assert h.tracks_tested == 10 and h.constant_tracks == 7 and h.constant_track_rate == pytest.approx(0.7)
    assert gates(h) == {"constant_track_rate"}
    assert h.problems() == [f"70% of tracks keep one constant label (7 of 10 with >= {MIN_TRACK_LABELS} usable labels): "
                            "a label that does not follow its track (frozen depth, a clamp, or one depth map reused)"]
    # a track shorter than MIN_TRACK_LABELS is not tested; unusable labels do not count
    short = np.concatenate([track, [99] * (MIN_TRACK_LABELS - 1)])
    h2 = health_of(np.concatenate([depth, [5.0] * (MIN_TRACK_LABELS - 1)]), short)
    assert h2.tracks_tested == 10
    usable = np.ones(depth.size, bool)
    usable[track == 8] = False
    h3 = health_of(depth, track, usable=usable)
    assert h3.tracks_tested == 9 and h3.constant_tracks == 7
    # at the threshold (half) it is not degenerate
    half = np.where(track <= 5, [first[t] for t in track], healthy(n_tracks=10, per_track=8, seed=5)[0])
    assert health_of(half, track).constant_track_rate == MAX_CONSTANT_TRACK_RATE
    assert "constant_track_rate" not in gates(health_of(half, track))


def test_no_usable_labels():
    depth = np.full(30, np.nan)
    h = health_of(depth, tracks(3, 10))
    assert h.usable == 0 and h.no_depth_rate == 1.0
    assert h.label_spread is None and h.saturated_rate is None and h.constant_track_rate is None
    assert gates(h) == {"no_depth_rate"}
    assert len(h.problems()) == 1 and h.problems()[0].startswith("none of the 30 labels is usable")
    # NaN teacher attributes (no finite teacher depth) are None
    assert health_of(depth, tracks(3, 10), (np.nan, np.nan)).teacher_depth_range is None


def test_one_instance_and_no_instance():
    one = health_of([4.2], [1], (1.0, 9.0))
    assert one.instances == one.usable == 1
    assert one.label_spread is None and one.saturated_rate is None and one.constant_track_rate is None
    assert one.problems() == [] and one.broken() == []
    none = health_of(np.zeros(0), np.zeros(0, int))
    assert none.instances == 0 and none.no_depth_rate is None and none.problems() == []
    two_equal = health_of([3.0, 3.0], [1, 2])
    assert two_equal.all_equal and two_equal.label_spread == 0.0  # MIN_LABELS = 2


def test_usable_labels_reads_flags():
    depth = np.array([1.0, np.nan, 0.0, 2.0, 3.0])
    flags = np.array([0, 0, FLAG_EMPTY_MASK, FLAG_SEGMENTER_FALLBACK | FLAG_CLIPPED, FLAG_EMPTY_MASK], np.uint8)
    assert usable_labels(depth, flags).tolist() == [True, False, True, True, True]
    assert usable_labels(depth, flags, empty_is_placeholder=True).tolist() == [True, False, False, True, False]
    norm = np.array([0.1, 0.2, np.nan, 0.3, 0.4])
    assert usable_labels(depth, flags, norm=norm).tolist() == [True, False, False, True, True]


def test_as_dict_is_json_and_gates_match_the_constants():
    depth, track = healthy()
    h = health_of(depth, track, (0.5, 60.0))
    data = json.loads(json.dumps(h.as_dict(), allow_nan=False))
    assert data["constant_track_rate"] == 0.0 and data["teacher_depth_range"] == pytest.approx(59.5)
    assert set(h.values()) == {g[0] for g in DEFAULT_GATES}
    assert ("saturated_rate", ">", MAX_SATURATED_RATE) in DEFAULT_GATES
    assert ("label_spread", "<", MIN_LABEL_SPREAD) in DEFAULT_GATES
    assert ("constant_track_rate", ">", MAX_CONSTANT_TRACK_RATE) in DEFAULT_GATES
    assert set(health.GATE_MEANING) == {g[0] for g in DEFAULT_GATES}
    with pytest.raises(ValueError, match="differ in length"):
        label_health(np.zeros(3), np.ones(2, bool), np.zeros(3))
    with pytest.raises(Exception):
        h.usable = 3  # frozen


def test_health_imports_no_h5py_torch_qa_or_pipeline():
    tree = ast.parse(Path(health.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
    assert not {m for m in imported if m.split(".")[0] in ("h5py", "torch")}, imported
    assert not {m for m in imported if m.startswith(("labelgen.qa", "labelgen.pipeline"))}, imported
