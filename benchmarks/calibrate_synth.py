"""Difficulty of the synthetic world: single-camera recall per environment, measured with the
project's own stages (SIFT, maps, localization) on a generated route; no camera selection.

    python benchmarks/calibrate_synth.py [--out experiments/calib_360] [--size 360x270]
        [--length-m 1000 | --windows START:END,...] [--query-step 2]
        [--results-md benchmarks/results/calibration.md]

Generates the `paper` scenario scaled to ``--length-m`` (mapping and query traverses only;
resumes if present), then runs :func:`placecam.calibration.evaluate_stretch` once per log
(each log's query frames, every ``--query-step``-th, against a map of the mapping frames
within 30 m of the log) and writes recall at (0.25 m, 2 deg), median translation error and
median inliers per environment and camera, beside the paper's static camera.

``--windows 700:900,1500:1700,...`` measures stretches of the full-length (10 km) route
instead: only the frames those stretches need are rendered (``generate(..., frames=...)``),
so a calibration round sees full-scale roadside at a tenth of the rendering.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import pandas as pd

from common import RESULTS, machine
from placecam.calibration import evaluate_stretch, figures, stretch_frames
from placecam.report.paper import paper_static_recall
from placecam.synth import generate
from placecam.synth.writer import build

MARGIN_M = 30.0  # the map of a stretch: the mapping frames this far beyond it


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="experiments/calib_360")
    ap.add_argument("--size", default="360x270")
    ap.add_argument("--length-m", type=float, default=1000.0)
    ap.add_argument("--query-step", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--windows", default=None,
                    help="comma-separated START:END route stretches (m) of the full-length "
                         "route to render and measure instead of whole logs")
    ap.add_argument("--results-md", default=str(RESULTS / "calibration.md"))
    a = ap.parse_args()
    size = tuple(int(v) for v in a.size.lower().split("x"))
    out = Path(a.out)
    if a.windows and a.length_m != ap.get_default("length_m"):
        ap.error("--windows measures stretches of the full-length route; drop --length-m")
    length = None if a.windows else a.length_m
    t0 = time.perf_counter()
    stretches, frames = None, None
    if a.windows:
        stretches = [tuple(float(v) for v in w.split(":")) for w in a.windows.split(",")]
        _, _, plans = build("paper", 0, length)
        # render exactly the frames evaluate_stretch will crop out of each stretch
        frames = {"mapping": set(), "query": set()}
        for st in stretches:
            m_idx, q_idx = stretch_frames(plans["mapping"].s, plans["query"].s, st,
                                          a.query_step, MARGIN_M)
            frames["mapping"].update(m_idx)
            frames["query"].update(q_idx)
        frames = {k: sorted(v) for k, v in frames.items()}
    generate(out, "paper", 0, length, size, ["mapping", "query"], progress=False, frames=frames)
    t_gen = time.perf_counter() - t0
    logs = json.loads((out / "scene.json").read_text())["logs"]
    if stretches is None:
        stretches = [(lg["s_start_m"], lg["s_end_m"]) for lg in logs]
    rows = []
    t0 = time.perf_counter()
    for lo, hi in stretches:
        env = [lg["env"] for lg in logs if lg["s_start_m"] <= 0.5 * (lo + hi) < lg["s_end_m"]]
        if not env:
            sys.exit(f"--windows: {lo:g}:{hi:g} is not on the route (0-{logs[-1]['s_end_m']:g} m)")
        r = pd.DataFrame(evaluate_stretch(out, s_range=(lo, hi), query_step=a.query_step,
                                          workers=a.workers, margin_m=MARGIN_M))
        env = env[0]
        r["env"] = env
        rows.append(r)
    t_loc = time.perf_counter() - t0
    f = figures(pd.concat(rows, ignore_index=True))
    rec = f.recall_pct.unstack()
    rec["best"] = rec.max(axis=1)
    rec["paper Static cam"] = rec.index.map(paper_static_recall())
    order = [lg["env"] for lg in logs if lg["env"] in rec.index]
    rec = rec.reindex(order)
    terr = f.median_t_err_m.unstack().reindex(order)
    inl = f.median_inliers.unstack().reindex(order)
    cams = list(terr.columns)
    lines = [
        f"## Difficulty of the synthetic world at {a.size} (`benchmarks/calibrate_synth.py`)",
        "",
        "Command: `python " + " ".join(shlex.quote(x) for x in sys.argv) + "`  ",
        f"Machine: {machine()}; generation {t_gen / 60:.1f} min, stages {t_loc / 60:.1f} min.",
        "",
        (f"`paper` scenario at full length, stretches {a.windows} (m along the route), "
         if a.windows else f"`paper` scenario scaled to {a.length_m / 1000:g} km, ")
        + "query traverse (October) against "
        f"the mapping traverse (August), one query frame in {a.query_step}, single cameras. "
        "Recall (%) at (0.25 m, 2 deg); median translation error (m, failures infinite) and "
        "median inliers per image.",
        "",
        "| env | " + " | ".join(cams) + " | best | paper Static cam | median t_err "
        + " / ".join(cams) + " | median inliers " + " / ".join(cams) + " |",
        "|---|" + "---:|" * (len(cams) + 4),
    ]
    for env in order:
        lines.append(
            f"| {env} | " + " | ".join(f"{rec.loc[env, c]:.0f}" for c in cams)
            + f" | {rec.loc[env, 'best']:.0f} | {rec.loc[env, 'paper Static cam']:.1f} | "
            + " / ".join(f"{terr.loc[env, c]:.2f}" for c in cams) + " | "
            + " / ".join(f"{inl.loc[env, c]:.0f}" for c in cams) + " |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    Path(a.results_md).parent.mkdir(parents=True, exist_ok=True)
    Path(a.results_md).write_text(text)


if __name__ == "__main__":
    main()
