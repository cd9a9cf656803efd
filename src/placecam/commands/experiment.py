"""``placecam run``, ``placecam demo`` and ``placecam report``: the whole experiment."""

from __future__ import annotations

from pathlib import Path

import typer

from ..utils.validate import positive
from .options import EXECUTOR, SCHEDULER, flag_names, out_dir

PRESETS = ("tiny", "demo", "paper", "calibration", "fleet_tiny", "fleet")


def register(app: typer.Typer) -> None:
    """Add ``run``, ``demo`` and ``report`` to the app."""
    app.command("run")(run_cmd)
    app.command("demo")(demo_cmd)
    app.command("report")(report_cmd)


def _finish(exp: Path, report: Path, conf) -> None:
    from ..utils.fileio import read_table

    summary = exp / "eval" / "query" / "summary.md"
    if summary.exists():
        typer.echo("\nRecall (%) on the query traverse, per log and tolerance:\n")
        typer.echo(summary.read_text())
    f = exp / "eval" / "query" / "failures.csv"
    if f.exists():
        df = read_table(f)
        ev = conf.evaluate
        typer.echo("Failed slices (recall below "
                   + " / ".join(f"{100 * r:.0f}" for r in ev.failure_recall) + " % at "
                   + " / ".join(f"{t:g}" for t, _ in ev.thresholds) + " m):")
        for pol in ("static", "dynamic"):
            x = df[df["policy"] == pol]
            typer.echo(f"  {pol:8s} " + "  ".join(
                f"{r.tolerance_m:g} m: {r.failed_slices}/{r.total_slices}" for r in x.itertuples()))
    typer.echo(f"\nReport: {report}")


def _run(conf, out: Path, dry_run: bool = False, executor: str | None = None,
         scheduler: str | None = None) -> None:
    from .. import api

    with flag_names({"executor": "--executor", "scheduler": "--scheduler"}):
        r = api.run_experiment(conf=conf, out=out_dir(out), echo=typer.echo, dry_run=dry_run,
                               executor=executor, scheduler=scheduler)
    if not dry_run:
        _finish(r.exp_dir, r.report, conf)


def run_cmd(
    config: Path = typer.Argument(..., help="Experiment configuration (TOML), or a preset name: tiny, demo, paper, calibration, fleet_tiny, fleet."),
    out: Path = typer.Option(None, "--out", "-o", help="Experiment folder (default: experiments/<config name>)."),
    workers: int = typer.Option(None, help="Worker processes (default: the configuration's)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Say which stages would run and why; run none."),
    executor: str = EXECUTOR,
    scheduler: str = SCHEDULER,
) -> None:
    """Run an experiment: data -> features -> maps -> localize -> select -> evaluate -> report.

    A fleet experiment (a preset fleet_tiny or fleet, or a TOML with a [fleet] table): data ->
    features -> maps -> every drive localized with every arm -> replay -> report."""
    from ..config import load_config, preset
    from ..fleet.run import is_fleet

    if is_fleet(config):
        _run_fleet(config, out or Path("experiments") / config.stem, workers, dry_run, executor,
                   scheduler)
        return
    is_preset = str(config) in PRESETS and not config.exists()
    conf = preset(str(config)) if is_preset else load_config(config)
    if workers is not None:
        conf.workers = positive(workers, "--workers", integer=True)
    _run(conf, out or Path("experiments") / config.stem, dry_run, executor, scheduler)


def _run_fleet(config: Path, out: Path, workers: int | None, dry_run: bool,
               executor: str | None, scheduler: str | None) -> None:
    """``placecam run`` of a fleet experiment; prints the replay's means per policy."""
    from dataclasses import replace

    from .. import api
    from ..fleet.run import load_fleet_config

    conf, fleet = load_fleet_config(config)
    if workers is not None:
        conf.workers = positive(workers, "--workers", integer=True)
    if executor is not None or scheduler is not None:
        with flag_names({"executor": "--executor", "scheduler": "--scheduler"}):
            conf = replace(conf, executor=executor or conf.executor,
                           scheduler=scheduler if scheduler is not None else conf.scheduler)
    exp = out_dir(out)
    report = api.run_fleet(conf=conf, fleet=fleet, out=exp, echo=typer.echo,
                           dry_run=dry_run).report
    if dry_run:
        return
    import pandas as pd

    from ..report.fleet import policy_means

    df = pd.read_csv(exp / "fleet" / "replay.csv")
    typer.echo("\nMeans over the scored drives, per policy (fleet/replay.csv):\n")
    typer.echo(policy_means(df).round(1).to_string())
    typer.echo(f"\nReport: {report}")


def demo_cmd(
    out: Path = typer.Option(Path("demo_out"), "--out", "-o", help="Experiment folder."),
    workers: int = typer.Option(2, help="Worker processes."),
) -> None:
    """The demo: the synthetic 'demo' world end to end, printing the summary and the report's path."""
    from ..config import preset

    conf = preset("demo")
    conf.workers = positive(workers, "--workers", integer=True)
    _run(conf, out)


def report_cmd(
    exp: Path = typer.Argument(..., help="Experiment folder (with run.json)."),
    title: str = typer.Option(None, help="Report title (default: the experiment's name)."),
) -> None:
    """(Re)build the HTML report of an experiment folder (a fleet experiment's: its page)."""
    from .. import api

    if (exp / "fleet" / "replay.csv").exists() and not (exp / "selection.json").exists():
        typer.echo(str(api.fleet_report(exp_dir=exp, title=title).path))
        return
    typer.echo(str(api.report(exp_dir=exp, title=title).path))
