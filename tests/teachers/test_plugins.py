"""Third-party teachers: plugins (entry points of group labelgen.teachers) and module-path specs.

Each test installs fake distributions as real ``*.dist-info`` folders on a temporary sys.path
entry, so discovery runs through importlib.metadata exactly as for a pip-installed plugin.
"""

from __future__ import annotations

import itertools
import logging
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from labelgen.cli import main
from labelgen.errors import ConfigError
from teachers import registry
from teachers.base import DepthKind, WindowInput
from teachers.depth.file import FileDepth
from teachers.depth.groundplane import GroundPlaneDepth

_counter = itertools.count()

GOOD = '''
import numpy as np
from teachers.base import DepthPrediction, DepthTeacher, MaskSet, Option, Segmenter


class Flat(DepthTeacher):
    name = "flat"
    description = "STAND-IN: a constant depth (test plugin)"
    stand_in = True
    frames_are_independent = True
    options = {"value": Option(float, 5.0, "the depth", min=0.0, min_exclusive=True, max=100.0)}

    def _predict(self, window, features):
        t, h, w, _ = window.images.shape
        return DepthPrediction(np.full((t, h, w), self.config["value"], np.float32), self.kind)


class MyFile(Flat):
    name = "file"  # a built-in's name


class Real(DepthTeacher):
    name = "real-one"
    description = "a real model (test plugin; nothing is loaded)"


class Whole(Segmenter):
    name = "whole"
    description = "STAND-IN: the whole region (test plugin)"
    stand_in = True

    def _segment(self, request):
        masks = []
        for i in range(len(request)):
            x0, y0, x1, y1 = request.region_of(i)
            masks.append(np.ones((y1 - y0, x1 - x0), bool))
        return MaskSet.empty_flags(masks)


class NotATeacher:
    name = "plain"


def not_a_class():
    pass
'''


class Site:
    """A sys.path folder of fake distributions and their modules."""

    def __init__(self, root: Path):
        self.root = root
        self.packages: list[str] = []

    def package(self, source: str = GOOD, **modules: str) -> str:
        """A new package (unique name) with module ``mod`` = ``source`` and any further modules."""
        name = f"fake_plugin_{next(_counter)}"
        folder = self.root / name
        folder.mkdir()
        (folder / "__init__.py").write_text("")
        for module, text in {"mod": source, **modules}.items():
            (folder / f"{module}.py").write_text(textwrap.dedent(text))
        self.packages.append(name)
        return name

    def dist(self, name: str, version: str, points: dict[str, str]) -> None:
        """A distribution ``name`` ``version`` declaring ``points`` (entry point name -> value)."""
        info = self.root / f"{name.replace('-', '_')}-{version}.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
        lines = "".join(f"{key} = {value}\n" for key, value in points.items())
        (info / "entry_points.txt").write_text(f"[{registry.ENTRY_POINT_GROUP}]\n{lines}")


@pytest.fixture
def site(tmp_path, monkeypatch):
    root = tmp_path / "site"
    root.mkdir()
    monkeypatch.syspath_prepend(str(root))
    registry.refresh()
    made = Site(root)
    yield made
    registry.refresh()
    for module in [m for m in sys.modules if m.split(".")[0] in made.packages]:
        del sys.modules[module]


def _window(t=2, h=6, w=8) -> WindowInput:
    return WindowInput(np.zeros((t, h, w, 3), np.uint8), [Path(f"{i}.jpg") for i in range(t)], list(range(1, t + 1)), Path("."))


def _listing() -> str:
    res = CliRunner().invoke(main, ["teachers"])
    assert res.exit_code == 0, res.output
    return res.output


def _line(output: str, name: str) -> str:
    return next(line for line in output.splitlines() if line.startswith(f"  {name} "))


# -- discovery ---------------------------------------------------------------------------------

