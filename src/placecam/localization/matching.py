"""Matching of two images' features, and known-pose verification.

Matchers (``mapping.matcher``, ``localize.matcher``):

- ``auto`` (default): the matcher that fits the descriptor (:func:`resolve_matcher`):
  ``nn-ratio`` for SIFT-like descriptors (uint8, or 128-d from a source whose type name says
  SIFT: RootSIFT, hloc's ``feats-sift``), ``nn-mutual`` for learned float descriptors (XFeat,
  ALIKED, DISK, imported R2D2, SuperPoint, D2-Net, ...); the ``auto`` options choose both
- ``nn-ratio``: mutual nearest neighbours with Lowe's ratio test (the ``matching``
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
from dataclasses import dataclass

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

MATCHERS = ("nn-ratio", "nn-mutual", "lightglue", "lighterglue", "auto")
NN_MATCHERS = ("nn-ratio", "nn-mutual")

# ``auto``: the matcher of each descriptor family (nn-ratio or nn-mutual), and the words of a
# source type name that make a 128-d float descriptor SIFT-like (any case, as substrings).
auto_conf: dict = {"sift_like": "nn-ratio", "learned": "nn-mutual", "sift_names": ["sift"]}

# The matcher keys of the mapping and localize confs (merged into their default_conf).
matcher_conf: dict = {
    # auto (nn-ratio for SIFT-like descriptors, nn-mutual for learned ones), nn-ratio,
    # nn-mutual, lightglue (aliked, disk), lighterglue (xfeat)
    "matcher": "auto",
    "auto": {**auto_conf, "sift_names": list(auto_conf["sift_names"])},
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
    # a conf with every option (a merged localize or mapping conf's) is used as it is: merging
    # it again, per image pair, only copied it (a fifth of the matching's time)
    complete = conf is not None and conf.keys() == default_conf.keys()
    c = conf if complete else merge_conf(default_conf, conf, "matching")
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


def descriptor_source(extractor: str) -> str:
    """The source type name of a features file's extractor (:func:`placecam.features.
    file_extractor`): ``sift`` for ``sift``, ``<descriptors>`` for
    ``kapture:<keypoints>/<descriptors>``, ``<name>`` for ``hloc:<name>``."""
    kind, _, rest = str(extractor).partition(":")
    if not rest:
        return kind
    return rest.rsplit("/", 1)[-1] if kind == "kapture" else rest


def descriptor_family(dtype, dim: int, source: str, sift_names=("sift",)) -> str:
    """``sift-like`` for uint8 descriptors, or 128-d ones whose ``source`` type name contains
    one of ``sift_names`` (any case: sift, RootSIFT, hloc's feats-sift); else ``learned``."""
    if np.dtype(dtype) == np.uint8:
        return "sift-like"
    src = str(source).lower()
    if int(dim) == 128 and any(str(n).lower() in src for n in sift_names):
        return "sift-like"
    return "learned"


def check_auto_conf(auto: dict, where: str = "matcher") -> dict:
    """The ``auto`` options merged over :data:`auto_conf` and checked (each family's matcher
    is nn-ratio or nn-mutual; ``sift_names`` a list of words); ``where`` names the matcher
    option (``localize.matcher``: errors name ``localize.auto.<key>``)."""
    where = f"{where.removesuffix('.matcher')}.auto"
    c = merge_conf(auto_conf, auto, where)
    for fam in ("sift_like", "learned"):
        if c[fam] not in NN_MATCHERS:
            raise InputError(f"must be one of {', '.join(NN_MATCHERS)}, got {c[fam]!r}",
                             f"{where}.{fam}")
    names = c["sift_names"]
    if isinstance(names, str) or not all(isinstance(n, str) and n for n in names):
        raise InputError(f"must be a list of words, got {names!r}", f"{where}.sift_names")
    return c


def resolve_matcher(conf: dict, feats: dict, where: str = "matcher") -> str:
    """The matcher ``conf["matcher"]`` names for these features: ``auto`` resolved by the
    descriptors' family (:func:`descriptor_family` of their dtype, dimension and the
    features' extractor), any other name as given."""
    name = conf["matcher"]
    if name != "auto":
        return name
    c = check_auto_conf(conf.get("auto", auto_conf), where)
    d = np.asarray(feats["descriptors"])
    if d.ndim != 2:
        raise InputError(f"descriptors must be [N x D], got shape {d.shape}", where)
    fam = descriptor_family(d.dtype, d.shape[1], descriptor_source(feats.get("extractor", "sift")),
                            c["sift_names"])
    return c["sift_like" if fam == "sift-like" else "learned"]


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
    if matcher in NN_MATCHERS or matcher == "auto":
        return
    ok = MATCHER_FEATURES[matcher]
    if extractor is not None and extractor not in ok:
        raise InputError(f"{matcher} matches {' or '.join(ok)} features only, and these are "
                         f"{extractor} features (extract with features.extractor = {ok[0]!r}, "
                         "or use nn-ratio or nn-mutual)", where)
    from ..learned.base import require

    require(matcher, "matcher", where)


@dataclass
class AutoPrepared:
    """An image prepared by the ``auto`` matcher: the matcher its descriptors resolved to and
    its unit descriptors."""

    matcher: str
    descriptors: np.ndarray


class PairMatcher:
    """Matches pairs of images: :meth:`prepare` once per image, :meth:`match` per pair.

    ``conf`` is a merged mapping or localize conf (the keys of :data:`matcher_conf`);
    ``extractor`` the features' extractor, checked against the matcher. ``auto`` resolves per
    image from its descriptors (:func:`resolve_matcher`); two images that resolve to different
    matchers (descriptors of two families) cannot be matched.
    """

    def __init__(self, conf: dict, extractor: str, where: str = "matcher"):
        check_matcher(conf["matcher"], extractor, where)
        self.name, self.extractor, self.conf, self.where = conf["matcher"], extractor, conf, where
        self.resolved = None if self.name == "auto" else self.name  # auto: the last image's
        self.nn_conf = conf["matching"]
        self.min_similarity = float(conf["nn-mutual"]["min_similarity"])
        if self.name == "auto":
            check_auto_conf(conf.get("auto", auto_conf), where)
        elif self.name not in NN_MATCHERS:
            from ..learned.base import device

            self.device = device(conf["device"], f"{where.rsplit('.', 1)[0]}.device")

    def prepare(self, feats: dict):
        """What :meth:`match` needs of one image's features (unit descriptors for the nn
        matchers, with the resolved matcher for ``auto``; keypoints, descriptors and image
        size as tensors for the learned ones)."""
        if self.name == "auto":
            self.resolved = resolve_matcher(self.conf, {**feats, "extractor": self.extractor},
                                            self.where)
            return AutoPrepared(self.resolved, normalize_descriptors(feats["descriptors"]))
        if self.name in NN_MATCHERS:
            return normalize_descriptors(feats["descriptors"])
        from ..learned.base import prepare

        return prepare(feats, self.device)

    def match(self, a, b) -> np.ndarray:
        """Matches between two prepared images: [M x 2] int64 indices, sorted by the first."""
        name = self.name
        if name == "auto":
            if a.matcher != b.matcher:
                raise InputError(f"descriptors of two families cannot be matched ({a.matcher} "
                                 f"for one image, {b.matcher} for the other)", self.where)
            name, a, b = a.matcher, a.descriptors, b.descriptors
        if name in NN_MATCHERS and a.shape[1] != b.shape[1]:
            raise InputError(f"descriptors of dimension {a.shape[1]} and {b.shape[1]} cannot "
                             "be matched: extract or import both images' features alike",
                             self.where)
        if name == "nn-ratio":
            return match_descriptors(a, b, self.nn_conf, normalized=True)
        if name == "nn-mutual":
            return match_mutual(a, b, self.min_similarity)
        from .. import learned

        return learned.match(a, b, name, self.extractor, self.conf)[0]


# This process's matchers, keyed with the process id (a forked worker builds its own); the
# map images prepared for one are kept by their map (CameraMap.prepared).
_PAIR_MATCHERS: dict[tuple, PairMatcher] = {}


def pair_matcher(conf: dict, extractor: str, where: str = "matcher") -> PairMatcher:
    """This process's :class:`PairMatcher` for ``conf`` and ``extractor`` (made once)."""
    keys = ("matcher", "matching", "nn-mutual", "lightglue", "lighterglue", "device", "threads")
    c = {**{k: conf[k] for k in keys}, "auto": conf.get("auto", auto_conf)}
    key = (os.getpid(), extractor, json.dumps(c, sort_keys=True))
    pm = _PAIR_MATCHERS.get(key)
    if pm is None:
        pm = _PAIR_MATCHERS[key] = PairMatcher(conf, extractor, where)
    return pm
