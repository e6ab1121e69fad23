"""Video Depth Anything: labelgen's own implementation of the network and its long-video inference.

``VideoDepthAnything`` (the torch module) is imported lazily, so that importing the adapter to
list the teacher's options does not import torch.
"""

from __future__ import annotations

from typing import Any

__all__ = ["VideoDepthAnything"]


def __getattr__(name: str) -> Any:
    if name == "VideoDepthAnything":
        from teachers.depth.vda.model import VideoDepthAnything

        return VideoDepthAnything
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
