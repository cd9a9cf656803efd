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
from .utils.fileio import write_json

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
    """Runs stages in an experiment folder, each keyed by what it consumed.

    A stage's key is a hash of its configuration, the content identity of its inputs
    (:func:`placecam.utils.fingerprint.identity`: kapture text files, each image's size and
    modification time) and the keys of the stages it depends on. It runs exactly when its key
    changed or an output is missing; ``dry_run`` says which stages would run and why, and runs
    none.
    """

    exp_dir: Path
    conf: ExperimentConfig
    echo: Callable[[str], None] = print
    state: dict = field(default_factory=dict)
    dry_run: bool = False

    def __post_init__(self) -> None:
        self.exp_dir = Path(self.exp_dir)
        if not self.dry_run:
            self.exp_dir.mkdir(parents=True, exist_ok=True)
        rj = self.exp_dir / "run.json"
        if rj.exists():
            try:
                self.state = json.loads(rj.read_text()).get("stages", {})
            except json.JSONDecodeError:
                log.warning("%s is not valid JSON: every stage will run again", rj)
                self.state = {}
        self.keys: dict[str, str] = {}
        self.pending: set[str] = set()  # dry run: stages that would run
        self._ids: dict[str, str] = {}

    def save(self) -> None:
        if self.dry_run:
            return
        write_json(self.exp_dir / "run.json", {
            "config": as_plain(self.conf),
            "versions": package_versions(),
            "seeds": {"experiment": self.conf.seed, "data": self.conf.data.seed,
                      "monte_carlo": self.conf.selection.cost.seed, "random_policy": self.conf.evaluate.seed},
            "updated": datetime.now(UTC).isoformat(timespec="seconds"),
            "stages": self.state,
        })

    def identity(self, path: Path | None) -> str:
        """Content identity of an input (computed once per run and path)."""
        from .utils.fingerprint import identity

        if path is None:
            return "none"
        k = str(path)
        if k not in self._ids:
            self._ids[k] = identity(path)
        return self._ids[k]

    def _why(self, name: str, record: dict, outputs: list[Path]) -> str | None:
        """Why a stage must run (None: it is up to date)."""
        prev = self.state.get(name, {})
        if not prev.get("key"):
            return "never ran"
        if prev.get("config") != record["config"]:
            return "its configuration changed"
        changed = [k for k, v in record["inputs"].items() if prev.get("inputs", {}).get(k) != v]
        if changed:
            return f"its input changed: {', '.join(changed)}"
        deps = [d for d, v in record["deps"].items() if prev.get("deps", {}).get(d) != v]
        if deps:
            return f"{', '.join(deps)} changed"
        missing = [str(p) for p in outputs if not Path(p).exists()]
        if missing:
            return f"outputs missing: {', '.join(missing)}"
        return None if prev.get("key") == record["key"] else "its key changed"

    def stage(self, name: str, key, deps: list[str], outputs: list[Path],
              fn: Callable[[], object], inputs: dict[str, Path | None] | None = None):
        """Run ``fn`` unless the stage's key (config, inputs, dependencies) and outputs are
        unchanged."""
        record = {"config": _key(key),
                  "inputs": {k: self.identity(p) for k, p in (inputs or {}).items()},
                  "deps": {d: self.keys[d] for d in deps}}
        record["key"] = _key(record)
        self.keys[name] = record["key"]
        after = [d for d in deps if d in self.pending]
        why = f"after {', '.join(after)}" if after else self._why(name, record, outputs)
        if why is None:
            self.echo(f"[{name}] up to date")
            self.state[name]["skipped"] = True
            return None
        if self.dry_run:
            self.pending.add(name)
            self.echo(f"[{name}] would run: {why}")
            return None
        self.echo(f"[{name}] running ({why})")
        return self._run(name, record, outputs, fn)

    def _run(self, name: str, record: dict, outputs: list[Path], fn: Callable[[], object]):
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
        self._ids.clear()  # a stage may have changed what later stages read
        self.state[name] = {**record, "seconds": round(dt, 3), "skipped": False,
                            "finished": datetime.now(UTC).isoformat(timespec="seconds"),
                            "outputs": [_relative(p, self.exp_dir) for p in outputs]}
        self.save()
        self.echo(f"[{name}] done in {dt:.1f} s")
        return out


