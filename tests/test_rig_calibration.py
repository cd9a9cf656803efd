"""The calibration study (issue 16 item 3): rigs.txt perturbed by exactly the level asked for,
the images and features of the original reused, the configuration block checked, and the
pipeline re-run per level on the ray-cast street (tests/kapture_fixtures.py)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from kapture_fixtures import default_cameras, make_dataset
from placecam import features, mapping
from placecam.cli import main
from placecam.config import config_from_dict
from placecam.data.kapture_io import read_traverse
from placecam.errors import InputError
from placecam.localize import localize_traverse
from placecam.studies import rig_calibration as rc


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """A 12-frame mapping drive and a 4-frame query of the four-camera rig, with features."""
    root = tmp_path_factory.mktemp("street")
    m, q = make_dataset(root, n_map=12, n_query=4, cameras=default_cameras(256, 192))
    mh = features.extract_traverse(m, root / "mapping.h5", progress=False)
    qh = features.extract_traverse(q, root / "query.h5", progress=False)
    return {"root": root, "mapping": m, "query": q, "map_h5": mh, "query_h5": qh}


def test_the_perturbation_written_to_rigs_txt_measures_back_as_the_level_times_its_draw(
        street, tmp_path):
    level = rc.CalibrationLevel(1.0, 3.0)
    out = rc.prepare_level({"mapping": street["mapping"]}, tmp_path / "lv", level, seed=7)
    ref = read_traverse(street["mapping"]).cam_from_rig
    got = rc.calibration_error(ref, read_traverse(out["mapping"]).cam_from_rig)
    draws = rc.perturbation_draws(list(ref), 7)
    for _, row in got.iterrows():
        a, b = draws[row["camera"]]
        np.testing.assert_allclose(row[["rot_x_deg", "rot_y_deg", "rot_z_deg"]].to_numpy(float),
                                   1.0 * a, atol=1e-9)
        np.testing.assert_allclose(row[["trans_x_cm", "trans_y_cm", "trans_z_cm"]]
                                   .to_numpy(float), 3.0 * b, atol=1e-9)
    # per axis a standard deviation of 1 deg and 3 cm: the four cameras' draws are of that size
    assert 0.3 < got["angle_deg"].mean() < 3.0 and 1.0 < got["offset_cm"].mean() < 9.0
    # the same draw scaled: at 2 deg every camera's rotation vector is twice the 1 deg one
    twice = rc.prepare_level({"mapping": street["mapping"]}, tmp_path / "lv2",
                             rc.CalibrationLevel(2.0, 3.0), seed=7)
    got2 = rc.calibration_error(ref, read_traverse(twice["mapping"]).cam_from_rig)
    np.testing.assert_allclose(got2["rot_z_deg"], 2 * got["rot_z_deg"], atol=1e-9)


def test_level_zero_reproduces_the_unperturbed_rigs_txt_and_reuses_images_and_features(
        street, tmp_path, caplog):
    out = rc.prepare_level({"mapping": street["mapping"], "query": street["query"]},
                           tmp_path / "lv0", rc.CalibrationLevel(0.0, 0.0), seed=0)
    for t in ("mapping", "query"):
        orig = street[t] / "sensors"
        assert (out[t] / "sensors" / "rigs.txt").read_bytes() == (orig / "rigs.txt").read_bytes()
        for name in ("sensors.txt", "records_camera.txt", "trajectories.txt"):
            assert (out[t] / "sensors" / name).read_bytes() == (orig / name).read_bytes()
    img = sorted((out["query"] / "sensors" / "records_data" / "FL").iterdir())[0]
    assert img.is_symlink()
    src = street["query"] / "sensors" / "records_data" / "FL" / img.name
    # the features cache identifies an image by size and mtime: the link is the same image
    assert features.image_source(img) == features.image_source(src)
    with caplog.at_level(logging.INFO, logger="placecam.features"):
        features.extract_traverse(out["query"], street["query_h5"], progress=False)
    assert "16 images, 0 to extract" in caplog.text  # 4 frames x 4 cameras: none again


def test_the_study_levels_are_the_grid_or_the_two_sweeps_through_todays_calibration():
    grid = rc.study_levels([0, 0.15, 0.5, 1, 2], [0, 1, 3, 10], "grid")
    axes = rc.study_levels([0, 0.15, 0.5, 1, 2], [0, 1, 3, 10], "axes")
    assert len(grid) == 20 and len(axes) == 8
    assert [lv.name for lv in axes[:5]] == ["rot0deg_trans1cm", "rot0.15deg_trans1cm",
                                            "rot0.5deg_trans1cm", "rot1deg_trans1cm",
                                            "rot2deg_trans1cm"]
    assert {lv.translation_cm for lv in axes[5:]} == {0.0, 3.0, 10.0}


@pytest.mark.parametrize("block, message", [
    ({"rotation_deg": [0, -1]}, "ablation.calibration.rotation_deg: must be a finite number "
                                ">= 0, got -1"),
    ({"translation_cm": [1, 1]}, "ablation.calibration.translation_cm: levels must be distinct "
                                 "and at most 100, got [1, 1]"),
    ({"levels": "diagonal"}, "ablation.calibration.levels: must be one of"),
    ({"rotatio_deg": [1]}, "unknown keys ['rotatio_deg'] in [ablation.calibration]"),
    ({"gpnp_variants": ["al"]}, "ablation.calibration.gpnp_variants: must be a list of distinct "
                                "values of all, alone, weighted, got ['al']"),
])
def test_a_bad_calibration_block_is_one_error_line_naming_the_option(block, message, tmp_path,
                                                                     capsys):
    with pytest.raises(InputError, match=None) as exc:
        config_from_dict({"ablation": {"calibration": block}})
    assert message in str(exc.value)
    toml = tmp_path / "bad.toml"
    toml.write_text('[data]\nscenario = "tiny"\n[ablation.calibration]\nrotation_deg = [-1]\n')
    with pytest.raises(SystemExit) as code:
        main(["run", str(toml), "--out", str(tmp_path / "exp"), "--dry-run"])
    err = capsys.readouterr().err
    assert code.value.code == 2
    assert err.startswith("error: ") and "ablation.calibration.rotation_deg" in err
    assert "Traceback" not in err


def test_ablation_true_or_false_still_reads_as_before():
    assert config_from_dict({"ablation": False}).selection_ablation is False
    assert config_from_dict({}).selection_ablation is True
    c = config_from_dict({"ablation": {"calibration": {"rotation_deg": [0, 2]}}})
    assert c.selection_ablation is True and c.calibration_study.rotation_deg == [0.0, 2.0]


def test_gpnp_error_grows_with_the_calibration_error_on_the_street(street, tmp_path):
    """Maps and localization re-run per level: GPnP's rig error grows with the rigs.txt error
    (every camera's offset in its equations is off); each camera still localizes."""
    med = {}
    for level in (rc.CalibrationLevel(0.0, 0.0), rc.CalibrationLevel(2.0, 3.0)):
        d = tmp_path / level.name
        data = rc.prepare_level({"mapping": street["mapping"], "query": street["query"]}, d,
                                level, seed=0)
        mapping.build_maps(data["mapping"], street["map_h5"], d / "maps")
        res = localize_traverse(maps_dir=d / "maps", mapping_dir=data["mapping"],
                                query_dir=data["query"], query_features=street["query_h5"],
                                mapping_features=street["map_h5"], out=d / "q.parquet",
                                progress=False, write_kapture=False)
        med[level.rotation_deg] = res.groupby("camera").agg(
            t=("t_err_m", "median"), ok=("success", "mean"))
    g0, g2 = med[0.0].loc["gpnp", "t"], med[2.0].loc["gpnp", "t"]
    assert g0 < 0.005 and g2 > 4 * g0 and g2 > 0.005, (g0, g2)
    assert (med[2.0]["ok"] == 1.0).all() and (med[0.0]["ok"] == 1.0).all()
