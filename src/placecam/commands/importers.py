"""``placecam import ...``: turn published datasets into placecam's kapture traverses."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputError

import_app = typer.Typer(
    name="import",
    help="Import a published dataset as kapture traverses.",
    no_args_is_help=True,
)


def _cameras(text: str) -> tuple[str, ...]:
    cams = tuple(c.strip().upper() for c in text.split(",") if c.strip())
    if not cams:
        raise InputError("give at least one camera, e.g. FL,FR,SL,SR", "--cameras")
    return cams


def _origin_alt(text: str) -> float | None:
    if text.strip().lower() == "auto":
        return None
    try:
        return float(text)
    except ValueError:
        raise InputError(f"a height in metres or 'auto', got {text!r}", "--origin-alt") from None


def _choice(value: str, allowed: tuple[str, ...], opt: str) -> str:
    if value not in allowed:
        raise InputError(f"must be one of {', '.join(allowed)}, got {value!r}", opt)
    return value


def _config(**kw):
    from ..importers.fordav import FordAVConfig

    _choice(kw["clock"], ("header", "bag"), "--clock")
    _choice(kw["intrinsics"], ("K", "P"), "--intrinsics")
    _choice(kw["copy_mode"], ("copy", "hardlink", "symlink"), "--copy-mode")

    return FordAVConfig(
        cameras=_cameras(kw["cameras"]),
        spacing_m=kw["spacing_m"],
        pose_topic=kw["pose_topic"],
        gps_topic=kw["gps_topic"] or None,
        pose_clock=kw["clock"],
        gps_clock=kw["clock"],
        intrinsics_key=kw["intrinsics"],
        origin_lat=kw["origin_lat"],
        origin_lon=kw["origin_lon"],
        origin_alt=_origin_alt(kw["origin_alt"]),
        skip_uncovered=kw["skip_uncovered"],
        copy_mode=kw["copy_mode"],
    )


_CAMERAS = typer.Option("FL,FR,SL,SR", "--cameras", help="Cameras, first = frame reference (FL, FR, SL, SR, RL, RR).")
_SPACING = typer.Option(1.0, "--spacing-m", help="Keep one frame every this many metres along the trajectory.")
_POSE_TOPIC = typer.Option("/pose_ground_truth", "--pose-topic", help="Ground-truth PoseStamped topic.")
_GPS_TOPIC = typer.Option("/gps", "--gps-topic", help="NavSatFix topic for the GNSS prior ('' for none).")
_CLOCK = typer.Option("header", "--clock", help="Message times: 'header' stamps or 'bag' record times.")
_INTR = typer.Option("K", "--intrinsics", help="Intrinsics matrix to use: K or P.")
_OLAT = typer.Option(42.294319, "--origin-lat", help="Map origin latitude (deg).")
_OLON = typer.Option(-83.223275, "--origin-lon", help="Map origin longitude (deg).")
_OALT = typer.Option("auto", "--origin-alt", help="Map origin height (m), or 'auto' (aligned to the ground truth).")
_SKIP = typer.Option(False, "--skip-uncovered", help="Drop images outside the ground-truth poses instead of failing.")
_COPY = typer.Option("copy", "--copy-mode", help="How images are placed: copy, hardlink or symlink.")


@import_app.command("fordav")
def fordav(
    log: Path = typer.Option(..., "--log", help="Log folder: the bag and per-camera image folders."),
    out: Path = typer.Option(..., "--out", help="Output kapture folder."),
    calib: Path = typer.Option(None, "--calib", help="Calibration folder (default: searched near the log)."),
    bag: Path = typer.Option(None, "--bag", help="The bag file (default: every *.bag in the log folder)."),
    cameras: str = _CAMERAS,
    spacing_m: float = _SPACING,
    pose_topic: str = _POSE_TOPIC,
    gps_topic: str = _GPS_TOPIC,
    clock: str = _CLOCK,
    intrinsics: str = _INTR,
    origin_lat: float = _OLAT,
    origin_lon: float = _OLON,
    origin_alt: str = _OALT,
    skip_uncovered: bool = _SKIP,
    copy_mode: str = _COPY,
    force: bool = typer.Option(False, "--force", help="Redo a finished import."),
) -> None:
    """One Ford AV log -> one kapture traverse (rig trajectory, cameras, GNSS prior)."""
    from ..importers.fordav import import_log

    cfg = _config(**locals())
    path = import_log(log, out, cfg, calib_dir=calib, bag=bag, force=force)
    typer.echo(f"wrote {path}")


@import_app.command("fordav-experiment")
def fordav_experiment(
    root: Path = typer.Option(..., "--root", help="Dataset root holding <date>/<vehicle>/Log<n>/."),
    out: Path = typer.Option(..., "--out", help="Output folder: <traverse>/ kapture datasets and logs.csv."),
    logs: str = typer.Option("1,2,3,4,5", "--logs", help="Log numbers."),
    mapping: str = typer.Option("2017-08-04/V2", "--mapping", help="Mapping drive <date>/<vehicle>."),
    training: str = typer.Option("2017-08-04/V3", "--training", help="Training drive <date>/<vehicle>."),
    query: str = typer.Option("2017-10-26/V2", "--query", help="Query drive <date>/<vehicle>."),
    query_timegap: str = typer.Option("", "--query-timegap", help="Optional second query drive, years later (e.g. the 2022 one)."),
    calib_root: Path = typer.Option(None, "--calib-root", help="Folder with Calibration-<vehicle>/ (default: --root)."),
    slice_m: float = typer.Option(1000.0, "--slice-m", help="Slice length (m)."),
    max_gap_m: float = typer.Option(10.0, "--max-gap-m", help="A place is shared when every drive passes within this distance."),
    logs_csv: Path = typer.Option(None, "--logs-csv", help="Where to write logs.csv (default: OUT/logs.csv)."),
    force: bool = typer.Option(False, "--force", help="Redo a finished import."),
    cameras: str = _CAMERAS,
    spacing_m: float = _SPACING,
    pose_topic: str = _POSE_TOPIC,
    gps_topic: str = _GPS_TOPIC,
    clock: str = _CLOCK,
    intrinsics: str = _INTR,
    origin_lat: float = _OLAT,
    origin_lon: float = _OLON,
    origin_alt: str = _OALT,
    skip_uncovered: bool = _SKIP,
    copy_mode: str = _COPY,
    query2: str = typer.Option(None, "--query2", hidden=True),
) -> None:
    """The paper's data: logs 1-5, mapping/training/query drives cut to overlapping 1 km slices."""
    from ..importers.fordav import import_experiment
    from .options import deprecated

    query_timegap = deprecated(query_timegap or None, query2, "--query-timegap", "--query2") or ""
    cfg = _config(**locals())

    def drive(text: str, opt: str) -> tuple[str, str]:
        parts = [p for p in text.strip("/").split("/") if p]
        if len(parts) != 2:
            raise InputError(f"must be <date>/<vehicle>, e.g. 2017-08-04/V2, got {text!r}", opt)
        return parts[0], parts[1]

    travs = {"mapping": drive(mapping, "--mapping"), "training": drive(training, "--training"), "query": drive(query, "--query")}
    if query_timegap:
        travs["query_timegap"] = drive(query_timegap, "--query-timegap")
    try:
        nums = [int(x) for x in logs.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"takes numbers, e.g. 1,2,3,4,5, got {logs!r}", "--logs") from None
    summary = import_experiment(
        root, out, logs=nums, traverses=travs, cfg=cfg, slice_m=slice_m, max_gap_m=max_gap_m,
        calib_root=calib_root, logs_csv=logs_csv, force=force,
    )
    typer.echo(f"wrote {', '.join(summary['traverses'].values())} and {summary['logs_csv']} ({summary['slices']} slices)")


@import_app.command("fordav-clock")
def fordav_clock(
    log: Path = typer.Option(..., "--log", help="Log folder: the bag and the FL image folder."),
    image_topic: str = typer.Option("/image_front_left", "--image-topic", help="Image topic in the bag."),
    camera: str = typer.Option("FL", "--camera", help="Camera whose image folder that topic is."),
    limit: int = typer.Option(200, "--limit", help="Messages to compare."),
    bag: Path = typer.Option(None, "--bag", help="The bag file (default: the first *.bag of the log folder)."),
) -> None:
    """Check which clock (header stamps or bag record times) the image names follow."""
    import json

    from ..importers.fordav import FordAVConfig, clock_report

    rep = clock_report(log, FordAVConfig(cameras=(camera.upper(),)), image_topic, camera.upper(), limit, bag)
    typer.echo(json.dumps(rep, indent=2))


def register(app: typer.Typer) -> None:
    """Add the ``import`` command group to the ``placecam`` app: Ford AV logs, local features
    of other tools (kapture, hloc) and results of other localizers (kapture-localization,
    hloc)."""
    from . import import_features, import_results

    import_features.register(import_app)
    import_results.register(import_app)
    app.add_typer(import_app, name="import")
