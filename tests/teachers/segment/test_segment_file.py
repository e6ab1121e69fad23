"""The stand-in segmenter ``file`` (instance-map PNG, per-box NPZ, MOTS RLE) and the RLE codec."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from labelgen.errors import DataError
from teachers import registry
from teachers.segment import file as seg_file
from teachers.base import SegmentRequest
from teachers.segment.rle import RleError, decode_rle, encode_rle, string_to_counts
from teachers.segment.file import FileSegmenter, mots_line

W, H = 480, 270  # the parity test's frame size


# ------------------------------------------------------------------------------------------------
# helpers


def blobs(n: int, w: int = W, h: int = H, seed: int = 0) -> np.ndarray:
    """n overlapping elliptical masks (n, h, w) bool, each at least a few pixels."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[:h, :w]
    out = np.zeros((n, h, w), bool)
    for k in range(n):
        cx, cy = rng.uniform(0.1 * w, 0.9 * w), rng.uniform(0.1 * h, 0.9 * h)
        rx, ry = rng.uniform(0.03 * w, 0.15 * w), rng.uniform(0.05 * h, 0.3 * h)
        out[k] = ((x - cx) / rx) ** 2 + ((y - cy) / ry) ** 2 <= 1
    return out


def boxes_of(masks: np.ndarray) -> np.ndarray:
    """The tight xywh box of each mask."""
    rows = []
    for m in masks:
        ys, xs = np.nonzero(m)
        rows.append([xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1])
    return np.asarray(rows, np.float32)


def make_request(seq_dir, boxes, track_ids, size=(W, H), *, full_frame=False, source_size=None, image="img1/000001.jpg"):
    """A SegmentRequest over an image of ``size`` (w, h); ``boxes`` are in image pixels."""
    w, h = size
    boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
    if full_frame:
        regions = np.tile(np.array([0, 0, w, h], np.int32), (len(boxes), 1))
    else:
        regions = np.stack(
            [np.floor(boxes[:, 0]), np.floor(boxes[:, 1]), np.ceil(boxes[:, 0] + boxes[:, 2]), np.ceil(boxes[:, 1] + boxes[:, 3])], 1
        )
        regions = np.clip(regions, 0, [w, h, w, h]).astype(np.int32)
    return SegmentRequest(
        image=np.zeros((h, w, 3), np.uint8),
        boxes=boxes,
        regions=regions,
        track_ids=np.asarray(track_ids, np.int32),
        image_path=Path(image),
        sequence_dir=Path(seq_dir),
        source_size=source_size,
    )


def crop(full: np.ndarray, region) -> np.ndarray:
    x0, y0, x1, y1 = (int(v) for v in region)
    return full[y0:y1, x0:x1]


def write_png(seq_dir: Path, ids: np.ndarray, stem: str = "000001") -> Path:
    (seq_dir / "masks").mkdir(parents=True, exist_ok=True)
    path = seq_dir / "masks" / f"{stem}.png"
    assert cv2.imwrite(str(path), ids)
    return path


def write_npz(seq_dir: Path, masks, track_ids, stem: str = "000001", **extra) -> Path:
    (seq_dir / "masks").mkdir(parents=True, exist_ok=True)
    path = seq_dir / "masks" / f"{stem}.npz"
    np.savez_compressed(path, masks=masks, track_ids=track_ids, **extra)
    return path


def write_mots(seq_dir: Path, frames: dict[int, tuple[np.ndarray, list[int]]], name: str = "gt/mots.txt") -> Path:
    """frames: frame -> (masks (K, h, w), object ids)."""
    path = seq_dir / name
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [mots_line(f, oid, m) for f, (masks, ids) in sorted(frames.items()) for m, oid in zip(masks, ids)]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_format(fmt: str, seq_dir: Path, masks: np.ndarray, ids: list[int]) -> str:
    """Store masks (K, h, w) with track ids in ``fmt``; the spec to read them back."""
    if fmt == "png":
        ids_map = np.zeros(masks.shape[1:], np.uint16)
        for m, t in zip(masks, ids):  # later ids overwrite: PNG cannot hold overlaps
            ids_map[m] = t
        write_png(seq_dir, ids_map)
        return "file:format=png"
    if fmt == "npz":
        write_npz(seq_dir, masks, np.asarray(ids, np.int64))
        return "file:format=npz"
    write_mots(seq_dir, {1: (masks, ids)})
    return "file:format=mots"


