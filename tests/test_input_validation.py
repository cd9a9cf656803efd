"""Bad input ends as an :class:`InputError` naming the file and the record, never a traceback
and never a silently wrong result: kapture datasets, results, frames, selection and logs files,
and an evaluation whose query is not on the selection's route. The messages are pinned."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from placecam.cli import main
from placecam.data.frames import read_frames
from placecam.data.kapture_io import read_traverse
from placecam.data.results import read_results
from placecam.errors import InputError, PlacecamError
from placecam.evaluate import evaluate
from placecam.selection.places import read_logs
from placecam.selection.table import SelectionConfig, build_selection, load_selection
from selection_fixtures import frames_table, results_table, two_camera_training

DATA = Path(__file__).parent / "data"
HEADER = "# kapture format: 1.1\n"


def run_cli(args: list, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    return exc.value.code, capsys.readouterr().err


def one_error_line(code: int, err: str) -> str:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def raises(fn, *args, **kwargs) -> str:
    with pytest.raises(InputError) as exc:
        fn(*args, **kwargs)
    return str(exc.value)


# --------------------------------------------------------------------------------------------
# kapture datasets, written as text


SENSORS = ["FL, FL, camera, PINHOLE, 640, 480, 500, 500, 320, 240",
           "SR, SR, camera, SIMPLE_RADIAL, 320, 240, 250, 160, 120, 0.01",
           "gnss, gnss prior, gnss, local_enu"]
RIGS = ["rig, FL, 1, 0, 0, 0, 0.1, 0, 0",
        "rig, SR, 0.7071067811865476, 0, 0, -0.7071067811865476, 0, -0.5, 0"]
TRAJ = [f"{100 + i}, rig, 1, 0, 0, 0, {-float(i)}, 0, 0" for i in range(3)]
RECORDS = [f"{100 + i}, {c}, {c}/{i:06d}.jpg" for i in range(3) for c in ("FL", "SR")]
GNSS = [f"{100 + i}, gnss, {i + 0.5}, 1.0, 0.0, {100 + i}, 0.0" for i in range(3)]


def write_kapture(root: Path, sensors=SENSORS, rigs=RIGS, trajectories=TRAJ, records=RECORDS,
                  gnss=GNSS) -> Path:
    """A kapture dataset of text files (lines after a 2-line header: line 3 is the first)."""
    d = root / "sensors"
    d.mkdir(parents=True, exist_ok=True)
    for name, rows in (("sensors.txt", sensors), ("rigs.txt", rigs),
                       ("trajectories.txt", trajectories), ("records_camera.txt", records),
                       ("records_gnss.txt", gnss)):
        if rows is not None:
            (d / name).write_text(HEADER + "# columns\n" + "".join(r + "\n" for r in rows))
    return root


def test_a_valid_text_dataset_reads(tmp_path):
    tr = read_traverse(write_kapture(tmp_path))
    assert tr.camera_names == ["FL", "SR"] and len(tr.frames) == 3
    np.testing.assert_allclose(tr.frame_positions()[2], [2.0, 0.0, 0.0])
    np.testing.assert_allclose(tr.frames[1].gnss, [1.5, 1.0, 0.0])


def test_a_duplicate_trajectory_timestamp_is_an_error_not_the_later_line(tmp_path):
    root = write_kapture(tmp_path, trajectories=TRAJ + ["101, rig, 1, 0, 0, 0, 5, 0, 0"])
    assert raises(read_traverse, root) == (
        f"{root}/sensors/trajectories.txt: line 6: duplicate pose for timestamp 101 and device "
        "'rig' (first on line 4)")


def test_a_duplicate_camera_record_is_an_error(tmp_path):
    root = write_kapture(tmp_path, records=RECORDS + ["100, FL, FL/other.jpg"])
    assert raises(read_traverse, root) == (
        f"{root}/sensors/records_camera.txt: line 9: duplicate record for timestamp 100 and "
        "camera 'FL' (first on line 3)")


def test_an_unknown_camera_record_is_an_error_naming_the_known_cameras(tmp_path):
    root = write_kapture(tmp_path, records=RECORDS + ["100, XX, XX/0.jpg"])
    assert raises(read_traverse, root) == (
        f"{root}/sensors/records_camera.txt: line 9: unknown camera 'XX': not in sensors.txt "
        "(cameras of sensors.txt: FL, SR)")


def test_a_record_of_a_sensor_that_is_no_camera_is_an_error(tmp_path):
    root = write_kapture(tmp_path, records=RECORDS + ["100, gnss, g.jpg"])
    assert raises(read_traverse, root) == (
        f"{root}/sensors/records_camera.txt: line 9: unknown camera 'gnss': a sensor of another "
        "type (cameras of sensors.txt: FL, SR)")


BAD_POSES = {
    "trajectory NaN quaternion": ("trajectories.txt", 1, "101, rig, nan, 0, 0, 0, -1, 0, 0",
                                  "the pose of device 'rig' at timestamp 101: quaternion "
                                  "(nan, 0, 0, 0) is not finite"),
    "trajectory zero quaternion": ("trajectories.txt", 1, "101, rig, 0, 0, 0, 0, -1, 0, 0",
                                   "the pose of device 'rig' at timestamp 101: quaternion "
                                   "(0, 0, 0, 0) is zero"),
    "trajectory inf translation": ("trajectories.txt", 1, "101, rig, 1, 0, 0, 0, inf, 0, 0",
                                   "the pose of device 'rig' at timestamp 101: translation "
                                   "(inf, 0, 0) is not finite"),
    "trajectory NaN translation": ("trajectories.txt", 1, "101, rig, 1, 0, 0, 0, 1, nan, 0",
                                   "the pose of device 'rig' at timestamp 101: translation "
                                   "(1, nan, 0) is not finite"),
    "trajectory empty rotation": ("trajectories.txt", 1, "101, rig, , , , , 1, 0, 0",
                                  "qw '' is not a number"),
    "rig NaN quaternion": ("rigs.txt", 0, "rig, FL, nan, nan, 0, 0, 0.1, 0, 0",
                           "the pose of sensor 'FL' in rig 'rig': quaternion (nan, nan, 0, 0) "
                           "is not finite"),
    "rig zero quaternion": ("rigs.txt", 0, "rig, FL, 0, 0.0, 0, 0, 0.1, 0, 0",
                            "the pose of sensor 'FL' in rig 'rig': quaternion (0, 0.0, 0, 0) "
                            "is zero"),
    "rig inf translation": ("rigs.txt", 0, "rig, FL, 1, 0, 0, 0, 0.1, -inf, 0",
                            "the pose of sensor 'FL' in rig 'rig': translation (0.1, -inf, 0) "
                            "is not finite"),
    "rig not a number": ("rigs.txt", 0, "rig, FL, 1, 0, 0, 0, 0.1, abc, 0",
                         "ty 'abc' is not a number"),
}


@pytest.mark.parametrize("case", list(BAD_POSES))
def test_a_non_finite_or_zero_pose_is_an_error_naming_the_file_and_the_line(case, tmp_path):
    name, i, line, want = BAD_POSES[case]
    rows = {"rigs.txt": list(RIGS), "trajectories.txt": list(TRAJ)}
    rows[name][i] = line
    root = write_kapture(tmp_path, rigs=rows["rigs.txt"], trajectories=rows["trajectories.txt"])
    assert raises(read_traverse, root) == f"{root}/sensors/{name}: line {3 + i}: {want}"


def test_a_rig_naming_an_unlisted_camera_still_reads_with_only_the_listed_cameras(tmp_path, caplog):
    root = write_kapture(tmp_path, rigs=RIGS + ["rig, RR, 1, 0, 0, 0, 0, 0, 0"])
    with caplog.at_level(logging.INFO, logger="placecam.data.kapture_io"):
        tr = read_traverse(root)
    assert sorted(tr.cam_from_rig) == ["FL", "SR"]
    assert set(tr.frames[0].cam_from_world) == {"FL", "SR"}
    assert [r.getMessage() for r in caplog.records] == [
        f"{root}/sensors/rigs.txt: rig 'rig' names sensors that sensors.txt does not list (RR); "
        "their entries are not used"]


def test_a_recorded_camera_missing_from_the_rig_is_an_error_naming_rigs_txt(tmp_path):
    root = write_kapture(tmp_path, rigs=RIGS[:1])
    assert raises(read_traverse, root) == (
        f"{root}/sensors/rigs.txt: camera 'SR': recorded in records_camera.txt but not in rig "
        "'rig', so its images have no ground-truth pose: add it to the rig or leave the camera "
        "out")


def test_a_camera_without_a_pose_in_a_per_camera_dataset_is_an_error(tmp_path):
    traj = [f"{100 + i}, {c}, 1, 0, 0, 0, {-float(i)}, 0, 0" for i in range(3) for c in ("FL", "SR")]
    root = write_kapture(tmp_path, rigs=None, trajectories=[t for t in traj if t != traj[3]])
    assert raises(read_traverse, root) == (
        f"{root}/sensors/trajectories.txt: timestamp 101: camera 'SR' has an image "
        "(records_camera.txt) but no pose, while other cameras have one: its image has no ground "
        "truth")


def test_a_trajectory_of_an_unknown_device_is_an_error_not_dropped(tmp_path):
    root = write_kapture(tmp_path, rigs=None)
    assert raises(read_traverse, root) == (
        f"{root}/sensors/trajectories.txt: line 3: unknown device 'rig': neither a sensor of "
        "sensors.txt nor a rig of rigs.txt (known: FL, SR, gnss)")


MALFORMED = {
    "too few fields": ("trajectories.txt", 0, "100, rig, 1, 0, 0, 0, 0, 0",
                       "expected 9 fields (timestamp, device_id, qw, qx, qy, qz, tx, ty, tz), "
                       "got 8"),
    "fractional timestamp": ("records_camera.txt", 0, "100.5, FL, FL/000000.jpg",
                             "timestamp '100.5' is not an integer"),
    "empty image path": ("records_camera.txt", 0, "100, FL, ",
                         "empty image path for timestamp 100 and camera 'FL'"),
    "camera parameter": ("sensors.txt", 0, "FL, FL, camera, PINHOLE, 640, 480, f, 500, 320, 240",
                         "camera 'FL' parameter 'f' is not a number"),
    "camera size": ("sensors.txt", 0, "FL, FL, camera, PINHOLE, 640.5, 480, 5, 5, 3, 2",
                    "camera 'FL': width and height must be positive integers, got 640.5, 480"),
    "camera model": ("sensors.txt", 0, "FL, FL, camera, FISHEYE_X, 640, 480, 5, 5, 3, 2",
                     "camera FL: unsupported camera model 'FISHEYE_X' (supported: SIMPLE_PINHOLE, "
                     "PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, OPENCV_FISHEYE, FULL_OPENCV, FOV, "
                     "SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE, THIN_PRISM_FISHEYE)"),
    "parameter count": ("sensors.txt", 0, "FL, FL, camera, PINHOLE, 640, 480, 5, 5, 3",
                        "camera FL: model PINHOLE takes 4 parameters, got 3 (supported: "
                        "SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, OPENCV_FISHEYE, "
                        "FULL_OPENCV, FOV, SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE, "
                        "THIN_PRISM_FISHEYE)"),
    "model kapture lacks": ("sensors.txt", 0, "FL, FL, camera, EUCM, 640, 480, 5, 5, 3, 2, 0.5, 1",
                            "camera 'FL': kapture cannot store COLMAP's camera model EUCM "
                            "(supported: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, "
                            "OPENCV_FISHEYE, FULL_OPENCV, FOV, SIMPLE_RADIAL_FISHEYE, "
                            "RADIAL_FISHEYE, THIN_PRISM_FISHEYE)"),
    "duplicate sensor": ("sensors.txt", 1, "FL, FL, camera, PINHOLE, 64, 48, 5, 5, 3, 2",
                         "duplicate sensor id 'FL' (first on line 3)"),
    "gnss unknown sensor": ("records_gnss.txt", 0, "100, gps, 0.5, 1.0, 0.0, 100, 0.0",
                            "unknown GNSS sensor 'gps' (GNSS sensors of sensors.txt: gnss)"),
    "gnss duplicate": ("records_gnss.txt", 1, "100, gnss, 0.5, 1.0, 0.0, 100, 0.0",
                       "duplicate record for timestamp 100 and sensor 'gnss' (first on line 3)"),
    "gnss infinite": ("records_gnss.txt", 0, "100, gnss, inf, 1.0, 0.0, 100, 0.0",
                      "position (inf, 1.0, 0.0) is infinite (write nan for no fix)"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_kapture_content_is_an_error_naming_the_file(case, tmp_path):
    name, i, line, want = MALFORMED[case]
    rows = {"sensors.txt": list(SENSORS), "trajectories.txt": list(TRAJ),
            "records_camera.txt": list(RECORDS), "records_gnss.txt": list(GNSS)}
    rows[name][i] = line
    root = write_kapture(tmp_path, sensors=rows["sensors.txt"], trajectories=rows["trajectories.txt"],
                         records=rows["records_camera.txt"], gnss=rows["records_gnss.txt"])
    assert raises(read_traverse, root) == f"{root}/sensors/{name}: line {3 + i}: {want}"


def test_a_nan_gnss_position_is_no_fix(tmp_path):
    gnss = list(GNSS)
    gnss[1] = "101, gnss, nan, nan, nan, 101, 0.0"
    tr = read_traverse(write_kapture(tmp_path, gnss=gnss))
    assert tr.frames[1].gnss is None and tr.frames[0].gnss is not None


def test_the_cli_answers_a_duplicate_trajectory_with_one_line_and_exit_2(tmp_path, capsys):
    root = write_kapture(tmp_path / "k", trajectories=TRAJ + ["100, rig, 1, 0, 0, 0, 5, 0, 0"])
    code, err = run_cli(["select", "--results", DATA / "training_results.csv", "--frames", root,
                         "--out", tmp_path / "o"], capsys)
    assert one_error_line(code, err) == (
        f"error: {root}/sensors/trajectories.txt: line 6: duplicate pose for timestamp 100 and "
        "device 'rig' (first on line 3)")


# --------------------------------------------------------------------------------------------
# results tables


def results_csv(tmp_path: Path, edit=None, name: str = "res.csv") -> Path:
    df = results_table({"A": np.array([0.1, 0.2, np.inf]), "B": np.array([0.3, 0.4, 0.5])})
    if edit is not None:
        edit(df)
    path = tmp_path / name
    df.to_csv(path, index=False)
    return path


BAD_RESULTS = {
    "negative t_err": (lambda df: df.__setitem__("t_err_m", df["t_err_m"].where(df.index != 1, -0.2)),
                       "row 1: t_err_m is negative (-0.2) for timestamp 1, camera A: an error is a "
                       "distance or an angle"),
    "negative r_err": (lambda df: df.__setitem__("r_err_deg", df["r_err_deg"].where(df.index != 4, -1.0)),
                       "row 4: r_err_deg is negative (-1.0) for timestamp 1, camera B: an error is "
                       "a distance or an angle"),
    "NaN error of a success": (lambda df: df.__setitem__("t_err_m", df["t_err_m"].where(df.index != 0)),
                               "row 0: t_err_m is NaN for a successful localization (timestamp 0, "
                               "camera A): ground truth is required here"),
    "text error": (lambda df: df.__setitem__("t_err_m", df["t_err_m"].astype(object).where(
                   df.index != 3, "big")),
                   "row 3: t_err_m must be a number, got 'big'"),
    "rotation over 180": (lambda df: df.__setitem__("r_err_deg", df["r_err_deg"].where(df.index != 3, 190.0)),
                          "row 3: r_err_deg is 190.0 for timestamp 0, camera B: a rotation error is "
                          "at most 180 degrees"),
    "fractional timestamp": (lambda df: df.__setitem__("timestamp", df["timestamp"].where(
                             df.index != 2, 2.5)), "row 2: timestamp must be an integer, got 2.5"),
    "missing timestamp": (lambda df: df.__setitem__("timestamp", df["timestamp"].where(df.index != 2)),
                          "row 2: timestamp must be an integer, got nan"),
    "negative inliers": (lambda df: df.__setitem__("num_inliers", df["num_inliers"].where(
                         df.index != 5, -3)), "row 5: num_inliers must be a finite number >= 0, "
                                              "got -3.0"),
    "empty camera": (lambda df: df.__setitem__("camera", df["camera"].where(df.index != 1)),
                     "row 1: camera is empty"),
}


@pytest.mark.parametrize("case", list(BAD_RESULTS))
def test_a_bad_results_value_is_an_error_naming_the_file_and_the_row(case, tmp_path):
    edit, want = BAD_RESULTS[case]
    path = results_csv(tmp_path, edit)
    assert raises(read_results, path) == f"{path}: {want}"


def test_multi_camera_rows_are_known_to_a_camera_check_but_an_unknown_camera_is_not(tmp_path):
    """GPnP variant and subset rows (localize.gpnp_variants / gpnp_subsets) pass the check
    against the selection's cameras; a camera outside them is still an error naming it."""
    def add(df, cam):
        extra = df[df["camera"] == "A"].assign(camera=cam)
        return pd.concat([df, extra], ignore_index=True)

    path = results_csv(tmp_path)
    df = pd.read_csv(path)
    for cam in ("gpnp", "gpnp_alone", "gpnp_weighted", "gpnp-A-B"):
        df = add(df, cam)
    df.to_csv(path, index=False)
    got = read_results(path, cameras=["A", "B"])
    assert sorted(set(got["camera"])) == ["A", "B", "gpnp", "gpnp-A-B", "gpnp_alone",
                                          "gpnp_weighted"]
    add(df, "C").to_csv(path, index=False)
    assert "unknown cameras ['C']" in raises(read_results, path, cameras=["A", "B"])


