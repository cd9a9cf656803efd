"""Property tests of placecam's readers on random valid and broken input.

Each example is built valid, then (maybe) broken in one known way. A valid input must read
and equal what a reference reader makes of it (kapture's own ``kapture.io.csv`` for kapture
files, pandas for tables); a broken one must end as a :class:`PlacecamError` naming the file
that holds the defect, never a traceback and never a result.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from placecam.data.frames import FRAME_COLUMNS, read_frames
from placecam.data.kapture_io import read_traverse
from placecam.data.results import read_results
from placecam.errors import PlacecamError
from placecam.utils.geometry import quat_to_matrix

# PLACECAM_PROPERTY_EXAMPLES=1000 for a longer search than the default run's 50 per test.
SETTINGS = settings(max_examples=int(os.environ.get("PLACECAM_PROPERTY_EXAMPLES", "50")),
                    deadline=None, suppress_health_check=[HealthCheck.too_slow])
CAMS = ["FL", "FR", "SL"]
HEADER = "# kapture format: 1.1\n"
NAN, INF = float("nan"), float("inf")


def fmt(v: float) -> str:
    return repr(float(v))  # nan, inf, -inf, 1e-05: what kapture's float() reads back


# --------------------------------------------------------------------------------------------
# kapture

unit = st.floats(-1.0, 1.0, allow_nan=False)
coord = st.floats(-1e3, 1e3, allow_nan=False)
quaternion = st.tuples(st.one_of(st.floats(0.1, 1.0), st.floats(-1.0, -0.1)), unit, unit,
                       unit).map(list)  # |q| >= 0.1
translation = st.lists(coord, min_size=3, max_size=3)
BAD_POSES = [  # (qw, qx, qy, qz, tx, ty, tz) a reader must refuse
    (NAN, 0, 0, 0, 0, 0, 0), (0, 0, 0, 0, 1, 2, 3), (1, 0, NAN, 0, 0, 0, 0),
    (1, 0, 0, 0, INF, 0, 0), (1, 0, 0, 0, 0, NAN, 0), (0.5, 0.5, 0.5, 0.5, 0, 0, -INF),
]
DEFECTS = {  # defect -> the file whose error it is (None: the dataset still reads)
    None: None, "rig_unknown_camera": None,
    "duplicate_pose": "trajectories.txt", "bad_trajectory_pose": "trajectories.txt",
    "unknown_device": "trajectories.txt", "camera_without_pose": "trajectories.txt",
    "duplicate_record": "records_camera.txt", "unknown_camera": "records_camera.txt",
    "bad_rig_pose": "rigs.txt", "camera_not_in_rig": "rigs.txt",
}


def pose_text(draw) -> str:
    return ", ".join(fmt(v) for v in draw(quaternion) + draw(translation))


RIG_DEFECTS = ("bad_rig_pose", "rig_unknown_camera", "camera_not_in_rig")
TWO_CAMERAS = ("camera_without_pose", "camera_not_in_rig")


@st.composite
def kapture_case(draw):
    """Text lines of a random kapture dataset and the defect put into it (or None). The first
    frame has ground truth and (for a defect that needs it) two cameras, so that every defect
    applies."""
    defect = draw(st.sampled_from(list(DEFECTS)))
    rig = (True if defect in RIG_DEFECTS else False if defect == "camera_without_pose"
           else draw(st.booleans()))
    least = 2 if defect in TWO_CAMERAS else 1
    cams = draw(st.lists(st.sampled_from(CAMS), min_size=least, max_size=3, unique=True))
    stamps = draw(st.lists(st.integers(-5, 10**6), min_size=1, max_size=5, unique=True))
    sensors = [f"{c}, {c}, camera, PINHOLE, 64, 48, 50, 50, 32, 24" for c in cams]
    rigs = {c: f"rig, {c}, {pose_text(draw)}" for c in cams} if rig else None
    records, traj = {}, {}
    for k, t in enumerate(stamps):
        seen = draw(st.lists(st.sampled_from(cams), min_size=least if k == 0 else 1,
                             max_size=len(cams), unique=True))
        for c in seen:
            records[t, c] = f"{t}, {c}, {c}/{t}.png"
        if k == 0 or draw(st.booleans()):  # this frame has ground truth
            for dev in (["rig"] if rig else seen):
                traj[t, dev] = f"{t}, {dev}, {pose_text(draw)}"
    defect = _break(draw, defect, cams, rigs, records, traj)
    files = {"sensors.txt": sensors, "records_camera.txt": list(records.values()),
             "trajectories.txt": list(traj.values()) or None,
             "rigs.txt": list(rigs.values()) if rigs is not None else None}
    files = {k: draw(st.permutations(v)) if v else v for k, v in files.items()}
    spaces = draw(st.booleans())  # kapture strips fields: so must placecam
    return files, defect, spaces


def _break(draw, defect, cams, rigs, records, traj):
    """Put ``defect`` into the dataset's lines (in place); None where it does not apply."""
    rig_frames = [t for (t, dev) in traj if dev == "rig"]
    if defect == "duplicate_pose" and traj:
        key = draw(st.sampled_from(sorted(traj)))
        traj[key, "again"] = f"{key[0]}, {key[1]}, {pose_text(draw)}"
    elif defect == "bad_trajectory_pose" and traj:
        key = draw(st.sampled_from(sorted(traj)))
        traj[key] = f"{key[0]}, {key[1]}, " + ", ".join(fmt(v) for v in draw(st.sampled_from(BAD_POSES)))
    elif defect == "unknown_device":
        traj[0, "ZZ"] = f"0, ZZ, {pose_text(draw)}"
    elif defect == "camera_without_pose" and rigs is None:
        multi = [k for k in traj if any(k2[0] == k[0] and k2 != k for k2 in traj)]
        if not multi:
            return None
        del traj[draw(st.sampled_from(sorted(multi)))]
    elif defect == "duplicate_record":
        key = draw(st.sampled_from(sorted(records)))
        records[key, "again"] = f"{key[0]}, {key[1]}, other.png"
    elif defect == "unknown_camera":
        t = draw(st.sampled_from(sorted(records)))[0]
        records[t, "XX"] = f"{t}, XX, XX/{t}.png"
    elif defect == "bad_rig_pose" and rigs is not None:
        c = draw(st.sampled_from(sorted(rigs)))
        rigs[c] = f"rig, {c}, " + ", ".join(fmt(v) for v in draw(st.sampled_from(BAD_POSES)))
    elif defect == "rig_unknown_camera" and rigs is not None:
        rigs["RR"] = f"rig, RR, {pose_text(draw)}"
    elif defect == "camera_not_in_rig" and rigs is not None:
        used = sorted({c for (t, c) in records if t in rig_frames})
        if not used or len(rigs) < 2:  # an empty rig: the trajectories' 'rig' is unknown
            return None
        del rigs[draw(st.sampled_from(used))]
    elif defect is not None:
        return None
    return defect