def _relative(p: Path, root: Path) -> str:
    return str(Path(p).relative_to(root)) if Path(p).is_relative_to(root) else str(p)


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


class _Experiment:
    """One experiment folder: its configuration, stage runner, paths, and a read-once cache."""

    def __init__(self, conf: ExperimentConfig, exp_dir: Path, echo: Callable[[str], None],
                 dry_run: bool = False):
        self.conf, self.exp = conf, Path(exp_dir)
        self.run = Runner(self.exp, conf, echo, dry_run=dry_run)
        self.dirs = traverse_dirs(self.exp, conf)
        for t in ("mapping", "training", "query"):
            if t not in self.dirs:
                raise InputError(f"the experiment needs a {t} traverse (data.traverses)", self.exp)
        self.feats = {t: self.exp / "features" / f"{t}.h5" for t in self.dirs}
        self.maps = self.exp / "maps"
        self.results = {t: self.exp / "results" / f"{t}.parquet" for t in self.dirs
                        if t != "mapping"}
        self.logs = logs_path(self.exp, conf)
        if conf.data.source == "kapture" and self.logs is not None and not self.logs.exists():
            raise InputError("logs file not found", self.logs)
        self.selection_json = self.exp / "selection.json"
        self.queries = [t for t in QUERY_TRAVERSES if t in self.results]
        self._cache: dict = {}

    def once(self, key, fn):
        """``fn()``, computed at most once per run (and only by a stage that runs)."""
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    def selection(self):
        from .selection.table import load_selection

        return self.once("selection", lambda: load_selection(self.selection_json))

    def traverse(self, t: str):
        from .data.kapture_io import read_traverse

        return self.once(("traverse", t), lambda: read_traverse(self.dirs[t]))

    def frames(self, t: str):
        from .data.frames import frames_from_traverse

        return self.once(("frames", t), lambda: frames_from_traverse(
            self.traverse(t), time_tolerance_us=self.time_tolerance_us))

    @property
    def time_tolerance_us(self) -> int:
        """The localization's grouping of unsynchronized images into frames."""
        return int(self.conf.localize.get("time_tolerance_us", 0))

    def results_table(self, t: str):
        from .data.results import read_results

        return self.once(("results", t), lambda: read_results(
            self.results[t], cameras=self.selection().cameras))

    def evaluation(self, t: str):
        from .evaluate import evaluate

        return self.once(("evaluation", t), lambda: evaluate(
            self.results_table(t), self.frames(t), self.selection(), self.conf.evaluate,
            str(self.results[t])))


def _data_stage(x: _Experiment) -> None:
    conf = x.conf

    def make_data():
        if conf.data.source == "synth":
            from .synth import generate

            generate(x.exp / "data", scenario=conf.data.scenario, seed=conf.data.seed,
                     length_m=conf.data.length_m,
                     size=tuple(conf.data.size) if conf.data.size else None,
                     traverses=list(x.dirs), gnss_sigma_m=conf.data.gnss_sigma_m,
                     workers=conf.workers, executor=conf.executor, scheduler=conf.scheduler,
                     stretches=conf.data.stretches)

    outputs = [p / "sensors" / "records_camera.txt" for p in x.dirs.values()]
    # The user's kapture datasets are inputs of the later stages, keyed by their content there.
    key = {"source": "kapture"}
    if conf.data.source == "synth":  # a new version of the world renders other images
        from .synth.writer import WORLD_VERSION

        key = {"data": conf.data.stage_key(), "world_version": WORLD_VERSION}
    x.run.stage("data", key, [], outputs, make_data)


def _feature_and_map_stages(x: _Experiment) -> None:
    from . import features, mapping

    conf = x.conf
    for t, d in x.dirs.items():
        x.run.stage(f"features_{t}", conf.features, ["data"], [x.feats[t]],
                    lambda d=d, t=t: features.extract_traverse(
                        d, x.feats[t], conf=conf.features or None, workers=conf.workers,
                        replace=True, executor=conf.executor, scheduler=conf.scheduler),
                    inputs={t: d})
    x.run.stage("maps", conf.mapping, ["features_mapping"], [x.maps / "stats.json"],
                lambda: mapping.build_maps(x.dirs["mapping"], x.feats["mapping"], x.maps,
                                           conf=conf.mapping or None, workers=conf.workers,
                                           executor=conf.executor, scheduler=conf.scheduler),
                inputs={"mapping": x.dirs["mapping"]})


