"""CLI: ``placecam features``, ``placecam map``, ``placecam localize`` (thin over the API)."""

from __future__ import annotations

from pathlib import Path

import typer

from ..utils.validate import one_of, positive
from .options import (
    EXECUTOR,
    SCHEDULER,
    deprecated,
    hidden,
    json_conf,
    names,
    out_dir,
    with_flags,
)

_CONF = typer.Option(None, "--conf", help="more options: a JSON file or inline JSON.")
_WORKERS = typer.Option(1, "--workers", help="worker processes.")
_EXTRACTOR = typer.Option(None, "--extractor",
                          help="sift (default), xfeat, aliked or disk (learned: placecam[learned]).")
_MATCHER = typer.Option(None, "--matcher", help="auto (default: nn-ratio for SIFT-like, "
                                                "nn-mutual for learned descriptors), nn-ratio, "
                                                "nn-mutual, lightglue (aliked, disk) or "
                                                "lighterglue (xfeat).")
_DEVICE = typer.Option(None, "--device", help="learned models: cpu (default), cuda or auto.")
_TIME_TOLERANCE = typer.Option(
    None, "--time-tolerance-us", help="cameras with their own timestamps: the images within "
                                      "this many microseconds of a frame's first are one frame (0).")


def _features_conf(conf: dict, extractor: str | None, device: str | None) -> dict:
    """A features conf with the typed flags set, checked now (before any work)."""
    from ..features import resolve_conf

    c = with_flags(conf, extractor=extractor, device=device)
    resolve_conf(c)
    return c


def _matcher_conf(conf: dict, matcher: str | None, device: str | None, extractor: str | None,
                  where: str) -> dict:
    """A mapping or localize conf with ``--matcher`` and ``--device`` set, the matcher checked
    against the features' extractor (None: not known) before any work."""
    from ..localization.matching import check_matcher

    c = with_flags(conf, matcher=matcher, device=device)
    if "matcher" in c or extractor not in (None, "sift"):
        check_matcher(c.get("matcher", "auto"), extractor, f"{where}.matcher")
    return c


def _stored_extractor(path: Path) -> str | None:
    """The extractor of an existing features file (None: no file yet)."""
    if not path.exists():
        return None
    import h5py

    from ..features import file_extractor

    with h5py.File(path, "r") as f:
        return file_extractor(f)


def register(app: typer.Typer) -> None:
    """Add ``features``, ``map`` and ``localize`` to the app."""
    app.command("features")(features_cmd)
    app.command("map")(map_cmd)
    app.command("localize")(localize_cmd)


def features_cmd(
    traverse: Path = typer.Option(..., "--traverse", "-t", help="kapture dataset folder."),
    out: Path = typer.Option(..., "--out", "-o", help="output HDF5 file (resumed if present)."),
    extractor: str = _EXTRACTOR,
    max_keypoints: int = typer.Option(None, help="keypoint budget per image (the extractor's: "
                                                 "SIFT 4096, XFeat 1024, ALIKED, DISK 2048)."),
    resize: float = typer.Option(None, help="image scale before extraction (1.0)."),
    first_octave: int = typer.Option(None, help="SIFT first octave (0; -1 upsamples: slower)."),
    device: str = _DEVICE,
    workers: int = _WORKERS,
    import_kapture: bool = typer.Option(
        False, help="import the dataset's precomputed kapture local features instead."),
    keypoints_type: str = typer.Option(None, help="kapture keypoints type to import."),
    descriptors_type: str = typer.Option(None, help="kapture descriptors type to import."),
    conf: str = _CONF,
    executor: str = EXECUTOR,
    scheduler: str = SCHEDULER,
) -> None:
    """Local features of every image of a traverse (pycolmap SIFT, or imported kapture)."""
    from .. import api
    from ..errors import InputError

    if out.is_dir():
        raise InputError("is a folder; give the HDF5 file to write", f"--out {out}")
    c = _features_conf(with_flags(json_conf(conf), max_keypoints=max_keypoints, resize=resize,
                                  first_octave=first_octave), extractor, device)
    r = api.extract_features(traverse=traverse, out=out, conf=c, workers=workers,
                             import_kapture=import_kapture, keypoints_type=keypoints_type,
                             descriptors_type=descriptors_type, executor=executor,
                             scheduler=scheduler)
    typer.echo(f"{r.num_images} images, {r.num_failed} failed: {r.path}")


