"""seqinfo.ini parsing: values, and every bad file named (with its line where the ini has one)."""

from __future__ import annotations

from pathlib import Path

import pytest

from labelgen.errors import DataError
from labelgen.mot import SeqInfo, Sequence, read_seqinfo
from labelgen.mot.seqinfo import REQUIRED_KEYS

GOOD = (
    "[Sequence]\n"
    "name=MOT17-02-FRCNN\n"
    "imDir=img1\n"
    "frameRate=30\n"
    "seqLength=600\n"
    "imWidth=1920\n"
    "imHeight=1080\n"
    "imExt=.jpg\n"
)


LINE = {row.split("=")[0]: number for number, row in enumerate(GOOD.splitlines(), start=1) if "=" in row}


def write(tmp_path: Path, text: str | bytes) -> Path:
    path = tmp_path / "seqinfo.ini"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def with_line(key: str, line: str | None) -> str:
    """GOOD with the ``key=...`` line replaced by ``line`` (None: removed)."""
    out = []
    for row in GOOD.splitlines(keepends=True):
        if row.startswith(key + "="):
            if line is not None:
                out.append(line + "\n")
        else:
            out.append(row)
    return "".join(out)


def test_parses_the_mot17_fields(tmp_path):
    path = write(tmp_path, GOOD)
    info = read_seqinfo(path)
    assert info == SeqInfo(
        name="MOT17-02-FRCNN",
        im_dir="img1",
        frame_rate=30.0,
        seq_length=600,
        width=1920,
        height=1080,
        im_ext=".jpg",
        path=path,
    )
    assert isinstance(info.frame_rate, float)
    assert isinstance(info.seq_length, int) and isinstance(info.width, int) and isinstance(info.height, int)


def test_accepts_a_str_path(tmp_path):
    path = write(tmp_path, GOOD)
    assert read_seqinfo(str(path)).path == path


def test_ext_without_dot_gets_one_and_whitespace_is_stripped(tmp_path):
    text = with_line("imExt", "imExt = jpg ")
    text = text.replace("frameRate=30", "frameRate = 29.97 ").replace("imWidth=1920", "imWidth=  2048")
    info = read_seqinfo(write(tmp_path, text))
    assert info.im_ext == ".jpg"
    assert info.frame_rate == pytest.approx(29.97)
    assert info.width == 2048


def test_utf8_bom_and_crlf_and_extra_keys_are_fine(tmp_path):
    text = GOOD.replace("\n", "\r\n") + "extraKey=whatever\r\n"
    path = write(tmp_path, "\ufeff".encode("utf-8") + text.encode("utf-8"))
    info = read_seqinfo(path)
    assert info.name == "MOT17-02-FRCNN" and info.im_ext == ".jpg"


def test_missing_file_names_it(tmp_path):
    path = tmp_path / "seqinfo.ini"
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.path == path and err.value.line is None
    assert str(err.value) == f"{path}: missing seqinfo.ini (a sequence folder needs one)"


def test_a_folder_named_seqinfo_ini_counts_as_missing(tmp_path):
    path = tmp_path / "seqinfo.ini"
    path.mkdir()
    with pytest.raises(DataError, match="missing seqinfo.ini") as err:
        read_seqinfo(path)
    assert err.value.path == path


def test_sequence_folder_without_seqinfo(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "NOINFO", 2, write_seqinfo=False, gt_rows=[(1, 1, 0, 0, 5, 5, 1, 1, 1)])
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    assert err.value.path == seq_dir / "seqinfo.ini"
    assert str(err.value).startswith(f"{seq_dir / 'seqinfo.ini'}: missing seqinfo.ini")


def test_missing_section(tmp_path):
    path = write(tmp_path, GOOD.replace("[Sequence]", "[Seq]"))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert str(err.value) == f"{path}: no [Sequence] section"


