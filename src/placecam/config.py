"""Experiment configuration: dataclasses with the paper's defaults, loadable from TOML."""

from __future__ import annotations

import copy
import tomllib
import warnings
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from importlib import resources
from pathlib import Path

from .errors import InputError
from .evaluate import EvalConfig
from .selection.cost import CostConfig
from .selection.places import PlaceConfig
from .selection.table import SelectionConfig
from .utils.validate import boolean, one_of, positive

QUERY_TRAVERSES = ("query", "query_timegap")
# [data] keys that only one source reads: a key of the other source is refused, never ignored
KAPTURE_KEYS = ("mapping", "training", "query", "query_timegap", "logs")
SYNTH_KEYS = ("scenario", "seed", "length_m", "size", "traverses", "gnss_sigma_m", "stretches")


@dataclass
class DataConfig:
    """Where the traverses come from: the synthetic world, or the user's kapture datasets."""

    source: str = "synth"  # "synth" or "kapture"
    scenario: str = "demo"
    seed: int = 0
    length_m: float | None = None
    size: list[int] | None = None
    traverses: list[str] | None = None  # synth: None = the scenario's own traverses
    gnss_sigma_m: float = 2.0
    # synth: render only these [start, end] metres of the scenario's route (None: the
    # scenario's own stretches; []: the whole route)
    stretches: list[list[float]] | None = None
    # kapture source: a folder per traverse, and an optional logs.csv
    mapping: str | None = None
    training: str | None = None
    query: str | None = None
    query_timegap: str | None = None
    logs: str | None = None

    def __post_init__(self) -> None:
        one_of(self.source, ("synth", "kapture"), "data.source")
        self.seed = positive(self.seed, "data.seed", integer=True, allow_zero=True)
        positive(self.gnss_sigma_m, "data.gnss_sigma_m", allow_zero=True)
        if self.length_m is not None:
            positive(self.length_m, "data.length_m")
        if self.size is not None:
            if not isinstance(self.size, (list, tuple)) or len(self.size) != 2:
                raise InputError(f"must be [width, height], got {self.size!r}", "data.size")
            self.size = [positive(v, "data.size", integer=True) for v in self.size]
        self._check_source_keys()
        if self.stretches is not None:
            self._check_stretches()

    def _check_stretches(self) -> None:
        """[start, end] pairs on the scenario's own route, checked before any work."""
        from .synth.scenarios import SCENARIOS, STRETCHES_WITH_LENGTH

        if self.length_m is not None:
            raise InputError(STRETCHES_WITH_LENGTH, "data.stretches")
        if self.scenario not in SCENARIOS:  # an unknown scenario is refused where it is read
            return
        sc = SCENARIOS[self.scenario].with_stretches(self.stretches)  # pairs, on the route
        self.stretches = [list(p) for p in sc.stretches]
        tg = sc.timegap_range
        if (tg and sc.stretches and "query_timegap" in (self.traverses or sc.traverses)
                and not any(a < tg[1] and b > tg[0] for a, b in sc.stretches)):
            raise InputError(f"no stretch lies where the query_timegap traverse drives ({tg[0]:g}"
                             f"..{tg[1]:g} m of the route); give one there, or leave that "
                             "traverse out (data.traverses)", "data.stretches")

    def stage_key(self) -> dict:
        """This configuration as a stage key: ``stretches`` left out when not given or the
        scenario's own, so a folder of the releases before the option, or one whose
        configuration writes the scenario's stretches out (configs/demo.toml), keeps its key."""
        from .synth.scenarios import SCENARIOS

        d = as_plain(self)
        own = SCENARIOS[self.scenario].stretches if self.scenario in SCENARIOS else ()
        if d["stretches"] is None or [tuple(map(float, p)) for p in d["stretches"]] == list(own):
            del d["stretches"]
        return d

    def _check_source_keys(self) -> None:
        """A key of the other source is an error naming it: a kapture path with the synthetic
        world (which would be generated instead), a world option with kapture datasets."""
        defaults = {f.name: f.default for f in fields(self)}
        if self.source == "synth":
            given = [k for k in KAPTURE_KEYS if getattr(self, k) is not None]
            if given:
                raise InputError("a kapture path, read only with source = 'kapture'; with "
                                 "source = 'synth' (the default) the synthetic world would be "
                                 "generated instead", f"data.{given[0]}")
            return
        given = [k for k in SYNTH_KEYS if getattr(self, k) != defaults[k]]
        if given:
            raise InputError("an option of the synthetic world, read only with source = "
                             "'synth'; with source = 'kapture' it would be ignored",
                             f"data.{given[0]}")


