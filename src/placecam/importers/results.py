"""Results of other localizers as placecam's results table, for the selection engine.

Two sources, both ``cam_from_world`` poses per query image:

- **kapture-localization**: a kapture folder whose ``sensors/trajectories.txt`` holds the
  estimated pose of each localized query image (device = the camera; ``records_camera.txt``
  names its image), or a folder of such kapture folders (one per camera, as
  ``placecam localize`` writes ``<stem>_kapture/<camera>/``). A pose of a rig (a device of the
  folder's ``rigs.txt``, or the query's rig id) is a multi-camera estimate: a ``gpnp`` row.
- **hloc** (``hloc.localize_sfm``): its poses file, one ``name qw qx qy qz tx ty tz`` line per
  query, and, when present, its logs pickle (``<poses>_logs.pkl``), whose ``loc`` entry per
  query gives the 2D-3D correspondences (``points3D_ids``) and the PnP result (``PnP_ret``:
  ``num_inliers`` and the inlier mask). hloc writes the image name relative to its image root,
  or only its last one (``prepend_camera_name``: two) path components; a name is matched to the
  query's image whose path it is, else ends with (it must be one image).

Every image of the query gets a row (the :mod:`placecam.data.results` schema, with ``error``,
``frame`` and ``prior``): a pose gives a success with its errors against the query's ground
truth, on the rig pose when the query has a rig (``error_frame="rig"``, as placecam's own
localization measures them); an image without a pose is a recorded failure
(``no pose in <file>``). Where the hloc logs say PnP failed, the pose in the file is the first
retrieved map image's, not an estimate (hloc's fallback): that row is a failure too. Without
logs such fallback poses cannot be told apart and are scored as estimates (a warning says so).
Statistics the source lacks (kapture: all; hloc: the keypoint count and runtime, and all
without logs) are NaN, and the policies that need them are reported as not applicable.
An image name that is not in the query is an error listing a few.
"""

from __future__ import annotations

import logging
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.dataset import Traverse
from ..data.kapture_io import check_kapture_text, read_traverse
from ..data.names import NameIndex
from ..data.results import (
    ERROR_FRAMES,
    GPNP,
    failure_row,
    results_frame,
    validate_results,
)
from ..errors import InputError
from ..localization.frame import FrameJob, estimate_errors, pose_columns, rig_ground_truth
from ..localization.priors import PRIOR_KINDS
from ..utils.fileio import write_table
from ..utils.geometry import Pose, pose_errors

log = logging.getLogger(__name__)

# Which coarse prior served a localization (the results table's ``prior`` column).
PRIORS = (*PRIOR_KINDS, "unknown")
NAN_STATS = {"num_keypoints": np.nan, "num_matches_3d": np.nan, "num_inliers": np.nan,
             "inlier_ratio": np.nan, "runtime_s": np.nan}
Key = tuple[int, str]  # (timestamp, camera) of a query image


@dataclass
class Estimates:
    """What a source gives, keyed by the query's images: camera poses, rig poses per
    timestamp, statistics per image, and images the source itself marks as not localized."""

    source: str  # named in the failure of an image without a pose
    cameras: dict[Key, Pose] = field(default_factory=dict)
    rigs: dict[int, Pose] = field(default_factory=dict)
    stats: dict[Key, dict] = field(default_factory=dict)
    failed: dict[Key, str] = field(default_factory=dict)


class ImageNames:
    """Resolve a source's image names to the query's (timestamp, camera): the exact relative
    path, else that path after leading folders of the name (a name relative to a folder above
    the image root), else the one query image whose path ends with the name (hloc's file
    names)."""

    def __init__(self, query: Traverse):
        self.key: dict[str, Key] = {name: (fr.timestamp, cam) for fr in query.frames
                                    for cam, name in fr.images.items()}
        self.index = NameIndex(self.key)
        self.root = query.root

    def resolve(self, name: str, source: str | Path) -> Key | None:
        """The query image of ``name`` (None: not in the query); several is an error."""
        found = self.index.resolve(name, source)
        return None if found is None else self.key[found]

    def check_known(self, unknown: list[str], source: str | Path) -> None:
        """An error listing a few of the ``unknown`` names, if any."""
        if unknown:
            few = ", ".join(sorted(unknown)[:5])
            raise InputError(f"{len(unknown)} image names are not images of the query "
                             f"{self.root}: {few}{', ...' if len(unknown) > 5 else ''}", source)


