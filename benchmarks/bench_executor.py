"""Images localized per second under each executor (local pool, Dask) with 1 and 2 workers.

    python benchmarks/bench_executor.py [--frames 24] [--repeats 3] [--work /tmp/bench_executor]

Data: the test fixtures' textured street (tests/kapture_fixtures.py), a 4-camera rig at
320x240, a 14-frame map and ``--frames`` query frames whose features are precomputed, so a
task is matching + PnP + GPnP (what localization costs per image once features exist). Each
configuration runs ``--repeats`` times, local and Dask in turn; the medians are reported.
Dask runs on a LocalCluster started once per worker count (its start-up is reported apart);
the chunk size (frames per task) is measured at 2 workers. The per-task overhead is the
median wall time of 200 empty tasks through the executor, per task.
Writes benchmarks/results/executor.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from common import write_result

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))


def _data(work: Path, n_frames: int) -> dict:
    from kapture_fixtures import RIG_MODELS, default_cameras, make_dataset
    from placecam import features, mapping

    root = work / f"street_{n_frames}"
    if not (root / "maps" / "stats.json").exists():
        cams = default_cameras(320, 240, RIG_MODELS)
        make_dataset(root, n_map=14, n_query=n_frames, cameras=cams, rig=True)
        features.extract_traverse(root / "mapping", root / "mapping.h5", progress=False)
        features.extract_traverse(root / "query", root / "query.h5", progress=False)
        mapping.build_maps(root / "mapping", root / "mapping.h5", root / "maps")
    return {"maps": root / "maps", "mapping": root / "mapping", "query": root / "query",
            "map_h5": root / "mapping.h5", "query_h5": root / "query.h5", "root": root}


def _plan(d: dict, out: Path):
    from placecam import localize

    conf = localize.merge_conf(localize.default_conf, None, "localize")
    return localize.plan(maps_dir=d["maps"], mapping_dir=d["mapping"], query_dir=d["query"],
                         mapping_features=d["map_h5"], query_features=d["query_h5"], out=out,
                         conf=conf)


def _timed_run(d: dict, workers: int, executor: str, scheduler: str | None, chunk: int) -> float:
    from placecam import localize

    p = _plan(d, d["root"] / "bench.parquet")
    p.checkpoint_path.unlink(missing_ok=True)
    t0 = time.perf_counter()
    localize.run(p, workers, False, executor=executor, scheduler=scheduler, chunk=chunk)
    dt = time.perf_counter() - t0
    p.checkpoint_path.unlink(missing_ok=True)
    return dt


def _noop(_state, i: int) -> int:
    return i


def _overhead(spec) -> float:
    from placecam.utils.executor import Task, open_executor

    tasks = [Task(str(i), _noop, (i,)) for i in range(200)]
    with open_executor(spec, None, len(tasks)) as ex:
        list(ex.completed(tasks[:10]))  # warm
        t0 = time.perf_counter()
        list(ex.completed(tasks))
        return (time.perf_counter() - t0) / len(tasks)


def main() -> None:
    import dask
    from distributed import Client, LocalCluster

    from placecam.utils.executor import LOCAL_CLUSTER_CONFIG, executor_spec

    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--work", default="/tmp/bench_executor")
    a = ap.parse_args()
    d = _data(Path(a.work), a.frames)
    n_img = a.frames * 4
    med = statistics.median
    wall: dict[tuple[str, int], float] = {}
    rows = []
    for w in (1, 2):
        ov_local = med(_overhead(executor_spec("local", None, w)) for _ in range(a.repeats))
        t0 = time.perf_counter()
        with dask.config.set(LOCAL_CLUSTER_CONFIG), LocalCluster(
                n_workers=w, threads_per_worker=1, processes=True,
                dashboard_address=None) as c, Client(c):  # as placecam starts its own
            start = time.perf_counter() - t0
            addr = c.scheduler_address
            _timed_run(d, w, "dask", addr, 4)  # warm the workers' imports
            runs: dict[str, list[float]] = {"local": [], "dask": []}
            for _ in range(a.repeats):  # in turn, so that the machine's load falls on both
                runs["local"].append(_timed_run(d, w, "local", None, 4))
                runs["dask"].append(_timed_run(d, w, "dask", addr, 4))
            wall["local", w], wall["dask", w] = med(runs["local"]), med(runs["dask"])
            ov_dask = med(_overhead(executor_spec("dask", addr, w)) for _ in range(a.repeats))
            chunks = {}
            if w == 2:
                for ch in (1, 2, 4, 8):
                    chunks[ch] = med(_timed_run(d, w, "dask", addr, ch) for _ in range(a.repeats))
        for ex in ("local", "dask"):
            rows.append((f"{ex}, {w} worker{'s' * (w > 1)}: images localized per second "
                         f"(chunk 4)", f"{n_img / wall[ex, w]:.1f} ({wall[ex, w]:.2f} s)", "-",
                         "-"))
        over = wall["dask", w] / wall["local", w] - 1
        rows.append((f"Dask total overhead against the local pool, {w} worker(s)",
                     f"{100 * over:+.1f} %", "<= 5 %", "yes" if over <= 0.05 else "no"))
        over_s = (wall["dask", w] + start) / wall["local", w] - 1  # a stage starts its own
        rows.append((f"the same with the LocalCluster's start-up counted, {w} worker(s)",
                     f"{100 * over_s:+.1f} %", "<= 5 %", "yes" if over_s <= 0.05 else "no"))
        rows.append((f"per-task overhead, {w} worker(s): local pool / Dask",
                     f"{1e3 * ov_local:.2f} ms / {1e3 * ov_dask:.2f} ms", "-", "-"))
        rows.append((f"LocalCluster start-up, {w} worker(s) (once per stage)", f"{start:.1f} s",
                     "-", "-"))
        for ch, t in chunks.items():
            rows.append((f"Dask, 2 workers, {ch} frame(s) per task", f"{n_img / t:.1f} img/s",
                         "-", "-"))
    per_image = wall["local", 1] / n_img
    rows.append(("per-image cost, one worker (matching + PnP, features precomputed)",
                 f"{1e3 * per_image:.1f} ms", "-", "-"))
    rows.append(("speed-up of 2 workers: local / Dask",
                 f"{wall['local', 1] / wall['local', 2]:.2f}x / "
                 f"{wall['dask', 1] / wall['dask', 2]:.2f}x", "-", "-"))
    write_result("executor", f"Executors: localization of {a.frames} frames x 4 cameras, "
                 f"medians of {a.repeats} runs", rows)
    print("per-image s:", np.round(per_image, 4))


if __name__ == "__main__":
    main()
