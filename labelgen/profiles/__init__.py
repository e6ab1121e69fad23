"""Labelling profiles: which conventions a shard's supervision follows.

* ``default``: labelgen's sliding windows (B, S) stitched into one depth per frame, official
  Video Depth Anything preprocessing, masks cut to their box, per-frame labels
  (:mod:`labelgen.profiles.default`).
* ``deptr-mot``: exactly what the DepTR-MOT training code computes online, per training clip
  (:mod:`labelgen.profiles.deptr_mot`).

A profile is one class (:class:`labelgen.profiles.base.Profile`): its settings are the options it
reads; the registry (:mod:`labelgen.profiles.registry`) finds built-ins and installed plugins.
Importing this package imports no profile module.
"""

from labelgen.profiles.registry import profile_class, profile_names

__all__ = ["profile_class", "profile_names"]
