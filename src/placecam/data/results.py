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
# The pose a camera row's errors are measured on: the vehicle (rig) or the camera itself.
ERROR_FRAMES = ("rig", "camera")
POSE_COLUMNS = ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]
STAT_COLUMNS = ["num_keypoints", "num_matches_3d", "num_inliers", "inlier_ratio"]
RESULT_COLUMNS = [
    "traverse", "timestamp", "camera", "success", *POSE_COLUMNS, *STAT_COLUMNS,
    "t_err_m", "r_err_deg", "runtime_s",
]
# The other multi-camera rows (localize.gpnp_variants, localize.gpnp_subsets): GPnP over the
# cameras whose own PnP succeeded, GPnP weighted per camera by its inlier ratio, and GPnP over
# a camera subset ("gpnp-FL-SL").
GPNP_ALONE = "gpnp_alone"
GPNP_WEIGHTED = "gpnp_weighted"
GPNP_VARIANTS = {"all": GPNP, "alone": GPNP_ALONE, "weighted": GPNP_WEIGHTED}
SUBSET_PREFIX = "gpnp-"


def subset_name(cameras: list[str]) -> str:
    """The camera value of the GPnP rows over a camera subset: ``gpnp-FL-SL`` (sorted names)."""
    return SUBSET_PREFIX + "-".join(sorted(cameras))


def is_multi_camera(name: str) -> bool:
    """Whether a results ``camera`` value is a multi-camera row: "gpnp", a GPnP variant or a
    subset, also under a setting label (``gpnp_alone.kp1024``, see selection.arms)."""
    name = str(name)
    return name.startswith(SUBSET_PREFIX) or name.split(".", 1)[0] in GPNP_VARIANTS.values()


# Optional columns a pipeline may add: the reason of a failure, the evaluation frame, and
# which coarse prior served the row (gnss, gnss+retrieval, global_features, retrieval, pairs,
# oracle; absent or "unknown" for results from elsewhere). For cameras with their own
# timestamps (placecam.data.time_groups), a row's ``timestamp`` is its frame's reference
# timestamp: ``image_timestamp`` is a camera row's own capture time, and ``sync`` says how a
# gpnp row combined the cameras (SYNC_MODES; None on camera rows).
OPTIONAL_COLUMNS = ["error", "frame", "prior", "sync", "image_timestamp"]
# "exact": every camera at the frame's timestamp; "interpolated": cameras taken at other times
# moved to it with the rig trajectory's motion; "exact_only": no trajectory to do so, the
# cameras taken at other times left out.
SYNC_MODES = ("exact", "interpolated", "exact_only")


# The recall tolerances (metres, degrees) of the paper and kapture_evaluate.py, and the recall
# below which a slice counts as failed at each (the paper: 30 / 50 / 70 %). The evaluator, the
# policies, the report and the CLI all read these defaults from here.
RECALL_THRESHOLDS: tuple[tuple[float, float], ...] = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))
FAILURE_RECALL: tuple[float, ...] = (0.30, 0.50, 0.70)


def results_frame(rows: list[dict]) -> pd.DataFrame:
    """Result rows (dicts) as the results table with the optional columns, typed and sorted
    (timestamp, camera, gpnp last)."""
    cols = RESULT_COLUMNS + OPTIONAL_COLUMNS
    df = pd.DataFrame([{c: r.get(c) for c in cols} for r in rows], columns=cols)
    for c in RESULT_COLUMNS:
        if c not in ("traverse", "camera", "success", "timestamp"):
            df[c] = pd.to_numeric(df[c], errors="coerce").astype("float64")
    df["success"] = df["success"].astype(bool)
    df["timestamp"] = df["timestamp"].astype("int64")
    df["error"] = df["error"].astype(object).where(df["error"].notna(), None)
    df["prior"] = df["prior"].astype(object)
    df["sync"] = df["sync"].astype(object).where(df["sync"].notna(), None)
    df["image_timestamp"] = pd.array([None if pd.isna(v) else int(v) for v in df["image_timestamp"]],
                                     dtype="Int64")  # exact, however large (no float on the way)
    order = {c: k for k, c in enumerate(sorted(set(df["camera"]) - {GPNP}))}
    order[GPNP] = len(order)
    df = df.assign(_o=df["camera"].map(order)).sort_values(["timestamp", "_o"]).drop(columns="_o")
    return df.reset_index(drop=True)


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


