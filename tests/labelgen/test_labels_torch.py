"""compute_labels_torch (torch, any device; here CPU tensors) against compute_labels (numpy)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from labelgen.labels import FLAG_EMPTY_MASK, QUANTILES, compute_labels, norm_sample, resize_depth_to_image  # noqa: E402
from labelgen.labels_torch import PaddedMasks, compute_labels_torch, norm_sample_torch, resize_depth_torch  # noqa: E402
from teachers.base import DepthKind, MaskSet  # noqa: E402

RTOL = 1e-5
KINDS = list(DepthKind)


def assert_same_labels(got, want) -> float:
    """Equal counts and flags, float fields within RTOL (relative, elementwise; NaN where NaN); the
    largest relative difference seen."""
    np.testing.assert_array_equal(got.mask_pixels, want.mask_pixels)
    np.testing.assert_array_equal(got.flags, want.flags)
    worst = 0.0
    for name in ("depth", "depth_median", "quantiles"):
        a, b = getattr(got, name), getattr(want, name)
        assert a.shape == b.shape and a.dtype == b.dtype == np.float32, name
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
        ok = ~np.isnan(b)
        np.testing.assert_allclose(a[ok], b[ok], rtol=RTOL, atol=0, err_msg=name)
        if ok.any():
            scale = np.maximum(np.abs(b[ok]), np.finfo(np.float32).tiny)
            worst = max(worst, float(np.max(np.abs(a[ok] - b[ok]) / scale)))
    return worst


def random_frame(rng: np.random.Generator, kind: DepthKind, n: int, height: int = 90, width: int = 140):
    """Depth with NaN, inf and (metric) zeros; n boxes, some at the image edges, some overlapping,
    some empty (all-False masks), some of zero area; random masks."""
    depth = rng.uniform(0.5, 30.0, (height, width)).astype(np.float32)
    if kind is DepthKind.RELATIVE_DISPARITY:
        depth = (1.0 / depth).astype(np.float32)
    depth[rng.random((height, width)) < 0.03] = np.nan
    depth[rng.random((height, width)) < 0.01] = np.inf
    depth[rng.random((height, width)) < 0.05] = 0.0  # invalid for metric depth only
    depth[:5, :7] = 0.0
    regions = []
    for i in range(n):
        w, h = int(rng.integers(1, width // 2)), int(rng.integers(1, height // 2))
        x0, y0 = int(rng.integers(0, width - w + 1)), int(rng.integers(0, height - h + 1))
        if i % 5 == 1:
            x0 = 0  # left edge
        if i % 5 == 2:
            x0, y0 = width - w, height - h  # bottom-right corner
        if i % 7 == 3:
            h = 0  # zero area
        regions.append((x0, y0, x0 + w, y0 + h))
    if n > 1:
        regions[1] = (0, 0, 7, 5)  # a box where every pixel is 0 (invalid metric depth)
    regions = np.array(regions, np.int32).reshape(-1, 4)
    masks = []
    for i, (x0, y0, x1, y1) in enumerate(regions.tolist()):
        m = rng.random((y1 - y0, x1 - x0)) < rng.uniform(0.2, 0.95)
        if i % 4 == 2:
            m[:] = False  # empty mask: the box median
        masks.append(m)
    fallback = rng.random(n) < 0.2
    clipped = rng.random(n) < 0.3
    return depth, regions, MaskSet(masks, fallback), clipped


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("keep_overlaps", [False, True])
def test_random_frames_match_numpy(kind: DepthKind, keep_overlaps: bool) -> None:
    rng = np.random.default_rng(KINDS.index(kind) * 2 + keep_overlaps)
    for n in (0, 1, 2, 5, 13, 40):
        depth, regions, masks, clipped = random_frame(rng, kind, n)
        want = compute_labels(depth, kind, regions, masks, clipped, keep_overlaps)
        got = compute_labels_torch(depth, kind, regions, masks, clipped, keep_overlaps)
        assert_same_labels(got, want)
        if n > 4:
            assert (want.flags & FLAG_EMPTY_MASK).any()  # the frame has empty masks
            assert np.isnan(want.depth[1]) == (kind is DepthKind.METRIC)  # the all-zero box


def test_ties_keep_the_instance_listed_first() -> None:
    depth = np.full((20, 30), 4.0, np.float32)  # every median equal
    regions = np.array([[0, 0, 20, 20], [5, 0, 25, 20], [10, 0, 30, 20], [10, 0, 30, 20]], np.int32)
    masks = MaskSet.empty_flags([np.ones((20, 20), bool) for _ in range(4)])
    for kind in KINDS:
        want = compute_labels(depth, kind, regions, masks, np.zeros(4, bool))
        got = compute_labels_torch(depth, kind, regions, masks, np.zeros(4, bool))
        assert_same_labels(got, want)
        assert list(got.mask_pixels) == [400, 100, 100, 0]


def test_nearest_instance_wins_on_known_frame() -> None:
    depth = np.full((10, 10), 9.0, np.float32)
    depth[:, :5], depth[:, 5:] = 2.0, 5.0
    regions = np.array([[0, 0, 7, 10], [3, 0, 10, 10]], np.int32)
    masks = MaskSet.empty_flags([np.ones((10, 7), bool), np.ones((10, 7), bool)])
    got = compute_labels_torch(depth, DepthKind.METRIC, regions, masks, np.zeros(2, bool))
    assert list(got.mask_pixels) == [70, 30]
    assert got.depth[0] == pytest.approx((50 * 2 + 20 * 5) / 70) and got.depth[1] == 5.0


def test_mask_forms_agree(tmp_path: Path) -> None:
    """Host masks, mask tensors and one padded tensor give the same labels; so does a depth tensor."""
    rng = np.random.default_rng(7)
    depth, regions, masks, clipped = random_frame(rng, DepthKind.METRIC, 12)
    want = compute_labels(depth, DepthKind.METRIC, regions, masks, clipped)
    tensors = MaskSet([torch.from_numpy(m) for m in masks.masks], masks.fallback)
    hp = max(m.shape[0] for m in masks.masks)
    wp = max(m.shape[1] for m in masks.masks)
    padded = torch.ones((len(masks.masks), hp, wp), dtype=torch.bool)  # padding True: must be ignored
    for i, m in enumerate(masks.masks):
        padded[i, : m.shape[0], : m.shape[1]] = torch.from_numpy(m)
    for form in (tensors, PaddedMasks(padded, masks.fallback)):
        assert_same_labels(compute_labels_torch(torch.from_numpy(depth), DepthKind.METRIC, regions, form, clipped), want)
    with pytest.raises(ValueError, match="masks\\[0\\]"):
        bad = MaskSet([np.ones((1, 1), bool)] + masks.masks[1:], masks.fallback)
        compute_labels_torch(depth, DepthKind.METRIC, regions, bad, clipped)


def test_regions_outside_the_image_are_refused() -> None:
    depth = np.ones((10, 10), np.float32)
    with pytest.raises(ValueError, match="regions"):
        compute_labels_torch(depth, DepthKind.METRIC, np.array([[0, 0, 11, 5]], np.int32),
                             MaskSet.empty_flags([np.ones((5, 11), bool)]), np.zeros(1, bool))


def test_demo_frames_match_numpy(demo_root: Path) -> None:
    """The synthetic demo sequence: exact metric depth, the true instance masks cut to the gt
    regions (people occluding each other), every frame."""
    from labelgen.mot import Sequence

    seq = Sequence.open(demo_root / "train" / "DEMO-01")
    width, height = seq.size
    worst = 0.0
    for frame in seq.frames():
        stem = frame.image_path.stem
        depth = cv2.imread(str(seq.path / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000
        ids = cv2.imread(str(seq.path / "masks" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        boxes = frame.boxes
        regions = boxes.regions(width, height)
        crops = [ids[y0:y1, x0:x1] == t for (x0, y0, x1, y1), t in zip(regions.tolist(), boxes.track_id)]
        # a box mask as well (overlapping boxes, contested pixels) and the true masks
        for masks in (MaskSet.empty_flags(crops), MaskSet.empty_flags([np.ones_like(c) for c in crops])):
            for keep in (False, True):
                want = compute_labels(depth, DepthKind.METRIC, regions, masks, boxes.clipped, keep)
                got = compute_labels_torch(depth, DepthKind.METRIC, regions, masks, boxes.clipped, keep)
                worst = max(worst, assert_same_labels(got, want))
    assert worst <= RTOL


def test_resize_and_norm_sample_match_numpy() -> None:
    rng = np.random.default_rng(3)
    for (h, w), (height, width) in [((37, 66), (1080, 1920)), ((518, 924), (1080, 1920)), ((300, 200), (90, 160)),
                                    ((50, 50), (50, 50)), ((1, 8), (4, 16))]:
        small = rng.uniform(0.1, 50, (h, w)).astype(np.float32)
        want = resize_depth_to_image(small, width, height)
        got = resize_depth_torch(torch.from_numpy(small), width, height).numpy()
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=0)
        small[rng.random((h, w)) < 0.1] = 0
        for kind in KINDS:
            np.testing.assert_array_equal(norm_sample_torch(torch.from_numpy(small), kind), norm_sample(small, kind))


def test_quantile_rows_have_the_label_pixels() -> None:
    depth = np.arange(100, dtype=np.float32).reshape(10, 10)
    regions = np.array([[0, 0, 10, 10]], np.int32)
    got = compute_labels_torch(depth, DepthKind.PSEUDO, regions, MaskSet.empty_flags([depth < 33]), np.zeros(1, bool))
    np.testing.assert_allclose(got.quantiles[0], np.quantile(np.arange(33), np.linspace(0, 1, QUANTILES)), rtol=1e-6)


def test_labels_disagreement_names_what_differs() -> None:
    from dataclasses import replace

    from labelgen.labels_torch import labels_disagreement

    depth = np.arange(100, dtype=np.float32).reshape(10, 10)
    regions = np.array([[0, 0, 10, 10], [0, 0, 4, 4]], np.int32)
    masks = MaskSet.empty_flags([depth < 33, np.zeros((4, 4), bool)])  # the second mask is empty: NaN-free, flagged
    want = compute_labels(depth, DepthKind.PSEUDO, regions, masks, np.zeros(2, bool))
    assert labels_disagreement(compute_labels_torch(depth, DepthKind.PSEUDO, regions, masks, np.zeros(2, bool)), want) is None
    nan = replace(want, depth=np.array([np.nan, want.depth[1]], np.float32))
    assert labels_disagreement(nan, nan) is None  # NaN where the other is NaN agrees
    assert labels_disagreement(nan, want).startswith("depth: up to")
    close = replace(want, quantiles=want.quantiles * np.float32(1 + 1e-7))
    assert labels_disagreement(close, want) is None
    flags = replace(want, flags=want.flags ^ np.uint8(4))
    assert labels_disagreement(flags, want) == f"flags of instance 0: {flags.flags[0]} (host {want.flags[0]})"
    fewer = compute_labels(depth, DepthKind.PSEUDO, regions[:1], MaskSet.empty_flags(masks.masks[:1]), np.zeros(1, bool))
    assert labels_disagreement(fewer, want) == "1 instances, host 2"
