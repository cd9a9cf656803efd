"""Localization of a query traverse against the maps: single-camera PnP per image and
multi-camera generalized PnP per timestamp (the paper's Multi-cam GPnP baseline).

Per query image: the ``top_k`` map images of the same camera whose centres are nearest to the
frame's prior position (horizontal distance), 2D-2D matching (:mod:`placecam.matching`),
2D-3D correspondences through the map's tracks, then PnP + LO-RANSAC + refinement
(:mod:`placecam.pnp`). Per timestamp, all cameras' correspondences and the rig calibration
give one rig pose (``camera = "gpnp"`` rows).

Prior: the frame's GNSS record (``records_gnss.txt``). A dataset without any GNSS record falls
back to the ground-truth positions of its trajectories (an oracle prior; a warning says so),
with ``conf["prior"] = "pose"`` forcing that. A frame without a prior fails with that reason;
a dataset with neither GNSS nor poses is an :class:`InputError`.

Deploy mode (``selection=selection.json``, read by :mod:`placecam.deploy`): each frame is
assigned to its place from its prior, and only the place's chosen camera is localized (no GPnP
rows).

Outputs: the results table ``out_results`` (DESIGN.md schema + ``error`` and ``frame``), and
kapture trajectories next to it (:mod:`placecam.kapture_results`), ``<stem>_kapture/<camera>/``
(and ``gpnp/`` with rigs.txt),
each a kapture dataset that ``kapture_evaluate.py`` scores against the query dataset. A
checkpoint ``<out_results>.partial.jsonl`` holds finished frames, so a killed run resumes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections import OrderedDict
from concurrent.futures import as_completed
from pathlib import Path

import numpy as np
import pandas as pd

from . import features as features_mod
from . import matching, pairs, pnp
from .deploy import assign_places, load_selection
from .errors import InputError, StageError
from .features import merge_conf, quiet_colmap
from .fileio import write_table
from .geometry import Pose, pose_errors
from .kapture_results import write_kapture_results
from .parallel import limit_blas_threads, one_blas_thread, process_pool
from .results import GPNP, RESULT_COLUMNS, failure_row, validate_results

log = logging.getLogger(__name__)

default_conf: dict = {
    "top_k": 8,  # map images retrieved per query image (8 vs 3: +8 points of recall for a
    # front camera facing a blank wall on the synthetic urban street, for ~3 ms)
    "prior": "auto",  # "auto" (GNSS, else ground-truth positions), "gnss" or "pose"
    "bridge_gnss_gaps": True,  # a frame without a fix takes the fix interpolated in time (odometry)
    "prior_dims": 2,  # retrieval distance over x, y (2) or x, y, z (3)
    "matching": dict(matching.default_conf),
    "pnp": dict(pnp.default_conf),
    "gpnp": {**pnp.default_conf, "estimator": "poselib"},
    "features": dict(features_mod.default_conf),  # for query images not in the features file
    "cache_size": 256,  # map images whose descriptors a worker keeps in memory
}


def _merge(conf: dict | None) -> dict:
    conf = dict(conf or {})
    out = merge_conf({k: v for k, v in default_conf.items() if not isinstance(v, dict)},
                     {k: v for k, v in conf.items() if not isinstance(default_conf.get(k), dict)})
    for k, v in default_conf.items():
        if isinstance(v, dict):
            out[k] = merge_conf(v, conf.get(k))
    return out


# --------------------------------------------------------------------------------------------
# Maps


class CameraMap:
    """The map images of one camera: centres, keypoint -> 3D point row, descriptors (lazy)."""

    def __init__(self, model_dir: Path, camera: str, names: list[str], centers: np.ndarray,
                 p3d_idx: list[np.ndarray], points3D: np.ndarray, features_h5: Path,
                 cache_size: int):
        self.model_dir = model_dir
        self.camera = camera
        self.names = names
        self.centers = np.asarray(centers, np.float64).reshape(-1, 3)
        self.p3d_idx = p3d_idx
        self.points3D = points3D
        self.features_h5 = features_h5
        self._cache: OrderedDict[str, np.ndarray] = OrderedDict()
        self._cache_size = cache_size
        self._h5 = None

    def close(self) -> None:
        if self._h5 is not None:
            self._h5.close()
            self._h5 = None

    def descriptors(self, k: int) -> np.ndarray:
        name = self.names[k]
        d = self._cache.get(name)
        if d is not None:
            self._cache.move_to_end(name)
            return d
        if self._h5 is None:
            import h5py

            self._h5 = h5py.File(self.features_h5, "r")
        if name not in self._h5 or "descriptors" not in self._h5[name]:
            raise StageError("no features for map image", self.features_h5, name)
        d = matching.normalize_descriptors(self._h5[name]["descriptors"][()])
        self._cache[name] = d
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return d


def map_names(maps_dir: Path) -> tuple[str, dict[str, str]]:
    """(mode, camera -> model folder name) from ``maps_dir/stats.json`` (or the folders)."""
    stats_path = maps_dir / "stats.json"
    if stats_path.exists():
        st = json.loads(stats_path.read_text())
        mode = st.get("mode", "per_camera")
        if mode == "joint":
            return mode, {c: "joint" for c in st.get("cameras", [])}
        return mode, {c: c for c in st.get("maps", {})}
    if not maps_dir.is_dir():
        raise InputError("maps folder not found (run `placecam map` first)", maps_dir)
    return "per_camera", {p.name: p.name for p in sorted(maps_dir.iterdir())
                          if (p / "index.h5").exists() or (p / "images.bin").exists()}


def _ensure_index(model_dir: Path) -> Path:
    """``index.h5`` of a model folder, (re)built from the COLMAP model when missing or old."""
    import h5py

    from .mapping import INDEX_VERSION, write_index

    idx = model_dir / "index.h5"
    if idx.exists():
        with h5py.File(idx, "r") as f:
            if f.attrs.get("version") == INDEX_VERSION:
                return idx
    if not (model_dir / "images.bin").exists() and not (model_dir / "images.txt").exists():
        raise InputError("no COLMAP model here", model_dir)
    import pycolmap

    write_index(pycolmap.Reconstruction(str(model_dir)), idx)
    return idx


def load_maps(maps_dir: Path, cameras: list[str], camera_of_name, features_h5: Path,
              cache_size: int = 256) -> dict[str, CameraMap]:
    """A :class:`CameraMap` per camera; raises a clear error for a missing or empty map."""
    import h5py

    mode, folders = map_names(maps_dir)
    out = {}
    loaded: dict[str, dict] = {}
    for cam in cameras:
        if cam not in folders:
            raise InputError(f"no map for camera {cam} (maps: {sorted(folders)}); build it with "
                             "`placecam map` or leave the camera out", maps_dir)
        folder = folders[cam]
        if folder not in loaded:
            with h5py.File(_ensure_index(maps_dir / folder), "r") as f:
                loaded[folder] = {k: f[k][()] for k in ("names", "centers", "offsets",
                                                        "p3d_rows", "points3D")}
        d = loaded[folder]
        names_all = [n.decode() if isinstance(n, bytes) else str(n) for n in d["names"]]
        sel = [i for i, n in enumerate(names_all) if camera_of_name(n) == cam]
        xyz = d["points3D"]
        if not sel or len(xyz) == 0:
            raise StageError(f"the map of camera {cam} is empty ({len(sel)} images, "
                             f"{len(xyz)} 3D points)", maps_dir / folder)
        off, rows = d["offsets"], d["p3d_rows"]
        out[cam] = CameraMap(maps_dir / folder, cam, [names_all[i] for i in sel],
                             d["centers"][sel], [rows[off[i]:off[i + 1]] for i in sel], xyz,
                             features_h5, cache_size)
    return out


# --------------------------------------------------------------------------------------------
# Worker state and per-frame work

_STATE: dict = {}
_PRELOADED: dict = {}


def _init_worker(state: dict, maps: dict | None = None) -> None:
    quiet_colmap()
    limit_blas_threads(1)
    import pycolmap

    pycolmap.set_random_seed(int(state["conf"]["pnp"]["seed"]))
    st = dict(state)
    if maps is None and _PRELOADED.get("key") == state.get("key"):
        maps = _PRELOADED.get("maps")  # inherited from the parent by a forked worker
    st["maps"] = maps or load_maps(st["maps_dir"], st["map_cameras"], st["camera_of_name"].get,
                                   st["mapping_features"], st["conf"]["cache_size"])
    st["_qh5"] = None
    _STATE.clear()
    _STATE.update(st)


def _close_state() -> None:
    """Close the HDF5 files the in-process worker state holds, and drop the state."""
    for m in (_STATE.get("maps") or {}).values():
        m.close()
    if _STATE.get("_qh5") is not None:
        _STATE["_qh5"].close()
    _STATE.clear()


def _query_features(name: str, path: Path) -> dict:
    st = _STATE
    if st["query_features"] is not None and name in st["query_names"]:
        if st["_qh5"] is None:
            import h5py

            st["_qh5"] = h5py.File(st["query_features"], "r")
        return features_mod.read_features(st["_qh5"], name)
    return features_mod.extract_image(path, st["conf"]["features"])


def correspondences(feats: dict, cmap: CameraMap, prior_xy: np.ndarray, conf: dict):
    """2D-3D correspondences of a query image: (points2D [N x 2], points3D [N x 3], kp indices)."""
    dims = int(conf["prior_dims"])
    top = pairs.nearest_images(prior_xy[:dims], cmap.centers[:, :dims], int(conf["top_k"]))
    dq = matching.normalize_descriptors(feats["descriptors"])
    pairs_2d3d = []
    for k in top:
        m = matching.match_descriptors(dq, cmap.descriptors(int(k)), conf["matching"],
                                       normalized=True)
        if len(m) == 0:
            continue
        p = cmap.p3d_idx[int(k)][m[:, 1]]
        ok = p >= 0
        pairs_2d3d.append(np.stack([m[ok, 0], p[ok]], 1))
    if not pairs_2d3d:
        return np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, np.int64)
    u = np.unique(np.concatenate(pairs_2d3d), axis=0)  # unique (keypoint, 3D point) pairs
    return feats["keypoints"][u[:, 0]].astype(np.float64), cmap.points3D[u[:, 1]], u[:, 0]


def _errors(pose_est: Pose, cam: str, job: dict, frame_mode: str) -> tuple[float, float, str]:
    """(t_err, r_err, frame) of a camera estimate, on the rig pose when possible."""
    cfr = _STATE["cam_from_rig"].get(cam)
    gt_rig = job.get("gt_rig")
    if frame_mode == "rig" and cfr is not None and gt_rig is not None:
        est = cfr.inverse() * pose_est
        te, re = pose_errors(est.qvec, est.tvec, gt_rig.qvec, gt_rig.tvec)
        return float(te[0]), float(re[0]), "rig"
    gt = job["gt_cam"].get(cam)
    if gt is None:
        return np.nan, np.nan, "camera" if frame_mode == "camera" or cfr is None else "rig"
    te, re = pose_errors(pose_est.qvec, pose_est.tvec, gt.qvec, gt.tvec)
    return float(te[0]), float(re[0]), "camera"


def _pose_cols(p: Pose) -> dict:
    return dict(zip(["qw", "qx", "qy", "qz", "tx", "ty", "tz"],
                    [*map(float, p.qvec), *map(float, p.tvec)], strict=True))


def localize_frame(job: dict) -> list[dict]:
    """Rows of one timestamp: one per camera in ``job["cameras"]`` (+ gpnp if asked)."""
    st = _STATE
    conf = st["conf"]
    trav, ts = st["traverse"], job["timestamp"]
    frame_mode = st["frame"]
    rows, corr = [], {}
    want_gt = job.get("gt_rig") is not None or bool(job["gt_cam"])
    for cam in job["cameras"]:
        t0 = time.perf_counter()
        if job.get("fail_reason"):
            rows.append(failure_row(trav, ts, cam, error=job["fail_reason"]))
            continue
        name = job["images"].get(cam)
        if name is None:
            rows.append(failure_row(trav, ts, cam, error=f"no image of camera {cam} in this frame"))
            continue
        try:
            feats = _query_features(name, Path(job["paths"][cam]))
        except Exception as exc:
            rows.append(failure_row(trav, ts, cam, error=f"{name}: {exc}",
                                    runtime_s=time.perf_counter() - t0))
            continue
        p2, p3, _ = correspondences(feats, st["maps"][cam], job["prior"], conf)
        camera = st["cameras"][cam]
        est = pnp.estimate_pose(p2, p3, camera, conf["pnp"])
        dt = time.perf_counter() - t0
        corr[cam] = (p2, p3, dt, len(feats["keypoints"]))
        stats = dict(num_keypoints=len(feats["keypoints"]), num_matches_3d=len(p2),
                     num_inliers=est.num_inliers, inlier_ratio=est.inlier_ratio, runtime_s=dt)
        if not est.success:
            rows.append(failure_row(trav, ts, cam, error=est.reason, **stats))
            continue
        row = {"traverse": trav, "timestamp": ts, "camera": cam, "success": True,
               **_pose_cols(est.pose), **stats, "error": None}
        te, re, fr = _errors(est.pose, cam, job, frame_mode)
        row.update(t_err_m=te, r_err_deg=re, frame=fr)
        rows.append(row)
    if job.get("gpnp"):
        rows.append(_gpnp_row(job, corr, want_gt))
    for r in rows:
        r.setdefault("error", None)
        r.setdefault("frame", frame_mode)
    return rows


def _gpnp_row(job: dict, corr: dict, want_gt: bool) -> dict:
    st = _STATE
    trav, ts = st["traverse"], job["timestamp"]
    cams = [c for c in sorted(corr) if c in st["cam_from_rig"]]
    t0 = time.perf_counter()
    if not cams:
        return failure_row(trav, ts, GPNP, error=job.get("fail_reason") or
                           "no camera with 2D-3D correspondences", frame="rig")
    est = pnp.estimate_generalized_pose(
        [corr[c][0] for c in cams], [corr[c][1] for c in cams],
        [st["cam_from_rig"][c] for c in cams], [st["cameras"][c] for c in cams],
        st["conf"]["gpnp"])
    dt = time.perf_counter() - t0 + sum(corr[c][2] for c in cams)
    stats = dict(num_keypoints=int(sum(corr[c][3] for c in cams)), num_matches_3d=int(sum(len(corr[c][0]) for c in cams)),
                 num_inliers=est.num_inliers, inlier_ratio=est.inlier_ratio, runtime_s=dt,
                 frame="rig")
    if not est.success:
        return failure_row(trav, ts, GPNP, error=est.reason, **stats)
    row = {"traverse": trav, "timestamp": ts, "camera": GPNP, "success": True,
           **_pose_cols(est.pose), **stats, "error": None}
    gt = job.get("gt_rig")
    if gt is not None:
        te, re = pose_errors(est.pose.qvec, est.pose.tvec, gt.qvec, gt.tvec)
        row.update(t_err_m=float(te[0]), r_err_deg=float(re[0]))
    else:
        row.update(t_err_m=np.nan, r_err_deg=np.nan)
    return row


def _run_local(job: dict) -> list[dict]:
    return localize_frame(job)


# --------------------------------------------------------------------------------------------
# Main


def _priors(query, conf: dict) -> tuple[np.ndarray, str]:
    gnss = query.gnss_positions()
    gt = query.frame_positions()
    mode = conf["prior"]
    has_gnss = np.isfinite(gnss).all(1).any()
    has_gt = np.isfinite(gt).all(1).any()
    if mode == "auto":
        mode = "gnss" if has_gnss else "pose"
        if mode == "pose":
            if not has_gt:
                raise InputError("the query has no prior: no GNSS records (records_gnss.txt) "
                                 "and no poses (trajectories.txt)", query.root)
            log.warning("%s: no GNSS records; using the ground-truth positions as the retrieval "
                        "prior (oracle prior)", query.root)
    if mode == "gnss":
        if not has_gnss:
            raise InputError("prior='gnss' but the query has no GNSS records", query.root)
        if conf.get("bridge_gnss_gaps", True):
            from .frames import bridge_prior_gaps

            gnss = bridge_prior_gaps(np.array([f.timestamp for f in query.frames]), gnss)
        return gnss, "gnss"
    if mode == "pose":
        if not has_gt:
            raise InputError("prior='pose' but the query has no poses", query.root)
        return gt, "pose"
    raise InputError(f"unknown prior {mode!r} (auto, gnss or pose)", "conf")


def _conf_hash(conf: dict, extra: dict) -> str:
    s = json.dumps({"conf": conf, **extra}, sort_keys=True, default=str)
    return hashlib.sha1(s.encode()).hexdigest()[:16]


def _read_checkpoint(path: Path, key: str) -> dict[int, list[dict]]:
    done: dict[int, list[dict]] = {}
    if not path.exists():
        return done
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    if not lines:
        return done
    try:
        if json.loads(lines[0]).get("key") != key:
            log.warning("%s: written with another configuration; starting over", path)
            return {}
    except json.JSONDecodeError:
        return {}
    for line in lines[1:]:
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:  # a torn last line of a killed run
            continue
        done[int(rec["timestamp"])] = rec["rows"]
    return done


@one_blas_thread
def main(
    maps_dir: str | Path,
    mapping_dir: str | Path,
    query_dir: str | Path,
    query_features_h5: str | Path | None,
    mapping_features_h5: str | Path,
    out_results: str | Path,
    conf: dict | None = None,
    selection: str | Path | None = None,
    workers: int = 1,
    gpnp: bool = True,
    frame: str = "rig",
    cameras: list[str] | None = None,
    progress: bool = True,
    write_kapture: bool = True,
    timestamps: list[int] | None = None,
) -> Path:
    """Localize every image of the kapture traverse ``query_dir`` against ``maps_dir``.

    ``query_features_h5``: features of the query images (:func:`placecam.features.main`);
    images not in it (or None) are extracted on the fly, which is what deploy mode wants.
    ``selection``: a selection.json: localize only each frame's chosen camera (no gpnp rows).
    ``frame``: "rig" measures errors on the vehicle (rig) pose, "camera" on the camera's pose.
    ``cameras``: localize only these; ``timestamps``: only these frames.
    Writes ``out_results`` (.parquet or .csv) and ``<stem>_kapture/``; returns ``out_results``.
    """
    import pycolmap
    from tqdm import tqdm

    from .kapture_io import read_traverse

    conf = _merge(conf)
    if frame not in ("rig", "camera"):
        raise InputError(f"frame must be 'rig' or 'camera', got {frame!r}", "frame")
    maps_dir, out_results = Path(maps_dir), Path(out_results)
    mapping_features_h5 = Path(mapping_features_h5)
    if not mapping_features_h5.exists():
        raise InputError("mapping features file not found", mapping_features_h5)
    query = read_traverse(query_dir)
    mapping = read_traverse(mapping_dir) if mapping_dir is not None else None
    cam_from_rig = dict(query.cam_from_rig or (mapping.cam_from_rig if mapping else {}))
    cams = sorted(cameras) if cameras else query.camera_names
    unknown = sorted(set(cams) - set(query.cameras))
    if unknown:
        raise InputError(f"unknown cameras {unknown}; the query has {query.camera_names}",
                         query_dir)
    sel = load_selection(selection) if selection is not None else None
    if sel is not None:
        gpnp = False
    if gpnp and not cam_from_rig:
        log.warning("%s: no rig calibration (rigs.txt): no gpnp rows", query_dir)
        gpnp = False
    if timestamps is not None:
        keep = {int(t) for t in timestamps}
        query.frames = [f for f in query.frames if f.timestamp in keep]
        if not query.frames:
            raise InputError("none of the given timestamps is in the query", query_dir)
    priors, prior_kind = _priors(query, conf)

    # Which camera each map image belongs to (joint maps hold several cameras).
    camera_of_name = {}
    if mapping is not None:
        for fr in mapping.frames:
            for c, n in fr.images.items():
                camera_of_name[n] = c

    qnames: set[str] = set()
    qf = Path(query_features_h5) if query_features_h5 is not None else None
    if qf is not None and qf.exists():
        import h5py

        with h5py.File(qf, "r") as f:
            qnames = {n for n, err in features_mod.list_images(f).items()}
    elif qf is not None:
        log.info("%s not found: query features are extracted on the fly", qf)
        qf = None

    chosen = None
    if sel is not None:
        ok = np.isfinite(priors).all(1)
        place_idx = np.full(len(priors), -1)
        if ok.any():
            place_idx[ok] = assign_places(sel, priors[ok])
        # A frame without a place (prior missing or off the route) uses the route-wide static
        # camera of a placecam selection, as the evaluation's policies do; a minimal selection
        # without one leaves the frame unlocalized (no row), with a warning.
        fallback = sel.get("global_static_camera")
        chosen = [sel["places"][i]["chosen_camera"] if i >= 0 else fallback for i in place_idx]
        n_off = int((place_idx < 0).sum())
        if n_off:
            log.warning("%s: %d frames have no place (prior missing or off the route): %s",
                        query_dir, n_off, f"they use the static camera {fallback}" if fallback
                        else "they get no row in deploy mode")
        unknown = sorted({c for c in chosen if c is not None} - set(query.cameras))
        if unknown:
            raise InputError(f"the selection chooses cameras {unknown} the query does not have",
                             selection)
    map_cams = sorted({c for c in chosen if c is not None} if chosen is not None else cams)
    # Fail early and clearly on missing or empty maps.
    maps = load_maps(maps_dir, map_cams, _NameCamera(camera_of_name).get, mapping_features_h5,
                     conf["cache_size"])

    jobs = []
    for i, fr in enumerate(query.frames):
        gt_rig = fr.rig_from_world
        if gt_rig is None and cam_from_rig and fr.cam_from_world:
            c0 = next((c for c in sorted(fr.cam_from_world) if c in cam_from_rig), None)
            if c0 is not None:
                gt_rig = cam_from_rig[c0].inverse() * fr.cam_from_world[c0]
        job_cams = [chosen[i]] if chosen is not None else [c for c in cams if c in fr.images]
        if chosen is not None and chosen[i] is None:
            job_cams = []
        reason = None
        if not np.isfinite(priors[i]).all():
            reason = f"no {prior_kind} prior for this frame"
        jobs.append({
            "timestamp": fr.timestamp, "cameras": job_cams, "images": dict(fr.images),
            "paths": {c: str(query.image_path(fr, c)) for c in fr.images},
            "prior": priors[i], "gt_rig": gt_rig, "gt_cam": dict(fr.cam_from_world),
            "gpnp": gpnp, "fail_reason": reason,
        })

    state = {
        "conf": conf, "maps_dir": maps_dir, "map_cameras": map_cams,
        "camera_of_name": _NameCamera(camera_of_name), "mapping_features": mapping_features_h5,
        "query_features": qf, "query_names": qnames, "traverse": query.name,
        "cameras": query.cameras, "cam_from_rig": cam_from_rig, "frame": frame,
    }
    key = _conf_hash(conf, {"maps": str(maps_dir.resolve()), "query": str(Path(query_dir).resolve()),
                            "selection": None if selection is None else str(selection),
                            "gpnp": gpnp, "frame": frame, "cameras": cams,
                            "timestamps": None if timestamps is None else sorted(timestamps)})
    state["key"] = key
    ckpt = out_results.with_name(out_results.name + ".partial.jsonl")
    done = _read_checkpoint(ckpt, key)
    todo = [j for j in jobs if j["timestamp"] not in done]
    out_results.parent.mkdir(parents=True, exist_ok=True)
    if not done:
        ckpt.write_text(json.dumps({"key": key}) + "\n", encoding="utf-8")
    log.info("%s: %d frames, %d to localize", query_dir, len(jobs), len(todo))
    bar = tqdm(total=len(todo), desc="localize", unit="frame", disable=not progress)
    with open(ckpt, "a", encoding="utf-8") as fh:

        def store(rows, ts):
            done[ts] = rows
            fh.write(json.dumps({"timestamp": int(ts), "rows": rows}, default=_json) + "\n")
            fh.flush()
            bar.update(1)

        if workers <= 1 or len(todo) < 2:
            _init_worker(state, maps)
            pycolmap.set_random_seed(int(conf["pnp"]["seed"]))
            try:
                for j in todo:
                    store(localize_frame(j), j["timestamp"])
            finally:
                _close_state()
        else:
            _PRELOADED.update(key=key, maps=maps)
            pool = process_pool(workers, _init_worker, (state,))
            try:
                futs = {pool.submit(_run_local, j): j["timestamp"] for j in todo}
                for fu in as_completed(futs):
                    store(fu.result(), futs[fu])
            finally:
                pool.shutdown(wait=True)  # close and join; never terminate (glog stack dumps)
                _PRELOADED.clear()
    bar.close()

    rows = [r for ts in sorted(done) for r in done[ts]]
    df = _to_frame(rows)
    has_gt = query.has_ground_truth()
    df = validate_results(df, out_results, require_errors=False)
    if not has_gt:
        df[["t_err_m", "r_err_deg"]] = df[["t_err_m", "r_err_deg"]].where(~df["success"], np.nan)
    write_table(df, out_results)
    if write_kapture:
        write_kapture_results(df, query, out_results.parent / f"{out_results.stem}_kapture")
    ckpt.unlink(missing_ok=True)
    return out_results


class _NameCamera:
    """Picklable name -> camera lookup: the mapping dataset's records, else the folder name."""

    def __init__(self, table):
        self.table = table

    def get(self, name: str):
        if isinstance(self.table, dict) and name in self.table:
            return self.table[name]
        return name.split("/", 1)[0]


def _json(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(type(o))


def _to_frame(rows: list[dict]) -> pd.DataFrame:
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
