"""``placecam import results``: another localizer's poses (hloc, kapture-localization) as a
results table for ``placecam select`` and ``evaluate``."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputError
from .options import flag_names, names

FLAGS = {"prior": "--prior", "error_frame": "--error-frame", "cameras": "--cameras"}


def _source(kapture: Path | None, hloc: Path | None) -> str:
    if (kapture is None) == (hloc is None):
        raise InputError("give one source: --kapture DIR (kapture-localization) or --hloc "
                         "POSES (hloc's poses file)", "--kapture/--hloc")
    return "kapture" if kapture is not None else "hloc"


def _echo_summary(df, out: Path) -> None:
    from ..data.results import GPNP, STAT_COLUMNS

    single = df[df["camera"] != GPNP]
    stats = [c for c in STAT_COLUMNS if single[c].notna().any()]
    typer.echo(f"wrote {out}: {len(single)} images, {int(single['success'].sum())} localized, "
               f"{int((df['camera'] == GPNP).sum())} gpnp rows; statistics: "
               f"{', '.join(stats) or 'none'}")


def results(
    query: Path = typer.Option(..., "--query", "-q", help="The query kapture dataset (its ground truth scores the poses)."),
    out: Path = typer.Option(..., "--out", "-o", help="The results table to write (.parquet or .csv)."),
    kapture: Path = typer.Option(None, "--kapture", help="kapture-localization output: a kapture folder of estimated trajectories, or a folder of them (one per camera)."),
    hloc: Path = typer.Option(None, "--hloc", help="hloc's localization poses file (name qw qx qy qz tx ty tz)."),
    hloc_logs: Path = typer.Option(None, "--hloc-logs", help="hloc's logs pickle (default: <poses>_logs.pkl when present)."),
    no_logs: bool = typer.Option(False, "--no-logs", help="Ignore hloc's logs pickle (statistics NaN)."),
    prior: str = typer.Option("unknown", "--prior", help="The coarse prior the localizer used: gnss, gnss+retrieval, global_features, retrieval, pairs, oracle or unknown (hloc's image retrieval: retrieval)."),
    error_frame: str = typer.Option("rig", "--error-frame", help="Errors of the rig (vehicle) pose or of each camera."),
    cameras: str = typer.Option(None, "--cameras", help="Cameras to import, comma-separated (default: all)."),
) -> None:
    """Poses from hloc or kapture-localization -> a results table (errors against the query's
    ground truth; a query image without a pose is a recorded failure)."""
    from .. import api

    kind = _source(kapture, hloc)
    if no_logs and hloc_logs is not None:
        raise InputError("give --hloc-logs or --no-logs, not both", "--no-logs")
    cams = names(cameras, "--cameras")
    opts = dict(prior=prior, error_frame=error_frame, cameras=cams)
    if kind == "kapture" and (hloc_logs is not None or no_logs):
        raise InputError("is an option of --hloc", "--hloc-logs" if hloc_logs else "--no-logs")
    logs = None if no_logs else (hloc_logs if hloc_logs is not None else "auto")
    with flag_names(FLAGS):
        r = api.import_results(source=kapture if kind == "kapture" else hloc, query=query,
                               out=out, kind=kind, logs=logs, **opts)
    _echo_summary(r.table, out)


def register(import_app: typer.Typer) -> None:
    """Add ``results`` to the ``placecam import`` group."""
    import_app.command("results")(results)
