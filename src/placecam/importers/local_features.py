"""Local features from other tools -> placecam's features HDF5 (:mod:`placecam.features`).

- **kapture** (:func:`import_kapture_features`): ``reconstruction/keypoints/<type>`` and
  ``reconstruction/descriptors/<type>`` of any type their keypoints.txt and descriptors.txt
  declare (SIFT uint8 x 128, R2D2 float32 x 128, SuperPoint float32 x 256, D2-Net float32 x
  512, ...), read through kapture's own API. Keypoints are taken as-is (kapture-localization
  hands them to COLMAP unchanged), plus ``pixel_offset``.
- **hloc** (:func:`import_hloc_features`): a features file of hloc's ``extract_features``
  (one group per image name, nested where the name has ``/``; ``keypoints [N x 2]``,
  ``descriptors [D x N]``, ``scores [N]``, ``image_size``; float16 with ``as_half``). hloc
  puts the first pixel's centre at (0, 0) and adds 0.5 when it writes COLMAP
  (hloc/triangulation.py, localize_sfm.py): ``pixel_offset`` is 0.5 by default, so keypoints
  land in COLMAP's convention as placecam's own.
- **hloc matches** (:func:`read_hloc_matches`): ``matches0`` / ``matching_scores0`` per pair
  group, keyed as hloc's ``names_to_pair`` (``a-b/c-d``) or the older ``names_to_pair_old``
  (``a-b_c-d``); the pairs serve localization as a prior (query -> map images).

Descriptors keep their dtype. The file attributes name the descriptor family: ``extractor``
(``kapture:<keypoints>/<descriptors>`` or ``hloc:<type>``), ``descriptor_dtype``,
``descriptor_dim``, ``descriptor_type`` (the source's type name), ``descriptor_source``
(kapture, hloc) and ``descriptor_family`` (sift-like or learned: what the ``auto`` matcher of
:mod:`placecam.localization.matching` picks nn-ratio or nn-mutual by). A dataset image without
features is recorded as a failure; features for an image the dataset does not have are an
error (hloc: names outside ``strip_prefix`` belong to other folders and are left out).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..utils.fileio import atomic_write

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# What both importers share: the dataset's images and the output file.

def dataset_images(dataset: str | Path) -> dict[str, tuple[int, int]]:
    """Image name -> (width, height) of its camera, for every image of a kapture dataset."""
    from ..data.kapture_io import read_traverse

    tr = read_traverse(dataset)
    out: dict[str, tuple[int, int]] = {}
    for fr in tr.frames:
        for cam, name in fr.images.items():
            c = tr.cameras[cam]
            out[name] = (int(c.width), int(c.height))
    return out


def _family_attrs(extractor: str, source: str, dtype, dim: int) -> dict:
    from ..localization.matching import descriptor_family, descriptor_source

    return {"extractor": extractor, "descriptor_dtype": np.dtype(dtype).name,
            "descriptor_dim": int(dim), "descriptor_type": descriptor_source(extractor),
            "descriptor_source": source,
            "descriptor_family": descriptor_family(dtype, dim, descriptor_source(extractor))}


def _write_file(out_h5: str | Path, conf: dict, attrs: dict,
                items: Iterator[tuple[str, dict | None, str | None]]) -> Path:
    """Write ``(name, feats or None, error)`` items into ``out_h5`` (atomically: a failed
    import leaves no half file). Returns ``out_h5``."""
    import h5py

    from ..features import write_features

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs["conf"] = json.dumps(conf, sort_keys=True)
            f.attrs["placecam_features"] = 1
            for k, v in attrs.items():
                f.attrs[k] = v
            for name, feats, err in items:
                write_features(f, name, feats, err)

    return atomic_write(out_h5, write)


def _feats(kp: np.ndarray, desc: np.ndarray, size, offset: float, scores=None, scales=None,
           orientations=None) -> dict:
    n = len(kp)
    out = {
        "keypoints": (np.asarray(kp[:, :2], np.float64) + offset).astype(np.float32),
        "scales": np.ones(n, np.float32) if scales is None else np.asarray(scales, np.float32),
        "orientations": (np.zeros(n, np.float32) if orientations is None
                         else np.asarray(orientations, np.float32)),
        "descriptors": np.ascontiguousarray(desc),
        "image_size": tuple(int(v) for v in size),
    }
    if scores is not None:
        out["scores"] = np.asarray(scores, np.float32)
    return out


def _unknown_error(path, name: str, dataset, images: dict, hint: str) -> InputError:
    example = next(iter(sorted(images)), "none")
    return InputError(f"features for an image that is not in the dataset {dataset} (its images "
                      f"are named like {example!r}); {hint}", path, name)


# --------------------------------------------------------------------------------------------
# kapture

def kapture_feature_types(kapture_dir: str | Path) -> dict[str, list[str]]:
    """The local feature types of a kapture folder: ``{"keypoints": [...], "descriptors":
    [...]}``, the sub-folders of ``reconstruction/`` that have their keypoints.txt or
    descriptors.txt."""
    import kapture
    from kapture.io.features import FEATURES_DATA_DIRNAMES

    out = {}
    for key, kind, csv in (("keypoints", kapture.Keypoints, "keypoints.txt"),
                           ("descriptors", kapture.Descriptors, "descriptors.txt")):
        d = Path(kapture_dir) / FEATURES_DATA_DIRNAMES[kind]
        out[key] = sorted(p.name for p in d.iterdir() if (p / csv).is_file()) if d.is_dir() else []
    return out


def _kapture_types(kapture_dir: Path, keypoints_type, descriptors_type):
    """(keypoints type, descriptors type): the given ones, else the only descriptors type and
    the keypoints type its descriptors.txt names."""
    types = kapture_feature_types(kapture_dir)
    if not types["descriptors"] or not types["keypoints"]:
        raise InputError("no kapture local features (reconstruction/keypoints/<type>/"
                         "keypoints.txt and reconstruction/descriptors/<type>/descriptors.txt)",
                         kapture_dir)
    dt = descriptors_type
    if dt is None:
        if len(types["descriptors"]) > 1:
            raise InputError(f"several descriptor types: {', '.join(types['descriptors'])}; "
                             "choose one (--type, descriptors_type)", kapture_dir)
        dt = types["descriptors"][0]
    if dt not in types["descriptors"]:
        raise InputError(f"no descriptors of type {dt!r}; found: "
                         f"{', '.join(types['descriptors'])}", kapture_dir)
    return keypoints_type, dt, types["keypoints"]


def _kapture_config(kapture_dir: Path, kt, dt, known_kt: list[str]):
    """kapture's Keypoints and Descriptors (declared dtype, dimension, images) of the types."""
    import kapture
    from kapture.io.csv import descriptors_from_dir, get_feature_csv_fullpath, keypoints_from_dir

    def read(fn, kind, t):
        try:
            return fn(t, str(kapture_dir), None)
        except Exception as exc:  # kapture raises asserts, NameErrors, ValueErrors
            reason = str(exc) or type(exc).__name__
            raise InputError(f"kapture could not read it: {reason}",
                             get_feature_csv_fullpath(kind, t, str(kapture_dir))) from exc

    dsc = read(descriptors_from_dir, kapture.Descriptors, dt)
    if kt is None:
        kt = next((t for t in (dsc.keypoints_type, dt) if t in known_kt),
                  known_kt[0] if len(known_kt) == 1 else None)
        if kt is None:
            raise InputError(f"descriptors.txt names keypoints {dsc.keypoints_type!r}, not found "
                             f"among {', '.join(known_kt)}; choose one (--keypoints-type)",
                             get_feature_csv_fullpath(kapture.Descriptors, dt, str(kapture_dir)))
    if kt not in known_kt:
        raise InputError(f"no keypoints of type {kt!r}; found: {', '.join(known_kt)}",
                         kapture_dir)
    kps = read(keypoints_from_dir, kapture.Keypoints, kt)
    if int(kps.dsize) < 2:
        raise InputError(f"keypoints of dimension {kps.dsize}: need x, y at least",
                         get_feature_csv_fullpath(kapture.Keypoints, kt, str(kapture_dir)))
    return kt, kps, dsc