# ------------------------------------------------------------------------------------------------
# the teacher


def test_file_segmenter_is_labelled_a_stand_in():
    cls, options = registry.resolve(registry.SEGMENTER, "file")
    assert cls.stand_in and cls.description.startswith("STAND-IN: masks from disk")
    assert options == {"dir": "masks", "format": "auto", "file": "gt/mots.txt", "mots_ids": "full"}
    assert registry.build_segmenter("file").provenance()["stand_in"] is True


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_png_instance_map(tmp_path, dtype):
    ids = np.zeros((H, W), dtype)
    ids[20:80, 30:90] = 7
    ids[60:120, 70:130] = 200
    write_png(tmp_path, ids)
    req = make_request(tmp_path, [[30, 20, 60, 60], [70, 60, 60, 60]], [7, 200])
    for spec in ("file", "file:format=png"):
        result = registry.build_segmenter(spec).segment(req)
        result.check_against(req)
        np.testing.assert_array_equal(result.masks[0], ids[20:80, 30:90] == 7)
        assert result.masks[1].all() and not result.fallback.any()


def test_npz_42_overlapping_boxes_keep_their_own_masks(tmp_path):
    masks = blobs(42)
    ids = list(range(101, 143))
    write_npz(tmp_path, masks, np.asarray(ids, np.int32))
    assert (masks.sum(0) > 1).any()  # they do overlap
    req = make_request(tmp_path, boxes_of(masks), ids)
    result = registry.build_segmenter("file:format=npz").segment(req)
    result.check_against(req)
    for i in range(42):
        np.testing.assert_array_equal(result.masks[i], crop(masks[i], req.regions[i]))


def test_npz_uint8_masks_and_box_order_independent_of_file_order(tmp_path):
    masks = blobs(3, seed=1)
    write_npz(tmp_path, masks[::-1].astype(np.uint8), np.array([3, 2, 1], np.int16))
    req = make_request(tmp_path, boxes_of(masks), [1, 2, 3])
    result = registry.build_segmenter("file").segment(req)  # auto picks the npz
    for i in range(3):
        np.testing.assert_array_equal(result.masks[i], crop(masks[i], req.regions[i]))


@pytest.mark.parametrize("fmt", ["npz", "mots"])
def test_full_frame_regions_give_full_frame_masks_with_their_overlap(tmp_path, fmt):
    masks = blobs(6, seed=2)
    ids = [1, 2, 3, 4, 5, 6]
    spec = write_format(fmt, tmp_path, masks, ids)
    req = make_request(tmp_path, boxes_of(masks), ids, full_frame=True)
    result = registry.build_segmenter(spec).segment(req)
    result.check_against(req)
    got = np.stack(result.masks)
    assert got.shape == (6, H, W)
    np.testing.assert_array_equal(got, masks)
    assert (got.sum(0) > 1).any()  # overlapping pixels belong to several masks


@pytest.mark.parametrize("fmt", ["png", "npz", "mots"])
def test_a_track_without_a_mask_gets_an_empty_mask(tmp_path, fmt):
    masks = blobs(2, seed=3)
    spec = write_format(fmt, tmp_path, masks, [5, 6])
    boxes = np.concatenate([boxes_of(masks), [[10, 10, 40, 30]]])
    req = make_request(tmp_path, boxes, [5, 6, 99])  # track 99 has no mask on disk
    result = registry.build_segmenter(spec).segment(req)
    result.check_against(req)
    assert result.masks[2].shape == (30, 40) and not result.masks[2].any()
    assert result.masks[0].any() and result.masks[1].any()
    assert not result.fallback.any()