def _localize_stages(x: _Experiment) -> None:
    from .localize import localize_traverse

    conf = x.conf
    for t in x.results:
        key = {"conf": conf.localize, "frame": conf.error_frame, "gpnp": t != "training"}
        x.run.stage(f"localize_{t}", key, ["maps", f"features_{t}"], [x.results[t]],
                    lambda t=t: localize_traverse(
                        maps_dir=x.maps, mapping_dir=x.dirs["mapping"], query_dir=x.dirs[t],
                        query_features=x.feats[t], mapping_features=x.feats["mapping"],
                        out=x.results[t], conf=conf.localize or None, workers=conf.workers,
                        gpnp=t != "training", error_frame=conf.error_frame,
                        executor=conf.executor, scheduler=conf.scheduler),
                    inputs={t: x.dirs[t]})


def _select_and_evaluate_stages(x: _Experiment) -> None:
    from .selection.table import learn_selection

    conf = x.conf
    x.run.stage("select", conf.selection, ["localize_training"],
                [x.selection_json, x.exp / "selection.parquet"],
                lambda: learn_selection(x.results["training"], x.dirs["training"], x.exp,
                                        logs=x.logs, conf=conf.selection,
                                        time_tolerance_us=x.time_tolerance_us),
                inputs={"training": x.dirs["training"], "logs": x.logs})
    for t in x.queries:
        x.run.stage(f"evaluate_{t}", conf.evaluate, ["select", f"localize_{t}"],
                    [x.exp / "eval" / t / "summary.csv"],
                    lambda t=t: _save_evaluation(x, t),
                    inputs={t: x.dirs[t]})


def _save_evaluation(x: _Experiment, t: str) -> None:
    """The evaluation tables of traverse ``t`` and the recall@k of its coarse prior (no
    ``retrieval.csv`` without a prior table: an earlier one is removed)."""
    from .localization.priors import retrieval_recall_table, save_retrieval_recall

    recall = retrieval_recall_table(x.results[t], x.results_table(t))  # stale: fails first
    x.evaluation(t).save(x.exp / "eval" / t)
    save_retrieval_recall(recall, x.exp / "eval" / t)


def _ablation_stage(x: _Experiment) -> Path:
    ablation_csv = x.exp / "eval" / "query" / "ablation.csv"

    def make_ablation():
        from .ablation import ablation
        from .selection.places import read_logs
        from .utils.fileio import write_table

        logs = read_logs(x.logs) if x.logs and x.logs.exists() else None
        ab = ablation(x.results_table("training"), x.frames("training"),
                      x.results_table("query"), x.frames("query"), x.selection(), logs,
                      eval_conf=x.conf.evaluate)
        write_table(ab, ablation_csv)

    if x.conf.selection_ablation:
        x.run.stage("ablation", {"selection": x.conf.selection, "evaluate": x.conf.evaluate},
                    ["select", "localize_query"], [ablation_csv], make_ablation)
    return ablation_csv


STUDY_TRAVERSES = ("mapping", "training", "query")  # what the calibration study re-runs


def study_localize_conf(conf: dict, study) -> dict:
    """The localization options of a calibration level: the experiment's, with the study's
    GPnP variants where the localizer has them (``localize.gpnp_variants``)."""
    from . import localize

    out = dict(conf)
    if "gpnp_variants" in localize.default_conf:
        out.setdefault("gpnp_variants", list(study.gpnp_variants))
        out.setdefault("gpnp_subsets", list(study.gpnp_subsets))
    return out