def test_a_plugin_is_listed_with_its_origin_and_used_by_name(site):
    pkg = site.package()
    site.dist("fake-teachers", "1.2", {"depth.flat": f"{pkg}.mod:Flat", "segmenter.whole": f"{pkg}.mod:Whole"})
    by_name = {(e.role, e.name): e for e in registry.entries()}
    flat = by_name[(registry.DEPTH, "flat")]
    assert flat.origin == "plugin fake-teachers 1.2" and flat.is_plugin
    assert flat.entry_point == f"depth.flat = {pkg}.mod:Flat" and flat.target == f"{pkg}.mod:Flat"
    assert by_name[(registry.SEGMENTER, "whole")].origin == "plugin fake-teachers 1.2"
    assert by_name[(registry.DEPTH, "file")].origin == registry.BUILT_IN
    assert "flat" in registry.names(registry.DEPTH) and "whole" not in registry.names(registry.DEPTH)
    assert f"{pkg}.mod" not in sys.modules  # listing names needs no import of the plugin
    assert flat.problem() is None

    cls, options = registry.resolve(registry.DEPTH, "flat:value=7")
    assert cls.__name__ == "Flat" and options == {"value": 7.0}
    teacher = registry.build_depth("flat:value=7")
    prediction = teacher.predict(_window())
    assert prediction.kind is DepthKind.PSEUDO and float(prediction.depth.max()) == 7.0
    record = teacher.provenance()
    assert record.pop("class") == f"{type(teacher).__module__}:Flat" and type(teacher).__module__ != "teachers.base"
    assert record == {"name": "flat", "stand_in": True, "options": {"value": 7.0}}
    assert registry.build_segmenter("whole").name == "whole"
    with pytest.raises(ConfigError, match=r"teacher 'flat': option value=0 must be in \(0, 100\]"):
        registry.resolve(registry.DEPTH, "flat:value=0")

    output = _listing()
    assert _line(output, "flat").endswith("[plugin fake-teachers 1.2]")
    assert "STAND-IN: a constant depth (test plugin)" in _line(output, "flat")
    assert "      value=float  the depth; default 5.0; must be in (0, 100]" in output
    assert _line(output, "whole").endswith("[plugin fake-teachers 1.2]")
    assert _line(output, "groundplane").endswith("[built-in]")
    assert "Plugin warnings" not in output


def test_discovery_is_lazy_and_cached(site, monkeypatch):
    calls = []
    real = metadata.entry_points

    def counting(*args, **kwargs):
        calls.append(kwargs.get("group"))
        return real(*args, **kwargs)

    monkeypatch.setattr(metadata, "entry_points", counting)
    assert calls == []  # importing the registry (done) reads nothing
    pkg = site.package()
    site.dist("first", "1.0", {"depth.flat": f"{pkg}.mod:Flat"})
    assert "flat" in registry.names(registry.DEPTH)
    registry.resolve(registry.DEPTH, "flat")
    registry.entries()
    assert calls == [registry.ENTRY_POINT_GROUP]  # read once, on first use
    site.dist("second", "1.0", {"segmenter.whole": f"{pkg}.mod:Whole"})
    assert "whole" not in registry.names(registry.SEGMENTER)  # cached ...
    registry.refresh()
    assert "whole" in registry.names(registry.SEGMENTER)  # ... until refreshed
    assert len(calls) == 2