# --------------------------------------------------------------------------------------------
# hloc


def read_hloc_poses(path: str | Path) -> dict[str, Pose]:
    """hloc's poses file: ``name qw qx qy qz tx ty tz`` per line (``cam_from_world``); a line
    that is not a name and seven numbers, a zero quaternion or a duplicate name is an error."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()  # a BOM is not a name
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"could not read the poses file: {exc}", path) from exc
    poses: dict[str, Pose] = {}
    for i, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.rsplit(maxsplit=7)
        try:
            vals = np.array([float(v) for v in parts[1:]])
            if len(parts) != 8 or not np.isfinite(vals).all():
                raise ValueError
            pose = Pose(vals[:4], vals[4:])
        except ValueError:
            raise InputError("expected 'name qw qx qy qz tx ty tz' (a name and seven finite "
                             f"numbers, a non-zero quaternion), got {line.strip()!r}", path,
                             f"line {i}") from None
        if parts[0] in poses:
            hint = "" if "/" in parts[0] else (
                " (hloc writes only the file name unless prepend_camera_name is set; cameras "
                "whose images share file names need it)")
            raise InputError(f"a second pose for {parts[0]!r}{hint}", path, f"line {i}")
        poses[parts[0]] = pose
    return poses


def hloc_logs_path(poses: str | Path) -> Path | None:
    """The logs pickle hloc writes beside a poses file (``<poses>_logs.pkl``), if it exists."""
    poses = Path(poses)
    for p in (Path(f"{poses}_logs.pkl"), poses.with_name(f"{poses.stem}_logs.pkl")):
        if p.is_file():
            return p
    return None


def read_hloc_logs(path: str | Path) -> dict[str, dict]:
    """The per-query entries (``loc``) of hloc's logs pickle. A pickle can run code when read:
    read only logs you wrote yourself."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            logs = pickle.load(f)
    except Exception as exc:  # a truncated file, another format, a pycolmap it cannot rebuild
        raise InputError(f"could not read hloc's logs pickle: {exc}", path) from exc
    if not isinstance(logs, dict) or not isinstance(logs.get("loc"), dict):
        raise InputError("not hloc localization logs (a dict with a 'loc' dict of queries)", path)
    return logs["loc"]


def hloc_log_stats(entry: dict) -> tuple[dict, str | None]:
    """Statistics of one query's hloc log entry, and why PnP failed (None: it did not).

    ``num_matches_3d``: the 2D-3D correspondences (``points3D_ids``); ``num_inliers``: PnP's
    (``num_inliers``, else the sum of ``inlier_mask``/``inliers``); ``inlier_ratio``: their
    ratio. With covisibility clustering, the cluster hloc kept (``best_cluster``). A failed
    PnP: ``PnP_ret`` None (hloc 1.5 on, with pycolmap >= 0.6) or ``success`` False (older).
    An entry of another shape raises KeyError, TypeError or ValueError."""
    stats = {k: np.nan for k in ("num_matches_3d", "num_inliers", "inlier_ratio")}
    if "log_clusters" in entry:
        best = entry.get("best_cluster")
        if best is None:
            return stats, "hloc: no covisibility cluster was localized"
        entry = entry["log_clusters"][best]
    if "PnP_ret" not in entry:
        raise KeyError("PnP_ret")
    ret = entry["PnP_ret"]
    ids = entry.get("points3D_ids")
    mask = None if ret is None else ret.get("inlier_mask", ret.get("inliers"))
    n3d = float(len(ids) if ids is not None else (len(mask) if mask is not None else np.nan))
    nin = np.nan if ret is None else ret.get("num_inliers", np.nan if mask is None else np.sum(mask))
    nin = 0.0 if n3d == 0 else float(nin)
    ratio = nin / n3d if n3d > 0 else (0.0 if n3d == 0 else np.nan)
    stats.update(num_matches_3d=n3d, num_inliers=nin, inlier_ratio=ratio)
    if ret is None or not ret.get("success", True):
        return stats, "hloc: PnP failed, so its pose is the first retrieved map image's"
    return stats, None