def _calibration_level_stages(x: _Experiment, level, study, loc_conf: dict) -> str:
    """The stages of one calibration level (perturbed data, maps, localization of the
    training and query drives, selection and evaluation); returns its last stage's name."""
    from . import mapping
    from .localize import localize_traverse
    from .studies import rig_calibration as rc

    conf, d = x.conf, x.exp / "calibration" / level.name
    data = {t: d / "data" / t for t in STUDY_TRAVERSES}
    scene = x.exp / "data" / "scene.json" if conf.data.source == "synth" else None
    pre = f"calibration_{level.name}"
    x.run.stage(f"{pre}_data", {"level": level, "seed": study.seed}, ["data"],
                [data[t] / "sensors" / "rigs.txt" for t in data] + [d / "calibration.csv"],
                lambda: rc.prepare_level({t: x.dirs[t] for t in data}, d, level, study.seed,
                                         scene),
                inputs={t: x.dirs[t] for t in data})
    x.run.stage(f"{pre}_maps", conf.mapping, [f"{pre}_data", "features_mapping"],
                [d / "maps" / "stats.json"],
                lambda: mapping.build_maps(data["mapping"], x.feats["mapping"], d / "maps",
                                           conf=conf.mapping or None, workers=conf.workers))
    for t in ("training", "query"):
        x.run.stage(f"{pre}_localize_{t}", {"conf": loc_conf, "frame": conf.error_frame},
                    [f"{pre}_maps", f"features_{t}"], [d / "results" / f"{t}.parquet"],
                    lambda t=t: localize_traverse(
                        maps_dir=d / "maps", mapping_dir=data["mapping"], query_dir=data[t],
                        query_features=x.feats[t], mapping_features=x.feats["mapping"],
                        out=d / "results" / f"{t}.parquet", conf=loc_conf,
                        workers=conf.workers, gpnp=t != "training", error_frame=conf.error_frame,
                        progress=False, write_kapture=False))
    x.run.stage(f"{pre}_evaluate", {"selection": conf.selection, "evaluate": conf.evaluate},
                [f"{pre}_localize_training", f"{pre}_localize_query"], [d / "study.csv"],
                lambda: _evaluate_level(x, d, data, level), inputs={"logs": x.logs})
    return f"{pre}_evaluate"


def _evaluate_level(x: _Experiment, d: Path, data: dict[str, Path], level) -> None:
    """A level's selection (learned on its training results) and evaluation, as its table."""
    from .data.frames import frames_from_traverse
    from .data.kapture_io import read_traverse
    from .data.results import read_results
    from .evaluate import evaluate
    from .selection.table import learn_selection
    from .studies.rig_calibration import level_table
    from .utils.fileio import read_table, write_table

    sel, _ = learn_selection(d / "results" / "training.parquet", data["training"], d,
                             logs=x.logs, conf=x.conf.selection,
                             time_tolerance_us=x.time_tolerance_us)
    res = d / "results" / "query.parquet"
    frames = frames_from_traverse(read_traverse(data["query"]),
                                  time_tolerance_us=x.time_tolerance_us)
    ev = evaluate(read_results(res), frames, sel, x.conf.evaluate, str(res))  # arms: every row
    ev.save(d / "eval")
    write_table(level_table(ev, read_table(res), level), d / "study.csv")


def _calibration_stages(x: _Experiment) -> Path | None:
    """The ``[ablation.calibration]`` study: every level's stages, then the study table and
    its figures (``sensitivity/calibration.csv``, ``calibration_*.png``)."""
    study = x.conf.calibration_study
    if study is None:
        return None
    from .studies.rig_calibration import read_study, study_levels

    levels = study_levels(study.rotation_deg, study.translation_cm, study.levels)
    loc_conf = study_localize_conf(x.conf.localize, study)
    last = [_calibration_level_stages(x, lv, study, loc_conf) for lv in levels]
    out = x.exp / "sensitivity" / "calibration.csv"

    def collect():
        from .report.sensitivity import calibration_figures
        from .utils.fileio import write_table

        table = read_study([x.exp / "calibration" / lv.name / "study.csv" for lv in levels])
        write_table(table, out)
        calibration_figures(table, out.parent)

    x.run.stage("calibration_study", {"levels": levels, "v": 1}, last, [out], collect)
    return out



