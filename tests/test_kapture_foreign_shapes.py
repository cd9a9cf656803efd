"""kapture datasets shaped as other tools write them, read right or refused with one line.

Each dataset starts as a traverse of placecam's own fixtures (``kapture_fixtures``: the FL and
SL cameras of the test rig, written by ``write_traverse``) and is reshaped through kapture's own
API (``kapture.io.csv``), so the files are exactly as kapture writes them: GNSS in
longitude/latitude (kapture's NMEA and EXIF converters), two GNSS sensors, nested and several
rigs (kapture-localization's ``get_top_level_rig_ids``), poses and fixes on a clock of their own
(an INS, a GNSS receiver), camera ids that are no folder name, a byte-order mark.

The rig drives along x at 10 m/s turning at 0.2 rad/s, camera frames 100 ms apart from
t = 1 s (kapture timestamps, microseconds): poses and fixes interpolated to a camera's time
are the rig's true pose and position there.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import kapture
import numpy as np
import pytest
from kapture.io.csv import kapture_from_dir, kapture_to_dir

from kapture_fixtures import RIG_OFFSETS, RIG_YAWS, cam_from_rig_yaw, default_cameras
from placecam.cli import main
from placecam.data.dataset import Frame, Traverse
from placecam.data.kapture_io import (
    MAX_GNSS_GAP_US,
    MAX_POSE_GAP_US,
    is_geographic_crs,
    read_traverse,
    write_traverse,
)
from placecam.errors import InputError
from placecam.utils.geometry import Pose, rotation_about_z

DATA = Path(__file__).parent / "data"
CAMS = ("FL", "SL")
T0, DT = 1_000_000, 100_000  # camera frames at 1.0, 1.1, ... s
SPEED, YAW_RATE = 10.0, 0.2  # m/s, rad/s


def world_from_rig(t_us: int) -> Pose:
    """The rig's true pose at time ``t_us``: constant speed along x, constant turn rate."""
    s = (t_us - T0) / 1e6
    return Pose.from_Rt(rotation_about_z(YAW_RATE * s), np.array([SPEED * s, 0.4, 1.5]))


def position(t_us: int) -> list[float]:
    return [SPEED * (t_us - T0) / 1e6, 0.4, 1.5]


def base(root: Path, n: int = 5) -> Path:
    """A 2-camera rig traverse of ``n`` frames with rig poses and a GNSS fix at every frame."""
    cams = {c: v for c, v in default_cameras(64, 48).items() if c in CAMS}
    cam_from_rig = {c: cam_from_rig_yaw(RIG_YAWS[c], RIG_OFFSETS[c]) for c in CAMS}
    frames = [Frame(T0 + i * DT, {c: f"{c}/{i:06d}.png" for c in CAMS},
                    rig_from_world=world_from_rig(T0 + i * DT).inverse(),
                    gnss=np.array(position(T0 + i * DT))) for i in range(n)]
    write_traverse(Traverse(root.name, root, cams, frames, cam_from_rig, "rig"), root)
    return root


def reshape(src: Path, dst: Path, fn) -> Path:
    """``src`` read with kapture, changed in place by ``fn(kd)`` and written with kapture."""
    kd = kapture_from_dir(str(src))
    fn(kd)
    if dst.exists():
        shutil.rmtree(dst)
    kapture_to_dir(str(dst), kd)
    return dst


def message(fn, *args) -> str:
    with pytest.raises(InputError) as exc:
        fn(*args)
    return str(exc.value)


def cli_error(args: list, capsys) -> str:
    """The one line the CLI prints for ``args`` (exit code 2, no traceback)."""
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def gnss_records(kd, fixes: dict[int, list[float]], sid: str = "gnss") -> None:
    kd.records_gnss = kapture.RecordsGnss()
    for t, (x, y, z) in fixes.items():
        kd.records_gnss[t, sid] = kapture.RecordGnss(x, y, z, t, 0.0)


def rig_trajectory(kd, times: list[int], device: str = "rig") -> None:
    kd.trajectories = kapture.Trajectories()
    for t in times:
        p = world_from_rig(t).inverse()
        kd.trajectories[t, device] = kapture.PoseTransform(r=p.qvec.tolist(), t=p.tvec.tolist())


# --------------------------------------------------------------------------------------------
# 1. GNSS in a geographic coordinate system


