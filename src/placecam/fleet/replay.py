"""Counterfactual replay of selection policies over a fleet's sequence of traverses.

Every traverse of the sequence was localized once with every arm, so any policy can be
replayed on it: at traverse k a policy learns its selection from the feedback it would have
had on traverses 0..k-1, and is scored on traverse k with the errors of the arms it chooses.
Traverse 0 is training only (every policy learns from all its arms; nothing is scored there).

A policy name reads ``[selfsup_]<learning>[_<exploration>][_recency]``:

- ``train_once`` (the paper): the selection of traverse 0, never updated;
- ``continual_full``: every arm's errors on every past traverse;
- ``continual_deploy``: on past traverses only the arm it chose at each frame (its deploy
  feedback), plus, with ``_thompson`` or ``_ucb``, the extra arms its exploration localized
  there (:mod:`placecam.selection.exploration`, at most ``budget`` extra localizations);
- ``_recency``: samples weighted by age (``half_life_traverses`` or ``half_life_days``, the
  store's convention: :class:`placecam.selection.store.Recency`);
- ``selfsup_``: learns from the self-supervised error proxy
  (:mod:`placecam.selection.proxy`) instead of the ground truth; scored on the ground truth;
- ``oracle``: in hindsight, the best arm per place on the traverse itself.

The costing path is the store's: samples -> recency weights -> :func:`store.window_costs`
-> :func:`table.choose_selection`; frames go to places by their prior as at query time
(:meth:`Selection.assign`), and are scored on the slices of their ground truth (as
:mod:`placecam.evaluate`). Output: one row per (traverse_index, policy) with the recall at
each tolerance, failed slices (count and percent) at each tolerance, cameras localized per
frame (exploration included) and extra localizations in percent of the deploy choice's.
"""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..data.frames import sorted_with_ground_truth
from ..data.results import FAILURE_RECALL, RECALL_THRESHOLDS
from ..errors import InputError
from ..evaluate import recall_and_failures, recall_flags
from ..selection.arms import arm_compute, rig_cameras
from ..selection.cost import CostConfig
from ..selection.exploration import ExplorationConfig, explore, kernel_costs
from ..selection.places import Places, Segmentation, assign_places
from ..selection.proxy import ProxyConfig, proxy_matrix
from ..selection.store import (
    PLACE,
    ROUTE,
    SLICE,
    Recency,
    arm_matrices,
    check_day_weighting,
    check_tables,
    project_traverse,
    traverse_ages,
    window_bounds,
    window_costs,
)
from ..selection.table import (
    Selection,
    SelectionConfig,
    choose_selection,
    gather_windows,
    training_layout,
)
from ..utils.validate import positive

_POLICY = re.compile(r"^(selfsup_)?(train_once|continual_full|continual_deploy)"
                     r"(?:_(thompson|ucb))?(_recency)?$")
DEFAULT_POLICIES = [
    "train_once", "continual_full", "continual_full_recency",
    "continual_deploy", "continual_deploy_recency",
    "continual_deploy_thompson", "continual_deploy_thompson_recency",
    "continual_deploy_ucb", "continual_deploy_ucb_recency",
    "selfsup_continual_full", "selfsup_continual_full_recency",
    "selfsup_continual_deploy_thompson_recency", "selfsup_continual_deploy_ucb_recency",
    "oracle",
]


@dataclass
class FleetTraverse:
    """One traverse of the fleet: its results (every arm localized on every frame; the
    ``camera`` column names the arm), its frames with ground truth, and its capture time."""

    traverse_id: str
    results: pd.DataFrame
    frames: pd.DataFrame
    time_us: int