@pytest.mark.parametrize("key", REQUIRED_KEYS)
def test_missing_key_is_named(tmp_path, key):
    path = write(tmp_path, with_line(key, None))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.path == path
    assert str(err.value) == f"{path}: missing key(s) {key} in [Sequence]"


def test_several_missing_keys_are_all_named(tmp_path):
    path = write(tmp_path, with_line("imWidth", None).replace("seqLength=600\n", ""))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.reason == "missing key(s) seqLength, imWidth in [Sequence]"


def test_keys_are_case_sensitive(tmp_path):
    # MOTChallenge spells them camelCase; 'seqlength' is not 'seqLength'.
    path = write(tmp_path, GOOD.replace("seqLength=", "seqlength="))
    with pytest.raises(DataError, match=r"missing key\(s\) seqLength in \[Sequence\]"):
        read_seqinfo(path)


@pytest.mark.parametrize(
    "key,raw",
    [
        ("seqLength", "abc"),
        ("seqLength", ""),
        ("imWidth", "1920px"),
        ("imHeight", "1,080"),
        ("frameRate", "fast"),
    ],
)
def test_non_number_names_key_value_and_file(tmp_path, key, raw):
    path = write(tmp_path, with_line(key, f"{key}={raw}"))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.path == path
    assert str(err.value) == f"{path}:{LINE[key]}: {key}={raw!r} is not a number"


def test_fractional_integer_keys_are_rejected_but_whole_floats_accepted(tmp_path):
    path = write(tmp_path, with_line("seqLength", "seqLength=600.5"))
    with pytest.raises(DataError, match=r"seqLength='600.5' is not a whole number"):
        read_seqinfo(path)
    assert read_seqinfo(write(tmp_path, with_line("seqLength", "seqLength=600.0"))).seq_length == 600


@pytest.mark.parametrize("key,raw", [("frameRate", "nan"), ("frameRate", "inf"), ("frameRate", "-inf")])
def test_non_finite_frame_rate_is_rejected(tmp_path, key, raw):
    path = write(tmp_path, with_line(key, f"{key}={raw}"))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.path == path
    assert f"{key}={raw!r}" in str(err.value)


@pytest.mark.parametrize("key,raw", [("seqLength", "0"), ("imWidth", "-5"), ("imHeight", "0"), ("frameRate", "0")])
def test_zero_or_negative_is_rejected(tmp_path, key, raw):
    path = write(tmp_path, with_line(key, f"{key}={raw}"))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert str(err.value) == f"{path}:{LINE[key]}: {key}={raw!r} must be positive"


def test_not_an_ini_line_names_file_and_line(tmp_path):
    # Line 4 has no '=' or ':' -- configparser.ParsingError.
    path = write(tmp_path, GOOD.replace("frameRate=30\n", "frameRate=30\nthis is not ini\n"))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.path == path
    assert err.value.line == 5
    assert str(err.value).startswith(f"{path}:5: not a valid ini file")
    assert "this is not ini" in str(err.value)


def test_no_section_header_names_file_and_line(tmp_path):
    path = write(tmp_path, "name=foo\n" + GOOD)
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.line == 1
    assert str(err.value).startswith(f"{path}:1: not a valid ini file")


def test_duplicate_key_names_file_and_line(tmp_path):
    path = write(tmp_path, GOOD + "seqLength=601\n")
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.line == 9
    assert str(err.value).startswith(f"{path}:9: not a valid ini file")
    assert "seqLength" in str(err.value)


def test_not_utf8_is_a_read_error_naming_the_file(tmp_path):
    path = write(tmp_path, b"[Sequence]\nname=\xff\xfe\xfa\n")
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.path == path
    assert str(err.value).startswith(f"{path}: cannot read seqinfo.ini:")


def test_binary_garbage_is_an_error_naming_the_file(tmp_path):
    path = write(tmp_path, bytes(range(256)) * 4)
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.path == path


