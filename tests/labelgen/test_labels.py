"""Soft-label math on tiny hand-made frames."""

import numpy as np
import pytest

from labelgen.labels import (
    FLAG_CLIPPED,
    FLAG_EMPTY_MASK,
    FLAG_SEGMENTER_FALLBACK,
    HIST_BINS,
    QUANTILES,
    compute_labels,
    histograms,
    norm_constants,
    normalise,
    resize_depth_to_image,
)
from teachers.base import DepthKind, MaskSet


def full_masks(regions):
    return MaskSet.empty_flags([np.ones((y1 - y0, x1 - x0), bool) for x0, y0, x1, y1 in regions.tolist()])


def test_masked_mean_by_hand():
    depth = np.arange(36, dtype=np.float32).reshape(6, 6)
    regions = np.array([[1, 1, 4, 3]], np.int32)  # rows 1-2, columns 1-3
    mask = np.array([[True, False, True], [False, True, False]])
    labels = compute_labels(depth, DepthKind.METRIC, regions, MaskSet.empty_flags([mask]), np.array([False]))
    picked = [7, 9, 14]  # depth[1,1], depth[1,3], depth[2,2]
    assert labels.depth[0] == pytest.approx(np.mean(picked))
    assert labels.depth_median[0] == pytest.approx(9)
    assert labels.mask_pixels[0] == 3
    assert labels.flags[0] == 0
    assert labels.quantiles[0, 0] == 7 and labels.quantiles[0, -1] == 14


def test_overlap_goes_to_the_nearest_instance():
    depth = np.full((10, 10), 9.0, np.float32)
    depth[:, :5] = 2.0  # instance A (columns 0-4) is near, at 2 m
    depth[:, 5:] = 5.0  # instance B (columns 5-9) at 5 m
    # A's box spans columns 0-6, B's box columns 3-9: columns 3-6 are contested.
    regions = np.array([[0, 0, 7, 10], [3, 0, 10, 10]], np.int32)
    masks = full_masks(regions)
    labels = compute_labels(depth, DepthKind.METRIC, regions, masks, np.zeros(2, bool))
    # A is nearer (median 2 m): it keeps all its 70 pixels: 50 at 2 m and 20 at 5 m.
    assert labels.mask_pixels[0] == 70
    assert labels.depth[0] == pytest.approx((50 * 2 + 20 * 5) / 70)
    # B loses the contested columns 3-6 to A: left with columns 7-9, all at 5 m.
    assert labels.mask_pixels[1] == 30
    assert labels.depth[1] == pytest.approx(5.0)


def test_overlap_for_disparity_uses_larger_as_nearer():
    disparity = np.full((4, 8), 1.0, np.float32)
    disparity[:, 4:] = 3.0  # right instance is nearer (larger disparity)
    regions = np.array([[0, 0, 6, 4], [2, 0, 8, 4]], np.int32)
    labels = compute_labels(disparity, DepthKind.RELATIVE_DISPARITY, regions, full_masks(regions), np.zeros(2, bool))
    assert labels.mask_pixels[1] == 24  # the nearer one keeps everything
    assert labels.mask_pixels[0] == 8  # columns 0-1 only
    assert labels.depth[0] == pytest.approx(1.0)


def test_keep_overlaps_with_box_masks_is_the_plain_box_mean():
    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 10, (12, 12)).astype(np.float32)
    regions = np.array([[0, 0, 8, 8], [4, 4, 12, 12]], np.int32)
    labels = compute_labels(depth, DepthKind.METRIC, regions, full_masks(regions), np.zeros(2, bool), keep_overlaps=True)
    assert labels.depth[0] == pytest.approx(depth[0:8, 0:8].mean(), rel=1e-6)
    assert labels.depth[1] == pytest.approx(depth[4:12, 4:12].mean(), rel=1e-6)


def test_empty_mask_falls_back_to_box_median_and_flags():
    depth = np.array([[1, 2, 3], [4, 5, 6]], np.float32)
    regions = np.array([[0, 0, 3, 2]], np.int32)
    masks = MaskSet([np.zeros((2, 3), bool)], np.array([True]))
    labels = compute_labels(depth, DepthKind.METRIC, regions, masks, np.array([True]))
    assert labels.mask_pixels[0] == 0
    assert labels.depth[0] == pytest.approx(3.5)
    assert labels.flags[0] == FLAG_EMPTY_MASK | FLAG_SEGMENTER_FALLBACK | FLAG_CLIPPED


