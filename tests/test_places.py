import numpy as np
import pandas as pd
import pytest

from placecam.errors import InputError
from placecam.selection.places import (
    PlaceConfig,
    Route,
    assign_places,
    make_places,
    make_segmentation,
)
from placecam.utils.geometry import route_arclength


def straight(n=201, spacing=1.0):
    return np.stack([np.arange(n) * spacing, np.zeros(n), np.zeros(n)], axis=1)


def test_arclength_of_a_polyline():
    np.testing.assert_allclose(route_arclength([[0, 0, 0], [3, 4, 0], [3, 4, 2]]), [0, 5, 7])


def test_places_are_40m_windows_every_10m():
    pl = make_places(Route(straight(201)))  # 200 m
    assert pl.n == 17  # starts 0, 10, ..., 160
    assert pl.s_start[1] == 10.0 and pl.s_end[1] == 50.0
    lo, hi = pl.members(Route(straight(201)).s)
    assert (hi - lo)[0] == 41  # frames at 0..40 m inclusive


def test_frame_mode_reproduces_40_images_stride_10():
    r = Route(straight(100, spacing=1.3))
    pl = make_places(r, PlaceConfig(mode="frames"))
    assert pl.n == 7  # starts at frames 0, 10, ..., 60
    lo, hi = pl.members(r.s)
    assert list(hi - lo) == [40] * 7
    assert pl.s_start[2] == pytest.approx(20 * 1.3)


def test_short_training_traverse_is_an_error():
    with pytest.raises(InputError, match="shorter than one place"):
        make_places(Route(straight(30)), source="train.csv")


def test_projection_onto_route():
    r = Route(straight(101))
    s, d = r.project(np.array([[10.4, 3.0, 0.0], [-5.0, 0.0, 0.0], [np.nan, 0, 0]]))
    assert s[0] == pytest.approx(10.4) and d[0] == pytest.approx(3.0)
    assert s[1] == 0.0 and d[1] == pytest.approx(5.0)
    assert np.isnan(s[2])


def test_assignment_to_nearest_place_centre_and_offroute():
    pl = make_places(Route(straight(201)))  # centres 20, 30, ..., 180
    idx, s, d = assign_places(pl, np.array([[24.0, 1.0, 0], [26.0, -1.0, 0], [100.0, 50.0, 0],
                                            [np.nan, np.nan, np.nan], [199.0, 0, 0]]), 30.0)
    assert list(idx) == [0, 1, -1, -1, 16]


def test_segmentation_cuts_logs_into_about_1km_slices():
    logs = pd.DataFrame({"log": ["a", "b"], "env": ["x", "y"], "s_start_m": [0.0, 2100.0],
                         "s_end_m": [2100.0, 2600.0]})
    seg = make_segmentation(2600.0, logs, 1000.0)
    assert list(seg.slices["log"]) == ["a", "a", "b"]
    np.testing.assert_allclose(seg.slices["s_end_m"], [1050.0, 2100.0, 2600.0])
    assert list(seg.slice_of(np.array([0.0, 1049.0, 1051.0, 2599.0, 2700.0]))) == [0, 0, 1, 2, -1]


def test_gnss_dropouts_are_bridged_by_interpolation_in_time():
    from placecam.data.frames import bridge_prior_gaps

    prior = np.array([[0.0, 0, 0], [np.nan] * 3, [np.nan] * 3, [3.0, 3.0, 0], [np.nan] * 3])
    out = bridge_prior_gaps(np.array([0, 1, 2, 3, 4]), prior)
    np.testing.assert_allclose(out, [[0, 0, 0], [1, 1, 0], [2, 2, 0], [3, 3, 0], [3, 3, 0]])
    assert np.isnan(bridge_prior_gaps(np.arange(2), np.full((2, 3), np.nan))).all()


def test_places_never_span_a_jump_between_recorded_stretches():
    """A training drive recorded in two 100 m stretches 800 m apart (the demo's layout): places
    lie inside each stretch, none in the gap, and a frame gets a place of its own stretch."""
    a = straight(101)  # 0..100 m
    b = straight(101) + np.array([900.0, 0.0, 0.0])  # 900..1000 m
    r = Route(np.concatenate([a, b]))
    pl = make_places(r)
    assert pl.n == 2 * 7  # per stretch starts 0, 10, ..., 60: 7 places of 40 m
    assert (pl.s_start[:7] >= 0).all() and (pl.s_end[:7] <= 100 + 1e-9).all()
    gap_end = r.s[101]
    assert (pl.s_start[7:] >= gap_end - 1e-9).all()
    idx, _, _ = assign_places(pl, np.array([[95.0, 0.0, 0.0], [905.0, 0.0, 0.0]]))
    assert pl.s_end[idx[0]] <= 100 + 1e-9 and pl.s_start[idx[1]] >= gap_end - 1e-9
    assert make_places(Route(straight(201))).n == 17  # one stretch: as before


def test_figure_5_cuts_the_gaps_between_recorded_stretches_out():
    """Place centres of two stretches 800 m apart are drawn one place stride apart, with the
    cut between them, so a 500 m demo is not lost on a 10 km axis."""
    from placecam.report.figures import _cut_gaps, _with_breaks

    s = np.array([20.0, 30.0, 40.0, 920.0, 930.0])
    x, cuts = _cut_gaps(s, 10.0)
    np.testing.assert_allclose(x, [20.0, 30.0, 40.0, 50.0, 60.0])
    np.testing.assert_allclose(cuts, [45.0])
    xb, yb = _with_breaks(x, np.arange(5.0), cuts)
    assert np.isnan(yb[3]) and xb[3] == 45.0 and len(xb) == 6
    x1, c1 = _cut_gaps(np.arange(20.0, 200.0, 10.0), 10.0)  # one stretch: unchanged
    assert len(c1) == 0 and x1[0] == 20.0


@pytest.mark.parametrize("mode", ["distance", "frames"])
def test_a_route_recorded_only_in_stretches_shorter_than_a_place_is_an_error(mode):
    """Three 30-frame stretches 500 m apart: 90 frames in all (more than one 40-frame place),
    but no stretch holds a place; both modes say so instead of returning zero places."""
    parts = [straight(30) + np.array([600.0 * k, 0.0, 0.0]) for k in range(3)]
    with pytest.raises(InputError, match="no stretch of the training traverse") as exc:
        make_places(Route(np.concatenate(parts)), PlaceConfig(mode=mode), source="train")
    assert "train" in str(exc.value)