def show(v) -> str:
    """A value for a message, as Python writes it (a numpy scalar as its Python value)."""
    return repr(v.item() if isinstance(v, np.generic) else v)


def _row(mask, df: pd.DataFrame) -> tuple[int, pd.Series]:
    i = int(np.flatnonzero(np.asarray(mask))[0])
    return i, df.iloc[i]


def numeric_column(df: pd.DataFrame, col: str, path, what: str = "a number") -> pd.Series:
    """Column ``col`` as float64; a value that is neither empty nor a number is an error naming
    the file and the row (``pd.to_numeric(errors="coerce")`` would silently make it NaN)."""
    raw = df[col]
    if pd.api.types.is_bool_dtype(raw):
        raise InputError(f"column {col!r} must hold numbers, not true/false", path)
    if pd.api.types.is_numeric_dtype(raw):
        return raw.astype("float64")
    num = pd.to_numeric(raw, errors="coerce")
    blank = raw.isna() | raw.astype(str).str.strip().isin(["", "nan", "NaN"])
    bad = num.isna() & ~blank
    if bad.any():
        i, _ = _row(bad, df)
        raise InputError(f"{col} must be {what}, got {show(raw.iloc[i])}", path, f"row {i}")
    return num.astype("float64")


def integer_column(df: pd.DataFrame, col: str, path) -> pd.Series:
    """Column ``col`` as int64; an empty, non-numeric or fractional value is an error naming
    the file and the row (``astype("int64")`` would truncate 1.5 to 1 or fail on NaN)."""
    raw = df[col]
    if pd.api.types.is_bool_dtype(raw):
        raise InputError(f"column {col!r} must hold integers, not true/false", path)
    num = raw if pd.api.types.is_integer_dtype(raw) else pd.to_numeric(raw, errors="coerce")
    if pd.api.types.is_integer_dtype(num):  # every value an integer: exact, however large
        big = (num > np.iinfo(np.int64).max) if num.dtype.kind == "u" else np.zeros(len(num), bool)
        if big.any():
            i, _ = _row(big, df)
            raise InputError(f"{col} {show(raw.iloc[i])} is beyond a 64-bit integer", path, f"row {i}")
        return num.astype("int64")
    num = num.astype("float64")
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(num) | (num != np.round(num)) | (num.abs() > 2**53)
    if bad.any():
        i, _ = _row(bad, df)
        raise InputError(f"{col} must be an integer, got {show(raw.iloc[i])}", path, f"row {i}")
    return num.astype("int64")


def _success_column(df: pd.DataFrame, path) -> pd.Series:
    succ = df["success"]
    if succ.dtype == bool:
        return succ
    mapped = succ.astype(str).str.strip().str.lower().map(
        {"true": True, "false": False, "1": True, "0": False, "1.0": True, "0.0": False}
    )
    bad = mapped.isna()
    if bad.any():
        i, _ = _row(bad, df)
        raise InputError(f"column 'success' must be true/false, got {show(succ.iloc[i])}", path, f"row {i}")
    return mapped.astype(bool)


