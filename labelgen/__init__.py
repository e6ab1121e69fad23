"""labelgen: offline teacher labels (soft instance depth, dense teacher features) for depth-aware MOT.

Data flow: :mod:`labelgen.mot` (sequences) -> :mod:`labelgen.windows` -> :mod:`teachers`
-> :mod:`labelgen.labels` -> :mod:`labelgen.shard` (HDF5 shards, schema in ``schemas/``).

``labelgen`` builds on :mod:`teachers` (the lower layer, which never imports labelgen). The
package itself exports only what a notebook reading shards needs (h5py and numpy, no torch);
the label job is :mod:`labelgen.pipeline` (``RunConfig``, ``run_dataset``, ``label_sequence``).
"""

__version__ = "0.1.0"

from labelgen.errors import ConfigError, DataError, LabelgenError, ShardError  # noqa: E402
from labelgen.shard.reader import Shard, open_shard  # noqa: E402

__all__ = [
    "ConfigError",
    "DataError",
    "LabelgenError",
    "Shard",
    "ShardError",
    "open_shard",
    "__version__",
]
