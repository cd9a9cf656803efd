"""Learn the place -> camera table from a training traverse (the paper's Section III-B).

Per place and camera, the training translation errors are costed with the KDE expected cost;
the camera with the lowest cost is chosen. A camera with fewer than ``min_samples`` samples at
a place is not eligible there; a place with no eligible camera falls back to its slice's
static camera (the camera with the lowest expected cost over the whole training slice), and
the table records it. The selection (parquet + JSON) is all a vehicle needs at query time.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.frames import sorted_with_ground_truth
from ..data.results import GPNP
from ..errors import InputError
from ..utils.fileio import read_json, write_json, write_table
from ..utils.validate import positive
from .cost import CostConfig, expected_cost
from .places import (
    PlaceConfig,
    Places,
    Route,
    Segmentation,
    assign_places,
    make_places,
    make_segmentation,
)


@dataclass
class SelectionConfig:
    places: PlaceConfig = field(default_factory=PlaceConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    min_samples: int = 5

    def __post_init__(self) -> None:
        self.min_samples = positive(self.min_samples, "selection.min_samples", integer=True)


@dataclass
class Selection:
    """The learned selection: one row per place, plus slice-static and route-static cameras."""

    cameras: list[str]
    table: pd.DataFrame
    places: Places
    segmentation: Segmentation
    static_by_slice: dict[int, str]
    global_static: str | None
    config: SelectionConfig

    @property
    def chosen(self) -> np.ndarray:
        return self.table["chosen_camera"].to_numpy()

    def assign(self, prior_xyz: np.ndarray) -> np.ndarray:
        """Place index of each coarse position [N x 3]: the place whose centre is nearest along
        the route; -1 where the prior is missing or off the route (beyond ``max_offroute_m``)."""
        idx, _, _ = assign_places(self.places, prior_xyz, self.config.places.max_offroute_m)
        return idx

    def chosen_for(self, prior_xyz: np.ndarray) -> list[str | None]:
        """The camera to localize at each coarse position: its place's chosen camera, or the
        route-wide static camera (None when the selection has none) without a place."""
        idx = self.assign(prior_xyz)
        chosen = self.chosen
        return [str(chosen[i]) if i >= 0 else self.global_static for i in idx]

    def to_json_dict(self) -> dict:
        t = self.table
        # by column: an arm's name need not be an identifier (FL.kp1024, gpnp-FL-SL)
        cost = {c: t[f"cost_{c}"].to_numpy(float) for c in self.cameras}
        count = {c: t[f"n_samples_{c}"].to_numpy() for c in self.cameras}
        places = [
            {
                "place_id": int(r.place_id), "s_start_m": float(r.s_start_m), "s_end_m": float(r.s_end_m),
                "centre_xyz": [float(r.centre_x), float(r.centre_y), float(r.centre_z)],
                "slice_id": int(r.slice_id), "chosen_camera": str(r.chosen_camera),
                "fallback": bool(r.fallback),
                "cost": {c: _finite_or_none(cost[c][i]) for c in self.cameras},
                "n_samples": {c: int(count[c][i]) for c in self.cameras},
            }
            for i, r in enumerate(t[["place_id", "s_start_m", "s_end_m", "centre_x", "centre_y",
                                     "centre_z", "slice_id", "chosen_camera", "fallback"]]
                                  .itertuples(index=False))
        ]
        slices = self.segmentation.slices.assign(
            static_camera=[self.static_by_slice[int(i)] for i in self.segmentation.slices["slice_id"]]
        )
        return {
            "format": "placecam.selection/1",
            "cameras": self.cameras,
            "global_static_camera": self.global_static,
            "max_offroute_m": self.config.places.max_offroute_m,
            "config": asdict(self.config),
            "slices": slices.to_dict(orient="records"),
            "places": places,
            "route_xyz": np.round(self.places.route.xyz, 4).tolist(),
            "route_s": np.round(self.places.route.s, 4).tolist(),
        }

    def save(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write ``selection.parquet`` and ``selection.json`` into ``out_dir`` (atomically)."""
        out_dir = Path(out_dir)
        doc = self.to_json_dict()  # before either file: no parquet beside a stale JSON
        pq = write_table(self.table, out_dir / "selection.parquet")
        js = write_json(out_dir / "selection.json", doc)
        return pq, js


