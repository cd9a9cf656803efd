"""Localizability of the synthetic world, measured with the project's own localization stages.

Used to check and calibrate the world's difficulty. Nothing here localizes by itself: a
stretch of the route is cut out of the generated ``mapping`` and query traverses (kapture
copies whose images link to the originals), then the experiment's stages run on it:
:func:`placecam.features.main` (SIFT into HDF5) on both, :func:`placecam.mapping.main` (one
model per camera from the mapping traverse's own poses and rigs.txt) and
:func:`placecam.localize.main` (GNSS prior, retrieval by position, PnP + LO-RANSAC, errors of
the vehicle pose through rigs.txt; single cameras only, no GPnP). The figures (recall at
0.25 m / 2 deg, median translation error, median inliers) come from its results table.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .data.kapture_io import read_traverse, write_traverse
from .errors import InputError
from .synth.rig import CAMERA_NAMES
from .synth.writer import planned_route_s

RECALL_THRESHOLD = (0.25, 2.0)  # metres, degrees
_STAGES = ("features", "mapping", "localize")


def _stage_conf(conf: dict | None) -> dict:
    """``{"features": ..., "mapping": ..., "localize": ...}`` overrides (None: the defaults)."""
    conf = dict(conf or {})
    unknown = sorted(set(conf) - set(_STAGES))
    if unknown:
        raise InputError(f"unknown stages {unknown} in conf; known: {list(_STAGES)}", "conf")
    return {k: (conf.get(k) or None) for k in _STAGES}


def crop_traverse(traverse, keep: list[int], cameras, dest: Path) -> Path:
    """Write the frames ``keep`` (indices) of ``traverse``, images of ``cameras`` only, as a
    kapture dataset at ``dest``; the images are symlinked (copied where links fail)."""
    from dataclasses import replace

    cams = set(cameras)
    frames = []
    for k in keep:
        fr = traverse.frames[k]
        images = {c: n for c, n in fr.images.items() if c in cams}
        if images:
            frames.append(replace(fr, images=images))
    if not frames:
        raise InputError("no frame of the stretch has an image of the cameras", traverse.root)
    out = replace(traverse, root=dest, frames=frames)
    write_traverse(out, dest)
    for fr in frames:
        for c in fr.images:
            src = Path(traverse.image_path(fr, c)).resolve()
            if not src.exists():
                raise InputError(f"frame {fr.timestamp}: image {c} was not rendered", src)
            dst = out.image_path(fr, c)
            dst.parent.mkdir(parents=True, exist_ok=True)
            if dst.exists() or dst.is_symlink():
                continue
            try:
                os.symlink(src, dst)
            except OSError:
                shutil.copy2(src, dst)
    return dest


def _bounds(s_range) -> tuple[float, float]:
    """(lo, hi) route metres of ``s_range``; None: the whole route."""
    return (-np.inf, np.inf) if s_range is None else (float(s_range[0]), float(s_range[1]))


def stretch_frames(mapping_s, query_s, s_range, query_step: int = 1, margin_m: float = 30.0):
    """(mapping frame indices, query frame indices) of a stretch: the mapping frames within
    ``margin_m`` of ``s_range`` (centreline metres; None: the whole route) and every
    ``query_step``-th query frame inside it; what :func:`run_stages` crops and localizes."""
    lo, hi = _bounds(s_range)
    m_idx = [k for k in range(len(mapping_s)) if lo - margin_m <= mapping_s[k] <= hi + margin_m]
    q_idx = [k for k in range(len(query_s)) if lo <= query_s[k] <= hi][:: max(1, int(query_step))]
    return m_idx, q_idx


def run_stages(
    out_dir: str | Path,
    work_dir: str | Path,
    s_range=None,
    query: str = "query",
    query_step: int = 1,
    cameras=CAMERA_NAMES,
    workers: int = 2,
    margin_m: float = 30.0,
    conf: dict | None = None,
):
    """Features, maps and localization of the ``query`` frames whose route position lies in
    ``s_range`` (centreline metres; None: the whole route), every ``query_step``-th, against a
    map of the mapping frames within ``margin_m`` of the stretch. Intermediate files go to a
    folder under ``work_dir`` named after the arguments (a rerun resumes).

    Returns the results table (:mod:`placecam.data.results` schema) with the query frame's index
    (``frame_index``) and route position (``s``) added, and the stages' map statistics.
    """
    from . import features, localize, mapping

    out_dir, work_dir = Path(out_dir), Path(work_dir)
    cams = sorted(cameras)
    stage_conf = _stage_conf(conf)
    scene = json.loads((out_dir / "scene.json").read_text())
    mtrav = read_traverse(out_dir / "mapping")
    qtrav = read_traverse(out_dir / query)
    ms = planned_route_s(out_dir, scene, "mapping", len(mtrav.frames))
    qs = planned_route_s(out_dir, scene, query, len(qtrav.frames))
    m_idx, q_idx = stretch_frames(ms, qs, s_range, query_step, margin_m)
    if not m_idx or not q_idx:
        lo, hi = _bounds(s_range)
        raise InputError(f"no mapping or {query} frame in s = {lo}..{hi} m", out_dir)

    key = json.dumps(
        [str(out_dir.resolve()), query, m_idx, q_idx, cams, stage_conf], sort_keys=True, default=str
    )
    run = work_dir / f"{query}_{hashlib.sha1(key.encode()).hexdigest()[:12]}"
    m_dir, q_dir = run / "data" / "mapping", run / "data" / query
    crop_traverse(mtrav, m_idx, cams, m_dir)
    crop_traverse(qtrav, q_idx, cams, q_dir)
    m_h5, q_h5 = run / "features" / "mapping.h5", run / "features" / f"{query}.h5"
    for d, h5 in ((m_dir, m_h5), (q_dir, q_h5)):
        features.extract_traverse(
            d, h5, conf=stage_conf["features"], workers=workers, cameras=cams, progress=False
        )
    stats = mapping.build_maps(m_dir, m_h5, run / "maps", conf=stage_conf["mapping"], cameras=cams)
    df = localize.localize_traverse(
        maps_dir=run / "maps", mapping_dir=m_dir, query_dir=q_dir, query_features=q_h5,
        mapping_features=m_h5, out=run / "results" / f"{query}.parquet",
        conf=stage_conf["localize"], workers=workers, gpnp=False, error_frame="rig",
        cameras=cams, progress=False, write_kapture=False,
    )
    index_of = {qtrav.frames[k].timestamp: k for k in q_idx}
    df["frame_index"] = df["timestamp"].map(index_of).astype(int)
    df["s"] = qs[df["frame_index"].to_numpy()]
    return df, stats


def evaluate_stretch(
    out_dir: str | Path,
    cameras=CAMERA_NAMES,
    s_range=None,
    query: str = "query",
    query_step: int = 1,
    workers: int = 2,
    margin_m: float = 30.0,
    work_dir: str | Path | None = None,
    conf: dict | None = None,
) -> list[dict]:
    """Localize ``query`` frames whose route position lies in ``s_range`` (centreline metres)
    with the project's stages (:func:`run_stages`; ``conf``: per-stage overrides, keys
    ``features``, ``mapping``, ``localize``; ``work_dir``: None = a temporary folder).

    Returns one dict per (frame, camera): s, frame (index in the query traverse), timestamp,
    camera, success, t_err_m, r_err_deg (rig frame; inf on failure), num_matches (2D-3D
    correspondences), num_inliers, num_map_points (of the camera's map), error.
    """
    with tempfile.TemporaryDirectory(prefix="placecam_check_") as tmp:
        df, stats = run_stages(
            out_dir,
            work_dir if work_dir is not None else tmp,
            s_range,
            query,
            query_step,
            cameras,
            workers,
            margin_m,
            conf,
        )
    maps = stats["maps"]
    rows = []
    for r in df.sort_values(["camera", "timestamp"]).itertuples(index=False):
        err = getattr(r, "error", None)
        rows.append(
            {
                "s": float(r.s),
                "frame": int(r.frame_index),
                "timestamp": int(r.timestamp),
                "camera": r.camera,
                "success": bool(r.success),
                "t_err_m": float(r.t_err_m),
                "r_err_deg": float(r.r_err_deg),
                "num_matches": int(r.num_matches_3d),
                "num_inliers": int(r.num_inliers),
                "num_map_points": int(maps[r.camera]["num_points3D"]),
                "error": err if isinstance(err, str) else None,
            }
        )
    return rows


def figures(df, by=("env", "camera"), threshold=RECALL_THRESHOLD):
    """Per group: frames, recall in % at ``threshold`` (t m, r deg), median t_err_m (over all
    frames, failures infinite), median inliers. ``df``: rows of :func:`evaluate_stretch`."""
    import pandas as pd

    from .evaluate import recall_flags

    d = pd.DataFrame(df).copy()
    d["recalled"] = recall_flags(d.t_err_m, d.r_err_deg, [threshold])[:, 0]
    g = d.groupby(list(by))
    return pd.DataFrame(
        {
            "frames": g.size(),
            "recall_pct": g.recalled.mean() * 100,
            "median_t_err_m": g.t_err_m.median(),
            "median_inliers": g.num_inliers.median(),
        }
    )


def calibrate(
    out_dir: str | Path,
    query: str = "query",
    query_step: int = 1,
    workers: int = 2,
    work_dir: str | Path | None = None,
    conf: dict | None = None,
    cameras=CAMERA_NAMES,
) -> tuple:
    """Single-camera recall at (0.25 m, 2 deg) per environment and camera on a generated set.

    One run of the stages over the whole route (the map of the whole mapping traverse, every
    ``query_step``-th query frame), as the experiment runs them; each frame gets the
    environment of the log its route position falls in. Returns (per-row DataFrame with
    ``env`` and ``recalled``, summary DataFrame env x camera of recall in %);
    :func:`figures` of the rows adds median errors and inliers. Uses only localization errors
    of each camera on its own; no camera selection is involved.
    """
    import pandas as pd

    from .evaluate import recall_flags

    scene = json.loads((Path(out_dir) / "scene.json").read_text())
    df = pd.DataFrame(
        evaluate_stretch(
            out_dir, cameras, None, query, query_step, workers, work_dir=work_dir, conf=conf
        )
    )
    df["env"] = None
    for i, lg in enumerate(scene["logs"]):
        last = i == len(scene["logs"]) - 1  # a log is [s_start, s_end); the last one is closed
        inside = (df.s >= lg["s_start_m"]) & (
            (df.s <= lg["s_end_m"]) if last else (df.s < lg["s_end_m"])
        )
        df.loc[inside, "env"] = lg["env"]
    df = df[df.env.notna()].reset_index(drop=True)
    df["recalled"] = recall_flags(df.t_err_m, df.r_err_deg, [RECALL_THRESHOLD])[:, 0]
    summary = df.pivot_table(index="env", columns="camera", values="recalled", aggfunc="mean") * 100
    return df, summary
