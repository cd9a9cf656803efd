"""The self-supervised error proxy: an arm's disagreement with the trajectory smoothed from
the other arms' estimates in neighbouring frames and the GNSS prior, judged against the
ground truth it stands in for.

Results are built with poses: a rig drives a gently curving street (a frame a metre, 10 Hz),
four cameras at their lever arms looking front, left, right and back, and a ``gpnp`` arm
estimating the rig itself; each estimate's centre is moved by its known error in a random
direction (rotations exact), so ``t_err_m`` is the truth the proxy must recover.
"""

import numpy as np
import pandas as pd
import pytest

from placecam.errors import InputError
from placecam.fleet.replay import FleetTraverse, ReplayConfig, judge_proxy, replay
from placecam.selection.cost import CostConfig
from placecam.selection.places import PlaceConfig
from placecam.selection.proxy import ProxyConfig, proxy_matrix, with_proxy_errors
from placecam.selection.table import SelectionConfig
from placecam.utils.geometry import matrix_to_quat

# camera -> (yaw in the rig, degrees; lever arm in the rig, metres)
RIG = {"front": (0.0, (1.5, 0.0, 1.2)), "left": (90.0, (0.2, 0.8, 1.2)),
       "right": (-90.0, (0.2, -0.8, 1.2)), "back": (180.0, (-0.6, 0.0, 1.2))}
OPT = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])  # rig (x fwd, y left, z up) -> camera
WEEK_US = 7 * 86_400 * 1_000_000


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def _arm_rows(arm, e, p, R_wr, ts, rng, traverse):
    """Rows of one arm: its estimate's centre moved by e (inf: a failure) from the truth."""
    n = len(e)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    R_rw = np.transpose(R_wr, (0, 2, 1))
    if arm in RIG:
        ang, lever = RIG[arm]
        R_cw = (OPT @ _rz(np.deg2rad(np.array(ang))).T)[None] @ R_rw
        c = p + R_wr @ np.asarray(lever)
    else:  # a multi-camera arm estimates the rig
        R_cw, c = R_rw, p
    ok = np.isfinite(e)
    t = -np.einsum("nij,nj->ni", R_cw, c + np.where(ok, e, 0)[:, None] * u)
    q = matrix_to_quat(R_cw)
    df = pd.DataFrame({"traverse": traverse, "timestamp": ts, "camera": arm, "success": ok,
                       "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
                       "tx": t[:, 0], "ty": t[:, 1], "tz": t[:, 2], "num_keypoints": 300,
                       "num_matches_3d": 120, "num_inliers": 100, "inlier_ratio": 0.8,
                       "t_err_m": e, "r_err_deg": np.where(ok, 0.1, np.inf), "runtime_s": 0.05})
    df.loc[~ok, ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]] = np.nan
    return df


def posed_traverse(errors: dict[str, np.ndarray], ts0: int = 0, traverse: str = "t",
                   seed: int = 0, gnss_sigma: float = 3.0):
    """Results (with poses) and frames of a traverse whose arms have the given errors."""
    rng = np.random.default_rng(seed)
    n = len(next(iter(errors.values())))
    s = np.arange(n, dtype=float)
    p = np.stack([s, 5 * np.sin(s / 50), np.zeros(n)], 1)
    R_wr = _rz(np.arctan2(np.cos(s / 50) / 10, 1.0))
    ts = ts0 + np.arange(n, dtype=np.int64) * 100_000
    res = pd.concat([_arm_rows(a, np.asarray(e, float), p, R_wr, ts, rng, traverse)
                     for a, e in errors.items()], ignore_index=True)
    g = p + rng.normal(0, gnss_sigma, (n, 3)) * [1, 1, 0]
    fr = pd.DataFrame({"timestamp": ts, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
                       "prior_x": g[:, 0], "prior_y": g[:, 1], "prior_z": g[:, 2]})
    return res, fr


def level_errors(medians: dict[str, np.ndarray], seed: int, fail: float = 0.03):
    """Log-normal errors (log-sd 0.3) about per-frame medians, ``fail`` of them failures."""
    rng = np.random.default_rng(seed)
    out = {}
    for a, m in medians.items():
        e = np.asarray(m, float) * np.exp(rng.normal(0, 0.3, len(m)))
        e[rng.random(len(m)) < fail] = np.inf
        out[a] = e
    return out


def clean_medians(n: int = 401) -> dict[str, np.ndarray]:
    """Front best in the first half, back best in the second; the others in between."""
    s = np.arange(n)
    first = s < n // 2
    return {"front": np.where(first, 0.05, 1.2), "left": np.full(n, 0.3),
            "right": np.full(n, 0.6), "back": np.where(first, 1.2, 0.05),
            "gpnp": np.full(n, 0.15)}