def test_metric_zero_is_missing_depth():
    depth = np.array([[0, 0, 4, 6]], np.float32)  # 0 = no sensor reading
    regions = np.array([[0, 0, 4, 1]], np.int32)
    labels = compute_labels(depth, DepthKind.METRIC, regions, full_masks(regions), np.array([False]))
    assert labels.depth[0] == pytest.approx(5.0)
    assert labels.mask_pixels[0] == 2


def test_no_valid_depth_gives_nan_and_zero_histogram():
    depth = np.zeros((3, 3), np.float32)
    regions = np.array([[0, 0, 3, 3]], np.int32)
    labels = compute_labels(depth, DepthKind.METRIC, regions, full_masks(regions), np.array([False]))
    assert np.isnan(labels.depth[0]) and labels.flags[0] & FLAG_EMPTY_MASK
    assert histograms(labels.quantiles, 0.0, 1.0, DepthKind.METRIC).sum() == 0


def test_histogram_matches_numpy_within_quantile_resolution():
    rng = np.random.default_rng(1)
    values = rng.uniform(2, 8, 5000).astype(np.float32)
    depth = values.reshape(50, 100)
    regions = np.array([[0, 0, 100, 50]], np.int32)
    labels = compute_labels(depth, DepthKind.METRIC, regions, full_masks(regions), np.array([False]))
    hist = histograms(labels.quantiles, 0.0, 10.0, DepthKind.METRIC)[0]
    expected = np.histogram(values, bins=HIST_BINS, range=(0, 10))[0] / values.size
    assert hist.sum() == pytest.approx(1.0)
    assert np.abs(hist - expected).max() <= 1.0 / (QUANTILES - 1) + 1e-6


def test_histogram_is_near_to_far_for_disparity():
    q = np.linspace(0.9, 1.0, QUANTILES, dtype=np.float32)[None]  # large disparity = near
    hist = histograms(q, 0.0, 1.0, DepthKind.RELATIVE_DISPARITY)[0]
    assert hist[0] == pytest.approx(1.0)
    hist_metric = histograms(q, 0.0, 1.0, DepthKind.METRIC)[0]
    assert hist_metric[-1] == pytest.approx(1.0)


def test_normalise_and_constants():
    samples = [np.linspace(0, 100, 101, dtype=np.float32)]
    low, high = norm_constants(samples)
    assert low == pytest.approx(2.0) and high == pytest.approx(98.0)
    out = normalise(np.array([2.0, 50.0, 200.0], np.float32), low, high, DepthKind.METRIC)
    np.testing.assert_allclose(out, [0.0, 0.5, 1.0])
    out = normalise(np.array([2.0, 98.0], np.float32), low, high, DepthKind.RELATIVE_DISPARITY)
    np.testing.assert_allclose(out, [1.0, 0.0])  # small disparity = far = 1


def test_resize_depth_to_image_grid():
    small = np.array([[1, 1], [3, 3]], np.float32)
    big = resize_depth_to_image(small, 4, 4)
    assert big.shape == (4, 4) and big.dtype == np.float32
    assert big[0, 0] == pytest.approx(1.0) and big[-1, -1] == pytest.approx(3.0)


def test_labels_record_checks_shapes():
    from labelgen.labels import InstanceLabels

    with pytest.raises(ValueError, match=r"expected \(N,\) float32, got \(2,\) float64"):
        InstanceLabels(np.zeros(2), np.zeros(2, np.float32), np.zeros(2, np.int32), np.zeros((2, QUANTILES), np.float32), np.zeros(2, np.uint8))


@pytest.mark.parametrize("size", [1, 2, 3, 64, 1001])
def test_sorted_statistics_equal_numpy(size):
    from labelgen.labels import median_of_sorted, quantiles_of_sorted

    values = np.random.default_rng(size).normal(5, 2, size).astype(np.float32)
    ascending = np.sort(values)
    assert median_of_sorted(ascending) == pytest.approx(float(np.median(values)), rel=1e-6)
    np.testing.assert_allclose(quantiles_of_sorted(ascending), np.quantile(values, np.linspace(0, 1, QUANTILES)), rtol=1e-6)


