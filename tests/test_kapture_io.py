"""Round trips of traverses through kapture files."""

import numpy as np

from placecam.data.dataset import Camera, Frame, Traverse
from placecam.data.kapture_io import read_traverse, write_traverse
from placecam.utils.geometry import Pose, rotation_about_z


def make_traverse(root, rig=True):
    cams = {"FL": Camera("FL", "PINHOLE", 640, 480, [500, 500, 320, 240]),
            "SR": Camera("SR", "SIMPLE_RADIAL", 320, 240, [250, 160, 120, 0.01])}
    cam_from_rig = {"FL": Pose.from_Rt(rotation_about_z(0.1), [0.1, 0.0, 0.0]),
                    "SR": Pose.from_Rt(rotation_about_z(-1.5), [0.0, -0.5, 0.0])}
    frames = []
    for i in range(3):
        R = rotation_about_z(0.05 * i)
        rig_pose = Pose.from_Rt(R, -R @ np.array([float(i), 0.0, 0.0]))  # rig origin at x = i
        f = Frame(timestamp=100 + i, images={c: f"{c}/{i:06d}.jpg" for c in cams},
                  gnss=None if i == 1 else np.array([i + 0.5, 1.0, 0.0]))
        if rig:
            f.rig_from_world = rig_pose
        else:
            f.cam_from_world = {c: cam_from_rig[c] * rig_pose for c in cams}
        frames.append(f)
    return Traverse("t", root, cams, frames, cam_from_rig if rig else {}, "rig" if rig else None)


def test_rig_traverse_round_trips_with_composed_camera_poses(tmp_path):
    t = make_traverse(tmp_path)
    write_traverse(t, tmp_path)
    back = read_traverse(tmp_path)
    assert back.camera_names == ["FL", "SR"] and back.rig_id == "rig"
    assert back.cameras["SR"].model == "SIMPLE_RADIAL" and back.cameras["SR"].width == 320
    f = back.frames[2]
    np.testing.assert_allclose(f.rig_from_world.matrix, t.frames[2].rig_from_world.matrix, atol=1e-12)
    want = (t.cam_from_rig["SR"] * t.frames[2].rig_from_world).matrix
    np.testing.assert_allclose(f.cam_from_world["SR"].matrix, want, atol=1e-12)
    assert back.frames[1].gnss is None
    np.testing.assert_allclose(back.frames[2].gnss, [2.5, 1.0, 0.0])
    np.testing.assert_allclose(back.frame_positions()[1], [1.0, 0.0, 0.0], atol=1e-12)


def test_per_camera_trajectories_round_trip(tmp_path):
    t = make_traverse(tmp_path, rig=False)
    write_traverse(t, tmp_path)
    back = read_traverse(tmp_path)
    assert back.rig_id is None and back.frames[0].rig_from_world is None
    np.testing.assert_allclose(back.frames[0].cam_from_world["FL"].matrix,
                               t.frames[0].cam_from_world["FL"].matrix, atol=1e-12)
