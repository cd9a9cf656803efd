"""The per-image localization results table (DESIGN.md section 3) and its validation.

One row per (traverse, timestamp, camera); the multi-camera estimate has camera ``"gpnp"``.
A failed localization has ``success = False``, a NaN pose and infinite errors.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..utils.fileio import read_table

GPNP = "gpnp"
POSE_COLUMNS = ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]
STAT_COLUMNS = ["num_keypoints", "num_matches_3d", "num_inliers", "inlier_ratio"]
RESULT_COLUMNS = [
    "traverse", "timestamp", "camera", "success", *POSE_COLUMNS, *STAT_COLUMNS,
    "t_err_m", "r_err_deg", "runtime_s",
]
# Optional columns a pipeline may add: the reason of a failure, the evaluation frame.
OPTIONAL_COLUMNS = ["error", "frame"]


# The recall tolerances (metres, degrees) of the paper and kapture_evaluate.py, and the recall
# below which a slice counts as failed at each (the paper: 30 / 50 / 70 %). The evaluator, the
# policies, the report and the CLI all read these defaults from here.
RECALL_THRESHOLDS: tuple[tuple[float, float], ...] = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))
FAILURE_RECALL: tuple[float, ...] = (0.30, 0.50, 0.70)


def empty_results() -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=_dtype(c)) for c in RESULT_COLUMNS})


def _dtype(col: str) -> str:
    if col in ("traverse", "camera"):
        return "object"
    if col == "timestamp":
        return "int64"
    if col == "success":
        return "bool"
    return "float64"


def failure_row(traverse: str, timestamp: int, camera: str, **stats) -> dict:
    """A results row for a failed localization (NaN pose, infinite errors)."""
    row = {c: np.nan for c in RESULT_COLUMNS}
    row.update(traverse=traverse, timestamp=int(timestamp), camera=camera, success=False,
               num_keypoints=0, num_matches_3d=0, num_inliers=0, inlier_ratio=0.0,
               t_err_m=np.inf, r_err_deg=np.inf, runtime_s=0.0)
    row.update(stats)
    return row


def validate_results(
    df: pd.DataFrame, path: str | Path = "<results>", require_errors: bool = True,
    cameras: list[str] | None = None,
) -> pd.DataFrame:
    """Check a results table against the schema; return it normalised (types, failure errors).

    Raises :class:`InputError` naming the file and the first offending row.
    """
    missing = [c for c in ["timestamp", "camera", "success"] if c not in df.columns]
    if require_errors:
        missing += [c for c in ["t_err_m", "r_err_deg"] if c not in df.columns]
    if missing:
        raise InputError(f"missing columns {missing}; the schema is {RESULT_COLUMNS}", path)
    df = df.copy()
    if "traverse" not in df.columns:
        df["traverse"] = Path(str(path)).stem
    for c in STAT_COLUMNS + POSE_COLUMNS + ["runtime_s"]:
        if c not in df.columns:
            df[c] = np.nan
    if not require_errors:
        for c in ["t_err_m", "r_err_deg"]:
            if c not in df.columns:
                df[c] = np.nan
    df["camera"] = df["camera"].astype(str)
    try:
        df["timestamp"] = df["timestamp"].astype("int64")
    except (ValueError, TypeError) as exc:
        raise InputError(f"column 'timestamp' must be integers: {exc}", path) from exc
    succ = df["success"]
    if succ.dtype != bool:
        mapped = succ.astype(str).str.strip().str.lower().map(
            {"true": True, "false": False, "1": True, "0": False, "1.0": True, "0.0": False}
        )
        bad = mapped.isna()
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise InputError(f"column 'success' must be true/false, got {succ.iloc[i]!r}", path, f"row {i}")
        df["success"] = mapped.astype(bool)
    dup = df.duplicated(["traverse", "timestamp", "camera"], keep="first")
    if dup.any():
        i = int(np.flatnonzero(dup.to_numpy())[0])
        r = df.iloc[i]
        raise InputError(
            f"duplicate row for timestamp {r['timestamp']} camera {r['camera']}", path, f"row {i}"
        )
    if cameras is not None:
        known = set(cameras) | {GPNP}
        unknown = sorted(set(df["camera"]) - known)
        if unknown:
            i = int(np.flatnonzero(df["camera"].isin(unknown).to_numpy())[0])
            raise InputError(f"unknown cameras {unknown}; expected {sorted(known)}", path, f"row {i}")
    for c in ["t_err_m", "r_err_deg"]:
        df[c] = pd.to_numeric(df[c], errors="coerce").astype("float64")
        # A failure's error is infinite whatever the file says.
        df.loc[~df["success"], c] = np.inf
        if require_errors:
            nan = df[c].isna() & df["success"]
            if nan.any():
                i = int(np.flatnonzero(nan.to_numpy())[0])
                r = df.iloc[i]
                raise InputError(
                    f"{c} is NaN for a successful localization (timestamp {r['timestamp']}, camera "
                    f"{r['camera']}): ground truth is required here", path, f"row {i}",
                )
    for c in STAT_COLUMNS:
        df[c] = pd.to_numeric(df[c], errors="coerce").astype("float64")
    return df.reset_index(drop=True)


def read_results(path: str | Path, require_errors: bool = True, cameras: list[str] | None = None) -> pd.DataFrame:
    """Read and validate a results table (parquet or CSV)."""
    return validate_results(read_table(path), path, require_errors=require_errors, cameras=cameras)
