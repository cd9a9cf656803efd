"""Localization of a query traverse against the maps: single-camera PnP per image and
multi-camera generalized PnP per timestamp (the paper's Multi-cam GPnP baseline).

Per query image: the ``top_k`` map images of the same camera whose centres are nearest to the
frame's prior position, 2D-2D matching, 2D-3D correspondences through the map's tracks, then
PnP + LO-RANSAC + refinement (:mod:`placecam.localization.frame`). Per timestamp, all cameras'
correspondences and the rig calibration give one rig pose (``camera = "gpnp"`` rows).

Prior (:mod:`placecam.localization.priors`): GNSS records, else the ground-truth positions (an
oracle prior, with a warning). Deploy mode (a ``selection``): each frame is assigned to its
place from its prior, and only the place's chosen camera is localized (no GPnP rows).

The stage runs in three steps: :func:`plan` (read and check every input, build one job per
frame), :func:`run` (localize the jobs not yet in the checkpoint, in this process or a pool)
and :func:`assemble` (the results table, written with its kapture trajectories).

Outputs: the results table ``out`` (DESIGN.md schema + ``error`` and ``frame``), kapture
trajectories next to it, ``<stem>_kapture/<camera>/`` (and ``gpnp/`` with rigs.txt), each a
kapture dataset that ``kapture_evaluate.py`` scores against the query dataset. A checkpoint
``<out>.partial.jsonl`` holds finished frames, so a killed run resumes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from . import features as features_mod
from .data.dataset import Traverse
from .data.kapture_results import write_kapture_results
from .data.results import GPNP, RESULT_COLUMNS, validate_results
from .errors import InputError
from .features import quiet_colmap
from .localization import checkpoint, matching, pnp
from .localization.frame import FrameJob, FrameLocalizer, LocalizerContext
from .localization.maps import CameraMap, NameCamera, load_maps
from .localization.priors import frame_priors
from .utils.conf import merge_conf
from .utils.fileio import os_error, write_table
from .utils.fingerprint import identity
from .utils.parallel import limit_blas_threads, one_blas_thread, process_pool

log = logging.getLogger(__name__)

ERROR_FRAMES = ("rig", "camera")

default_conf: dict = {
    "top_k": 8,  # map images retrieved per query image (8 vs 3: +8 points of recall for a
    # front camera facing a blank wall on the synthetic urban street, for ~3 ms)
    "prior": "auto",  # "auto" (GNSS, else ground-truth positions), "gnss" or "pose"
    "bridge_gnss_gaps": True,  # a frame without a fix takes the fix interpolated in time (odometry)
    "prior_dims": 2,  # retrieval distance over x, y (2) or x, y, z (3)
    # matcher, matching (nn-ratio's options), nn-mutual, lightglue, lighterglue, device, threads
    **matching.matcher_defaults(),
    "pnp": dict(pnp.default_conf),
    "gpnp": {**pnp.default_conf, "estimator": "poselib"},
    "features": dict(features_mod.default_conf),  # for query images not in the features file
    "cache_size": 256,  # map images whose descriptors a worker keeps in memory
}


@dataclass
class Plan:
    """What :func:`run` localizes and :func:`assemble` writes: jobs, their context, outputs."""

    query: Traverse
    jobs: list[FrameJob]
    context: LocalizerContext
    maps: dict[str, CameraMap]
    key: str
    out: Path

    @property
    def checkpoint_path(self) -> Path:
        return self.out.with_name(self.out.name + ".partial.jsonl")


def _rig_ground_truth(fr, cam_from_rig: dict):
    """The rig pose of a frame: its trajectory's, or derived from a camera pose and the rig."""
    if fr.rig_from_world is not None or not cam_from_rig or not fr.cam_from_world:
        return fr.rig_from_world
    c0 = next((c for c in sorted(fr.cam_from_world) if c in cam_from_rig), None)
    return None if c0 is None else cam_from_rig[c0].inverse() * fr.cam_from_world[c0]


def _deploy_cameras(selection: Path, query: Traverse, priors: np.ndarray) -> list[str | None]:
    """Deploy mode: the chosen camera of each frame's place (None: the frame gets no row)."""
    from .selection.table import load_selection

    sel = load_selection(selection)
    chosen = sel.chosen_for(priors)
    n_off = int((sel.assign(priors) < 0).sum())
    if n_off:
        fallback = sel.global_static
        log.warning("%s: %d frames have no place (prior missing or off the route): %s",
                    query.root, n_off, f"they use the static camera {fallback}" if fallback
                    else "they get no row in deploy mode")
    unknown = sorted({c for c in chosen if c is not None} - set(query.cameras))
    if unknown:
        raise InputError(f"the selection chooses cameras {unknown} the query does not have",
                         selection)
    return chosen


def _query_feature_names(path: Path | None) -> tuple[Path | None, set[str]]:
    if path is None:
        return None, set()
    if not path.exists():
        log.info("%s not found: query features are extracted on the fly", path)
        return None, set()
    import h5py

    with h5py.File(path, "r") as f:
        return path, set(features_mod.list_images(f))


