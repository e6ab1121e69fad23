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
    assert pred.depth[1, 0, 0] == pytest.approx(0.002)  # an explicit scale applies to .npy too
    with pytest.raises(DataError, match="depth/000003: missing depth map for 000003.jpg"):
        registry.build_depth("file").predict(window(tmp_path, n=3))


def test_file_depth_npy_metre_maps_are_not_divided(tmp_path):
    (tmp_path / "depth").mkdir()
    np.save(tmp_path / "depth" / "000001.npy", np.full((6, 8), 2.0, np.float32))
    np.save(tmp_path / "depth" / "000002.npy", np.full((6, 8), 7.25, np.float64))
    teacher = registry.build_depth("file")  # no scale: by data type
    pred = teacher.predict(window(tmp_path))
    assert pred.depth[0, 0, 0] == 2.0 and pred.depth[1, 0, 0] == 7.25  # was 0.002 and 0.00725
    record = teacher.provenance()
    assert record["options"]["scale"] is None and record["scale_applied"] == {"float": 1.0}


def test_file_depth_png_mm_maps_are_scaled(tmp_path):
    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "depth" / "000001.png"), np.full((6, 8), 2500, np.uint16))
    np.save(tmp_path / "depth" / "000002.npy", np.full((6, 8), 4000, np.uint16))  # 16-bit: millimetres too
    teacher = registry.build_depth("file")
    assert teacher.provenance()["scale_applied"] == {"uint16": 0.001, "float": 1.0}  # the rule, before any read
    pred = teacher.predict(window(tmp_path))
    assert pred.depth[0, 0, 0] == pytest.approx(2.5) and pred.depth[1, 0, 0] == pytest.approx(4.0)
    assert teacher.provenance()["scale_applied"] == {"uint16": 0.001}
    teacher.start_sequence()  # per sequence
    np.save(tmp_path / "depth" / "000001.npy", np.full((6, 8), 3.0, np.float32))  # .npy is read first
    teacher.predict(window(tmp_path, n=1))
    assert teacher.provenance()["scale_applied"] == {"float": 1.0}


def test_file_depth_scale_override(tmp_path):
    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "depth" / "000001.png"), np.full((6, 8), 2500, np.uint16))
    np.save(tmp_path / "depth" / "000002.npy", np.full((6, 8), 3.0, np.float32))
    teacher = registry.build_depth("file:scale=0.5,kind=pseudo")
    pred = teacher.predict(window(tmp_path))
    assert pred.kind is DepthKind.PSEUDO
    assert pred.depth[0, 0, 0] == 1250.0 and pred.depth[1, 0, 0] == 1.5
    record = teacher.provenance()
    assert record["options"]["scale"] == 0.5 and record["scale_applied"] == {"uint16": 0.5, "float": 0.5}
    assert registry.build_depth("file:scale=1").predict(window(tmp_path, n=1)).depth[0, 0, 0] == 2500.0


def test_file_depth_npy_of_an_unknown_unit_needs_a_scale(tmp_path):
    (tmp_path / "depth").mkdir()
    np.save(tmp_path / "depth" / "000001.npy", np.full((6, 8), 2500, np.int32))
    with pytest.raises(DataError, match=r"depth/000001.npy: depth map has dtype int32, .*file:scale=0.001"):
        registry.build_depth("file").predict(window(tmp_path, n=1))
    assert registry.build_depth("file:scale=0.001").predict(window(tmp_path, n=1)).depth[0, 0, 0] == pytest.approx(2.5)


def test_file_depth_aspect_mismatch_is_an_error(tmp_path):
    (tmp_path / "depth").mkdir()
    np.save(tmp_path / "depth" / "000001.npy", np.ones((50, 100), np.float32))  # 100x50 for 1920x1080 images
    with pytest.raises(DataError) as info:
        registry.build_depth("file").predict(window(tmp_path, n=1, h=1080, w=1920))
    message = str(info.value)
    assert message.startswith(str(tmp_path / "depth" / "000001.npy") + ": ")
    assert "depth map is 100x50 (aspect 2.000) but its image is 1920x1080 (aspect 1.778)" in message
    # the portrait map of a landscape image, as a 16-bit PNG
    (tmp_path / "depth" / "000001.npy").unlink()
    cv2.imwrite(str(tmp_path / "depth" / "000001.png"), np.ones((8, 6), np.uint16))
    with pytest.raises(DataError, match=r"000001.png: depth map is 6x8 .* must have the image's aspect ratio"):
        registry.build_depth("file").predict(window(tmp_path, n=1))


@pytest.mark.parametrize("map_hw", [(270, 480), (540, 960), (518, 924), (1080, 1920)])
def test_file_depth_same_aspect_other_resolution_is_allowed(tmp_path, map_hw):
    (tmp_path / "depth").mkdir()
    np.save(tmp_path / "depth" / "000001.npy", np.full(map_hw, 5.0, np.float32))
    pred = registry.build_depth("file").predict(window(tmp_path, n=1, h=1080, w=1920))
    assert pred.depth.shape == (1, *map_hw) and pred.depth[0, 0, 0] == 5.0  # resized to the image downstream