def _kapture_array(path: str, dtype, dsize: int, what: str, declared_in: str, name: str):
    """One image's kapture keypoints or descriptors, the file size checked against the
    declared dtype and dimension first."""
    from kapture.io.features import image_descriptors_from_file, image_keypoints_from_file

    item = np.dtype(dtype).itemsize
    size = os.path.getsize(path)
    if size % (item * dsize):
        raise InputError(f"{size} bytes are not whole {what} of {dsize} x {np.dtype(dtype).name} "
                         f"({item * dsize} bytes each, as {declared_in} declares)", path, name)
    read = image_keypoints_from_file if what == "keypoints" else image_descriptors_from_file
    return read(path, dtype, dsize)


def _count_hint(n_kp: int, n_values: int, dsize: int) -> str:
    if n_kp and n_values % n_kp == 0 and n_values // n_kp != dsize:
        return (f": the file holds {n_values // n_kp} values per keypoint, descriptors.txt "
                f"declares a dimension of {dsize}")
    return ""


def _kapture_items(kapture_dir: Path, kt: str, dt: str, kps, dsc, images: dict,
                   pixel_offset: float):
    """The (name, feats, error) items of every dataset image, in name order."""
    from kapture.io.features import get_descriptors_fullpath, get_keypoints_fullpath

    for name in sorted(images):
        if name not in kps or name not in dsc:
            yield name, None, f"no kapture features of type {kt}/{dt}"
            continue
        kpath = get_keypoints_fullpath(kt, str(kapture_dir), name)
        dpath = get_descriptors_fullpath(dt, str(kapture_dir), name)
        k = _kapture_array(kpath, kps.dtype, int(kps.dsize), "keypoints", "keypoints.txt", name)
        d = _kapture_array(dpath, dsc.dtype, int(dsc.dsize), "descriptors", "descriptors.txt",
                           name)
        if len(k) != len(d):
            hint = _count_hint(len(k), d.size, int(dsc.dsize))
            raise InputError(f"{len(k)} keypoints but {len(d)} descriptors of dimension "
                             f"{dsc.dsize}{hint}", dpath, name)
        yield name, _feats(k, d, images[name], pixel_offset), None


