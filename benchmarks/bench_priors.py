"""Benchmark of the coarse priors: localization recall and retrieval recall of each mode.

On an experiment folder that ``placecam run`` (or ``placecam demo``) wrote — its
``data/mapping``, ``data/<query>``, ``features/*.h5`` and ``maps/`` — the query is localized
once per prior mode (GNSS, GNSS re-ranked by retrieval, retrieval over the mapping features
with each index method, the oracle) and the script reports, per mode:

- recall at (0.25 m, 2 deg) and (5 m, 10 deg) of the single-camera rows;
- retrieval recall@1/5 within 10 m and 25 m of the true position;
- the prior's own time per query image (the plan step: retrieval, not matching or PnP);
- for each retrieval method, the index build time over the map images.

    python benchmarks/bench_priors.py --exp demo_out            # every mode on the demo
    python benchmarks/bench_priors.py --exp demo_out --frames 40 --query query_timegap

Writes ``benchmarks/results/priors.md`` with the command line.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from common import write_result  # noqa: E402

MODES = [("gnss", {}), ("gnss+retrieval", {}), ("retrieval", {"method": "vlad"}),
         ("retrieval", {"method": "vocab_tree"}), ("oracle", {})]


def _recall(df: pd.DataFrame, t: float, r: float) -> float:
    d = df[df["camera"] != "gpnp"]
    return 100.0 * float(((d["t_err_m"] <= t) & (d["r_err_deg"] <= r)).mean())


def _run_mode(exp: Path, query: str, mode: str, rconf: dict, timestamps, work: Path) -> dict:
    from placecam.localization.priors import candidate_recall
    from placecam.localize import default_conf, localize_traverse, plan
    from placecam.utils.conf import merge_conf
    from placecam.utils.parallel import single_blas_thread

    conf = merge_conf(default_conf, {"prior": mode, "retrieval": rconf}, "localize")
    label = mode + (f" ({rconf['method']})" if rconf else "")
    out = work / f"{label.replace(' ', '_').replace('(', '').replace(')', '')}.parquet"
    args = dict(maps_dir=exp / "maps", mapping_dir=exp / "data" / "mapping",
                query_dir=exp / "data" / query, mapping_features=exp / "features" / "mapping.h5",
                query_features=exp / "features" / f"{query}.h5", out=out, conf=conf)
    with single_blas_thread():  # as localization runs
        t0 = time.perf_counter()
        plan(**args, timestamps=timestamps)  # builds (and caches) a retrieval index
        build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        p = plan(**args, timestamps=timestamps)  # the index cached: the prior's own time
        prior_s = time.perf_counter() - t0
    n_img = sum(len(j.images) for j in p.jobs)
    df = localize_traverse(**args, workers=2, progress=False, write_kapture=False,
                           timestamps=timestamps)
    rec = candidate_recall(pd.read_parquet(out.with_name(f"{out.stem}_prior.parquet")))
    return {"prior": label, "images": n_img,
            "recall_0.25m_2deg": _recall(df, 0.25, 2.0), "recall_5m_10deg": _recall(df, 5.0, 10.0),
            **{c: 100.0 * rec[c].mean() for c in rec.columns if c.startswith("recall@")
               and c.split("@")[1].split("_")[0] in ("1", "5")},
            "plan_s": prior_s, "first_plan_s": build_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--exp", type=Path, required=True, help="experiment folder")
    ap.add_argument("--query", default="query")
    ap.add_argument("--frames", type=int, default=None, help="every n-th frame to this many")
    ap.add_argument("--no-vocab-tree", action="store_true", help="leave out the (slow) tree")
    args = ap.parse_args()
    from placecam.data.kapture_io import read_traverse

    q = read_traverse(args.exp / "data" / args.query)
    ts = [f.timestamp for f in q.frames]
    if args.frames:
        ts = ts[:: max(1, len(ts) // args.frames)][: args.frames]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        base = None
        for mode, rconf in MODES:
            if args.no_vocab_tree and rconf.get("method") == "vocab_tree":
                continue
            r = _run_mode(args.exp, args.query, mode, rconf, ts, work)
            if mode == "gnss":
                base = r["plan_s"]
            r["prior_ms_per_image"] = 1000.0 * max(r["plan_s"] - base, 0.0) / r["images"]
            rows.append(r)
            print(r, flush=True)
    table = pd.DataFrame(rows)
    print(table.to_string(index=False))
    gnss = table.loc[table["prior"] == "gnss", "recall_0.25m_2deg"].iloc[0]
    out = []
    for d in table.to_dict("records"):
        image_based = d["prior"].startswith("retrieval")
        out.append((f"{d['prior']}: recall (0.25 m, 2 deg) / (5 m, 10 deg); retrieval "
                    "recall@1 / @5 within 25 m; prior ms per image",
                    f"{d['recall_0.25m_2deg']:.1f} / {d['recall_5m_10deg']:.1f} %; "
                    f"{d.get('recall@1_25m', np.nan):.1f} / {d.get('recall@5_25m', np.nan):.1f} "
                    f"%; {d['prior_ms_per_image']:.2f} ms",
                    "within 2 points of GNSS; <= 5 ms" if image_based else "-",
                    ("yes" if d["recall_0.25m_2deg"] >= gnss - 2
                     and d["prior_ms_per_image"] <= 5 else "no") if image_based else "-"))
    write_result("priors", f"Coarse priors on {args.exp.name}/{args.query} "
                 f"({len(ts)} frames)", out)


if __name__ == "__main__":
    main()
