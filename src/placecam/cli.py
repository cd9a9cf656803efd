"""``placecam`` command line: a thin layer over :mod:`placecam.api`.

Each area registers its commands from ``placecam.commands.<area>``. Every user mistake ends
as one line, ``error: <file or option>: <what is wrong>``, and exit code 2; ``-v`` adds the
traceback, for a developer.
"""

from __future__ import annotations

import importlib
import logging
import sys
import traceback

import typer

from .errors import PlacecamError

COMMAND_MODULES = ["synth", "localization", "selection", "experiment", "importers"]

app = typer.Typer(
    name="placecam",
    help="Place-specific camera selection for multi-camera visual localization.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(verbose: int = typer.Option(0, "--verbose", "-v", count=True, help="More log output "
                                      "(and the traceback of an error).")):
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


for _name in COMMAND_MODULES:
    importlib.import_module(f"placecam.commands.{_name}").register(app)


def _click_exceptions():
    """The click exceptions typer raises: its vendored copy (typer 0.2x), else click's."""
    try:
        from typer._click import exceptions
    except ImportError:  # a typer that depends on click instead
        from click import exceptions
    return exceptions


def _usage_message(exc) -> str:
    """A click usage error as ``<option>: <what is wrong>``."""
    param = getattr(exc, "param", None)
    msg = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    if param is not None and getattr(param, "opts", None):
        opt = max(param.opts, key=len)
        for prefix in (f"Invalid value for '{opt}': ", "Invalid value: "):
            msg = msg.replace(prefix, "")
        return f"{opt}: {msg}"
    return msg


def _fail(message: str, code: int, verbose: bool) -> None:
    if verbose:
        traceback.print_exc()
    typer.echo(f"error: {message}", err=True)
    sys.exit(code)


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app; errors become one clear line (exit 2 for a user mistake)."""
    args = sys.argv[1:] if argv is None else list(argv)
    verbose = any(a in ("-v", "--verbose") or (a.startswith("-v") and set(a[1:]) == {"v"})
                  for a in args)
    ce = _click_exceptions()
    if not args:
        args = ["--help"]
    try:
        app(args=args, standalone_mode=False)
    except PlacecamError as exc:
        _fail(str(exc), 2, verbose)
    except ce.UsageError as exc:
        _fail(_usage_message(exc), 2, verbose)
    except (typer.Abort, KeyboardInterrupt):
        _fail("interrupted", 130, verbose)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except OSError as exc:  # the OS refused a file: the message names it
        from .utils.fileio import os_error

        _fail(str(os_error(exc, exc.filename)) if exc.filename else str(exc), 2, verbose)
    except Exception as exc:  # a bug: one line, the traceback with -v
        _fail(f"internal error: {type(exc).__name__}: {exc} (run with -v for the traceback)",
              1, verbose)


if __name__ == "__main__":
    main()