def test_an_empty_results_table_is_an_error_not_zero_recall(tmp_path):
    path = tmp_path / "res.csv"
    path.write_text("traverse,timestamp,camera,success,t_err_m,r_err_deg\n")
    assert raises(read_results, path) == f"{path}: the results table has no rows"


def test_an_infinite_error_of_a_success_is_kept_as_never_recalled(tmp_path):
    path = results_csv(tmp_path, lambda df: df.__setitem__("success", True))
    df = read_results(path)
    assert bool(df["success"].iloc[2]) and np.isinf(df["t_err_m"].iloc[2])


def test_the_cli_answers_a_negative_error_with_one_line_and_exit_2(tmp_path, capsys):
    res = pd.read_csv(DATA / "training_results.csv")
    res.loc[7, "t_err_m"] = -0.5
    path = tmp_path / "train.csv"
    res.to_csv(path, index=False)
    r = res.iloc[7]
    code, err = run_cli(["select", "--results", path, "--frames", DATA / "training_frames.csv",
                         "--out", tmp_path / "o"], capsys)
    assert one_error_line(code, err) == (
        f"error: {path}: row 7: t_err_m is negative (-0.5) for timestamp {r['timestamp']}, camera "
        f"{r['camera']}: an error is a distance or an angle")


# --------------------------------------------------------------------------------------------
# frames tables


