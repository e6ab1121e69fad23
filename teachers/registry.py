"""The one registry of teacher adapters, and the teacher spec syntax.

Teachers come from three places, and each :class:`Entry` records which (``Entry.origin``):

* ``"built-in"``: the adapters of this package, registered below with :func:`register`;
* ``"plugin <distribution> <version>"``: installed distributions that declare entry points in
  the group ``labelgen.teachers`` (:data:`ENTRY_POINT_GROUP`), found on first use and cached;
* ``"module"``: any class named in a spec by its module path, ``package.module:Class``.

Each entry names the module that holds the adapter, so importing this registry imports no
model code; adapter modules themselves import torch/transformers lazily.

Plugin entry points
-------------------
An entry point's NAME is ``<role>.<teacher name>`` (role ``depth`` or ``segmenter``), its
value ``module:Class``::

    [project.entry-points."labelgen.teachers"]
    "depth.vertical-ramp" = "labelgen_example_plugin.depth:VerticalRampDepth"
    "segmenter.centre-box" = "labelgen_example_plugin.segment:CentreBoxSegmenter"

The role is in the name so that the installed metadata alone says what a plugin offers:
listing names, the "unknown teacher" message and resolving a spec import no plugin module
except the one of the teacher used (a broken or slow plugin cannot break a run that does not
use it), and a depth teacher and a segmenter may share a name (the built-ins have ``file`` in
both roles). ``labelgen teachers`` still imports each plugin's module, for its description and
options. The class must subclass :class:`~teachers.base.DepthTeacher` (``depth.*``) or
:class:`~teachers.base.Segmenter` (``segmenter.*``) and declare ``name`` = the teacher name.

* A built-in wins over a plugin of its role and name: the plugin is reported by
  :func:`plugin_warnings` (``labelgen teachers`` prints it) and logged when the built-in is
  used (it needs a name of its own: a class named by module path may not take a registered
  teacher's name either, as shards record teachers by name).
* Two distributions offering one role and name: neither wins, using the name is an error
  naming both.
* An entry point whose name is not ``depth.NAME``/``segmenter.NAME`` is ignored, with a warning
  line.
* A broken plugin (its module fails to import, no such class, not a teacher of its role, a
  ``name`` that differs) is listed with the reason (:meth:`Entry.problem`), breaks nothing
  else, and using it is a :class:`~teachers.errors.ConfigError` naming its distribution and
  entry point.

Specs
-----
``NAME`` or ``NAME:key=value,...`` names a registered teacher (teacher names never contain
``.``). A spec whose part before the first ``:`` contains a ``.`` is a module path:
``package.module:Class`` or ``package.module:Class:key=value,...``, the class after the first
``:`` and the options after the second (values may contain further ``:``). A top-level module
(no ``.``) cannot be named this way: put it in a package.
"""

from __future__ import annotations

import importlib
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from teachers.errors import ConfigError
from teachers.base import DepthTeacher, Segmenter, Teacher

log = logging.getLogger(__name__)

DEPTH = "depth"
SEGMENTER = "segmenter"
ENTRY_POINT_GROUP = "labelgen.teachers"
BUILT_IN = "built-in"
MODULE = "module"

_BASES: dict[str, type[Teacher]] = {DEPTH: DepthTeacher, SEGMENTER: Segmenter}
# A teacher name: what a spec's NAME may be (no '.', ':', ',' or '=', which the spec syntax uses).
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_+-]*\Z")
_DOTTED = r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*"
_TARGET = re.compile(rf"({_DOTTED}):({_DOTTED})\Z")  # module:Class (Class may be Outer.Inner)