def hloc_estimates(poses_path: Path, logs_path: Path | None, names: ImageNames) -> Estimates:
    """hloc's poses (and logs) keyed by the query's images."""
    est = Estimates(source=str(poses_path))
    unknown = []
    for name, pose in read_hloc_poses(poses_path).items():
        key = names.resolve(name, poses_path)
        if key is None:
            unknown.append(name)
        elif key in est.cameras:
            raise InputError(f"two poses for the query image {name!r}", poses_path)
        else:
            est.cameras[key] = pose
    names.check_known(unknown, poses_path)
    if logs_path is None:
        log.warning("%s: no hloc logs: statistics are NaN, and a pose hloc took from a retrieved "
                    "map image after a failed PnP is scored as an estimate", poses_path)
        return est
    for name, entry in read_hloc_logs(logs_path).items():
        key = names.resolve(str(name), logs_path)
        if key is None:
            unknown.append(str(name))
            continue
        try:
            est.stats[key], reason = hloc_log_stats(entry)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise InputError(f"not an hloc localization log entry ({type(exc).__name__}: {exc}); "
                             "expected PnP_ret and points3D_ids", logs_path, f"query {name!r}") from exc
        if reason is not None:
            est.failed[key] = reason
    names.check_known(unknown, logs_path)
    return est


# --------------------------------------------------------------------------------------------
# kapture-localization


def _kapture_dirs(source: Path, query_root: Path) -> list[Path]:
    """The kapture folders of ``source``: itself, else its sub-folders that are kapture; the
    query dataset itself is refused (its trajectories are the ground truth)."""
    if (source / "sensors").is_dir():
        dirs = [source]
    else:
        dirs = sorted(d for d in source.iterdir() if (d / "sensors").is_dir()) if source.is_dir() else []
    if not dirs:
        raise InputError("neither a kapture folder (sensors/) nor a folder of kapture folders",
                         source)
    same = [d for d in dirs if d.resolve() == Path(query_root).resolve()]
    if same:
        raise InputError("is the query dataset: its trajectories are the ground truth, not "
                         "estimates", same[0])
    return dirs


def _read_kapture(path: Path):
    import kapture
    from kapture.io.csv import kapture_from_dir

    check_kapture_text(path)
    if not (path / "sensors" / "trajectories.txt").exists():
        raise InputError("no estimated poses (sensors/trajectories.txt is missing)", path)
    try:
        return kapture_from_dir(str(path), skip_list=[
            kapture.Keypoints, kapture.Descriptors, kapture.GlobalFeatures, kapture.Matches,
            kapture.Points3d, kapture.Observations, kapture.RecordsGnss, kapture.RecordsDepth,
            kapture.RecordsLidar, kapture.RecordsWifi, kapture.RecordsBluetooth])
    except Exception as exc:  # kapture raises bare asserts / ValueErrors on malformed files
        raise InputError(f"kapture could not read the dataset: {exc or type(exc).__name__}",
                         path) from exc


def _rig_frame(ts: int, recs: dict, frames: dict, names: ImageNames, path: Path,
               unknown: list[str]) -> int | None:
    """The query frame of a rig pose: that of the images recorded with it, else its own
    timestamp when the query has that frame (None: not a query frame, noted in ``unknown``)."""
    keys = {n: names.resolve(n, path) for n in recs.values()}
    unknown += [n for n, k in keys.items() if k is None]
    tss = {k[0] for k in keys.values() if k is not None}
    if len(tss) > 1:
        raise InputError(f"the rig pose at timestamp {ts} has images of {len(tss)} query "
                         f"frames ({', '.join(map(str, sorted(tss)))})", path / "sensors")
    if not keys:
        tss = {ts} & set(frames)
        if not tss:
            unknown.append(f"<rig pose at timestamp {ts}: not a query frame>")
    return tss.pop() if tss else None


