"""Maps from known poses: pairs, matching, verification, triangulation with fixed poses."""

from __future__ import annotations

import json

import numpy as np
import pycolmap
import pytest

from kapture_fixtures import case, make_world
from placecam import mapping
from placecam.data.kapture_io import read_traverse
from placecam.errors import InputError
from placecam.localization import matching, pairs
from placecam.utils.geometry import Pose, from_rigid3d


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return case(tmp_path_factory, "rig")


def test_pairs_are_nearest_neighbours_with_similar_viewing_direction():
    centers = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [0.5, 0, 0]], float)
    axes = np.array([[1, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0], [-1, 0, 0]], float)
    p = pairs.pairs_from_poses(centers, axes, {"num_neighbors": 1, "max_angle_deg": 60})
    # image 4 looks backwards: never paired; each other image pairs with its nearest
    assert p.tolist() == [[0, 1], [1, 2], [2, 3]]
    p = pairs.pairs_from_poses(centers, axes, {"num_neighbors": 3, "max_distance_m": 1.5})
    assert p.tolist() == [[0, 1], [1, 2], [2, 3]]
    assert pairs.nearest_images(np.array([2.2, 0, 0]), centers, 2).tolist() == [2, 3]


def test_mutual_ratio_matching_recovers_a_permutation():
    rng = np.random.default_rng(0)
    d1 = rng.standard_normal((200, 64)).astype(np.float32)
    perm = rng.permutation(200)
    d2 = d1[perm] + 0.05 * rng.standard_normal((200, 64)).astype(np.float32)
    m = matching.match_descriptors(d1, d2)
    assert len(m) == 200
    assert np.array_equal(perm[m[:, 1]], m[:, 0])
    # ratio test: an exact duplicate in d2 makes the match ambiguous
    d3 = np.concatenate([d2, d2[:1]])
    m3 = matching.match_descriptors(d1, d3)
    assert perm[0] not in m3[:, 0] and len(m3) == 199


def test_epipolar_verification_keeps_true_and_rejects_shifted_matches():
    rng = np.random.default_rng(1)
    X = rng.uniform([-3, -2, 5], [3, 2, 10], (100, 3))
    c1 = Pose.identity()
    c2 = Pose.from_Rt(np.eye(3), np.array([-1.0, 0, 0]))
    x1 = (c1.transform(X)[:, :2] / c1.transform(X)[:, 2:])
    x2 = (c2.transform(X)[:, :2] / c2.transform(X)[:, 2:])
    x2_bad = x2 + np.array([0.0, 0.05])  # off the (horizontal) epipolar lines
    assert matching.verify_with_poses(x1, x2, c1, c2, 1e-6).all()
    assert not matching.verify_with_poses(x1, x2_bad, c1, c2, 1e-3).any()


def test_per_camera_maps_have_accurate_points_and_fixed_poses(rig):
    st = json.loads((rig["maps"] / "stats.json").read_text())
    assert st["mode"] == "per_camera" and sorted(st["maps"]) == ["FL", "FR", "SL", "SR"]
    tr = read_traverse(rig["mapping"])
    gt = {f.images[c]: f.cam_from_world[c] for f in tr.frames for c in f.images}
    world = make_world(length_m=14)  # the same planes as the fixture (seed 0)
    for cam, s in st["maps"].items():
        assert s["num_images"] == 14
        assert s["num_points3D"] > 300, (cam, s)
        assert s["mean_track_length"] > 3.0
        assert s["mean_reprojection_error_px"] < 0.6
        d = rig["maps"] / cam
        for f in ["cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin",
                  "index.h5"]:
            assert (d / f).exists(), f
        rec = pycolmap.Reconstruction(str(d))
        assert rec.num_points3D() == s["num_points3D"]
        for im in rec.images.values():  # poses held fixed
            p = from_rigid3d(im.cam_from_world())
            assert np.allclose(p.matrix, gt[im.name].matrix, atol=1e-9)
        xyz = np.array([p.xyz for p in rec.points3D.values()])
        dist = np.min(np.stack([np.abs((xyz - pl.origin) @ pl.normal) for pl in world]), axis=0)
        # side cameras see the walls at 6 m; front cameras also see them 20-30 m ahead, where a
        # 1 m baseline gives centimetres of depth noise
        if cam.startswith("S"):
            assert np.median(dist) < 0.005 and np.mean(dist < 0.05) > 0.95, cam
        else:
            assert np.median(dist) < 0.05 and np.mean(dist < 0.25) > 0.9, cam


def test_mapping_is_deterministic_and_resumes(rig, tmp_path):
    out = tmp_path / "maps"
    mapping.build_maps(rig["mapping"], rig["map_h5"], out, cameras=["FL"])
    a = pycolmap.Reconstruction(str(out / "FL"))
    b = pycolmap.Reconstruction(str(rig["maps"] / "FL"))
    xa = np.array([a.points3D[i].xyz for i in sorted(a.points3D)])
    xb = np.array([b.points3D[i].xyz for i in sorted(b.points3D)])
    assert np.array_equal(xa, xb)
    mtime = (out / "FL" / "points3D.bin").stat().st_mtime_ns
    mapping.build_maps(rig["mapping"], rig["map_h5"], out, cameras=["FL"])  # complete: not rebuilt
    assert (out / "FL" / "points3D.bin").stat().st_mtime_ns == mtime


def test_joint_map_holds_every_camera(rig, tmp_path):
    st = mapping.build_maps(rig["mapping"], rig["map_h5"], tmp_path / "joint", joint=True,
                      cameras=["FL", "SL"])
    assert st["mode"] == "joint" and list(st["maps"]) == ["joint"]
    s = st["maps"]["joint"]
    assert s["num_images"] == 28 and s["num_points3D"] > 600
    rec = pycolmap.Reconstruction(str(tmp_path / "joint" / "joint"))
    assert {im.name.split("/")[0] for im in rec.images.values()} == {"FL", "SL"}


def test_mapping_input_errors_name_the_problem(rig, tmp_path):
    with pytest.raises(InputError, match="unknown cameras"):
        mapping.build_maps(rig["mapping"], rig["map_h5"], tmp_path / "m", cameras=["XX"])
    with pytest.raises(InputError, match="features file not found"):
        mapping.build_maps(rig["mapping"], tmp_path / "nope.h5", tmp_path / "m")
    with pytest.raises(InputError, match="no poses"):
        mapping.build_maps(rig["query"].parent / "noposes", rig["map_h5"], tmp_path / "m") \
            if _strip_poses(rig, tmp_path) else None


def _strip_poses(rig, tmp_path) -> bool:
    import shutil

    dst = rig["query"].parent / "noposes"
    if not dst.exists():
        shutil.copytree(rig["mapping"] / "sensors", dst / "sensors",
                        ignore=shutil.ignore_patterns("records_data"))
        (dst / "sensors" / "trajectories.txt").unlink()
    return True