@dataclass(frozen=True)
class Entry:
    name: str
    role: str  # DEPTH or SEGMENTER
    target: str  # "module:Class"
    origin: str = BUILT_IN  # BUILT_IN, "plugin <distribution> <version>" or MODULE
    entry_point: str | None = None  # a plugin's "depth.NAME = module:Class"
    error: str | None = None  # why a plugin is unusable, when known without importing it

    @property
    def is_plugin(self) -> bool:
        return self.origin.startswith("plugin ")

    def load_class(self) -> type[Teacher]:
        """The adapter class. A plugin's or a module path's is checked (importable, a teacher of
        this role, for a plugin ``name`` = the entry point's) and any failure is a ConfigError;
        a built-in is imported as is (its failure is a bug of this package)."""
        if self.origin == BUILT_IN:
            module_name, class_name = self.target.split(":")
            return getattr(importlib.import_module(module_name), class_name)
        try:
            if self.error is not None:
                raise ConfigError(self.error)
            cls = _load_target(self.target, self.role, self.name if self.is_plugin else None)
            if not self.is_plugin:
                _check_name_is_its_own(cls, self.role, self.target)
            return cls
        except ConfigError as exc:
            if not self.is_plugin:  # a module path
                raise ConfigError(f"{self.role} teacher {self.target}: {exc}") from None
            raise ConfigError(
                f"{self.role} teacher '{self.name}' from {self.origin} (entry point '{self.entry_point}' in group "
                f"{ENTRY_POINT_GROUP}) is broken: {exc}"
            ) from None

    def problem(self) -> str | None:
        """Why this entry cannot be used (loading its class to find out), or None."""
        if self.error is not None:
            return self.error
        if self.origin == BUILT_IN:
            return None
        try:
            cls = _load_target(self.target, self.role, self.name if self.is_plugin else None)
            if not self.is_plugin:
                _check_name_is_its_own(cls, self.role, self.target)
        except ConfigError as exc:
            return str(exc)
        return None


def _check_name_is_its_own(cls: type[Teacher], role: str, target: str) -> None:
    """A ConfigError when a class named by module path declares the name of another registered
    teacher: shards and their configuration hash record a teacher by its name and options, so two
    classes of one name would pass for each other (the registered class itself is fine)."""
    registered = _ENTRIES.get((role, cls.name)) or _plugin_entries().get((role, cls.name))
    if registered is None or registered.target == target:
        return
    try:
        same = registered.load_class() is cls
    except Exception:  # a broken plugin of that name is not this class either
        same = False
    if not same:
        raise ConfigError(
            f"class '{target.split(':')[1]}' declares name '{cls.name}', the name of the {registered.origin} {role} "
            f"teacher {registered.target}; shards record a teacher by its name, so another class cannot take it: "
            "give the class a name of its own"
        )


def _load_target(target: str, role: str, expected_name: str | None = None) -> type[Teacher]:
    """The class ``target`` ("module:Class") names, checked to be a teacher of ``role``; every
    failure (the module not importable or failing on import, no such class, a wrong base class,
    a missing or different ``name``) is a ConfigError saying which."""
    base = _BASES[role]
    match = _TARGET.match(target.strip())
    if match is None:
        raise ConfigError(f"{target!r} is not module:Class")
    module_name, attr = match.groups()
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if missing and (module_name == missing or module_name.startswith(missing + ".")):
            raise ConfigError(
                f"cannot import module '{module_name}': no module named '{missing}' (is its folder on PYTHONPATH, "
                "or its distribution installed?)"
            ) from None
        raise ConfigError(f"module '{module_name}' failed to import: ModuleNotFoundError: {exc}") from None
    except Exception as exc:  # whatever the module raises on import: reported, never fatal to the others
        raise ConfigError(f"module '{module_name}' failed to import: {type(exc).__name__}: {exc}") from None
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            offered = sorted(
                key for key, value in vars(module).items()
                if isinstance(value, type) and issubclass(value, base) and value is not base
                and value.__module__ == module.__name__
            )
            hint = f"; its {base.__name__} classes: {', '.join(offered)}" if offered else ""
            raise ConfigError(f"module '{module_name}' has no class '{attr}'{hint}")
        obj = getattr(obj, part)
    if not (isinstance(obj, type) and issubclass(obj, base)):
        other = next((r for r, b in _BASES.items() if isinstance(obj, type) and issubclass(obj, b)), None)
        if other is not None:
            what = f"a {_BASES[other].__name__} (give it as --{other})"
        elif isinstance(obj, type):
            what = "another class"
        else:
            what = f"a {type(obj).__name__}, not a class"
        raise ConfigError(
            f"'{attr}' is not a {role} teacher: a {role} teacher subclasses teachers.base.{base.__name__}, "
            f"'{attr}' is {what}"
        )
    if not obj.name:
        raise ConfigError(f"class '{attr}' declares no name (the class attribute `name`, recorded in every shard)")
    if expected_name is not None and obj.name != expected_name:
        raise ConfigError(
            f"class '{attr}' declares name '{obj.name}' but its entry point names it '{expected_name}'; "
            "the two must agree"
        )
    return obj