def test_a_built_in_wins_over_a_plugin_of_its_name_with_a_warning(site, caplog):
    pkg = site.package()
    site.dist("shadowing", "0.3", {"depth.file": f"{pkg}.mod:MyFile", "segmenter.whole": f"{pkg}.mod:Whole"})
    entry = next(e for e in registry.entries(registry.DEPTH) if e.name == "file")
    assert entry.origin == registry.BUILT_IN
    warning = (
        f"plugin shadowing 0.3: entry point 'depth.file = {pkg}.mod:MyFile' is shadowed by the built-in depth "
        "teacher 'file' (built-ins win): the plugin's teacher needs a name of its own (its entry point and class `name`)"
    )
    assert registry.plugin_warnings() == [warning]
    with caplog.at_level(logging.WARNING, logger="teachers.registry"):
        assert registry.resolve(registry.DEPTH, "file")[0] is FileDepth
        registry.resolve(registry.DEPTH, "file")
    logged = [r.getMessage() for r in caplog.records if r.name == "teachers.registry"]
    assert len(logged) == 1 and "depth teacher 'file' is the built-in; plugin shadowing 0.3's entry point" in logged[0]
    assert registry.resolve(registry.SEGMENTER, "whole")[0].__name__ == "Whole"  # the rest of the plugin works
    # nor can it pass for the built-in by its module path: shards record teachers by name
    with pytest.raises(ConfigError, match=(
        f"depth teacher {pkg}.mod:MyFile: class 'MyFile' declares name 'file', the name of the built-in depth teacher "
        "teachers.depth.file:FileDepth; shards record a teacher by its name, so another class cannot take it"
    )):
        registry.resolve(registry.DEPTH, f"{pkg}.mod:MyFile")
    output = _listing()
    assert _line(output, "file").endswith("[built-in]")
    assert "Plugin warnings\n" in output and f"  warning: {warning}" in output


BROKEN = [
    # (entry point value, how the plugin's module is made, the reason it is broken)
    ("{pkg}.raises:Flat", {"raises": "raise RuntimeError('no GPU here')\n"},
     "module '{pkg}.raises' failed to import: RuntimeError: no GPU here"),
    ("{pkg}.needs:Flat", {"needs": "import not_installed_dependency_xyz\n"},
     "module '{pkg}.needs' failed to import: ModuleNotFoundError: No module named 'not_installed_dependency_xyz'"),
    ("{pkg}.absent:Flat", {}, "cannot import module '{pkg}.absent': no module named '{pkg}.absent'"),
    ("{pkg}.mod:Nope", {}, "module '{pkg}.mod' has no class 'Nope'; its DepthTeacher classes: Flat, MyFile, Real"),
    ("{pkg}.mod:NotATeacher", {}, "'NotATeacher' is not a depth teacher: a depth teacher subclasses "
                                  "teachers.base.DepthTeacher, 'NotATeacher' is another class"),
    ("{pkg}.mod:not_a_class", {}, "'not_a_class' is a function, not a class"),
    ("{pkg}.mod:Whole", {}, "'Whole' is a Segmenter (give it as --segmenter)"),  # wrong role
    ("{pkg}.mod:Real", {}, "class 'Real' declares name 'real-one' but its entry point names it 'bad'"),
    ("{pkg}.mod", {}, "its value '{pkg}.mod' is not module:Class"),
]


@pytest.mark.parametrize("value, modules, reason", BROKEN, ids=[b[0].split(":")[-1] if ":" in b[0] else "no-class" for b in BROKEN])
def test_a_broken_plugin_is_listed_and_refused_clearly_and_breaks_nothing_else(site, value, modules, reason):
    pkg = site.package(**modules)
    value, reason = value.format(pkg=pkg), reason.format(pkg=pkg)
    site.dist("broken-teachers", "2.0", {"depth.bad": value, "segmenter.whole": f"{pkg}.mod:Whole"})
    entry = next(e for e in registry.entries(registry.DEPTH) if e.name == "bad")
    assert entry.origin == "plugin broken-teachers 2.0"
    assert reason in entry.problem()
    with pytest.raises(ConfigError) as info:
        registry.resolve(registry.DEPTH, "bad")
    assert str(info.value).startswith(
        f"depth teacher 'bad' from plugin broken-teachers 2.0 (entry point 'depth.bad = {value}' in group "
        f"labelgen.teachers) is broken: "
    )
    assert reason in str(info.value)
    # everything else still works: built-ins, the same distribution's other teacher, the listing
    assert registry.resolve(registry.DEPTH, "groundplane")[0] is GroundPlaneDepth
    assert registry.resolve(registry.SEGMENTER, "whole")[0].__name__ == "Whole"
    output = _listing()
    line = _line(output, "bad")
    assert line.startswith("  bad                BROKEN: ") and reason in line
    assert line.endswith(f"[plugin broken-teachers 2.0: depth.bad = {value}]")
    assert _line(output, "whole").endswith("[plugin broken-teachers 2.0]")
    # the stand-in warning's list of real teachers skips what cannot load
    depth, segmenter = registry.build_depth("groundplane"), registry.build_segmenter("box")
    assert "--depth depth-anything-v2, hf-depth, vda," in registry.stand_in_warning(depth, segmenter)


