"""Localize one frame (one timestamp of the rig): PnP per camera, generalized PnP over all.

A :class:`FrameLocalizer` holds what every frame needs (the maps, the cameras and rig
calibration, the query features file) and turns a :class:`FrameJob` into result rows
(the :mod:`placecam.data.results` schema plus ``error`` and ``frame``). It is built once per
process from a picklable :class:`LocalizerContext`: in the calling process for one worker, in
each pool worker's initializer otherwise.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import features as features_mod
from ..data.dataset import Camera
from ..data.results import GPNP, failure_row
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


def correspondences(feats: dict, cmap: CameraMap, prior_xy: np.ndarray, conf: dict):
    """2D-3D correspondences of a query image: (points2D [N x 2], points3D [N x 3], kp indices).

    The query is matched to the ``top_k`` map images nearest the prior with ``conf["matcher"]``
    (``nn-ratio``, the default, as in earlier releases; a learned matcher needs the query's
    and the map's features to be of its extractor)."""
    dims = int(conf["prior_dims"])
    top = pairs.nearest_images(prior_xy[:dims], cmap.centers[:, :dims], int(conf["top_k"]))
    if conf["matcher"] == "nn-ratio":
        dq = matching.normalize_descriptors(feats["descriptors"])
        match = lambda k: matching.match_descriptors(  # noqa: E731
            dq, cmap.descriptors(k), conf["matching"], normalized=True)
    else:
        pm = matching.pair_matcher(conf, feats.get("extractor", "sift"), "localize.matcher")
        pq = pm.prepare(feats)
        match = lambda k: pm.match(pq, matching.prepared_map_image(  # noqa: E731
            pm, cmap.features_h5, cmap.names[k], conf["cache_size"]))
    pairs_2d3d = []
    for k in top:
        m = match(int(k))
        if len(m) == 0:
            continue
        p = cmap.p3d_idx[int(k)][m[:, 1]]
        ok = p >= 0
        pairs_2d3d.append(np.stack([m[ok, 0], p[ok]], 1))
    if not pairs_2d3d:
        return np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, np.int64)
    u = np.unique(np.concatenate(pairs_2d3d), axis=0)  # unique (keypoint, 3D point) pairs
    return feats["keypoints"][u[:, 0]].astype(np.float64), cmap.points3D[u[:, 1]], u[:, 0]


def size_mismatch(feats: dict, camera: Camera) -> str | None:
    """Why an image's features cannot be used with its camera's intrinsics (None: they can):
    an image of another size than sensors.txt gives would be localized with wrong intrinsics."""
    size = tuple(int(v) for v in feats.get("image_size", (0, 0)))
    if size == (0, 0) or size == (camera.width, camera.height):
        return None
    return (f"the image is {size[0]}x{size[1]} but sensors.txt gives camera {camera.name} "
            f"{camera.width}x{camera.height}")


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
        cfr = self.ctx.cam_from_rig.get(cam)
        mode = self.ctx.error_frame
        if mode == "rig" and cfr is not None and job.gt_rig is not None:
            est = cfr.inverse() * pose_est
            te, re = pose_errors(est.qvec, est.tvec, job.gt_rig.qvec, job.gt_rig.tvec)
            return float(te[0]), float(re[0]), "rig"
        gt = job.gt_cam.get(cam)
        if gt is None:
            return np.nan, np.nan, "camera" if mode == "camera" or cfr is None else "rig"
        te, re = pose_errors(pose_est.qvec, pose_est.tvec, gt.qvec, gt.tvec)
        return float(te[0]), float(re[0]), "camera"

    def localize(self, job: FrameJob) -> list[dict]:
        """Rows of one timestamp: one per camera in ``job.cameras`` (+ gpnp if asked)."""
        rows, corr = [], {}
        for cam in job.cameras:
            rows.append(self._camera_row(job, cam, corr))
        if job.gpnp:
            rows.append(self._gpnp_row(job, corr))
        for r in rows:
            r.setdefault("error", None)
            r.setdefault("frame", self.ctx.error_frame)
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
        p2, p3, _ = correspondences(feats, self.maps[cam], job.prior, self.conf)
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

    def _gpnp_row(self, job: FrameJob, corr: dict) -> dict:
        ctx = self.ctx
        trav, ts = ctx.traverse, job.timestamp
        cams = [c for c in sorted(corr) if c in ctx.cam_from_rig]
        t0 = time.perf_counter()
        if not cams:
            return failure_row(trav, ts, GPNP, error=job.fail_reason or
                               "no camera with 2D-3D correspondences", frame="rig")
        est = pnp.estimate_generalized_pose(
            [corr[c][0] for c in cams], [corr[c][1] for c in cams],
            [ctx.cam_from_rig[c] for c in cams], [ctx.cameras[c] for c in cams],
            self.conf["gpnp"])
        dt = time.perf_counter() - t0 + sum(corr[c][2] for c in cams)
        stats = dict(num_keypoints=int(sum(corr[c][3] for c in cams)),
                     num_matches_3d=int(sum(len(corr[c][0]) for c in cams)),
                     num_inliers=est.num_inliers, inlier_ratio=est.inlier_ratio, runtime_s=dt,
                     frame="rig")
        if not est.success:
            return failure_row(trav, ts, GPNP, error=est.reason, **stats)
        row = {"traverse": trav, "timestamp": ts, "camera": GPNP, "success": True,
               **pose_columns(est.pose), **stats, "error": None}
        gt = job.gt_rig
        if gt is not None:
            te, re = pose_errors(est.pose.qvec, est.pose.tvec, gt.qvec, gt.tvec)
            row.update(t_err_m=float(te[0]), r_err_deg=float(re[0]))
        else:
            row.update(t_err_m=np.nan, r_err_deg=np.nan)
        return row
