"""Teacher options: declared with ranges/choices, checked once, by the base class, at construction.

Every bad value is one ConfigError ``teacher 'X': option Y=... must be ...``, whether the teacher
comes from a spec string (the registry, the CLI) or is built directly in Python.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from labelgen.errors import ConfigError
from teachers import registry
from teachers.base import Option, Teacher, WindowInput
from teachers.depth.file import FileDepth
from teachers.segment.grabcut import GrabCutSegmenter
from teachers.depth.groundplane import GroundPlaneDepth
from teachers.segment.occluder import OccluderSegmenter

# (role, spec, the whole message). The first seven are the values issue 9 found accepted (or
# crashing mid-run); the rest cover every other bounded option of the stand-ins.
BAD_SPECS = [
    (registry.SEGMENTER, "grabcut:margin=-2", "teacher 'grabcut': option margin=-2 must be >= 0"),
    (registry.SEGMENTER, "grabcut:max_side=0", "teacher 'grabcut': option max_side=0 must be >= 16"),
    (registry.SEGMENTER, "grabcut:iterations=-3", "teacher 'grabcut': option iterations=-3 must be >= 1"),
    (registry.DEPTH, "groundplane:camera_height=-1", "teacher 'groundplane': option camera_height=-1 must be > 0"),
    (registry.DEPTH, "groundplane:focal=0", "teacher 'groundplane': option focal=0 must be > 0"),
    (registry.SEGMENTER, "occluder:tolerance=-1", "teacher 'occluder': option tolerance=-1 must be > 0"),
    (registry.DEPTH, "groundplane:max_depth=-1", "teacher 'groundplane': option max_depth=-1 must be > 0"),
    (registry.DEPTH, "groundplane:horizon=1", "teacher 'groundplane': option horizon=1 must be in [-10, 1)"),
    (registry.DEPTH, "groundplane:horizon=-11", "teacher 'groundplane': option horizon=-11 must be in [-10, 1)"),
    (registry.SEGMENTER, "grabcut:min_fraction=1.5", "teacher 'grabcut': option min_fraction=1.5 must be in [0, 1]"),
    (registry.SEGMENTER, "occluder:tolerance=0", "teacher 'occluder': option tolerance=0 must be > 0"),
    (registry.SEGMENTER, "occluder:core=0", "teacher 'occluder': option core=0 must be in (0, 1]"),
    (registry.SEGMENTER, "occluder:core=2", "teacher 'occluder': option core=2 must be in (0, 1]"),
    (registry.DEPTH, "file:scale=0", "teacher 'file': option scale=0 must be > 0"),
    (registry.DEPTH, "file:scale=-1000", "teacher 'file': option scale=-1000 must be > 0"),
    (registry.DEPTH, "file:dir=", "teacher 'file': option dir='' must be a non-empty folder name"),
    (registry.SEGMENTER, "file:file=", "teacher 'file': option file='' must be a non-empty file name"),
    (registry.DEPTH, "vda:input_size=13", "teacher 'vda': option input_size=13 must be >= 14"),
    (registry.DEPTH, "depth-anything-v2:batch=0", "teacher 'depth-anything-v2': option batch=0 must be >= 1"),
    (registry.DEPTH, "depth-anything-v2:input_size=7", "teacher 'depth-anything-v2': option input_size=7 must be >= 14"),
    (registry.SEGMENTER, "sam2:box_batch=0", "teacher 'sam2': option box_batch=0 must be >= 1"),
    (registry.SEGMENTER, "edgetam:model=", "teacher 'edgetam': option model='' must be a non-empty path or hub id"),
    # types
    (registry.SEGMENTER, "grabcut:iterations=2.5", "teacher 'grabcut': option iterations='2.5' must be a whole number"),
    (registry.SEGMENTER, "grabcut:margin=wide", "teacher 'grabcut': option margin='wide' must be a number"),
    (registry.DEPTH, "groundplane:max_depth=inf", "teacher 'groundplane': option max_depth=inf must be a finite number"),
    (registry.DEPTH, "groundplane:focal=nan", "teacher 'groundplane': option focal=nan must be a finite number"),
    # choices
    (registry.DEPTH, "vda:mode=fast", "teacher 'vda': option mode='fast' must be one of engine, official"),
    (registry.DEPTH, "vda:size=vith", "teacher 'vda': option size='vith' must be one of vits, vitb, vitl"),
    (registry.SEGMENTER, "file:format=tiff", "teacher 'file': option format='tiff' must be one of auto, png, npz, mots"),
]


@pytest.mark.parametrize("role, spec, message", BAD_SPECS, ids=[spec for _, spec, _ in BAD_SPECS])
def test_bad_values_are_refused_when_the_spec_is_resolved(role, spec, message):
    with pytest.raises(ConfigError) as info:
        registry.resolve(role, spec)  # config time: before any teacher (or model) loads
    assert str(info.value) == message


@pytest.mark.parametrize("role, spec, message", BAD_SPECS[:16], ids=[spec for _, spec, _ in BAD_SPECS[:16]])
def test_bad_values_are_refused_when_the_stand_in_is_built(role, spec, message):
    with pytest.raises(ConfigError) as info:
        registry.build(role, spec)
    assert str(info.value) == message


@pytest.mark.parametrize(
    "cls, options, message",
    [
        (GrabCutSegmenter, {"margin": -2}, "teacher 'grabcut': option margin=-2 must be >= 0"),
        (GrabCutSegmenter, {"max_side": 0}, "teacher 'grabcut': option max_side=0 must be >= 16"),
        (GrabCutSegmenter, {"iterations": -3}, "teacher 'grabcut': option iterations=-3 must be >= 1"),
        (GrabCutSegmenter, {"iterations": 2.5}, "teacher 'grabcut': option iterations=2.5 must be a whole number"),
        (GrabCutSegmenter, {"iterations": True}, "teacher 'grabcut': option iterations=True must be a whole number"),
        (GrabCutSegmenter, {"margin": None}, "teacher 'grabcut': option margin=None must be a number"),
        (GroundPlaneDepth, {"camera_height": -1.0}, "teacher 'groundplane': option camera_height=-1.0 must be > 0"),
        (GroundPlaneDepth, {"focal": 0}, "teacher 'groundplane': option focal=0 must be > 0"),
        (GroundPlaneDepth, {"max_depth": "-1"}, "teacher 'groundplane': option max_depth=-1 must be > 0"),
        (GroundPlaneDepth, {"horizon": 1.0}, "teacher 'groundplane': option horizon=1.0 must be in [-10, 1)"),
        (OccluderSegmenter, {"tolerance": -1}, "teacher 'occluder': option tolerance=-1 must be > 0"),
        (FileDepth, {"kind": "inches"}, "teacher 'file': option kind='inches' must be one of metric, relative_disparity, pseudo"),
        (FileDepth, {"dir": 3}, "teacher 'file': option dir=3 must be a string"),
    ],
)
def test_bad_values_are_refused_by_direct_construction(cls, options, message):
    with pytest.raises(ConfigError) as info:
        cls(**options)
    assert str(info.value) == message


def test_direct_construction_applies_the_defaults():
    teacher = GroundPlaneDepth()  # was KeyError: 'horizon' (defaults came only from the registry)
    assert teacher.config == {"horizon": None, "camera_height": None, "focal": 1.0, "max_depth": None}  # None: fitted per sequence
    images = np.zeros((1, 10, 8, 3), np.uint8)
    depth = teacher.predict(WindowInput(images, [Path("img1/000001.jpg")], [1], Path("."))).depth
    assert depth.shape == (1, 10, 8) and depth.max() == 80.0
    assert GrabCutSegmenter().config == {
        "iterations": 3, "margin": 0.25, "max_side": 400, "min_fraction": 0.15, "threads": 2,
    }
    assert OccluderSegmenter(tolerance=0.3).config == {"tolerance": 0.3, "core": 0.5}
    assert FileDepth().config == {"dir": "depth", "scale": None, "kind": "metric", "threads": 2}


def test_direct_construction_and_the_registry_agree():
    for entry in registry.entries():
        cls = entry.load_class()
        _, resolved = registry.resolve(entry.role, entry.name)
        assert resolved == cls.check_options({}, require=False), entry.name
        assert resolved == {key: opt.default for key, opt in cls.options.items()}, entry.name


def test_values_are_typed_whichever_way_they_come():
    teacher = GrabCutSegmenter(iterations="5", margin=1, max_side=np.int64(64), min_fraction=np.float32(0.5))
    assert teacher.config == {"iterations": 5, "margin": 1.0, "max_side": 64, "min_fraction": 0.5, "threads": 2}
    assert type(teacher.config["margin"]) is float and type(teacher.config["max_side"]) is int
    assert GrabCutSegmenter(iterations=4.0).config["iterations"] == 4  # a whole float is a whole number
    assert registry.build_segmenter("grabcut:iterations=5,margin=1").config == teacher.config | {
        "max_side": 400, "min_fraction": 0.15,
    }


def test_unknown_options_are_refused_by_direct_construction_too():
    with pytest.raises(ConfigError) as info:
        GrabCutSegmenter(iters=3)
    assert str(info.value) == (
        "teacher 'grabcut': unknown option(s) iters; known: iterations, margin, max_side, min_fraction, threads"
    )
    with pytest.raises(ConfigError, match=r"teacher 'box': unknown option\(s\) colour; known: none"):
        registry.build_segmenter("box:colour=red")


@pytest.mark.parametrize(
    "raw, value",
    [("1", True), ("true", True), ("Yes", True), (" ON ", True), ("0", False), ("false", False), ("No", False),
     ("off", False), (True, True), (False, False), (np.bool_(True), True)],
)
def test_bool_parsing(raw, value):
    assert Option(bool, False, "a flag").coerce("flag", raw, "t") is value


@pytest.mark.parametrize("raw", ["maybe", "", "2", 1, 0, None, 1.0])
def test_bool_refuses_everything_else(raw):
    with pytest.raises(ConfigError, match=r"^teacher 't': option flag=.* must be true or false \(also 1/0, yes/no, on/off\)$"):
        Option(bool, False, "a flag").coerce("flag", raw, "t")


def test_path_options_are_expanded_and_none_means_not_set():
    option = Option(Path, None, "a file")
    assert option.coerce("f", "~/w.pth", "t") == Path("~/w.pth").expanduser()
    assert option.coerce("f", Path("w.pth"), "t") == Path("w.pth")
    assert option.coerce("f", None, "t") is None
    with pytest.raises(ConfigError, match="option f=3 must be a path"):
        option.coerce("f", 3, "t")


def test_a_required_option_is_checked_at_construction_not_at_resolve():
    from teachers.depth.vda.adapter import VideoDepthAnythingTeacher

    assert registry.resolve(registry.DEPTH, "vda")[1]["checkpoint"] is None
    with pytest.raises(ConfigError) as info:
        VideoDepthAnythingTeacher()
    assert str(info.value).startswith("teacher 'vda': option checkpoint=PATH is required (a Video Depth Anything .pth")
    with pytest.raises(ConfigError, match="checkpoint=PATH is required"):
        registry.build_depth("vda")


def test_predicates_and_their_text():
    option = Option(int, 8, "an even number", min=0, check=lambda v: v % 2 == 0, check_text="even")
    assert option.constraint() == ">= 0 and even"
    assert option.coerce("n", "6", "t") == 6
    with pytest.raises(ConfigError, match=r"^teacher 't': option n=7 must be >= 0 and even$"):
        option.coerce("n", "7", "t")
    assert Option(float, 1.0, "x", max=2, max_exclusive=True).constraint() == "< 2"
    assert Option(float, 1.0, "x", min=0.5, max=2).constraint() == "in [0.5, 2]"
    assert Option(str, "a", "x").constraint() == ""


def test_every_numeric_option_of_every_teacher_declares_its_range():
    for entry in registry.entries():
        cls = entry.load_class()
        for key, opt in cls.options.items():
            if opt.type in (int, float):
                assert opt.min is not None or opt.max is not None or opt.check is not None, f"{entry.name}:{key}"
            if opt.default is not None:  # the defaults themselves are valid
                assert opt.coerce(key, opt.default, cls.name) == opt.default, f"{entry.name}:{key}"


def test_a_subclass_without_options_takes_none():
    class Plain(Teacher):
        name = "plain"

    assert Plain().config == {}
    with pytest.raises(ConfigError, match=re.escape("teacher 'plain': unknown option(s) a; known: none")):
        Plain(a=1)


@pytest.mark.parametrize(
    "spec",
    ["grabcut:margin=-2", "grabcut:max_side=0", "grabcut:iterations=-3", "occluder:tolerance=-1"],
)
def test_the_cli_refuses_bad_segmenter_values_in_one_line(demo_root, tmp_path, spec):
    from click.testing import CliRunner

    from labelgen.cli import main

    res = CliRunner().invoke(main, ["run", str(demo_root), "--out", str(tmp_path), "--segmenter", spec])
    assert res.exit_code == 2, res.output
    assert f"teacher '{spec.split(':')[0]}': option {spec.split(':')[1]} must be" in res.output
    assert "Traceback" not in res.output and "done" not in res.output
    assert not list(tmp_path.glob("*.h5"))


@pytest.mark.parametrize("spec", ["groundplane:camera_height=-1", "groundplane:focal=0", "groundplane:max_depth=-1"])
def test_the_cli_refuses_bad_depth_values_in_one_line(demo_root, tmp_path, spec):
    from click.testing import CliRunner

    from labelgen.cli import main

    res = CliRunner().invoke(main, ["run", str(demo_root), "--out", str(tmp_path), "--depth", spec])
    assert res.exit_code == 2, res.output
    assert f"teacher 'groundplane': option {spec.split(':')[1]} must be > 0" in res.output
    assert "Traceback" not in res.output and not list(tmp_path.glob("*.h5"))
