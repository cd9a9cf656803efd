"""Camera-selection policies, each a function of the query results table -> camera per frame.

Every policy is evaluated on the same results table (all cameras localized, plus the ``gpnp``
rows), so they differ only in which row they read per timestamp, and in how many cameras a
vehicle would have to localize to follow them (their compute cost).

- ``dynamic`` (the paper's): the training-learned camera of the frame's place (from the prior).
- ``static``: per slice, the camera with the lowest expected cost over the training slice.
- ``random``: a camera drawn per timestamp (seeded).
- ``num3d``, ``inliers``, ``inlier_ratio``: per timestamp, the camera with the most matched 3D
  points / PnP inliers / highest inlier ratio (query-time, no training; localizes all cameras).
- ``gpnp``: the multi-camera generalized PnP estimate.
- ``gpnp_alone``, ``gpnp_weighted``: its variants (``localize.gpnp_variants``): GPnP over the
  cameras whose own PnP succeeded, and GPnP weighted per camera by its own inlier ratio.
- ``gpnp_best2``: GPnP over the two cameras of the frame's place with the lowest training
  expected cost (needs the query's camera-pair rows, ``localize.gpnp_subsets = [2]``).
- ``hybrid`` (the paper's future work): the dynamic camera, unless the training prior is weak
  (the place fell back, is off-route, or its best expected cost is >= ``weak_cost``) or the
  chosen camera's PnP has fewer than ``min_inliers`` inliers; then the remaining cameras are
  localized too and the one with the most inliers is used.
- ``oracle_frame``: the best camera in hindsight per timestamp (recalled at the tightest
  tolerance, then smallest translation error): an upper bound of any single-camera policy.
- ``oracle_place``: the best camera per place judged on the query itself (expected cost of the
  query errors): the upper bound of place-specific selection.

A policy is **not applicable** to results that lack what it reads (:func:`not_applicable`):
the query-time policies (and ``hybrid``'s fallback) need their statistic, which results
imported from another localizer may not have (all NaN), and ``gpnp`` needs ``gpnp`` rows.
Such a policy is reported, never scored: :func:`run_policies` leaves it out. The GPnP
variants' policies (``EXTRA_POLICIES``) run by default only where the results have their rows
(:func:`default_policies`), so a table without them reads as before.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..data.results import GPNP, RECALL_THRESHOLDS
from ..errors import InputError
from .cost import CostConfig, expected_cost
from .table import Selection, gather_windows, result_matrices

# Display names, as in the paper's Table I where the policy is the paper's.
POLICY_NAMES = {
    "random": "Random cam",
    "static": "Static cam",
    "num3d": "Num 3D pts cam select",
    "inliers": "Inlier count cam select",
    "inlier_ratio": "Inlier ratio cam select",
    "gpnp": "Multi-cam GPNP",
    "dynamic": "Dynamic cam (Ours)",
    "hybrid": "Hybrid: dynamic + query-time fallback",
    "oracle_place": "Oracle place (judged on the query)",
    "oracle_frame": "Oracle frame (upper bound)",
}
DEFAULT_POLICIES = list(POLICY_NAMES)
EXTRA_POLICIES = ["gpnp_alone", "gpnp_weighted", "gpnp_best2"]
POLICY_NAMES.update({
    "gpnp_alone": "Multi-cam GPNP, cameras that succeed alone",
    "gpnp_weighted": "Multi-cam GPNP, weighted by inlier ratio",
    "gpnp_best2": "GPNP over the place's best two cams",
})
NO_CHOICE = -1
# The result statistic each policy reads to choose a camera at query time.
POLICY_NEEDS = {"num3d": "num_matches_3d", "inliers": "num_inliers",
                "inlier_ratio": "inlier_ratio", "hybrid": "num_inliers"}
# The policies that read each frame's place (its coarse prior): without any placed frame they
# would be the route-wide static camera everywhere, under their own name.
PLACE_POLICIES = ("dynamic", "hybrid", "oracle_place", "gpnp_best2")
STAT_COLUMNS = ["num_matches_3d", "num_inliers", "inlier_ratio"]


@dataclass
class PolicyConfig:
    seed: int = 0
    weak_cost: float = 1.0
    min_inliers: int = 30
    thresholds: list[tuple[float, float]] = field(default_factory=lambda: list(RECALL_THRESHOLDS))


@dataclass
class QueryContext:
    """Query results in matrix form [F frames x C cameras] plus the place of each frame."""

    cameras: list[str]
    timestamps: np.ndarray
    t_err: np.ndarray
    r_err: np.ndarray
    stats: dict[str, np.ndarray]
    available: np.ndarray
    runtime: np.ndarray
    gpnp_t_err: np.ndarray
    gpnp_r_err: np.ndarray
    gpnp_runtime: np.ndarray
    has_gpnp: np.ndarray
    place_idx: np.ndarray
    selection: Selection
    conf: PolicyConfig
    # Whether the results give each statistic (and runtime_s) for at least one image.
    known: dict[str, bool] = field(default_factory=dict)
    # The results' other multi-camera rows (GPnP variants, camera subsets): names and their
    # [F x A] errors (inf: failed or no row) and runtimes; a Choice index C + 1 + k is arms[k].
    arms: list[str] = field(default_factory=list)
    arm_t_err: np.ndarray | None = None
    arm_r_err: np.ndarray | None = None
    arm_runtime: np.ndarray | None = None
    arm_has: np.ndarray | None = None  # [F x A] whether the frame has the arm's row

    @property
    def n_available(self) -> np.ndarray:
        return self.available.sum(axis=1)


def build_context(
    results: pd.DataFrame, frames: pd.DataFrame, selection: Selection,
    conf: PolicyConfig | None = None, source: str = "<query>",
) -> QueryContext:
    """Matrices of the query results aligned with the frames table, and each frame's place."""
    conf = conf or PolicyConfig()
    frames = frames.sort_values("timestamp").reset_index(drop=True)
    ts = frames["timestamp"].to_numpy()
    cams = selection.cameras
    stat_cols = STAT_COLUMNS
    M = result_matrices(results, ts, cams, ["t_err_m", "r_err_deg", "runtime_s", *stat_cols], source)
    t_err, r_err = M["t_err_m"], M["r_err_deg"]
    available = ~np.isnan(t_err)
    stats = {c: np.nan_to_num(M[c], nan=-np.inf) for c in stat_cols}
    runtime = np.nan_to_num(M["runtime_s"], nan=0.0)
    g = results[results["camera"] == GPNP].set_index("timestamp")
    g = g[~g.index.duplicated()].reindex(ts)
    has_gpnp = g["camera"].notna().to_numpy()
    prior = frames[["prior_x", "prior_y", "prior_z"]].to_numpy(float)
    place_idx = selection.assign(prior)
    known = {c: bool(np.isfinite(M[c]).any()) for c in [*stat_cols, "runtime_s"]}
    known["runtime_s"] |= bool(np.isfinite(g["runtime_s"].to_numpy(float)).any())
    ctx = QueryContext(
        cameras=cams, timestamps=ts, t_err=t_err, r_err=r_err, stats=stats, available=available,
        runtime=runtime,
        gpnp_t_err=np.where(has_gpnp, g["t_err_m"].to_numpy(float), np.inf),
        gpnp_r_err=np.where(has_gpnp, g["r_err_deg"].to_numpy(float), np.inf),
        gpnp_runtime=np.nan_to_num(g["runtime_s"].to_numpy(float), nan=0.0),
        has_gpnp=has_gpnp, place_idx=place_idx, selection=selection, conf=conf, known=known,
    )
    _add_multi_camera_arms(ctx, results, source)
    return ctx


