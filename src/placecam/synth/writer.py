"""``generate``: build the world, drive it, render every camera, write kapture + scene.json.

Output layout::

    OUT/mapping/ OUT/training/ OUT/query/ OUT/query_timegap/   kapture datasets
    OUT/scene.json      logs, slices, true rig extrinsics, where every effect was placed
    OUT/logs.csv        log, env, s_start_m, s_end_m along the training traverse
    OUT/truth/mapping_trajectories.txt   the mapping traverse's true rig poses

Images are written atomically and skipped when already there, so a killed run resumes. A
scenario with stretches (``Scenario.stretches``) plans every traverse over its whole route and
renders and writes only the frames in the stretches (:func:`kept_frames`): its images keep
their frame index on the whole route (``FL/004512.jpg``), and logs.csv has one row per
stretch, measured along the written training frames.
"""

from __future__ import annotations

import functools
import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.dataset import Frame, Traverse
from ..data.kapture_io import write_trajectories, write_traverse
from ..errors import InputError
from ..utils.fileio import read_json, write_json, write_table
from ..utils.geometry import route_arclength
from .conditions import CONDITIONS, JPEG_QUALITY
from .render_frames import (
    FramePool,
    RenderSetup,
    default_workers,
    drawn_route_chunks,
    frame_rendered,
    image_name,
    kapture_frames,
)
from .rig import (
    CALIB_POS_SIGMA_M,
    CALIB_ROT_SIGMA_DEG,
    CAMERA_NAMES,
    RIG_ID,
    make_rig,
)
from .scenarios import ALL_TRAVERSES, SCENARIOS, STRETCHES_WITH_LENGTH, Scenario
from .scene import World
from .traverses import (
    SLAM_POS_SIGMA_M,
    SLAM_ROT_SIGMA_DEG,
    TraversePlan,
    plan_traverse,
)

log = logging.getLogger(__name__)

MAPPING_MARGIN_M = 20.0  # the mapping drive starts and ends this far beyond the route
# ... and is written this far beyond each stretch of a stretch scenario: the map images a
# query image near a stretch's end retrieves (the 8 nearest its GNSS prior, sigma 2 m) and
# their mapping pairs (the 8 nearest, about +/- 4 m) lie within it
STRETCH_MAP_MARGIN_M = 10.0
# a stretch's extent along the training route reaches this far beyond its first and last
# frame (one frame spacing), so that every query frame of the stretch lies in its slices
STRETCH_EDGE_M = 1.0
EPOCH = {"mapping": "2017", "training": "2017", "query": "2017", "query_timegap": "2022"}


def traverse_epoch(name: str) -> str:
    """The world a traverse sees: a paper traverse's epoch, a fleet traverse's date."""
    return EPOCH[name] if name in EPOCH else CONDITIONS[name]["date"]


FORMAT_VERSION = 1
# Bumped whenever the same arguments would render different images (a folder made by another
# version is not resumed into): 2 = wind in the foliage, parked cars, two-scale stains;
# 3 = later drives within 3 m of the mapping drive, airport car parks, hangar fronts, highway
# billboards, overpasses, cast-stone sound walls and stained median barriers, kerbside
# furniture, asphalt patches, haze at realistic visibility; 4 = boards (billboards, signs)
# with a back and edges of their own, nothing standing through an overpass deck, piers up into
# the deck, car parks laid on the ground with cars in bays, kerbside furniture wholly on the
# sidewalk and clear of the street lights, sound-wall cap bands at the top, bilinear
# mip-nearest texture filtering and a motion-blur tap per 2 pixels; 5 = the sky drawn by the
# scene pass (motion blur at a skyline mixes in sky, not black), one shader program per kind
# of surface, the sky clamped to 1 and quantized to 8 bits like every surface (before the
# exposure), blur from 1 px streaks on, sound-wall tops at v = 0.97, clear of the texture's
# wrap.
WORLD_VERSION = 5


