"""The coarse prior of each query frame: where it is, and which map images to match it to.

The paper's query step takes its prior "from GNSS or retrieval". Modes (``localize.prior``):

``gnss``
    ``records_gnss.txt`` (a frame without a fix takes the fix interpolated in time when
    ``bridge_gnss_gaps``); each image is matched to the ``top_k`` map images nearest the fix.
``gnss+retrieval``
    the ``rerank * top_k`` map images nearest the fix, re-ranked by image retrieval.
``global_features``
    the datasets' kapture global features (mapping and query, of one type): top-k by
    similarity.
``retrieval``
    an image-retrieval index placecam builds from the mapping traverse's own local features
    (:mod:`placecam.localization.retrieval`; nothing downloaded).
``pairs``
    a pairs file the user gives (hloc or kapture layout, :mod:`.pairs_file`).
``oracle``
    the ground-truth positions: no vehicle has them; only when asked for by name.
``auto`` (default)
    the best the dataset offers, in this order: a pairs file when one is given, GNSS, global
    features, retrieval. Never the oracle.

Every mode gives each frame a position (for its place) and each image its candidate map
images, best first. For the image-based modes the frame's position is where the candidates of
all its images agree (:func:`consensus_positions`).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.dataset import Traverse
from ..errors import InputError
from .maps import MapImages
from .pairs import nearest_images

log = logging.getLogger(__name__)

PRIOR_KINDS = ("gnss", "gnss+retrieval", "global_features", "retrieval", "pairs", "oracle")
PRIOR_MODES = ("auto", *PRIOR_KINDS)
DEPRECATED_MODES = {"pose": "oracle"}  # the name of earlier releases

default_conf: dict = {
    "prior": "auto",  # see the module docstring
    "pairs": None,  # a pairs file (hloc or kapture layout): the query image -> map images
    "global_features": None,  # kapture global features type (None: the one both datasets have)
    "rerank": 3,  # gnss+retrieval: re-rank this many times top_k GNSS neighbours
    "consensus_m": 25.0,  # image-based priors: candidates within this of each other agree
}


@dataclass
class Prior:
    """Per frame a position [F x 3] (NaN: none) and per image its candidate map images."""

    kind: str
    positions: np.ndarray
    candidates: list[dict[str, np.ndarray]] = field(default_factory=list)  # rows of MapImages
    scores: list[dict[str, np.ndarray]] = field(default_factory=list)
    camera_kind: dict[str, str] = field(default_factory=dict)  # cameras served otherwise

    def kind_of(self, camera: str) -> str:
        """The prior that served the images of ``camera``."""
        return self.camera_kind.get(camera, self.kind)


@dataclass
class PriorInputs:
    """What a prior may draw on besides the query: the map images, the mapping features, the
    mapping dataset (for its global features), where to keep a retrieval index and how to get
    a query image's descriptors."""

    maps: MapImages
    mapping_features: Path
    mapping_dir: Path | None
    index_path: Path
    query_descriptors: Callable[[str, str], np.ndarray]  # (image name, path) -> [N x D]


def resolve_mode(query: Traverse, inputs: PriorInputs, conf: dict) -> str:
    """The prior mode to use: ``conf["prior"]``, or for ``auto`` the best available."""
    mode = DEPRECATED_MODES.get(conf["prior"], conf["prior"])
    if mode != conf["prior"]:
        warnings.warn(f"prior {conf['prior']!r} is deprecated; use {mode!r}", FutureWarning,
                      stacklevel=2)
    if mode not in PRIOR_MODES:
        raise InputError(f"unknown prior {mode!r} ({', '.join(PRIOR_MODES)})", "localize.prior")
    if mode != "auto":
        return mode
    if conf.get("pairs"):
        return "pairs"
    if np.isfinite(query.gnss_positions()[:, :2]).all(1).any():  # a fix: x, y (z may be NaN)
        return "gnss"
    if _global_type(query, inputs, conf, required=False) is not None:
        return "global_features"
    log.info("%s: no GNSS records and no global features: the prior is image retrieval over "
             "the mapping traverse's local features", query.root)
    return "retrieval"


