"""Recall per log and per slice, slice failures and compute cost of each policy (Section V).

An image is recalled at (t, r) when t_err <= t and r_err <= r (inclusive, as
kapture-localization's ``kapture_evaluate.py``); a missing or failed estimate never is.
A slice fails at a tolerance when its recall is below that tolerance's failure threshold
(the paper: 30 % at 0.25 m, 50 % at 0.5 m, 70 % at 5 m).

A policy that is not applicable to the results (:func:`placecam.selection.policies.not_applicable`:
a query-time policy whose statistic the results lack, ``gpnp`` without gpnp rows) is never
scored: its recall and compute are NaN ("n/a" in the rendered tables) with the reason in
``Evaluation.notes``, and it has no per-frame, slice or failure rows. The summary says which
coarse prior served each traverse (the results' ``prior`` column; "unknown" without it).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .data.frames import sorted_with_ground_truth
from .data.results import FAILURE_RECALL, RECALL_THRESHOLDS
from .errors import InputError
from .selection.policies import (
    POLICY_NAMES,
    Choice,
    PolicyConfig,
    QueryContext,
    build_context,
    default_policies,
    not_applicable,
    run_policies,
)
from .selection.table import Selection
from .utils.fileio import write_table, write_text
from .utils.validate import positive

log = logging.getLogger(__name__)


@dataclass
class EvalConfig:
    """How query results are judged: tolerances, failure thresholds, and the policies run."""

    thresholds: list[tuple[float, float]] = field(default_factory=lambda: list(RECALL_THRESHOLDS))
    failure_recall: list[float] = field(default_factory=lambda: list(FAILURE_RECALL))
    policies: list[str] | None = None
    seed: int = 0  # seed of the random policy
    weak_cost: float = PolicyConfig.weak_cost  # hybrid: a place's cost this high is a weak prior
    min_inliers: int = PolicyConfig.min_inliers  # hybrid: fewer inliers trigger the fallback

    def __post_init__(self) -> None:
        w = "evaluate"
        self.thresholds = [_tolerance(t, f"{w}.thresholds") for t in self.thresholds]
        if len(self.failure_recall) != len(self.thresholds):
            raise InputError(f"{len(self.failure_recall)} values for "
                             f"{len(self.thresholds)} thresholds", f"{w}.failure_recall")
        for r in self.failure_recall:
            positive(r, f"{w}.failure_recall")
            if r > 1:
                raise InputError(f"is a fraction (0..1], got {r!r}", f"{w}.failure_recall")
        if self.policies is not None:
            unknown = [p for p in self.policies if p not in POLICY_NAMES]
            if unknown or not self.policies:
                raise InputError(f"unknown policies {unknown}; known: {', '.join(POLICY_NAMES)}",
                                 f"{w}.policies")
        self.seed = positive(self.seed, f"{w}.seed", integer=True, allow_zero=True)
        positive(self.weak_cost, f"{w}.weak_cost")
        self.min_inliers = positive(self.min_inliers, f"{w}.min_inliers", integer=True,
                                    allow_zero=True)

    def policy_config(self) -> PolicyConfig:
        """The policies' configuration: every option of :class:`PolicyConfig` comes from here."""
        return PolicyConfig(seed=self.seed, weak_cost=self.weak_cost,
                            min_inliers=self.min_inliers, thresholds=list(self.thresholds))


def _tolerance(t, option: str) -> tuple[float, float]:
    if not isinstance(t, (list, tuple)) or len(t) != 2:
        raise InputError(f"each threshold is [metres, degrees], got {t!r}", option)
    return positive(t[0], option), positive(t[1], option)


def threshold_label(t: float, r: float) -> str:
    ts = f"{t:g}".lstrip("0") if t < 1 else f"{t:g}"
    return f"{ts}m/{r:g}deg"


def recall_flags(t_err: np.ndarray, r_err: np.ndarray, thresholds) -> np.ndarray:
    """[N x T] booleans: recalled at each (t, r); NaN/inf errors are never recalled."""
    t_err = np.asarray(t_err, dtype=np.float64)
    r_err = np.asarray(r_err, dtype=np.float64)
    return np.stack([(t_err <= t) & (r_err <= r) for t, r in thresholds], axis=-1)


