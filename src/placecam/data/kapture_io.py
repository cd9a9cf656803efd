"""Read and write kapture datasets (through the kapture package) as :class:`Traverse` objects.

Conventions (kapture's own): trajectories hold ``device_from_world`` poses, rigs.txt holds
``cam_from_rig``, so ``cam_from_world = cam_from_rig * rig_from_world``. GNSS records hold
x, y, z in the dataset's local metric frame (east, north, up in metres) for placecam's
synthetic data; real data may carry any metric frame as long as every traverse uses the same.

Reading checks the text files line by line first (:func:`check_kapture_text`): kapture's own
readers keep the last of two lines with one key, drop the records of an unknown sensor and
accept NaN or zero quaternions without a word, so each of those is an error here naming the
file and the line. A camera with images but no pose in a frame with ground truth is an error
too (its rows would carry no error).

Datasets as other tools write them (docs/localization.md, "Reading kapture datasets"): the rig
is the one trajectories.txt names, composed down to the cameras through nested rigs; poses and
GNSS fixes on a clock of their own are interpolated to the camera record timestamps (never
extrapolated, never across more than :data:`MAX_POSE_GAP_US` / :data:`MAX_GNSS_GAP_US`); GNSS
in longitude/latitude, two GNSS sensors, camera ids that are no folder name or a results
name, and a byte-order mark are errors.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..utils.geometry import Pose
from .dataset import CAMERA_MODEL_NUM_PARAMS, Camera, Frame, Traverse
from .results import GPNP_VARIANTS, SUBSET_PREFIX, is_multi_camera
from .time_groups import interpolate_pose

log = logging.getLogger(__name__)

GNSS_SENSOR_ID = "gnss"

# Records on a clock of their own (an INS's poses, a GNSS receiver's fixes: timestamps that are
# not camera record timestamps) are interpolated to each camera record timestamp between the
# two neighbouring samples, only when those are at most this far apart (kapture timestamps,
# microseconds) and never beyond the first or last sample. 0.2 s of a car at 20 m/s is 4 m,
# over which slerp and lerp of a smooth drive are within millimetres; 2 s bridges one missed
# fix of a 1 Hz receiver. A device whose every record is at a camera record timestamp is on
# the cameras' clock: a frame without its record has none (a GNSS dropout stays a dropout).
MAX_POSE_GAP_US = 200_000
MAX_GNSS_GAP_US = 2_000_000

# Geographic coordinate systems (x, y = longitude, latitude in degrees) that a GNSS sensor of
# sensors.txt may declare: WGS 84 (2D, 3D) and the national datums kapture's converters meet.
GEOGRAPHIC_EPSG = frozenset({4326, 4979, 4258, 4937, 4269, 4267, 6318, 4617, 4283, 7844, 4612,
                             6668, 4490, 4167, 4619, 4674, 4230, 4314, 4277, 4171, 4965})
GEOGRAPHIC_NAMES = frozenset({"WGS84", "WGS1984", "CRS84", "OGCCRS84", "LATLON", "LONLAT",
                              "LATLONALT", "LONLATALT", "LLA", "LLH", "GEOGRAPHIC", "GEODETIC"})


def _pose_from_kapture(p) -> Pose:
    return Pose(np.asarray(p.r_raw, dtype=np.float64), np.asarray(p.t_raw, dtype=np.float64))


def _pose_to_kapture(p: Pose):
    import kapture

    return kapture.PoseTransform(r=p.qvec.tolist(), t=p.tvec.tolist())


# --------------------------------------------------------------------------------------------
# Reading. kapture's CSV readers keep the last of two lines with the same key, drop records of
# unknown sensors, and accept NaN or zero quaternions, all without a word; placecam reads each
# text file once more, line by line with kapture's own splitting rules, and refuses what
# kapture would silently get wrong. kapture stays the reader of record of the values.

POSE_FIELDS = ("qw", "qx", "qy", "qz", "tx", "ty", "tz")


def _rows(path: Path, fields: tuple[str, ...], exact: bool = True) -> list[tuple[str, list[str]]]:
    """The rows of a kapture CSV file as (``"line N"``, fields), split as
    ``kapture.io.csv.table_from_file`` splits them (comment and blank lines skipped, fields
    stripped); a row with the wrong number of fields is an error naming its line."""
    try:
        with open(path) as f:
            lines = f.readlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"could not read the file: {exc}", path) from exc
    if lines and lines[0].startswith("\ufeff"):
        raise InputError("the file starts with a UTF-8 byte-order mark, which kapture's reader "
                         "takes for part of the first field: save it as UTF-8 without one",
                         path, "line 1")
    out = []
    for n, line in enumerate(lines, 1):
        line = line.rstrip("\n\r")
        if not line.strip() or line.startswith("#"):
            continue
        row = [v.strip() for v in line.split(",")]
        if (len(row) != len(fields)) if exact else (len(row) < len(fields)):
            want = f"{len(fields)}" if exact else f"at least {len(fields)}"
            raise InputError(f"expected {want} fields ({', '.join(fields)}), got {len(row)}",
                             path, f"line {n}")
        out.append((f"line {n}", row))
    return out


def _number(v: str, what: str, path: Path, rec: str) -> float:
    try:
        return float(v)
    except ValueError:
        raise InputError(f"{what} {v!r} is not a number", path, rec) from None


def _timestamp(v: str, path: Path, rec: str) -> int:
    try:
        return int(v)
    except ValueError:
        raise InputError(f"timestamp {v!r} is not an integer", path, rec) from None


def _check_pose(row: list[str], subject: str, path: Path, rec: str) -> None:
    """The seven pose fields (qw..tz) at the end of ``row``: numbers, a finite non-zero
    quaternion and a finite translation."""
    vals = [_number(v, k, path, rec) for k, v in zip(POSE_FIELDS, row[-7:])]
    q, t = vals[:4], vals[4:]
    if not all(map(math.isfinite, q)):
        raise InputError(f"{subject}: quaternion ({', '.join(row[-7:-3])}) is not finite", path, rec)
    if not any(q):
        raise InputError(f"{subject}: quaternion ({', '.join(row[-7:-3])}) is zero", path, rec)
    if not 0 < math.hypot(*q) < math.inf:
        raise InputError(f"{subject}: quaternion ({', '.join(row[-7:-3])}) cannot be normalised",
                         path, rec)
    if not all(map(math.isfinite, t)):
        raise InputError(f"{subject}: translation ({', '.join(row[-3:])}) is not finite", path, rec)


def _no_duplicate(seen: dict, key, rec: str, what: str, path: Path) -> None:
    if key in seen:
        raise InputError(f"duplicate {what} (first on {seen[key]})", path, rec)
    seen[key] = rec


def _known(ids) -> str:
    return ", ".join(sorted(ids)) or "none"


@dataclass
class _Checked:
    """What the line-by-line check of a dataset's text files learned: the line of each
    sensor, the sensor types, the rig ids."""

    sensor_line: dict[str, str]
    sensor_type: dict[str, str]
    rig_ids: set[str]

    @property
    def cameras(self) -> set[str]:
        return {s for s, t in self.sensor_type.items() if t == "camera"}


@functools.cache
def kapture_camera_models() -> tuple[str, ...]:
    """The camera models both kapture and placecam (pycolmap) know, in COLMAP's order."""
    import kapture

    return tuple(m for m in CAMERA_MODEL_NUM_PARAMS if m in kapture.CameraType.__members__)


