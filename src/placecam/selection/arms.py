"""Arms: the configurations a selection can choose per place, beyond one camera (issue #17).

An **arm** is any value of a results table's ``camera`` column: a single camera (``FL``),
GPnP over all cameras (``gpnp``) or one of its variants (``gpnp_alone``, ``gpnp_weighted``),
GPnP over a camera subset (``gpnp-FL-SL``, :func:`arm_name`), and any of these localized
with other settings and merged in under a label (``FL.kp1024``, :func:`merge_setting_results`).

Each arm has a **compute cost**: the cameras it localizes per frame (:func:`arm_cameras`) and
its measured seconds per frame (the median over frames of its rows' ``runtime_s``, which for a
GPnP row includes its cameras' own times). Results without a runtime (imported from another
localizer) give no seconds: :func:`arm_compute` refuses them unless the costs are given
(:func:`read_arm_costs`).

Per place, the arm selection chooses the arm minimizing ``expected cost + lambda x compute``
(compute in cameras localized or in seconds), or the cheapest arm whose expected cost is
within a budget (:func:`select_arms`). The expected costs are the selection's
(:mod:`placecam.selection.table`): with ``lambda = 0`` the choice is the dynamic policy
over the arms. Names are store-safe (:data:`ARM_NAME`) whenever the camera names are.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.results import (
    GPNP,
    GPNP_VARIANTS,
    SUBSET_PREFIX,
    subset_name,
)
from ..errors import InputError
from ..utils.validate import one_of, positive
from .cost import expected_cost
from .table import (
    Selection,
    SelectionConfig,
    choose_selection,
    gather_windows,
    slice_members,
    training_layout,
)

ARM_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")  # the store's names
ALL_CAMERA_ARMS = tuple(GPNP_VARIANTS.values())  # gpnp, gpnp_alone, gpnp_weighted
SETTING_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")  # no ".": it ends an arm
COMPUTE_UNITS = ("cameras", "seconds")


def arm_name(cameras: list[str], all_cameras: list[str] | None = None) -> str:
    """The arm that localizes ``cameras``: the camera itself for one, ``gpnp`` for all of
    ``all_cameras``, else the GPnP subset ``gpnp-<sorted names joined by ->``."""
    cams = sorted(set(cameras))
    if not cams:
        raise InputError("an arm localizes at least one camera", "arms")
    if len(cams) == 1:
        return cams[0]
    if all_cameras is not None and set(cams) == set(all_cameras):
        return GPNP
    return subset_name(cams)


def _split_subset(rest: str, cameras: list[str]) -> list[list[str]]:
    """Every way to write ``rest`` as distinct cameras joined by "-" (in sorted order)."""
    if rest == "":
        return [[]]
    out = []
    for c in cameras:
        if rest == c or rest.startswith(c + "-"):
            for tail in _split_subset(rest[len(c) + 1:], cameras):
                if c not in tail:
                    out.append([c, *tail])
    return out


def _base_cameras(arm: str, cameras: list[str]) -> list[str] | None:
    if arm in cameras:
        return [arm]
    if arm in ALL_CAMERA_ARMS:
        return list(cameras)
    if arm.startswith(SUBSET_PREFIX):
        ways = _split_subset(arm[len(SUBSET_PREFIX):], sorted(cameras))
        if len(ways) > 1:
            raise InputError(f"arm {arm!r} reads as several camera subsets {ways}", "arms")
        return sorted(ways[0]) if ways and len(ways[0]) >= 2 else None
    return None


def arm_cameras(arm: str, cameras: list[str]) -> list[str]:
    """The cameras arm ``arm`` localizes per frame, of the rig's ``cameras``: a camera ->
    [it]; ``gpnp`` and its variants -> all; a subset -> its cameras; ``<arm>.<label>`` (a
    setting arm) -> those of ``<arm>``. An arm naming no camera of the rig is an error."""
    arm = str(arm)
    got = _base_cameras(arm, list(cameras))
    if got is None and "." in arm:
        base, label = arm.rsplit(".", 1)
        if SETTING_LABEL.match(label):
            got = _base_cameras(base, list(cameras))
    if got is None:
        raise InputError(f"arm {arm!r} is neither a camera ({', '.join(cameras)}), gpnp, a GPnP "
                         f"variant, a subset {SUBSET_PREFIX}<cameras> nor <arm>.<label>: give "
                         "its compute cost explicitly", "arms", f"arm {arm}")
    return got


def merge_setting_results(runs: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """One results table of localization runs with other settings: each run's ``camera``
    values become ``<camera>.<label>`` (label = its key; the key "" keeps the names, for the
    base run). ``{"": base, "kp1024": run}`` gives arms FL, ..., FL.kp1024, gpnp.kp1024, ..."""
    parts = []
    for label, df in runs.items():
        if label != "" and not SETTING_LABEL.match(str(label)):
            raise InputError(f"a setting label is letters, digits, '_' and '-' (no '.'), at most "
                             f"64, got {label!r}", "runs", f"run {label!r}")
        d = df.copy()
        if label != "":
            d["camera"] = d["camera"].astype(str) + f".{label}"
        bad = [a for a in d["camera"].unique() if not ARM_NAME.match(str(a))]
        if bad:
            raise InputError(f"arm {bad[0]!r} is not a store-safe name {ARM_NAME.pattern}",
                             "runs", f"run {label!r}")
        parts.append(d)
    if not parts:
        raise InputError("no runs to merge", "runs")
    out = pd.concat(parts, ignore_index=True)
    dup = out.duplicated(["timestamp", "camera"])
    if dup.any():
        r = out[dup].iloc[0]
        raise InputError(f"arm {r['camera']} has two rows at timestamp {r['timestamp']}: two runs "
                         "with the same label", "runs")
    return out


class GivenCosts(dict):
    """The costs of :func:`read_arm_costs` ({arm: {column: value}}), with the file they came
    from and each arm's row there, for the errors of :func:`check_given_costs`."""

    def __init__(self, costs: dict, path: str | Path = "costs", rows: dict | None = None):
        super().__init__(costs)
        self.path = str(path)
        self.rows = dict(rows or {})