def _finite_or_none(v: float):
    return float(v) if np.isfinite(v) else None


def load_selection(path: str | Path) -> Selection:
    """Load a selection from its ``selection.json`` (or the folder holding it).

    A full placecam selection restores its route, places, slices and static cameras. A minimal
    one from elsewhere (``places`` with ``place_id``, ``centre_xyz`` and ``chosen_camera``) gets
    the route through its place centres, one slice, and no static camera unless it names a
    ``global_static_camera``. Every value is checked: a malformed one is an error naming the
    file and the entry (``places[i]``, ``slices[i]``, a key).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "selection.json"
    try:
        d = read_json(path, "selection file")
    except UnicodeDecodeError as exc:  # read_json names a JSON error, not a binary file
        raise InputError(f"not valid JSON: {exc}", path) from exc
    if not isinstance(d, dict):
        raise InputError(f"a selection is a JSON object, got {_json_kind(d)}", path)
    if not d.get("places"):
        raise InputError("the selection has no places", path)
    if not isinstance(d["places"], list):
        raise InputError(f"'places' must be a list, got {_json_kind(d['places'])}", path)
    full = "route_xyz" in d
    if full:
        for key in ("cameras", "route_s", "slices", "global_static_camera"):
            if key not in d:
                raise InputError(f"missing key {key!r}: not a placecam selection", path)
    cams = _selection_cameras(d, path, required=full)
    ids: dict[int, int] = {}
    for i, p in enumerate(d["places"]):
        _check_place(p, f"places[{i}]", cams, full, path)
        if p["place_id"] in ids:
            raise InputError(f"duplicate place_id {p['place_id']} (also places[{ids[p['place_id']]}])",
                             path, f"places[{i}]")
        ids[p["place_id"]] = i
    static = d.get("global_static_camera")
    known = cams if cams is not None else sorted({p["chosen_camera"] for p in d["places"]})
    if static is not None and static not in known:
        raise InputError(f"global_static_camera {static!r} is not one of the selection's cameras "
                         f"({_names(known)})", path)
    if full:
        return _full_selection(d, path)
    return _minimal_selection(d, path)


def _json_kind(v) -> str:
    """The JSON type of a parsed value and the value (shortened), for a message."""
    if v is None:
        return "null"
    for t, name in ((bool, "true/false"), (str, "a string"), (dict, "an object"),
                    (list, "a list"), ((int, float), "a number")):
        if isinstance(v, t):
            text = repr(v)
            return f"{name} {text if len(text) <= 60 else text[:57] + '...'}"
    return type(v).__name__


def _names(cams) -> str:
    return ", ".join(cams) if cams else "none given"


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v) -> bool:
    try:
        return _is_number(v) and math.isfinite(v)
    except OverflowError:  # an integer beyond any float
        return False


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _selection_cameras(d: dict, path: Path, required: bool) -> list[str] | None:
    """The selection's ``cameras``: a non-empty list of distinct names (None where a minimal
    selection leaves it out)."""
    cams = d.get("cameras")
    if cams is None and not required:
        return None
    if not isinstance(cams, list) or not cams or not all(isinstance(c, str) and c for c in cams):
        raise InputError(f"'cameras' must be a non-empty list of camera names, got "
                         f"{_json_kind(cams)}", path)
    if len(set(cams)) != len(cams):
        raise InputError(f"'cameras' names a camera twice: {cams}", path)
    return list(cams)


def _check_place(p, rec: str, cams: list[str] | None, full: bool, path: Path) -> None:
    """One entry of ``places``: its keys and the types of their values; in a full selection
    also its extent, slice, fallback flag and a cost and a sample count per camera."""
    if not isinstance(p, dict):
        raise InputError(f"a place is an object, got {_json_kind(p)}", path, rec)
    keys = ["place_id", "centre_xyz", "chosen_camera"]
    if full:
        keys += ["s_start_m", "s_end_m", "slice_id", "cost", "n_samples", "fallback"]
    for k in keys:
        if k not in p:
            raise InputError(f"place without {k!r}", path, rec)
    if not _is_int(p["place_id"]):
        raise InputError(f"place_id must be an integer, got {_json_kind(p['place_id'])}", path, rec)
    c = p["centre_xyz"]
    if not (isinstance(c, list) and len(c) == 3 and all(_finite(v) for v in c)):
        raise InputError(f"centre_xyz must be a list of 3 finite numbers, got {_json_kind(c)}",
                         path, rec)
    ch = p["chosen_camera"]
    if not isinstance(ch, str) or not ch or (cams is not None and ch not in cams):
        raise InputError(f"chosen_camera {ch!r} is not one of the selection's cameras "
                         f"({_names(cams)})", path, rec)
    if not full:
        return
    a, b = p["s_start_m"], p["s_end_m"]
    if not (_finite(a) and _finite(b) and a <= b):
        raise InputError(f"s_start_m, s_end_m must be finite numbers with s_start_m <= s_end_m, "
                         f"got {a!r}, {b!r}", path, rec)
    if not _is_int(p["slice_id"]):
        raise InputError(f"slice_id must be an integer, got {_json_kind(p['slice_id'])}", path, rec)
    if not isinstance(p["fallback"], bool):
        raise InputError(f"fallback must be true/false, got {_json_kind(p['fallback'])}", path, rec)
    for k, ok, want in (("cost", lambda v: v is None or _is_number(v), "a number or null"),
                        ("n_samples", lambda v: _is_int(v) and v >= 0, "an integer >= 0")):
        m = p[k]
        if not isinstance(m, dict):
            raise InputError(f"{k} must be an object with one value per camera, got "
                             f"{_json_kind(m)}", path, rec)
        if sorted(m) != sorted(cams):
            raise InputError(f"{k} names cameras {sorted(m)}, the selection's cameras are "
                             f"{sorted(cams)}", path, rec)
        bad = [c for c in cams if not ok(m[c])]
        if bad:
            raise InputError(f"{k} of camera {bad[0]!r} must be {want}, got "
                             f"{_json_kind(m[bad[0]])}", path, rec)


def _route(d: dict, path: Path) -> Route:
    """The route of a full selection: route_xyz [M x 3] and route_s [M], finite, s rising."""
    xyz, s = d["route_xyz"], d["route_s"]
    if not isinstance(xyz, list) or not xyz:
        raise InputError(f"route_xyz must be a non-empty list of [x, y, z], got {_json_kind(xyz)}",
                         path)
    for i, v in enumerate(xyz):
        if not (isinstance(v, list) and len(v) == 3 and all(_finite(x) for x in v)):
            raise InputError(f"must be [x, y, z] (3 finite numbers), got {_json_kind(v)}", path,
                             f"route_xyz[{i}]")
    if not (isinstance(s, list) and len(s) == len(xyz) and all(_finite(x) for x in s)):
        raise InputError(f"route_s must be a list of {len(xyz)} finite numbers (one per route_xyz "
                         f"point), got {_json_kind(s)}", path)
    rs = np.array(s, dtype=np.float64)
    if (np.diff(rs) < 0).any():
        i = int(np.flatnonzero(np.diff(rs) < 0)[0]) + 1
        raise InputError(f"route_s must not decrease: {s[i]!r} after {s[i - 1]!r}", path,
                         f"route_s[{i}]")
    return Route(np.array(xyz, dtype=np.float64), rs)


def _slices(d: dict, cams: list[str], path: Path) -> tuple[pd.DataFrame, dict[int, str]]:
    """The slices of a full selection and the static camera of each."""
    sl = d["slices"]
    if not isinstance(sl, list) or not sl:
        raise InputError(f"'slices' must be a non-empty list, got {_json_kind(sl)}", path)
    for i, r in enumerate(sl):
        rec = f"slices[{i}]"
        if not isinstance(r, dict):
            raise InputError(f"a slice is an object, got {_json_kind(r)}", path, rec)
        for k in ("slice_id", "log", "s_start_m", "s_end_m", "static_camera"):
            if k not in r:
                raise InputError(f"slice without {k!r}", path, rec)
        if not _is_int(r["slice_id"]) or r["slice_id"] != i:
            raise InputError(f"slice_id must be {i} (slices in order), got "
                             f"{_json_kind(r['slice_id'])}", path, rec)
        if not (_finite(r["s_start_m"]) and _finite(r["s_end_m"])
                and r["s_start_m"] < r["s_end_m"]):
            raise InputError(f"s_start_m, s_end_m must be finite numbers with s_start_m < "
                             f"s_end_m, got {r['s_start_m']!r}, {r['s_end_m']!r}", path, rec)
        if r["static_camera"] not in cams:
            raise InputError(f"static_camera {r['static_camera']!r} is not one of the "
                             f"selection's cameras ({_names(cams)})", path, rec)
    slices = pd.DataFrame(sl)
    if "env" not in slices.columns:
        slices["env"] = ""
    slices["log"] = slices["log"].astype(str)
    slices["env"] = slices["env"].fillna("").astype(str)
    static = {int(r["slice_id"]): r["static_camera"] for r in sl}
    return slices.drop(columns=["static_camera"]), static


def _selection_config(d: dict, path: Path) -> SelectionConfig:
    cfg = d.get("config", {})
    if not isinstance(cfg, dict) or not all(isinstance(cfg.get(k, {}), dict)
                                            for k in ("places", "cost")):
        raise InputError("'config' must be an object with objects 'places' and 'cost'", path)
    try:
        return SelectionConfig(
            places=PlaceConfig(**cfg.get("places", {})),
            cost=CostConfig(**cfg.get("cost", {})),
            min_samples=cfg.get("min_samples", 5),
        )
    except (TypeError, InputError) as exc:
        raise InputError(f"invalid config: {exc}", path, "config") from exc


def _full_selection(d: dict, path: Path) -> Selection:
    conf = _selection_config(d, path)
    route = _route(d, path)
    cams = list(d["cameras"])
    slices, static = _slices(d, cams, path)
    rows = []
    for i, p in enumerate(d["places"]):
        if p["slice_id"] not in static:
            raise InputError(f"slice_id {p['slice_id']} is not a slice of the selection (0.."
                             f"{len(static) - 1})", path, f"places[{i}]")
        row = {"place_id": p["place_id"], "s_start_m": p["s_start_m"], "s_end_m": p["s_end_m"],
               "centre_x": p["centre_xyz"][0], "centre_y": p["centre_xyz"][1],
               "centre_z": p["centre_xyz"][2], "slice_id": p["slice_id"]}
        for c in cams:
            row[f"n_samples_{c}"] = p["n_samples"][c]
        for c in cams:
            v = p["cost"][c]
            row[f"cost_{c}"] = np.nan if v is None else v
        row["chosen_camera"] = p["chosen_camera"]
        row["fallback"] = p["fallback"]
        rows.append(row)
    table = _places_in_route_order(pd.DataFrame(rows))
    off = d.get("max_offroute_m", conf.places.max_offroute_m)
    if not (_finite(off) and float(off) == conf.places.max_offroute_m):
        raise InputError(f"max_offroute_m is {_json_kind(off)} but config.places.max_offroute_m "
                         f"is {conf.places.max_offroute_m:g}: give one value", path)
    places = Places(route, table["s_start_m"].to_numpy(float), table["s_end_m"].to_numpy(float))
    return Selection(cams, table, places, Segmentation(slices), static, d["global_static_camera"],
                     conf)


def _places_in_route_order(table: pd.DataFrame) -> pd.DataFrame:
    """The places (their ids and bounds checked on reading) sorted along the route by centre:
    a frame's place is the nearest centre, found by their order."""
    centre = 0.5 * (table["s_start_m"].to_numpy(float) + table["s_end_m"].to_numpy(float))
    order = np.lexsort((table["place_id"].to_numpy(), centre))
    return table.iloc[order].reset_index(drop=True)