def _check_camera_id(sid: str, path: Path, rec: str) -> None:
    """A camera id names its folders of maps and results, and its rows of the results table:
    one path component, and no name of a multi-camera row (gpnp, its variants and subsets)."""
    if not sid or sid in (".", "..") or "/" in sid or "\\" in sid:
        raise InputError(f"camera id {sid!r} is not a folder name (it names the camera's folders "
                         "of maps and results): use an id without '/' or '\\', not '.' or '..'",
                         path, rec)
    if is_multi_camera(sid):
        names = ", ".join([*GPNP_VARIANTS.values(), f"{SUBSET_PREFIX}<cameras>"])
        raise InputError(f"camera id {sid!r} is reserved: the results table names the "
                         f"multi-camera estimates so ({names}); rename the camera", path, rec)


def _check_header(path: Path) -> None:
    """kapture reads the dataset's format version from sensors.txt's first line: without it,
    its reader fails on ``float(None)``; named here instead."""
    from kapture.io.csv import get_version_from_csv_file

    if path.is_file() and get_version_from_csv_file(str(path)) is None:
        raise InputError("the first line is not kapture's header ('# kapture format: 1.1'), "
                         "from which kapture's reader takes the format version: add it",
                         path, "line 1")


def _check_sensors(path: Path) -> _Checked:
    lines: dict[str, str] = {}
    types: dict[str, str] = {}
    rows = _rows(path, ("sensor_id", "name", "sensor_type"), exact=False)  # a BOM named first
    _check_header(path)
    for rec, row in rows:
        sid, typ = row[0], row[2]
        _no_duplicate(lines, sid, rec, f"sensor id {sid!r}", path)
        types[sid] = typ
        if typ == "gnss" and len(row) < 4:
            raise InputError(f"GNSS sensor {sid!r}: no coordinate system after the sensor type "
                             "(kapture reads it as the first parameter: the trajectories' "
                             "metric frame, e.g. local_enu)", path, rec)
        if typ != "camera":
            continue
        _check_camera_id(sid, path, rec)
        if len(row) < 6:
            raise InputError(f"camera {sid!r}: expected the model, width, height and parameters "
                             f"after the sensor type, got {len(row) - 3} fields", path, rec)
        vals = [_number(v, f"camera {sid!r} parameter", path, rec) for v in row[4:]]
        if not np.isfinite(vals).all():
            raise InputError(f"camera {sid!r}: parameters ({', '.join(row[4:])}) are not all "
                             "finite", path, rec)
        if not all(v > 0 and v == int(v) for v in vals[:2]):
            raise InputError(f"camera {sid!r}: width and height must be positive integers, got "
                             f"{row[4]}, {row[5]}", path, rec)
        supported = kapture_camera_models()
        if row[3] == "UNKNOWN_CAMERA":  # kapture_import_image_folder's: size only
            raise InputError(
                f"camera {sid!r}: model UNKNOWN_CAMERA (an image folder imported without "
                "calibration) has no intrinsics, and localization needs them: give the "
                "camera's calibration in sensors.txt, e.g. SIMPLE_RADIAL, width, height, f, cx, "
                f"cy, k (COLMAP's first guess: f = 1.2 x {max(int(vals[0]), int(vals[1]))}, the "
                "larger side; cx, cy the image centre; k = 0)", path, rec)
        if row[3] in CAMERA_MODEL_NUM_PARAMS and row[3] not in supported:
            raise InputError(f"camera {sid!r}: kapture cannot store COLMAP's camera model "
                             f"{row[3]} (supported: {', '.join(supported)})", path, rec)
        try:
            Camera(sid, row[3], int(vals[0]), int(vals[1]), vals[2:])
        except ValueError as exc:
            raise InputError(f"{exc} (supported: {', '.join(supported)})", path, rec) from exc
    return _Checked(lines, types, set())


