"""Image retrieval for the coarse prior: which map images look like a query image.

Two sources of similarity, one query interface (``query(descriptors, k, among=None) ->
(indices into names [M], scores [M])``, best first; ``among`` restricts the answer to some
map images, e.g. one camera's or the GNSS neighbours):

:class:`RetrievalIndex`
    built from the mapping traverse's own local features (placecam's features HDF5, SIFT or
    learned float descriptors); nothing is downloaded. ``method``:

    ``vlad`` (default)
        VLAD (Jegou et al. 2010) over a k-means codebook of ``num_words`` words trained on a
        seeded sample of the mapping descriptors (SIFT as RootSIFT); per word the residual sum,
        intra-normalized (Arandjelovic & Zisserman 2013), signed square root, L2; projected on
        the ``pca_dim`` principal axes of the map's vectors (optionally whitened) and
        L2-normalized again; scored by cosine similarity.
    ``vocab_tree``
        COLMAP's visual index (``pycolmap.VisualIndex``: a faiss k-means vocabulary with
        Hamming embedding and IDF weighting, Schoenberger et al. ACCV 2016) trained on the same
        sample; 128-d or 32-d descriptors only (COLMAP's two instantiations). pycolmap 4.2's
        ``VisualIndex.query`` cannot hand its results to Python, so a query goes through
        COLMAP's vocabulary-tree pair generator (see :class:`VocabTreeModel`): tens of ms per
        query, and ranks instead of scores.

    Measured on the synthetic demo (``benchmarks/results/retrieval.md``): the vocabulary tree
    ranks up to 6 points better at k = 1 and within 1.5 points at k = 5 and 10, at about 55
    times the query time (108 ms against 2 ms; the budget is 5 ms) and two to three times the
    build time (10,000 images: 99 s against 33 s; the budget is 60 s): VLAD is the default.

    The index file (HDF5, written atomically) records what it was built from: the features
    file's identity (:func:`placecam.utils.fingerprint.identity`), the image names and the
    options; :func:`cached_index` rebuilds a stale one.
:class:`GlobalFeatureIndex`
    kapture global features (``reconstruction/global_features/<type>``) of the mapping
    dataset, read through kapture's API (:func:`read_global_features`), scored by the dot
    product of L2-normalized vectors.

A map image whose features failed (or that has no descriptors) is never retrieved; a query
without descriptors retrieves nothing (empty arrays). :func:`retrieval_recall` measures an
index: the fraction of query images with a map image within a radius among the top k.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..utils.conf import merge_conf
from ..utils.fileio import atomic_write
from ..utils.fingerprint import identity
from .matching import normalize_descriptors

log = logging.getLogger(__name__)

METHODS = ("vlad", "vocab_tree")
INDEX_VERSION = 1
PCA_SAMPLE = 2000  # map vectors the PCA is computed from (a Gram matrix of this size)

default_conf: dict = {
    "method": "vlad",  # vlad or vocab_tree (benchmarks/results/retrieval.md)
    "seed": 0,  # the training sample and the k-means initialization
    "num_train": 100_000,  # descriptors sampled from the mapping images to train the words
    "max_train_images": 1000,  # the sample is drawn from at most this many (seeded) images
    # vlad
    "num_words": 128,  # k-means words (the VLAD vector has num_words x D values)
    "kmeans_iterations": 25,
    "rootsift": True,  # uint8 (SIFT) descriptors: L1-normalize and square-root first
    "pca_dim": 512,  # project the VLAD vectors on this many principal axes; None: no PCA
    "pca_whiten": False,  # also divide each axis by its deviation (whitening)
    # vocab_tree: pycolmap.VisualIndex's options (COLMAP's defaults are for millions of images)
    "vocab_tree": {
        "num_visual_words": 1024,
        "num_iterations": 10,
        "num_rounds": 1,
        "num_checks": 256,  # nearest-word search while building
        "index_num_neighbors": 1,  # words per map descriptor
        "query_num_neighbors": 5,  # words per query descriptor
        "query_num_checks": 64,
        "num_verified": 0,  # > 0: spatially verify this many top images (needs keypoints)
        "build_threads": -1,  # -1: all cores
        "query_threads": 1,  # queries run inside localization workers
    },
}


def resolve_conf(conf: dict | None, where: str = "localize.retrieval") -> dict:
    """``conf`` merged over :data:`default_conf` and checked."""
    c = merge_conf(default_conf, conf, where)
    if c["method"] not in METHODS:
        raise InputError(f"unknown method {c['method']!r}; known: {', '.join(METHODS)}",
                         f"{where}.method")
    for key in ("num_train", "max_train_images", "num_words", "kmeans_iterations"):
        if not isinstance(c[key], int) or c[key] < 1:
            raise InputError(f"must be a positive integer, got {c[key]!r}", f"{where}.{key}")
    if c["pca_dim"] is not None and (not isinstance(c["pca_dim"], int) or c["pca_dim"] < 1):
        raise InputError(f"must be a positive integer or None, got {c['pca_dim']!r}",
                         f"{where}.pca_dim")
    return c


# ---------------------------------------------------------------------------------------------
# Reading the mapping features


def _few(names) -> str:
    """A few of ``names`` (sorted), for a message."""
    names = sorted(names)
    return ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")


def _open_h5(path: Path):
    import h5py

    if not Path(path).is_file():
        raise InputError("features file not found", path)
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise InputError(f"not a readable HDF5 features file: {exc}", path) from exc


def _check_names(f, names: list[str], path: Path) -> np.ndarray:
    """Which of ``names`` have descriptors (the rest, failed or without keypoints, are never
    retrieved); a name the file does not hold is an error naming a few."""
    from ..features import list_images

    listed = list_images(f)
    missing = [n for n in names if n not in listed]
    if missing:
        raise InputError(f"{len(missing)} map images have no features in the file "
                         f"({_few(missing)})", path)
    valid = np.array([listed[n] is None and len(f[n]["descriptors"]) > 0 for n in names], bool)
    if not valid.any():
        raise InputError("none of the map images has descriptors (failed extractions or "
                         "no keypoints)", path)
    if not valid.all():
        log.info("%s: %d map images without descriptors are never retrieved", path,
                 int((~valid).sum()))
    return valid


def _descriptors(f, name: str) -> np.ndarray:
    return f[name]["descriptors"][()]


def _keypoints4(f, name: str) -> np.ndarray:
    """[N x 4] float32 x, y, scale, orientation (COLMAP's keypoint matrix)."""
    g = f[name]
    return np.ascontiguousarray(np.column_stack(
        [g["keypoints"][()], g["scales"][()], g["orientations"][()]]), np.float32)


def _training_sample(f, names: list[str], valid: np.ndarray, conf: dict,
                     rng: np.random.Generator) -> np.ndarray:
    """Up to ``num_train`` descriptors drawn from up to ``max_train_images`` map images."""
    rows = rng.permutation(np.flatnonzero(valid))[: conf["max_train_images"]]
    parts = [_descriptors(f, names[i]) for i in sorted(rows)]
    d = np.concatenate([p for p in parts if len(p)]) if any(len(p) for p in parts) else None
    if d is None:
        raise InputError("the map images have no descriptors to train the index on",
                         f.filename)
    if len(d) > conf["num_train"]:
        d = d[np.sort(rng.choice(len(d), conf["num_train"], replace=False))]
    return d


def _meta(features_h5: Path, f, names: list[str], conf: dict, sample: np.ndarray) -> dict:
    from ..features import file_extractor

    return {"version": INDEX_VERSION, "features": str(features_h5),
            "features_identity": identity(features_h5), "conf": conf,
            "extractor": file_extractor(f), "descriptor_dim": int(sample.shape[1]),
            "descriptor_dtype": np.dtype(sample.dtype).name}


# ---------------------------------------------------------------------------------------------
# VLAD


def _prep(desc: np.ndarray, rootsift: bool) -> np.ndarray:
    """Descriptors [N x D] as float32 rows of unit length (uint8 SIFT: RootSIFT when asked)."""
    x = np.asarray(desc, np.float32)
    if desc.dtype == np.uint8 and rootsift:
        return np.sqrt(x / np.maximum(x.sum(1, keepdims=True), 1e-12))
    return normalize_descriptors(x)


def _assign(x: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Index of the nearest centre of each row of ``x``."""
    return np.argmax(x @ centers.T - 0.5 * (centers * centers).sum(1)[None], axis=1)


def kmeans(x: np.ndarray, k: int, iterations: int, rng: np.random.Generator) -> np.ndarray:
    """Lloyd's k-means of the rows of ``x`` [N x D] from a k-means++ start (seeded on at most
    20,000 of them): centres [k x D]. An empty cluster is restarted at a random sample."""
    from scipy.sparse import csr_matrix

    x = np.asarray(x, np.float32)
    n, k = len(x), min(k, len(x))
    init = x if n <= 20_000 else x[rng.choice(n, 20_000, replace=False)]
    x2 = (init * init).sum(1)
    centers = np.empty((k, x.shape[1]), np.float32)
    centers[0] = init[rng.integers(len(init))]
    d2 = np.maximum(x2 - 2 * init @ centers[0] + centers[0] @ centers[0], 0)
    for j in range(1, k):  # k-means++
        p = d2 / d2.sum() if d2.sum() > 0 else None
        centers[j] = init[rng.choice(len(init), p=p)]
        d2 = np.minimum(d2, np.maximum(x2 - 2 * init @ centers[j] + centers[j] @ centers[j], 0))
    for _ in range(iterations):
        a = _assign(x, centers)
        members = csr_matrix((np.ones(n, np.float32), (a, np.arange(n))), shape=(k, n))
        counts = np.bincount(a, minlength=k)
        sums = np.asarray(members @ x)
        empty = counts == 0
        centers[~empty] = sums[~empty] / counts[~empty, None]
        centers[empty] = x[rng.integers(n, size=int(empty.sum()))]
    return centers


def vlad(desc: np.ndarray, centers: np.ndarray, rootsift: bool = True) -> np.ndarray:
    """The VLAD vector [K * D] of one image's descriptors [N x D]: residuals summed per word,
    intra-normalized, signed square root, L2-normalized (zeros without descriptors)."""
    k, dim = centers.shape
    if len(desc) == 0:
        return np.zeros(k * dim, np.float32)
    x = _prep(desc, rootsift)
    a = _assign(x, centers)
    onehot = np.zeros((len(x), k), np.float32)
    onehot[np.arange(len(x)), a] = 1.0
    v = onehot.T @ x - onehot.sum(0)[:, None] * centers
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    v = np.sign(v) * np.sqrt(np.abs(v))
    v = v.ravel()
    return (v / max(float(np.linalg.norm(v)), 1e-12)).astype(np.float32)


def _pca(x: np.ndarray, dim: int, whiten: bool, rng: np.random.Generator
         ) -> tuple[np.ndarray, np.ndarray]:
    """Mean [E] and projection [E x d] on the ``dim`` principal axes of the rows of ``x``
    (at most :data:`PCA_SAMPLE` of them, through their Gram matrix: the vectors have more
    dimensions than there are images), each axis divided by its deviation when ``whiten``."""
    n = min(len(x), PCA_SAMPLE)
    sample = x if len(x) == n else x[np.sort(rng.choice(len(x), n, replace=False))]
    mean = sample.mean(0)
    xc = sample - mean
    w, u = np.linalg.eigh((xc @ xc.T).astype(np.float64))
    order = np.argsort(w)[::-1][: min(dim, n - 1)]
    w, u = w[order], u[:, order]
    keep = w > 1e-9 * max(float(w[0]), 1e-30)
    w, u = w[keep], u[:, keep]
    basis = (xc.T @ u.astype(np.float32)) / np.sqrt(w).astype(np.float32)[None]  # unit axes
    proj = basis / np.sqrt(w / max(n - 1, 1)).astype(np.float32)[None] if whiten else basis
    return mean.astype(np.float32), proj.astype(np.float32)


def _project(v: np.ndarray, mean: np.ndarray, proj: np.ndarray) -> np.ndarray:
    """VLAD vectors [.. x E] projected (and whitened) by PCA, L2-normalized [.. x d]."""
    y = (v - mean) @ proj
    n = np.linalg.norm(y, axis=-1, keepdims=True)
    return (y / np.maximum(n, 1e-12)).astype(np.float32)


@dataclass
class VladModel:
    """The VLAD codebook, optional PCA-whitening and the map images' vectors [N x E]."""

    centers: np.ndarray
    rootsift: bool
    db: np.ndarray
    pca_mean: np.ndarray | None = None
    pca_proj: np.ndarray | None = None

    def encode(self, desc: np.ndarray) -> np.ndarray:
        """The (whitened) VLAD vector of one image's descriptors."""
        v = vlad(desc, self.centers, self.rootsift)
        if self.pca_proj is not None and v.any():
            v = _project(v, self.pca_mean, self.pca_proj)
        return v

    def scores(self, desc: np.ndarray, among: np.ndarray, keypoints=None) -> tuple:
        v = self.encode(desc)
        if 2 * len(among) < len(self.db):  # a copy of few rows costs less than all products
            return among, self.db[among] @ v
        return among, (self.db @ v)[among]


def _build_vlad(f, names, valid, conf, sample, rng) -> VladModel:
    """The codebook from the training sample, the PCA (when asked) from the VLAD vectors of
    up to :data:`PCA_SAMPLE` map images, then every map image's vector, encoded in chunks
    (the full VLAD vectors of a large map are never held at once)."""
    rootsift = bool(conf["rootsift"])
    centers = kmeans(_prep(sample, rootsift), conf["num_words"], conf["kmeans_iterations"],
                     rng)
    model = VladModel(centers, rootsift, np.zeros((0, 0), np.float32))
    rows = np.flatnonzero(valid)
    if conf["pca_dim"] is not None:
        fit = np.sort(rng.permutation(rows)[:PCA_SAMPLE])
        x = np.stack([vlad(_descriptors(f, names[i]), centers, rootsift) for i in fit])
        model.pca_mean, model.pca_proj = _pca(x[x.any(1)], conf["pca_dim"], conf["pca_whiten"],
                                              rng)
        del x
    dim = centers.size if model.pca_proj is None else model.pca_proj.shape[1]
    model.db = np.zeros((len(names), dim), np.float32)
    for start in range(0, len(rows), 256):
        chunk = rows[start:start + 256]
        x = np.stack([vlad(_descriptors(f, names[i]), centers, rootsift) for i in chunk])
        some = x.any(1)
        x = x[some]
        if model.pca_proj is not None:
            x = _project(x, model.pca_mean, model.pca_proj)
        model.db[chunk[some]] = x
    return model


# ---------------------------------------------------------------------------------------------
# COLMAP's vocabulary tree


def _colmap_desc(desc: np.ndarray):
    """Descriptors as COLMAP's float descriptors (uint8 SIFT cast to float, as COLMAP does;
    float ones tagged ALIKED_N32, whose bytes COLMAP stores as they are)."""
    import pycolmap

    kind = (pycolmap.FeatureExtractorType.SIFT if desc.dtype == np.uint8
            else pycolmap.FeatureExtractorType.ALIKED_N32)
    return pycolmap.FeatureDescriptorsFloat(kind, np.ascontiguousarray(desc, np.float32))


def _colmap_bytes(desc: np.ndarray):
    """Descriptors as COLMAP's database stores them."""
    import pycolmap

    if desc.dtype == np.uint8:
        return pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT,
                                           np.ascontiguousarray(desc))
    return pycolmap.FeatureDescriptors.from_float(_colmap_desc(desc))


