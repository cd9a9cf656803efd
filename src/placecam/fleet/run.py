"""``placecam run fleet_tiny`` / ``placecam run fleet``: the fleet experiment in one folder.

Stages (each a :class:`placecam.experiment.Runner` stage: skipped when its configuration,
inputs and dependencies are unchanged and its outputs exist, so a killed run resumes):
``data`` (the fleet scenario rendered: the mapping drive and every fleet drive),
``features_<traverse>``, ``maps`` (from the mapping drive), ``localize_<traverse>`` (each fleet
drive localized once with every arm: every single camera, GPnP over all cameras and, where
the localizer has them, GPnP over every camera subset of ``fleet.gpnp_subsets``),
``replay`` (:func:`placecam.fleet.replay.replay` over the drives in date order:
``fleet/replay.csv``; and over the single cameras only, the paper's deploy setting:
``fleet/replay_cameras.csv``), ``pareto`` (the arm selection's lambda sweep, learned on the first
drive and judged on the last: ``fleet/pareto/``) and ``report`` (``fleet/*.png`` and
``report.html``).

Configuration: an experiment TOML (``src/placecam/configs/fleet*.toml``) with a ``[fleet]``
table (:class:`FleetConfig`); its ``[replay]`` sub-table holds
:class:`placecam.fleet.replay.ReplayConfig`'s options (default: the experiment's
``[selection]``, ``evaluate.thresholds`` and ``evaluate.failure_recall``).
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, fields, is_dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from ..config import ExperimentConfig, as_plain, config_from_dict
from ..errors import InputError
from ..experiment import Runner, traverse_dirs
from ..utils.fileio import read_json, write_json, write_table

# bumped when the same configuration would give other fleet outputs (the data's change
# events, the stages' order of traverses)
FLEET_VERSION = 1
FLEET_PRESETS = ("fleet_tiny", "fleet")


@dataclass
class FleetConfig:
    """The ``[fleet]`` table: the GPnP subset arms and the replay's options."""

    gpnp_subsets: list[int] = field(default_factory=lambda: [2, 3])
    replay: dict = field(default_factory=dict)  # ReplayConfig's options
    # a second replay over the single cameras only (the paper's deploy: one camera per
    # frame, where GPnP over all four would win every place): fleet/replay_cameras.csv
    camera_replay: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.gpnp_subsets, list) or not all(
                isinstance(k, int) and k >= 2 for k in self.gpnp_subsets):
            raise InputError(f"must be a list of subset sizes >= 2, got {self.gpnp_subsets!r}",
                             "fleet.gpnp_subsets")
        if not isinstance(self.replay, dict):
            raise InputError("must be a table of options", "fleet.replay")
        if not isinstance(self.camera_replay, bool):
            raise InputError(f"must be true or false, got {self.camera_replay!r}",
                             "fleet.camera_replay")


def _split(d: dict, source: str) -> tuple[ExperimentConfig, FleetConfig]:
    d = dict(d)
    fl = d.pop("fleet", None)
    if fl is None:
        raise InputError("a fleet experiment needs a [fleet] table", source)
    if not isinstance(fl, dict):
        raise InputError("[fleet] must be a table", source)
    known = {f.name for f in fields(FleetConfig)}
    unknown = sorted(set(fl) - known)
    if unknown:
        raise InputError(f"unknown keys {unknown} in [fleet]; known: {sorted(known)}", source)
    conf = config_from_dict(d, source)
    fleet = FleetConfig(**fl)
    replay_config(conf, fleet)  # a bad replay option fails before the first stage
    return conf, fleet


def is_fleet(source: str | Path) -> bool:
    """Whether ``source`` (a preset name or a TOML file) is a fleet experiment."""
    p = Path(source)
    if str(source) in FLEET_PRESETS and not p.exists():
        return True
    if p.suffix == ".toml" and p.is_file():
        try:
            return "fleet" in tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError:
            return False
    return False