def frame_priors(query: Traverse, inputs: PriorInputs, conf: dict) -> Prior:
    """The coarse prior of every frame of ``query`` (see the module docstring)."""
    mode = resolve_mode(query, inputs, conf)
    top_k = int(conf["top_k"])
    if mode in ("gnss", "oracle", "gnss+retrieval"):
        pos = _gnss(query, conf) if mode != "oracle" else _oracle(query)
        depth = top_k
        # A sensor a joint map does not know may face any way: its position prior cannot pick
        # the map images, so its GNSS neighbours are re-ranked by retrieval too.
        rerank = set(inputs.maps.pools) if mode == "gnss+retrieval" else inputs.maps.foreign
        if rerank:
            depth = top_k * int(conf["rerank"])
        cand = _nearest(query, inputs.maps, pos, depth, int(conf["prior_dims"]))
        prior = Prior(mode, pos, cand, [{c: -np.arange(len(v), dtype=float) for c, v in d.items()}
                                        for d in cand])
        if rerank:
            _rerank(prior, query, inputs, conf, top_k, rerank)
            prior.camera_kind = {c: "gnss+retrieval" for c in rerank} if mode == "gnss" else {}
        else:
            _truncate(prior, top_k)
        return prior
    if mode == "pairs":
        cand, scores = _from_pairs(query, inputs, conf, top_k)
    elif mode == "global_features":
        cand, scores = _from_global(query, inputs, conf, top_k)
    else:
        cand, scores = _from_retrieval(query, inputs, conf, top_k)
    pos = consensus_positions(inputs.maps.centers, cand, scores, float(conf["consensus_m"]))
    return Prior(mode, pos, cand, scores)


def _gnss(query: Traverse, conf: dict) -> np.ndarray:
    gnss = query.gnss_positions()
    if not np.isfinite(gnss[:, :2]).all(1).any():
        raise InputError("prior 'gnss' but the query has no GNSS records (records_gnss.txt); "
                         "use --prior retrieval (or global_features, pairs)", query.root)
    if conf.get("bridge_gnss_gaps", True):
        from ..data.frames import bridge_prior_gaps

        gnss = bridge_prior_gaps(np.array([f.timestamp for f in query.frames]), gnss)
    return gnss


def _oracle(query: Traverse) -> np.ndarray:
    gt = query.frame_positions()
    if not np.isfinite(gt).all(1).any():
        raise InputError("prior 'oracle' but the query has no poses (trajectories.txt)",
                         query.root)
    log.warning("%s: the prior is the ground-truth positions (oracle prior), which no vehicle "
                "has", query.root)
    return gt


def _nearest(query: Traverse, maps: MapImages, pos: np.ndarray, k: int, dims: int
             ) -> list[dict[str, np.ndarray]]:
    """Per frame and camera, the ``k`` pool images nearest the frame's position (ties by row,
    so the order is deterministic); none where the position is unknown."""
    out = []
    for i, fr in enumerate(query.frames):
        d: dict[str, np.ndarray] = {}
        if np.isfinite(pos[i, :dims]).all():
            for cam in fr.images:
                pool = maps.pools.get(cam)
                if pool is None or not len(pool):
                    continue
                d[cam] = pool[nearest_images(pos[i, :dims], maps.centers[pool, :dims], k)]
        out.append(d)
    return out


def consensus_positions(centers: np.ndarray, cand: list[dict[str, np.ndarray]],
                        scores: list[dict[str, np.ndarray]], radius: float) -> np.ndarray:
    """Per frame, where its images' candidates agree: the candidate centre with the largest
    summed score of candidates (of all images of the frame, top 3 each) within ``radius``
    (x, y), averaged over those, score-weighted. NaN for a frame without candidates."""
    out = np.full((len(cand), 3), np.nan)
    for i, (c, s) in enumerate(zip(cand, scores, strict=True)):
        rows = [r[:3] for r in c.values() if len(r)]
        if not rows:
            continue
        w = np.concatenate([_weights(s[k][:3]) for k, r in c.items() if len(r)])
        xyz = centers[np.concatenate(rows)]
        near = np.linalg.norm(xyz[:, None, :2] - xyz[None, :, :2], axis=2) <= radius
        best = int(np.argmax(near.astype(float) @ w))
        sel = near[best]
        out[i] = (w[sel, None] * xyz[sel]).sum(0) / w[sel].sum()
    return out


def _weights(s: np.ndarray) -> np.ndarray:
    """Positive weights from scores (higher is better), 1 for the best of an image."""
    s = np.asarray(s, np.float64)
    return np.exp(s - s.max()) if len(s) else s


def prior_table(query: Traverse, prior: Prior, maps: MapImages) -> pd.DataFrame:
    """One row per query image and candidate: rank, map image, its distance to the image's
    true position (the camera's centre, else the frame's; NaN without ground truth)."""
    gt = query.frame_positions()
    rows = []
    for i, fr in enumerate(query.frames):
        for cam, cands in sorted(prior.candidates[i].items()):
            true = fr.cam_from_world[cam].center if cam in fr.cam_from_world else gt[i]
            dist = np.linalg.norm(maps.centers[cands] - true[None], axis=1)
            for r, (m, dm) in enumerate(zip(cands, dist, strict=True)):
                rows.append((query.name, fr.timestamp, cam, prior.kind, r, maps.names[m],
                             float(dm)))
    return pd.DataFrame(rows, columns=["traverse", "timestamp", "camera", "prior", "rank",
                                       "map_image", "distance_m"])


