"""The frames table: per timestamp, the ground-truth vehicle position and the coarse prior.

Columns: ``timestamp, x, y, z`` (ground truth; NaN when unknown) and ``prior_x, prior_y,
prior_z`` (GNSS or retrieval prior; NaN when there is no fix). It is read from a kapture
dataset folder or from a CSV/parquet file with these columns, so results from any pipeline
can be selected and evaluated.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..utils.fileio import read_table
from .dataset import Traverse
from .results import integer_column, numeric_column, show

FRAME_COLUMNS = ["timestamp", "x", "y", "z", "prior_x", "prior_y", "prior_z"]


def bridge_prior_gaps(timestamps: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """Fill frames without a fix [N x 3] by linear interpolation in time between the
    neighbouring fixes (as a vehicle's odometry or INS bridges a GNSS outage); before the first
    and after the last fix the nearest fix is held. A fix is its x, y: a missing height is
    filled from the heights of the other fixes (left NaN when none has one). With no fix at
    all, returns NaN."""
    prior = np.array(prior, dtype=np.float64, copy=True)
    ok = np.isfinite(prior[:, :2]).all(axis=1)
    if not ok.any():
        return prior
    t = np.asarray(timestamps, dtype=np.float64)
    for k in range(3):
        have = ok & np.isfinite(prior[:, k])
        if have.any() and not have.all():
            prior[~have, k] = np.interp(t[~have], t[have], prior[have, k])
    return prior


def frames_from_traverse(traverse: Traverse, bridge_gaps: bool = True,
                         time_tolerance_us: int = 0) -> pd.DataFrame:
    """The frames table of a traverse, in timestamp order; GNSS gaps bridged (see
    :func:`bridge_prior_gaps`) unless ``bridge_gaps`` is False. ``time_tolerance_us`` groups
    the images of unsynchronized cameras into frames first, as localization does
    (:func:`placecam.data.time_groups.group_frames`): one row per group, at its reference
    timestamp."""
    if time_tolerance_us:
        from .time_groups import group_frames

        traverse = group_frames(traverse, time_tolerance_us)
    gt = traverse.frame_positions()
    prior = traverse.gnss_positions()
    if bridge_gaps:
        prior = bridge_prior_gaps(np.array([f.timestamp for f in traverse.frames]), prior)
    df = pd.DataFrame({
        "timestamp": np.array([f.timestamp for f in traverse.frames], dtype=np.int64),
        "x": gt[:, 0], "y": gt[:, 1], "z": gt[:, 2],
        "prior_x": prior[:, 0], "prior_y": prior[:, 1], "prior_z": prior[:, 2],
    })
    return df.sort_values("timestamp").reset_index(drop=True)


def read_frames(path: str | Path, time_tolerance_us: int = 0) -> pd.DataFrame:
    """Frames table from a kapture dataset folder or a table file (timestamp, x, y, z, prior_*).

    A kapture folder's images within ``time_tolerance_us`` are one frame, as localization
    grouped them (see :func:`frames_from_traverse`); a table file has its frames already, so a
    non-zero ``time_tolerance_us`` with one is an error (it would be ignored).
    A table file is checked: at least one row, integer timestamps without duplicates, numbers
    (NaN, or an empty cell, where a position is unknown), never an infinite value, and each of
    the position and the prior given in full (x, y, z) or not at all.
    """
    path = Path(path)
    if path.is_dir():
        from .kapture_io import read_traverse

        return frames_from_traverse(read_traverse(path), time_tolerance_us=time_tolerance_us)
    if time_tolerance_us:
        raise InputError(
            f"is {time_tolerance_us}, but the frames {path} are a table, whose rows are frames "
            "already: only a kapture folder's images are grouped by time (give 0, or the "
            "query's kapture folder as the frames)", "time_tolerance_us")
    df = read_table(path)
    if "timestamp" not in df.columns:
        raise InputError("missing column 'timestamp' (need timestamp, x, y, z[, prior_x, prior_y, prior_z])", path)
    if len(df) == 0:
        raise InputError("the frames table has no rows", path)
    df = df.reset_index(drop=True)
    for cols in (FRAME_COLUMNS[1:4], FRAME_COLUMNS[4:]):
        absent = [c for c in cols if c not in df.columns]
        if absent and len(absent) < 3:
            raise InputError(f"missing column {absent[0]!r}: give {', '.join(cols)} all three or "
                             "none", path)
    for c in FRAME_COLUMNS[1:]:
        df[c] = numeric_column(df, c, path) if c in df.columns else np.nan
        inf = np.isinf(df[c].to_numpy())
        if inf.any():
            i = int(np.flatnonzero(inf)[0])
            raise InputError(f"{c} is {show(df[c].iloc[i])}: a position is a finite number, or NaN "
                             "where it is unknown", path, f"row {i}")
    # a prior without a height (prior_z NaN) is a fix: places and retrieval use x, y
    for cols, what, give in ((FRAME_COLUMNS[1:4], "the position", "all three or none"),
                             (FRAME_COLUMNS[4:6], "the prior", "both or neither")):
        nan = df[cols].isna().to_numpy()
        part = nan.any(axis=1) & ~nan.all(axis=1)
        if part.any():
            i = int(np.flatnonzero(part)[0])
            raise InputError(f"{what} is partly missing ({', '.join(cols)} = "
                             f"{', '.join(repr(float(v)) for v in df[cols].iloc[i])}): give "
                             f"{give}", path, f"row {i}")
    df["timestamp"] = integer_column(df, "timestamp", path)
    dup = df.duplicated("timestamp")
    if dup.any():
        i = int(np.flatnonzero(dup.to_numpy())[0])
        ts = df["timestamp"].iloc[i]
        first = int(np.flatnonzero((df["timestamp"] == ts).to_numpy())[0])
        raise InputError(f"duplicate timestamp {ts} (first in row {first})", path, f"row {i}")
    return df[FRAME_COLUMNS].sort_values("timestamp").reset_index(drop=True)


def sorted_with_ground_truth(frames: pd.DataFrame, source: str, what: str) -> tuple[pd.DataFrame, np.ndarray]:
    """Frames in timestamp order and their ground-truth positions [N x 3]; an error naming the
    first frame without ground truth (``what`` says which traverse, for the message)."""
    frames = frames.sort_values("timestamp").reset_index(drop=True)
    gt = frames[["x", "y", "z"]].to_numpy(float)
    bad = ~np.isfinite(gt).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{what} frame {frames['timestamp'].iloc[i]} has no ground truth", source, f"row {i}")
    return frames, gt
