"""Teacher options: one ``key=value`` of a teacher spec, with what a valid value is (:class:`Option`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from teachers.errors import ConfigError

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


def _number_text(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


@dataclass(frozen=True)
class Option:
    """One ``key=value`` option of a teacher spec, with what a valid value is.

    ``type`` is str, int, float, bool or Path. ``default`` is used when the option is not given;
    ``None`` as a default means "not set" (the adapter decides, e.g. ``file`` depth's ``scale``)
    unless ``required`` is set, in which case construction refuses a teacher without it.
    Numbers are checked against ``min``/``max`` (inclusive unless ``min_exclusive``/
    ``max_exclusive``), strings against ``choices``; ``check`` is any further predicate on the
    typed value, ``check_text`` what it demands (completing "must be ..."). Every refused value
    is a ConfigError ``teacher 'NAME': option KEY=VALUE must be ...``.
    """

    type: type  # str, int, float, bool or Path
    default: Any
    help: str
    choices: tuple[str, ...] | None = None
    min: float | None = None
    max: float | None = None
    min_exclusive: bool = False
    max_exclusive: bool = False
    check: Callable[[Any], bool] | None = None
    check_text: str = ""
    required: bool = False
    # False for options that change speed or memory only (batch sizes): they stay out of the run's
    # config_hash, so changing them does not redo shards.
    affects_labels: bool = True

    @property
    def placeholder(self) -> str:
        """How a value is named in messages: PATH, INT, FLOAT, BOOL, STR."""
        return "PATH" if self.type is Path else self.type.__name__.upper()

    def constraint(self) -> str:
        """What a valid value is, completing "must be ...", or "" when any value of the type is."""
        parts = []
        if self.choices is not None:
            parts.append(f"one of {', '.join(self.choices)}")
        if self.min is not None and self.max is not None:
            left, right = "(" if self.min_exclusive else "[", ")" if self.max_exclusive else "]"
            parts.append(f"in {left}{_number_text(self.min)}, {_number_text(self.max)}{right}")
        elif self.min is not None:
            parts.append(f"{'>' if self.min_exclusive else '>='} {_number_text(self.min)}")
        elif self.max is not None:
            parts.append(f"{'<' if self.max_exclusive else '<='} {_number_text(self.max)}")
        if self.check is not None and self.check_text:
            parts.append(self.check_text)
        return " and ".join(parts)

    def _refuse(self, key: str, shown: str, owner: str, must: str) -> Exception:

        return ConfigError(f"teacher '{owner}': option {key}={shown} must be {must}")

    def parse(self, key: str, raw: str, owner: str) -> Any:
        """A spec's raw string -> the typed, checked value."""
        return self.coerce(key, raw, owner)

    def coerce(self, key: str, value: Any, owner: str) -> Any:
        """A given value (a spec's string, or a Python value passed to the constructor) -> the
        typed value, checked against the declared range/choices/predicate."""
        import numbers
        import os

        raw_string = isinstance(value, str)
        shown = repr(value)
        if value is None:
            if self.default is None:  # "not set" (a required option is checked by Teacher.check_options)
                return None
            raise self._refuse(key, "None", owner, self._type_text())
        if self.type is bool:
            if isinstance(value, (bool, np.bool_)):
                typed: Any = bool(value)
            elif raw_string and value.strip().lower() in _TRUE + _FALSE:
                typed = value.strip().lower() in _TRUE
            else:
                raise self._refuse(key, shown, owner, self._type_text())
        elif self.type is int:
            typed = None
            if raw_string:
                try:
                    typed = int(value.strip())
                except ValueError:
                    pass
            elif isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)):
                typed = int(value)
            elif isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) and float(value).is_integer():
                typed = int(value)
            if typed is None:
                raise self._refuse(key, shown, owner, self._type_text())
            shown = value.strip() if raw_string else str(value)
        elif self.type is float:
            typed = None
            if raw_string:
                try:
                    typed = float(value.strip())
                except ValueError:
                    pass
            elif isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
                typed = float(value)
            if typed is None:
                raise self._refuse(key, shown, owner, self._type_text())
            shown = value.strip() if raw_string else str(value)
            if not np.isfinite(typed):
                raise self._refuse(key, shown, owner, "a finite number")
        elif self.type is Path:
            if not isinstance(value, (str, os.PathLike)):
                raise self._refuse(key, shown, owner, self._type_text())
            typed = Path(value).expanduser()
            shown = str(typed)
        elif self.type is str:
            if not raw_string:
                raise self._refuse(key, shown, owner, self._type_text())
            typed = value
        else:  # an adapter's own type: its constructor parses the string
            try:
                typed = value if isinstance(value, self.type) else self.type(value)
            except (TypeError, ValueError):
                raise self._refuse(key, shown, owner, self._type_text()) from None
        self._check_value(key, typed, shown, owner)
        return typed

    def _type_text(self) -> str:
        return {
            bool: "true or false (also 1/0, yes/no, on/off)",
            int: "a whole number",
            float: "a number",
            Path: "a path",
            str: "a string",
        }.get(self.type, f"a {self.type.__name__}")

    def _check_value(self, key: str, value: Any, shown: str, owner: str) -> None:
        ok = True
        if self.choices is not None and value not in self.choices:
            ok = False
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if self.min is not None and not (value > self.min if self.min_exclusive else value >= self.min):
                ok = False
            if self.max is not None and not (value < self.max if self.max_exclusive else value <= self.max):
                ok = False
        if ok and self.check is not None and not self.check(value):
            ok = False
        if not ok:
            raise self._refuse(key, shown, owner, self.constraint() or "valid")