@pytest.mark.parametrize("fmt", ["png", "npz", "mots"])
def test_source_size_masks_are_resized_nearest_to_the_image(tmp_path, fmt):
    masks = blobs(5, seed=4)  # on disk at 480x270
    ids = [11, 12, 13, 14, 15]
    spec = write_format(fmt, tmp_path, masks, ids)
    size = (960, 540)
    if fmt == "png":  # what the id map holds: the last id wins where masks overlap
        ids_map = np.zeros((H, W), np.uint16)
        for m, t in zip(masks, ids):
            ids_map[m] = t
        expect = [cv2.resize(ids_map, size, interpolation=cv2.INTER_NEAREST) == t for t in ids]
    else:
        expect = [cv2.resize(m.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool) for m in masks]
    boxes = boxes_of(masks) * 2
    for full_frame in (False, True):
        req = make_request(tmp_path, boxes, ids, size, full_frame=full_frame, source_size=(W, H))
        result = registry.build_segmenter(spec).segment(req)
        result.check_against(req)
        for i in range(5):
            np.testing.assert_array_equal(result.masks[i], crop(expect[i], req.regions[i]))


@pytest.mark.parametrize("fmt", ["png", "npz", "mots"])
def test_masks_of_the_wrong_size_are_a_data_error(tmp_path, fmt):
    masks = blobs(2, seed=5)
    spec = write_format(fmt, tmp_path, masks, [1, 2])
    teacher = registry.build_segmenter(spec)
    where = "gt/mots.txt:1" if fmt == "mots" else f"masks/000001.{fmt}"
    # no source_size: the masks must have the image's size
    req = make_request(tmp_path, [[0, 0, 10, 10]], [1], size=(960, 540))
    with pytest.raises(DataError, match=rf"{where}: .* is 480x270 \(width x height\), expected 960x540, the image size") as err:
        teacher.segment(req)
    assert err.value.path.name == Path(where.split(":")[0]).name
    # source_size: the masks must have that size
    req = make_request(tmp_path, [[0, 0, 10, 10]], [1], size=(960, 540), source_size=(1920, 1080))
    with pytest.raises(DataError, match=rf"{where}: .* is 480x270 .*expected 1920x1080, request.source_size"):
        teacher.segment(req)


# ------------------------------------------------------------------------------------------------
# npz problems


GOOD = blobs(2, w=20, h=10, seed=6)


@pytest.mark.parametrize(
    "arrays, message",
    [
        ({"masks": GOOD, "track_ids": np.array([4, 4])}, r"'track_ids': expected distinct ids .*got duplicates \[4\]"),
        ({"masks": GOOD[0], "track_ids": np.array([1])}, r"'masks': expected \(K, H, W\) bool or uint8, got bool \(10, 20\)"),
        ({"masks": GOOD.astype(np.float32), "track_ids": np.array([1, 2])}, r"expected \(K, H, W\) bool or uint8, got float32"),
        ({"masks": GOOD.astype(np.uint8) * 255, "track_ids": np.array([1, 2])}, r"'masks': expected only values 0 and 1, got also \[255\]"),
        ({"masks": GOOD, "track_ids": np.array([1.0, 2.0])}, r"'track_ids': expected \(K,\) integers, got float64 \(2,\)"),
        ({"masks": GOOD, "track_ids": np.array([[1, 2]])}, r"'track_ids': expected \(K,\) integers, got int64 \(1, 2\)"),
        ({"masks": GOOD, "track_ids": np.array([1, 2, 3])}, r"expected as many track_ids as masks, got 3 track_ids and 2 masks"),
        ({"masks": GOOD}, r"expected arrays 'masks' and 'track_ids', got \['masks'\]"),
        ({"mask": GOOD, "ids": np.array([1, 2])}, r"expected arrays 'masks' and 'track_ids', got \['ids', 'mask'\]"),
    ],
    ids=["duplicate-ids", "2d-masks", "float-masks", "values-255", "float-ids", "2d-ids", "k-mismatch", "no-ids", "wrong-names"],
)
def test_bad_npz_is_a_data_error_naming_the_file(tmp_path, arrays, message):
    (tmp_path / "masks").mkdir()
    path = tmp_path / "masks" / "000001.npz"
    np.savez(path, **arrays)
    req = make_request(tmp_path, [[0, 0, 5, 5]], [1], size=(20, 10))
    with pytest.raises(DataError, match=message) as err:
        registry.build_segmenter("file:format=npz").segment(req)
    assert err.value.path == path and str(err.value).startswith(f"{path}: ")


