"""What the commands share: parsing of list and JSON options, and deprecated aliases.

A renamed flag keeps working for one release as a hidden alias: :func:`deprecated` takes the
new and the old value and warns when the old one was used.
"""

from __future__ import annotations

import json
import logging
from contextlib import contextmanager
from pathlib import Path

import typer

from ..errors import InputError

log = logging.getLogger("placecam")

EXECUTOR = typer.Option(None, "--executor",
                        help="where the tasks run: local (a process pool, default) or dask.")
SCHEDULER = typer.Option(None, "--scheduler",
                         help="dask: the scheduler, tcp://host:8786 (default: a LocalCluster "
                              "of --workers processes).")


def deprecated(new, old, new_flag: str, old_flag: str):
    """The value of ``new_flag``, or of its deprecated alias ``old_flag`` (with a warning)."""
    if old is None or old is False:
        return new
    if new is not None and new != old:
        raise InputError(f"give {new_flag} only ({old_flag} is its deprecated name)", old_flag)
    typer.echo(f"warning: {old_flag} is deprecated; use {new_flag}", err=True)
    return old


def hidden(*decls: str, default=None) -> typer.models.OptionInfo:
    """A hidden option: a deprecated alias of a renamed flag."""
    return typer.Option(default, *decls, hidden=True)


def names(text: str | None, option: str) -> list[str] | None:
    """A comma-separated list option (None when not given)."""
    if text is None:
        return None
    out = [s.strip() for s in text.split(",") if s.strip()]
    if not out:
        raise InputError("give at least one name, comma-separated", option)
    return out


def json_conf(conf: str | None, option: str = "--conf") -> dict:
    """``--conf`` as inline JSON or a path to a JSON file (an object of stage options)."""
    if not conf:
        return {}
    p = Path(conf)
    text = p.read_text() if p.is_file() else conf
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"neither a JSON file nor inline JSON: {exc}", option) from exc
    if not isinstance(d, dict):
        raise InputError("must be a JSON object of options", option)
    return d


def with_flags(conf: dict, **flags) -> dict:
    """``conf`` with the typed flags that were given (None = not given) set over it."""
    out = dict(conf)
    for k, v in flags.items():
        if v is not None:
            out[k] = v
    return out


def out_dir(path: Path, option: str = "--out") -> Path:
    """An output folder: refused when it is an existing file."""
    if path.exists() and not path.is_dir():
        raise InputError("is an existing file, not a folder", f"{option} {path}")
    return path


@contextmanager
def flag_names(flags: dict[str, str]):
    """Errors about configuration keys (``selection.places.slice_m``) name the command's flag
    (``--slice-m``) instead, inside the block."""
    try:
        yield
    except InputError as exc:
        if exc.path in flags:
            raise InputError(str(exc)[len(exc.path) + 2:], flags[exc.path]) from exc
        raise