class VocabTreeModel:
    """COLMAP's visual index over the map images (image id = row + 1), as the bytes
    ``VisualIndex.write`` gives.

    pycolmap 4.2's ``VisualIndex.query`` cannot return its scores to Python (its output
    argument is a list that pybind11 copies), so a query goes through COLMAP's
    ``VocabTreePairGenerator``: an in-memory database holding the query image, the index read
    from a private temporary file. That returns the ranking without scores: the scores here
    are minus the rank (0 for the best)."""

    def __init__(self, data: np.ndarray, conf: dict, num_images: int):
        import weakref

        self.data = np.asarray(data, np.uint8)
        self.conf = conf
        self.num_images = int(num_images)
        fd, tmp = tempfile.mkstemp(prefix="placecam-vocab-tree-", suffix=".bin")
        with os.fdopen(fd, "wb") as fh:
            fh.write(self.data.tobytes())
        self.file = Path(tmp)
        weakref.finalize(self, self.file.unlink, missing_ok=True)

    def scores(self, desc: np.ndarray, among: np.ndarray, keypoints=None) -> tuple:
        import pycolmap

        vt = self.conf["vocab_tree"]
        qid = self.num_images + 1
        o = pycolmap.VocabTreePairingOptions()
        o.vocab_tree_path = str(self.file)
        o.num_images = self.num_images + 1  # all that score: ``among`` filters them
        o.num_nearest_neighbors = int(vt["query_num_neighbors"])
        o.num_checks = int(vt["query_num_checks"])
        o.num_images_after_verification = int(vt["num_verified"]) if keypoints is not None else 0
        o.num_threads = int(vt["query_threads"])
        db = _query_database(qid, desc, keypoints)
        try:
            pairs = pycolmap.VocabTreePairGenerator(o, db, [qid]).next()
        finally:
            db.close()
        ids = np.array([j - 1 for _, j in pairs if j != qid], np.int64)
        ids = ids[np.isin(ids, among)]
        return ids, -np.arange(len(ids), dtype=np.float64)