def import_kapture_features(
    kapture_dir: str | Path,
    out_h5: str | Path,
    keypoints_type: str | None = None,
    descriptors_type: str | None = None,
    pixel_offset: float = 0.0,
    *,
    dataset: str | Path | None = None,
    skip_other_images: bool = False,
) -> Path:
    """Import kapture local features (``kapture_dir/reconstruction/{keypoints,descriptors}/
    <type>``) for the images of the kapture ``dataset`` (default: ``kapture_dir`` itself)
    into placecam's HDF5 layout.

    ``descriptors_type``: the only one when None (several: an error naming them);
    ``keypoints_type``: the one its descriptors.txt names. The dtype and dimension are those
    keypoints.txt and descriptors.txt declare; a file that does not hold whole keypoints or
    descriptors of them, keypoint and descriptor counts that differ, or features for an image
    that is not in the dataset (unless ``skip_other_images``: a merged kapture of several
    traverses), are errors naming the file and image. Keypoints (x, y, and any
    further columns dropped) are stored plus ``pixel_offset`` (0.0: as kapture-localization
    passes them to COLMAP; 0.5 for features whose first pixel centre is at (0, 0)). Dataset
    images without features are recorded as failures. Returns ``out_h5``.
    """
    from kapture.io.features import get_descriptors_fullpath, get_keypoints_fullpath

    kapture_dir = Path(kapture_dir)
    if dataset is None and not (kapture_dir / "sensors" / "sensors.txt").is_file():
        raise InputError("no sensors/sensors.txt: give the kapture dataset whose images these "
                         "features are of (--query/--traverse, dataset)", kapture_dir)
    dataset = kapture_dir if dataset is None else Path(dataset)
    images = dataset_images(dataset)
    kt, dt, known_kt = _kapture_types(kapture_dir, keypoints_type, descriptors_type)
    kt, kps, dsc = _kapture_config(kapture_dir, kt, dt, known_kt)
    for names, t, path_of in ((kps, kt, get_keypoints_fullpath),
                              (dsc, dt, get_descriptors_fullpath)):
        other = sorted(set(names) - set(images))
        if other and not skip_other_images:
            raise _unknown_error(path_of(t, str(kapture_dir), other[0]), other[0], dataset,
                                 images, f"{len(other)} such images; import them with their "
                                 "own dataset, or leave them out (--skip-other-images)")
        if other:
            log.info("%s: %d images of other datasets left out", kapture_dir, len(other))
    if not (set(kps) & set(dsc) & set(images)):
        raise InputError(f"no image of the dataset {dataset} has keypoints {kt} and "
                         f"descriptors {dt}", kapture_dir)
    extractor = f"kapture:{kt}/{dt}"
    attrs = {**_family_attrs(extractor, "kapture", dsc.dtype, int(dsc.dsize)),
             "descriptor_metric": str(dsc.metric_type)}
    conf = {"type": extractor, "pixel_offset": float(pixel_offset)}
    return _write_file(out_h5, conf, attrs,
                       _kapture_items(kapture_dir, kt, dt, kps, dsc, images, pixel_offset))


