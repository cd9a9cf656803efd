"""GPnP variants and camera subsets (localize.gpnp_variants, localize.gpnp_subsets), on a
rendered street canyon where one camera of the rig is bad: its lens was changed after
calibration (focal length 15 % longer than sensors.txt says), or its view is blocked by an
object the map has never seen (its own PnP fails)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kapture_fixtures import default_cameras, make_traverse, make_world
from placecam.data.dataset import Camera
from placecam.data.kapture_io import write_traverse
from placecam.errors import InputError
from placecam.localization.pnp import refine_generalized_pose_weighted
from placecam.localize import localize_traverse
from placecam.utils.geometry import Pose

N_MAP, N_QUERY = 14, 5
VARIANTS = {"gpnp_variants": ["all", "alone", "weighted"]}


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """A mapping traverse, maps and two query traverses whose camera SL is bad: ``lens``
    (rendered with a focal length x 1.15, sensors.txt nominal) and ``blocked`` (SL sees
    another street: a scene not in the map)."""
    from placecam import features, mapping

    root = tmp_path_factory.mktemp("gpnp_variants")
    cams = default_cameras(320, 240)
    world = make_world(length_m=N_MAP, seed=0)
    make_traverse(root / "mapping", world, np.arange(N_MAP) * 1.0, cameras=cams,
                  gnss_sigma=None, seed=1)
    map_h5 = features.extract_traverse(root / "mapping", root / "mapping.h5", progress=False)
    mapping.build_maps(root / "mapping", map_h5, root / "maps")
    qx = np.linspace(2.0, N_MAP - 4.0, N_QUERY) + 0.5
    p = np.array(cams["SL"].params, float)
    p[:2] *= 1.15
    lens = {**cams, "SL": Camera("SL", "PINHOLE", 320, 240, p)}
    other = make_world(length_m=N_MAP, seed=7)
    out = {"root": root, "map_h5": map_h5}
    for name, render_cams, scene in (("lens", lens, world), ("blocked", cams, world)):
        tr = make_traverse(root / name, scene, qx, lateral=0.4, yaw_jitter_deg=1.0,
                           cameras=render_cams, gnss_sigma=1.0, seed=2, t0=1000)
        if name == "blocked":  # SL's images from the other street
            only_sl = make_traverse(root / "other", other, qx, lateral=0.4, yaw_jitter_deg=1.0,
                                    cameras={"SL": cams["SL"]}, gnss_sigma=1.0, seed=2, t0=1000)
            for f, g in zip(tr.frames, only_sl.frames, strict=True):
                src = root / "other" / "sensors" / "records_data" / g.images["SL"]
                (root / name / "sensors" / "records_data" / f.images["SL"]).write_bytes(
                    src.read_bytes())
        write_traverse(dataclasses.replace(tr, cameras=cams), root / name)  # nominal sensors
        out[name] = root / name
        out[f"{name}_h5"] = features.extract_traverse(root / name, root / f"{name}.h5",
                                                      progress=False)
    return out


def _localize(street, query: str, conf: dict | None, tag: str):
    r = street["root"]
    return localize_traverse(maps_dir=r / "maps", query_dir=street[query], mapping_dir=r / "mapping",
                             mapping_features=street["map_h5"],
                             query_features=street[f"{query}_h5"], out=r / f"{tag}.parquet",
                             conf=conf, progress=False, write_kapture=False)


def _by_camera(df, col):
    return df.pivot(index="timestamp", columns="camera", values=col)


def test_the_defaults_give_the_gpnp_row_alone_and_the_variants_leave_it_unchanged(street):
    base = _localize(street, "lens", None, "lens_default")
    more = _localize(street, "lens", VARIANTS, "lens_variants")
    assert sorted(base["camera"].unique()) == ["FL", "FR", "SL", "SR", "gpnp"]
    assert sorted(more["camera"].unique()) == ["FL", "FR", "SL", "SR", "gpnp", "gpnp_alone",
                                               "gpnp_weighted"]
    cols = ["timestamp", "camera", "success", "qw", "qx", "qy", "qz", "tx", "ty", "tz",
            "num_inliers", "t_err_m", "r_err_deg"]
    a = base[cols].reset_index(drop=True)
    b = more[more["camera"].isin(base["camera"].unique())][cols].reset_index(drop=True)
    assert a.equals(b)  # the same rows, value for value


def test_weighting_by_inlier_ratio_beats_all_cameras_when_one_lens_is_wrong(street):
    df = _localize(street, "lens", VARIANTS, "lens_variants2")
    t, r = _by_camera(df, "t_err_m"), _by_camera(df, "r_err_deg")
    ratio = _by_camera(df, "inlier_ratio")
    # SL succeeds alone but 0.6 m off (its PnP trades the focal length for depth), with the
    # rig's lowest inlier ratio: "alone" keeps it, "weighted" gives it the least weight.
    assert (t["SL"] > 0.3).all() and df[df["camera"] == "SL"]["success"].all()
    assert (ratio["SL"] < ratio[["FL", "FR", "SR"]].min(axis=1)).mean() >= 0.6
    assert np.allclose(t["gpnp_alone"], t["gpnp"])
    # measured here: median 10.4 -> 6.5 mm and 0.049 -> 0.041 deg (and 7.2 -> 4.5 mm,
    # 0.038 -> 0.022 deg on a 20-frame run of this street)
    assert t["gpnp_weighted"].median() < 0.75 * t["gpnp"].median()
    assert r["gpnp_weighted"].median() < 0.9 * r["gpnp"].median()
    assert t["gpnp"].median() < 0.05  # every GPnP row stays far better than SL alone
    # the triple without the bad lens is better still: 1.2 mm (see the subsets test)


def test_alone_leaves_out_the_camera_that_fails_alone_and_ransac_had_rejected_it(street):
    df = _localize(street, "blocked", VARIANTS, "blocked_variants")
    ok = _by_camera(df, "success")
    m = _by_camera(df, "num_matches_3d")
    assert not ok["SL"].any() and ok[["FL", "FR", "SR"]].all().all()
    assert (m["SL"] > 0).all()  # SL has correspondences: all of them wrong
    assert (m["gpnp_alone"] == m[["FL", "FR", "SR"]].sum(axis=1)).all()
    assert (m["gpnp"] == m[["FL", "FR", "SL", "SR"]].sum(axis=1)).all()
    t, r = _by_camera(df, "t_err_m"), _by_camera(df, "r_err_deg")
    # SL's correspondences are nearly all outliers of the joint RANSAC: leaving them out (or
    # weighting them by SL's 8 % inlier ratio) changes the position by under a millimetre,
    # but the few that pass the threshold tilt the rig: measured 0.0098 -> 0.0051 deg.
    assert (t[["gpnp", "gpnp_alone", "gpnp_weighted"]] < 0.01).all().all()
    assert np.abs(t["gpnp_alone"] - t["gpnp"]).max() < 1e-3
    assert r["gpnp_alone"].median() < 0.7 * r["gpnp"].median()
    assert r["gpnp_weighted"].median() < 0.7 * r["gpnp"].median()


def test_subsets_give_one_gpnp_row_per_pair_and_triple_with_their_cameras_time(street):
    df = _localize(street, "lens", {"gpnp_subsets": [2, 3]}, "lens_subsets")
    names = sorted(df["camera"].unique())
    pairs = [n for n in names if n.startswith("gpnp-") and n.count("-") == 2]
    triples = [n for n in names if n.startswith("gpnp-") and n.count("-") == 3]
    assert pairs == ["gpnp-FL-FR", "gpnp-FL-SL", "gpnp-FL-SR", "gpnp-FR-SL", "gpnp-FR-SR",
                     "gpnp-SL-SR"]
    assert triples == ["gpnp-FL-FR-SL", "gpnp-FL-FR-SR", "gpnp-FL-SL-SR", "gpnp-FR-SL-SR"]
    assert (df.groupby("camera").size() == N_QUERY).all()
    rt, m = _by_camera(df, "runtime_s"), _by_camera(df, "num_matches_3d")
    assert (rt["gpnp-FL-FR"] > rt["FL"] + rt["FR"]).all()
    assert (m["gpnp-FR-SR"] == m["FR"] + m["SR"]).all()
    t = _by_camera(df, "t_err_m")
    # the subsets without the bad lens beat all four cameras: measured 1.2 mm (FL-FR-SR)
    # against 10.4 mm; SL with one front camera is 0.6 m off, as SL alone (SL-SR: 0.12 m)
    assert t["gpnp-FL-FR-SR"].median() < 0.3 * t["gpnp"].median()
    assert (t[["gpnp-FL-SL", "gpnp-FR-SL"]] > 0.3).all().all()
    assert (t[[c for c in pairs if "SL" in c]].median() > 0.05).all()


@pytest.mark.parametrize("key,value,match", [
    ("gpnp_variants", ["all", "best"], "localize.gpnp_variants: must be a list of distinct"),
    ("gpnp_variants", "alone", "localize.gpnp_variants"),
    ("gpnp_variants", ["all", "all"], "localize.gpnp_variants"),
    ("gpnp_subsets", [1], "localize.gpnp_subsets: must be a list of distinct subset sizes"),
    ("gpnp_subsets", [2, 2], "localize.gpnp_subsets"),
    ("gpnp_subsets", [2.5], "localize.gpnp_subsets"),
])
def test_a_bad_variant_or_subset_value_is_an_error_naming_the_option(tmp_path, key, value, match):
    with pytest.raises(InputError, match=match):
        localize_traverse(maps_dir=tmp_path, query_dir=tmp_path, out=tmp_path / "r.parquet",
                          mapping_dir=None, mapping_features=tmp_path / "none.h5",
                          conf={key: value}, progress=False)


def test_the_weighted_refinement_follows_the_weighted_camera():
    """Two cameras of a rig, the second mis-calibrated by 1 degree: weight 0 on it gives the
    true pose, equal weights a compromise between the two."""
    rng = np.random.default_rng(0)
    cam = Camera("c", "PINHOLE", 640, 480, np.array([500.0, 500, 320, 240]))
    rig = Pose.identity()
    c2r = [Pose.identity(), Pose.from_Rt(np.eye(3), np.array([0.5, 0, 0]))]
    yaw = np.radians(1.0)
    R1 = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    true2 = Pose.from_Rt(R1, np.zeros(3)) * c2r[1]  # how camera 2 really sits
    pts2d, pts3d = [], []
    for c in (c2r[0], true2):
        X = rng.uniform([-4, -3, 6], [4, 3, 14], (300, 3))
        Xw = c.inverse().transform(X)  # points in front of this camera, in the world
        x = X[:, :2] / X[:, 2:] * 500 + [320, 240] + rng.normal(0, 0.3, (300, 2))
        pts2d.append(x)
        pts3d.append(Xw)
    start = Pose.from_Rt(np.eye(3), np.array([0.02, -0.01, 0.03]))
    conf = {"max_error_px": 12.0, "min_num_inliers": 12}
    one = refine_generalized_pose_weighted(start, pts2d, pts3d, c2r, [cam, cam], [1.0, 0.0], conf)
    both = refine_generalized_pose_weighted(start, pts2d, pts3d, c2r, [cam, cam], [1.0, 1.0], conf)
    err = lambda p: float(np.linalg.norm(p.center - rig.center))  # noqa: E731
    assert one.success and both.success
    assert err(one.pose) < 0.01 < err(both.pose)
    bad = refine_generalized_pose_weighted(start, pts2d, pts3d, c2r, [cam, cam], [0.0, 0.0], conf)
    assert not bad.success and "not all 0" in bad.reason


def test_an_experiment_configuration_with_a_bad_variant_fails_before_any_stage():
    from placecam.config import config_from_dict

    with pytest.raises(InputError, match=r"localize.gpnp_subsets: must be a list of distinct"):
        config_from_dict({"localize": {"gpnp_subsets": [0]}})
    conf = config_from_dict({"localize": {"gpnp_variants": ["alone", "weighted"],
                                          "gpnp_subsets": [2, 3]}})
    assert conf.localize["gpnp_subsets"] == [2, 3]