def _check_rigs(path: Path, chk: _Checked) -> None:
    seen: dict = {}
    unknown: dict[str, set[str]] = {}
    rows = _rows(path, ("rig_id", "sensor_id", *POSE_FIELDS))
    rig_ids = {row[0] for _, row in rows}
    for rec, row in rows:
        rig, sid = row[0], row[1]
        if rig in chk.sensor_type:
            raise InputError(f"rig id {rig!r} is also a sensor id of sensors.txt", path, rec)
        _no_duplicate(seen, (rig, sid), rec, f"entry of sensor {sid!r} in rig {rig!r}", path)
        _check_pose(row, f"the pose of sensor {sid!r} in rig {rig!r}", path, rec)
        if sid not in chk.sensor_type and sid not in rig_ids:
            unknown.setdefault(rig, set()).add(sid)
    for rig, sids in unknown.items():
        log.info("%s: rig %r names sensors that sensors.txt does not list (%s); their entries "
                 "are not used", path, rig, _known(sids))
    chk.rig_ids = rig_ids


def _check_trajectories(path: Path, chk: _Checked) -> None:
    seen: dict = {}
    devices = set(chk.sensor_type) | chk.rig_ids
    for rec, row in _rows(path, ("timestamp", "device_id", *POSE_FIELDS)):
        ts, dev = _timestamp(row[0], path, rec), row[1]
        if dev not in devices:
            raise InputError(f"unknown device {dev!r}: neither a sensor of sensors.txt nor a rig "
                             f"of rigs.txt (known: {_known(devices)})", path, rec)
        _no_duplicate(seen, (ts, dev), rec, f"pose for timestamp {ts} and device {dev!r}", path)
        _check_pose(row, f"the pose of device {dev!r} at timestamp {ts}", path, rec)


