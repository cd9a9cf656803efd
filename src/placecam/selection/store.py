"""The per-place statistics store: fleet learning over many traverses of one route.

A store is a folder of partitioned parquet (a pyarrow dataset, hive partitions
``route=<R>/traverse=<T>``): one row per window, arm (camera) and traverse, with the
translation-error samples of that window (a list column, in frame order), their capture times
(microseconds) and the traverse id. Windows are the selection's: places (``kind`` 0), slices
(1, for the slice-static cameras) and the whole route (2, for the route-static camera).

The route, its places and slices are fixed by the first traverse folded into a route (cut as
:func:`placecam.selection.table.build_selection` cuts them); a later traverse's frames are
projected onto that route and join the windows their arc length falls in (frames farther than
``max_offroute_m`` are left out). ``route=<R>/store.json`` is the manifest: the route, the
place configuration, the slices, the arms and each traverse's id, content key and time span.
A traverse is in the store once the manifest names it; folding the same traverse (id and
content) again changes nothing.

:func:`select_from_store` costs blocks of places at a time, each read from every traverse
partition with a filter, so memory is bounded by the samples of one block of places (the
whole-route window, for the route-static camera, is the one window read in full). Recency
weighting gives each sample the weight ``0.5 ** (age / half_life)``: age in days from its
capture time to the store's newest capture, or in traverses (0 for the newest traverse, by
time, not by the order of folding). No half-life is the paper's unweighted KDE, and then the
selection of a one-traverse store is bit-identical to ``learn_selection`` on that traverse.
A half-life in days needs capture times in microseconds: a store whose capture times span
less than one second, oldest to newest (:data:`MIN_DAY_WEIGHTED_SPAN_US`: frame indices, not
microseconds), is refused with it; a half-life in traverses needs no times.
"""

from __future__ import annotations

import fcntl
import hashlib
import re
import shutil
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from ..data.frames import read_frames, sorted_with_ground_truth
from ..data.results import is_multi_camera, read_results
from ..errors import InputError
from ..utils.fileio import read_json, write_json
from .cost import expected_cost
from .places import (
    PlaceConfig,
    Places,
    Route,
    Segmentation,
    make_places,
    make_segmentation,
    read_logs,
)
from .table import (
    Selection,
    SelectionConfig,
    choose_selection,
    gather_windows,
    result_matrices,
    slice_members,
    training_layout,
)

FORMAT = "placecam.store/1"
MANIFEST = "store.json"
PLACE, SLICE, ROUTE = 0, 1, 2
US_PER_DAY = 86_400e6
# A half-life in days reads capture times as microseconds: a store whose times span less than
# this, oldest to newest (frame indices, a frame per "microsecond"), has none to weight by.
MIN_DAY_WEIGHTED_SPAN_US = 1_000_000
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
SCHEMA = pa.schema([
    ("kind", pa.int8()), ("window", pa.int32()), ("arm", pa.string()),
    ("t_err_m", pa.list_(pa.float64())), ("capture_us", pa.list_(pa.int64())),
    ("traverse_id", pa.string()),
])


@dataclass
class UpdateReport:
    """What folding one traverse in did: ``status`` "added" or "unchanged" (already there)."""

    store: Path
    route: str
    traverse_id: str
    status: str
    content: str
    n_frames: int
    n_frames_on_route: int
    n_rows: int
    new_arms: list[str]
    older_than_newest: bool
    created: bool


def _check_name(v: str, what: str) -> str:
    if not isinstance(v, str) or not _NAME.match(v):
        raise InputError(f"{what} {v!r} must be 1-128 letters, digits, '.', '_' or '-' "
                         "(it names a partition folder)", what)
    return v