# --------------------------------------------------------------------------------------------
# hloc

def hloc_image_names(features_h5: str | Path) -> list[str]:
    """The image names of an hloc features (or placecam features) file: every group with a
    ``keypoints`` dataset, nested names joined by ``/`` (as hloc's ``list_h5_names``)."""
    import h5py

    names: list[str] = []

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and isinstance(obj.get("keypoints"), h5py.Dataset):
            names.append(name)

    try:
        with h5py.File(features_h5, "r") as f:
            f.visititems(visit)
    except OSError as exc:
        raise InputError(f"not a readable HDF5 file: {exc}", features_h5) from exc
    return sorted(names)


def rename(name: str, strip_prefix: str = "", add_prefix: str = "") -> str | None:
    """The dataset name of an hloc image name: ``strip_prefix`` removed and ``add_prefix``
    put in front; None when the name does not start with ``strip_prefix``."""
    if not name.startswith(strip_prefix):
        return None
    return add_prefix + name[len(strip_prefix):]


def _hloc_image(g, hname: str, path, offset: float, size_ds, dim: int | None):
    """One hloc image group as placecam features (checked)."""
    kp = np.asarray(g["keypoints"][()])
    if kp.ndim != 2 or kp.shape[1] < 2:
        raise InputError(f"keypoints must be [N x 2], got shape {kp.shape}", path, hname)
    if "descriptors" not in g:
        raise InputError("no descriptors (hloc stores them as [D x N])", path, hname)
    d = np.asarray(g["descriptors"][()])
    n = len(kp)
    if d.ndim != 2 or d.shape[1] != n:
        looks_nd = d.ndim == 2 and d.shape[0] == n
        orient = " (they look [N x D]: hloc stores [D x N])" if looks_nd else ""
        raise InputError(f"{n} keypoints but descriptors of shape {d.shape}, not [D x {n}]"
                         f"{orient}", path, hname)
    if dim is not None and d.shape[0] != dim:
        raise InputError(f"descriptors of dimension {d.shape[0]}, but the file's other images "
                         f"have {dim}", path, hname)
    extra = {}
    for key, src in (("scores", "scores"), ("scales", "scales"), ("orientations", "oris")):
        if src in g:
            v = np.asarray(g[src][()], np.float64).reshape(-1)
            if len(v) != n:
                raise InputError(f"{n} keypoints but {len(v)} {src}", path, hname)
            extra[key] = np.radians(v) if src == "oris" else v  # hloc's DoG: degrees
    if "image_size" in g:
        got = tuple(int(v) for v in np.asarray(g["image_size"][()]).reshape(-1)[:2])
        if got != size_ds:
            raise InputError(f"hloc's image_size is {got[0]}x{got[1]} but the dataset's camera "
                             f"is {size_ds[0]}x{size_ds[1]} (keypoints would not fit its "
                             "intrinsics)", path, hname)
    return _feats(kp, d.T, size_ds, offset, **extra)


