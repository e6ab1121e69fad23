"""The shard contract: one machine-readable schema per version (``shard_v<N>.json``) with a
human page beside it (``shard_v<N>.md``). ``labelgen validate`` checks shards against it."""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

SCHEMA_DIR = Path(__file__).resolve().parent
CURRENT_VERSION = 2
SUPPORTED_VERSIONS = (1, 2)
#: The profile of a shard whose ``profile`` attribute is absent (every v1 shard): the generic layout.
GENERIC_PROFILE = "default"


@lru_cache(maxsize=None)
def load_schema(version: int = CURRENT_VERSION) -> dict:
    """The parsed schema of a shard layout version."""
    path = SCHEMA_DIR / f"shard_v{version}.json"
    if not path.is_file():
        known = sorted(int(p.stem.removeprefix("shard_v")) for p in SCHEMA_DIR.glob("shard_v*.json"))
        raise ValueError(f"no schema for shard version {version}; known versions: {known}")
    return json.loads(path.read_text())
