"""A query frame's place comes from its coarse prior, measured in x, y: a GNSS height in
another datum places the same frames, and frames without a place are counted and named, never
silently given the static camera under the dynamic policy's name."""

import numpy as np
import pytest

from placecam.evaluate import evaluate, summary_markdown
from placecam.selection.cost import CostConfig
from placecam.selection.places import Route
from placecam.selection.table import SelectionConfig, build_selection
from selection_fixtures import frames_table, results_table, two_camera_training

EXACT = SelectionConfig(cost=CostConfig(method="exact"))


@pytest.fixture(scope="module")
def setup():
    res, fr = two_camera_training()
    sel = build_selection(res, fr, conf=EXACT)
    n = 201
    s = np.arange(n, dtype=float)
    q = results_table({"A": np.where(s < 100, 0.1, np.inf), "B": np.full(n, 0.4)}, ts0=10_000,
                      traverse="query")
    qf = frames_table(n, ts0=10_000, lateral=1.5, prior_offset=(1.0, -1.0))
    return q, qf, sel


def _recall(ev, policy):
    return ev.summary.loc[policy, ("All", ev.summary.columns[0][1])]


def test_the_route_projection_ignores_height():
    r = Route(np.c_[np.arange(0.0, 100.0), np.zeros(100), np.zeros(100)])
    s, d = r.project(np.array([[40.3, 2.0, 45.0], [40.3, 2.0, 0.0], [np.nan, 0.0, 0.0]]))
    assert np.allclose(s[:2], 40.3) and np.allclose(d[:2], 2.0)
    assert np.isnan(s[2]) and np.isnan(d[2])


def test_a_gnss_height_45_m_off_places_the_same_frames(setup):
    q, qf, sel = setup
    base = evaluate(q, qf, sel)
    high = evaluate(q, qf.assign(prior_z=qf["prior_z"] + 45.0), sel)
    assert (high.per_frame["place_id"] >= 0).all()
    assert np.array_equal(high.per_frame["place_id"], base.per_frame["place_id"])
    # camera A (0.1 m) before 100 m, B (0.4 m) after: the places choose A where it is good,
    # the static camera is B, never within 0.25 m
    assert _recall(high, "dynamic") == _recall(base, "dynamic") == pytest.approx(42.29, abs=0.01)
    assert _recall(high, "static") == _recall(base, "static") == 0.0


def test_without_any_prior_the_per_place_policies_are_not_applicable(setup):
    q, qf, sel = setup
    ev = evaluate(q, qf.assign(prior_x=np.nan, prior_y=np.nan, prior_z=np.nan), sel)
    assert {"dynamic", "hybrid", "oracle_place"} <= set(ev.notes)
    assert ev.notes["dynamic"].startswith("no query frame has a place (its coarse prior missing, "
                                          "or farther than max_offroute_m = 30 m from the route)")
    assert "dynamic" not in set(ev.per_frame["policy"])
    md = summary_markdown(ev)
    assert "Frames without a place: 201 of 201 (100.0 %)" in md
    assert "| Dynamic cam (Ours) | n/a |" in md


def test_frames_without_a_place_are_counted_in_the_summary(setup, caplog):
    q, qf, sel = setup
    qf = qf.copy()
    qf.loc[qf.index[:20], ["prior_x", "prior_y"]] = np.nan  # a GNSS dropout of 20 frames
    qf.loc[qf.index[20:30], "prior_y"] += 500.0  # 10 fixes far off the route
    ev = evaluate(q, qf, sel)
    assert "dynamic" not in ev.notes
    md = summary_markdown(ev)
    assert "Frames without a place: 30 of 201 (14.9 %), their prior missing or off the route" in md
    assert "30 of 201 query frames (14.9 %) have no place" in caplog.text


def test_a_prior_without_height_is_a_fix_and_its_gaps_are_bridged():
    from placecam.data.frames import bridge_prior_gaps

    prior = np.array([[0.0, 0.0, np.nan], [np.nan] * 3, [2.0, 4.0, np.nan], [3.0, 6.0, 1.0]])
    out = bridge_prior_gaps(np.array([0, 10, 20, 30]), prior)
    assert np.allclose(out[:, :2], [[0, 0], [1, 2], [2, 4], [3, 6]])
    assert np.allclose(out[:, 2], 1.0)  # the one height held before it


def test_a_frames_table_with_prior_x_y_and_no_height_places_every_frame(setup, tmp_path):
    from placecam.data.frames import read_frames

    q, qf, sel = setup
    path = tmp_path / "frames.csv"
    qf.assign(prior_z=np.nan).to_csv(path, index=False)
    ev = evaluate(q, read_frames(path), sel)
    assert (ev.per_frame["place_id"] >= 0).all()
    assert _recall(ev, "dynamic") == pytest.approx(42.29, abs=0.01)


def test_the_report_names_the_frames_without_a_place(setup, tmp_path):
    from placecam.report.html import _prior_note

    q, qf, sel = setup
    qf = qf.copy()
    qf.loc[qf.index[:20], ["prior_x", "prior_y"]] = np.nan
    ev = evaluate(q, qf, sel)
    (tmp_path / "eval" / "query").mkdir(parents=True)
    (tmp_path / "results").mkdir()
    ev.per_frame.to_parquet(tmp_path / "eval" / "query" / "per_frame.parquet")
    q.to_parquet(tmp_path / "results" / "query.parquet")
    note = _prior_note(tmp_path, ["query"], "query")
    assert ('<p class="note oracle">Frames without a place: 20 of 201 (10.0 %), their prior '
            "missing or off the route") in note