def _add_multi_camera_arms(ctx: QueryContext, results: pd.DataFrame, source: str) -> None:
    """The context's other multi-camera rows (not gpnp, not one of its cameras)."""
    from ..data.results import is_multi_camera

    arms = sorted(c for c in set(results["camera"].astype(str))
                  if c != GPNP and c not in ctx.cameras and is_multi_camera(c))
    if not arms:
        return
    M = result_matrices(results, ctx.timestamps, arms, ["t_err_m", "r_err_deg", "runtime_s"],
                        source)
    ctx.arms = arms
    ctx.arm_has = ~np.isnan(M["t_err_m"])
    ctx.arm_t_err = np.nan_to_num(M["t_err_m"], nan=np.inf)
    ctx.arm_r_err = np.nan_to_num(M["r_err_deg"], nan=np.inf)
    ctx.arm_runtime = np.nan_to_num(M["runtime_s"], nan=0.0)


@dataclass
class Choice:
    """A policy's decision per frame: camera index (C means gpnp, -1 none) and cameras localized."""

    camera_idx: np.ndarray
    n_localized: np.ndarray
    triggered: np.ndarray | None = None  # hybrid: frames where the query-time fallback ran


def _cam_index(ctx: QueryContext, names: np.ndarray) -> np.ndarray:
    return pd.Index(ctx.cameras).get_indexer(names)