@dataclass
class ReplayConfig:
    """Selection (default: the exact expected cost, the Monte Carlo's limit), tolerances,
    exploration (budget 5 %, Thompson draws, UCB width), recency half-life (2 traverses by
    default, or days), the proxy, the seed and the policies replayed."""

    selection: SelectionConfig = field(
        default_factory=lambda: SelectionConfig(cost=CostConfig(method="exact")))
    thresholds: list[tuple[float, float]] = field(default_factory=lambda: list(RECALL_THRESHOLDS))
    failure_recall: list[float] = field(default_factory=lambda: list(FAILURE_RECALL))
    budget: float = 0.05
    n_draws: int = 64
    beta: float = 2.0
    half_life_traverses: float | None = 2.0
    half_life_days: float | None = None
    proxy: ProxyConfig = field(default_factory=ProxyConfig)
    seed: int = 0
    policies: list[str] | None = None

    def __post_init__(self) -> None:
        if len(self.thresholds) == 0:
            raise InputError("no tolerance to score: give at least one (t_err_m, r_err_deg)",
                             "replay.thresholds")
        if self.policies is not None and len(self.policies) == 0:
            raise InputError("no policy to replay: give at least one, or leave it out for "
                             "the defaults", "replay.policies")
        if len(self.failure_recall) != len(self.thresholds):
            raise InputError(f"{len(self.failure_recall)} values for {len(self.thresholds)} "
                             "thresholds", "replay.failure_recall")
        self.recency = Recency(self.half_life_days, self.half_life_traverses)
        self.seed = positive(self.seed, "replay.seed", integer=True, allow_zero=True)
        for m in ("thompson", "ucb"):  # checks budget, draws and beta
            ExplorationConfig(m, self.budget, self.n_draws, self.beta)
        for name in self.policy_names:
            spec = parse_policy(name)
            if spec.recency and self.recency.extra is None:
                raise InputError(f"policy {name!r} needs a half-life (in traverses or days)",
                                 "replay.policies")

    @property
    def policy_names(self) -> list[str]:
        return list(self.policies) if self.policies is not None else list(DEFAULT_POLICIES)


@dataclass(frozen=True)
class PolicySpec:
    """A replayed policy: its learning (``once``, ``full``, ``deploy``, ``oracle``),
    exploration (None, ``thompson``, ``ucb``), recency weighting and training signal
    (``truth`` or ``proxy``)."""

    name: str
    learning: str
    exploration: str | None = None
    recency: bool = False
    signal: str = "truth"


def parse_policy(name: str) -> PolicySpec:
    """The policy a name describes (module docstring); an unknown name is an error."""
    if name == "oracle":
        return PolicySpec(name, "oracle")
    m = _POLICY.match(name)
    if not m or (m.group(3) and m.group(2) != "continual_deploy") or (
            m.group(4) and m.group(2) == "train_once"):
        raise InputError(f"unknown policy {name!r}: [selfsup_]train_once, "
                         "[selfsup_]continual_full[_recency], [selfsup_]continual_deploy"
                         "[_thompson|_ucb][_recency], or oracle", "replay.policies")
    learning = {"train_once": "once", "continual_full": "full",
                "continual_deploy": "deploy"}[m.group(2)]
    return PolicySpec(name, learning, m.group(3), bool(m.group(4)),
                      "proxy" if m.group(1) else "truth")


@dataclass
class _Layout:
    """The route of traverse 0: places, slices, the arms and their cameras localized."""

    places: Places
    seg: Segmentation
    arms: list[str]
    cameras_per_arm: np.ndarray


@dataclass
class _Prepared:
    """One traverse as the replay reads it: frames in timestamp order; errors [F x A]; the
    on-route frames by arc length (``order``, ``s``) and their windows; each frame's place
    (by prior) and slice (by ground truth); capture times."""

    traverse_id: str
    t_err: np.ndarray
    r_err: np.ndarray
    order: np.ndarray
    bounds: dict
    place: np.ndarray
    slice_id: np.ndarray
    capture_us: np.ndarray
    proxy: np.ndarray | None = None
    kernels: dict = field(default_factory=dict)


