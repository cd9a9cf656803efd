"""Triangulated maps from known mapping poses: one COLMAP model per camera (the paper) or joint.

For each model: pairs of mapping images chosen by pose (:mod:`placecam.localization.pairs`), descriptor
matching (:mod:`placecam.localization.matching`), geometric verification against the known relative pose
(Sampson distance to the epipolar line), then COLMAP's point triangulator
(``pycolmap.triangulate_points``) with every pose held fixed, and a final filter by mean
reprojection error and triangulation angle.

Writes, per model ``out_dir/<name>/`` (``<name>`` = camera, or ``joint``)::

    cameras.bin images.bin points3D.bin rigs.bin frames.bin   COLMAP model (opens in the GUI)
    index.h5        fast lookup for localization (:func:`write_index`): per image name,
                    centre, optical axis, pose, 3D point of each keypoint; points3D xyz
and ``out_dir/stats.json``: mode, conf, and per model the number of images, pairs, points,
mean track length, mean reprojection error and runtime.
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from .errors import InputError, StageError
from .features import quiet_colmap, read_features
from .localization import matching, pairs
from .localization.frame import size_mismatch
from .localization.maps import write_index
from .utils.conf import merge_conf
from .utils.executor import Task, WorkerSetup, executor_spec, open_executor
from .utils.fileio import write_json
from .utils.fingerprint import identity
from .utils.geometry import to_rigid3d
from .utils.parallel import one_blas_thread

log = logging.getLogger(__name__)

JOINT = "joint"

default_conf: dict = {
    "pairs": dict(pairs.default_conf),
    # matcher, matching (nn-ratio's options), nn-mutual, lightglue, lighterglue, device, threads
    **matching.matcher_defaults(),
    "verify_max_error_px": 4.0,  # Sampson distance to the known epipolar line
    "min_verified_matches": 15,
    "filter_max_reproj_error_px": 4.0,
    "filter_min_tri_angle_deg": 1.5,
    "min_track_length": 2,
    "seed": 0,
}


def set_seeds(seed: int) -> None:
    import pycolmap

    pycolmap.set_random_seed(int(seed))


def _collect_images(traverse, features_h5, cameras):
    """Mapping images with a pose and features: list of dicts."""
    import h5py

    out, skipped = [], []
    with h5py.File(features_h5, "r") as f:
        for fr in traverse.frames:
            for cam in sorted(fr.images):
                if cam not in cameras:
                    continue
                name = fr.images[cam]
                pose = fr.cam_from_world.get(cam)
                if pose is None:
                    skipped.append((name, "no mapping pose"))
                    continue
                try:
                    feats = read_features(f, name)
                except KeyError:
                    skipped.append((name, "no features in " + str(features_h5)))
                    continue
                except StageError as exc:
                    skipped.append((name, str(exc)))
                    continue
                bad_size = size_mismatch(feats, traverse.cameras[cam])
                if bad_size:
                    skipped.append((name, bad_size))
                    continue
                out.append({"name": name, "camera": cam, "pose": pose, "feats": feats})
    for name, why in skipped:
        log.warning("mapping image %s skipped: %s", name, why)
    return out, skipped


def _match_pairs(images, cams, conf):
    """Verified matches per pair: dict (i, j) -> [M x 2] keypoint indices.

    ``conf["matcher"]`` matches each pair (nearest neighbours, or LightGlue / LighterGlue on
    features of their extractor: checked before any pair is matched)."""
    extractors = sorted({im["feats"].get("extractor", "sift") for im in images})
    if len(extractors) > 1:
        raise InputError(f"the mapping features mix extractors {extractors}", "mapping.matcher")
    pm = matching.pair_matcher(conf, extractors[0], "mapping.matcher")
    centers = np.array([im["pose"].center for im in images])
    axes = np.array([im["pose"].R[2] for im in images])  # optical axis in world
    pr = pairs.pairs_from_poses(centers, axes, conf["pairs"])
    pcs = {c: cams[c].to_pycolmap() for c in cams}
    desc = [pm.prepare(im["feats"]) for im in images]
    xn = [pcs[im["camera"]].cam_from_img(im["feats"]["keypoints"].astype(np.float64))
          if len(im["feats"]["keypoints"]) else np.zeros((0, 2)) for im in images]
    out = {}
    for i, j in pr:
        m = pm.match(desc[i], desc[j])
        if len(m) < conf["min_verified_matches"]:
            continue
        f = 0.5 * (cams[images[i]["camera"]].focal_length
                   + cams[images[j]["camera"]].focal_length)
        ok = matching.verify_with_poses(xn[i][m[:, 0]], xn[j][m[:, 1]], images[i]["pose"],
                                        images[j]["pose"], conf["verify_max_error_px"] / f)
        if ok.sum() >= conf["min_verified_matches"]:
            out[(int(i), int(j))] = m[ok]
    return pr, out


def _triangulate(images, cams, verified, model_dir: Path, conf) -> object:
    import pycolmap

    cam_ids = {c: k + 1 for k, c in enumerate(sorted({im["camera"] for im in images}))}
    rec = pycolmap.Reconstruction()
    for c, cid in cam_ids.items():
        rec.add_camera_with_trivial_rig(cams[c].to_pycolmap(cid))
    tmp = Path(tempfile.mkdtemp(prefix="placecam_map_"))
    try:
        db_path = tmp / "database.db"
        db = pycolmap.Database.open(str(db_path))
        for c, cid in cam_ids.items():
            db.write_camera(cams[c].to_pycolmap(cid), use_camera_id=True)
            rig = pycolmap.Rig(rig_id=cid)
            rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid))
            db.write_rig(rig, use_rig_id=True)
        for k, im in enumerate(images):
            iid = k + 1
            cid = cam_ids[im["camera"]]
            img = pycolmap.Image(name=im["name"], camera_id=cid, image_id=iid)
            rec.add_image_with_trivial_frame(img, to_rigid3d(im["pose"]))
            db.write_image(pycolmap.Image(name=im["name"], camera_id=cid, image_id=iid),
                           use_image_id=True)
            frame = pycolmap.Frame(frame_id=iid, rig_id=cid)
            frame.add_data_id(pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid),
                                              iid))
            db.write_frame(frame, use_frame_id=True)
            f = im["feats"]
            kp = np.concatenate([f["keypoints"], f["scales"][:, None], f["orientations"][:, None]],
                                1).astype(np.float32)
            db.write_keypoints(iid, kp)
        for (i, j), m in verified.items():
            mm = m.astype(np.uint32)
            db.write_matches(i + 1, j + 1, mm)
            tvg = pycolmap.TwoViewGeometry()
            tvg.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            tvg.inlier_matches = mm
            db.write_two_view_geometry(i + 1, j + 1, tvg)
        db.close()
        opts = pycolmap.IncrementalPipelineOptions()
        opts.triangulation.random_seed = int(conf["seed"])
        opts.triangulation.min_angle = float(conf["filter_min_tri_angle_deg"])
        opts.mapper.filter_max_reproj_error = float(conf["filter_max_reproj_error_px"])
        opts.mapper.filter_min_tri_angle = float(conf["filter_min_tri_angle_deg"])
        opts.num_threads = 1
        model_dir.mkdir(parents=True, exist_ok=True)
        rec = pycolmap.triangulate_points(rec, str(db_path), str(tmp), str(model_dir),
                                          clear_points=True, options=opts)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rec


def _filter_points(rec, max_err: float, min_angle_deg: float, min_track: int) -> int:
    """Delete points with mean reprojection error above ``max_err`` px, a maximum triangulation
    angle below ``min_angle_deg`` or a track shorter than ``min_track``. Returns #deleted."""
    centers = {iid: im.projection_center() for iid, im in rec.images.items()}
    rec.update_point_3d_errors()
    bad = []
    cos_min = np.cos(np.radians(min_angle_deg))
    for pid, p in rec.points3D.items():
        track = [el.image_id for el in p.track.elements]
        if len(set(track)) < min_track or p.error > max_err:
            bad.append(pid)
            continue
        rays = np.array([centers[i] for i in set(track)]) - p.xyz[None]
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        if (rays @ rays.T).min() > cos_min:
            bad.append(pid)
    for pid in bad:
        rec.delete_point3D(pid)
    return len(bad)


