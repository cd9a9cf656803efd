"""Cut a reference (training) traverse into ~1 km slices where every traverse overlaps it.

The paper (Sec. IV-A) reports results on ~1 km slices of each log and removes "any sections of
the dataset where the mapping, training and query traverses do not overlap". Here a reference
frame is *covered* when every other traverse has a frame within ``max_gap_m`` of it; maximal
runs of covered frames (broken also where consecutive reference frames jump more than
``max_jump_m``, e.g. between logs) are divided into equal slices of about ``slice_m`` each.

Distances along the route ``s`` are the cumulative Euclidean distance between consecutive
frames' ground-truth positions (``Traverse.frame_positions()``) in timestamp order.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from ..data.dataset import Traverse
from ..errors import InputError
from ..utils.fileio import write_table
from .trajectory import cumulative_distance

LOGS_COLUMNS = ["log", "env", "s_start_m", "s_end_m"]


@dataclass
class Slice:
    """A stretch of the reference traverse: frames ``[frame_start, frame_end]`` (inclusive)."""

    frame_start: int
    frame_end: int
    s_start_m: float
    s_end_m: float
    log: str = ""
    env: str = ""

    @property
    def length_m(self) -> float:
        return self.s_end_m - self.s_start_m


def _positions(tr: Traverse) -> np.ndarray:
    pos = tr.frame_positions()
    if len(pos) == 0 or not np.isfinite(pos).all():
        raise InputError("every frame needs a ground-truth pose to cut slices", tr.root, tr.name)
    return pos


def covered_mask(
    reference: Traverse, others: list[Traverse], max_gap_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per reference frame: covered by every other traverse, and the largest nearest distance."""
    ref = _positions(reference)
    worst = np.zeros(len(ref))
    for o in others:
        d, _ = cKDTree(_positions(o)).query(ref)
        worst = np.maximum(worst, d)
    return worst <= max_gap_m, worst


def overlapping_slices(
    traverses: Mapping[str, Traverse],
    reference: str = "training",
    slice_m: float = 1000.0,
    max_gap_m: float = 10.0,
    min_slice_m: float | None = None,
    max_jump_m: float = 50.0,
) -> list[Slice]:
    """Slices of ``traverses[reference]`` where all traverses overlap (see the module doc).

    A covered run of length L becomes ``max(1, round(L / slice_m))`` equal, contiguous slices
    (each ends at the frame where the next starts); runs shorter than ``min_slice_m`` (default
    ``slice_m / 2``) are dropped. ``s_*`` are along the reference
    traverse as given (before cropping).
    """
    if reference not in traverses:
        raise ValueError(f"reference traverse {reference!r} not among {sorted(traverses)}")
    ref = traverses[reference]
    others = [t for k, t in traverses.items() if k != reference]
    min_slice_m = slice_m / 2 if min_slice_m is None else min_slice_m
    pos = _positions(ref)
    s = cumulative_distance(pos)
    ok, _ = covered_mask(ref, others, max_gap_m)
    step = np.diff(s)
    out: list[Slice] = []
    n = len(pos)
    k = 0
    while k < n:
        if not ok[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and ok[j + 1] and step[j] <= max_jump_m:
            j += 1
        length = s[j] - s[k]
        if length >= min_slice_m and length > 0:
            m = max(1, int(round(length / slice_m)))
            bounds = s[k] + length * np.arange(m + 1) / m
            for b in range(m):
                # consecutive slices of a run share their boundary frame: no gap between them
                lo = k + int(np.searchsorted(s[k : j + 1], bounds[b], side="left"))
                hi = j if b == m - 1 else k + int(np.searchsorted(s[k : j + 1], bounds[b + 1], side="left"))
                if hi > lo:
                    out.append(Slice(lo, hi, float(s[lo]), float(s[hi])))
        k = j + 1
    return out


def subset_traverse(tr: Traverse, keep: np.ndarray) -> Traverse:
    """A copy of the traverse with only the frames where ``keep`` is True."""
    out = copy.copy(tr)
    out.frames = [f for f, k in zip(tr.frames, keep, strict=True) if k]
    return out


def crop_to_slices(
    traverses: Mapping[str, Traverse],
    slices: list[Slice],
    reference: str = "training",
    max_gap_m: float = 10.0,
) -> tuple[dict[str, Traverse], list[Slice]]:
    """Keep the reference frames inside the slices and the other traverses' frames near them.

    Returns the cropped traverses and the slices re-expressed along the cropped reference
    traverse (the distances ``logs.csv`` must hold, since evaluation measures along it).
    """
    ref = traverses[reference]
    keep_ref = np.zeros(len(ref.frames), bool)
    for sl in slices:
        keep_ref[sl.frame_start : sl.frame_end + 1] = True
    out = {reference: subset_traverse(ref, keep_ref)}
    if not keep_ref.any():
        return {k: subset_traverse(t, np.zeros(len(t.frames), bool)) for k, t in traverses.items()}, []
    tree = cKDTree(_positions(ref)[keep_ref])
    for name, tr in traverses.items():
        if name == reference:
            continue
        d, _ = tree.query(_positions(tr))
        out[name] = subset_traverse(tr, d <= max_gap_m)
    new_index = np.cumsum(keep_ref) - 1
    s_new = cumulative_distance(_positions(out[reference]))
    moved = []
    for sl in slices:
        a, b = int(new_index[sl.frame_start]), int(new_index[sl.frame_end])
        moved.append(Slice(a, b, float(s_new[a]), float(s_new[b]), sl.log, sl.env))
    return out, moved


def logs_table(slices: list[Slice]) -> pd.DataFrame:
    """The ``logs.csv`` table: one row per slice, ``log, env, s_start_m, s_end_m``."""
    return pd.DataFrame(
        [(sl.log, sl.env, round(sl.s_start_m, 3), round(sl.s_end_m, 3)) for sl in slices],
        columns=LOGS_COLUMNS,
    )


def write_logs_csv(slices: list[Slice], path: str | Path) -> Path:
    """Write ``logs.csv`` (atomically)."""
    return write_table(logs_table(slices), Path(path))
