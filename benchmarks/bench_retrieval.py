"""Benchmark of image retrieval for the coarse prior (placecam.localization.retrieval).

Targets (issue #15): retrieval adds at most 5 ms per query image at the demo's map size
(local feature extraction excluded); the index of 10,000 mapping images builds in at most
60 s. Measured per method (VLAD, the default, and its variants; COLMAP's vocabulary tree,
``pycolmap.VisualIndex``):

- retrieval recall@k (k = 1, 5, 10): a map image within 10 m / 25 m of the query camera's
  true centre among the top k, per camera, each camera's query images against that camera's
  map images (the paper's rule: camera c against the map of c);
- query time per image (the descriptors already read; one BLAS thread, as localization's
  workers run) and build time of the index over the demo's mapping traverse;
- build time of an index over 10,000 mapping images. The demo has fewer, so its features
  file is made by reusing the real SIFT descriptors of the demo's mapping and query images:
  each of the 10,000 images is a copy of one of them with every descriptor value jittered
  by an integer in [-3, 3] (the keypoints as they are).

Data: the synthetic ``demo`` scenario (mapping and query traverses) and its SIFT features,
generated into ``--work`` when missing. Prints the figures and writes them with the command
line to ``benchmarks/results/retrieval.md``.

    python benchmarks/bench_retrieval.py            # about 10 minutes on 2 busy cores
    python benchmarks/bench_retrieval.py --quick    # every 4th query image, no vocab tree at 10k
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from common import machine

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
KS, RADII = (1, 5, 10), (10.0, 25.0)

# (label, conf): the default first
METHODS = [
    ("vlad (default: 128 words, PCA 512)", {}),
    ("vlad, no PCA (16384-d)", {"pca_dim": None}),
    ("vlad, PCA-whitened 512", {"pca_whiten": True}),
    ("vlad, 64 words, no PCA", {"num_words": 64, "pca_dim": None}),
    ("vocab_tree (pycolmap.VisualIndex, 1024 words)", {"method": "vocab_tree"}),
]


def _data(work: Path, scenario: str) -> Path:
    """The scenario's mapping and query traverses and their features, made when missing."""
    from placecam import api

    data = work / scenario
    if not ((data / "mapping").exists() and (data / "query").exists()):
        api.synth(out=data, scenario=scenario, traverses=["mapping", "query"], workers=2,
                  progress=False)
    for tr in ("mapping", "query"):
        if not (data / f"{tr}.h5").exists():
            api.extract_features(traverse=data / tr, out=data / f"{tr}.h5", workers=2,
                                 progress=False)
    return data


def _images(traverse) -> list[tuple[str, str, np.ndarray]]:
    """(name, camera, camera centre) of every posed image of a traverse."""
    return [(name, cam, fr.cam_from_world[cam].center) for fr in traverse.frames
            for cam, name in sorted(fr.images.items()) if cam in fr.cam_from_world]


def _evaluate(index, mapping, queries, qdesc, step: int) -> tuple[dict, list[float]]:
    """Recall per camera and the query times (s) of one index."""
    from placecam.localization.retrieval import retrieval_recall

    names, cams, centers = mapping
    out, times = {}, []
    for cam in sorted(set(cams)):
        pool = np.flatnonzero(cams == cam)
        qq = [(n, c) for n, qc, c in queries if qc == cam][::step]
        got = np.full((len(qq), max(KS), 3), np.nan)
        for i, (n, _c) in enumerate(qq):
            t0 = time.perf_counter()
            rows, _ = index.query(qdesc[n], max(KS), among=pool)
            times.append(time.perf_counter() - t0)
            got[i, :len(rows)] = centers[rows]
        out[cam] = retrieval_recall(np.array([c for _, c in qq]), got, KS, RADII)
    return out, times