def read_arm_costs(path: str | Path) -> GivenCosts:
    """Compute costs given by the user: a CSV with ``arm`` and ``cameras_localized`` and/or
    ``seconds_per_frame`` per row -> {arm: {column: value}}; an arm on two rows is an error."""
    from ..utils.fileio import read_table

    df = read_table(path)
    if "arm" not in df.columns or not {"cameras_localized", "seconds_per_frame"} & set(df.columns):
        raise InputError("an arm costs table has columns arm and cameras_localized and/or "
                         f"seconds_per_frame, got {list(df.columns)}", path)
    out: dict[str, dict[str, float]] = {}
    rows: dict[str, int] = {}
    for i, r in enumerate(df.to_dict("records")):
        arm = str(r["arm"])
        if arm in rows:
            raise InputError(f"arm {arm!r} is also on row {rows[arm]}: one row per arm", path,
                             f"row {i}")
        vals = {}
        for c in ("cameras_localized", "seconds_per_frame"):
            v = r.get(c)
            if v is None or (isinstance(v, float) and np.isnan(v)):
                continue
            try:
                vals[c] = float(positive(v, c, allow_zero=c == "seconds_per_frame"))
            except InputError as exc:
                raise InputError(str(exc), path, f"row {i}") from exc
        out[arm], rows[arm] = vals, i
    return GivenCosts(out, path, rows)


def check_given_costs(costs: dict | None, present: list[str]) -> None:
    """Every arm of the given costs is an arm of the results (a misspelt name would be
    ignored): else an error naming the costs file and the row."""
    unknown = [a for a in (costs or {}) if a not in set(present)]
    if unknown:
        a = unknown[0]
        path = getattr(costs, "path", "costs")
        row = getattr(costs, "rows", {}).get(a)
        raise InputError(f"arm {a!r} is not an arm of the training results "
                         f"({', '.join(present)})", path, None if row is None else f"row {row}")


def _measured_seconds(results: pd.DataFrame) -> pd.Series:
    """Median over frames of each arm's finite ``runtime_s`` (NaN: none measured)."""
    rt = pd.to_numeric(results["runtime_s"], errors="coerce") if "runtime_s" in results else (
        pd.Series(np.nan, index=results.index))
    ok = np.isfinite(rt.to_numpy(float))
    med = rt[ok].groupby(results.loc[ok, "camera"].astype(str)).median()
    return med.reindex(sorted(results["camera"].astype(str).unique()))


