"""The ``default`` profile: labelgen's own conventions.

Windows of B frames every S (``--window``, ``--stride``) run through the depth teacher and are
stitched into one depth per frame (:mod:`labelgen.windows`), with the official preprocessing of
each teacher; the segmenter's masks are cut to their box, contested pixels go to the nearest
instance; one label per frame and box (:mod:`labelgen.labels`), computed on the host or on the
teacher's device (``--labels-on``). The label job itself is :mod:`labelgen.engine`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from labelgen.profiles.base import Profile
from labelgen.windows import check_window_stride

if TYPE_CHECKING:
    from labelgen.pipeline import RunConfig

NAME = "default"
#: Where the per-instance labels are computed (``--labels-on``): ``host`` numpy on the CPU; ``device``
#: torch on the depth teacher's device (depth and masks stay there); ``auto`` device when that is CUDA.
LABELS_ON = ("auto", "host", "device")


class DefaultProfile(Profile):
    name = NAME
    summary = ("labelgen's B/S windows stitched into one depth per frame, official VDA preprocessing, masks cut to "
               "their box")
    reads = frozenset({"window", "stride", "keep_overlaps", "labels_on"})
    why_not = "it runs labelgen's windows of --window frames every --stride, stitched into one depth per frame"

    def check(self, config: "RunConfig") -> None:
        check_window_stride(config.window, config.stride)
