"""The localize checkpoint: finished frames appended as JSON lines, so a killed run resumes.

The first line holds the key of what the rows were computed from; a checkpoint with another
key is discarded (its rows belong to other inputs or another configuration).
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


def conf_key(conf: dict, extra: dict) -> str:
    """A short hash of a configuration and the identity of the inputs."""
    s = json.dumps({"conf": conf, **extra}, sort_keys=True, default=str)
    return hashlib.sha1(s.encode()).hexdigest()[:16]


def read_checkpoint(path: Path, key: str) -> dict[int, list[dict]]:
    """Rows per timestamp of a checkpoint written with ``key`` (empty for another key)."""
    done: dict[int, list[dict]] = {}
    if not path.exists():
        return done
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    if not lines:
        return done
    try:
        if json.loads(lines[0]).get("key") != key:
            log.warning("%s: written with another configuration; starting over", path)
            return {}
    except json.JSONDecodeError:
        return {}
    for line in lines[1:]:
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:  # a torn last line of a killed run
            continue
        done[int(rec["timestamp"])] = rec["rows"]
    return done


def start_checkpoint(path: Path, key: str) -> None:
    """Begin a new checkpoint file holding only its key."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": key}) + "\n", encoding="utf-8")


def checkpoint_line(timestamp: int, rows: list[dict]) -> str:
    """One finished frame as a checkpoint line."""
    return json.dumps({"timestamp": int(timestamp), "rows": rows}, default=_json) + "\n"


def _json(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(type(o))
