"""Image retrieval for the coarse prior (placecam.localization.retrieval) on the synthetic world.

The world: the ``tiny`` scenario's designed urban street shortened to 30 m, 256x192 (about ten
seconds to render and extract), mapping and query traverses, SIFT features. Each query image
is looked up among the map images of its own camera (the paper's rule). A random pick of one
of those lands within 10 m of the query camera for 27.5 % of the 120 query images (within 5 m
for 15 %); measured with seed 0, the top-ranked image: VLAD 91.7 % (5 m: 87.5 %), COLMAP's
vocabulary tree 90.0 % (5 m: 82.5 %); among the top 5, 98.3 % and 100 % within 10 m.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from placecam import features
from placecam.data.kapture_io import read_traverse
from placecam.errors import InputError
from placecam.localization import retrieval
from placecam.localization.retrieval import (
    GlobalFeatureIndex,
    build_index,
    cached_index,
    load_index,
    read_global_features,
    retrieval_recall,
)

TREE = {"method": "vocab_tree", "num_train": 30_000, "vocab_tree": {"num_visual_words": 512}}
QUICK = {"num_words": 16, "num_train": 5000, "pca_dim": None}  # where only the file matters


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict:
    from placecam.synth import generate

    root = tmp_path_factory.mktemp("retrieval_world")
    data = generate(root / "data", "tiny", seed=0, length_m=30, size=(256, 192),
                    traverses=["mapping", "query"], progress=False, workers=2)
    h5 = {t: features.extract_traverse(data[t], root / f"{t}.h5", workers=2, progress=False)
          for t in ("mapping", "query")}

    def images(tr):
        return [(n, c, fr.cam_from_world[c].center) for fr in tr.frames
                for c, n in sorted(fr.images.items())]

    m = images(read_traverse(data["mapping"]))
    q = images(read_traverse(data["query"]))
    with h5py.File(h5["query"], "r") as f:
        qdesc = {n: f[n]["descriptors"][()] for n, _, _ in q}
    return {"root": root, "data": data, "h5": h5, "names": [n for n, _, _ in m],
            "cams": np.array([c for _, c, _ in m]), "centers": np.array([x for _, _, x in m]),
            "queries": q, "qdesc": qdesc}


@pytest.fixture(scope="module")
def vlad_index(world):
    return build_index(world["h5"]["mapping"], world["names"])


@pytest.fixture(scope="module")
def tree_index(world):
    return build_index(world["h5"]["mapping"], world["names"], TREE)


def top_centers(index, world, qdesc=None, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Per query image: the centres of its top-k map images of its own camera [N x k x 3]
    (NaN where fewer), and its true centre [N x 3]."""
    queries = world["queries"]
    qdesc = qdesc or world["qdesc"]
    got = np.full((len(queries), k, 3), np.nan)
    for i, (name, cam, _c) in enumerate(queries):
        rows, _ = index.query(qdesc[name], k, among=np.flatnonzero(world["cams"] == cam))
        got[i, :len(rows)] = world["centers"][rows]
    return got, np.array([c for _, _, c in queries])


# ------------------------------------------------------------------------------ retrieval works

def test_vlad_retrieves_a_map_image_within_10_m_for_most_query_images(world, vlad_index):
    got, true = top_centers(vlad_index, world, k=5)
    r = retrieval_recall(true, got, ks=(1, 5), radii=(5.0, 10.0))
    assert r["images"] == 120
    assert r["recall@1_10m"] >= 0.85 and r["recall@1_5m"] >= 0.8, r
    assert r["recall@5_10m"] >= 0.95, r


def test_vocabulary_tree_retrieves_a_map_image_within_10_m_for_most_query_images(
        world, tree_index):
    got, true = top_centers(tree_index, world, k=5)
    r = retrieval_recall(true, got, ks=(1, 5), radii=(5.0, 10.0))
    assert r["recall@1_10m"] >= 0.85 and r["recall@1_5m"] >= 0.75, r
    assert r["recall@5_10m"] >= 0.95, r