def build(
    scenario: str | Scenario = "demo",
    seed: int = 0,
    length_m: float | None = None,
    gnss_sigma_m: float = 2.0,
    stretches=None,
):
    """The world, the rig and the plans of all four traverses, or of a fleet scenario's
    own (no rendering). ``stretches``: render only these [start, end] metres of the
    scenario's route instead of its own stretches ([]: the whole route)."""
    sc = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    if isinstance(scenario, str) and scenario not in SCENARIOS:
        raise InputError(f"unknown scenario {scenario!r}; known: {sorted(SCENARIOS)}")
    if length_m is not None and not (10.0 <= float(length_m) <= 20000.0):
        raise InputError(f"--length-m must be between 10 and 20000, got {length_m}")
    if stretches is not None:
        if length_m is not None:
            raise InputError(STRETCHES_WITH_LENGTH, "data.stretches")
        sc = sc.with_stretches(stretches)
    sc = sc.scaled(length_m)
    world = World.generate(seed, list(sc.logs), sc.layout, changes=sc.changes)
    L = world.length
    plans = {}
    # a fleet scenario plans its own traverses (the mapping drive first), the others all four
    for name in sc.traverses if sc.changes else ALL_TRAVERSES:
        if name == "mapping":
            rng_s = (-MAPPING_MARGIN_M, L + MAPPING_MARGIN_M)
        elif name == "query_timegap" and sc.timegap_range is not None:
            rng_s = sc.timegap_range
        else:
            rng_s = (0.0, L)
        # later drives keep near the mapping drive, which ALL_TRAVERSES lists first
        ref = None if name == "mapping" else plans["mapping"]
        plans[name] = plan_traverse(world, name, seed, rng_s, gnss_sigma_m, reference=ref)
    return sc, world, plans


def kept_frames(sc: Scenario, plans: dict[str, TraversePlan]) -> dict[str, np.ndarray]:
    """The frame indices of each traverse that are rendered and written: those in the
    scenario's stretches (the mapping drive's widened by :data:`STRETCH_MAP_MARGIN_M`, the
    map's margin), or every frame of a scenario without stretches."""
    return {
        name: np.flatnonzero(
            sc.in_stretches(p.s, STRETCH_MAP_MARGIN_M if name == "mapping" else 0.0))
        for name, p in plans.items()
    }


def _write_descriptions(out: Path, desc: dict, sc, world, plans, keep) -> None:
    """scene.json (refused if an earlier run wrote another), logs.csv and the mapping
    traverse's true rig poses."""
    _check_resumable(out / "scene.json", desc)
    write_json(out / "scene.json", desc)
    write_table(scenario_logs(sc, world, plans, keep), out / "logs.csv")
    m = plans["mapping"]
    write_trajectories(
        {(int(m.timestamps[i]), RIG_ID): m.rig_from_world[i] for i in keep["mapping"]},
        out / "truth" / "mapping_trajectories.txt",
    )


