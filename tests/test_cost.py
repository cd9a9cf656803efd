"""The expected cost of the paper's Eqs. 1-3, checked against hand-computed values."""

import numpy as np
import pytest

from placecam.errors import InputError
from placecam.selection.cost import (
    CostConfig,
    cost_fn,
    expected_cost,
    expected_cost_exact,
    expected_cost_mc,
)


def test_cost_function_is_capped_monomial():
    x = np.array([0.0, 1.0, 2.0, 3.0, np.inf])
    np.testing.assert_allclose(cost_fn(x, p=2, x_max=2), [0.0, 1.0, 4.0, 4.0, 4.0])


def test_one_sample_at_one_metre_costs_one_plus_h_squared():
    # E[(1 + hZ)^2] = 1 + h^2 = 1.01 for h = 0.1 (truncation at 2 m is 10 sigma away)
    assert expected_cost_exact(np.array([[1.0]]), h=0.1, p=2, x_max=2)[0] == pytest.approx(1.01, abs=1e-9)


def test_sample_at_zero_costs_h_squared():
    # |hZ|^2 has mean h^2: the KDE is reflected at 0
    assert expected_cost_exact(np.array([[0.0]]), h=0.1, p=2, x_max=2)[0] == pytest.approx(0.01, abs=1e-12)


def test_p1_sample_at_zero_is_mean_of_half_normal():
    # E|hZ| = h sqrt(2/pi)
    v = expected_cost_exact(np.array([[0.0]]), h=0.1, p=1, x_max=2)[0]
    assert v == pytest.approx(0.1 * np.sqrt(2 / np.pi), rel=1e-9)


def test_all_failures_cost_x_max_to_the_p():
    s = np.full((1, 5), np.inf)
    assert expected_cost_exact(s, p=2, x_max=2)[0] == 4.0
    m, se = expected_cost_mc(s, p=2, x_max=2, n=1000)
    assert m[0] == 4.0 and se[0] == 0.0


def test_far_sample_costs_the_ceiling():
    assert expected_cost_exact(np.array([[10.0]]), h=0.1, p=3, x_max=2)[0] == pytest.approx(8.0)


def test_padding_is_ignored_and_empty_rows_are_nan():
    s = np.array([[1.0, np.nan, np.nan], [np.nan, np.nan, np.nan]])
    e = expected_cost_exact(s)
    assert e[0] == pytest.approx(1.01) and np.isnan(e[1])


def test_mixture_is_mean_of_per_sample_costs():
    s = np.array([[1.0, 0.0, np.inf]])
    assert expected_cost_exact(s)[0] == pytest.approx((1.01 + 0.01 + 4.0) / 3)


@pytest.mark.parametrize("p", [1, 2, 3])
def test_monte_carlo_agrees_with_exact_within_three_standard_errors(p):
    rng = np.random.default_rng(3)
    s = np.abs(rng.normal(0.2, 0.6, (1, 4, 40)))  # one place x four cameras
    s[s > 1.6] = np.inf
    s[:, :, 35:] = np.nan
    exact = expected_cost_exact(s, 0.1, p, 2.0)
    mc, se = expected_cost_mc(s, 0.1, p, 2.0, n=10_000, rng=np.random.default_rng(0))
    assert np.all(np.abs(mc - exact) <= 3 * se)
    assert np.all(se < 0.05 * exact + 1e-3)


def test_non_integer_p_quadrature_matches_monte_carlo():
    s = np.array([[0.3, 0.8, 1.9, np.inf]])
    exact = expected_cost_exact(s, 0.1, 2.5, 2.0)
    mc, se = expected_cost_mc(s, 0.1, 2.5, 2.0, n=200_000, rng=np.random.default_rng(1))
    assert abs(mc[0] - exact[0]) <= 3 * se[0]


def test_monte_carlo_is_deterministic_for_a_seed_whatever_the_chunking():
    s = np.random.default_rng(0).exponential(0.3, (20, 4, 40))
    a, _ = expected_cost_mc(s, n=5000, rng=np.random.default_rng(5), chunk_draws=10_000)
    b, _ = expected_cost_mc(s, n=5000, rng=np.random.default_rng(5), chunk_draws=10_000_000)
    np.testing.assert_array_equal(a, b)


