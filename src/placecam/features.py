"""Local features per image, cached per traverse in HDF5 (hloc-style, keyed by image name).

Extractors (``features.extractor``): ``sift`` (default: pycolmap SIFT on CPU, one thread per
extractor; parallelize across images), and the learned ``xfeat``, ``aliked`` and ``disk``
(:mod:`placecam.learned`, the optional extra ``placecam[learned]``, CPU or GPU). Precomputed
Other tools' local features (kapture's of any declared type, e.g. R2D2; hloc's HDF5 files)
are imported instead with :mod:`placecam.importers.local_features`, after which the rest of
the pipeline runs unchanged.

HDF5 layout, one group per image name (the kapture record name, e.g. ``FL/000012.png``)::

    <name>/keypoints     [N x 2] float32, pixels, COLMAP convention (centre of the first pixel
                         at (0.5, 0.5))
    <name>/scales        [N] float32 (1.0 when unknown)
    <name>/orientations  [N] float32 radians (0.0 when unknown)
    <name>/descriptors   [N x D] uint8 (SIFT, D = 128) or float32 (learned: unit length, XFeat
                         D = 64, ALIKED and DISK D = 128; imported: as stored)
    <name>/scores        [N] float32 detection scores, learned extractors only (keypoints are
                         sorted by them, best first)
    <name>.attrs         image_size = (width, height); error = "<reason>" for a failed image
    /.attrs              conf (JSON), placecam_features = 1, extractor (sift, xfeat, aliked,
                         disk or kapture:<type>), descriptor_dtype, descriptor_dim

A failed image (missing, unreadable, truncated) is stored as an empty group with an ``error``
attribute, so a resumed run does not retry it and later stages report the reason.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .errors import InputError, StageError
from .importers.local_features import import_kapture_features  # noqa: F401 (moved there)
from .learned import aliked as learned_aliked
from .learned import disk as learned_disk
from .learned import xfeat as learned_xfeat
from .utils.conf import merge_conf
from .utils.executor import Task, chunks, executor_spec, open_executor
from .utils.fileio import os_reason
from .utils.parallel import one_blas_thread

log = logging.getLogger(__name__)

EXTRACTORS = ("sift", "xfeat", "aliked", "disk")
# Descriptor dtype and dimension of each extractor (recorded in the file's attributes).
DESCRIPTORS = {"sift": ("uint8", 128), "xfeat": ("float32", 64), "aliked": ("float32", 128),
               "disk": ("float32", 128)}
# The keypoint budget of each extractor when ``max_keypoints`` is None (BENCHMARKS.md,
# "Learned local features and matchers"): XFeat 1024 localizes about as well as 2048 on the
# tiny world at 0.39x the time per image (nearest-neighbour matching is quadratic in
# keypoints); ALIKED's score threshold (0.2) keeps fewer than 2048 anyway (1162 at 640x480);
# DISK 2048 is LightGlue's own setting (at 360x270 DISK finds about 1170).
MAX_KEYPOINTS = {"sift": 4096, "xfeat": 1024, "aliked": 2048, "disk": 2048}

default_conf: dict = {
    "extractor": "sift",  # sift, xfeat, aliked or disk (the learned ones: placecam[learned])
    "max_keypoints": None,  # keypoint budget; None: the extractor's (MAX_KEYPOINTS)
    "resize": 1.0,  # image scale applied before extraction; keypoints are mapped back
    # SIFT
    "first_octave": 0,  # 0: ~330 keypoints on 640x480 street images, localizes as well as -1
    "peak_threshold": 0.02 / 3,
    "upright": False,
    # the learned extractors' own options (placecam.learned.<name>.default_conf)
    "xfeat": dict(learned_xfeat.default_conf),
    "aliked": dict(learned_aliked.default_conf),
    "disk": dict(learned_disk.default_conf),
    "device": "cpu",  # learned extractors: cpu, cuda or auto (cuda when available)
    "threads": 1,  # learned extractors: torch threads per process (workers parallelize)
    "type": None,  # deprecated name of extractor (earlier releases)
}


def quiet_colmap() -> None:
    """Silence pycolmap's glog INFO/WARNING lines (they go to stderr)."""
    import pycolmap

    pycolmap.logging.minloglevel = 2


def _extractor(conf: dict):
    """A new SIFT extractor for one image. A kept one returned keypoints that depended on the
    image it had extracted before (127 or 135 keypoints for one demo image), so which worker
    got which images changed the features; a new one costs well under a millisecond."""
    import pycolmap

    quiet_colmap()
    o = pycolmap.FeatureExtractionOptions()
    o.num_threads = 1
    o.use_gpu = False
    o.sift.max_num_features = int(conf["max_keypoints"] or MAX_KEYPOINTS["sift"])
    o.sift.first_octave = int(conf["first_octave"])
    o.sift.peak_threshold = float(conf["peak_threshold"])
    o.sift.upright = bool(conf["upright"])
    return pycolmap.FeatureExtractor.create(o, device=pycolmap.Device.cpu)


