"""Localization of a query traverse against the maps: single-camera PnP per image and
multi-camera generalized PnP per timestamp (the paper's Multi-cam GPnP baseline).

Per query image: the ``top_k`` map images of the same camera whose centres are nearest to the
frame's prior position, 2D-2D matching, 2D-3D correspondences through the map's tracks, then
PnP + LO-RANSAC + refinement (:mod:`placecam.localization.frame`). Per timestamp, all cameras'
correspondences and the rig calibration give one rig pose (``camera = "gpnp"`` rows), and,
with ``gpnp_variants`` / ``gpnp_subsets``, the GPnP variants and camera subsets
(``gpnp_alone``, ``gpnp_weighted``, ``gpnp-FL-SL``; docs/localization.md, "GPnP variants").

Prior (:mod:`placecam.localization.priors`): GNSS, the datasets' global features, image
retrieval over the mapping features, or a pairs file; the ground truth only when asked for
(``prior = "oracle"``). It gives each frame a position and each image its candidate map
images. Deploy mode (a ``selection``): each frame is assigned to its place from its prior
position, and only the place's chosen camera is localized (no GPnP rows).

Cameras with their own timestamps (``time_tolerance_us``, :mod:`placecam.data.time_groups`):
the images within the tolerance of a frame's first timestamp are one frame at that timestamp;
GPnP moves each camera to it with the rig trajectory's motion (``sync`` of the gpnp rows).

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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from . import features as features_mod
from .data.dataset import Traverse
from .data.kapture_results import write_kapture_results
from .data.results import ERROR_FRAMES, GPNP, is_multi_camera, results_frame, validate_results
from .data.time_groups import group_frames, rig_motion
from .errors import InputError
from .features import quiet_colmap
from .localization import checkpoint, matching, pnp, priors, retrieval
from .localization.frame import (
    FrameJob,
    FrameLocalizer,
    LocalizerContext,
    camera_rig_ground_truth,
    rig_ground_truth,
)
from .localization.maps import CameraMap, MapImages, NameCamera, load_maps, map_images
from .utils.conf import merge_conf
from .utils.executor import Task, WorkerSetup, chunks, executor_spec, open_executor
from .utils.fileio import os_error, write_table
from .utils.fingerprint import identity
from .utils.parallel import limit_blas_threads, one_blas_thread, single_blas_thread

log = logging.getLogger(__name__)


default_conf: dict = {
    "top_k": 8,  # map images retrieved per query image (8 vs 3: +8 points of recall for a
    # front camera facing a blank wall on the synthetic urban street, for ~3 ms)
    # prior: auto, gnss, gnss+retrieval, global_features, retrieval, pairs or oracle; pairs,
    # global_features, rerank, consensus_m: see placecam.localization.priors
    **priors.default_conf,
    "retrieval": dict(retrieval.default_conf),  # the index built from the mapping features
    "bridge_gnss_gaps": True,  # a frame without a fix takes the fix interpolated in time (odometry)
    # cameras with their own timestamps: the images within this many microseconds of a frame's
    # first one are one frame (placecam.data.time_groups); 0: one frame per timestamp
    "time_tolerance_us": 0,
    "prior_dims": 2,  # retrieval distance over x, y (2) or x, y, z (3)
    # matcher, matching (nn-ratio's options), nn-mutual, lightglue, lighterglue, device, threads
    **matching.matcher_defaults(),
    "pnp": dict(pnp.default_conf),
    "gpnp": {**pnp.default_conf, "estimator": "poselib"},
    # GPnP rows per frame (docs/localization.md, "GPnP variants"): "all" (camera "gpnp"),
    # "alone" ("gpnp_alone": over the cameras whose own PnP succeeded), "weighted"
    # ("gpnp_weighted": each camera's correspondences weighted by its own inlier ratio)
    "gpnp_variants": ["all"],
    # camera subset sizes: [2, 3] adds a GPnP row per pair and triple ("gpnp-FL-SL")
    "gpnp_subsets": [],
    "features": dict(features_mod.default_conf),  # for query images not in the features file
    "cache_size": 256,  # map images whose descriptors and 3D points a worker keeps in memory
}


def check_gpnp_conf(conf: dict, where: str = "localize") -> None:
    """``gpnp_variants``: a list of distinct values of "all", "alone", "weighted";
    ``gpnp_subsets``: a list of distinct integers >= 2 (subset sizes)."""
    from .data.results import GPNP_VARIANTS

    v = conf.get("gpnp_variants", ["all"])
    if not isinstance(v, (list, tuple)) or len(set(map(str, v))) != len(v) or any(
            x not in GPNP_VARIANTS for x in v):
        raise InputError(f"must be a list of distinct values of {', '.join(GPNP_VARIANTS)}, "
                         f"got {v!r}", f"{where}.gpnp_variants")
    k = conf.get("gpnp_subsets", [])
    if not isinstance(k, (list, tuple)) or len(set(map(str, k))) != len(k) or any(
            isinstance(x, bool) or not isinstance(x, int) or x < 2 for x in k):
        raise InputError(f"must be a list of distinct subset sizes (integers >= 2), got {k!r}",
                         f"{where}.gpnp_subsets")


@dataclass
class Plan:
    """What :func:`run` localizes and :func:`assemble` writes: jobs, their context, outputs."""

    query: Traverse
    jobs: list[FrameJob]
    context: LocalizerContext
    maps: dict[str, CameraMap]
    key: str
    out: Path
    prior: priors.Prior | None = None
    map_images: MapImages | None = None

    @property
    def checkpoint_path(self) -> Path:
        return self.out.with_name(self.out.name + ".partial.jsonl")

    @property
    def prior_path(self) -> Path:
        """The table of each query image's candidate map images (for retrieval recall)."""
        return self.out.with_name(f"{self.out.stem}_prior{self.out.suffix}")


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


