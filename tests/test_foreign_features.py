"""Local features from other tools (issue 15, item 4): kapture local features of every
descriptor family and hloc's features and matches files, imported into placecam's layout,
matched with the matcher that fits the descriptor (``auto``) and localized against maps built
from them, to the accuracy of placecam's own SIFT on the same images.

The foreign features are written the way their tools write them (kapture through kapture's
own API, hloc with h5py as hloc's extract_features and match_features do) from placecam's SIFT
on the rendered street: the float families are the unit SIFT descriptors through a fixed
random orthonormal embedding into 128, 256 and 512 dimensions, as float32 (float16 for hloc's
``as_half``), so their cosine similarities are SIFT's and they genuinely match.
"""

from __future__ import annotations

import functools

import h5py
import numpy as np
import pandas as pd
import pytest

from kapture_fixtures import default_cameras, make_dataset
from placecam import features, localize, mapping
from placecam.errors import InputError
from placecam.importers import local_features as lf
from placecam.localization import matching
from placecam.utils.parallel import single_blas_thread

# kapture type -> (descriptor dtype, dimension, keypoint columns written)
FAMILIES = {"sift": (np.uint8, 128, 4), "r2d2": (np.float32, 128, 3),
            "superpoint": (np.float32, 256, 2), "d2net": (np.float32, 512, 3)}
HLOC_DIR = "sensors/records_data/"  # hloc's image names are paths under its image folder


@functools.cache
def _embedding(dim: int, seed: int = 7) -> np.ndarray:
    """[128 x dim] with orthonormal rows: unit SIFT @ E keeps every cosine similarity."""
    q = np.linalg.qr(np.random.default_rng(seed).standard_normal((dim, 128)))[0]
    return q.T


def _family_descriptors(d: np.ndarray, family: str) -> np.ndarray:
    dtype, dim, _ = FAMILIES[family]
    if dtype == np.uint8:
        return d
    return (matching.normalize_descriptors(d) @ _embedding(dim)).astype(np.float32)


def _placecam_features(h5) -> dict[str, dict]:
    with h5py.File(h5, "r") as f:
        return {n: features.read_features(f, n) for n in features.list_images(f)}


def write_kapture_features(root, feats: dict[str, dict], family: str, dtype=None,
                           dim=None, edit=None) -> None:
    """kapture local features of ``family`` for ``feats`` (name -> placecam features) into
    the kapture folder ``root``, through kapture's API; ``dtype``/``dim`` override what
    descriptors.txt declares and ``edit(name, k, d)`` changes an image's arrays."""
    import kapture
    from kapture.io.csv import descriptors_to_file, get_feature_csv_fullpath, keypoints_to_file
    from kapture.io.features import (
        get_descriptors_fullpath,
        get_keypoints_fullpath,
        image_descriptors_to_file,
        image_keypoints_to_file,
    )

    ddt, ddim, kcols = FAMILIES[family]
    kps = kapture.Keypoints(family, np.float32, kcols)
    dsc = kapture.Descriptors(family, dtype or ddt, dim or ddim, family, "L2")
    for name, ft in feats.items():
        k = np.concatenate([ft["keypoints"], ft["scales"][:, None], ft["orientations"][:, None]],
                           1)[:, :kcols].astype(np.float32)
        d = _family_descriptors(ft["descriptors"], family)
        if edit is not None:
            k, d = edit(name, k, d)
        image_keypoints_to_file(get_keypoints_fullpath(family, str(root), name), k)
        image_descriptors_to_file(get_descriptors_fullpath(family, str(root), name), d)
        kps.add(name)
        dsc.add(name)
    keypoints_to_file(get_feature_csv_fullpath(kapture.Keypoints, family, str(root)), kps)
    descriptors_to_file(get_feature_csv_fullpath(kapture.Descriptors, family, str(root)), dsc)


def write_hloc_features(path, per_folder: dict[str, dict[str, dict]], family: str) -> None:
    """An hloc features file as hloc's extract_features writes it with ``as_half``: one group
    per image path (nested at '/'), keypoints with the first pixel's centre at (0, 0),
    descriptors [D x N], scores, image_size, every float array float16."""
    with h5py.File(path, "w") as f:
        for folder, feats in per_folder.items():
            for name, ft in feats.items():
                g = f.create_group(f"{folder}/{HLOC_DIR}{name}")
                n = len(ft["keypoints"])
                g.create_dataset("keypoints", data=(ft["keypoints"] - 0.5).astype(np.float16))
                g.create_dataset("descriptors",
                                 data=_family_descriptors(ft["descriptors"], family).T
                                 .astype(np.float16))
                g.create_dataset("scores", data=np.linspace(1, 0, n).astype(np.float16))
                g.create_dataset("image_size", data=np.array(ft["image_size"]))
                g["keypoints"].attrs["uncertainty"] = 1.0


