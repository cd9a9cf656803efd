"""Inputs that are well formed but stale or another dataset's: a linked image folder's content
in the identity, the mapping traverse's features passed as the query's, a time tolerance a
frames table cannot honour, a pairs score that is not finite, a byte-order mark."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
from PIL import Image

from kapture_fixtures import default_cameras, make_traverse, make_world
from placecam import features, localize, mapping
from placecam.cli import main
from placecam.data.frames import read_frames
from placecam.errors import InputError
from placecam.importers.results import read_hloc_poses
from placecam.localization.pairs_file import read_pairs
from placecam.utils.fingerprint import identity

DATA = Path(__file__).parent / "data"


def _fail(argv: list, capsys) -> str:
    """The one error line of a CLI run that must exit 2."""
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in argv])
    assert exc.value.code == 2
    return capsys.readouterr().err.strip()


# --------------------------------------------------------------------------------------------
# 1. content identity through a linked image folder (kapture's root_link import)


def _images(folder: Path, value: int, size: int = 8) -> Path:
    (folder / "FL").mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full((size, size), value, np.uint8)).save(folder / "FL" / "000.png")
    return folder


def _linked_dataset(tmp_path: Path, target: Path) -> Path:
    ds = tmp_path / "ds"
    (ds / "sensors").mkdir(parents=True)
    (ds / "sensors" / "records_camera.txt").write_text("0, FL, FL/000.png\n")
    os.symlink(target, ds / "sensors" / "records_data")
    return ds


def _old_identity(path: Path) -> str:
    """The identity of releases before links were followed (trees without links)."""
    h = hashlib.sha256()
    for p in sorted(Path(d) / f for d, _, fs in os.walk(path) for f in fs):
        st = p.stat()
        h.update(str(p.relative_to(path)).encode())
        if p.suffix in (".txt", ".csv", ".json", ".toml"):
            h.update(p.read_bytes())
        else:
            h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:16]


def test_identity_follows_a_linked_image_folder_and_its_retargeting(tmp_path):
    a, b = _images(tmp_path / "imgsA", 10), _images(tmp_path / "imgsB", 200, size=12)
    ds = _linked_dataset(tmp_path, a)
    first = identity(ds)
    assert identity(ds) == first  # an unchanged tree: the same key
    (ds / "sensors" / "records_data").unlink()
    os.symlink(b, ds / "sensors" / "records_data")
    assert identity(ds) != first  # retargeted link: another key
    (ds / "sensors" / "records_data").unlink()
    os.symlink(a, ds / "sensors" / "records_data")
    assert identity(ds) == first  # back to the first target
    _images(a, 90, size=16)  # an image behind the link changed
    assert identity(ds) != first


def test_identity_of_a_link_cycle_ends_and_is_stable(tmp_path):
    imgs = _images(tmp_path / "imgs", 5)
    os.symlink("..", imgs / "FL" / "up")  # a cycle back to imgs
    ds = _linked_dataset(tmp_path, imgs)
    assert identity(ds) == identity(ds)


def test_identity_of_a_tree_without_links_is_that_of_earlier_releases(tmp_path):
    root = _images(tmp_path / "tree" / "sensors" / "records_data", 3).parent.parent
    (root / "sensors" / "records_camera.txt").write_text("0, FL, FL/000.png\n")
    _images(root / "sensors" / "records_data" / "SL", 4)
    assert identity(root) == _old_identity(root)


# --------------------------------------------------------------------------------------------
# 2. query features of another traverse with the same image names


@pytest.fixture(scope="module")
def same_names(tmp_path_factory) -> dict:
    """A mapping and a query traverse whose images have the same names (FL/000000.png ...),
    as synthetic traverses have; their features and the mapping's maps."""
    root = tmp_path_factory.mktemp("same_names")
    cams = {k: v for k, v in default_cameras(256, 192).items() if k in ("FL", "SL")}
    world = make_world(length_m=12.0, seed=5)
    m, q = root / "mapping", root / "query"
    make_traverse(m, world, np.arange(12) * 1.0, cameras=cams, gnss_sigma=None, seed=6)
    make_traverse(q, world, np.linspace(2.0, 8.0, 4) + 0.5, lateral=0.4, yaw_jitter_deg=1.0,
                  cameras=cams, gnss_sigma=1.0, seed=7)  # t0 = 0: the mapping's names
    map_h5 = features.extract_traverse(m, root / "features" / "mapping.h5", progress=False)
    q_h5 = features.extract_traverse(q, root / "features" / "query.h5", progress=False)
    mapping.build_maps(m, map_h5, root / "maps")
    return {"root": root, "mapping": m, "query": q, "map_h5": map_h5, "query_h5": q_h5,
            "maps": root / "maps"}


def _foreign_message(w: dict) -> str:
    with h5py.File(w["map_h5"], "r") as f:
        stored = f["FL/000000.png"].attrs["source"]
    img = w["query"] / "sensors" / "records_data" / "FL" / "000000.png"
    return (f"{w['map_h5']}: FL/000000.png: its features were extracted from another file: "
            f"stored source {stored} (size:mtime_ns), but the query image {img} is "
            f"{features.image_source(img)} (and 7 more query images); give the query's own "
            f"features (placecam features -t {w['query']} -o <file>)")


