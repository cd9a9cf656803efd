"""Exploration under deploy feedback: Thompson sampling on a Bayesian bootstrap of each arm's
expected cost, an upper confidence bound on its standard error, and the budget."""

import numpy as np
import pytest

from placecam.errors import InputError
from placecam.selection.cost import CostConfig, expected_cost_exact
from placecam.selection.exploration import (
    ExplorationConfig,
    cost_mean_se,
    explore,
    kernel_costs,
    plan_exploration,
    thompson_best_share,
    thompson_priority,
    ucb_priority,
)


def test_a_windows_exact_expected_cost_is_the_mean_of_its_kernel_costs():
    rng = np.random.default_rng(0)
    x = np.exp(rng.normal(-1.5, 0.8, (3, 2, 40)))
    x[0, 1, 5:] = np.nan  # padding
    x[1, 0, 3] = np.inf  # a failure
    kc = kernel_costs(x)
    assert kc[1, 0, 3] == pytest.approx(4.0)  # x_max^2
    assert np.isnan(kc[0, 1, 5:]).all()
    m, _ = cost_mean_se(kc)
    np.testing.assert_allclose(m, expected_cost_exact(x), rtol=1e-12)
    w = rng.random(x.shape)
    np.testing.assert_allclose(cost_mean_se(kc, w)[0], expected_cost_exact(x, weights=w),
                               rtol=1e-12)


def test_the_standard_error_counts_fresh_samples_so_stale_ones_widen_it():
    kc = np.array([[[1.0, 3.0, 1.0, 3.0]]])
    m, se = cost_mean_se(kc)
    assert m[0, 0] == 2.0 and se[0, 0] == pytest.approx(0.5)  # sd 1, 4 samples
    m, se = cost_mean_se(kc, np.full(kc.shape, 1 / 16))  # four half-lives old
    assert m[0, 0] == 2.0 and se[0, 0] == pytest.approx(2.0)  # 1 / sqrt(1/4)
    m, se = cost_mean_se(np.full((1, 1, 3), np.nan))
    assert np.isnan(m[0, 0]) and se[0, 0] == np.inf


def test_thompson_draws_favour_the_clearly_better_arm_and_split_a_tie():
    rng = np.random.default_rng(1)
    kc = np.stack([np.full((40,), 0.1), np.full((40,), 1.0)])[None] + rng.random((1, 2, 40)) * 0.01
    share = thompson_best_share(kc, None, 64, np.random.default_rng(0))
    assert share.tolist() == [[1.0, 0.0]]
    base = rng.random(40)
    tie = np.stack([base, rng.permutation(base)])[None]  # the same costs: a true tie
    share = thompson_best_share(tie, None, 400, np.random.default_rng(0))
    assert 0.3 <= share[0, 0] <= 0.7 and share.sum() == pytest.approx(1.0)
    again = thompson_best_share(tie, None, 400, np.random.default_rng(0))
    assert (again == share).all()  # seeded


def test_a_stale_close_second_is_explored_and_a_fresh_one_is_not():
    rng = np.random.default_rng(2)
    chosen_arm = 0.129 + 0.05 * rng.standard_normal(41)
    second = 0.168 + 0.05 * rng.standard_normal(41)
    kc = np.stack([chosen_arm, second])[None]
    fresh = np.ones(kc.shape)
    stale = fresh.copy()
    stale[0, 1] = 1 / 16  # the second arm last seen four half-lives ago
    chosen = np.array([0])
    p_fresh, _ = thompson_priority(kc, fresh, chosen, 200, np.random.default_rng(0))
    p_stale, alt = thompson_priority(kc, stale, chosen, 200, np.random.default_rng(0))
    assert p_fresh[0] <= 0.01 and p_stale[0] >= 0.05 and alt[0] == 1
    g_fresh, _ = ucb_priority(kc, fresh, chosen, 2.0)
    g_stale, alt = ucb_priority(kc, stale, chosen, 2.0)
    assert g_fresh[0] < 0 < g_stale[0] and alt[0] == 1


def test_the_plan_spends_at_most_the_budget_on_the_most_uncertain_places():
    priority = np.array([0.5, 0.9, 0.1, 0.0, 0.7])
    alt = np.array([1, 2, 1, 1, 1])
    frames = np.array([10, 10, 10, 10, 10])
    cams = np.array([1, 1, 3])  # arm 2 is a three-camera arm
    # 5 % of 400 localizations = 20 extra: place 1 costs 30 (too much) -> nothing fits first
    assert plan_exploration(priority, alt, frames, cams, 400.0, 0.05).tolist() == [-1] * 5
    # 10 % = 40: place 1 (30), then place 4 (10); place 0 would exceed
    assert plan_exploration(priority, alt, frames, cams, 400.0, 0.10).tolist() == \
        [-1, 2, -1, -1, 1]
    assert plan_exploration(priority, alt, frames, cams, 400.0, 0.0).tolist() == [-1] * 5


def test_explore_is_seeded_and_keeps_to_the_budget():
    rng = np.random.default_rng(3)
    kc = rng.random((50, 3, 30))
    chosen = np.argmin(kc.mean(axis=2), axis=1)
    frames = np.full(50, 10)
    conf = ExplorationConfig("thompson", budget=0.05)
    a = explore(kc, None, chosen, frames, np.ones(3), 500.0, conf, np.random.default_rng(0))
    b = explore(kc, None, chosen, frames, np.ones(3), 500.0, conf, np.random.default_rng(0))
    assert (a == b).all() and (a >= 0).sum() == 2  # 25 extra allowed, 10 per place
    assert not (a == chosen)[a >= 0].any()
    u = explore(kc, None, chosen, frames, np.ones(3), 500.0, ExplorationConfig("ucb"),
                np.random.default_rng(0))
    assert (u >= 0).sum() == 2


def test_bad_exploration_options_are_errors_naming_the_option():
    with pytest.raises(InputError, match="replay.exploration.method: must be one of thompson, "
                                         "ucb, got 'greedy'"):
        ExplorationConfig("greedy")
    with pytest.raises(InputError, match="replay.exploration.budget"):
        ExplorationConfig(budget=1.5)
    assert kernel_costs(np.array([[0.0]]), CostConfig(x_max=1.0, p=1.0))[0, 0] == \
        pytest.approx(0.1 * np.sqrt(2 / np.pi), rel=1e-9)


def test_samples_of_one_observation_share_their_pseudo_count_in_a_draw():
    # arm 0: one observation (cost 1.0 or 0.0) seen in 20 windows' copies, per sample
    # groups: the draws cannot resample copies of one observation apart
    kc = np.array([[[0.0] * 10 + [1.0] * 10, [0.45] * 20]])
    one_each = thompson_best_share(kc, None, 4000, np.random.default_rng(0))
    groups = np.array([[[0] * 10 + [1] * 10, list(range(2, 22))]])
    two_obs = thompson_best_share(kc, None, 4000, np.random.default_rng(0), groups)
    # arm 0's draw is a Beta(10, 10) mean for 20 observations, P(< 0.45) = 0.33; a Beta(1, 1)
    # for two, P(< 0.45) = 0.45
    assert one_each[0, 0] == pytest.approx(0.33, abs=0.02)
    assert two_obs[0, 0] == pytest.approx(0.45, abs=0.02)