def _hloc_selection(path: Path, names: list[str], images: dict, dataset, strip_prefix: str,
                    add_prefix: str) -> dict[str, str]:
    """Dataset name -> hloc name of the file's images under ``strip_prefix``."""
    out: dict[str, str] = {}
    for h in names:
        k = rename(h, strip_prefix, add_prefix)
        if k is None:
            continue
        if k not in images:
            raise _unknown_error(path, h, dataset, images,
                                 "give --strip-prefix/--add-prefix (strip_prefix, add_prefix) "
                                 "to map hloc's names onto the dataset's")
        out[k] = h
    if not out:
        raise InputError(f"none of the file's {len(names)} images (e.g. {names[:1]}) is an image "
                         f"of the dataset {dataset} under strip_prefix {strip_prefix!r}", path)
    left = len(names) - len(out)
    if left:
        log.info("%s: %d images outside %r left out", path, left, strip_prefix)
    return out


def import_hloc_features(
    features_h5: str | Path,
    out_h5: str | Path,
    *,
    dataset: str | Path,
    type_name: str | None = None,
    strip_prefix: str = "",
    add_prefix: str = "",
    pixel_offset: float = 0.5,
) -> Path:
    """Import an hloc features file for the images of the kapture ``dataset``.

    hloc names (image paths relative to hloc's image folder) become dataset names through
    :func:`rename` (``strip_prefix``, ``add_prefix``); names outside ``strip_prefix`` belong to
    other folders and are left out, a name inside it that the dataset does not have is an
    error. Descriptors ``[D x N]`` are stored ``[N x D]`` in their dtype (float16 from hloc's
    ``as_half`` stays float16); keypoints plus ``pixel_offset`` (0.5: hloc's convention to
    COLMAP's); ``scores``, DoG ``scales`` and ``oris`` (degrees) when present. ``type_name``
    (default: the file's stem, e.g. ``feats-superpoint-n4096-r1024``) names the source
    (``extractor = hloc:<type_name>``). Returns ``out_h5``.
    """
    import h5py

    features_h5 = Path(features_h5)
    images = dataset_images(dataset)
    names = hloc_image_names(features_h5)
    if not names:
        raise InputError("no image group with keypoints: not an hloc features file", features_h5)
    chosen = _hloc_selection(features_h5, names, images, dataset, strip_prefix, add_prefix)
    type_name = type_name or features_h5.stem
    extractor = f"hloc:{type_name}"
    with h5py.File(features_h5, "r") as f:
        first = f[chosen[min(chosen)]].get("descriptors")
        if first is None or first.ndim != 2:
            raise InputError("no descriptors [D x N]" if first is None else
                             f"descriptors must be [D x N], got shape {first.shape}",
                             features_h5, chosen[min(chosen)])
        dim, dtype = int(first.shape[0]), first.dtype

        def items():
            for name in sorted(images):
                if name not in chosen:
                    yield name, None, f"no hloc features in {features_h5.name}"
                    continue
                g = f[chosen[name]]
                yield name, _hloc_image(g, chosen[name], features_h5, pixel_offset,
                                        images[name], dim), None

        conf = {"type": extractor, "pixel_offset": float(pixel_offset),
                "strip_prefix": strip_prefix, "add_prefix": add_prefix}
        return _write_file(out_h5, conf, _family_attrs(extractor, "hloc", dtype, dim), items())


# --------------------------------------------------------------------------------------------
# hloc matches

def names_to_pair(name0: str, name1: str, separator: str = "/") -> str:
    """hloc's pair key of two image names (``hloc.utils.parsers.names_to_pair``)."""
    return separator.join((name0.replace("/", "-"), name1.replace("/", "-")))


def names_to_pair_old(name0: str, name1: str) -> str:
    """hloc's older pair key (``names_to_pair_old``): ``_`` between the names."""
    return names_to_pair(name0, name1, separator="_")