def load_fleet_config(source: str | Path) -> tuple[ExperimentConfig, FleetConfig]:
    """The configuration of a fleet experiment: a preset (``fleet_tiny``, ``fleet``) or a TOML
    file with a ``[fleet]`` table."""
    p = Path(source)
    if str(source) in FLEET_PRESETS and not p.exists():
        text = resources.files("placecam.configs").joinpath(f"{source}.toml").read_text()
        where = f"preset {source}"
    elif p.is_file():
        text, where = p.read_text(), str(p)
    else:
        raise InputError("configuration file not found", p)
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", where) from exc
    return _split(d, where)


def _dataclass_from(cls, d: dict, where: str):
    """``cls`` from a table, nested dataclass fields from sub-tables; unknown keys refused."""
    proto = cls()
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise InputError(f"unknown keys {unknown}; known: {sorted(known)}", where)
    kw = {}
    for k, v in d.items():
        sub = getattr(proto, k)
        kw[k] = _dataclass_from(type(sub), v, f"{where}.{k}") if (
            is_dataclass(sub) and isinstance(v, dict)) else v
    if "thresholds" in kw:
        kw["thresholds"] = [tuple(t) for t in kw["thresholds"]]
    try:
        return cls(**kw)
    except TypeError as exc:
        raise InputError(f"bad options: {exc}", where) from exc


def replay_config(conf: ExperimentConfig, fleet: FleetConfig):
    """The replay's configuration: ``fleet.replay`` over the experiment's selection and
    tolerances."""
    from .replay import ReplayConfig

    base = {"selection": as_plain(conf.selection),
            "thresholds": [list(t) for t in conf.evaluate.thresholds],
            "failure_recall": list(conf.evaluate.failure_recall)}
    return _dataclass_from(ReplayConfig, {**base, **fleet.replay}, "fleet.replay")


def localize_conf(conf: ExperimentConfig, fleet: FleetConfig) -> dict:
    """The localization options of every fleet drive: the experiment's, plus the GPnP subset
    arms where the localizer has them (``localize.gpnp_subsets``) and the experiment does not
    set them."""
    from ..localize import default_conf

    loc = dict(conf.localize)
    if "gpnp_subsets" in default_conf and "gpnp_subsets" not in loc:
        loc["gpnp_subsets"] = list(fleet.gpnp_subsets)
    return loc


def capture_time_us(scene: dict, name: str) -> int:
    """A fleet drive's capture time (microseconds since the epoch, UTC) from scene.json: its
    date at the hour its conditions give."""
    cond = scene["traverses"][name]["conditions"]
    day = np.datetime64(cond["date"], "D").astype("datetime64[us]").astype(np.int64)
    return int(day + round(float(cond.get("hour", 12.0)) * 3600e6))


@dataclass
class FleetRun:
    """A fleet experiment folder: its configurations, stage runner and paths."""

    conf: ExperimentConfig
    fleet: FleetConfig
    exp: Path
    run: Runner
    dirs: dict[str, Path]

    @property
    def drives(self) -> list[str]:
        """The fleet's drives (every traverse but the mapping drive), in the scenario's
        (date) order."""
        return [t for t in self.dirs if t != "mapping"]

    def feats(self, t: str) -> Path:
        return self.exp / "features" / f"{t}.h5"

    def results(self, t: str) -> Path:
        return self.exp / "results" / f"{t}.parquet"

    @property
    def out(self) -> Path:
        return self.exp / "fleet"


def _open(conf: ExperimentConfig, fleet: FleetConfig, exp_dir: Path, echo, dry_run) -> FleetRun:
    if conf.data.source != "synth":
        raise InputError("a fleet experiment renders its drives: data.source must be 'synth'",
                         "data.source")
    from ..synth import SCENARIOS

    sc = SCENARIOS.get(conf.data.scenario)
    if sc is None or sc.changes is None:
        fleets = sorted(k for k, v in SCENARIOS.items() if v.changes is not None)
        raise InputError(f"{conf.data.scenario!r} is not a fleet scenario ({fleets})",
                         "data.scenario")
    exp_dir = Path(exp_dir)
    x = FleetRun(conf, fleet, exp_dir, Runner(exp_dir, conf, echo, dry_run=dry_run),
                 traverse_dirs(exp_dir, conf))
    if "mapping" not in x.dirs or len(x.drives) < 2:
        raise InputError("a fleet experiment needs the mapping drive and at least two fleet "
                         f"drives (data.traverses), got {list(x.dirs)}", "data.traverses")
    return x


