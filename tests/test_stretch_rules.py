"""The rules that fix a scenario's stretches: candidate windows clear of the log's ends and of
GNSS dropouts, recall per window, and the window whose cameras' recall is nearest the log's."""

from __future__ import annotations

import numpy as np
import pytest

from placecam.errors import InputError
from placecam.synth.stretch_rules import (
    candidate_starts,
    dropout_intervals,
    recall_matched_stretches,
    window_recall,
)


def test_candidates_keep_20_m_from_the_logs_ends_and_no_end_in_a_dropout():
    starts = candidate_starts((0.0, 300.0), 100.0)
    assert starts[0] == 20.0 and starts[-1] == 180.0 and len(starts) == 17
    # a dropout over 95..105 m: no window may start or end inside it
    cut = candidate_starts((0.0, 300.0), 100.0, blocked=[(95.0, 105.0)])
    assert 100.0 not in cut and 110.0 in cut and 90.0 in cut
    assert len(cut) == 17 - 1  # 100 (start in it); the end 100 + 100 = 200 is clear
    assert list(candidate_starts((0.0, 2000.0), 100.0, within=(0.0, 300.0))) == list(starts)


def test_a_log_with_every_window_cut_by_dropouts_is_refused():
    with pytest.raises(InputError, match="clear of the dropouts"):
        candidate_starts((0.0, 150.0), 100.0, blocked=[(15.0, 40.0)])


def test_window_recall_is_the_share_of_frames_in_the_window_each_camera_localized():
    s = np.arange(0.0, 10.0)  # a frame every metre, 0..9
    ok = np.zeros((10, 2), dtype=bool)
    ok[[0, 1, 2], 0] = True  # camera 0 succeeds on 0..2 m
    ok[5:, 1] = True  # camera 1 on 5..9 m
    rec = window_recall(s, ok, np.array([0.0, 4.0, 20.0]), 4.0)
    np.testing.assert_allclose(rec[0], [75.0, 0.0])  # frames 0,1,2,3: 3 of 4, 0 of 4
    np.testing.assert_allclose(rec[1], [0.0, 75.0])  # frames 4..7: 0, 3 of 4
    assert np.isnan(rec[2]).all()  # no frame there


def test_frames_out_of_route_order_are_counted_by_position():
    s = np.array([3.0, 0.0, 2.0, 1.0])
    ok = np.array([[True], [False], [True], [False]])
    np.testing.assert_allclose(window_recall(s, ok, np.array([0.0, 2.0]), 2.0), [[0.0], [100.0]])


def test_the_window_nearest_on_its_worst_camera_wins_over_one_nearer_on_average():
    log = np.array([50.0, 50.0, 50.0, 50.0])
    rec = np.array([[56.0, 44.0, 56.0, 44.0],  # 6 points off on every camera (sum 24)
                    [50.0, 50.0, 50.0, 59.0],  # 9 points off on one (sum 9)
                    [np.nan, 50.0, 50.0, 50.0]])  # a camera without a frame: never chosen
    assert recall_matched_stretches(np.array([100.0, 200.0, 300.0]), rec, log) == ((100.0, 200.0),)


def test_equal_worst_differences_are_decided_by_the_sum_then_the_earliest():
    log = np.array([50.0, 50.0])
    rec = np.array([[55.0, 55.0], [55.0, 50.0], [50.0, 55.0]])
    assert recall_matched_stretches(np.array([0.0, 10.0, 20.0]), rec, log, 100.0) == ((10.0, 110.0),)


def test_no_window_with_a_frame_of_every_camera_is_refused():
    with pytest.raises(InputError, match="every camera"):
        recall_matched_stretches(np.array([0.0]), np.array([[np.nan, 1.0]]), np.array([1.0, 1.0]))


def test_two_windows_are_matched_on_their_mean_the_first_inside_its_range_and_apart():
    starts = np.array([0.0, 100.0, 200.0, 400.0, 600.0])
    rec = np.array([[90.0, 10.0], [50.0, 50.0], [10.0, 90.0], [12.0, 88.0], [30.0, 70.0]])
    log = np.array([50.0, 50.0])
    # one window: the one at 100 m matches exactly
    assert recall_matched_stretches(starts, rec, log) == ((100.0, 200.0),)
    # two: 0 + 200 m would average 50/50 too, but lie 100 m apart (150 m needed here)
    got = recall_matched_stretches(starts, rec, log, 100.0, count=2, min_gap_m=150.0)
    assert got == ((0.0, 100.0), (400.0, 500.0))  # mean (51, 49): 1 point off
    # the first inside 100..350 m: 100 + 600 m -> (40, 60), 10 points off, beats
    # 100 + 400 -> (31, 69), 200 + 400 -> (11, 89) and 200 + 600 -> (20, 80)
    got = recall_matched_stretches(starts, rec, log, 100.0, count=2, first_within=(100.0, 350.0),
                                   min_gap_m=100.0)
    assert got == ((100.0, 200.0), (600.0, 700.0))


def test_a_single_window_must_lie_inside_its_range():
    starts = np.array([0.0, 100.0, 900.0])
    rec = np.array([[50.0], [20.0], [50.0]])
    assert recall_matched_stretches(starts, rec, np.array([50.0]),
                                    first_within=(50.0, 1000.0)) == ((900.0, 1000.0),)
    with pytest.raises(InputError, match="count must be 1 or 2"):
        recall_matched_stretches(starts, rec, np.array([50.0]), count=3)


class _Plan:
    def __init__(self, s, dropouts):
        self.s, self.dropouts = np.asarray(s, dtype=np.float64), dropouts


def test_a_dropout_covers_its_frames_from_the_nearest_to_its_start_widened_by_a_metre():
    plans = {"query": _Plan(np.arange(0.0, 100.0, 0.5), [{"s_m": 10.2, "frames": 5}]),
             "mapping": _Plan(np.arange(0.0, 100.0), [{"s_m": 50.0, "frames": 3}])}
    # the query frame nearest 10.2 m is at 10.0 m; five frames end at 12.0 m; mapping ignored
    assert dropout_intervals(plans) == [(9.0, 13.0)]