def test_among_restricts_the_answer_to_the_candidates_in_score_order(world, vlad_index):
    name, cam, _ = world["queries"][40]
    pool = np.flatnonzero(world["cams"] == cam)
    rows, scores = vlad_index.query(world["qdesc"][name], len(pool), among=pool)
    assert sorted(rows) == sorted(pool) and np.all(np.diff(scores) <= 0)
    some = pool[::3]
    sub, sub_scores = vlad_index.query(world["qdesc"][name], 4, among=some)
    assert set(sub) <= set(some) and len(sub) == 4
    assert list(sub) == [r for r in rows if r in set(some)][:4]  # the same order as all
    np.testing.assert_allclose(sub_scores, scores[np.isin(rows, some)][:4], rtol=1e-6)


def test_a_query_without_descriptors_retrieves_nothing(vlad_index):
    rows, scores = vlad_index.query(np.zeros((0, 128), np.uint8), 5)
    assert rows.shape == (0,) and scores.shape == (0,)


def test_learned_float_descriptors_are_indexed_by_vlad_and_refused_by_the_vocabulary_tree(
        world, tmp_path):
    # 64-d float descriptors of unit length (as XFeat's): a fixed projection of the SIFT ones
    proj = np.random.default_rng(0).standard_normal((128, 64)).astype(np.float32)

    def learned(d):
        x = d.astype(np.float32) @ proj
        return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-9)

    path = tmp_path / "learned.h5"
    with h5py.File(world["h5"]["mapping"], "r") as src, h5py.File(path, "w") as f:
        f.attrs.update({"extractor": "kapture:proj64", "descriptor_dtype": "float32",
                        "descriptor_dim": 64, "placecam_features": 1})
        for n in world["names"]:
            ft = features.read_features(src, n)
            features.write_features(f, n, {**ft, "descriptors": learned(ft["descriptors"])})
    index = build_index(path, world["names"])
    qdesc = {n: learned(d) for n, d in world["qdesc"].items()}
    got, true = top_centers(index, world, qdesc=qdesc)
    assert retrieval_recall(true, got, ks=(1,))["recall@1_10m"] >= 0.8  # measured 88.3 %
    with pytest.raises(InputError, match="128-d or 32-d"):
        build_index(path, world["names"], {"method": "vocab_tree"})
    with pytest.raises(InputError, match="64-d float32"):  # SIFT query, learned map
        index.query(world["qdesc"][world["queries"][0][0]], 3)


# ------------------------------------------------------------------------ save, load, staleness