def _inputs(results, frames, time_tolerance_us: int) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    """The results and frames tables (read from files, or given), checked."""
    src = str(results) if not isinstance(results, pd.DataFrame) else "<results>"
    res = results if isinstance(results, pd.DataFrame) else read_results(results, True)
    if isinstance(frames, pd.DataFrame) and time_tolerance_us:
        raise InputError(f"is {time_tolerance_us}, but the frames are a table, whose rows are "
                         "frames already: only a kapture folder's images are grouped by time",
                         "time_tolerance_us")
    fr = frames if isinstance(frames, pd.DataFrame) else read_frames(frames, time_tolerance_us)
    check_tables(res, fr, src, str(frames) if not isinstance(frames, pd.DataFrame) else "<frames>")
    return res, fr, src


def check_tables(res: pd.DataFrame, fr: pd.DataFrame, src: str = "<results>",
                 frames_src: str = "<frames>") -> None:
    """One frame per timestamp and one result per timestamp and arm (camera, ``gpnp`` and any
    other arm): a duplicate is an error naming its table and row."""
    dup = fr.duplicated("timestamp").to_numpy()
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise InputError(f"duplicate timestamp {fr['timestamp'].iloc[i]} in the frames",
                         frames_src, f"row {i}")
    dup = res.duplicated(["timestamp", "camera"]).to_numpy()
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        r = res.iloc[i]
        raise InputError(f"duplicate timestamp {r['timestamp']} for camera {r['camera']!r}: one "
                         "result per frame and camera", src, f"row {res.index[i]}")


def arm_matrices(results: pd.DataFrame, timestamps: np.ndarray, arms: list[str],
                 columns: list[str], source: str = "<results>") -> dict[str, np.ndarray]:
    """[F x A] matrices of result columns per frame and arm, every ``camera`` value an arm
    (``gpnp`` and the multi-camera arms included); NaN where there is no row. A row whose
    timestamp is not a frame is an error naming the row."""
    fi = pd.Index(timestamps).get_indexer(results["timestamp"])
    if (fi < 0).any():
        i = int(np.flatnonzero(fi < 0)[0])
        raise InputError(f"timestamp {results['timestamp'].iloc[i]} is not a frame of the "
                         "traverse", source, f"row {results.index[i]}")
    ai = pd.Index(arms).get_indexer(results["camera"].astype(str))
    keep = ai >= 0
    out = {}
    for col in columns:
        M = np.full((len(timestamps), len(arms)), np.nan)
        M[fi[keep], ai[keep]] = results[col].to_numpy(np.float64)[keep]
        out[col] = M
    return out


def content_key(results: pd.DataFrame, frames: pd.DataFrame) -> str:
    """A digest of what the store keeps of a traverse: each single-camera row's timestamp,
    camera and translation error, and each frame's timestamp and ground-truth position."""
    single = ~results["camera"].astype(str).map(is_multi_camera).to_numpy(bool)
    r = results[single].sort_values(["timestamp", "camera"], kind="stable")
    f = frames.sort_values("timestamp", kind="stable")
    h = hashlib.sha256()
    h.update(r["timestamp"].to_numpy(np.int64).tobytes())
    h.update("\0".join(r["camera"].astype(str)).encode())
    h.update(r["t_err_m"].to_numpy(np.float64).tobytes())
    h.update(f["timestamp"].to_numpy(np.int64).tobytes())
    h.update(np.ascontiguousarray(f[["x", "y", "z"]].to_numpy(np.float64)).tobytes())
    return h.hexdigest()[:16]


def _rows(E: np.ndarray, ts: np.ndarray, kind: int, lo: np.ndarray, hi: np.ndarray,
          arms: list[str], tid: str) -> pa.Table:
    """One row per window and arm with samples: the non-NaN errors of frames lo..hi-1."""
    win = gather_windows(E, lo, hi)  # W x C x S
    T = gather_windows(np.broadcast_to(ts[:, None].astype(np.float64), E.shape), lo, hi)
    valid = ~np.isnan(win)
    n = valid.sum(axis=2).ravel()
    keep = n > 0
    offsets = np.concatenate([[0], np.cumsum(n[keep])]).astype(np.int32)
    w_idx, c_idx = np.divmod(np.flatnonzero(keep), len(arms))
    vals = pa.array(win[valid], pa.float64())
    caps = pa.array(T[valid].astype(np.int64), pa.int64())
    m = int(keep.sum())
    return pa.table({
        "kind": pa.array(np.full(m, kind, np.int8)), "window": pa.array(w_idx.astype(np.int32)),
        "arm": pa.array(np.asarray(arms, dtype=object)[c_idx], pa.string()),
        "t_err_m": pa.ListArray.from_arrays(pa.array(offsets), vals),
        "capture_us": pa.ListArray.from_arrays(pa.array(offsets), caps),
        "traverse_id": pa.array(np.full(m, tid, dtype=object), pa.string()),
    }, schema=SCHEMA)


