"""The fleet experiment's figures and report page (``placecam run fleet``).

From ``fleet/replay.csv`` (one row per traverse index and policy) and the data's scene.json:
recall and failed slices against the traverse index per policy (``fleet/recall.png``,
``fleet/failed_slices.png``), each policy's mean over the drives against the cameras it
localizes per frame (``fleet/compute.png``: the policies on the Pareto axes), and one
self-contained page (``report.html``) with the drives, the world's change events and the
tables.
"""

from __future__ import annotations

import base64
import html
import re
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from ..utils.fileio import read_json, write_text
from .html import CSS

_RECALL = re.compile(r"^recall_([0-9.]+)_([0-9.]+)$")


def recall_columns(df: pd.DataFrame) -> list[str]:
    """The replay table's recall columns (``recall_<t>_<r>``), in their order."""
    return [c for c in df.columns if _RECALL.match(c)]


def failed_columns(df: pd.DataFrame, percent: bool = True) -> list[str]:
    """The failed-slice columns per tolerance: percent (default) or counts."""
    pre = "failed_slices_percent_" if percent else "failed_slices_"
    return [c for c in df.columns if c.startswith(pre) and c[len(pre):].isdigit()]


def _style(policy: str, k: int) -> dict:
    """Line style of a policy: the oracle dashed grey, the paper's train-once black, recency
    dashed, the self-supervised ones dotted."""
    import matplotlib.pyplot as plt

    if policy == "oracle":
        return {"color": "0.5", "ls": "--", "lw": 1.2}
    if policy == "train_once":
        return {"color": "k", "ls": "-", "lw": 2.0}
    ls = ":" if policy.startswith("selfsup_") else ("--" if policy.endswith("_recency") else "-")
    colours = [plt.get_cmap("tab10")(i) for i in (0, 1, 2, 3, 4, 5, 6, 8, 9)]  # no grey
    return {"color": colours[k % len(colours)], "ls": ls, "lw": 1.3}


def _policy_colours(df: pd.DataFrame) -> dict[str, dict]:
    pols = list(dict.fromkeys(df["policy"]))
    base = sorted({p.removesuffix("_recency") for p in pols})
    return {p: _style(p, base.index(p.removesuffix("_recency"))) for p in pols}


def plot_over_traverses(df: pd.DataFrame, columns: list[str], path: Path, ylabel: str,
                        titles: list[str]) -> Path:
    """One panel per column: the value against the traverse index, a line per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = _policy_colours(df)
    fig, axes = plt.subplots(1, len(columns), figsize=(4.6 * len(columns), 4.0), squeeze=False)
    for ax, col, title in zip(axes[0], columns, titles, strict=True):
        for pol, g in df.groupby("policy", sort=False):
            g = g.sort_values("traverse_index")
            ax.plot(g["traverse_index"], g[col], marker="o", ms=3, label=pol, **styles[pol])
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("traverse index")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        _date_ticks(ax, df)
    axes[0][-1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    return _save(fig, path)


def _date_ticks(ax, df: pd.DataFrame) -> None:
    ks = sorted(df["traverse_index"].unique())
    ax.set_xticks(ks)
    if "date" in df.columns:
        dates = df.drop_duplicates("traverse_index").set_index("traverse_index")["date"]
        ax.set_xticklabels([f"{k}\n{str(dates[k])[:7]}" for k in ks], fontsize=7)


def plot_compute(df: pd.DataFrame, recall_col: str, failed_col: str, path: Path) -> Path:
    """Each policy's mean over the drives: failed slices and recall against the cameras it
    localizes per frame (the axes of the Pareto front)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = policy_means(df)
    styles = _policy_colours(df)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, col, lab in ((axes[0], failed_col, "failed slices (%)"),
                         (axes[1], recall_col, "recall (%)")):
        for pol, r in m.iterrows():
            ax.scatter(r["cameras_per_frame"], r[col], color=styles[pol]["color"], s=28)
            ax.annotate(pol, (r["cameras_per_frame"], r[col]), fontsize=6,
                        xytext=(3, 2), textcoords="offset points")
        ax.set_xlabel("cameras localized per frame")
        ax.set_ylabel(lab + ", mean over the drives")
        ax.grid(alpha=0.3)
    axes[1].set_title(recall_col.replace("recall_", "recall at ").replace("_", " m, ") + " deg",
                      fontsize=10)
    axes[0].set_title(failed_col.replace("failed_slices_percent_", "failed slices, tolerance "),
                      fontsize=10)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def policy_means(df: pd.DataFrame) -> pd.DataFrame:
    """Per policy (in the table's order): the mean of every metric over the drives scored."""
    cols = [*recall_columns(df), *failed_columns(df), "cameras_per_frame",
            "extra_localizations_percent"]
    cols = [c for c in cols if c in df.columns]
    order = list(dict.fromkeys(df["policy"]))
    return df.groupby("policy")[cols].mean().loc[order]


