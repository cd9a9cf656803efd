"""The Python API: one function per stage, in pipeline order, keyword arguments only.

Every function returns a small typed result: ``paths`` (what it wrote) and the table or
summary it computed, in memory. Each ``placecam`` command calls exactly one of these, so the
command line and a notebook run the same code::

    from placecam import api
    data = api.synth(out="exp/data", scenario="tiny")
    feats = {t: api.extract_features(traverse=d, out=f"exp/features/{t}.h5")
             for t, d in data.traverses.items()}
    maps = api.build_maps(mapping=data.traverses["mapping"], features=feats["mapping"].path,
                          out="exp/maps")
    train = api.localize(maps_dir="exp/maps", query=data.traverses["training"],
                         query_features=feats["training"].path, out="exp/results/training.parquet")
    sel = api.select(results=train.path, frames=data.traverses["training"], out="exp")
    ...

``update`` (fleet learning) folds one more traverse into a statistics store, and
``select(store=...)`` learns the selection from every traverse in it (docs/selection.md).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from .config import ExperimentConfig
from .errors import InputError
from .evaluate import EvalConfig, Evaluation
from .selection.table import Selection, SelectionConfig

if TYPE_CHECKING:
    from .selection.store import UpdateReport


@dataclass
class SynthResult:
    """``synth``: one kapture dataset per traverse, the scene description and logs.csv."""

    paths: dict[str, Path]
    traverses: dict[str, Path]


@dataclass
class FeaturesResult:
    """``extract_features``: the features file and how many images it holds / failed."""

    paths: dict[str, Path]
    path: Path
    num_images: int
    num_failed: int


@dataclass
class MapsResult:
    """``build_maps``: the maps folder and its statistics per model (images, points, ...)."""

    paths: dict[str, Path]
    out_dir: Path
    stats: dict


@dataclass
class LocalizeResult:
    """``localize``: the results table, in memory and on disk."""

    paths: dict[str, Path]
    path: Path
    table: pd.DataFrame


@dataclass
class SelectResult:
    """``select``: the learned place -> camera table."""

    paths: dict[str, Path]
    selection: Selection


@dataclass
class UpdateResult:
    """``update``: what folding one traverse into the statistics store did."""

    paths: dict[str, Path]
    report: UpdateReport


@dataclass
class EvaluateResult:
    """``evaluate``: recall per log, failed slices and compute per policy."""

    paths: dict[str, Path]
    evaluation: Evaluation

    @property
    def summary(self) -> pd.DataFrame:
        return self.evaluation.summary

    @property
    def failures(self) -> pd.DataFrame:
        return self.evaluation.failures


@dataclass
class ReportResult:
    """``report``: the HTML report of an experiment folder."""

    paths: dict[str, Path]
    path: Path


@dataclass
class ExperimentResult:
    """``run_experiment``: the experiment folder, its report and the stages' records."""

    paths: dict[str, Path]
    exp_dir: Path
    report: Path
    stages: dict = field(default_factory=dict)


def synth(*, out: str | Path, scenario: str = "demo", seed: int = 0, length_m: float | None = None,
          size: tuple[int, int] | None = None, traverses: list[str] | None = None,
          gnss_sigma_m: float = 2.0, workers: int | None = None,
          progress: bool = True, executor: str | None = None,
          scheduler: str | None = None,
          stretches: list[list[float]] | None = None) -> SynthResult:
    """Render the synthetic world: one kapture dataset per traverse under ``out``.

    ``stretches``: only these [start, end] metres of the scenario's route are rendered (None:
    the scenario's own stretches, [] the whole route; the paper scenario over a few stretches
    is what the demo is).

    ``executor``/``scheduler`` (every stage function): "local" (a process pool of
    ``workers``) or "dask" (the scheduler at ``scheduler``, or a LocalCluster of ``workers``);
    see docs/scaling.md."""
    from .synth import SCENARIOS, generate
    from .utils.executor import executor_spec
    from .utils.validate import positive

    if workers is not None:  # None: the renderer's default; 0 is an error, as for every stage
        workers = positive(workers, "workers", integer=True)
    executor_spec(executor, scheduler, workers or 1)

    if scenario not in SCENARIOS:
        raise InputError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}",
                         "scenario")
    trav = generate(out, scenario=scenario, seed=seed, length_m=length_m, size=size,
                    traverses=traverses, progress=progress, gnss_sigma_m=gnss_sigma_m,
                    workers=workers, executor=executor, scheduler=scheduler,
                    stretches=stretches)
    out = Path(out)
    paths = {**trav, "scene": out / "scene.json", "logs": out / "logs.csv"}
    return SynthResult(paths={k: Path(v) for k, v in paths.items()},
                       traverses={k: Path(v) for k, v in trav.items()})