def _cameras_per_arm(traverses: list[FleetTraverse], arms: list[str]) -> np.ndarray:
    """Cameras each arm localizes (:func:`placecam.selection.arms.arm_compute`); every arm of
    every traverse must have a compute cost (cameras and a measured ``runtime_s``), else an
    error naming the traverse and the arm."""
    cameras = rig_cameras(arms)
    n = {}
    for t in traverses:
        here = sorted(set(map(str, t.results["camera"].unique())))
        try:
            ac = arm_compute(t.results, cameras, arms=here)
        except InputError as exc:
            raise InputError(str(exc), f"traverse {t.traverse_id}") from exc
        n.update(zip(ac["arm"], ac["cameras_localized"]))
    return np.array([int(n[a]) for a in arms], np.int64)


_RESULT_FIELDS = ("timestamp", "camera", "t_err_m", "r_err_deg")
_FRAME_FIELDS = ("timestamp", "x", "y", "z", "prior_x", "prior_y", "prior_z")


def _check_traverse(t: FleetTraverse) -> None:
    """The fields a replay reads: result and frame columns and an integer ``time_us``; a
    missing one is an error naming the traverse and the field."""
    src = f"traverse {t.traverse_id}"
    for what, table, need in (("results", t.results, _RESULT_FIELDS),
                              ("frames", t.frames, _FRAME_FIELDS)):
        missing = [c for c in need if c not in table.columns]
        if missing:
            raise InputError(f"missing column {missing[0]!r} (need {', '.join(need)})",
                             f"{src}: {what}")
    v = t.time_us
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or (
            not float(v).is_integer()):
        raise InputError(f"must be a finite integer (microseconds), got {v!r}",
                         f"{src}: time_us")


def _check_arms(M: dict[str, np.ndarray], ts: np.ndarray, arms: list[str], src: str) -> None:
    """Every arm localized on every frame (:class:`FleetTraverse`): an arm without a row
    at a frame is an error naming the traverse, the arm and its first such frame."""
    absent = np.isnan(M["_row"])
    if absent.any():
        a = int(np.flatnonzero(absent.any(axis=0))[0])
        i = int(np.flatnonzero(absent[:, a])[0])
        raise InputError(f"arm {arms[a]!r} has no result at frame {ts[i]} ({int(absent[:, a].sum())} "
                         f"of {len(ts)} frames): every arm must be localized on every frame",
                         src)


def _layout(traverses: list[FleetTraverse], conf: ReplayConfig, logs) -> _Layout:
    ids = [t.traverse_id for t in traverses]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise InputError(f"traverse id {dup[0]!r} appears twice in the sequence", "traverses")
    if len(traverses) < 2:
        raise InputError(f"a replay needs at least 2 traverses (one to train on), got "
                         f"{len(traverses)}", "traverses")
    for t in traverses:
        _check_traverse(t)
        check_tables(t.results, t.frames, f"traverse {t.traverse_id}: results",
                     f"traverse {t.traverse_id}: frames")
    arms = sorted(set().union(*(set(map(str, t.results["camera"].unique())) for t in traverses)))
    t0 = traverses[0]
    lay = training_layout(t0.results, t0.frames, None, conf.selection, logs,
                          f"traverse {t0.traverse_id}")
    return _Layout(lay.places, lay.segmentation, arms, _cameras_per_arm(traverses, arms))


def _prepare(t: FleetTraverse, k: int, lay: _Layout, conf: ReplayConfig,
             need_proxy: bool) -> _Prepared:
    """A traverse on the layout's route; one with no frame in a place is an error."""
    src = f"traverse {t.traverse_id}"
    pconf = conf.selection.places
    frames, gt = sorted_with_ground_truth(t.frames, src, "fleet")
    ts, order, s, n_on = project_traverse(lay.places.route, pconf, frames, src)
    bounds = window_bounds(lay.places, lay.seg, s)
    lo, hi = bounds[PLACE]
    if n_on == 0 or not (hi > lo).any():
        raise InputError(f"no frame of traverse {k} is within max_offroute_m "
                         f"({pconf.max_offroute_m:g} m) of a place of traverse 0's route: "
                         "results of another route?", src)
    M = arm_matrices(t.results.assign(_row=1.0), ts, lay.arms,
                     ["t_err_m", "r_err_deg", "_row"], src)
    _check_arms(M, ts, lay.arms, src)
    prior = frames[["prior_x", "prior_y", "prior_z"]].to_numpy(np.float64)
    place, _, _ = assign_places(lay.places, prior, pconf.max_offroute_m)
    s_all, d_all = lay.places.route.project(gt)
    slice_id = np.where(d_all <= pconf.max_offroute_m, lay.seg.slice_of(s_all), -1)
    cap = int(t.time_us) + (ts - ts[0])
    prox = proxy_matrix(t.results, frames, lay.arms, conf.proxy, src) if need_proxy else None
    return _Prepared(t.traverse_id, M["t_err_m"], M["r_err_deg"], order, bounds, place,
                     slice_id, cap, prox)