def _manifest_path(store: Path, route: str) -> Path:
    return store / f"route={route}" / MANIFEST


def _new_manifest(route: str, lay, conf: SelectionConfig) -> dict:
    r = lay.places.route
    return {"format": FORMAT, "route": route, "places": asdict(conf.places),
            "route_xyz": r.xyz.tolist(), "route_s": r.s.tolist(),
            "slices": lay.segmentation.slices.to_dict(orient="records"),
            "arms": [], "traverses": {}}


def _check_places(man: dict, conf: SelectionConfig | None, path: Path) -> PlaceConfig:
    """The store's place configuration; one given that is neither it nor the default is an
    error (the places of a store are fixed by its first traverse)."""
    have = PlaceConfig(**man["places"])
    if conf is not None and conf.places != have and conf.places != PlaceConfig():
        diff = [k for k in asdict(have) if getattr(have, k) != getattr(conf.places, k)]
        have_s = ", ".join(f"{k} {getattr(have, k)!r}" for k in diff)
        given_s = ", ".join(f"{k} {getattr(conf.places, k)!r}" for k in diff)
        raise InputError(f"the store's places were cut with another configuration ({have_s}; "
                         f"given {given_s}): a store keeps the places of its first traverse", path)
    return have


def _store_route(man: dict) -> tuple[Route, Places, Segmentation, PlaceConfig]:
    pconf = PlaceConfig(**man["places"])
    route = Route(np.array(man["route_xyz"], np.float64), np.array(man["route_s"], np.float64))
    return route, make_places(route, pconf), Segmentation(pd.DataFrame(man["slices"])), pconf