def write_case(root: Path, files: dict, spaces: bool) -> None:
    (root / "sensors").mkdir(parents=True)
    for name, lines in files.items():
        if lines is None:
            continue
        if spaces:
            lines = ["  " + ln.replace(", ", " ,  ") + "  " for ln in lines] + ["", "# a comment"]
        (root / "sensors" / name).write_text(HEADER + "".join(ln + "\n" for ln in lines))


def _matrix(q, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.asarray(q, float) / np.linalg.norm(q))
    T[:3, 3] = np.asarray(t, float).ravel()
    return T


def assert_equals_kapture(tr, root: Path) -> None:
    """The traverse is what kapture's own reader makes of the dataset."""
    import kapture
    from kapture.io.csv import kapture_from_dir

    kd = kapture_from_dir(str(root))
    cams = {s for s, v in kd.sensors.items() if v.sensor_type == "camera"}
    assert tr.camera_names == sorted(cams)
    assert [f.timestamp for f in tr.frames] == sorted(kd.records_camera.keys())
    rigs = kd.rigs["rig"] if kd.rigs else {}
    assert sorted(tr.cam_from_rig) == sorted(c for c in rigs if c in cams)
    for f in tr.frames:
        assert f.images == dict(kd.records_camera[f.timestamp])
        poses = (kd.trajectories or {}).get(f.timestamp, {})
        want = {}
        for dev, p in poses.items():
            if dev == "rig":
                want.update({c: kapture.PoseTransform.compose([rigs[c], p]) for c in f.images})
        want.update({c: p for c, p in poses.items() if c in cams})
        assert sorted(f.cam_from_world) == sorted(want)
        for c, p in want.items():
            np.testing.assert_allclose(f.cam_from_world[c].matrix, _matrix(p.r_raw, p.t_raw),
                                       atol=1e-9)
        if "rig" in poses:
            np.testing.assert_allclose(f.rig_from_world.matrix,
                                       _matrix(poses["rig"].r_raw, poses["rig"].t_raw), atol=1e-9)
        else:
            assert f.rig_from_world is None


