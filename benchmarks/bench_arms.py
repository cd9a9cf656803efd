"""Benchmark of the selection over arms: a 10 km route with 15 arms (4 cameras, gpnp, its two
variants, the 6 pairs and 2 of the triples), training and query tables of placecam's shape
synthesized vectorized at 1 frame per metre. Times the expected costs of every arm (once),
one choice per lambda, and the whole study (8 lambdas, the policies, the evaluation).

    python benchmarks/bench_arms.py [--length-m 10000]
"""

from __future__ import annotations

import argparse
import sys
import time
from itertools import combinations
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from common import peak_rss_mib, write_result  # noqa: E402
from placecam.evaluate import arm_study  # noqa: E402
from placecam.selection.arms import ArmConfig, arm_costs, choose_arms  # noqa: E402

CAMERAS = ["cam0", "cam1", "cam2", "cam3"]
ARMS = [*CAMERAS, "gpnp", "gpnp_alone", "gpnp_weighted",
        *[f"gpnp-{a}-{b}" for a, b in combinations(CAMERAS, 2)],
        "gpnp-cam0-cam1-cam2", "gpnp-cam1-cam2-cam3"]


def tables(length_m: float, seed: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Results (every arm, log-normal errors, 5 % failures) and frames of one traverse."""
    rng = np.random.default_rng(seed)
    n = int(length_m) + 1
    s = np.arange(n, dtype=float)
    ts = np.arange(n, dtype=np.int64) * 100_000
    A = len(ARMS)
    err = np.exp(rng.normal(-2.0, 1.0, (n, A)) + np.sin(s[:, None] / 300 + np.arange(A)))
    err[rng.random((n, A)) < 0.05] = np.inf
    fr = pd.DataFrame({"timestamp": ts, "x": s, "y": 0.0, "z": 0.0, "prior_x": s, "prior_y": 0.0,
                       "prior_z": 0.0})
    nin = np.where(np.isfinite(err), 100, 0).ravel()
    res = pd.DataFrame({
        "traverse": f"t{seed}", "timestamp": np.repeat(ts, A), "camera": np.tile(ARMS, n),
        "success": np.isfinite(err).ravel(), "num_keypoints": 300, "num_matches_3d": nin + 20,
        "num_inliers": nin, "inlier_ratio": nin / (nin + 20), "t_err_m": err.ravel(),
        "r_err_deg": err.ravel(), "runtime_s": 0.05})
    return res, fr


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--length-m", type=float, default=10_000.0)
    a = ap.parse_args()
    train, tf = tables(a.length_m, 0)
    query, qf = tables(a.length_m, 1)
    t0 = time.perf_counter()
    ac = arm_costs(train, tf, CAMERAS)
    t_costs = time.perf_counter() - t0
    t0 = time.perf_counter()
    sel = choose_arms(ac, ArmConfig(lam=0.1))
    t_choose = time.perf_counter() - t0
    t0 = time.perf_counter()
    st = arm_study(train, tf, query, qf, cameras=CAMERAS, budgets=[0.05])
    t_study = time.perf_counter() - t0
    km = a.length_m / 1000
    write_result("arms", f"Selection over arms ({km:g} km, {len(ARMS)} arms)", [
        ("expected costs of every arm, places + slices + route (once)", f"{t_costs:.1f} s", "-", "-"),
        (f"one choice (a lambda), {sel.selection.places.n} places", f"{t_choose * 1000:.0f} ms",
         "-", "-"),
        (f"whole study: 8 lambdas + 1 budget + {int((st.points['kind'] == 'policy').sum())} "
         "policies, learned and evaluated", f"{t_study:.1f} s", "-", "-"),
        ("peak RSS", f"{peak_rss_mib():.0f} MiB", "-", "-"),
    ])


if __name__ == "__main__":
    main()
