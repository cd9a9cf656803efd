"""The counterfactual fleet replay: each policy learns only from the feedback it would have
had, on a built fleet whose world changes after traverse 3 (the truth is known).

The route is 600 m, a frame a metre, slices of 100 m; arms A, B, C (one camera each) and
gpnp (all three, 0.5 m everywhere). Errors are log-normal about the medians below (log-sd
0.15), no failures:

- s < 200 m (a building replaced): A 0.05 m until traverse 3, then 0.45 m; B 0.3 m; C 1 m.
- 200-500 m (unchanged): A 0.05 m, B 0.6 m, C 1 m.
- s >= 500 m (vegetation cut): A 0.35 m; C 0.40 m until traverse 3, then 0.05 m; B 1 m.
"""

import numpy as np
import pandas as pd
import pytest

from placecam.errors import InputError
from placecam.fleet.replay import (
    DEFAULT_POLICIES,
    FleetTraverse,
    ReplayConfig,
    parse_policy,
    replay,
)
from placecam.selection.cost import CostConfig
from placecam.selection.places import PlaceConfig
from placecam.selection.table import SelectionConfig
from selection_fixtures import frames_table, results_table

WEEK_US = 7 * 86_400 * 1_000_000
R25, R50 = "recall_0.25_2", "recall_0.5_5"


def levels(k: int, s: np.ndarray, change: int = 4) -> dict[str, np.ndarray]:
    """Median error of each arm at arc length s on traverse k (the module docstring)."""
    after = k >= change
    a = np.where(s < 200, 0.45 if after else 0.05, np.where(s < 500, 0.05, 0.35))
    b = np.where(s < 200, 0.3, np.where(s < 500, 0.6, 1.0))
    c = np.where(s < 500, 1.0, 0.05 if after else 0.40)
    return {"A": a, "B": b, "C": c, "gpnp": np.full(len(s), 0.5)}


def fleet(n_traverses: int = 8, n: int = 601, seed: int = 0, change: int = 4,
          weeks=None) -> list[FleetTraverse]:
    """One traverse a week (or at ``weeks``), each 0.3 m to the side of the last."""
    out = []
    s = np.arange(n, dtype=float)
    for k in range(n_traverses):
        rng = np.random.default_rng([seed, k])
        errs = {a: m * np.exp(rng.normal(0, 0.15, n)) for a, m in levels(k, s, change).items()}
        t = int((k if weeks is None else weeks[k]) * WEEK_US)
        out.append(FleetTraverse(f"t{k}", results_table(errs, ts0=t, traverse=f"t{k}"),
                                 frames_table(n, ts0=t, lateral=0.3 * (k % 3)), t))
    return out


CONF = dict(selection=SelectionConfig(places=PlaceConfig(slice_m=100.0),
                                      cost=CostConfig(method="exact")),
            half_life_traverses=1.0)
TRUTH = [p for p in DEFAULT_POLICIES if not p.startswith("selfsup_")]


@pytest.fixture(scope="module")
def table() -> pd.DataFrame:
    return replay(fleet(), ReplayConfig(**CONF, policies=TRUTH))


def at(df: pd.DataFrame, policy: str, col: str) -> np.ndarray:
    """The column of one policy per traverse index 1..7."""
    return df[df["policy"] == policy].sort_values("traverse_index")[col].to_numpy()


def test_traverse_0_only_trains_and_every_policy_has_a_row_per_later_traverse(table):
    assert sorted(set(table["traverse_index"])) == [1, 2, 3, 4, 5, 6, 7]
    assert len(table) == 7 * len(TRUTH)
    cols = ["traverse_index", "traverse_id", "policy", R25, R50, "recall_5_10",
            "failed_slices_0", "failed_slices_1", "failed_slices_2", "failed_slices_percent_0",
            "failed_slices_percent_1", "failed_slices_percent_2", "cameras_per_frame",
            "extra_localizations_percent"]
    assert list(table.columns) == cols
    # before the change every learning policy knows the world: 0.5 m recall >= 99.5 %
    before = table[table["traverse_index"] <= 3]
    assert before[R50].min() >= 99.5