def extract_features(*, traverse: str | Path, out: str | Path, conf: dict | None = None,
                     workers: int = 1, cameras: list[str] | None = None,
                     import_kapture: bool = False, keypoints_type: str | None = None,
                     descriptors_type: str | None = None,
                     progress: bool = True, executor: str | None = None,
                     scheduler: str | None = None) -> FeaturesResult:
    """Local features of every image of a kapture traverse into an HDF5 file (resumable).

    ``import_kapture``: import the dataset's own kapture local features instead of extracting.
    """
    import h5py

    from . import features

    if import_kapture:
        path = features.import_kapture_features(traverse, out, keypoints_type, descriptors_type)
    else:
        path = features.extract_traverse(traverse, out, conf=conf, workers=workers,
                                         cameras=cameras, progress=progress,
                                         executor=executor, scheduler=scheduler)
    with h5py.File(path, "r") as f:
        listed = features.list_images(f)
    failed = sum(1 for e in listed.values() if e is not None)
    return FeaturesResult({"features": Path(path)}, Path(path), len(listed), failed)


def build_maps(*, mapping: str | Path, features: str | Path, out: str | Path,
               conf: dict | None = None, joint: bool = False,
               cameras: list[str] | None = None, workers: int = 1,
               executor: str | None = None, scheduler: str | None = None) -> MapsResult:
    """Triangulate maps from the known poses of a mapping traverse (COLMAP models), one task
    per camera (``workers``, ``executor``, ``scheduler``)."""
    from .mapping import build_maps as build

    stats = build(mapping, features, out, conf=conf, joint=joint, cameras=cameras,
                  workers=workers, executor=executor, scheduler=scheduler)
    out = Path(out)
    paths = {"stats": out / "stats.json", **{name: out / name for name in stats["maps"]}}
    return MapsResult(paths, out, stats)


def localize(*, maps_dir: str | Path, query: str | Path, out: str | Path,
             mapping: str | Path | None = None, mapping_features: str | Path | None = None,
             query_features: str | Path | None = None, conf: dict | None = None,
             selection: str | Path | None = None, workers: int = 1, gpnp: bool = True,
             error_frame: str = "rig", cameras: list[str] | None = None,
             timestamps: list[int] | None = None, write_kapture: bool = True,
             progress: bool = True, executor: str | None = None,
             scheduler: str | None = None) -> LocalizeResult:
    """Localize a query traverse against the maps: PnP per image, generalized PnP per frame.

    ``mapping`` and ``mapping_features`` default to those the maps were built from (their
    ``stats.json``); ``out`` is a results table (.parquet/.csv) or a folder, which gets
    ``<query name>.parquet``. ``selection``: deploy mode, only each place's chosen camera.
    """
    from .localize import localize_traverse
    from .mapping import maps_inputs

    maps_dir, query, out = Path(maps_dir), Path(query), Path(out)
    mapping, mapping_features = maps_inputs(maps_dir, mapping, mapping_features)
    if out.suffix not in (".parquet", ".csv"):
        out = out / f"{query.name}.parquet"
    df = localize_traverse(maps_dir=maps_dir, mapping_dir=mapping, query_dir=query, out=out,
                           mapping_features=mapping_features, query_features=query_features,
                           conf=conf, selection=selection, workers=workers, gpnp=gpnp,
                           error_frame=error_frame, cameras=cameras, timestamps=timestamps,
                           write_kapture=write_kapture, progress=progress,
                           executor=executor, scheduler=scheduler)
    paths = {"results": out}
    if write_kapture:
        paths["kapture"] = out.parent / f"{out.stem}_kapture"
    return LocalizeResult(paths, out, df)


