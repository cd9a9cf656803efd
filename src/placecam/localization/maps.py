"""The maps localization reads: per camera, the map images' names and centres (in memory),
and per map image, on demand, the 3D point of each of its keypoints and its descriptors
(kept in a small LRU cache: memory bounded by the region in flight, not the route).

A map folder is what :mod:`placecam.mapping` writes (``stats.json`` + one COLMAP model per
camera, or one joint model); ``index.h5`` of a model is its fast lookup table.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass, field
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


@dataclass
class ImagePoints:
    """The 3D points of one map image: ``rows[k]`` is the row in the model's ``points3D`` of
    its keypoint k (-1 = none); ``ids`` the distinct rows it references (sorted), ``xyz`` their
    coordinates (``xyz[j]`` of row ``ids[j]``)."""

    rows: np.ndarray
    ids: np.ndarray
    xyz: np.ndarray

    def xyz_of(self, rows: np.ndarray) -> np.ndarray:
        """Coordinates [n x 3] of ``rows`` (each one of ``ids``)."""
        return self.xyz[np.searchsorted(self.ids, rows)]


def _lru_get(cache: OrderedDict, key, size: int, load):
    """``cache[key]``, loaded with ``load()`` when absent; keeps the ``size`` most recent."""
    v = cache.get(key)
    if v is not None:
        cache.move_to_end(key)
        return v
    v = cache[key] = load()
    while len(cache) > max(0, int(size)):
        cache.popitem(last=False)
    return v


class CameraMap:
    """The map images of one camera: names and centres in memory; per image, on demand, its
    keypoints' 3D points (from ``index.h5``) and descriptors (from the features file), or its
    features prepared for a pair matcher, each kept in an LRU cache of ``cache_size`` images
    (the region around the frames in flight).

    ``image[k]`` is map image k's row in the model's index, ``offsets`` that index's
    ``offsets`` (its keypoint rows are ``p3d_rows[offsets[image[k]]:offsets[image[k] + 1]]``).
    Files are opened on first use, in the process that uses them: a map built before a fork
    opens its own in the child (never a handle inherited across it)."""

    def __init__(self, model_dir: Path, camera: str, names: list[str], centers: np.ndarray,
                 image: np.ndarray, offsets: np.ndarray, features_h5: Path, cache_size: int):
        self.model_dir = model_dir
        self.camera = camera
        self.names = names
        self.centers = np.asarray(centers, np.float64).reshape(-1, 3)
        self.image = np.asarray(image, np.int64)
        self.offsets = np.asarray(offsets, np.int64)
        self.features_h5 = features_h5
        self._cache: OrderedDict[str, np.ndarray] = OrderedDict()
        self._points: OrderedDict[int, ImagePoints] = OrderedDict()
        self._prepared: OrderedDict[tuple, object] = OrderedDict()
        self._cache_size = cache_size
        self._h5 = None
        self._index = None
        self._pid = None
        self.row = {n: k for k, n in enumerate(names)}

    def __getstate__(self) -> dict:  # pickled (a spawned worker): no files, no caches
        st = dict(self.__dict__, _h5=None, _index=None, _pid=None)
        st.update(_cache=OrderedDict(), _points=OrderedDict(), _prepared=OrderedDict())
        return st

    def close(self) -> None:
        """Close the files this process opened (the caches stay)."""
        for attr in ("_h5", "_index"):
            f = getattr(self, attr)
            if f is not None and self._pid == os.getpid():
                f.close()
            setattr(self, attr, None)

    def _file(self, attr: str, path: Path):
        import h5py

        if self._pid != os.getpid():  # opened by the parent before a fork: not ours to use
            self._h5 = self._index = None
            self._pid = os.getpid()
        if getattr(self, attr) is None:
            setattr(self, attr, h5py.File(path, "r"))
        return getattr(self, attr)

    def held_images(self) -> int:
        """How many map images' 3D points this process holds (at most ``cache_size``)."""
        return len(self._points)

    def image_points(self, k: int) -> ImagePoints:
        """The 3D points of map image k's keypoints (two reads of ``index.h5`` when not cached:
        its keypoint rows, then the points they reference)."""
        return _lru_get(self._points, int(k), self._cache_size, lambda: self._read_points(k))

    def _read_points(self, k: int) -> ImagePoints:
        f = self._file("_index", self.model_dir / "index.h5")
        i = int(self.image[k])
        rows = f["p3d_rows"][int(self.offsets[i]):int(self.offsets[i + 1])]
        ids = np.unique(rows[rows >= 0])
        xyz = f["points3D"][ids] if len(ids) else np.zeros((0, 3), np.float64)
        return ImagePoints(rows, ids, np.asarray(xyz, np.float64).reshape(-1, 3))

    def descriptors(self, k: int) -> np.ndarray:
        """Normalized descriptors of map image k (from the features file when not cached)."""
        return _lru_get(self._cache, self.names[k], self._cache_size,
                        lambda: self._read_descriptors(self.names[k]))

    def _read_descriptors(self, name: str) -> np.ndarray:
        h5 = self._file("_h5", self.features_h5)
        if name not in h5 or "descriptors" not in h5[name]:
            raise StageError("no features for map image", self.features_h5, name)
        return matching.normalize_descriptors(h5[name]["descriptors"][()])

    def prepared(self, pm: matching.PairMatcher, k: int):
        """Map image k's features prepared for the pair matcher ``pm`` (mutual or learned
        matching), from the features file when not cached (the same LRU size)."""
        return _lru_get(self._prepared, (id(pm), self.names[k]), self._cache_size,
                        lambda: self._prepare(pm, self.names[k]))

    def _prepare(self, pm: matching.PairMatcher, name: str):
        from ..features import read_features

        h5 = self._file("_h5", self.features_h5)
        if name not in h5:
            raise StageError("no features for map image", self.features_h5, name)
        feats = read_features(h5, name)
        if feats["extractor"] != pm.extractor:
            raise InputError(f"the map's features are {feats['extractor']} features but the "
                             f"query's are {pm.extractor}: extract both with one extractor "
                             "(localize.features.extractor for query images extracted on the "
                             "fly)", self.features_h5, name)
        return pm.prepare(feats)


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


