"""Read and write kapture datasets (through the kapture package) as :class:`Traverse` objects.

Conventions (kapture's own): trajectories hold ``device_from_world`` poses, rigs.txt holds
``cam_from_rig``, so ``cam_from_world = cam_from_rig * rig_from_world``. GNSS records hold
x, y, z in the dataset's local metric frame (east, north, up in metres) for placecam's
synthetic data; real data may carry any metric frame as long as every traverse uses the same.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..utils.geometry import Pose
from .dataset import Camera, Frame, Traverse

log = logging.getLogger(__name__)

GNSS_SENSOR_ID = "gnss"


def _pose_from_kapture(p) -> Pose:
    return Pose(np.asarray(p.r_raw, dtype=np.float64), np.asarray(p.t_raw, dtype=np.float64))


def _pose_to_kapture(p: Pose):
    import kapture

    return kapture.PoseTransform(r=p.qvec.tolist(), t=p.tvec.tolist())


def read_traverse(path: str | Path, name: str | None = None) -> Traverse:
    """Load a kapture dataset folder into a :class:`Traverse`.

    Frames are the timestamps of records_camera; ground truth comes from trajectories.txt
    (rig or per-camera poses), the prior from records_gnss.txt when present.
    """
    import kapture
    from kapture.io.csv import kapture_from_dir

    path = Path(path)
    sensors_file = path / "sensors" / "sensors.txt"
    if not sensors_file.exists():
        raise InputError("not a kapture dataset (sensors/sensors.txt is missing)", path)
    try:
        kd = kapture_from_dir(
            str(path),
            skip_list=[kapture.Keypoints, kapture.Descriptors, kapture.GlobalFeatures,
                       kapture.Matches, kapture.Points3d, kapture.Observations],
        )
    except Exception as exc:  # kapture raises bare asserts / ValueErrors on malformed files
        raise InputError(f"kapture could not read the dataset: {exc}", path) from exc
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
            raise InputError(str(exc), sensors_file, sid) from exc

    cam_from_rig: dict[str, Pose] = {}
    rig_id = None
    if kd.rigs:
        if len(kd.rigs) > 1:
            log.warning("%s: %d rigs found, using the first", path, len(kd.rigs))
        rig_id = sorted(kd.rigs.keys())[0]
        cam_from_rig = {cid: _pose_from_kapture(p) for cid, p in kd.rigs[rig_id].items()}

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
    return Traverse(
        name=name or path.name,
        root=path,
        cameras=cameras,
        frames=frames,
        cam_from_rig=cam_from_rig,
        rig_id=rig_id,
    )


def kapture_sensors(cameras: dict[str, Camera], only: list[str] | None = None):
    """kapture ``Sensors`` of the cameras (all, or those named in ``only``)."""
    import kapture

    sensors = kapture.Sensors()
    for cid in (only if only is not None else list(cameras)):
        cam = cameras[cid]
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