_ENTRIES: dict[tuple[str, str], Entry] = {}


def register(role: str, name: str, target: str) -> None:
    """Register an adapter class (given as ``"module:Class"``) under ``name`` for ``role``."""
    if role not in (DEPTH, SEGMENTER):
        raise ValueError(f"role must be {DEPTH!r} or {SEGMENTER!r}, got {role!r}")
    if not _NAME.match(name):
        raise ValueError(f"teacher name {name!r}: letters, digits, '-', '_' and '+' only (a spec splits on '.', ':', ',', '=')")
    _ENTRIES[(role, name)] = Entry(name, role, target)


# Depth teachers
register(DEPTH, "file", "teachers.depth.file:FileDepth")
register(DEPTH, "groundplane", "teachers.depth.groundplane:GroundPlaneDepth")
register(DEPTH, "vda", "teachers.depth.vda.adapter:VideoDepthAnythingTeacher")
register(DEPTH, "vda-random", "teachers.depth.vda.random_weights:RandomVideoDepthAnything")
register(DEPTH, "depth-anything-v2", "teachers.depth.depth_anything_v2:DepthAnythingV2Teacher")
register(DEPTH, "hf-depth", "teachers.depth.hf_depth:HfDepthTeacher")
# Segmenters
register(SEGMENTER, "box", "teachers.segment.simple:BoxSegmenter")
register(SEGMENTER, "ellipse", "teachers.segment.simple:EllipseSegmenter")
register(SEGMENTER, "grabcut", "teachers.segment.grabcut:GrabCutSegmenter")
register(SEGMENTER, "occluder", "teachers.segment.occluder:OccluderSegmenter")
register(SEGMENTER, "file", "teachers.segment.file:FileSegmenter")
register(SEGMENTER, "sam2", "teachers.segment.sam2:Sam2Segmenter")
register(SEGMENTER, "edgetam", "teachers.segment.sam2:EdgeTamSegmenter")


def entries(role: str | None = None) -> list[Entry]:
    """Every teacher (of ``role``), built-ins and plugins (broken ones included: see
    :meth:`Entry.problem`), by role and name; plugins shadowed by a built-in are left out
    (:func:`plugin_warnings` names them). Imports no plugin module."""
    merged = dict(_plugin_entries()) | _ENTRIES
    return [e for (r, _), e in sorted(merged.items()) if role is None or r == role]


def names(role: str) -> list[str]:
    return [e.name for e in entries(role)]


def lookup(role: str, name: str) -> Entry:
    """The entry of a spec's name (as :func:`parse_spec` returns it): a registered teacher, or a
    ``module:Class`` (origin ``"module"``); a ConfigError for an unknown name."""
    if role not in _BASES:
        raise ValueError(f"role must be {DEPTH!r} or {SEGMENTER!r}, got {role!r}")
    if ":" in name:
        return Entry(name, role, name, MODULE)
    entry = _ENTRIES.get((role, name))
    if entry is not None:
        _warn_if_shadowing(role, name)
        return entry
    entry = _plugin_entries().get((role, name))
    if entry is None:
        raise ConfigError(
            f"unknown {role} teacher {name!r}; known: {', '.join(names(role))} "
            f"(or a class by module path: package.module:Class)"
        )
    return entry


# Plugins: read from the installed metadata on first use, then cached (refresh() forgets them).
_discovered: tuple[dict[tuple[str, str], list[Entry]], list[str]] | None = None
_warned: set[tuple[str, str]] = set()


def refresh() -> None:
    """Forget the discovered plugins: the next use reads the installed entry points again."""
    global _discovered
    _discovered = None
    _warned.clear()


def _discover() -> tuple[dict[tuple[str, str], list[Entry]], list[str]]:
    global _discovered
    if _discovered is None:
        _discovered = _read_entry_points()
    return _discovered