def read_gray(path: str | Path) -> np.ndarray:
    """Read an image as grayscale uint8 [H x W]; raise OSError/ValueError if missing or broken."""
    from PIL import Image

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"image not found: {path}")
    with Image.open(path) as im:
        im.load()  # a truncated file fails here
        return np.asarray(im.convert("L"))


def resolve_conf(conf: dict | None, where: str = "features") -> dict:
    """``conf`` merged over :data:`default_conf` and checked: the extractor is known (the
    deprecated ``type`` folded into ``extractor``), ``max_keypoints`` is the extractor's budget
    when None, and a learned extractor's dependencies are installed."""
    import warnings

    c = merge_conf(default_conf, conf, where)
    if c["type"] is not None:
        warnings.warn(f"{where}.type is deprecated; use {where}.extractor", FutureWarning,
                      stacklevel=3)
        if (conf or {}).get("extractor", c["type"]) != c["type"]:
            raise InputError("give extractor only (type is its deprecated name)", f"{where}.type")
        c["extractor"], c["type"] = c["type"], None
    if c["extractor"] not in EXTRACTORS:
        raise InputError(f"unknown extractor {c['extractor']!r}; known: {', '.join(EXTRACTORS)} "
                         "(or import kapture features with import_kapture_features)",
                         f"{where}.extractor")
    if c["max_keypoints"] is None:
        c["max_keypoints"] = MAX_KEYPOINTS[c["extractor"]]
    if c["extractor"] != "sift":
        from .learned.base import require

        require(c["extractor"], "extractor", f"{where}.extractor")
    return c


def file_conf(conf: dict) -> dict:
    """The options that decide a features file's values (stored in its ``conf`` attribute;
    a file of other ones is not appended to). SIFT's are those of earlier releases, so their
    files stay valid; device and threads are not among them."""
    if conf["extractor"] == "sift":
        keys = ("max_keypoints", "first_octave", "peak_threshold", "resize", "upright")
        return {"type": "sift", **{k: conf[k] for k in keys}}
    name = conf["extractor"]
    return {"extractor": name, "max_keypoints": conf["max_keypoints"], "resize": conf["resize"],
            name: conf[name]}


def extract_array(gray: np.ndarray, conf: dict | None = None) -> dict:
    """Features of a grayscale uint8 image [H x W] with ``conf["extractor"]``.

    Returns ``keypoints [N x 2]`` float32 (COLMAP pixel convention), ``scales [N]``,
    ``orientations [N]``, ``descriptors [N x D]`` (SIFT: uint8, D = 128; learned: float32),
    ``image_size (W, H)``, ``extractor``, and for learned extractors ``scores [N]``.
    """
    conf = resolve_conf(conf)
    if conf["extractor"] != "sift":
        from . import learned

        return {**learned.extract(gray, conf), "extractor": conf["extractor"]}
    h, w = gray.shape[:2]
    img = gray
    s = float(conf["resize"])
    if s != 1.0:
        from PIL import Image

        nw, nh = max(1, round(w * s)), max(1, round(h * s))
        img = np.asarray(Image.fromarray(gray).resize((nw, nh), Image.BILINEAR))
    kps, desc = _extractor(conf).extract_from_uint8_array(np.ascontiguousarray(img))
    arr = np.array(
        [[k.x, k.y, k.compute_scale(), k.compute_orientation()] for k in kps], dtype=np.float32
    ).reshape(-1, 4)
    if s != 1.0:
        sx, sy = w / img.shape[1], h / img.shape[0]
        arr[:, 0] *= sx
        arr[:, 1] *= sy
        arr[:, 2] *= 0.5 * (sx + sy)
    return {
        "keypoints": arr[:, :2].copy(),
        "scales": arr[:, 2].copy(),
        "orientations": arr[:, 3].copy(),
        # an image without keypoints (sky, open ground) has empty features, not a failure
        "descriptors": (np.asarray(desc.data, dtype=np.uint8).reshape(len(arr), -1) if len(arr)
                        else np.zeros((0, 128), dtype=np.uint8)),
        "image_size": (int(w), int(h)),
        "extractor": "sift",
    }


def extract_image(path: str | Path, conf: dict | None = None) -> dict:
    """Features of one image file (see :func:`extract_array`); raises on unreadable images."""
    return extract_array(read_gray(path), conf)


