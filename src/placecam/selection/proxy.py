"""A training signal without ground truth: a self-supervised proxy of each arm's error.

A fleet has no ground truth at query time. Two signals can train the selection:

(a) **post-processed ground truth** that arrives later (the paper's setting): the results'
    true ``t_err_m``, available for the next selection, not for the traverse itself;
(b) **the proxy**: an arm's disagreement with the trajectory smoothed from the other arms'
    estimates in the neighbouring frames and the GNSS prior, in metres.

The proxy of arm ``a`` at frame ``i`` (:func:`proxy_matrix`):

1. Every successful estimate's centre ``c = -R^T t`` (the results store each arm's own
   ``cam_from_world``: a camera's pose for a single camera, the rig's for ``gpnp``). Arms
   sit at different points of the rig, so each arm's lever arm ``o_a`` is estimated in its
   own frame, ``o_a = median_i R_a(i) (m(i) - c_a(i))`` with ``m(i)`` the per-frame median
   of the centres, and the centre moved by it, ``p_a = c_a + R_a^T o_a``: every arm then
   estimates one rig-fixed point. No calibration is needed (the results table has none).
2. The trajectory near frame ``i`` is a line in time, ``p(t) = alpha + beta (t - t_i)``,
   fitted by weighted least squares to the estimates of the frames ``i - k .. i + k``
   (``half_window`` frames each side, none across a time gap of more than 1.5 x ``k``
   median frame intervals) and to the GNSS prior of those frames (weight ``gnss_weight``
   each, an estimate weighing 1). The weights are robust: ``iterations`` rounds of
   Cauchy reweighting, ``1 / (1 + (r / scale_m)^2)`` for an estimate ``r`` metres from the
   fit at its own frame.
3. Leave one arm out: the fit for arm ``a`` uses every estimate but arm ``a``'s own (in
   every frame of the window), so an arm never vouches for itself; its proxy error is the
   distance ``|p_a(i) - alpha_{-a}(i)|``. A failed localization is a failure (inf), as in
   the results; where nothing else supports the fit (no other arm, no prior) it is NaN
   (no sample).

Gross errors get a small robust weight and stand out; small errors are judged against a
consensus whose own error shrinks with the number of agreeing estimates, so the proxy
ranks arms as the true errors do where the arms' errors are independent (measured in
tests/test_proxy.py and docs/fleet_learning.md); :func:`placecam.fleet.replay.judge_proxy`
compares the selections the two signals learn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..data.results import POSE_COLUMNS
from ..errors import InputError
from ..utils.geometry import quat_to_matrix
from ..utils.validate import positive
from .store import arm_matrices


@dataclass
class ProxyConfig:
    """The proxy's smoothing: frames each side, robust scale (m), the GNSS prior's weight
    against one estimate, and rounds of robust reweighting."""

    half_window: int = 3
    scale_m: float = 0.5
    gnss_weight: float = 0.01
    iterations: int = 3

    def __post_init__(self) -> None:
        w = "replay.proxy"
        self.half_window = positive(self.half_window, f"{w}.half_window", integer=True)
        positive(self.scale_m, f"{w}.scale_m")
        positive(self.gnss_weight, f"{w}.gnss_weight", allow_zero=True)
        self.iterations = positive(self.iterations, f"{w}.iterations", integer=True,
                                   allow_zero=True)


def arm_centres(results: pd.DataFrame, timestamps: np.ndarray, arms: list[str],
                source: str = "<results>") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centres [F x A x 3] and rotations [F x A x 3 x 3] (``cam_from_world``) of each arm's
    estimate, whether each is a usable success [F x A], and whether each has a row."""
    cols = [*POSE_COLUMNS, "success"]
    missing = [c for c in cols if c not in results.columns]
    if missing:
        raise InputError(f"the proxy needs the pose columns; missing {missing}", source)
    M = arm_matrices(results, timestamps, arms, cols, source)
    q = np.stack([M[c] for c in POSE_COLUMNS[:4]], axis=-1)
    t = np.stack([M[c] for c in POSE_COLUMNS[4:]], axis=-1)
    has_row = ~np.isnan(M["success"])
    ok = (M["success"] == 1) & np.isfinite(q).all(-1) & np.isfinite(t).all(-1)
    ok &= np.linalg.norm(np.nan_to_num(q), axis=-1) > 0.5
    q = np.where(ok[..., None], q, np.array([1.0, 0, 0, 0]))
    R = quat_to_matrix(q.reshape(-1, 4)).reshape(*q.shape[:2], 3, 3)
    c = -np.einsum("faji,faj->fai", R, np.where(ok[..., None], t, 0.0))
    return np.where(ok[..., None], c, np.nan), R, ok, has_row


def align_lever_arms(c: np.ndarray, R: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Centres moved by each arm's lever arm (median, in the arm's frame, of the offset to the
    per-frame median centre) onto one rig-fixed point [F x A x 3]."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN frames and arms
        ref = np.nanmedian(c, axis=1)
        d = np.einsum("faij,faj->fai", R, ref[:, None, :] - c)
        d[~ok] = np.nan
        o = np.nan_to_num(np.nanmedian(d, axis=0))
    return c + np.einsum("faji,aj->fai", R, o)


