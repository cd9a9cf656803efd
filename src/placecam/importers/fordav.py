"""Ford Autonomous Vehicle dataset -> kapture traverses (the paper's data).

One log folder of the published layout (see docs/fordav.md)::

    <date>/<vehicle>/Log<n>/                     e.g. 2017-08-04/V2/Log1/
      <date>-<vehicle>-Log<n>.bag                ROS1 bag: /pose_ground_truth, /gps, ...
      <date>-<vehicle>-Log<n>-FL/<t_us>.png      one folder per camera (or just FL/, FR/, ...)
      <date>-<vehicle>-Log<n>-FR/...

plus a calibration folder (``Calibration-<vehicle>/<vehicle>/`` as published) with
``camera<Name>_body.yaml`` and ``camera<Name>Intrinsics.yaml``.

Frames (verified, see docs/fordav.md): the map frame is north-east-down with its origin at
42.294319 N, -83.223275 E; ``/pose_ground_truth`` is the pose of the vehicle ``body`` frame
(x forward, y right, z down) in the map frame, i.e. ``map_from_body``; the extrinsics are
``body_from_camera`` with the camera's optical axes (x right, y down, z forward). placecam's rig
is the body frame: trajectories hold ``rig_from_world = body_from_map`` and rigs hold
``cam_from_rig = camera_from_body``. Timestamps are integer microseconds (the image names).
GNSS priors are ``/gps`` fixes in the same map frame (NED at the origin).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..data.dataset import Camera, Frame, Traverse
from ..errors import InputError
from ..utils.fileio import write_json, write_table
from ..utils.geometry import Pose
from . import fordav_calib as calib
from .enu import geodetic_to_ned
from .rosbag_io import (
    FixSeries,
    PoseSeries,
    concat_fixes,
    concat_poses,
    header_stamps,
    read_bag_cached,
)
from .slices import Slice, crop_to_slices, logs_table, overlapping_slices
from .trajectory import cumulative_distance, interpolate_poses, subsample_by_distance

log = logging.getLogger(__name__)

MAP_ORIGIN_LAT = 42.294319
MAP_ORIGIN_LON = -83.223275
MARKER = "fordav_import.json"
CACHE_DIR = ".fordav_cache"
EXPERIMENT_MARKER = "fordav_experiment.json"
# where a drive's log is under the dataset root: the download server's layout, or one folder per log
LOG_DIR_PATTERNS = ("{date}/{vehicle}/Log{n}", "{date}-{vehicle}-Log{n}")
RIG_ID = "rig"

# The paper's experiment (Sec. IV-A): logs 1-5 and their environments; mapping 2017-08-04 V2,
# training 2017-08-04 V3, query 2017-10-26 (vehicle not stated in the paper; V2 is the one the
# public readers use).
PAPER_ENVS = {1: "Highway", 2: "Airport", 3: "Urban", 4: "University", 5: "Suburban"}
PAPER_TRAVERSES = {
    "mapping": ("2017-08-04", "V2"),
    "training": ("2017-08-04", "V3"),
    "query": ("2017-10-26", "V2"),
}


@dataclass
class FordAVConfig:
    """Everything about the layout that could differ from the documented one (see docs)."""

    cameras: tuple[str, ...] = ("FL", "FR", "SL", "SR")
    spacing_m: float = 1.0
    pose_topic: str = "/pose_ground_truth"
    gps_topic: str | None = "/gps"
    pose_clock: str = "header"  # "header" stamps or "bag" record times
    gps_clock: str = "header"
    image_dirs: tuple[str, ...] = ("{log}-{cam}", "{cam}")
    image_ext: str = ".png"
    image_time_scale_ns: int = 1000  # image names are microseconds
    extrinsics_pattern: str = calib.EXTRINSICS_PATTERN
    intrinsics_pattern: str = calib.INTRINSICS_PATTERN
    intrinsics_key: str = "K"
    extrinsics_direction: str = "parent_from_child"
    body_frame: str | None = "body"
    origin_lat: float = MAP_ORIGIN_LAT
    origin_lon: float = MAP_ORIGIN_LON
    origin_alt: float | None = None  # None: align the GNSS height to the ground truth (median)
    sync_tol_us: int = 10_000
    max_pose_gap_s: float = 0.1
    max_gnss_gap_s: float = 2.0
    skip_uncovered: bool = False
    copy_mode: str = "copy"  # copy | hardlink | symlink

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class FordLog:
    """A loaded log: the traverse (image paths relative to records_data) and source images."""

    traverse: Traverse
    sources: dict[str, Path]  # relative kapture image path -> source file
    info: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------- inputs


def find_bags(log_dir: Path, bag: str | Path | None = None) -> list[Path]:
    """The ROS bag(s) of a log: ``bag`` if given, else every ``*.bag`` in the folder."""
    if bag is not None:
        p = Path(bag)
        if not p.is_file():
            raise InputError("ROS bag not found", p)
        return [p]
    bags = sorted(Path(log_dir).glob("*.bag"))
    if not bags:
        raise InputError("no ROS bag (*.bag) in the log folder; pass --bag", log_dir)
    return bags


def log_id_of(log_dir: Path, bags: list[Path]) -> str:
    """The log id used in folder names, e.g. ``2017-08-04-V2-Log1`` (the bag's stem)."""
    return bags[0].stem if bags else Path(log_dir).name


def list_images(log_dir: Path, log_id: str, cam: str, cfg: FordAVConfig) -> tuple[Path, dict[int, Path]]:
    """The camera's image folder and its images by integer timestamp (microseconds)."""
    tried = []
    folder = None
    for pat in cfg.image_dirs:
        d = Path(log_dir) / pat.format(log=log_id, cam=cam)
        tried.append(d)
        if d.is_dir():
            folder = d
            break
    if folder is None:
        raise InputError(
            f"no image folder for camera {cam} (tried: {', '.join(str(t) for t in tried)})", log_dir
        )
    files = sorted(folder.glob(f"*{cfg.image_ext}"))
    if not files:  # a tarball extracted with its own top folder
        subs = [d for d in folder.iterdir() if d.is_dir()]
        if len(subs) == 1:
            files = sorted(subs[0].glob(f"*{cfg.image_ext}"))
    if not files:
        raise InputError(f"no {cfg.image_ext} images for camera {cam}", folder)
    out: dict[int, Path] = {}
    for f in files:
        try:
            ts = int(f.stem)
        except ValueError:
            raise InputError("image name is not an integer timestamp", f) from None
        out[ts] = f
    return folder, out


def group_frames(images: dict[str, dict[int, Path]], cameras: list[str], tol: int) -> list[tuple[int, dict[str, Path]]]:
    """Frames of synchronized images: the first camera's timestamps, the others' nearest ones.

    A frame needs every camera within ``tol`` (same unit as the names); others are dropped.
    """
    ref = cameras[0]
    ref_ts = np.array(sorted(images[ref]), dtype=np.int64)
    matched = {ref: ref_ts}
    ok = np.ones(len(ref_ts), bool)
    for cam in cameras[1:]:
        ts = np.array(sorted(images[cam]), dtype=np.int64)
        j = np.clip(np.searchsorted(ts, ref_ts), 1, max(len(ts) - 1, 1))
        cand = np.stack([ts[j - 1], ts[np.minimum(j, len(ts) - 1)]], axis=1)
        best = cand[np.arange(len(ref_ts)), np.argmin(np.abs(cand - ref_ts[:, None]), axis=1)]
        ok &= np.abs(best - ref_ts) <= tol
        matched[cam] = best
    dropped = int((~ok).sum())
    if dropped:
        log.warning("%d of %d %s images have no synchronized image of every camera; dropped", dropped, len(ref_ts), ref)
    frames = []
    for k in np.flatnonzero(ok):
        frames.append((int(ref_ts[k]), {c: images[c][int(matched[c][k])] for c in cameras}))
    return frames


def image_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except Exception as exc:
        raise InputError(f"not a readable image: {exc}", path) from exc


def load_rig(calib_dir: Path, cameras: list[str], cfg: FordAVConfig) -> tuple[dict[str, Pose], dict[str, np.ndarray]]:
    """``cam_from_rig`` and PINHOLE ``[fx, fy, cx, cy]`` of each camera from the calibration."""
    cam_from_rig, params = {}, {}
    for cam in cameras:
        name = calib.FORD_CAMERA_NAMES.get(cam)
        if name is None:
            raise InputError(f"unknown camera {cam!r} (known: {', '.join(calib.FORD_CAMERA_NAMES)})")
        body_from_cam = calib.read_extrinsics(
            calib_dir / cfg.extrinsics_pattern.format(name=name), cfg.body_frame, cfg.extrinsics_direction
        )
        cam_from_rig[cam] = body_from_cam.inverse()
        params[cam] = calib.read_intrinsics(calib_dir / cfg.intrinsics_pattern.format(name=name), cfg.intrinsics_key)
    return cam_from_rig, params


def calibration_candidates(log_dir: Path, vehicle: str | None = None, root: Path | None = None) -> list[Path]:
    """Where a log's calibration is looked for when --calib is not given."""
    log_dir = Path(log_dir)
    c = [log_dir, log_dir / "calibration", log_dir / "Calibration"]
    if vehicle:
        for base in [p for p in [root, *log_dir.parents[:3]] if p is not None]:
            c += [base / f"Calibration-{vehicle}" / vehicle, base / f"Calibration-{vehicle}", base / vehicle]
    return c


def _vehicle_of(log_id: str) -> str | None:
    parts = log_id.split("-")
    return next((p for p in parts if len(p) >= 2 and p[0] == "V" and p[1:].isdigit()), None)


# -------------------------------------------------------------------------------- loading


def gnss_at(
    t_ns: np.ndarray, fixes, cfg: FordAVConfig, gt_z: np.ndarray | None = None
) -> tuple[np.ndarray, float | None]:
    """GNSS prior [N x 3] (map frame, NED metres; NaN where no fix) at the times ``t_ns``.

    Fixes with ``status < 0`` (no fix) are ignored; positions are interpolated linearly between
    fixes at most ``max_gnss_gap_s`` apart. With ``cfg.origin_alt=None`` the origin height is the
    median of ``alt + z_gt`` (the map's height datum is not published), returned as the second value.
    """
    out = np.full((len(t_ns), 3), np.nan)
    good = (fixes.status >= 0) & np.isfinite(fixes.lat) & np.isfinite(fixes.lon) & np.isfinite(fixes.alt)
    if good.sum() == 0:
        return out, cfg.origin_alt
    t = fixes.t_ns[good]
    ned0 = geodetic_to_ned(fixes.lat[good], fixes.lon[good], fixes.alt[good], cfg.origin_lat, cfg.origin_lon, 0.0)
    q = np.tile(np.array([1.0, 0, 0, 0]), (len(t), 1))
    pos, _, ok = interpolate_poses(t_ns, t, ned0, q, max_gap=cfg.max_gnss_gap_s * 1e9)
    h0 = cfg.origin_alt
    if h0 is None:
        if gt_z is not None and (ok & np.isfinite(gt_z)).any():
            # down = -(h - h0) and down ~= z_gt  =>  h0 ~= h + z_gt = z_gt - down(h0=0)
            h0 = float(np.median(gt_z[ok] - pos[ok, 2]))
        else:
            h0 = 0.0
    pos[:, 2] += h0  # down(h0) = -(h - h0) = down(0) + h0
    out[ok] = pos[ok]
    return out, h0


def _load_cameras(
    log_dir: Path, log_id: str, cameras: list[str], params: dict[str, np.ndarray], cfg: FordAVConfig
) -> tuple[dict[str, dict[int, Path]], dict[str, Camera]]:
    """Each camera's images by timestamp, and its PINHOLE model sized from its first image."""
    images: dict[str, dict[int, Path]] = {}
    cams: dict[str, Camera] = {}
    for cam in cameras:
        _, images[cam] = list_images(log_dir, log_id, cam, cfg)
        first = images[cam][min(images[cam])]
        w, h = image_size(first)
        cams[cam] = Camera(cam, "PINHOLE", w, h, params[cam])
    return images, cams


def _synchronized_frames(
    images: dict[str, dict[int, Path]], cameras: list[str], cfg: FordAVConfig, log_dir: Path
) -> list[tuple[int, dict[str, Path]]]:
    """The synchronized frames of a log; an error when there are none."""
    frames_in = group_frames(images, cameras, cfg.sync_tol_us * 1000 // cfg.image_time_scale_ns)
    if not frames_in:
        raise InputError(
            f"no {cameras[0]} image has a synchronized image of every camera ({', '.join(cameras)}) "
            f"within {cfg.sync_tol_us} us", log_dir
        )
    return frames_in


def _ground_truth_at(
    t_img: np.ndarray, poses: PoseSeries, frames_in: list[tuple[int, dict[str, Path]]], cameras: list[str],
    cfg: FordAVConfig, log_dir: Path,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``map_from_body`` (positions, quaternions) at the image times, and which are covered.

    Frames outside the poses (or in a gap) are an error unless ``cfg.skip_uncovered``.
    """
    t_pose = poses.t_ns
    pos, quat, covered = interpolate_poses(t_img, t_pose, poses.position, poses.qvec,
                                           max_gap=cfg.max_pose_gap_s * 1e9)
    if not covered.all():
        bad = [frames_in[k] for k in np.flatnonzero(~covered)]
        if not cfg.skip_uncovered:
            ts, paths = bad[0]
            raise InputError(
                f"image time {ts} is outside the {cfg.pose_topic} poses "
                f"({t_pose[0]}..{t_pose[-1]} ns, or in a gap > {cfg.max_pose_gap_s} s); "
                f"{len(bad)} image(s) are; use --skip-uncovered to drop them",
                paths[cameras[0]],
            )
        log.warning("%s: dropping %d frames without ground-truth pose coverage", log_dir, len(bad))
    return pos, quat, covered


def _gnss_priors(
    read: list[tuple[PoseSeries, FixSeries | None]], t_ns: np.ndarray, gt_z: np.ndarray, cfg: FordAVConfig
) -> tuple[np.ndarray, float | None, int]:
    """GNSS priors at the selected frames, the origin height used, and the number of fixes."""
    if not cfg.gps_topic:
        return np.full((len(t_ns), 3), np.nan), None, 0
    fixes = concat_fixes([r[1] for r in read])
    gnss, h0 = gnss_at(t_ns, fixes, cfg, gt_z=gt_z)
    return gnss, h0, len(fixes.t_ns)


def _make_frames(
    frames_in: list[tuple[int, dict[str, Path]]], sel: np.ndarray, pos: np.ndarray, quat: np.ndarray,
    gnss: np.ndarray, cam_from_rig: dict[str, Pose], cfg: FordAVConfig,
) -> tuple[list[Frame], dict[str, Path]]:
    """The traverse frames of the selected synchronized frames, and their source images."""
    cameras = list(cfg.cameras)
    frames: list[Frame] = []
    sources: dict[str, Path] = {}
    for row, k in enumerate(sel):
        ts, paths = frames_in[k]
        map_from_body = Pose(quat[k], pos[k])
        rel = {c: f"{c}/{ts}{cfg.image_ext}" for c in cameras}
        for c in cameras:
            sources[rel[c]] = paths[c]
        g = gnss[row] if np.isfinite(gnss[row]).all() else None
        frames.append(Frame(timestamp=ts, images=rel, rig_from_world=map_from_body.inverse(), gnss=g))
    for f in frames:
        f.cam_from_world = {c: cam_from_rig[c] * f.rig_from_world for c in cameras}
    return frames, sources


def _log_info(
    log_dir: Path, log_id: str, bags: list[Path], calib_dir: Path, images: dict[str, dict[int, Path]],
    frames_in: list[tuple[int, dict[str, Path]]], covered: np.ndarray, traverse: Traverse, h0: float | None,
    n_fix: int,
) -> dict:
    """What was read from a log and how much of it was kept (``FordLog.info``)."""
    s = cumulative_distance(traverse.frame_positions())
    return {
        "log_dir": str(log_dir),
        "log_id": log_id,
        "bags": [str(b) for b in bags],
        "calibration": str(calib_dir),
        "images_per_camera": {c: len(v) for c, v in images.items()},
        "synchronized_frames": len(frames_in),
        "covered_frames": int(covered.sum()),
        "frames": len(traverse.frames),
        "length_m": float(s[-1]) if len(s) else 0.0,
        "gnss_fixes": n_fix,
        "frames_with_gnss": int(sum(f.gnss is not None for f in traverse.frames)),
        "origin_alt_m": h0,
        "timestamp_unit": "microseconds",
        "world_frame": "Ford map frame: north-east-down, origin at (origin_lat, origin_lon)",
    }


def load_log(
    log_dir: str | Path,
    cfg: FordAVConfig | None = None,
    calib_dir: str | Path | None = None,
    bag: str | Path | None = None,
    name: str | None = None,
    cache_dir: str | Path | None = None,
) -> FordLog:
    """Read a Ford AV log: rig, synchronized frames at ``cfg.spacing_m``, poses and GNSS priors.

    ``cache_dir`` keeps the topics read from the bag(s), so that a resumed import skips them.
    """
    cfg = cfg or FordAVConfig()
    log_dir = Path(log_dir)
    if not log_dir.is_dir():
        raise InputError("log folder not found", log_dir)
    cameras = list(cfg.cameras)
    bags = find_bags(log_dir, bag)
    log_id = log_id_of(log_dir, bags)
    if calib_dir is None:
        calib_dir = calib.find_calibration_dir(calibration_candidates(log_dir, _vehicle_of(log_id)), cameras)
    calib_dir = Path(calib_dir)
    cam_from_rig, params = load_rig(calib_dir, cameras, cfg)
    images, cams = _load_cameras(log_dir, log_id, cameras, params, cfg)
    frames_in = _synchronized_frames(images, cameras, cfg, log_dir)

    # ground truth: map_from_body at each image time (one pass over each bag, cached)
    read = [read_bag_cached(b, cfg.pose_topic, cfg.gps_topic, cfg.pose_clock, cfg.gps_clock, cache_dir) for b in bags]
    t_img = np.array([ts for ts, _ in frames_in], dtype=np.int64) * cfg.image_time_scale_ns
    pos, quat, covered = _ground_truth_at(t_img, concat_poses([r[0] for r in read]), frames_in, cameras, cfg, log_dir)
    idx = np.flatnonzero(covered)
    sel = idx[subsample_by_distance(pos[idx], cfg.spacing_m)]
    gnss, h0, n_fix = _gnss_priors(read, t_img[sel], pos[sel, 2], cfg)
    frames, sources = _make_frames(frames_in, sel, pos, quat, gnss, cam_from_rig, cfg)
    traverse = Traverse(
        name=name or log_id, root=Path("."), cameras=cams, frames=frames, cam_from_rig=cam_from_rig, rig_id=RIG_ID
    )
    info = _log_info(log_dir, log_id, bags, calib_dir, images, frames_in, covered, traverse, h0, n_fix)
    return FordLog(traverse, sources, info)


def clock_report(
    log_dir: str | Path,
    cfg: FordAVConfig | None = None,
    image_topic: str = "/image_front_left",
    camera: str = "FL",
    limit: int = 200,
    bag: str | Path | None = None,
) -> dict:
    """Which clock the image names follow: compare them with the bag's ``image_topic`` messages.

    For the first ``limit`` messages, the offset (us) from each message's header stamp and from
    its record time to the nearest image name of ``camera``. Names equal to the header stamps
    mean ``--clock header`` is right for the poses (if the pose stamps use the same clock);
    names equal to the record times mean ``--clock bag``.
    """
    cfg = cfg or FordAVConfig()
    log_dir = Path(log_dir)
    bags = find_bags(log_dir, bag)
    _, images = list_images(log_dir, log_id_of(log_dir, bags), camera, cfg)
    names = np.array(sorted(images), dtype=np.int64) * cfg.image_time_scale_ns
    hdr, rec = header_stamps(bags[0], image_topic, limit)
    if len(hdr) == 0:
        raise InputError(f"topic {image_topic!r} has no messages", bags[0])

    def offsets(t):
        j = np.clip(np.searchsorted(names, t), 1, len(names) - 1)
        cand = np.stack([names[j - 1], names[j]], axis=1)
        d = cand - t[:, None]
        return d[np.arange(len(t)), np.argmin(np.abs(d), axis=1)] / 1000.0

    out = {"messages": int(len(hdr))}
    for key, t in (("header", hdr), ("bag", rec)):
        d = offsets(t)
        out[key] = {
            "median_offset_us": float(np.median(d)),
            "max_abs_offset_us": float(np.max(np.abs(d))),
            "exact_fraction": float(np.mean(np.abs(d) < 1.0)),
        }
    out["suggested_clock"] = min(("header", "bag"), key=lambda k: abs(out[k]["median_offset_us"]))
    return out


# -------------------------------------------------------------------------------- writing


def _place_image(src: Path, dst: Path, mode: str) -> bool:
    """Put one image at ``dst`` (atomically); False when it is already there."""
    if dst.exists() and (mode == "symlink" or dst.stat().st_size == src.stat().st_size):
        return False
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.tmp")
    if tmp.exists() or tmp.is_symlink():
        tmp.unlink()
    if mode == "copy":
        shutil.copyfile(src, tmp)
    elif mode == "hardlink":
        os.link(src, tmp)
    elif mode == "symlink":
        os.symlink(os.path.abspath(src), tmp)
    else:
        raise ValueError(f"copy_mode must be copy, hardlink or symlink, got {mode!r}")
    os.replace(tmp, dst)
    return True


def write_kapture(
    flog: FordLog, out: str | Path, cfg: FordAVConfig | None = None, progress: bool = True, request: dict | None = None
) -> Path:
    """Write a loaded log as a kapture dataset: images first (resumable), then the text files.

    The kapture files are written to a temporary folder and moved into place, and the marker
    ``fordav_import.json`` (config and statistics) is written last: a killed import leaves no
    half-written file and resumes without re-copying images that are already there.
    """
    from ..data.kapture_io import write_traverse

    cfg = cfg or FordAVConfig()
    out = Path(out)
    (out / "sensors" / "records_data").mkdir(parents=True, exist_ok=True)
    marker = out / MARKER
    if marker.exists():
        marker.unlink()  # not complete until rewritten
    items = sorted(flog.sources.items())
    it = items
    if progress:
        from tqdm import tqdm

        it = tqdm(items, desc=f"images -> {out.name}", unit="img", leave=False, disable=None)
    copied = 0
    for rel, src in it:
        copied += _place_image(src, out / "sensors" / "records_data" / rel, cfg.copy_mode)
    tmp = out / ".kapture.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tr = replace(flog.traverse, root=out)
    write_traverse(tr, tmp, gnss_frame="local_ned")  # Ford's map frame is north-east-down
    for f in sorted(tmp.rglob("*")):
        if f.is_file():
            dst = out / f.relative_to(tmp)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(f, dst)
    shutil.rmtree(tmp)
    write_json(marker, {"request": request, "config": cfg.to_json(), **flog.info, "frames": len(tr.frames),
                        "images_copied": copied})
    return out


def _request(cfg: FordAVConfig, log_dir, calib_dir, bag) -> dict:
    """What an import was asked to do (compared to skip a finished one)."""
    def norm(p):
        return None if p is None else str(Path(p).resolve())

    return json.loads(json.dumps({"config": cfg.to_json(), "log_dir": norm(log_dir), "calib": norm(calib_dir),
                                  "bag": norm(bag)}))


def is_complete(out: str | Path, request: dict) -> bool:
    """True when ``out`` holds a finished import made for the same request."""
    marker = Path(out) / MARKER
    if not marker.exists():
        return False
    try:
        info = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return info.get("request") == request


def import_log(
    log_dir: str | Path,
    out: str | Path,
    cfg: FordAVConfig | None = None,
    calib_dir: str | Path | None = None,
    bag: str | Path | None = None,
    force: bool = False,
) -> Path:
    """``placecam import fordav``: one Ford AV log -> one kapture traverse at ``out``."""
    cfg = cfg or FordAVConfig()
    request = _request(cfg, log_dir, calib_dir, bag)
    if not force and is_complete(out, request):
        log.info("%s: already imported, skipping", out)
        return Path(out)
    flog = load_log(log_dir, cfg, calib_dir=calib_dir, bag=bag, cache_dir=Path(out) / CACHE_DIR)
    return write_kapture(flog, out, cfg, request=request)


# ----------------------------------------------------------------------------- experiment


def _concat(logs: list[FordLog], name: str) -> FordLog:
    """One traverse from several logs of one vehicle (frames in timestamp order)."""
    first = logs[0].traverse
    for fl in logs[1:]:
        t = fl.traverse
        for c, cam in first.cameras.items():
            o = t.cameras.get(c)
            if o is None or (o.width, o.height) != (cam.width, cam.height) or not np.allclose(o.params, cam.params):
                raise InputError(f"camera {c} differs between logs of one traverse", t.name)
            if not np.allclose(t.cam_from_rig[c].matrix, first.cam_from_rig[c].matrix):
                raise InputError(f"rig calibration of {c} differs between logs of one traverse", t.name)
    frames = sorted((f for fl in logs for f in fl.traverse.frames), key=lambda f: f.timestamp)
    ts = [f.timestamp for f in frames]
    if len(set(ts)) != len(ts):
        raise InputError(f"duplicate timestamps when joining the logs of {name}")
    sources = {k: v for fl in logs for k, v in fl.sources.items()}
    tr = replace(first, name=name, frames=frames)
    return FordLog(tr, sources, {"logs": [fl.info for fl in logs]})


def _restrict(flog: FordLog, traverse: Traverse) -> FordLog:
    rels = {rel for f in traverse.frames for rel in f.images.values()}
    return FordLog(traverse, {k: v for k, v in flog.sources.items() if k in rels}, flog.info)


def slices_along(traverse: Traverse, slices: list[Slice], stamps: list[tuple[int, int]]) -> list[Slice]:
    """Re-express slices given by (first, last) frame timestamps along ``traverse``."""
    ts = np.array([f.timestamp for f in traverse.frames], dtype=np.int64)
    s = cumulative_distance(traverse.frame_positions())
    out = []
    for sl, (a, b) in zip(slices, stamps, strict=True):
        i, j = int(np.searchsorted(ts, a)), int(np.searchsorted(ts, b))
        out.append(Slice(i, j, float(s[i]), float(s[j]), sl.log, sl.env))
    return out


@dataclass
class _SliceParams:
    """How an experiment's logs are cut into slices (see :func:`import_experiment`)."""

    slice_m: float
    max_gap_m: float
    min_slice_m: float | None
    slice_on: tuple[str, ...]


def _experiment_request(
    cfg: FordAVConfig, root: Path, logs: list[int], traverses: dict[str, tuple[str, str]], envs: dict[int, str],
    sp: _SliceParams, calib_root: str | Path | None,
) -> dict:
    """What an experiment import was asked to do, as JSON would read it back."""
    return json.loads(json.dumps({
        "config": cfg.to_json(), "root": str(root), "logs": logs, "traverses": traverses, "envs": envs,
        "slice_m": sp.slice_m, "max_gap_m": sp.max_gap_m, "min_slice_m": sp.min_slice_m,
        "slice_on": list(sp.slice_on), "calib_root": str(calib_root) if calib_root else None,
    }))


def _previous_summary(done: Path, request: dict) -> dict | None:
    """The summary of a finished experiment import made for ``request``, else None."""
    if not done.is_file():
        return None
    try:
        prev = json.loads(done.read_text(encoding="utf-8"))
    except ValueError:
        prev = {}
    return prev["summary"] if prev.get("request") == request else None


def _find_log_dir(root: Path, date: str, vehicle: str, n: int) -> Path:
    """The folder of log ``n`` of a drive under ``root`` (the first pattern's when none exists)."""
    cands = [root / pat.format(date=date, vehicle=vehicle, n=n) for pat in LOG_DIR_PATTERNS]
    return next((c for c in cands if c.is_dir()), cands[0])


def _load_experiment_log(
    root: Path, out: Path, n: int, traverses: dict[str, tuple[str, str]], slice_on: tuple[str, ...],
    cfg: FordAVConfig, calib_root: str | Path | None,
) -> dict[str, FordLog]:
    """Log ``n`` of every traverse; a drive missing outside ``slice_on`` is skipped (warned)."""
    loaded: dict[str, FordLog] = {}
    for trav, (date, vehicle) in traverses.items():
        log_dir = _find_log_dir(root, date, vehicle, n)
        if not log_dir.is_dir():
            if trav not in slice_on:
                log.warning("log %d has no %s drive (%s); skipped", n, trav, log_dir)
                continue
            raise InputError(f"log folder of the {trav} traverse (log {n}) not found", log_dir)
        cands = calibration_candidates(log_dir, vehicle, Path(calib_root) if calib_root else root)
        cdir = calib.find_calibration_dir(cands, list(cfg.cameras))
        loaded[trav] = load_log(log_dir, cfg, calib_dir=cdir, name=f"{trav}-Log{n}", cache_dir=out / CACHE_DIR)
        log.info("log %d %s: %d frames, %.0f m", n, trav, loaded[trav].info["frames"], loaded[trav].info["length_m"])
    return loaded


def _slice_experiment_log(
    n: int, loaded: dict[str, FordLog], env: str, sp: _SliceParams
) -> tuple[list[Slice], list[tuple[int, int]], dict[str, FordLog]]:
    """Slices of one log (along its training traverse), their (first, last) training timestamps,
    and every traverse of the log cropped to them."""
    trs = {k: v.traverse for k, v in loaded.items()}
    sl = overlapping_slices({k: t for k, t in trs.items() if k in sp.slice_on}, "training", slice_m=sp.slice_m,
                            max_gap_m=sp.max_gap_m, min_slice_m=sp.min_slice_m)
    for s in sl:
        s.log, s.env = str(n), env
    ref = trs["training"]
    stamps = [(ref.frames[s.frame_start].timestamp, ref.frames[s.frame_end].timestamp) for s in sl]
    cropped, _ = crop_to_slices(trs, sl, "training", max_gap_m=sp.max_gap_m)
    return sl, stamps, {trav: _restrict(fl, cropped[trav]) for trav, fl in loaded.items()}


def _log_summary(loaded: dict[str, FordLog], sl: list[Slice]) -> dict:
    """The summary entry of one log: its slices, the kept length and each traverse's size."""
    return {
        "slices": len(sl),
        "kept_m": float(sum(s.length_m for s in sl)),
        **{t: {"frames": loaded[t].info["frames"], "length_m": loaded[t].info["length_m"]} for t in loaded},
    }


def _import_logs(
    root: Path, out: Path, logs: list[int], traverses: dict[str, tuple[str, str]], envs: dict[int, str],
    sp: _SliceParams, cfg: FordAVConfig, calib_root: str | Path | None,
) -> tuple[dict[str, list[FordLog]], list[Slice], list[tuple[int, int]], dict[int, dict]]:
    """Load and slice every log: the cropped logs per traverse, all slices, their (first, last)
    training timestamps, and the summary entry of each log."""
    per_trav: dict[str, list[FordLog]] = {k: [] for k in traverses}
    all_slices: list[Slice] = []
    stamps: list[tuple[int, int]] = []
    per_log: dict[int, dict] = {}
    for n in logs:
        loaded = _load_experiment_log(root, out, n, traverses, sp.slice_on, cfg, calib_root)
        sl, st, cropped = _slice_experiment_log(n, loaded, envs.get(n, ""), sp)
        all_slices += sl
        stamps += st
        for trav, fl in cropped.items():
            per_trav[trav].append(fl)
        per_log[n] = _log_summary(loaded, sl)
    return per_trav, all_slices, stamps, per_log


def _write_experiment(
    per_trav: dict[str, list[FordLog]], out: Path, cfg: FordAVConfig, all_slices: list[Slice],
    stamps: list[tuple[int, int]], logs_path: Path,
) -> dict:
    """Write each joined traverse and the slice table; what was written, for the summary."""
    written = {}
    for trav, fls in per_trav.items():
        if not fls:
            log.warning("no log has a %s drive; nothing written for it", trav)
            continue
        joined = _concat(fls, trav)
        written[trav] = str(write_kapture(joined, out / trav, cfg))
    training = _concat(per_trav["training"], "training").traverse
    final = slices_along(training, all_slices, stamps)
    write_table(logs_table(final), logs_path)
    return {"traverses": written, "logs_csv": str(logs_path), "slices": len(final)}


def import_experiment(
    root: str | Path,
    out: str | Path,
    logs: list[int] | None = None,
    traverses: dict[str, tuple[str, str]] | None = None,
    envs: dict[int, str] | None = None,
    cfg: FordAVConfig | None = None,
    slice_m: float = 1000.0,
    max_gap_m: float = 10.0,
    min_slice_m: float | None = None,
    calib_root: str | Path | None = None,
    logs_csv: str | Path | None = None,
    slice_on: tuple[str, ...] = ("mapping", "training", "query"),
    force: bool = False,
) -> dict:
    """The paper's data: every log's traverses, cut to overlapping ~1 km slices and joined.

    Reads ``root/<date>/<vehicle>/Log<n>/`` (or ``root/<date>-<vehicle>-Log<n>/``) for each traverse (default: the paper's mapping,
    training and query drives), keeps the stretches where all traverses overlap, cut into
    slices along the training traverse, and writes ``out/<traverse>/`` kapture datasets plus
    ``logs.csv`` (``log, env, s_start_m, s_end_m`` per slice, along the written training traverse).

    Only the traverses named in ``slice_on`` decide where slices are; any other (e.g. a second
    query drive such as the 2022 one, which the paper uses on a part of log 1 only) is cropped to
    the slices and may be missing for some logs. A finished import with the same request is
    skipped unless ``force``; an interrupted one resumes (bags are cached, images not re-copied).
    """
    cfg = cfg or FordAVConfig()
    root, out = Path(root), Path(out)
    logs = list(logs or PAPER_ENVS)
    traverses = dict(traverses or PAPER_TRAVERSES)
    envs = {**PAPER_ENVS, **(envs or {})}
    if "training" not in traverses:
        raise ValueError("the traverses must include 'training' (slices are cut along it)")
    sp = _SliceParams(slice_m, max_gap_m, min_slice_m, slice_on)
    request = _experiment_request(cfg, root, logs, traverses, envs, sp, calib_root)
    done = out / EXPERIMENT_MARKER
    prev = None if force else _previous_summary(done, request)
    if prev is not None:
        log.info("%s: already imported, skipping", out)
        return prev
    if done.exists():
        done.unlink()
    per_trav, all_slices, stamps, per_log = _import_logs(root, out, logs, traverses, envs, sp, cfg, calib_root)
    summary: dict = {"logs": per_log}
    if not all_slices:
        raise InputError("no stretch where all traverses overlap; check the logs and --max-gap-m", root)
    logs_path = Path(logs_csv) if logs_csv else out / "logs.csv"
    summary.update(_write_experiment(per_trav, out, cfg, all_slices, stamps, logs_path))
    summary = json.loads(json.dumps(summary))
    write_json(done, {"request": request, "summary": summary})
    return summary