def _data_stage(x: FleetRun) -> None:
    from ..synth import generate
    from ..synth.writer import WORLD_VERSION

    d = x.conf.data

    def make_data():
        generate(x.exp / "data", scenario=d.scenario, seed=d.seed, length_m=d.length_m,
                 size=tuple(d.size) if d.size else None, traverses=list(x.dirs),
                 gnss_sigma_m=d.gnss_sigma_m, workers=x.conf.workers,
                 executor=x.conf.executor, scheduler=x.conf.scheduler, stretches=d.stretches)

    key = {"data": d.stage_key(), "world_version": WORLD_VERSION, "fleet_version": FLEET_VERSION}
    x.run.stage("data", key, [], [p / "sensors" / "records_camera.txt" for p in x.dirs.values()],
                make_data)


def _feature_and_map_stages(x: FleetRun) -> None:
    from .. import features, mapping

    c = x.conf
    for t, d in x.dirs.items():
        x.run.stage(f"features_{t}", c.features, ["data"], [x.feats(t)],
                    lambda d=d, t=t: features.extract_traverse(
                        d, x.feats(t), conf=c.features or None, workers=c.workers,
                        replace=True, executor=c.executor, scheduler=c.scheduler),
                    inputs={t: d})
    x.run.stage("maps", c.mapping, ["features_mapping"], [x.exp / "maps" / "stats.json"],
                lambda: mapping.build_maps(x.dirs["mapping"], x.feats("mapping"), x.exp / "maps",
                                           conf=c.mapping or None, workers=c.workers,
                                           executor=c.executor, scheduler=c.scheduler),
                inputs={"mapping": x.dirs["mapping"]})


def _localize_stages(x: FleetRun) -> None:
    from ..localize import localize_traverse

    c = x.conf
    loc = localize_conf(c, x.fleet)
    for t in x.drives:
        key = {"conf": loc, "frame": c.error_frame, "gpnp": True}
        x.run.stage(f"localize_{t}", key, ["maps", f"features_{t}"], [x.results(t)],
                    lambda t=t: localize_traverse(
                        maps_dir=x.exp / "maps", mapping_dir=x.dirs["mapping"],
                        query_dir=x.dirs[t], query_features=x.feats(t),
                        mapping_features=x.feats("mapping"), out=x.results(t),
                        conf=loc or None, workers=c.workers, gpnp=True,
                        error_frame=c.error_frame, executor=c.executor, scheduler=c.scheduler),
                    inputs={t: x.dirs[t]})


def fleet_traverses(x: FleetRun) -> list:
    """The drives as the replay takes them: results, frames with ground truth, capture time."""
    from ..data.frames import read_frames
    from ..data.results import read_results
    from .replay import FleetTraverse

    scene = read_json(x.exp / "data" / "scene.json", "scene description")
    tol = int(x.conf.localize.get("time_tolerance_us", 0))
    return [FleetTraverse(t, read_results(x.results(t)), read_frames(x.dirs[t], tol),
                          capture_time_us(scene, t)) for t in x.drives]


def single_cameras(traverses: list) -> list:
    """The drives with only their single-camera arms (the rig's cameras, no GPnP)."""
    from ..selection.arms import rig_cameras

    out = []
    for t in traverses:
        cams = set(rig_cameras(t.results["camera"].unique()))
        out.append(replace(t, results=t.results[t.results["camera"].isin(cams)]
                           .reset_index(drop=True)))
    return out