def _window_sums(P, w, t, prior, gw, k, max_dt):
    """Per frame i and arm a, the weighted least-squares sums of the estimates in frames
    i-k..i+k: own [F x A] (s0, s1, s2) and [F x A x 3] (sx, sxt), and the prior's [F]."""
    F, A = w.shape
    own = [np.zeros((F, A)) for _ in range(3)] + [np.zeros((F, A, 3)) for _ in range(2)]
    pri = [np.zeros(F) for _ in range(3)] + [np.zeros((F, 3)) for _ in range(2)]
    Pw = np.nan_to_num(P) * w[..., None]
    pv = np.isfinite(prior).all(axis=1)
    pg = np.where(pv, gw, 0.0)
    pp = np.nan_to_num(prior) * pg[:, None]
    for off in range(-k, k + 1):
        i = np.arange(max(0, -off), min(F, F - off))
        j = i + off
        dt = t[j] - t[i]
        near = np.abs(dt) <= max_dt
        i, j, dt = i[near], j[near], dt[near]
        for acc, a, b in ((own, w, Pw), (pri, pg, pp)):
            acc[0][i] += a[j]
            acc[1][i] += a[j] * (dt if a.ndim == 1 else dt[:, None])
            acc[2][i] += a[j] * (dt**2 if a.ndim == 1 else dt[:, None] ** 2)
            acc[3][i] += b[j]
            acc[4][i] += b[j] * (dt[:, None] if b.ndim == 2 else dt[:, None, None])
    return own, pri


def _line_at_centre(s0, s1, s2, sx, sxt) -> np.ndarray:
    """alpha of the weighted least-squares line ``alpha + beta dt`` (the mean where the
    window has a single time); NaN without weight."""
    det = s0 * s2 - s1 * s1
    with np.errstate(invalid="ignore", divide="ignore"):
        line = (s2[..., None] * sx - s1[..., None] * sxt) / det[..., None]
        mean = sx / s0[..., None]
    flat = ~(det > 1e-9 * np.maximum(s0 * s2, 1e-300))
    return np.where(flat[..., None], mean, line)


def smoothed_fits(P: np.ndarray, ok: np.ndarray, t: np.ndarray, prior: np.ndarray,
                  conf: ProxyConfig) -> np.ndarray:
    """The leave-one-arm-out smoothed position [F x A x 3] of frame i for arm a (robust
    weights from ``conf.iterations`` rounds of fitting every arm)."""
    k = conf.half_window
    dtm = np.median(np.diff(t)) if len(t) > 1 else 1.0
    max_dt = 1.5 * k * (dtm if dtm > 0 else 1.0)
    w = ok.astype(np.float64)
    for it in range(conf.iterations + 1):
        own, pri = _window_sums(P, w, t, prior, conf.gnss_weight, k, max_dt)
        tot = [o.sum(axis=1) + p for o, p in zip(own, pri)]
        fit = _line_at_centre(*tot)
        r = np.linalg.norm(P - fit[:, None, :], axis=-1)
        w_new = np.where(ok & np.isfinite(r), 1.0 / (1.0 + (np.nan_to_num(r) / conf.scale_m) ** 2),
                         0.0)
        if it == conf.iterations:
            break
        w = w_new
    loo = [t_[:, None] - o for t_, o in zip(tot, own)]
    return _line_at_centre(*loo)


def proxy_matrix(results: pd.DataFrame, frames: pd.DataFrame, arms: list[str] | None = None,
                 conf: ProxyConfig | None = None, source: str = "<results>") -> np.ndarray:
    """Proxy translation errors [F x A] (frames in timestamp order, ``arms`` default: every
    camera value of the results, sorted): inf for a failure, NaN without a row or support."""
    conf = conf or ProxyConfig()
    arms = arms if arms is not None else sorted(set(results["camera"].astype(str)))
    fr = frames.sort_values("timestamp").reset_index(drop=True)
    ts = fr["timestamp"].to_numpy(np.int64)
    c, R, ok, has_row = arm_centres(results, ts, arms, source)
    P = align_lever_arms(c, R, ok)
    t = (ts - ts[0]).astype(np.float64) / 1e6 if len(ts) else ts.astype(np.float64)
    prior = fr[["prior_x", "prior_y", "prior_z"]].to_numpy(np.float64)
    fit = smoothed_fits(P, ok, t, prior, conf)
    err = np.linalg.norm(P - fit, axis=-1)
    err = np.where(ok, err, np.where(has_row, np.inf, np.nan))
    return np.where(ok & ~np.isfinite(err), np.nan, err)


def with_proxy_errors(results: pd.DataFrame, frames: pd.DataFrame,
                      conf: ProxyConfig | None = None, source: str = "<results>") -> pd.DataFrame:
    """The results with ``t_err_m`` replaced by the proxy (a failure stays inf; a row without
    support gets NaN), to learn a selection without ground truth."""
    arms = sorted(set(results["camera"].astype(str)))
    E = proxy_matrix(results, frames, arms, conf, source)
    ts = np.sort(frames["timestamp"].to_numpy(np.int64))
    fi = np.searchsorted(ts, results["timestamp"].to_numpy(np.int64))
    ai = pd.Index(arms).get_indexer(results["camera"].astype(str))
    out = results.copy()
    out["t_err_m"] = E[fi, ai]
    return out
