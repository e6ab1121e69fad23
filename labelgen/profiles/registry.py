"""The one registry of labelling profiles: built-ins by module path, plugins by entry point.

A profile is one class (a :class:`labelgen.profiles.base.Profile` subclass) in one module. The
built-ins are named here as ``module:Class``; an installed distribution adds a profile with an
entry point in the group ``labelgen.profiles`` whose name is the profile's name::

    [project.entry-points."labelgen.profiles"]
    "my-trainer" = "my_package.profile:MyTrainerProfile"

Listing the names (``--profile`` choices, the validator's check of a shard's ``profile``
attribute) reads the installed metadata only; a profile's module is imported when it is used.
A built-in wins over a plugin of the same name; a broken plugin is a ConfigError naming its
distribution when it is used, and breaks nothing else.
"""

from __future__ import annotations

import importlib
from functools import lru_cache
from importlib import metadata
from typing import TYPE_CHECKING, Any

from labelgen.errors import ConfigError

if TYPE_CHECKING:  # (never imported here: the shard layer reads this registry)
    from labelgen.profiles.base import Profile

ENTRY_POINT_GROUP = "labelgen.profiles"
BUILT_IN: dict[str, str] = {
    "default": "labelgen.profiles.default:DefaultProfile",
    "deptr-mot": "labelgen.profiles.deptr_mot:DeptrMotProfile",
}


@lru_cache(maxsize=1)
def _plugins() -> dict[str, tuple[str, str]]:
    """name -> (module:Class, "plugin DIST VERSION") of the installed entry points (built-in names left out)."""
    found: dict[str, tuple[str, str]] = {}
    for point in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if point.name in BUILT_IN:
            continue
        dist = getattr(point, "dist", None)
        origin = f"plugin {dist.name} {dist.version}" if dist is not None else "plugin"
        found[point.name] = (point.value, origin)
    return found


def profile_names() -> tuple[str, ...]:
    """Every profile's name: the built-ins, then the installed plugins' (sorted). Imports none."""
    return (*BUILT_IN, *sorted(_plugins()))


def refresh() -> None:
    """Forget the installed entry points (after installing a plugin in this process)."""
    _plugins.cache_clear()


def profile_class(name: str) -> "type[Profile]":
    """The class of the profile called ``name``, or a ConfigError (unknown, or a broken plugin).
    (Whether it is a Profile is checked where profiles are built: :func:`labelgen.profiles.base.get_profile`.)"""
    if name in BUILT_IN:
        target, origin = BUILT_IN[name], "built-in"
    elif name in _plugins():
        target, origin = _plugins()[name]
    else:
        raise ConfigError(f"unknown profile {name!r}; choose from {', '.join(profile_names())}")
    cls = _load(target, f"profile {name!r} ({origin}, {target})")
    if not isinstance(cls, type) or getattr(cls, "name", None) != name or not callable(getattr(cls, "label", None)):
        raise ConfigError(
            f"profile {name!r} ({origin}, {target}) is broken: expected a labelgen.profiles.base.Profile subclass "
            f"whose name is {name!r}"
        )
    return cls


def profile_schema(name: str) -> dict[str, Any]:
    """The shard-schema section of a plugin profile: what its shards add to the common layout, as
    ``{"attributes": {...}, "groups": {...}, "datasets": {...}}`` in schemas/shard_v2.json's terms
    (the class attribute ``schema_section`` of its class; {} when it adds nothing). The built-ins'
    sections are in the schema file itself, marked with their profile's name."""
    if name in BUILT_IN or name not in _plugins():
        return {}
    section = getattr(profile_class(name), "schema_section", None) or {}
    if not isinstance(section, dict):
        raise ConfigError(f"profile {name!r}: schema_section must be a dict, got {type(section).__name__}")
    return section


def _load(target: str, what: str) -> Any:
    module_name, _, attr = target.partition(":")
    try:
        return getattr(importlib.import_module(module_name), attr)
    except Exception as exc:  # noqa: BLE001 - whatever a plugin raises on import is its own failure
        raise ConfigError(f"{what} is broken: {type(exc).__name__}: {exc}") from None
