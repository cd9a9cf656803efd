"""The per-place statistics store: folding traverses in, selecting from it, recency weighting."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from placecam import api
from placecam.errors import InputError
from placecam.selection.cost import CostConfig, expected_cost_exact
from placecam.selection.places import PlaceConfig
from placecam.selection.store import select_from_store, update_store
from placecam.selection.table import SelectionConfig, learn_selection
from selection_fixtures import frames_table, results_table

DAY_US = 86_400 * 1_000_000
EXACT = SelectionConfig(cost=CostConfig(method="exact"))


def traverse(a: float, b: float, n: int = 201, ts0: int = 0, lateral: float = 0.0,
             cams=("A", "B"), name: str = "t", seed: int = 0, fail: float = 0.05):
    """Camera A errors ~ a, camera B ~ b, C ~ 0.7 m (jittered, ``fail`` of them failures),
    along a straight street of n - 1 metres, a frame a metre."""
    rng = np.random.default_rng(seed)
    errs = {}
    for c, m in zip(cams, (a, b, 0.7)):
        e = m * np.exp(rng.normal(0, 0.3, n))
        e[rng.random(n) < fail] = np.inf
        errs[c] = e
    return results_table(errs, ts0=ts0, traverse=name), frames_table(n, ts0=ts0, lateral=lateral)


@pytest.fixture
def files(tmp_path):
    res, fr = traverse(0.1, 0.3, n=401, cams=("A", "B", "C"))
    logs = pd.DataFrame({"log": ["l1", "l2"], "env": ["", ""], "s_start_m": [0.0, 200.0],
                         "s_end_m": [200.0, 400.0]})
    paths = {k: tmp_path / f"{k}.csv" for k in ("res", "fr", "logs")}
    res.to_csv(paths["res"], index=False)
    fr.to_csv(paths["fr"], index=False)
    logs.to_csv(paths["logs"], index=False)
    return paths


@pytest.mark.parametrize("method", ["mc", "exact"])
def test_a_one_traverse_store_selects_bit_identically_to_learn_selection(tmp_path, files, method):
    conf = SelectionConfig(places=PlaceConfig(slice_m=100.0), cost=CostConfig(method=method))
    want, _ = learn_selection(files["res"], files["fr"], tmp_path / "a", logs=files["logs"],
                              conf=conf)
    update_store(tmp_path / "s", files["res"], files["fr"], logs=files["logs"], selection_conf=conf)
    got = select_from_store(tmp_path / "s", tmp_path / "b", conf, block_places=7)
    pd.testing.assert_frame_equal(got.table, want.table, check_exact=True)
    assert got.static_by_slice == want.static_by_slice and len(want.static_by_slice) == 4
    assert got.global_static == want.global_static
    assert (tmp_path / "b" / "selection.json").read_text() == \
        (tmp_path / "a" / "selection.json").read_text()


def test_folding_the_same_traverse_twice_changes_nothing(tmp_path, files):
    first = update_store(tmp_path / "s", files["res"], files["fr"])
    man = (tmp_path / "s" / "route=route" / "store.json").read_text()
    part = tmp_path / "s" / "route=route" / "traverse=t" / "part-0.parquet"
    mtime = part.stat().st_mtime_ns
    again = update_store(tmp_path / "s", files["res"], files["fr"])
    assert (first.status, again.status) == ("added", "unchanged")
    assert again.content == first.content and first.n_rows == again.n_rows > 0
    assert (tmp_path / "s" / "route=route" / "store.json").read_text() == man
    assert part.stat().st_mtime_ns == mtime


def test_the_same_id_with_other_content_or_the_same_content_under_another_id_is_an_error(tmp_path):
    res, fr = traverse(0.1, 0.3)
    update_store(tmp_path, res, fr, traverse_id="mon")
    res2 = res.copy()
    res2.loc[3, "t_err_m"] = 0.5
    with pytest.raises(InputError, match="traverse 'mon' is already in the store with other"):
        update_store(tmp_path, res2, fr, traverse_id="mon")
    with pytest.raises(InputError, match="already in the store as 'mon'"):
        update_store(tmp_path, res, fr, traverse_id="tue")


def test_two_traverses_pool_their_samples_per_place(tmp_path):
    r1, f1 = traverse(0.1, 0.3, seed=1)
    r2, f2 = traverse(0.4, 0.2, ts0=7 * DAY_US, lateral=1.5, seed=2)
    update_store(tmp_path, r1, f1, traverse_id="t1")
    rep = update_store(tmp_path, r2, f2, traverse_id="t2")
    assert rep.n_frames_on_route == 201 and not rep.older_than_newest
    sel = select_from_store(tmp_path, None, EXACT)
    t = sel.table
    # place 0 spans s in [0, 40]: 41 frames of each traverse (the second 1.5 m to the side)
    assert int(t["n_samples_A"].iloc[0]) == 82
    e = np.concatenate([r1[r1.camera == "A"].t_err_m[:41], r2[r2.camera == "A"].t_err_m[:41]])
    assert t["cost_A"].iloc[0] == pytest.approx(expected_cost_exact(e[None])[0], rel=1e-12)


def _three_weeks(tmp_path, order=(0, 1, 2)):
    """Weeks 0, 1: A good (0.05 m), B 1.2 m; week 2: A fails everywhere, B 1.2 m. Unweighted,
    A costs about (2 x 0.0025 + 4) / 3 = 1.34 and B about 1.2^2 = 1.44 (x 1.2, the jitter)."""
    tabs = []
    for w in range(3):
        r, f = traverse(0.05, 1.2, ts0=w * 7 * DAY_US, seed=w, fail=0.0)
        if w == 2:
            r.loc[r.camera == "A", "t_err_m"] = np.inf
            r.loc[r.camera == "A", "success"] = False
        tabs.append((r, f))
    reps = [update_store(tmp_path, *tabs[w], traverse_id=f"w{w}") for w in order]
    return tabs, reps


def test_a_half_life_in_traverses_follows_the_newest_traverse(tmp_path):
    tabs, _ = _three_weeks(tmp_path)
    paper = select_from_store(tmp_path, None, EXACT)
    recent = select_from_store(tmp_path, None, EXACT, half_life_traverses=0.5)
    assert (paper.chosen == "A").mean() == 1.0
    assert (recent.chosen == "B").mean() == 1.0
    # place 0: weights 1/16, 1/4, 1 for weeks 0, 1, 2 (ages 2, 1, 0)
    e = np.concatenate([r[r.camera == "A"].t_err_m[:41].to_numpy() for r, _ in tabs])
    w = np.repeat([1 / 16, 1 / 4, 1.0], 41)
    want = expected_cost_exact(e[None], weights=w[None])[0]
    assert recent.table["cost_A"].iloc[0] == pytest.approx(want, rel=1e-12)
    assert want > 2.9  # mostly the newest week's failures (x_max^2 = 4)


def test_a_half_life_in_days_weights_each_sample_by_its_capture_time(tmp_path):
    tabs, _ = _three_weeks(tmp_path)
    sel = select_from_store(tmp_path, None, EXACT, half_life_days=7.0)
    e = np.concatenate([r[r.camera == "B"].t_err_m[:41].to_numpy() for r, _ in tabs])
    cap = np.concatenate([r[r.camera == "B"].timestamp[:41].to_numpy() for r, _ in tabs])
    newest = tabs[2][0].timestamp.max()
    w = 0.5 ** ((newest - cap) / DAY_US / 7.0)
    want = expected_cost_exact(e[None], weights=w[None])[0]
    assert sel.table["cost_B"].iloc[0] == pytest.approx(want, rel=1e-12)


def test_an_older_traverse_folded_late_is_weighted_by_its_own_time(tmp_path):
    _, reps = _three_weeks(tmp_path / "late", order=(2, 0, 1))
    assert [r.older_than_newest for r in reps] == [False, True, True]
    _three_weeks(tmp_path / "inorder")
    for kw in ({"half_life_traverses": 0.5}, {"half_life_days": 3.0}):
        a = select_from_store(tmp_path / "late", None, EXACT, **kw).table
        b = select_from_store(tmp_path / "inorder", None, EXACT, **kw).table
        pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-12)


def test_results_of_another_route_are_an_error_naming_the_route(tmp_path):
    r1, f1 = traverse(0.1, 0.3)
    update_store(tmp_path, r1, f1, traverse_id="t1")
    r2, f2 = traverse(0.1, 0.3, lateral=500.0, seed=3)
    with pytest.raises(InputError, match=r"no frame of the traverse is within max_offroute_m "
                                         r"\(30 m\) of a place of the store's route 'route'"):
        update_store(tmp_path, r2, f2, traverse_id="t2")
    rep = update_store(tmp_path, r2, f2, traverse_id="t2", route="north")
    assert rep.created and rep.n_frames_on_route == 201
    with pytest.raises(InputError, match="the store holds routes north, route: name one"):
        select_from_store(tmp_path, None)
    assert select_from_store(tmp_path, None, route="north").places.n == 17


def test_duplicated_timestamps_are_an_error_with_the_row(tmp_path):
    res, fr = traverse(0.1, 0.3)
    with pytest.raises(InputError, match=r"<results>: row 5: duplicate timestamp 5 for camera 'A'"):
        update_store(tmp_path, pd.concat([res, res.iloc[[5]]]), fr)
    with pytest.raises(InputError, match=r"<frames>: row 201: duplicate timestamp 9 in the frames"):
        update_store(tmp_path, res, pd.concat([fr, fr.iloc[[9]]]), traverse_id="t")
    assert not (tmp_path / "route=route").exists()


def test_an_arm_the_store_does_not_know_is_added_with_only_its_own_samples(tmp_path):
    r1, f1 = traverse(0.1, 0.3, seed=1)
    update_store(tmp_path, r1, f1, traverse_id="t1")
    r2, f2 = traverse(0.1, 0.3, ts0=DAY_US, cams=("A", "B", "C"), seed=2)
    rep = update_store(tmp_path, r2, f2, traverse_id="t2")
    assert rep.new_arms == ["C"]
    t = select_from_store(tmp_path, None, EXACT).table
    assert list(t.filter(like="n_samples_").iloc[0]) == [82, 82, 41]


def test_select_refuses_two_half_lives_and_places_the_store_was_not_cut_with(tmp_path):
    res, fr = traverse(0.1, 0.3)
    update_store(tmp_path, res, fr)
    with pytest.raises(InputError, match="in days or in traverses, not both"):
        select_from_store(tmp_path, None, half_life_days=1.0, half_life_traverses=1.0)
    with pytest.raises(InputError, match="must be a number > 0, got -1"):
        select_from_store(tmp_path, None, half_life_days=-1)
    conf = SelectionConfig()
    conf.places.stride_m = 5.0
    with pytest.raises(InputError, match=r"another configuration \(stride_m 10.0; given "
                                         r"stride_m 5.0\)"):
        select_from_store(tmp_path, None, conf)


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "placecam.cli", *args], capture_output=True,
                          text=True)


def test_cli_update_then_select_from_the_store(tmp_path, files):
    s = str(tmp_path / "store")
    r = run_cli("update", "--store", s, "--results", str(files["res"]), "--frames",
                str(files["fr"]), "--traverse-id", "day1")
    assert r.returncode == 0, r.stderr
    assert "folded traverse day1 into route route: 401 of 401 frames on the route" in r.stdout
    r = run_cli("update", "--store", s, "--results", str(files["res"]), "--frames",
                str(files["fr"]), "--traverse-id", "day1")
    assert r.returncode == 0 and "already in the store" in r.stdout
    r = run_cli("select", "--store", s, "--out", str(tmp_path / "sel"), "--method", "exact",
                "--half-life-traverses", "2")
    assert r.returncode == 0, r.stderr
    assert "37 places over 400 m" in r.stdout
    want = api.select(results=files["res"], frames=files["fr"], out=tmp_path / "ref", conf=EXACT)
    got = json.loads((tmp_path / "sel" / "selection.json").read_text())
    assert [p["chosen_camera"] for p in got["places"]] == list(want.selection.chosen)
    r = run_cli("select", "--store", s, "--results", str(files["res"]), "--out",
                str(tmp_path / "x"))
    assert r.returncode == 2 and "error:" in r.stderr and "leave out --results" in r.stderr
    r = run_cli("select", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "give --results and --frames, or --store" in r.stderr


def test_api_update_returns_the_report_and_its_paths(tmp_path, files):
    r = api.update(store=tmp_path, results=files["res"], frames=files["fr"], traverse_id="d1")
    assert r.report.status == "added" and r.report.n_frames == 401
    assert r.paths["manifest"].exists() and (r.paths["partition"] / "part-0.parquet").exists()


def test_recency_weights_halve_per_half_life_and_a_duplicated_gpnp_row_is_an_error(tmp_path):
    from placecam.selection.store import Recency, traverse_ages

    r = Recency(half_life_days=7.0)
    assert r.extra == "capture_us"
    np.testing.assert_allclose(r.weights(age_us=np.array([0, 7, 14]) * DAY_US), [1, 0.5, 0.25])
    assert Recency(half_life_traverses=2.0).weights(age_traverses=np.array([4.0]))[0] == 0.25
    assert Recency().weights(age_us=np.array([1.0])) is None
    assert traverse_ages({"b": 5, "a": 5, "c": 9}) == {"c": 0, "b": 1, "a": 2}
    res, fr = traverse(0.1, 0.3)
    g = res[res.camera == "A"].iloc[[3, 3]].assign(camera="gpnp")
    with pytest.raises(InputError, match=r"duplicate timestamp 3 for camera 'gpnp'"):
        update_store(tmp_path, pd.concat([res, g], ignore_index=True), fr)