def _query_feature_names(path: Path | None) -> tuple[Path | None, dict[str, str | None]]:
    """The query features file (None: extract on the fly) and its images -> the image file's
    identity they were extracted from (``source``; None in files without one)."""
    if path is None:
        return None, {}
    if not path.exists():
        log.info("%s not found: query features are extracted on the fly", path)
        return None, {}
    import h5py

    with h5py.File(path, "r") as f:
        return path, {n: (str(f[n].attrs["source"]) if "source" in f[n].attrs else None)
                      for n in features_mod.list_images(f)}


def _check_query_sources(path: Path | None, sources: dict[str, str | None], query: Traverse,
                         cams: list[str]) -> None:
    """Every query image the features file holds was extracted from that very image file (its
    size and modification time, :func:`placecam.features.image_source`; one stat per image):
    another traverse's features file with the same image names (synthetic traverses share
    ``FL/004512.jpg``) is refused, never localized. An image without a stored source (older
    files, imported features) or without an image file to compare is not checked."""
    if path is None:
        return
    bad = []
    for fr in query.frames:
        for cam, name in sorted(fr.images.items()):
            stored = sources.get(name)
            if cam not in cams or stored is None:
                continue
            img = query.image_path(fr, cam)
            now = features_mod.image_source(img)
            if now != stored and now != "missing" and not now.startswith("unreadable"):
                bad.append((name, img, stored, now))
    if bad:
        name, img, stored, now = bad[0]
        more = f" (and {len(bad) - 1} more query images)" if len(bad) > 1 else ""
        raise InputError(
            f"its features were extracted from another file: stored source {stored} "
            f"(size:mtime_ns), but the query image {img} is {now}{more}; give the query's own "
            f"features (placecam features -t {query.root} -o <file>)", path, name)


def _jobs(query: Traverse, cams: list[str], chosen, prior: priors.Prior, gpnp: bool,
          cam_from_rig: dict, maps: MapImages) -> list[FrameJob]:
    jobs = []
    for i, fr in enumerate(query.frames):
        if chosen is not None:
            job_cams = [chosen[i]] if chosen[i] is not None else []
        else:
            job_cams = [c for c in cams if c in fr.images]
        pos = prior.positions[i]
        reason = None if np.isfinite(pos).all() else f"no {prior.kind} prior for this frame"
        cands = {c: [maps.names[r] for r in rows] for c, rows in prior.candidates[i].items()
                 if c in job_cams}
        jobs.append(FrameJob(
            timestamp=fr.timestamp, cameras=job_cams, images=dict(fr.images),
            paths={c: str(query.image_path(fr, c)) for c in fr.images}, prior=pos,
            gt_rig=rig_ground_truth(fr, cam_from_rig), gt_cam=dict(fr.cam_from_world),
            gpnp=gpnp, fail_reason=reason, candidates=cands, prior_kind=prior.kind,
            camera_prior={c: prior.kind_of(c) for c in job_cams if prior.kind_of(c) != prior.kind},
            image_timestamps=dict(fr.image_timestamps),
            gt_rig_of=camera_rig_ground_truth(fr, cam_from_rig), rig_motion=rig_motion(fr)))
    return jobs