def test_expected_cost_dispatches_on_method():
    s = np.array([[1.0]])
    assert expected_cost(s, CostConfig(method="exact"))[0] == pytest.approx(1.01)
    assert expected_cost(s, CostConfig(method="mc", n_samples=50_000))[0] == pytest.approx(1.01, abs=0.01)
    with pytest.raises(InputError, match=r"^selection.cost.method: must be one of mc, exact, got 'bogus'$"):
        CostConfig(method="bogus")


@pytest.mark.parametrize("p", [1, 2, 3])
def test_fast_paths_equal_the_truncated_moment_formula(p):
    from placecam.selection.cost import _per_sample_cost_exact, _per_sample_cost_exact_full

    mu = np.linspace(0.0, 3.5, 3501)
    np.testing.assert_allclose(_per_sample_cost_exact(mu, 0.1, p, 2.0),
                               _per_sample_cost_exact_full(mu, 0.1, p, 2.0), rtol=1e-12, atol=1e-14)


def _weighted_kde_cost(mu, w, h, p, x_max):
    """E[c(X)] of the weighted KDE by numerical integration on a fine grid (failures: x_max^p)."""
    from scipy.integrate import quad
    from scipy.stats import norm

    mu, w = np.asarray(mu, float), np.asarray(w, float) / np.sum(w)
    fin = np.isfinite(mu)
    dens = lambda x: np.sum(w[fin] * norm.pdf(x, mu[fin], h))  # noqa: E731
    cost = lambda x: min(abs(x), x_max) ** p * dens(x)  # noqa: E731
    lo, hi = min(mu[fin].min() - 10 * h, -x_max), max(mu[fin].max() + 10 * h, x_max)
    inner = quad(cost, lo, hi, points=[-x_max, 0.0, x_max], limit=400)[0]
    tails = x_max ** p * np.sum(w[fin] * (norm.cdf(lo, mu[fin], h) + norm.sf(hi, mu[fin], h)))
    return inner + tails + x_max ** p * np.sum(w[~fin])


@pytest.mark.parametrize("p,x_max,h", [(2, 2.0, 0.1), (1, 2.0, 0.3), (1.5, 1.0, 0.2)])
def test_the_weighted_kde_cost_equals_numerical_integration(p, x_max, h):
    mu = np.array([0.05, 0.3, 1.9, np.inf, 0.02, np.nan])  # a failure and a NaN pad
    w = np.array([1.0, 0.5, 2.0, 0.25, 4.0, 7.0])  # the pad's weight is ignored
    want = _weighted_kde_cost(mu[:5], w[:5], h, p, x_max)
    exact = expected_cost_exact(mu[None], h, p, x_max, weights=w[None])[0]
    assert exact == pytest.approx(want, rel=1e-6)
    mc, se = expected_cost_mc(mu[None], h, p, x_max, n=200_000, rng=np.random.default_rng(1),
                              weights=w[None])
    assert abs(mc[0] - want) < 4 * se[0]


def test_equal_weights_are_the_paper_s_unweighted_kde():
    rng = np.random.default_rng(3)
    s = np.abs(rng.normal(0.3, 0.5, (6, 4, 12)))
    s[0, 0, 5:] = np.nan
    s[1, 2, 3] = np.inf
    ones = np.where(np.isnan(s), np.nan, 1.0)
    np.testing.assert_allclose(expected_cost_exact(s, weights=ones), expected_cost_exact(s),
                               rtol=1e-12)
    mean_w, se = expected_cost_mc(s, n=20_000, weights=3.0 * np.nan_to_num(ones))
    mean, _ = expected_cost_mc(s, n=20_000)
    assert (np.abs(mean_w - mean) < 5 * se + 1e-9).all()


def test_weights_shift_the_cost_toward_the_heavier_samples():
    s = np.array([[0.0, 2.0]])  # a perfect sample and one at the ceiling
    light, heavy = expected_cost_exact(s, weights=np.array([[1.0, 0.0]])), \
        expected_cost_exact(s, weights=np.array([[0.0, 1.0]]))
    assert light[0] == pytest.approx(0.01, abs=1e-6)  # E[Z^2] h^2 = 0.01
    assert heavy[0] == pytest.approx(3.7, abs=0.2)
    with pytest.raises(ValueError, match="finite and >= 0"):
        expected_cost_exact(s, weights=np.array([[1.0, -1.0]]))
    assert np.isnan(expected_cost_exact(s, weights=np.zeros((1, 2)))[0])