def test_the_proxy_recovers_each_arms_error_level_and_keeps_failures():
    e = level_errors({"front": np.full(400, 0.05), "left": np.full(400, 0.3),
                      "right": np.full(400, 0.6), "back": np.full(400, 1.2),
                      "gpnp": np.full(400, 0.1)}, seed=0)
    res, fr = posed_traverse(e)
    P = proxy_matrix(res, fr, list(e))
    for j, a in enumerate(e):
        ok = np.isfinite(e[a])
        assert (np.isinf(P[:, j]) == ~ok).all()  # a failure is a failure
        med_true, med_proxy = np.median(e[a][ok]), np.median(P[ok, j])
        if med_true >= 0.3:
            assert med_proxy == pytest.approx(med_true, rel=0.05)
        else:  # small errors are judged against a consensus with its own error
            assert med_true < med_proxy < med_true + 0.05
    # the lever arms (up to 1.5 m) are estimated away: the front camera's 5 cm stays small
    assert np.median(P[np.isfinite(P[:, 0]), 0]) < 0.1


def test_the_proxy_ranks_the_arms_as_the_ground_truth_on_a_clean_route():
    res, fr = posed_traverse(level_errors(clean_medians(), seed=1))
    sel_conf = SelectionConfig(cost=CostConfig(method="exact"))
    from placecam.selection.table import build_selection

    truth = build_selection(res, fr, conf=sel_conf)
    proxy = build_selection(with_proxy_errors(res, fr), fr, conf=sel_conf)
    agree = float(np.mean(truth.chosen == proxy.chosen))
    assert agree >= 0.94
    # (3 % failures cost x_max^2 each: a few places prefer the steady left camera)
    assert (truth.chosen[:15] == "front").mean() >= 0.8
    assert (truth.chosen[-15:] == "back").mean() >= 0.8


def _posed_fleet(k: int = 4) -> list[FleetTraverse]:
    out = []
    for j in range(k):
        res, fr = posed_traverse(level_errors(clean_medians(), seed=10 + j), ts0=j * WEEK_US,
                                 traverse=f"t{j}", seed=j)
        out.append(FleetTraverse(f"t{j}", res, fr, j * WEEK_US))
    return out


def test_judged_against_ground_truth_the_proxy_chooses_the_same_arm_and_reaches_its_recall():
    conf = ReplayConfig(selection=SelectionConfig(places=PlaceConfig(slice_m=100.0),
                                                  cost=CostConfig(method="exact")))
    j = judge_proxy(_posed_fleet(), conf)
    assert j["traverse_index"].tolist() == [1, 2, 3]
    assert j["agreement_percent"].min() >= 94.0
    gap = (j["recall_truth_0.25_2"] - j["recall_proxy_0.25_2"]).abs()
    assert gap.max() <= 3.0
    assert j["recall_truth_0.25_2"].min() >= 70.0


def test_self_supervised_policies_replay_close_to_their_ground_truth_twins():
    conf = ReplayConfig(selection=SelectionConfig(places=PlaceConfig(slice_m=100.0),
                                                  cost=CostConfig(method="exact")),
                        policies=["continual_full", "selfsup_continual_full",
                                  "continual_deploy_thompson_recency",
                                  "selfsup_continual_deploy_thompson_recency"])
    t = replay(_posed_fleet(), conf).pivot(index="traverse_index", columns="policy",
                                           values="recall_0.25_2")
    assert (t["continual_full"] - t["selfsup_continual_full"]).abs().max() <= 3.0
    d = t["continual_deploy_thompson_recency"] - t["selfsup_continual_deploy_thompson_recency"]
    assert d.abs().max() <= 5.0 and abs(d.mean()) <= 1.5  # its exploration goes elsewhere


def test_the_proxy_needs_poses_and_checks_its_options():
    res, fr = posed_traverse(level_errors(clean_medians(50), seed=2))
    with pytest.raises(InputError, match=r"<results>: the proxy needs the pose columns; "
                                         r"missing \['qw'"):
        proxy_matrix(res.drop(columns=["qw"]), fr)
    with pytest.raises(InputError, match="replay.proxy.scale_m"):
        ProxyConfig(scale_m=0.0)
    # with no other arm and no prior, nothing supports the fit: no sample (NaN)
    one = res[res["camera"] == "front"]
    bare = fr.assign(prior_x=np.nan, prior_y=np.nan, prior_z=np.nan)
    P = proxy_matrix(one, bare, ["front"])
    ok = one["success"].to_numpy()
    assert np.isnan(P[ok, 0]).all() and np.isinf(P[~ok, 0]).all()