def test_the_mapping_features_passed_as_query_features_are_refused(same_names, tmp_path):
    w = same_names
    with pytest.raises(InputError) as exc:
        localize.localize_traverse(maps_dir=w["maps"], mapping_dir=w["mapping"],
                                   query_dir=w["query"], query_features=w["map_h5"],
                                   mapping_features=w["map_h5"], out=tmp_path / "r.parquet",
                                   progress=False)
    assert str(exc.value) == _foreign_message(w)
    assert not (tmp_path / "r.parquet").exists()


def test_the_cli_refuses_the_mapping_features_as_query_features(same_names, tmp_path, capsys):
    w = same_names
    err = _fail(["localize", "--maps-dir", w["maps"], "--mapping", w["mapping"], "--query",
                 w["query"], "--mapping-features", w["map_h5"], "--query-features",
                 w["map_h5"], "--out", tmp_path / "r.parquet"], capsys)
    assert err == f"error: {_foreign_message(w)}"


def test_the_query_own_features_localize_with_one_stat_per_image(same_names, tmp_path,
                                                                  monkeypatch):
    w = same_names
    calls = []
    real = features.image_source
    monkeypatch.setattr(features, "image_source", lambda p: calls.append(p) or real(p))
    df = localize.localize_traverse(maps_dir=w["maps"], mapping_dir=w["mapping"],
                                    query_dir=w["query"], query_features=w["query_h5"],
                                    mapping_features=w["map_h5"], out=tmp_path / "r.parquet",
                                    progress=False)
    assert len(calls) == 8  # 4 frames x 2 cameras, each checked once
    cams = df[df["camera"] != "gpnp"]
    assert len(cams) == 8 and cams["success"].all()
    assert cams["t_err_m"].median() < 0.05


# --------------------------------------------------------------------------------------------
# 3. a time tolerance with a frames table


TOLERANCE_MESSAGE = ("time_tolerance_us: is 5000, but the frames {} are a table, whose rows "
                     "are frames already: only a kapture folder's images are grouped by time "
                     "(give 0, or the query's kapture folder as the frames)")


def test_read_frames_refuses_a_tolerance_with_a_frames_table():
    frames = DATA / "training_frames.csv"
    with pytest.raises(InputError) as exc:
        read_frames(frames, 5000)
    assert str(exc.value) == TOLERANCE_MESSAGE.format(frames)
    assert len(read_frames(frames, 0)) == len(pd.read_csv(frames))


@pytest.fixture(scope="module")
def selection_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sel")
    main(["select", "--results", str(DATA / "training_results.csv"), "--frames",
          str(DATA / "training_frames.csv"), "--slice-m", "300", "--out", str(out)])
    return out


@pytest.mark.parametrize("command", ["select", "evaluate", "update", "arms"])
def test_select_evaluate_update_and_arms_refuse_a_tolerance_with_a_frames_table(
        command, selection_dir, tmp_path, capsys):
    res, fr = DATA / "query_results.csv", DATA / "query_frames.csv"
    argv = {
        "select": ["select", "--results", res, "--frames", fr, "--out", tmp_path / "s"],
        "evaluate": ["evaluate", "--results", res, "--frames", fr, "--selection",
                     selection_dir / "selection.json", "--out", tmp_path / "e"],
        "update": ["update", "--store", tmp_path / "store", "--results", res, "--frames", fr],
        "arms": ["arms", "--train-results", DATA / "training_results.csv", "--train-frames",
                 DATA / "training_frames.csv", "--query-results", res, "--query-frames", fr,
                 "--out", tmp_path / "a"],
    }[command]
    err = _fail([*argv, "--time-tolerance-us", "5000"], capsys)
    first = DATA / ("training_frames.csv" if command == "arms" else "query_frames.csv")
    assert err == f"error: {TOLERANCE_MESSAGE.format(first)}"


# --------------------------------------------------------------------------------------------
# 4. pairs files: a finite score; a byte-order mark is not part of a name


@pytest.mark.parametrize("score", ["nan", "inf", "-inf"])
def test_a_pairs_score_that_is_not_finite_is_an_error_naming_the_line(tmp_path, score):
    p = tmp_path / "pairs.txt"
    p.write_text(f"# query_image, map_image, score\nFL/1.png, FL/2.png, 0.5\n"
                 f"FL/1.png, FL/3.png, {score}\n")
    with pytest.raises(InputError) as exc:
        read_pairs(p)
    assert str(exc.value) == f"{p}: line 3: score '{score}' is not a finite number"


def test_a_byte_order_mark_is_not_part_of_the_first_name(tmp_path):
    kapture = tmp_path / "kapture_bom.txt"
    kapture.write_bytes(b"\xef\xbb\xbf# kapture format: 1.1\nFL/1.png, FL/2.png, 0.5\n")
    hloc = tmp_path / "hloc_bom.txt"
    hloc.write_bytes(b"\xef\xbb\xbfFL/1.png FL/2.png\nFL/1.png FL/3.png\n")
    assert read_pairs(kapture) == {"FL/1.png": [("FL/2.png", 0.5)]}
    assert read_pairs(hloc) == {"FL/1.png": [("FL/2.png", 1.0), ("FL/3.png", 0.5)]}
    poses = tmp_path / "poses_bom.txt"
    poses.write_bytes(b"\xef\xbb\xbfFL/1.png 1 0 0 0 0.5 0 0\n")
    assert list(read_hloc_poses(poses)) == ["FL/1.png"]