GEO_MESSAGE = ("{root}/sensors/sensors.txt: line 5: GNSS sensor 'gnss' declares {crs}, a "
               "geographic coordinate system: its records are longitude and latitude in degrees, "
               "not metres of the trajectories' frame; convert them to that metric frame first "
               "(placecam.importers.enu.geodetic_to_enu(lat, lon, h, lat0, lon0, h0) gives east, "
               "north, up in metres from an origin) and declare that frame instead")


@pytest.mark.parametrize("crs", ["EPSG:4326", "EPSG:4979", "WGS84", "urn:ogc:def:crs:EPSG::4326"])
def test_gnss_in_longitude_latitude_is_refused_naming_sensors_txt_and_the_sensor(tmp_path, crs):
    def geo(kd):  # as kapture's NMEA converter writes it: x = longitude, y = latitude
        kd.sensors["gnss"] = kapture.Sensor("gnss", [crs], "gps")
        gnss_records(kd, {T0 + i * DT: [11.58, 48.14 + i * 1e-5, 520.0] for i in range(5)})

    root = reshape(base(tmp_path / "b"), tmp_path / "geo", geo)
    assert message(read_traverse, root) == GEO_MESSAGE.format(root=root, crs=crs)


def test_the_cli_answers_gnss_in_longitude_latitude_with_one_line_and_exit_2(tmp_path, capsys):
    root = reshape(base(tmp_path / "b"), tmp_path / "geo", lambda kd: kd.sensors.__setitem__(
        "gnss", kapture.Sensor("gnss", ["EPSG:4326"], "gps")))
    line = cli_error(["select", "--results", DATA / "training_results.csv", "--frames", root,
                      "--out", tmp_path / "o"], capsys)
    assert line == "error: " + GEO_MESSAGE.format(root=root, crs="EPSG:4326")


def test_gnss_in_a_projected_metric_crs_reads_as_metres(tmp_path):
    root = reshape(base(tmp_path / "b"), tmp_path / "utm", lambda kd: kd.sensors.__setitem__(
        "gnss", kapture.Sensor("gnss", ["EPSG:32632"], "gps")))
    assert [f.gnss.tolist() for f in read_traverse(root).frames] == [
        [0.0, 0.4, 1.5], [1.0, 0.4, 1.5], [2.0, 0.4, 1.5], [3.0, 0.4, 1.5], [4.0, 0.4, 1.5]]
    assert not any(map(is_geographic_crs, ["EPSG:32632", "EPSG:4978", "local_enu", "map"]))


# --------------------------------------------------------------------------------------------
# 2. GNSS on its own clock


def test_gnss_fixes_on_their_own_clock_are_interpolated_to_the_camera_times(tmp_path):
    # a 4 Hz receiver: fixes at 0.95, 1.2 and 1.45 s (x = -0.5, 2, 4.5 m); cameras at 1.0 .. 1.5 s
    fixes = {t: position(t) for t in (950_000, 1_200_000, 1_450_000)}
    root = reshape(base(tmp_path / "b", n=6), tmp_path / "g",
                   lambda kd: gnss_records(kd, fixes))
    got = {f.timestamp: f.gnss for f in read_traverse(root).frames}
    want = {1_000_000: 0.0, 1_100_000: 1.0, 1_300_000: 3.0, 1_400_000: 4.0}  # x = 10 m/s * t
    for t, x in want.items():
        np.testing.assert_allclose(got[t], [x, 0.4, 1.5], rtol=0, atol=1e-12)
    assert got[1_200_000].tolist() == [2.0, 0.4, 1.5]  # the record at the camera's time, as it is
    assert got[1_500_000] is None  # after the last fix: never extrapolated


def test_gnss_fixes_further_apart_than_the_maximum_gap_are_not_bridged(tmp_path):
    assert MAX_GNSS_GAP_US == 2_000_000
    fixes = {950_000: position(950_000), 950_000 + MAX_GNSS_GAP_US + 1: [0.0, 0.0, 0.0]}
    root = reshape(base(tmp_path / "b"), tmp_path / "g", lambda kd: gnss_records(kd, fixes))
    assert [f.gnss for f in read_traverse(root).frames] == [None] * 5


