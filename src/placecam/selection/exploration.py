"""Exploration under deploy-mode feedback: which extra arms to localize, and where.

In deployment a vehicle localizes only the arm its selection chose, so only that arm's
statistics are refreshed; the others go stale. An exploration policy localizes an extra arm
at the places where the choice is most uncertain, on a bounded budget: the extra camera
localizations of a traverse are at most ``budget`` (5 %) of the cameras its deploy choice
localizes.

Both methods work on the per-place samples of the selection's expected cost, each sample
costed by its own kernel (:func:`kernel_costs`: ``E[c(|x_i + h Z|)]``, so a window's exact
KDE expected cost is the weighted mean of its kernel costs) with its recency weight ``w_i``
(1 without recency weighting, ``0.5 ** (age / half_life)`` with it; :class:`store.Recency`):

- **Thompson sampling** on a Bayesian bootstrap of each arm's expected cost: a draw gives
  every sample the pseudo-count ``g_i ~ Gamma(w_i, 1)`` and costs the arm at
  ``sum g_i c_i / sum g_i`` (Rubin's Bayesian bootstrap, recency weights as concentrations,
  so stale samples make a wide posterior). Over ``n_draws`` draws, the share of draws in
  which each arm is the cheapest is Thompson sampling's probability of playing it. A place's
  priority is the probability that its chosen arm is not the best; the arm explored there is
  the one the draws pick most often besides the chosen one.
- **Upper confidence bound** on the standard error: each arm's optimistic cost
  ``m - beta * se`` with ``m`` the weighted mean of its kernel costs and
  ``se = sd / sqrt(sum w)`` (the weights count fresh samples, so stale statistics have a
  large standard error). A place's priority is by how much the best optimistic alternative
  undercuts the chosen arm's cost; the arm explored is that alternative.

:func:`plan_exploration` then spends the budget on the places of highest positive priority.
An arm without a sample at a place is not explored there (nothing ranks it). Every function
is pure (numpy in, numpy out); randomness only through the ``Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from ..errors import InputError
from ..utils.validate import one_of, positive
from .cost import CostConfig, expected_cost_exact

METHODS = ("thompson", "ucb")


@dataclass
class ExplorationConfig:
    """The exploration policy: method, budget (extra localizations as a fraction of the deploy
    choice's), Thompson draws and the UCB's width in standard errors."""

    method: str = "thompson"
    budget: float = 0.05
    n_draws: int = 64
    beta: float = 2.0

    def __post_init__(self) -> None:
        w = "replay.exploration"
        one_of(self.method, METHODS, f"{w}.method")
        positive(self.budget, f"{w}.budget", allow_zero=True)
        if self.budget > 1:
            raise InputError(f"is a fraction of the deploy localizations (0..1], got "
                             f"{self.budget!r}", f"{w}.budget")
        self.n_draws = positive(self.n_draws, f"{w}.n_draws", integer=True)
        positive(self.beta, f"{w}.beta", allow_zero=True)


def kernel_costs(samples: np.ndarray, conf: CostConfig | None = None) -> np.ndarray:
    """Each sample's own kernel cost ``E[c(|x_i + h Z|)]`` [..., S] (NaN padding stays NaN, a
    failure costs x_max^p): the exact KDE expected cost of a one-sample window."""
    conf = conf or CostConfig()
    x = np.asarray(samples, np.float64)
    return expected_cost_exact(x[..., None], conf.bandwidth, conf.p, conf.x_max)


def _weights(kc: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
    valid = ~np.isnan(kc)
    w = np.ones(kc.shape) if weights is None else np.asarray(weights, np.float64)
    return np.where(valid, w, 0.0)


def cost_mean_se(kc: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean of kernel costs ``kc`` [..., S] and its standard error
    ``sd / sqrt(sum w)``, each [...]; NaN (mean) and inf (se) without a sample."""
    w = _weights(kc, weights)
    c = np.nan_to_num(kc)
    sw = w.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = (w * c).sum(axis=-1) / sw
        var = (w * (c - m[..., None]) ** 2).sum(axis=-1) / sw
        se = np.sqrt(var / sw)
    return np.where(sw > 0, m, np.nan), np.where(sw > 0, se, np.inf)


def thompson_best_share(kc: np.ndarray, weights: np.ndarray | None, n_draws: int,
                        rng: np.random.Generator, groups: np.ndarray | None = None) -> np.ndarray:
    """Share of ``n_draws`` Bayesian-bootstrap draws in which each arm is the cheapest,
    [P x C] for kernel costs [P x C x S]; arms without a sample never are.

    ``groups`` [P x C x S] (optional) names the observation each sample is: samples of one
    observation (a frame in several overlapping places) share their pseudo-count in a draw,
    so a draw resamples the observations, once each. Only the samples are drawn for (not the
    NaN padding)."""
    w = _weights(kc, weights)
    P, C = kc.shape[:2]
    flat = np.flatnonzero(w.reshape(-1) > 0)
    row = flat // kc.shape[2]
    cv = np.nan_to_num(kc).reshape(-1)[flat]
    if groups is None:
        inv = np.arange(len(flat))
        wu = w.reshape(-1)[flat]
    else:
        _, first, inv = np.unique(np.asarray(groups).reshape(-1)[flat], return_index=True,
                                  return_inverse=True)
        wu = w.reshape(-1)[flat][first]
    wu = np.maximum(wu, 1e-30).astype(np.float32)
    # the sums of every row in one sparse product per block of draws: [rows x observations]
    M = sparse.csr_matrix((cv, (row, inv)), shape=(P * C, len(wu)))
    N = sparse.csr_matrix((np.ones(len(row)), (row, inv)), shape=(P * C, len(wu)))
    has = np.bincount(row, minlength=P * C) > 0
    mean = cost_mean_se(kc, weights)[0].reshape(-1)
    wins = np.zeros((P, C))
    rows = np.arange(P)
    for d0 in range(0, n_draws, 16):
        nd = min(16, n_draws - d0)
        g = rng.standard_gamma(np.repeat(wu[:, None], nd, axis=1), dtype=np.float32)
        g = g.astype(np.float64)
        num, den = M @ g, N @ g  # [rows x nd]
        with np.errstate(invalid="ignore", divide="ignore"):
            draw = np.where(has[:, None] & (den > 0), num / den, np.inf)
        # a draw whose pseudo-counts all underflow keeps the arm's weighted mean
        draw = np.where(has[:, None] & ~(den > 0), mean[:, None], draw)
        draw = draw.reshape(P, C, nd)
        best = np.argmin(draw, axis=1)  # [P x nd]
        ok = np.isfinite(np.take_along_axis(draw, best[:, None, :], axis=1)[:, 0, :])
        np.add.at(wins, (np.broadcast_to(rows[:, None], best.shape)[ok], best[ok]), 1)
    return wins / n_draws