def test_a_cli_run_with_a_broken_plugin_is_one_clear_line(site, tmp_path):
    pkg = site.package(raises="raise RuntimeError('no GPU here')\n")
    site.dist("broken-teachers", "2.0", {"depth.bad": f"{pkg}.raises:Flat"})
    res = CliRunner().invoke(main, ["run", str(tmp_path), "--out", str(tmp_path / "out"), "--depth", "bad"])
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert "error: depth teacher 'bad' from plugin broken-teachers 2.0 (entry point 'depth.bad = " in res.output


def test_malformed_entry_point_names_are_ignored_with_a_warning(site):
    pkg = site.package()
    site.dist("sloppy", "0.1", {
        "flat": f"{pkg}.mod:Flat",  # no role
        "tracker.flat": f"{pkg}.mod:Flat",  # no such role
        "depth.a.b": f"{pkg}.mod:Flat",  # a '.' in the teacher name
        "depth.flat": f"{pkg}.mod:Flat",
    })
    assert [e.name for e in registry.entries() if e.is_plugin] == ["flat"]
    warnings = registry.plugin_warnings()
    assert len(warnings) == 3
    assert warnings[0] == (
        f"plugin sloppy 0.1: entry point 'flat = {pkg}.mod:Flat' in group labelgen.teachers ignored: its name must be "
        "depth.NAME or segmenter.NAME (NAME: letters, digits, '-', '_', '+')"
    )
    assert "'tracker.flat = " in warnings[1] and "'depth.a.b = " in warnings[2]
    assert "  warning: plugin sloppy 0.1: entry point 'flat = " in _listing()


def test_two_distributions_with_one_teacher_name_are_an_error_naming_both(site):
    pkg = site.package()
    site.dist("alpha", "1.0", {"depth.flat": f"{pkg}.mod:Flat"})
    site.dist("beta", "2.0", {"depth.flat": f"{pkg}.mod:Flat"})
    with pytest.raises(ConfigError, match=(
        r"depth teacher 'flat' from plugin (alpha 1.0|beta 2.0) .* is broken: 2 distributions offer depth.flat: "
        r"plugin (alpha 1.0|beta 2.0) \('depth.flat = .*'\) and plugin (alpha 1.0|beta 2.0) .*uninstall all but one"
    )):
        registry.resolve(registry.DEPTH, "flat")
    assert any("depth teacher 'flat' is unusable: 2 distributions offer depth.flat" in w for w in registry.plugin_warnings())
    assert "BROKEN: 2 distributions offer depth.flat" in _line(_listing(), "flat")


# -- module-path specs -------------------------------------------------------------------------

def test_parse_spec_module_paths():
    assert registry.parse_spec("pkg.mod:Cls") == ("pkg.mod:Cls", {})
    assert registry.parse_spec("pkg.mod:Cls:") == ("pkg.mod:Cls", {})
    assert registry.parse_spec(" pkg.mod:Outer.Inner:a=1, b=c:/x ") == ("pkg.mod:Outer.Inner", {"a": "1", "b": "c:/x"})
    assert registry.parse_spec("file:dir=a:b") == ("file", {"dir": "a:b"})  # no '.' in the name: a teacher name
    for bad in ("pkg.mod", "pkg.mod:", "pkg.mod:a=1", "pkg.mod:1Cls", "pkg..mod:Cls"):
        with pytest.raises(ConfigError, match="a name with a '.' is a module path; expected package.module:Class"):
            registry.parse_spec(bad)
    with pytest.raises(ConfigError, match=r"pkg.mod:Cls:x': expected key=value, got 'x'$"):
        registry.parse_spec("pkg.mod:Cls:x")
    with pytest.raises(ConfigError, match=r"expected key=value, got 'Cls' \(a class by module path needs a package"):
        registry.parse_spec("mymod:Cls")