def _minimal_selection(d: dict, path: Path) -> Selection:
    pl = sorted(d["places"], key=lambda p: p["place_id"])
    centres = np.array([p["centre_xyz"] for p in pl], np.float64).reshape(-1, 3)
    route = Route(centres)
    chosen = [str(p["chosen_camera"]) for p in pl]
    cams = list(d.get("cameras") or sorted(set(chosen)))
    off = d.get("max_offroute_m", 30.0)
    if not (_finite(off) and off > 0):
        raise InputError(f"max_offroute_m must be a finite number > 0, got {_json_kind(off)}", path)
    conf = SelectionConfig(places=PlaceConfig(max_offroute_m=float(off)))
    table = pd.DataFrame({"place_id": [int(p["place_id"]) for p in pl],
                          "s_start_m": route.s, "s_end_m": route.s,
                          "centre_x": centres[:, 0], "centre_y": centres[:, 1],
                          "centre_z": centres[:, 2], "slice_id": 0})
    for c in cams:
        table[f"n_samples_{c}"] = 0
    for c in cams:
        table[f"cost_{c}"] = np.nan
    table["chosen_camera"] = chosen
    table["fallback"] = False
    places = Places(route, route.s.copy(), route.s.copy())
    seg = make_segmentation(route.length_m, None, max(route.length_m, 1.0))
    static = d.get("global_static_camera")
    return Selection(cams, table, places, seg, {0: static}, static, conf)  # static: None too


