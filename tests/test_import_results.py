"""Results of other localizers (hloc, kapture-localization) into the selection engine.

The query is a two-camera rig (FL, SL) driven 118 m along the synthetic street of
kapture_fixtures, written through kapture's API; no image is rendered (only poses are
imported). Every estimate is the ground-truth pose perturbed by a known amount: the rig
centre moved by d metres and the rig turned by theta degrees, so its errors on the rig pose
are exactly (d, theta). FL is good (d <= 0.11 m, 0.5 deg) on the first half of the route and
bad (2 m, 5 deg) on the second; SL the reverse. The estimates are written in hloc's poses
format (with a logs pickle shaped as ``hloc.localize_sfm`` writes it) and in
kapture-localization's layout, imported, and selected and evaluated.
"""

from __future__ import annotations

import pickle

import kapture
import numpy as np
import pandas as pd
import pycolmap
import pytest
from kapture.io.csv import kapture_to_dir
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from kapture_fixtures import RIG_OFFSETS, RIG_YAWS, cam_from_rig_yaw, default_cameras
from placecam.api import evaluate, select
from placecam.data.dataset import Frame, Traverse
from placecam.data.kapture_io import kapture_rig, kapture_sensors, write_traverse
from placecam.data.kapture_results import write_kapture_results
from placecam.errors import InputError
from placecam.evaluate import failures_markdown, prior_text, served_priors, summary_markdown
from placecam.importers.results import (
    hloc_log_stats,
    import_hloc_results,
    import_kapture_results,
)
from placecam.selection.cost import CostConfig
from placecam.selection.table import SelectionConfig
from placecam.utils.geometry import Pose, rotation_about_z, to_rigid3d

CAMS = ("FL", "SL")
N = 60  # frames, 2 m apart
HALF = N // 2
MISSING = {(3, "FL"), (40, "SL")}  # query images hloc gives no pose for
RIG_ERR = (0.3, 1.0)  # the rig (gpnp) estimate's (d, theta)
EXACT = SelectionConfig(cost=CostConfig(method="exact"))


def make_traverse(root, ts0: int, lateral: float, cams=CAMS, rig: bool = True) -> Traverse:
    """A straight drive along the street (x = 0..118 m), yaw jitter +-1 deg, GNSS +-0.5 m."""
    rng = np.random.default_rng(ts0)
    cameras = {c: v for c, v in default_cameras(64, 48).items() if c in cams}
    cfr = {c: cam_from_rig_yaw(RIG_YAWS[c], RIG_OFFSETS[c]) for c in cams}
    frames = []
    for i in range(N):
        world_from_rig = Pose.from_Rt(rotation_about_z(np.radians(rng.uniform(-1, 1))),
                                      np.array([2.0 * i, lateral, 1.5]))
        rfw = world_from_rig.inverse()
        ts = ts0 + i
        gnss = world_from_rig.tvec + np.array([*rng.normal(0, 0.5, 2), 0.0])
        frames.append(Frame(ts, {c: f"{c}/{ts:06d}.png" for c in cams},
                            {c: cfr[c] * rfw for c in cams}, rfw if rig else None, gnss))
    tr = Traverse(root.name, root, cameras, frames, cfr if rig else {}, "rig" if rig else None)
    write_traverse(tr, root)
    return tr


def perturbation(i: int, cam: str) -> tuple[float, float]:
    """The known (d metres, theta degrees) of the estimate of camera ``cam`` in frame i."""
    good = (i < HALF) == (cam == "FL")
    return (0.05 + 0.001 * i, 0.5) if good else (2.0 + 0.001 * i, 5.0)


def perturbed(rig_from_world: Pose, d: float, theta: float, k: int) -> Pose:
    """The rig pose with its centre moved by d along a unit direction and turned by theta
    about an axis of the rig (both vary with k): its errors are exactly (d, theta)."""
    u = np.array([np.cos(k), np.sin(k), 0.3])
    u /= np.linalg.norm(u)
    axis = np.array([0.2, np.sin(0.7 * k), 1.0])
    R_d = Rotation.from_rotvec(np.radians(theta) * axis / np.linalg.norm(axis)).as_matrix()
    wfr = rig_from_world.inverse()
    return Pose.from_Rt(wfr.R @ R_d, wfr.tvec + d * u).inverse()