def _signal(p: _Prepared, signal: str) -> np.ndarray:
    return p.proxy if signal == "proxy" else p.t_err


def _kernels(p: _Prepared, signal: str, cost: CostConfig) -> np.ndarray:
    """Kernel costs [F x A] of a traverse's signal (cached: they depend on the value only)."""
    if signal not in p.kernels:
        p.kernels[signal] = kernel_costs(_signal(p, signal), cost)
    return p.kernels[signal]


def _memory_windows(preps: list[_Prepared], memory: list[tuple[int, np.ndarray | None]],
                    kind: int, values, recency: Recency | None):
    """Window samples [W x A x S] of ``values(j)`` [F x A] over the memory's traverses (each
    masked by what the policy observed there), and their recency weights (None: equal)."""
    if recency is not None and recency.extra is not None:
        last = {str(j): int(preps[j].capture_us.max()) for j, _ in memory}
        ages = traverse_ages(last)
        t_ref = max(last.values())
    xs, ws = [], []
    for j, mask in memory:
        p = preps[j]
        v = values(j)
        x = v if mask is None else np.where(mask, v, np.nan)
        x = gather_windows(x[p.order], *p.bounds[kind])
        xs.append(x)
        if recency is not None and recency.extra is not None:
            if recency.extra == "capture_us":
                w = recency.weights(age_us=t_ref - p.capture_us[p.order])
            else:
                w = np.full(len(p.order), recency.weights(age_traverses=ages[str(j)]))
            ws.append(gather_windows(np.repeat(w[:, None], v.shape[1], axis=1),
                                     *p.bounds[kind]))
    x = np.concatenate(xs, axis=2)
    return x, (np.nan_to_num(np.concatenate(ws, axis=2)) if ws else None)


def _select(preps, memory, lay: _Layout, conf: ReplayConfig, signal: str,
            recency: Recency | None) -> Selection:
    """The selection learned from the memory: the store's costing path per window kind."""
    sconf = conf.selection
    out = {}
    for kind in (PLACE, SLICE, ROUTE):
        x, w = _memory_windows(preps, memory, kind, lambda j: _signal(preps[j], signal), recency)
        out[kind] = window_costs(x, w, sconf)
    (pc, pn), (sc, sn), (rc, rn) = out[PLACE], out[SLICE], out[ROUTE]
    return choose_selection(lay.arms, lay.places, lay.seg, sconf, pc, pn, sc, sn, rc[0], rn[0])


def _frame_arms(sel: Selection, p: _Prepared, lay: _Layout) -> np.ndarray:
    """The arm index each frame localizes: its place's chosen arm (by prior), the route's
    static arm off the places."""
    idx = pd.Index(lay.arms)
    chosen = idx.get_indexer(sel.chosen)
    static = idx.get_indexer([sel.global_static])[0]
    return np.where(p.place >= 0, chosen[np.maximum(p.place, 0)], static)


def _score(p: _Prepared, arm: np.ndarray, extra: np.ndarray, lay: _Layout,
           conf: ReplayConfig) -> dict:
    """Recall, failed slices, cameras per frame and extra localizations of one choice."""
    rows = np.arange(len(arm))
    on = p.slice_id >= 0
    flags = recall_flags(p.t_err[rows, arm][on], p.r_err[rows, arm][on], conf.thresholds)
    out = recall_and_failures(flags, p.slice_id[on], conf)
    del out["total_slices"]
    base = lay.cameras_per_arm[arm].astype(np.float64)
    out["cameras_per_frame"] = float((base + extra).mean())
    out["extra_localizations_percent"] = 100.0 * float(extra.sum() / max(base.sum(), 1.0))
    return out