def frames_csv(tmp_path: Path, edit) -> Path:
    df = frames_table(5).astype({"x": object, "prior_y": object})
    edit(df)
    path = tmp_path / "frames.csv"
    df.to_csv(path, index=False)
    return path


BAD_FRAMES = {
    "duplicate timestamp": (lambda df: df.__setitem__("timestamp", [0, 1, 2, 1, 4]),
                            "row 3: duplicate timestamp 1 (first in row 1)"),
    "infinite position": (lambda df: df.__setitem__("x", [0.0, 1.0, np.inf, 3.0, 4.0]),
                          "row 2: x is inf: a position is a finite number, or NaN where it is "
                          "unknown"),
    "infinite prior": (lambda df: df.__setitem__("prior_y", [0.0, -np.inf, 0.0, 0.0, 0.0]),
                       "row 1: prior_y is -inf: a position is a finite number, or NaN where it is "
                       "unknown"),
    "partial position": (lambda df: df.__setitem__("x", [0.0, 1.0, 2.0, np.nan, 4.0]),
                         "row 3: the position is partly missing (x, y, z = nan, 0.0, 0.0): give "
                         "all three or none"),
    "text position": (lambda df: df.__setitem__("x", [0.0, "east", 2.0, 3.0, 4.0]),
                      "row 1: x must be a number, got 'east'"),
    "missing timestamp": (lambda df: df.__setitem__("timestamp", [0, 1, np.nan, 3, 4]),
                          "row 2: timestamp must be an integer, got nan"),
}


