"""The errors every layer raises to the user: each names the file (and line) at fault.

They live here, in the lowest layer, because teachers raise them too (a bad option, a missing
depth map); :mod:`labelgen.errors` re-exports them and adds the pipeline's own.
"""

from __future__ import annotations

from pathlib import Path


class LabelgenError(Exception):
    """Base class: an error with a message meant for the user, no traceback needed."""


class DataError(LabelgenError):
    """Bad input data, located by file and optionally line number (1-based)."""

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.path = Path(path) if path is not None else None
        self.line = line
        self.reason = message
        where = ""
        if self.path is not None:
            where = f"{self.path}:{line}: " if line is not None else f"{self.path}: "
        super().__init__(where + message)


class ConfigError(LabelgenError):
    """A bad option, teacher spec or command-line combination."""
