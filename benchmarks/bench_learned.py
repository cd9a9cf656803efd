"""Learned local features and matchers against SIFT: speed on this CPU, and accuracy.

    python benchmarks/bench_learned.py speed --world /tmp/w/tiny     # extraction, matching
    python benchmarks/bench_learned.py tiny --world /tmp/w/tiny      # maps, recall, loc. time
    python benchmarks/bench_learned.py experiment --preset demo --out /tmp/bl/demo
    python benchmarks/bench_learned.py experiment --preset paper --length-m 2000 \\
        --slice-m 200 --out /tmp/bl/paper2k
    python benchmarks/bench_learned.py report                        # results/learned.md

``--world`` is a rendered ``tiny`` world (``placecam synth --scenario tiny --out DIR``, 640x480).
Each part writes ``benchmarks/results/learned_<part>.json``; ``report`` turns them into
``benchmarks/results/learned.md``. Speed: medians over images / pairs, one torch thread, one
process (``speed-one`` runs each extractor in its own process, for its peak memory). ``tiny``:
front cameras FL and FR, every 2nd query frame, per-camera maps (calibration.run_stages), and
end-to-end localization (features extracted on the fly) of 20 FL frames. ``experiment``: the
whole experiment (selection, every policy, GPnP) with SIFT and with XFeat on the same data.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common import RESULTS, machine, peak_rss_mib

HERE = Path(__file__).resolve().parent
SIZES = {"640x480": 1.0, "360x270": 0.5625}
EXTRACTORS = ("sift", "xfeat", "aliked", "disk")
# (extractor, matcher) pairs timed per image pair, with the extractor's default budget
PAIRS = (("sift", "nn-ratio"), ("xfeat", "nn-ratio"), ("xfeat", "nn-mutual"),
         ("xfeat", "lighterglue"), ("aliked", "nn-mutual"), ("aliked", "lightglue"),
         ("disk", "nn-mutual"), ("disk", "lightglue"))


def _images(world: Path, n: int) -> list[Path]:
    root = world / "mapping" / "sensors" / "records_data"
    return [root / cam / f"{i:06d}.jpg" for cam in ("FL", "SL") for i in range(30, 30 + n)]


def _median_time(fn, items, warmup: int = 1):
    for it in items[:warmup]:
        fn(it)
    ts, out = [], []
    for it in items:
        t = time.perf_counter()
        out.append(fn(it))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


def speed_one(world: Path, extractor: str, n: int, threads: int) -> dict:
    """Extraction at both sizes and matching of consecutive pairs for one extractor."""
    from placecam import features
    from placecam.localization import matching

    res = {"extractor": extractor, "threads": threads, "extract_ms": {}, "keypoints": {},
           "match_ms": {}, "matches": {}}
    imgs = _images(world, n)
    feats = {}
    for size, s in SIZES.items():
        conf = {"extractor": extractor, "resize": s, "threads": threads}
        t, out = _median_time(lambda p, c=conf: features.extract_image(p, c), imgs)
        res["extract_ms"][size] = 1000 * t
        res["keypoints"][size] = float(np.median([len(f["keypoints"]) for f in out]))
        feats[size] = out
    if threads == 1:
        _time_matchers(res, extractor, feats["640x480"], n, matching)
        if extractor == "xfeat":  # LighterGlue's time against the budget: 4096 keypoints, cut
            big = [features.extract_image(p, {"extractor": "xfeat", "max_keypoints": 4096})
                   for p in imgs[:n]]
            _lighterglue_budgets(res, big, n, matching)
    res["peak_rss_mib"] = peak_rss_mib()
    return res


def _time_matchers(res: dict, extractor: str, feats: list[dict], n: int, matching) -> None:
    budgets = ()
    for ex, m in PAIRS:
        if ex != extractor:
            continue
        conf = matching.matcher_defaults()
        conf["matcher"] = m
        pm = matching.pair_matcher(conf, ex)
        prep = [pm.prepare(f) for f in feats[:n]]
        pairs = [(prep[i], prep[i + 1]) for i in range(n - 1)]
        t, out = _median_time(lambda ab, pm=pm: pm.match(*ab), pairs)
        res["match_ms"][m] = 1000 * t
        res["matches"][m] = float(np.median([len(x) for x in out]))
        if m == "lighterglue":
            for k in budgets:  # the budget's effect: the top-k keypoints (sorted by score)
                sub = [{**f, "keypoints": f["keypoints"][:k], "descriptors": f["descriptors"][:k]}
                       for f in feats[:n]]
                prep = [pm.prepare(f) for f in sub]
                pairs = [(prep[i], prep[i + 1]) for i in range(n - 1)]
                t, out = _median_time(lambda ab, pm=pm: pm.match(*ab), pairs)
                res["match_ms"][f"lighterglue@{k}"] = 1000 * t


def _lighterglue_budgets(res: dict, feats: list[dict], n: int, matching) -> None:
    conf = matching.matcher_defaults()
    conf["matcher"] = "lighterglue"
    pm = matching.pair_matcher(conf, "xfeat")
    for k in (512, 1024, 2048, 4096):  # the best k keypoints (sorted by score)
        sub = [{**f, "keypoints": f["keypoints"][:k], "descriptors": f["descriptors"][:k]}
               for f in feats]
        prep = [pm.prepare(f) for f in sub]
        pairs = [(prep[i], prep[i + 1]) for i in range(n - 1)]
        t, out = _median_time(lambda ab, pm=pm: pm.match(*ab), pairs)
        res["match_ms"][f"lighterglue@{k}"] = 1000 * t
        res["matches"][f"lighterglue@{k}"] = float(np.median([len(x) for x in out]))


def speed(world: Path, n: int, only: list[str] | None = None) -> dict:
    rows = []
    for ex in EXTRACTORS:
        if only and ex not in only:
            continue
        for threads in ((1, 2) if ex in ("sift", "xfeat") else (1,)):
            if ex == "sift" and threads == 2:
                continue
            cmd = [sys.executable, str(HERE / "bench_learned.py"), "speed-one", "--world",
                   str(world), "--extractor", ex, "--n", str(n), "--threads", str(threads)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            rows.append(json.loads(out.strip().splitlines()[-1]))
            print(rows[-1], flush=True)
    return {"rows": rows}


# The tiny-world settings: name -> per-stage conf overrides (calibration.run_stages).
def tiny_settings() -> dict[str, dict]:
    mut = {"matcher": "nn-mutual"}
    x1k = {"extractor": "xfeat", "max_keypoints": 1024}
    half = {"resize": 0.5625}
    return {
        "sift": {},
        "xfeat nn-mutual": {"features": {"extractor": "xfeat"}, "mapping": mut, "localize": mut},
        "xfeat 1024 nn-mutual": {"features": x1k, "mapping": mut, "localize": mut},
        "xfeat 1024 nn-mutual 2 px": {"features": x1k, "localize": mut, "mapping": {
            **mut, "verify_max_error_px": 2.0, "filter_max_reproj_error_px": 2.0}},
        "xfeat 1024 nn-mutual 2 px pnp 4 px": {
            "features": x1k, "localize": {**mut, "pnp": {"max_error_px": 4.0}}, "mapping": {
                **mut, "verify_max_error_px": 2.0, "filter_max_reproj_error_px": 2.0}},
        "xfeat 1024 lighterglue": {"features": x1k, "mapping": mut,
                                   "localize": {"matcher": "lighterglue"}},
        "aliked 360x270 lightglue top_k 3": {"features": {"extractor": "aliked", **half},
                                             "mapping": mut,
                                             "localize": {"matcher": "lightglue", "top_k": 3}},
        "disk 360x270 nn-mutual": {"features": {"extractor": "disk", **half}, "mapping": mut,
                                   "localize": mut},
    }


def tiny(world: Path, work: Path, only: list[str] | None) -> dict:
    from placecam.calibration import run_stages

    env_of = _envs(world)
    out = {}
    for name, conf in tiny_settings().items():
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        w = work / name.replace(" ", "_")
        df, stats = run_stages(world, w, None, "query", 2, ["FL", "FR"], 2, 30.0, conf)
        wall = time.perf_counter() - t0
        df["env"] = [env_of(s) for s in df["s"]]
        rec = _recall(df)
        loc = _end_to_end(w, conf, df)
        out[name] = {"wall_s": wall, "maps": stats["maps"], "recall": rec, **loc}
        print(name, json.dumps(out[name])[:400], flush=True)
    return out


def _envs(world: Path):
    logs = json.loads((world / "scene.json").read_text())["logs"]

    def env(s):
        return next((lg["env"] for lg in logs if lg["s_start_m"] <= s < lg["s_end_m"]),
                    logs[-1]["env"])
    return env


THRESHOLDS = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))


def _recall(df) -> dict:
    out = {}
    for (cam, env), g in df.groupby(["camera", "env"]):
        ok = g["success"].to_numpy()
        te, re = g["t_err_m"].to_numpy(), g["r_err_deg"].to_numpy()
        out[f"{cam} {env}"] = [100.0 * float(np.mean(ok & (te <= t) & (re <= r)))
                               for t, r in THRESHOLDS]
        out[f"{cam} {env} median_t_err_m"] = float(np.median(np.where(ok, te, np.inf)))
    return out


def _end_to_end(work: Path, conf: dict, df) -> dict:
    """Localization of 20 FL query frames with features extracted on the fly, one process."""
    from placecam.localize import localize_traverse

    run = next(p for p in work.iterdir() if p.name.startswith("query_"))
    ts = sorted(df["timestamp"].unique())[:20]
    loc = {**(conf.get("localize") or {}), "features": conf.get("features") or {}}
    t0 = time.perf_counter()
    r = localize_traverse(maps_dir=run / "maps", mapping_dir=run / "data" / "mapping",
                          query_dir=run / "data" / "query", mapping_features=run / "features" /
                          "mapping.h5", query_features=None, out=run / "e2e.parquet", conf=loc,
                          workers=1, gpnp=False, cameras=["FL"], progress=False,
                          write_kapture=False, timestamps=ts)
    wall = time.perf_counter() - t0
    return {"e2e_runtime_s_median": float(r["runtime_s"].median()),
            "e2e_wall_per_image_s": wall / len(r), "e2e_peak_rss_mib": peak_rss_mib()}


# (tiny setting whose maps are used, extra localize options) timed step by step
BREAKDOWN = (("sift", {}), ("xfeat nn-mutual", {}), ("xfeat 1024 nn-mutual", {}),
             ("xfeat 1024 nn-mutual", {"top_k": 4}), ("xfeat 1024 nn-mutual", {"top_k": 2}),
             ("xfeat 1024 lighterglue", {}), ("xfeat 1024 lighterglue", {"top_k": 2}))


def breakdown(work: Path, n: int = 12) -> dict:
    """Where one FL query image's localization time goes: extraction, matching + 2D-3D
    (``correspondences``), PnP; medians over ``n`` frames (2 warm-up), one process, one BLAS
    and torch thread. Uses the maps of the ``tiny`` part."""
    from placecam import features, localize
    from placecam.data.kapture_io import read_traverse
    from placecam.localization import frame, pnp
    from placecam.localization.maps import NameCamera, load_maps
    from placecam.utils.conf import merge_conf
    from placecam.utils.parallel import single_blas_thread

    out = {}
    settings = tiny_settings()
    for name, extra in BREAKDOWN:
        st = settings[name]
        run = next(p for p in (work / name.replace(" ", "_")).iterdir()
                   if p.name.startswith("query_"))
        fconf = st.get("features") or {}
        conf = merge_conf(localize.default_conf, {**(st.get("localize") or {}), **extra,
                                                  "features": fconf})
        q = read_traverse(run / "data" / "query")
        maps = load_maps(run / "maps", ["FL"], NameCamera({}).get, run / "features" / "mapping.h5")
        t = {"extract_s": [], "match_s": [], "pnp_s": [], "matches_2d3d": []}
        with single_blas_thread():
            for fr in q.frames[:n]:
                t0 = time.perf_counter()
                f = features.extract_image(q.image_path(fr, "FL"), fconf)
                t1 = time.perf_counter()
                p2, p3, _ = frame.correspondences(f, maps["FL"], fr.rig_from_world.inverse().tvec,
                                                  conf)
                t2 = time.perf_counter()
                pnp.estimate_pose(p2, p3, q.cameras["FL"], conf["pnp"])
                t3 = time.perf_counter()
                for k, v in zip(t, (t1 - t0, t2 - t1, t3 - t2, len(p2))):
                    t[k].append(v)
        label = name + "".join(f", {k} {v}" for k, v in extra.items())
        out[label] = {k: float(np.median(v[2:])) for k, v in t.items()}
        print(label, out[label], flush=True)
    return out


def experiment(preset_name: str, out: Path, length_m: float | None, slice_m: float | None,
               traverses: list[str] | None, xfeat: dict) -> dict:
    """The whole experiment with SIFT, then with XFeat on the same kapture data."""
    from dataclasses import replace

    from placecam.config import preset
    from placecam.experiment import run_experiment
    from placecam.utils.fileio import read_json

    res = {}
    base = preset(preset_name)
    if length_m:
        base.data.length_m = length_m
    if traverses:
        base.data.traverses = traverses
    if slice_m:
        base.selection.places.slice_m = slice_m
    base.ablation = False
    for name in ("sift", "xfeat"):
        conf = replace(base)
        if name == "xfeat":
            d = out / "sift" / "data"
            names = [t for t in ("mapping", "training", "query", "query_timegap")
                     if (d / t).is_dir()]
            conf.data = replace(base.data, source="kapture", logs=str(d / "logs.csv"),
                                **{t: str(d / t) for t in names})
            conf.features = dict(xfeat["features"])
            conf.mapping = dict(xfeat["mapping"])
            conf.localize = dict(xfeat["localize"])
        t0 = time.perf_counter()
        run_experiment(conf, out / name, echo=lambda s: None)
        run = read_json(out / name / "run.json", "run")
        res[name] = {"wall_s": time.perf_counter() - t0, "conf": {
            "features": conf.features, "mapping": conf.mapping, "localize": conf.localize},
            "stages_s": {k: v.get("seconds") for k, v in run["stages"].items()
                         if isinstance(v, dict)},
            "maps": read_json(out / name / "maps" / "stats.json", "stats")["maps"]}
        print(name, res[name]["wall_s"], flush=True)
    return res


def _load(key: str) -> dict | None:
    p = RESULTS / f"learned_{key}.json"
    return json.loads(p.read_text()) if p.exists() else None


def _speed_md(d: dict) -> list[str]:
    rows = {(r["extractor"], r["threads"]): r for r in d["results"]["rows"]}
    out = [f"Command: `{d['command']}`  ", f"Machine: {d['machine']}; load average at the end "
           f"{d['load_avg_end']:.2f} (other jobs share the 2 cores: timings are upper bounds)", "",
           "Extraction per image (median of 12 tiny-world images, one process, one torch "
           "thread unless said):", "",
           "| extractor | 640x480 ms | keypoints | 360x270 ms | keypoints | peak RSS MiB |",
           "|---|---:|---:|---:|---:|---:|"]
    for (ex, th), r in rows.items():
        e, k = r["extract_ms"], r["keypoints"]
        name = ex + (f" ({th} threads)" if th != 1 else "")
        out.append(f"| {name} | {e['640x480']:.0f} | {k['640x480']:.0f} | {e['360x270']:.0f} | "
                   f"{k['360x270']:.0f} | {r['peak_rss_mib']:.0f} |")
    out += ["", "Matching per image pair at 640x480 (median of 5 consecutive pairs, each "
            "extractor's default budget; `lighterglue@k`: the best k keypoints):", "",
            "| extractor | matcher | ms per pair | matches |", "|---|---|---:|---:|"]
    for (ex, _th), r in rows.items():
        for m, t in r["match_ms"].items():
            n = r["matches"].get(m)
            out.append(f"| {ex} | {m} | {t:.1f} | {'' if n is None else f'{n:.0f}'} |")
    return out


def _tiny_md(d: dict) -> list[str]:
    res = d["results"]
    out = [f"Command: `{d['command']}` ({d['minutes']:.1f} min)  ",
           f"Machine: {d['machine']}; load average at the end {d['load_avg_end']:.2f}", "",
           "`tiny` world (640x480, seed 0), front cameras FL and FR, every 2nd query frame "
           "against per-camera maps of the mapping traverse. Maps: points, mean track length, "
           "mean reprojection error (px), build time (s), FL / FR. End to end: one FL image "
           "localized with its features extracted on the fly (read, extract, retrieve, match, "
           "PnP), median `runtime_s` of 20 frames, one process.", "",
           "| setting | points FL / FR | track | reproj px | map s | loc. s/image | peak RSS MiB |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    for name, r in res.items():
        m = [r["maps"][c] for c in ("FL", "FR")]
        out.append(f"| {name} | {m[0]['num_points3D']} / {m[1]['num_points3D']} | "
                   f"{m[0]['mean_track_length']:.2f} / {m[1]['mean_track_length']:.2f} | "
                   f"{m[0]['mean_reprojection_error_px']:.2f} / "
                   f"{m[1]['mean_reprojection_error_px']:.2f} | {m[0]['runtime_s']:.1f} / "
                   f"{m[1]['runtime_s']:.1f} | {r['e2e_runtime_s_median']:.3f} | "
                   f"{r['e2e_peak_rss_mib']:.0f} |")
    keys = [k for k in next(iter(res.values()))["recall"] if not k.endswith("_m")]
    out += ["", "Single-camera recall (%) at (0.25 m, 2 deg) / (0.5 m, 5 deg) / (5 m, 10 deg), "
            "rig frame, per camera and environment; median translation error (m, failures "
            "infinite):", "", "| setting | " + " | ".join(keys) + " |",
            "|---|" + "---:|" * len(keys)]
    for name, r in res.items():
        cells = [" / ".join(f"{v:.0f}" for v in r["recall"][k]) + " ("
                 f"{r['recall'][k + ' median_t_err_m']:.3f})" for k in keys]
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return out


def _breakdown_md(d: dict) -> list[str]:
    out = [f"Command: `{d['command']}`  ", f"Machine: {d['machine']}; load average at the end "
           f"{d['load_avg_end']:.2f}", "", "One FL query image of the tiny world (640x480) "
           "against the maps of the setting (tiny part), medians of 10 frames: extraction, "
           "matching to the top_k map images + 2D-3D correspondences, PnP.", "",
           "| setting | extract ms | match ms | PnP ms | total ms | x SIFT | 2D-3D |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    res = d["results"]
    sift = sum(v for k, v in res["sift"].items() if k.endswith("_s"))
    for name, r in res.items():
        tot = r["extract_s"] + r["match_s"] + r["pnp_s"]
        out.append(f"| {name} | {1000 * r['extract_s']:.0f} | {1000 * r['match_s']:.0f} | "
                   f"{1000 * r['pnp_s']:.0f} | {1000 * tot:.0f} | {tot / sift:.2f} | "
                   f"{r['matches_2d3d']:.0f} |")
    return out


def _experiment_md(d: dict, folder: Path) -> list[str]:
    import pandas as pd

    out = [f"Command: `{d['command']}` ({d['minutes']:.1f} min)  ",
           f"Machine: {d['machine']}; load average at the end {d['load_avg_end']:.2f}", ""]
    for name, r in d["results"].items():
        c = r["conf"]
        out.append(f"- {name}: features {c['features'] or 'default'}, mapping "
                   f"{c['mapping'] or 'default'}, localize {c['localize'] or 'default'}; "
                   f"{r['wall_s'] / 60:.1f} min")
    rows, fails, per_log, logs = [], [], [], []
    for name, r in d["results"].items():
        ev = folder / name / "eval" / "query"
        s = pd.read_csv(ev / "summary.csv")
        s = s[s["log"] == "All"].pivot(index="policy", columns="threshold",
                                       values="recall_percent")
        f = pd.read_csv(ev / "failures.csv").set_index(["policy", "tolerance_m"])
        sl = pd.read_csv(ev / "summary.csv")
        sl = sl[(sl["threshold"] == ".25m/2deg") & (sl["log"] != "All")]
        for pol in ("static", "dynamic", "gpnp"):
            q = sl[sl["policy"] == pol].set_index("log")["recall_percent"]
            per_log.append(f"| {name} | {pol} | " + " | ".join(f"{v:.1f}" for v in q) + " |")
            logs = list(q.index)
        for pol in ("static", "dynamic", "gpnp", "oracle_frame"):
            if pol in s.index:
                rows.append(f"| {name} | {pol} | " + " / ".join(
                    f"{s.loc[pol, t]:.1f}" for t in (".25m/2deg", ".5m/5deg", "5m/10deg")) +
                    " | " + " / ".join(
                    f"{int(f.loc[(pol, t), 'failed_slices'])}/{int(f.loc[(pol, t), 'total_slices'])}"
                    for t in (0.25, 0.5, 5.0)) + " |")
        maps = r["maps"]
        fails.append(f"| {name} | " + " | ".join(
            f"{m['num_points3D']} / {m['mean_track_length']:.2f} / "
            f"{m['mean_reprojection_error_px']:.2f}" for m in maps.values()) + " |")
    cams = list(next(iter(d["results"].values()))["maps"])
    out += ["", "Single cameras, recall (%) at (0.25 m, 2 deg) / (0.5 m, 5 deg) / (5 m, 10 deg) "
            "per log, query traverse (a failure or a missing row is a miss):", "",
            "| extractor | log (env) | " + " | ".join(cams) + " |",
            "|---|---|" + "---|" * len(cams), *_single_cameras(d, folder, cams)]
    out += ["", "| extractor | policy | recall % (.25 m / .5 m / 5 m), query, all logs | "
            "failed slices (.25 m / .5 m / 5 m) |", "|---|---|---|---|", *rows, "",
            "Maps (points / mean track length / mean reprojection px):", "",
            "| extractor | " + " | ".join(cams) + " |", "|---|" + "---|" * len(cams), *fails]
    out += ["", "Recall (%) at (0.25 m, 2 deg) per log, query traverse:", "",
            "| extractor | policy | " + " | ".join(logs) + " |",
            "|---|---|" + "---:|" * len(logs), *per_log]
    return out


def _single_cameras(d: dict, folder: Path, cams: list[str]) -> list[str]:
    import pandas as pd

    rows = []
    for name in d["results"]:
        ev = folder / name / "eval" / "query"
        pf = pd.read_parquet(ev / "per_frame.parquet")
        pf = pf[pf["on_route"]].drop_duplicates("timestamp")[["timestamp", "log"]]
        env = pd.read_csv(ev / "slices.csv").drop_duplicates("log").set_index("log")["env"]
        res = pd.read_parquet(folder / name / "results" / "query.parquet")
        res = res[res["timestamp"].isin(pf["timestamp"])]
        for lg, g in pf.groupby("log", sort=False):
            cells = []
            for cam in cams:
                r = res[(res["camera"] == cam) & res["timestamp"].isin(g["timestamp"])]
                ok = r["success"].to_numpy()
                cells.append(" / ".join(
                    f"{100.0 * np.sum(ok & (r['t_err_m'] <= t) & (r['r_err_deg'] <= a)) / len(g):.0f}"
                    for t, a in THRESHOLDS))
            rows.append(f"| {name} | {lg} ({env.get(lg, '')}) | " + " | ".join(cells) + " |")
    return rows


# Measured by hand (not by this script), kept here so that the report carries them.
INSTALL = [
    "*Install.* `/usr/bin/time -f \"%e s wall, %M KB peak\" bash -c 'python3.11 -m venv .venv "
    "&& . .venv/bin/activate && python -m pip install -q --upgrade pip && python -m pip "
    "install -q -e \".[dev,learned]\"'` in a copy of the working tree under /tmp: 119 s wall "
    "(another job on the cores), the virtual environment 6.9 GB (torch 2.14.1+cu130 with its "
    "CUDA libraries 5.5 GB; every wheel from this machine's wheel store). The default "
    "`pip install -e \".[dev]\"` installs no torch (a test imports every stage and checks).",
    "",
    "*Speed target* (XFeat extraction plus matching within 2x SIFT's per-image localization "
    "time at 640x480): met with XFeat's default budget of 1024 keypoints and `nn-mutual` "
    "(breakdown below: 84 + 93 ms = 177 ms against SIFT's 100 ms, 1.8x; end to end with PnP "
    "1.95x, and `runtime_s` 0.164-0.171 s against 0.083 s, 2.0x), not with 2048 keypoints "
    "(2.8x: nearest-neighbour matching is quadratic in the keypoints, 180 ms for 8 map "
    "images) nor with LighterGlue (12.5x; 3.6x with 2 map images). What moves it: the budget "
    "(above), the map images matched per query (`top_k` 4: 1.6x, 2: 1.15x), resizing (at "
    "360x270 XFeat extracts in 27 ms, SIFT in 35 ms) and threads (one torch thread per "
    "process: two were 9-20x slower on these shared cores).",
]


def write_report() -> Path:
    """benchmarks/results/learned.md from the parts' JSON files."""
    lines = ["## Learned local features and matchers (`benchmarks/bench_learned.py`)", "",
             *INSTALL, ""]
    parts = [("speed", "Speed on this CPU", _speed_md), ("tiny", "Accuracy and localization "
             "time on the tiny world", _tiny_md)]
    for key, title, fn in parts:
        d = _load(key)
        if d is not None:
            lines += [f"### {title}", "", *fn(d), ""]
    d = _load("breakdown")
    if d is not None:
        lines += ["### Where the localization time of one image goes", "", *_breakdown_md(d), ""]
    for key, title in (("experiment_demo", "The paper's comparison on the demo"),
                       ("experiment_paper", "The paper's comparison on the paper scenario "
                        "scaled to 2 km")):
        d = _load(key)
        if d is not None:
            folder = Path(d["out"])
            lines += [f"### {title}", "", *_experiment_md(d, folder), ""]
    out = RESULTS / "learned.md"  # the commands ran in benchmarks/
    text = "\n".join(lines).replace("python bench_learned.py", "python benchmarks/bench_learned.py")
    out.write_text(text + "\n")
    print(out)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("part", choices=["speed", "speed-one", "tiny", "breakdown", "experiment",
                                     "report"])
    ap.add_argument("--world", default="/tmp/w/tiny")
    ap.add_argument("--work", default="/tmp/bl/tiny")
    ap.add_argument("--extractor", default="xfeat")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--n", type=int, default=6)
    ap.add_argument("--only", default=None, help="tiny: comma-separated setting names; "
                    "speed: extractors (their rows replace the stored ones)")
    ap.add_argument("--preset", default="demo")
    ap.add_argument("--out", default="/tmp/bl/demo")
    ap.add_argument("--length-m", type=float, default=None)
    ap.add_argument("--slice-m", type=float, default=None)
    ap.add_argument("--traverses", default=None)
    ap.add_argument("--xfeat", default='{"features": {"extractor": "xfeat"}, "mapping": '
                    '{"matcher": "nn-mutual"}, "localize": {"matcher": "nn-mutual"}}')
    a = ap.parse_args()
    world = Path(a.world)
    if a.part == "speed-one":
        from placecam.utils.parallel import single_blas_thread

        with single_blas_thread():  # as in the stages (one BLAS thread per process)
            print(json.dumps(speed_one(world, a.extractor, a.n, a.threads)))
        return
    if a.part == "report":
        write_report()
        return
    cmd = "python " + " ".join([os.path.relpath(sys.argv[0])] + sys.argv[1:])
    t0 = time.perf_counter()
    if a.part == "speed":
        res = speed(world, a.n, a.only.split(",") if a.only else None)
        key = "speed"
    elif a.part == "tiny":
        res = tiny(world, Path(a.work), a.only.split(",") if a.only else None)
        key = "tiny"
    elif a.part == "breakdown":
        res = breakdown(Path(a.work))
        key = "breakdown"
    else:
        res = experiment(a.preset, Path(a.out), a.length_m, a.slice_m,
                         a.traverses.split(",") if a.traverses else None, json.loads(a.xfeat))
        key = f"experiment_{a.preset}"
    load = os.getloadavg()[0]
    path = RESULTS / f"learned_{key}.json"
    merge = a.part == "tiny" or (a.part == "speed" and a.only)
    old = json.loads(path.read_text()) if path.exists() and merge else {}
    if old and a.part == "speed":  # speed --only: its rows replace the stored ones
        new = {(r["extractor"], r["threads"]) for r in res["rows"]}
        res = {"rows": [r for r in old["results"]["rows"]
                        if (r["extractor"], r["threads"]) not in new] + res["rows"]}
        old = {**old, "results": {}}
    minutes = (time.perf_counter() - t0) / 60
    if old:  # tiny --only adds settings: keep every command and the total time
        cmd, minutes = f"{old['command']}; {cmd}", old["minutes"] + minutes
    data = {"command": cmd, "machine": machine(), "load_avg_end": load, "out": a.out,
            "minutes": minutes,
            "results": {**old.get("results", {}), **res} if merge else res}
    path.write_text(json.dumps(data, indent=1, default=str))
    print(path)


if __name__ == "__main__":
    main()
