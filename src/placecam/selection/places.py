"""Places, slices and logs along a route, and assignment of coarse positions to places.

A place is a window of the training traverse's route: ``length_m`` long (40 m), a new one
every ``stride_m`` (10 m), as in the paper (40 images at 1 m spacing, stride 10). The
frame-count mode reproduces "40 images, stride 10" exactly. Positions are projected onto the
route polyline; a query frame goes to the place whose centre is nearest along the route.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from ..errors import InputError
from ..utils.geometry import route_arclength
from ..utils.validate import one_of, positive

PLACE_MODES = ("distance", "frames")


@dataclass
class PlaceConfig:
    """How a route is cut into places (defaults are the paper's)."""

    length_m: float = 40.0
    stride_m: float = 10.0
    mode: str = "distance"  # "distance" or "frames"
    length_frames: int = 40
    stride_frames: int = 10
    max_offroute_m: float = 30.0
    slice_m: float = 1000.0
    # a jump of more than this between consecutive training frames splits the route (a drive
    # recorded in stretches): no place spans it
    max_gap_m: float = 50.0

    def __post_init__(self) -> None:
        w = "selection.places"
        one_of(self.mode, PLACE_MODES, f"{w}.mode")
        for k in ("length_m", "stride_m", "max_offroute_m", "slice_m", "max_gap_m"):
            positive(getattr(self, k), f"{w}.{k}")
        for k in ("length_frames", "stride_frames"):
            setattr(self, k, positive(getattr(self, k), f"{w}.{k}", integer=True))


@dataclass
class Route:
    """A polyline with arc length; the reference for places and slices."""

    xyz: np.ndarray
    s: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.xyz = np.asarray(self.xyz, dtype=np.float64).reshape(-1, 3)
        if self.s is None:
            self.s = route_arclength(self.xyz)
        self.s = np.asarray(self.s, dtype=np.float64)
        self._tree = cKDTree(self.xyz[:, :2]) if len(self.xyz) else None

    @property
    def length_m(self) -> float:
        return float(self.s[-1]) if len(self.s) else 0.0

    def point_at(self, s: np.ndarray) -> np.ndarray:
        """Positions [N x 3] at arc lengths s (linear interpolation)."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        return np.stack([np.interp(s, self.s, self.xyz[:, k]) for k in range(3)], axis=1)

    def project(self, points: np.ndarray, k: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and horizontal distance of the nearest route point for each point
        [N x 3] (or [N x 2]), measured in x, y: a GNSS fix's height is often in another datum
        than the trajectories' (ellipsoidal vs orthometric: tens of metres) and is the
        noisiest coordinate, so it places no frame. The arc length is the route's own (3D).

        Points with NaN in x or y get NaN for both. Uses the ``k`` nearest vertices and their
        adjacent segments, so it is O(N log M) for a route of M vertices.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, :2]
        n = len(pts)
        s_out = np.full(n, np.nan)
        d_out = np.full(n, np.nan)
        ok = np.isfinite(pts).all(axis=1)
        if not ok.any() or self._tree is None:
            return s_out, d_out
        xy = self.xyz[:, :2]
        if len(self.xyz) == 1:
            s_out[ok] = 0.0
            d_out[ok] = np.linalg.norm(pts[ok] - xy[0], axis=1)
            return s_out, d_out
        q = pts[ok]
        kk = min(k, len(self.xyz))
        _, idx = self._tree.query(q, k=kk)
        idx = np.asarray(idx).reshape(len(q), kk)
        # candidate segments: (i-1, i) and (i, i+1) for each nearest vertex i
        seg = np.concatenate([idx - 1, idx], axis=1)
        seg = np.clip(seg, 0, len(self.xyz) - 2)
        a = xy[seg]
        b = xy[seg + 1]
        ab = b - a
        L2 = np.einsum("nkj,nkj->nk", ab, ab)
        t = np.einsum("nkj,nkj->nk", q[:, None, :] - a, ab) / np.where(L2 > 0, L2, 1.0)
        t = np.clip(t, 0.0, 1.0)
        proj = a + t[..., None] * ab
        dist = np.linalg.norm(q[:, None, :] - proj, axis=2)
        best = np.argmin(dist, axis=1)
        rows = np.arange(len(q))
        sb = seg[rows, best]
        s_out[ok] = self.s[sb] + t[rows, best] * (self.s[sb + 1] - self.s[sb])
        d_out[ok] = dist[rows, best]
        return s_out, d_out


@dataclass
class Places:
    """Windows along a route: place i spans [s_start[i], s_end[i]]."""

    route: Route
    s_start: np.ndarray
    s_end: np.ndarray

    @property
    def n(self) -> int:
        return len(self.s_start)

    @property
    def centre_s(self) -> np.ndarray:
        return 0.5 * (self.s_start + self.s_end)

    @property
    def centre_xyz(self) -> np.ndarray:
        return self.route.point_at(self.centre_s)

    def members(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For sorted arc lengths ``s`` of frames: index range [lo, hi) of each place's frames."""
        lo = np.searchsorted(s, self.s_start - 1e-9, side="left")
        hi = np.searchsorted(s, self.s_end + 1e-9, side="right")
        return lo, hi


def make_places(route: Route, conf: PlaceConfig | None = None, source: str = "<route>") -> Places:
    """Cut a route into overlapping places (distance or frame-count mode)."""
    conf = conf or PlaceConfig()
    parts = _continuous_parts(route.s, conf.max_gap_m)
    if conf.mode == "frames":
        n = len(route.s)
        if n < conf.length_frames:
            raise InputError(
                f"the training traverse has {n} frames, shorter than one place "
                f"({conf.length_frames} frames)", source,
            )
        i0 = np.concatenate([np.arange(a, b - conf.length_frames + 1, conf.stride_frames)
                             for a, b in parts]).astype(np.int64)
        if not len(i0):
            raise InputError(f"no stretch of the training traverse has as many frames as one "
                             f"place ({conf.length_frames} frames)", source)
        return Places(route, route.s[i0], route.s[i0 + conf.length_frames - 1])
    if conf.mode != "distance":
        raise InputError(f"unknown place mode {conf.mode!r} (use 'distance' or 'frames')", source)
    if conf.length_m <= 0 or conf.stride_m <= 0:
        raise InputError("place length and stride must be positive", source)
    L = route.length_m
    if L + 1e-6 < conf.length_m:
        raise InputError(
            f"the training traverse is {L:.1f} m long, shorter than one place ({conf.length_m:g} m)",
            source,
        )
    starts = np.concatenate([route.s[a] + np.arange(
        0.0, route.s[b - 1] - route.s[a] - conf.length_m + 1e-6, conf.stride_m)
        for a, b in parts])  # one part (route.s[0] = 0, route.s[-1] = L): as before
    if not len(starts):
        raise InputError(f"no stretch of the training traverse is as long as one place "
                         f"({conf.length_m:g} m)", source)
    return Places(route, starts, starts + conf.length_m)


def _continuous_parts(s: np.ndarray, max_gap_m: float) -> list[tuple[int, int]]:
    """(first, end) frame indices of the parts of a route between jumps over ``max_gap_m``."""
    cut = np.flatnonzero(np.diff(np.asarray(s, float)) > max_gap_m) + 1
    edges = [0, *cut.tolist(), len(s)]
    return list(zip(edges[:-1], edges[1:], strict=True))


def assign_places(
    places: Places, prior_xyz: np.ndarray, max_offroute_m: float = 30.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Place index of each coarse position: the place whose centre is nearest along the route.

    Returns (place_idx, s, offroute_distance). ``place_idx`` is -1 where the prior is missing
    (NaN) or farther than ``max_offroute_m`` from the route (off-route: never silently assigned).
    """
    s, d = places.route.project(prior_xyz)
    idx = np.full(len(s), -1, dtype=np.int64)
    ok = np.isfinite(s) & (d <= max_offroute_m)
    if ok.any() and places.n:
        c = places.centre_s
        j = np.clip(np.searchsorted(c, s[ok]), 1, max(places.n - 1, 1))
        if places.n == 1:
            idx[ok] = 0
        else:
            left = c[j - 1]
            right = c[j]
            idx[ok] = np.where(np.abs(s[ok] - left) <= np.abs(right - s[ok]), j - 1, j)
    return idx, s, d


@dataclass
class Segmentation:
    """Logs (named groups of slices) and slices along the route, in route arc length."""

    slices: pd.DataFrame  # slice_id, log, env, s_start_m, s_end_m

    def slice_of(self, s: np.ndarray) -> np.ndarray:
        """Slice index of each arc length (-1 outside every slice or NaN)."""
        s = np.asarray(s, dtype=np.float64)
        st = self.slices["s_start_m"].to_numpy()
        en = self.slices["s_end_m"].to_numpy()
        j = np.searchsorted(st, s, side="right") - 1
        out = np.full(len(s), -1, dtype=np.int64)
        ok = np.isfinite(s) & (j >= 0)
        jj = np.clip(j, 0, len(st) - 1)
        ok &= s <= en[jj] + 1e-6
        out[ok] = jj[ok]
        return out


def make_segmentation(
    route_length_m: float, logs: pd.DataFrame | None = None, slice_m: float = 1000.0
) -> Segmentation:
    """Cut each log into slices of about ``slice_m`` (equal parts, at least one per log).

    ``logs`` has columns log, env (optional), s_start_m, s_end_m; without it the whole route is
    one log named "route".
    """
    if logs is None or len(logs) == 0:
        logs = pd.DataFrame({"log": ["route"], "env": [""], "s_start_m": [0.0],
                             "s_end_m": [route_length_m]})
    rows = []
    for _, lg in logs.sort_values("s_start_m").iterrows():
        a, b = float(lg["s_start_m"]), float(lg["s_end_m"])
        n = max(1, int(round((b - a) / slice_m)))
        edges = np.linspace(a, b, n + 1)
        for k in range(n):
            rows.append({"log": str(lg["log"]), "env": str(lg.get("env", "") or ""),
                         "s_start_m": edges[k], "s_end_m": edges[k + 1]})
    df = pd.DataFrame(rows)
    df.insert(0, "slice_id", np.arange(len(df)))
    return Segmentation(df)


def read_logs(path) -> pd.DataFrame:
    """Read a logs.csv (log, env, s_start_m, s_end_m) with validation.

    Each row is one log (or one slice of a log) along the training route: a name, finite
    bounds with 0 <= s_start_m < s_end_m, and rows in route order that do not overlap (a row
    may start where the previous ends). Whether the logs fit within the route is checked where
    the route is known (evaluation).
    """
    from ..data.results import numeric_column, show
    from ..utils.fileio import read_table

    df = read_table(path)
    need = ["log", "s_start_m", "s_end_m"]
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise InputError(f"missing columns {missing} (need log, env, s_start_m, s_end_m)", path)
    if len(df) == 0:
        raise InputError("the logs table has no rows", path)
    df = df.reset_index(drop=True)
    if "env" not in df.columns:
        df["env"] = ""
    empty = df["log"].isna() | (df["log"].astype(str).str.strip() == "")
    if empty.any():
        raise InputError("the log name is empty", path, f"row {int(np.flatnonzero(empty)[0])}")
    for c in ("s_start_m", "s_end_m"):
        df[c] = numeric_column(df, c, path)
        bad = ~np.isfinite(df[c].to_numpy())
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{c} must be a finite number, got {show(df[c].iloc[i])}", path, f"row {i}")
    st, en = df["s_start_m"].to_numpy(), df["s_end_m"].to_numpy()
    neg = st < 0
    if neg.any():
        i = int(np.flatnonzero(neg)[0])
        raise InputError(f"s_start_m is negative ({show(st[i])}): distances along the route start "
                         "at 0", path, f"row {i}")
    bad = ~(en > st)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError("s_end_m must be greater than s_start_m", path, f"row {i}")
    for i in range(1, len(df)):
        if st[i] < st[i - 1]:
            raise InputError(f"rows are not in route order: s_start_m {show(st[i])} is before row "
                             f"{i - 1}'s ({show(st[i - 1])})", path, f"row {i}")
        if st[i] < en[i - 1] - 1e-6:
            raise InputError(f"overlaps row {i - 1}: s_start_m {show(st[i])} is before its s_end_m "
                             f"({show(en[i - 1])})", path, f"row {i}")
    df["log"] = df["log"].astype(str)
    df["env"] = df["env"].astype(object).fillna("").astype(str)
    return df