def test_missing_image_dir_names_seqinfo(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, seqinfo={"imDir": "images"})
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    assert str(err.value) == (
        f"{seq_dir / 'seqinfo.ini'}:3: image directory 'images' named in seqinfo.ini does not exist"
    )


def test_no_images_with_the_seqinfo_extension(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, ext=".jpg", seqinfo={"imExt": ".png"})
    with pytest.raises(DataError) as err:
        Sequence.open(seq_dir)
    assert str(err.value) == f"{seq_dir / 'img1'}: no .png images (found only '000001.jpg', '000002.jpg')"


def test_extension_match_ignores_case(tmp_path, make_sequence):
    seq_dir = make_sequence(tmp_path, "S", 2, ext=".JPG", seqinfo={"imExt": ".jpg"})
    seq = Sequence.open(seq_dir)
    assert [p.name for p in seq.image_paths] == ["000001.JPG", "000002.JPG"]


@pytest.mark.parametrize("key, raw", [("imWidth", "1048577"), ("imHeight", "1e30"), ("seqLength", "2147483648")])
def test_sizes_beyond_any_camera_are_rejected(tmp_path, key, raw):
    # 1e30 pixels wide would overflow the int32 pixel maths of every box later, far from the cause.
    path = write(tmp_path, with_line(key, f"{key}={raw}"))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert err.value.path == path and f"{key}={raw!r} is too large (at most" in str(err.value)


def test_the_largest_sizes_are_accepted(tmp_path):
    text = with_line("imWidth", "imWidth=1048576")
    info = read_seqinfo(write(tmp_path, text))
    assert info.width == 1 << 20


# ---------------------------------------------------------------- names and folders that become paths


@pytest.mark.parametrize("name, why", [
    ("../../x", "it contains '/' (a path, not a name)"),
    ("sub/seq", "it contains '/' (a path, not a name)"),
    ("..", "'..' names a folder, not a file"),
    ("a\\b", "it contains '\\' (a path, not a name)"),
    ("tab\there", "it contains a control character"),
])
def test_a_name_that_is_not_one_safe_component_is_an_error_naming_file_and_line(tmp_path, name, why):
    path = write(tmp_path, with_line("name", f"name={name}"))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert (err.value.path, err.value.line) == (path, 2)
    assert str(err.value) == (
        f"{path}:2: name={name!r} is not a single safe file name: {why} (shards are named after the sequence "
        "folder; fix or remove the name)"
    )


def test_an_empty_name_is_no_name(tmp_path):
    assert read_seqinfo(write(tmp_path, with_line("name", "name="))).name == ""


@pytest.mark.parametrize("im_dir, why", [
    ("/data/MOT17/train/MOT17-02/img1", "is an absolute path"),
    ("../other/img1", "goes up with '..'"),
    ("img1/../../x", "goes up with '..'"),
    ("..\\x", "goes up with '..'"),
    ("C:\\images", "is an absolute path"),
])
def test_an_image_dir_outside_the_sequence_folder_is_refused_in_one_line(tmp_path, im_dir, why):
    path = write(tmp_path, with_line("imDir", f"imDir={im_dir}"))
    with pytest.raises(DataError) as err:
        read_seqinfo(path)
    assert str(err.value) == (
        f"{path}:3: imDir={im_dir!r} {why}: it must name a folder inside the sequence folder (a relative path "
        "without '..', such as img1)"
    )


def test_a_nested_relative_image_dir_is_fine(tmp_path):
    assert read_seqinfo(write(tmp_path, with_line("imDir", "imDir=images/rgb"))).im_dir == "images/rgb"


def test_key_lines_skip_comments_and_other_sections(tmp_path):
    text = "# made by hand\n[Other]\nname=zzz\n\n[Sequence]\n; a comment\nname=S\nimDir=img1\n" + GOOD.split("imDir=img1\n")[1]
    info = read_seqinfo(write(tmp_path, text))
    assert info.line("name") == 7 and info.line("imDir") == 8 and info.line("imExt") == 13
