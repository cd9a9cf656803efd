"""kapture datasets shaped the way other tools write them, made from placecam's own fixtures.

Each function reads a kapture dataset through kapture's API, reshapes it as exports of other
tools look (one sensor per query image, rig entries for sensors that sensors.txt does not
list, no GNSS, global features, unsynchronized cameras) and writes it through kapture's API
again. The images are the same files (linked), so a reshaped dataset must localize as well as
the original.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _read(src: Path):
    from kapture.io.csv import kapture_from_dir

    return kapture_from_dir(str(src))


def _write(kd, dst: Path, src: Path) -> Path:
    from kapture.io.csv import kapture_to_dir

    dst.mkdir(parents=True, exist_ok=True)
    kapture_to_dir(str(dst), kd)
    link = dst / "sensors" / "records_data"
    if not link.exists():
        os.symlink((src / "sensors" / "records_data").resolve(), link)
    return dst


def one_sensor_per_image(src: Path, dst: Path, gnss: bool = False) -> Path:
    """Every image its own camera sensor (``<camera>_<timestamp>``, the camera's intrinsics),
    per-sensor trajectories (the rig removed with kapture's own ``rigs_remove_inplace``), no
    rigs.txt and, unless ``gnss``, no GNSS records: as many exports from SfM tools look."""
    import kapture

    kd = _read(src)
    traj = kd.trajectories
    if kd.rigs:
        kapture.rigs_remove_inplace(traj, kd.rigs)
    sensors, records, trajectories = kapture.Sensors(), kapture.RecordsCamera(), kapture.Trajectories()
    for ts, cam, name in kapture.flatten(kd.records_camera, is_sorted=True):
        sid = f"{cam}_{ts}"
        c = kd.sensors[cam]
        sensors[sid] = kapture.Camera(c.camera_type, c.camera_params, name=sid)
        records[ts, sid] = name
        if traj is not None and ts in traj and cam in traj[ts]:
            trajectories[ts, sid] = traj[ts][cam]
    out = kapture.Kapture(sensors=sensors, records_camera=records,
                          trajectories=trajectories if len(trajectories) else None)
    if gnss and kd.records_gnss is not None:
        out.records_gnss = kd.records_gnss
        for sid, s in kd.sensors.items():
            if s.sensor_type == "gnss":
                out.sensors[sid] = s
    return _write(out, dst, src)


def extra_rig_sensors(src: Path, dst: Path) -> Path:
    """rigs.txt also names a lidar and an IMU that sensors.txt does not list (as exporters of
    vehicle datasets write the whole calibration)."""
    import kapture

    kd = _read(src)
    rig_id = sorted(kd.rigs)[0]
    for sid in ("lidar_top", "imu"):
        kd.rigs[rig_id, sid] = kapture.PoseTransform(r=[1, 0, 0, 0], t=[0.1, 0.0, 1.2])
    return _write(kd, dst, src)


def without_gnss(src: Path, dst: Path) -> Path:
    """The same dataset without GNSS records or GNSS sensors."""
    kd = _read(src)
    kd.records_gnss = None
    for sid in [s for s, v in kd.sensors.items() if v.sensor_type == "gnss"]:
        del kd.sensors[sid]
    return _write(kd, dst, src)


def thumbnail_descriptor(path: Path, size=(16, 12)) -> np.ndarray:
    """A global descriptor of an image: its thumbnail, mean-centred and L2-normalised (the
    "tiny images" descriptor; weak, but a real one)."""
    from PIL import Image

    img = np.asarray(Image.open(path).convert("L").resize(size, Image.BILINEAR), np.float32)
    v = (img - img.mean()).ravel()
    return v / max(float(np.linalg.norm(v)), 1e-9)


def with_global_features(src: Path, dst: Path, gtype: str = "thumb", fn=thumbnail_descriptor,
                         only: set[str] | None = None, dim_override: int | None = None) -> Path:
    """``src`` with kapture global features of type ``gtype`` (``fn(image path)``) for every
    image (or those in ``only``), written with kapture's own feature writers.
    ``dim_override`` truncates every vector to that dimension (a wrong-dimension fixture)."""
    import kapture
    from kapture.io.features import get_global_features_fullpath, image_global_features_to_file

    kd = _read(src)
    images = src / "sensors" / "records_data"
    names = [n for _, _, n in kapture.flatten(kd.records_camera, is_sorted=True)
             if only is None or n in only]
    vecs = {n: fn(images / n) for n in names}
    if dim_override:
        vecs = {n: v[:dim_override] for n, v in vecs.items()}
    dim = len(next(iter(vecs.values())))
    gf = kapture.GlobalFeatures("thumbnail", np.float32, dim, "L2", set(names))
    _write(kd, dst, src)
    for n, v in vecs.items():
        path = get_global_features_fullpath(gtype, str(dst), n)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        image_global_features_to_file(path, v.astype(np.float32)[None])
    from kapture.io.csv import get_feature_csv_fullpath, global_features_to_file

    global_features_to_file(get_feature_csv_fullpath(kapture.GlobalFeatures, gtype, str(dst)), gf)
    return dst


def unsynchronized(src: Path, dst: Path, offsets_us: dict[str, int]) -> Path:
    """Each camera's records (and its poses) ``offsets_us[camera]`` after the frame's
    timestamp, as cameras that are triggered in turn record them; the rig trajectory gets the
    vehicle's pose at each of those times (the synthetic vehicle stands still in between)."""
    import kapture

    kd = _read(src)
    rig_id = sorted(kd.rigs)[0] if kd.rigs else None
    records, traj = kapture.RecordsCamera(), kapture.Trajectories()
    for ts, cam, name in kapture.flatten(kd.records_camera, is_sorted=True):
        t = ts + int(offsets_us.get(cam, 0))
        records[t, cam] = name
        if kd.trajectories is not None and ts in kd.trajectories:
            poses = kd.trajectories[ts]
            dev = rig_id if rig_id in poses else cam
            if dev in poses:
                traj[t, dev] = poses[dev]
    kd.records_camera, kd.trajectories = records, traj
    if kd.records_gnss is not None:
        gnss = kapture.RecordsGnss()
        for ts, sid, rec in kapture.flatten(kd.records_gnss, is_sorted=True):
            for off in sorted(set(offsets_us.values()) | {0}):
                gnss[ts + off, sid] = rec
        kd.records_gnss = gnss
    return _write(kd, dst, src)