def _static_names(ctx: QueryContext) -> np.ndarray:
    """The static camera of each frame's slice (via its place), the route-wide one without a place."""
    sel = ctx.selection
    per_place = np.array([*(sel.static_by_slice[int(k)] for k in sel.table["slice_id"]), sel.global_static],
                         dtype=object)
    return per_place[ctx.place_idx]  # place -1 picks the trailing route-wide camera


def policy_dynamic(ctx: QueryContext) -> Choice:
    chosen = ctx.selection.chosen
    names = np.where(ctx.place_idx >= 0, chosen[np.maximum(ctx.place_idx, 0)], ctx.selection.global_static)
    return Choice(_cam_index(ctx, names), np.ones(len(names), dtype=int))


def policy_static(ctx: QueryContext) -> Choice:
    names = _static_names(ctx)
    return Choice(_cam_index(ctx, names), np.ones(len(names), dtype=int))


def policy_random(ctx: QueryContext) -> Choice:
    rng = np.random.default_rng(ctx.conf.seed)
    u = rng.random(len(ctx.timestamps))
    n = ctx.n_available
    k = np.minimum((u * n).astype(int), np.maximum(n - 1, 0))
    # k-th available camera of each frame
    order = np.cumsum(ctx.available, axis=1) - 1
    pick = np.where(ctx.available & (order == k[:, None]))
    idx = np.full(len(n), NO_CHOICE)
    idx[pick[0]] = pick[1]
    return Choice(idx, np.ones(len(n), dtype=int))


def _argmax_stat(ctx: QueryContext, stat: str) -> Choice:
    v = np.where(ctx.available, ctx.stats[stat], -np.inf)
    idx = np.argmax(v, axis=1)
    idx = np.where(ctx.n_available > 0, idx, NO_CHOICE)
    return Choice(idx, ctx.n_available.astype(int))


def policy_num3d(ctx: QueryContext) -> Choice:
    return _argmax_stat(ctx, "num_matches_3d")


def policy_inliers(ctx: QueryContext) -> Choice:
    return _argmax_stat(ctx, "num_inliers")


def policy_inlier_ratio(ctx: QueryContext) -> Choice:
    return _argmax_stat(ctx, "inlier_ratio")


def policy_gpnp(ctx: QueryContext) -> Choice:
    idx = np.where(ctx.has_gpnp, len(ctx.cameras), NO_CHOICE)
    return Choice(idx, ctx.n_available.astype(int))


def _arm_index(ctx: QueryContext, name: str) -> int:
    """The Choice index of multi-camera row ``name`` (-1 if the results have none)."""
    return len(ctx.cameras) + 1 + ctx.arms.index(name) if name in ctx.arms else NO_CHOICE


def _arm_present(ctx: QueryContext, name: str) -> np.ndarray:
    """Frames with a row of multi-camera arm ``name``."""
    if name not in ctx.arms:
        return np.zeros(len(ctx.timestamps), bool)
    return ctx.arm_has[:, ctx.arms.index(name)]


def _variant_policy(name: str) -> Callable[[QueryContext], Choice]:
    def policy(ctx: QueryContext) -> Choice:
        return Choice(np.full(len(ctx.timestamps), _arm_index(ctx, name)),
                      ctx.n_available.astype(int))
    policy.__name__ = f"policy_{name}"
    policy.__doc__ = f"The ``{name}`` rows (localize.gpnp_variants), every camera localized."
    return policy


policy_gpnp_alone = _variant_policy("gpnp_alone")
policy_gpnp_weighted = _variant_policy("gpnp_weighted")