def _localize(root, tag: str, m, q, map_h5, query_h5, conf=None) -> pd.DataFrame:
    mapping.build_maps(m, map_h5, root / f"maps_{tag}", conf=conf)
    return localize.localize_traverse(
        maps_dir=root / f"maps_{tag}", query_dir=q, out=root / f"results_{tag}.parquet",
        mapping_dir=m, mapping_features=map_h5, query_features=query_h5, conf=conf,
        gpnp=False, progress=False, write_kapture=False)


def _recall(df: pd.DataFrame) -> float:
    """% of camera rows within (0.25 m, 2 deg)."""
    return 100.0 * float((df.success & (df.t_err_m < 0.25) & (df.r_err_deg < 2.0)).mean())


def _values(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=["runtime_s"]).reset_index(drop=True)


@pytest.fixture(scope="module", autouse=True)
def _one_blas_thread():
    """The embeddings and renders are small matrices: one BLAS thread, as the stages use (many
    threads on a busy 2-core machine made this file 5x slower)."""
    with single_blas_thread():
        yield


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """Two cameras (FL, SL) of a rig at 256x192, 10 mapping and 5 query frames; placecam's
    SIFT, its maps and the query's results (the reference), and every kapture family written
    into both traverses."""
    root = tmp_path_factory.mktemp("foreign")
    cams = {k: v for k, v in default_cameras(256, 192).items() if k in ("FL", "SL")}
    m, q = make_dataset(root, n_map=10, n_query=5, cameras=cams, rig=True, seed=3)
    h5 = {t: features.extract_traverse(d, root / "features" / f"{t}.h5", progress=False)
          for t, d in (("mapping", m), ("query", q))}
    feats = {t: _placecam_features(p) for t, p in h5.items()}
    for family in FAMILIES:
        write_kapture_features(m, feats["mapping"], family)
        write_kapture_features(q, feats["query"], family)
    ref = _localize(root, "placecam", m, q, h5["mapping"], h5["query"])
    return {"root": root, "mapping": m, "query": q, "h5": h5, "feats": feats, "ref": ref}


def _import_kapture(street, family: str):
    root = street["root"]
    return [lf.import_kapture_features(street[t], root / "features" / f"{family}_{t}.h5",
                                       descriptors_type=family) for t in ("mapping", "query")]


def test_placecam_sift_localizes_every_query_image_to_centimetres(street):
    ref = street["ref"]
    assert len(ref) == 10 and _recall(ref) == 100.0  # 5 frames x 2 cameras
    assert ref["t_err_m"].median() < 0.02 and ref["r_err_deg"].median() < 0.1


def test_kapture_sift_uint8_features_localize_exactly_as_placecam_sift(street):
    map_h5, query_h5 = _import_kapture(street, "sift")
    with h5py.File(map_h5, "r") as f:
        a = dict(f.attrs)
        ft = features.read_features(f, "FL/000003.png")
    assert (a["extractor"], a["descriptor_dtype"], a["descriptor_dim"], a["descriptor_type"],
            a["descriptor_family"]) == ("kapture:sift/sift", "uint8", 128, "sift", "sift-like")
    ref = street["feats"]["mapping"]["FL/000003.png"]
    assert np.array_equal(ft["keypoints"], ref["keypoints"])
    assert np.array_equal(ft["descriptors"], ref["descriptors"])
    assert matching.resolve_matcher(matching.matcher_defaults(), ft) == "nn-ratio"
    df = _localize(street["root"], "kapture_sift", street["mapping"], street["query"], map_h5,
                   query_h5)
    pd.testing.assert_frame_equal(_values(df), _values(street["ref"]))


