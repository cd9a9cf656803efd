"""``placecam run`` and ``placecam demo``: the whole experiment, data to report."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add ``run`` and ``demo`` to the app."""
    app.command("run")(run_cmd)
    app.command("demo")(demo_cmd)


def _finish(exp: Path, report: Path) -> None:
    from ..fileio import read_table

    summary = exp / "eval" / "query" / "summary.md"
    if summary.exists():
        typer.echo("\nRecall (%) on the query traverse, per log and tolerance:\n")
        typer.echo(summary.read_text())
    f = exp / "eval" / "query" / "failures.csv"
    if f.exists():
        df = read_table(f)
        typer.echo("Failed slices (recall below 30 / 50 / 70 % at 0.25 / 0.5 / 5 m):")
        for pol in ("static", "dynamic"):
            x = df[df["policy"] == pol]
            typer.echo(f"  {pol:8s} " + "  ".join(
                f"{r.tolerance_m:g} m: {r.failed_slices}/{r.total_slices}" for r in x.itertuples()))
    typer.echo(f"\nReport: {report}")


def run_cmd(
    config: Path = typer.Argument(..., help="Experiment configuration (TOML), or a preset name: tiny, demo, paper."),
    out: Path = typer.Option(None, help="Experiment folder (default: experiments/<config name>)."),
    workers: int = typer.Option(None, help="Worker processes (default: the configuration's)."),
) -> None:
    """Run an experiment: data -> features -> maps -> localize -> select -> evaluate -> report."""
    from ..config import load_config, preset
    from ..pipeline import run_experiment

    conf = preset(str(config)) if str(config) in ("tiny", "demo", "paper") and not config.exists() else load_config(config)
    if workers:
        conf.workers = workers
    exp = out or Path("experiments") / config.stem
    report = run_experiment(conf, exp, echo=typer.echo)
    _finish(exp, report)


def demo_cmd(
    out: Path = typer.Option(Path("demo_out"), help="Experiment folder."),
    workers: int = typer.Option(2, help="Worker processes."),
) -> None:
    """The demo: the synthetic 'demo' world end to end, printing the summary and the report's path."""
    from ..config import preset
    from ..pipeline import run_experiment

    conf = preset("demo")
    conf.workers = workers
    report = run_experiment(conf, out, echo=typer.echo)
    _finish(out, report)
