"""labelgen: offline teacher labels (soft instance depth, dense teacher features) for depth-aware MOT.

Data flow: :mod:`labelgen.mot` (sequences) -> :mod:`labelgen.windows` -> :mod:`teachers`
-> :mod:`labelgen.labels` -> :mod:`labelgen.shard` (HDF5 shards, schema in ``schemas/``).
"""

__version__ = "0.1.0"

from labelgen.errors import ConfigError, DataError, LabelgenError, ShardError  # noqa: E402
from labelgen.shard.reader import Shard, open_shard  # noqa: E402


def __getattr__(name: str):
    # The pipeline pulls in the teacher registry; import it only when asked for.
    if name in ("RunConfig", "run_dataset", "label_sequence"):
        from labelgen import pipeline

        return getattr(pipeline, name)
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
