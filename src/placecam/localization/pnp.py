"""Absolute pose from 2D-3D correspondences: single-camera PnP and multi-camera generalized PnP,
each with pycolmap's or PoseLib's LO-RANSAC + non-linear refinement.

Every estimator returns an :class:`Estimate` whose ``pose`` is None on failure (no model,
a non-finite pose, which PoseLib can return with few inliers, or fewer than
``min_num_inliers`` inliers). Seeds are fixed, so the same input gives the same output.

Camera models: every model of :func:`placecam.data.dataset.camera_models` is used with its
distortion. pycolmap implements them all. PoseLib 2.0.5 implements SIMPLE_PINHOLE, PINHOLE,
SIMPLE_RADIAL, RADIAL, OPENCV, OPENCV_FISHEYE and FULL_OPENCV, and returns no pose, without a
word, for the others. For those the keypoints are undistorted into rays through pycolmap and
handed to PoseLib as pinhole views with the camera's focal lengths and principal point
(:meth:`Camera.pinhole`; a wide camera's rim goes to tilted views of the same centre, solved
as a generalized camera), so ``max_error_px`` stays a pixel threshold, measured in those
undistorted views. Keypoints that pycolmap cannot unproject are left out (they count as
outliers).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..data.dataset import Camera, camera_models
from ..errors import InputError
from ..utils.conf import merge_conf
from ..utils.geometry import Pose, from_rigid3d, to_rigid3d

ESTIMATORS = ("pycolmap", "poselib")

# PoseLib's views of a camera model it lacks (see _poselib_views): the rays within
# CENTRAL_VIEW_DEG of the optical axis stay in the camera's own pinhole view, the others go to
# the nearest of four views whose axes are tilted by VIEW_TILT_DEG.
CENTRAL_VIEW_DEG = 60.0  # 1 / cos^2: a pixel of noise stays under 4 in the view
VIEW_TILT_DEG = 70.0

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


def _colmap_inliers(ret: dict) -> int:
    """The inliers of pycolmap's estimate: its inlier mask, which holds exactly the points within
    ``max_error_px`` of the refined pose. (The generalized estimator's ``num_inliers`` falls
    short of it: 94 % of the true inliers through perspective cameras, 75 % through fisheyes.)"""
    return int(np.count_nonzero(ret["inlier_mask"]))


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


@functools.cache
def poselib_implements(model: str) -> bool:
    """Whether the installed PoseLib implements the COLMAP camera model ``model``."""
    import poselib

    n = camera_models()[model].num_params
    return poselib.Camera(model, [1.0] * n, 2, 2).model_id >= 0


def _view_rotations() -> list[np.ndarray]:
    """view_from_cam of the central view and of the four views tilted by VIEW_TILT_DEG."""
    c, s = np.cos(np.radians(VIEW_TILT_DEG)), np.sin(np.radians(VIEW_TILT_DEG))
    ry = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # takes the axis (s, 0, c) to +z
    rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # takes the axis (0, s, c) to +z
    return [np.eye(3), ry, ry.T, rx, rx.T]


def _poselib_views(p2: np.ndarray, p3: np.ndarray, camera: Camera,
                   cam_from_rig: Pose) -> list[tuple[np.ndarray, np.ndarray, Pose, dict]]:
    """PoseLib's input for one camera: (keypoints, points3D, view_from_rig, camera) per view.

    One view, as is, where PoseLib implements the model. Else the keypoints' rays (pycolmap's
    ``cam_ray_from_img``) in up to five pinhole views with the camera's focal lengths and
    principal point: the camera's own for rays within CENTRAL_VIEW_DEG of the optical axis,
    else the nearest of four views tilted by VIEW_TILT_DEG, so that no ray lies far from its
    view's axis, where a pixel of noise would become many (a fisheye's rim near 90 degrees)."""
    if poselib_implements(camera.model):
        return [(p2, p3, cam_from_rig, camera.to_poselib())]
    rays = camera.to_pycolmap().cam_ray_from_img(p2)
    ok = np.isfinite(rays).all(axis=1)
    rots = _view_rotations()
    axes = np.array([R[2] for R in rots])  # each view's axis in the camera frame
    view = np.argmax(rays @ axes.T, axis=1)
    view[rays[:, 2] >= np.cos(np.radians(CENTRAL_VIEW_DEG))] = 0
    pin = camera.pinhole()
    f, c = pin.params[:2], pin.params[2:]
    out = []
    for k, R in enumerate(rots):
        v = rays[ok & (view == k)] @ R.T
        front = v[:, 2] > 1e-6
        if front.any():
            xy = v[front, :2] / v[front, 2:] * f + c
            out.append((np.ascontiguousarray(xy), np.ascontiguousarray(p3[ok & (view == k)][front]),
                        Pose.from_Rt(R, np.zeros(3)) * cam_from_rig, pin.to_poselib()))
    return out


def _poselib_estimate(views: list, conf: dict, generalized: bool) -> tuple[Pose | None, int]:
    """PoseLib's pose (of the camera, or of the rig) from the views of :func:`_poselib_views`."""
    import poselib

    if not generalized and len(views) == 1 and np.allclose(views[0][2].matrix, np.eye(4)):
        pose, info = poselib.estimate_absolute_pose(views[0][0], views[0][1], views[0][3],
                                                    _poselib_ransac(conf), {})
    else:
        exts = [poselib.CameraPose() for _ in views]
        for e, (_, _, r, _) in zip(exts, views, strict=True):
            e.q, e.t = r.qvec, r.tvec
        pose, info = poselib.estimate_generalized_absolute_pose(
            [v[0] for v in views], [v[1] for v in views], exts, [v[3] for v in views],
            _poselib_ransac(conf), {})
    return _pose_or_none(pose.q, pose.t), int(info.get("num_inliers", 0))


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
        return _checked(_from_rigid3d(ret["cam_from_world"]), _colmap_inliers(ret), n, c)
    if c["estimator"] == "poselib":
        views = _poselib_views(p2, p3, camera, Pose.identity())
        m = sum(len(v[0]) for v in views)
        if m < 4:
            return Estimate(None, 0, n, f"{m} keypoints with a ray in front of the camera (need >= 4)")
        return _checked(*_poselib_estimate(views, c, generalized=False), n, c)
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
        return _checked(_from_rigid3d(ret["rig_from_world"]), _colmap_inliers(ret), n, c)
    if c["estimator"] == "poselib":
        views = [v for a, b, r, cm in zip(p2, p3, rigs, cams, strict=True)
                 for v in _poselib_views(a, b, cm, r)]
        m = sum(len(v[0]) for v in views)
        if m < 6:
            return Estimate(None, 0, n, f"{m} keypoints with a ray in front of a camera (need >= 6)")
        return _checked(*_poselib_estimate(views, c, generalized=True), n, c)
    raise InputError(f"unknown estimator {c['estimator']!r} (pycolmap or poselib)", "pnp.estimator")