def _query_database(qid: int, desc: np.ndarray, keypoints: np.ndarray | None):
    """An in-memory COLMAP database of one image: the query (keypoints at the origin when not
    given; only spatial verification reads them)."""
    import pycolmap

    db = pycolmap.Database.open(":memory:")
    db.write_camera(pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480,
                                    params=[500.0, 320.0, 240.0], camera_id=1),
                    use_camera_id=True)
    db.write_image(pycolmap.Image(name="query", camera_id=1, image_id=qid), use_image_id=True)
    if keypoints is None:
        kp = np.zeros((len(desc), 4), np.float32)
        kp[:, 2] = 1.0
    else:
        kp = np.ascontiguousarray(keypoints, np.float32)
    db.write_keypoints(qid, kp)
    db.write_descriptors(qid, _colmap_bytes(desc))
    return db


def _build_vocab_tree(f, names, valid, conf, sample) -> VocabTreeModel:
    import pycolmap

    from ..features import quiet_colmap

    dim = sample.shape[1]
    if dim not in (128, 32):
        raise InputError(f"method vocab_tree needs 128-d or 32-d descriptors (COLMAP's visual "
                         f"index), these are {dim}-d; use method vlad", f.filename)
    quiet_colmap()
    vt = conf["vocab_tree"]
    index = pycolmap.VisualIndex.create(dim, 64 if dim == 128 else 16)
    bo = pycolmap.VisualIndex.BuildOptions()
    bo.num_visual_words = min(int(vt["num_visual_words"]), len(sample))
    bo.num_iterations, bo.num_rounds = int(vt["num_iterations"]), int(vt["num_rounds"])
    bo.num_checks, bo.num_threads = int(vt["num_checks"]), int(vt["build_threads"])
    index.build(bo, _colmap_desc(sample))
    io = pycolmap.VisualIndex.IndexOptions()
    io.num_neighbors, io.num_threads = int(vt["index_num_neighbors"]), int(vt["build_threads"])
    for i in np.flatnonzero(valid):
        d = _descriptors(f, names[i])
        if len(d):
            kp = pycolmap.keypoints_from_matrix(_keypoints4(f, names[i]))
            index.add(io, int(i) + 1, kp, _colmap_desc(d))
    index.prepare()
    with tempfile.TemporaryDirectory(prefix="placecam-vocab-tree-") as d:
        index.write(str(Path(d) / "index.bin"))
        data = np.frombuffer((Path(d) / "index.bin").read_bytes(), np.uint8)
    return VocabTreeModel(data, conf, len(names))


