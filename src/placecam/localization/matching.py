"""Matching of two images' features, and known-pose verification.

Matchers (``mapping.matcher``, ``localize.matcher``):

- ``nn-ratio`` (default): mutual nearest neighbours with Lowe's ratio test (the ``matching``
  options); any descriptor: SIFT uint8, learned or imported float descriptors are
  L2-normalised and compared by cosine similarity
- ``nn-mutual``: mutual nearest neighbours above a cosine similarity (``nn-mutual`` options),
  the usual matcher of float descriptors such as XFeat's
- ``lightglue``: LightGlue with its ALIKED or DISK weights (features of that extractor only)
- ``lighterglue``: XFeat's LighterGlue (XFeat features only)

The learned ones are :mod:`placecam.learned` (the optional extra ``placecam[learned]``).
A :class:`PairMatcher` prepares each image's features once and matches pairs of prepared
images; :func:`check_matcher` refuses an invalid matcher/extractor pair before any work.
"""

from __future__ import annotations

import json
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..learned import MATCHER_FEATURES
from ..learned import lightglue as learned_lightglue
from ..learned import xfeat as learned_xfeat
from ..utils.conf import merge_conf

default_conf: dict = {
    "ratio": 0.85,  # Lowe's ratio test on L2 distances; 1.0 disables it
    "mutual": True,
    "max_distance": 0.9,  # max L2 distance between unit descriptors (2.0 disables it)
}

MATCHERS = ("nn-ratio", "nn-mutual", "lightglue", "lighterglue")
NN_MATCHERS = ("nn-ratio", "nn-mutual")

# The matcher keys of the mapping and localize confs (merged into their default_conf).
matcher_conf: dict = {
    "matcher": "nn-ratio",  # nn-ratio, nn-mutual, lightglue (aliked, disk), lighterglue (xfeat)
    "matching": dict(default_conf),  # nn-ratio's options
    "nn-mutual": {"min_similarity": 0.8},  # cosine similarity of unit descriptors
    "lightglue": dict(learned_lightglue.matcher_conf),
    "lighterglue": dict(learned_xfeat.matcher_conf),
    "device": "cpu",  # learned matchers: cpu, cuda or auto (cuda when available)
    "threads": 1,  # learned matchers: torch threads per process
}


def normalize_descriptors(d: np.ndarray) -> np.ndarray:
    """Unit-L2 float32 descriptors [N x D]."""
    d = np.asarray(d, dtype=np.float32)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.maximum(n, 1e-12)


def match_descriptors(d1: np.ndarray, d2: np.ndarray, conf: dict | None = None,
                      normalized: bool = False) -> np.ndarray:
    """Matches between descriptors ``d1 [N1 x D]`` and ``d2 [N2 x D]``: [M x 2] int64 indices
    (i into d1, j into d2), sorted by i."""
    c = merge_conf(default_conf, conf, "matching")
    if len(d1) == 0 or len(d2) == 0:
        return np.zeros((0, 2), np.int64)
    if not normalized:
        d1, d2 = normalize_descriptors(d1), normalize_descriptors(d2)
    sim = d1 @ d2.T
    rows = np.arange(len(d1))
    nn = np.argmax(sim, axis=1)
    s_best = sim[rows, nn]
    nn21 = np.argmax(sim, axis=0) if c["mutual"] else None
    if sim.shape[1] >= 2:
        sim[rows, nn] = -np.inf
        s_second = sim.max(axis=1)
    else:
        s_second = np.full(len(d1), -1.0, np.float32)
    dist1 = np.sqrt(np.maximum(2.0 - 2.0 * s_best, 0.0))
    dist2 = np.sqrt(np.maximum(2.0 - 2.0 * s_second, 0.0))
    keep = dist1 <= c["max_distance"]
    if c["ratio"] < 1.0:
        keep &= dist1 < c["ratio"] * dist2
    if nn21 is not None:
        keep &= nn21[nn] == rows
    i = np.flatnonzero(keep)
    return np.stack([i, nn[i]], 1).astype(np.int64)


def match_mutual(d1: np.ndarray, d2: np.ndarray, min_similarity: float) -> np.ndarray:
    """Mutual nearest neighbours of unit descriptors ``d1 [N1 x D]``, ``d2 [N2 x D]`` whose
    cosine similarity is at least ``min_similarity``: [M x 2] int64 indices, sorted by i."""
    if len(d1) == 0 or len(d2) == 0:
        return np.zeros((0, 2), np.int64)
    sim = d1 @ d2.T
    nn = np.argmax(sim, axis=1)
    rows = np.arange(len(d1))
    keep = (np.argmax(sim, axis=0)[nn] == rows) & (sim[rows, nn] >= min_similarity)
    i = np.flatnonzero(keep)
    return np.stack([i, nn[i]], 1).astype(np.int64)


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0.0]])