@dataclass
class CalibrationStudyConfig:
    """``[ablation.calibration]``: the rig calibration of rigs.txt perturbed per level, maps and
    localization re-run per level, every policy evaluated (docs/sensitivity.md)."""

    rotation_deg: list[float] = field(default_factory=lambda: [0.0, 0.15, 0.5, 1.0, 2.0])
    translation_cm: list[float] = field(default_factory=lambda: [0.0, 1.0, 3.0, 10.0])
    levels: str = "grid"  # "grid": every rotation x translation; "axes": two sweeps via today's
    seed: int = 0  # of the perturbation draw (the same draw, scaled per level)
    # GPnP variants of the skew hypothesis, where the localizer has them (localize.gpnp_variants)
    gpnp_variants: list[str] = field(default_factory=lambda: ["all", "alone", "weighted"])
    gpnp_subsets: list[int] = field(default_factory=lambda: [2])

    def __post_init__(self) -> None:
        w = "ablation.calibration"
        for k, top in (("rotation_deg", 45.0), ("translation_cm", 100.0)):
            v = getattr(self, k)
            if not isinstance(v, (list, tuple)) or not v:
                raise InputError(f"must be a non-empty list of numbers, got {v!r}", f"{w}.{k}")
            vals = [positive(x, f"{w}.{k}", allow_zero=True) for x in v]
            if max(vals) > top or len(set(vals)) != len(vals):
                raise InputError(f"levels must be distinct and at most {top:g}, got {v!r}",
                                 f"{w}.{k}")
            setattr(self, k, [float(x) for x in vals])
        one_of(self.levels, ("grid", "axes"), f"{w}.levels")
        self.seed = positive(self.seed, f"{w}.seed", integer=True, allow_zero=True)
        for k in ("gpnp_variants", "gpnp_subsets"):
            if not isinstance(getattr(self, k), (list, tuple)):
                raise InputError("must be a list", f"{w}.{k}")
        from . import localize

        if hasattr(localize, "check_gpnp_conf"):  # the localizer's own check of the values
            localize.check_gpnp_conf({"gpnp_variants": self.gpnp_variants,
                                      "gpnp_subsets": self.gpnp_subsets}, w)


@dataclass
class TimeOffsetStudyConfig:
    """``[ablation.time_offset]``: the query drive re-rendered with its cameras captured
    ``offsets_ms`` apart (FL at t, FR t + d, SL t + 2d, SR t + 3d), localized with the offsets
    known (interpolated) and ignored (simultaneous); synthetic data only."""

    offsets_ms: list[float] = field(default_factory=lambda: [0.0, 10.0, 30.0, 60.0])
    frame_step: int = 1  # every k-th query frame re-rendered and localized (1: all)

    def __post_init__(self) -> None:
        self.frame_step = positive(self.frame_step, "ablation.time_offset.frame_step",
                                   integer=True)
        w = "ablation.time_offset.offsets_ms"
        v = self.offsets_ms
        if not isinstance(v, (list, tuple)) or not v:
            raise InputError(f"must be a non-empty list of numbers, got {v!r}", w)
        vals = [positive(x, w, allow_zero=True) for x in v]
        if max(vals) > 300.0 or len(set(vals)) != len(vals):
            raise InputError(f"offsets must be distinct and at most 300 ms, got {v!r}", w)
        self.offsets_ms = [float(x) for x in vals]

@dataclass
class AblationConfig:
    """``[ablation]`` as a table: ``selection`` (today's ``ablation = true``: the selection's
    sensitivity to p, h, x_max), the ``calibration`` and the ``time_offset`` studies."""

    selection: bool = True
    calibration: CalibrationStudyConfig | None = None
    time_offset: TimeOffsetStudyConfig | None = None

    def __post_init__(self) -> None:
        boolean(self.selection, "ablation.selection")


def ablation_setting(v) -> bool | AblationConfig:
    """``ablation``: true / false, or a table (:class:`AblationConfig`)."""
    if isinstance(v, AblationConfig):
        return v
    if isinstance(v, dict):  # run.json writes an absent study as null
        return _build(AblationConfig, {k: x for k, x in v.items() if x is not None}, "ablation")
    return boolean(v, "ablation")