def _explored(spec: PolicySpec, sel: Selection, preps, memory, p: _Prepared, lay: _Layout,
              arm: np.ndarray, conf: ReplayConfig, rng) -> tuple[np.ndarray, np.ndarray]:
    """The arm each frame explores (-1 none) and its extra cameras."""
    recency = conf.recency if spec.recency else None
    kc, w = _memory_windows(preps, memory, PLACE,
                            lambda j: _kernels(preps[j], spec.signal, conf.selection.cost),
                            recency)
    groups = None
    if spec.exploration == "thompson":  # each (traverse, frame, arm) once, in all its windows
        start = np.cumsum([0] + [q.t_err.size for q in preps])
        groups, _ = _memory_windows(preps, memory, PLACE, lambda j: start[j] + np.arange(
            preps[j].t_err.size, dtype=np.float64).reshape(preps[j].t_err.shape), None)
    chosen = pd.Index(lay.arms).get_indexer(sel.chosen)
    fpp = np.bincount(p.place[p.place >= 0], minlength=lay.places.n)
    econf = ExplorationConfig(spec.exploration, conf.budget, conf.n_draws, conf.beta)
    base = float(lay.cameras_per_arm[arm].sum())
    per_place = explore(kc, w, chosen, fpp, lay.cameras_per_arm, base, econf, rng, groups)
    ex = np.where(p.place >= 0, per_place[np.maximum(p.place, 0)], -1)
    ex = np.where(ex == arm, -1, ex)
    return ex, np.where(ex >= 0, lay.cameras_per_arm[np.maximum(ex, 0)], 0)


def _observed(p: _Prepared, arm: np.ndarray, ex: np.ndarray, n_arms: int) -> np.ndarray:
    """What a deploy policy observed on a traverse [F x A]: its arm and explored arm."""
    mask = np.zeros((len(arm), n_arms), bool)
    rows = np.arange(len(arm))
    mask[rows, arm] = True
    mask[rows[ex >= 0], ex[ex >= 0]] = True
    return mask


def _oracle_arms(p: _Prepared, lay: _Layout, conf: ReplayConfig) -> np.ndarray:
    """The hindsight oracle: per place (the frames its prior assigns there; the frames of no
    place as one more group), the arm recalling most of the traverse's own scored frames at
    the tightest tolerance, ties broken by the next tolerances, then the smaller total error."""
    g = np.where(p.place >= 0, p.place, lay.places.n)
    A = len(lay.arms)
    n_g = lay.places.n + 1
    on = (p.slice_id >= 0)[:, None]
    big = float(len(g) + 1)
    key = np.zeros((n_g, A))
    for j, (tt, rr) in enumerate(conf.thresholds):
        hit = ((p.t_err <= tt) & (p.r_err <= rr) & on).astype(np.float64)
        per = np.stack([np.bincount(g, weights=hit[:, a], minlength=n_g) for a in range(A)], 1)
        key += per * big ** (len(conf.thresholds) - j)
    err = np.minimum(np.nan_to_num(p.t_err, nan=np.inf), 1e3) * on
    tot = np.stack([np.bincount(g, weights=err[:, a], minlength=n_g) for a in range(A)], 1)
    key -= tot / (1e3 * big)
    return np.argmax(key, axis=1)[g]


