"""Ford AV importer: a generated log in the published layout, end to end, plus the maths."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fordav_fixture import K_FIXTURE, ORIGIN, ORIGIN_ALT, SHORT, FordFixture, body_from_camera
from placecam.data.kapture_io import read_traverse
from placecam.errors import InputError
from placecam.importers.enu import (
    WGS84_A,
    WGS84_E2,
    enu_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_enu,
    geodetic_to_ned,
)
from placecam.importers.fordav import MARKER, FordAVConfig, import_log, load_log
from placecam.importers.fordav_calib import read_extrinsics, read_intrinsics
from placecam.importers.rosbag_io import read_pose_topic
from placecam.importers.trajectory import interpolate_poses, subsample_by_distance


@pytest.fixture(scope="module")
def ford(tmp_path_factory):
    return FordFixture(tmp_path_factory.mktemp("ford")).write()


@pytest.fixture(scope="module")
def imported(ford, tmp_path_factory):
    out = tmp_path_factory.mktemp("kapture") / "mapping"
    import_log(ford.log_dir, out)
    return out, read_traverse(out)


def _seconds(ford, ts_us):
    return (np.asarray(ts_us, dtype=np.float64) - ford.t0_us()) / 1e6


# ------------------------------------------------------------------------------ the maths


def test_enu_of_a_known_offset_matches_the_meridian_and_parallel_radii():
    lat0, lon0 = ORIGIN
    phi = np.radians(lat0)
    m = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * np.sin(phi) ** 2) ** 1.5  # meridian radius
    n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(phi) ** 2)  # prime vertical radius
    dlat = dlon = 1e-3
    e, nn, u = geodetic_to_enu(lat0 + dlat, lon0, 0.0, lat0, lon0)
    assert nn == pytest.approx(m * np.radians(dlat), abs=0.01)  # 111.08 m
    assert nn == pytest.approx(111.08, abs=0.01)
    assert abs(e) < 1e-3 and u == pytest.approx(-(nn**2) / (2 * m), abs=1e-3)
    e, nn, u = geodetic_to_enu(lat0, lon0 + dlon, 0.0, lat0, lon0)
    assert e == pytest.approx(n * np.cos(phi) * np.radians(dlon), abs=0.01)  # 82.4 m
    assert abs(nn) < 0.01
    # 10 m higher is 10 m up, i.e. -10 m down in the map's NED frame
    assert geodetic_to_ned(lat0, lon0, 10.0, lat0, lon0) == pytest.approx([0, 0, -10], abs=1e-9)
    # ECEF of the origin has the textbook radius and the round trip is exact to < 1 mm
    assert np.linalg.norm(geodetic_to_ecef(lat0, lon0, 0.0)) == pytest.approx(6368.4e3, abs=200)
    lat, lon, h = enu_to_geodetic(np.array([[120.0, -340.0, 7.0]]), lat0, lon0, 5.0)
    assert geodetic_to_enu(lat, lon, h, lat0, lon0, 5.0) == pytest.approx(np.array([[120.0, -340.0, 7.0]]), abs=1e-3)


def test_pose_interpolation_is_linear_in_position_and_slerp_in_rotation():
    t = np.array([0, 1000, 3000], dtype=np.int64)
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    rots = Rotation.from_rotvec(np.outer([0.0, 0.6, 0.6], axis))
    q = rots.as_quat()[:, [3, 0, 1, 2]]
    pos = np.array([[0, 0, 0], [10, -2, 4], [10, -2, 4]], dtype=float)
    p, qi, ok = interpolate_poses(np.array([250, 1000, 2000, 3000, 3001, -1]), t, pos, q)
    assert ok.tolist() == [True, True, True, True, False, False]
    assert p[0] == pytest.approx([2.5, -0.5, 1.0])
    R = Rotation.from_quat(qi[0][[1, 2, 3, 0]])
    assert R.as_rotvec() == pytest.approx(0.15 * axis)  # a quarter of the 0.6 rad turn
    assert p[2] == pytest.approx(pos[1]) and np.isnan(p[4]).all()
    # a gap in the ground truth larger than max_gap is not covered
    _, _, ok = interpolate_poses(np.array([500, 2000]), t, pos, q, max_gap=1500)
    assert ok.tolist() == [True, False]


def test_subsampling_keeps_one_frame_per_metre_and_none_while_stopped():
    x = np.concatenate([np.arange(0, 5.01, 0.25), np.full(10, 5.0), np.arange(5.25, 8.01, 0.25)])
    p = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    idx = subsample_by_distance(p, 1.0)
    assert x[idx] == pytest.approx(np.arange(0, 8.01, 1.0))
    assert subsample_by_distance(p, 0).tolist() == list(range(len(x)))


# ------------------------------------------------------------------------- calibration


def test_extrinsics_are_body_from_camera_with_the_optical_axes(ford):
    T = read_extrinsics(ford.calib_dir / "cameraFrontLeft_body.yaml")
    assert T.matrix == pytest.approx(body_from_camera("FrontLeft"), abs=1e-9)
    # optical z (viewing direction) of the front camera is the body's x (forward), x is right
    R = T.R
    assert R[:, 2] @ [1, 0, 0] > 0.99 and R[:, 0] @ [0, 1, 0] > 0.99 and R[:, 1] @ [0, 0, 1] > 0.99
    # the side-left camera looks to the body's left (-y in the FRD body frame)
    assert read_extrinsics(ford.calib_dir / "cameraSideLeft_body.yaml").R[:, 2] @ [0, -1, 0] > 0.98
    assert read_intrinsics(ford.calib_dir / "cameraFrontLeftIntrinsics.yaml") == pytest.approx(K_FIXTURE["FrontLeft"])
    fx, fy, cx, cy = K_FIXTURE["FrontLeft"]
    assert read_intrinsics(ford.calib_dir / "cameraFrontLeftIntrinsics.yaml", "P") == pytest.approx([fx + 1, fy + 1, cx, cy])


# -------------------------------------------------------------------------- end to end


def test_imported_poses_match_the_analytic_trajectory_at_image_times(ford, imported):
    _, tr = imported
    assert tr.rig_id == "rig" and sorted(tr.cameras) == ["FL", "FR", "SL", "SR"]
    ts = np.array([f.timestamp for f in tr.frames])
    pos, rot = ford.truth(_seconds(ford, ts))
    for f, p, R in zip(tr.frames, pos, rot, strict=True):
        world_from_rig = f.rig_from_world.inverse()
        assert world_from_rig.tvec == pytest.approx(p, abs=1e-4)
        assert world_from_rig.R == pytest.approx(R, abs=1e-6)


def test_timestamps_are_the_microsecond_image_names_of_the_first_camera(ford, imported):
    out, tr = imported
    ts = [f.timestamp for f in tr.frames]
    assert ts == sorted(ts) and set(ts) <= set(ford.image_times_us().tolist())
    f = tr.frames[5]
    assert f.images["FL"] == f"FL/{f.timestamp}.png" and f.images["SR"] == f"SR/{f.timestamp}.png"
    for cam in tr.cameras:
        assert (out / "sensors" / "records_data" / f.images[cam]).is_file()
    # the FR image of this frame was named 3 us later: matched within the sync tolerance
    assert (ford.log_dir / f"{ford.log_id}-FR" / f"{f.timestamp + 3}.png").is_file()


def test_frames_are_one_metre_apart_and_none_are_added_while_stopped(ford, imported):
    _, tr = imported
    c = tr.frame_positions()
    step = np.linalg.norm(np.diff(c, axis=0), axis=1)
    assert step == pytest.approx(1.0, abs=0.26)  # images are 0.5 m apart at 10 m/s
    assert step.mean() == pytest.approx(1.0, abs=0.05)
    assert len(tr.frames) == pytest.approx(50, abs=2)  # 49 m driven
    t = _seconds(ford, [f.timestamp for f in tr.frames])
    assert ((t > 3.01) & (t < 3.99)).sum() == 0


def test_rig_composition_gives_each_camera_pose_in_the_map(ford, imported):
    _, tr = imported
    for cam in tr.cameras:
        T_bc = body_from_camera(SHORT[cam])
        assert tr.cam_from_rig[cam].inverse().matrix == pytest.approx(T_bc, abs=1e-9)
    f = tr.frames[10]
    p, R = ford.truth(_seconds(ford, [f.timestamp]))
    map_from_body = np.eye(4)
    map_from_body[:3, :3], map_from_body[:3, 3] = R[0], p[0]
    for cam in tr.cameras:
        cam_from_world = tr.cam_from_rig[cam] * f.rig_from_world
        assert f.cam_from_world[cam].matrix == pytest.approx(cam_from_world.matrix, abs=1e-9)
        expected = map_from_body @ body_from_camera(SHORT[cam])  # map_from_camera
        assert cam_from_world.inverse().matrix == pytest.approx(expected, abs=1e-4)
    # a point 20 m straight ahead of the FL camera projects onto its principal point
    ahead = p[0] + R[0] @ (np.array([20.0, 0, 0]) + body_from_camera("FrontLeft")[:3, 3])
    x = f.cam_from_world["FL"].transform(ahead[None])[0]
    fx, fy, cx, cy = tr.cameras["FL"].params
    assert x[2] == pytest.approx(20.0, abs=0.01)
    assert abs(fx * x[0] / x[2]) < 0.02 * fx and abs(fy * x[1] / x[2]) < 0.02 * fy  # within ~1 deg


def test_cameras_are_pinhole_from_k_with_the_size_of_the_images(imported):
    _, tr = imported
    for cam, c in tr.cameras.items():
        assert c.model == "PINHOLE" and (c.width, c.height) == (16, 8)
        assert c.params == pytest.approx(K_FIXTURE[SHORT[cam]])


def test_gnss_prior_is_in_the_map_frame_of_the_poses(ford, imported):
    out, tr = imported
    g = tr.gnss_positions()
    assert np.isfinite(g).all()
    assert g == pytest.approx(tr.frame_positions(), abs=0.01)
    info = json.loads((out / MARKER).read_text())
    assert info["origin_alt_m"] == pytest.approx(ORIGIN_ALT, abs=1e-3)
    # with the origin height given, the prior's down coordinate follows it
    fl = load_log(ford.log_dir, FordAVConfig(origin_alt=ORIGIN_ALT + 2.0))
    assert fl.traverse.gnss_positions()[:, 2] == pytest.approx(-0.5 + 2.0, abs=0.01)


def test_bag_clock_option_uses_record_times(ford):
    head = read_pose_topic(ford.bag, "/pose_ground_truth", "header")
    bag = read_pose_topic(ford.bag, "/pose_ground_truth", "bag")
    assert (bag.t_ns - head.t_ns == ford.record_latency_ns).all()
    fl = load_log(ford.log_dir, FordAVConfig(pose_clock="bag", spacing_m=0))
    f = fl.traverse.frames[2]
    p, _ = ford.truth(_seconds(ford, [f.timestamp]) - ford.record_latency_ns / 1e9)
    assert f.rig_from_world.center == pytest.approx(p[0], abs=1e-4)


def test_clock_report_tells_which_clock_the_image_names_follow(ford):
    from placecam.importers.fordav import clock_report

    rep = clock_report(ford.log_dir, limit=50)
    assert rep["messages"] == 50 and rep["suggested_clock"] == "header"
    assert rep["header"]["exact_fraction"] == 1.0
    assert rep["bag"]["median_offset_us"] == pytest.approx(-ford.record_latency_ns / 1000)
    from typer.testing import CliRunner

    from placecam.cli import app

    r = CliRunner().invoke(app, ["import", "fordav-clock", "--log", str(ford.log_dir), "--limit", "10"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["suggested_clock"] == "header"


def test_rear_cameras_can_be_imported_too(ford, tmp_path):
    fx = FordFixture(tmp_path, cameras=("FL", "RL", "RR"), duration_s=2.0, stop=None, gps=False).write()
    fl = load_log(fx.log_dir, FordAVConfig(cameras=("FL", "RL", "RR"), gps_topic=None))
    assert sorted(fl.traverse.cameras) == ["FL", "RL", "RR"]
    assert fl.traverse.cam_from_rig["RR"].inverse().matrix == pytest.approx(body_from_camera("RearRight"), abs=1e-9)
    assert all(f.gnss is None for f in fl.traverse.frames)
    with pytest.raises(InputError, match=r"Log1\.bag: topic '/gps' is not in the bag"):
        load_log(fx.log_dir, FordAVConfig(cameras=("FL", "RL", "RR")))


def test_import_resumes_without_recopying_images(ford, tmp_path, monkeypatch):
    out = tmp_path / "k"
    import_log(ford.log_dir, out)
    info = json.loads((out / MARKER).read_text())
    assert info["images_copied"] == 4 * info["frames"]
    stamp = (out / MARKER).stat().st_mtime_ns
    import_log(ford.log_dir, out)  # finished: skipped
    assert (out / MARKER).stat().st_mtime_ns == stamp
    (out / MARKER).unlink()  # as if killed before the end, with one image missing
    victim = next((out / "sensors" / "records_data" / "SL").iterdir())
    victim.unlink()
    import placecam.importers.rosbag_io as rio

    def no_bag_reading(*a, **k):
        raise AssertionError("the bag was read again")

    monkeypatch.setattr(rio, "read_bag", no_bag_reading)  # the topics come from the cache
    import_log(ford.log_dir, out)
    assert json.loads((out / MARKER).read_text())["images_copied"] == 1
    assert victim.is_file() and not list(out.rglob("*.tmp"))
    assert len(read_traverse(out).frames) == info["frames"]


def test_cli_imports_a_log(ford, tmp_path):
    from typer.testing import CliRunner

    from placecam.cli import app

    out = tmp_path / "cli"
    r = CliRunner().invoke(app, ["import", "fordav", "--log", str(ford.log_dir), "--out", str(out),
                                 "--cameras", "FL,SR", "--spacing-m", "2", "--calib", str(ford.calib_dir)])
    assert r.exit_code == 0, r.output
    tr = read_traverse(out)
    assert sorted(tr.cameras) == ["FL", "SR"]
    assert np.linalg.norm(np.diff(tr.frame_positions(), axis=0), axis=1).mean() == pytest.approx(2.0, abs=0.1)


# ---------------------------------------------------------------------------- bad input


def test_missing_extrinsics_yaml_is_named(ford, tmp_path):
    calib = tmp_path / "calib"
    calib.mkdir()
    for f in ford.calib_dir.iterdir():
        if f.name != "cameraSideRight_body.yaml":
            (calib / f.name).write_bytes(f.read_bytes())
    with pytest.raises(InputError, match=r"cameraSideRight_body\.yaml: calibration file not found"):
        load_log(ford.log_dir, calib_dir=calib)
    (calib / "cameraSideRight_body.yaml").write_text("transform: {translation: {x: 1, y: 2}}\n")
    with pytest.raises(InputError, match=r"cameraSideRight_body\.yaml: missing field transform.translation.z"):
        load_log(ford.log_dir, calib_dir=calib)


def test_missing_topic_names_the_bag_and_the_topic(ford):
    with pytest.raises(InputError, match=r"Log1\.bag: topic '/pose_nope' is not in the bag \(topics: /gps, /image_front_left, /pose_ground_truth\)"):
        load_log(ford.log_dir, FordAVConfig(pose_topic="/pose_nope"))


def test_image_without_pose_coverage_is_named_or_skipped(tmp_path):
    fx = FordFixture(tmp_path, duration_s=2.0, stop=None)
    late = fx.t0_us() + 5_000_000  # 3 s after the last pose
    fx.write(extra_image_us=[late])
    with pytest.raises(InputError, match=rf"Log1-FL/{late}\.png: image time {late} is outside the /pose_ground_truth poses"):
        load_log(fx.log_dir)
    fl = load_log(fx.log_dir, FordAVConfig(skip_uncovered=True))
    assert late not in [f.timestamp for f in fl.traverse.frames]


def test_missing_image_folder_and_bad_image_names_are_named(ford, tmp_path):
    with pytest.raises(InputError, match=r"no image folder for camera RL"):
        load_log(ford.log_dir, FordAVConfig(cameras=("FL", "RL")))
    fx = FordFixture(tmp_path, duration_s=1.0, stop=None).write()
    (fx.log_dir / f"{fx.log_id}-SL" / "frame_0001.png").write_bytes(b"")
    with pytest.raises(InputError, match=r"frame_0001\.png: image name is not an integer timestamp"):
        load_log(fx.log_dir)
