"""Arms beyond one camera: names, compute costs, the selection over arms (lambda and budget),
its evaluation, the Pareto front, and gpnp_best2 — on built results tables whose expected
costs are known.

The route: 401 frames at 1 m, three cameras A, B, C. A is good (0.05 m) before 200 m and fails
after; C fails before and is fair (0.3 m) after; B is poor (1 m) everywhere. GPnP over all three
is the best (0.02 m) before 100 m and poor (0.6 m) after; the pair A-B is good (0.04 m)
before 200 m; the pair B-C is the best (0.1 m) after 200 m."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from placecam.errors import InputError
from placecam.evaluate import EvalConfig, arm_study, evaluate, pareto_front
from placecam.selection.arms import (
    ARM_NAME,
    ArmConfig,
    arm_cameras,
    arm_compute,
    arm_costs,
    arm_name,
    choose_arms,
    merge_setting_results,
    read_arm_costs,
    rig_cameras,
    select_arms,
)
from placecam.selection.places import PlaceConfig
from placecam.selection.policies import build_context, not_applicable, policy_gpnp_best2
from placecam.selection.table import SelectionConfig, build_selection
from selection_fixtures import frames_table, results_table

N = 401
S = np.arange(N, dtype=float)
CAMS = ["A", "B", "C"]
ERRORS = {
    "A": np.where(S < 200, 0.05, np.inf), "B": np.full(N, 1.0), "C": np.where(S < 200, np.inf, 0.3),
    "gpnp": np.where(S < 100, 0.02, 0.6), "gpnp-A-B": np.where(S < 200, 0.04, 1.0),
    "gpnp-A-C": np.full(N, 0.5), "gpnp-B-C": np.where(S < 200, 1.0, 0.1),
}
RUNTIME = {"A": 0.05, "B": 0.05, "C": 0.05, "gpnp": 0.2, "gpnp-A-B": 0.12, "gpnp-A-C": 0.12,
           "gpnp-B-C": 0.12}
SCONF = SelectionConfig(places=PlaceConfig(slice_m=50.0))


@pytest.fixture(scope="module")
def tables():
    res = results_table(ERRORS)
    res["runtime_s"] = res["camera"].map(RUNTIME)
    return res, frames_table(N)


@pytest.fixture(scope="module")
def costs(tables):
    res, fr = tables
    return arm_costs(res, fr, CAMS, conf=SCONF)


def _chosen(sel) -> pd.Series:
    return sel.selection.table["chosen_camera"].value_counts()


def test_arm_names_are_store_safe_and_read_back_as_their_cameras():
    assert arm_name(["C", "A"]) == "gpnp-A-C"
    assert arm_name(["A"]) == "A"
    assert arm_name(["A", "B", "C"], all_cameras=CAMS) == "gpnp"
    for a in ("A", "gpnp", "gpnp_alone", "gpnp_weighted", "gpnp-A-C", "gpnp-A-C.kp1024"):
        assert ARM_NAME.match(a)
    assert arm_cameras("gpnp-A-C", CAMS) == ["A", "C"]
    assert arm_cameras("gpnp_weighted", CAMS) == CAMS
    assert arm_cameras("B.kp1024", CAMS) == ["B"]
    assert arm_cameras("gpnp-A-C.thr4", CAMS) == ["A", "C"]
    # camera names with "-" and "." still read back, one way only
    assert arm_cameras(arm_name(["F-L", "S.L"]), ["F-L", "S.L", "R"]) == ["F-L", "S.L"]
    with pytest.raises(InputError, match="arm 'gpnp-A-D' is neither a camera"):
        arm_cameras("gpnp-A-D", CAMS)
    assert rig_cameras(["A", "B", "A.kp1024", "gpnp", "gpnp-A-B", "gpnp.kp1024"]) == ["A", "B"]


def test_compute_is_cameras_from_the_name_and_the_median_measured_seconds(tables):
    res, _ = tables
    comp = arm_compute(res, CAMS).set_index("arm")
    assert comp.loc["gpnp-A-B", "cameras_localized"] == 2
    assert comp.loc["gpnp", "cameras_localized"] == 3
    assert comp.loc["A", "seconds_per_frame"] == pytest.approx(0.05)
    assert comp.loc["gpnp", "seconds_per_frame"] == pytest.approx(0.2)


def test_an_arm_without_runtime_is_an_error_unless_its_cost_is_given(tables, tmp_path):
    res, fr = tables
    imported = res.assign(runtime_s=np.nan)
    with pytest.raises(InputError, match=r"^results: arm A: arm A has no compute cost"):
        select_arms(imported, fr, CAMS, ArmConfig(compute="seconds", selection=SCONF))
    csv = tmp_path / "costs.csv"
    pd.DataFrame({"arm": list(RUNTIME), "seconds_per_frame": list(RUNTIME.values())}).to_csv(
        csv, index=False)
    sel = select_arms(imported, fr, CAMS, ArmConfig(compute="seconds", lam=1e3, selection=SCONF),
                      costs=read_arm_costs(csv))
    assert set(sel.selection.chosen) <= {"A", "B", "C"}  # 1e3 x seconds: the 0.05 s arms
    # in cameras the compute is known from the names: no costs needed
    assert len(select_arms(imported, fr, CAMS, ArmConfig(selection=SCONF)).selection.table) == 37
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"arm": ["A"], "cameras_localized": [-1]}).to_csv(bad, index=False)
    with pytest.raises(InputError, match=r"bad.csv: row 0: cameras_localized: must be a finite"):
        read_arm_costs(bad)


def test_lambda_zero_is_the_dynamic_policy_over_the_arms(tables, costs):
    res, fr = tables
    arms = sorted(ERRORS)
    dyn = build_selection(res, fr, cameras=arms, conf=SCONF)
    sel = choose_arms(costs, ArmConfig(lam=0.0))
    assert list(sel.selection.chosen) == list(dyn.chosen)
    # the places' arms: gpnp before ~100 m, the A-B pair to 200 m, the B-C pair after
    assert _chosen(sel).to_dict() == {"gpnp-B-C": 17, "gpnp-A-B": 11, "gpnp": 6, "gpnp-A-C": 3}


def test_a_huge_lambda_picks_one_camera_everywhere_the_dynamic_camera(tables, costs):
    res, fr = tables
    sel = choose_arms(costs, ArmConfig(lam=1e3))
    single = build_selection(res, fr, cameras=CAMS, conf=SCONF)
    assert list(sel.selection.chosen) == list(single.chosen)
    assert set(sel.selection.chosen) <= set(CAMS)
    # a small lambda trades the pairs for A where A is nearly as good
    mid = choose_arms(costs, ArmConfig(lam=0.01))
    assert _chosen(mid)["A"] == 16 and _chosen(mid)["gpnp-B-C"] == 17


def test_the_budget_mode_takes_the_fewest_cameras_within_the_budget(costs):
    sel = choose_arms(costs, ArmConfig(budget=0.1))
    t = sel.selection.table
    a = t["chosen_camera"].to_numpy()
    cost = t[[f"cost_{x}" for x in costs.arms]].to_numpy(float)
    # where A is within 0.1 it is chosen (one camera), never a pair or gpnp
    within_a = t["cost_A"].to_numpy() <= 0.1
    assert within_a.sum() == 16 and (a[within_a] == "A").all()
    # where no single camera is within the budget, the cheapest arm within it, else the best
    rest = ~within_a
    j = np.nanargmin(np.where(np.isfinite(cost), cost, np.inf), axis=1)
    none_within = (np.nan_to_num(cost, nan=np.inf) > 0.1).all(axis=1)
    assert (a[none_within] == np.array(costs.arms, dtype=object)[j[none_within]]).all()
    assert set(a[rest & ~none_within]) <= {"gpnp", "gpnp-A-B", "gpnp-B-C"}


def test_the_sweep_and_the_policies_on_one_compute_accuracy_axis(tables):
    res, fr = tables
    st = arm_study(res, fr, res, fr, cameras=CAMS, budgets=[0.1],
                   arm_conf=ArmConfig(selection=SCONF),
                   eval_conf=EvalConfig())
    p = st.points.set_index("name")
    assert p.loc["dynamic", "cameras_per_frame"] == 1.0
    assert p.loc["gpnp", "cameras_per_frame"] == 3.0
    assert p.loc["gpnp_best2", "cameras_per_frame"] == 2.0
    assert p.loc["lambda=0", "recall_0.25_2"] == pytest.approx(92.5, abs=0.1)
    assert p.loc["dynamic", "recall_0.25_2"] == pytest.approx(46.4, abs=0.1)
    # lambda buys recall with compute: from the dynamic camera (1 camera per frame) to 2.2
    lam = p[p["kind"] == "lambda"].sort_values("lambda")
    assert lam["cameras_per_frame"].is_monotonic_decreasing
    assert lam["cameras_per_frame"].iloc[0] == pytest.approx(2.19, abs=0.01)
    assert lam["cameras_per_frame"].iloc[-1] == 1.0
    assert p.loc["lambda=3", "failed_slices_0"] == p.loc["dynamic", "failed_slices_0"] == 4
    assert p.loc["lambda=0", "failed_slices_0"] == 0
    f = st.front
    assert f["cameras_per_frame"].is_monotonic_increasing
    assert (np.diff(f["failed_slices_percent_0"]) < 0).all()
    assert f["cameras_per_frame"].iloc[0] == 1.0 and f["failed_slices_percent_0"].iloc[-1] == 0.0
    up = pareto_front(st.points, y="recall_0.25_2", maximize=True)
    assert (np.diff(up["recall_0.25_2"]) > 0).all() and (np.diff(up["cameras_per_frame"]) > 0).all()


def test_gpnp_best2_uses_the_pair_of_the_places_two_best_training_cameras(tables):
    res, fr = tables
    sel = build_selection(res, fr, cameras=CAMS, conf=SCONF)
    ctx = build_context(res, fr, sel)
    ch = policy_gpnp_best2(ctx)
    names = np.array([*CAMS, "gpnp", *ctx.arms, ""], dtype=object)[ch.camera_idx]
    # before 200 m A (0.05) and B (1.0) are the best two; after, C (0.3) and B
    assert set(names[S < 180]) == {"gpnp-A-B"} and set(names[S > 220]) == {"gpnp-B-C"}
    assert (ch.n_localized == 2).all()
    ev = evaluate(res, fr, sel, EvalConfig(policies=["gpnp_best2", "dynamic"]))
    assert ev.summary.loc["gpnp_best2", ("All", ".25m/2deg")] == pytest.approx(99.0, abs=0.1)
    singles = res[~res["camera"].str.startswith("gpnp-")]
    ctx1 = build_context(singles, fr, sel)
    assert set(not_applicable(ctx1, ["gpnp_best2", "gpnp_alone", "gpnp"])) == {
        "gpnp_best2", "gpnp_alone"}


def test_setting_runs_merge_under_their_labels_as_arms(tables):
    res, _ = tables
    merged = merge_setting_results({"": res, "kp1024": res})
    assert {"A", "A.kp1024", "gpnp.kp1024", "gpnp-A-B.kp1024"} <= set(merged["camera"])
    assert len(merged) == 2 * len(res)
    comp = arm_compute(merged, CAMS).set_index("arm")
    assert comp.loc["gpnp-A-B.kp1024", "cameras_localized"] == 2
    with pytest.raises(InputError, match="a setting label is"):
        merge_setting_results({"kp.1024": res})
    with pytest.raises(InputError, match="two runs with the same label"):
        merge_setting_results({"": res.assign(camera=res["camera"] + ".x"), "x": res})


def test_the_arms_command_writes_the_points_front_and_figure_and_refuses_bad_input(tables,
                                                                                   tmp_path):
    import subprocess
    import sys

    res, fr = tables
    res.to_csv(tmp_path / "res.csv", index=False)
    fr.to_csv(tmp_path / "fr.csv", index=False)
    base = [sys.executable, "-m", "placecam.cli", "arms", "--train-results", str(tmp_path / "res.csv"),
            "--train-frames", str(tmp_path / "fr.csv"), "--query-results",
            str(tmp_path / "res.csv"), "--query-frames", str(tmp_path / "fr.csv"),
            "--slice-m", "50", "-o", str(tmp_path / "out")]
    r = subprocess.run([*base, "--lambda", "0,1", "--budget", "0.1"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    assert "lambda=0" in r.stdout and "failed slices 0 (0.0 %)" in r.stdout
    pts = pd.read_csv(tmp_path / "out" / "points.csv")
    assert list(pts[pts["kind"] != "policy"]["name"]) == ["lambda=0", "lambda=1", "budget=0.1"]
    assert (tmp_path / "out" / "pareto.png").stat().st_size > 10_000
    r = subprocess.run([*base, "--lambda", "0,x"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error: --lambda: comma-separated numbers")
    r = subprocess.run([*base, "--compute", "joules"], capture_output=True, text=True)
    assert r.returncode == 2 and "arms.compute: must be one of cameras, seconds" in r.stderr
