"""Sensitivity of the dynamic policy to the cost exponent p, the KDE bandwidth h and x_max.

The paper reports its results as insensitive to these; this re-learns the selection for each
variant on the same training results and evaluates it on the same query results.
"""

from __future__ import annotations

from dataclasses import replace

import pandas as pd

from .evaluate import EvalConfig, evaluate
from .selection.table import Selection, SelectionConfig, build_selection

DEFAULT_GRID = (
    [{"p": p} for p in (1.0, 2.0, 3.0)]
    + [{"bandwidth": h} for h in (0.05, 0.2, 0.5)]
    + [{"x_max": x} for x in (1.0, 5.0)]
)


def ablation(
    train_results: pd.DataFrame, train_frames: pd.DataFrame, query_results: pd.DataFrame,
    query_frames: pd.DataFrame, base: Selection, logs: pd.DataFrame | None = None,
    grid: list[dict] | None = None, eval_conf: EvalConfig | None = None,
) -> pd.DataFrame:
    """One row per variant: its parameters, dynamic recall per tolerance, failed slices, and
    the share of places whose camera differs from the base selection."""
    eval_conf = replace(eval_conf or EvalConfig(), policies=["dynamic"])
    rows = []
    for change in grid or DEFAULT_GRID:
        cost = replace(base.config.cost, **change)
        conf = SelectionConfig(places=base.config.places, cost=cost, min_samples=base.config.min_samples)
        sel = build_selection(train_results, train_frames, base.cameras, conf, logs)
        ev = evaluate(query_results, query_frames, sel, eval_conf)
        s = ev.summary.loc["dynamic", "All"]
        row = {"p": cost.p, "bandwidth": cost.bandwidth, "x_max": cost.x_max,
               "changed": ", ".join(f"{k}={v:g}" for k, v in change.items())}
        for j, (th, v) in enumerate(s.items()):
            row[f"recall_{th}"] = v
            row[f"failed_slices_{j}"] = int(ev.failures.iloc[j]["failed_slices"])
        row["places_changed_percent"] = 100.0 * float(
            (sel.table["chosen_camera"].to_numpy() != base.table["chosen_camera"].to_numpy()).mean()
        )
        rows.append(row)
    return pd.DataFrame(rows)
