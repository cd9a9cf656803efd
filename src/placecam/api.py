"""The Python API a notebook user calls: each stage as one function over paths."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from .cost import CostConfig
from .evaluate import EvalConfig, Evaluation, evaluate
from .frames import read_frames
from .places import PlaceConfig, read_logs
from .results import read_results
from .selection import Selection, SelectionConfig, build_selection, load_selection


def select(
    results: str | Path, frames: str | Path, out_dir: str | Path, logs: str | Path | None = None,
    places: PlaceConfig | None = None, cost: CostConfig | None = None, min_samples: int = 5,
    cameras: list[str] | None = None,
) -> tuple[Selection, tuple[Path, Path]]:
    """Training results + training frames -> ``selection.parquet`` and ``selection.json``."""
    conf = SelectionConfig(places=places or PlaceConfig(), cost=cost or CostConfig(),
                           min_samples=min_samples)
    res = read_results(results, require_errors=True, cameras=cameras)
    fr = read_frames(frames)
    lg = read_logs(logs) if logs else None
    sel = build_selection(res, fr, cameras=cameras, conf=conf, logs=lg, source=str(results))
    return sel, sel.save(out_dir)


def evaluate_results(
    results: str | Path, frames: str | Path, selection: str | Path, out_dir: str | Path,
    policies: list[str] | None = None, seed: int = 0, conf: EvalConfig | None = None,
) -> tuple[Evaluation, dict[str, Path]]:
    """Query results + selection -> evaluation tables in ``out_dir``."""
    sel = load_selection(selection)
    res = read_results(results, require_errors=True, cameras=sel.cameras)
    fr = read_frames(frames)
    conf = replace(conf or EvalConfig(), policies=policies or (conf.policies if conf else None), seed=seed)
    ev = evaluate(res, fr, sel, conf, source=str(results))
    return ev, ev.save(out_dir)
