"""Image decoding: RGB order, and corrupt / truncated / wrongly sized files named in the error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labelgen.errors import DataError
from labelgen.mot import Sequence, load_rgb
from labelgen.mot.images import image_file_size


def test_decodes_to_rgb_uint8(tmp_path, write_jpeg):
    path = write_jpeg(tmp_path / "a.png", 64, 48, rgb=(255, 10, 0))  # PNG: lossless, exact colours
    image = load_rgb(path)
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8
    assert image[0, 0].tolist() == [255, 10, 0]  # RGB, not OpenCV's BGR


def test_jpeg_colour_survives_roughly(tmp_path, write_jpeg):
    image = load_rgb(write_jpeg(tmp_path / "a.jpg", 64, 48, rgb=(200, 40, 90)), (64, 48))
    assert image.shape == (48, 64, 3)
    np.testing.assert_allclose(image.reshape(-1, 3).mean(0), [200, 40, 90], atol=4)


def test_image_file_size(tmp_path, write_jpeg):
    assert image_file_size(write_jpeg(tmp_path / "a.jpg", 50, 30)) == (50, 30)


def test_missing_file(tmp_path):
    path = tmp_path / "000001.jpg"
    with pytest.raises(DataError) as err:
        load_rgb(path)
    assert err.value.path == path
    assert str(err.value).startswith(f"{path}: cannot read image:")


def test_garbage_bytes_jpeg(tmp_path):
    path = tmp_path / "000001.jpg"
    path.write_bytes(b"this is not a jpeg at all" * 40)
    with pytest.raises(DataError) as err:
        load_rgb(path)
    assert str(err.value) == f"{path}: corrupt JPEG: no start-of-image marker"


def test_empty_jpeg(tmp_path):
    path = tmp_path / "000001.jpg"
    path.write_bytes(b"")
    with pytest.raises(DataError, match="corrupt JPEG") as err:
        load_rgb(path)
    assert err.value.path == path


def test_garbage_with_jpeg_markers_fails_to_decode(tmp_path):
    path = tmp_path / "000001.jpg"
    path.write_bytes(b"\xff\xd8" + bytes(range(256)) * 8 + b"\xff\xd9")
    with pytest.raises(DataError) as err:
        load_rgb(path)
    assert str(err.value).startswith(f"{path}: corrupt JPEG: cannot read its header (")


def test_garbage_with_jpeg_markers_fails_in_opencv_too(tmp_path, monkeypatch):
    import labelgen.mot.images as images

    monkeypatch.setattr(images, "simplejpeg", None)  # OpenCV decodes every format then
    path = tmp_path / "000001.jpg"
    path.write_bytes(b"\xff\xd8" + bytes(range(256)) * 8 + b"\xff\xd9")
    with pytest.raises(DataError) as err:
        load_rgb(path)
    assert str(err.value) == f"{path}: cannot decode image (corrupt or unsupported format)"


def test_corrupt_png(tmp_path):
    path = tmp_path / "000001.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 100)
    with pytest.raises(DataError) as err:
        load_rgb(path)
    assert str(err.value) == f"{path}: cannot decode image (corrupt or unsupported format)"


@pytest.mark.parametrize("keep", [0.3, 0.6, 0.95])
def test_truncated_jpeg(tmp_path, write_jpeg, keep):
    # OpenCV would decode these to a grey-filled image with only a stderr warning.
    good = write_jpeg(tmp_path / "good.jpg", 64, 48, rgb=(10, 200, 30)).read_bytes()
    path = tmp_path / "000001.jpg"
    path.write_bytes(good[: int(len(good) * keep)])
    with pytest.raises(DataError) as err:
        load_rgb(path)
    assert str(err.value) == f"{path}: truncated JPEG: no end-of-image marker"


def test_uppercase_jpeg_suffix_is_checked_too(tmp_path, write_jpeg):
    good = write_jpeg(tmp_path / "good.jpg", 64, 48).read_bytes()
    path = tmp_path / "000001.JPEG"
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(DataError, match="truncated JPEG"):
        load_rgb(path)


def test_size_different_from_seqinfo_names_file_and_both_sizes(tmp_path, write_jpeg):
    path = write_jpeg(tmp_path / "000001.jpg", 32, 24)
    with pytest.raises(DataError) as err:
        load_rgb(path, (64, 48))
    assert err.value.path == path
    assert str(err.value) == f"{path}: image is 32x24 but seqinfo.ini says 64x48"


def test_transposed_size_is_a_mismatch(tmp_path, write_jpeg):
    path = write_jpeg(tmp_path / "000001.jpg", 48, 64)
    with pytest.raises(DataError, match="image is 48x64 but seqinfo.ini says 64x48"):
        load_rgb(path, (64, 48))


# ------------------------------------------------------------- through a sequence's frames


def test_corrupt_frame_image_is_named_when_loaded(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 3, gt_rows=[(2, 1, 0, 0, 5, 5, 1, 1, 1)])
    bad = seq_dir / "img1" / "000002.jpg"
    bad.write_bytes(b"\x00garbage" * 100)
    seq = Sequence.open(seq_dir)  # opening decodes nothing, so it still works
    frames = list(seq.frames())
    assert frames[0].load_image().shape == (48, 64, 3)
    with pytest.raises(DataError) as err:
        frames[1].load_image()
    assert err.value.path == bad
    assert str(err.value) == f"{bad}: corrupt JPEG: no start-of-image marker"
    assert frames[2].load_image().shape == (48, 64, 3)


def test_truncated_frame_image_is_named_when_loaded(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2)
    bad = seq_dir / "img1" / "000001.jpg"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    frame = Sequence.open(seq_dir).frame_at(0)
    with pytest.raises(DataError) as err:
        frame.load_image()
    assert str(err.value) == f"{bad}: truncated JPEG: no end-of-image marker"


def test_frame_image_size_mismatch_names_file_and_both_sizes(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, width=64, height=48, image_size=(40, 30))
    frame = Sequence.open(seq_dir).frame_at(1)
    with pytest.raises(DataError) as err:
        frame.load_image()
    path = seq_dir / "img1" / "000002.jpg"
    assert str(err.value) == f"{path}: image is 40x30 but seqinfo.ini says 64x48"


def test_each_frame_loads_its_own_image(tmp_path, make_sequence, colour_of):
    seq = Sequence.open(make_sequence(tmp_path, "S", 4))
    for i, frame in enumerate(seq.frames()):
        image = frame.load_image()
        np.testing.assert_allclose(image.reshape(-1, 3).mean(0), colour_of(i), atol=4)


def test_jpeg_with_bytes_after_the_end_marker_is_fine(tmp_path, write_jpeg):
    good = write_jpeg(tmp_path / "good.jpg", 64, 48, rgb=(10, 200, 30)).read_bytes()
    path = tmp_path / "000001.jpg"
    path.write_bytes(good + b"\x00" * 1000)  # some writers pad after FFD9
    assert load_rgb(path).shape == (48, 64, 3)


def test_empty_png_is_a_data_error_not_an_opencv_assertion(tmp_path):
    path = tmp_path / "000001.png"
    path.write_bytes(b"")
    with pytest.raises(DataError) as err:
        load_rgb(path)
    assert str(err.value) == f"{path}: empty image file (0 bytes)"


def test_opencv_errors_become_data_errors(tmp_path, write_jpeg, monkeypatch):
    import cv2

    import labelgen.mot.images as images

    path = write_jpeg(tmp_path / "000001.png", 8, 8)

    def refuse(*args, **kwargs):
        raise cv2.error("OpenCV(5.1.0) loadsave.cpp:1: error: (-215:Assertion failed) too big in function 'imdecode_'")

    monkeypatch.setattr(images.cv2, "imdecode", refuse)
    with pytest.raises(DataError) as err:
        load_rgb(path)
    assert err.value.path == path and str(err.value).startswith(f"{path}: cannot decode image: OpenCV")


MOT17_JPEGS = sorted((Path(__file__).resolve().parents[2] / "data" / "MOT17-mini").glob("*/*/img1/*.jpg"))


@pytest.mark.parametrize("path", MOT17_JPEGS, ids=lambda p: p.name)
def test_jpegs_decode_to_opencvs_pixels(path):
    import cv2

    expected = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(load_rgb(path), expected)


def test_mot17_jpegs_are_in_the_test_data():
    assert len(MOT17_JPEGS) == 4


@pytest.mark.parametrize("decoder", ["simplejpeg", "opencv"])
@pytest.mark.parametrize("suffix", [".jpg", ".png"])
def test_out_receives_the_pixels(tmp_path, write_jpeg, monkeypatch, decoder, suffix):
    import labelgen.mot.images as images

    if decoder == "opencv":
        monkeypatch.setattr(images, "simplejpeg", None)
    path = write_jpeg(tmp_path / f"a{suffix}", 64, 48, rgb=(200, 40, 90))
    out = np.zeros((48, 64, 3), np.uint8)
    image = load_rgb(path, (64, 48), out=out)
    assert image is out or np.shares_memory(image, out)
    assert np.array_equal(out, load_rgb(path))


def test_out_of_another_size_is_not_used(tmp_path, write_jpeg):
    path = write_jpeg(tmp_path / "a.jpg", 64, 48)
    out = np.zeros((10, 10, 3), np.uint8)
    image = load_rgb(path, out=out)
    assert image.shape == (48, 64, 3) and not np.shares_memory(image, out) and not out.any()


def test_corrupt_entropy_data_is_an_error_not_grey(tmp_path, write_jpeg):
    """OpenCV fills the rest of a damaged JPEG with grey and warns on stderr; we refuse it."""
    good = write_jpeg(tmp_path / "a.jpg", 256, 192).read_bytes()
    path = tmp_path / "000007.jpg"
    path.write_bytes(good[: len(good) // 2] + b"\xff\xd9")  # end marker present, data cut
    with pytest.raises(DataError) as err:
        load_rgb(path)
    assert err.value.path == path and "corrupt JPEG" in str(err.value)


def test_cmyk_jpeg_goes_to_opencv(tmp_path, monkeypatch):
    import labelgen.mot.images as images

    calls = []
    monkeypatch.setattr(images.simplejpeg, "decode_jpeg_header", lambda data: (48, 64, "CMYK", "444"))
    real = images._decode_cv2
    monkeypatch.setattr(images, "_decode_cv2", lambda *a: calls.append(1) or real(*a))
    import cv2

    path = tmp_path / "a.jpg"
    cv2.imwrite(str(path), np.full((48, 64, 3), 90, np.uint8))
    assert load_rgb(path).shape == (48, 64, 3) and calls == [1]
