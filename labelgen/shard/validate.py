"""``labelgen validate``: check a shard against its schema (schemas/shard_v<N>.json).

Three levels, each including the one before (schemas/shard_v2.md, "Validation"): the structure
(:mod:`labelgen.shard.layout`), the contents and, with ``deep``, every chunk and the value ranges
(:mod:`labelgen.shard.contents`).
"""

from __future__ import annotations

from pathlib import Path

from labelgen.errors import ShardError
from labelgen.shard.contents import content_errors, deep_errors
from labelgen.shard.hdf5 import open_hdf5
from labelgen.shard.encoding import FEATURE_ENCODING_DTYPES, feature_scale_path
from labelgen.shard.layout import READ_ERRORS, structure_errors

__all__ = ["FEATURE_ENCODING_DTYPES", "READ_ERRORS", "content_errors", "deep_errors", "feature_scale_path",
           "structure_errors", "validate_shard"]


# ---------------------------------------------------------------------------------- entry point


def validate_shard(path: str | Path, deep: bool = False) -> list[str]:
    """Every way ``path`` departs from its schema, as messages (empty = valid).

    ``deep=True`` (``labelgen validate --deep``) also reads every chunk of every dataset and
    checks value ranges and cross-dataset consistency (:func:`deep_errors`). Never raises for a
    bad file.
    """
    path = Path(path)
    try:
        f = open_hdf5(path)
    except ShardError as exc:
        return [str(exc)]
    with f:
        errors = structure_errors(f)
        if errors:
            return errors
        errors += content_errors(f)
        if deep:
            errors += deep_errors(f)
        return errors