@pytest.mark.parametrize("family", ["r2d2", "superpoint", "d2net"])
def test_learned_float_descriptors_of_each_family_match_by_mutual_nn_and_localize_as_sift(
        street, family):
    map_h5, query_h5 = _import_kapture(street, family)
    _, dim, _ = FAMILIES[family]
    with h5py.File(query_h5, "r") as f:
        a = dict(f.attrs)
        ft = features.read_features(f, "SL/001002.png")
    assert (a["descriptor_dtype"], a["descriptor_dim"], a["descriptor_family"]) == (
        "float32", dim, "learned")
    assert ft["descriptors"].dtype == np.float32 and ft["descriptors"].shape[1] == dim
    pm = matching.PairMatcher(matching.matcher_defaults(), ft["extractor"], "localize.matcher")
    pm.prepare(ft)
    assert pm.resolved == "nn-mutual"
    df = _localize(street["root"], f"kapture_{family}", street["mapping"], street["query"],
                   map_h5, query_h5)
    ref = street["ref"]
    # measured: 100 % for every family, median 5.0 mm / 0.025 deg (SIFT + ratio test: 6.6 mm)
    assert _recall(df) == _recall(ref) == 100.0
    assert df["t_err_m"].median() <= ref["t_err_m"].median() + 0.005
    assert df["r_err_deg"].median() <= ref["r_err_deg"].median() + 0.05
    assert (df["num_inliers"] >= 100).all()


def test_hloc_superpoint_like_features_import_in_colmaps_convention_and_localize(street):
    root = street["root"]
    hloc_h5 = root / "hloc" / "feats-superpoint-n4096-r1024.h5"
    hloc_h5.parent.mkdir(exist_ok=True)
    write_hloc_features(hloc_h5, {"mapping": street["feats"]["mapping"],
                                  "query": street["feats"]["query"]}, "superpoint")
    out = {t: lf.import_hloc_features(hloc_h5, root / "features" / f"hloc_{t}.h5",
                                      dataset=street[t], strip_prefix=f"{t}/{HLOC_DIR}")
           for t in ("mapping", "query")}
    with h5py.File(out["mapping"], "r") as f:
        a = dict(f.attrs)
        assert len(features.list_images(f)) == len(street["feats"]["mapping"])  # not the query's
        ft = features.read_features(f, "FL/000003.png")
    assert (a["extractor"], a["descriptor_dtype"], a["descriptor_dim"], a["descriptor_family"]
            ) == ("hloc:feats-superpoint-n4096-r1024", "float16", 256, "learned")
    ref = street["feats"]["mapping"]["FL/000003.png"]
    # hloc's (0, 0) pixel centre + 0.5 = placecam's, to float16's rounding (<= 1/16 px < 256 px)
    assert np.abs(ft["keypoints"] - ref["keypoints"]).max() <= 0.0625
    assert ft["descriptors"].shape == (len(ref["keypoints"]), 256)
    assert ft["image_size"] == (256, 192) and ft["scores"][0] == 1.0
    df = _localize(root, "hloc", street["mapping"], street["query"], out["mapping"],
                   out["query"])
    ref_df = street["ref"]
    assert _recall(df) == _recall(ref_df) == 100.0
    assert df["t_err_m"].median() <= ref_df["t_err_m"].median() + 0.005


def test_hloc_matches_of_both_key_formats_read_back_as_a_query_to_map_pairs_prior(street,
                                                                                   tmp_path):
    fm, fq = street["feats"]["mapping"], street["feats"]["query"]
    queries = ["FL/001000.png", "SL/001004.png"]
    maps = ["FL/000002.png", "FL/000003.png", "SL/000008.png", "SL/000009.png"]
    want, path = {}, tmp_path / "matches.h5"
    with h5py.File(path, "w") as f:
        for k, (qn, mn) in enumerate((a, b) for a in queries for b in maps):
            m = matching.match_descriptors(fq[qn]["descriptors"], fm[mn]["descriptors"])
            h0, h1 = f"query/{HLOC_DIR}{qn}", f"mapping/{HLOC_DIR}{mn}"
            key = lf.names_to_pair(h0, h1) if k % 2 else lf.names_to_pair_old(h0, h1)
            m0 = np.full(len(fq[qn]["keypoints"]), -1, np.int16)
            m0[m[:, 0]] = m[:, 1]
            g = f.create_group(key)
            g.create_dataset("matches0", data=m0)
            g.create_dataset("matching_scores0", data=(m0 >= 0).astype(np.float16) * 0.5)
            want[(qn, mn)] = m
    names = [f"query/{HLOC_DIR}{n}" for n in fq] + [f"mapping/{HLOC_DIR}{n}" for n in fm]
    got = lf.read_hloc_matches(path, names, prefixes=[(f"query/{HLOC_DIR}", ""),
                                                       (f"mapping/{HLOC_DIR}", "")])
    assert sorted(got.pairs) == sorted(want) and len(got.pairs) == 8
    for pair, m in want.items():
        assert np.array_equal(got.matches[pair], m) and got.matches[pair].dtype == np.int64
        assert (got.scores[pair] == 0.5).all()
    # measured: 123-177 ratio-test matches with the same camera's map images, 26-31 across
    prior = got.candidates(queries, min_matches=50)
    assert set(prior["FL/001000.png"]) == {"FL/000002.png", "FL/000003.png"}
    assert set(prior["SL/001004.png"]) == {"SL/000008.png", "SL/000009.png"}
    every = got.candidates(queries)["FL/001000.png"]
    counts = [len(want[("FL/001000.png", n)]) for n in every]
    assert len(every) == 4 and counts == sorted(counts, reverse=True) and counts[1] >= 100
    with pytest.raises(InputError, match=r"matches\.h5: .*: a pair of images that are not "
                                         r"among the features' names"):
        lf.read_hloc_matches(path, names[:3])


