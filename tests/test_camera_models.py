"""Every camera model placecam supports (each COLMAP model with a focal length, pycolmap 4.2) is
used with its distortion: PnP and GPnP with both estimators on projected correspondences (noise
and outliers), maps and localization on images rendered through distorted cameras of two image
sizes, and kapture reading every model kapture can write."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pycolmap
import pytest

from kapture_fixtures import (
    RIG_OFFSETS,
    RIG_YAWS,
    cam_from_rig_yaw,
    make_dataset,
    make_traverse,
    make_world,
)
from placecam import features, localize, mapping
from placecam.data.dataset import CAMERA_MODEL_NUM_PARAMS, Camera
from placecam.data.kapture_io import kapture_sensors, read_traverse
from placecam.data.results import GPNP
from placecam.errors import InputError
from placecam.localization import pnp
from placecam.utils.geometry import Pose, pose_errors, rotation_about_z

FAMILIES = {
    "pinhole": ["SIMPLE_PINHOLE", "PINHOLE"],
    "radial": ["SIMPLE_RADIAL", "RADIAL"],
    "opencv": ["OPENCV", "FULL_OPENCV"],
    "fisheye": ["OPENCV_FISHEYE", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "SIMPLE_FISHEYE",
                "FISHEYE"],
    "thin_prism": ["THIN_PRISM_FISHEYE", "RAD_TAN_THIN_PRISM_FISHEYE"],
    "fov": ["FOV"],
    "division": ["SIMPLE_DIVISION", "DIVISION"],
    "unified": ["EUCM"],
}
MODELS = [pytest.param(m, id=f"{fam}-{m}") for fam, ms in FAMILIES.items() for m in ms]
DISTORTED = [p for p in MODELS if p.values[0] not in FAMILIES["pinhole"]]
POSELIB_MODELS = {"SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV",
                  "OPENCV_FISHEYE", "FULL_OPENCV"}
ESTIMATORS = ["pycolmap", "poselib"]
# Four sensors of four image sizes in one rig.
SIZES = {"FL": (640, 480), "FR": (320, 240), "SL": (800, 600), "SR": (480, 360)}


def _params(model: str, w: int, h: int) -> list[float]:
    """Intrinsics of ``model`` for a w x h image: perspective models at f = 0.8 w with 25-50 px
    of distortion at the corner, fisheye-like ones at f = 0.5 w (rays up to ~70 degrees)."""
    f, ff, cx, cy = 0.8 * w, 0.5 * w, w / 2, h / 2
    return {
        "SIMPLE_PINHOLE": [f, cx, cy],
        "PINHOLE": [f, 1.02 * f, cx, cy],
        "SIMPLE_RADIAL": [f, cx, cy, -0.1],
        "RADIAL": [f, cx, cy, -0.12, 0.03],
        "OPENCV": [f, 1.01 * f, cx, cy, -0.1, 0.02, 0.001, -0.0008],
        "FULL_OPENCV": [f, 1.01 * f, cx, cy, -0.1, 0.02, 0.001, -0.0008, 0.003, 0.01, 0.002,
                        0.001],
        "OPENCV_FISHEYE": [ff, ff, cx, cy, 0.05, -0.01, 0.002, -0.001],
        "FOV": [f, f, cx, cy, 0.9],
        "SIMPLE_RADIAL_FISHEYE": [ff, cx, cy, 0.05],
        "RADIAL_FISHEYE": [ff, cx, cy, 0.05, -0.01],
        "THIN_PRISM_FISHEYE": [ff, ff, cx, cy, 0.05, -0.01, 0.001, -0.001, 0.002, -0.001, 0.001,
                               -0.0005],
        "RAD_TAN_THIN_PRISM_FISHEYE": [ff, ff, cx, cy, 0.05, -0.01, 0.002, 0, 0, 0, 0.001,
                                       -0.001, 0.001, -0.0005, 0.0005, 0.001],
        "SIMPLE_DIVISION": [f, cx, cy, -0.15],
        "DIVISION": [f, 1.01 * f, cx, cy, -0.15],
        "SIMPLE_FISHEYE": [ff, cx, cy],
        "FISHEYE": [ff, 1.01 * ff, cx, cy],
        "EUCM": [ff, ff, cx, cy, 0.6, 1.1],
    }[model]


def _camera(name: str, model: str, size: tuple[int, int]) -> Camera:
    return Camera(name, model, *size, _params(model, *size))


def _observe(rng, cam: Camera, pose: Pose, X: np.ndarray, noise_px: float = 0.5,
             outliers: float = 0.3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keypoints of the points ``X`` that ``cam`` at ``pose`` sees (with its distortion), with
    Gaussian noise and a fraction of outliers anywhere in the image: (points2D, points3D,
    true-inlier mask)."""
    pc = cam.to_pycolmap()
    Xc = pose.transform(X)
    front = Xc[:, 2] > 0.5
    uv = pc.img_from_cam(Xc[front])
    inside = (np.isfinite(uv).all(1) & (uv[:, 0] > 0) & (uv[:, 0] < cam.width)
              & (uv[:, 1] > 0) & (uv[:, 1] < cam.height))
    # a radial polynomial folds points far outside the field of view back into the image
    # (SIMPLE_RADIAL, k < 0: r (1 + k r^2) falls again beyond r^2 = -1 / 3k): no lens sees them
    ray = np.full((len(uv), 3), np.nan)
    ray[inside] = pc.cam_ray_from_img(uv[inside])
    Xn = Xc[front] / np.linalg.norm(Xc[front], axis=1, keepdims=True)
    inside &= np.einsum("ij,ij->i", np.nan_to_num(ray), Xn) > np.cos(np.radians(0.01))
    p2 = uv[inside] + rng.normal(0, noise_px, (inside.sum(), 2))
    bad = rng.random(len(p2)) < outliers
    p2[bad] = rng.uniform([0, 0], [cam.width, cam.height], (bad.sum(), 2))
    return p2, X[front][inside], ~bad


