"""The CPU stand-in teachers."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from labelgen.errors import ConfigError, DataError
from teachers import registry
from teachers.base import DepthKind, SegmentRequest, WindowInput


def request(image, boxes, depth=None, kind=None, ids=None, seq_dir=Path("."), image_path=Path("img1/000001.jpg")):
    boxes = np.asarray(boxes, np.float32)
    h, w = image.shape[:2]
    regions = np.stack([np.floor(boxes[:, 0]), np.floor(boxes[:, 1]), np.ceil(boxes[:, 0] + boxes[:, 2]), np.ceil(boxes[:, 1] + boxes[:, 3])], 1)
    regions = np.clip(regions, 0, [w, h, w, h]).astype(np.int32)
    ids = np.arange(1, len(boxes) + 1, dtype=np.int32) if ids is None else np.asarray(ids, np.int32)
    return SegmentRequest(image, boxes, regions, ids, image_path, seq_dir, depth, kind)


def test_box_and_ellipse_masks():
    req = request(np.zeros((20, 20, 3), np.uint8), [[2, 3, 8, 6]])
    box = registry.build_segmenter("box").segment(req)
    assert box.masks[0].shape == (6, 8) and box.masks[0].all()
    ell = registry.build_segmenter("ellipse").segment(req).masks[0]
    assert ell.shape == (6, 8)
    assert ell[3, 4] and not ell[0, 0] and not ell[-1, -1]  # centre in, corners out
    assert ell.sum() == pytest.approx(np.pi * 4 * 3, rel=0.15)


def test_grabcut_finds_a_clear_object_and_flags_collapse():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 60, (80, 80, 3)).astype(np.uint8)  # dark noisy background
    image[20:60, 30:50] = (230, 40, 40)  # a red object
    req = request(image, [[24, 14, 32, 52]])
    result = registry.build_segmenter("grabcut").segment(req)
    mask = result.masks[0]
    truth = np.zeros((80, 80), bool)
    truth[20:60, 30:50] = True
    truth = truth[14:66, 24:56]
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.8 and not result.fallback[0]
    strict = registry.build_segmenter("grabcut:min_fraction=0.99").segment(req)
    assert strict.fallback[0]  # collapsed by that standard: the ellipse is used
    np.testing.assert_array_equal(strict.masks[0], registry.build_segmenter("ellipse").segment(req).masks[0])


def test_occluder_removes_the_nearer_person_from_the_farther_box():
    depth = np.full((40, 40), 30.0, np.float32)  # far wall
    depth[5:35, 5:20] = 8.0  # far person
    depth[5:35, 14:28] = 4.0  # near person, overlapping the far one's box
    boxes = [[5, 5, 15, 30], [14, 5, 14, 30]]
    req = request(np.zeros((40, 40, 3), np.uint8), boxes, depth, DepthKind.METRIC)
    masks = registry.build_segmenter("occluder").segment(req).masks
    far, near = masks
    assert far[:, :9].all()  # its own visible columns 5..13
    assert not far[:, 9:].any()  # columns 14..19 belong to the near person
    assert near.all()


def test_occluder_needs_depth():
    req = request(np.zeros((10, 10, 3), np.uint8), [[1, 1, 4, 4]])
    with pytest.raises(ConfigError, match="needs the depth teacher's map"):
        registry.build_segmenter("occluder").segment(req)


def test_file_segmenter(tmp_path):
    ids = np.zeros((10, 10), np.uint16)
    ids[2:6, 2:6] = 7
    ids[4:8, 4:8] = 300
    (tmp_path / "masks").mkdir()
    cv2.imwrite(str(tmp_path / "masks" / "000001.png"), ids)
    req = request(np.zeros((10, 10, 3), np.uint8), [[2, 2, 4, 4], [4, 4, 4, 4]], ids=[7, 300], seq_dir=tmp_path)
    masks = registry.build_segmenter("file").segment(req).masks
    np.testing.assert_array_equal(masks[0], ids[2:6, 2:6] == 7)
    assert masks[1].all()
    with pytest.raises(DataError, match=r"masks/000002.png: missing instance map for 000002.jpg"):
        registry.build_segmenter("file").segment(request(req.image, [[1, 1, 2, 2]], seq_dir=tmp_path, image_path=Path("img1/000002.jpg")))


def window(tmp_path, n=2, h=6, w=8):
    images = np.zeros((n, h, w, 3), np.uint8)
    paths = [tmp_path / "img1" / f"{i + 1:06d}.jpg" for i in range(n)]
    return WindowInput(images, paths, list(range(1, n + 1)), tmp_path)


def test_file_depth_png_and_npy(tmp_path):
    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "depth" / "000001.png"), np.full((6, 8), 2500, np.uint16))
    np.save(tmp_path / "depth" / "000002.npy", np.full((6, 8), 2.0, np.float32))
    pred = registry.build_depth("file:scale=0.001").predict(window(tmp_path))
    assert pred.kind is DepthKind.METRIC and pred.depth.shape == (2, 6, 8)
    assert pred.depth[0, 0, 0] == pytest.approx(2.5)
    assert pred.depth[1, 0, 0] == pytest.approx(0.002)  # scale applies to .npy too
    with pytest.raises(DataError, match="depth/000003: missing depth map for 000003.jpg"):
        registry.build_depth("file").predict(window(tmp_path, n=3))


def test_file_depth_rejects_a_colour_png(tmp_path):
    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "depth" / "000001.png"), np.zeros((6, 8, 3), np.uint8))
    with pytest.raises(DataError, match="single-channel 16-bit"):
        registry.build_depth("file").predict(window(tmp_path, n=1))


def test_groundplane_geometry(tmp_path):
    teacher = registry.build_depth("groundplane:horizon=0.5,camera_height=2,focal=1,max_depth=50")
    pred = teacher.predict(window(tmp_path, n=1, h=100, w=40))
    column = pred.depth[0, :, 0]
    assert pred.kind is DepthKind.PSEUDO
    assert np.all(column[:50] == 50)  # at and above the horizon
    assert column[99] == pytest.approx(40 * 2 / 49.5)  # f * h / (v - horizon) at the last row centre
    below = column[column < 50]
    assert below.size == 48 and np.all(np.diff(below) < 0)  # nearer toward the bottom
    assert np.all(pred.depth[0] == column[:, None])
