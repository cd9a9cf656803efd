"""Figures of the calibration-sensitivity study: recall and failed slices against the error.

The study table (:func:`placecam.studies.rig_calibration.level_table`, one row per level and
policy or camera) gives two sweeps through today's calibration: recall and failed slices
against the rotation error at one translation error, and against the translation error at one
rotation error. Each figure has a column per tolerance, recall on top and failed slices
below: the policies of :data:`FIGURE_POLICIES` (GPnP and its variants dashed) and each
single camera on every frame (grey, dotted); every other row (the GPnP of each camera pair,
``camera:gpnp-FL-SL``) is in the table only.
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ..selection.policies import POLICY_NAMES  # noqa: E402
from .figures import _save  # noqa: E402

TODAY = {"rotation_deg": 0.15, "translation_cm": 1.0}  # the synthetic world's rigs.txt error
AXIS_LABEL = {"rotation_deg": "rotation error (deg per axis)",
              "translation_cm": "translation error (cm per axis)"}


def recall_columns(table: pd.DataFrame) -> list[str]:
    """The table's recall columns (``recall_<m>_<deg>``), in tolerance order."""
    return [c for c in table.columns if re.fullmatch(r"recall_[0-9.]+_[0-9.]+", c)]


def sweep(table: pd.DataFrame, axis: str) -> pd.DataFrame:
    """The rows of the sweep along ``axis`` (rotation_deg or translation_cm): the other
    error held at the level nearest today's (:data:`TODAY`)."""
    other = "translation_cm" if axis == "rotation_deg" else "rotation_deg"
    held = table[other].unique()
    if not len(held):
        return table.iloc[:0]
    v = held[np.argmin(np.abs(held - TODAY[other]))]
    return table[table[other] == v].sort_values(axis)


# the lines of a figure: the policies a rig owner compares, GPnP and its variants dashed, and
# each single camera on every frame dotted (every other row is in the table)
FIGURE_POLICIES = ("random", "static", "dynamic", "hybrid", "inliers", "gpnp", "gpnp_alone",
                   "gpnp_weighted", "gpnp_best2")


def _style(policy: str, k: int) -> dict:
    colour = plt.get_cmap("tab10")(k % 10)
    if policy.startswith("gpnp"):
        return {"ls": "--", "lw": 1.6, "marker": "s", "ms": 3, "color": colour}
    if policy.startswith("camera:"):
        return {"ls": ":", "lw": 1.0, "marker": ".", "ms": 3, "color": "0.45"}
    return {"ls": "-", "lw": 1.6, "marker": "o", "ms": 3, "color": colour}


def _lines(rows: pd.DataFrame) -> list[str]:
    """The policies and cameras drawn, in legend order."""
    have = list(dict.fromkeys(rows["policy"]))
    cams = [p for p in have if p.startswith("camera:") and not p.startswith("camera:gpnp")]
    return [p for p in FIGURE_POLICIES if p in have] + cams


def plot_lines(rows: pd.DataFrame, axis: str, path: Path, title: str, xlabel: str,
               mark: float | None = None) -> Path:
    """Recall (top) and failed slices (bottom) per tolerance against column ``axis``, one
    line per policy or camera of ``rows``; ``mark``: a vertical line (today's level)."""
    cols = recall_columns(rows)
    fig, axes = plt.subplots(2, len(cols), figsize=(4.2 * len(cols), 6.4), squeeze=False,
                             sharex=True)
    for k, policy in enumerate(_lines(rows)):
        x = rows[rows["policy"] == policy].sort_values(axis)
        label = POLICY_NAMES.get(policy, policy.replace("camera:", "camera "))
        for j, c in enumerate(cols):
            axes[0, j].plot(x[axis], x[c], label=label, **_style(policy, k))
            axes[1, j].plot(x[axis], x[f"failed_slices_{j}"], **_style(policy, k))
    total = int(rows["total_slices"].max()) if len(rows) else 0
    for j, c in enumerate(cols):
        t, r = c.split("_")[1:]
        axes[0, j].set_title(f"{t} m / {r} deg")
        axes[0, j].set_ylabel("recall %")
        axes[0, j].set_ylim(0, 102)  # a line at 100 % stays visible
        axes[1, j].set_ylabel(f"failed slices (of {total})")
        axes[1, j].set_ylim(-0.3, max(total, 1) + 0.3)
        axes[1, j].set_xlabel(xlabel)
        for ax in axes[:, j]:
            if mark is not None:
                ax.axvline(mark, color="k", lw=0.6, alpha=0.4)
            ax.grid(alpha=0.3)
    axes[0, -1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.0))
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_sweep(table: pd.DataFrame, axis: str, path: Path) -> Path:
    """The sweep along ``axis`` (:func:`sweep`) as :func:`plot_lines`."""
    rows = sweep(table, axis)
    held = "translation_cm" if axis == "rotation_deg" else "rotation_deg"
    fixed = rows[held].iloc[0] if len(rows) else float("nan")
    return plot_lines(rows, axis, path, "Query recall against the rig calibration error "
                      f"({held} = {fixed:g})", AXIS_LABEL[axis], TODAY[axis])


def calibration_figures(table: pd.DataFrame, out_dir: str | Path) -> list[Path]:
    """``calibration_rotation.png`` and ``calibration_translation.png`` in ``out_dir`` (a
    sweep with a single level is left out)."""
    out = []
    for axis, name in (("rotation_deg", "rotation"), ("translation_cm", "translation")):
        if sweep(table, axis)[axis].nunique() > 1:
            out.append(plot_sweep(table, axis, Path(out_dir) / f"calibration_{name}.png"))
    return out


def plot_time_offsets(table: pd.DataFrame, variant: str, path: Path) -> Path:
    """Recall and failed slices against the cameras' capture offset, one variant."""
    return plot_lines(table[table["variant"] == variant], "offset_ms", path,
                      f"Query recall against the cameras' capture offset ({variant} GPnP)",
                      "capture offset d (ms)")


def time_offset_figures(table: pd.DataFrame, out_dir: str | Path) -> list[Path]:
    """``time_offset_<variant>.png`` in ``out_dir``, one per variant of the table."""
    return [plot_time_offsets(table, v, Path(out_dir) / f"time_offset_{v}.png")
            for v in table["variant"].unique()]
