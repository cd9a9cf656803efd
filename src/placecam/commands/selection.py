"""``placecam select`` and ``placecam evaluate``: the selection engine on any results table."""

from __future__ import annotations

from pathlib import Path

import typer

from ..utils.validate import positive
from .options import deprecated, flag_names, hidden, names, out_dir

# Configuration keys -> this module's flags (for error messages).
SELECT_FLAGS = {
    "selection.cost.p": "--p", "selection.cost.x_max": "--x-max",
    "selection.cost.bandwidth": "--bandwidth", "selection.cost.n_samples": "--n-samples",
    "selection.cost.method": "--method", "selection.cost.seed": "--cost-seed",
    "selection.places.mode": "--place-mode", "selection.places.length_m": "--place-length",
    "selection.places.stride_m": "--place-stride", "selection.places.length_frames": "--place-length",
    "selection.places.stride_frames": "--place-stride", "selection.places.slice_m": "--slice-m",
    "selection.places.max_offroute_m": "--max-offroute-m", "selection.min_samples": "--min-samples",
}
_TIME_TOLERANCE = typer.Option(
    0, "--time-tolerance-us", help="a kapture --frames folder of cameras with their own "
                                   "timestamps: group its images into frames as `placecam "
                                   "localize --time-tolerance-us` did (microseconds).")
EVALUATE_FLAGS = {"evaluate.policies": "--policies", "evaluate.seed": "--policy-seed",
                  "evaluate.weak_cost": "--weak-cost", "evaluate.min_inliers": "--min-inliers"}


def register(app: typer.Typer) -> None:
    """Add ``select`` and ``evaluate`` to the app."""
    app.command("select")(select_cmd)
    app.command("evaluate")(evaluate_cmd)


def select_cmd(
    results: Path = typer.Option(..., help="Training results table (.parquet or .csv)."),
    frames: Path = typer.Option(..., help="Training kapture dataset folder, or a frames table "
                                "(timestamp, x, y, z) with the ground-truth positions."),
    out: Path = typer.Option(..., "--out", "-o",
                             help="Output folder for selection.parquet and selection.json."),
    logs: Path = typer.Option(None, help="logs.csv (log, env, s_start_m, s_end_m) grouping the route into logs."),
    method: str = typer.Option("mc", help="Expected cost: 'mc' (the paper's Monte Carlo) or 'exact'."),
    p: float = typer.Option(2.0, help="Cost exponent p of c(x) = min(x, x_max)^p."),
    x_max: float = typer.Option(2.0, help="Cost ceiling x_max in metres."),
    bandwidth: float = typer.Option(0.1, help="Gaussian KDE bandwidth h in metres."),
    n_samples: int = typer.Option(10_000, help="Monte Carlo samples per place and camera."),
    cost_seed: int = typer.Option(None, "--cost-seed", help="Seed of the Monte Carlo draws (0)."),
    place_mode: str = typer.Option("distance", help="'distance' (metres) or 'frames' (image counts)."),
    place_length: float = typer.Option(40.0, help="Place length (m, or frames in frames mode)."),
    place_stride: float = typer.Option(10.0, help="Place stride (m, or frames in frames mode)."),
    slice_m: float = typer.Option(1000.0, help="Slice length in metres."),
    min_samples: int = typer.Option(5, help="Training samples a camera needs at a place to be eligible."),
    max_offroute_m: float = typer.Option(30.0, help="A prior farther than this from the route is off-route."),
    cameras: str = typer.Option(None, help="Comma-separated cameras (default: all in the table)."),
    time_tolerance_us: int = _TIME_TOLERANCE,
    seed_old: int = hidden("--seed"),
) -> None:
    """Learn the place -> camera table from a training traverse's localization results."""
    from .. import api
    from ..selection.cost import CostConfig
    from ..selection.places import PlaceConfig
    from ..selection.table import SelectionConfig

    seed = deprecated(cost_seed, seed_old, "--cost-seed", "--seed") or 0
    frames_mode = place_mode == "frames"
    with flag_names(SELECT_FLAGS):
        pconf = PlaceConfig(length_m=place_length, stride_m=place_stride, mode=place_mode,
                            length_frames=int(place_length) if frames_mode else 40,
                            stride_frames=int(place_stride) if frames_mode else 10,
                            slice_m=slice_m, max_offroute_m=max_offroute_m)
        cconf = CostConfig(p=p, x_max=x_max, bandwidth=bandwidth, n_samples=n_samples,
                           method=method, seed=seed)
        sconf = SelectionConfig(places=pconf, cost=cconf, min_samples=min_samples)
    positive(time_tolerance_us, "--time-tolerance-us", integer=True, allow_zero=True)
    r = api.select(results=results, frames=frames, out=out_dir(out), logs=logs,
                   conf=sconf,
                   cameras=names(cameras, "--cameras"), time_tolerance_us=time_tolerance_us)
    sel = r.selection
    t = sel.table
    typer.echo(f"{len(t)} places over {sel.places.route.length_m:.0f} m, "
               f"{int(t['fallback'].sum())} fell back to their slice's static camera")
    counts = t["chosen_camera"].value_counts().reindex(sel.cameras, fill_value=0)
    typer.echo("chosen: " + ", ".join(f"{c} {n}" for c, n in counts.items()))
    typer.echo("static camera per slice: " + ", ".join(
        f"{k}:{v}" for k, v in sel.static_by_slice.items()))
    for pth in r.paths.values():
        typer.echo(f"wrote {pth}")


def evaluate_cmd(
    results: Path = typer.Option(..., help="Query results table (.parquet or .csv)."),
    frames: Path = typer.Option(..., help="Query kapture dataset folder, or a frames table "
                                "(timestamp, x, y, z, prior_x, prior_y, prior_z)."),
    selection: Path = typer.Option(..., help="selection.json (or its folder) from 'placecam select'."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder for the evaluation tables."),
    policies: str = typer.Option(None, help="Comma-separated policies (default: all)."),
    policy_seed: int = typer.Option(None, "--policy-seed", help="Seed of the random policy (0)."),
    weak_cost: float = typer.Option(None, help="Hybrid: a place whose best cost is at least "
                                               "this is a weak prior (1.0)."),
    min_inliers: int = typer.Option(None, help="Hybrid: fewer PnP inliers trigger the "
                                               "query-time fallback (30)."),
    time_tolerance_us: int = _TIME_TOLERANCE,
    seed_old: int = hidden("--seed"),
) -> None:
    """Evaluate every policy on query results: recall per log, failed slices, compute cost."""
    from .. import api
    from ..evaluate import EvalConfig, failures_markdown, summary_markdown
    from .options import with_flags

    seed = deprecated(policy_seed, seed_old, "--policy-seed", "--seed")
    with flag_names(EVALUATE_FLAGS):
        conf = EvalConfig(**with_flags({}, seed=seed, weak_cost=weak_cost,
                                       min_inliers=min_inliers,
                                       policies=names(policies, "--policies")))
    positive(time_tolerance_us, "--time-tolerance-us", integer=True, allow_zero=True)
    r = api.evaluate(results=results, frames=frames, selection=selection, out=out_dir(out),
                     conf=conf, time_tolerance_us=time_tolerance_us)
    typer.echo("Recall (%) per log and tolerance:\n")
    typer.echo(summary_markdown(r.evaluation))
    typer.echo("Failed slices:\n")
    typer.echo(failures_markdown(r.evaluation))
    typer.echo(f"tables in {out}")