def sampson_errors(x1n: np.ndarray, x2n: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Sampson distances (normalized image units) of correspondences [N x 2] under x2^T E x1 = 0."""
    h1 = np.concatenate([x1n, np.ones((len(x1n), 1))], 1)
    h2 = np.concatenate([x2n, np.ones((len(x2n), 1))], 1)
    Ex1 = h1 @ E.T
    Etx2 = h2 @ E
    num = np.sum(h2 * Ex1, 1) ** 2
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-30))


def verify_with_poses(
    x1n: np.ndarray, x2n: np.ndarray, cam1_from_world, cam2_from_world, max_error_norm: float
) -> np.ndarray:
    """Boolean mask of matches consistent with the known relative pose (epipolar constraint).

    ``x*n`` are normalized (undistorted) coordinates [N x 2]; ``max_error_norm`` is the Sampson
    threshold in normalized units (pixels / focal length).
    """
    rel = cam2_from_world * cam1_from_world.inverse()
    if np.linalg.norm(rel.tvec) < 1e-9:
        return np.zeros(len(x1n), bool)
    E = skew(rel.tvec / np.linalg.norm(rel.tvec)) @ rel.R
    return sampson_errors(x1n, x2n, E) <= max_error_norm


def matcher_defaults() -> dict:
    """A deep copy of :data:`matcher_conf`, for a stage's ``default_conf``."""
    import copy

    return copy.deepcopy(matcher_conf)


def check_matcher(matcher: str, extractor: str | None, where: str = "matcher") -> None:
    """Refuse an unknown matcher, or a learned matcher with features it has no weights for
    (``extractor`` as :func:`placecam.features.file_extractor` names it; None: not known yet).
    A learned matcher also needs the extra installed."""
    if matcher not in MATCHERS:
        raise InputError(f"unknown matcher {matcher!r}; known: {', '.join(MATCHERS)}", where)
    if matcher in NN_MATCHERS:
        return
    ok = MATCHER_FEATURES[matcher]
    if extractor is not None and extractor not in ok:
        raise InputError(f"{matcher} matches {' or '.join(ok)} features only, and these are "
                         f"{extractor} features (extract with features.extractor = {ok[0]!r}, "
                         "or use nn-ratio or nn-mutual)", where)
    from ..learned.base import require

    require(f"the {matcher} matcher", where)


class PairMatcher:
    """Matches pairs of images: :meth:`prepare` once per image, :meth:`match` per pair.

    ``conf`` is a merged mapping or localize conf (the keys of :data:`matcher_conf`);
    ``extractor`` the features' extractor, checked against the matcher.
    """

    def __init__(self, conf: dict, extractor: str, where: str = "matcher"):
        check_matcher(conf["matcher"], extractor, where)
        self.name, self.extractor, self.conf = conf["matcher"], extractor, conf
        if self.name == "nn-ratio":
            self.nn_conf = conf["matching"]
        elif self.name == "nn-mutual":
            self.min_similarity = float(conf["nn-mutual"]["min_similarity"])
        else:
            from ..learned.base import device

            self.device = device(conf["device"], f"{where.rsplit('.', 1)[0]}.device")

    def prepare(self, feats: dict):
        """What :meth:`match` needs of one image's features (unit descriptors for the nn
        matchers; keypoints, descriptors and image size as tensors for the learned ones)."""
        if self.name in NN_MATCHERS:
            return normalize_descriptors(feats["descriptors"])
        from ..learned.base import prepare

        return prepare(feats, self.device)

    def match(self, a, b) -> np.ndarray:
        """Matches between two prepared images: [M x 2] int64 indices, sorted by the first."""
        if self.name == "nn-ratio":
            return match_descriptors(a, b, self.nn_conf, normalized=True)
        if self.name == "nn-mutual":
            return match_mutual(a, b, self.min_similarity)
        from .. import learned

        return learned.match(a, b, self.name, self.extractor, self.conf)[0]


# This process's matchers and prepared map images, keyed with the process id (a forked
# worker builds its own).
_PAIR_MATCHERS: dict[tuple, PairMatcher] = {}
_PREPARED: OrderedDict[tuple, object] = OrderedDict()


def pair_matcher(conf: dict, extractor: str, where: str = "matcher") -> PairMatcher:
    """This process's :class:`PairMatcher` for ``conf`` and ``extractor`` (made once)."""
    keys = ("matcher", "matching", "nn-mutual", "lightglue", "lighterglue", "device", "threads")
    key = (os.getpid(), extractor, json.dumps({k: conf[k] for k in keys}, sort_keys=True))
    pm = _PAIR_MATCHERS.get(key)
    if pm is None:
        pm = _PAIR_MATCHERS[key] = PairMatcher(conf, extractor, where)
    return pm


def prepared_map_image(pm: PairMatcher, features_h5: Path, name: str, cache_size: int):
    """A map image's features prepared for ``pm``, read from ``features_h5`` (kept in this
    process's LRU cache of ``cache_size`` images, keyed by the file's size and time too)."""
    from ..features import read_features

    st = os.stat(features_h5)  # a rewritten file is read again
    key = (os.getpid(), id(pm), str(features_h5), st.st_size, st.st_mtime_ns, name)
    p = _PREPARED.get(key)
    if p is not None:
        _PREPARED.move_to_end(key)
        return p
    feats = read_features(features_h5, name)
    if feats["extractor"] != pm.extractor:
        raise InputError(f"the map's features are {feats['extractor']} features but the "
                         f"query's are {pm.extractor}: extract both with one extractor "
                         "(localize.features.extractor for query images extracted on the fly)",
                         features_h5, name)
    p = _PREPARED[key] = pm.prepare(feats)
    while len(_PREPARED) > max(1, int(cache_size)):
        _PREPARED.popitem(last=False)
    return p