def test_a_class_by_module_path(site):
    cls, options = registry.resolve(registry.DEPTH, "teachers.depth.groundplane:GroundPlaneDepth:horizon=0.5")
    assert cls is GroundPlaneDepth and options["horizon"] == 0.5
    entry = registry.lookup(registry.DEPTH, "teachers.depth.groundplane:GroundPlaneDepth")
    assert entry.origin == registry.MODULE and entry.problem() is None
    pkg = site.package()
    teacher = registry.build_depth(f"{pkg}.mod:Flat:value=3")
    assert float(teacher.predict(_window()).depth[0, 0, 0]) == 3.0
    assert registry.build_segmenter(f"{pkg}.mod:Whole").provenance()["name"] == "whole"
    assert f"{pkg}.mod:Flat" not in registry.names(registry.DEPTH)  # used, not registered
    with pytest.raises(ConfigError, match="teacher 'flat': unknown option\\(s\\) valu; known: value"):
        registry.resolve(registry.DEPTH, f"{pkg}.mod:Flat:valu=3")


def test_a_registered_class_by_module_path_is_itself(site):
    pkg = site.package(alias="from .mod import Flat\n")
    site.dist("fake-teachers", "1.2", {"depth.flat": f"{pkg}.mod:Flat"})
    assert registry.resolve(registry.DEPTH, f"{pkg}.mod:Flat")[0] is registry.resolve(registry.DEPTH, "flat")[0]
    assert registry.resolve(registry.DEPTH, f"{pkg}.alias:Flat")[0].name == "flat"  # the same class, re-exported
    assert registry.resolve(registry.DEPTH, "teachers.depth.file:FileDepth")[0] is FileDepth


@pytest.mark.parametrize("role, spec, message", [
    (registry.DEPTH, "no_such_pkg_xyz.mod:Cls",
     "depth teacher no_such_pkg_xyz.mod:Cls: cannot import module 'no_such_pkg_xyz.mod': no module named "
     "'no_such_pkg_xyz' (is its folder on PYTHONPATH, or its distribution installed?)"),
    (registry.DEPTH, "teachers.depth.nosuch:Cls", "cannot import module 'teachers.depth.nosuch': no module named 'teachers.depth.nosuch'"),
    (registry.DEPTH, "teachers.depth.groundplane:Nope",
     "depth teacher teachers.depth.groundplane:Nope: module 'teachers.depth.groundplane' has no class 'Nope'; "
     "its DepthTeacher classes: GroundPlaneDepth"),
    (registry.SEGMENTER, "teachers.depth.groundplane:GroundPlaneDepth",
     "segmenter teacher teachers.depth.groundplane:GroundPlaneDepth: 'GroundPlaneDepth' is not a segmenter teacher: "
     "a segmenter teacher subclasses teachers.base.Segmenter, 'GroundPlaneDepth' is a DepthTeacher (give it as --depth)"),
    (registry.DEPTH, "teachers.base:Option", "'Option' is another class"),
    (registry.DEPTH, "teachers.base:DepthTeacher", "class 'DepthTeacher' declares no name"),
    (registry.DEPTH, "teachers.depth.groundplane:GroundPlaneDepth:horizon=2", "option horizon=2 must be in [-10, 1)"),
])
def test_module_path_errors_are_clear(role, spec, message):
    with pytest.raises(ConfigError) as info:
        registry.resolve(role, spec)
    assert message in str(info.value)


def test_the_unknown_teacher_message_mentions_module_paths():
    with pytest.raises(ConfigError, match=r"unknown depth teacher 'nosuch'; known: .*vda, vda-random \(or a class by module path"):
        registry.resolve(registry.DEPTH, "nosuch")


def test_teacher_names_cannot_collide_with_the_spec_syntax():
    for bad in ("a.b", "a:b", "a,b", "a=b", ""):
        with pytest.raises(ValueError, match="teacher name"):
            registry.register(registry.DEPTH, bad, "teachers.depth.file:FileDepth")