def test_unreadable_npz_is_a_data_error(tmp_path):
    (tmp_path / "masks").mkdir()
    path = tmp_path / "masks" / "000001.npz"
    req = make_request(tmp_path, [[0, 0, 5, 5]], [1], size=(20, 10))
    path.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(DataError, match="cannot read per-box masks npz") as err:
        registry.build_segmenter("file").segment(req)
    assert err.value.path == path
    with open(path, "wb") as handle:  # a plain .npy under an .npz name
        np.save(handle, GOOD)
    with pytest.raises(DataError, match=r"expected an npz archive \(np.savez\)"):
        registry.build_segmenter("file").segment(req)
    with pytest.raises(DataError, match=r"masks/000002.npz: missing per-box masks for 000002.jpg"):
        registry.build_segmenter("file:format=npz").segment(make_request(tmp_path, [[0, 0, 5, 5]], [1], (20, 10), image="img1/000002.jpg"))


# ------------------------------------------------------------------------------------------------
# auto


def test_auto_takes_the_png_then_the_npz_then_says_what_it_looked_for(tmp_path):
    masks = blobs(2, w=40, h=30, seed=7)
    ids_map = np.zeros((30, 40), np.uint8)
    ids_map[masks[0]] = 1
    write_png(tmp_path, ids_map, "000001")
    write_npz(tmp_path, np.stack([~masks[0], masks[1]]), np.array([1, 2]), "000001")  # ignored: the png wins
    write_npz(tmp_path, masks, np.array([1, 2]), "000002")
    teacher = registry.build_segmenter("file")
    full = dict(size=(40, 30), full_frame=True)
    got = teacher.segment(make_request(tmp_path, [[0, 0, 40, 30]] * 2, [1, 2], **full, image="img1/000001.jpg")).masks
    np.testing.assert_array_equal(got[0], masks[0])
    assert not got[1].any()  # the png has no track 2
    got = teacher.segment(make_request(tmp_path, [[0, 0, 40, 30]] * 2, [1, 2], **full, image="img1/000002.jpg")).masks
    np.testing.assert_array_equal(np.stack(got), masks)
    with pytest.raises(DataError, match=r"masks/000003.png: missing instance map for 000003.jpg \(format=auto looked for masks/000003.png, then masks/000003.npz\)"):
        teacher.segment(make_request(tmp_path, [[0, 0, 4, 4]], [1], **full, image="img1/000003.jpg"))
    with pytest.raises(DataError, match=r"masks/000002.png: missing instance map for 000002.jpg$"):
        registry.build_segmenter("file:format=png").segment(make_request(tmp_path, [[0, 0, 4, 4]], [1], **full, image="img1/000002.jpg"))


def test_dir_option(tmp_path):
    masks = blobs(1, w=40, h=30, seed=8)
    (tmp_path / "sam2").mkdir()
    np.savez(tmp_path / "sam2" / "000001.npz", masks=masks, track_ids=np.array([3]))
    req = make_request(tmp_path, [[0, 0, 40, 30]], [3], size=(40, 30), full_frame=True)
    np.testing.assert_array_equal(registry.build_segmenter("file:dir=sam2").segment(req).masks[0], masks[0])