def _jobs(query: Traverse, cams: list[str], chosen, priors, prior_kind: str, gpnp: bool,
          cam_from_rig: dict) -> list[FrameJob]:
    jobs = []
    for i, fr in enumerate(query.frames):
        if chosen is not None:
            job_cams = [chosen[i]] if chosen[i] is not None else []
        else:
            job_cams = [c for c in cams if c in fr.images]
        reason = None if np.isfinite(priors[i]).all() else f"no {prior_kind} prior for this frame"
        jobs.append(FrameJob(
            timestamp=fr.timestamp, cameras=job_cams, images=dict(fr.images),
            paths={c: str(query.image_path(fr, c)) for c in fr.images}, prior=priors[i],
            gt_rig=_rig_ground_truth(fr, cam_from_rig), gt_cam=dict(fr.cam_from_world),
            gpnp=gpnp, fail_reason=reason))
    return jobs


def _check_cameras(cameras: list[str] | None, query: Traverse) -> list[str]:
    cams = sorted(cameras) if cameras else query.camera_names
    unknown = sorted(set(cams) - set(query.cameras))
    if unknown:
        raise InputError(f"unknown cameras {unknown}; the query has {query.camera_names}",
                         query.root)
    return cams


def plan(*, maps_dir: Path, mapping_dir: Path | None, query_dir: Path,
         mapping_features: Path, query_features: Path | None, out: Path, conf: dict,
         selection: Path | None = None, gpnp: bool = True, error_frame: str = "rig",
         cameras: list[str] | None = None, timestamps: list[int] | None = None) -> Plan:
    """Read and check every input and build one :class:`FrameJob` per query frame."""
    from .data.kapture_io import read_traverse

    if error_frame not in ERROR_FRAMES:
        raise InputError(f"must be 'rig' or 'camera', got {error_frame!r}", "error_frame")
    if not mapping_features.exists():
        raise InputError("mapping features file not found", mapping_features)
    query = read_traverse(query_dir)
    mapping = read_traverse(mapping_dir) if mapping_dir is not None else None
    cam_from_rig = dict(query.cam_from_rig or (mapping.cam_from_rig if mapping else {}))
    cams = _check_cameras(cameras, query)
    gpnp = gpnp and selection is None
    if gpnp and not cam_from_rig:
        log.warning("%s: no rig calibration (rigs.txt): no gpnp rows", query_dir)
        gpnp = False
    if timestamps is not None:
        keep = {int(t) for t in timestamps}
        query.frames = [f for f in query.frames if f.timestamp in keep]
        if not query.frames:
            raise InputError("none of the given timestamps is in the query", query_dir)
    priors, prior_kind = frame_priors(query, conf)
    # Which camera each map image belongs to (joint maps hold several cameras).
    names = NameCamera({n: c for fr in (mapping.frames if mapping else [])
                        for c, n in fr.images.items()})
    qf, qnames = _query_feature_names(query_features)
    chosen = _deploy_cameras(selection, query, priors) if selection is not None else None
    map_cams = sorted({c for c in chosen if c is not None} if chosen is not None else cams)
    maps = load_maps(maps_dir, map_cams, names.get, mapping_features, conf["cache_size"])
    ctx = LocalizerContext(conf=conf, maps_dir=maps_dir, map_cameras=map_cams,
                           camera_of_name=names, mapping_features=mapping_features,
                           query_features=qf, query_names=qnames, traverse=query.name,
                           cameras=query.cameras, cam_from_rig=cam_from_rig,
                           error_frame=error_frame)
    # What the finished frames of a checkpoint were computed from, by content: a checkpoint of
    # other maps, another query or other features is discarded.
    key = checkpoint.conf_key(conf, {
        "maps": identity(maps_dir), "query": identity(query_dir),
        "query_features": identity(qf) if qf is not None else None,
        "mapping_features": identity(mapping_features),
        "selection": None if selection is None else identity(selection), "gpnp": gpnp,
        "frame": error_frame, "cameras": cams,
        "timestamps": None if timestamps is None else sorted(timestamps)})
    jobs = _jobs(query, cams, chosen, priors, prior_kind, gpnp, cam_from_rig)
    return Plan(query, jobs, ctx, maps, key, out)


# This process's localizer when it is a pool worker; set only by the pool initializer, from
# the context it is handed, so nothing is inherited from the parent.
_WORKER: list[FrameLocalizer] = []


def _init_worker(ctx: LocalizerContext, maps: dict[str, CameraMap] | None) -> None:
    import pycolmap

    quiet_colmap()
    limit_blas_threads(1)
    pycolmap.set_random_seed(int(ctx.conf["pnp"]["seed"]))
    _WORKER[:] = [FrameLocalizer(ctx, maps)]


def _localize_in_worker(job: FrameJob) -> list[dict]:
    return _WORKER[0].localize(job)