def estimates(tr: Traverse, rig_error=None) -> tuple[dict, dict]:
    """Camera estimates (name -> cam_from_world) of every image, and rig estimates
    (timestamp -> rig_from_world) when ``rig_error`` is given."""
    cams, rigs = {}, {}
    for i, fr in enumerate(tr.frames):
        rfw = fr.rig_from_world
        for k, c in enumerate(sorted(fr.images)):
            if rfw is None:  # no rig: perturb the camera pose itself
                cams[fr.images[c]] = perturbed(fr.cam_from_world[c], *perturbation(i, c), i + k)
            else:
                cams[fr.images[c]] = tr.cam_from_rig[c] * perturbed(rfw, *perturbation(i, c), i + k)
        if rig_error is not None:
            rigs[fr.timestamp] = perturbed(rfw, *rig_error, i)
    return cams, rigs


def write_hloc_poses(path, poses: dict, skip=(), basename: bool = False):
    """hloc's poses file, as ``hloc.utils.io.write_poses`` writes it."""
    with open(path, "w") as f:
        for name, p in poses.items():
            if name in skip:
                continue
            r = to_rigid3d(p)
            q = " ".join(map(str, r.rotation.quat[[3, 0, 1, 2]]))
            t = " ".join(map(str, r.translation))
            f.write(f"{name.split('/')[-1] if basename else name} {q} {t}\n")
    return path


def n_inliers(i: int, cam: str) -> int:
    return 200 if perturbation(i, cam)[0] < 1 else 40


def write_hloc_logs(path, tr: Traverse, poses: dict, pnp_failed=(), skip=()):
    """A logs pickle shaped as ``hloc.localize_sfm.main`` writes it (pycolmap >= 3.12); the
    ``skip`` images have no entry (hloc skips a query without retrieved images)."""
    cam = pycolmap.Camera(model="PINHOLE", width=64, height=48, params=[51.2, 51.2, 32, 24])
    loc = {}
    for i, fr in enumerate(tr.frames):
        for c, name in fr.images.items():
            if name in skip:
                continue
            n3d, nin = 300, n_inliers(i, c)
            mask = np.zeros(n3d, bool)
            mask[:nin] = True
            ret = None if name in pnp_failed else {
                "cam_from_world": to_rigid3d(poses[name]), "num_inliers": nin,
                "inlier_mask": mask, "camera": cam}
            loc[name] = {"db": [1, 2, 3], "PnP_ret": ret,
                         "keypoints_query": np.zeros((n3d, 2)), "points3D_ids": list(range(n3d)),
                         "points3D_xyz": None, "num_matches": n3d + 17,
                         "keypoint_index_to_db": (list(range(n3d)), []),
                         "covisibility_clustering": False}
    with open(path, "wb") as f:
        pickle.dump({"features": "feats.h5", "matches": "matches.h5", "retrieval": "pairs.txt",
                     "loc": loc}, f)
    return path


def write_kapture_localization(root, tr: Traverse, cams: dict, rigs: dict, skip=()):
    """kapture-localization's output through kapture's API: the localized images' records
    and their ``cam_from_world`` (and, given ``rigs``, rig poses with rigs.txt)."""
    records, traj = kapture.RecordsCamera(), kapture.Trajectories()
    for fr in tr.frames:
        for c, name in fr.images.items():
            records[fr.timestamp, c] = name
            if name in cams and name not in skip:
                p = cams[name]
                traj[fr.timestamp, c] = kapture.PoseTransform(r=p.qvec.tolist(), t=p.tvec.tolist())
        if fr.timestamp in rigs:
            p = rigs[fr.timestamp]
            traj[fr.timestamp, "rig"] = kapture.PoseTransform(r=p.qvec.tolist(), t=p.tvec.tolist())
    kd = kapture.Kapture(sensors=kapture_sensors(tr.cameras), records_camera=records,
                         trajectories=traj,
                         rigs=kapture_rig(tr.cam_from_rig, "rig") if rigs else None)
    kapture_to_dir(str(root), kd)
    return root


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("imported")
    query = make_traverse(root / "query", ts0=1000, lateral=-0.5)
    training = make_traverse(root / "training", ts0=0, lateral=0.5)
    qcams, qrigs = estimates(query, RIG_ERR)
    tcams, _ = estimates(training)
    skip = {query.frames[i].images[c] for i, c in MISSING}
    poses = write_hloc_poses(root / "query_poses.txt", qcams, skip=skip)
    return {"root": root, "query": query, "training": training, "qcams": qcams, "qrigs": qrigs,
            "tcams": tcams, "poses": poses, "skip": skip}


