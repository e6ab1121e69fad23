"""``SleepySegmenter``: the whole box as the mask, after sleeping a fixed time per frame.

The kill tests need a run that is slow in wall time, predictably, whatever the machine: GrabCut
made it slow by burning CPU, so its length depended on the machine and its load. This one sleeps
(no CPU), so a shard of F frames takes at least F * ``seconds``.

With ``LABELGEN_TEST_PROGRESS`` set to a file name in its environment, it appends one line per
frame it has segmented: a test reads there how far the run is, and so sends a signal at a
known frame instead of after a guessed delay. The file is named by the
environment, not an option, so that the teacher spec (and the shards' configuration) is the same
in every run of a test.
"""

from __future__ import annotations

import os
import signal
import time

from teachers.base import MaskSet, Option, SegmentRequest
from teachers.segment.simple import BoxSegmenter

PROGRESS_ENV = "LABELGEN_TEST_PROGRESS"
DIE_ONCE_ENV = "LABELGEN_TEST_DIE_ONCE"
PIDS_ENV = "LABELGEN_TEST_PIDS"


class SleepySegmenter(BoxSegmenter):
    """The ``box`` segmenter's masks, ``seconds`` late per frame."""

    name = "sleepy"
    description = "TEST STAND-IN: the whole box as the mask, after sleeping a fixed time per frame"
    stand_in = True
    options = {
        "seconds": Option(float, 0.05, "sleep per frame", min=0.0, affects_labels=False),
    }

    def __init__(self, device: str = "cpu", **options) -> None:
        super().__init__(device, **options)
        self._progress = os.environ.get(PROGRESS_ENV) or None

    def _segment(self, request: SegmentRequest) -> MaskSet:
        time.sleep(self.config["seconds"])
        masks = super()._segment(request)
        if self._progress is not None:
            with open(self._progress, "a", encoding="utf-8") as f:  # one short append: a whole line
                f.write(f"{request.image_path.name}\n")
        return masks



class DyingSegmenter(SleepySegmenter):
    """The sleepy segmenter, but the process that reaches frame ``die_at`` first is SIGKILLed there
    (as the OOM killer or a lost node would end it): once per file named by ``LABELGEN_TEST_DIE_ONCE``,
    which the dying process creates. With ``LABELGEN_TEST_PIDS`` set, each instance appends its
    process id there, so a test can check that every process a run started is gone."""

    name = "dying"
    description = "TEST STAND-IN: the sleepy segmenter, whose first process to reach frame die_at is killed"
    options = {
        **SleepySegmenter.options,
        "die_at": Option(int, 3, "the frame (1-based count in this process) at which to die", min=1, affects_labels=False),
    }

    def __init__(self, device: str = "cpu", **options) -> None:
        super().__init__(device, **options)
        self._count = 0
        pids = os.environ.get(PIDS_ENV)
        if pids:
            with open(pids, "a", encoding="utf-8") as f:
                f.write(f"{os.getpid()}\n")

    def _segment(self, request: SegmentRequest) -> MaskSet:
        self._count += 1
        marker = os.environ.get(DIE_ONCE_ENV)
        if marker and self._count == self.config["die_at"]:
            try:
                fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                pass  # someone died already: live
            else:
                os.write(fd, f"{os.getpid()} {request.image_path.name}\n".encode())
                os.close(fd)
                os.kill(os.getpid(), signal.SIGKILL)
        return super()._segment(request)