def candidate_recall(table: pd.DataFrame, ks=(1, 5, 10), radii=(10.0, 25.0)) -> pd.DataFrame:
    """Recall@k of a prior table per traverse and camera: the fraction of query images with a
    candidate within ``radius`` of the true position among the first ``k`` (the table's form
    of :func:`placecam.localization.retrieval.retrieval_recall`)."""
    t = table[np.isfinite(table["distance_m"])]
    out = []
    for (trav, cam, kind), g in t.groupby(["traverse", "camera", "prior"], sort=True):
        row = {"traverse": trav, "camera": cam, "prior": kind,
               "images": g[["timestamp"]].drop_duplicates().shape[0]}
        for k in ks:
            top = g[g["rank"] < k].groupby("timestamp")["distance_m"].min()
            for r in radii:
                row[f"recall@{k}_{r:g}m"] = float((top <= r).mean()) if len(top) else np.nan
        out.append(row)
    return pd.DataFrame(out)


PRIOR_TABLE_COLUMNS = ("traverse", "timestamp", "camera", "prior", "rank", "distance_m")


def prior_table_path(results: Path) -> Path:
    """The prior table localization writes beside ``results``: ``<stem>_prior<suffix>``."""
    return results.with_name(f"{results.stem}_prior{results.suffix}")


def check_prior_table(prior: pd.DataFrame, results: pd.DataFrame, path: Path) -> None:
    """The prior table ``path`` is of the results' localization: its columns are a prior
    table's, its traverses the results' and each of its timestamps one of the results'
    (else an error naming the prior table: a stale one of another run)."""
    missing = [c for c in PRIOR_TABLE_COLUMNS if c not in prior.columns]
    if missing:
        raise InputError(f"not a prior table: no column {', '.join(missing)}", path)
    stale = "a stale table of another localization (localize again, or remove it)"
    got = sorted(set(prior["traverse"].astype(str)))
    want = sorted(set(results["traverse"].astype(str)))
    if not set(got) <= set(want):
        raise InputError(f"the prior table is of traverse {', '.join(got)} and the results "
                         f"beside it of {', '.join(want)}: {stale}", path)
    ts = pd.to_numeric(prior["timestamp"], errors="coerce")
    known = pd.to_numeric(results["timestamp"], errors="coerce")
    out = ~ts.isin(set(known.dropna()))
    if out.any():
        first = prior["timestamp"][out].iloc[0]
        raise InputError(f"{int(out.sum())} of its {len(prior)} rows have a timestamp the "
                         f"results beside it do not have (first: {first}): {stale}", path)


def retrieval_recall_table(results: Path, table: pd.DataFrame | None = None
                           ) -> pd.DataFrame | None:
    """:func:`candidate_recall` of the prior table localization wrote beside ``results`` (the
    results' table: read from ``results`` unless given), checked against the results by
    :func:`check_prior_table`; None when there is no prior table."""
    from ..utils.fileio import read_table

    path = prior_table_path(Path(results))
    if not path.is_file():
        return None
    prior = read_table(path)
    if table is None:
        table = read_table(results)
        if "traverse" not in table.columns:  # as read_results names it
            table = table.assign(traverse=Path(results).stem)
    check_prior_table(prior, table, path)
    return candidate_recall(prior)


def save_retrieval_recall(recall: pd.DataFrame | None, out_dir: Path) -> Path | None:
    """``out_dir/retrieval.csv`` (written atomically) from ``recall``; with None (no prior
    table) a ``retrieval.csv`` there, of an earlier run, is removed: None."""
    from ..utils.fileio import write_table

    out = Path(out_dir) / "retrieval.csv"
    if recall is None:
        out.unlink(missing_ok=True)
        return None
    return write_table(recall, out)


# ---------------------------------------------------------------------------------------------
# The image-based priors: each returns, per frame and camera, candidate rows and their scores.

def _from_pairs(query: Traverse, inputs: PriorInputs, conf: dict, k: int):
    from .pairs_file import read_pairs, resolve_pairs

    path = Path(conf["pairs"]) if conf.get("pairs") else None
    if path is None:
        raise InputError("prior 'pairs' needs a pairs file (--pairs, localize.pairs)",
                         "localize.pairs")
    pairs = read_pairs(path)
    maps = inputs.maps
    row = {n: r for r, n in enumerate(maps.names)}
    pairs = resolve_pairs(pairs, {n for fr in query.frames for n in fr.images.values()},
                          set(row), path)
    pools = {cam: set(rows.tolist()) for cam, rows in maps.pools.items()}
    cand, scores, elsewhere = [], [], []
    for fr in query.frames:
        c, s = {}, {}
        for cam, name in fr.images.items():
            pool = pools.get(cam, set())
            got = [(row[m], sc) for m, sc in pairs.get(name, ()) if row[m] in pool][:k]
            if got:
                c[cam] = np.array([g[0] for g in got], np.int64)
                s[cam] = np.array([g[1] for g in got], np.float64)
            elif pairs.get(name):
                elsewhere.append(name)
        cand.append(c)
        scores.append(s)
    if elsewhere:  # e.g. hloc's retrieval over the whole database with per-camera maps
        log.warning("%s: %d query images have pairs only with map images their camera's map "
                    "does not hold (first: %s -> %s); each camera's map serves its own "
                    "camera: give pairs within each camera, or build one joint map", path,
                    len(elsewhere), elsewhere[0], pairs[elsewhere[0]][0][0])
    return cand, scores