def test_file_depth_rejects_a_colour_png(tmp_path):
    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "depth" / "000001.png"), np.zeros((6, 8, 3), np.uint8))
    with pytest.raises(DataError, match="single-channel 16-bit"):
        registry.build_depth("file").predict(window(tmp_path, n=1))


def test_grabcut_does_not_depend_on_what_ran_before():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    image[20:50, 30:45] = 250
    req = request(image, [[28.5, 18.2, 19.0, 33.0]])
    segmenter = registry.build_segmenter("grabcut:iterations=1")
    first = segmenter.segment(req).masks[0]
    other = request(rng.integers(0, 255, (90, 90, 3), dtype=np.uint8), [[10, 10, 50, 60], [30, 5, 40, 80]])
    segmenter.segment(other)  # advances OpenCV's RNG, which GrabCut's k-means draws from
    np.testing.assert_array_equal(segmenter.segment(req).masks[0], first)


def test_grabcut_masks_do_not_depend_on_the_threads(demo_root):
    from labelgen.mot import Sequence

    seq = Sequence.open(demo_root / "train" / "DEMO-01")
    requests = []
    for index in range(3):
        frame = seq.frame_at(index)
        boxes = frame.boxes
        requests.append(SegmentRequest(
            frame.load_image(), boxes.xywh, boxes.regions(*seq.size), boxes.track_id, frame.image_path, seq.path,
        ))
    assert sum(len(r) for r in requests) >= 6
    one = registry.build_segmenter("grabcut:threads=1").segment_many(requests)
    for spec in ("grabcut:threads=2", "grabcut:threads=5"):
        many = registry.build_segmenter(spec).segment_many(requests)
        for a, b in zip(one, many):
            np.testing.assert_array_equal(a.fallback, b.fallback)
            for x, y in zip(a.masks, b.masks):
                np.testing.assert_array_equal(x, y)
    single = registry.build_segmenter("grabcut").segment(requests[1])
    for x, y in zip(single.masks, one[1].masks):
        np.testing.assert_array_equal(x, y)


def test_grabcut_thin_boxes_fall_back_instead_of_crashing():
    image = np.random.default_rng(1).integers(0, 255, (1200, 400, 3)).astype(np.uint8)
    req = request(image, [[100, 10, 3, 1000], [10, 10, 380, 4]])  # crops that a 16 px cap shrinks to nothing
    result = registry.build_segmenter("grabcut:max_side=16,margin=0").segment(req)
    assert result.fallback.all()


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


def test_file_depth_aspect_is_checked_against_the_frames_on_disk_in_trainer_clips(tmp_path):
    from teachers.base import TrainerClip

    (tmp_path / "depth").mkdir()
    (tmp_path / "seqinfo.ini").write_text(
        "[Sequence]\nname=S\nimDir=img1\nframeRate=30\nseqLength=1\nimWidth=160\nimHeight=90\nimExt=.jpg\n"
    )
    np.save(tmp_path / "depth" / "000001.npy", np.full((90, 160), 4.0, np.float32))
    # frames stretched to a trainer input of another aspect (as 480x2048 is for 1920x1080)
    clip = TrainerClip(np.zeros((1, 3, 28, 112), np.float32), [tmp_path / "img1" / "000001.jpg"], [1], tmp_path)
    teacher = registry.build_depth("file")
    pred = teacher.predict_trainer_clip(clip)
    assert pred.depth.shape == (1, 28, 112) and np.allclose(pred.depth, 4.0)
    np.save(tmp_path / "depth" / "000001.npy", np.full((90, 90), 4.0, np.float32))  # not the frames' aspect
    with pytest.raises(DataError, match="depth map is 90x90 .* but its image is 160x90"):
        teacher.predict_trainer_clip(clip)
    # and the per-window path is unaffected afterwards
    with pytest.raises(DataError, match="but its image is 8x6"):
        teacher.predict(window(tmp_path, n=1))


@pytest.mark.parametrize("threads", [1, 3])
def test_file_depth_reads_a_window_in_threads_into_one_array(tmp_path, threads):
    (tmp_path / "depth").mkdir()
    for i in range(1, 6):
        cv2.imwrite(str(tmp_path / "depth" / f"{i:06d}.png"), np.full((6, 8), 1000 * i, np.uint16))
    pred = registry.build_depth(f"file:threads={threads}").predict(window(tmp_path, n=5))
    assert pred.depth.dtype == np.float32 and pred.depth.flags.c_contiguous
    assert pred.depth[:, 0, 0].tolist() == pytest.approx([1.0, 2.0, 3.0, 4.0, 5.0])


def test_file_depth_error_in_a_reader_thread_names_the_file(tmp_path):
    (tmp_path / "depth").mkdir()
    for i in range(1, 5):
        cv2.imwrite(str(tmp_path / "depth" / f"{i:06d}.png"), np.full((6, 8), 1000, np.uint16))
    (tmp_path / "depth" / "000003.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match="000003.png: cannot decode depth PNG"):
        registry.build_depth("file").predict(window(tmp_path, n=4))
    cv2.imwrite(str(tmp_path / "depth" / "000003.png"), np.full((3, 4), 1000, np.uint16))  # half the size
    with pytest.raises(DataError, match=r"depth/000003: depth maps of one sequence differ in size: \(6, 8\)"):
        registry.build_depth("file").predict(window(tmp_path, n=4))