def generate(
    out_dir: str | Path,
    scenario: str = "demo",
    seed: int = 0,
    length_m: float | None = None,
    size: tuple[int, int] | None = None,
    traverses: list[str] | tuple[str, ...] | None = None,
    progress: bool = True,
    gnss_sigma_m: float = 2.0,
    frames: dict[str, list[int]] | None = None,
    workers: int | None = None,
    executor: str | None = None,
    scheduler: str | None = None,
    capture_offset_ms: float = 0.0,
    stretches=None,
) -> dict[str, Path]:
    """Generate the synthetic dataset; returns traverse name -> kapture folder.

    ``size`` defaults to the scenario's; ``traverses`` to the scenario's list. The same
    arguments give the same bytes. A folder generated with other arguments (or by another
    version of the world, :data:`WORLD_VERSION`) is refused rather than mixed with.
    ``frames``: render only these frame indices of the named traverses (a calibration run
    on stretches of a long route); the kapture files list every frame (of a stretch
    scenario: every frame in its stretches), and a later call without ``frames`` renders the
    rest. ``workers``: renderer processes (default one per core, at most 8); the images are
    the same bytes for any number. ``executor``/``scheduler``: where the renderer processes run
    (``"local"`` or ``"dask"``, docs/scaling.md). ``capture_offset_ms``: unsynchronized
    cameras, FL at the trigger and each next camera this much later (:mod:`.rig`).
    ``stretches``: render only these [start, end] metres of the scenario's route (instead of
    the scenario's own stretches; [] renders the whole route).
    """
    out = Path(out_dir)
    sc, world, plans = build(scenario, seed, length_m, gnss_sigma_m, stretches)
    width, height = size or sc.size
    names = list(traverses or sc.traverses)
    for n in names:
        if n not in plans:
            raise InputError(f"unknown traverse {n!r}; known: {list(plans)}")
    keep = kept_frames(sc, plans)
    _check_kept(names, keep, plans, "data.stretches" if stretches is not None
                else f"scenario {sc.name}")
    if frames is not None:
        frames = _check_frames(frames, names, plans)
    rig = make_rig(seed, width, height, capture_offset_ms=capture_offset_ms)
    out.mkdir(parents=True, exist_ok=True)
    desc = scene_description(sc, seed, world, rig, plans, names, (width, height), gnss_sigma_m,
                             keep)
    desc["length_m_argument"] = None if length_m is None else float(length_m)
    if rig.capture_offset_us:  # unsynchronized cameras (rig.capture_offsets_us)
        desc["capture_offset_ms"] = float(capture_offset_ms)
        desc["frames"]["timestamps"] = "microseconds; camera k of FL, FR, SL, SR at the " \
            "frame's trigger + k x capture_offset_ms"
    _write_descriptions(out, desc, sc, world, plans, keep)
    result: dict[str, Path] = {}
    pool = None
    try:
        for name in names:
            plan = plans[name]
            path = out / name
            todo = _missing_images(path, keep[name])
            if frames is not None and name in frames:
                todo = sorted(set(todo) & set(frames[name]))
            if todo:
                if pool is None:
                    epochs = {t: traverse_epoch(t) for t in plans}
                    # a scenario of stretches: the world's mesh only where its frames look
                    chunks = drawn_route_chunks(plans, keep) if sc.stretches else None
                    setup = RenderSetup(world, rig, plans, epochs, seed, width, height, chunks)
                    pool = FramePool(setup, default_workers() if workers is None else workers,
                                     executor=executor, scheduler=scheduler)
                _render_traverse(pool, name, path, todo, progress)
            _write_kapture(path, rig, plan, name, keep[name])
            result[name] = path
    finally:
        if pool is not None:
            pool.close()
    return result


def scenario_logs(sc: Scenario, world: World, plans: dict[str, TraversePlan],
                  keep: dict[str, np.ndarray]) -> pd.DataFrame:
    """logs.csv: the logs (or stretches) measured along the training drive; a fleet has no
    training traverse, and its first drive (which the replay trains on) serves."""
    train = "training" if "training" in plans else sc.traverses[1]
    if sc.stretches:
        return stretch_logs_table(world, plans[train], keep[train], sc.stretches)
    return logs_table(world, plans[train])


def _check_kept(names: list[str], keep: dict[str, np.ndarray], plans: dict, where: str) -> None:
    """Every traverse to write has a frame in the stretches."""
    empty = [n for n in names if len(keep[n]) == 0]
    if empty:
        route_s = plans[empty[0]].s
        raise InputError(f"no frame of the {empty[0]} traverse lies in a stretch (it drives "
                         f"{np.floor(route_s[0]):.0f}..{np.ceil(route_s[-1]):.0f} m of the "
                         "route); give one there, or leave that traverse out (data.traverses)",
                         where)


def _check_frames(frames: dict, names: list[str], plans: dict) -> dict[str, list[int]]:
    """``frames`` of ``generate`` as int lists, or a clear error for a wrong name or index."""
    out = {}
    for name, idx in frames.items():
        if name not in names:
            raise InputError(f"frames: {name!r} is not a traverse being generated ({names})")
        idx = [int(i) for i in idx]
        n = len(plans[name].s)
        bad = [i for i in idx if not 0 <= i < n]
        if bad:
            raise InputError(f"frames: {name} has {n} frames; no frame {bad[0]}")
        out[name] = idx
    return out


_RESUME_KEYS = (
    "world_version",
    "scenario",
    "seed",
    "length_m_argument",
    "image_size",
    "gnss_sigma_m",
    "capture_offset_ms",
    "stretches",  # what of the route is rendered (a stretch scenario's, or the user's)
)