def run(p: Plan, workers: int = 1, progress: bool = True) -> dict[int, list[dict]]:
    """Localize every job not yet in the checkpoint; returns rows per timestamp (all jobs)."""
    from tqdm import tqdm

    ckpt = p.checkpoint_path
    done = checkpoint.read_checkpoint(ckpt, p.key)
    todo = [j for j in p.jobs if j.timestamp not in done]
    if not done:
        checkpoint.start_checkpoint(ckpt, p.key)
    log.info("%s: %d frames, %d to localize", p.query.root, len(p.jobs), len(todo))
    # The pool starts before the checkpoint is opened: no worker holds a file of the parent's.
    pool = process_pool(workers, _init_worker, (p.context, p.maps)) if (
        workers > 1 and len(todo) >= 2) else None
    bar = tqdm(total=len(todo), desc="localize", unit="frame", disable=not progress)
    try:
        with open(ckpt, "a", encoding="utf-8") as fh:

            def store(rows: list[dict], ts: int) -> None:
                done[ts] = rows
                fh.write(checkpoint.checkpoint_line(ts, rows))
                fh.flush()
                bar.update(1)

            if pool is None:
                _run_here(p, todo, store)
            else:
                futs = {pool.submit(_localize_in_worker, j): j.timestamp for j in todo}
                for fu in as_completed(futs):
                    store(fu.result(), futs[fu])
    except OSError as exc:  # disk full, read-only: what is in the checkpoint is kept
        raise os_error(exc, ckpt) from exc
    finally:
        bar.close()  # before any error line
        if pool is not None:  # close and join; never terminate (glog stack dumps)
            pool.shutdown(wait=True, cancel_futures=True)
    return done


def _run_here(p: Plan, todo: list[FrameJob], store: Callable[[list[dict], int], None]) -> None:
    import pycolmap

    _init_worker(p.context, p.maps)
    loc = _WORKER.pop()
    pycolmap.set_random_seed(int(p.context.conf["pnp"]["seed"]))
    try:
        for j in todo:
            store(loc.localize(j), j.timestamp)
    finally:
        loc.close()


def assemble(p: Plan, done: dict[int, list[dict]], write_kapture: bool = True) -> pd.DataFrame:
    """The results table of every frame, written to ``p.out`` (+ kapture trajectories)."""
    rows = [r for ts in sorted(done) for r in done[ts]]
    df = validate_results(results_frame(rows), p.out, require_errors=False)
    if not p.query.has_ground_truth():
        df[["t_err_m", "r_err_deg"]] = df[["t_err_m", "r_err_deg"]].where(~df["success"], np.nan)
    write_table(df, p.out)
    if write_kapture:
        write_kapture_results(df, p.query, p.out.parent / f"{p.out.stem}_kapture")
    p.checkpoint_path.unlink(missing_ok=True)
    return df


@one_blas_thread
def localize_traverse(
    *, maps_dir: str | Path, query_dir: str | Path, out: str | Path,
    mapping_dir: str | Path | None, mapping_features: str | Path,
    query_features: str | Path | None = None, conf: dict | None = None,
    selection: str | Path | None = None, workers: int = 1, gpnp: bool = True,
    error_frame: str = "rig", cameras: list[str] | None = None, progress: bool = True,
    write_kapture: bool = True, timestamps: list[int] | None = None,
) -> pd.DataFrame:
    """Localize every image of the kapture traverse ``query_dir`` against ``maps_dir``.

    ``query_features``: features of the query images (:func:`placecam.features.extract`);
    images not in it (or None) are extracted on the fly, which is what deploy mode wants.
    ``selection``: a selection.json: localize only each frame's chosen camera (no gpnp rows).
    ``error_frame``: "rig" measures errors on the vehicle (rig) pose, "camera" on the camera's.
    ``cameras``: localize only these; ``timestamps``: only these frames.
    Writes ``out`` (.parquet or .csv) and ``<stem>_kapture/``; returns the results table.
    """
    conf = merge_conf(default_conf, conf, "localize")
    pl = plan(maps_dir=Path(maps_dir), mapping_dir=None if mapping_dir is None else Path(mapping_dir),
              query_dir=Path(query_dir), mapping_features=Path(mapping_features),
              query_features=None if query_features is None else Path(query_features),
              out=Path(out), conf=conf, selection=None if selection is None else Path(selection),
              gpnp=gpnp, error_frame=error_frame, cameras=cameras, timestamps=timestamps)
    return assemble(pl, run(pl, workers, progress), write_kapture)


def results_frame(rows: list[dict]) -> pd.DataFrame:
    """Result rows as the results table, typed and sorted (timestamp, camera, gpnp last)."""
    cols = RESULT_COLUMNS + ["error", "frame"]
    df = pd.DataFrame([{c: r.get(c) for c in cols} for r in rows], columns=cols)
    for c in RESULT_COLUMNS:
        if c not in ("traverse", "camera", "success", "timestamp"):
            df[c] = pd.to_numeric(df[c], errors="coerce").astype("float64")
    df["success"] = df["success"].astype(bool)
    df["timestamp"] = df["timestamp"].astype("int64")
    df["error"] = df["error"].astype(object).where(df["error"].notna(), None)
    order = {c: k for k, c in enumerate(sorted(set(df["camera"]) - {GPNP}))}
    order[GPNP] = len(order)
    df = df.assign(_o=df["camera"].map(order)).sort_values(["timestamp", "_o"]).drop(columns="_o")
    return df.reset_index(drop=True)
