"""Peak resident memory of a localization worker against maps of 1, 2, 5 and 10 km.

Rendering 10 km of the synthetic world takes too long here, so the long maps are tiled from a
real one: ``--source`` is an experiment folder (``maps/`` with per-camera ``index.h5``,
``features/mapping.h5``, ``features/query.h5``, ``data/query``; e.g. a ``placecam run`` of the
demo). Per camera, ``index.h5`` (the layout of :func:`placecam.localization.maps.write_index`)
is written with the stretch's images and 3D points repeated ``n`` times, copy j shifted by
``j * L`` along x (``L``: the stretch's extent in x over all cameras + 1 m), image names
``t{j:03d}/<name>``, 3D point rows offset by ``j * P``; ``features/mapping.h5`` is copied
once per length and every repeated name is an HDF5 hard link to the original image's group.

Each case (length x loader) runs in a fresh subprocess that loads the maps, then localizes
the same query frames (the first ``--frames`` of the query, every camera: match to the
``top_k`` map images nearest the ground-truth position, then PnP) and reports its peak RSS
(``resource.getrusage``). ``old``: the loader of earlier releases (every image's keypoint ->
3D point rows and all 3D points in memory); ``new``: :func:`load_maps` (names and centres;
each image's points on demand, an LRU of ``cache_size`` images). The digest of every image's
correspondences must be the same for both loaders at every length.

    python benchmarks/bench_map_memory.py --source demo_out --work /tmp/map_memory
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import resource
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
LENGTHS_KM = (1, 2, 5, 10)


def _read(path: Path) -> dict:
    import h5py

    with h5py.File(path, "r") as f:
        d = {k: f[k][()] for k in f}
        d["version"] = f.attrs["version"]
    return d


def _tile_index(d: dict, n: int, shift_m: float) -> dict:
    """``d`` (an index.h5) repeated ``n`` times, copy j moved by ``j * shift_m`` along x."""
    P, N = len(d["points3D"]), len(d["names"])
    nid = int(d["point3D_ids"].max()) + 1 if P else 1
    R = _rotations(d["qvecs"])
    out = {k: [] for k in ("names", "camera_ids", "centers", "axes", "qvecs", "tvecs",
                           "p3d_rows", "points3D", "point3D_ids")}
    lengths = np.diff(d["offsets"])
    for j in range(n):
        s = np.array([j * shift_m, 0.0, 0.0])
        pre = "" if j == 0 else f"t{j:03d}/"
        out["names"] += [pre + (x.decode() if isinstance(x, bytes) else str(x))
                         for x in d["names"]]
        out["camera_ids"].append(d["camera_ids"])
        out["centers"].append(d["centers"] + s)
        out["axes"].append(d["axes"])
        out["qvecs"].append(d["qvecs"])
        out["tvecs"].append(d["tvecs"] - R @ s)  # t = -R c
        rows = d["p3d_rows"]
        out["p3d_rows"].append(np.where(rows >= 0, rows + j * P, -1))
        out["points3D"].append(d["points3D"] + s)
        out["point3D_ids"].append(d["point3D_ids"] + j * nid)
    t = {k: (v if k == "names" else np.concatenate(v)) for k, v in out.items()}
    t["offsets"] = np.concatenate([[0], np.cumsum(np.tile(lengths, n))]).astype(np.int64)
    assert len(t["names"]) == n * N
    return t


def _rotations(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
                    1).reshape(-1, 3, 3)


def _write_index(t: dict, version, path: Path) -> None:
    import h5py

    with h5py.File(path, "w") as f:
        f.attrs["version"] = version
        f.create_dataset("names", data=np.array(t["names"], dtype=h5py.string_dtype()))
        for k in ("camera_ids", "centers", "axes", "qvecs", "tvecs", "offsets", "p3d_rows",
                  "points3D", "point3D_ids"):
            f.create_dataset(k, data=t[k])


def _link_features(src: Path, dst: Path, names: list[str], n: int) -> None:
    import h5py

    shutil.copyfile(src, dst)
    with h5py.File(dst, "a") as f:
        for j in range(1, n):
            for name in names:
                cam, img = name.split("/", 1)
                f.require_group(f"t{j:03d}/{cam}")[img] = f[name]  # a hard link


def build_maps(source: Path, work: Path, km: int) -> tuple[Path, Path, int]:
    """(maps folder, features file, copies) of a ``km`` kilometre map tiled from ``source``."""
    maps_src = source / "maps"
    cams = sorted(p.name for p in maps_src.iterdir() if (p / "index.h5").exists())
    idx = {c: _read(maps_src / c / "index.h5") for c in cams}
    xs = np.concatenate([d["centers"][:, 0] for d in idx.values()])
    shift = float(xs.max() - xs.min()) + 1.0
    n = math.ceil(km * 1000.0 / shift)
    out = work / f"{km}km"
    feats = out / "mapping.h5"
    if (out / "done").exists():
        return out / "maps", feats, n
    (out / "maps").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(maps_src / "stats.json", out / "maps" / "stats.json")
    names = []
    for c, d in idx.items():
        (out / "maps" / c).mkdir(exist_ok=True)
        _write_index(_tile_index(d, n, shift), d["version"], out / "maps" / c / "index.h5")
        names += [x.decode() if isinstance(x, bytes) else str(x) for x in d["names"]]
    _link_features(source / "features" / "mapping.h5", feats, names, n)
    (out / "done").write_text(json.dumps({"copies": n, "shift_m": shift}))
    return out / "maps", feats, n


class _WholeMaps:
    """The loader of earlier releases: every image's keypoint rows and all 3D points held,
    served through the same accessor as :class:`CameraMap` (no reads after loading)."""

    @staticmethod
    def load(maps_dir: Path, cams: list[str], features_h5: Path, cache_size: int) -> dict:
        import h5py

        from placecam.localization.maps import CameraMap, ImagePoints

        out = {}
        for c in cams:
            with h5py.File(maps_dir / c / "index.h5", "r") as f:
                d = {k: f[k][()] for k in ("names", "centers", "offsets", "p3d_rows",
                                           "points3D")}
            names = [x.decode() for x in d["names"]]
            off, rows, xyz = d["offsets"], d["p3d_rows"], d["points3D"]
            m = CameraMap(maps_dir / c, c, names, d["centers"], np.arange(len(names)), off,
                          features_h5, cache_size)
            p3d_idx = [rows[off[i]:off[i + 1]] for i in range(len(names))]

            def points(k, p3d_idx=p3d_idx, xyz=xyz):
                r = p3d_idx[k]
                ids = np.unique(r[r >= 0])
                return ImagePoints(r, ids, xyz[ids])

            m.image_points = points
            out[c] = m
        return out


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def worker(maps_dir: Path, features_h5: Path, source: Path, loader: str, frames: int) -> dict:
    """Load the maps with ``loader``, localize the first ``frames`` query frames; figures."""
    import time

    import h5py

    from placecam import features as features_mod
    from placecam import localize
    from placecam.data.kapture_io import read_traverse
    from placecam.localization import pnp
    from placecam.localization.frame import correspondences
    from placecam.localization.maps import NameCamera, load_maps

    conf = dict(localize.default_conf)
    query = read_traverse(source / "data" / "query")
    cams = sorted(query.cameras)
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    if loader == "old":
        maps = _WholeMaps.load(maps_dir, cams, features_h5, conf["cache_size"])
    else:
        maps = load_maps(maps_dir, cams, NameCamera({}).get, features_h5, conf["cache_size"])
    t_load = time.perf_counter() - t0
    rss_load = _rss_mb()
    digest, n_corr, ok, t1 = hashlib.sha256(), 0, 0, time.perf_counter()
    with h5py.File(source / "features" / "query.h5", "r") as qf:
        for fr in query.frames[:frames]:
            for cam, name in sorted(fr.images.items()):
                gt = fr.cam_from_world.get(cam) if fr.cam_from_world else None
                if gt is None:
                    gt = query.cam_from_rig[cam] * fr.rig_from_world
                feats = features_mod.read_features(qf, name)
                p2, p3, kp = correspondences(feats, maps[cam], gt.center, conf)
                for a in (p2, p3, kp):
                    digest.update(np.ascontiguousarray(a).tobytes())
                n_corr += len(p2)
                ok += pnp.estimate_pose(p2, p3, query.cameras[cam], conf["pnp"]).success
    held = max(getattr(m, "held_images", lambda: 0)() for m in maps.values())
    return {"loader": loader, "images": sum(len(m.names) for m in maps.values()),
            "rss_imports_mb": rss0, "rss_loaded_mb": rss_load,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "load_s": t_load, "localize_s": time.perf_counter() - t1, "correspondences": n_corr,
            "localized": ok, "queries": frames * len(cams), "held_images": held,
            "digest": digest.hexdigest()[:16]}


def _case(maps_dir, feats, source, loader, frames) -> dict:
    cmd = [sys.executable, __file__, "--worker", loader, "--maps", str(maps_dir),
           "--features", str(feats), "--source", str(source), "--frames", str(frames)]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"worker failed: {r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _table(rows: list[dict]) -> str:
    head = ("| map | copies | map images | loader | RSS after imports MB | RSS after load MB | "
            "peak RSS MB | load s | localize s | correspondences | localized | digest |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        lines.append(f"| {r['km']} km | {r['copies']} | {r['images']} | {r['loader']} | "
                     f"{r['rss_imports_mb']:.0f} | {r['rss_loaded_mb']:.0f} | "
                     f"{r['peak_rss_mb']:.0f} | {r['load_s']:.2f} | {r['localize_s']:.2f} | "
                     f"{r['correspondences']} | {r['localized']}/{r['queries']} | "
                     f"`{r['digest']}` |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", type=Path, default=Path("demo_out"))
    ap.add_argument("--work", type=Path, default=Path("/tmp/map_memory"))
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--km", type=int, nargs="*", default=list(LENGTHS_KM))
    ap.add_argument("--out", type=Path, default=HERE / "results" / "map_memory.md")
    ap.add_argument("--worker", choices=("old", "new"))
    ap.add_argument("--maps", type=Path)
    ap.add_argument("--features", type=Path)
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(a.maps, a.features, a.source, a.worker, a.frames)))
        return
    rows = []
    for km in a.km:
        maps_dir, feats, n = build_maps(a.source, a.work, km)
        for loader in ("old", "new"):
            r = {"km": km, "copies": n, **_case(maps_dir, feats, a.source, loader, a.frames)}
            print(json.dumps(r), flush=True)
            rows.append(r)
    new = [r["peak_rss_mb"] for r in rows if r["loader"] == "new"]
    old = [r["peak_rss_mb"] for r in rows if r["loader"] == "old"]
    same = all(len({r["digest"] for r in rows if r["km"] == km}) == 1 for km in a.km)
    summary = (f"new loader: peak RSS {min(new):.0f}-{max(new):.0f} MB "
               f"(max/min = {max(new) / min(new):.3f}); old loader: {old[0]:.0f} MB at "
               f"{a.km[0]} km -> {old[-1]:.0f} MB at {a.km[-1]} km; correspondences identical "
               f"old vs new at every length: {same}")
    print(summary)
    cmd = "python benchmarks/bench_map_memory.py " + " ".join(shlex.quote(x) for x in
                                                               (argv or sys.argv[1:]))
    above = {r["loader"]: [] for r in rows}
    for r in rows:
        above[r["loader"]].append(f"{r['peak_rss_mb'] - r['rss_imports_mb']:.0f}")
    a.out.write_text(f"# Map memory: a localization worker's peak RSS vs map length\n\n"
                     f"Command: `{cmd}`\n\n{HOW.format(source=a.source, frames=a.frames)}\n"
                     f"{_table(rows)}\n\n{summary}\n\nPeak RSS above the imports "
                     f"(MB, {', '.join(f'{k} km' for k in a.km)}): old "
                     f"{', '.join(above['old'])}; new {', '.join(above['new'])}.\n")


HOW = """How the maps were made: the per-camera maps of `{source}` (its `maps/*/index.h5`,
`features/mapping.h5`) are tiled: per camera, `index.h5` (the layout of `write_index`) holds the
stretch's images and 3D points `copies` times, copy j moved by j * L along x (L = the
stretch's extent in x over all cameras + 1 m), its images named `t{{j:03d}}/<name>`, its
keypoint rows offset by j * P (P = the stretch's 3D points), poses moved accordingly (t = t - R
s); the features file is copied once per length with every repeated name an HDF5 hard link to
the original image's group. Each row is a fresh subprocess: imports, load the 4 cameras' maps
with the loader, then localize the first {frames} query frames (every camera: nn-ratio
matching to the `top_k` = 8 map images nearest the ground-truth position, PnP), peak RSS from
`resource.getrusage`. `old` is the loader of earlier releases (every image's keypoint -> 3D
point rows and all 3D points held); `new` is `load_maps` (names, centres and keypoint
offsets; each image's 3D points read on demand into an LRU of `cache_size` = 256 images).
The digest hashes every query image's correspondences (2D, 3D, keypoint index). The features
are those of the source (the demo's: 480x360 SIFT, ~300 keypoints per map image); load and
localize times are wall times on a shared 2-core machine (noisy; not what is measured here).
"""


if __name__ == "__main__":
    main()
