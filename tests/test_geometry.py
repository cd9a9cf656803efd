import numpy as np

from placecam.utils.geometry import (
    Pose,
    matrix_to_quat,
    pose_errors,
    quat_to_matrix,
    rotation_about_z,
)


def test_quaternion_round_trip_keeps_w_positive():
    R = rotation_about_z(np.radians(170.0))
    q = matrix_to_quat(R)
    assert q[0] >= 0
    np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-12)


def test_camera_centre_is_minus_rt_t():
    R = rotation_about_z(np.radians(30.0))
    c = np.array([3.0, -2.0, 1.5])
    p = Pose.from_Rt(R, -R @ c)
    np.testing.assert_allclose(p.center, c, atol=1e-12)


def test_composition_and_inverse():
    a = Pose.from_Rt(rotation_about_z(0.3), [1.0, 2.0, 3.0])
    b = Pose.from_Rt(rotation_about_z(-1.1), [0.5, 0.0, -1.0])
    np.testing.assert_allclose((a * b).matrix, a.matrix @ b.matrix, atol=1e-12)
    np.testing.assert_allclose((a * a.inverse()).matrix, np.eye(4), atol=1e-12)


def test_translation_error_is_centre_distance_and_rotation_error_in_degrees():
    gt = Pose.from_Rt(np.eye(3), [0.0, 0.0, 0.0])
    # estimate rotated by 3 deg about z and with its centre 0.3 m away along x
    R = rotation_about_z(np.radians(3.0))
    est = Pose.from_Rt(R, -R @ np.array([0.3, 0.0, 0.0]))
    t, r = pose_errors(est.qvec[None], est.tvec[None], gt.qvec[None], gt.tvec[None])
    assert abs(t[0] - 0.3) < 1e-12
    assert abs(r[0] - 3.0) < 1e-9


def test_non_finite_estimate_gets_infinite_errors():
    q = np.array([[np.nan] * 4, [1.0, 0, 0, 0]])
    t = np.array([[np.nan] * 3, [0.0, 0, 0]])
    te, re = pose_errors(q, t, np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3)))
    assert np.isinf(te[0]) and np.isinf(re[0])
    assert te[1] == 0.0 and re[1] == 0.0