def _query_index(query: Traverse, maps: MapImages, index, features_of, k: int):
    """Per frame and camera, the ``k`` candidates ``index.query`` gives an image's features
    (``features_of(name, path)``; None: the image has none) among its camera's pool."""
    cand, scores = [], []
    for fr in query.frames:
        c, s = {}, {}
        for cam, name in fr.images.items():
            pool = maps.pools.get(cam)
            if pool is None or not len(pool):
                continue
            x = features_of(name, str(query.image_path(fr, cam)))
            if x is None or not len(x):
                continue
            rows, sc = index.query(x, k, among=pool)
            c[cam], s[cam] = np.asarray(rows, np.int64), np.asarray(sc, np.float64)
        cand.append(c)
        scores.append(s)
    return cand, scores


def _global_type(query: Traverse, inputs: PriorInputs, conf: dict, required: bool):
    """The kapture global features type both datasets have (None when there is none)."""
    from .retrieval import global_feature_types

    if inputs.mapping_dir is None:
        if required:
            raise InputError("prior 'global_features' needs the mapping dataset (--mapping)",
                             "localize.prior")
        return None
    common = sorted(set(global_feature_types(inputs.mapping_dir))
                    & set(global_feature_types(query.root)))
    want = conf.get("global_features")
    if want is not None:
        if want not in common:
            raise InputError(f"no global features of type {want!r} in both datasets (both "
                             f"have: {', '.join(common) or 'none'})", "localize.global_features")
        return want
    if not common and required:
        raise InputError("prior 'global_features' but the mapping and query datasets have no "
                         "global features of one type (reconstruction/global_features)",
                         query.root)
    return common[0] if common else None


def _from_global(query: Traverse, inputs: PriorInputs, conf: dict, k: int):
    from .retrieval import GlobalFeatureIndex, read_global_features

    gtype = _global_type(query, inputs, conf, required=True)
    index = GlobalFeatureIndex.from_kapture(inputs.mapping_dir, gtype, names=inputs.maps.names)
    q_names, q_vecs, _ = read_global_features(query.root, gtype)
    if index.vectors.shape[1] != q_vecs.shape[1]:
        raise InputError(f"global features {gtype!r}: the mapping's are "
                         f"{index.vectors.shape[1]}-d, the query's {q_vecs.shape[1]}-d",
                         query.root)
    qrow = {n: r for r, n in enumerate(q_names)}
    return _query_index(query, inputs.maps, index,
                        lambda n, _p: q_vecs[qrow[n]] if n in qrow else None, k)


def _from_retrieval(query: Traverse, inputs: PriorInputs, conf: dict, k: int):
    return _query_index(query, inputs.maps, _index(inputs, conf), inputs.query_descriptors, k)


def _rerank(prior: Prior, query: Traverse, inputs: PriorInputs, conf: dict, k: int,
            cameras: set[str]) -> None:
    """Keep the ``k`` GNSS neighbours of each image of ``cameras`` that the retrieval index
    scores highest (the nearest ``k`` of the others)."""
    index = _index(inputs, conf)
    for i, fr in enumerate(query.frames):
        for cam, rows in list(prior.candidates[i].items()):
            d = (inputs.query_descriptors(fr.images[cam], str(query.image_path(fr, cam)))
                 if cam in cameras else None)
            if d is None or not len(d):
                prior.candidates[i][cam] = rows[:k]
                prior.scores[i][cam] = prior.scores[i][cam][:k]
                continue
            got, sc = index.query(d, k, among=rows)
            prior.candidates[i][cam] = np.asarray(got, np.int64)
            prior.scores[i][cam] = np.asarray(sc, np.float64)


def _truncate(prior: Prior, k: int) -> None:
    for c, s in zip(prior.candidates, prior.scores, strict=True):
        for cam in c:
            c[cam], s[cam] = c[cam][:k], s[cam][:k]


def _index(inputs: PriorInputs, conf: dict):
    """The retrieval index over the map images (rows of ``inputs.maps``), loaded when the one
    on disk was built from the same features, images and options, else built and saved."""
    from . import retrieval

    return retrieval.cached_index(inputs.index_path, inputs.mapping_features, inputs.maps.names,
                                  conf["retrieval"])