def best_pairs(ctx: QueryContext) -> np.ndarray:
    """[F x 2] camera indices: the two cameras of each frame's place with the lowest training
    expected cost (off the route: the lowest mean over the places)."""
    costs = ctx.selection.table[[f"cost_{c}" for c in ctx.cameras]].to_numpy(float)
    with np.errstate(all="ignore"):
        fin = np.where(np.isfinite(costs), costs, np.nan)
        route = np.nanmean(fin, axis=0) if len(fin) else np.full(len(ctx.cameras), np.nan)
    rows = np.vstack([fin, route[None]])  # place -1 reads the trailing route-wide row
    key = np.where(np.isfinite(rows), rows, np.inf)
    pair = np.argsort(key, axis=1, kind="stable")[:, :2]
    return pair[ctx.place_idx]


def policy_gpnp_best2(ctx: QueryContext) -> Choice:
    """GPnP over the place's best two cameras by training expected cost (``gpnp-A-B`` rows);
    with two cameras that is gpnp itself."""
    from ..data.results import subset_name

    C = len(ctx.cameras)
    if C <= 2:
        return Choice(np.where(ctx.has_gpnp, C, NO_CHOICE), np.full(len(ctx.timestamps), C))
    pair = best_pairs(ctx)
    cams = np.array(ctx.cameras, dtype=object)
    names = [subset_name([a, b]) for a, b in zip(cams[pair[:, 0]], cams[pair[:, 1]])]
    idx = np.array([_arm_index(ctx, n) for n in names], dtype=int)
    return Choice(idx, np.full(len(idx), 2))


def _first_level_recalled(ctx: QueryContext) -> np.ndarray:
    """[F x C] index of the tightest threshold each camera meets (len(thresholds) if none)."""
    L = len(ctx.conf.thresholds)
    level = np.full(ctx.t_err.shape, L)
    for j in reversed(range(L)):
        t, r = ctx.conf.thresholds[j]
        level = np.where((ctx.t_err <= t) & (ctx.r_err <= r), j, level)
    return level


