"""Cameras with their own timestamps (issue 15, item 6): the images taken within a time
tolerance are one frame, so that PnP per camera, GPnP over the cameras and the per-place
selection compare and combine the cameras of one frame.

The synchronized original is the rig dataset of ``kapture_fixtures.make_dataset`` with its
query frames 100 ms apart; the unsynchronized copy (``foreign_fixtures.unsynchronized``) records
FR, SL and SR 3, 6 and 9 ms after FL, the rig standing still in between. The moving case
renders each camera at the rig's pose at its own capture time, the rig driving at 10 m/s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from foreign_fixtures import unsynchronized
from kapture_fixtures import (
    RIG_OFFSETS,
    RIG_YAWS,
    cam_from_rig_yaw,
    default_cameras,
    make_dataset,
    make_world,
    render,
)
from placecam import api, features, mapping
from placecam.data.dataset import Frame, Traverse
from placecam.data.frames import read_frames
from placecam.data.kapture_io import read_traverse, write_traverse
from placecam.data.time_groups import group_frames, interpolate_pose
from placecam.errors import InputError
from placecam.selection.places import PlaceConfig
from placecam.selection.table import SelectionConfig
from placecam.utils.geometry import Pose, rotation_about_z

OFFSETS = {"FL": 0, "FR": 3000, "SL": 6000, "SR": 9000}  # microseconds after FL
TOL = 10_000
STEP_US = 100_000  # the query's frames, 10 Hz
N_MAP, N_QUERY = 14, 5
# the query's 8 m route: places of 4 m, a new one every 2 m, 2 samples a camera
SMALL_PLACES = SelectionConfig(places=PlaceConfig(length_m=4.0, stride_m=2.0), min_samples=2)


# --------------------------------------------------------------------------------------------
# grouping, on frames in memory


def _rig(x: float, yaw_deg: float = 0.0) -> Pose:
    return Pose.from_Rt(rotation_about_z(np.radians(yaw_deg)), np.array([x, 0.0, 1.5])).inverse()


def _traverse(records: list[tuple[int, str]], rig_at: dict[int, Pose]) -> Traverse:
    cams = default_cameras(64, 48)
    cfr = {c: cam_from_rig_yaw(RIG_YAWS[c], RIG_OFFSETS[c]) for c in cams}
    frames = []
    for t, c in records:
        rig = rig_at.get(t)
        cfw = {c: cfr[c] * rig} if rig is not None else {}
        frames.append(Frame(t, {c: f"{c}/{t}.png"}, cfw, rig, np.array([t / 1e5, 0.0, 0.0])))
    return Traverse("t", Path("t"), cams, frames, cfr, "rig")


def test_images_within_the_tolerance_become_one_frame_at_the_first_timestamp():
    recs = [(t0 + o, c) for t0 in (0, 100_000) for c, o in OFFSETS.items()]
    tr = _traverse(recs, {t: _rig(t / 1e5) for t, _ in recs})
    g = group_frames(tr, TOL)
    assert [f.timestamp for f in g.frames] == [0, 100_000]
    f = g.frames[1]
    assert f.image_timestamps == {"FL": 100_000, "FR": 103_000, "SL": 106_000, "SR": 109_000}
    assert f.images == {c: f"{c}/{t}.png" for c, t in f.image_timestamps.items()}
    # each camera keeps its own ground truth; the rig pose and GNSS are the reference time's
    assert f.cam_from_world["SR"].center == pytest.approx(tr.frames[7].cam_from_world["SR"].center)
    assert f.rig_from_world.center == pytest.approx([1.0, 0.0, 1.5])
    assert f.image_rig_from_world["SL"].center == pytest.approx([1.06, 0.0, 1.5])
    assert f.gnss == pytest.approx([1.0, 0.0, 0.0])
    # 5 ms: SL (6 ms) starts a frame, SR (9 ms) is within 5 ms of it
    assert [f.timestamp for f in group_frames(tr, 5000).frames] == [0, 6000, 100_000, 106_000]


def test_a_camera_already_in_the_group_or_past_the_tolerance_starts_a_new_frame():
    recs = [(0, "FL"), (2000, "FL"), (4000, "FR"), (15_000, "SL")]
    g = group_frames(_traverse(recs, {}), TOL)
    assert [(f.timestamp, sorted(f.images)) for f in g.frames] == [
        (0, ["FL"]), (2000, ["FL", "FR"]), (15_000, ["SL"])]
    assert g.frames[0].image_timestamps == {}  # a frame of one timestamp is unchanged


def test_tolerance_zero_returns_the_traverse_itself_and_a_negative_one_is_an_error():
    tr = _traverse([(0, "FL"), (3000, "FR")], {})
    assert group_frames(tr, 0) is tr
    with pytest.raises(InputError, match="time_tolerance_us.*>= 0"):
        group_frames(tr, -1)


def test_the_rig_pose_between_two_trajectory_poses_is_slerped_and_lerped():
    a, b = _rig(0.0, 0.0), _rig(2.0, 10.0)
    m = interpolate_pose(a, b, 0.25)
    assert m.center == pytest.approx([0.5, 0.0, 1.5])
    assert m.inverse().R == pytest.approx(rotation_about_z(np.radians(2.5)))
    # the rig pose at a camera's time between two rig poses of the trajectory
    recs = [(0, "FL"), (50_000, "FR"), (200_000, "FL")]
    g = group_frames(_traverse(recs, {0: a, 200_000: b}), 60_000)
    f = g.frames[0]
    assert f.image_rig_from_world["FR"].center == pytest.approx([0.5, 0.0, 1.5])
    assert f.image_rig_from_world["FR"].inverse().R == pytest.approx(rotation_about_z(np.radians(2.5)))


# --------------------------------------------------------------------------------------------
# localization, selection and evaluation of an unsynchronized dataset


def _retimed(src: Path, dst: Path, step_us: int) -> Path:
    """``src`` with its frames ``step_us`` apart (same first timestamp), through kapture."""
    import kapture
    from kapture.io.csv import kapture_from_dir, kapture_to_dir

    kd = kapture_from_dir(str(src))
    t0 = min(kd.records_camera.keys())
    new = {t: t0 + (t - t0) * step_us for t in kd.records_camera.keys()}
    rec, traj, gnss = kapture.RecordsCamera(), kapture.Trajectories(), kapture.RecordsGnss()
    for t, c, name in kapture.flatten(kd.records_camera):
        rec[new[t], c] = name
    for t, d, p in kapture.flatten(kd.trajectories):
        traj[new[t], d] = p
    for t, d, r in kapture.flatten(kd.records_gnss):
        gnss[new[t], d] = r
    kd.records_camera, kd.trajectories, kd.records_gnss = rec, traj, gnss
    kapture_to_dir(str(dst), kd)
    (dst / "sensors" / "records_data").symlink_to((src / "sensors" / "records_data").resolve())
    return dst


def _without_rig_trajectory(src: Path, dst: Path) -> Path:
    """``src`` with per-camera trajectories (rigs.txt kept): no trajectory of the vehicle."""
    import kapture
    from kapture.io.csv import kapture_from_dir, kapture_to_dir

    kd = kapture_from_dir(str(src))
    kapture.rigs_remove_inplace(kd.trajectories, kd.rigs)
    kapture_to_dir(str(dst), kd)
    (dst / "sensors" / "records_data").symlink_to((src / "sensors" / "records_data").resolve())
    return dst


def _localize(w: dict, query: Path, out: str, tol: int, h5: Path | None = None) -> pd.DataFrame:
    return api.localize(maps_dir=w["maps"], query=query, out=w["root"] / f"{out}.parquet",
                        mapping=w["mapping"], mapping_features=w["map_h5"],
                        query_features=h5 or w["query_h5"], conf={"time_tolerance_us": tol},
                        write_kapture=False, progress=False).table


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("time_groups")
    m, q = make_dataset(root / "orig", n_map=N_MAP, n_query=N_QUERY, cameras=default_cameras())
    synced = _retimed(q, root / "synced", STEP_US)
    unsync = unsynchronized(synced, root / "unsync", OFFSETS)
    w = {"root": root, "mapping": m, "synced": synced, "unsync": unsync,
         "no_traj": _without_rig_trajectory(unsync, root / "no_traj"),
         "map_h5": features.extract_traverse(m, root / "mapping.h5", progress=False),
         # the same images under the same names: one features file serves every layout
         "query_h5": features.extract_traverse(synced, root / "query.h5", progress=False),
         "maps": root / "maps"}
    mapping.build_maps(m, w["map_h5"], w["maps"])
    w["res_synced"] = _localize(w, synced, "synced", 0)
    w["res_unsync"] = _localize(w, unsync, "unsync", TOL)
    return w


def _cams(df: pd.DataFrame) -> pd.DataFrame:
    return df[df["camera"] != "gpnp"].set_index(["timestamp", "camera"]).sort_index()


def test_every_camera_of_unsynchronized_frames_localizes_as_the_synchronized_original(world):
    a, b = _cams(world["res_synced"]), _cams(world["res_unsync"])
    assert len(a) == len(b) == 4 * N_QUERY and (a.index == b.index).all()
    assert a["success"].all() and (a["success"] == b["success"]).all()
    assert a["t_err_m"].median() < 0.05
    np.testing.assert_allclose(b["t_err_m"], a["t_err_m"], atol=1e-6)
    np.testing.assert_allclose(b["r_err_deg"], a["r_err_deg"], atol=1e-6)
    assert (b["num_inliers"] == a["num_inliers"]).all()
    # rows at the frame's reference timestamp (FL's), each with its own capture time
    off = b.reset_index()
    assert (off["image_timestamp"] - off["timestamp"]).tolist() == [OFFSETS[c] for c in off["camera"]]
    assert (a.reset_index()["image_timestamp"] == a.reset_index()["timestamp"]).all()


def test_gpnp_moves_the_cameras_with_the_rig_trajectory_and_says_so(world):
    a = world["res_synced"].query("camera == 'gpnp'").set_index("timestamp")
    b = world["res_unsync"].query("camera == 'gpnp'").set_index("timestamp")
    assert len(b) == N_QUERY and b["success"].all()
    assert set(a["sync"]) == {"exact"} and set(b["sync"]) == {"interpolated"}
    assert world["res_unsync"].query("camera != 'gpnp'")["sync"].isna().all()
    assert (b["num_matches_3d"] == a["num_matches_3d"]).all()
    np.testing.assert_allclose(b["t_err_m"], a["t_err_m"], atol=1e-4)
    assert b["t_err_m"].max() < 0.05


def test_without_a_trajectory_of_the_vehicle_gpnp_uses_the_cameras_at_the_frame_time(world):
    res = _localize(world, world["no_traj"], "no_traj", TOL)
    cams, ref = _cams(res), _cams(world["res_synced"])
    np.testing.assert_allclose(cams["t_err_m"], ref["t_err_m"], atol=1e-6)
    g = res.query("camera == 'gpnp'").set_index("timestamp")
    assert set(g["sync"]) == {"exact_only"} and g["success"].all()
    fl = cams.xs("FL", level="camera")
    assert (g["num_matches_3d"] == fl["num_matches_3d"]).all()  # FL alone: at the frame's time
    assert g["t_err_m"].max() < 0.02
    # the four cameras moved to the frame's time do better than FL alone
    both = world["res_unsync"].query("camera == 'gpnp'")["t_err_m"].median()
    assert both < 0.5 * g["t_err_m"].median()


def test_selection_and_evaluation_compare_the_cameras_of_each_unsynchronized_frame(world):
    r = world["root"]
    assert len(read_frames(world["unsync"])) == 4 * N_QUERY  # one camera per timestamp
    fr = read_frames(world["unsync"], TOL)
    pd.testing.assert_frame_equal(fr, read_frames(world["synced"]))
    out = {}
    for name, tol in (("synced", 0), ("unsync", TOL)):
        sel = api.select(results=r / f"{name}.parquet", frames=world[name], out=r / f"sel_{name}",
                         conf=SMALL_PLACES, time_tolerance_us=tol)
        ev = api.evaluate(results=r / f"{name}.parquet", frames=world[name],
                          selection=sel.paths["json"], out=r / f"eval_{name}",
                          time_tolerance_us=tol)
        out[name] = (sel.selection, ev.evaluation.summary)
    (sa, ea), (sb, eb) = out["synced"], out["unsync"]
    assert list(sb.chosen) == list(sa.chosen)
    pd.testing.assert_frame_equal(eb, ea)
    assert eb.loc["gpnp", ("All", ".25m/2deg")] == pytest.approx(100.0)
    assert eb.loc["oracle_frame", ("All", ".25m/2deg")] == pytest.approx(100.0)
    # frames read without the tolerance: FR's, SL's and SR's timestamps have no rows
    ev0 = api.evaluate(results=r / "unsync.parquet", frames=world["unsync"],
                       selection=r / "sel_unsync" / "selection.json", out=r / "eval_unsync0")
    assert ev0.evaluation.summary.loc["oracle_frame", ("All", ".25m/2deg")] == pytest.approx(25.0)


def test_the_command_line_passes_the_tolerance_to_localize_select_and_evaluate(world, capsys):
    from placecam.cli import main

    r, q = world["root"], world["unsync"]
    loc = ["localize", "--maps-dir", world["maps"], "--query", q, "--query-features",
           world["query_h5"], "--out", r / "cli.parquet", "--time-tolerance-us"]
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in [*loc, "-3"]])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip() == (
        "error: --time-tolerance-us: must be a finite integer >= 0, got -3")
    main([str(a) for a in [*loc, TOL]])
    cli = pd.read_parquet(r / "cli.parquet")
    pd.testing.assert_frame_equal(cli.drop(columns="runtime_s"),
                                  pd.read_parquet(r / "unsync.parquet").drop(columns="runtime_s"))
    main(["select", "--results", str(r / "cli.parquet"), "--frames", str(q), "--out",
          str(r / "cli_sel"), "--place-length", "4", "--place-stride", "2", "--min-samples", "2",
          "--time-tolerance-us", str(TOL)])
    main(["evaluate", "--results", str(r / "cli.parquet"), "--frames", str(q), "--selection",
          str(r / "cli_sel"), "--out", str(r / "cli_eval"), "--time-tolerance-us", str(TOL)])
    s = pd.read_csv(r / "cli_eval" / "summary.csv").query("threshold == '.25m/2deg'")
    assert (s["recall_percent"] == 100.0).all() and len(s) >= 10


# --------------------------------------------------------------------------------------------
# a moving vehicle: the rig drives on between the cameras' captures

SPEED = 10.0  # m/s along x
YAW_RATE = 5.0  # deg/s
MOVE_OFFSETS = {"FL": 0, "FR": 25_000, "SL": 50_000, "SR": 75_000}  # 0.25 m per step
MOVE_STEP = 200_000  # 2 m between frames


def _moving_rig(t_us: int, t0: int, x0: float) -> Pose:
    dt = (t_us - t0) / 1e6
    yaw = np.radians(YAW_RATE * dt)
    return Pose.from_Rt(rotation_about_z(yaw), np.array([x0 + SPEED * dt, 0.4, 1.5])).inverse()


def _moving_datasets(root: Path) -> tuple[Path, Path]:
    """The moving rig as recorded (FL's times carry the rig trajectory, the other cameras
    their own poses at their own times) and as a dataset that ignores the motion (every
    image at FL's time, the rig there)."""
    cams = default_cameras()
    cfr = {c: cam_from_rig_yaw(RIG_YAWS[c], RIG_OFFSETS[c]) for c in cams}
    world = make_world(length_m=N_MAP * 1.0, seed=0)  # the world of make_dataset
    rng = np.random.default_rng(7)
    t0, x0 = 5_000_000, 2.5
    rec, flat = [], []
    for i in range(N_QUERY):
        tr = t0 + i * MOVE_STEP
        gnss = _moving_rig(tr, t0, x0).center + np.array([*rng.normal(0, 1.0, 2), 0.0])
        images = {c: f"{c}/{i:04d}.png" for c in cams}
        for c in cams:
            t = tr + MOVE_OFFSETS[c]
            pose = cfr[c] * _moving_rig(t, t0, x0)
            path = root / "moving" / "sensors" / "records_data" / images[c]
            path.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(render(world, cams[c], pose)).save(path)
            rig = _moving_rig(t, t0, x0) if c == "FL" else None
            rec.append(Frame(t, {c: images[c]}, {c: pose}, rig, gnss if c == "FL" else None))
        flat.append(Frame(tr, images, {}, _moving_rig(tr, t0, x0), gnss))
    for name, frames in (("moving", rec), ("ignored", flat)):
        write_traverse(Traverse(name, root / name, cams, frames, cfr, "rig"), root / name)
    (root / "ignored" / "sensors" / "records_data").symlink_to(
        (root / "moving" / "sensors" / "records_data").resolve())
    return root / "moving", root / "ignored"


def test_gpnp_with_the_vehicle_motion_compensated_beats_ignoring_it(world):
    moving, ignored = _moving_datasets(world["root"] / "move")
    h5 = features.extract_traverse(moving, world["root"] / "moving.h5", progress=False)
    res = _localize(world, moving, "moving", 100_000, h5)
    ign = _localize(world, ignored, "ignored", 0, h5)
    assert len(read_traverse(moving).frames) == 4 * N_QUERY
    g = res.query("camera == 'gpnp'").set_index("timestamp")
    gi = ign.query("camera == 'gpnp'").set_index("timestamp")
    assert (g.index == gi.index).all() and set(gi["sync"]) == {"exact"}
    # FR, SL and SR of the last frame come after the trajectory's last pose: left out
    assert g["sync"].tolist() == ["interpolated"] * (N_QUERY - 1) + ["exact_only"]
    inter = g["sync"] == "interpolated"
    comp, ignoring = g.loc[inter, "t_err_m"], gi.loc[inter, "t_err_m"]
    assert comp.max() < 0.005 and g.loc[inter, "r_err_deg"].max() < 0.05
    assert ignoring.min() > 0.5 and gi.loc[inter, "r_err_deg"].min() > 1.0
    # every camera measured against the rig at its own capture time
    cams = res[res["camera"] != "gpnp"]
    assert cams["success"].all() and cams["t_err_m"].median() < 0.05