def result_matrices(
    results: pd.DataFrame, timestamps: np.ndarray, cameras: list[str], columns: list[str],
    source: str = "<results>",
) -> dict[str, np.ndarray]:
    """[F x C] matrices of result columns per frame and camera; NaN where there is no row.

    Failures carry inf errors (the results schema). A row whose timestamp is not a frame of
    the dataset is an error naming the file and the row, and so are two rows for one frame and
    camera (of two traverses or runs: one would silently win). The ``gpnp`` rows are left out
    unless ``cameras`` names ``gpnp`` (an arm, :mod:`placecam.selection.arms`).
    """
    single = (results["camera"] != GPNP).to_numpy() | (GPNP in cameras)
    r = results[single]
    known = pd.Index(timestamps)
    fi = known.get_indexer(r["timestamp"])
    if (fi < 0).any():
        i = int(np.flatnonzero(fi < 0)[0])
        raise InputError(
            f"timestamp {r['timestamp'].iloc[i]} is not a frame of the dataset", source, f"row {r.index[i]}"
        )
    ci = pd.Index(cameras).get_indexer(r["camera"])
    keep = ci >= 0
    _check_one_row_per_cell(r, fi, ci, keep, len(cameras), source)
    out = {}
    for col in columns:
        M = np.full((len(timestamps), len(cameras)), np.nan)
        M[fi[keep], ci[keep]] = r[col].to_numpy(float)[keep]
        out[col] = M
    return out