def import_features(*, source: str | Path, kind: str, out: str | Path,
                    traverse: str | Path | None = None, type_name: str | None = None,
                    keypoints_type: str | None = None, strip_prefix: str = "",
                    add_prefix: str = "", pixel_offset: float | None = None,
                    skip_other_images: bool = False) -> FeaturesResult:
    """Another tool's local features as placecam's features file: ``kind`` "kapture"
    (``source`` a kapture folder with reconstruction/keypoints and descriptors of any declared
    type) or "hloc" (``source`` its features HDF5; ``traverse`` the kapture dataset of the
    images, ``strip_prefix``/``add_prefix`` map hloc's names to its). ``pixel_offset``
    defaults to 0 (kapture, as kapture-localization) or 0.5 (hloc's convention to COLMAP's)."""
    from .importers import local_features as lf

    if kind == "hloc":
        if traverse is None:
            raise InputError("give the kapture traverse whose images these are", "traverse")
        path = lf.import_hloc_features(source, out, dataset=traverse, type_name=type_name,
                                       strip_prefix=strip_prefix, add_prefix=add_prefix,
                                       pixel_offset=0.5 if pixel_offset is None else pixel_offset)
    elif kind == "kapture":
        path = lf.import_kapture_features(source, out, keypoints_type, type_name,
                                          0.0 if pixel_offset is None else pixel_offset,
                                          dataset=traverse, skip_other_images=skip_other_images)
    else:
        raise InputError(f"must be 'hloc' or 'kapture', got {kind!r}", "kind")
    import h5py

    from .features import list_images

    with h5py.File(path, "r") as f:
        listed = list_images(f)
    return FeaturesResult({"features": Path(path)}, Path(path), len(listed),
                          sum(e is not None for e in listed.values()))


def import_results(*, source: str | Path, query: str | Path, out: str | Path, kind: str,
                   logs: str | Path | None = "auto", prior: str = "unknown",
                   error_frame: str = "rig", cameras: list[str] | None = None) -> LocalizeResult:
    """Another localizer's poses as a results table (errors against ``query``'s ground truth):
    ``kind`` "hloc" (``source`` its poses file; ``logs`` its logs pickle, "auto":
    ``<poses>_logs.pkl`` when present) or "kapture" (kapture-localization's output folder)."""
    from .importers import results as imp

    if kind == "hloc":
        df = imp.import_hloc_results(source, query, out, logs=logs, prior=prior,
                                     error_frame=error_frame, cameras=cameras)
    elif kind == "kapture":
        df = imp.import_kapture_results(source, query, out, prior=prior,
                                        error_frame=error_frame, cameras=cameras)
    else:
        raise InputError(f"must be 'hloc' or 'kapture', got {kind!r}", "kind")
    return LocalizeResult({"results": Path(out)}, Path(out), df)


def select(*, out: str | Path, results: str | Path | None = None,
           frames: str | Path | None = None, logs: str | Path | None = None,
           conf: SelectionConfig | None = None, cameras: list[str] | None = None,
           time_tolerance_us: int = 0, store: str | Path | None = None,
           route: str | None = None, half_life_days: float | None = None,
           half_life_traverses: float | None = None) -> SelectResult:
    """Training results + training frames -> ``selection.parquet`` and ``selection.json``.

    ``time_tolerance_us``: a kapture ``frames`` folder's images grouped into frames as the
    localization grouped them (its ``localize.time_tolerance_us``). ``store``: learn from
    every traverse of a statistics store instead (its ``route``; recency weighting with
    ``half_life_days`` or ``half_life_traverses``, none by default: the paper's)."""
    from .selection.table import learn_selection

    if store is not None:
        from .selection.store import select_from_store

        if results is not None or frames is not None or logs is not None or cameras:
            raise InputError("give a store, or results and frames (and logs, cameras), not both",
                             "select")
        sel = select_from_store(store, out, conf, route=route, half_life_days=half_life_days,
                                half_life_traverses=half_life_traverses)
        out = Path(out)
        return SelectResult({"parquet": out / "selection.parquet",
                             "json": out / "selection.json"}, sel)
    if results is None or frames is None:
        raise InputError("give the training results and frames, or a store", "select")
    if half_life_days is not None or half_life_traverses is not None or route is not None:
        raise InputError("a half-life or a route applies to a store: give one", "select")
    sel, (pq, js) = learn_selection(results, frames, out, logs=logs, conf=conf, cameras=cameras,
                                    time_tolerance_us=time_tolerance_us)
    return SelectResult({"parquet": pq, "json": js}, sel)