def _check_records_camera(path: Path, chk: _Checked) -> None:
    seen: dict = {}
    cams = chk.cameras
    for rec, row in _rows(path, ("timestamp", "device_id", "image_path")):
        ts, cam = _timestamp(row[0], path, rec), row[1]
        if cam not in cams:
            what = "a sensor of another type" if cam in chk.sensor_type else "not in sensors.txt"
            raise InputError(f"unknown camera {cam!r}: {what} (cameras of sensors.txt: "
                             f"{_known(cams)})", path, rec)
        _no_duplicate(seen, (ts, cam), rec, f"record for timestamp {ts} and camera {cam!r}", path)
        if not row[2]:
            raise InputError(f"empty image path for timestamp {ts} and camera {cam!r}", path, rec)


def _check_records_gnss(path: Path, chk: _Checked) -> None:
    seen: dict = {}
    gnss = {s for s, t in chk.sensor_type.items() if t == "gnss"}
    for rec, row in _rows(path, ("timestamp", "device_id", "x", "y", "z", "utc"), exact=False):
        ts, dev = _timestamp(row[0], path, rec), row[1]
        if len(row) > 7:
            raise InputError(f"expected 6 or 7 fields (timestamp, device_id, x, y, z, utc[, dop]), "
                             f"got {len(row)}", path, rec)
        if dev not in gnss:
            raise InputError(f"unknown GNSS sensor {dev!r} (GNSS sensors of sensors.txt: "
                             f"{_known(gnss)})", path, rec)
        _no_duplicate(seen, (ts, dev), rec, f"record for timestamp {ts} and sensor {dev!r}", path)
        xyz = [_number(v, k, path, rec) for k, v in zip("xyz", row[2:5])]
        if np.isinf(xyz).any():
            raise InputError(f"position ({', '.join(row[2:5])}) is infinite (write nan for no fix)",
                             path, rec)
        for k, v in zip(("utc", "dop"), row[5:]):
            _number(v, k, path, rec)


def check_kapture_text(path: str | Path) -> _Checked:
    """Check the text files of a kapture dataset line by line, as placecam reads them:
    no duplicate key, no record of an unknown sensor, finite non-zero poses. Raises
    :class:`InputError` naming the file and the line."""
    sensors = Path(path) / "sensors"
    chk = _check_sensors(sensors / "sensors.txt")
    for name, check in (("rigs.txt", _check_rigs), ("trajectories.txt", _check_trajectories),
                        ("records_camera.txt", _check_records_camera),
                        ("records_gnss.txt", _check_records_gnss)):
        if (sensors / name).exists():
            check(sensors / name, chk)
    return chk


def read_traverse(path: str | Path, name: str | None = None) -> Traverse:
    """Load a kapture dataset folder into a :class:`Traverse`.

    Frames are the timestamps of records_camera; ground truth comes from trajectories.txt
    (the poses of the rig it names, composed with the rig down to the cameras, or per-camera
    poses), the prior from records_gnss.txt when present; poses and fixes on a clock of their
    own are interpolated to the frames (see :data:`MAX_POSE_GAP_US`). The text files are
    checked first (:func:`check_kapture_text`); a camera with images but no pose in a frame
    with ground truth is an error (it would have no ground truth).
    """
    path = Path(path)
    sensors_file = path / "sensors" / "sensors.txt"
    if not sensors_file.exists():
        raise InputError("not a kapture dataset (sensors/sensors.txt is missing)", path)
    chk = check_kapture_text(path)
    kd = _kapture_data(path)
    if kd.records_camera is None or len(kd.records_camera) == 0:
        raise InputError("the dataset has no camera records (records_camera.txt)", path)

    cameras: dict[str, Camera] = {}
    for sid, s in kd.sensors.items():
        if s.sensor_type != "camera":
            continue
        params = [float(v) for v in s.camera_params]
        try:
            cameras[sid] = Camera(sid, s.camera_type.name, int(params[0]), int(params[1]), params[2:])
        except ValueError as exc:
            raise InputError(str(exc), sensors_file, chk.sensor_line.get(sid, sid)) from exc

    in_use = {cid for recs in kd.records_camera.values() for cid in recs if cid in cameras}
    rig_id, cam_from_rig = _rig(kd, cameras, in_use, path)
    times = np.array(sorted(kd.records_camera.keys()), dtype=np.int64)
    devices = set(cameras) | ({rig_id} - {None})
    poses = _poses_at(kd.trajectories or {}, devices, times, path)
    gnss = _gnss_at(kd, chk, times, path)
    frames = _frames(kd, cameras, cam_from_rig, rig_id, poses, gnss)
    _check_ground_truth(frames, cam_from_rig, rig_id, path)
    return Traverse(
        name=name or path.name,
        root=path,
        cameras=cameras,
        frames=frames,
        cam_from_rig=cam_from_rig,
        rig_id=rig_id,
    )