def map_cmd(
    mapping: Path = typer.Option(None, "--mapping", help="kapture mapping dataset (posed)."),
    out: Path = typer.Option(..., "--out", "-o", help="output maps folder."),
    per_camera: bool = typer.Option(True, "--per-camera/--joint",
                                    help="one model per camera (the paper) or one joint model."),
    features: Path = typer.Option(None, "--features",
                                  help="mapping features (extracted if missing); "
                                       "default OUT/features.h5."),
    cameras: str = typer.Option(None, help="comma-separated cameras (default: all)."),
    workers: int = _WORKERS,
    min_track_length: int = typer.Option(None, help="shortest track a 3D point keeps (2)."),
    extractor: str = _EXTRACTOR,
    matcher: str = _MATCHER,
    device: str = _DEVICE,
    conf: str = _CONF,
    executor: str = EXECUTOR,
    scheduler: str = SCHEDULER,
    mapping_m: Path = hidden("-m"),
) -> None:
    """Triangulate maps from the known poses of a mapping traverse (COLMAP models)."""
    from .. import api
    from ..errors import InputError

    mapping = deprecated(mapping, mapping_m, "--mapping", "-m")
    if mapping is None:
        raise InputError("missing: the kapture mapping dataset", "--mapping")
    from ..features import stored_conf
    from ..mapping import default_conf
    from ..utils.conf import merge_conf

    out = out_dir(out)
    fh5 = features or out / "features.h5"
    stored = stored_conf(fh5) if fh5.exists() and extractor is None else None
    fc = _features_conf(stored or {}, extractor, device)
    ex = extractor or _stored_extractor(fh5) or "sift"
    c = _matcher_conf(with_flags(json_conf(conf), min_track_length=min_track_length), matcher,
                      device, ex, "mapping")
    merge_conf(default_conf, c, "mapping")  # refused before any work
    if not (fh5.exists() and ex.startswith(("kapture:", "hloc:"))):  # imported: kept as is
        api.extract_features(traverse=mapping, out=fh5, workers=workers, conf=fc or None,
                             executor=executor, scheduler=scheduler)
    r = api.build_maps(mapping=mapping, features=fh5, out=out, conf=c, joint=not per_camera,
                       cameras=names(cameras, "--cameras"), workers=workers,
                       executor=executor, scheduler=scheduler)
    typer.echo(f"{'map':8s} {'images':>7s} {'points':>8s} {'track':>6s} {'reproj_px':>9s}")
    for name, s in r.stats["maps"].items():
        typer.echo(f"{name:8s} {s['num_images']:7d} {s['num_points3D']:8d} "
                   f"{s['mean_track_length']:6.2f} {s['mean_reprojection_error_px']:9.3f}")
    typer.echo(str(r.paths["stats"]))


