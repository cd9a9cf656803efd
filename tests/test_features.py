"""Features: SIFT extraction into HDF5, failures recorded, resume, resize, kapture import."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from kapture_fixtures import assert_same_features, case, default_cameras, make_traverse, make_world
from placecam import features
from placecam.errors import InputError, StageError


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return case(tmp_path_factory, "rig")


def test_sift_features_are_in_image_bounds_with_uint8_descriptors(rig):
    with h5py.File(rig["map_h5"], "r") as f:
        names = features.list_images(f)
        assert len(names) == 14 * 4 and all(v is None for v in names.values())
        ft = features.read_features(f, "FL/000003.png")
    kp = ft["keypoints"]
    assert ft["image_size"] == (320, 240)
    assert 150 < len(kp) < 4096
    assert kp[:, 0].min() >= 0 and kp[:, 0].max() <= 320
    assert kp[:, 1].min() >= 0 and kp[:, 1].max() <= 240
    assert ft["descriptors"].dtype == np.uint8 and ft["descriptors"].shape == (len(kp), 128)
    assert (ft["scales"] > 0).all()


def test_missing_and_truncated_images_are_recorded_with_their_reason(rig):
    with h5py.File(rig["query_h5"], "r") as f:
        names = features.list_images(f)
        assert "not found" in names[rig["bad"]["absent"]]
        assert names[rig["bad"]["truncated"]]  # PIL's reason for the truncated PNG
        with pytest.raises(StageError, match="not found"):
            features.read_features(f, rig["bad"]["absent"])
        # 5 frames x 4 cameras, minus the camera absent from frame 1
        assert len(names) == 19
        assert sum(v is None for v in names.values()) == 17


def test_a_second_run_extracts_nothing(rig, monkeypatch):
    calls = []
    orig = features._extract_job
    monkeypatch.setattr(features, "_extract_job", lambda j: calls.append(j) or orig(j))
    features.extract_traverse(rig["query"], rig["query_h5"], progress=False)
    assert calls == []


def test_a_file_of_another_configuration_is_refused(rig):
    with pytest.raises(InputError, match="another configuration"):
        features.extract_traverse(rig["query"], rig["query_h5"], conf={"max_keypoints": 100}, progress=False)


def test_resize_maps_keypoints_back_to_full_resolution(rig):
    path = rig["mapping"] / "sensors" / "records_data" / "SL" / "000004.png"
    full = features.extract_image(path)
    half = features.extract_image(path, {"resize": 0.5})
    assert half["image_size"] == (320, 240)
    assert len(half["keypoints"]) < len(full["keypoints"])
    assert half["keypoints"][:, 0].max() > 250  # spans the full-resolution width
    # most half-resolution keypoints have a full-resolution keypoint within 1.5 px
    d = np.linalg.norm(half["keypoints"][:, None] - full["keypoints"][None], axis=2).min(1)
    assert np.mean(d < 1.5) > 0.5


def test_parallel_extraction_gives_the_same_features(tmp_path):
    world = make_world(10, seed=3)
    cams = {"FL": default_cameras(160, 120)["FL"]}
    make_traverse(tmp_path / "t", world, np.arange(4.0), cameras=cams, gnss_sigma=None)
    a = features.extract_traverse(tmp_path / "t", tmp_path / "a.h5", workers=1, progress=False)
    b = features.extract_traverse(tmp_path / "t", tmp_path / "b.h5", workers=2, progress=False)
    assert_same_features(a, b)


def test_kapture_features_import_keeps_keypoints_and_float_descriptors(tmp_path):
    import kapture
    from kapture.io.csv import kapture_to_dir
    from kapture.io.features import (
        get_descriptors_fullpath,
        get_keypoints_fullpath,
        image_descriptors_to_file,
        image_keypoints_to_file,
    )

    world = make_world(10, seed=4)
    cams = {"FL": default_cameras(160, 120)["FL"]}
    root = tmp_path / "kd"
    make_traverse(root, world, np.arange(3.0), cameras=cams, gnss_sigma=None)
    rng = np.random.default_rng(0)
    names = ["FL/000000.png", "FL/000001.png"]  # FL/000002.png gets none
    kps = kapture.Keypoints("r2d2", np.float32, 3)
    dsc = kapture.Descriptors("r2d2", np.float32, 8, "r2d2", "L2")
    data = {}
    for n in names:
        k = rng.uniform(0, 100, (50, 3)).astype(np.float32)
        d = rng.standard_normal((50, 8)).astype(np.float32)
        image_keypoints_to_file(get_keypoints_fullpath("r2d2", str(root), n), k)
        image_descriptors_to_file(get_descriptors_fullpath("r2d2", str(root), n), d)
        kps.add(n)
        dsc.add(n)
        data[n] = (k, d)
    kapture_to_dir(str(root), kapture.Kapture(keypoints={"r2d2": kps}, descriptors={"r2d2": dsc}))
    out = features.import_kapture_features(root, tmp_path / "r2d2.h5", pixel_offset=0.5)
    with h5py.File(out, "r") as f:
        for n in names:
            ft = features.read_features(f, n)
            assert np.allclose(ft["keypoints"], data[n][0][:, :2] + 0.5)
            assert ft["descriptors"].dtype == np.float32
            assert np.array_equal(ft["descriptors"], data[n][1])
            assert ft["image_size"] == (160, 120)
        assert "no kapture features" in features.list_images(f)["FL/000002.png"]


def test_an_image_without_keypoints_has_empty_features_not_a_failure():
    import numpy as np

    from placecam.features import extract_array

    f = extract_array(np.full((120, 160), 128, dtype=np.uint8))
    assert f["keypoints"].shape == (0, 2) and f["descriptors"].shape == (0, 128)
