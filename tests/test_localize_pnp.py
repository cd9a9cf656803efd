"""PnP and generalized PnP estimators on exact synthetic correspondences."""

from __future__ import annotations

import numpy as np
import pytest

from kapture_fixtures import RIG_OFFSETS, RIG_YAWS, cam_from_rig_yaw, default_cameras
from placecam.localization import pnp
from placecam.utils.geometry import Pose, rotation_about_z


def _project(cam, pose, X):
    import pycolmap

    pc = cam.to_pycolmap()
    Xc = pose.transform(X)
    ok = Xc[:, 2] > 0.5
    uv = pc.img_from_cam(Xc[ok])
    inside = (uv[:, 0] > 0) & (uv[:, 0] < cam.width) & (uv[:, 1] > 0) & (uv[:, 1] < cam.height)
    _ = pycolmap
    return uv[inside], X[ok][inside]


def _scene(rng, n=400):
    return rng.uniform([-20, -20, -2], [20, 20, 6], (n, 3))


@pytest.mark.parametrize("estimator", ["pycolmap", "poselib"])
@pytest.mark.parametrize("model", ["PINHOLE", "SIMPLE_RADIAL", "OPENCV"])
def test_pnp_recovers_the_pose_with_outliers(estimator, model):
    rng = np.random.default_rng(0)
    cam = default_cameras(640, 480, {"FL": model})["FL"]
    gt = cam_from_rig_yaw(10.0) * Pose.from_Rt(rotation_about_z(0.1), [1.0, 2.0, -1.5])
    p2, p3 = _project(cam, gt, _scene(rng, 2000))
    p2 = p2 + rng.normal(0, 0.3, p2.shape)
    out = rng.random(len(p2)) < 0.3
    p2[out] = rng.uniform([0, 0], [640, 480], (out.sum(), 2))
    est = pnp.estimate_pose(p2, p3, cam, {"estimator": estimator})
    assert est.success
    assert est.num_inliers >= 0.6 * len(p2)
    assert np.linalg.norm(est.pose.center - gt.center) < 0.05
    again = pnp.estimate_pose(p2, p3, cam, {"estimator": estimator})
    assert np.array_equal(again.pose.qvec, est.pose.qvec)  # seeded: identical


@pytest.mark.parametrize("estimator", ["pycolmap", "poselib"])
def test_pnp_fails_cleanly_on_too_few_or_random_correspondences(estimator):
    rng = np.random.default_rng(1)
    cam = default_cameras()["FL"]
    est = pnp.estimate_pose(np.zeros((3, 2)), np.zeros((3, 3)), cam, {"estimator": estimator})
    assert not est.success and "need >= 4" in est.reason
    p2 = rng.uniform(0, 320, (30, 2))
    p3 = rng.uniform(-10, 10, (30, 3))
    est = pnp.estimate_pose(p2, p3, cam, {"estimator": estimator, "min_num_inliers": 12})
    assert not est.success and est.pose is None


def test_a_nan_pose_is_a_failure():
    est = pnp._checked(pnp._pose_or_none([np.nan, 0, 0, 0], [0, 0, 0]), 50, 60,
                       dict(pnp.default_conf))
    assert not est.success and est.reason == "RANSAC found no pose"
    assert pnp._pose_or_none([1, 0, 0, 0], [np.nan, 0, 0]) is None


@pytest.mark.parametrize("estimator", ["pycolmap", "poselib"])
def test_generalized_pnp_recovers_the_rig_pose(estimator):
    rng = np.random.default_rng(2)
    cams = default_cameras(640, 480, {"FR": "SIMPLE_RADIAL", "SL": "OPENCV"})
    rigs = {c: cam_from_rig_yaw(RIG_YAWS[c], RIG_OFFSETS[c]) for c in cams}
    gt_rig = Pose.from_Rt(rotation_about_z(0.3), [2.0, -1.0, -1.5])
    X = _scene(rng, 3000)
    p2s, p3s = [], []
    for c in cams:
        p2, p3 = _project(cams[c], rigs[c] * gt_rig, X)
        p2 = p2 + rng.normal(0, 0.3, p2.shape)
        out = rng.random(len(p2)) < 0.2
        p2[out] = rng.uniform([0, 0], [640, 480], (out.sum(), 2))
        p2s.append(p2)
        p3s.append(p3)
    est = pnp.estimate_generalized_pose(p2s, p3s, [rigs[c] for c in cams],
                                        [cams[c] for c in cams], {"estimator": estimator})
    assert est.success and est.num_correspondences == sum(map(len, p2s))
    assert np.linalg.norm(est.pose.center - gt_rig.center) < 0.02
    R = est.pose.R @ gt_rig.R.T
    assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 0.1