@pytest.mark.parametrize("dtype,dsize,sift_names,extractor,want", [
    (np.uint8, 128, None, "sift", "nn-ratio"),                 # placecam's own SIFT
    (np.float32, 128, None, "hloc:feats-sift", "nn-ratio"),    # hloc's RootSIFT
    (np.float32, 128, None, "kapture:r2d2/r2d2", "nn-mutual"),
    (np.float16, 256, None, "hloc:feats-superpoint-n4096-r1024", "nn-mutual"),
    (np.float32, 64, None, "xfeat", "nn-mutual"),
    (np.float32, 128, ["sift", "sosnet"], "hloc:feats-sosnet", "nn-ratio"),  # configurable
])
def test_the_auto_matcher_resolves_by_dtype_dimension_and_source(dtype, dsize, sift_names,
                                                                   extractor, want):
    conf = matching.matcher_defaults()
    if sift_names:
        conf["auto"]["sift_names"] = sift_names
    feats = {"descriptors": np.zeros((3, dsize), dtype), "extractor": extractor}
    assert matching.resolve_matcher(conf, feats) == want


def test_auto_options_choose_each_familys_matcher_and_are_checked():
    conf = matching.matcher_defaults()
    conf["auto"]["learned"] = "nn-ratio"
    feats = {"descriptors": np.eye(4, 256, dtype=np.float32), "extractor": "kapture:sp/sp"}
    pm = matching.PairMatcher(conf, "kapture:sp/sp")
    a = pm.prepare(feats)
    assert pm.resolved == "nn-ratio" and len(pm.match(a, a)) == 4
    conf["auto"]["learned"] = "lightglue"
    with pytest.raises(InputError, match=r"^localize\.auto\.learned: must be one of nn-ratio, "
                                         r"nn-mutual, got 'lightglue'$"):
        matching.PairMatcher(conf, "kapture:sp/sp", "localize.matcher")
    pm = matching.PairMatcher(matching.matcher_defaults(), "kapture:x/x", "localize.matcher")
    sift = pm.prepare({"descriptors": np.zeros((2, 128), np.uint8)})
    learned = pm.prepare(feats)
    with pytest.raises(InputError, match=r"^localize\.matcher: descriptors of two families "
                                         r"cannot be matched \(nn-ratio for one image, "
                                         r"nn-mutual for the other\)$"):
        pm.match(sift, learned)


# --------------------------------------------------------------------------------------------
# Bad input: each a clear error naming the file and the image.

def _bad_kapture(street, tmp_path, **kw):
    one = {n: f for n, f in street["feats"]["mapping"].items() if n == "FL/000001.png"}
    write_kapture_features(tmp_path / "bad", one, kw.pop("family", "r2d2"), **kw)
    return lambda: lf.import_kapture_features(tmp_path / "bad", tmp_path / "out.h5",
                                              dataset=street["mapping"])