def _kapture_poses(path: Path, query: Traverse, names: ImageNames, est: Estimates,
                   unknown: list[str]) -> None:
    """Add one kapture folder's trajectories to ``est`` (unresolved names to ``unknown``)."""
    kd = _read_kapture(path)
    records = kd.records_camera or {}
    rig_ids = set(kd.rigs.keys()) if kd.rigs else ({query.rig_id} - {None})
    frames = query.frame_by_timestamp()
    for ts in sorted(kd.trajectories.keys()):
        recs = records.get(ts, {})
        for dev, p in kd.trajectories[ts].items():
            pose = Pose(np.asarray(p.r_raw, float), np.asarray(p.t_raw, float))
            if dev in rig_ids:
                t = _rig_frame(ts, recs, frames, names, path, unknown)
                if t is not None:
                    _put(est.rigs, t, pose, path)
                continue
            name = recs.get(dev)
            if name is not None:
                key = names.resolve(name, path)
            else:  # no record: the query's image of this timestamp and camera
                fr = frames.get(ts)
                key = (ts, dev) if fr is not None and dev in fr.images else None
                name = f"<timestamp {ts}, camera {dev}: no image record>"
            if key is None:
                unknown.append(name)
            else:
                _put(est.cameras, key, pose, path)


def _put(d: dict, key, pose: Pose, path: Path) -> None:
    if key in d:
        raise InputError(f"a second pose for the query image or frame {key}", path)
    d[key] = pose


def kapture_estimates(source: Path, query: Traverse, names: ImageNames) -> Estimates:
    """kapture-localization's trajectories (one folder, or one per camera) keyed by the
    query's images; rig poses by the query's timestamps."""
    dirs = _kapture_dirs(source, query.root)
    where = dirs[0] / "sensors" / "trajectories.txt" if dirs == [source] else source
    est = Estimates(source=str(where))
    unknown: list[str] = []
    for d in dirs:
        _kapture_poses(d, query, names, est, unknown)
    names.check_known(unknown, source)
    return est


# --------------------------------------------------------------------------------------------
# The results table


def _job(fr, query: Traverse) -> FrameJob:
    return FrameJob(timestamp=fr.timestamp, cameras=sorted(fr.images), images=dict(fr.images),
                    paths={}, prior=np.full(3, np.nan),
                    gt_rig=rig_ground_truth(fr, dict(query.cam_from_rig)),
                    gt_cam=dict(fr.cam_from_world))


def _camera_row(est: Estimates, key: Key, job: FrameJob, query: Traverse, error_frame: str,
                base: dict) -> dict:
    stats = {**NAN_STATS, **est.stats.get(key, {})}
    pose = est.cameras.get(key)
    reason = f"no pose in {est.source}" if pose is None else est.failed.get(key)
    if reason is not None:
        return {**failure_row(base["traverse"], key[0], key[1], **stats), **base, "error": reason}
    te, re, frame = estimate_errors(pose, key[1], dict(query.cam_from_rig), job.gt_rig,
                                    job.gt_cam, error_frame)
    return {**base, "timestamp": key[0], "camera": key[1], "success": True, **pose_columns(pose),
            **stats, "t_err_m": te, "r_err_deg": re, "error": None, "frame": frame}


def _gpnp_row(est: Estimates, job: FrameJob, base: dict) -> dict:
    pose = est.rigs.get(job.timestamp)
    if pose is None:
        return {**failure_row(base["traverse"], job.timestamp, GPNP, **NAN_STATS), **base,
                "error": f"no pose in {est.source}", "frame": "rig"}
    te = re = np.array([np.nan])
    if job.gt_rig is not None:
        te, re = pose_errors(pose.qvec, pose.tvec, job.gt_rig.qvec, job.gt_rig.tvec)
    return {**base, "timestamp": job.timestamp, "camera": GPNP, "success": True,
            **pose_columns(pose), **NAN_STATS, "t_err_m": float(te[0]), "r_err_deg": float(re[0]),
            "error": None, "frame": "rig"}