def expected_errors(tr: Traverse) -> pd.DataFrame:
    rows = [{"timestamp": fr.timestamp, "camera": c, "t_err_m": perturbation(i, c)[0],
             "r_err_deg": perturbation(i, c)[1]} for i, fr in enumerate(tr.frames) for c in CAMS]
    return pd.DataFrame(rows).set_index(["timestamp", "camera"])


# --------------------------------------------------------------------------------------------
# hloc


def test_hloc_poses_are_scored_on_the_rig_pose_with_the_known_errors(world, tmp_path):
    df = import_hloc_results(world["poses"], world["query"].root, tmp_path / "r.parquet")
    assert len(df) == N * 2 and set(df["camera"]) == set(CAMS)  # no rig poses: no gpnp rows
    ok = df[df["success"]].set_index(["timestamp", "camera"])
    want = expected_errors(world["query"]).loc[ok.index]
    assert len(ok) == N * 2 - len(MISSING)
    np.testing.assert_allclose(ok["t_err_m"], want["t_err_m"], atol=1e-9)
    np.testing.assert_allclose(ok["r_err_deg"], want["r_err_deg"], atol=1e-6)
    assert (ok["frame"] == "rig").all() and (df["prior"] == "unknown").all()
    def plain(t):  # values as Python objects, every missing value None (dtypes aside)
        return t.astype(object).where(t.notna(), None)

    pd.testing.assert_frame_equal(plain(pd.read_parquet(tmp_path / "r.parquet")), plain(df))


def test_a_query_image_without_a_pose_is_a_recorded_failure(world, tmp_path):
    df = import_hloc_results(world["poses"], world["query"].root, tmp_path / "r.csv")
    bad = df[~df["success"]]
    want = {(world["query"].frames[i].timestamp, c) for i, c in MISSING}
    assert set(zip(bad["timestamp"], bad["camera"])) == want
    assert (bad["error"] == f"no pose in {world['poses']}").all()
    assert np.isinf(bad["t_err_m"]).all() and bad[["qw", "tx"]].isna().all().all()


def test_statistics_hloc_does_not_give_are_nan(world, tmp_path):
    df = import_hloc_results(world["poses"], world["query"].root, tmp_path / "r.parquet")
    stats = ["num_keypoints", "num_matches_3d", "num_inliers", "inlier_ratio", "runtime_s"]
    assert df[stats].isna().all().all()


def test_hloc_logs_give_correspondences_and_inliers_and_a_failed_pnp_is_a_failure(world, tmp_path):
    q = world["query"]
    failed = q.frames[10].images["SL"]  # hloc wrote the retrieved image's pose for it
    write_hloc_logs(tmp_path / "poses.txt_logs.pkl", q, world["qcams"], pnp_failed={failed},
                           skip=world["skip"])
    poses = tmp_path / "poses.txt"
    poses.write_text(world["poses"].read_text())
    df = import_hloc_results(poses, q.root, tmp_path / "r.parquet")  # logs found beside it
    r = df.set_index(["timestamp", "camera"])
    fl5, sl5 = r.loc[(q.frames[5].timestamp, "FL")], r.loc[(q.frames[5].timestamp, "SL")]
    assert (fl5["num_matches_3d"], fl5["num_inliers"], fl5["inlier_ratio"]) == (300, 200, 200 / 300)
    assert (sl5["num_inliers"], sl5["inlier_ratio"]) == (40, 40 / 300)
    assert r[["num_keypoints", "runtime_s"]].isna().all().all()
    f = r.loc[(q.frames[10].timestamp, "SL")]
    assert not f["success"] and np.isinf(f["t_err_m"]) and "PnP failed" in f["error"]
    assert f["num_matches_3d"] == 300 and np.isnan(f["num_inliers"])
    m = r.loc[(q.frames[3].timestamp, "FL")]  # no pose and no log entry
    assert not m["success"] and np.isnan(m["num_matches_3d"]) and m["error"].startswith("no pose in")
    assert int(df["success"].sum()) == N * 2 - len(MISSING) - 1
    none = import_hloc_results(poses, q.root, tmp_path / "n.parquet", logs=None)
    assert none["num_inliers"].isna().all() and int(none["success"].sum()) == N * 2 - len(MISSING)


