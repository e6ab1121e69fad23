"""The frames of one sequence into its shard, counted once: what every profile's label job writes through."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from labelgen.labels import InstanceLabels, NormSampler, count_flagged
from labelgen.mot.sequence import Frame, Sequence


class FrameSink:
    """Writes frames in order into ``writer`` (a :class:`labelgen.shard.writer.ShardWriter`) and keeps
    the accounting every profile needs: frames, instances, flagged instances, the normalisation
    sample (:class:`labelgen.labels.NormSampler`), and ``on_frame`` (progress) after each frame."""

    def __init__(self, writer: Any, seq: Sequence, on_frame: Callable[[], None] | None = None) -> None:
        self.writer, self.seq, self.on_frame = writer, seq, on_frame
        self.norm = NormSampler()
        self.frames = self.instances = self.flagged = 0

    def add_frame(self, frame: Frame, labels: InstanceLabels, sample: np.ndarray, depth: np.ndarray | None = None,
                  features: dict[str, tuple[np.ndarray, float]] | None = None) -> None:
        """Frame ``frame``'s labels (one row per box), its normalisation sample
        (:func:`labelgen.labels.norm_sample`), and optionally its depth map and feature maps
        ``name -> ((C, h, w), stride)``."""
        self.writer.add_frame(frame.frame, str(frame.image_path.relative_to(self.seq.path)), frame.boxes, labels,
                              depth=depth, features=features)
        self.norm.add(sample)
        self.frames += 1
        self.instances += len(frame.boxes)
        self.flagged += count_flagged(labels.flags)
        if self.on_frame is not None:
            self.on_frame()
