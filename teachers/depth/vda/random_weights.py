"""The ``vda-random`` stand-in: the Video Depth Anything network with random (seeded) weights.

It runs labelgen's own VDA code exactly as ``vda`` does (preprocessing, trainer clips, feature maps
``layer_1`` .. ``layer_4`` at their strides), so a newcomer can make and read a deptr-mot shard
offline, and tests can exercise the model path; but no checkpoint is loaded, so its depth and
features mean nothing. It is a stand-in, and every shard and listing says so.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Mapping

from teachers.base import Option
from teachers.depth.vda.adapter import VideoDepthAnythingTeacher

if TYPE_CHECKING:
    from teachers.depth.vda.model import VideoDepthAnything


class RandomVideoDepthAnything(VideoDepthAnythingTeacher):
    """Video Depth Anything with weights drawn from torch's default initialisation under ``seed``."""

    name = "vda-random"
    description = ("STAND-IN: the Video Depth Anything network with RANDOM weights (seeded): the real model code, "
                   "meaningless depth and features (relative disparity)")
    stand_in = True
    options: ClassVar[Mapping[str, Option]] = {
        key: opt for key, opt in VideoDepthAnythingTeacher.options.items() if key not in ("checkpoint", "metric")
    } | {"seed": Option(int, 1, "seed of the random weights (the same seed gives the same network; seeds 0 and 4 give "
                                 "an all-zero depth, the head's final ReLU)", min=0)}

    def _build_model(self) -> "VideoDepthAnything":
        import torch

        from teachers.depth.vda.model import VideoDepthAnything

        with torch.random.fork_rng(devices=[]):  # leaves the caller's random state alone
            torch.manual_seed(int(self.config["seed"]))
            model = VideoDepthAnything.from_config(self.config["size"])
        return model.float().to(self._torch_device).eval()
