"""Teacher adapters for labelgen: depth teachers and box-prompted segmenters.

Adapters are registered by name in :mod:`teachers.registry`; heavy model code is imported
only when an adapter is built.
"""

from teachers.base import (
    DepthContract,
    DepthKind,
    DepthPrediction,
    DepthTeacher,
    FeatureMap,
    MaskSet,
    Option,
    SegmentRequest,
    Segmenter,
    WindowInput,
)

__all__ = [
    "DepthContract",
    "DepthKind",
    "DepthPrediction",
    "DepthTeacher",
    "FeatureMap",
    "MaskSet",
    "Option",
    "SegmentRequest",
    "Segmenter",
    "WindowInput",
]