# ------------------------------------------------------------------------------------------------
# MOTS


def test_mots_masks_by_frame_and_full_object_ids(tmp_path):
    m1, m2 = blobs(3, seed=9), blobs(2, seed=10)
    write_mots(tmp_path, {1: (m1, [2001, 2002, 1005]), 2: (m2, [2001, 1005])})
    teacher = registry.build_segmenter("file:format=mots")
    req = make_request(tmp_path, boxes_of(m1), [2001, 2002, 1005])
    result = teacher.segment(req)
    result.check_against(req)
    for i in range(3):
        np.testing.assert_array_equal(result.masks[i], crop(m1[i], req.regions[i]))
    req = make_request(tmp_path, boxes_of(m2), [1005, 2001], image="img1/000002.jpg")
    got = teacher.segment(req).masks
    np.testing.assert_array_equal(got[0], crop(m2[1], req.regions[0]))
    np.testing.assert_array_equal(got[1], crop(m2[0], req.regions[1]))
    # a frame with no line: every box empty
    req = make_request(tmp_path, [[0, 0, 8, 8]], [2001], image="img1/000003.jpg")
    assert not teacher.segment(req).masks[0].any()


def test_mots_instance_ids_and_kitti_numbering(tmp_path):
    masks = blobs(2, seed=11)
    write_mots(tmp_path, {0: (masks, [1003, 2004])}, name="instances_txt/0000.txt")
    spec = "file:format=mots,file=instances_txt/0000.txt,mots_ids=instance"
    req = make_request(tmp_path, [[0, 0, W, H]] * 2, [4, 3], full_frame=True, image="image_02/000000.png")
    got = registry.build_segmenter(spec).segment(req).masks
    np.testing.assert_array_equal(got[0], masks[1])
    np.testing.assert_array_equal(got[1], masks[0])
    # with full ids, 3 and 4 match nothing
    full = registry.build_segmenter("file:format=mots,file=instances_txt/0000.txt").segment(req).masks
    assert not any(m.any() for m in full)
    # an absolute path is used as it is
    absolute = registry.build_segmenter(f"file:format=mots,file={tmp_path / 'instances_txt' / '0000.txt'},mots_ids=instance")
    np.testing.assert_array_equal(absolute.segment(make_request(tmp_path / "elsewhere", [[0, 0, W, H]], [3], full_frame=True, image="image_02/000000.png")).masks[0], masks[0])


def test_mots_ignores_blank_lines_and_extra_white_space(tmp_path):
    mask = blobs(1, w=12, h=9, seed=12)[0]
    (tmp_path / "gt").mkdir()
    (tmp_path / "gt" / "mots.txt").write_text(f"\n  1   7\t0 9 12 {encode_rle(mask)}  \n\n")
    req = make_request(tmp_path, [[0, 0, 12, 9]], [7], size=(12, 9), full_frame=True)
    np.testing.assert_array_equal(registry.build_segmenter("file:format=mots").segment(req).masks[0], mask)


GOOD_RLE = encode_rle(np.eye(4, 5, dtype=bool))


