"""Image pairs chosen by pose: neighbours by camera-centre distance and viewing direction."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..utils.conf import merge_conf

default_conf: dict = {
    "num_neighbors": 8,  # per image, the nearest (by centre distance) that pass the angle test
    "max_distance_m": 25.0,
    "max_angle_deg": 60.0,  # max angle between the optical axes
}


def pairs_from_poses(centers: np.ndarray, view_dirs: np.ndarray, conf: dict | None = None
                     ) -> np.ndarray:
    """Unique pairs (i < j) [P x 2] of images with centres ``[N x 3]`` and unit optical axes
    ``[N x 3]``: for each image its ``num_neighbors`` nearest images within ``max_distance_m``
    whose optical axes differ by at most ``max_angle_deg``."""
    c = merge_conf(default_conf, conf, "pairs")
    n = len(centers)
    if n < 2:
        return np.zeros((0, 2), np.int64)
    tree = cKDTree(centers)
    k = min(n, max(4 * int(c["num_neighbors"]), 16))
    dist, idx = tree.query(centers, k=k, distance_upper_bound=float(c["max_distance_m"]))
    cos_max = np.cos(np.radians(float(c["max_angle_deg"])))
    out = set()
    for i in range(n):
        got = 0
        for d, j in zip(dist[i], idx[i], strict=True):
            if j >= n or not np.isfinite(d) or j == i:
                continue
            if float(view_dirs[i] @ view_dirs[j]) < cos_max:
                continue
            out.add((min(i, j), max(i, j)))
            got += 1
            if got >= c["num_neighbors"]:
                break
    return np.array(sorted(out), np.int64).reshape(-1, 2)


def nearest_images(prior_xyz: np.ndarray, centers: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` images whose centres are nearest to ``prior_xyz`` (nearest first;
    ties broken by index, so the order is deterministic)."""
    d = np.linalg.norm(centers - np.asarray(prior_xyz)[None], axis=1)
    order = np.lexsort((np.arange(len(d)), d))
    return order[: min(k, len(d))]