def arm_compute(results: pd.DataFrame, cameras: list[str],
                costs: dict[str, dict[str, float]] | None = None,
                require: tuple[str, ...] = ("cameras_localized", "seconds_per_frame"),
                arms: list[str] | None = None) -> pd.DataFrame:
    """One row per arm (default: every ``camera`` value of ``results``): arm,
    cameras_localized, seconds_per_frame. ``costs`` (:func:`read_arm_costs`) override what is
    derived (cameras from the name, seconds measured); a cost in ``require`` that is neither
    derived nor given is an error naming the arm."""
    costs = costs or {}
    secs = _measured_seconds(results)
    rows = []
    for a in arms if arms is not None else list(secs.index):
        given = costs.get(a, {})
        n = given.get("cameras_localized")
        if n is None:
            try:
                n = float(len(arm_cameras(a, cameras)))
            except InputError:
                if "cameras_localized" in require:
                    raise
                n = np.nan
        sec = given.get("seconds_per_frame", secs.get(a, np.nan))
        if "seconds_per_frame" in require and not np.isfinite(sec):
            raise InputError(f"arm {a} has no compute cost: its rows have no runtime_s (all NaN, "
                             "as in results imported from another localizer); give the arms' "
                             "costs (a CSV: arm, seconds_per_frame) or measure compute in "
                             "cameras", "results", f"arm {a}")
        rows.append({"arm": a, "cameras_localized": n, "seconds_per_frame": float(sec)})
    return pd.DataFrame(rows, columns=["arm", "cameras_localized", "seconds_per_frame"])


@dataclass
class ArmConfig:
    """How the arm of each place is chosen: ``lam`` weighs compute (``compute``: "cameras"
    localized or "seconds" per frame) against the expected cost; with ``budget`` the cheapest
    arm whose expected cost is at most the budget is chosen instead (the lowest-cost arm where
    none is within it). ``arms``: the arms considered (default: every one in the results)."""

    lam: float = 0.0
    compute: str = "cameras"
    budget: float | None = None
    arms: list[str] | None = None
    selection: SelectionConfig = field(default_factory=SelectionConfig)

    def __post_init__(self) -> None:
        self.lam = positive(self.lam, "arms.lambda", allow_zero=True)
        one_of(self.compute, COMPUTE_UNITS, "arms.compute")
        if self.budget is not None:
            self.budget = positive(self.budget, "arms.budget", allow_zero=True)
        if self.arms is not None and not self.arms:
            raise InputError("name at least one arm", "arms.arms")

    @property
    def compute_column(self) -> str:
        return "cameras_localized" if self.compute == "cameras" else "seconds_per_frame"


@dataclass
class ArmSelection:
    """The chosen arm per place (``selection.table["chosen_camera"]``, its ``cameras`` the
    arms, ``cost_<arm>`` the expected costs), the arms' compute and how it was chosen."""

    selection: Selection
    compute: pd.DataFrame
    conf: ArmConfig
    cameras: list[str]

    @property
    def arms(self) -> list[str]:
        return self.selection.cameras

    def arm_of_frames(self, prior_xyz: np.ndarray) -> np.ndarray:
        """The arm of each coarse position [N x 3] (its place's; the route-wide arm off it)."""
        return np.array(self.selection.chosen_for(prior_xyz), dtype=object)


def _objective(cost: np.ndarray, n: np.ndarray, compute: np.ndarray, conf: ArmConfig,
               min_samples: int) -> np.ndarray:
    """What the selection minimizes per window and arm (NaN: not eligible): expected cost +
    lambda x compute, or in budget mode an integer key ranking the arms within the budget by
    compute then cost, before the others by cost."""
    ok = (n >= min_samples) & np.isfinite(cost)
    if conf.budget is None:
        return np.where(ok, cost + conf.lam * compute[None, :], np.nan)
    A = cost.shape[1]
    c = np.where(ok, cost, np.inf)
    cost_rank = np.argsort(np.argsort(c, axis=1, kind="stable"), axis=1).astype(float)
    comp_rank = np.unique(compute, return_inverse=True)[1].astype(float)[None, :]
    within = ok & (cost <= conf.budget)
    key = np.where(within, comp_rank * A + cost_rank, 2.0 * A * A + cost_rank)
    return np.where(ok, key, np.nan)


@dataclass
class ArmCosts:
    """Expected costs and sample counts of every arm per place [P x A], slice [L x A] and
    over the whole route [A], with the training layout they come from: computed once, then
    any lambda or budget is a cheap choice (:func:`choose_arms`)."""

    arms: list[str]
    cameras: list[str]
    compute: pd.DataFrame
    layout: object  # table.TrainingLayout
    place: tuple[np.ndarray, np.ndarray]
    slices: tuple[np.ndarray, np.ndarray]
    route: tuple[np.ndarray, np.ndarray]
    selection_conf: SelectionConfig