def update(*, store: str | Path, results: str | Path, frames: str | Path,
           traverse_id: str | None = None, route: str = "route",
           logs: str | Path | None = None, conf: SelectionConfig | None = None,
           time_tolerance_us: int = 0) -> UpdateResult:
    """Fold one traverse's results + frames into the statistics ``store`` (a no-op when the
    same traverse id and content are there). The first traverse of a ``route`` fixes its
    places (``conf.places``) and slices (``logs``)."""
    from .selection.store import update_store

    rep = update_store(store, results, frames, traverse_id=traverse_id, route=route,
                       selection_conf=conf, logs=logs, time_tolerance_us=time_tolerance_us)
    root = Path(store) / f"route={rep.route}"
    return UpdateResult({"manifest": root / "store.json",
                         "partition": root / f"traverse={rep.traverse_id}"}, rep)


def evaluate(*, results: str | Path, frames: str | Path, selection: str | Path, out: str | Path,
             conf: EvalConfig | None = None, policies: list[str] | None = None,
             time_tolerance_us: int = 0) -> EvaluateResult:
    """Query results + selection -> evaluation tables in ``out`` (``policies`` overrides
    ``conf.policies``; every other option, seeds included, is the caller's ``conf``).
    ``time_tolerance_us``: as :func:`select`, the localization's grouping of the images.
    ``retrieval.csv``: the recall@k of the prior table beside ``results`` (checked against
    them); without one, a ``retrieval.csv`` of an earlier run in ``out`` is removed."""
    from .data.frames import read_frames
    from .data.results import read_results
    from .evaluate import evaluate as run_evaluation
    from .localization.priors import retrieval_recall_table, save_retrieval_recall
    from .selection.table import load_selection

    conf = conf or EvalConfig()
    if policies:
        conf = replace(conf, policies=list(policies))
    sel = load_selection(selection)
    res = read_results(results, require_errors=True, cameras=sel.cameras)
    ev = run_evaluation(res, read_frames(frames, time_tolerance_us), sel, conf,
                        source=str(results), frames_source=str(frames))
    recall = retrieval_recall_table(Path(results), res)  # a stale one fails before writing
    paths = ev.save(out)
    rec = save_retrieval_recall(recall, Path(out))
    if rec is not None:
        paths["retrieval"] = rec
    return EvaluateResult(paths, ev)


@dataclass
class ArmsResult:
    """``arms``: the lambda sweep of the arm selection with the policies on the same axes."""

    paths: dict[str, Path]
    study: object  # placecam.evaluate.ArmStudy


def arms(*, train_results: str | Path, train_frames: str | Path, query_results: str | Path,
         query_frames: str | Path, out: str | Path, cameras: list[str] | None = None,
         lambdas: list[float] | None = None, budgets: list[float] | None = None,
         compute: str = "cameras", costs: str | Path | dict | None = None,
         logs: str | Path | None = None, conf: SelectionConfig | None = None,
         eval_conf: EvalConfig | None = None, time_tolerance_us: int = 0) -> ArmsResult:
    """Arms beyond one camera (docs/selection.md): per place the arm minimizing expected cost
    + lambda x compute (``compute``: "cameras" or "seconds") at each of ``lambdas``, and the
    cheapest arm within each of ``budgets``, learned on training results holding every arm
    and evaluated on the query's, with the paper's policies as points on the same axes.
    ``costs``: arms' compute costs (a CSV or {arm: {cameras_localized, seconds_per_frame}})
    where the results give none. Writes ``points.csv``, ``front.csv`` and ``pareto.png``."""
    from .data.frames import read_frames
    from .data.results import read_results
    from .evaluate import DEFAULT_LAMBDAS, arm_study
    from .report.pareto import plot_pareto
    from .selection.arms import ArmConfig, read_arm_costs
    from .selection.places import read_logs
    from .utils.fileio import write_table

    aconf = ArmConfig(compute=compute, selection=conf or SelectionConfig())
    given = read_arm_costs(costs) if isinstance(costs, (str, Path)) else costs
    st = arm_study(read_results(train_results), read_frames(train_frames, time_tolerance_us),
                   read_results(query_results), read_frames(query_frames, time_tolerance_us),
                   cameras=cameras, lambdas=DEFAULT_LAMBDAS if lambdas is None else lambdas,
                   budgets=budgets or (), arm_conf=aconf, eval_conf=eval_conf,
                   logs=read_logs(logs) if logs else None, costs=given,
                   source=str(query_results))
    o = Path(out)
    paths = {"points": write_table(st.points, o / "points.csv"),
             "front": write_table(st.front, o / "front.csv"),
             "figure": plot_pareto(st.points, o / "pareto.png")}
    return ArmsResult(paths, st)