@SETTINGS
@given(kapture_case())
def test_a_kapture_dataset_reads_as_kapture_reads_it_or_fails_naming_the_file(case):
    files, defect, spaces = case
    event(f"defect: {defect}")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "k"
        write_case(root, files, spaces)
        expected = DEFECTS[defect]
        try:
            tr = read_traverse(root)
        except PlacecamError as exc:
            assert expected is not None, f"{defect}: {exc}"
            assert exc.path == str(root / "sensors" / expected), str(exc)
            assert str(exc).startswith(f"{root}/sensors/{expected}: "), str(exc)
            return
        assert expected is None, f"{defect} was not detected"
        assert_equals_kapture(tr, root)


# --------------------------------------------------------------------------------------------
# results tables

VALID_RESULTS = {
    "timestamp": st.integers(-3, 10**6), "success": st.booleans(),
    "num_inliers": st.one_of(st.integers(0, 500), st.just(NAN)),
    "t_err_m": st.one_of(st.floats(0, 100), st.just(INF)),
    "r_err_deg": st.one_of(st.floats(0, 180), st.just(INF)),
}
BAD_RESULTS = {  # column -> values the schema refuses (NaN: only for a success's errors)
    "timestamp": [2.5, NAN], "num_inliers": [-1, -7],
    "t_err_m": [-0.1, -50.0, NAN], "r_err_deg": [-1e-3, 180.5, 1e4, NAN],
}


@st.composite
def results_case(draw):
    """A valid results table of unique (timestamp, camera) rows, maybe broken in one place
    (a bad value, a duplicate row, or no rows at all)."""
    n = draw(st.integers(1, 8))
    keys = draw(st.lists(st.tuples(VALID_RESULTS["timestamp"],
                                   st.sampled_from(["FL", "SR", "gpnp"])),
                         min_size=n, max_size=n, unique=True))
    df = pd.DataFrame({"traverse": "q", "timestamp": [k[0] for k in keys],
                       "camera": [k[1] for k in keys]})
    for c in ("success", "num_inliers", "t_err_m", "r_err_deg"):
        df[c] = [draw(VALID_RESULTS[c]) for _ in range(n)]
    how = draw(st.sampled_from(["none", "none", "value", "value", "duplicate", "empty"]))
    if how == "value":
        c = draw(st.sampled_from(sorted(BAD_RESULTS)))
        i = draw(st.integers(0, n - 1))
        df[c] = df[c].astype(float)
        df.loc[i, c] = draw(st.sampled_from(BAD_RESULTS[c]))
    elif how == "duplicate":
        df = pd.concat([df, df.iloc[[draw(st.integers(0, n - 1))]]], ignore_index=True)
    elif how == "empty":
        df = df.iloc[:0]
    return df


def results_valid(df: pd.DataFrame) -> bool:
    """The schema, stated independently of placecam's reader."""
    if len(df) == 0:
        return False
    ts = df["timestamp"]
    if ts.isna().any() or (ts != np.round(ts)).any():
        return False
    if df.duplicated(["timestamp", "camera"]).any():
        return False
    t, r, ok = df["t_err_m"], df["r_err_deg"], df["success"]
    if (t < 0).any() or (r < 0).any() or (np.isfinite(r) & (r > 180)).any():
        return False
    if (ok & (t.isna() | r.isna())).any() or (df["num_inliers"] < 0).any():
        return False
    return True


