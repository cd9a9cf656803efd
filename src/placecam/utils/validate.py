"""Checks of configuration values, each failing with an :class:`InputError` naming the option.

Configuration dataclasses call these from ``__post_init__``, so a bad value is refused where
it is set (from TOML, the command line or Python), before any stage runs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from ..errors import InputError


def positive(value, option: str, integer: bool = False, allow_zero: bool = False):
    """``value`` as a finite number > 0 (>= 0 with ``allow_zero``); an int with ``integer``."""
    kind = "an integer" if integer else "a number"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            integer and not float(value).is_integer()):
        raise InputError(f"must be {kind}, got {value!r}", option)
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        what = "integer" if integer else "number"
        raise InputError(f"must be a finite {what} {bound}, got {value!r}", option)
    return int(value) if integer else value


def one_of(value, choices: Iterable, option: str):
    """``value`` when it is one of ``choices``."""
    choices = list(choices)
    if value not in choices:
        raise InputError(f"must be one of {', '.join(map(str, choices))}, got {value!r}", option)
    return value


def boolean(value, option: str) -> bool:
    """``value`` when it is a boolean (a string such as "no" is not)."""
    if not isinstance(value, bool):
        raise InputError(f"must be true or false, got {value!r}", option)
    return value
