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


# Weighted generalized refinement (the "weighted" GPnP variant, docs/localization.md). Neither
# PoseLib 2.0.5's nor pycolmap 4.2.1's Python bindings of the generalized absolute pose take
# per-correspondence weights (``refine_generalized_absolute_pose(points2D, points3D,
# initial_pose, camera_ext, cameras, bundle_opt)`` and ``estimate_and_refine_generalized_
# absolute_pose(points2D, points3D, camera_idxs, cams_from_rig, cameras, ransac, refinement)``),
# so the weights enter here: a robust, weighted Gauss-Newton (Levenberg-Marquardt) refinement
# of a RANSAC pose in pixels, through each camera's own model (pycolmap ``img_from_cam``).
REFINE_ITERATIONS = 30
CAUCHY_SCALE = 0.5  # of max_error_px: the Cauchy loss's scale (PoseLib's default is 1 px)


def _rig_residuals(T: np.ndarray, data: list) -> list[np.ndarray]:
    """Pixel residuals [N x 2] per camera of rig_from_world ``T`` (4 x 4); NaN behind a camera."""
    out = []
    for x, X, M, cam in data:
        P = X @ (M[:3, :3] @ T[:3, :3]).T + (M[:3, :3] @ T[:3, 3] + M[:3, 3])
        out.append(cam.img_from_cam(P) - x)
    return out


def _increment(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    """exp(d) * T for d = (rotation vector, translation) [6]."""
    from scipy.spatial.transform import Rotation

    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(d[:3]).as_matrix()
    D[:3, 3] = d[3:]
    return D @ T


def _irls_weights(res: list[np.ndarray], weights: np.ndarray, thr: float) -> np.ndarray:
    """Per point: camera weight x Cauchy weight, 0 beyond the inlier threshold or behind."""
    e = np.concatenate([np.linalg.norm(r, axis=1) for r in res])
    w = np.repeat(weights, [len(r) for r in res])
    s = CAUCHY_SCALE * thr
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(e) & (e <= thr)
    return np.where(keep, w / (1.0 + (np.nan_to_num(e) / s) ** 2), 0.0)


def _robust_cost(res: list[np.ndarray], weights: np.ndarray, thr: float,
                 gate: np.ndarray) -> float:
    """The weighted Cauchy cost of the points in ``gate`` (the inliers of the start)."""
    e = np.concatenate([np.linalg.norm(r, axis=1) for r in res])
    w = np.repeat(weights, [len(r) for r in res])
    s = CAUCHY_SCALE * thr
    e = np.where(np.isfinite(e), e, 1e6)
    return float(np.sum(np.where(gate, w * s * s * np.log1p((e / s) ** 2), 0.0)))


def _gauss_newton_step(T: np.ndarray, data: list, omega: np.ndarray, damp: float) -> np.ndarray:
    """The damped Gauss-Newton increment [6] of the weighted residuals (numerical Jacobian)."""
    r0 = np.concatenate(_rig_residuals(T, data)).reshape(-1)
    om = np.repeat(omega, 2)
    ok = np.isfinite(r0) & (om > 0)
    J = np.zeros((len(r0), 6))
    for k in range(6):
        h = np.zeros(6)
        h[k] = 1e-6
        rp = np.concatenate(_rig_residuals(_increment(T, h), data)).reshape(-1)
        rm = np.concatenate(_rig_residuals(_increment(T, -h), data)).reshape(-1)
        J[:, k] = (rp - rm) / 2e-6
    ok &= np.isfinite(J).all(axis=1)
    Jw = J[ok] * om[ok, None]
    H = Jw.T @ J[ok]
    g = Jw.T @ r0[ok]
    return -np.linalg.solve(H + damp * np.diag(np.diag(H) + 1e-12), g)


def refine_generalized_pose_weighted(
    rig_from_world: Pose, points2D: list[np.ndarray], points3D: list[np.ndarray],
    cams_from_rig: list[Pose], cameras: list[Camera], weights: list[float],
    conf: dict | None = None,
) -> Estimate:
    """rig_from_world refined from a RANSAC pose with per-camera weights ``weights`` (>= 0,
    one per camera): iteratively reweighted Levenberg-Marquardt on the pixel residuals of the
    start's inliers (within ``max_error_px``), each weighted by its camera's weight times a
    Cauchy weight. Inliers of the result: the points within ``max_error_px``, unweighted."""
    c = merge_conf(default_conf, conf, "gpnp")
    thr = float(c["max_error_px"])
    w = np.asarray(weights, np.float64)
    n = int(sum(len(p) for p in points2D))
    if not (len(w) == len(cameras) and np.isfinite(w).all() and (w >= 0).all() and w.any()):
        return Estimate(None, 0, n, f"camera weights {list(weights)}: need one >= 0 per camera, "
                                    "not all 0")
    data = [(np.asarray(a, np.float64), np.asarray(b, np.float64), r.matrix, cm.to_pycolmap())
            for a, b, r, cm in zip(points2D, points3D, cams_from_rig, cameras, strict=True)]
    T = rig_from_world.matrix
    res = _rig_residuals(T, data)
    gate = _irls_weights(res, w, thr) > 0
    cost, damp = _robust_cost(res, w, thr, gate), 1e-4
    for _ in range(REFINE_ITERATIONS):
        omega = np.where(gate, _irls_weights(res, w, thr), 0.0)
        if not omega.any():
            break
        d = _gauss_newton_step(T, data, omega, damp)
        T_new = _increment(T, d)
        res_new = _rig_residuals(T_new, data)
        cost_new = _robust_cost(res_new, w, thr, gate)
        if cost_new < cost:
            T, res, cost, damp = T_new, res_new, cost_new, max(damp / 10, 1e-8)
            if np.linalg.norm(d) < 1e-10:
                break
        else:
            damp *= 10
            if damp > 1e4:
                break
    e = np.concatenate([np.linalg.norm(r, axis=1) for r in res])
    with np.errstate(invalid="ignore"):
        n_in = int(np.count_nonzero(np.isfinite(e) & (e <= thr)))
    try:
        pose = _checked_pose(Pose.from_matrix(T))
    except ValueError:  # a non-finite rotation
        pose = None
    return _checked(pose, n_in, n, c)
