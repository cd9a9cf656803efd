"""Small hand-built results and frames tables with known expected costs."""

from __future__ import annotations

import numpy as np
import pandas as pd


def frames_table(n: int = 201, ts0: int = 0, lateral: float = 0.0, prior_offset=(0.0, 0.0)) -> pd.DataFrame:
    s = np.arange(n, dtype=float)
    return pd.DataFrame({
        "timestamp": ts0 + np.arange(n), "x": s, "y": np.full(n, lateral), "z": 0.0,
        "prior_x": s + prior_offset[0], "prior_y": lateral + prior_offset[1], "prior_z": 0.0,
    })


def results_table(errors: dict[str, np.ndarray], ts0: int = 0, inliers: dict | None = None,
                  traverse: str = "t") -> pd.DataFrame:
    """Rows from per-camera error arrays; NaN = no row (camera absent), inf = failure."""
    rows = []
    for cam, e in errors.items():
        for i, v in enumerate(e):
            if np.isnan(v):
                continue
            ok = bool(np.isfinite(v))
            nin = inliers[cam][i] if inliers else (100 if ok else 0)
            rows.append({"traverse": traverse, "timestamp": ts0 + i, "camera": cam, "success": ok,
                         "num_keypoints": 300, "num_matches_3d": nin + 20, "num_inliers": nin,
                         "inlier_ratio": nin / (nin + 20), "t_err_m": v, "r_err_deg": v,
                         "runtime_s": 0.05})
    return pd.DataFrame(rows)


def two_camera_training(n: int = 201):
    """Camera A: 0.05 m before s = 100, fails after; camera B: 1.0 m everywhere."""
    s = np.arange(n, dtype=float)
    a = np.where(s < 100, 0.05, np.inf)
    b = np.full(n, 1.0)
    return results_table({"A": a, "B": b}), frames_table(n)
