"""Localize one frame (one timestamp of the rig): PnP per camera, generalized PnP over all.

With ``gpnp_variants`` and ``gpnp_subsets`` (docs/localization.md, "GPnP variants") a frame
gets more multi-camera rows, all from the cameras' correspondences gathered once: GPnP over
the cameras whose own PnP succeeded (``gpnp_alone``), GPnP refined with each camera's
correspondences weighted by its own PnP's inlier ratio (``gpnp_weighted``), and GPnP over each
camera subset of the given sizes (``gpnp-FL-SL``: :func:`subset_name`).

A :class:`FrameLocalizer` holds what every frame needs (the maps, the cameras and rig
calibration, the query features file) and turns a :class:`FrameJob` into result rows
(the :mod:`placecam.data.results` schema plus ``error`` and ``frame``). It is built once per
process from a picklable :class:`LocalizerContext`: in the calling process for one worker, in
each pool worker's initializer otherwise.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import features as features_mod
from ..data.dataset import Camera
from ..data.results import (
    GPNP,
    GPNP_ALONE,
    GPNP_WEIGHTED,
    failure_row,
    subset_name,
)
from ..utils.geometry import Pose, pose_errors
from . import matching, pairs, pnp
from .maps import CameraMap, NameCamera, load_maps


@dataclass
class LocalizerContext:
    """Everything a worker needs, by value or by path (no open files, no loaded maps)."""

    conf: dict
    maps_dir: Path
    map_cameras: list[str]
    camera_of_name: NameCamera
    mapping_features: Path
    query_features: Path | None
    query_names: set[str]
    traverse: str
    cameras: dict[str, Camera]
    cam_from_rig: dict[str, Pose]
    error_frame: str


@dataclass
class FrameJob:
    """One timestamp to localize: which cameras, their images, the prior and ground truth."""

    timestamp: int
    cameras: list[str]
    images: dict[str, str]
    paths: dict[str, str]
    prior: np.ndarray
    gt_rig: Pose | None
    gt_cam: dict[str, Pose] = field(default_factory=dict)
    gpnp: bool = False
    fail_reason: str | None = None
    candidates: dict[str, list[str]] = field(default_factory=dict)  # camera -> map images
    prior_kind: str | None = None  # which coarse prior served (the results' ``prior``)
    camera_prior: dict[str, str] = field(default_factory=dict)  # cameras served otherwise
    # Unsynchronized cameras (placecam.data.time_groups): each camera's own capture time
    # (empty: all at ``timestamp``), the rig ground truth at the capture time of each camera
    # taken at another time, and the rig's motion rig(t_c)_from_rig(t_ref) where known.
    image_timestamps: dict[str, int] = field(default_factory=dict)
    gt_rig_of: dict[str, Pose] = field(default_factory=dict)
    rig_motion: dict[str, Pose] = field(default_factory=dict)

    def taken_at(self, cam: str) -> int:
        """The capture time of camera ``cam``'s image."""
        return int(self.image_timestamps.get(cam, self.timestamp))


def correspondences(feats: dict, cmap: CameraMap, prior_xy: np.ndarray, conf: dict,
                    candidates: list[str] | None = None):
    """2D-3D correspondences of a query image: (points2D [N x 2], points3D [N x 3], kp indices).

    The query is matched with ``conf["matcher"]`` (``nn-ratio``, the default, as in earlier
    releases; a learned matcher needs the query's and the map's features to be of its
    extractor) to its ``candidates`` (map image names, from the coarse prior), or without
    them to the ``top_k`` map images nearest the prior position."""
    if candidates is not None:
        top = [cmap.row[n] for n in candidates if n in cmap.row]
    else:
        dims = int(conf["prior_dims"])
        top = pairs.nearest_images(prior_xy[:dims], cmap.centers[:, :dims], int(conf["top_k"]))
    if matching.resolve_matcher(conf, feats, "localize.matcher") == "nn-ratio":
        dq = matching.normalize_descriptors(feats["descriptors"])
        match = lambda k: matching.match_descriptors(  # noqa: E731
            dq, cmap.descriptors(k), conf["matching"], normalized=True)
    else:
        pm = matching.pair_matcher(conf, feats.get("extractor", "sift"), "localize.matcher")
        pq = pm.prepare(feats)
        match = lambda k: pm.match(pq, cmap.prepared(pm, k))  # noqa: E731
    pairs_2d3d, xyz = [], []
    for k in top:
        m = match(int(k))
        if len(m) == 0:
            continue
        ip = cmap.image_points(int(k))  # read on demand, kept in the map's LRU of images
        p = ip.rows[m[:, 1]]
        ok = p >= 0
        pairs_2d3d.append(np.stack([m[ok, 0], p[ok]], 1))
        xyz.append(ip.xyz_of(p[ok]))
    if not pairs_2d3d:
        return np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, np.int64)
    # Unique (keypoint, 3D point row) pairs, sorted; a row's xyz is the same from any image.
    u, first = np.unique(np.concatenate(pairs_2d3d), axis=0, return_index=True)
    p3 = np.concatenate(xyz)[first].reshape(-1, 3)
    return feats["keypoints"][u[:, 0]].astype(np.float64), p3, u[:, 0]