@SETTINGS
@given(results_case(), st.sampled_from(["csv", "parquet"]))
def test_a_results_table_reads_as_pandas_reads_it_or_fails_naming_the_file(df, ext):
    event(f"valid: {results_valid(df)}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"res.{ext}"
        if ext == "csv":
            df.to_csv(path, index=False)
            ref = pd.read_csv(path, comment="#")
        else:
            df.to_parquet(path, index=False)
            ref = pd.read_parquet(path)
        try:
            got = read_results(path)
        except PlacecamError as exc:
            assert not results_valid(df), f"a valid table was refused: {exc}"
            assert exc.path == str(path) and str(exc).startswith(f"{path}: "), str(exc)
            return
        assert results_valid(df), "an invalid table was read"
        assert list(got["timestamp"]) == [int(v) for v in ref["timestamp"]]
        assert list(got["camera"]) == list(ref["camera"])
        assert list(got["success"]) == list(ref["success"])
        for c in ("t_err_m", "r_err_deg"):
            want = np.where(ref["success"], ref[c].to_numpy(float), np.inf)
            np.testing.assert_array_equal(got[c].to_numpy(), want)
        np.testing.assert_array_equal(got["num_inliers"].to_numpy(),
                                      ref["num_inliers"].to_numpy(float))


# --------------------------------------------------------------------------------------------
# frames tables

@st.composite
def frames_case(draw):
    """A valid frames table (unique timestamps; each position and prior finite or all NaN),
    maybe broken in one place (a duplicate timestamp, an infinite or a partly missing value,
    no rows)."""
    n = draw(st.integers(1, 6))
    df = pd.DataFrame({"timestamp": draw(st.lists(st.integers(-5, 10**6), min_size=n,
                                                  max_size=n, unique=True))})
    for group in (["x", "y", "z"], ["prior_x", "prior_y", "prior_z"]):
        for c in group:
            df[c] = [draw(coord) for _ in range(n)]
        unknown = draw(st.lists(st.booleans(), min_size=n, max_size=n))
        df.loc[unknown, group] = np.nan
    how = draw(st.sampled_from(["none", "none", "duplicate", "inf", "partial", "empty"]))
    i = draw(st.integers(0, n - 1))
    c = draw(st.sampled_from(list(df.columns[1:])))
    if how == "duplicate" and n > 1:
        df.loc[i, "timestamp"] = df["timestamp"].iloc[(i + 1) % n]
    elif how == "inf":
        df.loc[i, c] = draw(st.sampled_from([INF, -INF]))
    elif how == "partial":
        df.loc[i, c] = np.nan
    elif how == "empty":
        df = df.iloc[:0]
    return df


def frames_valid(df: pd.DataFrame) -> bool:
    if len(df) == 0 or df["timestamp"].duplicated().any():
        return False
    if np.isinf(df[FRAME_COLUMNS[1:]].to_numpy(float)).any():
        return False
    # a position is all three or none; a prior is x, y or none (its height may be missing)
    for group in (["x", "y", "z"], ["prior_x", "prior_y"]):
        nan = np.isnan(df[group].to_numpy(float))
        if (nan.any(axis=1) & ~nan.all(axis=1)).any():
            return False
    return True


@SETTINGS
@given(frames_case())
def test_a_frames_table_reads_as_pandas_reads_it_or_fails_naming_the_file(df):
    event(f"valid: {frames_valid(df)}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frames.csv"
        df.to_csv(path, index=False)
        try:
            got = read_frames(path)
        except PlacecamError as exc:
            assert not frames_valid(df), f"a valid table was refused: {exc}"
            assert exc.path == str(path) and str(exc).startswith(f"{path}: "), str(exc)
            return
        assert frames_valid(df), "an invalid table was read"
        ref = pd.read_csv(path).sort_values("timestamp").reset_index(drop=True)
        assert list(got["timestamp"]) == list(ref["timestamp"])
        np.testing.assert_array_equal(got.drop(columns="timestamp").to_numpy(),
                                      ref[list(got.columns[1:])].to_numpy(float))