def _replay_policy(spec: PolicySpec, preps, lay: _Layout, conf: ReplayConfig) -> list[dict]:
    """The rows of one policy over traverses 1..N-1."""
    rng = np.random.default_rng([conf.seed, sum(map(ord, spec.name))])
    recency = conf.recency if spec.recency else None
    memory: list[tuple[int, np.ndarray | None]] = [(0, None)]
    once = None
    rows = []
    for k in range(1, len(preps)):
        p = preps[k]
        if spec.learning == "oracle":
            arm = _oracle_arms(p, lay, conf)
            rows.append({"traverse_index": k, "traverse_id": p.traverse_id, "policy": spec.name,
                         **_score(p, arm, np.zeros(len(arm)), lay, conf)})
            continue
        if spec.learning == "once":
            once = once or _select(preps, memory, lay, conf, spec.signal, None)
            sel = once
        else:
            sel = _select(preps, memory, lay, conf, spec.signal, recency)
        arm = _frame_arms(sel, p, lay)
        ex, extra = (np.full(len(arm), -1), np.zeros(len(arm)))
        if spec.exploration:
            ex, extra = _explored(spec, sel, preps, memory, p, lay, arm, conf, rng)
        rows.append({"traverse_index": k, "traverse_id": p.traverse_id, "policy": spec.name,
                     **_score(p, arm, extra, lay, conf)})
        if spec.learning == "full":
            memory.append((k, None))
        elif spec.learning == "deploy":
            memory.append((k, _observed(p, arm, ex, len(lay.arms))))
    return rows


def replay(traverses: list[FleetTraverse], conf: ReplayConfig | None = None,
           logs: pd.DataFrame | None = None) -> pd.DataFrame:
    """Replay every policy of ``conf`` over the sequence (module docstring): one row per
    (traverse_index, policy), traverse_index 1..N-1 (traverse 0 trains every policy).

    ``logs`` cut traverse 0's route into logs and slices (default: one log). Errors: fewer
    than two traverses, a repeated traverse id, a duplicated timestamp within a traverse, a
    traverse with no frame near a place of traverse 0's route, an arm without a compute cost.
    A traverse older than an earlier one is allowed: its samples are weighted by its own time.
    """
    conf = conf or ReplayConfig()
    specs = [parse_policy(n) for n in conf.policy_names]
    lay = _layout(traverses, conf, logs)
    need_proxy = any(s.signal == "proxy" for s in specs)
    preps = [_prepare(t, k, lay, conf, need_proxy) for k, t in enumerate(traverses)]
    if conf.half_life_days is not None and any(s.recency for s in specs):
        check_day_weighting({str(k): int(q.capture_us.min()) for k, q in enumerate(preps)},
                            {str(k): int(q.capture_us.max()) for k, q in enumerate(preps)})
    rows = [r for s in specs for r in _replay_policy(s, preps, lay, conf)]
    df = pd.DataFrame(rows)
    rank = df["policy"].map({n: i for i, n in enumerate(conf.policy_names)})
    return df.assign(_r=rank).sort_values(["traverse_index", "_r"], kind="stable").drop(
        columns="_r").reset_index(drop=True)


def judge_proxy(traverses: list[FleetTraverse], conf: ReplayConfig | None = None,
                logs: pd.DataFrame | None = None) -> pd.DataFrame:
    """The proxy judged against the ground truth, per traverse index k >= 1: the share of
    places where the selection learned from the proxy of traverses 0..k-1 chooses the arm the
    one learned from their ground truth chooses (``agreement_percent``), and the recall at
    each tolerance on traverse k of the two (``recall_truth_<t>_<r>``, ``recall_proxy_...``).
    """
    conf = conf or ReplayConfig()
    lay = _layout(traverses, conf, logs)
    preps = [_prepare(t, k, lay, conf, True) for k, t in enumerate(traverses)]
    rows = []
    for k in range(1, len(preps)):
        memory = [(j, None) for j in range(k)]
        row = {"traverse_index": k, "traverse_id": preps[k].traverse_id}
        sels = {s: _select(preps, memory, lay, conf, s, None) for s in ("truth", "proxy")}
        row["agreement_percent"] = 100.0 * float(np.mean(sels["truth"].chosen ==
                                                         sels["proxy"].chosen))
        for s, sel in sels.items():
            sc = _score(preps[k], _frame_arms(sel, preps[k], lay), np.zeros(len(preps[k].place)),
                        lay, conf)
            row.update({k_.replace("recall_", f"recall_{s}_"): v for k_, v in sc.items()
                        if k_.startswith("recall_")})
        rows.append(row)
    return pd.DataFrame(rows)