@pytest.mark.parametrize("case", list(BAD_FRAMES))
def test_a_bad_frames_value_is_an_error_naming_the_file_and_the_row(case, tmp_path):
    edit, want = BAD_FRAMES[case]
    path = frames_csv(tmp_path, edit)
    assert raises(read_frames, path) == f"{path}: {want}"


def test_an_empty_frames_table_is_an_error(tmp_path):
    path = tmp_path / "frames.csv"
    path.write_text("timestamp,x,y,z\n")
    assert raises(read_frames, path) == f"{path}: the frames table has no rows"


def test_a_frames_table_with_two_of_three_coordinates_is_an_error(tmp_path):
    path = tmp_path / "frames.csv"
    frames_table(3).drop(columns="prior_z").to_csv(path, index=False)
    assert raises(read_frames, path) == (
        f"{path}: missing column 'prior_z': give prior_x, prior_y, prior_z all three or none")


def test_frames_without_ground_truth_or_prior_still_read(tmp_path):
    def edit(df):
        df["x"] = [0.0, np.nan, 2.0, 3.0, 4.0]
        df.loc[1, ["y", "z"]] = np.nan
        df.loc[3, ["prior_x", "prior_y", "prior_z"]] = np.nan
    df = read_frames(frames_csv(tmp_path, edit))
    assert df[["x", "y", "z"]].iloc[1].isna().all() and df["prior_x"].isna().sum() == 1


