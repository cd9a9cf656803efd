"""The compute-accuracy figure of the arm selection (issue #17 item 5): failed-slice
percentage and recall at the first tolerance against cameras localized per frame, the lambda
sweep as a line and the paper's policies as labelled points on the same axes."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ..evaluate import pareto_front  # noqa: E402
from .figures import _save  # noqa: E402

SWEEP_COLOUR, POLICY_COLOUR, BUDGET_COLOUR = "#1f77b4", "#d62728", "#2ca02c"


def _panel(ax, points: pd.DataFrame, y: str, ylabel: str, maximize: bool) -> None:
    """One axis: the sweep (line through its points in lambda order, front bold), the
    budget points and the policies, each policy labelled."""
    sweep = points[points["kind"] == "lambda"].sort_values("lambda")
    ax.plot(sweep["cameras_per_frame"], sweep[y], "-o", color=SWEEP_COLOUR, ms=4, lw=1,
            alpha=0.6, label="arm selection, lambda sweep")
    front = pareto_front(sweep, y=y, maximize=maximize)
    ax.plot(front["cameras_per_frame"], front[y], "-", color=SWEEP_COLOUR, lw=2.2,
            label="Pareto front of the sweep")
    for lam, x, v in zip(sweep["lambda"], sweep["cameras_per_frame"], sweep[y]):
        ax.annotate(f"{lam:g}", (x, v), fontsize=6, color=SWEEP_COLOUR, xytext=(3, 3),
                    textcoords="offset points")
    bud = points[points["kind"] == "budget"]
    if len(bud):
        ax.plot(bud["cameras_per_frame"], bud[y], "s", color=BUDGET_COLOUR, ms=5,
                label="arm selection, cost budget")
    pol = points[points["kind"] == "policy"]
    ax.plot(pol["cameras_per_frame"], pol[y], "D", color=POLICY_COLOUR, ms=5, ls="none",
            label="policies (one camera or all)")
    for name, x, v in zip(pol["name"], pol["cameras_per_frame"], pol[y]):
        ax.annotate(name, (x, v), fontsize=7, color=POLICY_COLOUR, xytext=(4, -9),
                    textcoords="offset points")
    ax.set_xlabel("cameras localized per frame")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def plot_pareto(points: pd.DataFrame, path: str | Path, level: int = 0,
                title: str | None = None) -> Path:
    """Failed slices (%) and recall (%) at tolerance ``level`` against cameras localized per
    frame (``points``: :func:`placecam.evaluate.operating_points` rows of kinds "lambda",
    "budget" and "policy", as :func:`placecam.evaluate.arm_study` gives)."""
    rec = [c for c in points.columns if c.startswith("recall_")][level]
    t, r = rec.split("_")[1:3]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    fail = f"failed_slices_percent_{level}"
    _panel(axes[0], points, fail, f"failed slices (%) at {t} m, {r} deg", maximize=False)
    axes[0].set_ylim(-3, max(10.0, 1.1 * float(np.nanmax(points[fail].to_numpy(float)))
                              if len(points) else 10.0))  # no failure: a flat line at 0, not -0.04..0.04
    _panel(axes[1], points, rec, f"recall (%) at {t} m, {r} deg", maximize=True)
    x = points["cameras_per_frame"].to_numpy(float)
    for ax in axes:
        ax.set_xlim(0.8, max(2.0, float(np.nanmax(x)) + 0.3) if len(x) else 4.3)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(title or "Compute against accuracy: the arm selection's lambda sweep and the "
                          "policies", y=1.0)
    fig.tight_layout()
    return _save(fig, Path(path))


def pareto_section(points_csv: str | Path, fig_dir: str | Path) -> tuple[Path | None, pd.DataFrame]:
    """For the HTML report: the figure of a run's ``arms/points.csv`` (None without it) and
    the points table to show beside it."""
    p = Path(points_csv)
    if not p.exists():
        return None, pd.DataFrame()
    points = pd.read_csv(p)
    png = plot_pareto(points, Path(fig_dir) / "pareto.png")
    keep = ["kind", "name", "cameras_per_frame", "seconds_per_frame",
            *[c for c in points.columns if c.startswith("recall_")][:1],
            "failed_slices_0", "failed_slices_percent_0"]
    return png, points[[c for c in keep if c in points.columns]]
