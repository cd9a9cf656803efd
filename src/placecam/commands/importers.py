"""CLI commands of this area (filled in by the issue that owns it)."""

import typer


def register(app: typer.Typer) -> None:
    """Add this area's commands to the ``placecam`` app."""