# ---------------------------------------------------------------------------------------------
# The index


def _top(ids: np.ndarray, scores: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` best (highest score, ties by row) of ``ids``."""
    order = np.lexsort((ids, -scores))[:k]
    return ids[order].astype(np.int64), scores[order].astype(np.float64)


@dataclass
class RetrievalIndex:
    """An image-retrieval index over map images ``names`` (see the module docstring).

    ``meta`` records what it was built from: features file and identity, names, conf,
    extractor, descriptor dimension and dtype."""

    names: list[str]
    meta: dict
    model: VladModel | VocabTreeModel
    valid: np.ndarray = field(repr=False)  # [N] bool: the map images that can be retrieved

    @property
    def method(self) -> str:
        return str(self.meta["conf"]["method"])

    def query(self, descriptors: np.ndarray, k: int, among: np.ndarray | None = None,
              keypoints: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` map images most similar to a query image's local descriptors [N x D]:
        (indices into :attr:`names` [M], scores [M]), best first, M <= k (fewer when fewer
        candidates score). ``among``: restrict to these indices (e.g. one camera's images or
        the GNSS neighbours). ``keypoints`` [N x 4] (x, y, scale, orientation): only for the
        vocabulary tree's spatial verification (``vocab_tree.num_verified``)."""
        d = np.asarray(descriptors)
        self._check_query(d)
        cand = (np.flatnonzero(self.valid) if among is None
                else np.asarray(among, np.int64).reshape(-1))
        if len(cand) and (cand.min() < 0 or cand.max() >= len(self.names)):
            raise InputError(f"candidate rows outside 0..{len(self.names) - 1}", "among")
        cand = cand[self.valid[cand]]
        if len(d) == 0 or len(cand) == 0 or k <= 0:
            return np.zeros(0, np.int64), np.zeros(0, np.float64)
        ids, sc = self.model.scores(d, cand, keypoints)
        return _top(np.asarray(ids), np.asarray(sc), int(k))

    def _check_query(self, d: np.ndarray) -> None:
        dim, dtype = self.meta["descriptor_dim"], self.meta["descriptor_dtype"]
        if d.ndim != 2 or (len(d) and d.shape[1] != dim) or (
                len(d) and (d.dtype == np.uint8) != (dtype == "uint8")):
            shape = "x".join(map(str, d.shape))
            raise InputError(
                f"query descriptors are {shape} {d.dtype} but the index was built from "
                f"{dim}-d {dtype} descriptors ({self.meta['extractor']}): extract the query "
                "with the mapping's extractor", self.meta["features"])

    def stale_reason(self, features_h5: str | Path, names: list[str],
                     conf: dict | None = None) -> str | None:
        """Why this index does not serve ``features_h5``, ``names`` and ``conf`` (None: it
        does)."""
        if self.meta.get("version") != INDEX_VERSION:
            return f"index version {self.meta.get('version')} (now {INDEX_VERSION})"
        if self.meta["features_identity"] != identity(features_h5):
            return f"the features file {features_h5} changed"
        if list(names) != self.names:
            return "other map images"
        if resolve_conf(conf) != self.meta["conf"]:
            return "other retrieval options"
        return None

    def save(self, path: str | Path) -> Path:
        """Write the index (HDF5) atomically; returns ``path``."""
        return atomic_write(path, self._write)

    def _write(self, tmp: Path) -> None:
        import h5py

        with h5py.File(tmp, "w") as f:
            f.attrs["placecam_retrieval"] = INDEX_VERSION
            f.attrs["meta"] = json.dumps(self.meta)
            f.create_dataset("names", data=np.array(self.names, dtype=h5py.string_dtype()))
            f.create_dataset("valid", data=self.valid)
            m = self.model
            if isinstance(m, VladModel):
                f.create_dataset("centers", data=m.centers)
                f.create_dataset("db", data=m.db)
                if m.pca_proj is not None:
                    f.create_dataset("pca_mean", data=m.pca_mean)
                    f.create_dataset("pca_proj", data=m.pca_proj)
            else:
                f.create_dataset("visual_index", data=m.data)


def build_index(features_h5: str | Path, names: list[str], conf: dict | None = None
                ) -> RetrievalIndex:
    """A retrieval index over the map images ``names`` from their local features in
    ``features_h5`` (placecam's features HDF5), with ``conf`` over :data:`default_conf`.
    Index ``i`` of a query result is ``names[i]``."""
    conf = resolve_conf(conf)
    features_h5 = Path(features_h5)
    names = list(names)
    rng = np.random.default_rng(int(conf["seed"]))
    with _open_h5(features_h5) as f:
        valid = _check_names(f, names, features_h5)
        sample = _training_sample(f, names, valid, conf, rng)
        meta = _meta(features_h5, f, names, conf, sample)
        if conf["method"] == "vlad":
            model = _build_vlad(f, names, valid, conf, sample, rng)
        else:
            model = _build_vocab_tree(f, names, valid, conf, sample)
    log.info("%s: %s index over %d map images", features_h5, conf["method"], len(names))
    return RetrievalIndex(names, meta, model, valid)


def load_index(path: str | Path) -> RetrievalIndex:
    """Read an index that :meth:`RetrievalIndex.save` wrote."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InputError("retrieval index not found", path)
    try:
        with h5py.File(path, "r") as f:
            if "placecam_retrieval" not in f.attrs:
                raise InputError("not a placecam retrieval index", path)
            meta = json.loads(f.attrs["meta"])
            names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["names"][()]]
            valid = f["valid"][()].astype(bool)
            if meta["conf"]["method"] == "vlad":
                get = lambda k: f[k][()] if k in f else None  # noqa: E731
                model = VladModel(f["centers"][()], bool(meta["conf"]["rootsift"]),
                                  f["db"][()], get("pca_mean"), get("pca_proj"))
            else:
                model = VocabTreeModel(f["visual_index"][()], meta["conf"], len(valid))
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"unreadable retrieval index: {exc}", path) from exc
    return RetrievalIndex(names, meta, model, valid)


def cached_index(path: str | Path, features_h5: str | Path, names: list[str],
                 conf: dict | None = None) -> RetrievalIndex:
    """The index at ``path`` when it was built from ``features_h5``, ``names`` and ``conf``;
    else (absent, stale or unreadable) built and saved there."""
    path = Path(path)
    if path.exists():
        try:
            index = load_index(path)
            why = index.stale_reason(features_h5, names, conf)
        except InputError as exc:
            why = str(exc)
        if why is None:
            return index
        log.info("%s: rebuilding the retrieval index (%s)", path, why)
    index = build_index(features_h5, names, conf)
    index.save(path)
    return index


# ---------------------------------------------------------------------------------------------
# kapture global features


def _global_dir(kapture_dir: Path) -> Path:
    import kapture
    from kapture.io.features import FEATURES_DATA_DIRNAMES

    return kapture_dir / FEATURES_DATA_DIRNAMES[kapture.GlobalFeatures]


def global_feature_types(kapture_dir: str | Path) -> list[str]:
    """The kapture global feature types of a dataset (``reconstruction/global_features/*``
    holding a ``global_features.txt``), sorted."""
    d = _global_dir(Path(kapture_dir))
    if not d.is_dir():
        return []
    return sorted(p.name for p in d.iterdir() if (p / "global_features.txt").is_file())


def _record_names(kapture_dir: Path) -> set[str]:
    import kapture
    from kapture.io.csv import CSV_FILENAMES, records_camera_from_file

    path = kapture_dir / CSV_FILENAMES[kapture.RecordsCamera]
    try:
        records = records_camera_from_file(str(path))
    except Exception as exc:
        raise InputError(f"kapture could not read the camera records: {exc}", path) from exc
    return {name for _ts, _sid, name in kapture.flatten(records)}


def _global_config(kapture_dir: Path, gtype: str | None):
    """(type, kapture.GlobalFeatures, config path) of the dataset's global features."""
    import kapture
    from kapture.io.csv import get_feature_csv_fullpath, global_features_from_dir

    types = global_feature_types(kapture_dir)
    if not types:
        raise InputError("the dataset has no kapture global features "
                         "(reconstruction/global_features/<type>/global_features.txt)",
                         kapture_dir)
    if gtype is None:
        gtype = types[0]
        if len(types) > 1:
            log.info("%s: global features %s (the dataset has %s)", kapture_dir, gtype, types)
    if gtype not in types:
        raise InputError(f"no global features of type {gtype!r}; the dataset has "
                         f"{', '.join(types)}", _global_dir(kapture_dir))
    cfg = Path(get_feature_csv_fullpath(kapture.GlobalFeatures, gtype, str(kapture_dir)))
    try:
        gf = global_features_from_dir(gtype, str(kapture_dir), None)
    except Exception as exc:
        raise InputError(f"kapture could not read the global features: {exc}", cfg) from exc
    return gtype, gf, cfg


def read_global_features(kapture_dir: str | Path, gtype: str | None = None
                         ) -> tuple[list[str], np.ndarray, str]:
    """A kapture dataset's global features of type ``gtype`` (None: the only one, or the
    first sorted): (image names, sorted; vectors [N x D] float32 L2-normalized; metric type).

    Every image of ``records_camera.txt`` must have one vector, and every vector an image:
    otherwise an error naming the folder and a few images."""
    _gtype, names, vecs, metric = _read_global(Path(kapture_dir), gtype)
    return names, vecs, metric


def _read_global(kapture_dir: Path, gtype: str | None
                 ) -> tuple[str, list[str], np.ndarray, str]:
    from kapture.io.features import get_global_features_fullpath, image_global_features_from_file

    gtype, gf, cfg = _global_config(kapture_dir, gtype)
    records = _record_names(kapture_dir)
    have = set(gf)
    folder = cfg.parent
    if have - records:
        raise InputError(f"global features for {len(have - records)} images the dataset does "
                         f"not record ({_few(have - records)})", folder)
    if records - have:
        raise InputError(f"{len(records - have)} images have no global features "
                         f"({_few(records - have)})", folder)
    names = sorted(have)
    vecs = np.empty((len(names), int(gf.dsize)), np.float32)
    for i, name in enumerate(names):
        path = get_global_features_fullpath(gtype, str(kapture_dir), name)
        try:
            v = np.asarray(image_global_features_from_file(path, gf.dtype, gf.dsize))
        except (OSError, ValueError) as exc:
            raise InputError(f"unreadable as {gf.dsize} values of {np.dtype(gf.dtype).name} "
                             f"({cfg.name}): {exc}", path) from exc
        if v.size != gf.dsize:
            raise InputError(f"holds {v.size} values, but {cfg.name} gives {gf.dsize} per "
                             "image", path)
        vecs[i] = v.reshape(-1)
    norms = np.linalg.norm(vecs, axis=1, keepdims=True)
    return gtype, names, vecs / np.maximum(norms, 1e-12), str(gf.metric_type)


@dataclass
class GlobalFeatureIndex:
    """Map images ``names`` with one global vector each [N x D] (L2-normalized); the same
    query interface as :class:`RetrievalIndex`, scored by the dot product."""

    names: list[str]
    vectors: np.ndarray
    metric: str = "L2"
    gtype: str | None = None
    source: str = ""

    @classmethod
    def from_kapture(cls, kapture_dir: str | Path, gtype: str | None = None,
                     names: list[str] | None = None) -> GlobalFeatureIndex:
        """The global features of a mapping dataset; ``names``: these map images, in this
        order (each must have features)."""
        gtype, got, vecs, metric = _read_global(Path(kapture_dir), gtype)
        if names is not None:
            row = {n: i for i, n in enumerate(got)}
            missing = [n for n in names if n not in row]
            if missing:
                raise InputError(f"{len(missing)} map images have no global features "
                                 f"({_few(missing)})", _global_dir(Path(kapture_dir)) / gtype)
            vecs, got = vecs[[row[n] for n in names]], list(names)
        return cls(got, vecs, metric, gtype, str(_global_dir(Path(kapture_dir)) / gtype))

    def query(self, descriptors: np.ndarray, k: int, among: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` map images most similar to a query's global vector [D] (or [1 x D]):
        (indices into :attr:`names`, scores), best first; ``among``: restrict to these."""
        v = np.asarray(descriptors, np.float32).reshape(-1)
        if v.size != self.vectors.shape[1]:
            raise InputError(f"the query's global vector is {v.size}-d, the map's "
                             f"{self.vectors.shape[1]}-d", self.source)
        v = v / max(float(np.linalg.norm(v)), 1e-12)
        cand = (np.arange(len(self.names)) if among is None
                else np.asarray(among, np.int64).reshape(-1))
        if len(cand) == 0 or k <= 0:
            return np.zeros(0, np.int64), np.zeros(0, np.float64)
        return _top(cand, self.vectors[cand] @ v, int(k))

    def read_queries(self, kapture_dir: str | Path) -> tuple[list[str], np.ndarray]:
        """A query dataset's global features of this index's type, checked against the map's
        dimension: (names, vectors [M x D])."""
        kapture_dir = Path(kapture_dir)
        names, vecs, _ = read_global_features(kapture_dir, self.gtype)
        if vecs.shape[1] != self.vectors.shape[1]:
            raise InputError(
                f"global features {self.gtype!r} are {vecs.shape[1]}-d here but "
                f"{self.vectors.shape[1]}-d in the mapping dataset ({self.source}); images "
                f"{_few(names)}", _global_dir(kapture_dir) / str(self.gtype))
        return names, vecs


# ---------------------------------------------------------------------------------------------
# Evaluation


def retrieval_recall(query_positions: np.ndarray, retrieved_centers: np.ndarray,
                     ks=(1, 5, 10), radii=(10.0, 25.0)) -> dict[str, float]:
    """Recall@k of retrieval: the fraction of query images ([N x 3] true positions) with a
    retrieved map image (centres [N x K x 3], best first; NaN rows where fewer were
    retrieved) within ``radius`` metres among the first ``k``. Keys ``recall@{k}_{r}m``, plus
    ``images``."""
    q = np.asarray(query_positions, np.float64).reshape(-1, 3)
    c = np.asarray(retrieved_centers, np.float64)
    if c.ndim != 3 or c.shape[0] != len(q) or c.shape[2] != 3:
        raise InputError(f"retrieved centres must be [{len(q)} x k x 3], got {c.shape}",
                         "retrieved_centers")
    if max(ks) > c.shape[1]:
        raise InputError(f"recall@{max(ks)} needs {max(ks)} retrieved images per query, got "
                         f"{c.shape[1]}", "retrieved_centers")
    with np.errstate(invalid="ignore"):
        d = np.linalg.norm(c - q[:, None], axis=2)
    d = np.where(np.isfinite(d), d, np.inf)
    out: dict[str, float] = {"images": float(len(q))}
    for k in ks:
        best = d[:, :k].min(1) if len(q) else np.zeros(0)
        for r in radii:
            out[f"recall@{k}_{r:g}m"] = float((best <= r).mean()) if len(q) else float("nan")
    return out

