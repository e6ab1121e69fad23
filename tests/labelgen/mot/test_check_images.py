"""Decoding every image: ``check_images`` and ``labelgen datasets --check-images`` (issue 9, item 11)."""

from __future__ import annotations

import json
import threading

import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.mot import Sequence, check_images
from labelgen.mot.check import default_workers

ROW = (1, 1, 0, 0, 5, 5, 1, 1, 1)


def truncate(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def spoil(seq_dir, write_jpeg):
    """Frame 2 truncated, frame 4 garbage, frame 5 the wrong size, frame 6 empty."""
    img = seq_dir / "img1"
    truncate(img / "000002.jpg")
    (img / "000004.jpg").write_bytes(b"not an image at all" * 20)
    write_jpeg(img / "000005.jpg", 32, 24)
    (img / "000006.jpg").write_bytes(b"")
    return img


@pytest.fixture
def runner():
    return CliRunner()


def test_every_bad_image_is_found_in_order_with_its_reason(tmp_path, make_sequence, write_jpeg):
    seq_dir = make_sequence(tmp_path, "S", 7, 64, 48, gt_rows=[ROW])
    img = spoil(seq_dir, write_jpeg)
    seq = Sequence.open(seq_dir)
    problems = check_images(seq, workers=4)
    assert [(p.path, p.message) for p in problems] == [
        (img / "000002.jpg", "truncated JPEG: no end-of-image marker"),
        (img / "000004.jpg", "corrupt JPEG: no start-of-image marker"),
        (img / "000005.jpg", "image is 32x24 but seqinfo.ini says 64x48"),
        (img / "000006.jpg", "corrupt JPEG: empty file (0 bytes)"),
    ]
    assert str(problems[2]) == f"{img / '000005.jpg'}: image is 32x24 but seqinfo.ini says 64x48"
    assert check_images(seq, workers=1) == problems  # same answer without threads


def test_a_clean_sequence_has_no_problems_and_limit_checks_only_the_first(tmp_path, make_sequence, write_jpeg):
    seq_dir = make_sequence(tmp_path, "S", 4, gt_rows=[ROW])
    seq = Sequence.open(seq_dir)
    assert check_images(seq) == []
    truncate(seq_dir / "img1" / "000003.jpg")
    assert check_images(seq, limit=1) == []
    assert [p.path.name for p in check_images(seq, limit=3)] == ["000003.jpg"]


def test_decoding_runs_in_a_thread_pool(tmp_path, make_sequence, monkeypatch):
    import labelgen.mot.check as check

    seq = Sequence.open(make_sequence(tmp_path, "S", 8, gt_rows=[ROW]))
    threads = set()
    real = check._check_one

    def spy(path, size):
        threads.add(threading.current_thread().name)
        return real(path, size)

    monkeypatch.setattr(check, "_check_one", spy)
    assert check_images(seq, workers=4) == []
    assert threads and all(name.startswith("check-images") for name in threads)
    threads.clear()
    check_images(seq, workers=1)
    assert threads == {threading.current_thread().name}


def test_workers_must_be_positive(tmp_path, make_sequence):
    seq = Sequence.open(make_sequence(tmp_path, "S", 1, gt_rows=[ROW]))
    with pytest.raises(ValueError, match="workers must be >= 1"):
        check_images(seq, workers=0)
    assert 1 <= default_workers() <= 32


# ---------------------------------------------------------------- labelgen datasets


def test_datasets_without_the_flag_checks_only_the_first_image(runner, tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 3, gt_rows=[ROW])
    truncate(seq_dir / "img1" / "000003.jpg")
    res = runner.invoke(main, ["datasets", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "decoded      the first image only: fine (--check-images decodes all 3)" in res.output
    assert "000003.jpg" not in res.output


def test_datasets_check_images_lists_and_counts_bad_images(runner, tmp_path, make_sequence, write_jpeg):
    seq_dir = make_sequence(tmp_path, "S", 7, 64, 48, gt_rows=[ROW])
    img = spoil(seq_dir, write_jpeg)
    res = runner.invoke(main, ["datasets", str(tmp_path), "--check-images", "--workers", "3"])
    assert res.exit_code == 0, res.output
    assert "decoded      7 of 7 images: 4 unusable" in res.output
    assert f"problem      {img / '000002.jpg'}: truncated JPEG: no end-of-image marker" in res.output
    assert f"problem      {img / '000005.jpg'}: image is 32x24 but seqinfo.ini says 64x48" in res.output
    assert res.output.rstrip().endswith("1 sequence(s), 1 gt rows kept, 7 images decoded, 4 unusable")
    assert "Traceback" not in res.output


def test_datasets_check_images_json(runner, tmp_path, make_sequence, write_jpeg):
    seq_dir = make_sequence(tmp_path, "S", 7, 64, 48, gt_rows=[ROW])
    img = spoil(seq_dir, write_jpeg)
    res = runner.invoke(main, ["datasets", str(tmp_path), "--check-images", "--json"])
    assert res.exit_code == 0, res.output
    (info,) = json.loads(res.output)
    assert (info["images_checked"], info["images_bad"]) == (7, 4)
    assert f"{img / '000006.jpg'}: corrupt JPEG: empty file (0 bytes)" in info["problems"]


def test_datasets_strict_check_images_is_an_error(runner, tmp_path, make_sequence, write_jpeg):
    seq_dir = make_sequence(tmp_path, "S", 7, 64, 48, gt_rows=[ROW])
    img = spoil(seq_dir, write_jpeg)
    res = runner.invoke(main, ["datasets", str(tmp_path), "--check-images", "--strict"])
    assert res.exit_code == 2
    assert (
        f"error: {img / '000002.jpg'}: 4 of 7 decoded image(s) unusable (--strict); "
        "first: truncated JPEG: no end-of-image marker"
    ) in res.output
    assert f"problem {img / '000006.jpg'}: corrupt JPEG: empty file (0 bytes)" in res.output
    assert "Traceback" not in res.output


def test_datasets_a_bad_first_image_is_a_problem_not_a_crash(runner, tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, gt_rows=[ROW])
    (seq_dir / "img1" / "000001.jpg").write_bytes(b"")
    res = runner.invoke(main, ["datasets", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "decoded      the first image only: 1 unusable" in res.output
    assert "000001.jpg: corrupt JPEG: empty file (0 bytes)" in res.output
    res = runner.invoke(main, ["datasets", str(tmp_path), "--strict"])
    assert res.exit_code == 2 and "1 of 1 decoded image(s) unusable (--strict)" in res.output


def test_datasets_first_image_of_the_wrong_size_is_reported(runner, tmp_path, make_sequence):
    make_sequence(tmp_path, "S", 2, 64, 48, gt_rows=[ROW], image_size=(48, 64))
    res = runner.invoke(main, ["datasets", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "000001.jpg: image is 48x64 but seqinfo.ini says 64x48" in res.output


def test_datasets_lists_at_most_20_bad_images_per_sequence(runner, tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 25, gt_rows=[ROW])
    for path in sorted((seq_dir / "img1").iterdir()):
        truncate(path)
    res = runner.invoke(main, ["datasets", str(tmp_path), "--check-images"])
    assert res.exit_code == 0, res.output
    assert res.output.count("truncated JPEG") == 20
    assert "... and 5 more unusable images (--json lists all)" in res.output
    res = runner.invoke(main, ["datasets", str(tmp_path), "--check-images", "--json"])
    assert json.loads(res.output)[0]["images_bad"] == 25


def test_workers_option_is_checked(runner, tmp_path, make_sequence):
    make_sequence(tmp_path, "S", 1, gt_rows=[ROW])
    res = runner.invoke(main, ["datasets", str(tmp_path), "--check-images", "--workers", "0"])
    assert res.exit_code == 2 and "--workers" in res.output


def test_check_images_on_mot17_mini(runner, mot17_mini):
    res = runner.invoke(main, ["datasets", str(mot17_mini), "--check-images"])
    assert res.exit_code == 0, res.output
    assert "decoded      4 of 4 images: fine" in res.output