@dataclass
class ExperimentConfig:
    name: str = "placecam experiment"
    # the base seed: read from a configuration (config_from_dict), the default of each seed of
    # SEED_KEYS the configuration does not set itself; ExperimentConfig(seed=...) in Python
    # sets no other seed (it is recorded in run.json only)
    seed: int = 0
    workers: int = 2
    executor: str = "local"  # "local" (a process pool of ``workers``) or "dask"
    scheduler: str | None = None  # dask: "tcp://host:8786"; None: a LocalCluster of ``workers``
    error_frame: str = "rig"  # errors of the vehicle (rig) pose, or of each camera's own
    ablation: bool | AblationConfig = True  # or [ablation] (AblationConfig)
    data: DataConfig = field(default_factory=DataConfig)
    features: dict = field(default_factory=dict)
    mapping: dict = field(default_factory=dict)
    localize: dict = field(default_factory=dict)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    evaluate: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        self.workers = positive(self.workers, "workers", integer=True)
        self.seed = positive(self.seed, "seed", integer=True, allow_zero=True)
        from .utils.executor import executor_spec

        executor_spec(self.executor, self.scheduler, self.workers)
        self.ablation = ablation_setting(self.ablation)
        one_of(self.error_frame, ("rig", "camera"), "error_frame")
        for k in ("features", "mapping", "localize"):
            if not isinstance(getattr(self, k), dict):
                raise InputError("must be a table of options", k)

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def selection_ablation(self) -> bool:
        """Whether the selection's ablation (p, h, x_max) runs."""
        a = self.ablation
        return a.selection if isinstance(a, AblationConfig) else bool(a)

    @property
    def time_offset_study(self) -> TimeOffsetStudyConfig | None:
        """The ``[ablation.time_offset]`` study, if configured."""
        a = self.ablation
        return a.time_offset if isinstance(a, AblationConfig) else None

    @property
    def calibration_study(self) -> CalibrationStudyConfig | None:
        """The ``[ablation.calibration]`` study, if configured."""
        a = self.ablation
        return a.calibration if isinstance(a, AblationConfig) else None


def _build(cls, d: dict, where: str):
    if not isinstance(d, dict):
        raise InputError(f"[{where}] must be a table", None)
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(d) - set(known))
    if unknown:
        raise InputError(f"unknown keys {unknown} in [{where}]; known: {sorted(known)}")
    kwargs = {}
    for k, v in d.items():
        sub = _SUBCONFIGS.get((cls, k))
        kwargs[k] = _build(sub, v, f"{where}.{k}" if where else k) if sub else v
    return cls(**kwargs)


_SUBCONFIGS = {
    (ExperimentConfig, "data"): DataConfig,
    (ExperimentConfig, "selection"): SelectionConfig,
    (ExperimentConfig, "evaluate"): EvalConfig,
    (SelectionConfig, "places"): PlaceConfig,
    (SelectionConfig, "cost"): CostConfig,
    (AblationConfig, "calibration"): CalibrationStudyConfig,
    (AblationConfig, "time_offset"): TimeOffsetStudyConfig,
}


# Keys of earlier releases, still read (with a warning) for one release: old -> new.
DEPRECATED_KEYS = {"frame": "error_frame"}


def _renamed(d: dict, source: str) -> dict:
    d = dict(d)
    for old, new in DEPRECATED_KEYS.items():
        if old in d:
            warnings.warn(f"{source}: key {old!r} is deprecated; use {new!r}", FutureWarning,
                          stacklevel=3)
            if new in d:
                raise InputError(f"both {old!r} (deprecated) and {new!r} are given", source)
            d[new] = d.pop(old)
    return d


# The seeds the top-level ``seed`` is the default of (a seed set on its own wins): data.seed
# with source = 'synth' only, ablation.calibration.seed where that study is configured.
SEED_KEYS = ("data.seed", "selection.cost.seed", "evaluate.seed", "ablation.calibration.seed",
             "mapping.seed", "localize.pnp.seed", "localize.gpnp.seed", "localize.retrieval.seed")


def _subtable(d: dict, names: list[str], create: bool) -> dict | None:
    """The table ``d[names[0]][names[1]]...``, created where absent with ``create``; None where
    a value on the way is not a table (the configuration's check names it) or is absent."""
    for n in names:
        if n not in d and create:
            d[n] = {}
        d = d.get(n)
        if not isinstance(d, dict):
            return None
    return d


