"""Learn the place -> camera table from a training traverse (the paper's Section III-B).

Per place and camera, the training translation errors are costed with the KDE expected cost;
the camera with the lowest cost is chosen. A camera with fewer than ``min_samples`` samples at
a place is not eligible there; a place with no eligible camera falls back to its slice's
static camera (the camera with the lowest expected cost over the whole training slice), and
the table records it. The selection (parquet + JSON) is all a vehicle needs at query time.
"""

from __future__ import annotations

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
        places = [
            {
                "place_id": int(r.place_id), "s_start_m": float(r.s_start_m), "s_end_m": float(r.s_end_m),
                "centre_xyz": [float(r.centre_x), float(r.centre_y), float(r.centre_z)],
                "slice_id": int(r.slice_id), "chosen_camera": str(r.chosen_camera),
                "fallback": bool(r.fallback),
                "cost": {c: _finite_or_none(getattr(r, f"cost_{c}")) for c in self.cameras},
                "n_samples": {c: int(getattr(r, f"n_samples_{c}")) for c in self.cameras},
            }
            for r in t.itertuples(index=False)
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
        pq = write_table(self.table, out_dir / "selection.parquet")
        js = write_json(out_dir / "selection.json", self.to_json_dict())
        return pq, js


def _finite_or_none(v: float):
    return float(v) if np.isfinite(v) else None


def load_selection(path: str | Path) -> Selection:
    """Load a selection from its ``selection.json`` (or the folder holding it).

    A full placecam selection restores its route, places, slices and static cameras. A minimal
    one from elsewhere (``places`` with ``place_id``, ``centre_xyz`` and ``chosen_camera``) gets
    the route through its place centres, one slice, and no static camera unless it names a
    ``global_static_camera``.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "selection.json"
    d = read_json(path, "selection file")
    if not isinstance(d, dict) or not d.get("places"):
        raise InputError("the selection has no places", path)
    for i, p in enumerate(d["places"]):
        for k in ("place_id", "centre_xyz", "chosen_camera"):
            if k not in p:
                raise InputError(f"place without {k!r}", path, f"places[{i}]")
    if "route_xyz" in d:
        return _full_selection(d, path)
    return _minimal_selection(d, path)


def _full_selection(d: dict, path: Path) -> Selection:
    for key in ("cameras", "route_s", "slices", "global_static_camera"):
        if key not in d:
            raise InputError(f"missing key {key!r}: not a placecam selection", path)
    cfg = d.get("config", {})
    conf = SelectionConfig(
        places=PlaceConfig(**cfg.get("places", {})),
        cost=CostConfig(**cfg.get("cost", {})),
        min_samples=cfg.get("min_samples", 5),
    )
    route = Route(np.array(d["route_xyz"]), np.array(d["route_s"]))
    cams = list(d["cameras"])
    rows = []
    for p in d["places"]:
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
    table = pd.DataFrame(rows)
    places = Places(route, table["s_start_m"].to_numpy(float), table["s_end_m"].to_numpy(float))
    slices = pd.DataFrame(d["slices"])
    seg = Segmentation(slices.drop(columns=["static_camera"]))
    static = {int(r["slice_id"]): r["static_camera"] for r in d["slices"]}
    return Selection(cams, table, places, seg, static, d["global_static_camera"], conf)


def _minimal_selection(d: dict, path: Path) -> Selection:
    pl = sorted(d["places"], key=lambda p: p["place_id"])
    centres = np.array([p["centre_xyz"] for p in pl], np.float64).reshape(-1, 3)
    route = Route(centres)
    chosen = [str(p["chosen_camera"]) for p in pl]
    cams = list(d.get("cameras") or sorted(set(chosen)))
    conf = SelectionConfig(places=PlaceConfig(max_offroute_m=float(d.get("max_offroute_m", 30.0))))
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
    return Selection(cams, table, places, seg, {0: static} if static else {}, static, conf)


def result_matrices(
    results: pd.DataFrame, timestamps: np.ndarray, cameras: list[str], columns: list[str],
    source: str = "<results>",
) -> dict[str, np.ndarray]:
    """[F x C] matrices of result columns per frame and camera; NaN where there is no row.

    Failures carry inf errors (the results schema). A row whose timestamp is not a frame of
    the dataset is an error naming the file and the row.
    """
    single = (results["camera"] != GPNP).to_numpy()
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
    out = {}
    for col in columns:
        M = np.full((len(timestamps), len(cameras)), np.nan)
        M[fi[keep], ci[keep]] = r[col].to_numpy(float)[keep]
        out[col] = M
    return out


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
    if cameras is None:
        cameras = sorted(set(train_results["camera"]) - {GPNP})
    if not cameras:
        raise InputError("the training results contain no single-camera rows", source)
    frames, gt = sorted_with_ground_truth(train_frames, source, "training")
    route = Route(gt)
    places = make_places(route, conf.places, source)
    ts = frames["timestamp"].to_numpy()
    E = error_matrix(train_results, ts, cameras, source)
    s = route.s
    lo, hi = places.members(s)
    samples = gather_windows(E, lo, hi)
    n = (~np.isnan(samples)).sum(axis=2)
    cost = expected_cost(samples, conf.cost)

    seg = make_segmentation(route.length_m, logs, conf.places.slice_m)
    place_slice = seg.slice_of(places.centre_s)
    place_slice = np.where(place_slice < 0, 0, place_slice)
    # Static cameras: lowest expected cost over each whole training slice, and the whole route.
    st = seg.slices["s_start_m"].to_numpy()
    en = seg.slices["s_end_m"].to_numpy()
    slo = np.searchsorted(s, st - 1e-9, side="left")
    shi = np.searchsorted(s, en + 1e-9, side="right")
    win = gather_windows(E, slo, shi)
    win_best = _argmin_eligible(expected_cost(win, conf.cost), (~np.isnan(win)).sum(axis=2), 1)
    win_best = np.where(win_best < 0, 0, win_best)
    whole = E.T[None]  # the whole route as one window [1 x C x F]
    g = _argmin_eligible(expected_cost(whole, conf.cost), (~np.isnan(whole)).sum(axis=2), 1)[0]
    global_static = cameras[max(int(g), 0)]
    static_by_slice = {int(i): cameras[int(b)] for i, b in zip(seg.slices["slice_id"], win_best)}

    best = _argmin_eligible(cost, n, conf.min_samples)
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
        table[f"n_samples_{c}"] = n[:, j]
    for j, c in enumerate(cameras):
        table[f"cost_{c}"] = cost[:, j]
    table["chosen_camera"] = chosen
    table["fallback"] = fallback
    return Selection(list(cameras), table, places, seg, static_by_slice, global_static, conf)


def learn_selection(
    results: str | Path, frames: str | Path, out_dir: str | Path, logs: str | Path | None = None,
    conf: SelectionConfig | None = None, cameras: list[str] | None = None,
) -> tuple[Selection, tuple[Path, Path]]:
    """The select stage: training results + training frames -> ``selection.{parquet,json}``."""
    from ..data.frames import read_frames
    from ..data.results import read_results
    from .places import read_logs

    res = read_results(results, require_errors=True, cameras=cameras)
    fr = read_frames(frames)
    lg = read_logs(logs) if logs else None
    sel = build_selection(res, fr, cameras=cameras, conf=conf or SelectionConfig(), logs=lg,
                          source=str(results))
    return sel, sel.save(out_dir)