def test_gnss_on_its_own_clock_that_never_meets_a_frame_warns_with_the_count(tmp_path, caplog):
    # nanoseconds of the receiver's clock, as kapture's NMEA converter writes them
    fixes = {1_704_110_400_000_000_000 + k * 10**9: position(T0) for k in range(3)}
    root = reshape(base(tmp_path / "b"), tmp_path / "g", lambda kd: gnss_records(kd, fixes))
    with caplog.at_level(logging.WARNING, logger="placecam.data.kapture_io"):
        tr = read_traverse(root)
    assert [f.gnss for f in tr.frames] == [None] * 5
    assert caplog.messages == [
        f"{root}/sensors/records_gnss.txt: 3 records of GNSS sensor 'gnss', none at a camera "
        "record timestamp (or between two fixes at most 2 s apart around one) with a fix: the "
        "traverse has no GNSS prior"]


def test_a_gnss_dropout_on_the_cameras_clock_stays_a_dropout(tmp_path):
    # every record at a camera timestamp, one frame without: no fix there, not an interpolation
    fixes = {T0 + i * DT: position(T0 + i * DT) for i in (0, 1, 3, 4)}
    root = reshape(base(tmp_path / "b"), tmp_path / "g", lambda kd: gnss_records(kd, fixes))
    got = [None if f.gnss is None else f.gnss.tolist() for f in read_traverse(root).frames]
    assert got == [[0.0, 0.4, 1.5], [1.0, 0.4, 1.5], None, [3.0, 0.4, 1.5], [4.0, 0.4, 1.5]]


def test_a_fix_without_height_keeps_its_x_and_y(tmp_path):
    fixes = {T0 + i * DT: position(T0 + i * DT) for i in range(5)}
    fixes[T0 + DT][2] = float("nan")
    root = reshape(base(tmp_path / "b"), tmp_path / "g", lambda kd: gnss_records(kd, fixes))
    f = read_traverse(root).frames[1]
    assert f.gnss[:2].tolist() == [1.0, 0.4] and np.isnan(f.gnss[2])
    # on the receiver's own clock, between a fix without height and one with: x, y interpolated
    own = {950_000: [-0.5, 0.4, float("nan")], 1_050_000: [0.5, 0.4, 1.5]}
    root = reshape(base(tmp_path / "b"), tmp_path / "o", lambda kd: gnss_records(kd, own))
    g = read_traverse(root).frames[0].gnss
    assert g[:2].tolist() == [0.0, 0.4] and np.isnan(g[2])


def test_exact_matches_read_the_values_kapture_parses_bit_for_bit(tmp_path):
    root = base(tmp_path / "b")
    kd = kapture_from_dir(str(root))
    for f in read_traverse(root).frames:
        rec = kd.records_gnss[f.timestamp]["gnss"]
        assert f.gnss.tobytes() == np.array([rec.x, rec.y, rec.z], dtype=np.float64).tobytes()
        p = kd.trajectories[f.timestamp]["rig"]
        assert f.rig_from_world.qvec.tobytes() == Pose(np.asarray(p.r_raw, np.float64),
                                                       np.asarray(p.t_raw, np.float64)).qvec.tobytes()
        assert f.rig_from_world.tvec.tobytes() == np.asarray(p.t_raw, np.float64).tobytes()


# --------------------------------------------------------------------------------------------
# 3. Two GNSS sensors


def test_the_records_of_two_gnss_sensors_are_refused_not_mixed(tmp_path):
    def two(kd):
        del kd.sensors["gnss"]
        kd.sensors["rtk"] = kapture.Sensor("gnss", ["local_enu"], "rtk")
        kd.sensors["a_phone"] = kapture.Sensor("gnss", ["local_enu"], "phone")
        fixes = {T0 + i * DT: position(T0 + i * DT) for i in range(5)}
        gnss_records(kd, fixes, "rtk")
        for t, (x, y, z) in fixes.items():
            if t != T0:
                kd.records_gnss[t, "a_phone"] = kapture.RecordGnss(x + 50, y + 50, z, t, 8.0)

    root = reshape(base(tmp_path / "b"), tmp_path / "two", two)
    assert message(read_traverse, root) == (
        f"{root}/sensors/records_gnss.txt: records of 2 GNSS sensors (a_phone, rtk): placecam "
        "reads one prior per frame and would mix them; keep one sensor's records in "
        "records_gnss.txt")