def _scaled_features(src: list[Path], out: Path, n: int, seed: int = 0) -> list[str]:
    """A features file of ``n`` images, each a copy of a real image of ``src`` with every
    descriptor value jittered by an integer in [-3, 3]; returns the names."""
    import h5py

    from placecam.features import list_images, read_features, write_features

    names = [f"S{i:05d}.jpg" for i in range(n)]
    if out.exists():
        with h5py.File(out, "r") as f:
            if len(list_images(f)) == n:
                return names
    rng = np.random.default_rng(seed)
    real = []
    for p in src:
        with h5py.File(p, "r") as f:
            real += [read_features(f, k) for k, e in sorted(list_images(f).items()) if e is None]
            attrs = dict(f.attrs)
    tmp = out.with_name(out.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs.update(attrs)
        for i, name in enumerate(names):
            ft = dict(real[i % len(real)])
            d = ft["descriptors"].astype(np.int16) + rng.integers(-3, 4, ft["descriptors"].shape)
            ft["descriptors"] = np.clip(d, 0, 255).astype(np.uint8)
            write_features(f, name, ft)
    os.replace(tmp, out)
    return names


def _fmt_recall(rows: list[tuple[str, dict]]) -> list[str]:
    keys = [f"recall@{k}_{r:g}m" for k in KS for r in RADII]
    lines = ["| method | camera | images | " + " | ".join(
        k.replace("recall", "R").replace("_", " ") for k in keys) + " |",
        "|---|---|---:|" + "---:|" * len(keys)]
    for label, per in rows:
        for cam, r in per.items():
            lines.append(f"| {label} | {cam} | {int(r['images'])} | "
                         + " | ".join(f"{100 * r[k]:.1f}" for k in keys) + " |")
    return lines


def _bench_demo(data: Path, methods, step: int) -> tuple[list, list]:
    """Per method: (label, recall per camera) and (label, build s, query median/p90 ms,
    index MiB on disk)."""
    import h5py

    from placecam.data.kapture_io import read_traverse
    from placecam.localization.retrieval import build_index

    m = _images(read_traverse(data / "mapping"))
    mapping = ([n for n, _, _ in m], np.array([c for _, c, _ in m]),
               np.array([x for _, _, x in m]))
    queries = _images(read_traverse(data / "query"))
    with h5py.File(data / "query.h5", "r") as f:
        qdesc = {n: f[n]["descriptors"][()] for n, _, _ in queries}
    recall, speed = [], []
    for label, conf in methods:
        t0 = time.perf_counter()
        index = build_index(data / "mapping.h5", mapping[0], conf)
        build = time.perf_counter() - t0
        size = index.save(data / "index.h5").stat().st_size / 2**20
        per, times = _evaluate(index, mapping, queries, qdesc, step)
        recall.append((label, per))
        ms = 1e3 * np.array(times)
        speed.append((label, build, float(np.median(ms)), float(np.percentile(ms, 90)), size))
        print(f"{label}: build {build:.1f} s, query median {np.median(ms):.2f} ms", flush=True)
    return recall, speed


def _bench_scale(data: Path, n: int, methods) -> list[tuple[str, float]]:
    from placecam.localization.retrieval import build_index

    names = _scaled_features([data / "mapping.h5", data / "query.h5"], data / f"scaled_{n}.h5",
                             n)
    out = []
    for label, conf in methods:
        t0 = time.perf_counter()
        build_index(data / f"scaled_{n}.h5", names, conf)
        out.append((label, time.perf_counter() - t0))
        print(f"{label}: {n} images built in {out[-1][1]:.1f} s", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/placecam_bench_retrieval"),
                    help="cache folder: the synthetic data and its features")
    ap.add_argument("--scenario", default="demo")
    ap.add_argument("--scale", type=int, default=10_000, help="images of the build benchmark")
    ap.add_argument("--quick", action="store_true",
                    help="every 4th query image; the 10k build of the default method only")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "retrieval.md")
    args = ap.parse_args()
    cmdline = "python " + " ".join(shlex.quote(a) for a in
                                   [os.path.relpath(__file__, ROOT), *sys.argv[1:]])
    from placecam.features import quiet_colmap
    from placecam.utils.parallel import limit_blas_threads

    quiet_colmap()
    limit_blas_threads(1)
    data = _data(args.work, args.scenario)
    recall, speed = _bench_demo(data, METHODS, 4 if args.quick else 1)
    scale_methods = [METHODS[0]] + ([] if args.quick else [METHODS[-1]])
    scale = _bench_scale(data, args.scale, scale_methods)
    _write(args.out, cmdline, data, recall, speed, scale, args.scale)


def _write(out: Path, cmdline: str, data: Path, recall, speed, scale, n: int) -> None:
    import h5py

    from placecam.features import list_images

    with h5py.File(data / "mapping.h5", "r") as f:
        n_map = len(list_images(f))
    lines = ["## Image retrieval (coarse prior)", "", f"Command: `{cmdline}`  ",
             f"Machine: {machine()}; load average at the end "
             f"{os.getloadavg()[0]:.2f} (other jobs share the cores: timings are upper "
             "bounds); one BLAS thread.", "",
             f"Data: synthetic `{data.name}` scenario, {n_map} mapping images, SIFT "
             "(pycolmap, first_octave 0). Query time: descriptors already in memory.", "",
             "| method | build (demo) | query median | query p90 | index file | target "
             "<= 5 ms | build 10k | target <= 60 s |", "|---|---:|---:|---:|---:|:-:|---:|:-:|"]
    at_scale = dict(scale)
    for label, build, med, p90, size in speed:
        big = at_scale.get(label)
        lines.append(f"| {label} | {build:.1f} s | {med:.2f} ms | {p90:.2f} ms | {size:.1f} MiB"
                     f" | {'yes' if med <= 5 else 'no'} | "
                     + (f"{big:.1f} s | {'yes' if big <= 60 else 'no'} |" if big is not None
                        else "- | - |"))
    med = {label: m for label, _b, m, _p, _s in speed}
    tree = next((label for label in med if label.startswith("vocab_tree")), None)
    default = speed[0][0]
    lines += ["", f"Build at {n:,} images: descriptors of the demo's real images reused with "
              "jitter (see the script's docstring).", "",
              "Notes: pycolmap 4.2.1's `VisualIndex.query` hands nothing back to Python (its "
              "results argument is a list that pybind11 copies, so it stays empty); a "
              "`vocab_tree` query therefore goes through COLMAP's `VocabTreePairGenerator` "
              "with an in-memory database of the query image, which reads the whole index "
              "file on every query: most of its query time, and it gives ranks, not scores."
              + (f" Its median query takes {med[tree] / med[default]:.0f}x the default's."
                 if tree else ""), "",
              "Retrieval recall (%): a map image of the query's camera within 10 m / 25 m of "
              "the query camera's true centre among the top k (R@k).", ""]
    lines += _fmt_recall(recall)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
