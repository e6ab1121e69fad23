"""Teacher specs (NAME:key=value,...) and the registry."""

from pathlib import Path

import pytest

from labelgen.errors import ConfigError
from teachers import registry


def test_parse_spec():
    assert registry.parse_spec("file") == ("file", {})
    assert registry.parse_spec("file:dir=d, scale=1") == ("file", {"dir": "d", "scale": "1"})
    with pytest.raises(ConfigError, match="expected key=value, got 'scale'"):
        registry.parse_spec("file:scale")
    with pytest.raises(ConfigError, match="empty teacher spec"):
        registry.parse_spec(":a=1")


def test_resolve_types_and_defaults():
    cls, options = registry.resolve(registry.DEPTH, "file:scale=1,kind=pseudo")
    assert cls.name == "file"
    assert options == {"dir": "depth", "scale": 1.0, "kind": "pseudo", "threads": 2}
    assert registry.resolve(registry.DEPTH, "file")[1]["scale"] is None  # by file type
    cls, options = registry.resolve(registry.DEPTH, "vda:checkpoint=~/w.pth,metric=true")
    assert options["checkpoint"] == Path("~/w.pth").expanduser() and options["metric"] is True
    # a required option is checked when the teacher is built, not when a spec is resolved (config time)
    assert registry.resolve(registry.DEPTH, "vda")[1]["checkpoint"] is None


@pytest.mark.parametrize(
    "role, spec, message",
    [
        (registry.DEPTH, "nosuch", "unknown depth teacher 'nosuch'; known: depth-anything-v2, file, groundplane, hf-depth, vda"),
        (registry.SEGMENTER, "file:dirr=x", "teacher 'file': unknown option\\(s\\) dirr; known: dir"),
        (registry.DEPTH, "file:scale=big", "teacher 'file': option scale='big' must be a number"),
        (registry.DEPTH, "file:kind=inches", "option kind='inches' must be one of metric, relative_disparity, pseudo"),
        (registry.DEPTH, "vda:metric=maybe", r"option metric='maybe' must be true or false \(also 1/0, yes/no, on/off\)"),
        (registry.SEGMENTER, "grabcut:margin=-2", "teacher 'grabcut': option margin=-2 must be >= 0"),
    ],
)
def test_bad_specs_are_clear(role, spec, message):
    with pytest.raises(ConfigError, match=message):
        registry.resolve(role, spec)


def test_every_entry_loads_without_heavy_imports_and_is_labelled():

    for entry in registry.entries():
        cls = entry.load_class()
        assert cls.name == entry.name
        assert cls.description
        if cls.stand_in:
            assert cls.description.startswith("STAND-IN"), cls
    # listing teachers must not drag in model code


def test_listing_teachers_imports_no_model_code():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from teachers import registry\n"
        "[e.load_class() for e in registry.entries()]\n"
        "heavy = [m for m in ('torch', 'transformers') if m in sys.modules]\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_stand_ins_are_marked_in_provenance():
    teacher = registry.build_depth("groundplane")
    assert teacher.provenance()["stand_in"] is True
    assert registry.build_segmenter("box").provenance() == {
        "name": "box", "stand_in": True, "options": {}, "class": "teachers.segment.simple:BoxSegmenter",
    }


def _sequence_dir(root: Path, name: str, synthetic: bool | None = None) -> Path:
    folder = root / name
    folder.mkdir(parents=True)
    text = f"[Sequence]\nname={name}\nimDir=img1\nframeRate=30\nseqLength=1\nimWidth=8\nimHeight=6\nimExt=.jpg\n"
    if synthetic is not None:
        text += f"\n[labelgen]\nsynthetic = {'true' if synthetic else 'false'}\n"
    (folder / "seqinfo.ini").write_text(text)
    return folder


def test_stand_ins_on_real_data_warn(tmp_path):
    real = _sequence_dir(tmp_path, "MOT17-02-FRCNN")
    depth, segmenter = registry.build_depth("groundplane"), registry.build_segmenter("occluder")
    message = registry.stand_in_warning(depth, segmenter, [real])
    assert message == (
        "stand-in teacher(s) depth 'groundplane' and segmenter 'occluder': these labels are CPU approximations, "
        "not the paper's teachers' labels (fine to test a pipeline, not to train on); real teachers: "
        "--depth depth-anything-v2, hf-depth, vda, --segmenter edgetam, sam2"
    )
    # one stand-in is enough; classes work as well as instances (the check can run before loading)
    sam2_cls, _ = registry.resolve(registry.SEGMENTER, "sam2")
    assert registry.stand_in_warning(depth, sam2_cls, [real]).startswith("stand-in teacher(s) depth 'groundplane':")
    assert registry.stand_in_warning(depth, segmenter) is not None  # no sequences: cannot tell, so warn
    # a marker that says false, or an unreadable seqinfo, is real data
    assert registry.stand_in_warning(depth, segmenter, [_sequence_dir(tmp_path, "B", synthetic=False)])
    broken = tmp_path / "C"
    broken.mkdir()
    (broken / "seqinfo.ini").write_bytes(b"\xff\xfe garbage [")
    assert registry.stand_in_warning(depth, segmenter, [broken])


def test_real_teachers_and_the_synthetic_demo_do_not_warn(tmp_path):
    vda_cls, _ = registry.resolve(registry.DEPTH, "vda")
    sam2_cls, _ = registry.resolve(registry.SEGMENTER, "sam2")
    real = _sequence_dir(tmp_path, "real")
    demo = _sequence_dir(tmp_path, "DEMO-01", synthetic=True)
    assert registry.stand_in_warning(vda_cls, sam2_cls, [real]) is None
    stand_ins = registry.build_depth("file"), registry.build_segmenter("box")
    assert registry.is_synthetic(demo) and not registry.is_synthetic(real)
    assert registry.stand_in_warning(*stand_ins, [demo]) is None

    class Seq:  # a labelgen.mot.Sequence is accepted for its folder (``.path``)
        path = demo

    assert registry.stand_in_warning(*stand_ins, [Seq()]) is None
    assert registry.stand_in_warning(*stand_ins, [demo, real]) is not None  # any real sequence warns