def _kapture_data(path: Path):
    """The dataset through kapture's reader, only what placecam uses (a foreign dataset's
    lidar or wifi records are not read); kapture's own failures are an error naming it."""
    import kapture
    from kapture.io.csv import kapture_from_dir

    try:
        return kapture_from_dir(
            str(path),
            skip_list=[kapture.Keypoints, kapture.Descriptors, kapture.GlobalFeatures,
                       kapture.Matches, kapture.Points3d, kapture.Observations,
                       kapture.RecordsDepth, kapture.RecordsLidar, kapture.RecordsWifi,
                       kapture.RecordsBluetooth, kapture.RecordsAccelerometer,
                       kapture.RecordsGyroscope, kapture.RecordsMagnetic],
        )
    except Exception as exc:  # kapture raises bare asserts / ValueErrors on malformed files
        reason = str(exc) or type(exc).__name__
        raise InputError(f"kapture could not read the dataset: {reason}", path) from exc


# --------------------------------------------------------------------------------------------
# The rig: the one trajectories.txt names (else the top-level rig of rigs.txt with the most
# cameras in use), composed down to the cameras through nested rigs, as kapture-localization's
# get_top_level_rig_ids reads a car -> camera rig -> cameras tree.


def _rig_members(rigs, rig_id: str, cameras: dict[str, Camera], path: Path) -> dict[str, Pose]:
    """``cam_from_rig`` of every camera that rig ``rig_id`` holds, directly (its rigs.txt pose
    as it is) or through inner rigs (``cam_from_inner * inner_from_rig``)."""
    out: dict[str, Pose] = {}
    todo: list[tuple[str, Pose | None, tuple[str, ...]]] = [(rig_id, None, (rig_id,))]
    while todo:
        rid, x_from_top, chain = todo.pop()
        for sid, p in rigs[rid].items():
            pose = _pose_from_kapture(p) if x_from_top is None else _pose_from_kapture(p) * x_from_top
            if sid in rigs:
                if sid in chain:
                    raise InputError(f"rig {sid!r} holds itself ({' -> '.join((*chain, sid))})",
                                     path / "sensors" / "rigs.txt")
                todo.append((sid, pose, (*chain, sid)))
            elif sid in cameras:
                if sid in out:
                    raise InputError(f"rig {rig_id!r} holds camera {sid!r} twice (through "
                                     "nested rigs): keep one entry", path / "sensors" / "rigs.txt")
                out[sid] = pose
    return out


def _rig(kd, cameras: dict[str, Camera], in_use: set[str],
         path: Path) -> tuple[str | None, dict[str, Pose]]:
    """The rig of the traverse and ``cam_from_rig`` of its cameras (see above); an error when
    trajectories.txt holds the poses of several rigs of the cameras in use. A posed rig without
    them is still the rig, so that its frames' cameras are an error naming rigs.txt."""
    if not kd.rigs:
        return None, {}
    members = {rid: _rig_members(kd.rigs, rid, cameras, path) for rid in kd.rigs}
    used = {rid: set(m) & in_use for rid, m in members.items()}
    named = {dev for poses in (kd.trajectories or {}).values() for dev in poses} & set(kd.rigs)
    posed = sorted(rid for rid in named if used[rid]) or sorted(named)[:1]
    if len(posed) > 1:
        cams = _known(set().union(*(used[r] for r in posed)))
        raise InputError(f"poses of {len(posed)} rigs ({', '.join(map(repr, posed))}) for the "
                         f"cameras in use ({cams}): placecam reads one rig's trajectory; keep "
                         "the poses of one rig", path / "sensors" / "trajectories.txt")
    if posed:
        rig_id = posed[0]
    else:
        inner = {sid for rig in kd.rigs.values() for sid in rig if sid in kd.rigs}
        top = sorted((rid for rid in kd.rigs if rid not in inner and used[rid]),
                     key=lambda r: (-len(used[r]), r))
        if not top:
            return None, {}
        rig_id = top[0]
        if len(top) > 1:
            log.warning("%s: %d rigs hold cameras in use and trajectories.txt names none: using "
                        "%r (cameras %s)", path, len(top), rig_id, _known(used[rig_id]))
    return rig_id, members[rig_id]


