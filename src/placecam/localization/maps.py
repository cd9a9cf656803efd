"""The maps localization reads: per camera, the map images' centres, the 3D point of each of
their keypoints, and their descriptors (read lazily, kept in a small LRU cache).

A map folder is what :mod:`placecam.mapping` writes (``stats.json`` + one COLMAP model per
camera, or one joint model); ``index.h5`` of a model is its fast lookup table.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..errors import InputError, StageError
from ..utils.geometry import from_rigid3d
from . import matching

INDEX_VERSION = 2


def write_index(rec, path: Path) -> Path:
    """The lookup table localization reads, as flat arrays (one read each)::

        names [N] str, camera_ids [N], centers [N x 3], axes [N x 3] (optical axis in world),
        qvecs [N x 4], tvecs [N x 3] (cam_from_world), offsets [N + 1],
        p3d_rows [sum of keypoints] (row in points3D of keypoint k of image i at
        offsets[i] + k; -1 = none), points3D [P x 3], point3D_ids [P]
    """
    import h5py

    from ..utils.fileio import atomic_write

    ids = np.array(sorted(rec.points3D), np.int64)
    row = {int(i): k for k, i in enumerate(ids)}
    xyz = np.array([rec.points3D[i].xyz for i in ids], np.float64).reshape(-1, 3)
    names, cam_ids, centers, axes, qvecs, tvecs, rows = [], [], [], [], [], [], []
    for iid in sorted(rec.images):
        im = rec.images[iid]
        pose = from_rigid3d(im.cam_from_world())
        names.append(im.name)
        cam_ids.append(int(im.camera_id))
        centers.append(pose.center)
        axes.append(pose.R[2])
        qvecs.append(pose.qvec)
        tvecs.append(pose.tvec)
        rows.append(np.array([row[p.point3D_id] if p.has_point3D() else -1 for p in im.points2D],
                             np.int64))
    offsets = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)

    def write(tmp):
        with h5py.File(tmp, "w") as f:
            f.attrs["version"] = INDEX_VERSION
            f.create_dataset("names", data=np.array(names, dtype=h5py.string_dtype()))
            f.create_dataset("camera_ids", data=np.array(cam_ids, np.int64))
            for k, v in (("centers", centers), ("axes", axes), ("tvecs", tvecs)):
                f.create_dataset(k, data=np.array(v, np.float64).reshape(-1, 3))
            f.create_dataset("qvecs", data=np.array(qvecs, np.float64).reshape(-1, 4))
            f.create_dataset("offsets", data=offsets)
            f.create_dataset("p3d_rows", data=np.concatenate(rows) if rows else
                             np.zeros(0, np.int64))
            f.create_dataset("points3D", data=xyz)
            f.create_dataset("point3D_ids", data=ids)

    return atomic_write(path, write)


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
        from ..utils.fileio import read_json

        st = read_json(stats_path, "maps statistics")
        ok = (isinstance(st, dict) and st.get("mode", "per_camera") in ("per_camera", "joint")
              and isinstance(st.get("maps", {}), dict)
              and isinstance(st.get("cameras", []), list))
        if not ok:
            raise InputError("not a maps statistics file (mode, cameras, maps); build the maps "
                             "again with `placecam map`", stats_path)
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


class NameCamera:
    """Picklable name -> camera lookup: the mapping dataset's records, else the folder name."""

    def __init__(self, table):
        self.table = table

    def get(self, name: str):
        if isinstance(self.table, dict) and name in self.table:
            return self.table[name]
        return name.split("/", 1)[0]