def _replay_stage(x: FleetRun) -> Path:
    csv, cams_csv = x.out / "replay.csv", x.out / "replay_cameras.csv"

    def make_replay():
        from ..selection.places import read_logs
        from .replay import replay

        rc = replay_config(x.conf, x.fleet)
        logs_csv = x.exp / "data" / "logs.csv"
        logs = read_logs(logs_csv) if logs_csv.exists() else None
        ids = dict(enumerate(x.drives))
        trav = fleet_traverses(x)
        runs = [(trav, csv)] + ([(single_cameras(trav), cams_csv)] if x.fleet.camera_replay
                                else [])
        for tr, path in runs:
            df = replay(tr, rc, logs=logs)
            df.insert(2, "date", df["traverse_index"].map(lambda k: _date_of(x, ids[int(k)])))
            write_table(df, path)
        write_json(x.out / "config.json", {"fleet": as_plain(x.fleet),
                                           "replay": as_plain(rc)})

    deps = [f"localize_{t}" for t in x.drives]
    x.run.stage("replay", {"fleet": x.fleet, "evaluate": x.conf.evaluate,
                           "selection": x.conf.selection, "v": FLEET_VERSION},
                deps, [csv] + ([cams_csv] if x.fleet.camera_replay else []), make_replay)
    return csv


def _date_of(x: FleetRun, name: str) -> str:
    scene = read_json(x.exp / "data" / "scene.json", "scene description")
    return str(scene["traverses"][name]["conditions"]["date"])


def _pareto_stage(x: FleetRun) -> Path:
    """The arm selection's lambda sweep learned on the first drive and judged on the last,
    the paper's policies beside it (:func:`placecam.evaluate.arm_study`): ``fleet/pareto/``."""
    out = x.out / "pareto"

    def make_pareto():
        from ..data.frames import read_frames
        from ..data.results import read_results
        from ..evaluate import DEFAULT_LAMBDAS, arm_study
        from ..report.pareto import plot_pareto
        from ..selection.arms import ArmConfig
        from ..selection.places import read_logs

        first, last = x.drives[0], x.drives[-1]
        tol = int(x.conf.localize.get("time_tolerance_us", 0))
        logs_csv = x.exp / "data" / "logs.csv"
        st = arm_study(read_results(x.results(first)), read_frames(x.dirs[first], tol),
                       read_results(x.results(last)), read_frames(x.dirs[last], tol),
                       lambdas=DEFAULT_LAMBDAS, arm_conf=ArmConfig(selection=x.conf.selection),
                       eval_conf=x.conf.evaluate,
                       logs=read_logs(logs_csv) if logs_csv.exists() else None,
                       source=str(x.results(last)))
        write_table(st.points, out / "points.csv")
        write_table(st.front, out / "front.csv")
        plot_pareto(st.points, out / "pareto.png", title=f"Arms learned on {first}, judged on "
                    f"{last}: compute against accuracy")

    deps = [f"localize_{x.drives[0]}", f"localize_{x.drives[-1]}"]
    x.run.stage("pareto", {"selection": x.conf.selection, "evaluate": x.conf.evaluate,
                           "v": FLEET_VERSION}, deps, [out / "pareto.png"], make_pareto)
    return out / "pareto.png"


def _report_stage(x: FleetRun, csv: Path) -> Path:
    from ..report.fleet import build_fleet_report

    page = x.exp / "report.html"
    x.run.stage("report", {"v": FLEET_VERSION}, ["replay", "pareto"], [page],
                lambda: build_fleet_report(x.exp, pd.read_csv(csv), title=x.conf.name,
                                           run_info={"stages": x.run.state}))
    return page


def run_fleet(conf: ExperimentConfig, fleet: FleetConfig, exp_dir: str | Path,
              echo: Callable[[str], None] = print, dry_run: bool = False) -> Path:
    """Every stage of the fleet experiment in ``exp_dir`` (module docstring); returns the
    report's path. ``dry_run``: say which stages would run and why, and run none."""
    x = _open(conf, fleet, Path(exp_dir), echo, dry_run)
    _data_stage(x)
    _feature_and_map_stages(x)
    _localize_stages(x)
    csv = _replay_stage(x)
    _pareto_stage(x)
    report = _report_stage(x, csv)
    x.run.save()
    return report