class _QueryDescriptors:
    """Descriptors of query images for the image-based priors: from the query features file,
    else extracted now (with the localization's features configuration)."""

    def __init__(self, path: Path | None, names: set[str], conf: dict):
        self.path, self.names, self.conf, self._h5 = path, names, conf, None

    def __call__(self, name: str, image_path: str) -> np.ndarray | None:
        if self.path is not None and name in self.names:
            if self._h5 is None:
                import h5py

                self._h5 = h5py.File(self.path, "r")
            g = self._h5[name]  # the descriptors only: one read (no descriptors: it failed)
            return g["descriptors"][()] if "descriptors" in g else None
        try:
            return features_mod.extract_image(image_path, self.conf)["descriptors"]
        except (OSError, ValueError) as exc:
            log.warning("%s: no descriptors for the prior: %s", name, exc)
            return None

    def close(self) -> None:
        if self._h5 is not None:
            self._h5.close()
            self._h5 = None


def _frame_priors(query: Traverse, maps: MapImages, conf: dict, mapping_dir: Path | None,
                  mapping_features: Path, qf: Path | None, qnames: set[str], out: Path
                  ) -> priors.Prior:
    qd = _QueryDescriptors(qf, qnames, conf["features"])
    try:
        with single_blas_thread():  # small products: one BLAS thread is faster when busy
            return priors.frame_priors(query, priors.PriorInputs(
                maps=maps, mapping_features=mapping_features,
                mapping_dir=mapping_dir, index_path=out.parent / "retrieval_index.h5",
                query_descriptors=qd), conf)
    finally:
        qd.close()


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
    """Read and check every input and build one :class:`FrameJob` per query frame (the
    images within ``conf["time_tolerance_us"]`` of each other one frame; ``timestamps`` are
    the frames' reference timestamps)."""
    from .data.kapture_io import read_traverse

    if error_frame not in ERROR_FRAMES:
        raise InputError(f"must be 'rig' or 'camera', got {error_frame!r}", "error_frame")
    if not mapping_features.exists():
        raise InputError("mapping features file not found", mapping_features)
    query = group_frames(read_traverse(query_dir), conf["time_tolerance_us"],
                         "localize.time_tolerance_us")
    mapping = read_traverse(mapping_dir) if mapping_dir is not None else None
    cam_from_rig = dict(query.cam_from_rig or (mapping.cam_from_rig if mapping else {}))
    cams = _check_cameras(cameras, query)
    gpnp = gpnp and selection is None
    if gpnp and not set(cams) & set(cam_from_rig):
        log.warning("%s: no rig calibration of its cameras (rigs.txt): no gpnp rows", query_dir)
        gpnp = False
    if timestamps is not None:
        keep = {int(t) for t in timestamps}
        query.frames = [f for f in query.frames if f.timestamp in keep]
        if not query.frames:
            raise InputError("none of the given timestamps is in the query", query_dir)
    # Which camera each map image belongs to (joint maps hold several cameras).
    names = NameCamera({n: c for fr in (mapping.frames if mapping else [])
                        for c, n in fr.images.items()})
    qf, sources = _query_feature_names(query_features)
    _check_query_sources(qf, sources, query, cams)
    qnames = set(sources)
    mimages = map_images(maps_dir, cams, names.get)  # every query camera served, or an error
    prior = _frame_priors(query, mimages, conf, mapping_dir, mapping_features, qf, qnames, out)
    chosen = (_deploy_cameras(selection, query, prior.positions) if selection is not None
              else None)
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
        "mapping": None if mapping_dir is None else identity(mapping_dir),
        "pairs": identity(conf["pairs"]) if conf.get("pairs") else None,
        "query_features": identity(qf) if qf is not None else None,
        "mapping_features": identity(mapping_features),
        "selection": None if selection is None else identity(selection), "gpnp": gpnp,
        "frame": error_frame, "cameras": cams,
        "timestamps": None if timestamps is None else sorted(timestamps)})
    jobs = _jobs(query, cams, chosen, prior, gpnp, cam_from_rig, mimages)
    return Plan(query, jobs, ctx, maps, key, out, prior, mimages)


FRAMES_PER_TASK = 4  # frames per task (benchmarks/results/executor.md: the chunk size measured)


def _build_localizer(ctx: LocalizerContext, maps: dict[str, CameraMap] | None) -> FrameLocalizer:
    """A worker's localizer: its maps loaded once (``maps``: already loaded, shared)."""
    import pycolmap

    quiet_colmap()
    limit_blas_threads(1)
    pycolmap.set_random_seed(int(ctx.conf["pnp"]["seed"]))
    return FrameLocalizer(ctx, maps)


def _localize_chunk(loc: FrameLocalizer, jobs: list[FrameJob]) -> list[tuple[int, list[dict]]]:
    """(timestamp, rows) of each frame of a chunk."""
    return [(j.timestamp, loc.localize(j)) for j in jobs]


