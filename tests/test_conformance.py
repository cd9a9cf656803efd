"""Conformance: kapture datasets shaped as other tools write them localize as well as the
original layout (issue: data placecam did not make).

The fixtures (tests/foreign_fixtures.py) reshape placecam's rendered street canyon through
kapture's own API: one sensor per query image, rig entries for sensors that sensors.txt does
not list, no GNSS, kapture global features, a pairs file in hloc's and kapture's layouts.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from foreign_fixtures import (
    extra_rig_sensors,
    one_sensor_per_image,
    with_global_features,
    without_gnss,
)
from kapture_fixtures import make_dataset
from placecam import features, mapping
from placecam.errors import InputError
from placecam.localize import localize_traverse


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A 4-camera rig traverse over the canyon, its features and a joint and per-camera map."""
    root = tmp_path_factory.mktemp("conformance")
    m, q = make_dataset(root, n_map=14, n_query=5)
    mh5 = features.extract_traverse(m, root / "mapping.h5", progress=False)
    qh5 = features.extract_traverse(q, root / "query.h5", progress=False)
    mapping.build_maps(m, mh5, root / "maps")
    mapping.build_maps(m, mh5, root / "joint", joint=True)
    return {"root": root, "mapping": m, "query": q, "mh5": mh5, "qh5": qh5}


def _localize(w, query, out, maps="maps", conf=None, **kw) -> pd.DataFrame:
    return localize_traverse(maps_dir=w["root"] / maps, query_dir=query, out=out,
                             mapping_dir=w["mapping"], mapping_features=w["mh5"],
                             query_features=w["qh5"], conf=conf, progress=False,
                             write_kapture=False, **kw)


def _recall(df: pd.DataFrame, t: float = 0.25, r: float = 2.0) -> float:
    d = df[df["camera"] != "gpnp"]
    return float(((d["t_err_m"] <= t) & (d["r_err_deg"] <= r)).mean())


@pytest.fixture(scope="module")
def original(world, tmp_path_factory):
    out = tmp_path_factory.mktemp("orig") / "q.parquet"
    return _localize(world, world["query"], out, maps="joint", gpnp=False)


def test_one_sensor_per_query_image_localizes_against_a_joint_map(world, original, tmp_path):
    q = one_sensor_per_image(world["query"], tmp_path / "q1", gnss=True)
    df = _localize(world, q, tmp_path / "r.parquet", maps="joint")
    assert df["camera"].nunique() == 20  # 5 frames x 4 cameras, each its own sensor
    # a sensor the joint map does not know may face any way: retrieval re-ranks its neighbours
    assert (df["prior"] == "gnss+retrieval").all()
    assert _recall(original) >= 0.9
    assert _recall(df) >= _recall(original) - 0.05


def test_per_camera_maps_refuse_foreign_sensors_before_any_work(world, tmp_path, monkeypatch):
    from kapture_fixtures import count_localized_frames

    calls = count_localized_frames(monkeypatch)
    q = one_sensor_per_image(world["query"], tmp_path / "q1", gnss=True)
    with pytest.raises(InputError, match=r"no map for cameras FL_1000, FL_1001, .* and 15 more"):
        _localize(world, q, tmp_path / "r.parquet", maps="maps")
    assert calls == []


def test_without_gnss_the_prior_is_retrieval_never_the_ground_truth(world, original, tmp_path):
    q = one_sensor_per_image(world["query"], tmp_path / "q1", gnss=False)
    df = _localize(world, q, tmp_path / "r.parquet", maps="joint")
    assert set(df["prior"]) == {"retrieval"}
    assert _recall(df) >= _recall(original) - 0.1


def test_rig_sensors_missing_from_sensors_txt_are_ignored(world, original, tmp_path):
    q = extra_rig_sensors(world["query"], tmp_path / "q2")
    df = _localize(world, q, tmp_path / "r.parquet", maps="joint", gpnp=False)
    drop = ["runtime_s", "traverse"]
    pd.testing.assert_frame_equal(df.drop(columns=drop), original.drop(columns=drop))


def test_global_features_serve_as_the_prior(world, original, tmp_path):
    m = with_global_features(world["mapping"], tmp_path / "m_gf")
    q = with_global_features(without_gnss(world["query"], tmp_path / "q_ng"), tmp_path / "q_gf")
    w = {**world, "mapping": m}
    df = _localize(w, q, tmp_path / "r.parquet", maps="joint", gpnp=False)
    assert set(df["prior"]) == {"global_features"}
    assert _recall(df) >= _recall(original) - 0.1


def test_global_features_of_another_dimension_are_refused(world, tmp_path):
    m = with_global_features(world["mapping"], tmp_path / "m_gf")
    q = with_global_features(without_gnss(world["query"], tmp_path / "q_ng"), tmp_path / "q_gf",
                             dim_override=64)
    with pytest.raises(InputError, match="the mapping's are 192-d, the query's 64-d"):
        _localize({**world, "mapping": m}, q, tmp_path / "r.parquet", maps="joint",
                  conf={"prior": "global_features"})


def _pairs_from_truth(world, k: int = 5) -> list[tuple[str, str, float]]:
    """Each query image with the k mapping images of its camera nearest its true position."""
    from placecam.data.kapture_io import read_traverse

    m, q = read_traverse(world["mapping"]), read_traverse(world["query"])
    out = []
    for fr in q.frames:
        for cam, name in fr.images.items():
            c = fr.cam_from_world[cam].center
            d = sorted((float(np.linalg.norm(mf.cam_from_world[cam].center - c)), mf.images[cam])
                       for mf in m.frames if cam in mf.images)
            out += [(name, n, 1.0 - i / 10) for i, (_, n) in enumerate(d[:k])]
    return out


