"""Atomic file writes and table I/O (parquet or CSV by extension)."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from ..errors import InputError


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` then rename onto ``path``: a killed run never leaves half a file."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".placecam.", suffix=".tmp", dir=path.parent)
    except (FileExistsError, NotADirectoryError) as exc:  # a file where a folder goes
        raise InputError("cannot write it: a file stands where its folder should be",
                         path) from exc
    except OSError as exc:
        raise os_error(exc, path) from exc
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal permissions
        os.replace(tmp_path, path)
    except OSError as exc:  # disk full, read-only, a name too long: the old file is untouched
        raise os_error(exc, path) from exc
    finally:
        if tmp_path.exists():
            tmp_path.unlink()
    return path


def os_reason(exc: OSError) -> str:
    """The OS's reason in an OSError, e.g. 'no space left on device' (also when HDF5 wrapped
    it: its message then carries ``errno = N``)."""
    import re

    m = re.search(r"errno = (\d+)", str(exc))
    code = int(m.group(1)) if m else exc.errno
    return os.strerror(code).lower() if code else str(exc).splitlines()[0]


def os_error(exc: OSError, path: str | Path) -> InputError:
    """An OS refusal (disk full, read-only file system, ...) as an error naming the file."""
    return InputError(os_reason(exc), path)


def write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def write_json(path: str | Path, obj) -> Path:
    return write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(o):
    import numpy as np

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def read_json(path: str | Path, what: str = "file"):
    """Parse a JSON file, with a clear error naming it when it is missing or malformed."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{what} not found", path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON: {exc}", path) from exc


def write_table(df: pd.DataFrame, path: str | Path) -> Path:
    """Write a table as parquet (``.parquet``) or CSV (``.csv``), atomically."""
    path = Path(path)
    if path.suffix == ".parquet":
        return atomic_write(path, lambda p: df.to_parquet(p, index=False))
    if path.suffix == ".csv":
        return atomic_write(path, lambda p: df.to_csv(p, index=False))
    raise InputError("unsupported table format (use .parquet or .csv)", path)


def read_table(path: str | Path) -> pd.DataFrame:
    """Read a parquet or CSV table, with a clear error for a missing or unreadable file."""
    path = Path(path)
    if not path.exists():
        raise InputError("file not found", path)
    try:
        if path.suffix == ".parquet":
            return pd.read_parquet(path)
        if path.suffix == ".csv":
            return pd.read_csv(path, comment="#")
    except Exception as exc:
        raise InputError(f"could not read table: {exc}", path) from exc
    raise InputError("unsupported table format (use .parquet or .csv)", path)
