"""``placecam import features``: local features of another tool (kapture, hloc) as placecam's
features HDF5, for the images of one kapture traverse."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputError

_KAPTURE = typer.Option(None, "--kapture", help="kapture folder with reconstruction/keypoints "
                        "and reconstruction/descriptors (default dataset: this folder).")
_HLOC = typer.Option(None, "--hloc", help="hloc features file (FILE.h5 of extract_features).")
_TRAVERSE = typer.Option(None, "--query", "--traverse", "-q", "-t",
                         help="the kapture traverse whose images the features are of "
                              "(required with --hloc).")
_OUT = typer.Option(..., "--out", "-o", help="placecam features file to write (F.h5).")
_TYPE = typer.Option(None, "--type", help="kapture: the descriptors type (default: the only "
                     "one); hloc: the name recorded as its source (default: the file's stem).")
_KP_TYPE = typer.Option(None, "--keypoints-type", help="kapture: the keypoints type (default: "
                        "the one descriptors.txt names).")
_STRIP = typer.Option("", "--strip-prefix", help="hloc: removed from the front of hloc's image "
                      "names; names without it are other folders' and left out.")
_ADD = typer.Option("", "--add-prefix", help="hloc: put in front of hloc's image names.")
_SKIP = typer.Option(False, "--skip-other-images", help="kapture: leave out the features of "
                     "images that are not the traverse's (a merged kapture) instead of failing.")
_OFFSET = typer.Option(None, "--pixel-offset", help="added to the keypoints (default: 0 for "
                       "kapture, as kapture-localization; 0.5 for hloc, its convention to "
                       "COLMAP's).")


def import_features_cmd(
    kapture: Path = _KAPTURE,
    hloc: Path = _HLOC,
    traverse: Path = _TRAVERSE,
    out: Path = _OUT,
    type_name: str = _TYPE,
    keypoints_type: str = _KP_TYPE,
    strip_prefix: str = _STRIP,
    add_prefix: str = _ADD,
    pixel_offset: float = _OFFSET,
    skip_other_images: bool = _SKIP,
) -> None:
    """Import another tool's local features: kapture's of any declared type, or hloc's."""
    import h5py

    from .. import api
    from ..features import list_images
    from ..localization.matching import auto_conf

    if (kapture is None) == (hloc is None):
        raise InputError("give one of --kapture DIR or --hloc FILE.h5", "--kapture")
    if hloc is not None:
        if traverse is None:
            raise InputError("give the kapture traverse whose images these are", "--traverse")
        if keypoints_type is not None or skip_other_images:
            raise InputError("is a kapture option (hloc: --strip-prefix chooses the images)",
                             "--keypoints-type" if keypoints_type else "--skip-other-images")
    else:
        if strip_prefix or add_prefix:
            raise InputError("is an hloc option (kapture names are the dataset's)",
                             "--strip-prefix" if strip_prefix else "--add-prefix")
    path = api.import_features(
        source=hloc if hloc is not None else kapture, kind="hloc" if hloc is not None else
        "kapture", out=out, traverse=traverse, type_name=type_name, keypoints_type=keypoints_type,
        strip_prefix=strip_prefix, add_prefix=add_prefix, pixel_offset=pixel_offset,
        skip_other_images=skip_other_images).path
    with h5py.File(path, "r") as f:
        listed = list_images(f)
        a = dict(f.attrs)
    failed = sum(e is not None for e in listed.values())
    typer.echo(f"wrote {path}: {len(listed)} images ({failed} without features), "
               f"{a['extractor']} descriptors {a['descriptor_dtype']} x {a['descriptor_dim']} "
               f"({a['descriptor_family']}: the auto matcher uses "
               f"{auto_conf['sift_like' if a['descriptor_family'] == 'sift-like' else 'learned']})")


def register(import_app: typer.Typer) -> None:
    """Add ``features`` to the ``placecam import`` group."""
    import_app.command("features")(import_features_cmd)