# --------------------------------------------------------------------------------------------
# Poses and GNSS fixes at the camera record timestamps.


def _brackets(times: np.ndarray, at: np.ndarray, max_gap: int) -> tuple[np.ndarray, np.ndarray,
                                                                          np.ndarray]:
    """Where each time of ``at`` lies among the sorted sample ``times``: the indices of the
    samples before and after it and the weight of the one after; a sample at that very time
    gives ``lo == hi`` and weight 0. ``lo`` is -1 before the first or after the last sample and
    between two samples more than ``max_gap`` apart (0: exact matches only)."""
    n = len(times)
    if n == 0:
        return np.full(len(at), -1), np.full(len(at), -1), np.zeros(len(at))
    k = np.searchsorted(times, at)
    hi = np.minimum(k, n - 1)
    exact = (k < n) & (times[hi] == at)
    lo = np.where(exact, hi, k - 1)
    gap = times[hi] - times[np.maximum(lo, 0)]
    ok = exact | ((k > 0) & (k < n) & (gap <= max_gap))
    w = np.where(exact | ~ok, 0.0, (at - times[np.maximum(lo, 0)]) / np.maximum(gap, 1))
    return np.where(ok, lo, -1), hi, w


def _own_clock(times: np.ndarray, record_times: np.ndarray) -> bool:
    """Whether a device's samples run on a clock of their own: some are at no camera record
    timestamp (``record_times`` sorted)."""
    k = np.minimum(np.searchsorted(record_times, times), len(record_times) - 1)
    return not bool((record_times[k] == times).all())


def _poses_at(trajectories, devices: set[str], at: np.ndarray,
              path: Path) -> dict[str, dict[int, Pose]]:
    """Per device (the rig, the cameras), its pose at each camera record timestamp ``at``: the
    trajectory's pose there, or, on a clock of its own, interpolated between the neighbouring
    poses at most :data:`MAX_POSE_GAP_US` apart (rotation slerp, position lerp)."""
    track: dict[str, dict[int, object]] = {}
    for ts, poses in trajectories.items():
        for dev, p in poses.items():
            if dev in devices:
                track.setdefault(dev, {})[int(ts)] = p
    out: dict[str, dict[int, Pose]] = {}
    for dev, samples in sorted(track.items()):
        times = np.array(sorted(samples), dtype=np.int64)
        if not _own_clock(times, at):  # every pose at a frame: read as it is
            out[dev] = {t: _pose_from_kapture(p) for t, p in samples.items()}
            continue
        lo, hi, w = _brackets(times, at, MAX_POSE_GAP_US)
        got: dict[int, Pose] = {}
        for i in np.flatnonzero(lo >= 0).tolist():
            a = _pose_from_kapture(samples[int(times[lo[i]])])
            got[int(at[i])] = a if lo[i] == hi[i] else interpolate_pose(
                a, _pose_from_kapture(samples[int(times[hi[i]])]), float(w[i]))
        if not got:
            log.warning("%s: %d poses of device %r on a clock of its own, none at a camera record "
                        "timestamp or between two poses at most %g s apart around one: no "
                        "ground truth from them", path / "sensors" / "trajectories.txt",
                        len(times), dev, MAX_POSE_GAP_US / 1e6)
        elif len(got) < len(at):
            log.info("%s: device %r has no pose at %d of %d camera record timestamps (outside "
                     "its poses, or between two more than %g s apart)",
                     path / "sensors" / "trajectories.txt", dev, len(at) - len(got), len(at),
                     MAX_POSE_GAP_US / 1e6)
        out[dev] = got
    return out


def is_geographic_crs(code: str) -> bool:
    """Whether a GNSS sensor's coordinate system (its sensors.txt parameter: ``EPSG:4326``,
    ``urn:ogc:def:crs:EPSG::4979``, ``WGS84``, ...) is geographic (longitude, latitude in
    degrees): an EPSG code of :data:`GEOGRAPHIC_EPSG` or a name of :data:`GEOGRAPHIC_NAMES`."""
    m = re.search(r"EPSG(?::[\d.]*)?:(\d+)", code.upper())
    if m:
        return int(m.group(1)) in GEOGRAPHIC_EPSG
    return re.sub(r"[\s:_\-./]", "", code.upper()) in GEOGRAPHIC_NAMES


