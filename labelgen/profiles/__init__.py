"""Labelling profiles: which conventions a shard's supervision follows.

* ``default``: labelgen's sliding windows (B, S) stitched into one depth per frame, official
  Video Depth Anything preprocessing, masks cut to their box, per-frame labels
  (:mod:`labelgen.pipeline`).
* ``deptr-mot``: exactly what the DepTR-MOT training code computes online, per training clip
  (:mod:`labelgen.profiles.deptr_mot`).
"""

PROFILES = ("default", "deptr-mot")