def _check_resumable(scene_json: Path, desc: dict) -> None:
    """Refuse to write into a folder generated with other arguments or another world."""
    if not scene_json.exists():
        return
    old = read_json(scene_json)
    diff = {k: (old.get(k), desc.get(k)) for k in _RESUME_KEYS if old.get(k) != desc.get(k)}
    if diff:
        raise InputError(
            "the folder holds a dataset generated with other arguments or by another version of "
            f"the world ({', '.join(f'{k}: {a!r} there, {b!r} now' for k, (a, b) in diff.items())})"
            "; delete it or choose another folder",
            scene_json,
        )


def _missing_images(path: Path, keep: np.ndarray) -> list[int]:
    root = path / "sensors" / "records_data"
    return [int(i) for i in keep if not frame_rendered(root, int(i))]


def _render_traverse(pool: FramePool, name: str, path: Path, todo: list[int], progress: bool):
    from tqdm import tqdm

    t_start = time.perf_counter()
    with tqdm(
        total=len(todo), desc=f"render {name}", unit="frame", disable=not progress, leave=False
    ) as bar:
        pool.render(name, todo, path / "sensors" / "records_data", on_done=bar.update)
    dt = time.perf_counter() - t_start
    log.info(
        "%s: rendered %d images in %.1f s (%.1f images/s, %d renderer(s))",
        name,
        4 * len(todo),
        dt,
        4 * len(todo) / max(dt, 1e-9),
        pool.workers,
    )


def _write_kapture(path: Path, rig, plan: TraversePlan, name: str, keep: np.ndarray) -> None:
    """The traverse's frames ``keep`` (their images keep the frame index of the whole plan)."""
    frames = []
    for i in keep:
        i = int(i)
        g = plan.gnss[i]
        frames.append(
            Frame(
                timestamp=int(plan.timestamps[i]),
                images={c: image_name(c, i) for c in CAMERA_NAMES},
                rig_from_world=plan.written_rig_from_world[i],
                gnss=None if not np.isfinite(g).all() else g.copy(),
            )
        )
    if rig.capture_offset_us:  # a kapture frame per camera, at its own capture time
        frames = [f for i in keep for f in kapture_frames(plan, rig, int(i))]
    trav = Traverse(
        name=name,
        root=path,
        cameras=rig.cameras,
        frames=frames,
        cam_from_rig=rig.calib_cam_from_rig,
        rig_id=RIG_ID,
    )
    write_traverse(trav, path)


def logs_table(world: World, training: TraversePlan) -> pd.DataFrame:
    """Each log's extent as distance along the training traverse's own trajectory."""
    dist = training.cumulative_distance()
    rows = []
    for lg in world.logs:
        idx = np.nonzero((training.s >= lg.s0) & (training.s < lg.s1))[0]
        if len(idx) == 0:
            continue
        a = dist[idx[0] - 1] if idx[0] > 0 else 0.0
        # a log ends where the next begins: halfway between its last frame and the next one
        b = dist[idx[-1]] if idx[-1] == len(dist) - 1 else 0.5 * (dist[idx[-1]] + dist[idx[-1] + 1])
        a = 0.0 if idx[0] == 0 else 0.5 * (a + dist[idx[0]])
        rows.append(
            {
                "log": lg.name,
                "env": lg.env,
                "s_start_m": round(float(a), 3),
                "s_end_m": round(float(b), 3),
            }
        )
    return pd.DataFrame(rows, columns=["log", "env", "s_start_m", "s_end_m"])


def stretch_logs_table(
    world: World, training: TraversePlan, keep: np.ndarray, stretches
) -> pd.DataFrame:
    """One row per stretch (named by its log): its extent as distance along the written
    training frames ``keep`` (the route the selection is learned on, which jumps across the
    gaps between stretches), :data:`STRETCH_EDGE_M` beyond its first and last frame."""
    dist = route_arclength(training.positions[keep])
    s = training.s[keep]
    rows, end = [], 0.0
    for a, b in stretches:
        idx = np.flatnonzero((s >= a) & (s <= b))
        if len(idx) == 0:
            continue
        lg = world.log_at(0.5 * (a + b))
        lo = max(end, float(dist[idx[0]]) - STRETCH_EDGE_M)
        end = float(dist[idx[-1]]) + STRETCH_EDGE_M
        rows.append({"log": lg.name, "env": lg.env, "s_start_m": round(lo, 3),
                     "s_end_m": round(end, 3)})
    return pd.DataFrame(rows, columns=["log", "env", "s_start_m", "s_end_m"])