def test_statistics_of_older_and_clustered_hloc_logs():
    old = {"PnP_ret": {"success": True, "qvec": np.ones(4), "tvec": np.zeros(3),
                       "num_inliers": 12, "inliers": [True] * 12 + [False] * 8},
           "points3D_ids": list(range(20))}
    assert hloc_log_stats(old) == ({"num_matches_3d": 20.0, "num_inliers": 12.0,
                                    "inlier_ratio": 0.6}, None)
    old_failed = {"PnP_ret": {"success": False, "num_inliers": 0, "inliers": []},
                  "points3D_ids": []}
    stats, reason = hloc_log_stats(old_failed)
    assert stats == {"num_matches_3d": 0.0, "num_inliers": 0.0, "inlier_ratio": 0.0}
    assert "PnP failed" in reason
    mask_only = {"PnP_ret": {"inlier_mask": np.array([1, 1, 0, 1], bool)}, "points3D_ids": [1, 2, 3, 4]}
    assert hloc_log_stats(mask_only)[0]["num_inliers"] == 3.0
    clustered = {"best_cluster": 1, "covisibility_clustering": True,
                 "log_clusters": [old_failed, old]}
    assert hloc_log_stats(clustered) == hloc_log_stats(old)
    none = {"best_cluster": None, "covisibility_clustering": True, "log_clusters": [old_failed]}
    assert hloc_log_stats(none)[1] == "hloc: no covisibility cluster was localized"


def test_image_names_not_in_the_query_are_an_error_listing_a_few(world, tmp_path):
    p = tmp_path / "poses.txt"
    extra = {f"other/{k:03d}.png": world["qcams"]["FL/001000.png"] for k in range(7)}
    write_hloc_poses(p, {**world["qcams"], **extra})
    with pytest.raises(InputError, match=r"poses.txt: 7 image names are not images of the "
                       r"query .*query: other/000.png, other/001.png, .*other/004.png, \.\.\.$"):
        import_hloc_results(p, world["query"].root, tmp_path / "r.parquet")
    assert not (tmp_path / "r.parquet").exists()


def test_hloc_basenames_are_matched_when_unique_and_an_error_when_ambiguous(world, tmp_path):
    dup = write_hloc_poses(tmp_path / "dup.txt", world["qcams"], basename=True)
    with pytest.raises(InputError, match=r"dup.txt: line 2: a second pose for '001000.png' "
                       r"\(hloc writes only the file name unless prepend_camera_name"):
        import_hloc_results(dup, world["query"].root, tmp_path / "r.parquet")
    fl = {n: p for n, p in world["qcams"].items() if n.startswith("FL/")}
    amb = write_hloc_poses(tmp_path / "amb.txt", fl, basename=True)
    with pytest.raises(InputError, match=r"amb.txt: image name '001000.png' is ambiguous: 2 "
                       r"query image paths end with it \(FL/001000.png, SL/001000.png, \.\.\.\)"):
        import_hloc_results(amb, world["query"].root, tmp_path / "r.parquet")
    # one camera, no rig: basenames are unique; errors of the camera's own pose
    one = make_traverse(tmp_path / "one", ts0=5000, lateral=0.0, cams=("FL",), rig=False)
    cams, _ = estimates(one)
    p = write_hloc_poses(tmp_path / "one.txt", cams, basename=True)
    df = import_hloc_results(p, one.root, tmp_path / "one.parquet")
    assert df["success"].all() and (df["frame"] == "camera").all()
    want = [perturbation(i, "FL") for i in range(N)]
    np.testing.assert_allclose(df["t_err_m"], [w[0] for w in want], atol=1e-9)
    np.testing.assert_allclose(df["r_err_deg"], [w[1] for w in want], atol=1e-6)


