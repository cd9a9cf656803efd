"""``placecam synth``: generate the synthetic multi-camera driving world as kapture datasets."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputError
from .options import EXECUTOR, SCHEDULER


def _parse_size(size: str | None) -> tuple[int, int] | None:
    if size is None:
        return None
    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError as exc:
        raise InputError(f"must look like 640x480, got {size!r}", "--size") from exc
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        raise InputError(f"width and height must be within 64..4096, got {size}", "--size")
    return w, h


def _parse_stretches(text: str | None) -> list[list[float]] | None:
    """``720-820,1200-1300`` (route metres) -> [[720, 820], [1200, 1300]]; "" = the whole
    route."""
    if text is None:
        return None
    try:
        return [[float(v) for v in part.split("-")] for part in text.split(",") if part.strip()]
    except ValueError as exc:
        raise InputError(f"must look like 720-820,1200-1300 (route metres), got {text!r}",
                         "--stretches") from exc


def register(app: typer.Typer) -> None:
    """Add the ``synth`` command to the ``placecam`` app."""

    @app.command("synth")
    def synth(
        out: Path = typer.Option(..., "--out", "-o", help="Output folder (created; resumes if present)."),
        scenario: str = typer.Option("demo", "--scenario", help="tiny, demo or paper."),
        seed: int = typer.Option(0, "--seed", help="World and noise seed."),
        length_m: float = typer.Option(
            None, "--length-m", help="Stretch the scenario's logs to this total length."
        ),
        size: str = typer.Option(None, "--size", help="Image size WxH (default: the scenario's)."),
        traverses: str = typer.Option(
            None,
            "--traverses",
            help="Comma-separated subset of mapping,training,query,query_timegap.",
        ),
        gnss_sigma_m: float = typer.Option(2.0, "--gnss-sigma-m", help="GNSS prior noise (m)."),
        stretches: str = typer.Option(
            None, "--stretches",
            help="Render only these stretches of the route, e.g. 720-820,1200-1300 (metres; "
                 "default: the scenario's own; '' the whole route)."),
        no_progress: bool = typer.Option(False, "--no-progress", help="No progress bars."),
        workers: int = typer.Option(
            None, "--workers", help="Renderer processes (default: one per core, at most 8)."
        ),
        executor: str = EXECUTOR,
        scheduler: str = SCHEDULER,
    ):
        """Render the synthetic route with the four-camera rig, one kapture dataset per traverse."""
        from .. import api
        from .options import flag_names, names, out_dir  # noqa: I001

        with flag_names({"scenario": "--scenario", "workers": "--workers",
                         "executor": "--executor", "scheduler": "--scheduler",
                         "data.stretches": "--stretches"}):
            r = api.synth(out=out_dir(out), scenario=scenario, seed=seed, length_m=length_m,
                          size=_parse_size(size), traverses=names(traverses, "--traverses"),
                          progress=not no_progress, gnss_sigma_m=gnss_sigma_m, workers=workers,
                          executor=executor, scheduler=scheduler,
                          stretches=_parse_stretches(stretches))
        for name, p in r.paths.items():
            typer.echo(f"{name}: {p}")