def thompson_priority(kc: np.ndarray, weights: np.ndarray | None, chosen: np.ndarray,
                      n_draws: int, rng: np.random.Generator, decided_sigmas: float = 4.0,
                      groups: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per place: the probability that the chosen arm (index [P], -1 none) is not the best,
    and the arm to explore (the draws' most frequent winner besides it; -1 none).

    A place where every other arm's cost is ``decided_sigmas`` standard errors above the
    chosen arm's (each side) is decided: no draw would pick another arm, so none is made
    there (priority 0)."""
    rows = np.arange(len(chosen))
    ch = np.maximum(chosen, 0)
    mean, se = cost_mean_se(kc, weights)
    se = np.where(np.isfinite(se), se, 0.0)
    hi = np.where(chosen >= 0, mean[rows, ch] + decided_sigmas * se[rows, ch], np.inf)
    lo = np.where(np.isfinite(mean), mean - decided_sigmas * se, np.inf)
    lo[rows, ch] = np.inf
    open_ = np.flatnonzero((lo < hi[:, None]).any(axis=1))
    share = np.zeros(kc.shape[:2])
    share[rows, ch] = 1.0
    if len(open_):
        w = None if weights is None else np.asarray(weights)[open_]
        g = None if groups is None else np.asarray(groups)[open_]
        share[open_] = thompson_best_share(kc[open_], w, n_draws, rng, g)
    p_not = 1.0 - np.where(chosen >= 0, share[rows, ch], 0.0)
    alt_share = share.copy()
    alt_share[rows, ch] = -1.0
    key = alt_share - 1e-9 * np.nan_to_num(mean, nan=np.inf).clip(max=1e6)  # ties: cheaper
    alt = np.argmax(key, axis=1)
    alt = np.where(alt_share[rows, alt] > 0, alt, -1)
    return np.where(alt >= 0, p_not, 0.0), alt


def ucb_priority(kc: np.ndarray, weights: np.ndarray | None, chosen: np.ndarray,
                 beta: float) -> tuple[np.ndarray, np.ndarray]:
    """Per place: how much the best optimistic alternative (``m - beta * se``) undercuts the
    chosen arm's mean cost (<= 0: no reason to explore), and that alternative (-1 none)."""
    m, se = cost_mean_se(kc, weights)
    rows = np.arange(len(chosen))
    ch = np.maximum(chosen, 0)
    lcb = np.where(np.isfinite(m), m - beta * np.where(np.isfinite(se), se, 0.0), np.inf)
    lcb[rows, ch] = np.inf
    alt = np.argmin(lcb, axis=1)
    best = lcb[rows, alt]
    gap = np.where(chosen >= 0, m[rows, ch], np.inf) - best
    ok = np.isfinite(best)
    return np.where(ok, np.nan_to_num(gap, posinf=1e9), 0.0), np.where(ok, alt, -1)


def plan_exploration(priority: np.ndarray, alt: np.ndarray, frames_per_place: np.ndarray,
                     cameras_per_arm: np.ndarray, base_localizations: float,
                     budget: float) -> np.ndarray:
    """The arm to explore at each place (-1 none): places by falling positive priority while
    the extra camera localizations (its frames x the arm's cameras) stay within ``budget``
    x ``base_localizations``."""
    out = np.full(len(priority), -1, np.int64)
    cand = np.flatnonzero((priority > 0) & (alt >= 0) & (frames_per_place > 0))
    if not len(cand) or budget <= 0:
        return out
    order = cand[np.argsort(-priority[cand], kind="stable")]
    extra = frames_per_place[order] * np.asarray(cameras_per_arm)[alt[order]]
    fits = np.cumsum(extra) <= budget * base_localizations + 1e-9
    take = order[fits] if fits.all() else order[: int(np.argmin(fits))]
    out[take] = alt[take]
    return out


def explore(kc: np.ndarray, weights: np.ndarray | None, chosen: np.ndarray,
            frames_per_place: np.ndarray, cameras_per_arm: np.ndarray,
            base_localizations: float, conf: ExplorationConfig,
            rng: np.random.Generator, groups: np.ndarray | None = None) -> np.ndarray:
    """The arm to explore at each place [P] (-1 none), by ``conf.method``, from the places'
    kernel costs [P x C x S] and weights (and Thompson's observation ``groups``), the chosen
    arm per place, and the budget."""
    if conf.method == "thompson":
        pri, alt = thompson_priority(kc, weights, chosen, conf.n_draws, rng, groups=groups)
    else:
        pri, alt = ucb_priority(kc, weights, chosen, conf.beta)
    return plan_exploration(pri, alt, frames_per_place, cameras_per_arm, base_localizations,
                            conf.budget)