def test_names_relative_to_a_folder_above_the_image_root_are_matched(world, tmp_path):
    up = {f"sensors/records_data/{n}": p for n, p in world["qcams"].items()}
    p = write_hloc_poses(tmp_path / "up.txt", up)
    df = import_hloc_results(p, world["query"].root, tmp_path / "r.parquet")
    ok = df.set_index(["timestamp", "camera"])
    np.testing.assert_allclose(ok["t_err_m"], expected_errors(world["query"]).loc[ok.index, "t_err_m"],
                               atol=1e-9)


def test_a_logs_pickle_of_another_shape_is_an_error(world, tmp_path):
    logs = tmp_path / "odd.pkl"
    logs.write_bytes(pickle.dumps({"loc": {"FL/001000.png": {"inliers": 3}}}))
    with pytest.raises(InputError, match=r"odd.pkl: query 'FL/001000.png': not an hloc "
                       r"localization log entry \(KeyError"):
        import_hloc_results(world["poses"], world["query"].root, tmp_path / "r.parquet", logs=logs)
    logs.write_bytes(b"not a pickle")
    with pytest.raises(InputError, match=r"odd.pkl: could not read hloc's logs pickle"):
        import_hloc_results(world["poses"], world["query"].root, tmp_path / "r.parquet", logs=logs)


def test_camera_error_frame_measures_each_cameras_own_pose(world, tmp_path):
    df = import_hloc_results(world["poses"], world["query"].root, tmp_path / "r.parquet",
                             error_frame="camera", cameras=["SL"])
    ok = df[df["success"]]
    assert set(df["camera"]) == {"SL"} and (ok["frame"] == "camera").all()
    # turning the rig by theta turns each camera by theta, and moves its centre by more than d
    np.testing.assert_allclose(ok["r_err_deg"], [perturbation(t - 1000, "SL")[1] for t in ok["timestamp"]],
                               atol=1e-6)
    fr = world["query"].frame_by_timestamp()
    moved = [np.linalg.norm(world["qcams"][fr[t].images["SL"]].center - fr[t].cam_from_world["SL"].center)
             for t in ok["timestamp"]]
    np.testing.assert_allclose(ok["t_err_m"], moved, atol=1e-9)
    rig = [perturbation(t - 1000, "SL")[0] for t in ok["timestamp"]]
    assert np.abs(ok["t_err_m"].to_numpy() - rig).max() > 0.01  # not the rig's error


def test_a_malformed_poses_line_and_a_bad_option_are_errors(world, tmp_path):
    p = tmp_path / "bad.txt"
    p.write_text("FL/001000.png 1 0 0 0 1 2 3\nFL/001001.png 1 0 0 x 1 2 3\n")
    with pytest.raises(InputError, match=r"bad.txt: line 2: expected 'name qw qx qy qz tx ty tz'"):
        import_hloc_results(p, world["query"].root, tmp_path / "r.parquet")
    with pytest.raises(InputError, match=r"^prior: must be one of gnss, gnss\+retrieval, global_features"):
        import_hloc_results(world["poses"], world["query"].root, tmp_path / "r.parquet",
                            prior="gps")


# --------------------------------------------------------------------------------------------
# kapture-localization


