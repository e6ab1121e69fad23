"""Errors that reach the user: each names the file (and line) at fault.

``LabelgenError``, ``DataError`` and ``ConfigError`` are :mod:`teachers.errors`'s (teachers raise
them too); the pipeline's own build on them."""

from __future__ import annotations

from teachers.errors import ConfigError, DataError, LabelgenError


class ShardError(LabelgenError):
    """A shard that does not follow the schema."""


__all__ = ["LabelgenError", "DataError", "ConfigError", "ShardError"]