def size_mismatch(feats: dict, camera: Camera) -> str | None:
    """Why an image's features cannot be used with its camera's intrinsics (None: they can):
    an image of another size than sensors.txt gives would be localized with wrong intrinsics."""
    size = tuple(int(v) for v in feats.get("image_size", (0, 0)))
    if size == (0, 0) or size == (camera.width, camera.height):
        return None
    return (f"the image is {size[0]}x{size[1]} but sensors.txt gives camera {camera.name} "
            f"{camera.width}x{camera.height}")


def rig_ground_truth(fr, cam_from_rig: dict[str, Pose]) -> Pose | None:
    """The rig pose of a frame at its timestamp: its trajectory's, or derived from the pose of
    a camera taken at that time and the rig."""
    if fr.rig_from_world is not None or not cam_from_rig or not fr.cam_from_world:
        return fr.rig_from_world
    at = fr.image_timestamps
    c0 = next((c for c in sorted(fr.cam_from_world)
               if c in cam_from_rig and at.get(c, fr.timestamp) == fr.timestamp), None)
    return None if c0 is None else cam_from_rig[c0].inverse() * fr.cam_from_world[c0]


def camera_rig_ground_truth(fr, cam_from_rig: dict[str, Pose]) -> dict[str, Pose]:
    """Per camera of the frame taken at another time than its timestamp, the rig pose at the
    camera's own time: ``cam_from_rig^-1 * the camera's ground truth``."""
    return {c: cam_from_rig[c].inverse() * fr.cam_from_world[c]
            for c, t in fr.image_timestamps.items()
            if t != fr.timestamp and c in cam_from_rig and c in fr.cam_from_world}


def estimate_errors(pose_est: Pose, cam: str, cam_from_rig: dict[str, Pose], gt_rig: Pose | None,
                    gt_cam: dict[str, Pose], error_frame: str) -> tuple[float, float, str]:
    """(t_err m, r_err deg, frame) of camera ``cam``'s estimate ``cam_from_world``: on the rig
    pose (``cam_from_rig^-1 * estimate`` against ``gt_rig``) when ``error_frame`` is "rig" and
    the rig is known, else on the camera's own pose (NaN without ground truth)."""
    cfr = cam_from_rig.get(cam)
    if error_frame == "rig" and cfr is not None and gt_rig is not None:
        est = cfr.inverse() * pose_est
        te, re = pose_errors(est.qvec, est.tvec, gt_rig.qvec, gt_rig.tvec)
        return float(te[0]), float(re[0]), "rig"
    gt = gt_cam.get(cam)
    if gt is None:
        return np.nan, np.nan, "camera" if error_frame == "camera" or cfr is None else "rig"
    te, re = pose_errors(pose_est.qvec, pose_est.tvec, gt.qvec, gt.tvec)
    return float(te[0]), float(re[0]), "camera"


def pose_columns(p: Pose) -> dict:
    """The results table's pose columns (qw, qx, qy, qz, tx, ty, tz) of a pose."""
    return dict(zip(["qw", "qx", "qy", "qz", "tx", "ty", "tz"],
                    [*map(float, p.qvec), *map(float, p.tvec)], strict=True))