def project_traverse(route: Route, pconf: PlaceConfig, fr: pd.DataFrame,
                     src: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A later traverse on a fixed route: the frames in timestamp order, and the indices of
    its on-route frames (within ``max_offroute_m``) sorted by arc length, with their arc
    lengths, and how many are on the route."""
    frames, gt = sorted_with_ground_truth(fr, src, "training")
    s, d = route.project(gt)
    on = np.flatnonzero(d <= pconf.max_offroute_m)
    order = on[np.argsort(s[on], kind="stable")]
    return frames["timestamp"].to_numpy(), order, s[order], len(on)


def _later_traverse(res, fr, man, arms, src) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A traverse folded into an existing route: errors [F x C], capture times and arc
    lengths of its frames on the store's route, sorted by arc length (off-route frames out)."""
    route, _, _, pconf = _store_route(man)
    ts, order, s, n_on = project_traverse(route, pconf, fr, src)
    E = result_matrices(res, ts, arms, ["t_err_m"], src)["t_err_m"]
    return E[order], ts[order], s, n_on


def window_bounds(places: Places, seg: Segmentation,
                  s: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The frames [lo, hi) of each window of every kind (PLACE, SLICE, ROUTE) for frames at
    sorted arc lengths ``s``."""
    return {PLACE: places.members(s), SLICE: slice_members(seg, s),
            ROUTE: (np.array([0]), np.array([len(s)]))}


def update_store(
    store: str | Path, results, frames, *, traverse_id: str | None = None, route: str = "route",
    selection_conf: SelectionConfig | None = None, logs: str | Path | None = None,
    time_tolerance_us: int = 0,
) -> UpdateReport:
    """Fold one traverse (results + frames: files or tables) into the store.

    The first traverse of a ``route`` fixes its route, places (``selection_conf.places``) and
    slices (``logs``); later ones are projected onto it. A traverse whose id and content are
    already there is left as it is ("unchanged"); the same id with other content, or the same
    content under another id, is an error. Arms the store does not know yet are added (older
    traverses have no samples of them). ``traverse_id`` defaults to the results' ``traverse``.
    """
    store = Path(store)
    _check_name(route, "route")
    res, fr, src = _inputs(results, frames, time_tolerance_us)
    if traverse_id is None:
        names = sorted(set(res["traverse"].astype(str))) if "traverse" in res else []
        if len(names) != 1:
            raise InputError(f"the results name {len(names)} traverses ({', '.join(names[:5])}): "
                             "give the traverse id", src)
        traverse_id = names[0]
    tid = _check_name(traverse_id, "traverse id")
    key = content_key(res, fr)
    arms_here = sorted(c for c in set(res["camera"].astype(str)) if not is_multi_camera(c))
    if not arms_here:
        raise InputError("the results contain no single-camera rows", src)
    with route_lock(store, route):
        mpath = _manifest_path(store, route)
        man = load_manifest(mpath, route) if mpath.exists() else None
        if man is not None:
            old = man["traverses"].get(tid)
            if (old is not None and old["content"] == key
                    and _partition_problem(store, route, tid) is None):
                return UpdateReport(store, route, tid, "unchanged", key, len(fr),
                                    old["n_frames_on_route"], old["n_rows"], [], False, False)
            if old is not None and old["content"] != key:
                raise InputError(f"traverse {tid!r} is already in the store with other content "
                                 f"({old['content']}, given {key}): another drive needs its own "
                                 "--traverse-id; this drive localized again cannot be folded a "
                                 "second time (its samples would count twice): fold it into a "
                                 "new --store or --route", src)
            same = [t for t, v in man["traverses"].items() if v["content"] == key and t != tid]
            if same:
                raise InputError(f"this traverse is already in the store as {same[0]!r}", src)
        return _fold(store, route, tid, key, res, fr, man, arms_here, selection_conf, logs, src)


@contextmanager
def route_lock(store: Path, route: str) -> Iterator[None]:
    """An exclusive lock on ``route=<R>/.lock`` (created), held while a traverse is folded in:
    concurrent updates of one route run one after another."""
    root = store / f"route={route}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        fh = open(root / ".lock", "a+b")
    except OSError as exc:
        raise InputError(f"cannot lock the store's route ({exc.strerror or exc})", root) from exc
    with fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _partition_file(store: Path, route: str, tid: str) -> Path:
    return store / f"route={route}" / f"traverse={tid}" / "part-0.parquet"


def _partition_problem(store: Path, route: str, tid: str) -> str | None:
    """Why the partition of traverse ``tid`` does not read (missing, or its parquet footer
    does not read); None when it does."""
    f = _partition_file(store, route, tid)
    if not f.is_file():
        return f"{f.relative_to(store / f'route={route}')} is missing"
    try:
        pq.read_metadata(f)
    except (pa.ArrowException, OSError) as exc:
        return _reason(exc)
    return None


def _damaged(tid: str, reason: str, root: Path) -> InputError:
    return InputError(f"damaged partition of traverse {tid!r} ({reason}): fold it again with "
                      "placecam update", root)


def check_partitions(store: Path, route: str, tids: Iterable[str]) -> None:
    """Every partition the manifest names is on disk and its parquet footer reads; else an
    error naming the traverse and the reason."""
    for t in tids:
        why = _partition_problem(store, route, t)
        if why is not None:
            raise _damaged(t, why, store / f"route={route}")


def _check_later_logs(man: dict, logs: str | Path, path: Path) -> None:
    """``--logs`` given for a later traverse: its slices must be the store's (fixed by the
    first traverse); other slices, or a file that does not read, are an error."""
    route, _, _, pconf = _store_route(man)
    got = make_segmentation(route.length_m, read_logs(logs), pconf.slice_m).slices
    have = pd.DataFrame(man["slices"])
    same = list(got.columns) == list(have.columns) and len(got) == len(have)
    if same:
        try:
            pd.testing.assert_frame_equal(got.reset_index(drop=True), have, check_dtype=False,
                                          check_exact=False, rtol=1e-9)
        except AssertionError:
            same = False
    if not same:
        raise InputError("these logs cut other slices than the store's (they are fixed by the "
                         f"route's first traverse, {path}): leave --logs out, or fold into "
                         "another --route", logs)


def _fold(store, route, tid, key, res, fr, man, arms_here, conf, logs, src) -> UpdateReport:
    created = man is None
    conf = conf or SelectionConfig()
    if created:
        lay = training_layout(res, fr, arms_here, conf, read_logs(logs) if logs else None, src)
        man = _new_manifest(route, lay, conf)
        E, ts, s, n_on = lay.errors, lay.timestamps, lay.s, len(lay.s)
        arms = arms_here
    else:
        _check_places(man, conf, _manifest_path(store, route))
        if logs is not None:
            _check_later_logs(man, logs, _manifest_path(store, route))
        arms = sorted(set(man["arms"]) | set(arms_here))
        E, ts, s, n_on = _later_traverse(res, fr, man, arms, src)
    _, places, seg, _ = _store_route(man)
    bounds = window_bounds(places, seg, s)
    lo, hi = bounds[PLACE]
    if n_on == 0 or not (hi > lo).any():
        raise InputError(f"no frame of the traverse is within max_offroute_m "
                         f"({man['places']['max_offroute_m']:g} m) of a place of the store's "
                         f"route {route!r}: results of another route? (give another --route)", src)
    table = pa.concat_tables([_rows(E, ts, k, *bounds[k], arms, tid) for k in (PLACE, SLICE, ROUTE)])
    part = store / f"route={route}" / f"traverse={tid}"
    tmp = part.with_name(part.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    pq.write_table(table.drop_columns(["traverse_id"]), tmp / "part-0.parquet",
                   row_group_size=1024)
    shutil.rmtree(part, ignore_errors=True)
    tmp.rename(part)
    newest = max((v["last_us"] for t, v in man["traverses"].items() if t != tid), default=None)
    new_arms = [a for a in arms if a not in man["arms"]]
    man["arms"] = arms
    man["traverses"][tid] = {"content": key, "first_us": int(ts.min()), "last_us": int(ts.max()),
                             "n_frames_on_route": int(n_on), "n_rows": table.num_rows}
    write_json(_manifest_path(store, route), man)
    return UpdateReport(store, route, tid, "added", key, len(fr), int(n_on), table.num_rows,
                        [] if created else new_arms,
                        newest is not None and int(ts.max()) < newest, created)


def store_routes(store: str | Path) -> list[str]:
    """The routes a store holds."""
    return sorted(p.parent.name.split("=", 1)[1] for p in Path(store).glob(f"route=*/{MANIFEST}"))


def traverse_ages(last_us: dict[str, int]) -> dict[str, int]:
    """Each traverse's age in traverses from its newest capture time: 0 for the newest by
    time (not by the order of folding), ties broken by id."""
    order = sorted(last_us, key=lambda t: (last_us[t], t), reverse=True)
    return {t: i for i, t in enumerate(order)}


@dataclass(frozen=True)
class Recency:
    """Recency weighting of the KDE's samples: a half-life in days or in traverses (at most
    one); neither is the paper's equal weights."""

    half_life_days: float | None = None
    half_life_traverses: float | None = None

    def __post_init__(self) -> None:
        if self.half_life_days is not None and self.half_life_traverses is not None:
            raise InputError("give a half-life in days or in traverses, not both", "half-life")
        for v, what in ((self.half_life_days, "half-life in days"),
                        (self.half_life_traverses, "half-life in traverses")):
            if v is not None and not (np.isfinite(v) and v > 0):
                raise InputError(f"the {what} must be a number > 0, got {v!r}", what)

    @property
    def extra(self) -> str | None:
        """What a sample's weight is a function of: "capture_us", "traverse" or None."""
        if self.half_life_days is not None:
            return "capture_us"
        return "traverse" if self.half_life_traverses is not None else None

    def weights(self, age_us: np.ndarray | None = None,
                age_traverses: np.ndarray | None = None) -> np.ndarray | None:
        """``0.5 ** (age / half_life)`` per sample: age in microseconds from its capture to the
        newest capture (days half-life), or in traverses; None without a half-life."""
        if self.half_life_days is not None:
            return 0.5 ** (np.asarray(age_us, np.float64) / US_PER_DAY / self.half_life_days)
        if self.half_life_traverses is not None:
            return 0.5 ** (np.asarray(age_traverses, np.float64) / self.half_life_traverses)
        return None