def test_kapture_localization_trajectories_give_the_known_errors_and_rig_rows(world, tmp_path):
    q = world["query"]
    src = tmp_path / "loc"
    write_kapture_localization(src / "cameras", q, world["qcams"], {}, skip=world["skip"])
    write_kapture_localization(src / "rig", q, {}, world["qrigs"])
    one = import_kapture_results(src / "cameras", q.root, tmp_path / "one.parquet", prior="retrieval")
    both = import_kapture_results(src, q.root, tmp_path / "both.parquet")
    assert "gpnp" not in set(one["camera"]) and (one["prior"] == "retrieval").all()
    ok = both[both["success"] & (both["camera"] != "gpnp")].set_index(["timestamp", "camera"])
    want = expected_errors(q).loc[ok.index]
    np.testing.assert_allclose(ok["t_err_m"], want["t_err_m"], atol=1e-9)
    np.testing.assert_allclose(ok["r_err_deg"], want["r_err_deg"], atol=1e-6)
    bad = one[~one["success"]]
    assert len(bad) == len(MISSING)
    assert (bad["error"] == f"no pose in {src / 'cameras' / 'sensors' / 'trajectories.txt'}").all()
    g = both[both["camera"] == "gpnp"]
    assert len(g) == N and g["success"].all() and (g["frame"] == "rig").all()
    np.testing.assert_allclose(g["t_err_m"], RIG_ERR[0], atol=1e-9)
    np.testing.assert_allclose(g["r_err_deg"], RIG_ERR[1], atol=1e-6)
    same = ["timestamp", "camera", "success", "qw", "qx", "qy", "qz", "tx", "ty", "tz",
            "t_err_m", "r_err_deg"]
    single = both[both["camera"] != "gpnp"].reset_index(drop=True)
    pd.testing.assert_frame_equal(single[same], one[same])
    assert both[["num_inliers", "num_keypoints", "runtime_s"]].isna().all().all()


def test_placecams_own_kapture_output_imports_to_its_own_errors(world, tmp_path):
    q = world["query"]
    src = tmp_path / "k"
    write_kapture_localization(src / "cameras", q, world["qcams"], {}, skip=world["skip"])
    write_kapture_localization(src / "rig", q, {}, world["qrigs"])
    table = import_kapture_results(src, q.root, tmp_path / "t.parquet")
    write_kapture_results(table, q, tmp_path / "t_kapture")  # FL/, SL/, gpnp/ with rigs.txt
    again = import_kapture_results(tmp_path / "t_kapture", q.root, tmp_path / "again.parquet")
    cols = ["timestamp", "camera", "success", "t_err_m", "r_err_deg", "frame"]
    pd.testing.assert_frame_equal(again[cols], table[cols], atol=1e-9)


def test_kapture_poses_of_images_not_in_the_query_are_an_error(world, tmp_path):
    q = world["query"]
    other = make_traverse(tmp_path / "other_q", ts0=9000, lateral=0.0)
    cams, _ = estimates(other)
    write_kapture_localization(tmp_path / "loc", other, cams, {})
    with pytest.raises(InputError, match=r"loc: 120 image names are not images of the query "
                       r".*: FL/009000.png, FL/009001.png"):
        import_kapture_results(tmp_path / "loc", q.root, tmp_path / "r.parquet")
    # a folder holding the query itself: its trajectories are the ground truth
    with pytest.raises(InputError, match=r"query: is the query dataset: its trajectories are "
                       r"the ground truth, not estimates"):
        import_kapture_results(q.root.parent, q.root, tmp_path / "r.parquet")


# --------------------------------------------------------------------------------------------
# selection and evaluation of imported results


@pytest.fixture(scope="module")
def selected(world):
    root = world["root"]
    tr = world["training"]
    write_kapture_localization(root / "training_loc", tr, world["tcams"], {})
    import_kapture_results(root / "training_loc", tr.root, root / "training.parquet")
    sel = select(results=root / "training.parquet", frames=tr.root, out=root / "sel", conf=EXACT)
    return sel


def _evaluated(world, selected, results, out):
    return evaluate(results=results, frames=world["query"].root,
                    selection=selected.paths["json"], out=out).evaluation