def image_source(path: str | Path) -> str:
    """The identity of an image file for the features cache: its size and modification time
    (``missing`` when there is no file), so a changed or restored image is extracted again."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"unreadable: {exc.strerror}"
    return f"{st.st_size}:{st.st_mtime_ns}"


IMAGES_PER_TASK = 8  # images per task (as the pool's map chunks were)


def _extract_chunk(_state, jobs: list[tuple]) -> list[tuple[str, dict | None, str | None, str]]:
    """Features (or the failure) of each image of a chunk, read by path."""
    quiet_colmap()
    return [_extract_job(j) for j in jobs]


def _tasks(todo: list[tuple], size: int) -> list[Task]:
    return [Task(name=", ".join(j[0] for j in c), fn=_extract_chunk, args=(c,), path=c[0][1],
                 size=len(c)) for c in chunks(todo, size)]


def _extract_job(args) -> tuple[str, dict | None, str | None, str]:
    name, path, conf, source = args
    try:
        return name, extract_image(path, conf), None, source
    except Exception as exc:  # one broken image must not stop the run
        return name, None, f"{type(exc).__name__}: {exc}", source


def write_features(f, name: str, feats: dict | None, error: str | None = None,
                   source: str | None = None) -> None:
    """Write one image's features (or its failure) into an open h5py File; ``source`` is the
    image file's identity (:func:`image_source`) the features were extracted from."""
    if name in f:
        del f[name]
    g = f.create_group(name)
    if source is not None:
        g.attrs["source"] = source
    if feats is None:
        g.attrs["error"] = error or "unknown error"
        return
    g.create_dataset("keypoints", data=np.asarray(feats["keypoints"], np.float32))
    g.create_dataset("scales", data=np.asarray(feats["scales"], np.float32))
    g.create_dataset("orientations", data=np.asarray(feats["orientations"], np.float32))
    g.create_dataset("descriptors", data=feats["descriptors"])
    if feats.get("scores") is not None:
        g.create_dataset("scores", data=np.asarray(feats["scores"], np.float32))
    g.attrs["image_size"] = np.asarray(feats["image_size"], np.int64)


def read_features(f, name: str) -> dict:
    """One image's features from an open h5py File (or a path).

    Raises KeyError when the image is not in the file and :class:`StageError` with the stored
    reason when its extraction failed.
    """
    if isinstance(f, (str, Path)):
        import h5py

        with h5py.File(f, "r") as fh:
            return read_features(fh, name)
    g = f.get(name)  # one look-up (``name in f`` and ``f[name]`` were two)
    if g is None:
        raise KeyError(name)
    error = g.attrs.get("error")
    if error is not None:
        raise StageError(str(error), None, name)
    out = {
        "keypoints": g["keypoints"][()],
        "scales": g["scales"][()],
        "orientations": g["orientations"][()],
        "descriptors": g["descriptors"][()],
        "image_size": tuple(int(v) for v in g.attrs["image_size"]),
        "extractor": file_extractor(f),
    }
    if "scores" in g:
        out["scores"] = g["scores"][()]
    return out


def file_extractor(f) -> str:
    """The extractor of an open features file (``sift``, ``xfeat``, ``aliked``, ``disk``, or
    ``kapture:<keypoints>/<descriptors>`` for imported ones); files of earlier releases name
    it in their ``conf`` attribute only."""
    name = f.attrs.get("extractor")
    if name is not None:
        return str(name)
    conf = json.loads(f.attrs.get("conf", "{}"))
    return str(conf.get("extractor", conf.get("type", "sift")))


def stored_conf(path: str | Path) -> dict | None:
    """The configuration a features file was extracted with, as a features conf (None for
    imported kapture features)."""
    import h5py

    with h5py.File(path, "r") as f:
        conf = json.loads(f.attrs.get("conf", "{}"))
    kind = conf.pop("type", None)
    if kind is not None and kind != "sift":
        return None
    return {"extractor": "sift", **conf} if kind == "sift" else conf


def list_images(f) -> dict[str, str | None]:
    """Image names in an open h5py File -> failure reason (None when features exist)."""
    out: dict[str, str | None] = {}

    def visit(name, obj):
        import h5py

        if isinstance(obj, h5py.Group) and ("keypoints" in obj or "error" in obj.attrs):
            out[name] = str(obj.attrs["error"]) if "error" in obj.attrs else None

    f.visititems(visit)
    return out


def _jobs(traverse_dir, conf: dict, cameras) -> list[tuple]:
    from .data.kapture_io import read_traverse

    tr = read_traverse(traverse_dir)
    cams = set(cameras) if cameras is not None else None
    jobs = []
    for fr in tr.frames:
        for cam, name in sorted(fr.images.items()):
            if cams is None or cam in cams:
                path = tr.image_path(fr, cam)
                jobs.append((name, str(path), conf, image_source(path)))
    return jobs