def localize_cmd(
    maps_dir: Path = typer.Option(None, "--maps-dir", help="maps folder from `placecam map`."),
    query: Path = typer.Option(..., "--query", "-q", help="kapture query dataset."),
    out: Path = typer.Option(..., "--out", "-o",
                             help="results table (.parquet/.csv), or a folder: "
                                  "OUT/<query name>.parquet."),
    mapping: Path = typer.Option(None, help="mapping dataset (default: the one of the maps)."),
    mapping_features: Path = typer.Option(None, help="default: the one of the maps."),
    query_features: Path = typer.Option(
        None, help="query features HDF5; images not in it are extracted on the fly."),
    selection: Path = typer.Option(None, help="selection.json or its folder: deploy mode, "
                                              "the chosen camera only."),
    workers: int = _WORKERS,
    gpnp: bool = typer.Option(True, "--gpnp/--no-gpnp", help="multi-camera generalized PnP rows."),
    error_frame: str = typer.Option(None, "--error-frame",
                                    help="errors of the rig (vehicle) pose, or camera (rig)."),
    cameras: str = typer.Option(None, help="comma-separated cameras (default: all)."),
    top_k: int = typer.Option(None, help="map images matched per query image (8)."),
    prior: str = typer.Option(
        None, help="coarse prior: auto (default: pairs if given, GNSS, global features, "
                   "retrieval), gnss, gnss+retrieval, global_features, retrieval, pairs, oracle."),
    pairs: Path = typer.Option(None, "--pairs", help="pairs file (hloc or kapture layout): "
                                                     "the map images of each query image."),
    matcher: str = _MATCHER,
    device: str = _DEVICE,
    time_tolerance_us: int = _TIME_TOLERANCE,
    conf: str = _CONF,
    executor: str = EXECUTOR,
    scheduler: str = SCHEDULER,
    maps_old: Path = hidden("--maps"),
    frame_old: str = hidden("--frame"),
) -> None:
    """Localize a query traverse: PnP per image, generalized PnP per timestamp."""
    from .. import api
    from ..errors import InputError

    maps_dir = deprecated(maps_dir, maps_old, "--maps-dir", "--maps")
    if maps_dir is None:
        raise InputError("missing: the maps folder of `placecam map`", "--maps-dir")
    error_frame = deprecated(error_frame, frame_old, "--error-frame", "--frame") or "rig"
    one_of(error_frame, ("rig", "camera"), "--error-frame")
    if selection is not None and selection.is_dir():
        selection = selection / "selection.json"
    if pairs is not None and not pairs.is_file():
        raise InputError("pairs file not found", pairs)
    if time_tolerance_us is not None:
        positive(time_tolerance_us, "--time-tolerance-us", integer=True, allow_zero=True)
    c = _localize_conf(with_flags(json_conf(conf), top_k=top_k, prior=prior,
                                  pairs=None if pairs is None else str(pairs),
                                  time_tolerance_us=time_tolerance_us), matcher, device,
                       maps_dir, mapping, mapping_features)
    r = api.localize(maps_dir=maps_dir, query=query, out=out, mapping=mapping,
                     mapping_features=mapping_features, query_features=query_features,
                     conf=c, selection=selection, workers=workers, gpnp=gpnp, error_frame=error_frame,
                     cameras=names(cameras, "--cameras"), executor=executor,
                     scheduler=scheduler)
    served = sorted(set(r.table["prior"].dropna())) if "prior" in r.table else []
    typer.echo(f"prior: {', '.join(served) or 'none'}"
               + ("  (ORACLE: ground-truth positions, no vehicle has them)"
                  if "oracle" in served else ""))
    groups = list(r.table.groupby("camera"))
    if len(groups) > 12:  # a dataset that gives each image its own sensor: one line in all
        single = r.table[r.table["camera"] != "gpnp"]
        groups = [(f"all ({len(groups)} cameras)", single)] + [
            g for g in groups if g[0] == "gpnp"]
    for cam, g in groups:
        ok = g["success"]
        med = g.loc[ok, "t_err_m"].median() if ok.any() else float("nan")
        typer.echo(f"{cam:6s} {int(ok.sum()):5d}/{len(g):<5d} localized, median t_err "
                   f"{med:.3f} m, {g['runtime_s'].mean():.3f} s/image")
    typer.echo(str(r.path))


def _localize_conf(conf: dict, matcher: str | None, device: str | None, maps_dir: Path,
                   mapping: Path | None, mapping_features: Path | None) -> dict:
    """The localize conf with ``--matcher`` and ``--device``, the matcher checked against the
    map's features, and query images extracted on the fly as the map's were (unless
    ``features`` is given)."""
    from ..errors import InputError
    from ..features import stored_conf
    from ..mapping import maps_inputs

    try:
        fh5 = maps_inputs(maps_dir, mapping, mapping_features)[1]
    except InputError:
        fh5 = None  # the localize stage says what is missing
    ex = _stored_extractor(fh5) if fh5 is not None else None
    c = _matcher_conf(conf, matcher, device, ex, "localize")
    stored = stored_conf(fh5) if fh5 is not None and fh5.exists() else None
    if "features" not in c and stored is not None and stored.get("extractor") != "sift":
        c["features"] = stored
    if device is not None:
        c["features"] = {**c.get("features", {}), "device": device}
    return c