def _stats(rec, n_pairs, n_verified, runtime, n_skipped) -> dict:
    n = rec.num_points3D()
    return {
        "num_images": int(rec.num_reg_images()),
        "num_images_skipped": int(n_skipped),
        "num_pairs": int(n_pairs),
        "num_verified_pairs": int(n_verified),
        "num_points3D": int(n),
        "mean_track_length": float(rec.compute_mean_track_length()) if n else 0.0,
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()) if n else 0.0,
        "runtime_s": float(runtime),
    }


def build_model(traverse, features_h5, cameras: list[str], model_dir: Path, conf: dict) -> dict:
    """One triangulated model of the images of ``cameras``; returns its stats."""
    quiet_colmap()
    set_seeds(conf["seed"])
    t0 = time.perf_counter()
    images, skipped = _collect_images(traverse, features_h5, set(cameras))
    if len(images) < 2:
        raise StageError(f"cameras {cameras}: {len(images)} usable mapping images (need >= 2)",
                         features_h5)
    pr, verified = _match_pairs(images, traverse.cameras, conf)
    rec = _triangulate(images, traverse.cameras, verified, model_dir, conf)
    _filter_points(rec, conf["filter_max_reproj_error_px"], conf["filter_min_tri_angle_deg"],
                   conf["min_track_length"])
    rec.write_binary(str(model_dir))
    write_index(rec, model_dir / "index.h5")
    st = _stats(rec, len(pr), len(verified), time.perf_counter() - t0, len(skipped))
    if st["num_points3D"] == 0:
        log.warning("%s: the map has no 3D points", model_dir)
    return st