def _check_errors(df: pd.DataFrame, path, require_errors: bool) -> None:
    """Translation and rotation errors: never negative, a rotation error at most 180 degrees,
    and (``require_errors``) given for every successful localization."""
    for c in ["t_err_m", "r_err_deg"]:
        neg = df[c] < 0
        if neg.any():
            i, r = _row(neg, df)
            raise InputError(f"{c} is negative ({show(r[c])}) for timestamp {r['timestamp']}, camera "
                             f"{r['camera']}: an error is a distance or an angle", path, f"row {i}")
        if require_errors:
            nan = df[c].isna() & df["success"]
            if nan.any():
                i, r = _row(nan, df)
                raise InputError(
                    f"{c} is NaN for a successful localization (timestamp {r['timestamp']}, camera "
                    f"{r['camera']}): ground truth is required here", path, f"row {i}",
                )
    big = np.isfinite(df["r_err_deg"]) & (df["r_err_deg"] > 180.0 + 1e-6)
    if big.any():
        i, r = _row(big, df)
        raise InputError(f"r_err_deg is {show(r['r_err_deg'])} for timestamp {r['timestamp']}, camera "
                         f"{r['camera']}: a rotation error is at most 180 degrees", path, f"row {i}")


def _check_stats(df: pd.DataFrame, path) -> None:
    """Counts, the inlier ratio and the runtime: never negative, never infinite; the ratio <= 1."""
    for c in STAT_COLUMNS + ["runtime_s"]:
        v = df[c]
        bad = (v < 0) | np.isinf(v)
        if bad.any():
            i, r = _row(bad, df)
            raise InputError(f"{c} must be a finite number >= 0, got {show(r[c])}", path, f"row {i}")
    over = df["inlier_ratio"] > 1.0 + 1e-9
    if over.any():
        i, r = _row(over, df)
        raise InputError(f"inlier_ratio must be at most 1, got {show(r['inlier_ratio'])}", path, f"row {i}")


def validate_results(
    df: pd.DataFrame, path: str | Path = "<results>", require_errors: bool = True,
    cameras: list[str] | None = None,
) -> pd.DataFrame:
    """Check a results table against the schema; return it normalised (types, failure errors).

    Raises :class:`InputError` naming the file and the first offending row: a missing column,
    a timestamp that is not an integer, an empty camera, a success that is not true/false, a
    duplicate row, an unknown camera, a value that is not a number, a negative error or
    statistic, a rotation error over 180 degrees, a NaN error of a success (``require_errors``).
    A failure's errors are infinite whatever the file says; an infinite error is a failure by
    the schema (never recalled).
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
    empty = df["camera"].isna() | (df["camera"].astype(str).str.strip() == "")
    if empty.any():
        i, _ = _row(empty, df)
        raise InputError("camera is empty", path, f"row {i}")
    df["camera"] = df["camera"].astype(str)
    df["timestamp"] = integer_column(df, "timestamp", path)
    df["success"] = _success_column(df, path)
    dup = df.duplicated(["traverse", "timestamp", "camera"], keep="first")
    if dup.any():
        i, r = _row(dup, df)
        raise InputError(
            f"duplicate row for timestamp {r['timestamp']} camera {r['camera']}", path, f"row {i}"
        )
    if cameras is not None:
        known = set(cameras) | {GPNP}
        unknown = sorted(c for c in set(df["camera"]) - known if not is_multi_camera(c))
        if unknown:
            i, _ = _row(df["camera"].isin(unknown), df)
            raise InputError(f"unknown cameras {unknown}; expected {sorted(known)}", path, f"row {i}")
    for c in ["t_err_m", "r_err_deg", *STAT_COLUMNS, *POSE_COLUMNS, "runtime_s"]:
        df[c] = numeric_column(df, c, path)
    _check_errors(df, path, require_errors)
    _check_stats(df, path)
    for c in ["t_err_m", "r_err_deg"]:
        # A failure's error is infinite whatever the file says.
        df.loc[~df["success"], c] = np.inf
    return df.reset_index(drop=True)


def read_results(path: str | Path, require_errors: bool = True, cameras: list[str] | None = None) -> pd.DataFrame:
    """Read and validate a results table (parquet or CSV); a table without rows is an error."""
    df = read_table(path)
    if len(df) == 0:
        raise InputError("the results table has no rows", path)
    return validate_results(df, path, require_errors=require_errors, cameras=cameras)