def _check_one_row_per_cell(r: pd.DataFrame, fi: np.ndarray, ci: np.ndarray, keep: np.ndarray,
                            n_cams: int, source: str) -> None:
    """An error naming the second row when two rows fill one (frame, camera) cell."""
    cell = fi[keep].astype(np.int64) * n_cams + ci[keep]
    _, first, counts = np.unique(cell, return_index=True, return_counts=True)
    if (counts > 1).any():
        c = cell[first[np.flatnonzero(counts > 1)[0]]]
        rows = np.flatnonzero(keep)[np.flatnonzero(cell == c)[:2]]
        a, b = r.iloc[rows[0]], r.iloc[rows[1]]
        trav = (f" (traverses {a['traverse']!r} and {b['traverse']!r})"
                if "traverse" in r.columns and a["traverse"] != b["traverse"] else "")
        raise InputError(f"a second row for timestamp {a['timestamp']} camera {a['camera']}"
                         f"{trav}: one results table holds one traverse's rows here (split it, "
                         "or fold the traverses into a store with `placecam update`)", source,
                         f"row {r.index[rows[1]]}")


def error_matrix(
    results: pd.DataFrame, timestamps: np.ndarray, cameras: list[str], source: str = "<results>",
    column: str = "t_err_m",
) -> np.ndarray:
    """[F x C] errors per frame and camera: inf for a failure, NaN where there is no row."""
    return result_matrices(results, timestamps, cameras, [column], source)[column]