def _read_index(maps_dir: Path, folder: str, keys: tuple[str, ...]) -> dict:
    import h5py

    with h5py.File(_ensure_index(maps_dir / folder), "r") as f:
        d = {k: f[k][()] for k in keys}
    d["names"] = [n.decode() if isinstance(n, bytes) else str(n) for n in d["names"]]
    return d


def serves(mode: str, folders: dict[str, str], cam: str) -> bool:
    """Whether a map of ``mode`` can localize images of camera ``cam``: a per-camera map only
    its own camera's (the paper's rule), a joint map every camera's."""
    return mode == "joint" or cam in folders


def _pool(mode: str, folders: dict[str, str], cam: str, names: list[str], camera_of_name
          ) -> list[int]:
    """Rows of a model's images that are candidates for a query image of ``cam``: all of a
    per-camera model; of a joint model, the images of ``cam`` when it is a mapping camera (a
    position prior cannot tell which way an image faces), else every image."""
    if mode == "joint" and cam in folders:
        return [i for i, n in enumerate(names) if camera_of_name(n) == cam]
    return list(range(len(names)))


def check_served(maps_dir: Path, cameras: list[str]) -> None:
    """Raise, before any localization, when some query cameras have no map to serve them."""
    mode, folders = map_names(maps_dir)
    missing = [c for c in cameras if not serves(mode, folders, c)]
    if missing:
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise InputError(f"no map for camera{'s' if len(missing) > 1 else ''} "
                         f"{', '.join(missing[:5])}{more} (maps: {sorted(folders)}); per-camera "
                         "maps serve only their own camera: build them for these cameras, "
                         "build a joint map (`placecam map --joint`) or leave them out", maps_dir)


@dataclass
class MapImages:
    """Names and centres of every map image (no 3D points): what the coarse prior searches.
    ``pools[cam]`` are the rows that are candidates for a query image of camera ``cam``."""

    names: list[str]
    centers: np.ndarray
    pools: dict[str, np.ndarray]
    foreign: set[str] = field(default_factory=set)  # cameras a joint map serves with all images


def map_images(maps_dir: Path, cameras: list[str], camera_of_name) -> MapImages:
    """The map images serving each of ``cameras`` (see :func:`load_maps` for the rule)."""
    check_served(maps_dir, cameras)
    mode, folders = map_names(maps_dir)
    names: list[str] = []
    centers = []
    pools: dict[str, np.ndarray] = {}
    span: dict[str, tuple[int, int]] = {}  # folder -> (first row, number of images)
    for cam in cameras:
        folder = folders.get(cam, "joint")
        if folder not in span:
            d = _read_index(maps_dir, folder, ("names", "centers"))
            span[folder] = (len(names), len(d["names"]))
            names += d["names"]
            centers.append(np.asarray(d["centers"], np.float64).reshape(-1, 3))
        s0, n = span[folder]
        local = _pool(mode, folders, cam, names[s0:s0 + n], camera_of_name)
        pools[cam] = np.asarray(local, np.int64) + s0
    xyz = np.concatenate(centers) if centers else np.zeros((0, 3))
    foreign = {c for c in cameras if mode == "joint" and c not in folders}
    return MapImages(names, xyz, pools, foreign)


def load_maps(maps_dir: Path, cameras: list[str], camera_of_name, features_h5: Path,
              cache_size: int = 256) -> dict[str, CameraMap]:
    """A :class:`CameraMap` per camera; raises a clear error for a missing or empty map.

    Per-camera maps serve their own camera; a joint map serves every camera: a mapping
    camera's images for that camera, all its images for any other sensor. Only the images'
    names, centres and keypoint offsets are read; their 3D points are read on demand."""
    import h5py

    check_served(maps_dir, cameras)
    mode, folders = map_names(maps_dir)
    out = {}
    loaded: dict[str, dict] = {}
    for cam in cameras:
        folder = folders.get(cam, "joint")
        if folder not in loaded:
            loaded[folder] = _read_index(maps_dir, folder, ("names", "centers", "offsets"))
            with h5py.File(maps_dir / folder / "index.h5", "r") as f:
                loaded[folder]["num_points"] = int(f["points3D"].shape[0])
        d = loaded[folder]
        sel = _pool(mode, folders, cam, d["names"], camera_of_name)
        if not sel or d["num_points"] == 0:
            raise StageError(f"the map of camera {cam} is empty ({len(sel)} images, "
                             f"{d['num_points']} 3D points)", maps_dir / folder)
        out[cam] = CameraMap(maps_dir / folder, cam, [d["names"][i] for i in sel],
                             d["centers"][sel], np.asarray(sel, np.int64), d["offsets"],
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
