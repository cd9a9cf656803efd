"""Absolute pose from 2D-3D correspondences: single-camera PnP and multi-camera generalized PnP,
each with pycolmap's or PoseLib's LO-RANSAC + non-linear refinement.

Every estimator returns an :class:`Estimate` whose ``pose`` is None on failure (no model,
a non-finite pose, which PoseLib can return with few inliers, or fewer than
``min_num_inliers`` inliers). Seeds are fixed, so the same input gives the same output.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.dataset import Camera
from ..errors import InputError
from ..utils.conf import merge_conf
from ..utils.geometry import Pose, from_rigid3d, to_rigid3d

ESTIMATORS = ("pycolmap", "poselib")

default_conf: dict = {
    "estimator": "pycolmap",  # or "poselib" (see benchmarks/bench_localize.py)
    "max_error_px": 8.0,  # RANSAC inlier threshold (pixels)
    "min_num_inliers": 12,
    "max_num_trials": 10000,
    "confidence": 0.9999,
    "seed": 0,
}


@dataclass
class Estimate:
    pose: Pose | None  # cam_from_world (single) or rig_from_world (generalized)
    num_inliers: int
    num_correspondences: int
    reason: str | None = None  # why it failed

    @property
    def success(self) -> bool:
        return self.pose is not None

    @property
    def inlier_ratio(self) -> float:
        return self.num_inliers / self.num_correspondences if self.num_correspondences else 0.0


def _checked(pose: Pose | None, n_in: int, n: int, conf: dict, reason: str | None = None) -> Estimate:
    if pose is None:
        return Estimate(None, int(n_in), n, reason or "RANSAC found no pose")
    if not (np.isfinite(pose.qvec).all() and np.isfinite(pose.tvec).all()):
        return Estimate(None, 0, n, "non-finite pose")
    if n_in < conf["min_num_inliers"]:
        return Estimate(None, int(n_in), n, f"{n_in} inliers < {conf['min_num_inliers']}")
    return Estimate(pose, int(n_in), n)


def _pose_or_none(q, t) -> Pose | None:
    q, t = np.asarray(q, float), np.asarray(t, float)
    if not (np.isfinite(q).all() and np.isfinite(t).all()) or np.linalg.norm(q) == 0:
        return None
    return Pose(q, t)


def _colmap_ransac(conf: dict, opts) -> None:
    opts.max_error = float(conf["max_error_px"])
    opts.max_num_trials = int(conf["max_num_trials"])
    opts.confidence = float(conf["confidence"])
    opts.min_inlier_ratio = 0.01
    opts.random_seed = int(conf["seed"])


def _fixed_intrinsics():
    """pycolmap's pose refinement with the camera's intrinsics held fixed."""
    import pycolmap

    ref = pycolmap.AbsolutePoseRefinementOptions()
    ref.refine_focal_length = False
    ref.refine_extra_params = False
    return ref


def _poselib_ransac(c: dict) -> dict:
    """PoseLib's RANSAC options from a pnp configuration."""
    return {"max_reproj_error": float(c["max_error_px"]), "seed": int(c["seed"]),
            "max_iterations": int(c["max_num_trials"]), "success_prob": float(c["confidence"])}


def _from_rigid3d(r) -> Pose | None:
    try:
        return _checked_pose(from_rigid3d(r))
    except ValueError:  # a NaN or zero quaternion
        return None


def _checked_pose(p: Pose) -> Pose | None:
    return p if np.isfinite(p.qvec).all() and np.isfinite(p.tvec).all() else None


def estimate_pose(points2D: np.ndarray, points3D: np.ndarray, camera: Camera,
                  conf: dict | None = None) -> Estimate:
    """cam_from_world of one camera from ``points2D [N x 2]`` (pixels) and ``points3D [N x 3]``."""
    c = merge_conf(default_conf, conf, "pnp")
    n = len(points2D)
    if n < 4:
        return Estimate(None, 0, n, f"{n} 2D-3D correspondences (need >= 4)")
    p2 = np.ascontiguousarray(points2D, dtype=np.float64)
    p3 = np.ascontiguousarray(points3D, dtype=np.float64)
    if c["estimator"] == "pycolmap":
        import pycolmap

        est = pycolmap.AbsolutePoseEstimationOptions()
        _colmap_ransac(c, est.ransac)
        ret = pycolmap.estimate_and_refine_absolute_pose(p2, p3, camera.to_pycolmap(), est,
                                                         _fixed_intrinsics())
        if ret is None:
            return _checked(None, 0, n, c)
        return _checked(_from_rigid3d(ret["cam_from_world"]), int(ret["num_inliers"]), n, c)
    if c["estimator"] == "poselib":
        import poselib

        pose, info = poselib.estimate_absolute_pose(p2, p3, camera.to_poselib(),
                                                    _poselib_ransac(c), {})
        return _checked(_pose_or_none(pose.q, pose.t), int(info.get("num_inliers", 0)), n, c)
    raise InputError(f"unknown estimator {c['estimator']!r} (pycolmap or poselib)", "pnp.estimator")


def estimate_generalized_pose(
    points2D: list[np.ndarray], points3D: list[np.ndarray], cams_from_rig: list[Pose],
    cameras: list[Camera], conf: dict | None = None,
) -> Estimate:
    """rig_from_world from per-camera correspondences (lists aligned with ``cameras``)."""
    c = merge_conf(default_conf, conf, "gpnp")
    keep = [i for i in range(len(cameras)) if len(points2D[i]) > 0]
    n = int(sum(len(points2D[i]) for i in keep))
    if n < 6:
        return Estimate(None, 0, n, f"{n} 2D-3D correspondences over all cameras (need >= 6)")
    p2 = [np.ascontiguousarray(points2D[i], np.float64) for i in keep]
    p3 = [np.ascontiguousarray(points3D[i], np.float64) for i in keep]
    rigs = [cams_from_rig[i] for i in keep]
    cams = [cameras[i] for i in keep]
    if c["estimator"] == "pycolmap":
        import pycolmap

        ransac = pycolmap.RANSACOptions()
        _colmap_ransac(c, ransac)
        ref = _fixed_intrinsics()
        idx = np.concatenate([np.full(len(p), k) for k, p in enumerate(p2)]).tolist()
        ret = pycolmap.estimate_and_refine_generalized_absolute_pose(
            np.concatenate(p2), np.concatenate(p3), idx, [to_rigid3d(r) for r in rigs],
            [cm.to_pycolmap(k + 1) for k, cm in enumerate(cams)], ransac, ref)
        if ret is None:
            return _checked(None, 0, n, c)
        return _checked(_from_rigid3d(ret["rig_from_world"]), int(ret["num_inliers"]), n, c)
    if c["estimator"] == "poselib":
        import poselib

        ransac = _poselib_ransac(c)
        exts = [poselib.CameraPose() for _ in rigs]
        for e, r in zip(exts, rigs, strict=True):
            e.q, e.t = r.qvec, r.tvec
        pose, info = poselib.estimate_generalized_absolute_pose(
            p2, p3, exts, [cm.to_poselib() for cm in cams], ransac, {})
        return _checked(_pose_or_none(pose.q, pose.t), int(info.get("num_inliers", 0)), n, c)
    raise InputError(f"unknown estimator {c['estimator']!r} (pycolmap or poselib)", "pnp.estimator")
