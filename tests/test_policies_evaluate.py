"""Policies and evaluation on hand-built query results."""

import numpy as np
import pandas as pd
import pytest

from placecam.evaluate import (
    EvalConfig,
    camera_recall,
    evaluate,
    recall_flags,
    summary_latex,
    summary_markdown,
)
from placecam.selection.cost import CostConfig
from placecam.selection.policies import PolicyConfig, build_context, run_policies
from placecam.selection.table import SelectionConfig, build_selection
from selection_fixtures import frames_table, results_table, two_camera_training

EXACT = SelectionConfig(cost=CostConfig(method="exact"))


def query_setup():
    res, fr = two_camera_training()
    sel = build_selection(res, fr, conf=EXACT)
    n = 201
    s = np.arange(n, dtype=float)
    # Query: A good before 100 m and failing after; B at 0.4 m everywhere, a gpnp row at 0.3 m.
    a = np.where(s < 100, 0.1, np.inf)
    b = np.full(n, 0.4)
    q = results_table({"A": a, "B": b}, ts0=10_000, traverse="query")
    g = q[q.camera == "B"].copy()
    g["camera"] = "gpnp"
    g["t_err_m"] = 0.3
    g["r_err_deg"] = 0.3
    q = pd.concat([q, g], ignore_index=True)
    qf = frames_table(n, ts0=10_000, lateral=1.5, prior_offset=(1.0, -1.0))
    return q, qf, sel


def test_recall_is_inclusive_and_failures_never_recalled():
    f = recall_flags(np.array([0.25, 0.26, np.inf]), np.array([2.0, 1.0, 0.0]), [(0.25, 2.0), (5.0, 10.0)])
    assert f.tolist() == [[True, True], [False, True], [False, False]]


def test_dynamic_policy_follows_the_place_table_and_static_one_camera():
    q, qf, sel = query_setup()
    ctx = build_context(q, qf, sel)
    ch = run_policies(ctx, ["dynamic", "static", "inliers", "gpnp", "random", "oracle_frame"])
    dyn = np.array(sel.cameras)[ch["dynamic"].camera_idx]
    assert dyn[0] == "A" and dyn[-1] == "B"
    assert set(np.array(sel.cameras)[ch["static"].camera_idx]) == {"B"}
    # Query-time inlier count: A has 100 inliers before 100 m, 0 after (it fails)
    inl = np.array(sel.cameras)[ch["inliers"].camera_idx]
    assert inl[50] == "A" and inl[150] == "B"
    assert (ch["gpnp"].camera_idx == 2).all()
    assert ch["dynamic"].n_localized.max() == 1 and ch["inliers"].n_localized.min() == 2


def test_random_policy_is_seeded_and_uses_both_cameras():
    q, qf, sel = query_setup()
    a = run_policies(build_context(q, qf, sel, PolicyConfig(seed=3)), ["random"])["random"].camera_idx
    b = run_policies(build_context(q, qf, sel, PolicyConfig(seed=3)), ["random"])["random"].camera_idx
    np.testing.assert_array_equal(a, b)
    frac_a = float(np.mean(a == 0))
    assert 0.4 < frac_a < 0.6


def test_evaluation_numbers_and_oracle_bounds():
    q, qf, sel = query_setup()
    ev = evaluate(q, qf, sel, EvalConfig())
    s = ev.summary
    lab = s.columns.get_level_values(1)[0]
    # Static (B at 0.4 m) is never recalled at 0.25 m and always at 0.5 m
    assert s.loc["static", ("route", lab)] == 0.0
    assert s.loc["static", ("route", ".5m/5deg")] == 100.0
    # Dynamic uses A (0.1 m) where it chose A. Places 0..6 (centres 20..80 m) chose A (place 6,
    # 60-100 m, costs (40 * 0.0125 + 4) / 41 = 0.11 < 1.01), so frames whose prior (offset +1 m)
    # is nearest those centres (prior s <= 85 m, true s <= 84 m) use A: 85 of 201 frames
    dyn = s.loc["dynamic", ("route", lab)]
    assert dyn == pytest.approx(100 * 85 / 201, abs=1e-9)
    for pol in s.index:
        if not pol.startswith("oracle") and pol != "gpnp":
            assert (s.loc["oracle_frame"] >= s.loc[pol] - 1e-9).all()
    # Recall is monotone in the tolerance for every policy
    for pol in s.index:
        v = s.loc[pol, "route"].to_numpy()
        assert np.all(np.diff(v) >= 0)
    comp = ev.compute.set_index("policy")
    assert comp.loc["dynamic", "cameras_per_frame"] == 1.0
    assert comp.loc["inliers", "cameras_per_frame"] == 2.0
    assert comp.loc["dynamic", "seconds_per_frame"] == pytest.approx(0.05)


def test_single_camera_recall_per_log_counts_failures_as_misses_and_leaves_out_gpnp():
    q, qf, sel = query_setup()
    ev = evaluate(q, qf, sel, EvalConfig())
    tight, loose = camera_recall(ev, q, 0), camera_recall(ev, q, 1)
    assert list(tight.columns) == ["A", "B"] and list(tight.index) == ["route", "All"]
    # A: 0.1 m on the 100 frames before 100 m, failed on the other 101; B: 0.4 m everywhere
    assert tight.loc["route", "A"] == pytest.approx(100 * 100 / 201)
    assert tight.loc["route", "B"] == 0.0 and loose.loc["route", "B"] == 100.0
    assert loose.loc["All", "A"] == pytest.approx(100 * 100 / 201)
    # a frame without a row for a camera counts as a miss of that camera
    gone = q.drop(q.index[(q.camera == "B") & (q.timestamp == 10_005)])
    assert camera_recall(ev, gone, 1).loc["route", "B"] == pytest.approx(100 * 200 / 201)


def test_slice_failures_use_the_paper_thresholds():
    q, qf, sel = query_setup()
    ev = evaluate(q, qf, sel, EvalConfig())
    f = ev.failures.set_index(["policy", "tolerance_m"])
    # static never reaches 30 % at 0.25 m: its one slice fails there, not at 0.5 m
    assert f.loc[("static", 0.25), "failed_slices"] == 1
    assert f.loc[("static", 0.5), "failed_slices"] == 0
    assert f.loc[("static", 0.25), "km_failed"] == pytest.approx(0.2)
    assert f.loc[("dynamic", 0.25), "failed_slices"] == 0


def test_hybrid_falls_back_to_inlier_count_when_chosen_camera_has_few_inliers():
    q, qf, sel = query_setup()
    # Make A's inliers low in one stretch where dynamic picks A
    m = (q.camera == "A") & (q.timestamp.between(10_010, 10_020))
    q.loc[m, "num_inliers"] = 5
    ch = run_policies(build_context(q, qf, sel), ["hybrid"])["hybrid"]
    assert ch.triggered[10:21].all()
    assert ch.n_localized[15] == 2 and ch.n_localized[40] == 1


def test_tables_render_in_markdown_and_latex():
    q, qf, sel = query_setup()
    ev = evaluate(q, qf, sel)
    md = summary_markdown(ev)
    assert "| Dynamic cam (Ours) |" in md and ".25m/2deg" in md
    tex = summary_latex(ev)
    assert "\\textbf" in tex and "\\toprule" in tex