@dataclass
class HlocMatches:
    """The matches of an hloc matches file, by dataset image names.

    ``matches[(name0, name1)]`` [M x 2] int64 keypoint indices (name0's, name1's),
    ``scores[(name0, name1)]`` [M] float32 (NaN without ``matching_scores0``), ``pairs`` in
    the file's order."""

    matches: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    scores: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    pairs: list[tuple[str, str]] = field(default_factory=list)

    def candidates(self, queries: Iterable[str], min_matches: int = 1) -> dict[str, list[str]]:
        """Per query name, the images paired with it (either side of a pair) with at least
        ``min_matches`` matches, most matches first (ties by name): a pairs prior."""
        qs = set(queries)
        found: dict[str, list[tuple[int, str]]] = {q: [] for q in qs}
        for (a, b), m in self.matches.items():
            for q, other in ((a, b), (b, a)):
                if q in qs and len(m) >= min_matches:
                    found[q].append((-len(m), other))
        return {q: [n for _, n in sorted(v)] for q, v in found.items()}


def _dashed_names(names: Iterable[str]) -> dict[str, str]:
    """hloc's form of each name in a pair key (``/`` -> ``-``) -> the name."""
    dashed: dict[str, str] = {}
    for n in names:
        dashed.setdefault(n.replace("/", "-"), n)
    return dashed


def _decode_pair(key: str, dashed: dict[str, str]) -> tuple[str, str] | None:
    """The hloc names of a pair group key (new ``a/b`` or old ``a_b``), None if unknown."""
    if key.count("/") == 1:
        a, b = key.split("/")
        if a in dashed and b in dashed:
            return dashed[a], dashed[b]
    for i in [i for i, c in enumerate(key) if c == "_"]:
        a, b = key[:i], key[i + 1:]
        if a in dashed and b in dashed:
            return dashed[a], dashed[b]
    return None


def _match_groups(matches_h5: Path):
    """(the open file, its pair groups as (key, group)): every group with ``matches0``."""
    import h5py

    groups: list[tuple[str, object]] = []

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and "matches0" in obj:
            groups.append((name, obj))

    f = h5py.File(matches_h5, "r")
    f.visititems(visit)
    return f, groups


def read_hloc_matches(matches_h5: str | Path, names: Iterable[str] | str | Path, *,
                      prefixes: Sequence[tuple[str, str]] = (("", ""),)) -> HlocMatches:
    """The matches of an hloc matches file between the hloc image ``names`` (or the names of
    an hloc features file given by path), keyed by dataset names.

    ``prefixes``: (strip_prefix, add_prefix) rules (:func:`rename`), the first that fits a
    name renames it, e.g. ``[("query/", ""), ("db/", "")]`` for a query and a map folder; a
    pair with a name no rule fits is left out. ``matches0[i] = j`` (-1: unmatched) becomes the
    row (i, j). A pair group whose key is not two of ``names`` in either of hloc's key formats
    is an error naming it."""
    matches_h5 = Path(matches_h5)
    if isinstance(names, (str, Path)):
        names = hloc_image_names(names)
    dashed = _dashed_names(names)
    try:
        f, groups = _match_groups(matches_h5)
    except OSError as exc:
        raise InputError(f"not a readable HDF5 file: {exc}", matches_h5) from exc
    out = HlocMatches()
    with f:
        for key, g in groups:
            pair = _decode_pair(key, dashed)
            if pair is None:
                raise InputError("a pair of images that are not among the features' names "
                                 f"({len(dashed)} names)", matches_h5, key)
            renamed = tuple(_rename_first(n, prefixes) for n in pair)
            if None in renamed:
                continue
            m0 = np.asarray(g["matches0"][()]).astype(np.int64).reshape(-1)
            i = np.flatnonzero(m0 >= 0)
            sc = (np.asarray(g["matching_scores0"][()], np.float32).reshape(-1)[i]
                  if "matching_scores0" in g else np.full(len(i), np.nan, np.float32))
            out.matches[renamed] = np.stack([i, m0[i]], 1).astype(np.int64)
            out.scores[renamed] = sc
            out.pairs.append(renamed)
    return out


def _rename_first(name: str, prefixes: Sequence[tuple[str, str]]) -> str | None:
    for strip, add in prefixes:
        r = rename(name, strip, add)
        if r is not None:
            return r
    return None
