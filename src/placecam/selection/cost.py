"""Expected cost of pose errors under a Gaussian KDE (the paper's Eqs. 1-3).

Errors x >= 0, a failed localization is x = +inf. f is the Gaussian KDE of the samples with
bandwidth h; c(x) = min(x, x_max)^p. A KDE sample below zero is costed at its absolute value
(the same as reflecting the KDE at 0), and a failure costs x_max^p.

Arrays of samples are ``[..., S]`` with NaN padding where a place/camera has fewer than S
samples, so a whole places x cameras table is costed in one vectorized call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from ..utils.validate import one_of, positive

SQRT_2PI = np.sqrt(2.0 * np.pi)
COST_METHODS = ("mc", "exact")


@dataclass
class CostConfig:
    """Cost and KDE parameters (defaults are the paper's)."""

    p: float = 2.0
    x_max: float = 2.0
    bandwidth: float = 0.1
    n_samples: int = 10_000
    method: str = "mc"  # "mc" (the paper) or "exact"
    seed: int = 0

    def __post_init__(self) -> None:
        w = "selection.cost"
        positive(self.p, f"{w}.p")
        positive(self.x_max, f"{w}.x_max")
        positive(self.bandwidth, f"{w}.bandwidth")
        self.n_samples = positive(self.n_samples, f"{w}.n_samples", integer=True)
        one_of(self.method, COST_METHODS, f"{w}.method")
        self.seed = positive(self.seed, f"{w}.seed", integer=True, allow_zero=True)


def cost_fn(x: np.ndarray, p: float = 2.0, x_max: float = 2.0) -> np.ndarray:
    """c(x) = min(|x|, x_max)^p; +inf (a failure) costs x_max^p."""
    return np.minimum(np.abs(x), x_max) ** p


def _phi(z: np.ndarray) -> np.ndarray:
    return np.exp(-0.5 * z * z) / SQRT_2PI


def _partial_moments(mu: np.ndarray, h: float, a: float, b: float, kmax: int) -> list[np.ndarray]:
    """I_k = E[Y^k 1{a <= Y <= b}] for Y ~ N(mu, h^2), k = 0..kmax (recursion on k)."""
    al = (a - mu) / h
    be = (b - mu) / h
    pa, pb = _phi(al), _phi(be)
    moments = [ndtr(be) - ndtr(al)]
    for k in range(1, kmax + 1):
        prev2 = moments[k - 2] if k >= 2 else 0.0
        moments.append(
            mu * moments[k - 1] + (k - 1) * h * h * prev2 - h * (b ** (k - 1) * pb - a ** (k - 1) * pa)
        )
    return moments


def _raw_moment(mu: np.ndarray, h: float, k: int) -> np.ndarray:
    """E[Y^k] for Y ~ N(mu, h^2) (no truncation)."""
    m0, m1 = np.ones_like(mu), mu
    if k == 0:
        return m0
    for j in range(2, k + 1):
        m0, m1 = m1, mu * m1 + (j - 1) * h * h * m0
    return m1


def _per_sample_cost_exact_full(mu: np.ndarray, h: float, p: float, x_max: float) -> np.ndarray:
    """E[c(|mu + h Z|)] for finite sample values mu, with both folds and the ceiling."""
    m = x_max
    if float(p).is_integer():
        k = int(p)
        if k % 2 == 0:
            inside = _partial_moments(mu, h, -m, m, k)
            e_in, p_in = inside[k], inside[0]
        else:
            pos = _partial_moments(mu, h, 0.0, m, k)
            neg = _partial_moments(mu, h, -m, 0.0, k)
            e_in = pos[k] - neg[k]  # E[|Y|^k] on [-m, 0] is -E[Y^k] there for odd k
            p_in = pos[0] + neg[0]
        return np.maximum(e_in, 0.0) + m**p * np.clip(1.0 - p_in, 0.0, 1.0)
    # Non-integer p: Gauss-Legendre quadrature of the folded density on [0, m].
    nodes, weights = np.polynomial.legendre.leggauss(64)
    y = 0.5 * m * (nodes + 1.0)
    w = 0.5 * m * weights
    mu_ = mu[..., None]
    folded = (_phi((y - mu_) / h) + _phi((y + mu_) / h)) / h
    e_in = np.sum(w * y**p * folded, axis=-1)
    p_in = ndtr((m - mu) / h) - ndtr((-m - mu) / h)
    return e_in + m**p * np.clip(1.0 - p_in, 0.0, 1.0)


# Beyond this many bandwidths from a fold (0) or the ceiling (x_max) a kernel's mass on the
# other side is below 1e-15, so the untruncated moment (or the ceiling) is exact to double precision.
_TAIL_SIGMAS = 8.0


def _per_sample_cost_exact(mu: np.ndarray, h: float, p: float, x_max: float) -> np.ndarray:
    """E[c(|mu + h Z|)] for finite, non-negative sample values mu (1-D)."""
    p, x_max = float(p), float(x_max)
    out = np.full(mu.shape, x_max**p, dtype=np.float64)
    far = mu >= x_max + _TAIL_SIGMAS * h
    even = float(p).is_integer() and int(p) % 2 == 0
    lo = -x_max if even else 0.0  # where |y|^p stops being the polynomial y^p
    inner = (mu - _TAIL_SIGMAS * h > lo) & (mu + _TAIL_SIGMAS * h < x_max)
    if float(p).is_integer() and inner.any():
        out[inner] = _raw_moment(mu[inner], h, int(p))
    rest = ~far & ~(inner & float(p).is_integer())
    if rest.any():
        out[rest] = _per_sample_cost_exact_full(mu[rest], h, p, x_max)
    return out


def _weights(samples: np.ndarray, weights: np.ndarray | None) -> np.ndarray | None:
    """Sample weights [..., S] checked against ``samples`` (None: every sample weighs 1)."""
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != samples.shape:
        raise ValueError(f"weights {w.shape} must have the samples' shape {samples.shape}")
    valid = ~np.isnan(samples)
    if (valid & ~(np.isfinite(w) & (w >= 0))).any():
        raise ValueError("weights of samples must be finite and >= 0")
    return np.where(valid, w, 0.0)


def expected_cost_exact(
    samples: np.ndarray, h: float = 0.1, p: float = 2.0, x_max: float = 2.0,
    chunk: int = 4_000_000, weights: np.ndarray | None = None,
) -> np.ndarray:
    """Exact E[c(X)] under the KDE of ``samples`` [..., S] (NaN = padding, inf = failure).

    The KDE is a mixture of N(x_i, h^2) with weights ``weights`` [..., S] (default: equal),
    so E[c] is the weighted mean over samples of each kernel's expected cost: the normal's
    raw moment far from the fold and the ceiling, truncated-normal moments near them
    (integer p), quadrature otherwise. Returns [...]; NaN where there is no sample (or no
    weight).
    """
    x = np.asarray(samples, dtype=np.float64)
    w_all = _weights(x, weights)
    shape = x.shape[:-1]
    flat = x.reshape(-1, x.shape[-1])
    wflat = None if w_all is None else w_all.reshape(flat.shape)
    out = np.empty(len(flat))
    rows = max(1, chunk // max(1, flat.shape[1]))
    for i in range(0, len(flat), rows):
        blk = flat[i : i + rows]
        valid = ~np.isnan(blk)
        # padding -> 0 (masked below); failures (inf) land in the "far" branch: x_max^p
        c = _per_sample_cost_exact(np.where(valid, np.abs(blk), 0.0).ravel(), h, p, x_max)
        c = np.where(valid, c.reshape(blk.shape), 0.0)
        if wflat is None:
            n = valid.sum(axis=1)
            num = c.sum(axis=1)
        else:
            wb = wflat[i : i + rows]
            n = wb.sum(axis=1)
            num = (wb * c).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[i : i + rows] = np.where(n > 0, num / n, np.nan)
    return out.reshape(shape)


def _cost_of_draws(draws: np.ndarray, p: float, x_max: float) -> np.ndarray:
    """c of KDE draws [R x n] float32, in place: min(|x|, x_max)^p (inf, a failure: x_max^p)."""
    c = np.minimum(np.abs(draws, out=draws), np.float32(x_max), out=draws)
    if p == 2:
        c *= c
    elif p != 1:
        c **= np.float32(p)
    return c


def _weighted_draw_indices(cdf: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per row of normalized CDFs [R x S], the sample index each uniform draw ``u`` [n]
    picks by the inverse CDF (the number of CDF values <= u). The draws are sorted once: a
    CDF value at sorted position ``pos`` counts for every draw from ``pos`` on, so a row's
    indices are a cumulative count, mapped back to the draws' order."""
    R, S = cdf.shape
    n = len(u)
    order = np.argsort(u, kind="stable")
    pos = np.searchsorted(u[order], cdf, side="left")  # [R x S]: draws below each CDF value
    hits = np.bincount((pos + (n + 1) * np.arange(R)[:, None]).ravel(), minlength=R * (n + 1))
    k_sorted = np.cumsum(hits.reshape(R, n + 1)[:, :n], axis=1)
    k = np.empty_like(k_sorted)
    k[:, order] = k_sorted
    return k


def expected_cost_mc(
    samples: np.ndarray, h: float = 0.1, p: float = 2.0, x_max: float = 2.0,
    n: int = 10_000, rng: np.random.Generator | None = None, chunk_draws: int = 200_000,
    with_se: bool = True, weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Monte Carlo E[c(X)] (the paper's method): draw ``n`` points from the KDE and average.

    A KDE draw picks one sample (uniformly, or with probability proportional to ``weights``
    [..., S]) and adds h * N(0, 1); a failure sample stays a failure. Returns (mean,
    standard error), each [...]; NaN where there is no sample. Memory is bounded by
    ``chunk_draws`` values at a time. Deterministic for a seeded ``rng``, whatever the
    chunking. ``with_se=False`` skips the standard error (returned as NaN).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    x = np.asarray(samples, dtype=np.float64)
    w_all = _weights(x, weights)
    shape = x.shape[:-1]
    flat = x.reshape(-1, x.shape[-1])
    valid = ~np.isnan(flat)
    counts = valid.sum(axis=1)
    # Move valid samples to the front of each row so index k < count picks a real sample.
    order = np.argsort(~valid, axis=1, kind="stable")
    packed = np.take_along_axis(flat, order, axis=1).astype(np.float32)
    mean = np.full(len(flat), np.nan)
    se = np.full(len(flat), np.nan)
    # Common random numbers: one set of N uniform and normal draws serves every place and
    # camera. Each row is still an unbiased N-draw estimate from its own KDE, and cameras of a
    # place are compared on the same draws, so their ranking is less noisy than with
    # independent draws (a standard variance reduction for comparing alternatives).
    u = rng.random(n, dtype=np.float32)
    z = (h * rng.standard_normal(n, dtype=np.float32)).astype(np.float32)
    rows = max(1, chunk_draws // max(1, n))

    def store(r: np.ndarray, c: np.ndarray) -> None:
        mean[r] = c.mean(axis=1, dtype=np.float64)
        if with_se and n > 1:
            se[r] = c.std(axis=1, ddof=1, dtype=np.float64) / np.sqrt(n)

    if w_all is not None:  # inverse CDF of each row's weights, on the same uniform draws
        wp = np.take_along_axis(w_all.reshape(flat.shape), order, axis=1)
        cdf = np.cumsum(wp, axis=1)
        live = np.flatnonzero((counts > 0) & (cdf[:, -1] > 0))
        u64 = u.astype(np.float64)
        for i in range(0, len(live), rows):
            r = live[i : i + rows]
            k = _weighted_draw_indices(cdf[r] / cdf[r, -1:], u64)
            k = np.minimum(k, counts[r, None] - 1)
            draws = np.take_along_axis(packed[r], k, axis=1) + z[None, :]
            store(r, _cost_of_draws(draws, p, x_max))
        return mean.reshape(shape), se.reshape(shape)
    # Rows with the same number of samples share the same draw indices: gather by columns.
    for cnt in np.unique(counts[counts > 0]):
        k = np.minimum((u * cnt).astype(np.int64), cnt - 1)
        todo = np.flatnonzero(counts == cnt)
        for i in range(0, len(todo), rows):
            r = todo[i : i + rows]
            draws = packed[r][:, k]
            draws += z[None, :]
            store(r, _cost_of_draws(draws, p, x_max))
    return mean.reshape(shape), se.reshape(shape)


def expected_cost(samples: np.ndarray, conf: CostConfig | None = None,
                  weights: np.ndarray | None = None) -> np.ndarray:
    """E[c(X)] by the configured method (``mc``, the paper's, or ``exact``); ``weights``
    [..., S] weight the KDE's kernels (default: equal, the paper's)."""
    conf = conf or CostConfig()
    if conf.method == "exact":
        return expected_cost_exact(samples, conf.bandwidth, conf.p, conf.x_max, weights=weights)
    if conf.method == "mc":
        mean, _ = expected_cost_mc(samples, conf.bandwidth, conf.p, conf.x_max, conf.n_samples,
                                   np.random.default_rng(conf.seed), with_se=False,
                                   weights=weights)
        return mean
    raise ValueError(f"unknown cost method {conf.method!r} (use 'mc' or 'exact')")