def check_day_weighting(first_us: dict[str, int], last_us: dict[str, int]) -> None:
    """A half-life in days weights by capture times in microseconds: refused (an error naming
    the half-life in days) when the traverses' times, ``first_us`` to ``last_us`` per
    traverse id, span less than :data:`MIN_DAY_WEIGHTED_SPAN_US` oldest to newest."""
    span = max(last_us.values()) - min(first_us.values())
    if span < MIN_DAY_WEIGHTED_SPAN_US:
        raise InputError(f"the store's capture times span {span} oldest to newest, less "
                         "than one second in microseconds: frame indices, not microsecond "
                         "times, and every sample would weigh the same; give a half-life in "
                         "traverses (--half-life-traverses)", "half-life in days")


def window_costs(x: np.ndarray, weights: np.ndarray | None,
                 conf: SelectionConfig) -> tuple[np.ndarray, np.ndarray]:
    """Expected cost (NaN without a sample) and sample count, each [W x C], of window samples
    [W x C x S] (NaN-padded) with their weights (None: equal): the one costing path of the
    store and the fleet replay."""
    n = (~np.isnan(x)).sum(axis=2)
    if not x.shape[2]:
        return np.full(x.shape[:2], np.nan), n
    return expected_cost(x, conf.cost, weights=weights), n