def _pose_json(p):
    return {
        "qw_qx_qy_qz": [round(float(v), 9) for v in p.qvec],
        "t": [round(float(v), 9) for v in p.tvec],
    }


# what the coordinates, poses and timestamps of the datasets mean, for scene.json
FRAME_CONVENTIONS = {
    "world": "local metric frame: x east, y north, z up, metres; the route starts at "
    "the origin heading east (+x)",
    "rig": "x forward, y left, z up; origin on the roof centre line 1.6 m above the road",
    "camera": "COLMAP/kapture: x right, y down, z forward; PINHOLE fx fy cx cy, pixel "
    "centres at +0.5",
    "trajectories": "rig_from_world (kapture device_from_world)",
    "gnss": "records_gnss.txt x, y, z in the world frame above (not WGS84); a dropout "
    "is a missing record",
    "timestamps": "microseconds, shared by the four cameras of a frame",
}


def scene_description(
    sc: Scenario,
    seed: int,
    world: World,
    rig,
    plans: dict[str, TraversePlan],
    names: list[str],
    size: tuple[int, int],
    gnss_sigma: float,
    keep: dict[str, np.ndarray] | None = None,
) -> dict:
    """The contents of scene.json: the world's logs, slices and effects, the rig, the error
    models and each traverse's plan (``names``: the traverses being generated; ``keep``: the
    frames written of each, default all)."""
    keep = keep or {n: np.arange(len(p.s)) for n, p in plans.items()}
    desc = {
        "format_version": FORMAT_VERSION,
        "world_version": WORLD_VERSION,
        "generator": "placecam.synth",
        "scenario": sc.name,
        "seed": int(seed),
        "length_m": world.length,
        "image_size": list(size),
        "frames": dict(FRAME_CONVENTIONS),
        "route_s": "distance along the route centreline (s); logs.csv gives extents along the "
        "training traverse instead",
        "logs": [
            {"log": lg.name, "env": lg.env, "s_start_m": lg.s0, "s_end_m": lg.s1}
            for lg in world.logs
        ],
        "slices": _slices_json(world, sc.slice_m, sc.stretches),
        "rig": _rig_json(rig, size),
        "mapping_pose_error_sigma": {
            "position_m_xyz": SLAM_POS_SIGMA_M,
            "rotation_deg_roll_pitch_yaw": SLAM_ROT_SIGMA_DEG,
            "correlation_length_m": 30.0,
        },
        "gnss_sigma_m": gnss_sigma,
        "jpeg_quality": JPEG_QUALITY,
        "effects": world.effects(),
        "traverses": {
            name: _traverse_json(name, plan, names, keep[name]) for name, plan in plans.items()
        },
    }
    if sc.stretches:  # what is rendered of the route: the stretches, in centreline s
        desc["stretches"] = [
            {"log": world.log_at(0.5 * (a + b)).name, "env": world.log_at(0.5 * (a + b)).env,
             "s_start_m": a, "s_end_m": b, "mapping_margin_m": STRETCH_MAP_MARGIN_M}
            for a, b in sc.stretches
        ]
    return desc


def _slices_json(world: World, slice_m: float, stretches=()) -> list[dict]:
    """Each log (or each stretch, with ``stretches``) cut into equal slices of about
    ``slice_m`` (at least one per log or stretch), in route centreline s."""
    parts = [(lg.name, lg.s0, lg.s1) for lg in world.logs]
    if stretches:
        parts = [(world.log_at(0.5 * (a + b)).name, a, b) for a, b in stretches]
    slices = []
    counts: dict[str, int] = {}
    for log_name, s0, s1 in parts:
        n = max(1, int(round((s1 - s0) / slice_m)))
        edges = np.linspace(s0, s1, n + 1)
        for j in range(n):
            k = counts.get(log_name, 0)
            counts[log_name] = k + 1
            slices.append(
                {
                    "log": log_name,
                    "slice": k,
                    "s_start_m": round(float(edges[j]), 3),
                    "s_end_m": round(float(edges[j + 1]), 3),
                }
            )
    return slices


