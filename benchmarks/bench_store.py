"""Benchmark of the statistics store: ``update`` of a 10 km traverse into a store holding 100
traverses, and ``select`` from that store (targets: <= 10 s each).

Results tables have the shape of placecam's (tests/selection_fixtures.py's columns, one row
per frame and camera, failures as inf), synthesized vectorized at 1 frame per metre on a
straight route with a small lateral drift per traverse, 4 cameras, one traverse a week.

    python benchmarks/bench_store.py [--traverses 100] [--length-m 10000] [--out DIR]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from placecam.selection.store import select_from_store, update_store

CAMERAS = ["cam0", "cam1", "cam2", "cam3"]
WEEK_US = 7 * 86_400 * 1_000_000


def traverse_tables(i: int, length_m: float, seed: int = 0) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Results and frames of traverse ``i``: errors per camera log-normal, 5 % failures."""
    rng = np.random.default_rng(seed + i)
    n = int(length_m) + 1
    s = np.arange(n, dtype=float)
    ts = i * WEEK_US + np.arange(n, dtype=np.int64) * 100_000
    frames = pd.DataFrame({"timestamp": ts, "x": s, "y": rng.normal(0, 0.5) + 0 * s, "z": 0.0,
                           "prior_x": s, "prior_y": 0.0, "prior_z": 0.0})
    C = len(CAMERAS)
    err = np.exp(rng.normal(-2.0, 1.0, (n, C)))
    fail = rng.random((n, C)) < 0.05
    err[fail] = np.inf
    nin = np.where(fail, 0, 100)
    res = pd.DataFrame({
        "traverse": f"t{i:03d}", "timestamp": np.repeat(ts, C), "camera": np.tile(CAMERAS, n),
        "success": ~fail.ravel(), "num_keypoints": 300, "num_matches_3d": nin.ravel() + 20,
        "num_inliers": nin.ravel(), "inlier_ratio": nin.ravel() / (nin.ravel() + 20),
        "t_err_m": err.ravel(), "r_err_deg": err.ravel(), "runtime_s": 0.05,
    })
    return res, frames


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--traverses", type=int, default=100)
    ap.add_argument("--length-m", type=float, default=10_000.0)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    store = Path(a.out or tempfile.mkdtemp(prefix="bench_store_"))
    t0 = time.perf_counter()
    for i in range(a.traverses):
        res, fr = traverse_tables(i, a.length_m)
        update_store(store, res, fr, traverse_id=f"t{i:03d}")
    fill = time.perf_counter() - t0
    res, fr = traverse_tables(a.traverses, a.length_m)
    t0, c0 = time.perf_counter(), time.process_time()
    rep = update_store(store, res, fr, traverse_id=f"t{a.traverses:03d}")
    t_update, c_update = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    again = update_store(store, res, fr, traverse_id=f"t{a.traverses:03d}")
    t_noop = time.perf_counter() - t0
    timings = {}
    for name, kw in (("select (paper: no half-life)", {}),
                     ("select --half-life-days 90", {"half_life_days": 90.0}),
                     ("select --half-life-traverses 10", {"half_life_traverses": 10.0})):
        t0, c0 = time.perf_counter(), time.process_time()
        sel = select_from_store(store, store / "selection", **kw)
        timings[name] = (time.perf_counter() - t0, time.process_time() - c0)
    size = sum(p.stat().st_size for p in store.rglob("*.parquet")) / 2**20
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"store of {a.traverses} traverses x {a.length_m / 1000:g} km, {len(CAMERAS)} cameras: "
          f"filled in {fill:.1f} s ({fill / a.traverses:.2f} s per traverse), {size:.1f} MiB of "
          f"parquet, {sel.places.n} places")
    print(f"| step | seconds | CPU seconds |\n|---|---|---|\n| update (traverse "
          f"{a.traverses + 1}, {rep.n_rows} rows, {rep.status}) | {t_update:.2f} | "
          f"{c_update:.2f} |\n| update again ({again.status}) | {t_noop:.2f} | |")
    for k, (v, c) in timings.items():
        print(f"| {k} | {v:.2f} | {c:.2f} |")
    print(f"peak RSS of the process: {rss:.0f} MiB")


if __name__ == "__main__":
    main()