def _window_samples(dset: ds.Dataset, kind: int, w0: int, w1: int, arms: list[str],
                    order: dict[str, int], extra: str | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Samples [W x C x S] (NaN-padded) of windows w0..w1-1 of ``kind``, each window's samples
    its traverses' in ``order``; and with them [W x C x S] of ``extra``: "capture_us" (capture
    times) or "traverse" (index into ``order``), None without."""
    f = (ds.field("kind") == kind) & (ds.field("window") >= w0) & (ds.field("window") < w1)
    cols = ["window", "arm", "t_err_m", "traverse"] + (["capture_us"] if extra == "capture_us"
                                                       else [])
    t = dset.to_table(filter=f, columns=cols)
    W, C = w1 - w0, len(arms)
    if t.num_rows == 0:
        return np.full((W, C, 0), np.nan), np.full((W, C, 0), np.nan)
    win = t["window"].to_numpy() - w0
    arm = pd.Index(arms).get_indexer(t["arm"].to_numpy(zero_copy_only=False))
    trv = pd.Index(list(order)).get_indexer(t["traverse"].to_numpy(zero_copy_only=False))
    rows = np.lexsort((trv, arm, win))
    lens = _lengths(t["t_err_m"])[rows]
    group = (win * C + arm)[rows]
    vals = _flat_in_rows(t["t_err_m"], rows)
    g = np.repeat(group, lens)
    starts = np.concatenate([[0], np.cumsum(lens)])[:-1]
    first = np.r_[True, group[1:] != group[:-1]]
    gstart = np.maximum.accumulate(np.where(first, starts, 0))
    pos = np.arange(len(vals)) - np.repeat(gstart, lens)
    S = int(pos.max()) + 1
    x = np.full((W * C, S), np.nan)
    x[g, pos] = vals
    if extra is None:
        return x.reshape(W, C, S), None
    ex = np.full((W * C, S), np.nan)
    ex[g, pos] = (_flat_in_rows(t["capture_us"], rows) if extra == "capture_us"
                  else np.repeat(trv[rows], lens)).astype(np.float64)
    return x.reshape(W, C, S), ex.reshape(W, C, S)


def _lengths(col: pa.ChunkedArray) -> np.ndarray:
    """The length of each list of ``col``."""
    import pyarrow.compute as pc

    return pc.list_value_length(col).to_numpy(zero_copy_only=False).astype(np.int64)


def _flat_in_rows(col: pa.ChunkedArray, rows: np.ndarray) -> np.ndarray:
    """The list values of ``col``, row after row in the order ``rows``."""
    import pyarrow.compute as pc

    taken = col.take(pa.array(rows))
    return pc.list_flatten(taken).to_numpy(zero_copy_only=False)


def _costs(dset, kind, n_windows, block, arms, order, conf, weighting, extra):
    """Expected cost and sample count [W x C] of every window of ``kind``, block by block;
    ``weighting`` turns the samples' ``extra`` column into their weights (None: equal)."""
    cost = np.full((n_windows, len(arms)), np.nan)
    n = np.zeros((n_windows, len(arms)), np.int64)
    for w0 in range(0, n_windows, block):
        w1 = min(n_windows, w0 + block)
        x, ex = _window_samples(dset, kind, w0, w1, arms, order, extra)
        cost[w0:w1], n[w0:w1] = window_costs(x, None if ex is None else weighting(ex), conf)
    return cost, n