def _time_offset_level_stages(x: _Experiment, offset_ms: float, loc_conf: dict,
                              synced: Path) -> str:
    """One time offset: the query's frames ``synced`` re-rendered (none for 0), their
    features, the localization with the offsets known and ignored, the evaluation; returns
    its last stage's name."""
    from . import features
    from .studies import time_offset as to

    conf, d = x.conf, x.exp / "time_offset" / f"{offset_ms:g}ms"
    pre = f"time_offset_{offset_ms:g}ms"
    query, feats, deps = synced, x.feats["query"], ["maps", "features_query",
                                                    "time_offset_frames"]
    if offset_ms:
        query, feats = d / "data" / "query_frames", d / "features" / "query.h5"
        x.run.stage(f"{pre}_data", {"data": conf.data.stage_key(), "offset_ms": offset_ms},
                    ["data", "time_offset_frames"], [query / "sensors" / "records_camera.txt"],
                    lambda: to.render_offset_query(d / "data", offset_ms, conf.data,
                                                   conf.workers, synced))
        x.run.stage(f"{pre}_features", conf.features, [f"{pre}_data"], [feats],
                    lambda: features.extract_traverse(query, feats, conf=conf.features or None,
                                                      workers=conf.workers, replace=True,
                                                      progress=False))
        deps = ["maps", f"{pre}_features"]
    variants = ["interpolated", "simultaneous"] if offset_ms else ["interpolated"]
    x.run.stage(f"{pre}_localize", {"conf": loc_conf, "frame": conf.error_frame}, deps,
                [d / "results" / f"{v}.parquet" for v in variants],
                lambda: to.localize_variants(
                    query=query, synced=synced, offset_ms=offset_ms, work=d,
                    conf=loc_conf, maps_dir=x.maps, mapping_dir=x.dirs["mapping"],
                    mapping_features=x.feats["mapping"], query_features=feats,
                    workers=conf.workers, error_frame=conf.error_frame))
    x.run.stage(f"{pre}_evaluate", {"evaluate": conf.evaluate}, ["select", f"{pre}_localize"],
                [d / "study.csv"], lambda: _evaluate_offset(x, d, offset_ms, synced))
    return f"{pre}_evaluate"


def _evaluate_offset(x: _Experiment, d: Path, offset_ms: float, synced: Path) -> None:
    """Each variant's evaluation with the experiment's selection on the study's frames
    (``synced``), as rows of the study."""
    import pandas as pd

    from .data.frames import frames_from_traverse
    from .data.kapture_io import read_traverse
    from .data.results import read_results
    from .evaluate import evaluate
    from .studies.rig_calibration import level_table
    from .utils.fileio import read_table, write_table

    tables = []
    for v in ("interpolated", "simultaneous"):
        res = d / "results" / f"{v}.parquet"
        if not res.exists():  # no offset: the cameras are synchronized, one run serves both
            res = d / "results" / "interpolated.parquet"
        frames = frames_from_traverse(read_traverse(synced))
        ev = evaluate(read_results(res), frames,  # every arm row (GPnP variants, pairs)
                      x.selection(), x.conf.evaluate, str(res))
        tables.append(level_table(ev, read_table(res), {
            "level": f"{offset_ms:g}ms", "offset_ms": offset_ms, "variant": v}))
    write_table(pd.concat(tables, ignore_index=True), d / "study.csv")


def _time_offset_stages(x: _Experiment) -> Path | None:
    """The ``[ablation.time_offset]`` study: every offset's stages, then its table and
    figures (``sensitivity/time_offset.csv``, ``time_offset_*.png``)."""
    study = x.conf.time_offset_study
    if study is None:
        return None
    from .studies.rig_calibration import read_study

    cal = x.conf.calibration_study
    loc_conf = study_localize_conf(x.conf.localize, cal) if cal else \
        study_localize_conf(x.conf.localize, _default_calibration())
    from .studies.time_offset import frame_subset

    synced = x.exp / "time_offset" / "query_frames"
    if study.frame_step == 1:
        synced = x.dirs["query"]
    x.run.stage("time_offset_frames", {"step": study.frame_step}, ["data"],
                [synced / "sensors" / "records_camera.txt"],
                lambda: frame_subset(x.dirs["query"], study.frame_step, synced))
    last = [_time_offset_level_stages(x, d, loc_conf, synced) for d in study.offsets_ms]
    out = x.exp / "sensitivity" / "time_offset.csv"

    def collect():
        from .report.sensitivity import time_offset_figures
        from .utils.fileio import write_table

        table = read_study([x.exp / "time_offset" / f"{d:g}ms" / "study.csv"
                            for d in study.offsets_ms])
        write_table(table, out)
        time_offset_figures(table, out.parent)

    x.run.stage("time_offset_study", {"offsets": study.offsets_ms, "v": 1}, last, [out],
                collect)
    return out


