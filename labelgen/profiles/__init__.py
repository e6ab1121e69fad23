"""Labelling profiles: which conventions a shard's supervision follows.

* ``default``: labelgen's sliding windows (B, S) stitched into one depth per frame, official
  Video Depth Anything preprocessing, masks cut to their box, per-frame labels
  (:mod:`labelgen.profiles.default`).
* ``deptr-mot``: exactly what the DepTR-MOT training code computes online, per training clip
  (:mod:`labelgen.profiles.deptr_mot`).

Each profile declares the run options it reads (:mod:`labelgen.profiles.base`): an option the
chosen profile does not read is refused, naming what reads it.
"""

from __future__ import annotations

from labelgen.errors import ConfigError
from labelgen.profiles.base import Profile, check_options_read
from labelgen.profiles.default import DefaultProfile
from labelgen.profiles.deptr_mot import DeptrMotProfile

_REGISTRY: dict[str, Profile] = {p.name: p for p in (DefaultProfile(), DeptrMotProfile())}
#: The profile names, in the order --help lists them.
PROFILES = tuple(_REGISTRY)


def get_profile(name: str) -> Profile:
    """The profile called ``name``, or a ConfigError listing the known ones."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ConfigError(f"unknown profile {name!r}; choose from {', '.join(PROFILES)}") from None


def all_profiles() -> list[Profile]:
    return list(_REGISTRY.values())


__all__ = ["PROFILES", "Profile", "all_profiles", "check_options_read", "get_profile"]