def _gnss_sensor(kd, chk: _Checked, path: Path) -> str | None:
    """The GNSS sensor whose records are the prior (None without records); an error for the
    records of several sensors and for a sensor in longitude/latitude."""
    recorded = sorted({sid for recs in (kd.records_gnss or {}).values() for sid in recs})
    if not recorded:
        return None
    if len(recorded) > 1:
        raise InputError(f"records of {len(recorded)} GNSS sensors ({', '.join(recorded)}): "
                         "placecam reads one prior per frame and would mix them; keep one "
                         "sensor's records in records_gnss.txt",
                         path / "sensors" / "records_gnss.txt")
    sid = recorded[0]
    params = kd.sensors[sid].sensor_params
    crs = str(params[0]) if params else ""
    if is_geographic_crs(crs):
        raise InputError(
            f"GNSS sensor {sid!r} declares {crs}, a geographic coordinate system: its records "
            "are longitude and latitude in degrees, not metres of the trajectories' frame; "
            "convert them to that metric frame first (placecam.importers.enu.geodetic_to_enu("
            "lat, lon, h, lat0, lon0, h0) gives east, north, up in metres from an origin) and "
            "declare that frame instead", path / "sensors" / "sensors.txt",
            chk.sensor_line.get(sid, f"sensor {sid!r}"))
    return sid


def _gnss_at(kd, chk: _Checked, at: np.ndarray, path: Path) -> dict[int, np.ndarray]:
    """The GNSS fix [x, y, z] at each camera record timestamp ``at`` that has one: the record
    there, or, on the receiver's own clock, interpolated linearly between the neighbouring
    fixes at most :data:`MAX_GNSS_GAP_US` apart. A fix needs x and y; z may be NaN."""
    sid = _gnss_sensor(kd, chk, path)
    if sid is None:
        return {}
    recs = {int(ts): r[sid] for ts, r in kd.records_gnss.items() if sid in r}
    times = np.array(sorted(recs), dtype=np.int64)
    xyz = np.array([[recs[t].x, recs[t].y, recs[t].z] for t in times.tolist()], dtype=np.float64)
    lo, hi, w = _brackets(times, at, MAX_GNSS_GAP_US if _own_clock(times, at) else 0)
    ok = lo >= 0
    ok[ok] = np.isfinite(xyz[lo[ok], :2]).all(1) & np.isfinite(xyz[hi[ok], :2]).all(1)
    exact = ok & (lo == hi)
    val = (1.0 - w[ok, None]) * xyz[lo[ok]] + w[ok, None] * xyz[hi[ok]]
    val[exact[ok]] = xyz[lo[exact]]  # a record at the frame's time, as it is
    if not ok.any():
        log.warning("%s: %d records of GNSS sensor %r, none at a camera record timestamp (or "
                    "between two fixes at most %g s apart around one) with a fix: the traverse "
                    "has no GNSS prior", path / "sensors" / "records_gnss.txt", len(times), sid,
                    MAX_GNSS_GAP_US / 1e6)
    return {int(t): v for t, v in zip(at[ok].tolist(), val)}


def _frames(kd, cameras: dict[str, Camera], cam_from_rig: dict[str, Pose], rig_id: str | None,
            poses: dict[str, dict[int, Pose]], gnss: dict[int, np.ndarray]) -> list[Frame]:
    """The frames of a kapture dataset: images, poses (rig poses composed with the rig, then
    per-camera poses; read or interpolated, ``poses``) and the GNSS prior (``gnss``)."""
    rig = poses.get(rig_id, {}) if rig_id is not None else {}
    cam_poses = {cid: p for cid, p in poses.items() if cid in cameras}
    frames: list[Frame] = []
    for ts in sorted(kd.records_camera.keys()):
        images = {cid: fn for cid, fn in kd.records_camera[ts].items() if cid in cameras}
        if not images:
            continue
        ts = int(ts)
        fr = Frame(timestamp=ts, images=images)
        if ts in rig:
            fr.rig_from_world = rig[ts]
            for cid in images:
                if cid in cam_from_rig:
                    fr.cam_from_world[cid] = cam_from_rig[cid] * fr.rig_from_world
        for cid, track in cam_poses.items():
            if ts in track:
                fr.cam_from_world[cid] = track[ts]
        if ts in gnss:
            fr.gnss = gnss[ts]
        frames.append(fr)
    return frames


