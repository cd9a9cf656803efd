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
"""

from __future__ import annotations

import functools
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..utils.geometry import Pose
from .dataset import CAMERA_MODEL_NUM_PARAMS, Camera, Frame, Traverse

log = logging.getLogger(__name__)

GNSS_SENSOR_ID = "gnss"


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


def _check_sensors(path: Path) -> _Checked:
    lines: dict[str, str] = {}
    types: dict[str, str] = {}
    for rec, row in _rows(path, ("sensor_id", "name", "sensor_type"), exact=False):
        sid, typ = row[0], row[2]
        _no_duplicate(lines, sid, rec, f"sensor id {sid!r}", path)
        types[sid] = typ
        if typ != "camera":
            continue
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
    (rig or per-camera poses), the prior from records_gnss.txt when present. The text files are
    checked first (:func:`check_kapture_text`); a camera with images but no pose in a frame
    with ground truth is an error (it would have no ground truth).
    """
    import kapture
    from kapture.io.csv import kapture_from_dir

    path = Path(path)
    sensors_file = path / "sensors" / "sensors.txt"
    if not sensors_file.exists():
        raise InputError("not a kapture dataset (sensors/sensors.txt is missing)", path)
    chk = check_kapture_text(path)
    try:  # only what placecam uses: a foreign dataset's lidar or wifi records are not read
        kd = kapture_from_dir(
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

    cam_from_rig: dict[str, Pose] = {}
    rig_id = None
    if kd.rigs:
        if len(kd.rigs) > 1:
            log.warning("%s: %d rigs found, using the first", path, len(kd.rigs))
        rig_id = sorted(kd.rigs.keys())[0]
        cam_from_rig = {cid: _pose_from_kapture(p) for cid, p in kd.rigs[rig_id].items()
                        if cid in cameras}

    frames = _frames(kd, cameras, cam_from_rig, rig_id)
    _check_ground_truth(frames, cam_from_rig, rig_id, path)
    return Traverse(
        name=name or path.name,
        root=path,
        cameras=cameras,
        frames=frames,
        cam_from_rig=cam_from_rig,
        rig_id=rig_id,
    )


def _frames(kd, cameras: dict[str, Camera], cam_from_rig: dict[str, Pose],
            rig_id: str | None) -> list[Frame]:
    """The frames of a kapture dataset: images, poses (rig poses composed with the rig, then
    per-camera poses) and the GNSS prior (NaN is no fix)."""
    trajectories = kd.trajectories or {}
    gnss = kd.records_gnss or {}
    frames: list[Frame] = []
    for ts in sorted(kd.records_camera.keys()):
        images = {cid: fn for cid, fn in kd.records_camera[ts].items() if cid in cameras}
        if not images:
            continue
        fr = Frame(timestamp=int(ts), images=images)
        if ts in trajectories:
            poses = trajectories[ts]
            if rig_id is not None and rig_id in poses:
                fr.rig_from_world = _pose_from_kapture(poses[rig_id])
                for cid in images:
                    if cid in cam_from_rig:
                        fr.cam_from_world[cid] = cam_from_rig[cid] * fr.rig_from_world
            for cid, p in poses.items():
                if cid in cameras:
                    fr.cam_from_world[cid] = _pose_from_kapture(p)
        if ts in gnss:
            rec = next(iter(gnss[ts].values()))
            xyz = np.array([rec.x, rec.y, rec.z], dtype=np.float64)
            if np.isfinite(xyz).all():
                fr.gnss = xyz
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
