"""The one configuration merge of placecam: a stage's ``default_conf`` updated by a user's.

Strict and recursive: a key that the defaults do not have is an error naming the key, where
it is and the valid keys (an unknown key is nearly always a typo, and ignoring it silently
runs with a default the user thought they had changed). Nested dicts are merged key by key.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping

from ..errors import InputError


def merge_conf(default: Mapping, conf: Mapping | None, where: str = "conf") -> dict:
    """A deep copy of ``default`` updated with ``conf``; unknown keys raise :class:`InputError`.

    ``where`` names the option in messages (e.g. ``localize.matching``).
    """
    out = copy.deepcopy(dict(default))
    if conf is None:
        return out
    if not isinstance(conf, Mapping):
        raise InputError(f"must be a table of options, got {type(conf).__name__}", where)
    for k, v in conf.items():
        if k not in default:
            raise InputError(f"unknown option {k!r}; valid: {', '.join(sorted(default))}", where)
        if isinstance(default[k], Mapping):
            out[k] = merge_conf(default[k], v, f"{where}.{k}")
        else:
            out[k] = copy.deepcopy(v)
    return out