def _check_ground_truth(frames: list[Frame], cam_from_rig: dict[str, Pose], rig_id: str | None,
                        path: Path) -> None:
    """Every camera with an image in a frame with ground truth has a pose there."""
    for fr in frames:
        if fr.rig_from_world is None and not fr.cam_from_world:
            continue
        for cid in sorted(fr.images):
            if cid in fr.cam_from_world:
                continue
            if fr.rig_from_world is not None:
                raise InputError(
                    f"recorded in records_camera.txt but not in rig {rig_id!r}, so its images "
                    "have no ground-truth pose: add it to the rig or leave the camera out",
                    path / "sensors" / "rigs.txt", f"camera {cid!r}")
            raise InputError(
                f"camera {cid!r} has an image (records_camera.txt) but no pose, while other "
                "cameras have one: its image has no ground truth",
                path / "sensors" / "trajectories.txt", f"timestamp {fr.timestamp}")


def kapture_sensors(cameras: dict[str, Camera], only: list[str] | None = None):
    """kapture ``Sensors`` of the cameras (all, or those named in ``only``)."""
    import kapture

    sensors = kapture.Sensors()
    for cid in (only if only is not None else list(cameras)):
        cam = cameras[cid]
        if cam.model not in kapture_camera_models():
            raise InputError(f"kapture cannot store COLMAP's camera model {cam.model} "
                             f"(supported: {', '.join(kapture_camera_models())})", "sensors.txt",
                             f"camera {cid}")
        sensors[cid] = kapture.Camera(cam.model, [cam.width, cam.height, *cam.params.tolist()],
                                      name=cid)
    return sensors


def kapture_rig(cam_from_rig: dict[str, Pose], rig_id: str | None):
    """kapture ``Rigs`` holding one rig (``rig_id``, default "rig") of ``cam_from_rig``."""
    import kapture

    rigs = kapture.Rigs()
    for cid, p in cam_from_rig.items():
        rigs[rig_id or "rig", cid] = _pose_to_kapture(p)
    return rigs


def write_traverse(traverse: Traverse, path: str | Path, utc_from_timestamp=None,
                   gnss_frame: str = "local_enu") -> None:
    """Write the traverse's sensors, rig, trajectories, camera and GNSS records as kapture.

    Images are not copied: they are expected under ``path/sensors/records_data`` already.
    Rig poses are written when the traverse has a rig, else per-camera poses. ``gnss_frame``
    names the metric frame of the GNSS x, y, z (the poses' frame) in sensors.txt.
    """
    import kapture
    from kapture.io.csv import kapture_to_dir

    path = Path(path)
    sensors = kapture_sensors(traverse.cameras)
    rigs = kapture_rig(traverse.cam_from_rig, traverse.rig_id) if traverse.cam_from_rig else None
    trajectories = kapture.Trajectories()
    records = kapture.RecordsCamera()
    gnss = kapture.RecordsGnss()
    has_gnss = False
    for f in traverse.frames:
        for cid, fn in f.images.items():
            records[f.timestamp, cid] = fn
        if rigs is not None and f.rig_from_world is not None:
            trajectories[f.timestamp, traverse.rig_id or "rig"] = _pose_to_kapture(f.rig_from_world)
        else:
            for cid, p in f.cam_from_world.items():
                trajectories[f.timestamp, cid] = _pose_to_kapture(p)
        if f.gnss is not None:
            has_gnss = True
            utc = int(utc_from_timestamp(f.timestamp)) if utc_from_timestamp else int(f.timestamp)
            gnss[f.timestamp, GNSS_SENSOR_ID] = kapture.RecordGnss(
                float(f.gnss[0]), float(f.gnss[1]), float(f.gnss[2]), utc, 0.0
            )
    if has_gnss:
        sensors[GNSS_SENSOR_ID] = kapture.create_sensor("gnss", [gnss_frame], name="gnss prior")
    kd = kapture.Kapture(
        sensors=sensors,
        rigs=rigs,
        trajectories=trajectories if len(trajectories) else None,
        records_camera=records,
        records_gnss=gnss if has_gnss else None,
    )
    path.mkdir(parents=True, exist_ok=True)
    kapture_to_dir(str(path), kd)


def write_trajectories(poses: dict[tuple[int, str], Pose], path: str | Path) -> None:
    """Write estimated ``cam_from_world`` poses as a kapture trajectories.txt (atomically)."""
    import kapture
    from kapture.io.csv import trajectories_to_file

    traj = kapture.Trajectories()
    for (ts, cid), p in sorted(poses.items()):
        traj[int(ts), cid] = _pose_to_kapture(p)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    trajectories_to_file(str(tmp), traj)
    os.replace(tmp, path)
