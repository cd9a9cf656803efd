"""Localization end to end on the hand-made kapture fixtures."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pandas as pd
import pytest

from kapture_fixtures import case, count_localized_frames
from placecam import localize
from placecam.data.kapture_io import read_traverse
from placecam.data.results import GPNP, OPTIONAL_COLUMNS, RESULT_COLUMNS, validate_results
from placecam.errors import InputError, StageError
from placecam.utils.geometry import pose_errors


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return case(tmp_path_factory, "rig")


@pytest.fixture(scope="module")
def percam(tmp_path_factory):
    return case(tmp_path_factory, "percam")


def _run(c, out, **kw):
    qf = kw.pop("query_features", c["query_h5"])
    if "frame" in kw:
        kw["error_frame"] = kw.pop("frame")
    localize.localize_traverse(maps_dir=c["maps"], mapping_dir=c["mapping"],
                               query_dir=kw.pop("query", c["query"]), query_features=qf,
                               mapping_features=c["map_h5"], out=out, progress=False, **kw)
    return out


@pytest.fixture(scope="module")
def rig_results(rig, tmp_path_factory):
    out = tmp_path_factory.mktemp("res") / "query.parquet"
    return pd.read_parquet(_run(rig, out)), out


def test_rig_query_localizes_every_camera_to_centimetres(rig_results):
    df, _ = rig_results
    assert list(df.columns) == RESULT_COLUMNS + OPTIONAL_COLUMNS
    assert set(df["prior"]) == {"gnss"}
    validate_results(df)
    ok = df[df["success"]]
    for cam in ["FL", "FR", "SL", "SR", GPNP]:
        g = ok[ok["camera"] == cam]
        assert len(g) >= 3, cam
        assert g["t_err_m"].median() < 0.05, cam
        assert g["r_err_deg"].median() < 0.5, cam
        assert (g["num_inliers"] >= 12).all() and (g["inlier_ratio"] > 0.5).all()
        assert (g["num_matches_3d"] >= g["num_inliers"]).all()
        assert (g["runtime_s"] > 0).all()
    assert (df.loc[df["camera"] != GPNP, "frame"] == "rig").all()
    # gpnp: one rig pose per timestamp, within 5 cm
    gp = df[df["camera"] == GPNP]
    assert len(gp) == 5 and gp["success"].all() and (gp["t_err_m"] < 0.05).all()


def test_missing_truncated_and_absent_images_fail_with_their_reason(rig, rig_results):
    df, _ = rig_results
    by = {(r.timestamp, r.camera): r for r in df.itertuples()}
    absent = by[(1002, "FR")]
    assert not absent.success and "not found" in absent.error
    assert math.isinf(absent.t_err_m) and math.isnan(absent.qw)
    trunc = by[(1003, "SL")]
    assert not trunc.success and "truncated" in trunc.error
    assert (1001, "SR") not in by  # camera absent from that frame: no row
    assert len(df) == 5 * 5 - 1
    # those frames still have a gpnp estimate from the other cameras
    assert by[(1002, GPNP)].success and by[(1003, GPNP)].success


def test_stored_pose_is_the_camera_pose_and_rig_errors_use_the_calibration(rig, rig_results):
    df, _ = rig_results
    q = read_traverse(rig["query"])
    fr = q.frame_by_timestamp()
    for r in df[df["success"] & (df["camera"] != GPNP)].itertuples():
        f = fr[r.timestamp]
        qe, te = np.array([r.qw, r.qx, r.qy, r.qz]), np.array([r.tx, r.ty, r.tz])
        from placecam.utils.geometry import Pose

        est = Pose(qe, te)
        rig_est = q.cam_from_rig[r.camera].inverse() * est
        t, a = pose_errors(rig_est.qvec, rig_est.tvec, f.rig_from_world.qvec,
                           f.rig_from_world.tvec)
        assert t[0] == pytest.approx(r.t_err_m, abs=1e-9)
        assert a[0] == pytest.approx(r.r_err_deg, abs=1e-6)


def test_two_runs_and_two_workers_give_identical_results(rig, rig_results, tmp_path):
    df, _ = rig_results
    df2 = pd.read_parquet(_run(rig, tmp_path / "b.parquet", workers=2))
    cols = [c for c in df.columns if c != "runtime_s"]
    pd.testing.assert_frame_equal(df[cols], df2[cols])


def test_a_killed_run_resumes_without_recomputing_finished_frames(rig, rig_results, tmp_path,
                                                                  monkeypatch):
    df, _ = rig_results
    out = tmp_path / "r.parquet"
    count_localized_frames(monkeypatch, die_after=2)
    with pytest.raises(KeyboardInterrupt):
        _run(rig, out)
    assert not out.exists() and out.with_name(out.name + ".partial.jsonl").exists()
    calls = count_localized_frames(monkeypatch)
    df2 = pd.read_parquet(_run(rig, out))
    assert len(calls) == 3 and calls == [1002, 1003, 1004]
    cols = [c for c in df.columns if c != "runtime_s"]
    pd.testing.assert_frame_equal(df[cols], df2[cols])
    assert not out.with_name(out.name + ".partial.jsonl").exists()


def _kapture_errors(result_dir, gt_dir, names):
    """Per image (t_err, r_err) exactly as kapture-localization's kapture_evaluate.py computes
    them (its ``evaluate``; kapture's own pose distance when kapture-localization is absent)."""
    import kapture
    from kapture.io.csv import kapture_from_dir

    k_res = kapture_from_dir(str(result_dir))
    k_gt = kapture_from_dir(str(gt_dir))
    try:
        from kapture_localization.evaluation import evaluate

        return {n: (t, r) for n, t, r in evaluate(k_res, k_gt, set(names))}
    except ImportError:
        from kapture.algo.pose_operations import world_pose_transform_distance

        def poses(k):
            traj = kapture.rigs_remove(k.trajectories, k.rigs) if k.rigs else k.trajectories
            return {n: traj[(ts, s)] for ts, s, n in kapture.flatten(k.records_camera)
                    if n in names and (ts, s) in traj}

        p, g = poses(k_res), poses(k_gt)
        return {n: world_pose_transform_distance(p[n], g[n]) if n in p else (math.nan, math.nan)
                for n in names}


def test_kapture_trajectories_score_identically_in_camera_frame(rig, tmp_path):
    out = tmp_path / "cam.parquet"
    df = pd.read_parquet(_run(rig, out, frame="camera", gpnp=False))
    assert (df["frame"] == "camera").all()
    q = read_traverse(rig["query"])
    fr = q.frame_by_timestamp()
    bins = [(0.25, 2.0), (0.5, 5.0), (5.0, 10.0)]
    for cam, g in df.groupby("camera"):
        names = {fr[t].images[cam]: (t, cam) for t in g["timestamp"]}
        kerr = _kapture_errors(out.parent / "cam_kapture" / cam, rig["query"], set(names))
        row = g.set_index("timestamp")
        for n, (t, _) in names.items():
            te, re = kerr[n]
            if not row.loc[t, "success"]:
                assert math.isnan(te)
                continue
            assert te == pytest.approx(row.loc[t, "t_err_m"], abs=1e-9)
            assert re == pytest.approx(row.loc[t, "r_err_deg"], abs=1e-5)
        # recall as `placecam evaluate` counts it (inclusive, a failure never recalled)
        from placecam.evaluate import recall_flags

        ours = recall_flags(g["t_err_m"], g["r_err_deg"], bins).sum(0).tolist()
        theirs = [sum(1 for te, re in kerr.values() if te <= tt and re <= rr) for tt, rr in bins]
        assert ours == theirs


def test_gpnp_kapture_trajectories_hold_rig_poses(rig, rig_results):
    _, out = rig_results
    import kapture
    from kapture.io.csv import kapture_from_dir

    k = kapture_from_dir(str(out.parent / "query_kapture" / GPNP))
    assert k.rigs is not None and len(k.trajectories) == 5
    cams = kapture.rigs_remove(k.trajectories, k.rigs)
    assert len(list(kapture.flatten(cams))) == 5 * 4


def test_deploy_mode_localizes_only_the_chosen_camera(rig, tmp_path):
    q = read_traverse(rig["query"])
    xs = [f.gnss[0] for f in q.frames]
    # two places: the first half of the route chooses SL, the second FL
    mid = 0.5 * (xs[0] + xs[-1])
    sel = {"cameras": ["FL", "FR", "SL", "SR"], "places": [
        {"place_id": 0, "s_start_m": 0, "s_end_m": mid, "centre_xyz": [xs[0], 0, 1.5],
         "chosen_camera": "SL"},
        {"place_id": 1, "s_start_m": mid, "s_end_m": 20, "centre_xyz": [xs[-1], 0, 1.5],
         "chosen_camera": "FL"}]}
    p = tmp_path / "selection.json"
    p.write_text(json.dumps(sel))
    df = pd.read_parquet(_run(rig, tmp_path / "d.parquet", selection=p,
                              query_features=None))
    assert GPNP not in set(df["camera"]) and len(df) == 5
    want = ["SL" if abs(x - xs[0]) < abs(x - xs[-1]) else "FL" for x in xs]
    assert df["camera"].tolist() == want
    ok = df[df["success"]]
    assert len(ok) >= 4 and (ok["t_err_m"] < 0.1).all()


def test_per_camera_trajectories_without_rig_measure_camera_poses(percam, tmp_path):
    df = pd.read_parquet(_run(percam, tmp_path / "p.parquet"))
    assert set(df["camera"]) == {"FL", "SL"}  # no rig calibration: no gpnp rows
    assert (df["frame"] == "camera").all()
    assert df["success"].all() and df["t_err_m"].median() < 0.05


def test_without_gnss_the_prior_is_retrieval_and_the_oracle_only_on_request(percam, tmp_path,
                                                                             caplog):
    q2 = tmp_path / "q"
    shutil.copytree(percam["query"], q2)
    (q2 / "sensors" / "records_gnss.txt").unlink()
    lines = [ln for ln in (q2 / "sensors" / "sensors.txt").read_text().splitlines()
             if "gnss" not in ln]
    (q2 / "sensors" / "sensors.txt").write_text("\n".join(lines) + "\n")
    df = pd.read_parquet(_run(percam, tmp_path / "g.parquet", query=q2))
    assert set(df["prior"]) == {"retrieval"} and "oracle prior" not in caplog.text
    assert df["success"].mean() >= 0.75 and df["t_err_m"].median() < 0.05
    df = pd.read_parquet(_run(percam, tmp_path / "o.parquet", query=q2,
                              conf={"prior": "oracle"}))
    assert set(df["prior"]) == {"oracle"} and "oracle prior" in caplog.text
    assert df["success"].all()
    (q2 / "sensors" / "trajectories.txt").unlink()
    with pytest.raises(InputError, match="prior 'oracle' but the query has no poses"):
        _run(percam, tmp_path / "h.parquet", query=q2, conf={"prior": "oracle"})
    with pytest.raises(InputError, match="no GNSS"):
        _run(percam, tmp_path / "i.parquet", query=q2, conf={"prior": "gnss"})


def test_a_camera_without_map_or_with_an_empty_map_is_a_clear_error(rig, tmp_path):
    maps = tmp_path / "maps"
    shutil.copytree(rig["maps"], maps)
    st = json.loads((maps / "stats.json").read_text())
    del st["maps"]["SR"]
    (maps / "stats.json").write_text(json.dumps(st))
    c = {**rig, "maps": maps}
    with pytest.raises(InputError, match="no map for camera SR"):
        _run(c, tmp_path / "a.parquet")
    import h5py

    with h5py.File(maps / "FL" / "index.h5", "a") as f:
        del f["points3D"]
        f.create_dataset("points3D", data=np.zeros((0, 3)))
    with pytest.raises(StageError, match="map of camera FL is empty"):
        _run(c, tmp_path / "b.parquet", cameras=["FL"])


def test_poselib_and_pycolmap_estimators_agree(rig, rig_results, tmp_path):
    df, _ = rig_results
    df2 = pd.read_parquet(_run(rig, tmp_path / "pl.parquet", gpnp=False,
                               conf={"pnp": {"estimator": "poselib"}}))
    a = df[df["camera"] != GPNP].reset_index(drop=True)
    assert (a["success"] == df2["success"]).all()
    ok = a["success"]
    assert np.abs(a.loc[ok, "t_err_m"] - df2.loc[ok, "t_err_m"]).max() < 0.02


def test_joint_map_localizes_each_camera_against_its_own_images(rig, tmp_path):
    from placecam import mapping

    mapping.build_maps(rig["mapping"], rig["map_h5"], tmp_path / "joint", joint=True,
                 cameras=["FL", "SL"])
    c = {**rig, "maps": tmp_path / "joint"}
    df = pd.read_parquet(_run(c, tmp_path / "j.parquet", cameras=["FL", "SL"]))
    single = df[df["camera"] != GPNP]
    assert set(single["camera"]) == {"FL", "SL"}
    ok = single[single["success"]]
    assert len(ok) >= 8 and ok["t_err_m"].median() < 0.05


def test_cli_map_and_localize_print_their_figures(rig, tmp_path):
    from typer.testing import CliRunner

    from placecam.cli import app

    runner = CliRunner()
    maps = tmp_path / "maps"
    r = runner.invoke(app, ["map", "--mapping", str(rig["mapping"]), "--out", str(maps),
                            "--features", str(rig["map_h5"]), "--cameras", "FL,SL"])
    assert r.exit_code == 0, r.output
    assert "FL" in r.output and "reproj_px" in r.output
    r = runner.invoke(app, ["localize", "--maps", str(maps), "--query", str(rig["query"]),
                            "--out", str(tmp_path / "res"), "--cameras", "FL,SL",
                            "--query-features", str(rig["query_h5"]),
                            "--conf", '{"pnp": {"estimator": "poselib"}}'])
    assert r.exit_code == 0, r.output
    df = pd.read_parquet(tmp_path / "res" / "query.parquet")
    assert set(df["camera"]) == {"FL", "SL", GPNP}
    assert "median t_err" in r.output