# --------------------------------------------------------------------------------------------
# 4. Nested and several rigs

CAMRIG_FROM_CAR = Pose.from_Rt(rotation_about_z(0.3), np.array([-1.2, 0.1, -0.6]))


def nest(kd, traj_devices=("car",)) -> None:
    """car -> camrig -> FL, SL: the original rig becomes 'camrig', mounted in 'car' at
    CAMRIG_FROM_CAR, with the car's trajectory (the same camera poses)."""
    rigs = kapture.Rigs()
    for _, sid, p in kapture.flatten(kd.rigs):
        rigs["camrig", sid] = p
    q, t = CAMRIG_FROM_CAR.qvec.tolist(), CAMRIG_FROM_CAR.tvec.tolist()
    rigs["car", "camrig"] = kapture.PoseTransform(r=q, t=t)
    traj = kapture.Trajectories()
    for ts, _, p in kapture.flatten(kd.trajectories):
        rig = Pose(np.asarray(p.r_raw, float), np.asarray(p.t_raw, float))
        car = CAMRIG_FROM_CAR.inverse() * rig
        for dev in traj_devices:
            pose = car if dev == "car" else rig
            traj[ts, dev] = kapture.PoseTransform(r=pose.qvec.tolist(), t=pose.tvec.tolist())
    kd.rigs, kd.trajectories = rigs, traj


def test_a_nested_rig_is_composed_down_to_the_cameras(tmp_path):
    src = base(tmp_path / "b")
    orig = read_traverse(src)
    tr = read_traverse(reshape(src, tmp_path / "nested", nest))
    assert tr.rig_id == "car" and sorted(tr.cam_from_rig) == ["FL", "SL"]
    for c in CAMS:
        want = orig.cam_from_rig[c] * CAMRIG_FROM_CAR
        np.testing.assert_allclose(tr.cam_from_rig[c].matrix, want.matrix, rtol=0, atol=1e-12)
    for f, g in zip(tr.frames, orig.frames, strict=True):
        assert sorted(f.cam_from_world) == ["FL", "SL"]
        for c in CAMS:
            np.testing.assert_allclose(f.cam_from_world[c].matrix, g.cam_from_world[c].matrix,
                                       rtol=0, atol=1e-12)


def test_the_rig_trajectories_name_is_used_not_the_first_of_rigs_txt(tmp_path):
    def two_rigs(kd):  # 'stereo' (FL only) sorts before 'vehicle', whose poses the file holds
        rigs = kapture.Rigs()
        for _, sid, p in kapture.flatten(kd.rigs):
            rigs["vehicle", sid] = p
        rigs["stereo", "FL"] = kapture.PoseTransform(r=[1, 0, 0, 0], t=[0, 0, 0])
        traj = kapture.Trajectories()
        for ts, _, p in kapture.flatten(kd.trajectories):
            traj[ts, "vehicle"] = p
        kd.rigs, kd.trajectories = rigs, traj

    src = base(tmp_path / "b")
    orig = read_traverse(src)
    tr = read_traverse(reshape(src, tmp_path / "two", two_rigs))
    assert tr.rig_id == "vehicle"
    for f, g in zip(tr.frames, orig.frames, strict=True):
        assert f.rig_from_world.matrix.tolist() == g.rig_from_world.matrix.tolist()
        assert {c: p.matrix.tolist() for c, p in f.cam_from_world.items()} == \
            {c: p.matrix.tolist() for c, p in g.cam_from_world.items()}


def test_trajectories_of_two_rigs_of_the_same_cameras_are_refused(tmp_path):
    root = reshape(base(tmp_path / "b"), tmp_path / "both",
                   lambda kd: nest(kd, traj_devices=("car", "camrig")))
    assert message(read_traverse, root) == (
        f"{root}/sensors/trajectories.txt: poses of 2 rigs ('camrig', 'car') for the cameras in "
        "use (FL, SL): placecam reads one rig's trajectory; keep the poses of one rig")