@one_blas_thread
def build_maps(
    mapping_dir: str | Path,
    features_h5: str | Path,
    out_dir: str | Path,
    conf: dict | None = None,
    joint: bool = False,
    cameras: list[str] | None = None,
    workers: int = 1,
    *,
    executor: str | None = None,
    scheduler: str | None = None,
) -> dict:
    """Build the maps of a kapture mapping traverse with known poses.

    Per camera (default): ``out_dir/<camera>/``; ``joint=True``: one model ``out_dir/joint/``.
    Models already complete (stats.json lists them with the same conf) are not rebuilt.
    The models are tasks, one per camera: in this process, a pool of ``workers``, or on Dask
    (``executor="dask"``, :mod:`placecam.utils.executor`), each worker reading the mapping
    dataset and features by path and writing its model under ``out_dir``.
    Returns the stats dict written to ``out_dir/stats.json``:
    ``{"mode", "conf", "maps": {name: {num_images, num_points3D, mean_track_length,
    mean_reprojection_error_px, ...}}}``.
    """
    from .data.kapture_io import read_traverse

    conf = merge_conf(default_conf, conf, "mapping")
    spec = executor_spec(executor, scheduler, workers)
    mapping_dir, out_dir = Path(mapping_dir), Path(out_dir)
    if not Path(features_h5).exists():
        raise InputError("features file not found (run `placecam features` first)", features_h5)
    tr = read_traverse(mapping_dir)
    if not any(f.cam_from_world for f in tr.frames):
        raise InputError("the mapping traverse has no poses (trajectories.txt)", mapping_dir)
    cams = sorted(cameras) if cameras else tr.camera_names
    unknown = sorted(set(cams) - set(tr.cameras))
    if unknown:
        raise InputError(f"unknown cameras {unknown}; the dataset has {tr.camera_names}",
                         mapping_dir)
    mode = JOINT if joint else "per_camera"
    stats_path = out_dir / "stats.json"
    inputs = {"mapping": identity(mapping_dir), "features": identity(features_h5)}
    stats = {"mode": mode, "conf": conf, "cameras": cams,
             "mapping_dir": str(mapping_dir.resolve()),
             "features_h5": str(Path(features_h5).resolve()), "inputs": inputs, "maps": {}}
    old = _previous_stats(stats_path)
    if (old.get("mode") == mode and old.get("conf") == json.loads(json.dumps(conf))
            and old.get("inputs") == inputs and isinstance(old.get("maps"), dict)):
        stats["maps"] = old["maps"]  # models of the same inputs and options are kept
    groups = {JOINT: cams} if joint else {c: [c] for c in cams}
    todo = {n: g for n, g in groups.items()
            if not (n in stats["maps"] and (out_dir / n / "index.h5").exists())}
    tasks = [Task(name=f"map {n}", fn=_model_task, path=str(mapping_dir),
                  args=(n, str(features_h5), g, str(out_dir / n), conf))
             for n, g in todo.items()]
    # each worker reads the mapping dataset once (this process's copy where it is shared)
    setup = WorkerSetup("mapping", _mapping_traverse, (str(mapping_dir),), (tr,), close=None)
    with open_executor(spec, setup, len(tasks)) as ex:
        for _, (name, st) in ex.completed(tasks):
            stats["maps"][name] = st
            write_json(stats_path, stats)
    stats["maps"] = {n: stats["maps"][n] for n in sorted(stats["maps"])}  # any executor's order
    write_json(stats_path, stats)
    return stats


def _mapping_traverse(source):
    """A worker's mapping traverse: this process's own (``source`` a Traverse) or read."""
    from .data.kapture_io import read_traverse

    return read_traverse(Path(source)) if isinstance(source, (str, Path)) else source


def _model_task(traverse, name: str, features_h5: str, cameras: list[str], model_dir: str,
                conf: dict) -> tuple[str, dict]:
    """A worker's model of ``cameras`` from the mapping ``traverse`` (the worker's state),
    written to ``model_dir``."""
    log.info("mapping %s", name)
    return name, build_model(traverse, Path(features_h5), cameras, Path(model_dir), conf)


def _previous_stats(path: Path) -> dict:
    """The stats.json of an earlier run ({} if none, or if it cannot be trusted)."""
    if not path.exists():
        return {}
    try:
        old = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        old = None
    if not isinstance(old, dict):
        log.warning("%s is not a maps statistics file: every model is built again", path)
        return {}
    return old


def maps_inputs(maps_dir: Path, mapping: str | Path | None, features: str | Path | None
                ) -> tuple[Path, Path]:
    """The mapping dataset and features a maps folder was built from (its ``stats.json``),
    unless given; an error naming the file when neither is known."""
    from .utils.fileio import read_json

    st_path = Path(maps_dir) / "stats.json"
    st = read_json(st_path, "maps statistics") if st_path.exists() else {}
    if not isinstance(st, dict):
        raise InputError("not a maps statistics file (a JSON object)", st_path)
    mapping = mapping or st.get("mapping_dir")
    features = features or st.get("features_h5")
    if mapping is None or features is None:
        raise InputError("give --mapping and --mapping-features (the maps' stats.json does "
                         "not name them)", st_path)
    return Path(mapping), Path(features)
