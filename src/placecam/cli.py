"""``placecam`` command line: a thin layer over the Python API.

Each area registers its commands from ``placecam.commands.<area>``.
"""

from __future__ import annotations

import importlib
import logging
import sys

import typer

from .errors import PlacecamError

COMMAND_MODULES = ["selection", "synth", "localization", "importers", "experiment"]

app = typer.Typer(
    name="placecam",
    help="Place-specific camera selection for multi-camera visual localization.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(verbose: int = typer.Option(0, "--verbose", "-v", count=True, help="More log output.")):
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


for _name in COMMAND_MODULES:
    importlib.import_module(f"placecam.commands.{_name}").register(app)


def main() -> None:
    """Entry point: run the app, turning placecam errors into one clear line and exit code 2."""
    try:
        app()
    except PlacecamError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
