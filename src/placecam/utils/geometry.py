"""Poses in the COLMAP/kapture convention and pose errors.

A pose ``cam_from_world`` maps world points into the camera: x_cam = R x_world + t.
Quaternions are (w, x, y, z). The camera centre is c = -R^T t.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation


def quat_to_matrix(qvec: np.ndarray) -> np.ndarray:
    """Rotation matrices from quaternions (w, x, y, z): [..., 4] -> [..., 3, 3]."""
    q = np.asarray(qvec, dtype=np.float64)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]]).as_matrix()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternions (w, x, y, z) with w >= 0 from rotation matrices: [..., 3, 3] -> [..., 4]."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``b_from_a`` stored as quaternion (w, x, y, z) and translation."""

    qvec: np.ndarray
    tvec: np.ndarray

    def __post_init__(self) -> None:
        q = np.asarray(self.qvec, dtype=np.float64).reshape(4)
        n = np.linalg.norm(q)
        if not np.isfinite(n) or n == 0:
            raise ValueError(f"invalid quaternion {q}")
        object.__setattr__(self, "qvec", q / n)
        object.__setattr__(self, "tvec", np.asarray(self.tvec, dtype=np.float64).reshape(3))

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.array([1.0, 0, 0, 0]), np.zeros(3))

    @classmethod
    def from_Rt(cls, R: np.ndarray, t: np.ndarray) -> Pose:
        return cls(matrix_to_quat(R), t)

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> Pose:
        T = np.asarray(T, dtype=np.float64)
        return cls.from_Rt(T[:3, :3], T[:3, 3])

    @cached_property
    def R(self) -> np.ndarray:
        """The rotation matrix, read-only (computed once per pose: a rig's poses are
        composed per frame)."""
        m = quat_to_matrix(self.qvec)
        m.flags.writeable = False
        return m

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.tvec
        return T

    @property
    def center(self) -> np.ndarray:
        """Origin of frame ``b`` expressed in frame ``a`` (the camera centre for cam_from_world)."""
        return -self.R.T @ self.tvec

    def inverse(self) -> Pose:
        R = self.R
        return Pose.from_Rt(R.T, -R.T @ self.tvec)

    def __mul__(self, other: Pose) -> Pose:
        """Composition: (c_from_b * b_from_a) = c_from_a."""
        R = self.R
        return Pose.from_Rt(R @ other.R, R @ other.tvec + self.tvec)

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Apply to points [N x 3]."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.tvec


def pose_errors(
    q_est: np.ndarray, t_est: np.ndarray, q_gt: np.ndarray, t_gt: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Translation error (m, distance of centres) and rotation error (deg, angle of R_est R_gt^T).

    Vectorized: q_* are [N x 4] (w, x, y, z) cam_from_world quaternions, t_* are [N x 3].
    A row with a non-finite estimate gets infinite errors.
    """
    q_est = np.atleast_2d(np.asarray(q_est, dtype=np.float64))
    t_est = np.atleast_2d(np.asarray(t_est, dtype=np.float64))
    q_gt = np.atleast_2d(np.asarray(q_gt, dtype=np.float64))
    t_gt = np.atleast_2d(np.asarray(t_gt, dtype=np.float64))
    n = len(q_est)
    t_err = np.full(n, np.inf)
    r_err = np.full(n, np.inf)
    ok = np.isfinite(q_est).all(1) & np.isfinite(t_est).all(1) & (np.linalg.norm(q_est, axis=1) > 0)
    if ok.any():
        R_est = quat_to_matrix(q_est[ok])
        R_gt = quat_to_matrix(q_gt[ok])
        c_est = -np.einsum("nji,nj->ni", R_est, t_est[ok])
        c_gt = -np.einsum("nji,nj->ni", R_gt, t_gt[ok])
        t_err[ok] = np.linalg.norm(c_est - c_gt, axis=1)
        R_rel = R_est @ np.transpose(R_gt, (0, 2, 1))
        cos = np.clip((np.trace(R_rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        r_err[ok] = np.degrees(np.arccos(cos))
    return t_err, r_err


def rotation_about_z(yaw_rad: float) -> np.ndarray:
    """Rotation matrix about the world z (up) axis."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def to_rigid3d(pose: Pose):
    """A :class:`Pose` as ``pycolmap.Rigid3d`` (pycolmap's quaternions are x, y, z, w)."""
    import pycolmap

    q = pose.qvec
    return pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([q[1], q[2], q[3], q[0]])), pose.tvec)


def from_rigid3d(r) -> Pose:
    """A ``pycolmap.Rigid3d`` as a :class:`Pose`; raises ValueError for a non-finite rotation."""
    xyzw = np.asarray(r.rotation.quat, dtype=np.float64)
    return Pose(xyzw[[3, 0, 1, 2]], np.asarray(r.translation, dtype=np.float64))


def route_arclength(xyz: np.ndarray) -> np.ndarray:
    """Cumulative distance along a polyline [N x 3] -> [N], starting at 0."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if len(xyz) == 0:
        return np.zeros(0)
    d = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(d)])
