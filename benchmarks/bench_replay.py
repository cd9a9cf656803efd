"""Benchmark of the fleet replay: every policy over 8 traverses of 10 km (target <= 60 s).

Results tables have placecam's shape with poses (the self-supervised policies need them):
a frame a metre on a gently curving 10 km route, 4 cameras at their lever arms, and the
multi-camera arms ``gpnp``, ``gpnp_alone``, ``gpnp_weighted`` and two camera pairs (rig
poses): 9 arms, about 10,000 frames x 9 rows per traverse. Errors are log-normal about a
median per arm and 100 m stretch (redrawn for a third of the stretches after traverse 3),
5 % failures; one traverse a week.

    python benchmarks/bench_replay.py [--traverses 8] [--length-m 10000]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import pandas as pd

from common import peak_rss_mib, write_result
from placecam.fleet.replay import DEFAULT_POLICIES, FleetTraverse, ReplayConfig, replay
from placecam.utils.geometry import matrix_to_quat

CAMERAS = {"cam0": (0.0, (1.5, 0.0, 1.2)), "cam1": (90.0, (0.2, 0.8, 1.2)),
           "cam2": (-90.0, (0.2, -0.8, 1.2)), "cam3": (180.0, (-0.6, 0.0, 1.2))}
OPT = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
WEEK_US = 7 * 86_400 * 1_000_000


def _pair_name(cams: list[str]) -> str:
    try:
        from placecam.selection.arms import arm_name
    except ImportError:
        return "gpnp_" + "-".join(cams)
    return arm_name(cams)


ARMS = [*CAMERAS, "gpnp", "gpnp_alone", "gpnp_weighted", _pair_name(["cam0", "cam1"]),
        _pair_name(["cam2", "cam3"])]


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def _medians(k: int, n: int, seed: int) -> np.ndarray:
    """Median error [n x arms] per 100 m stretch; a third redrawn from traverse 4 on."""
    rng = np.random.default_rng(seed)
    n_st = n // 100 + 1
    med = np.exp(rng.normal(-1.5, 0.8, (n_st, len(ARMS))))
    if k >= 4:
        later = np.exp(np.random.default_rng(seed + 1).normal(-1.5, 0.8, med.shape))
        med = np.where((np.arange(n_st) % 3 == 0)[:, None], later, med)
    return med[np.arange(n) // 100]


def traverse(k: int, length_m: float, seed: int = 0) -> FleetTraverse:
    """Traverse k: results with poses (errors moved onto the estimates) and frames."""
    rng = np.random.default_rng([seed, k])
    n = int(length_m) + 1
    s = np.arange(n, dtype=float)
    p = np.stack([s, 20 * np.sin(s / 300) + 0.3 * (k % 3), np.zeros(n)], 1)
    R_wr = _rz(np.arctan2(20 / 300 * np.cos(s / 300), 1.0))
    R_rw = np.transpose(R_wr, (0, 2, 1))
    ts = k * WEEK_US + np.arange(n, dtype=np.int64) * 100_000
    err = _medians(k, n, seed) * np.exp(rng.normal(0, 0.3, (n, len(ARMS))))
    err[rng.random(err.shape) < 0.05] = np.inf
    parts = []
    for j, arm in enumerate(ARMS):
        if arm in CAMERAS:
            ang, lever = CAMERAS[arm]
            R_cw = (OPT @ _rz(np.deg2rad(np.array(ang))).T)[None] @ R_rw
            c = p + R_wr @ np.asarray(lever)
        else:
            R_cw, c = R_rw, p
        e = err[:, j]
        ok = np.isfinite(e)
        u = rng.normal(size=(n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        t = -np.einsum("nij,nj->ni", R_cw, c + np.where(ok, e, 0)[:, None] * u)
        q = matrix_to_quat(R_cw)
        pose = np.where(ok[:, None], np.concatenate([q, t], 1), np.nan)
        parts.append(pd.DataFrame({
            "traverse": f"t{k}", "timestamp": ts, "camera": arm, "success": ok,
            **{c_: pose[:, i] for i, c_ in enumerate(["qw", "qx", "qy", "qz", "tx", "ty", "tz"])},
            "num_keypoints": 300, "num_matches_3d": 120, "num_inliers": np.where(ok, 100, 0),
            "inlier_ratio": np.where(ok, 0.8, 0.0), "t_err_m": e,
            "r_err_deg": np.where(ok, e * 2, np.inf), "runtime_s": 0.05}))
    g = p + rng.normal(0, 3.0, (n, 3)) * [1, 1, 0]
    frames = pd.DataFrame({"timestamp": ts, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
                           "prior_x": g[:, 0], "prior_y": g[:, 1], "prior_z": g[:, 2]})
    return FleetTraverse(f"t{k}", pd.concat(parts, ignore_index=True), frames, int(ts[0]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--traverses", type=int, default=8)
    ap.add_argument("--length-m", type=float, default=10_000.0)
    a = ap.parse_args()
    t0 = time.perf_counter()
    fleet = [traverse(k, a.length_m) for k in range(a.traverses)]
    t_make = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    df = replay(fleet, ReplayConfig())
    t_all, c_all = time.perf_counter() - t0, time.process_time() - c0
    n_rows = sum(len(t.results) for t in fleet)
    print(f"built {a.traverses} traverses ({n_rows} result rows, {len(ARMS)} arms) in "
          f"{t_make:.1f} s")
    last = df[df["traverse_index"] == a.traverses - 1].set_index("policy")
    print(last[["recall_0.25_2", "failed_slices_0", "cameras_per_frame",
                "extra_localizations_percent"]].round(2).to_string())
    timings = {}
    for pol in ("train_once", "continual_full", "continual_deploy_thompson_recency",
                "continual_deploy_ucb_recency", "selfsup_continual_full"):
        c0 = time.process_time()
        replay(fleet, ReplayConfig(policies=[pol]))
        timings[pol] = time.process_time() - c0
    load = os.getloadavg()[0]
    rows = [("replay of every policy (" + str(len(DEFAULT_POLICIES)) + f") over {a.traverses} "
             f"traverses of {a.length_m / 1000:g} km", f"{t_all:.1f} s", "<= 60 s",
             "yes" if t_all <= 60 else "no"),
            ("the same, CPU time of the process (what an idle machine's wall clock would be)",
             f"{c_all:.1f} s", "<= 60 s", "yes" if c_all <= 60 else "no"),
            ("load average (1 min) of the shared machine after the run", f"{load:.1f}", "", "")]
    rows += [(f"replay of {p} alone (setup included), CPU time", f"{v:.1f} s", "", "")
             for p, v in timings.items()]
    rows += [("result rows per traverse", f"{n_rows // a.traverses}", "", ""),
             ("peak RSS of the benchmark process", f"{peak_rss_mib():.0f} MiB", "", "")]
    write_result("replay", "Fleet replay: every policy over 8 traverses of 10 km (#17 item 6)",
                 rows)


if __name__ == "__main__":
    main()