@pytest.mark.parametrize(
    "line, message",
    [
        ("1 1 0 4 5", r"expected 6 fields 'frame object_id class_id img_height img_width rle', got 5"),
        (f"1 1 0 4 5 {GOOD_RLE} extra", r"expected 6 fields .*got 7"),
        (f"1 x 0 4 5 {GOOD_RLE}", r"object_id must be an integer, got 'x'"),
        (f"1.5 1 0 4 5 {GOOD_RLE}", r"frame must be an integer, got '1.5'"),
        (f"1 1 0 4 0 {GOOD_RLE}", r"img_height and img_width must be at least 1, got 4 and 0"),
        (f"1 1 0 4 5 {GOOD_RLE[:-1]}", r"bad rle for object 1: RLE decodes to \d+ pixels, expected h\*w = 4\*5 = 20"),
        ("1 1 0 4 5 ~~", r"bad rle for object 1: RLE character .~. at position 0 is outside '0'..'o'"),
        ("1 1 0 4 5 1i", r"bad rle for object 1: RLE counts end in the middle of a value"),
        (f"1 1 0 4 5 {GOOD_RLE}\n1 1 0 4 5 {GOOD_RLE}", r"duplicate object 1 in frame 1 \(first on line 2\)"),
    ],
    ids=["5-fields", "7-fields", "non-int-id", "non-int-frame", "zero-size", "length", "bad-char", "unterminated", "duplicate"],
)
def test_bad_mots_lines_are_data_errors_with_file_and_line(tmp_path, line, message):
    (tmp_path / "gt").mkdir()
    path = tmp_path / "gt" / "mots.txt"
    path.write_text(f"1 2 0 4 5 {GOOD_RLE}\n{line}\n")
    req = make_request(tmp_path, [[0, 0, 5, 4]], [1], size=(5, 4))
    bad_line = 3 if message.startswith("duplicate") else 2
    with pytest.raises(DataError, match=message) as err:
        registry.build_segmenter("file:format=mots").segment(req)
    assert err.value.path == path and err.value.line == bad_line
    assert str(err.value).startswith(f"{path}:{bad_line}: ")


def test_mots_instance_ids_that_collide_are_a_data_error(tmp_path):
    masks = blobs(2, w=5, h=4, seed=13)
    path = write_mots(tmp_path, {1: (masks, [1001, 2001])})
    req = make_request(tmp_path, [[0, 0, 5, 4]], [1], size=(5, 4))
    with pytest.raises(DataError, match=r"objects 1001 \(line 1\) and 2001 of frame 1 both match track id 1") as err:
        registry.build_segmenter("file:format=mots,mots_ids=instance").segment(req)
    assert err.value.path == path and err.value.line == 2


def test_mots_missing_file_and_unnumbered_images(tmp_path):
    req = make_request(tmp_path, [[0, 0, 5, 4]], [1], size=(5, 4))
    with pytest.raises(DataError, match=r"gt/mots.txt: missing MOTS annotation file"):
        registry.build_segmenter("file:format=mots").segment(req)
    write_mots(tmp_path, {1: (blobs(1, w=5, h=4), [1])})
    req = make_request(tmp_path, [[0, 0, 5, 4]], [1], size=(5, 4), image="img1/frame_a.jpg")
    with pytest.raises(DataError, match=r"format=mots needs numbered image names .*got frame_a.jpg"):
        registry.build_segmenter("file:format=mots").segment(req)


def test_mots_file_is_parsed_once_and_again_when_it_changes(tmp_path, monkeypatch):
    masks = blobs(2, w=30, h=20, seed=14)
    path = write_mots(tmp_path, {1: (masks, [1, 2]), 2: (masks, [1, 2])})
    calls = []
    real = seg_file.parse_mots
    monkeypatch.setattr(seg_file, "parse_mots", lambda p: calls.append(p) or real(p))
    teacher = registry.build_segmenter("file:format=mots")
    for frame in (1, 2, 1):
        req = make_request(tmp_path, [[0, 0, 30, 20]], [2], size=(30, 20), full_frame=True, image=f"img1/{frame:06d}.jpg")
        np.testing.assert_array_equal(teacher.segment(req).masks[0], masks[1])
    assert len(calls) == 1
    write_mots(tmp_path, {1: (masks, [2, 1])})  # swapped ids
    stamp = path.stat().st_mtime_ns + 5_000_000_000
    os.utime(path, ns=(stamp, stamp))
    req = make_request(tmp_path, [[0, 0, 30, 20]], [2], size=(30, 20), full_frame=True)
    np.testing.assert_array_equal(teacher.segment(req).masks[0], masks[0])
    assert len(calls) == 2


# ------------------------------------------------------------------------------------------------
# the RLE codec