@pytest.mark.parametrize("layout", ["hloc", "hloc_prefixed", "kapture"])
def test_a_pairs_file_serves_as_the_prior(world, original, tmp_path, layout):
    pairs = _pairs_from_truth(world)
    path = tmp_path / "pairs.txt"
    if layout == "hloc":
        path.write_text("".join(f"{q} {m}\n" for q, m, _ in pairs))
    elif layout == "hloc_prefixed":  # hloc given the folder above both datasets' images
        path.write_text("".join(f"query/{q} ./mapping/{m}\n" for q, m, _ in pairs))
    else:
        path.write_text("# query_image, map_image, score\n"
                        + "".join(f"{q}, {m}, {s:.2f}\n" for q, m, s in pairs))
    df = _localize(world, world["query"], tmp_path / "r.parquet", maps="joint", gpnp=False,
                   conf={"pairs": str(path)})
    assert set(df["prior"]) == {"pairs"}
    assert _recall(df) >= _recall(original) - 0.05


def test_pairs_naming_only_other_cameras_map_images_are_named(world, tmp_path, caplog):
    """hloc's retrieval over the whole database pairs a query image with any camera's map
    images; a camera's own map cannot use another camera's: the warning says so."""
    cams = sorted({q.split("/")[0] for q, _, _ in _pairs_from_truth(world)})
    other = {c: cams[(i + 1) % len(cams)] for i, c in enumerate(cams)}
    pairs = [(q, other[m.split("/")[0]] + m[m.index("/"):], s)
             for q, m, s in _pairs_from_truth(world)]
    path = tmp_path / "pairs.txt"
    path.write_text("".join(f"{q} {m}\n" for q, m, _ in pairs))
    df = _localize(world, world["query"], tmp_path / "r.parquet", gpnp=False,
                   conf={"pairs": str(path)})
    assert not df["success"].any()
    n = len({q for q, _, _ in pairs})
    assert (f"pairs.txt: {n} query images have pairs only with map images their camera's map "
            "does not hold (first: ") in caplog.text


def test_a_pairs_file_naming_missing_images_is_refused_before_work(world, tmp_path):
    path = tmp_path / "pairs.txt"
    path.write_text("FL/001000.png FL/000003.png\nFL/001000.png FL/999999.png\n")
    with pytest.raises(InputError, match=r"pairs.txt: 1 map images named here are not in the "
                                         r"maps: FL/999999.png"):
        _localize(world, world["query"], tmp_path / "r.parquet", conf={"pairs": str(path)})


def test_the_oracle_prior_is_used_only_when_asked_for(world, tmp_path, caplog):
    q = without_gnss(world["query"], tmp_path / "q_ng")
    df = _localize(world, q, tmp_path / "r.parquet", conf={"prior": "oracle"}, gpnp=False)
    assert set(df["prior"]) == {"oracle"} and "oracle prior" in caplog.text
    with pytest.raises(InputError, match="prior 'gnss' but the query has no GNSS records"):
        _localize(world, q, tmp_path / "r2.parquet", conf={"prior": "gnss"})


def test_kapture_round_trip_loses_nothing(world, tmp_path):
    """read -> write -> read through kapture's API keeps every record of a reshaped dataset."""
    from kapture.io.csv import kapture_from_dir, kapture_to_dir

    from placecam.data.kapture_io import read_traverse

    q = with_global_features(one_sensor_per_image(world["query"], tmp_path / "a", gnss=True),
                             tmp_path / "b")
    kd = kapture_from_dir(str(q))
    kapture_to_dir(str(tmp_path / "c"), kd)
    # kapture writes the records, not the data files (images, feature files): bring those
    for sub in ("sensors/records_data", "reconstruction/global_features/thumb"):
        for f in (q / sub).rglob("*"):
            if f.is_file():
                dst = tmp_path / "c" / sub / f.relative_to(q / sub)
                dst.parent.mkdir(parents=True, exist_ok=True)
                dst.write_bytes(f.read_bytes())
    again = kapture_from_dir(str(tmp_path / "c"))
    for attr in ("sensors", "records_camera", "trajectories", "records_gnss", "global_features"):
        a, b = getattr(kd, attr), getattr(again, attr)
        assert (a is None) == (b is None), attr
        if attr == "global_features":
            assert {k: sorted(v) for k, v in a.items()} == {k: sorted(v) for k, v in b.items()}
        elif a is not None:
            assert len(a) == len(b) and sorted(map(str, a)) == sorted(map(str, b)), attr
    t1 = read_traverse(q)
    assert len(t1.cameras) == 20 and sum(len(f.images) for f in t1.frames) == 20


def test_a_pairs_file_with_scores_on_some_lines_only_is_refused(tmp_path):
    from placecam.localization.pairs_file import read_pairs

    path = tmp_path / "pairs.txt"
    path.write_text("FL/001000.png, FL/000003.png, 0.9\nFL/001000.png, FL/000004.png\n")
    with pytest.raises(InputError, match=r"pairs.txt: the pairs of FL/001000.png have a score "
                                         r"on some lines and none on others"):
        read_pairs(path)