def select_from_store(
    store: str | Path, out: str | Path | None, conf: SelectionConfig | None = None, *,
    route: str | None = None, half_life_days: float | None = None,
    half_life_traverses: float | None = None, block_places: int = 256,
) -> Selection:
    """The selection from every traverse in the store (written to ``out`` unless None).

    ``half_life_days`` / ``half_life_traverses`` (at most one): recency weighting of the KDE's
    samples; None, the default, is the paper's equal weights. ``conf``'s cost and
    ``min_samples`` apply; its places must be the store's (or the default)."""
    store = Path(store)
    man = _read_manifest(store, route)
    if not man["traverses"]:
        raise InputError("the store manifest names no traverse: fold one in with "
                         "`placecam update`", _manifest_path(store, man["route"]))
    recency = Recency(half_life_days, half_life_traverses)
    if recency.half_life_days is not None:
        check_day_weighting({t: v["first_us"] for t, v in man["traverses"].items()},
                            {t: v["last_us"] for t, v in man["traverses"].items()})
    pconf = _check_places(man, conf, _manifest_path(store, man["route"]))
    conf = SelectionConfig(places=pconf, cost=(conf or SelectionConfig()).cost,
                           min_samples=(conf or SelectionConfig()).min_samples)
    _, places, seg, _ = _store_route(man)
    ages_by_id = traverse_ages({t: v["last_us"] for t, v in man["traverses"].items()})
    order = dict(sorted(ages_by_id.items(), key=lambda kv: -kv[1]))  # oldest first
    ages = np.array(list(order.values()), np.float64)
    t_ref = max(v["last_us"] for v in man["traverses"].values())
    extra = recency.extra

    def weighting(ex):
        if extra == "capture_us":
            return recency.weights(age_us=t_ref - ex)
        return recency.weights(age_traverses=ages[np.nan_to_num(ex).astype(np.int64)])

    root = store / f"route={man['route']}"
    check_partitions(store, man["route"], order)
    files = [str(_partition_file(store, man["route"], t)) for t in order]
    arms = list(man["arms"])
    args = (arms, order, conf, weighting, extra)
    try:
        dset = ds.dataset(files, format="parquet", partitioning=ds.partitioning(
            pa.schema([("traverse", pa.string())]), flavor="hive"), partition_base_dir=str(root))
        pc_, pn = _costs(dset, PLACE, places.n, block_places, *args)
        n_sl = len(seg.slices)
        sc, sn = _costs(dset, SLICE, n_sl, n_sl, *args)
        rc, rn = _costs(dset, ROUTE, 1, 1, *args)
    except (pa.ArrowException, OSError) as exc:
        raise _scan_error(store, man["route"], list(order), exc) from exc
    sel = choose_selection(arms, places, seg, conf, pc_, pn, sc, sn, rc[0], rn[0])
    if out is not None:
        sel.save(out)
    return sel


