"""The demo's stretches from a paper run's training drive (docs/demo.md).

For each log of the paper world: each camera's recall at (0.25 m, 2 deg) over the whole log
and over every candidate 100 m window (``stretch_rules.candidate_starts``: 20 m clear of the
log's ends, the highway's inside the time-gap query's kilometre, no end in a GNSS dropout),
on the drive ``--match`` names; the window each log's recall is nearest
(``recall_matched_stretch``) is printed, with every drive's recall there. ``--out`` writes
the table (every drive's; the test derives DEMO_STRETCHES from it again).

    python benchmarks/demo_stretches.py RUN [--match training|query] [--out FILE]

RUN: a paper run's folder (``placecam run paper``), with results/training.parquet (and
results/query.parquet).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from placecam.data.results import is_multi_camera, read_results
from placecam.evaluate import recall_flags
from placecam.synth.rig import CAMERA_NAMES
from placecam.synth.stretch_rules import (
    candidate_starts,
    demo_stretches_of_log,
    dropout_intervals,
    window_recall,
)
from placecam.synth.writer import build

TOLERANCE = (0.25, 2.0)
LENGTH_M = 100.0


def success_grid(results: pd.DataFrame, timestamps: np.ndarray) -> np.ndarray:
    """[frames x cameras] bool: the camera's image of the frame localized within TOLERANCE (a
    failed image, or none, is a miss)."""
    single = results[~results["camera"].map(is_multi_camera)]
    ok = recall_flags(single["t_err_m"].to_numpy(), single["r_err_deg"].to_numpy(),
                      [TOLERANCE])[:, 0]
    grid = (single[["timestamp", "camera"]].assign(ok=ok)
            .pivot_table(index="timestamp", columns="camera", values="ok", aggfunc="max")
            .reindex(index=np.asarray(timestamps, np.int64), columns=list(CAMERA_NAMES)))
    return grid.fillna(False).astype(bool).to_numpy()


def window_table(run: Path, drive: str, world, plans: dict) -> pd.DataFrame:
    """Per log of ``drive``: one row for the whole log (``window`` = log) and one per candidate
    window, each camera's recall (%) at TOLERANCE (``world``, ``plans``: the paper scenario's)."""
    plan = plans[drive]
    grid = success_grid(read_results(run / "results" / f"{drive}.parquet"), plan.timestamps)
    blocked = dropout_intervals(plans)
    rows = []
    for lg in world.logs:
        starts = candidate_starts((lg.s0, lg.s1), LENGTH_M, None, blocked)
        whole = window_recall(plan.s, grid, np.array([lg.s0]), lg.s1 - lg.s0)[0]
        rec = window_recall(plan.s, grid, starts, LENGTH_M)
        base = {"drive": drive, "log": lg.name, "env": lg.env}
        rows.append({**base, "window": "log", "start_m": lg.s0, "end_m": lg.s1,
                     **dict(zip(CAMERA_NAMES, whole))})
        rows += [{**base, "window": "candidate", "start_m": a, "end_m": a + LENGTH_M,
                  **dict(zip(CAMERA_NAMES, r))} for a, r in zip(starts, rec)]
    out = pd.DataFrame(rows)
    out[list(CAMERA_NAMES)] = out[list(CAMERA_NAMES)].round(2)
    return out


def chosen(table: pd.DataFrame) -> dict[str, tuple[tuple[float, float], ...]]:
    """Per log, the candidate windows (DEMO_STRETCH_COUNT of them, the highway's first in the
    time-gap query's kilometre) whose cameras' recall is nearest the whole log's."""
    out = {}
    for log, t in table.groupby("log", sort=False):
        cand = t[t["window"] == "candidate"]
        whole = t[t["window"] == "log"][list(CAMERA_NAMES)].to_numpy()[0]
        out[log] = demo_stretches_of_log(t["env"].iloc[0], cand["start_m"].to_numpy(),
                                         cand[list(CAMERA_NAMES)].to_numpy(), whole)
    return out


def windows_recall(t: pd.DataFrame, windows) -> tuple[np.ndarray, np.ndarray]:
    """(the mean recall per camera over ``windows``, the whole log's) of one log's table."""
    cams = list(CAMERA_NAMES)
    whole = t[t["window"] == "log"][cams].to_numpy()[0]
    cand = t[t["window"] == "candidate"].set_index("start_m")
    return cand.loc[[a for a, _ in windows], cams].to_numpy().mean(axis=0), whole


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--match", default="training", choices=("training", "query"),
                    help="the drive whose recall the windows are matched on")
    ap.add_argument("--out", type=Path, help="write the window table (CSV), every drive's")
    a = ap.parse_args()
    drives = [d for d in ("training", "query") if (a.run / "results" / f"{d}.parquet").exists()]
    if a.match not in drives:
        raise SystemExit(f"error: {a.run}: no results/{a.match}.parquet")
    _, world, plans = build("paper", seed=0)
    tables = {d: window_table(a.run, d, world, plans) for d in drives}
    if a.out:
        pd.concat(tables.values()).to_csv(a.out, index=False)
    within = {d: 0 for d in drives}
    picks = chosen(tables[a.match])
    for log, windows in picks.items():
        t = tables[a.match]
        where = ", ".join(f"{s0:.0f}-{s1:.0f}" for s0, s1 in windows)
        print(f"{log} {t[t['log'] == log]['env'].iloc[0]:10s} {where} m")
        for d in drives:
            win, whole = windows_recall(tables[d][tables[d]["log"] == log], windows)
            print(f"    {d:9s} " + "  ".join(f"{c} {w:5.1f} ({w - x:+5.1f})"
                                              for c, w, x in zip(CAMERA_NAMES, win, whole)))
            within[d] += int((np.abs(win - whole) <= 10.0).sum())
        spread = t[(t["log"] == log) & (t["window"] == "candidate")][list(CAMERA_NAMES)].std()
        print(f"    {len(t[t['log'] == log]) - 1} candidate windows; std of their {a.match} recall: "
              + "  ".join(f"{c} {v:.1f}" for c, v in spread.items()))
    print("cells within 10 points of the log's: "
          + ", ".join(f"{d} {n} of {4 * len(picks)}" for d, n in within.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