def _rig_json(rig, size: tuple[int, int]) -> dict:
    """The rig's cameras, its true extrinsics, those written to rigs.txt and their error."""
    return {
        "id": RIG_ID,
        "cameras": {
            c: {
                "model": "PINHOLE",
                "width": size[0],
                "height": size[1],
                "params": [float(v) for v in rig.cameras[c].params],
            }
            for c in CAMERA_NAMES
        },
        "true_cam_from_rig": {c: _pose_json(rig.true_cam_from_rig[c]) for c in CAMERA_NAMES},
        "rigs_txt_cam_from_rig": {c: _pose_json(rig.calib_cam_from_rig[c]) for c in CAMERA_NAMES},
        "calibration_error_sigma": {
            "rotation_deg": CALIB_ROT_SIGMA_DEG,
            "position_m": CALIB_POS_SIGMA_M,
        },
    }


def _traverse_json(name: str, plan: TraversePlan, names: list[str], keep: np.ndarray) -> dict:
    """One traverse's plan: frames, conditions, lanes, GNSS dropouts, the vehicles met;
    ``keep``: the frames written (with stretches, also the ranges of plan indices written)."""
    out = {
        "generated": name in names,
        "frames": int(len(keep)),
        "conditions": CONDITIONS[name],
        "epoch": traverse_epoch(name),
        "s_range_m": [round(float(plan.s[0]), 3), round(float(plan.s[-1]), 3)],
        "first_timestamp": int(plan.timestamps[0]),
        "lanes": plan.lanes,
        "gnss_dropouts": plan.dropouts,
        "moving_vehicles": [
            {k: v for k, v in veh.items() if k not in ("tint",)}
            for veh in plan.vehicles
            if veh["direction"] != "parked"
        ],
        "parked_cars": [
            {k: v for k, v in veh.items() if k not in ("tint", "direction")}
            for veh in plan.vehicles
            if veh["direction"] == "parked"
        ],
        "poses_in_trajectories": "lidar-SLAM-like estimate (see truth/)"
        if name == "mapping"
        else "exact ground truth",
    }
    if len(keep) != len(plan.s):
        out["planned_frames"] = int(len(plan.s))
        out["written_frame_ranges"] = _index_ranges(keep)
    return out


def _index_ranges(idx: np.ndarray) -> list[list[int]]:
    """Sorted indices as [first, last] runs of consecutive values."""
    if len(idx) == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) > 1)
    starts = np.r_[idx[0], idx[cut + 1]]
    ends = np.r_[idx[cut], idx[-1]]
    return [[int(a), int(b)] for a, b in zip(starts, ends, strict=True)]


def planned_route_s(out_dir: Path, scene: dict, name: str, n: int) -> np.ndarray:
    """Route position (centreline s) of each frame of a traverse, from the generator's plan
    (over the stretches scene.json records, the scenario's own or those it was given)."""
    length = scene.get("length_m_argument")
    stretches = None if length is not None else tuple(
        (float(d["s_start_m"]), float(d["s_end_m"])) for d in scene.get("stretches", []))
    key = (scene["scenario"], scene["seed"], length, scene["gnss_sigma_m"], stretches)
    s = _planned_s(*key)[name]  # the frames written (a stretch scenario's: those in stretches)
    if len(s) != n:
        raise InputError(f"{name}: {n} frames on disk but {len(s)} planned", out_dir)
    return s


@functools.lru_cache(maxsize=4)
def _planned_s(scenario: str, seed: int, length_m, gnss_sigma_m: float, stretches) -> dict:
    sc, _, plans = build(scenario, seed, length_m, gnss_sigma_m, stretches)
    keep = kept_frames(sc, plans)
    return {k: p.s[keep[k]] for k, p in plans.items()}
