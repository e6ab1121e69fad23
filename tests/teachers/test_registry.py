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
    assert options == {"dir": "depth", "scale": 1.0, "kind": "pseudo"}
    cls, options = registry.resolve(registry.DEPTH, "vda:checkpoint=~/w.pth,metric=true")
    assert options["checkpoint"] == Path("~/w.pth").expanduser() and options["metric"] is True


@pytest.mark.parametrize(
    "role, spec, message",
    [
        (registry.DEPTH, "nosuch", "unknown depth teacher 'nosuch'; known: depth-anything-v2, file, groundplane, vda"),
        (registry.SEGMENTER, "file:dirr=x", "teacher 'file': unknown option\\(s\\) dirr; known: dir"),
        (registry.DEPTH, "file:scale=big", "option scale='big' is not a valid float"),
        (registry.DEPTH, "file:kind=inches", "option kind='inches' must be one of metric, relative_disparity, pseudo"),
        (registry.DEPTH, "vda:metric=maybe", "option metric='maybe' is not a valid bool"),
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
    assert registry.build_segmenter("box").provenance() == {"name": "box", "stand_in": True, "options": {}}
