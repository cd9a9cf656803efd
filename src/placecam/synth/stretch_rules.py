"""Rules that fix where a scenario's stretches lie (``Scenario.stretches``), each from data
that no selection result enters.

* :func:`representative_stretch`: from the world's layout alone, the window whose roadside
  is nearest the whole log's (the calibration study's ``paper_stretches``).
* :func:`recall_matched_stretches`: from a full run's single-camera recall, the window (or
  two) whose every camera's recall is nearest the whole log's (the demo's ``DEMO_STRETCHES``;
  docs/demo.md). Which camera a policy chooses, and how any policy scores, is not looked at.

Both choose among the same candidate windows (:func:`candidate_starts`): starts every
``step_m``, ``clear_m`` from the log's ends, inside ``within`` when given, neither end inside
a GNSS dropout (:func:`dropout_intervals`: the localizer bridges a dropout from the fixes on
either side, which a cut would move to another stretch).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

DROPOUT_DRIVES = ("training", "query", "query_timegap")  # drives whose prior is bridged


def dropout_intervals(plans: dict, drives=DROPOUT_DRIVES, pad_m: float = 1.0
                      ) -> list[tuple[float, float]]:
    """Route intervals (s0, s1) of every GNSS dropout of ``drives`` (those in ``plans``),
    widened by ``pad_m`` at both ends."""
    out = []
    for name in drives:
        if name not in plans:
            continue
        p = plans[name]
        for d in p.dropouts:
            i = int(np.argmin(np.abs(p.s - d["s_m"])))
            j = min(i + d["frames"] - 1, len(p.s) - 1)
            out.append((float(p.s[i]) - pad_m, float(p.s[j]) + pad_m))
    return out


def candidate_starts(log: tuple[float, float], length_m: float = 100.0,
                     within: tuple[float, float] | None = None,
                     blocked: list[tuple[float, float]] = (), step_m: float = 10.0,
                     clear_m: float = 20.0) -> np.ndarray:
    """Starts of the ``length_m`` windows of the log ``log`` (s0, s1) a stretch may take:
    every ``step_m``, ``clear_m`` from the log's ends, inside ``within`` when given, neither
    end in an interval of ``blocked``. Raises InputError when there is none."""
    s0, s1 = log
    lo, hi = (s0, s1) if within is None else (max(s0, within[0]), min(s1, within[1]))
    starts = np.arange(lo + clear_m, hi - clear_m - length_m + 1e-6, step_m)
    ends = starts + length_m
    ok = np.ones(len(starts), dtype=bool)
    for b0, b1 in blocked:
        ok &= ~((starts >= b0) & (starts <= b1)) & ~((ends >= b0) & (ends <= b1))
    if not ok.any():
        raise InputError(f"no {length_m:g} m window of {s0:g}..{s1:g} m is clear of the dropouts")
    return starts[ok]


def representative_stretch(
    segments: list[dict],
    log: tuple[float, float],
    length_m: float = 100.0,
    within: tuple[float, float] | None = None,
    blocked: list[tuple[float, float]] = (),
    step_m: float = 10.0,
    clear_m: float = 20.0,
) -> tuple[float, float]:
    """The candidate window of the log ``log`` (s0, s1) whose roadside is nearest the whole
    log's, from the world's layout alone (``World.segments``: kind, side, s_start_m,
    s_end_m): per side, the share of the window each kind of segment covers, against the
    log's, summed as L1 over both sides; the earliest of equals."""
    s0, s1 = log
    starts = candidate_starts(log, length_m, within, blocked, step_m, clear_m)
    ends = starts + length_m
    kinds = sorted({sg["kind"] for sg in segments})
    dist = np.zeros(len(starts))
    for side in ("left", "right"):
        sg = [x for x in segments if x["side"] == side]
        a = np.array([x["s_start_m"] for x in sg])
        b = np.array([x["s_end_m"] for x in sg])
        onehot = np.array([[x["kind"] == k for k in kinds] for x in sg], dtype=np.float64)
        cover = np.clip(np.minimum(ends[:, None], b) - np.maximum(starts[:, None], a), 0, None)
        whole = np.clip(np.minimum(s1, b) - np.maximum(s0, a), 0, None)
        dist += np.abs(cover @ onehot / length_m - whole @ onehot / (s1 - s0)).sum(axis=1)
    k = int(np.argmin(np.round(dist, 9)))
    return float(starts[k]), float(ends[k])