def test_the_cli_answers_duplicate_frames_with_one_line_and_exit_2(tmp_path, capsys):
    fr = pd.read_csv(DATA / "training_frames.csv")
    fr.loc[5, "timestamp"] = fr.loc[4, "timestamp"]
    path = tmp_path / "frames.csv"
    fr.to_csv(path, index=False)
    code, err = run_cli(["select", "--results", DATA / "training_results.csv", "--frames", path,
                         "--out", tmp_path / "o"], capsys)
    assert one_error_line(code, err) == (
        f"error: {path}: row 5: duplicate timestamp {fr.loc[4, 'timestamp']} (first in row 4)")


# --------------------------------------------------------------------------------------------
# selection files


@pytest.fixture(scope="module")
def selection_json(tmp_path_factory) -> dict:
    res, fr = two_camera_training()
    out = tmp_path_factory.mktemp("sel")
    build_selection(res, fr, conf=SelectionConfig()).save(out)
    return json.loads((out / "selection.json").read_text())


def _set(d: dict, where: str, value):
    """Set ``places[i].key`` / ``key`` of a selection dict (``value`` may be a function of the
    old value)."""
    *head, last = re.split(r"\.", where)
    obj = d
    for h in head:
        m = re.fullmatch(r"(\w+)\[(\d+)\]", h)
        obj = obj[m.group(1)][int(m.group(2))] if m else obj[h]
    m = re.fullmatch(r"(\w+)\[(\d+)\]", last)
    if m:
        obj, last = obj[m.group(1)], int(m.group(2))
    obj[last] = value(obj[last]) if callable(value) else value


