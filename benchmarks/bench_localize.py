"""Benchmark of features, mapping and localization (one process unless said otherwise).

Measures on a kapture dataset with ``mapping/`` and ``query/`` (default: the synthetic ``tiny``
scenario, generated into ``--work`` when missing; without a working renderer, the test
fixtures' textured street at 640x480):

- SIFT extraction per image; one query image localized end to end (read, extract, retrieve,
  match, PnP) with ``--workers 1`` and the speed-up of ``--workers 2``;
- pycolmap vs PoseLib PnP (and generalized PnP) on the same 2D-3D correspondences: time,
  success and errors;
- deploy mode (one camera per frame, chosen by a selection) vs all four cameras: frames/s;
- mapping one camera of ``--map-images`` images (features, then matching + triangulation).

Prints the figures and writes them with the command line to ``benchmarks/results/localize.md``.

    python benchmarks/bench_localize.py                       # full (about 10 minutes)
    python benchmarks/bench_localize.py --quick               # fewer frames, 200-image map
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _dataset(work: Path, scenario: str) -> Path:
    data = work / f"synth_{scenario}"
    if (data / "mapping").exists() and (data / "query").exists():
        return data
    try:
        from placecam.synth.writer import generate

        generate(data, scenario=scenario, traverses=["mapping", "query"], progress=False)
        return data
    except Exception as exc:  # no renderer here: the fixtures' street
        print(f"synthetic world unavailable ({exc}); using the test fixtures' street")
        sys.path.insert(0, str(ROOT / "tests"))
        from kapture_fixtures import default_cameras, make_dataset

        data = work / "fixture_street"
        if not (data / "query").exists():
            make_dataset(data, n_map=60, n_query=40, cameras=default_cameras(640, 480))
        return data


def _mean_sift(images: list[Path]) -> float:
    from placecam import features

    features.extract_image(images[0])  # extractor creation
    t0 = time.perf_counter()
    for p in images:
        features.extract_image(p)
    return (time.perf_counter() - t0) / len(images)


def _corr_sets(maps, query, map_h5, query_h5, cams, n_frames):
    """Per frame and camera: 2D-3D correspondences (as localization builds them)."""
    import h5py

    from placecam import features, localize
    from placecam.data.kapture_io import read_traverse
    from placecam.localization.frame import correspondences
    from placecam.localization.maps import load_maps
    from placecam.utils.conf import merge_conf

    st = json.loads((maps / "stats.json").read_text())
    tr = read_traverse(st["mapping_dir"])
    name_cam = {n: c for f in tr.frames for c, n in f.images.items()}
    cmaps = load_maps(maps, cams, name_cam.get, map_h5)
    q = read_traverse(query)
    conf = merge_conf(localize.default_conf, None)
    out = []
    with h5py.File(query_h5, "r") as f:
        for fr in q.frames[:n_frames]:
            if fr.gnss is None:
                continue
            per = {}
            for c in cams:
                if c not in fr.images:
                    continue
                try:
                    ft = features.read_features(f, fr.images[c])
                except Exception:
                    continue
                p2, p3, _ = correspondences(ft, cmaps[c], fr.gnss, conf)
                per[c] = (p2, p3)
            out.append((fr, per))
    return q, out


def bench_pnp(q, sets, cams):
    from placecam.localization import pnp
    from placecam.utils.geometry import pose_errors

    rows = []
    for est_name in ["pycolmap", "poselib"]:
        times, terr, succ = [], [], []
        gtimes, gterr, gsucc = [], [], []
        for fr, per in sets:
            for c, (p2, p3) in per.items():
                t0 = time.perf_counter()
                e = pnp.estimate_pose(p2, p3, q.cameras[c], {"estimator": est_name})
                times.append(time.perf_counter() - t0)
                succ.append(e.success)
                gt = fr.cam_from_world.get(c)
                if e.success and gt is not None:
                    terr.append(pose_errors(e.pose.qvec, e.pose.tvec, gt.qvec, gt.tvec)[0][0])
            cs = [c for c in cams if c in per and c in q.cam_from_rig]
            if len(cs) >= 2:
                t0 = time.perf_counter()
                e = pnp.estimate_generalized_pose(
                    [per[c][0] for c in cs], [per[c][1] for c in cs],
                    [q.cam_from_rig[c] for c in cs], [q.cameras[c] for c in cs],
                    {"estimator": est_name})
                gtimes.append(time.perf_counter() - t0)
                gsucc.append(e.success)
                if e.success and fr.rig_from_world is not None:
                    g = fr.rig_from_world
                    gterr.append(pose_errors(e.pose.qvec, e.pose.tvec, g.qvec, g.tvec)[0][0])
        rows.append({
            "estimator": est_name, "pnp_ms": 1e3 * np.mean(times), "pnp_success": np.mean(succ),
            "pnp_median_t_err_m": np.median(terr) if terr else np.nan,
            "pnp_recall_0.25m": np.mean(np.array(terr) <= 0.25) * np.mean(succ) if terr else 0,
            "gpnp_ms": 1e3 * np.mean(gtimes) if gtimes else np.nan,
            "gpnp_success": np.mean(gsucc) if gsucc else np.nan,
            "gpnp_median_t_err_m": np.median(gterr) if gterr else np.nan,
        })
    return pd.DataFrame(rows)


def _selection_for(query_dir: Path, cams: list[str], path: Path) -> Path:
    """Places every 10 m along the query's GNSS track, cycling through the cameras."""
    from placecam.data.kapture_io import read_traverse

    q = read_traverse(query_dir)
    g = q.gnss_positions()
    g = g[np.isfinite(g).all(1)]
    places, last = [], None
    for x in g:
        if last is None or np.linalg.norm(x[:2] - last[:2]) >= 10.0:
            places.append({"place_id": len(places), "s_start_m": 10.0 * len(places),
                           "s_end_m": 10.0 * len(places) + 40.0, "centre_xyz": x.tolist(),
                           "chosen_camera": cams[len(places) % len(cams)]})
            last = x
    path.write_text(json.dumps({"cameras": cams, "places": places}))
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="folder with mapping/ and query/ (kapture)")
    ap.add_argument("--scenario", default="tiny", help="synthetic scenario when --data is not given")
    ap.add_argument("--work", type=Path, help="cache folder (default: a temporary folder)")
    ap.add_argument("--frames", type=int, default=60, help="query frames timed")
    ap.add_argument("--map-images", type=int, default=1000, help="images of the mapping benchmark")
    ap.add_argument("--quick", action="store_true", help="20 frames, a 200-image map")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "localize.md")
    args = ap.parse_args()
    if args.quick:
        args.frames, args.map_images = 20, 200
    cmdline = "python " + " ".join(shlex.quote(a) for a in
                                   [os.path.relpath(__file__, ROOT), *sys.argv[1:]])

    import pycolmap

    from placecam import features, localize, mapping
    from placecam.data.kapture_io import read_traverse
    from placecam.features import quiet_colmap

    quiet_colmap()
    work = args.work or Path(tempfile.mkdtemp(prefix="placecam_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    data = args.data or _dataset(work, args.scenario)
    mdir, qdir = data / "mapping", data / "query"
    exp = work / f"exp_{data.name}"
    fig: dict[str, object] = {}

    # maps (features in parallel: not what is measured here)
    map_h5 = features.extract_traverse(mdir, exp / "features" / "mapping.h5", workers=2, progress=False)
    query_h5 = features.extract_traverse(qdir, exp / "features" / "query.h5", workers=2, progress=False)
    st = mapping.build_maps(mdir, map_h5, exp / "maps")
    q = read_traverse(qdir)
    cams = q.camera_names
    w, h = q.cameras[cams[0]].width, q.cameras[cams[0]].height
    frames = [f.timestamp for f in q.frames if f.gnss is not None][: args.frames]
    fig["dataset"] = f"{data.name}: {len(read_traverse(mdir).frames)} mapping / {len(q.frames)} query frames, {w}x{h}, cameras {cams}"

    # SIFT per image
    imgs = [q.image_path(f, c) for f in q.frames[: max(5, args.frames // 4)] for c in cams
            if c in f.images]
    fig["sift_s_per_image"] = _mean_sift(imgs)

    # end to end, one worker, all cameras, no gpnp, features extracted on the fly
    cpu = {}

    def run(tag, ts=None, **kw):
        import resource

        out = exp / "results" / f"{tag}.parquet"
        for p in out.parent.glob(f"{tag}*"):
            if p.is_file():
                p.unlink()
        r0 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        t0 = time.perf_counter()
        localize.localize_traverse(maps_dir=exp / "maps", mapping_dir=mdir, query_dir=qdir,
                                   mapping_features=map_h5, out=out, progress=False,
                                   timestamps=ts or frames, write_kapture=False, **kw)
        wall = time.perf_counter() - t0
        r1 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        cpu[tag] = sum((b.ru_utime + b.ru_stime) - (a.ru_utime + a.ru_stime)
                       for a, b in zip(r0, r1, strict=True)) / wall
        return wall, pd.read_parquet(out)

    wall_all, df_all = run("all_w1", gpnp=False)
    n_img = len(df_all)
    fig["e2e_s_per_image_runtime_col"] = float(df_all["runtime_s"].mean())
    fig["e2e_s_per_image_wall"] = wall_all / n_img
    # workers 1 vs 2, interleaved and best of two (other jobs on the machine skew one run)
    walls = {1: [wall_all], 2: []}
    busy = {1: [cpu["all_w1"]], 2: []}
    for w in (2, 1, 2):
        walls[w].append(run(f"all_w{w}", gpnp=False, workers=w)[0])
        busy[w].append(cpu[f"all_w{w}"])
    wall_all = min(walls[1])
    cpu["all_w1"], cpu["all_w2"] = max(busy[1]), max(busy[2])
    fig["workers2_speedup"] = min(walls[1]) / min(walls[2])
    fig["workers1_cores_used"] = cpu["all_w1"]
    fig["workers2_cores_used"] = cpu["all_w2"]
    fig["accuracy"] = {
        c: {"success": float(g["success"].mean()), "median_t_err_m": float(g["t_err_m"].median()),
            "recall_0.25m_2deg": float(((g["t_err_m"] <= 0.25) & (g["r_err_deg"] <= 2)).mean())}
        for c, g in df_all.groupby("camera")}

    # deploy mode vs all cameras (same frames, one worker)
    sel = _selection_for(qdir, cams, exp / "selection.json")
    wall_dep, df_dep = run("deploy", selection=sel)
    fps_all = len(frames) / wall_all
    fps_dep = len(frames) / wall_dep
    fig["fps_all_cameras"] = fps_all
    fig["fps_deploy"] = fps_dep
    fig["deploy_speedup_wall"] = fps_dep / fps_all
    # start-up (reading the traverse, loading maps) measured on one frame, subtracted
    one = frames[:1]
    w1_all, _ = run("all_1", ts=one, gpnp=False)
    w1_dep, _ = run("deploy_1", ts=one, selection=sel)
    fig["deploy_speedup_wall_minus_startup"] = ((wall_all - w1_all) / (wall_dep - w1_dep))
    fig["s_per_frame_all"] = (wall_all - w1_all) / (len(frames) - 1)
    fig["s_per_frame_deploy"] = (wall_dep - w1_dep) / (len(frames) - 1)
    per_frame_all = df_all.groupby("timestamp")["runtime_s"].sum().mean()
    per_frame_dep = df_dep.groupby("timestamp")["runtime_s"].sum().mean()
    fig["deploy_speedup_per_frame_work"] = per_frame_all / per_frame_dep

    # pycolmap vs PoseLib on the same correspondences
    q2, sets = _corr_sets(exp / "maps", qdir, map_h5, query_h5, cams, args.frames)
    pnp_table = bench_pnp(q2, sets, cams)

    # mapping one camera of N images
    sys.path.insert(0, str(ROOT / "tests"))
    from kapture_fixtures import default_cameras, make_traverse, make_world

    mroot = work / f"map_{args.map_images}"
    cam1 = {"SL": default_cameras(640, 480)["SL"]}
    if not (mroot / "sensors" / "trajectories.txt").exists():
        world = make_world(length_m=float(args.map_images), seed=11)
        make_traverse(mroot, world, np.arange(args.map_images) * 1.0, cameras=cam1,
                      gnss_sigma=None)
    import shutil

    mh5 = work / f"map_{args.map_images}.h5"
    mh5.unlink(missing_ok=True)  # time the work, not the cache (the images are kept)
    shutil.rmtree(work / f"maps_{args.map_images}", ignore_errors=True)
    t0 = time.perf_counter()
    mh5 = features.extract_traverse(mroot, mh5, workers=1, progress=False)
    fig["map_features_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mst = mapping.build_maps(mroot, mh5, work / f"maps_{args.map_images}")
    fig["map_triangulation_s"] = time.perf_counter() - t0
    fig["map_stats"] = mst["maps"]["SL"]

    # report
    lines = [
        "## Localization benchmark", "",
        f"Command: `{cmdline}`", "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, pycolmap {pycolmap.__version__}; load average "
        f"at the end {os.getloadavg()[0]:.2f} (other jobs share the cores: timings are upper "
        "bounds).", "",
        f"Data: {fig['dataset']}; {len(frames)} query frames timed.", "",
        "| figure | value |", "|---|---|",
        f"| SIFT per image | {fig['sift_s_per_image']:.3f} s |",
        f"| one image end to end (read, extract, retrieve, match, PnP), runtime_s mean | "
        f"{fig['e2e_s_per_image_runtime_col']:.3f} s |",
        f"| same, wall time / images (includes start-up) | {fig['e2e_s_per_image_wall']:.3f} s |",
        f"| --workers 2 vs 1 speed-up (wall, best of two each) | {fig['workers2_speedup']:.2f}x |",
        f"| CPU cores busy (CPU time / wall), --workers 1 / 2 | {fig['workers1_cores_used']:.2f}"
        f" / {fig['workers2_cores_used']:.2f} |",
        f"| all {len(cams)} cameras: frames/s | {fps_all:.2f} |",
        f"| deploy mode (one camera per frame): frames/s | {fps_dep:.2f} |",
        f"| deploy speed-up, wall | {fig['deploy_speedup_wall']:.2f}x |",
        f"| wall per frame after start-up: all cameras / deploy | {fig['s_per_frame_all']:.3f} s"
        f" / {fig['s_per_frame_deploy']:.3f} s |",
        f"| deploy speed-up, wall after start-up | "
        f"{fig['deploy_speedup_wall_minus_startup']:.2f}x |",
        f"| deploy speed-up, per-frame work (sum of runtime_s) | "
        f"{fig['deploy_speedup_per_frame_work']:.2f}x |",
        f"| mapping {args.map_images} images of one camera: features (1 process) | "
        f"{fig['map_features_s']:.1f} s |",
        f"| mapping {args.map_images} images of one camera: pairs + matching + triangulation | "
        f"{fig['map_triangulation_s']:.1f} s |",
        f"| that map | {fig['map_stats']['num_points3D']} points, track "
        f"{fig['map_stats']['mean_track_length']:.2f}, reprojection "
        f"{fig['map_stats']['mean_reprojection_error_px']:.3f} px |",
        "", "PnP estimators on the same 2D-3D correspondences:", "",
        pnp_table.to_markdown(index=False, floatfmt=".4f"), "",
        "Accuracy of the all-camera run (rig frame):", "",
        pd.DataFrame(fig["accuracy"]).T.to_markdown(floatfmt=".4f"), "",
        "Maps of the dataset:", "",
        pd.DataFrame(st["maps"]).T[["num_images", "num_points3D", "mean_track_length",
                                    "mean_reprojection_error_px", "runtime_s"]]
        .to_markdown(floatfmt=".3f"), "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
