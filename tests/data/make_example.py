"""Write the small example tables under tests/data (a 600 m route, 4 cameras, 2 traverses).

Errors are drawn per camera from region-dependent distributions so that the best camera
changes along the route; they stand in for a localizer's output in the README's example of
``placecam select`` / ``placecam evaluate``. Run: python tests/data/make_example.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

CAMERAS = ["FL", "FR", "SL", "SR"]
HERE = Path(__file__).parent


def route(n: int, rng: np.random.Generator, lateral: float) -> np.ndarray:
    s = np.arange(n, dtype=float)
    y = 20.0 * np.sin(s / 150.0) + lateral
    return np.stack([s, y, np.zeros(n)], axis=1)


def quality(s: np.ndarray) -> np.ndarray:
    """Median error scale [N x 4] per camera along the route: each camera good somewhere."""
    q = np.full((len(s), 4), 0.6)
    q[(s % 300) < 150, 2] = 0.05  # SL good in the first half of every 300 m
    q[(s % 300) >= 150, 3] = 0.05  # SR good in the second half
    q[:, 0] = 0.15
    q[(s > 400) & (s < 480), 0] = 3.0  # FL blocked on one stretch
    return q


def results(name: str, xyz: np.ndarray, rng: np.random.Generator, ts0: int) -> pd.DataFrame:
    s = np.arange(len(xyz), dtype=float)
    q = quality(s)
    rows = []
    for i in range(len(xyz)):
        for j, cam in enumerate(CAMERAS):
            fail = rng.random() < min(0.9, 0.05 + q[i, j] / 4)
            t = np.inf if fail else float(rng.exponential(q[i, j]))
            r = np.inf if fail else float(t * 2.0 + rng.exponential(0.2))
            nin = 0 if fail else int(max(12, 200 * np.exp(-q[i, j] * 2) + rng.normal(0, 20)))
            rows.append({
                "traverse": name, "timestamp": ts0 + i, "camera": cam, "success": not fail,
                "num_keypoints": 330, "num_matches_3d": nin + int(rng.integers(10, 60)),
                "num_inliers": nin, "inlier_ratio": nin / (nin + 40.0),
                "t_err_m": t, "r_err_deg": r, "runtime_s": 0.06,
            })
        g_t = float(rng.exponential(0.3))
        rows.append({"traverse": name, "timestamp": ts0 + i, "camera": "gpnp", "success": True,
                     "num_keypoints": 1320, "num_matches_3d": 400, "num_inliers": 300,
                     "inlier_ratio": 0.75, "t_err_m": g_t, "r_err_deg": g_t, "runtime_s": 0.02})
    return pd.DataFrame(rows)


def frames(xyz: np.ndarray, rng: np.random.Generator, ts0: int, sigma: float) -> pd.DataFrame:
    prior = xyz + rng.normal(0, sigma, xyz.shape) * np.array([1, 1, 0])
    return pd.DataFrame({"timestamp": ts0 + np.arange(len(xyz)), "x": xyz[:, 0], "y": xyz[:, 1],
                         "z": xyz[:, 2], "prior_x": prior[:, 0], "prior_y": prior[:, 1],
                         "prior_z": prior[:, 2]})


def main() -> None:
    rng = np.random.default_rng(7)
    n = 600
    for name, lat, ts0 in (("training", 0.0, 1000), ("query", 1.5, 5000)):
        xyz = route(n, rng, lat)
        results(name, xyz, rng, ts0).to_csv(HERE / f"{name}_results.csv", index=False)
        frames(xyz, rng, ts0, 2.0).to_csv(HERE / f"{name}_frames.csv", index=False, float_format="%.4f")
    pd.DataFrame({"log": ["A", "B"], "env": ["urban", "highway"], "s_start_m": [0.0, 300.0],
                  "s_end_m": [300.0, float(n - 1)]}).to_csv(HERE / "logs.csv", index=False)


if __name__ == "__main__":
    main()