BAD_SELECTIONS = {
    "no places": ("places", [], "the selection has no places"),
    "places a string": ("places", "everywhere", "'places' must be a list, got a string 'everywhere'"),
    "place a string": ("places[2]", "x", "places[2]: a place is an object, got a string 'x'"),
    "chosen camera not in cameras": ("places[3].chosen_camera", "C",
                                     "places[3]: chosen_camera 'C' is not one of the selection's "
                                     "cameras (A, B)"),
    "cost keys": ("places[1].cost", {"A": 0.1}, "places[1]: cost names cameras ['A'], the "
                                                "selection's cameras are ['A', 'B']"),
    "n_samples keys": ("places[0].n_samples", {"A": 3, "B": 4, "C": 1},
                       "places[0]: n_samples names cameras ['A', 'B', 'C'], the selection's "
                       "cameras are ['A', 'B']"),
    "n_samples text": ("places[0].n_samples", {"A": "3", "B": 4},
                       "places[0]: n_samples of camera 'A' must be an integer >= 0, got a string "
                       "'3'"),
    "text centre": ("places[4].centre_xyz", [1.0, "north", 0.0],
                    "places[4]: centre_xyz must be a list of 3 finite numbers, got a list "
                    "[1.0, 'north', 0.0]"),
    "centre a string": ("places[4].centre_xyz", "1,2,3",
                        "places[4]: centre_xyz must be a list of 3 finite numbers, got a string "
                        "'1,2,3'"),
    "cameras a string": ("cameras", "A,B", "'cameras' must be a non-empty list of camera names, "
                                           "got a string 'A,B'"),
    "duplicate place id": ("places[1].place_id", 0, "places[1]: duplicate place_id 0 (also "
                                                    "places[0])"),
    "unknown static camera": ("slices[0].static_camera", "Z", "slices[0]: static_camera 'Z' is "
                                                              "not one of the selection's cameras "
                                                              "(A, B)"),
    "route not numbers": ("route_xyz", [[0, 0, 0], "x"], "route_xyz[1]: must be [x, y, z] (3 "
                                                        "finite numbers), got a string 'x'"),
    "route_s short": ("route_s", [0.0, 1.0], "route_s must be a list of 201 finite numbers (one "
                                             "per route_xyz point), got a list [0.0, 1.0]"),
    "route_s falls": ("route_s[5]", 0.5, "route_s[5]: route_s must not decrease: 0.5 after 4.0"),
    "config typo": ("config", {"places": {"lenght_m": 3}, "cost": {}},
                    "config: invalid config: PlaceConfig.__init__() got an unexpected keyword "
                    "argument 'lenght_m'"),
    "global static unknown": ("global_static_camera", "Q", "global_static_camera 'Q' is not one "
                                                          "of the selection's cameras (A, B)"),
}