@dataclass
class Evaluation:
    per_frame: pd.DataFrame
    summary: pd.DataFrame  # policy x (log, threshold) recall in percent
    slices: pd.DataFrame
    failures: pd.DataFrame
    compute: pd.DataFrame
    conf: EvalConfig
    notes: dict[str, str] = field(default_factory=dict)  # policy -> why it is not applicable
    priors: pd.DataFrame = field(default_factory=lambda: served_priors(pd.DataFrame()))

    def save(self, out_dir: str | Path) -> dict[str, Path]:
        """Write summary.{md,csv,tex}, slices.csv, failures.csv, compute.csv, per_frame.parquet."""
        out = Path(out_dir)
        paths = {
            "summary_md": write_text(out / "summary.md", summary_markdown(self)),
            "summary_csv": write_table(summary_long(self), out / "summary.csv"),
            "summary_tex": write_text(out / "summary.tex", summary_latex(self)),
            "slices": write_table(self.slices, out / "slices.csv"),
            "failures": write_table(self.failures, out / "failures.csv"),
            "compute": write_table(self.compute, out / "compute.csv"),
            "per_frame": write_table(self.per_frame, out / "per_frame.parquet"),
        }
        return paths


def _choice_errors(ctx: QueryContext, ch: Choice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    C = len(ctx.cameras)
    rows = np.arange(len(ch.camera_idx))
    ci = np.clip(ch.camera_idx, 0, C - 1)
    t = np.where(ch.camera_idx == C, ctx.gpnp_t_err, ctx.t_err[rows, ci])
    r = np.where(ch.camera_idx == C, ctx.gpnp_r_err, ctx.r_err[rows, ci])
    none = ch.camera_idx < 0
    t = np.where(none | np.isnan(t), np.inf, t)
    r = np.where(none | np.isnan(r), np.inf, r)
    # Compute: a single-camera policy pays its camera; an all-camera policy pays every camera.
    run_all = ctx.runtime.sum(axis=1)
    run_one = np.where(ch.camera_idx >= 0, ctx.runtime[rows, ci], 0.0)
    sec = np.where(ch.n_localized > 1, run_all, run_one)
    # a gpnp row's runtime_s already holds its cameras' own times (frame.py); results from
    # elsewhere may have none (0 here), and then the cameras' times are what is known
    sec = np.where(ch.camera_idx == C, np.maximum(ctx.gpnp_runtime, run_all), sec)
    if ctx.arms:  # the other multi-camera rows (index C + 1 + k): their own runtime
        arm = ch.camera_idx > C
        k = np.clip(ch.camera_idx - C - 1, 0, len(ctx.arms) - 1)
        t = np.where(arm, ctx.arm_t_err[rows, k], t)
        r = np.where(arm, ctx.arm_r_err[rows, k], r)
        sec = np.where(arm, ctx.arm_runtime[rows, k], sec)
    return t, r, sec


def check_slices_on_route(selection: Selection, logs: str = "logs.csv") -> None:
    """Every slice of the selection lies on its route: a log (of ``logs``) that starts beyond
    the route's end, or ends more than 1 % (at least 1 m) beyond it, measures along another
    route; its slices would hold no frame and silently drop out of the tables."""
    L = selection.places.route.length_m
    tol = max(1.0, 0.01 * L)
    sl = selection.segmentation.slices
    bad = (sl["s_start_m"].to_numpy() >= L) | (sl["s_end_m"].to_numpy() > L + tol)
    if bad.any():
        r = sl.iloc[int(np.flatnonzero(bad)[0])]
        raise InputError(
            f"slice {int(r['slice_id'])} ({r['s_start_m']:.1f}..{r['s_end_m']:.1f} m) lies beyond "
            f"the end of the selection's route ({L:.1f} m): the logs must measure s_start_m, "
            "s_end_m along the training route", logs, f"log {r['log']!r}")


def _on_route(selection: Selection, s: np.ndarray, d: np.ndarray, slice_id: np.ndarray,
              source: str) -> np.ndarray:
    """Which query frames are on the selection's route (near it and in a slice): an error when
    none is, a warning with the share when only some are."""
    max_off = selection.config.places.max_offroute_m
    near = d <= max_off
    on_route = (slice_id >= 0) & near
    n = len(on_route)
    if not near.any():
        raise InputError(f"no query frame lies on the selection's route ({n} frames, nearest "
                         f"{np.nanmin(d):.1f} m away; max_offroute_m = {max_off:g})", source)
    if not on_route.any():
        sl = selection.segmentation.slices
        raise InputError(
            f"no query frame lies in a slice of the selection ({int(near.sum())} of {n} frames "
            f"near the route, at s = {np.nanmin(s[near]):.1f}..{np.nanmax(s[near]):.1f} m; the "
            f"slices cover {sl['s_start_m'].min():.1f}..{sl['s_end_m'].max():.1f} m)", source)
    if not on_route.all():
        k = int(on_route.sum())
        log.warning("%s: %d of %d query frames (%.1f %%) lie on the selection's route; the "
                    "others are left out of the tables", source, k, n, 100.0 * k / n)
    return on_route


def _warn_unplaced(ctx: QueryContext, on_route: np.ndarray, selection: Selection,
                   source: str) -> None:
    """A warning with the share of on-route query frames whose prior gives no place."""
    k, n = int((ctx.place_idx[on_route] < 0).sum()), int(on_route.sum())
    if k:
        log.warning("%s: %d of %d query frames (%.1f %%) have no place (prior missing or more "
                    "than max_offroute_m = %g m from the route): the per-place policies give "
                    "them the route-wide static camera", source, k, n, 100.0 * k / n,
                    selection.config.places.max_offroute_m)


def _per_frame_table(ctx: QueryContext, choices: dict, conf: EvalConfig, slice_id, on_route,
                     s, seg: pd.DataFrame) -> pd.DataFrame:
    """One row per policy and frame: the camera it uses, its errors and recall flags."""
    cam_names = np.array([*ctx.cameras, "gpnp", *ctx.arms, ""], dtype=object)
    parts = []
    for name, ch in choices.items():
        t, r, sec = _choice_errors(ctx, ch)
        flags = recall_flags(t, r, conf.thresholds)
        cam = cam_names[ch.camera_idx]  # index -1 (no choice) picks the trailing ""
        df = pd.DataFrame({
            "policy": name, "timestamp": ctx.timestamps, "slice_id": slice_id, "on_route": on_route,
            "s_m": s, "place_id": ctx.place_idx, "camera": cam, "t_err_m": t, "r_err_deg": r,
            "n_localized": ch.n_localized, "seconds": sec,
        })
        for j in range(len(conf.thresholds)):
            df[f"recalled_{j}"] = flags[:, j]
        parts.append(df)
    per_frame = pd.concat(parts, ignore_index=True)
    log_of_slice = np.array([*seg["log"].reindex(np.arange(len(seg))).to_numpy(), ""], dtype=object)
    per_frame["log"] = log_of_slice[per_frame["slice_id"].to_numpy()]
    return per_frame


def _summary_table(pf: pd.DataFrame, selection: Selection, names: list[str],
                   labels: list[str]) -> pd.DataFrame:
    """Table I: recall (%) of each policy per (log, threshold), and over all logs."""
    rec_cols = [f"recalled_{j}" for j in range(len(labels))]
    by_log = pf.groupby(["policy", "log"], sort=False)[rec_cols].mean() * 100.0
    overall = pf.groupby("policy", sort=False)[rec_cols].mean() * 100.0
    overall["log"] = "All"
    overall = overall.reset_index().set_index(["policy", "log"])
    allrec = pd.concat([by_log, overall])
    allrec.columns = labels
    summary = allrec.stack().unstack(["log"]).unstack()  # policy x (log, threshold)
    log_order = list(dict.fromkeys(selection.segmentation.slices["log"])) + ["All"]
    log_order = [lg for lg in log_order if lg in summary.columns.get_level_values(0)]
    summary = summary.reindex(columns=pd.MultiIndex.from_product([log_order, labels]))
    return summary.reindex([n for n in names])


def _slice_table(pf: pd.DataFrame, seg: pd.DataFrame, conf: EvalConfig, n: int) -> pd.DataFrame:
    """Recall per policy and slice, and whether the slice failed at each tolerance."""
    rec_cols = [f"recalled_{j}" for j in range(n)]
    sl = pf.groupby(["policy", "slice_id"], sort=False)[rec_cols].mean().reset_index()
    sl["n_frames"] = pf.groupby(["policy", "slice_id"], sort=False).size().to_numpy()
    sl = sl.join(seg[["log", "env", "s_start_m", "s_end_m"]], on="slice_id")
    for j in range(n):
        sl = sl.rename(columns={f"recalled_{j}": f"recall_{j}"})
        sl[f"failed_{j}"] = sl[f"recall_{j}"] < conf.failure_recall[j]
    sl["length_km"] = (sl["s_end_m"] - sl["s_start_m"]) / 1000.0
    return sl


def _failure_table(sl: pd.DataFrame, names: list[str], conf: EvalConfig) -> pd.DataFrame:
    """Failed slices (count, share, km) per policy and tolerance."""
    frows = []
    for name in names:
        x = sl[sl["policy"] == name]
        for j, (t, r) in enumerate(conf.thresholds):
            nf = int(x[f"failed_{j}"].sum())
            frows.append({
                "policy": name, "tolerance_m": t, "tolerance_deg": r,
                "failure_recall": conf.failure_recall[j], "failed_slices": nf,
                "total_slices": len(x), "percent": 100.0 * nf / max(len(x), 1),
                "km_failed": float(x.loc[x[f"failed_{j}"], "length_km"].sum()),
            })
    return pd.DataFrame(frows)


def evaluate(
    results: pd.DataFrame, frames: pd.DataFrame, selection: Selection,
    conf: EvalConfig | None = None, source: str = "<query>", frames_source: str | None = None,
) -> Evaluation:
    """Run every policy on the query results and tabulate recall, failures and compute.

    ``source`` names the results in messages, ``frames_source`` the frames (default: source).
    No query frame on the selection's route is an error; some off it, a warning.
    """
    conf = conf or EvalConfig()
    frames, gt = sorted_with_ground_truth(frames, frames_source or source, "query")
    check_slices_on_route(selection)
    s, d = selection.places.route.project(gt)
    slice_id = selection.segmentation.slice_of(s)
    on_route = _on_route(selection, s, d, slice_id, frames_source or source)
    pconf = conf.policy_config()
    ctx = build_context(results, frames, selection, pconf, source)
    _warn_unplaced(ctx, on_route, selection, frames_source or source)
    names = conf.policies or default_policies(ctx)
    notes = not_applicable(ctx, names)
    choices = run_policies(ctx, names)
    if not choices:
        raise InputError("no policy is applicable to these results: " + "; ".join(
            f"{n}: {why}" for n, why in notes.items()), "evaluate.policies")
    seg = selection.segmentation.slices.set_index("slice_id")
    labels = [threshold_label(t, r) for t, r in conf.thresholds]

    per_frame = _per_frame_table(ctx, choices, conf, slice_id, on_route, s, seg)
    pf = per_frame[per_frame["on_route"]]
    summary = _summary_table(pf, selection, names, labels)
    sl = _slice_table(pf, seg, conf, len(labels))
    failures = _failure_table(sl, list(choices), conf)
    comp = _compute_table(pf, names, notes, ctx.known.get("runtime_s", True))
    return Evaluation(per_frame, summary, sl, failures, comp, conf, notes, served_priors(results))


def _compute_table(pf: pd.DataFrame, names: list[str], notes: dict[str, str],
                   runtime_known: bool) -> pd.DataFrame:
    """Cameras localized and seconds per frame of each policy; NaN where not applicable (and
    seconds NaN where the results have no runtime), the reason in ``note``."""
    comp = pf.groupby("policy", sort=False).agg(
        cameras_per_frame=("n_localized", "mean"), seconds_per_frame=("seconds", "mean"),
        frames=("timestamp", "size"),
    ).reindex(names).reset_index()
    comp["name"] = comp["policy"].map(POLICY_NAMES)
    comp["note"] = [notes.get(p, "") for p in comp["policy"]]
    if not runtime_known:
        comp["seconds_per_frame"] = np.nan
        comp.loc[comp["note"] == "", "note"] = "the results have no runtime_s"
    return comp


def served_priors(results: pd.DataFrame) -> pd.DataFrame:
    """Which coarse prior served each traverse: rows of (traverse, prior, rows) from the
    results' ``prior`` column; "unknown" where the column is absent or a value is empty."""
    n = len(results)
    trav = results["traverse"].astype(str) if "traverse" in results.columns else pd.Series([""] * n)
    prior = results["prior"] if "prior" in results.columns else pd.Series([None] * n, dtype=object)
    prior = prior.astype(object)
    empty = prior.isna().to_numpy() | (prior.astype(str).str.strip() == "").to_numpy()
    prior = np.where(empty, "unknown", prior.astype(str).to_numpy())
    df = pd.DataFrame({"traverse": trav.to_numpy(), "prior": prior})
    return df.groupby(["traverse", "prior"]).size().rename("rows").reset_index()


def prior_text(priors: pd.DataFrame) -> str:
    """The served priors in words: ``gnss``, ``gnss (95 rows), oracle (5 rows)``, and
    ``<traverse>: ...; ...`` for several traverses ("unknown" for none)."""
    many = priors["traverse"].nunique() > 1
    parts = []
    for trav, g in priors.groupby("traverse", sort=False):
        text = (g["prior"].iloc[0] if len(g) == 1 else
                ", ".join(f"{r.prior} ({r.rows} rows)" for r in g.itertuples()))
        parts.append(f"{trav}: {text}" if many else text)
    return "; ".join(parts) or "unknown"


def camera_recall(ev: Evaluation, results: pd.DataFrame, threshold: int = 0) -> pd.DataFrame:
    """Recall in % of each camera on its own, per log (rows) and camera (columns), at the
    ``threshold``-th tolerance of ``ev``: how hard each log is for each camera, the figure a
    synthetic world is calibrated with. ``results``: the query results table ``ev`` came from.
    Frames on the route only; a failed row, or no row at all, counts as a miss."""
    pf = ev.per_frame[ev.per_frame["on_route"]].drop_duplicates("timestamp")[["timestamp", "log"]]
    from .data.results import is_multi_camera

    single = results[~results["camera"].map(is_multi_camera)]  # not gpnp, a variant or subset
    t, r = ev.conf.thresholds[threshold]
    ok = recall_flags(single["t_err_m"].to_numpy(), single["r_err_deg"].to_numpy(), [(t, r)])[:, 0]
    grid = (single[["timestamp", "camera"]].assign(ok=ok)
            .pivot_table(index="timestamp", columns="camera", values="ok", aggfunc="max")
            .reindex(pf["timestamp"].to_numpy()).fillna(False).astype(bool))
    grid.index = pf["log"].to_numpy()
    out = grid.groupby(level=0, sort=False).mean() * 100.0
    out.loc["All"] = grid.mean() * 100.0
    out.index.name, out.columns.name = "log", None
    return out


def summary_long(ev: Evaluation) -> pd.DataFrame:
    """The summary as a long table: policy, name, log, threshold, recall_percent."""
    s = ev.summary.stack(level=[0, 1], future_stack=True).rename("recall_percent").reset_index()
    s.columns = ["policy", "log", "threshold", "recall_percent"]
    s.insert(1, "name", s["policy"].map(POLICY_NAMES))
    s["prior"] = prior_text(ev.priors)
    s["note"] = [ev.notes.get(p, "") for p in s["policy"]]
    return s


def _fmt(v: float, na: bool = False) -> str:
    if na:
        return "n/a"
    return "-" if not np.isfinite(v) else f"{v:.1f}"


def unplaced_note(per_frame: pd.DataFrame, max_offroute_m: float | None = None) -> str | None:
    """The on-route query frames that have no place (their coarse prior missing, or farther
    than ``max_offroute_m`` from the route in x, y), in words; None when every frame has one.
    The per-place policies give such a frame the route-wide static camera."""
    pf = per_frame[per_frame["on_route"]].drop_duplicates("timestamp")
    k, n = int((pf["place_id"] < 0).sum()), len(pf)
    if not k:
        return None
    far = "" if max_offroute_m is None else f" (max_offroute_m = {max_offroute_m:g})"
    return (f"Frames without a place: {k} of {n} ({100.0 * k / n:.1f} %), their prior missing or "
            f"off the route{far}: the per-place policies give them the route-wide static "
            "camera.")


def _notes_lines(ev: Evaluation) -> list[str]:
    """The coarse prior that served, the frames without a place, and why each not-applicable
    policy is not scored."""
    lines = [f"Coarse prior: {prior_text(ev.priors)}."]
    lines += [x for x in (unplaced_note(ev.per_frame),) if x]
    lines += [f"n/a: {POLICY_NAMES.get(p, p)}: {why}." for p, why in ev.notes.items()]
    return lines


def summary_markdown(ev: Evaluation) -> str:
    """Table I layout: rows policies, columns log x threshold (recall %); then the prior
    that served and the not-applicable policies ("n/a") with their reasons."""
    cols = list(ev.summary.columns)
    head = "| Method | " + " | ".join(f"{lg} {th}" for lg, th in cols) + " |"
    sep = "|---|" + "---:|" * len(cols)
    lines = [head, sep]
    for pol, row in ev.summary.iterrows():
        na = pol in ev.notes
        lines.append(f"| {POLICY_NAMES.get(pol, pol)} | " + " | ".join(_fmt(v, na) for v in row) + " |")
    return "\n".join([*lines, "", *_notes_lines(ev)]) + "\n"


def summary_latex(ev: Evaluation) -> str:
    """Table I as a LaTeX tabular (booktabs), best value per column in bold."""
    logs = list(dict.fromkeys(ev.summary.columns.get_level_values(0)))
    ths = list(dict.fromkeys(ev.summary.columns.get_level_values(1)))
    ranked = ev.summary.drop(index=[p for p in ev.summary.index if p.startswith("oracle")], errors="ignore")
    best = ranked.max(axis=0)
    out = ["\\begin{tabular}{l|" + "|".join(["c" * len(ths)] * len(logs)) + "}", "\\toprule"]
    out.append("Method & " + " & ".join(f"\\multicolumn{{{len(ths)}}}{{c}}{{{lg}}}" for lg in logs) + " \\\\")
    tex_th = [th.replace("deg", "\\textdegree") for th in ths]
    out.append(" & " + " & ".join(tex_th * len(logs)) + " \\\\")
    out.append("\\midrule")
    for pol, row in ev.summary.iterrows():
        cells = []
        for col, v in row.items():
            s = _fmt(v, pol in ev.notes)
            if not pol.startswith("oracle") and np.isfinite(v) and np.isclose(v, best[col]):
                s = f"\\textbf{{{s}}}"
            cells.append(s)
        out.append(f"{POLICY_NAMES.get(pol, pol)} & " + " & ".join(cells) + " \\\\")
    out += ["\\bottomrule", "\\end{tabular}", *(f"% {line}" for line in _notes_lines(ev))]
    return "\n".join(out) + "\n"


def failures_markdown(ev: Evaluation) -> str:
    """Failed slices per policy (rows) and tolerance (columns): count/total and km of road."""
    f = ev.failures
    tols = list(dict.fromkeys(zip(f["tolerance_m"], f["failure_recall"])))
    head = "| Method | " + " | ".join(f"{t:g} m (recall < {100 * r:.0f} %)" for t, r in tols) + " |"
    lines = [head, "|---|" + "---:|" * len(tols)]
    groups = dict(list(f.groupby("policy", sort=False)))
    for pol in dict.fromkeys([*ev.summary.index, *groups]):
        if pol in groups:
            cells = [f"{r.failed_slices}/{r.total_slices} ({r.km_failed:.1f} km)"
                     for r in groups[pol].itertuples()]
        elif pol in ev.notes:  # not applicable: never scored
            cells = ["n/a"] * len(tols)
        else:
            continue
        lines.append(f"| {POLICY_NAMES.get(pol, pol)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ---- Arms beyond one camera (docs/selection.md, "Arms beyond one camera") ----------------

def _arm_frames(name: str, ctx: QueryContext, arm_sel, conf: EvalConfig, where: dict) -> pd.DataFrame:
    """The per-frame rows of one arm selection (the columns of :func:`_per_frame_table`):
    each frame's place's arm, its errors, the cameras it localizes and its own runtime."""
    from .selection.policies import policy_dynamic

    idx = policy_dynamic(ctx).camera_idx  # the chosen arm of the frame's place
    rows = np.arange(len(idx))
    ci = np.clip(idx, 0, len(ctx.cameras) - 1)
    t = np.where(idx >= 0, np.nan_to_num(ctx.t_err[rows, ci], nan=np.inf), np.inf)
    r = np.where(idx >= 0, np.nan_to_num(ctx.r_err[rows, ci], nan=np.inf), np.inf)
    comp = arm_sel.compute.set_index("arm").reindex(ctx.cameras)
    n_loc = np.where(idx >= 0, comp["cameras_localized"].to_numpy(float)[ci], 0.0)
    sec = np.where(idx >= 0, ctx.runtime[rows, ci], 0.0)
    flags = recall_flags(t, r, conf.thresholds)
    df = pd.DataFrame({
        "policy": name, "timestamp": ctx.timestamps, "slice_id": where["slice_id"],
        "on_route": where["on_route"], "s_m": where["s"], "place_id": ctx.place_idx,
        "camera": np.array([*ctx.cameras, ""], dtype=object)[idx], "t_err_m": t, "r_err_deg": r,
        "n_localized": n_loc, "seconds": sec,
    })
    for j in range(len(conf.thresholds)):
        df[f"recalled_{j}"] = flags[:, j]
    return df


def evaluate_arm_selections(results: pd.DataFrame, frames: pd.DataFrame, selections: dict,
                            conf: EvalConfig | None = None, source: str = "<query>",
                            frames_source: str | None = None) -> Evaluation:
    """Each arm selection (name -> :class:`placecam.selection.arms.ArmSelection`, all learned
    on one training route) on query results holding every arm: recall per log and tolerance,
    failed slices, and cameras localized and seconds per frame (``compute``)."""
    conf = conf or EvalConfig()
    if not selections:
        raise InputError("no arm selection to evaluate", "arms")
    frames, gt = sorted_with_ground_truth(frames, frames_source or source, "query")
    base = next(iter(selections.values())).selection
    check_slices_on_route(base)
    s, d = base.places.route.project(gt)
    slice_id = base.segmentation.slice_of(s)
    on_route = _on_route(base, s, d, slice_id, frames_source or source)
    where = {"slice_id": slice_id, "on_route": on_route, "s": s}
    parts = []
    for name, a in selections.items():
        missing = sorted(set(a.arms) - set(results["camera"].astype(str)))
        if missing:
            raise InputError(f"arms {missing} have no row in the query results", source)
        ctx = build_context(results, frames, a.selection, conf.policy_config(), source)
        parts.append(_arm_frames(name, ctx, a, conf, where))
    seg = base.segmentation.slices.set_index("slice_id")
    per_frame = pd.concat(parts, ignore_index=True)
    log_of_slice = np.array([*seg["log"].reindex(np.arange(len(seg))).to_numpy(), ""], dtype=object)
    per_frame["log"] = log_of_slice[per_frame["slice_id"].to_numpy()]
    pf = per_frame[per_frame["on_route"]]
    labels = [threshold_label(t, r) for t, r in conf.thresholds]
    names = list(selections)
    sl = _slice_table(pf, seg, conf, len(labels))
    comp = pf.groupby("policy", sort=False).agg(
        cameras_per_frame=("n_localized", "mean"), seconds_per_frame=("seconds", "mean"),
        frames=("timestamp", "size")).reindex(names).reset_index()
    return Evaluation(per_frame, _summary_table(pf, base, names, labels), sl,
                      _failure_table(sl, names, conf), comp, conf, {}, served_priors(results))


def recall_column(t: float, r: float) -> str:
    """The name of a recall column at tolerance (t m, r deg): ``recall_0.25_2``."""
    return f"recall_{t:g}_{r:g}"


def recall_and_failures(flags: np.ndarray, slice_id: np.ndarray, conf) -> dict:
    """The scores of one choice per frame, from its [N x T] recall flags (:func:`recall_flags`)
    and each frame's slice: per tolerance j, recall (%) over the frames
    (``recall_<t>_<r>``), the slices whose recall is below ``conf.failure_recall[j]``
    (``failed_slices_j``) and their share of the slices with frames
    (``failed_slices_percent_j``); and ``total_slices``. The rule of the failure table, for
    the replay and the studies that score many choices."""
    flags = np.asarray(flags, dtype=bool).reshape(len(slice_id), len(conf.thresholds))
    _, inv = np.unique(np.asarray(slice_id), return_inverse=True)
    n = int(inv.max()) + 1 if len(inv) else 0
    count = np.bincount(inv, minlength=n)
    rec, failed, share = {}, {}, {}
    for j, (t, r) in enumerate(conf.thresholds):
        rec[recall_column(t, r)] = 100.0 * float(flags[:, j].mean()) if len(flags) else np.nan
        fail = np.bincount(inv, weights=flags[:, j], minlength=n) / np.maximum(count, 1) \
            < conf.failure_recall[j]
        failed[f"failed_slices_{j}"] = int(fail.sum())
        share[f"failed_slices_percent_{j}"] = 100.0 * float(fail.sum()) / max(n, 1)
    return {**rec, **failed, **share, "total_slices": n}


def operating_points(ev: Evaluation, kind: str, lam: dict[str, float] | None = None) -> pd.DataFrame:
    """One row per scored policy (or arm selection) of ``ev``: kind, name, lambda, recall (%)
    over the route's frames per tolerance, failed slices (count and %) per tolerance, and
    cameras localized and seconds per frame."""
    pf = ev.per_frame[ev.per_frame["on_route"]]
    names = list(dict.fromkeys(pf["policy"]))
    out = pd.DataFrame({"kind": kind, "name": names,
                        "label": [POLICY_NAMES.get(n, n) for n in names],
                        "lambda": [(lam or {}).get(n, np.nan) for n in names]})
    rec = pf.groupby("policy", sort=False)[[f"recalled_{j}" for j in range(len(ev.conf.thresholds))]].mean()
    for j, (t, r) in enumerate(ev.conf.thresholds):
        out[recall_column(t, r)] = 100.0 * rec[f"recalled_{j}"].reindex(names).to_numpy()
    f = ev.failures
    for j, (t, _r) in enumerate(ev.conf.thresholds):
        fj = f[np.isclose(f["tolerance_m"], t)].set_index("policy").reindex(names)
        out[f"failed_slices_{j}"] = fj["failed_slices"].to_numpy()
        out[f"failed_slices_percent_{j}"] = fj["percent"].to_numpy()
    comp = pf.groupby("policy", sort=False).agg(c=("n_localized", "mean"), s=("seconds", "mean"))
    out["cameras_per_frame"] = comp["c"].reindex(names).to_numpy()
    out["seconds_per_frame"] = comp["s"].reindex(names).to_numpy()
    return out


def pareto_front(points: pd.DataFrame, y: str = "failed_slices_percent_0",
                 x: str = "cameras_per_frame", maximize: bool = False) -> pd.DataFrame:
    """The points no other point beats on both axes (less ``x``, and less ``y``, or more with
    ``maximize``), sorted by ``x``: along it, ``y`` only improves as ``x`` grows."""
    p = points.dropna(subset=[x, y]).sort_values([x, y], ascending=[True, not maximize],
                                                 kind="stable")
    keep, best = [], -np.inf if maximize else np.inf
    for i, v in zip(p.index, p[y].to_numpy(float)):
        if (v > best) if maximize else (v < best):
            keep.append(i)
            best = v
    return p.loc[keep].reset_index(drop=True)


# The policies drawn with the arm selections (the paper's Table I rows, and the GPnP variants
# where the results have them).
PARETO_POLICIES = ["random", "static", "num3d", "inliers", "inlier_ratio", "gpnp", "dynamic",
                   "gpnp_alone", "gpnp_weighted", "gpnp_best2"]
DEFAULT_LAMBDAS = (0.0, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0)


@dataclass
class ArmStudy:
    """The lambda sweep (and budgets) of the arm selection with the paper's policies on the
    same axes: ``points`` (:func:`operating_points`), ``front`` (the sweep's Pareto front of
    failed slices at the first tolerance against cameras localized per frame)."""

    points: pd.DataFrame
    front: pd.DataFrame
    arms: Evaluation
    policies: Evaluation | None
    selections: dict = field(default_factory=dict)


def arm_study(train_results: pd.DataFrame, train_frames: pd.DataFrame,
              query_results: pd.DataFrame, query_frames: pd.DataFrame, *,
              cameras: list[str] | None = None, lambdas=DEFAULT_LAMBDAS, budgets=(),
              arm_conf=None, eval_conf: EvalConfig | None = None, logs: pd.DataFrame | None = None,
              costs: dict | None = None, policies: list[str] | None = None,
              source: str = "<query>") -> ArmStudy:
    """Learn the arm selection at each lambda (and budget) from training results holding every
    arm, evaluate each on the query, and the paper's policies (a single-camera selection of
    the same training) beside them."""
    from dataclasses import replace

    from .selection.arms import ArmConfig, arm_costs, choose_arms, rig_cameras
    from .selection.table import build_selection

    arm_conf = arm_conf or ArmConfig()
    eval_conf = eval_conf or EvalConfig()
    have = rig_cameras(train_results["camera"])
    cams = list(cameras) if cameras else have
    bad = [c for c in cams if c not in have]
    if bad or len(set(cams)) < len(cams):
        what = (f"{', '.join(bad)} not single cameras of the training results" if bad else
                "a camera named twice")
        raise InputError(f"{what} (they have {', '.join(have)})", "cameras")
    ac = arm_costs(train_results, train_frames, cams, arm_conf.arms, arm_conf.selection, logs,
                   costs, (arm_conf.compute_column,))
    sels, kind, lam = {}, {}, {}
    for v in lambdas:
        n = f"lambda={float(v):g}"
        sels[n] = choose_arms(ac, replace(arm_conf, lam=float(v), budget=None))
        kind[n], lam[n] = "lambda", float(v)
    for b in budgets:
        n = f"budget={float(b):g}"
        sels[n] = choose_arms(ac, replace(arm_conf, budget=float(b)))
        kind[n] = "budget"
    arm_ev = evaluate_arm_selections(query_results, query_frames, sels, eval_conf, source)
    pts = operating_points(arm_ev, "lambda", lam)
    pts["kind"] = pts["name"].map(kind)
    pol_ev = None
    if policies != []:
        sel = build_selection(train_results, train_frames, cams, arm_conf.selection, logs)
        pol_ev = evaluate(query_results, query_frames, sel,
                          replace(eval_conf, policies=list(policies or PARETO_POLICIES)), source)
        pts = pd.concat([operating_points(pol_ev, "policy"), pts], ignore_index=True)
    front = pareto_front(pts[pts["kind"] == "lambda"])
    return ArmStudy(pts, front, arm_ev, pol_ev, sels)