def window_recall(s: np.ndarray, success: np.ndarray, starts: np.ndarray,
                  length_m: float) -> np.ndarray:
    """Recall (%) per window and camera: the share of the frames at route positions ``s``
    [N] with ``start <= s < start + length_m`` whose image succeeded (``success`` [N x C]
    bool; a failure counts as a miss). Returns [len(starts) x C]; NaN for an empty window."""
    s = np.asarray(s, dtype=np.float64)
    ok = np.asarray(success, dtype=np.float64)
    order = np.argsort(s, kind="stable")
    s, ok = s[order], ok[order]
    csum = np.vstack([np.zeros((1, ok.shape[1])), np.cumsum(ok, axis=0)])
    lo = np.searchsorted(s, starts, side="left")
    hi = np.searchsorted(s, np.asarray(starts) + length_m, side="left")
    n = (hi - lo)[:, None].astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return 100.0 * (csum[hi] - csum[lo]) / n


def recall_matched_stretches(starts: np.ndarray, recall: np.ndarray, log_recall: np.ndarray,
                             length_m: float = 100.0, count: int = 1,
                             first_within: tuple[float, float] | None = None,
                             min_gap_m: float = 60.0) -> tuple[tuple[float, float], ...]:
    """The ``count`` windows (1 or 2) among ``starts`` whose recall per camera, averaged over
    them (``recall`` [W x C], e.g. :func:`window_recall`), is nearest the whole log's
    (``log_recall`` [C]): the smallest largest difference over the cameras (L-inf), then the
    smallest summed one, then the earliest. The first window lies in ``first_within`` when
    given (the highway's in the time-gap query's kilometre); two windows are ``min_gap_m``
    apart at least (their maps' margins and a place never span both)."""
    starts = np.asarray(starts, dtype=np.float64)
    rec = np.asarray(recall, dtype=np.float64)
    if count not in (1, 2):
        raise InputError(f"count must be 1 or 2, got {count}", "stretch count")
    first_ok = np.ones(len(starts), dtype=bool)
    if first_within is not None:
        first_ok = (starts >= first_within[0]) & (starts + length_m <= first_within[1])
    if count == 1:
        pairs = np.flatnonzero(first_ok)[:, None]
    else:
        i, j = np.nonzero(first_ok[:, None] & (starts[None, :] >= starts[:, None] + length_m
                                               + min_gap_m))
        pairs = np.stack([i, j], axis=1)
    if len(pairs) == 0:
        raise InputError(f"no {count} candidate window(s) of {length_m:g} m fit the log")
    d = np.abs(rec[pairs].mean(axis=1) - np.asarray(log_recall, dtype=np.float64))
    worst = np.where(np.isnan(d).any(axis=1), np.inf, np.round(d.max(axis=1), 9))
    total = np.round(np.nan_to_num(d, nan=np.inf).sum(axis=1), 9)
    keys = [starts[pairs[:, c]] for c in reversed(range(count))]
    k = int(np.lexsort((*keys, total, worst))[0])
    if not np.isfinite(worst[k]):
        raise InputError("no candidate window holds a frame of every camera")
    return tuple((float(starts[w]), float(starts[w] + length_m)) for w in pairs[k])


def demo_stretches_of_log(env: str, starts: np.ndarray, recall: np.ndarray,
                          log_recall: np.ndarray) -> tuple[tuple[float, float], ...]:
    """The demo's rule for one log of environment ``env`` (``DEMO_STRETCHES``): the 100 m
    windows :func:`recall_matched_stretches` gives, ``DEMO_STRETCH_COUNT`` of them (one where
    not named), the highway's first inside the time-gap query's kilometre."""
    from .scenarios import DEMO_STRETCH_COUNT, PAPER_TIMEGAP_RANGE

    return recall_matched_stretches(
        starts, recall, log_recall, 100.0, count=DEMO_STRETCH_COUNT.get(env, 1),
        first_within=PAPER_TIMEGAP_RANGE if env == "highway" else None)