def _errors(est: pnp.Estimate, gt: Pose) -> tuple[float, float]:
    """(translation error in cm, rotation error in degrees)."""
    assert est.success, est.reason
    t, r = pose_errors(est.pose.qvec, est.pose.tvec, gt.qvec, gt.tvec)
    return 100 * float(t[0]), float(r[0])


def _scene(seed: int) -> tuple[np.random.Generator, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng, rng.uniform([-20, -20, -2], [20, 20, 6], (3000, 3))


CAM_GT = cam_from_rig_yaw(10.0) * Pose.from_Rt(rotation_about_z(0.1), [1.0, 2.0, -1.5])
RIG_GT = Pose.from_Rt(rotation_about_z(0.3), [2.0, -1.0, -1.5])


def _rig_observations(rng, X, cams: dict[str, Camera]):
    rigs = {c: cam_from_rig_yaw(RIG_YAWS[c], RIG_OFFSETS[c]) for c in cams}
    obs = [_observe(rng, cams[c], rigs[c] * RIG_GT, X) for c in cams]
    return [o[0] for o in obs], [o[1] for o in obs], [rigs[c] for c in cams], obs


# --------------------------------------------------------------------------------------------
# The models.


def test_every_pycolmap_model_with_a_focal_length_is_supported_and_tested():
    assert sorted(CAMERA_MODEL_NUM_PARAMS) == sorted(m for ms in FAMILIES.values() for m in ms)
    for model, n in CAMERA_MODEL_NUM_PARAMS.items():
        mid = pycolmap.CameraModelId.__members__[model]
        assert n == len(pycolmap.Camera.create_from_model_id(0, mid, 1.0, 2, 2).params), model
    # the spherical model has no focal length: PnP, GPnP and the epipolar checks need one
    assert "EQUIRECTANGULAR" in pycolmap.CameraModelId.__members__
    with pytest.raises(ValueError, match="unsupported camera model 'EQUIRECTANGULAR'"):
        Camera("c", "EQUIRECTANGULAR", 640, 320, [640, 320])
    with pytest.raises(ValueError, match="model FOV takes 5 parameters, got 4"):
        Camera("c", "FOV", 640, 480, [500, 500, 320, 240])
    # PoseLib 2.0.5 implements seven models; the others go through undistorted views
    assert {m for m in CAMERA_MODEL_NUM_PARAMS if pnp.poselib_implements(m)} == POSELIB_MODELS


@pytest.mark.parametrize(("model", "params", "want"), [
    ("SIMPLE_RADIAL_FISHEYE", [200, 160, 120, 0.05], [200, 200, 160, 120]),
    ("SIMPLE_FISHEYE", [200, 150, 110], [200, 200, 150, 110]),
    ("FOV", [300, 310, 160, 120, 0.9], [300, 310, 160, 120]),
    ("EUCM", [300, 310, 160, 120, 0.6, 1.1], [300, 310, 160, 120]),
    ("RAD_TAN_THIN_PRISM_FISHEYE", [300, 310, 160, 120, *[0.001] * 12], [300, 310, 160, 120]),
])
def test_pinhole_of_a_camera_keeps_its_focal_lengths_and_principal_point(model, params, want):
    cam = Camera("c", model, 320, 240, params)
    pin = cam.pinhole()
    assert (pin.model, pin.width, pin.height, pin.params.tolist()) == ("PINHOLE", 320, 240, want)
    assert cam.focal_length == pin.focal_length == (want[0] + want[1]) / 2


# --------------------------------------------------------------------------------------------
# PnP and GPnP on projected correspondences: 0.5 px noise, 30 % outliers.


@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("model", MODELS)
def test_pnp_recovers_the_pose_through_each_camera_model(model, estimator):
    rng, X = _scene(0)
    cam = _camera("FL", model, (640, 480))
    p2, p3, true_in = _observe(rng, cam, CAM_GT, X)
    est = pnp.estimate_pose(p2, p3, cam, {"estimator": estimator})
    t_cm, r_deg = _errors(est, CAM_GT)
    assert t_cm < 1.5 and r_deg < 0.1, (t_cm, r_deg)
    assert abs(est.num_inliers - true_in.sum()) <= 0.03 * true_in.sum()


@pytest.mark.parametrize("model", DISTORTED)
def test_ignoring_the_distortion_costs_decimetres(model):
    rng, X = _scene(0)
    cam = _camera("FL", model, (640, 480))
    p2, p3, _ = _observe(rng, cam, CAM_GT, X)
    est = pnp.estimate_pose(p2, p3, cam.pinhole(), {"estimator": "pycolmap"})
    assert not est.success or _errors(est, CAM_GT)[0] > 15.0


@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("model", MODELS)
def test_gpnp_recovers_the_rig_pose_through_each_model_at_four_image_sizes(model, estimator):
    rng, X = _scene(1)
    cams = {c: _camera(c, model, SIZES[c]) for c in SIZES}
    p2, p3, rigs, obs = _rig_observations(rng, X, cams)
    est = pnp.estimate_generalized_pose(p2, p3, rigs, list(cams.values()),
                                        {"estimator": estimator})
    t_cm, r_deg = _errors(est, RIG_GT)
    assert t_cm < 0.5 and r_deg < 0.03, (t_cm, r_deg)
    assert est.num_correspondences == sum(map(len, p2))
    true_in = sum(o[2].sum() for o in obs)
    assert abs(est.num_inliers - true_in) <= 0.03 * true_in


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_gpnp_mixes_camera_models_and_image_sizes_in_one_rig(estimator):
    rng, X = _scene(2)
    models = {"FL": "FISHEYE", "FR": "OPENCV", "SL": "FOV", "SR": "PINHOLE"}
    cams = {c: _camera(c, models[c], SIZES[c]) for c in SIZES}
    p2, p3, rigs, _ = _rig_observations(rng, X, cams)
    est = pnp.estimate_generalized_pose(p2, p3, rigs, list(cams.values()),
                                        {"estimator": estimator})
    t_cm, r_deg = _errors(est, RIG_GT)
    assert t_cm < 0.5 and r_deg < 0.03, (t_cm, r_deg)


def test_poselib_keeps_a_wide_fisheye_rim_as_pycolmap_does():
    """Rays up to 90 degrees: in one pinhole view the rim's noise grows by 1 / cos^2 (one view
    measured 0.79 cm and 8 % of the inliers lost here); tilted views keep pycolmap's level."""
    rng, X = _scene(0)
    cam = Camera("FL", "SIMPLE_FISHEYE", 640, 480, [160.0, 320.0, 240.0])
    p2, p3, _ = _observe(rng, cam, CAM_GT, X)
    col = pnp.estimate_pose(p2, p3, cam, {"estimator": "pycolmap"})
    lib = pnp.estimate_pose(p2, p3, cam, {"estimator": "poselib"})
    assert _errors(col, CAM_GT)[0] < 0.6
    assert _errors(lib, CAM_GT)[0] < 0.6
    assert lib.num_inliers >= 0.98 * col.num_inliers


# --------------------------------------------------------------------------------------------
# Rendered images: a rig of a THIN_PRISM_FISHEYE camera (320x240, PoseLib lacks the model) and
# an OPENCV_FISHEYE camera (256x192): maps, then localization with both estimators.

RENDER_MODELS = {"FL": ("THIN_PRISM_FISHEYE", (320, 240)), "SL": ("OPENCV_FISHEYE", (256, 192))}
N_MAP = 10


@pytest.fixture(scope="module")
def fisheye_rig(tmp_path_factory):
    root = tmp_path_factory.mktemp("fisheye_rig")
    cams = {c: _camera(c, m, size) for c, (m, size) in RENDER_MODELS.items()}
    m, q = make_dataset(root, n_map=N_MAP, n_query=3, cameras=cams)
    map_h5 = features.extract_traverse(m, root / "features" / "mapping.h5", progress=False)
    query_h5 = features.extract_traverse(q, root / "features" / "query.h5", progress=False)
    mapping.build_maps(m, map_h5, root / "maps")
    return {"root": root, "mapping": m, "query": q, "map_h5": map_h5, "query_h5": query_h5,
            "maps": root / "maps", "cameras": cams}


def _plane_errors(model_dir) -> tuple[np.ndarray, dict]:
    """Each triangulated point's distance to the nearest plane of the street canyon, relative
    to its distance from the nearest mapping camera; and the model's stats."""
    rec = pycolmap.Reconstruction(str(model_dir))
    X = np.array([p.xyz for p in rec.points3D.values()])
    d = np.stack([np.abs((X - p.origin) @ p.normal) for p in make_world(length_m=N_MAP)], 1)
    centers = np.array([im.projection_center() for im in rec.images.values()])
    rng = np.linalg.norm(X[:, None] - centers[None], axis=2).min(1)
    return d.min(1) / rng, {"num_points3D": len(X),
                            "reproj_px": rec.compute_mean_reprojection_error()}


def test_triangulation_through_distorted_cameras_puts_points_on_the_walls(fisheye_rig,
                                                                          tmp_path):
    st = json.loads((fisheye_rig["maps"] / "stats.json").read_text())
    assert sorted(st["maps"]) == ["FL", "SL"]
    # measured: median 0.4 % / 0.3 %, 90th percentile 2.1 % / 1.5 % of the range
    for cam in RENDER_MODELS:
        rel, s = _plane_errors(fisheye_rig["maps"] / cam)
        assert s["num_points3D"] > 300 and s["reproj_px"] < 0.5, (cam, s)
        assert np.median(rel) < 0.01 and np.percentile(rel, 90) < 0.04, cam
    # one joint map of both sensors (two models, two image sizes)
    mapping.build_maps(fisheye_rig["mapping"], fisheye_rig["map_h5"], tmp_path / "joint",
                       joint=True)
    rel, s = _plane_errors(tmp_path / "joint" / "joint")
    assert s["num_points3D"] > 600 and np.median(rel) < 0.01, s


def test_triangulation_with_the_distortion_ignored_misses_the_walls(fisheye_rig, tmp_path):
    """The control of the test above: the same images, each camera declared as its pinhole."""
    import shutil

    import kapture.io.csv as kcsv

    m = tmp_path / "mapping"
    shutil.copytree(fisheye_rig["mapping"], m)
    pins = {c: cam.pinhole() for c, cam in fisheye_rig["cameras"].items()}
    kcsv.sensors_to_file(str(m / "sensors" / "sensors.txt"), kapture_sensors(pins))
    mapping.build_maps(m, fisheye_rig["map_h5"], tmp_path / "maps")
    for cam in RENDER_MODELS:  # measured: median 5.8 % / 9.5 % of the range
        rel, _ = _plane_errors(tmp_path / "maps" / cam)
        assert np.median(rel) > 0.03, cam


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_distorted_cameras_of_two_sizes_localize_to_centimetres(fisheye_rig, estimator,
                                                                tmp_path):
    out = tmp_path / "query.parquet"
    localize.localize_traverse(
        maps_dir=fisheye_rig["maps"], mapping_dir=fisheye_rig["mapping"],
        query_dir=fisheye_rig["query"], query_features=fisheye_rig["query_h5"],
        mapping_features=fisheye_rig["map_h5"], out=out, progress=False,
        conf={"pnp": {"estimator": estimator}, "gpnp": {"estimator": estimator}})
    df = pd.read_parquet(out)
    assert set(df["camera"]) == {"FL", "SL", GPNP} and df["success"].all()
    single = df[df["camera"] != GPNP]
    # measured: at most 0.8 cm, 0.08 deg (pycolmap); 1.3 cm, 0.13 deg (poselib)
    assert (single["t_err_m"] < 0.03).all() and (single["r_err_deg"] < 0.3).all()
    gp = df[df["camera"] == GPNP]
    assert len(gp) == 3 and (gp["t_err_m"] < 0.02).all() and (gp["r_err_deg"] < 0.1).all()


# --------------------------------------------------------------------------------------------
# kapture: every model it can write is read back; a model it lacks is an error.


def test_kapture_reads_back_every_model_it_can_write(tmp_path):
    import kapture

    world = make_world(length_m=2.0)
    kapture_models = [m for m in kapture.CameraType.__members__ if m != "UNKNOWN_CAMERA"]
    assert set(kapture_models) <= set(CAMERA_MODEL_NUM_PARAMS)
    for model in kapture_models:
        cams = {"FL": _camera("FL", model, (48, 32)), "SL": _camera("SL", "PINHOLE", (40, 30))}
        make_traverse(tmp_path / model, world, np.array([0.0]), cameras=cams, gnss_sigma=None)
        got = read_traverse(tmp_path / model).cameras
        for c, cam in cams.items():
            assert (got[c].model, got[c].width, got[c].height) == (cam.model, cam.width,
                                                                    cam.height)
            assert np.allclose(got[c].params, cam.params), model


def test_a_model_kapture_lacks_is_an_input_error(tmp_path):
    world = make_world(length_m=2.0)
    make_traverse(tmp_path / "d", world, np.array([0.0]), gnss_sigma=None,
                  cameras={"FL": _camera("FL", "PINHOLE", (48, 32))})
    sensors = tmp_path / "d" / "sensors" / "sensors.txt"
    lines = [ln for ln in sensors.read_text().splitlines() if not ln.startswith("FL,")]
    eucm = ", ".join(str(v) for v in _params("EUCM", 48, 32))
    sensors.write_text("\n".join([*lines, f"FL, FL, camera, EUCM, 48, 32, {eucm}"]) + "\n")
    with pytest.raises(InputError, match="EUCM"):
        read_traverse(tmp_path / "d")