def _stale(f, jobs: list[tuple]) -> list[tuple]:
    """The jobs whose image is not in the file, or whose image file changed since."""
    done = list_images(f)
    todo, changed = [], 0
    for j in jobs:
        if j[0] not in done:
            todo.append(j)
            continue
        stored = f[j[0]].attrs.get("source")
        if stored is not None and str(stored) != j[3]:  # files of older releases have none
            todo.append(j)
            changed += 1
    if changed:
        log.warning("%s: %d images changed (or appeared) since their features were stored: "
                    "extracting them again", f.filename, changed)
    return todo


def _open_features(out_h5: Path, conf: dict, replace: bool):
    """The features file opened for appending, its configuration checked (or replaced)."""
    import h5py

    out_h5.parent.mkdir(parents=True, exist_ok=True)
    if replace and out_h5.exists():
        with h5py.File(out_h5, "r") as f:
            old = f.attrs.get("conf")
        if old is not None and json.loads(old) != conf:
            log.warning("%s: extracted with another configuration: starting over", out_h5)
            out_h5.unlink()
    try:
        f = h5py.File(out_h5, "a")
    except OSError as exc:
        raise InputError(f"cannot open the features file for writing: {os_reason(exc)}",
                         out_h5) from exc
    old = f.attrs.get("conf")
    if old is not None and json.loads(old) != conf and len(f.keys()):
        f.close()
        raise InputError(
            f"the file holds features extracted with another configuration ({old}); "
            "delete it or choose another output", out_h5)
    f.attrs["conf"] = json.dumps(conf, sort_keys=True)
    f.attrs["placecam_features"] = 1
    name = conf.get("extractor", conf.get("type"))
    f.attrs["extractor"] = name
    f.attrs["descriptor_dtype"], f.attrs["descriptor_dim"] = DESCRIPTORS[name]
    return f


def _check_space(path: Path, feats: dict | None) -> None:
    """Refuse a write the disk cannot hold, before HDF5 starts it: a write that fails half-way
    leaves HDF5 in a state that can crash the process when the file is closed."""
    need = 4 * sum(np.asarray(v).nbytes for k, v in (feats or {}).items() if k != "image_size")
    need += 1 << 20  # metadata, B-tree nodes
    free = shutil.disk_usage(path.parent).free
    if free < need:
        raise InputError(f"no space left on device ({free / 2**20:.1f} MiB free; the next "
                         f"image needs about {need / 2**20:.1f} MiB); free some and rerun: "
                         "finished images are kept", path)


@one_blas_thread
def extract_traverse(
    traverse_dir: str | Path,
    out_h5: str | Path,
    conf: dict | None = None,
    workers: int = 1,
    cameras: Iterable[str] | None = None,
    progress: bool = True,
    replace: bool = False,
    *,
    executor: str | None = None,
    scheduler: str | None = None,
) -> Path:
    """Extract features of every image of a kapture traverse into ``out_h5``.

    Images already in the file (features or a recorded failure) whose file is unchanged are
    skipped, so a killed run resumes; the file is flushed after every image and only this
    process writes it. ``workers`` > 1 uses a process pool, started before the file is opened
    (no worker holds it); ``executor="dask"`` runs chunks of ``IMAGES_PER_TASK`` images on
    Dask (``scheduler``, or a LocalCluster of ``workers``; :mod:`placecam.utils.executor`),
    the workers reading the images by path and this process writing the file. A file of another configuration is an error, or, with ``replace``
    (the experiment runner), started over. Returns ``out_h5``.
    """
    from tqdm import tqdm

    spec = executor_spec(executor, scheduler, workers)
    conf = resolve_conf(conf)
    jobs = _jobs(traverse_dir, conf, cameras)
    out_h5 = Path(out_h5)
    n_fail = 0
    pooled = spec.kind == "dask" or (workers > 1 and len(jobs) > 1)
    size = IMAGES_PER_TASK if pooled else 1  # in this process: stored image by image
    try:  # the workers start before the file is opened: none holds it
        with (open_executor(spec, None, len(jobs)) as ex,
              _open_features(out_h5, file_conf(conf), replace) as f):
            todo = _stale(f, jobs)
            log.info("%s: %d images, %d to extract", traverse_dir, len(jobs), len(todo))
            with tqdm(total=len(todo), desc="features", unit="img", disable=not progress) as bar:
                for _, res in ex.completed(_tasks(todo, size)):
                    for name, feats, err, source in res:
                        if err is not None:
                            n_fail += 1
                            log.warning("%s: %s", name, err)
                        _check_space(out_h5, feats)
                        write_features(f, name, feats, err, source)
                    f.flush()
                    bar.update(len(res))
    except OSError as exc:
        raise InputError(os_reason(exc), out_h5) from exc
    if n_fail:
        log.warning("%s: %d images failed (reasons stored in %s)", traverse_dir, n_fail, out_h5)
    return out_h5