def _irregular() -> np.ndarray:
    return np.array(
        [[0, 1, 1, 0, 0], [1, 1, 0, 0, 1], [0, 0, 0, 1, 1], [1, 0, 1, 1, 0], [0, 0, 0, 0, 1], [1, 1, 1, 0, 0]], bool
    )


def _long_runs() -> np.ndarray:
    m = np.zeros((40, 30), bool)
    m[5:35, 3:20] = True
    m[np.arange(30), np.arange(30)] = True
    m[0:2, 25:30] = True
    return m


def _big_counts() -> np.ndarray:
    m = np.zeros((300, 400), bool)
    m[:, 50:350] = True
    m[7, 360] = True
    m[299, 399] = True
    return m


def _row_starting_with_foreground() -> np.ndarray:
    m = np.zeros((1, 100), bool)
    m[0, :3] = True
    m[0, 70:] = True
    return m


# Reference strings produced by pycocotools 2.0.11 (pycocotools.mask.encode of each mask as a
# Fortran-ordered uint8 array, then ["counts"]), installed only to record them.
PYCOCOTOOLS_VECTORS = [
    ("empty", lambda: np.zeros((4, 5), bool), "d0"),
    ("full", lambda: np.ones((3, 7), bool), "0e0"),
    ("irregular", _irregular, "1110022OOOO01110NO0"),
    ("long_runs", _long_runs, "01X100000iNm0811O0000000000000000000000000000?SO?0000000WO18OG1:OE1<OC1>OA1`0O_O"),
    ("big_counts", _big_counts, "hd>`lg2om2aSXMhh80"),
    ("row_starting_with_foreground", _row_starting_with_foreground, "03S2k0"),
]


@pytest.mark.parametrize("name, build, counts", PYCOCOTOOLS_VECTORS, ids=[v[0] for v in PYCOCOTOOLS_VECTORS])
def test_rle_matches_pycocotools_vectors(name, build, counts):
    mask = build()
    decoded = decode_rle(counts, *mask.shape)
    assert decoded.dtype == np.bool_ and decoded.shape == mask.shape
    np.testing.assert_array_equal(decoded, mask)
    assert encode_rle(mask) == counts


def test_rle_counts_of_the_big_vector():
    # runs: 50 columns of background, 300 of foreground, then the two single pixels
    assert string_to_counts("hd>`lg2om2aSXMhh80").tolist() == [15000, 90000, 3007, 1, 11991, 1]


@pytest.mark.parametrize("shape", [(1, 1), (1, 37), (41, 1), (7, 9), (64, 65), (270, 480)])
def test_rle_round_trip_on_random_masks(shape):
    rng = np.random.default_rng(sum(shape))
    for density in (0.02, 0.5, 0.98):
        mask = rng.random(shape) < density
        np.testing.assert_array_equal(decode_rle(encode_rle(mask), *shape), mask)
    blob = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 3) > 0.5  # long runs
    np.testing.assert_array_equal(decode_rle(encode_rle(blob), *shape), blob)
    assert encode_rle(blob.astype(np.uint8)) == encode_rle(blob)


@pytest.mark.parametrize(
    "counts, message",
    [
        ("", "empty"),
        ("4 ", "outside '0'..'o'"),
        ("4p", "outside '0'..'o'"),
        ("Y", "end in the middle of a value"),
        ("O", "count 0 is negative"),
        ("3", "decodes to 3 pixels, expected h\\*w = 2\\*2 = 4"),
        ("é", "non-ASCII"),
    ],
)
def test_rle_decoder_rejects_bad_strings(counts, message):
    with pytest.raises(RleError, match=message):
        decode_rle(counts, 2, 2)


def test_file_segmenter_direct_construction_uses_defaults(tmp_path):
    ids = np.zeros((10, 10), np.uint8)
    ids[2:5, 2:5] = 1
    write_png(tmp_path, ids)
    req = make_request(tmp_path, [[2, 2, 3, 3]], [1], size=(10, 10))
    assert FileSegmenter().segment(req).masks[0].all()
