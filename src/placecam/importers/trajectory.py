"""Pose interpolation at image times and distance-based subsampling along a trajectory."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..utils.geometry import route_arclength as cumulative_distance  # one arc length


def interpolate_poses(
    t_query: np.ndarray,
    t: np.ndarray,
    position: np.ndarray,
    qvec: np.ndarray,
    max_gap: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses at ``t_query`` [M]: linear in position, spherical-linear (slerp) in rotation.

    ``t`` [N] sorted, ``position`` [N x 3], ``qvec`` [N x 4] (w, x, y, z), all one time unit.
    Returns ``(position [M x 3], qvec [M x 4], covered [M])``; ``covered`` is False where a query
    lies outside [t[0], t[-1]] or between two samples more than ``max_gap`` apart, and those rows
    are NaN.
    """
    t = np.asarray(t)
    tq = np.asarray(t_query)
    m = len(tq)
    pos_out = np.full((m, 3), np.nan)
    q_out = np.full((m, 4), np.nan)
    if len(t) == 0:
        return pos_out, q_out, np.zeros(m, bool)
    covered = (tq >= t[0]) & (tq <= t[-1])
    if len(t) == 1:
        covered &= tq == t[0]
        pos_out[covered] = position[0]
        q_out[covered] = qvec[0]
        return pos_out, q_out, covered
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    if max_gap is not None:
        gap = (t[i + 1] - t[i]).astype(np.float64)
        exact = (tq == t[i]) | (tq == t[i + 1])
        covered &= (gap <= max_gap) | exact
    if not covered.any():
        return pos_out, q_out, covered
    ic = i[covered]
    t0 = t[ic].astype(np.float64)
    t1 = t[ic + 1].astype(np.float64)
    # relative times keep full precision for nanosecond stamps
    a = (tq[covered] - t[ic]).astype(np.float64) / (t1 - t0)
    pos_out[covered] = position[ic] + a[:, None] * (position[ic + 1] - position[ic])
    rot = Rotation.from_quat(np.asarray(qvec)[:, [1, 2, 3, 0]])
    rel = rot[ic].inv() * rot[ic + 1]
    r = rot[ic] * Rotation.from_rotvec(rel.as_rotvec() * a[:, None])
    q = r.as_quat()[:, [3, 0, 1, 2]]
    q_out[covered] = np.where(q[:, :1] < 0, -q, q)
    return pos_out, q_out, covered


def subsample_by_distance(positions: np.ndarray, spacing_m: float) -> np.ndarray:
    """Indices of the samples nearest to arc lengths 0, d, 2d, ... (``d = spacing_m``).

    Sorted and unique, the first sample included; a stopped vehicle adds no samples (of equal
    arc lengths the first is taken), and the mean spacing is ``d`` whatever the image rate, as
    long as images are denser than ``d``. ``spacing_m <= 0`` keeps every sample.
    """
    n = len(positions)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if spacing_m <= 0:
        return np.arange(n)
    s = cumulative_distance(positions)
    target = np.arange(0.0, s[-1] + spacing_m / 2, spacing_m)
    j = np.clip(np.searchsorted(s, target, side="left"), 1, max(n - 1, 1))
    lo = j - 1
    hi = np.minimum(j, n - 1)
    pick = np.where(np.abs(s[hi] - target) < np.abs(s[lo] - target), hi, lo)
    # the earliest sample at the picked arc length (a stop leaves many with the same one)
    pick = np.searchsorted(s, s[pick], side="left")
    return np.unique(pick).astype(np.int64)