def test_constant_depth_normalises_to_the_middle() -> None:
    """A constant depth (one wall, a flat stand-in) gives a usable range, not NaN for every instance."""
    from labelgen.labels import histograms, norm_constants, normalise

    low, high = norm_constants([np.full(100, 7.0, np.float32)])
    assert low < 7.0 < high and high - low == pytest.approx(2 * 7e-3)
    assert normalise(np.array([7.0], np.float32), low, high, DepthKind.METRIC)[0] == pytest.approx(0.5)
    hist = histograms(np.full((1, QUANTILES), 7.0, np.float32), low, high, DepthKind.METRIC)
    assert hist.sum() == pytest.approx(1.0) and hist[0, 4:6].sum() == pytest.approx(1.0)


def _painted_by_hand(masks, regions, nearness, shape):
    """Overlap resolution written the plain way: a full-frame owner map, every instance painted."""
    owner = np.full(shape, -1)
    key = np.where(np.isfinite(nearness), nearness, -np.inf)
    for i in sorted(range(len(masks)), key=lambda i: (key[i], -i)):  # farthest first, first listed last
        x0, y0, x1, y1 = regions[i]
        owner[y0:y1, x0:x1][masks[i]] = i
    return [m & (owner[y0:y1, x0:x1] == i) for i, (m, (x0, y0, x1, y1)) in enumerate(zip(masks, regions.tolist()))]


@pytest.mark.parametrize("seed", range(30))
def test_overlap_resolution_equals_a_full_frame_painter(seed):
    from labelgen.labels import resolve_overlaps

    rng = np.random.default_rng(seed)
    h, w, n = 40, 60, int(rng.integers(2, 9))
    x0, y0 = rng.integers(0, w - 1, n), rng.integers(0, h - 1, n)
    regions = np.stack([x0, y0, x0 + rng.integers(0, 20, n), y0 + rng.integers(0, 20, n)], 1).clip(0, [w, h, w, h])
    regions = regions.astype(np.int32)
    masks = [rng.random((y1 - y0, x1 - x0)) < 0.7 for x0, y0, x1, y1 in regions.tolist()]
    nearness = rng.choice([1.0, 2.0, 3.0, np.nan], n)  # ties and unknowns too
    got = resolve_overlaps(masks, regions, nearness)
    for a, b in zip(got, _painted_by_hand(masks, regions, nearness, (h, w))):
        assert np.array_equal(a, b)


def test_instances_that_meet_no_other_keep_their_own_mask():
    from labelgen.labels import resolve_overlaps

    regions = np.array([[0, 0, 4, 4], [4, 0, 8, 4], [2, 2, 6, 6]], np.int32)  # 0 and 1 touch, 2 meets both
    masks = [np.ones((4, 4), bool) for _ in range(3)]
    lone = np.array([[0, 0, 2, 2], [5, 5, 7, 7]], np.int32)
    got = resolve_overlaps(masks[:2], lone, np.array([1.0, 2.0]))
    assert got[0] is masks[0] and got[1] is masks[1]
    got = resolve_overlaps(masks, regions, np.array([1.0, 2.0, 3.0]))
    assert not got[0][2:, 2:].any() and not got[1][2:, :2].any() and got[2].all()


def test_labels_of_instances_that_lost_pixels_use_only_the_pixels_they_kept():
    depth = np.zeros((4, 8), np.float32)
    depth[:, :4], depth[:, 4:] = 5.0, 2.0  # the right half is nearer
    regions = np.array([[0, 0, 6, 4], [4, 0, 8, 4]], np.int32)
    labels = compute_labels(depth, DepthKind.METRIC, regions, full_masks(regions), np.zeros(2, bool))
    assert labels.depth.tolist() == [5.0, 2.0] and labels.mask_pixels.tolist() == [16, 16]
    assert labels.quantiles[0].min() == 5.0 and labels.depth_median[0] == 5.0


def test_norm_sampler_keeps_every_frame_within_its_budget():
    from labelgen.labels import NormSampler

    sampler = NormSampler(budget=100)
    frames = [np.full(10, float(i), np.float32) for i in range(10)]
    for sample in frames:
        sampler.add(sample)
    assert sampler.every == 1 and sampler.constants() == norm_constants(frames)


def test_norm_sampler_thins_to_a_regular_subsample_and_stays_bounded():
    from labelgen.labels import NormSampler

    sampler = NormSampler(budget=100)
    for i in range(1000):
        sampler.add(np.full(10, float(i), np.float32))
        assert sum(s.size for s in sampler.samples) <= 100
    kept = [int(s[0]) for s in sampler.samples]
    assert sampler.every == 128 and kept == list(range(0, 1000, 128))  # every 128th frame, from the first
    low, high = sampler.constants()
    assert (low, high) == norm_constants([np.full(10, float(i), np.float32) for i in kept])
