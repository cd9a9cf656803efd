"""``placecam select`` and ``placecam evaluate``: the selection engine on any results table."""

from __future__ import annotations

from pathlib import Path

import typer

from ..cost import CostConfig
from ..places import PlaceConfig


def register(app: typer.Typer) -> None:
    """Add ``select`` and ``evaluate`` to the app."""
    app.command("select")(select_cmd)
    app.command("evaluate")(evaluate_cmd)


def select_cmd(
    results: Path = typer.Option(..., help="Training results table (.parquet or .csv)."),
    frames: Path = typer.Option(..., help="Training kapture dataset folder, or a frames table "
                                "(timestamp, x, y, z) with the ground-truth positions."),
    out: Path = typer.Option(..., help="Output folder for selection.parquet and selection.json."),
    logs: Path = typer.Option(None, help="logs.csv (log, env, s_start_m, s_end_m) grouping the route into logs."),
    method: str = typer.Option("mc", help="Expected cost: 'mc' (the paper's Monte Carlo) or 'exact'."),
    p: float = typer.Option(2.0, help="Cost exponent p of c(x) = min(x, x_max)^p."),
    x_max: float = typer.Option(2.0, help="Cost ceiling x_max in metres."),
    bandwidth: float = typer.Option(0.1, help="Gaussian KDE bandwidth h in metres."),
    n_samples: int = typer.Option(10_000, help="Monte Carlo samples per place and camera."),
    seed: int = typer.Option(0, help="Seed of the Monte Carlo draws."),
    place_mode: str = typer.Option("distance", help="'distance' (metres) or 'frames' (image counts)."),
    place_length: float = typer.Option(40.0, help="Place length (m, or frames in frames mode)."),
    place_stride: float = typer.Option(10.0, help="Place stride (m, or frames in frames mode)."),
    slice_m: float = typer.Option(1000.0, help="Slice length in metres."),
    min_samples: int = typer.Option(5, help="Training samples a camera needs at a place to be eligible."),
    max_offroute_m: float = typer.Option(30.0, help="A prior farther than this from the route is off-route."),
) -> None:
    """Learn the place -> camera table from a training traverse's localization results."""
    from ..api import select

    pconf = PlaceConfig(length_m=place_length, stride_m=place_stride, mode=place_mode,
                        length_frames=int(place_length), stride_frames=int(place_stride),
                        slice_m=slice_m, max_offroute_m=max_offroute_m)
    cconf = CostConfig(p=p, x_max=x_max, bandwidth=bandwidth, n_samples=n_samples,
                       method=method, seed=seed)
    sel, paths = select(results, frames, out, logs=logs, places=pconf, cost=cconf,
                        min_samples=min_samples)
    t = sel.table
    typer.echo(f"{len(t)} places over {sel.places.route.length_m:.0f} m, "
               f"{int(t['fallback'].sum())} fell back to their slice's static camera")
    counts = t["chosen_camera"].value_counts().reindex(sel.cameras, fill_value=0)
    typer.echo("chosen: " + ", ".join(f"{c} {n}" for c, n in counts.items()))
    typer.echo("static camera per slice: " + ", ".join(
        f"{k}:{v}" for k, v in sel.static_by_slice.items()))
    for pth in paths:
        typer.echo(f"wrote {pth}")


def evaluate_cmd(
    results: Path = typer.Option(..., help="Query results table (.parquet or .csv)."),
    frames: Path = typer.Option(..., help="Query kapture dataset folder, or a frames table "
                                "(timestamp, x, y, z, prior_x, prior_y, prior_z)."),
    selection: Path = typer.Option(..., help="selection.json (or its folder) from 'placecam select'."),
    out: Path = typer.Option(..., help="Output folder for the evaluation tables."),
    policies: str = typer.Option("", help="Comma-separated policies (default: all)."),
    seed: int = typer.Option(0, help="Seed of the random policy."),
) -> None:
    """Evaluate every policy on query results: recall per log, failed slices, compute cost."""
    from ..api import evaluate_results
    from ..evaluate import failures_markdown, summary_markdown

    names = [s.strip() for s in policies.split(",") if s.strip()] or None
    ev, paths = evaluate_results(results, frames, selection, out, policies=names, seed=seed)
    typer.echo("Recall (%) per log and tolerance:\n")
    typer.echo(summary_markdown(ev))
    typer.echo("Failed slices:\n")
    typer.echo(failures_markdown(ev))
    typer.echo(f"tables in {out}")