def results_table(est: Estimates, query: Traverse, *, prior: str = "unknown",
                  error_frame: str = "rig", cameras: list[str] | None = None) -> pd.DataFrame:
    """One row per query image of ``cameras`` (default: all), plus a ``gpnp`` row per frame
    when the source has rig poses; sorted by timestamp and camera, ``gpnp`` last."""
    cams = set(cameras or query.cameras)
    base = {"traverse": query.name, "frame": error_frame, "prior": prior}
    rows = []
    for fr in query.frames:
        job = _job(fr, query)
        rows += [_camera_row(est, (fr.timestamp, c), job, query, error_frame, base)
                 for c in sorted(fr.images) if c in cams]
        if est.rigs:
            rows.append(_gpnp_row(est, job, base))
    return validate_results(results_frame(rows), est.source, require_errors=False)


def _check_options(out: Path, prior: str, error_frame: str, cameras, query: Traverse) -> None:
    if out.suffix not in (".parquet", ".csv"):
        raise InputError("unsupported table format (use .parquet or .csv)", out)
    if prior not in PRIORS:
        raise InputError(f"must be one of {', '.join(PRIORS)}, got {prior!r}", "prior")
    if error_frame not in ERROR_FRAMES:
        raise InputError(f"must be 'rig' or 'camera', got {error_frame!r}", "error_frame")
    unknown = sorted(set(cameras or []) - set(query.cameras))
    if unknown:
        raise InputError(f"unknown cameras {unknown}; the query has {query.camera_names}",
                         "cameras")


def _finish(df: pd.DataFrame, query: Traverse, out: Path) -> pd.DataFrame:
    if not query.has_ground_truth():
        log.warning("%s: no ground truth: the errors are NaN", query.root)
    n_ok = int(df["success"].sum())
    log.info("%s: %d rows, %d successes", out, len(df), n_ok)
    write_table(df, out)
    return df


def import_hloc_results(poses: str | Path, query: str | Path, out: str | Path, *,
                        logs: str | Path | None = "auto", prior: str = "unknown",
                        error_frame: str = "rig", cameras: list[str] | None = None) -> pd.DataFrame:
    """hloc's localization output -> placecam's results table, written to ``out``.

    ``poses``: the poses file of ``hloc.localize_sfm``; ``query``: the query kapture dataset
    (the images and the ground truth); ``logs``: its logs pickle, ``"auto"`` for
    ``<poses>_logs.pkl`` when present, None for none; ``prior``: the coarse prior hloc used
    (its retrieval: ``retrieval``; default ``unknown``); ``error_frame``: errors on the rig
    (vehicle) pose or each camera's. Returns the table.
    """
    poses, out = Path(poses), Path(out)
    q = read_traverse(query)
    _check_options(out, prior, error_frame, cameras, q)
    if not poses.is_file():
        raise InputError("hloc poses file not found", poses)
    if logs == "auto":
        logs_path = hloc_logs_path(poses)
    elif logs is not None:
        logs_path = Path(logs)
        if not logs_path.is_file():
            raise InputError("hloc logs pickle not found", logs_path)
    else:
        logs_path = None
    est = hloc_estimates(poses, logs_path, ImageNames(q))
    df = results_table(est, q, prior=prior, error_frame=error_frame, cameras=cameras)
    return _finish(df, q, out)


def import_kapture_results(source: str | Path, query: str | Path, out: str | Path, *,
                           prior: str = "unknown", error_frame: str = "rig",
                           cameras: list[str] | None = None) -> pd.DataFrame:
    """kapture-localization's output -> placecam's results table, written to ``out``.

    ``source``: a kapture folder of estimated trajectories, or a folder of such folders (one
    per camera, and a rig's); ``query``: the query kapture dataset (ground truth); ``prior``,
    ``error_frame``, ``cameras``: as :func:`import_hloc_results`. Returns the table.
    """
    source, out = Path(source), Path(out)
    q = read_traverse(query)
    _check_options(out, prior, error_frame, cameras, q)
    if not source.exists():
        raise InputError("kapture results folder not found", source)
    est = kapture_estimates(source, q, ImageNames(q))
    df = results_table(est, q, prior=prior, error_frame=error_frame, cameras=cameras)
    return _finish(df, q, out)