@pytest.mark.parametrize("case", list(BAD_SELECTIONS))
def test_a_malformed_selection_is_an_error_naming_the_file_and_the_entry(case, selection_json,
                                                                         tmp_path):
    where, value, want = BAD_SELECTIONS[case]
    d = json.loads(json.dumps(selection_json))
    _set(d, where, value)
    path = tmp_path / "selection.json"
    path.write_text(json.dumps(d))
    assert raises(load_selection, path) == f"{path}: {want}"


def test_a_selection_that_is_not_json_text_is_an_error(tmp_path):
    path = tmp_path / "selection.json"
    path.write_bytes(b"\xff\xfe\x00binary")
    assert raises(load_selection, path) == (
        f"{path}: not valid JSON: 'utf-8' codec can't decode byte 0xff in position 0: invalid "
        "start byte")
    path.write_text("[1, 2]")
    assert raises(load_selection, path) == f"{path}: a selection is a JSON object, got a list [1, 2]"


def test_a_minimal_selection_checks_its_places_too(tmp_path):
    path = tmp_path / "selection.json"
    places = [{"place_id": i, "centre_xyz": [10.0 * i, 0, 0], "chosen_camera": "A"} for i in range(3)]
    path.write_text(json.dumps({"cameras": ["A", "B"], "places": places}))
    assert load_selection(path).cameras == ["A", "B"]
    places[1]["chosen_camera"] = "C"
    path.write_text(json.dumps({"cameras": ["A", "B"], "places": places}))
    assert raises(load_selection, path) == (
        f"{path}: places[1]: chosen_camera 'C' is not one of the selection's cameras (A, B)")
    places[1] = {"place_id": "1", "centre_xyz": [0, 0, 0], "chosen_camera": "A"}
    path.write_text(json.dumps({"places": places}))
    assert raises(load_selection, path) == (
        f"{path}: places[1]: place_id must be an integer, got a string '1'")


def test_the_cli_answers_a_malformed_selection_with_one_line_and_exit_2(selection_json, tmp_path,
                                                                       capsys):
    d = json.loads(json.dumps(selection_json))
    d["places"][3]["chosen_camera"] = "C"
    path = tmp_path / "selection.json"
    path.write_text(json.dumps(d))
    res = results_csv(tmp_path)
    code, err = run_cli(["evaluate", "--results", res, "--frames", DATA / "query_frames.csv",
                         "--selection", path, "--out", tmp_path / "e"], capsys)
    assert one_error_line(code, err) == (
        f"error: {path}: places[3]: chosen_camera 'C' is not one of the selection's cameras "
        "(A, B)")


# --------------------------------------------------------------------------------------------
# logs files


BAD_LOGS = {
    "overlapping": ("A,u,0,300\nB,h,250,599\n", "row 1: overlaps row 0: s_start_m 250.0 is before "
                                                "its s_end_m (300.0)"),
    "unsorted": ("B,h,300,599\nA,u,0,300\n", "row 1: rows are not in route order: s_start_m 0.0 is "
                                             "before row 0's (300.0)"),
    "NaN bound": ("A,u,0,nan\n", "row 0: s_end_m must be a finite number, got nan"),
    "empty bound": ("A,u,0,300\nB,h,,599\n", "row 1: s_start_m must be a finite number, got nan"),
    "negative start": ("A,u,-5,300\n", "row 0: s_start_m is negative (-5.0): distances along the "
                                       "route start at 0"),
    "text bound": ("A,u,0,far\n", "row 0: s_end_m must be a number, got 'far'"),
    "end before start": ("A,u,300,0\n", "row 0: s_end_m must be greater than s_start_m"),
    "no rows": ("", "the logs table has no rows"),
}