def test_a_posed_rig_without_the_recorded_cameras_is_still_an_error_naming_rigs_txt(tmp_path):
    def misnamed(kd):  # the rig's entries name sensors that sensors.txt does not list
        rigs = kapture.Rigs()
        for rid, sid, p in kapture.flatten(kd.rigs):
            rigs[rid, sid.lower()] = p
        kd.rigs = rigs

    root = reshape(base(tmp_path / "b"), tmp_path / "mis", misnamed)
    assert message(read_traverse, root) == (
        f"{root}/sensors/rigs.txt: camera 'FL': recorded in records_camera.txt but not in rig "
        "'rig', so its images have no ground-truth pose: add it to the rig or leave the camera out")


def test_without_rig_poses_the_top_level_rig_with_the_most_cameras_is_the_calibration(tmp_path,
                                                                                        caplog):
    def per_camera(kd):
        kapture.rigs_remove_inplace(kd.trajectories, kd.rigs)
        for _, sid, p in list(kapture.flatten(kd.rigs)):
            kd.rigs["vehicle", sid] = p
        del kd.rigs["rig"]
        kd.rigs["stereo", "FL"] = kapture.PoseTransform(r=[1, 0, 0, 0], t=[0, 0, 0])

    src = base(tmp_path / "b")
    root = reshape(src, tmp_path / "percam", per_camera)
    with caplog.at_level(logging.WARNING, logger="placecam.data.kapture_io"):
        tr = read_traverse(root)
    assert tr.rig_id == "vehicle" and sorted(tr.cam_from_rig) == ["FL", "SL"]
    assert tr.frames[0].rig_from_world is None and sorted(tr.frames[0].cam_from_world) == ["FL", "SL"]
    assert caplog.messages == [f"{root}: 2 rigs hold cameras in use and trajectories.txt names "
                               "none: using 'vehicle' (cameras FL, SL)"]


# --------------------------------------------------------------------------------------------
# 5. Trajectories on their own clock


def test_rig_poses_on_their_own_clock_are_interpolated_to_the_camera_times(tmp_path):
    # a 100 Hz INS 5 ms after each 10 ms tick, and one pose exactly at the third frame (1.2 s)
    ins = [T0 + 5_000 + k * 10_000 for k in range(45)] + [T0 + 2 * DT]
    root = reshape(base(tmp_path / "b"), tmp_path / "ins", lambda kd: rig_trajectory(kd, ins))
    tr = read_traverse(root)
    assert tr.frames[0].rig_from_world is None and not tr.frames[0].cam_from_world  # before the INS
    for f in tr.frames[1:]:
        truth = world_from_rig(f.timestamp).inverse()
        np.testing.assert_allclose(f.rig_from_world.matrix, truth.matrix, rtol=0, atol=1e-12)
        for c in CAMS:
            want = tr.cam_from_rig[c] * truth
            np.testing.assert_allclose(f.cam_from_world[c].matrix, want.matrix, rtol=0, atol=1e-12)
    kd = kapture_from_dir(str(root))
    p = kd.trajectories[T0 + 2 * DT]["rig"]
    assert tr.frames[2].rig_from_world.tvec.tobytes() == np.asarray(p.t_raw, np.float64).tobytes()


def test_rig_poses_further_apart_than_the_maximum_gap_are_not_bridged(tmp_path):
    assert MAX_POSE_GAP_US == 200_000
    ins = [T0 + 50_000, T0 + 50_000 + MAX_POSE_GAP_US + 1, T0 + 50_000 + 2 * MAX_POSE_GAP_US]
    root = reshape(base(tmp_path / "b"), tmp_path / "ins", lambda kd: rig_trajectory(kd, ins))
    has = [f.rig_from_world is not None for f in read_traverse(root).frames]
    assert has == [False, False, False, True, True]  # 1.3, 1.4 s: between 1.250001 and 1.45 s


def test_rig_poses_on_their_own_clock_that_never_meet_a_frame_warn(tmp_path, caplog):
    ins = [T0 + 10_000_000 + k * 10_000 for k in range(4)]
    root = reshape(base(tmp_path / "b"), tmp_path / "ins", lambda kd: rig_trajectory(kd, ins))
    with caplog.at_level(logging.WARNING, logger="placecam.data.kapture_io"):
        tr = read_traverse(root)
    assert not tr.has_ground_truth()
    assert caplog.messages == [
        f"{root}/sensors/trajectories.txt: 4 poses of device 'rig' on a clock of its own, none at "
        "a camera record timestamp or between two poses at most 0.2 s apart around one: no "
        "ground truth from them"]