def fleet_figures(df: pd.DataFrame, out_dir: Path, prefix: str = "") -> dict[str, Path]:
    """The fleet's figures in ``out_dir`` (file names after ``prefix``): recall, failed
    slices, compute."""
    rc, fc = recall_columns(df), failed_columns(df)
    tol = [c.replace("recall_", "").replace("_", " m, ") + " deg" for c in rc]
    figs = {
        "recall": plot_over_traverses(df, rc, out_dir / f"{prefix}recall.png", "recall (%)",
                                      [f"recall at {t}" for t in tol]),
        "failed_slices": plot_over_traverses(df, fc, out_dir / f"{prefix}failed_slices.png",
                                             "failed slices (%)",
                                             [f"failed slices at {t}" for t in tol[:len(fc)]]),
    }
    if rc and fc and "cameras_per_frame" in df.columns:
        figs["compute"] = plot_compute(df, rc[0], fc[0], out_dir / f"{prefix}compute.png")
    return figs


def _camera_replay_section(exp_dir: Path) -> list[str]:
    """The replay over the single cameras only (``fleet/replay_cameras.csv``), if there."""
    csv = exp_dir / "fleet" / "replay_cameras.csv"
    if not csv.exists():
        return []
    df = pd.read_csv(csv)
    figs = fleet_figures(df, exp_dir / "fleet", prefix="cameras_")
    return ["<h2>The paper's setting: one camera per frame (fleet/replay_cameras.csv)</h2>",
            '<p class="note">The same replay over the four single-camera arms only, as the '
            "paper deploys (GPnP over all four cameras, when it is an arm, is the best arm of "
            "nearly every place).</p>", _table(policy_means(df)),
            _img(figs["recall"], "recall, single cameras"),
            _img(figs["failed_slices"], "failed slices, single cameras")]


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _table(df: pd.DataFrame, index: bool = True) -> str:
    d = df.reset_index() if index else df
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in d.columns)

    def cell(v) -> str:
        if isinstance(v, (float, np.floating)):
            return "-" if not np.isfinite(v) else f"{v:.1f}"
        return html.escape(str(v))

    rows = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>"
                   for r in d.itertuples(index=False))
    return f'<div class="wide"><table><tr>{head}</tr>{rows}</table></div>'


def drives_table(scene: dict) -> pd.DataFrame:
    """The drives of scene.json: date, weather, season, wetness, frames."""
    rows = []
    for name, t in scene["traverses"].items():
        c = t["conditions"]
        rows.append({"traverse": name, "date": c["date"], "weather": c.get("weather", "-"),
                     "season": c["season"], "wet": c["wet"], "frames": t["frames"]})
    return pd.DataFrame(rows).set_index("traverse")