def policy_oracle_frame(ctx: QueryContext) -> Choice:
    level = np.where(ctx.available, _first_level_recalled(ctx), np.iinfo(np.int64).max // 2)
    t = np.where(ctx.available, np.nan_to_num(ctx.t_err, nan=np.inf), np.inf)
    key = level * 1e9 + np.minimum(t, 1e8)
    idx = np.argmin(key, axis=1)
    idx = np.where(ctx.n_available > 0, idx, NO_CHOICE)
    return Choice(idx, ctx.n_available.astype(int))


def policy_oracle_place(ctx: QueryContext) -> Choice:
    P = ctx.selection.places.n
    cost_conf: CostConfig = ctx.selection.config.cost
    exact = CostConfig(p=cost_conf.p, x_max=cost_conf.x_max, bandwidth=cost_conf.bandwidth, method="exact")
    order = np.argsort(ctx.place_idx, kind="stable")
    pidx = ctx.place_idx[order]
    lo = np.searchsorted(pidx, np.arange(P), side="left")
    hi = np.searchsorted(pidx, np.arange(P), side="right")
    samples = gather_windows(ctx.t_err[order], lo, hi)
    cost = expected_cost(samples, exact) if samples.shape[-1] else np.full((P, len(ctx.cameras)), np.nan)
    best = np.argmin(np.where(np.isfinite(cost), cost, np.inf), axis=1) if P else np.zeros(0, int)
    fallback = _cam_index(ctx, _static_names(ctx))
    idx = np.where(ctx.place_idx >= 0, best[np.maximum(ctx.place_idx, 0)] if P else fallback, fallback)
    return Choice(idx, np.ones(len(idx), dtype=int))


def policy_hybrid(ctx: QueryContext) -> Choice:
    dyn = policy_dynamic(ctx).camera_idx
    sel = ctx.selection.table
    costs = sel[[f"cost_{c}" for c in ctx.cameras]].to_numpy(float)
    p = np.maximum(ctx.place_idx, 0)
    best_cost = np.where(ctx.place_idx >= 0, costs[p, np.maximum(dyn, 0)], np.inf)
    fell_back = np.where(ctx.place_idx >= 0, sel["fallback"].to_numpy(bool)[p], True)
    rows = np.arange(len(dyn))
    inl = np.where(dyn >= 0, ctx.stats["num_inliers"][rows, np.maximum(dyn, 0)], -np.inf)
    weak = fell_back | ~(best_cost < ctx.conf.weak_cost)
    low = inl < ctx.conf.min_inliers
    trig = (weak | low) & (ctx.n_available > 1)
    qt = _argmax_stat(ctx, "num_inliers").camera_idx
    idx = np.where(trig, qt, dyn)
    n = np.where(trig, ctx.n_available, 1).astype(int)
    return Choice(idx, n, trig)


POLICIES: dict[str, Callable[[QueryContext], Choice]] = {
    "random": policy_random,
    "static": policy_static,
    "num3d": policy_num3d,
    "inliers": policy_inliers,
    "inlier_ratio": policy_inlier_ratio,
    "gpnp": policy_gpnp,
    "dynamic": policy_dynamic,
    "hybrid": policy_hybrid,
    "oracle_place": policy_oracle_place,
    "oracle_frame": policy_oracle_frame,
    "gpnp_alone": policy_gpnp_alone,
    "gpnp_weighted": policy_gpnp_weighted,
    "gpnp_best2": policy_gpnp_best2,
}


def not_applicable(ctx: QueryContext, names: list[str] | None = None) -> dict[str, str]:
    """Why each named policy (default: all) cannot be scored on these results; a policy that
    can is not in the dict. A statistic is missing when no image of the results has it."""
    out = {}
    placed = bool((ctx.place_idx >= 0).any())
    for n in names or DEFAULT_POLICIES:
        stat = POLICY_NEEDS.get(n)
        if n in PLACE_POLICIES and not placed:
            out[n] = (f"no query frame has a place (its coarse prior missing, or farther than "
                      f"max_offroute_m = {ctx.selection.config.places.max_offroute_m:g} m from "
                      "the route): give the frames a prior (GNSS, or a localizer's)")
        elif n == "static" and ctx.selection.global_static is None:
            out[n] = "the selection names no static camera (global_static_camera)"
        elif stat is not None and not ctx.known.get(stat, True):
            out[n] = f"the results have no {stat} (all NaN, as in results imported from another localizer)"
        elif n == "gpnp" and not ctx.has_gpnp.any():
            out[n] = "the results have no multi-camera (gpnp) rows"
        elif n in ("gpnp_alone", "gpnp_weighted") and not _arm_present(ctx, n).any():
            out[n] = f"the results have no {n} rows (localize.gpnp_variants)"
        elif n == "gpnp_best2" and not _has_pairs(ctx):
            out[n] = ("the results have no GPnP rows over camera pairs (localize.gpnp_subsets "
                      "= [2])")
    return out


def _has_pairs(ctx: QueryContext) -> bool:
    """Whether the results have GPnP rows over camera pairs (gpnp itself for two cameras)."""
    from itertools import combinations

    from ..data.results import subset_name

    if len(ctx.cameras) <= 2:
        return bool(ctx.has_gpnp.any())
    return any(_arm_present(ctx, subset_name(list(p))).any()
               for p in combinations(ctx.cameras, 2))


def default_policies(ctx: QueryContext) -> list[str]:
    """The policies run when none are named: the paper's and ours (DEFAULT_POLICIES), and
    each of EXTRA_POLICIES whose rows the results have."""
    skip = not_applicable(ctx, EXTRA_POLICIES)
    return DEFAULT_POLICIES + [p for p in EXTRA_POLICIES if p not in skip]


def run_policies(ctx: QueryContext, names: list[str] | None = None) -> dict[str, Choice]:
    """Apply each named policy (default: all) to the query context; a policy that is not
    applicable (:func:`not_applicable`) is left out of the result, never scored."""
    names = names or DEFAULT_POLICIES
    unknown = [n for n in names if n not in POLICIES]
    if unknown:
        raise InputError(f"unknown policies {unknown}; known: {', '.join(POLICIES)}", "policies")
    skip = not_applicable(ctx, names)
    return {n: POLICIES[n](ctx) for n in names if n not in skip}