def _default_calibration():
    from .config import CalibrationStudyConfig

    return CalibrationStudyConfig()


def _make_report(x: _Experiment, ablation_csv: Path) -> Path:
    import pandas as pd

    from .report import build_report

    ab = pd.read_csv(ablation_csv) if x.conf.selection_ablation and ablation_csv.exists() else None
    stats_file = x.maps / "stats.json"
    ms = json.loads(stats_file.read_text()) if stats_file.exists() else None
    return build_report(x.exp, {t: x.evaluation(t) for t in x.queries}, x.selection(),
                        query_datasets={t: x.traverse(t) for t in x.queries}, ablation=ab,
                        map_stats=ms.get("maps", ms) if isinstance(ms, dict) else None,
                        run_info={"stages": x.run.state}, title=x.conf.name)


def _report_stage(x: _Experiment, ablation_csv: Path) -> Path:
    report = x.exp / "report.html"
    deps = ["select", *[f"evaluate_{t}" for t in x.queries]]
    deps += ["ablation"] if x.conf.selection_ablation else []
    deps += ["calibration_study"] if x.conf.calibration_study is not None else []
    deps += ["time_offset_study"] if x.conf.time_offset_study is not None else []
    x.run.stage("report", {"v": 1}, deps, [report],
                lambda: _make_report(x, ablation_csv))
    return report


def build_experiment_report(exp_dir: Path, conf: ExperimentConfig | None = None,
                            title: str | None = None) -> Path:
    """The report of an experiment folder from its outputs (``selection.json``, ``results/``,
    ``eval/``) and configuration: ``conf``, else its run.json, else the defaults with the
    traverses found under ``data/`` (the layout a notebook run of the API writes)."""
    from .config import DataConfig, config_from_dict
    from .utils.fileio import read_json

    if not exp_dir.is_dir():
        raise InputError("not an experiment folder", exp_dir)
    if conf is None and (exp_dir / "run.json").exists():
        rec = read_json(exp_dir / "run.json", "experiment record")
        if not isinstance(rec, dict) or not isinstance(rec.get("config"), dict):
            raise InputError("no configuration in it: not a placecam experiment",
                             exp_dir / "run.json")
        conf = config_from_dict(rec["config"], str(exp_dir / "run.json"))
    if conf is None:
        found = {t: str(exp_dir / "data" / t) for t in ("mapping", "training", "query",
                                                        "query_timegap")
                 if (exp_dir / "data" / t / "sensors").is_dir()
                 and (t in ("mapping", "training")
                      or (exp_dir / "results" / f"{t}.parquet").exists())}
        logs = exp_dir / "data" / "logs.csv"
        conf = ExperimentConfig(data=DataConfig(source="kapture", **found,
                                                logs=str(logs) if logs.exists() else None))
    if title:
        conf.name = title
    x = _Experiment(conf, exp_dir, lambda s: None)
    return _make_report(x, exp_dir / "eval" / "query" / "ablation.csv")


def run_experiment(conf: ExperimentConfig, exp_dir: str | Path,
                   echo: Callable[[str], None] = print, dry_run: bool = False) -> Path:
    """Run every stage of the experiment in ``exp_dir``; returns the report's path.

    ``dry_run``: say which stages would run and why, and run none."""
    x = _Experiment(conf, Path(exp_dir), echo, dry_run)
    _data_stage(x)
    _feature_and_map_stages(x)
    _localize_stages(x)
    _select_and_evaluate_stages(x)
    ablation_csv = _ablation_stage(x)
    _calibration_stages(x)
    _time_offset_stages(x)
    report = _report_stage(x, ablation_csv)
    x.run.save()
    return report
