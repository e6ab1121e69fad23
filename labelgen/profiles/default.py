"""The ``default`` profile: labelgen's own conventions.

Windows of B frames every S (``--window``, ``--stride``) run through the depth teacher and are
stitched into one depth per frame (:mod:`labelgen.windows`), with the official preprocessing of
each teacher; the segmenter's masks are cut to their box, contested pixels go to the nearest
instance; one label per frame and box (:mod:`labelgen.labels`), computed on the host or on the
teacher's device (``--labels-on``). The stages run overlapped in :mod:`labelgen.engine`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from labelgen.errors import ConfigError
from labelgen.profiles.base import LabelTask, Profile, check_choice, option
from labelgen.shard.frames import FrameSink
from labelgen.windows import Stitcher, check_window_stride, plan_label_windows
from teachers.base import DepthTeacher

NAME = "default"
#: Where the per-instance labels are computed (``--labels-on``): ``host`` numpy on the CPU; ``device``
#: torch on the depth teacher's device (depth and masks stay there); ``auto`` device when that is CUDA.
LABELS_ON = ("auto", "host", "device")


@dataclass(frozen=True)
class DefaultProfile(Profile):
    """B/S windows stitched into one depth per frame; the settings are the options it reads."""

    name: ClassVar[str] = NAME
    summary: ClassVar[str] = ("labelgen's B/S windows stitched into one depth per frame, official VDA preprocessing, "
                              "masks cut to their box")
    why_not: ClassVar[str] = "it runs labelgen's windows of --window frames every --stride, stitched into one depth per frame"

    window: int = option(8, "--window", "Frames per depth-teacher window (B).")
    stride: int = option(4, "--stride", "Frames between window starts (S). Per-frame stand-ins (--depth file, "
                                        "groundplane) run windows side by side (S = B): overlap would only repeat their work.")
    keep_overlaps: bool = option(False, "--keep-overlaps",
                                 "Let overlapping masks share pixels (default: the nearest instance takes them).")
    labels_on: str = option(
        "auto", "--labels-on",
        "Where the per-instance labels are computed. host: numpy on the CPU. device: torch on the depth teacher's "
        "device, where its depth and the segmenter's masks stay (only labels, features and --save-depth maps are "
        "copied back). auto: device with --device cuda, else host. Both give the same labels to float rounding (1e-5).",
        hashed=False, choices=LABELS_ON,
    )

    def check(self) -> None:
        check_window_stride(self.window, self.stride)
        check_choice(self.labels_on, self.option_specs()["labels_on"][1], self.name)

    def _label(self, task: LabelTask, sink: FrameSink) -> dict[str, Any]:
        from labelgen import engine

        teacher = task.depth_teacher
        window, stride, policy = check_window(teacher, self.window, self.stride)
        contract = teacher.contract  # features it lacks are refused by its predict(), at the first window
        job = engine.Job(
            task.seq, teacher, task.segmenter, plan_label_windows(task.seq.num_frames, window, stride, policy),
            Stitcher(contract.kind, teacher_aligns=contract.aligns_windows),
            features=tuple(task.features),
            feature_strides={name: contract.features[name] for name in task.features if name in contract.features},
            save_depth=task.save_depth, keep_overlaps=self.keep_overlaps,
            label_device=label_device(self.labels_on, teacher.device),
        )
        engine.run(job, sink, overlap=task.overlap, decode_workers=task.decode_workers)
        return {
            "window": window,
            "stride": stride,
            "window_scale": np.asarray(job.stitcher.scales, np.float64),
            "window_shift": np.asarray(job.stitcher.shifts, np.float64),
            "label_device": job.label_device or "host",
        }


def check_window(teacher: DepthTeacher, window: int, stride: int) -> tuple[int, int, str]:
    """The (window, stride, policy) to plan the sequence's windows with, from the teacher's contract,
    or a ConfigError naming --window/--stride before any frame is read. (Each call's window is
    checked again by :meth:`DepthTeacher.predict`.)"""
    contract = teacher.contract
    check_window_stride(window, stride)  # before per-frame teachers replace the stride
    if contract.required_window is not None:
        need = contract.required_window
        if (window, stride) != need:
            raise ConfigError(
                f"depth teacher '{teacher.name}' in this mode runs windows of {need[0]} with stride {need[1]}; "
                f"got --window {window} --stride {stride}"
            )
        return window, stride, "pad" if contract.aligns_windows else "cover"
    if window > contract.max_window:
        raise ConfigError(
            f"--window {window} is longer than depth teacher '{teacher.name}' accepts (at most {contract.max_window} frames)"
        )
    if contract.frames_are_independent:
        # Each frame's depth depends on that frame alone: overlapping windows would predict
        # the shared frames again and blend identical maps. Windows side by side (the shard
        # records this stride).
        return window, window, "cover"
    return window, stride, "cover"


def label_device(labels_on: str, teacher_device: str) -> str | None:
    """The torch device the engine computes labels on (``Job.label_device``), None for the host."""
    if labels_on not in LABELS_ON:
        raise ConfigError(f"unknown --labels-on {labels_on!r}; choose from {', '.join(LABELS_ON)}")
    if labels_on == "host" or (labels_on == "auto" and not str(teacher_device).startswith("cuda")):
        return None
    return str(teacher_device)
