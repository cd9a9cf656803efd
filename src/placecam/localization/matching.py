"""Descriptor matching (mutual nearest neighbours + ratio test) and known-pose verification.

Works for any descriptor type: SIFT uint8 and imported float descriptors are L2-normalised
and compared by cosine similarity.
"""

from __future__ import annotations

import numpy as np

from ..utils.conf import merge_conf

default_conf: dict = {
    "ratio": 0.85,  # Lowe's ratio test on L2 distances; 1.0 disables it
    "mutual": True,
    "max_distance": 0.9,  # max L2 distance between unit descriptors (2.0 disables it)
}


def normalize_descriptors(d: np.ndarray) -> np.ndarray:
    """Unit-L2 float32 descriptors [N x D]."""
    d = np.asarray(d, dtype=np.float32)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.maximum(n, 1e-12)


def match_descriptors(d1: np.ndarray, d2: np.ndarray, conf: dict | None = None,
                      normalized: bool = False) -> np.ndarray:
    """Matches between descriptors ``d1 [N1 x D]`` and ``d2 [N2 x D]``: [M x 2] int64 indices
    (i into d1, j into d2), sorted by i."""
    c = merge_conf(default_conf, conf, "matching")
    if len(d1) == 0 or len(d2) == 0:
        return np.zeros((0, 2), np.int64)
    if not normalized:
        d1, d2 = normalize_descriptors(d1), normalize_descriptors(d2)
    sim = d1 @ d2.T
    rows = np.arange(len(d1))
    nn = np.argmax(sim, axis=1)
    s_best = sim[rows, nn]
    nn21 = np.argmax(sim, axis=0) if c["mutual"] else None
    if sim.shape[1] >= 2:
        sim[rows, nn] = -np.inf
        s_second = sim.max(axis=1)
    else:
        s_second = np.full(len(d1), -1.0, np.float32)
    dist1 = np.sqrt(np.maximum(2.0 - 2.0 * s_best, 0.0))
    dist2 = np.sqrt(np.maximum(2.0 - 2.0 * s_second, 0.0))
    keep = dist1 <= c["max_distance"]
    if c["ratio"] < 1.0:
        keep &= dist1 < c["ratio"] * dist2
    if nn21 is not None:
        keep &= nn21[nn] == rows
    i = np.flatnonzero(keep)
    return np.stack([i, nn[i]], 1).astype(np.int64)


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0.0]])


def sampson_errors(x1n: np.ndarray, x2n: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Sampson distances (normalized image units) of correspondences [N x 2] under x2^T E x1 = 0."""
    h1 = np.concatenate([x1n, np.ones((len(x1n), 1))], 1)
    h2 = np.concatenate([x2n, np.ones((len(x2n), 1))], 1)
    Ex1 = h1 @ E.T
    Etx2 = h2 @ E
    num = np.sum(h2 * Ex1, 1) ** 2
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-30))


def verify_with_poses(
    x1n: np.ndarray, x2n: np.ndarray, cam1_from_world, cam2_from_world, max_error_norm: float
) -> np.ndarray:
    """Boolean mask of matches consistent with the known relative pose (epipolar constraint).

    ``x*n`` are normalized (undistorted) coordinates [N x 2]; ``max_error_norm`` is the Sampson
    threshold in normalized units (pixels / focal length).
    """
    rel = cam2_from_world * cam1_from_world.inverse()
    if np.linalg.norm(rel.tvec) < 1e-9:
        return np.zeros(len(x1n), bool)
    E = skew(rel.tvec / np.linalg.norm(rel.tvec)) @ rel.R
    return sampson_errors(x1n, x2n, E) <= max_error_norm