def test_select_and_evaluate_run_on_imported_results_and_statistic_policies_are_na(world, selected, tmp_path):
    assert selected.selection.chosen[0] == "FL" and selected.selection.chosen[-1] == "SL"
    res = tmp_path / "q.parquet"
    import_hloc_results(world["poses"], world["query"].root, res)
    ev = _evaluated(world, selected, res, tmp_path / "eval")
    s = ev.summary[("All", ".25m/2deg")]
    # each frame has one good camera, but two good images have no pose (FL 3, SL 40)
    assert s["oracle_frame"] == pytest.approx(100 * (N - 2) / N)
    assert s["static"] == pytest.approx(100 * (HALF - 1) / N)  # one camera: its good half
    # dynamic: FL's places up to x = 55 m, SL's after (the frames at 56 and 58 m miss),
    # and the two images without a pose
    assert s["dynamic"] == pytest.approx(100 * (N - 4) / N)
    na = {"num3d", "inliers", "inlier_ratio", "hybrid", "gpnp"}
    assert set(ev.notes) == na and s[sorted(na)].isna().all()
    assert "no multi-camera (gpnp) rows" in ev.notes["gpnp"]
    assert "no num_inliers" in ev.notes["inliers"]
    assert not set(ev.per_frame["policy"]) & na and not set(ev.failures["policy"]) & na
    md = summary_markdown(ev)
    assert "| Inlier count cam select | n/a | n/a |" in md and "Coarse prior: unknown." in md
    assert "n/a: Multi-cam GPNP: the results have no multi-camera (gpnp) rows." in md
    assert "| Num 3D pts cam select | n/a | n/a | n/a |" in failures_markdown(ev)
    comp = ev.compute.set_index("policy")
    assert comp["seconds_per_frame"].isna().all() and comp.loc["inliers", "note"].startswith("the results have no")
    csv = pd.read_csv(tmp_path / "eval" / "summary.csv")
    assert csv[csv["policy"] == "num3d"]["recall_percent"].isna().all()
    assert (csv["prior"] == "unknown").all()


def test_with_hloc_logs_the_inlier_policies_are_scored(world, selected, tmp_path):
    q = world["query"]
    poses = tmp_path / "poses.txt"
    poses.write_text(world["poses"].read_text())
    write_hloc_logs(tmp_path / "poses.txt_logs.pkl", q, world["qcams"], skip=world["skip"])
    import_hloc_results(poses, q.root, tmp_path / "q.parquet", prior="retrieval")
    ev = _evaluated(world, selected, tmp_path / "q.parquet", tmp_path / "eval")
    s = ev.summary[("All", ".25m/2deg")]
    assert set(ev.notes) == {"gpnp"}
    # the good camera has 200 inliers, the bad one 40: the count picks the good one, except
    # where the good one has no pose (no log entry either: the bad camera is picked)
    assert s["inliers"] == pytest.approx(100 * (N - 2) / N)
    assert s["num3d"] <= s["inliers"]  # 300 correspondences each: num3d cannot tell them apart
    assert prior_text(ev.priors) == "retrieval"
    assert "Coarse prior: retrieval." in summary_markdown(ev)


def test_the_summary_names_the_prior_of_each_traverse_and_unknown_for_old_tables():
    old = pd.DataFrame({"traverse": ["q"] * 3, "camera": ["A"] * 3})
    assert prior_text(served_priors(old)) == "unknown"
    mixed = old.assign(prior=["gnss", "gnss", None])
    assert prior_text(served_priors(mixed)) == "gnss (2 rows), unknown (1 rows)"
    two = pd.concat([old.assign(prior="gnss"), old.assign(traverse="q2", prior="oracle")])
    assert prior_text(served_priors(two)) == "q: gnss; q2: oracle"


def test_cli_imports_results_and_names_a_bad_flag(world, tmp_path):
    import typer

    from placecam.commands.import_results import register

    app, group = typer.Typer(), typer.Typer()
    register(group)
    app.add_typer(group, name="import")
    out = tmp_path / "r.parquet"
    r = CliRunner().invoke(app, ["import", "results", "--hloc", str(world["poses"]), "--query",
                                 str(world["query"].root), "--out", str(out), "--prior", "gnss"])
    assert r.exit_code == 0, r.output
    assert f"wrote {out}: 120 images, 118 localized, 0 gpnp rows; statistics: none" in r.output
    assert (pd.read_parquet(out)["prior"] == "gnss").all()
    r = CliRunner().invoke(app, ["import", "results", "--query", str(world["query"].root),
                                 "--out", str(out)])
    assert isinstance(r.exception, InputError) and "give one source" in str(r.exception)
    r = CliRunner().invoke(app, ["import", "results", "--hloc", str(world["poses"]), "--query",
                                 str(world["query"].root), "--out", str(out), "--prior", "x"])
    assert str(r.exception).startswith("--prior: must be one of")