@pytest.mark.parametrize("which", ["vlad", "vocab_tree"])
def test_a_saved_index_answers_exactly_as_the_built_one(world, vlad_index, tree_index, which,
                                                        tmp_path):
    index = vlad_index if which == "vlad" else tree_index
    loaded = load_index(index.save(tmp_path / "index.h5"))
    assert loaded.names == index.names and loaded.method == which
    for name, cam, _ in world["queries"][::12]:
        pool = np.flatnonzero(world["cams"] == cam)
        a = index.query(world["qdesc"][name], 5, among=pool)
        b = loaded.query(world["qdesc"][name], 5, among=pool)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def test_a_stale_index_is_rebuilt_and_a_current_one_reused(world, tmp_path):
    h5 = tmp_path / "mapping.h5"
    h5.write_bytes(Path(world["h5"]["mapping"]).read_bytes())
    path = tmp_path / "retrieval_index.h5"
    names, conf = world["names"], QUICK
    cached_index(path, h5, names, conf)
    built = path.stat().st_mtime_ns
    again = cached_index(path, h5, names, conf)
    assert path.stat().st_mtime_ns == built and again.stale_reason(h5, names, conf) is None
    assert again.stale_reason(h5, names, {**conf, "num_words": 8}) == "other retrieval options"
    assert again.stale_reason(h5, names[:-1], conf) == "other map images"
    st = h5.stat()
    os.utime(h5, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the features file changed
    assert "changed" in again.stale_reason(h5, names, conf)
    cached_index(path, h5, names, conf)
    rebuilt = path.stat().st_mtime_ns
    assert rebuilt != built and load_index(path).stale_reason(h5, names, conf) is None
    path.write_bytes(b"not an index")  # unreadable: rebuilt, not an error
    assert cached_index(path, h5, names, conf).stale_reason(h5, names, conf) is None


def test_map_images_without_features_are_an_error_naming_them(world):
    with pytest.raises(InputError, match=r"2 map images have no features.*XX/000001\.jpg"):
        build_index(world["h5"]["mapping"], [*world["names"], "XX/000001.jpg", "XX/2.jpg"])


def test_an_unknown_method_is_an_error_naming_the_option(world):
    with pytest.raises(InputError, match="localize.retrieval.method.*vlad, vocab_tree"):
        build_index(world["h5"]["mapping"], world["names"], {"method": "netvlad"})


# ------------------------------------------------------------------ kapture global features

def write_global(src: Path, dst: Path, vectors: dict[str, np.ndarray], gtype: str = "vlad",
                 dim: int | None = None) -> Path:
    """A copy of kapture dataset ``src`` (its sensors and records) with ``vectors`` as global
    features of ``gtype``, written through kapture's API."""
    import kapture
    from kapture.io.csv import kapture_from_dir, kapture_to_dir
    from kapture.io.features import get_global_features_fullpath, image_global_features_to_file

    kd = kapture_from_dir(str(src), skip_list=[kapture.Trajectories, kapture.RecordsGnss,
                                               kapture.Rigs])
    dim = dim or len(next(iter(vectors.values())))
    kd.global_features = {gtype: kapture.GlobalFeatures(gtype, np.float32, dim, "L2",
                                                        set(vectors))}
    kapture_to_dir(str(dst), kd)
    for name, v in vectors.items():
        image_global_features_to_file(get_global_features_fullpath(gtype, str(dst), name),
                                      np.asarray(v, np.float32).reshape(1, -1))
    return dst


@pytest.fixture(scope="module")
def global_sets(world, vlad_index, tmp_path_factory) -> dict:
    """The mapping and query datasets with their VLAD vectors as kapture global features."""
    root = tmp_path_factory.mktemp("global")
    mvec = dict(zip(world["names"], vlad_index.model.db, strict=True))
    qvec = {n: vlad_index.model.encode(d) for n, d in world["qdesc"].items()}
    return {"mapping": write_global(world["data"]["mapping"], root / "mapping", mvec),
            "query": write_global(world["data"]["query"], root / "query", qvec),
            "mvec": mvec, "qvec": qvec, "root": root}


def test_kapture_global_features_retrieve_what_the_vlad_index_retrieves(
        world, vlad_index, global_sets):
    names, vecs, metric = read_global_features(global_sets["mapping"], "vlad")
    dim = vlad_index.model.db.shape[1]  # PCA: at most 512, fewer with fewer map images
    assert metric == "L2" and vecs.dtype == np.float32 and vecs.shape == (len(world["names"]), dim)
    assert names == sorted(world["names"])
    norms = dict(zip(names, np.linalg.norm(vecs, axis=1), strict=True))
    norms = np.array([norms[n] for n in world["names"]])
    np.testing.assert_allclose(norms[vlad_index.valid], 1.0, atol=1e-5)
    assert (norms[~vlad_index.valid] == 0).all()  # map images without keypoints (blank walls)
    gindex = GlobalFeatureIndex.from_kapture(global_sets["mapping"], names=world["names"])
    assert gindex.gtype == "vlad" and gindex.names == world["names"]
    qnames, qvecs = gindex.read_queries(global_sets["query"])
    qrow = {n: i for i, n in enumerate(qnames)}
    same = 0
    for name, cam, _ in world["queries"]:
        pool = np.flatnonzero(world["cams"] == cam)
        g, _ = gindex.query(qvecs[qrow[name]], 5, among=pool)
        v, _ = vlad_index.query(world["qdesc"][name], 5, among=pool)
        same += int(g[0] == v[0])
    assert same >= 0.97 * len(world["queries"])
    got, true = top_centers(gindex, world, qdesc={n: qvecs[qrow[n]] for n in qnames})
    assert retrieval_recall(true, got, ks=(1,))["recall@1_10m"] >= 0.85


def test_global_features_of_another_dimension_in_the_query_are_an_error(global_sets, world):
    dim = len(next(iter(global_sets["qvec"].values())))
    short = {n: v[:100] for n, v in global_sets["qvec"].items()}
    q = write_global(world["data"]["query"], global_sets["root"] / "query_100", short)
    gindex = GlobalFeatureIndex.from_kapture(global_sets["mapping"])
    with pytest.raises(InputError, match=rf"global_features/vlad: .*100-d here but {dim}-d in "
                                         r"the mapping dataset.*FL/"):
        gindex.read_queries(q)
    with pytest.raises(InputError, match=f"100-d, the map's {dim}-d"):
        gindex.query(short[next(iter(short))], 3)


def test_global_features_for_images_the_dataset_does_not_record_are_an_error(global_sets,
                                                                                world):
    extra = {**global_sets["qvec"], "FL/999999.jpg": global_sets["qvec"][world["queries"][0][0]]}
    q = write_global(world["data"]["query"], global_sets["root"] / "query_extra", extra)
    with pytest.raises(InputError, match=r"global_features/vlad: global features for 1 images "
                                         r"the dataset does not record \(FL/999999\.jpg\)"):
        read_global_features(q)


def test_images_without_global_features_are_an_error_naming_a_few(global_sets, world):
    vec = dict(global_sets["qvec"])
    dropped = sorted(vec)[:5]
    for n in dropped:
        del vec[n]
    q = write_global(world["data"]["query"], global_sets["root"] / "query_missing", vec)
    with pytest.raises(InputError, match=rf"5 images have no global features "
                                         rf"\({dropped[0]}, {dropped[1]}, {dropped[2]}, \.\.\.\)"):
        read_global_features(q, "vlad")
    with pytest.raises(InputError, match="no global features of type 'netvlad'.*vlad"):
        read_global_features(global_sets["mapping"], "netvlad")


def test_a_global_features_file_of_the_wrong_size_is_an_error_naming_it(global_sets, world):
    vec = {n: v for n, v in global_sets["qvec"].items()}
    q = write_global(world["data"]["query"], global_sets["root"] / "query_bad", vec)
    from kapture.io.features import get_global_features_fullpath

    bad = Path(get_global_features_fullpath("vlad", str(q), sorted(vec)[3]))
    bad.write_bytes(bad.read_bytes()[:-4])  # one float short
    with pytest.raises(InputError, match=rf"{bad.name}: unreadable as {len(vec[sorted(vec)[3]])} "
                                         "values of float32"):
        read_global_features(q)
    assert retrieval.global_feature_types(q) == ["vlad"]
    assert retrieval.global_feature_types(world["data"]["query"]) == []


# ------------------------------------------------------------------------------ the measure

def test_retrieval_recall_counts_a_map_image_within_the_radius_among_the_first_k():
    q = np.zeros((4, 3))
    got = np.array([
        [[3.0, 0, 0], [30.0, 0, 0]],  # first within 10 m
        [[12.0, 0, 0], [9.0, 0, 0]],  # second within 10 m, first within 25 m
        [[0, 26.0, 0], [np.nan] * 3],  # none within 25 m, one retrieved
        [[np.nan] * 3, [np.nan] * 3],  # nothing retrieved: never recalled
    ])
    r = retrieval_recall(q, got, ks=(1, 2), radii=(10, 25))
    assert r == {"images": 4.0, "recall@1_10m": 0.25, "recall@1_25m": 0.5,
                 "recall@2_10m": 0.5, "recall@2_25m": 0.5}
    with pytest.raises(InputError, match="recall@5 needs 5 retrieved images"):
        retrieval_recall(q, got, ks=(5,))