def test_continual_learning_beats_train_once_after_the_building_is_replaced(table):
    once = at(table, "train_once", R50)
    full = at(table, "continual_full_recency", R50)
    assert once[4:].max() <= 92.5  # A's 0.45 m in the first 200 m, forever
    assert full[4:].min() >= 99.0  # B from the traverse after the change
    assert at(table, "train_once", "failed_slices_0")[4:].tolist() == [3, 3, 3]
    assert at(table, "continual_full_recency", "failed_slices_0")[4:].tolist() == [2, 2, 2]


def test_recency_adapts_a_traverse_or_two_faster_than_pooling_every_traverse(table):
    pooled = at(table, "continual_full", R50)
    recent = at(table, "continual_full_recency", R50)
    # one and two traverses after the change the pooled samples still favour A (4 good, 1-2
    # bad); the recency-weighted ones follow the newest traverse
    assert pooled[4] <= 91.0 and pooled[5] <= 91.0 and recent[4] >= 99.0
    # and C's improvement at s >= 500 m: pooled half-way after one traverse, recency at once
    assert at(table, "continual_full", R25)[4] <= 54.0
    assert at(table, "continual_full_recency", R25)[4] >= 67.0


def test_deploy_feedback_gets_stuck_on_a_stale_arm_and_exploration_recovers_within_budget(table):
    stuck = at(table, "continual_deploy_recency", R25)
    assert stuck[4:].max() <= 55.5  # C's improvement at s >= 500 m is never seen
    ucb = at(table, "continual_deploy_ucb_recency", R25)
    assert ucb[4:].min() >= 67.0  # the oracle: 69.2-69.6
    thompson = at(table, "continual_deploy_thompson_recency", R25)
    assert thompson[4] >= 68.0 and thompson[5:].min() >= 67.0
    for m in ("thompson", "ucb"):
        extra = table.loc[table["policy"].str.contains(m), "extra_localizations_percent"]
        assert extra.max() <= 5.0 + 1e-9 and extra.max() >= 4.9
    # without recency a stale arm is not uncertain: exploration does not find C
    assert at(table, "continual_deploy_thompson", R25)[4:].max() <= 51.5
    assert at(table, "continual_deploy_ucb", R25)[4:].max() <= 51.5
    # the deploy choices localize one camera a frame; exploration adds at most 5 %
    cpf = table.loc[table["policy"].str.startswith("continual_deploy"), "cameras_per_frame"]
    assert cpf.min() == 1.0 and cpf.max() <= 1.05 + 1e-9


def test_exploration_recovers_in_every_seed_thompson_a_traverse_later_in_some():
    pols = ["continual_deploy_thompson_recency", "continual_deploy_ucb_recency"]
    got = {p: [] for p in pols}
    for seed in range(4):
        t = replay(fleet(), ReplayConfig(**CONF, seed=seed, policies=pols))
        for p in pols:
            got[p].append(at(t, p, R25))
    th = np.array(got["continual_deploy_thompson_recency"])
    # the oracle: 69.2-69.6; stuck without exploration: <= 53.6
    assert th[:, 4].min() >= 60.0 and th[:, 5:].min() >= 65.0 and th[:, 6].min() >= 67.0
    assert np.array(got["continual_deploy_ucb_recency"])[:, 4:].min() >= 67.0


def test_the_hindsight_oracle_bounds_every_policy_at_the_tightest_tolerance(table):
    best = table.pivot(index="traverse_index", columns="policy", values=R25)
    assert (best["oracle"].to_numpy()[:, None] >= best.to_numpy() - 1e-9).all()
    assert best.loc[5, "oracle"] >= 69.0 and best.loc[5, "train_once"] <= 50.5


def test_an_older_traverse_folded_in_later_is_weighted_by_its_own_time():
    # t1 (before the change) and t2 (after) swapped in the sequence, each at its own week
    conf = ReplayConfig(**CONF, policies=["continual_full_recency", "continual_full"])
    fl = fleet(4, change=2)
    a = replay(fl, conf)
    b = replay([fl[0], fl[2], fl[1], fl[3]], conf)
    last = [x[x["traverse_index"] == 3].drop(columns="traverse_id").reset_index(drop=True)
            for x in (a, b)]
    pd.testing.assert_frame_equal(*last)
    r = last[0].set_index("policy")[R50]
    assert r["continual_full_recency"] >= r["continual_full"] + 5.0  # the weights matter
    days = ReplayConfig(**{**CONF, "half_life_traverses": None}, half_life_days=7.0,
                        policies=["continual_full_recency"])
    ra = replay(fl, days)
    rb = replay([fl[0], fl[2], fl[1], fl[3]], days)
    assert ra.iloc[-1][R50] == rb.iloc[-1][R50]


