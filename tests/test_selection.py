"""Per-place selection by expected cost (the paper's Section III-B)."""

import numpy as np
import pytest

from placecam.selection.cost import CostConfig
from placecam.selection.table import (
    SelectionConfig,
    build_selection,
    gather_windows,
    load_selection,
)
from selection_fixtures import frames_table, results_table, two_camera_training

EXACT = SelectionConfig(cost=CostConfig(method="exact"))


def test_each_place_chooses_the_camera_with_lowest_expected_cost():
    res, fr = two_camera_training()
    sel = build_selection(res, fr, conf=EXACT)
    t = sel.table
    assert len(t) == 17
    # place 0 spans 0-40 m: A has 41 samples at 0.05 m -> 0.05^2 + 0.1^2 = 0.0125; B -> 1.01
    assert t.loc[0, "cost_A"] == pytest.approx(0.0125, abs=1e-9)
    assert t.loc[0, "cost_B"] == pytest.approx(1.01, abs=1e-9)
    assert t.loc[0, "n_samples_A"] == 41
    # place 16 spans 160-200 m: A always fails -> x_max^2 = 4
    assert t.loc[16, "cost_A"] == pytest.approx(4.0)
    assert list(t["chosen_camera"][:6]) == ["A"] * 6
    assert list(t["chosen_camera"][-6:]) == ["B"] * 6


def test_static_camera_is_lowest_cost_over_the_whole_slice():
    res, fr = two_camera_training()
    sel = build_selection(res, fr, conf=EXACT)
    # A: (100 * 0.0125 + 101 * 4) / 201 = 2.016 > B: 1.01
    assert sel.static_by_slice == {0: "B"} and sel.global_static == "B"


def test_monte_carlo_selection_matches_exact_choice():
    res, fr = two_camera_training()
    mc = build_selection(res, fr, conf=SelectionConfig(cost=CostConfig(method="mc", seed=1)))
    ex = build_selection(res, fr, conf=EXACT)
    assert (mc.table["chosen_camera"] == ex.table["chosen_camera"]).all()
    assert mc.table.loc[0, "cost_B"] == pytest.approx(1.01, abs=0.01)


def test_place_without_enough_samples_falls_back_to_slice_static_camera():
    n = 201
    s = np.arange(n, dtype=float)
    a = np.where(s < 150, 0.05, np.nan)  # A absent after 150 m
    b = np.where(s < 150, 1.0, np.nan)
    b[s >= 198] = 1.0  # B has 3 samples at the very end (< min_samples = 5)
    res = results_table({"A": a, "B": b})
    sel = build_selection(res, frames_table(n), conf=EXACT)
    t = sel.table
    last = t.iloc[-1]  # 160-200 m
    assert last["n_samples_A"] == 0 and last["n_samples_B"] == 3
    assert bool(last["fallback"]) and last["chosen_camera"] == sel.static_by_slice[0] == "A"
    assert int(t["fallback"].sum()) == 2  # places 150-190 m and 160-200 m


def test_selection_round_trips_through_json(tmp_path):
    res, fr = two_camera_training()
    sel = build_selection(res, fr, conf=EXACT)
    sel.save(tmp_path)
    back = load_selection(tmp_path / "selection.json")
    assert list(back.table["chosen_camera"]) == list(sel.table["chosen_camera"])
    np.testing.assert_allclose(back.table["cost_A"], sel.table["cost_A"])
    assert back.static_by_slice == sel.static_by_slice
    assert (tmp_path / "selection.parquet").exists()


def test_gather_windows_pads_with_nan():
    E = np.arange(10, dtype=float).reshape(5, 2)
    w = gather_windows(E, np.array([0, 3]), np.array([2, 5]))
    assert w.shape == (2, 2, 2)
    np.testing.assert_array_equal(w[0, 0], [0, 2])
    np.testing.assert_array_equal(w[1, 1], [7, 9])
