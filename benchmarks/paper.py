"""The paper's experiment on the synthetic world: the `paper` scenario, all policies, the
report, and RESULTS.md with our tables beside the paper's (not run in CI).

    python benchmarks/paper.py [--out experiments/paper] [--workers 2] [--preset paper]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from placecam.api import evaluate
from placecam.config import preset
from placecam.data.results import read_results
from placecam.evaluate import camera_recall, failures_markdown, summary_markdown
from placecam.experiment import run_experiment
from placecam.report.paper import (
    failures_side_by_side,
    paper_static_recall,
    table1_side_by_side,
    table2_side_by_side,
)

ROOT = Path(__file__).resolve().parents[1]


def md_table(df) -> str:
    cols = list(df.columns)
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        out.append("| " + " | ".join(f"{v:.1f}" if isinstance(v, (float, np.floating)) else str(v)
                                     for v in r.to_numpy()) + " |")
    return "\n".join(out) + "\n"


def camera_table(ev, results) -> str:
    """Single-camera recall at (0.25 m, 2 deg) per log with its environment, beside the paper's
    static camera: the difficulty of the synthetic world, camera by camera."""
    rec = camera_recall(ev, results, 0)
    envs = {str(r.log): str(r.env) for r in ev.slices.drop_duplicates("log").itertuples()}
    static = paper_static_recall()
    rec.insert(0, "env", [envs.get(lg, "") for lg in rec.index])
    rec["best"] = rec.drop(columns="env").max(axis=1)
    rec["paper Static cam"] = [static.get(e, "") for e in rec["env"]]
    return md_table(rec.reset_index().rename(columns={"index": "log"}))


def stage_table(stages: dict) -> str:
    rows = ["| stage | minutes |", "|---|---:|"]
    rows += [f"| {k} | {v.get('seconds', 0.0) / 60:.1f} |" for k, v in stages.items()]
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="experiments/paper")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--length-m", type=float, default=None,
                    help="scale the scenario's route to this length (the full paper scenario is 10 km)")
    ap.add_argument("--slice-m", type=float, default=None, help="slice length (default: the scenario's 1 km)")
    ap.add_argument("--size", default=None, help="image size WxH (default: the scenario's)")
    ap.add_argument("--results-md", default=str(ROOT / "RESULTS.md"))
    a = ap.parse_args()
    conf = preset(a.preset)
    conf.workers = a.workers
    conf.data.length_m = a.length_m
    if a.size:
        conf.data.size = [int(v) for v in a.size.lower().split("x")]
    if a.slice_m:
        conf.selection.places.slice_m = a.slice_m
    exp = Path(a.out)
    t0 = time.perf_counter()
    report = run_experiment(conf, exp)
    wall = time.perf_counter() - t0
    stages = json.loads((exp / "run.json").read_text())["stages"]
    total = sum(v.get("seconds", 0.0) for v in stages.values())
    sel = exp / "selection.json"
    ev = evaluate(results=exp / "results" / "query.parquet", frames=exp / "data" / "query",
                  selection=sel, out=exp / "eval" / "query").evaluation
    parts = ["# Results: the paper's experiment on placecam's synthetic world", "",
             f"Produced by `python {os.path.relpath(sys.argv[0], ROOT)} {' '.join(sys.argv[1:])}` "
             f"({a.preset} scenario{f', scaled to {a.length_m / 1000:g} km' if a.length_m else ''}; its stages "
             f"took {total / 60:.1f} min in all on this machine, this invocation {wall / 60:.1f} min; "
             f"report: `{os.path.relpath(report, ROOT) if report.is_relative_to(ROOT) else report}`).", "",
             "The synthetic logs stand in for the Ford AV logs by environment type (highway, airport, "
             "urban, university, suburban). Numbers are not expected to match the paper's; the "
             "comparison is of shape: which policies lead, and how many slices fail.", "",
             "## Table I: recall (%) per log, query traverse", "", summary_markdown(ev),
             "## Single cameras per log: recall (%) at (0.25 m, 2 deg), query traverse", "",
             "Each camera on its own (a failure counts as a miss); `best` is the best single "
             "camera of the log, the figure to hold beside the paper's static camera.", "",
             camera_table(ev, read_results(exp / "results" / "query.parquet")),
             "## Failed slices", "", failures_markdown(ev),
             "### Static vs dynamic beside the paper", "", md_table(failures_side_by_side(ev)),
             "## Table I beside the paper (per environment)", "", md_table(table1_side_by_side(ev))]
    tg = exp / "results" / "query_timegap.parquet"
    if tg.exists():
        ev2 = evaluate(results=tg, frames=exp / "data" / "query_timegap", selection=sel,
                       out=exp / "eval" / "query_timegap").evaluation
        parts += ["## Table II: the time-gap query", "", summary_markdown(ev2),
                  "### Beside the paper's Table II", "", md_table(table2_side_by_side(ev2))]
    comp = ev.compute[["name", "cameras_per_frame", "seconds_per_frame"]]
    parts += ["## Compute cost per policy", "", md_table(comp),
              "## Stage times (this machine)", "", stage_table(stages)]
    Path(a.results_md).write_text("\n".join(parts) + "\n")
    print(f"wrote {a.results_md}")


if __name__ == "__main__":
    main()