def test_results_of_another_route_are_an_error_naming_the_traverse():
    fl = fleet(3)
    fl[2].frames["y"] += 500.0
    with pytest.raises(InputError, match=r"traverse t2: no frame of traverse 2 is within "
                                         r"max_offroute_m \(30 m\)"):
        replay(fl, ReplayConfig(**CONF, policies=["continual_full"]))


def test_duplicated_timestamps_and_traverse_ids_are_errors():
    fl = fleet(3)
    r = fl[1].results
    fl[1].results = pd.concat([r, r.iloc[[7]]], ignore_index=True)
    with pytest.raises(InputError, match=r"traverse t1: results: row 2404: duplicate timestamp "
                                         r"\d+ for camera 'A'"):
        replay(fl, ReplayConfig(**CONF))
    fl = fleet(3)
    fl[2].traverse_id = "t1"
    with pytest.raises(InputError, match="traverse id 't1' appears twice"):
        replay(fl, ReplayConfig(**CONF))


def test_two_traverses_at_the_same_time_weigh_the_same_in_days():
    fl = fleet(3)
    fl[2].time_us = fl[1].time_us  # documented: allowed, the same age
    conf = ReplayConfig(**{**CONF, "half_life_traverses": None}, half_life_days=7.0,
                        policies=["continual_full_recency"])
    assert len(replay(fl, conf)) == 2


def test_an_arm_without_a_compute_cost_is_an_error():
    fl = fleet(3)
    fl[1].results["camera"] = fl[1].results["camera"].replace("gpnp", "gpnp-Q-R")
    with pytest.raises(InputError, match=r"traverse t1: arms: arm gpnp-Q-R: arm 'gpnp-Q-R' is "
                                         r"neither a camera \(A, B, C\)"):
        replay(fl, ReplayConfig(**CONF, policies=TRUTH))
    fl = fleet(3)
    fl[2].results.loc[fl[2].results["camera"] == "B", "runtime_s"] = np.nan
    with pytest.raises(InputError, match=r"traverse t2: results: arm B: arm B has no compute "
                                         r"cost: its rows have no runtime_s"):
        replay(fl, ReplayConfig(**CONF, policies=TRUTH))


def test_policy_names_and_options_are_checked():
    assert parse_policy("selfsup_continual_deploy_ucb_recency").signal == "proxy"
    for bad in ("continual_full_thompson", "train_once_recency", "greedy"):
        with pytest.raises(InputError, match="unknown policy"):
            parse_policy(bad)
    with pytest.raises(InputError, match="needs a half-life"):
        ReplayConfig(half_life_traverses=None, policies=["continual_full_recency"])
    with pytest.raises(InputError, match="budget"):
        ReplayConfig(budget=2.0)


def test_api_replay_writes_the_table_it_returns(tmp_path):
    from placecam import api

    r = api.replay(traverses=fleet(3), conf=ReplayConfig(**CONF, policies=["train_once"]),
                   out=tmp_path / "replay.csv")
    back = pd.read_csv(r.paths["replay"])
    assert back["traverse_index"].tolist() == [1, 2] and len(r.table) == 2
    assert back[R25].to_numpy() == pytest.approx(r.table[R25].to_numpy(), rel=1e-12)


def test_a_half_life_in_days_over_frame_index_times_is_refused():
    fl = fleet(3)
    for k, t in enumerate(fl):  # frame indices, as some kapture imports give: one second in all
        t.time_us = k
        t.results["timestamp"] -= t.results["timestamp"].min()
        t.frames["timestamp"] -= t.frames["timestamp"].min()
    conf = ReplayConfig(**{**CONF, "half_life_traverses": None}, half_life_days=7.0,
                        policies=["continual_full_recency"])
    with pytest.raises(InputError, match=r"^half-life in days: the store's capture times span "
                                         r"\d+ oldest to newest, less than one second"):
        replay(fl, conf)