@pytest.mark.parametrize("kw,message", [
    ({"family": "superpoint", "dim": 128},  # 256-d descriptors, 128 declared
     r"keypoints but \d+ descriptors of dimension 128: the file holds 256 values per keypoint, "
     r"descriptors\.txt declares a dimension of 128"),
    ({"family": "r2d2", "dim": 100},
     r"bytes are not whole descriptors of 100 x float32 \(400 bytes each, as descriptors\.txt "
     r"declares\)"),
    ({"edit": lambda n, k, d: (k, d[:-1])}, r"(\d+) keypoints but \d+ descriptors of dimension"),
])
def test_kapture_descriptors_that_break_their_declaration_are_an_error_naming_file_and_image(
        street, tmp_path, kw, message):
    run = _bad_kapture(street, tmp_path, **kw)
    with pytest.raises(InputError, match=message) as exc:
        run()
    assert str(exc.value).startswith(str(tmp_path / "bad" / "reconstruction" / "descriptors"))
    assert ".desc: FL/000001.png: " in str(exc.value)
    assert not (tmp_path / "out.h5").exists() and not (tmp_path / "out.h5.tmp").exists()


def test_kapture_features_of_an_image_not_in_the_dataset_are_an_error(street, tmp_path):
    ft = street["feats"]["mapping"]["FL/000001.png"]
    write_kapture_features(tmp_path / "bad", {"FL/000001.png": ft, "FL/099999.png": ft}, "r2d2")
    with pytest.raises(InputError, match=r"r2d2/FL/099999\.png\.kpt: FL/099999\.png: features "
                                         r"for an image that is not in the dataset .*mapping"):
        lf.import_kapture_features(tmp_path / "bad", tmp_path / "out.h5",
                                   dataset=street["mapping"])
    out = lf.import_kapture_features(tmp_path / "bad", tmp_path / "out.h5",  # a merged kapture
                                     dataset=street["mapping"], skip_other_images=True)
    with h5py.File(out, "r") as f:
        listed = features.list_images(f)
    assert len(listed) == 20 and "FL/099999.png" not in listed and listed["FL/000001.png"] is None
    assert listed["FL/000002.png"] == "no kapture features of type r2d2/r2d2"


def test_several_kapture_types_need_one_chosen(street, tmp_path):
    with pytest.raises(InputError, match=r"several descriptor types: d2net, r2d2, sift, "
                                         r"superpoint; choose one \(--type"):
        lf.import_kapture_features(street["mapping"], tmp_path / "out.h5")


def test_hloc_files_that_do_not_fit_the_dataset_are_an_error_naming_the_image(street, tmp_path):
    one = {"FL/000001.png": street["feats"]["mapping"]["FL/000001.png"]}
    path = tmp_path / "feats.h5"
    write_hloc_features(path, {"mapping": one}, "superpoint")
    hname = f"mapping/{HLOC_DIR}FL/000001.png"
    with pytest.raises(InputError, match=rf"feats\.h5: {hname}: features for an image that is "
                                         r"not in the dataset .*--strip-prefix"):
        lf.import_hloc_features(path, tmp_path / "out.h5", dataset=street["mapping"])
    with h5py.File(path, "a") as f:  # descriptors stored [N x D], not hloc's [D x N]
        d = f[hname]["descriptors"][()]
        del f[hname]["descriptors"]
        f[hname].create_dataset("descriptors", data=d.T)
    with pytest.raises(InputError, match=rf"feats\.h5: {hname}: \d+ keypoints but descriptors "
                                         r"of shape .* \(they look \[N x D\]: hloc stores"):
        lf.import_hloc_features(path, tmp_path / "out.h5", dataset=street["mapping"],
                                strip_prefix=f"mapping/{HLOC_DIR}")


def test_the_import_command_writes_the_file_and_names_the_matcher(street, tmp_path):
    import typer
    from typer.testing import CliRunner

    from placecam.commands.import_features import register

    app = typer.Typer()
    register(app)
    app.command("other")(lambda: None)  # a group of two, as `placecam import` is
    out = tmp_path / "d2net.h5"
    r = CliRunner().invoke(app, ["features", "--kapture", str(street["query"]), "--type",
                                 "d2net", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "10 images (0 without features), kapture:d2net/d2net descriptors float32 x 512 " \
           "(learned: the auto matcher uses nn-mutual)" in r.output
    r = CliRunner().invoke(app, ["features", "--out", str(out)])
    assert isinstance(r.exception, InputError)
    assert str(r.exception) == "--kapture: give one of --kapture DIR or --hloc FILE.h5"
