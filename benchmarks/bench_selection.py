"""Speed and memory of the selection engine (expected cost, selection, evaluation).

Targets (issue: selection engine): exact cost of 1,000,000 places x 4 cameras x 40 samples
<= 10 s; Monte Carlo N = 10,000 for 10,000 places x 4 cameras <= 30 s with bounded memory;
selection + evaluation of a 66 km route (6,600 places, 4 cameras, training + 2 query
traverses at 1 m spacing) <= 5 s.

    python benchmarks/bench_selection.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd

from common import peak_rss_mib, write_result
from placecam.evaluate import evaluate
from placecam.selection.cost import CostConfig, expected_cost_exact, expected_cost_mc
from placecam.selection.places import PlaceConfig
from placecam.selection.table import SelectionConfig, build_selection

CAMS = ["FL", "FR", "SL", "SR"]


def synthetic_samples(P: int, rng) -> np.ndarray:
    s = rng.exponential(0.3, (P, 4, 40))
    s[rng.random(s.shape) < 0.05] = np.inf
    return s


def route_tables(n: int, rng, ts0: int, lateral: float):
    s = np.arange(n, dtype=float)
    xyz = np.stack([s, 30 * np.sin(s / 500.0) + lateral, np.zeros(n)], axis=1)
    frames = pd.DataFrame({"timestamp": ts0 + np.arange(n), "x": xyz[:, 0], "y": xyz[:, 1], "z": 0.0,
                           "prior_x": xyz[:, 0] + rng.normal(0, 2, n),
                           "prior_y": xyz[:, 1] + rng.normal(0, 2, n), "prior_z": 0.0})
    ts = np.repeat(frames["timestamp"].to_numpy(), 5)
    cam = np.tile(CAMS + ["gpnp"], n)
    t = rng.exponential(0.3, len(ts))
    fail = rng.random(len(ts)) < 0.05
    t[fail] = np.inf
    inl = rng.integers(0, 300, len(ts)).astype(float)
    res = pd.DataFrame({"traverse": "q", "timestamp": ts, "camera": cam, "success": ~fail,
                        "num_keypoints": 330.0, "num_matches_3d": inl + 20, "num_inliers": inl,
                        "inlier_ratio": inl / (inl + 20), "t_err_m": t, "r_err_deg": t * 2,
                        "runtime_s": 0.05})
    return res, frames


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="10x smaller problems")
    a = ap.parse_args()
    k = 10 if a.quick else 1
    rng = np.random.default_rng(0)
    rows = []

    P = 10_000 // k
    s = synthetic_samples(P, rng)
    rss0 = peak_rss_mib()
    t0 = time.perf_counter()
    expected_cost_mc(s, 0.1, 2.0, 2.0, n=10_000, rng=np.random.default_rng(0))
    dt = time.perf_counter() - t0
    rows.append((f"Monte Carlo N=10,000, {P:,} places x 4 cams", f"{dt:.2f} s", "30 s" if k == 1 else "-",
                 "yes" if dt <= 30 else "no"))
    grow = peak_rss_mib() - rss0
    rows.append(("Monte Carlo peak memory beyond its input", f"{grow:.0f} MiB",
                 "bounded (chunked)", "yes" if grow < 200 else "no"))

    P = 1_000_000 // k
    s = synthetic_samples(P, rng)
    t0 = time.perf_counter()
    expected_cost_exact(s, 0.1, 2.0, 2.0)
    dt = time.perf_counter() - t0
    rows.append((f"exact cost, {P:,} places x 4 cams x 40 samples", f"{dt:.2f} s", "10 s" if k == 1 else "-",
                 "yes" if dt <= 10 else "no"))
    del s

    n = 66_000 // k
    tr, tf = route_tables(n, rng, 0, 0.0)
    q1, f1 = route_tables(n, rng, 10**7, 1.5)
    q2, f2 = route_tables(n, rng, 2 * 10**7, -1.5)
    logs = pd.DataFrame({"log": [f"log{i + 1}" for i in range(5)], "env": "",
                         "s_start_m": np.linspace(0, n - 1, 6)[:-1], "s_end_m": np.linspace(0, n - 1, 6)[1:]})
    t0 = time.perf_counter()
    sel = build_selection(tr, tf, CAMS, SelectionConfig(PlaceConfig(), CostConfig()), logs)
    t_sel = time.perf_counter() - t0
    evaluate(q1, f1, sel)
    evaluate(q2, f2, sel)
    dt = time.perf_counter() - t0
    rows.append((f"select (Monte Carlo) on {n / 1000:.0f} km ({sel.places.n:,} places)", f"{t_sel:.2f} s", "-", "-"))
    rows.append((f"select + evaluate 2 query traverses, {n / 1000:.0f} km, all policies", f"{dt:.2f} s",
                 "5 s" if k == 1 else "-", "yes" if dt <= 5 else "no"))
    rows.append(("peak memory of the whole benchmark", f"{peak_rss_mib():.0f} MiB", "-", "-"))
    write_result("selection" + ("_quick" if k > 1 else ""), "Selection engine", rows)


if __name__ == "__main__":
    main()