# --------------------------------------------------------------------------------------------
# 6. Camera ids that are no folder name, or a name of the results table

NOT_A_FOLDER = ("is not a folder name (it names the camera's folders of maps and results): use "
                "an id without '/' or '\\', not '.' or '..'")
RESERVED = ("is reserved: the results table names the multi-camera estimates so (gpnp, "
            "gpnp_alone, gpnp_weighted, gpnp-<cameras>); rename the camera")


@pytest.mark.parametrize("cid, why", [("cam/0", NOT_A_FOLDER), ("cam\\0", NOT_A_FOLDER),
                                      ("..", NOT_A_FOLDER), (".", NOT_A_FOLDER),
                                      ("gpnp", RESERVED), ("gpnp_alone", RESERVED),
                                      ("gpnp-FL", RESERVED)])
def test_a_camera_id_that_is_no_folder_name_or_a_results_name_is_refused(tmp_path, cid, why):
    def rename(kd):  # FL is renamed everywhere: sensors, rig, records
        sensors = kapture.Sensors()
        for sid, s in kd.sensors.items():
            sensors[cid if sid == "FL" else sid] = s
        rigs, records = kapture.Rigs(), kapture.RecordsCamera()
        for rid, sid, p in kapture.flatten(kd.rigs):
            rigs[rid, cid if sid == "FL" else sid] = p
        for ts, sid, name in kapture.flatten(kd.records_camera):
            records[ts, cid if sid == "FL" else sid] = name
        kd.sensors, kd.rigs, kd.records_camera = sensors, rigs, records

    root = reshape(base(tmp_path / "b"), tmp_path / "ids", rename)
    line = next(n for n, t in enumerate((root / "sensors/sensors.txt").read_text().splitlines(), 1)
                if t.startswith(cid + ","))
    assert message(read_traverse, root) == (
        f"{root}/sensors/sensors.txt: line {line}: camera id {cid!r} {why}")


# --------------------------------------------------------------------------------------------
# 7. A byte-order mark


@pytest.mark.parametrize("name", ["sensors.txt", "records_camera.txt", "trajectories.txt"])
def test_a_byte_order_mark_is_named_not_a_field_count(tmp_path, capsys, name):
    root = base(tmp_path / "b")
    f = root / "sensors" / name
    f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())
    want = (f"{f}: line 1: the file starts with a UTF-8 byte-order mark, which kapture's reader "
            "takes for part of the first field: save it as UTF-8 without one")
    assert message(read_traverse, root) == want
    line = cli_error(["select", "--results", DATA / "training_results.csv", "--frames", root,
                      "--out", tmp_path / "o"], capsys)
    assert line == f"error: {want}"


def test_an_image_folder_imported_without_calibration_asks_for_intrinsics(tmp_path):
    """kapture_import_image_folder writes ``UNKNOWN_CAMERA, width, height``."""
    root = base(tmp_path / "b")
    f = root / "sensors" / "sensors.txt"
    lines = f.read_text().splitlines()
    n, row = next((i, t) for i, t in enumerate(lines, 1) if t.startswith("FL,"))
    sid, name, kind, _model, w, h, *_ = (v.strip() for v in row.split(","))
    lines[n - 1] = f"{sid}, {name}, {kind}, UNKNOWN_CAMERA, {w}, {h}"
    f.write_text("\n".join(lines) + "\n")
    assert message(read_traverse, root) == (
        f"{f}: line {n}: camera 'FL': model UNKNOWN_CAMERA (an image folder imported without "
        "calibration) has no intrinsics, and localization needs them: give the camera's "
        "calibration in sensors.txt, e.g. SIMPLE_RADIAL, width, height, f, cx, cy, k (COLMAP's "
        f"first guess: f = 1.2 x {max(int(w), int(h))}, the larger side; cx, cy the image "
        "centre; k = 0)")


def test_a_sensors_file_without_kaptures_header_is_named(tmp_path):
    root = base(tmp_path / "b")
    f = root / "sensors" / "sensors.txt"
    f.write_text("\n".join(f.read_text().splitlines()[1:]) + "\n")
    assert message(read_traverse, root) == (
        f"{f}: line 1: the first line is not kapture's header ('# kapture format: 1.1'), from "
        "which kapture's reader takes the format version: add it")
