"""``placecam select`` and ``placecam evaluate``: the selection engine on any results table."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from ..utils.validate import positive
from .options import deprecated, flag_names, hidden, names, out_dir

if TYPE_CHECKING:
    from ..selection.places import PlaceConfig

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
    app.command("update")(update_cmd)
    app.command("evaluate")(evaluate_cmd)
    app.command("arms")(arms_cmd)


def select_cmd(
    results: Path = typer.Option(None, help="Training results table (.parquet or .csv)."),
    frames: Path = typer.Option(None, help="Training kapture dataset folder, or a frames table "
                                "(timestamp, x, y, z) with the ground-truth positions."),
    out: Path = typer.Option(..., "--out", "-o",
                             help="Output folder for selection.parquet and selection.json."),
    store: Path = typer.Option(None, help="Learn from every traverse of this statistics store "
                               "(`placecam update`) instead of --results/--frames."),
    route: str = typer.Option(None, help="The store's route (when it holds several)."),
    half_life_days: float = typer.Option(None, help="With --store: recency weighting, a "
                                         "sample's weight halves every this many days."),
    half_life_traverses: float = typer.Option(None, help="With --store: a sample's weight "
                                              "halves every this many traverses."),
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
    """Learn the place -> camera table from a training traverse's localization results (or
    from every traverse of a statistics store)."""
    from .. import api
    from ..errors import InputError
    from ..selection.cost import CostConfig
    from ..selection.table import SelectionConfig

    seed = deprecated(cost_seed, seed_old, "--cost-seed", "--seed") or 0
    with flag_names(SELECT_FLAGS):
        pconf = _place_conf(place_mode, place_length, place_stride, slice_m, max_offroute_m)
        cconf = CostConfig(p=p, x_max=x_max, bandwidth=bandwidth, n_samples=n_samples,
                           method=method, seed=seed)
        sconf = SelectionConfig(places=pconf, cost=cconf, min_samples=min_samples)
    positive(time_tolerance_us, "--time-tolerance-us", integer=True, allow_zero=True)
    if store is None and (results is None or frames is None):
        raise InputError("give --results and --frames, or --store", "select")
    if store is None:
        r = api.select(results=results, frames=frames, out=out_dir(out), logs=logs, conf=sconf,
                       cameras=names(cameras, "--cameras"), time_tolerance_us=time_tolerance_us,
                       route=route, half_life_days=half_life_days,
                       half_life_traverses=half_life_traverses)
    else:
        if results is not None or frames is not None or logs is not None or cameras:
            raise InputError("--store learns from the store: leave out --results, --frames, "
                             "--logs and --cameras", "select")
        r = api.select(store=store, out=out_dir(out), conf=sconf, route=route,
                       half_life_days=half_life_days, half_life_traverses=half_life_traverses)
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


def _place_conf(place_mode: str, place_length: float, place_stride: float, slice_m: float,
                max_offroute_m: float) -> PlaceConfig:
    """The places of ``--place-mode``: in frames mode, ``--place-length`` and
    ``--place-stride`` are frame counts, whole numbers (40.9 is refused, never cut to 40)."""
    from ..selection.places import PlaceConfig

    frames_mode = place_mode == "frames"
    return PlaceConfig(length_m=place_length, stride_m=place_stride, mode=place_mode,
                       length_frames=place_length if frames_mode else 40,
                       stride_frames=place_stride if frames_mode else 10,
                       slice_m=slice_m, max_offroute_m=max_offroute_m)


def update_cmd(
    store: Path = typer.Option(..., help="The statistics store folder (created if absent)."),
    results: Path = typer.Option(..., help="The traverse's results table (.parquet or .csv)."),
    frames: Path = typer.Option(..., help="The traverse's kapture dataset folder, or a frames "
                                "table (timestamp, x, y, z) with the ground-truth positions."),
    traverse_id: str = typer.Option(None, help="The traverse's id in the store (default: the "
                                    "results' traverse column)."),
    route: str = typer.Option("route", help="The store's route this traverse drove."),
    logs: Path = typer.Option(None, help="logs.csv of the route (its first traverse only)."),
    place_mode: str = typer.Option("distance", help="'distance' or 'frames' (first traverse)."),
    place_length: float = typer.Option(40.0, help="Place length (first traverse)."),
    place_stride: float = typer.Option(10.0, help="Place stride (first traverse)."),
    slice_m: float = typer.Option(1000.0, help="Slice length in metres (first traverse)."),
    max_offroute_m: float = typer.Option(30.0, help="Frames farther than this from the "
                                         "store's route are left out."),
    time_tolerance_us: int = _TIME_TOLERANCE,
) -> None:
    """Fold one more traverse into the per-place statistics store (fleet learning)."""
    from .. import api
    from ..selection.table import SelectionConfig

    with flag_names(SELECT_FLAGS):
        sconf = SelectionConfig(places=_place_conf(place_mode, place_length, place_stride,
                                                   slice_m, max_offroute_m))
    positive(time_tolerance_us, "--time-tolerance-us", integer=True, allow_zero=True)
    r = api.update(store=store, results=results, frames=frames, traverse_id=traverse_id,
                   route=route, logs=logs, conf=sconf, time_tolerance_us=time_tolerance_us)
    rep = r.report
    if rep.status == "unchanged":
        typer.echo(f"traverse {rep.traverse_id} is already in the store (content {rep.content}): "
                   "nothing to do")
        return
    typer.echo(f"folded traverse {rep.traverse_id} into route {rep.route}: {rep.n_frames_on_route}"
               f" of {rep.n_frames} frames on the route, {rep.n_rows} rows"
               + (", a new route" if rep.created else "")
               + (f", new arms {', '.join(rep.new_arms)}" if rep.new_arms else "")
               + (" (older than the store's newest traverse)" if rep.older_than_newest else ""))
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


def _numbers(text: str | None, option: str) -> list[float] | None:
    """A comma-separated list of numbers (None when not given)."""
    from ..errors import InputError

    vals = names(text, option)
    if vals is None:
        return None
    try:
        return [positive(float(v), option, allow_zero=True) for v in vals]
    except ValueError as exc:
        raise InputError(f"comma-separated numbers, got {text!r}", option) from exc


def arms_cmd(
    train_results: Path = typer.Option(..., help="Training results holding every arm."),
    train_frames: Path = typer.Option(..., help="Training kapture folder or frames table."),
    query_results: Path = typer.Option(..., help="Query results holding every arm."),
    query_frames: Path = typer.Option(..., help="Query kapture folder or frames table."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (points.csv, front.csv, "
                             "pareto.png)."),
    lambdas: str = typer.Option(None, "--lambda", help="Comma-separated lambdas of expected "
                                "cost + lambda x compute (default 0 .. 3)."),
    budgets: str = typer.Option(None, "--budget", help="Comma-separated expected-cost budgets: "
                                "the cheapest arm within each."),
    compute: str = typer.Option("cameras", help="Compute in 'cameras' localized or 'seconds' "
                                "per frame."),
    costs: Path = typer.Option(None, help="CSV of the arms' compute costs (arm, "
                               "cameras_localized, seconds_per_frame), for results without."),
    cameras: str = typer.Option(None, help="The rig's cameras, comma-separated (default: the "
                                "single cameras in the training results)."),
    logs: Path = typer.Option(None, help="logs.csv grouping the route into logs."),
    slice_m: float = typer.Option(1000.0, help="Slice length in metres."),
    time_tolerance_us: int = _TIME_TOLERANCE,
) -> None:
    """Arms beyond one camera: per place the arm (camera, GPnP subset or variant, setting)
    minimizing expected cost + lambda x compute; the lambda sweep and the policies on one
    compute-accuracy figure."""
    from .. import api
    from ..selection.places import PlaceConfig
    from ..selection.table import SelectionConfig

    with flag_names(SELECT_FLAGS):
        sconf = SelectionConfig(places=PlaceConfig(slice_m=slice_m))
    positive(time_tolerance_us, "--time-tolerance-us", integer=True, allow_zero=True)
    r = api.arms(train_results=train_results, train_frames=train_frames,
                 query_results=query_results, query_frames=query_frames, out=out_dir(out),
                 cameras=names(cameras, "--cameras"), lambdas=_numbers(lambdas, "--lambda"),
                 budgets=_numbers(budgets, "--budget"), compute=compute, costs=costs, logs=logs,
                 conf=sconf, time_tolerance_us=time_tolerance_us)
    p = r.study.points
    rec = next(c for c in p.columns if c.startswith("recall_"))
    for d in p.to_dict("records"):
        typer.echo(f"{d['kind']:>7} {d['name']:<16} cameras/frame {d['cameras_per_frame']:.2f}  "
                   f"{rec} {d[rec]:.1f} %  failed slices {d['failed_slices_0']} "
                   f"({d['failed_slices_percent_0']:.1f} %)")
    for pth in r.paths.values():
        typer.echo(f"wrote {pth}")