def arm_costs(train_results: pd.DataFrame, train_frames: pd.DataFrame, cameras: list[str],
              arms: list[str] | None = None, conf: SelectionConfig | None = None,
              logs: pd.DataFrame | None = None, costs: dict[str, dict[str, float]] | None = None,
              require: tuple[str, ...] = ("cameras_localized",),
              source: str = "<training>") -> ArmCosts:
    """The expected costs of each arm (default: every ``camera`` value of the training
    results, which must hold every arm) and their compute (:func:`arm_compute`)."""
    conf = conf or SelectionConfig()
    present = sorted(set(train_results["camera"].astype(str)))
    arms = list(arms) if arms else present
    missing = sorted(set(arms) - set(present))
    if missing:
        raise InputError(f"arms {missing} have no row in the training results", source)
    check_given_costs(costs, present)
    comp = arm_compute(train_results, cameras, costs, require, arms)
    lay = training_layout(train_results, train_frames, arms, conf, logs, source)
    E = lay.errors
    out = []
    for x in (gather_windows(E, *lay.places.members(lay.s)),
              gather_windows(E, *slice_members(lay.segmentation, lay.s)), E.T[None]):
        out.append((expected_cost(x, conf.cost), (~np.isnan(x)).sum(axis=2)))
    return ArmCosts(arms, list(cameras), comp, lay, out[0], out[1],
                    (out[2][0][0], out[2][1][0]), conf)


def choose_arms(ac: ArmCosts, conf: ArmConfig | None = None) -> ArmSelection:
    """The arm of each place: the lowest ``expected cost + lambda x compute`` (or the budget
    rule, :class:`ArmConfig`); a place without an eligible arm takes its slice's."""
    conf = conf or ArmConfig()
    col = conf.compute_column
    cvec = ac.compute[col].to_numpy(float)
    if not np.isfinite(cvec).all():
        a = ac.arms[int(np.flatnonzero(~np.isfinite(cvec))[0])]
        raise InputError(f"arm {a} has no {col}: give its compute cost explicitly, or measure "
                         f"compute in {'seconds' if conf.compute == 'cameras' else 'cameras'}",
                         "arms.compute", f"arm {a}")
    (pc, pn), (sc, sn), (rc, rn) = ac.place, ac.slices, ac.route
    ms = ac.selection_conf.min_samples
    lay = ac.layout
    sel = choose_selection(
        ac.arms, lay.places, lay.segmentation, ac.selection_conf,
        _objective(pc, pn, cvec, conf, ms), pn, _objective(sc, sn, cvec, conf, 1), sn,
        _objective(rc[None], rn[None], cvec, conf, 1)[0], rn)
    for j, a in enumerate(ac.arms):  # the table keeps the expected costs, not the objective
        sel.table[f"cost_{a}"] = pc[:, j]
    return ArmSelection(sel, ac.compute, conf, ac.cameras)


def select_arms(train_results: pd.DataFrame, train_frames: pd.DataFrame, cameras: list[str],
                conf: ArmConfig | None = None, logs: pd.DataFrame | None = None,
                costs: dict[str, dict[str, float]] | None = None,
                source: str = "<training>") -> ArmSelection:
    """The arm of each place from training results holding every arm (``cameras``: the
    rig's cameras; ``costs``: compute costs given, :func:`arm_compute`)."""
    conf = conf or ArmConfig()
    ac = arm_costs(train_results, train_frames, cameras, conf.arms, conf.selection, logs, costs,
                   (conf.compute_column,), source)
    return choose_arms(ac, conf)


def rig_cameras(values) -> list[str]:
    """The single cameras among a results table's ``camera`` values: not a multi-camera row
    and not a setting arm ``<value>.<label>`` of another value."""
    from ..data.results import is_multi_camera

    vals = {str(v) for v in values}
    out = []
    for v in sorted(vals):
        base = v.rsplit(".", 1)[0] if "." in v else None
        setting = base is not None and SETTING_LABEL.match(v.rsplit(".", 1)[1]) and (
            base in vals or is_multi_camera(base))
        if not is_multi_camera(v) and not setting:
            out.append(v)
    return out