def _with_base_seed(d: dict) -> dict:
    """``d`` with its top-level ``seed`` (when given) set as each seed of :data:`SEED_KEYS`
    that it does not set itself; without ``seed`` or with 0, ``d`` as it is (every seed its
    default, 0)."""
    if "seed" not in d:
        return d
    seed = positive(d["seed"], "seed", integer=True, allow_zero=True)
    if seed == 0:  # every seed's default: nothing to set (and run.json's record reads back)
        return d
    d = copy.deepcopy(d)
    data = d.get("data")
    for key in SEED_KEYS:
        *names, leaf = key.split(".")
        if key == "data.seed" and isinstance(data, dict) and data.get("source",
                                                                      "synth") != "synth":
            continue
        table = _subtable(d, names, create=names[0] != "ablation")
        if table is not None:
            table.setdefault(leaf, seed)
    return d


def _check_stage_options(conf: ExperimentConfig) -> None:
    """The free-form stage tables, merged over their defaults now: a typo fails before work."""
    from . import features, localize, mapping
    from .localization.pnp import ESTIMATORS
    from .localization.priors import DEPRECATED_MODES, PRIOR_MODES
    from .utils.conf import merge_conf
    from .utils.validate import one_of, positive

    feats = features.resolve_conf(conf.features or None)  # the extractor, its extra
    mp = merge_conf(mapping.default_conf, conf.mapping, "mapping")
    loc = merge_conf(localize.default_conf, conf.localize, "localize")
    from .localization.matching import check_matcher

    check_matcher(mp["matcher"], feats["extractor"], "mapping.matcher")
    check_matcher(loc["matcher"], feats["extractor"], "localize.matcher")
    one_of(DEPRECATED_MODES.get(loc["prior"], loc["prior"]), PRIOR_MODES, "localize.prior")
    positive(loc["time_tolerance_us"], "localize.time_tolerance_us", integer=True, allow_zero=True)
    for k in ("pnp", "gpnp"):
        one_of(loc[k]["estimator"], ESTIMATORS, f"localize.{k}.estimator")
    localize.check_gpnp_conf(loc)  # gpnp_variants, gpnp_subsets


def config_from_dict(d: dict, source: str = "<config>") -> ExperimentConfig:
    """An :class:`ExperimentConfig` from a parsed TOML table, checked in full."""
    d = _renamed(d, source)
    try:
        conf = _build(ExperimentConfig, _with_base_seed(d), "")
    except InputError as exc:
        raise InputError(str(exc), source) from exc
    except TypeError as exc:
        raise InputError(f"bad configuration: {exc}", source) from exc
    if conf.evaluate.thresholds:
        conf.evaluate.thresholds = [tuple(t) for t in conf.evaluate.thresholds]
    if conf.data.source == "kapture":
        for t in ("mapping", "training", "query"):
            if not getattr(conf.data, t):
                raise InputError(f"data.{t} (a kapture folder) is required with source = 'kapture'", source)
    try:
        _check_stage_options(conf)
    except InputError as exc:
        raise InputError(str(exc), source) from exc
    return conf


def load_config(path: str | Path) -> ExperimentConfig:
    """Read an experiment TOML; relative dataset paths are taken relative to the file."""
    path = Path(path)
    if not path.exists():
        raise InputError("configuration file not found", path)
    try:
        d = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", path) from exc
    conf = config_from_dict(d, str(path))
    for t in ("mapping", "training", "query", "query_timegap", "logs"):
        v = getattr(conf.data, t)
        if v and not Path(v).is_absolute():
            setattr(conf.data, t, str((path.parent / v).resolve()))
    return conf


def preset(name: str) -> ExperimentConfig:
    """A packaged configuration (``tiny``, ``demo``, ``paper``, ``calibration``, ...); a fleet
    preset (``fleet_tiny``, ``fleet``) is read by :func:`placecam.fleet.run.load_fleet_config`."""
    pkg = resources.files("placecam.configs")
    names = sorted(f.name[:-5] for f in pkg.iterdir() if f.name.endswith(".toml"))
    res = pkg.joinpath(f"{name}.toml")
    if not res.is_file():
        raise InputError(f"unknown preset {name!r} (known: {', '.join(names)})")
    d = tomllib.loads(res.read_text())
    if "fleet" in d:
        raise InputError(f"{name!r} is a fleet experiment: read it with "
                         "placecam.fleet.run.load_fleet_config", f"preset {name}")
    return config_from_dict(d, f"preset {name}")


def as_plain(obj):
    """Dataclasses -> dicts, tuples -> lists (for hashing and run.json)."""
    if is_dataclass(obj):
        return as_plain(asdict(obj))
    if isinstance(obj, dict):
        return {k: as_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [as_plain(v) for v in obj]
    return obj