def events_table(scene: dict) -> pd.DataFrame:
    """The world's change events on the route (scene.json), in date order."""
    evs = scene.get("effects", {}).get("change_events", [])
    length = float(scene.get("length_m", np.inf))
    rows = [{"date": e["date"], "until": e.get("until", ""), "kind": e["kind"],
             "side": e.get("side", ""), "s_start_m": e.get("s_start_m", np.nan),
             "s_end_m": e.get("s_end_m", np.nan)}
            for e in evs if "s_start_m" in e and e["s_end_m"] >= 0 and e["s_start_m"] <= length]
    return pd.DataFrame(rows, columns=["date", "until", "kind", "side", "s_start_m",
                                       "s_end_m"]).sort_values("date", kind="stable")


def fleet_section(exp_dir: Path) -> list[str]:
    """The fleet replay's table and figures as a section of another page (an experiment
    folder that also holds ``fleet/replay.csv``); nothing without it."""
    csv = Path(exp_dir) / "fleet" / "replay.csv"
    if not csv.exists():
        return []
    df = pd.read_csv(csv)
    figs = fleet_figures(df, csv.parent)
    return ["<h2>Fleet replay: the policies over the drives (fleet/replay.csv)</h2>",
            _table(policy_means(df)), _img(figs["recall"], "recall"),
            _img(figs["failed_slices"], "failed slices")]


def build_fleet_report(exp_dir: Path, df: pd.DataFrame, title: str = "placecam fleet",
                       run_info: dict | None = None) -> Path:
    """The fleet experiment's page ``exp_dir/report.html`` (figures in ``exp_dir/fleet``)."""
    exp_dir = Path(exp_dir)
    figs = fleet_figures(df, exp_dir / "fleet")
    scene = read_json(exp_dir / "data" / "scene.json", "scene description")
    evs = events_table(scene)
    counts = Counter(e["kind"] for e in scene.get("effects", {}).get("change_events", []))
    parts = [f"<h1>{html.escape(title)}</h1>",
             f'<p class="note">Generated {datetime.now(UTC).isoformat(timespec="seconds")}. '
             f"Scenario {html.escape(scene['scenario'])}, {scene['length_m']:g} m, "
             f"{len(scene['traverses']) - 1} fleet drives; traverse 0 trains every policy, "
             "traverses 1.. are scored (counterfactual replay).</p>",
             "<h2>Policies over the drives (mean)</h2>", _table(policy_means(df)),
             "<h2>Recall against the traverse index</h2>", _img(figs["recall"], "recall"),
             "<h2>Failed slices against the traverse index</h2>",
             _img(figs["failed_slices"], "failed slices")]
    if "compute" in figs:
        parts += ["<h2>Accuracy against compute</h2>", _img(figs["compute"], "compute")]
    pareto = exp_dir / "fleet" / "pareto" / "pareto.png"
    if pareto.exists():
        parts += ["<h2>Arms beyond one camera: the Pareto front</h2>",
                  '<p class="note">Per place the arm minimizing expected cost + lambda x '
                  "cameras localized, learned on the first drive and judged on the last, at "
                  "each lambda (the line), and the paper's policies (points): "
                  "fleet/pareto/points.csv.</p>", _img(pareto, "Pareto front")]
    parts += _camera_replay_section(exp_dir)
    parts += ["<h2>The drives</h2>", _table(drives_table(scene)),
              "<h2>The world's changes</h2>",
              '<p class="note">Every event persists from its date on (roadworks until their '
              "end date, then the strip is resurfaced). All events in the world: "
              + html.escape(", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
              + "; on the route:</p>", _table(evs, index=False),
              "<details><summary>The replay table (fleet/replay.csv)</summary>",
              _table(df, index=False), "</details>"]
    if run_info and run_info.get("stages"):
        st = pd.DataFrame([{"stage": k, "seconds": v.get("seconds", np.nan)}
                           for k, v in run_info["stages"].items()]).set_index("stage")
        parts += ["<h2>Stage times</h2>", _table(st)]
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>"
            f"{html.escape(title)}</title><style>{CSS}</style></head><body>"
            + "\n".join(parts) + "</body></html>")
    out = exp_dir / "report.html"
    write_text(out, page)
    return out
