"""HDF5 shards: writer, reader (``open_shard``) and validator, following schemas/shard_v2.json (and v1)."""

from labelgen.shard.reader import Shard, Table, open_shard
from labelgen.shard.validate import validate_shard
from labelgen.shard.writer import ShardWriter

__all__ = ["Shard", "ShardWriter", "Table", "open_shard", "validate_shard"]