def _reason(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _scan_error(store: Path, route: str, tids: list[str], exc: BaseException) -> InputError:
    """The error of a partition that failed while it was read: the first traverse whose
    partition does not read in full, with the reader's reason."""
    root = store / f"route={route}"
    for t in tids:
        try:
            pq.read_table(_partition_file(store, route, t))
        except (pa.ArrowException, OSError) as e:
            return _damaged(t, _reason(e), root)
    return InputError(f"a partition of the store does not read ({_reason(exc)}): fold its "
                      "traverse again with placecam update", root)


def _read_manifest(store: Path, route: str | None) -> dict:
    routes = store_routes(store)
    if not routes:
        raise InputError("not a statistics store (no route=*/store.json): fold a traverse in "
                         "with `placecam update` first", store)
    if route is None:
        if len(routes) > 1:
            raise InputError(f"the store holds routes {', '.join(routes)}: name one", store)
        route = routes[0]
    if route not in routes:
        raise InputError(f"the store has no route {route!r} (it has {', '.join(routes)})", store)
    return load_manifest(_manifest_path(store, route), route)


_KEYS = {"format": str, "route": str, "places": dict, "route_xyz": list, "route_s": list,
         "slices": list, "arms": list, "traverses": dict}
_TRAVERSE_KEYS = {"content": str, "first_us": int, "last_us": int, "n_frames_on_route": int,
                  "n_rows": int}


def _kind(v) -> str:
    return type(v).__name__


def load_manifest(path: Path, route: str) -> dict:
    """The manifest of a store's route (``update`` and ``select`` both read it through this):
    its format string, required keys and their types checked, an error naming the file."""
    man = read_json(path, "store manifest")
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        got = man.get("format") if isinstance(man, dict) else _kind(man)
        raise InputError(f"not a {FORMAT} manifest (format {got!r})", path)
    for k, t in _KEYS.items():
        if k not in man:
            raise InputError(f"the store manifest has no {k!r}", path)
        if not isinstance(man[k], t):
            raise InputError(f"the store manifest's {k!r} must be of type {t.__name__}, got "
                             f"{_kind(man[k])}", path)
    if man["route"] != route:
        raise InputError(f"the store manifest names route {man['route']!r}, but it is the "
                         f"manifest of route {route!r}", path)
    if not all(isinstance(a, str) for a in man["arms"]):
        raise InputError("the store manifest's 'arms' must be a list of names", path)
    if not all(isinstance(r, dict) for r in man["slices"]):
        raise InputError("the store manifest's 'slices' must be a list of objects", path)
    for tid, v in man["traverses"].items():
        if not isinstance(v, dict):
            raise InputError(f"the store manifest's traverse {tid!r} must be an object, got "
                             f"{_kind(v)}", path)
        for k, t in _TRAVERSE_KEYS.items():
            if not isinstance(v.get(k), t) or isinstance(v.get(k), bool):
                raise InputError(f"the store manifest's traverse {tid!r} needs {k!r} (of type "
                                 f"{t.__name__}), got {_kind(v.get(k)) if k in v else 'none'}",
                                 path)
    try:
        PlaceConfig(**man["places"])
    except (TypeError, ValueError, InputError) as exc:
        raise InputError(f"the store manifest's 'places' are not a place configuration "
                         f"({exc})", path) from exc
    return man
