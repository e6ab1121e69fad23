"""The label job's Python API, for scripts and notebooks: a small facade over :mod:`labelgen.run`.

::

    from labelgen.pipeline import RunConfig, run_dataset
    from labelgen.profiles.default import DefaultProfile

    run_dataset("tests/data/MOT17-mini", "shards", RunConfig(depth="groundplane", profile=DefaultProfile(window=8)))

``run_dataset`` is what ``labelgen run`` calls; ``label_sequence`` labels one opened sequence with
teachers you built. What decides a shard's content is :class:`RunConfig` (with its profile), how
the run goes :class:`RunOptions`.
"""

from labelgen.profiles.default import LABELS_ON, DefaultProfile, label_device
from labelgen.profiles.deptr_mot import DeptrMotProfile
from labelgen.run.config import RayOptions, RunConfig, RunOptions
from labelgen.run.driver import run_dataset
from labelgen.run.freshness import ShardState, shard_name, shard_state
from labelgen.run.job import RunSummary, SequenceResult, label_sequence, summary_dict

__all__ = [
    "LABELS_ON", "DefaultProfile", "DeptrMotProfile", "RayOptions", "RunConfig", "RunOptions", "RunSummary",
    "SequenceResult", "ShardState", "label_device", "label_sequence", "run_dataset", "shard_name", "shard_state",
    "summary_dict",
]