@pytest.mark.parametrize("case", list(BAD_LOGS))
def test_a_bad_logs_row_is_an_error_naming_the_file_and_the_row(case, tmp_path):
    rows, want = BAD_LOGS[case]
    path = tmp_path / "logs.csv"
    path.write_text("log,env,s_start_m,s_end_m\n" + rows)
    assert raises(read_logs, path) == f"{path}: {want}"


def test_adjacent_logs_read(tmp_path):
    assert list(read_logs(DATA / "logs.csv")["log"]) == ["A", "B"]


def test_the_cli_answers_overlapping_logs_with_one_line_and_exit_2(tmp_path, capsys):
    path = tmp_path / "logs.csv"
    path.write_text("log,env,s_start_m,s_end_m\nA,u,0,300\nB,h,250,599\n")
    code, err = run_cli(["select", "--results", DATA / "training_results.csv", "--frames",
                         DATA / "training_frames.csv", "--logs", path, "--out", tmp_path / "o"],
                        capsys)
    assert one_error_line(code, err) == (
        f"error: {path}: row 1: overlaps row 0: s_start_m 250.0 is before its s_end_m (300.0)")


# --------------------------------------------------------------------------------------------
# evaluation: the query on the selection's route


@pytest.fixture(scope="module")
def trained():
    res, fr = two_camera_training()
    return build_selection(res, fr, conf=SelectionConfig(), source="train.csv")


def query(n: int = 201, lateral: float = 0.0, x0: float = 0.0):
    fr = frames_table(n, ts0=5000, lateral=lateral)
    fr["x"] += x0
    fr["prior_x"] += x0
    res = results_table({"A": np.full(n, 0.1), "B": np.full(n, 0.2)}, ts0=5000)
    return res, fr


def test_a_query_on_another_route_is_an_error_not_an_empty_summary(trained):
    res, fr = query(lateral=500.0)
    assert raises(evaluate, res, fr, trained, source="q.csv") == (
        "q.csv: no query frame lies on the selection's route (201 frames, nearest 500.0 m away; "
        "max_offroute_m = 30)")


def test_a_query_partly_on_the_route_warns_with_the_share(trained, caplog):
    res, fr = query(x0=150.0)  # x = 150..350 m on a 200 m route
    with caplog.at_level(logging.WARNING, logger="placecam.evaluate"):
        ev = evaluate(res, fr, trained, source="q.csv")
    assert [r.getMessage() for r in caplog.records] == [
        "q.csv: 81 of 201 query frames (40.3 %) lie on the selection's route; the others are "
        "left out of the tables"]  # x = 150..230 m: to 30 m (max_offroute_m) past the end
    assert int(ev.per_frame.drop_duplicates("timestamp")["on_route"].sum()) == 81


def test_logs_beyond_the_route_are_an_error_naming_logs_csv():
    res, fr = two_camera_training()
    logs = pd.DataFrame({"log": ["A", "B"], "env": ["", ""], "s_start_m": [0.0, 200.0],
                         "s_end_m": [200.0, 900.0]})
    sel = build_selection(res, fr, conf=SelectionConfig(), logs=logs)
    qres, qfr = query()
    assert raises(evaluate, qres, qfr, sel) == (
        "logs.csv: log 'B': slice 1 (200.0..900.0 m) lies beyond the end of the selection's route "
        "(200.0 m): the logs must measure s_start_m, s_end_m along the training route")


def test_the_cli_answers_a_query_off_the_route_with_exit_2_and_writes_nothing(tmp_path, capsys):
    main(["select", "--results", str(DATA / "training_results.csv"), "--frames",
          str(DATA / "training_frames.csv"), "--out", str(tmp_path / "sel")])
    fr = pd.read_csv(DATA / "query_frames.csv")
    fr[["x", "prior_x"]] += 5000.0
    path = tmp_path / "far.csv"
    fr.to_csv(path, index=False)
    res = DATA / "query_results.csv"
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--results", str(res), "--frames", str(path), "--selection",
              str(tmp_path / "sel"), "--out", str(tmp_path / "e")])
    line = one_error_line(exc.value.code, capsys.readouterr().err)
    assert re.fullmatch(rf"error: {re.escape(str(path))}: no query frame lies on the selection's "
                        r"route \(600 frames, nearest \d+\.\d m away; max_offroute_m = 30\)", line)
    assert not (tmp_path / "e" / "summary.csv").exists()


def test_every_error_is_a_placecam_error():
    assert issubclass(InputError, PlacecamError)