def _read_entry_points() -> tuple[dict[tuple[str, str], list[Entry]], list[str]]:
    """Plugin entries by (role, name), in sys.path order, and warning lines for the entry points
    that are ignored. Reads metadata only: imports no plugin module."""
    from importlib import metadata

    try:
        points = list(metadata.entry_points(group=ENTRY_POINT_GROUP))
    except Exception as exc:  # unreadable metadata of some distribution: teachers still work
        return {}, [f"reading the entry points of group {ENTRY_POINT_GROUP} failed: {type(exc).__name__}: {exc}"]
    found: dict[tuple[str, str], list[Entry]] = {}
    warnings: list[str] = []
    for point in points:
        try:
            dist = point.dist
            origin = f"plugin {dist.name} {dist.version}" if dist is not None else "plugin (unknown distribution)"
        except Exception:
            origin = "plugin (unreadable distribution metadata)"
        declared = f"{point.name} = {point.value}"
        role, dot, name = point.name.strip().partition(".")
        if not dot or role not in _BASES or not _NAME.match(name):
            warnings.append(
                f"{origin}: entry point '{declared}' in group {ENTRY_POINT_GROUP} ignored: its name must be "
                "depth.NAME or segmenter.NAME (NAME: letters, digits, '-', '_', '+')"
            )
            continue
        target = re.sub(r"\s*\[.*\]\s*\Z", "", point.value).strip()  # extras ("[cuda]") mean nothing here
        error = None if _TARGET.match(target) else f"its value {point.value!r} is not module:Class"
        found.setdefault((role, name), []).append(Entry(name, role, target, origin, declared, error))
    return found, warnings


def _plugin_entries() -> dict[tuple[str, str], Entry]:
    """The usable (or broken) plugin entries: those no built-in shadows, one per (role, name)."""
    found, _ = _discover()
    merged = {}
    for key, group in found.items():
        if key in _ENTRIES:
            continue
        entry = group[0]
        if len(group) > 1:
            who = " and ".join(f"{e.origin} ('{e.entry_point}')" for e in group)
            entry = Entry(
                entry.name, entry.role, entry.target, entry.origin, entry.entry_point,
                f"{len(group)} distributions offer {key[0]}.{key[1]}: {who}; uninstall all but one, or name "
                "the class by its module path (package.module:Class)",
            )
        merged[key] = entry
    return merged


def plugin_warnings() -> list[str]:
    """One line per plugin entry point that is not used as declared: shadowed by a built-in,
    offered by two distributions, or ignored (a malformed name)."""
    found, warnings = _discover()
    lines = list(warnings)
    for (role, name), group in sorted(found.items()):
        if (role, name) in _ENTRIES:
            lines += [
                f"{e.origin}: entry point '{e.entry_point}' is shadowed by the built-in {role} teacher '{name}' "
                "(built-ins win): the plugin's teacher needs a name of its own (its entry point and class `name`)"
                for e in group
            ]
        elif len(group) > 1:
            lines.append(f"{role} teacher '{name}' is unusable: " + (_plugin_entries()[(role, name)].error or ""))
    return lines


def _warn_if_shadowing(role: str, name: str) -> None:
    """Log, once per process, that the built-in ``name`` hides a plugin of the same name."""
    if (role, name) in _warned:
        return
    group = _discover()[0].get((role, name))
    if group:
        _warned.add((role, name))
        for e in group:
            log.warning(
                "%s teacher '%s' is the built-in; %s's entry point '%s' is shadowed (built-ins win: the plugin's "
                "teacher needs a name of its own)", role, name, e.origin, e.entry_point,
            )


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """Split a spec into its name and raw option strings: ``NAME[:key=value,...]`` gives NAME;
    ``package.module:Class[:key=value,...]`` (a name part with a ``.``) gives
    ``"package.module:Class"``, which :func:`lookup` reads as a module path."""
    name, _, rest = spec.strip().partition(":")
    name = name.strip()
    if not name:
        raise ConfigError(f"empty teacher spec {spec!r}: expected NAME or NAME:key=value,...")
    if "." in name:  # a module path: teacher names never contain '.'
        class_name, _, rest = rest.partition(":")
        name = f"{name}:{class_name.strip()}"
        if not _TARGET.match(name):
            raise ConfigError(
                f"teacher spec {spec!r}: a name with a '.' is a module path; expected "
                "package.module:Class or package.module:Class:key=value,..."
            )
    raw: dict[str, str] = {}
    if rest:
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            if not eq or not key.strip():
                hint = ""
                if ":" not in name and re.fullmatch(_DOTTED, item.strip()):
                    hint = " (a class by module path needs a package: package.module:Class)"
                raise ConfigError(f"teacher spec {spec!r}: expected key=value, got {item!r}{hint}")
            raw[key.strip()] = value.strip()
    return name, raw


