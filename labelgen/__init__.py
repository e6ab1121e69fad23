"""labelgen: offline teacher labels (soft instance depth, dense teacher features) for depth-aware MOT.

Data flow: :mod:`labelgen.mot` (sequences) -> :mod:`labelgen.windows` -> :mod:`teachers`
-> :mod:`labelgen.labels` -> :mod:`labelgen.shard` (HDF5 shards, schema in ``schemas/``).
"""

__version__ = "0.1.0"

from labelgen.errors import ConfigError, DataError, LabelgenError, ShardError  # noqa: E402

_LAZY = {
    "open_shard": "labelgen.shard.reader",
    "Shard": "labelgen.shard.reader",
    "RunConfig": "labelgen.pipeline",
    "run_dataset": "labelgen.pipeline",
    "label_sequence": "labelgen.pipeline",
}


def __getattr__(name: str):
    # Imported on first use: `teachers` builds on labelgen's small modules (errors, checks),
    # and the shard/pipeline modules build on `teachers`.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'labelgen' has no attribute {name!r}")


__all__ = [
    "ConfigError",
    "DataError",
    "LabelgenError",
    "RunConfig",
    "Shard",
    "ShardError",
    "label_sequence",
    "open_shard",
    "run_dataset",
    "__version__",
]