class FrameLocalizer:
    """Localizes frames against loaded maps; one per process."""

    def __init__(self, ctx: LocalizerContext, maps: dict[str, CameraMap] | None = None):
        self.ctx = ctx
        self.conf = ctx.conf
        self.maps = maps if maps is not None else load_maps(
            ctx.maps_dir, ctx.map_cameras, ctx.camera_of_name.get, ctx.mapping_features,
            ctx.conf["cache_size"])
        self._qh5 = None

    def close(self) -> None:
        """Close the HDF5 files this localizer opened."""
        for m in self.maps.values():
            m.close()
        if self._qh5 is not None:
            self._qh5.close()
            self._qh5 = None

    def query_features(self, name: str, path: Path) -> dict:
        """Features of a query image: from the features file, else extracted now."""
        ctx = self.ctx
        if ctx.query_features is not None and name in ctx.query_names:
            if self._qh5 is None:
                import h5py

                self._qh5 = h5py.File(ctx.query_features, "r")
            return features_mod.read_features(self._qh5, name)
        return features_mod.extract_image(path, self.conf["features"])

    def errors(self, pose_est: Pose, cam: str, job: FrameJob) -> tuple[float, float, str]:
        """(t_err, r_err, frame) of a camera estimate, on the rig pose when possible."""
        return estimate_errors(pose_est, cam, self.ctx.cam_from_rig,
                               job.gt_rig_of.get(cam, job.gt_rig), job.gt_cam,
                               self.ctx.error_frame)

    def localize(self, job: FrameJob) -> list[dict]:
        """Rows of one timestamp: one per camera in ``job.cameras`` (+ gpnp if asked)."""
        rows, corr = [], {}
        for cam in job.cameras:
            rows.append(self._camera_row(job, cam, corr))
        single = set(job.cameras)
        if job.gpnp:
            rows += self._multi_camera_rows(job, corr, {r["camera"]: r for r in rows})
        for r in rows:
            r.setdefault("error", None)
            r.setdefault("frame", self.ctx.error_frame)
            r["prior"] = job.camera_prior.get(r["camera"], job.prior_kind)
            if r["camera"] in single:
                r["image_timestamp"] = job.taken_at(r["camera"])
        return rows

    def _multi_camera_rows(self, job: FrameJob, corr: dict, single: dict[str, dict]) -> list[dict]:
        """The frame's GPnP rows: the variants of ``gpnp_variants`` (in the order all, alone,
        weighted) and one row per camera subset of each size in ``gpnp_subsets``."""
        variants = self.conf.get("gpnp_variants", ["all"])
        rows, full = [], None
        if "all" in variants or "weighted" in variants:
            full = self._gpnp_row(job, corr)
        if "all" in variants:
            rows.append(full[0])
        if "alone" in variants:
            ok = [c for c, r in single.items() if r["success"]]
            rows.append(self._gpnp_row(job, corr, ok, GPNP_ALONE)[0])
        if "weighted" in variants:
            ratio = {c: float(r["inlier_ratio"]) for c, r in single.items()}
            rows.append(self._weighted_row(job, corr, full, ratio))
        rig_cams = sorted(c for c in self.ctx.map_cameras if c in self.ctx.cam_from_rig)
        for k in sorted(set(self.conf.get("gpnp_subsets", []))):
            if k < len(rig_cams):  # the full set is "gpnp"
                rows += [self._gpnp_row(job, corr, list(s), subset_name(s))[0]
                         for s in itertools.combinations(rig_cams, k)]
        return rows

    def _camera_row(self, job: FrameJob, cam: str, corr: dict) -> dict:
        trav, ts = self.ctx.traverse, job.timestamp
        t0 = time.perf_counter()
        if job.fail_reason:
            return failure_row(trav, ts, cam, error=job.fail_reason)
        name = job.images.get(cam)
        if name is None:
            return failure_row(trav, ts, cam, error=f"no image of camera {cam} in this frame")
        try:
            feats = self.query_features(name, Path(job.paths[cam]))
        except Exception as exc:  # one unreadable image is a recorded failure, not a stop
            return failure_row(trav, ts, cam, error=f"{name}: {exc}",
                               runtime_s=time.perf_counter() - t0)
        bad_size = size_mismatch(feats, self.ctx.cameras[cam])
        if bad_size:
            return failure_row(trav, ts, cam, error=f"{name}: {bad_size}",
                               runtime_s=time.perf_counter() - t0)
        p2, p3, _ = correspondences(feats, self.maps[cam], job.prior, self.conf,
                                    job.candidates.get(cam))
        est = pnp.estimate_pose(p2, p3, self.ctx.cameras[cam], self.conf["pnp"])
        dt = time.perf_counter() - t0
        corr[cam] = (p2, p3, dt, len(feats["keypoints"]))
        stats = dict(num_keypoints=len(feats["keypoints"]), num_matches_3d=len(p2),
                     num_inliers=est.num_inliers, inlier_ratio=est.inlier_ratio, runtime_s=dt)
        if not est.success:
            return failure_row(trav, ts, cam, error=est.reason, **stats)
        row = {"traverse": trav, "timestamp": ts, "camera": cam, "success": True,
               **pose_columns(est.pose), **stats, "error": None}
        te, re, fr = self.errors(est.pose, cam, job)
        row.update(t_err_m=te, r_err_deg=re, frame=fr)
        return row

    def _gpnp_cameras(self, job: FrameJob, cams: list[str]) -> tuple[list[str], list[Pose], str]:
        """The cameras of a generalized PnP at the frame's timestamp, their ``cam_from_rig``
        there, and the row's ``sync``: a camera taken at another time t_c is moved to the
        frame's time t_ref with the rig's motion, ``cam_from_rig * rig(t_c)_from_rig(t_ref)``
        ("interpolated"), or left out where the rig trajectory does not give it
        ("exact_only"); "exact" when every camera was taken at the frame's timestamp."""
        rig = self.ctx.cam_from_rig
        use, cfr, moved, dropped = [], [], False, False
        for c in cams:
            if job.taken_at(c) == job.timestamp:
                use.append(c)
                cfr.append(rig[c])
            elif c in job.rig_motion:
                use.append(c)
                cfr.append(rig[c] * job.rig_motion[c])
                moved = True
            else:
                dropped = True
        return use, cfr, "interpolated" if moved else "exact_only" if dropped else "exact"

    def _gpnp_row(self, job: FrameJob, corr: dict, among: list[str] | None = None,
                  name: str = GPNP) -> tuple[dict, pnp.Estimate | None, list[str], list[Pose], float]:
        """A GPnP row over the cameras with correspondences (``among`` them; None: all), with
        its estimate, the cameras and ``cam_from_rig`` it used and its own time (s)."""
        ctx = self.ctx
        trav, ts = ctx.traverse, job.timestamp
        inside = (lambda c: c in ctx.cam_from_rig) if among is None else (
            lambda c: c in ctx.cam_from_rig and c in among)
        sync = self._gpnp_cameras(job, [c for c in job.cameras if inside(c)])[2]
        cams, cams_from_rig, _ = self._gpnp_cameras(job, [c for c in sorted(corr) if inside(c)])
        t0 = time.perf_counter()
        if not cams:
            why = ("no camera with 2D-3D correspondences" if sync != "exact_only" else
                   "no camera taken at the frame's timestamp has 2D-3D correspondences (the "
                   "others need a rig trajectory to be moved to it)")
            return (failure_row(trav, ts, name, error=job.fail_reason or why, frame="rig",
                                sync=sync), None, cams, cams_from_rig, 0.0)
        est = pnp.estimate_generalized_pose(
            [corr[c][0] for c in cams], [corr[c][1] for c in cams], cams_from_rig,
            [ctx.cameras[c] for c in cams], self.conf["gpnp"])
        own = time.perf_counter() - t0
        return self._gpnp_result(job, corr, name, est, cams, own, sync), est, cams, cams_from_rig, own

    def _gpnp_result(self, job: FrameJob, corr: dict, name: str, est: pnp.Estimate,
                     cams: list[str], own_s: float, sync: str) -> dict:
        """The row of a generalized estimate; its runtime includes its cameras' own times."""
        trav, ts = self.ctx.traverse, job.timestamp
        dt = own_s + sum(corr[c][2] for c in cams)
        stats = dict(num_keypoints=int(sum(corr[c][3] for c in cams)),
                     num_matches_3d=int(sum(len(corr[c][0]) for c in cams)),
                     num_inliers=est.num_inliers, inlier_ratio=est.inlier_ratio, runtime_s=dt,
                     frame="rig", sync=sync)
        if not est.success:
            return failure_row(trav, ts, name, error=est.reason, **stats)
        row = {"traverse": trav, "timestamp": ts, "camera": name, "success": True,
               **pose_columns(est.pose), **stats, "error": None}
        gt = job.gt_rig
        if gt is not None:
            te, re = pose_errors(est.pose.qvec, est.pose.tvec, gt.qvec, gt.tvec)
            row.update(t_err_m=float(te[0]), r_err_deg=float(re[0]))
        else:
            row.update(t_err_m=np.nan, r_err_deg=np.nan)
        return row

    def _weighted_row(self, job: FrameJob, corr: dict, full: tuple, ratio: dict[str, float]) -> dict:
        """GPnP weighted per camera by its own inlier ratio: the all-camera RANSAC pose refined
        with :func:`pnp.refine_generalized_pose_weighted` (its time counts the RANSAC's)."""
        row, est, cams, cams_from_rig, own = full
        if est is None or not est.success:
            return {**row, "camera": GPNP_WEIGHTED}
        t0 = time.perf_counter()
        ref = pnp.refine_generalized_pose_weighted(
            est.pose, [corr[c][0] for c in cams], [corr[c][1] for c in cams], cams_from_rig,
            [self.ctx.cameras[c] for c in cams], [ratio.get(c, 0.0) for c in cams],
            self.conf["gpnp"])
        own += time.perf_counter() - t0
        return self._gpnp_result(job, corr, GPNP_WEIGHTED, ref, cams, own, row["sync"])
