"""CLI: ``placecam features``, ``placecam map``, ``placecam localize`` (thin over the API)."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def _conf_option(conf: str | None) -> dict:
    """``--conf`` as inline JSON or a path to a JSON file."""
    if not conf:
        return {}
    p = Path(conf)
    text = p.read_text() if p.exists() else conf
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        from ..errors import InputError

        raise InputError(f"--conf is neither a JSON file nor inline JSON: {exc}", conf) from exc


def register(app: typer.Typer) -> None:
    """Add this area's commands to the ``placecam`` app."""

    @app.command("features")
    def features_cmd(
        traverse: Path = typer.Option(..., "--traverse", "-t", help="kapture dataset folder."),
        out: Path = typer.Option(..., "--out", "-o", help="output HDF5 file (resumed if present)."),
        max_keypoints: int = typer.Option(4096, help="SIFT: maximum keypoints per image."),
        resize: float = typer.Option(1.0, help="image scale before extraction."),
        first_octave: int = typer.Option(0, help="SIFT first octave (-1 upsamples: slower)."),
        workers: int = typer.Option(1, help="processes."),
        import_kapture: bool = typer.Option(
            False, help="import the dataset's precomputed kapture local features instead."),
        keypoints_type: str = typer.Option(None, help="kapture keypoints type to import."),
        descriptors_type: str = typer.Option(None, help="kapture descriptors type to import."),
    ):
        """Local features of every image of a traverse (pycolmap SIFT, or imported kapture)."""
        from .. import features

        if import_kapture:
            path = features.import_kapture_features(traverse, out, keypoints_type, descriptors_type)
        else:
            conf = {"max_keypoints": max_keypoints, "resize": resize, "first_octave": first_octave}
            path = features.main(traverse, out, conf, workers=workers)
        typer.echo(str(path))

    @app.command("map")
    def map_cmd(
        mapping: Path = typer.Option(..., "--mapping", "-m", help="kapture mapping dataset (posed)."),
        out: Path = typer.Option(..., "--out", "-o", help="output maps folder."),
        per_camera: bool = typer.Option(True, "--per-camera/--joint",
                                        help="one model per camera (the paper) or one joint model."),
        features_h5: Path = typer.Option(None, "--features",
                                         help="mapping features (extracted if missing); "
                                              "default OUT/features.h5."),
        cameras: str = typer.Option(None, help="comma-separated cameras (default: all)."),
        workers: int = typer.Option(1, help="processes for feature extraction."),
        conf: str = typer.Option(None, help="mapping options: JSON file or inline JSON."),
    ):
        """Triangulate maps from the known poses of a mapping traverse (COLMAP models)."""
        from .. import features
        from .. import mapping as mapping_mod

        fh5 = features_h5 or out / "features.h5"
        features.main(mapping, fh5, workers=workers)
        cams = cameras.split(",") if cameras else None
        stats = mapping_mod.main(mapping, fh5, out, _conf_option(conf), joint=not per_camera,
                                 cameras=cams)
        typer.echo(f"{'map':8s} {'images':>7s} {'points':>8s} {'track':>6s} {'reproj_px':>9s}")
        for name, s in stats["maps"].items():
            typer.echo(f"{name:8s} {s['num_images']:7d} {s['num_points3D']:8d} "
                       f"{s['mean_track_length']:6.2f} {s['mean_reprojection_error_px']:9.3f}")
        typer.echo(str(out / "stats.json"))

    @app.command("localize")
    def localize_cmd(
        maps: Path = typer.Option(..., "--maps", help="maps folder from `placecam map`."),
        query: Path = typer.Option(..., "--query", "-q", help="kapture query dataset."),
        out: Path = typer.Option(..., "--out", "-o",
                                 help="results table (.parquet/.csv), or a folder: "
                                      "OUT/<query name>.parquet."),
        mapping: Path = typer.Option(None, help="mapping dataset (default: the one of the maps)."),
        mapping_features: Path = typer.Option(None, help="default: the one of the maps."),
        query_features: Path = typer.Option(
            None, help="query features HDF5; images not in it are extracted on the fly."),
        selection: Path = typer.Option(None, help="selection.json: deploy mode, chosen camera only."),
        workers: int = typer.Option(1, help="processes (one frame per task)."),
        gpnp: bool = typer.Option(True, "--gpnp/--no-gpnp", help="multi-camera generalized PnP rows."),
        frame: str = typer.Option("rig", help="error frame: rig (vehicle pose) or camera."),
        cameras: str = typer.Option(None, help="comma-separated cameras (default: all)."),
        conf: str = typer.Option(None, help="localization options: JSON file or inline JSON."),
    ):
        """Localize a query traverse: PnP per image, generalized PnP per timestamp."""
        from .. import localize
        from ..errors import InputError

        st_path = maps / "stats.json"
        st = json.loads(st_path.read_text()) if st_path.exists() else {}
        mapping = mapping or (Path(st["mapping_dir"]) if "mapping_dir" in st else None)
        mapping_features = mapping_features or (Path(st["features_h5"]) if "features_h5" in st
                                                else None)
        if mapping is None or mapping_features is None:
            raise InputError("give --mapping and --mapping-features (the maps' stats.json does "
                             "not name them)", st_path)
        if out.suffix not in (".parquet", ".csv"):
            out = out / f"{query.name}.parquet"
        path = localize.main(maps, mapping, query, query_features, mapping_features, out,
                             conf=_conf_option(conf), selection=selection, workers=workers,
                             gpnp=gpnp, frame=frame,
                             cameras=cameras.split(",") if cameras else None)
        import pandas as pd

        df = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
        for cam, g in df.groupby("camera"):
            ok = g["success"]
            med = g.loc[ok, "t_err_m"].median() if ok.any() else float("nan")
            typer.echo(f"{cam:6s} {int(ok.sum()):5d}/{len(g):<5d} localized, median t_err "
                       f"{med:.3f} m, {g['runtime_s'].mean():.3f} s/image")
        typer.echo(str(path))