def gather_windows(E: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Samples [W x C x S] of rows lo[w]..hi[w]-1 of E [F x C], NaN-padded to the longest window."""
    n = hi - lo
    S = int(n.max()) if len(n) else 0
    k = np.arange(S)
    idx = lo[:, None] + k[None, :]
    valid = k[None, :] < n[:, None]
    idx = np.where(valid, idx, 0)
    out = E[idx]  # W x S x C
    out[~valid] = np.nan
    return np.transpose(out, (0, 2, 1))


def _argmin_eligible(cost: np.ndarray, n: np.ndarray, min_samples: int) -> np.ndarray:
    """Index of the cheapest eligible camera per row; -1 where none is eligible."""
    c = np.where((n >= min_samples) & np.isfinite(cost), cost, np.inf)
    best = np.argmin(c, axis=1)
    best[~np.isfinite(c[np.arange(len(c)), best])] = -1
    return best


@dataclass
class TrainingLayout:
    """A training traverse cut as the selection cuts it: its cameras, the route through its
    ground truth with the places and slices on it, and its errors [F x C] per frame (in
    timestamp order, arc length ``s`` along the route)."""

    cameras: list[str]
    places: Places
    segmentation: Segmentation
    errors: np.ndarray
    s: np.ndarray
    timestamps: np.ndarray


def training_layout(
    train_results: pd.DataFrame, train_frames: pd.DataFrame, cameras: list[str] | None = None,
    conf: SelectionConfig | None = None, logs: pd.DataFrame | None = None,
    source: str = "<training>",
) -> TrainingLayout:
    """The route, places, slices and error matrix of a training traverse."""
    conf = conf or SelectionConfig()
    if cameras is None:  # the single cameras: not gpnp, its variants or camera subsets
        from ..data.results import is_multi_camera

        cameras = sorted(c for c in set(train_results["camera"]) if not is_multi_camera(c))
    if not cameras:
        raise InputError("the training results contain no single-camera rows", source)
    frames, gt = sorted_with_ground_truth(train_frames, source, "training")
    route = Route(gt)
    places = make_places(route, conf.places, source)
    ts = frames["timestamp"].to_numpy()
    E = error_matrix(train_results, ts, cameras, source)
    seg = make_segmentation(route.length_m, logs, conf.places.slice_m)
    return TrainingLayout(list(cameras), places, seg, E, route.s, ts)


def slice_members(seg: Segmentation, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For sorted arc lengths ``s``: index range [lo, hi) of each slice's frames."""
    st = seg.slices["s_start_m"].to_numpy()
    en = seg.slices["s_end_m"].to_numpy()
    return np.searchsorted(s, st - 1e-9, side="left"), np.searchsorted(s, en + 1e-9, side="right")


def choose_selection(
    cameras: list[str], places: Places, seg: Segmentation, conf: SelectionConfig,
    place_cost: np.ndarray, place_n: np.ndarray, slice_cost: np.ndarray, slice_n: np.ndarray,
    route_cost: np.ndarray, route_n: np.ndarray,
) -> Selection:
    """The selection from expected costs and sample counts per window and camera: places
    [P x C], slices [L x C] (their static cameras) and the whole route [C] (its static camera)."""
    place_slice = seg.slice_of(places.centre_s)
    place_slice = np.where(place_slice < 0, 0, place_slice)
    win_best = _argmin_eligible(slice_cost, slice_n, 1)
    win_best = np.where(win_best < 0, 0, win_best)
    g = _argmin_eligible(np.asarray(route_cost)[None], np.asarray(route_n)[None], 1)[0]
    global_static = cameras[max(int(g), 0)]
    static_by_slice = {int(i): cameras[int(b)] for i, b in zip(seg.slices["slice_id"], win_best)}

    best = _argmin_eligible(place_cost, place_n, conf.min_samples)
    fallback = best < 0
    chosen = np.array(
        [cameras[b] if b >= 0 else static_by_slice[int(sl)] for b, sl in zip(best, place_slice)],
        dtype=object,
    )
    centre = places.centre_xyz
    table = pd.DataFrame({
        "place_id": np.arange(places.n),
        "s_start_m": places.s_start, "s_end_m": places.s_end,
        "centre_x": centre[:, 0], "centre_y": centre[:, 1], "centre_z": centre[:, 2],
        "slice_id": place_slice,
    })
    for j, c in enumerate(cameras):
        table[f"n_samples_{c}"] = place_n[:, j]
    for j, c in enumerate(cameras):
        table[f"cost_{c}"] = place_cost[:, j]
    table["chosen_camera"] = chosen
    table["fallback"] = fallback
    return Selection(list(cameras), table, places, seg, static_by_slice, global_static, conf)


def build_selection(
    train_results: pd.DataFrame,
    train_frames: pd.DataFrame,
    cameras: list[str] | None = None,
    conf: SelectionConfig | None = None,
    logs: pd.DataFrame | None = None,
    source: str = "<training>",
) -> Selection:
    """Learn the per-place camera from training results and the training frames' poses."""
    conf = conf or SelectionConfig()
    lay = training_layout(train_results, train_frames, cameras, conf, logs, source)
    E = lay.errors
    lo, hi = lay.places.members(lay.s)
    samples = gather_windows(E, lo, hi)
    # Static cameras: lowest expected cost over each whole training slice, and the whole route.
    win = gather_windows(E, *slice_members(lay.segmentation, lay.s))
    whole = E.T[None]  # the whole route as one window [1 x C x F]
    return choose_selection(
        lay.cameras, lay.places, lay.segmentation, conf,
        expected_cost(samples, conf.cost), (~np.isnan(samples)).sum(axis=2),
        expected_cost(win, conf.cost), (~np.isnan(win)).sum(axis=2),
        expected_cost(whole, conf.cost)[0], (~np.isnan(whole)).sum(axis=2)[0],
    )


def learn_selection(
    results: str | Path, frames: str | Path, out_dir: str | Path, logs: str | Path | None = None,
    conf: SelectionConfig | None = None, cameras: list[str] | None = None,
    time_tolerance_us: int = 0,
) -> tuple[Selection, tuple[Path, Path]]:
    """The select stage: training results + training frames -> ``selection.{parquet,json}``
    (``time_tolerance_us``: a kapture folder's images grouped into frames as localized)."""
    from ..data.frames import read_frames
    from ..data.results import read_results
    from .places import read_logs

    res = read_results(results, require_errors=True, cameras=cameras)
    fr = read_frames(frames, time_tolerance_us)
    lg = read_logs(logs) if logs else None
    sel = build_selection(res, fr, cameras=cameras, conf=conf or SelectionConfig(), logs=lg,
                          source=str(results))
    return sel, sel.save(out_dir)