def _tasks(todo: list[FrameJob], chunk: int) -> list[Task]:
    return [Task(name=", ".join(n for j in c for n in j.images.values()) or str(c[0].timestamp),
                 fn=_localize_chunk, args=(c,), size=len(c)) for c in chunks(todo, chunk)]


def run(p: Plan, workers: int = 1, progress: bool = True, *, executor: str | None = None,
        scheduler: str | None = None, chunk: int = FRAMES_PER_TASK) -> dict[int, list[dict]]:
    """Localize every job not yet in the checkpoint; returns rows per timestamp (all jobs).

    ``executor``: "local" (this process, or a pool of ``workers``) or "dask" (``scheduler``,
    or a LocalCluster of ``workers``), ``chunk`` frames per task
    (:mod:`placecam.utils.executor`). Finished frames go to the checkpoint as they complete,
    whichever worker ran them, so a killed run resumes under either executor."""
    from tqdm import tqdm

    spec = executor_spec(executor, scheduler, workers)
    ckpt = p.checkpoint_path
    done = checkpoint.read_checkpoint(ckpt, p.key)
    todo = [j for j in p.jobs if j.timestamp not in done]
    if not done:
        checkpoint.start_checkpoint(ckpt, p.key)
    log.info("%s: %d frames, %d to localize", p.query.root, len(p.jobs), len(todo))
    setup = WorkerSetup("localize", _build_localizer, (p.context, None), (p.context, p.maps))
    pooled = spec.kind == "dask" or (workers > 1 and len(todo) >= 2)
    tasks = _tasks(todo, chunk if pooled else 1)  # in this process: checkpointed per frame
    bar = tqdm(total=len(todo), desc="localize", unit="frame", disable=not progress)
    try:
        # The workers start before the checkpoint is opened: none holds a file of the parent's.
        with open_executor(spec, setup, len(todo)) as ex, open(ckpt, "a", encoding="utf-8") as fh:
            for _, res in ex.completed(tasks):
                for ts, rows in res:
                    done[ts] = rows
                    fh.write(checkpoint.checkpoint_line(ts, rows))
                fh.flush()
                bar.update(len(res))
    except OSError as exc:  # disk full, read-only: what is in the checkpoint is kept
        raise os_error(exc, ckpt) from exc
    finally:
        bar.close()  # before any error line
    return done


def assemble(p: Plan, done: dict[int, list[dict]], write_kapture: bool = True) -> pd.DataFrame:
    """The results table of every frame, written to ``p.out`` (+ kapture trajectories)."""
    rows = [r for ts in sorted(done) for r in done[ts]]
    df = validate_results(results_frame(rows), p.out, require_errors=False)
    if not p.query.has_ground_truth():
        df[["t_err_m", "r_err_deg"]] = df[["t_err_m", "r_err_deg"]].where(~df["success"], np.nan)
    write_table(df, p.out)
    if p.prior is not None and p.map_images is not None:
        write_table(priors.prior_table(p.query, p.prior, p.map_images), p.prior_path)
    if write_kapture:  # the cameras and "gpnp" (the variants' and subsets' rows: the table)
        kept = df[~df["camera"].map(is_multi_camera) | (df["camera"] == GPNP)]
        write_kapture_results(kept, p.query, p.out.parent / f"{p.out.stem}_kapture")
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
    executor: str | None = None, scheduler: str | None = None,
) -> pd.DataFrame:
    """Localize every image of the kapture traverse ``query_dir`` against ``maps_dir``.

    ``query_features``: features of the query images (:func:`placecam.features.extract`);
    images not in it (or None) are extracted on the fly, which is what deploy mode wants.
    ``selection``: a selection.json: localize only each frame's chosen camera (no gpnp rows).
    ``error_frame``: "rig" measures errors on the vehicle (rig) pose, "camera" on the camera's.
    ``cameras``: localize only these; ``timestamps``: only these frames. ``executor``,
    ``scheduler``: where the frames run (:func:`run`).
    Writes ``out`` (.parquet or .csv) and ``<stem>_kapture/``; returns the results table.
    """
    conf = merge_conf(default_conf, conf, "localize")
    check_gpnp_conf(conf)
    executor_spec(executor, scheduler, workers)  # a bad setting fails before any work
    pl = plan(maps_dir=Path(maps_dir), mapping_dir=None if mapping_dir is None else Path(mapping_dir),
              query_dir=Path(query_dir), mapping_features=Path(mapping_features),
              query_features=None if query_features is None else Path(query_features),
              out=Path(out), conf=conf, selection=None if selection is None else Path(selection),
              gpnp=gpnp, error_frame=error_frame, cameras=cameras, timestamps=timestamps)
    return assemble(pl, run(pl, workers, progress, executor=executor, scheduler=scheduler),
                    write_kapture)
