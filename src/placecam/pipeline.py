"""The experiment runner: stages from data to report in one resumable folder.

Each stage has a key (the configuration it depends on plus its inputs' keys); it is skipped
when its recorded key matches and its outputs exist, so a killed run resumes and a changed
configuration re-runs only the stages it affects. ``run.json`` records the configuration,
package versions, seeds and the time of each stage, and is rewritten after every stage.
"""

from __future__ import annotations

import hashlib
import json
import logging
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

from .config import QUERY_TRAVERSES, ExperimentConfig, as_plain
from .errors import InputError, StageError
from .fileio import write_json

log = logging.getLogger(__name__)


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("placecam", "numpy", "scipy", "pandas", "pycolmap", "poselib", "kapture", "moderngl"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _key(obj) -> str:
    return hashlib.sha256(json.dumps(as_plain(obj), sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass
class Runner:
    """Runs stages in an experiment folder, skipping those whose key and outputs are unchanged."""

    exp_dir: Path
    conf: ExperimentConfig
    echo: Callable[[str], None] = print
    state: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.exp_dir = Path(self.exp_dir)
        self.exp_dir.mkdir(parents=True, exist_ok=True)
        rj = self.exp_dir / "run.json"
        if rj.exists():
            try:
                self.state = json.loads(rj.read_text()).get("stages", {})
            except json.JSONDecodeError:
                log.warning("%s is not valid JSON: every stage will run again", rj)
                self.state = {}
        self.keys: dict[str, str] = {}

    def save(self) -> None:
        write_json(self.exp_dir / "run.json", {
            "config": as_plain(self.conf),
            "versions": package_versions(),
            "seeds": {"experiment": self.conf.seed, "data": self.conf.data.seed,
                      "monte_carlo": self.conf.selection.cost.seed, "random_policy": self.conf.evaluate.seed},
            "updated": datetime.now(UTC).isoformat(timespec="seconds"),
            "stages": self.state,
        })

    def stage(self, name: str, key: dict, deps: list[str], outputs: list[Path], fn: Callable[[], object]):
        """Run ``fn`` unless the stage's key (config + dependencies) and outputs are unchanged."""
        # A dependency that ran again (same key, new outputs) changes this key too.
        k = _key({"key": key, "deps": [(self.keys[d], self.state.get(d, {}).get("finished"))
                                       for d in deps]})
        self.keys[name] = k
        prev = self.state.get(name, {})
        if prev.get("key") == k and all(Path(p).exists() for p in outputs):
            self.echo(f"[{name}] up to date")
            prev["skipped"] = True
            return None
        self.echo(f"[{name}] running")
        t0 = time.perf_counter()
        try:
            out = fn()
        except (InputError, StageError):
            raise
        except Exception as exc:
            raise StageError(f"stage {name} failed: {type(exc).__name__}: {exc}", self.exp_dir) from exc
        dt = time.perf_counter() - t0
        missing = [str(p) for p in outputs if not Path(p).exists()]
        if missing:
            raise StageError(f"stage {name} did not write {missing}", self.exp_dir)
        self.state[name] = {"key": k, "seconds": round(dt, 3), "skipped": False,
                            "finished": datetime.now(UTC).isoformat(timespec="seconds"),
                            "outputs": [str(Path(p).relative_to(self.exp_dir)) if Path(p).is_relative_to(self.exp_dir) else str(p) for p in outputs]}
        self.save()
        self.echo(f"[{name}] done in {dt:.1f} s")
        return out


def traverse_dirs(exp_dir: Path, conf: ExperimentConfig) -> dict[str, Path]:
    d = conf.data
    if d.source == "synth":
        from .synth import SCENARIOS

        if d.scenario not in SCENARIOS:
            raise InputError(f"unknown scenario {d.scenario!r}; known: {sorted(SCENARIOS)}")
        names = d.traverses or list(SCENARIOS[d.scenario].traverses)
        return {t: exp_dir / "data" / t for t in names}
    out = {t: Path(getattr(d, t)) for t in ("mapping", "training", "query", "query_timegap") if getattr(d, t)}
    for t, p in out.items():
        if not (p / "sensors" / "sensors.txt").exists():
            raise InputError(f"the {t} traverse is not a kapture dataset (no sensors/sensors.txt)", p)
    return out


def logs_path(exp_dir: Path, conf: ExperimentConfig) -> Path | None:
    if conf.data.source == "synth":
        return exp_dir / "data" / "logs.csv"
    return Path(conf.data.logs) if conf.data.logs else None


def run_experiment(conf: ExperimentConfig, exp_dir: str | Path, echo: Callable[[str], None] = print) -> Path:
    """Run every stage of the experiment in ``exp_dir``; returns the report's path."""
    from . import features, localize, mapping
    from .ablation import ablation
    from .api import select
    from .evaluate import evaluate
    from .frames import frames_from_traverse
    from .kapture_io import read_traverse
    from .places import read_logs
    from .report import build_report
    from .results import read_results
    from .selection import load_selection

    exp = Path(exp_dir)
    run = Runner(exp, conf, echo)
    dirs = traverse_dirs(exp, conf)
    for t in ("mapping", "training", "query"):
        if t not in dirs:
            raise InputError(f"the experiment needs a {t} traverse (data.traverses)", exp)

    def make_data():
        if conf.data.source == "synth":
            from .synth import generate

            generate(exp / "data", scenario=conf.data.scenario, seed=conf.data.seed,
                     length_m=conf.data.length_m, size=tuple(conf.data.size) if conf.data.size else None,
                     traverses=list(dirs), gnss_sigma_m=conf.data.gnss_sigma_m,
                     workers=conf.workers)

    data_outputs = [p / "sensors" / "records_camera.txt" for p in dirs.values()]
    data_key = conf.data
    if conf.data.source == "synth":  # a new version of the world renders other images
        from .synth.writer import WORLD_VERSION

        data_key = {"data": conf.data, "world_version": WORLD_VERSION}
    run.stage("data", data_key, [], data_outputs, make_data)

    feats = {t: exp / "features" / f"{t}.h5" for t in dirs}
    for t, d in dirs.items():
        run.stage(f"features_{t}", conf.features, ["data"], [feats[t]],
                  lambda d=d, t=t: features.main(d, feats[t], conf=conf.features or None, workers=conf.workers))

    maps = exp / "maps"
    map_stats_file = maps / "stats.json"
    run.stage("maps", conf.mapping, ["features_mapping"], [map_stats_file],
              lambda: mapping.main(dirs["mapping"], feats["mapping"], maps, conf=conf.mapping or None))

    results = {t: exp / "results" / f"{t}.parquet" for t in dirs if t != "mapping"}
    for t in results:
        run.stage(f"localize_{t}", {"conf": conf.localize, "frame": conf.frame, "gpnp": t != "training"},
                  ["maps", f"features_{t}"], [results[t]],
                  lambda t=t: localize.main(maps, dirs["mapping"], dirs[t], feats[t], feats["mapping"],
                                            results[t], conf=conf.localize or None, workers=conf.workers,
                                            gpnp=t != "training", frame=conf.frame))

    lp = logs_path(exp, conf)
    sel_json = exp / "selection.json"
    run.stage("select", conf.selection, ["localize_training"], [sel_json, exp / "selection.parquet"],
              lambda: select(results["training"], dirs["training"], exp, logs=lp,
                             places=conf.selection.places, cost=conf.selection.cost,
                             min_samples=conf.selection.min_samples))

    # Inputs of the later stages, each read (and each evaluation computed) at most once per run,
    # and only by a stage that runs.
    cache: dict = {}

    def once(key, fn):
        if key not in cache:
            cache[key] = fn()
        return cache[key]

    def sel():
        return once("selection", lambda: load_selection(sel_json))

    def traverse(t):
        return once(("traverse", t), lambda: read_traverse(dirs[t]))

    def frames(t):
        return once(("frames", t), lambda: frames_from_traverse(traverse(t)))

    def res(t):
        return once(("results", t), lambda: read_results(results[t], cameras=sel().cameras))

    def evaluation(t):
        return once(("evaluation", t),
                    lambda: evaluate(res(t), frames(t), sel(), conf.evaluate, str(results[t])))

    queries = [t for t in QUERY_TRAVERSES if t in results]
    for t in queries:
        run.stage(f"evaluate_{t}", conf.evaluate, ["select", f"localize_{t}"],
                  [exp / "eval" / t / "summary.csv"], lambda t=t: evaluation(t).save(exp / "eval" / t))

    ablation_csv = exp / "eval" / "query" / "ablation.csv"

    def make_ablation():
        from .fileio import write_table

        logs = read_logs(lp) if lp and lp.exists() else None
        ab = ablation(res("training"), frames("training"), res("query"), frames("query"), sel(), logs,
                      eval_conf=conf.evaluate)
        write_table(ab, ablation_csv)

    if conf.ablation:
        run.stage("ablation", {"selection": conf.selection, "evaluate": conf.evaluate},
                  ["select", "localize_query"], [ablation_csv], make_ablation)

    def make_report():
        import pandas as pd

        ab = pd.read_csv(ablation_csv) if conf.ablation and ablation_csv.exists() else None
        ms = json.loads(map_stats_file.read_text()) if map_stats_file.exists() else None
        return build_report(exp, {t: evaluation(t) for t in queries}, sel(),
                            query_datasets={t: traverse(t) for t in queries}, ablation=ab,
                            map_stats=ms.get("maps", ms) if isinstance(ms, dict) else None,
                            run_info={"stages": run.state}, title=conf.name)

    report = exp / "report.html"
    run.stage("report", {"v": 1}, ["select", *[f"evaluate_{t}" for t in queries]]
              + (["ablation"] if conf.ablation else []), [report], make_report)
    run.save()
    return report