@dataclass
class ReplayResult:
    """``replay``: one row per (traverse index, policy) of the fleet's counterfactual replay."""

    paths: dict[str, Path]
    table: pd.DataFrame


def replay(*, traverses: list, conf=None, logs: str | Path | pd.DataFrame | None = None,
           out: str | Path | None = None) -> ReplayResult:
    """Replay the fleet-learning policies over a sequence of traverses
    (``placecam.fleet.replay.FleetTraverse``, each localized with every arm): recall, failed
    slices and cameras per frame per traverse index and policy (docs/fleet_learning.md).
    ``conf``: a ``ReplayConfig``; ``out``: a CSV to write the table to (None: not written)."""
    from .fleet.replay import replay as replay_fleet
    from .selection.places import read_logs
    from .utils.fileio import write_table

    lg = read_logs(logs) if isinstance(logs, (str, Path)) else logs
    table = replay_fleet(traverses, conf, lg)
    paths = {"replay": write_table(table, Path(out))} if out is not None else {}
    return ReplayResult(paths, table)


def report(*, exp_dir: str | Path, conf: ExperimentConfig | None = None,
           title: str | None = None) -> ReportResult:
    """(Re)build ``report.html`` of an experiment folder from what its stages wrote
    (configuration: ``conf``, else the folder's run.json, else the defaults)."""
    from .experiment import build_experiment_report

    path = build_experiment_report(Path(exp_dir), conf=conf, title=title)
    return ReportResult({"report": path}, path)


def run_experiment(*, conf: ExperimentConfig, out: str | Path, echo=print,
                   dry_run: bool = False, executor: str | None = None,
                   scheduler: str | None = None) -> ExperimentResult:
    """Every stage of an experiment in one resumable folder: data to report.

    ``dry_run``: print which stages would run and why (``echo``), and run none.
    ``executor``, ``scheduler``: override the configuration's (checked as it checks them)."""
    from .experiment import run_experiment as run

    if executor is not None or scheduler is not None:
        conf = replace(conf, executor=executor or conf.executor,
                       scheduler=scheduler if scheduler is not None else conf.scheduler)
    out = Path(out)
    path = run(conf, out, echo=echo, dry_run=dry_run)
    return ExperimentResult({"report": path, "run": out / "run.json"}, out, path)


def run_fleet(*, conf: ExperimentConfig, fleet=None, out: str | Path, echo=print,
              dry_run: bool = False) -> ExperimentResult:
    """Every stage of a fleet experiment (docs/fleet.md) in one resumable folder: the drives
    over the years, every arm localized on each, the policies replayed (``fleet/replay.csv``),
    the report. ``fleet``: a :class:`placecam.fleet.run.FleetConfig` (None: its defaults);
    ``conf`` and ``fleet`` together come from :func:`placecam.fleet.run.load_fleet_config`."""
    from .fleet.run import FleetConfig
    from .fleet.run import run_fleet as run

    out = Path(out)
    path = run(conf, fleet or FleetConfig(), out, echo=echo, dry_run=dry_run)
    return ExperimentResult({"report": path, "replay": out / "fleet" / "replay.csv",
                             "run": out / "run.json"}, out, path)


def fleet_report(*, exp_dir: str | Path, title: str | None = None) -> ReportResult:
    """(Re)build the page ``report.html`` of a fleet experiment folder from its replay."""
    from .report.fleet import build_fleet_report

    exp = Path(exp_dir)
    replay_csv = exp / "fleet" / "replay.csv"
    if not replay_csv.exists():
        raise InputError("no fleet/replay.csv: not a fleet experiment folder, or its replay "
                         "stage has not run", exp)
    path = build_fleet_report(exp, pd.read_csv(replay_csv), title=title or "placecam fleet")
    return ReportResult({"report": path}, path)


def evaluate_results(results, frames, selection, out_dir, policies=None, seed=None, conf=None):
    """Deprecated name of :func:`evaluate` (positional arguments), kept for one release."""
    warnings.warn("placecam.api.evaluate_results is deprecated; use placecam.api.evaluate",
                  FutureWarning, stacklevel=2)
    conf = conf or EvalConfig()
    if seed is not None:
        conf = replace(conf, seed=seed)
    r = evaluate(results=results, frames=frames, selection=selection, out=out_dir, conf=conf,
                 policies=policies)
    return r.evaluation, r.paths