def resolve(role: str, spec: str) -> tuple[type[Teacher], dict[str, Any]]:
    """The adapter class for a spec, with its options parsed, typed and defaulted."""
    name, raw = parse_spec(spec)
    cls = lookup(role, name).load_class()
    # The strings are parsed and checked (type, range, choices) by the class's own declarations,
    # the same code that checks a teacher built directly; required options are checked when the
    # teacher is built.
    return cls, cls.check_options(raw, require=False)


def build(role: str, spec: str, device: str = "cpu") -> Teacher:
    """Instantiate the teacher a spec names (loads its model, if it has one)."""
    cls, options = resolve(role, spec)
    teacher = cls(device=device, **options)
    expected = DepthTeacher if role == DEPTH else Segmenter
    if not isinstance(teacher, expected):
        raise TypeError(f"{cls.__name__} is registered as a {role} teacher but is not a {expected.__name__}")
    return teacher


def build_depth(spec: str, device: str = "cpu") -> DepthTeacher:
    return build(DEPTH, spec, device)  # type: ignore[return-value]


def build_segmenter(spec: str, device: str = "cpu") -> Segmenter:
    return build(SEGMENTER, spec, device)  # type: ignore[return-value]


# labelgen's own synthetic sequences (labelgen.synthetic) say so in their seqinfo.ini:
#     [labelgen]
#     synthetic = true
# configparser ignores the extra section everywhere else, so the marker survives copies of the
# folder and costs real datasets nothing.
SYNTHETIC_SECTION = "labelgen"
SYNTHETIC_KEY = "synthetic"


def is_synthetic(sequence_dir: Path | str) -> bool:
    """True when ``sequence_dir``'s seqinfo.ini carries labelgen's synthetic-data marker."""
    import configparser

    parser = configparser.ConfigParser(interpolation=None)
    try:
        parser.read_string(Path(sequence_dir, "seqinfo.ini").read_text(encoding="utf-8-sig"))
        return parser.getboolean(SYNTHETIC_SECTION, SYNTHETIC_KEY, fallback=False)
    except (OSError, UnicodeDecodeError, ValueError, configparser.Error):
        return False


def stand_in_warning(
    depth_teacher: Teacher | type[Teacher],
    segmenter: Teacher | type[Teacher],
    sequences: Iterable[Any] = (),
) -> str | None:
    """The line to log when a run labels real data with stand-in teachers, or None.

    ``sequences`` are the sequences to label (``Sequence`` objects or their folders): None when
    no teacher is a stand-in, or when every sequence is labelgen's synthetic data (see
    :func:`is_synthetic`), where stand-ins are the point. Without sequences, stand-ins warn.
    """
    stand_ins = [
        f"{role} '{teacher.name}'"
        for role, teacher in (("depth", depth_teacher), ("segmenter", segmenter))
        if getattr(teacher, "stand_in", False)
    ]
    if not stand_ins:
        return None
    dirs = [Path(getattr(seq, "path", seq)) for seq in sequences]
    if dirs and all(is_synthetic(d) for d in dirs):
        return None
    real = {role: ", ".join(_real_teachers(role)) for role in (DEPTH, SEGMENTER)}
    return (
        f"stand-in teacher(s) {' and '.join(stand_ins)}: these labels are CPU approximations, not the "
        "paper's teachers' labels (fine to test a pipeline, not to train on); real teachers: "
        f"--depth {real[DEPTH] or 'none'}, --segmenter {real[SEGMENTER] or 'none'}"
    )


def _real_teachers(role: str) -> list[str]:
    """The names of the teachers of ``role`` that are not stand-ins (broken plugins left out)."""
    real = []
    for entry in entries(role):
        try:
            cls = entry.load_class()
        except ConfigError:
            continue
        if not cls.stand_in:
            real.append(entry.name)
    return real
