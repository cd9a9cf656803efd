"""The self-contained HTML report: every table and figure of an experiment on one page.

Figures are written as PNG files beside the report (``eval/*.png``) and embedded in the page
as data URIs, so the page opens anywhere on its own.
"""

from __future__ import annotations

import base64
import html
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from ..evaluate import Evaluation, threshold_label, unplaced_note
from ..selection.policies import POLICY_NAMES
from ..selection.table import Selection
from ..utils.fileio import write_text
from . import figures
from .paper import failures_side_by_side, table1_side_by_side, table2_side_by_side

CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1200px;
color:#222;line-height:1.45;padding:0 1em}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;margin-top:2em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.6em 0;font-size:.85em}
th,td{border:1px solid #ddd;padding:3px 7px;text-align:right}th{background:#f3f3f3;text-align:center}
td:first-child,th:first-child{text-align:left}
tr.ours td{font-weight:600}td:first-child{white-space:nowrap}.wide{overflow-x:auto}
details{margin:.5em 0}summary{cursor:pointer;color:#345}.best{background:#e6f2e6}.fail{color:#c00;font-weight:600}
.note{color:#555;font-size:.9em}img{max-width:100%;border:1px solid #eee;margin:.4em 0}
.kpi{display:inline-block;border:1px solid #ddd;border-radius:6px;padding:.5em 1em;margin:.3em;
background:#fafafa}.kpi b{font-size:1.3em}.oracle{color:#c00;font-weight:600}
"""

# The paper's tightest tolerance (its Table I's first column), beside our first one.
PAPER_TOLERANCE_M = 0.25


def _img(path: Path | None, alt: str) -> str:
    if path is None or not Path(path).exists():
        return f'<p class="note">({html.escape(alt)}: not available)</p>'
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return "-" if not np.isfinite(v) else f"{v:.1f}"
    return html.escape(str(v))


# Column headers as a reader reads them (the tables' own names stay those of their CSV files)
_HEADERS = {
    **{f"paper_{k}": f"paper {tol}" for k, tol in (("r025", ".25 m"), ("r05", ".5 m"),
                                                   ("r5", "5 m"))},
    "ours_failed": "ours: failed slices", "ours_percent": "ours: % of slices",
    "ours_km": "ours: km failed", "paper_failed": "paper: failed slices",
    "paper_percent": "paper: % of slices", "env": "environment",
    "places_changed_percent": "places changed (%)",
}


def _ablation_headers(cols: list[str]) -> dict[str, str]:
    """The ablation table's ``recall_<tolerance>`` and ``failed_slices_<j>`` (the failed slices
    at the tolerance of the recall column before it) as headers."""
    out, tol = {}, ""
    for c in cols:
        if c.startswith("recall_"):
            tol = c.removeprefix("recall_")
            out[c] = f"recall {tol} (%)"
        elif c.startswith("failed_slices_"):
            out[c] = f"failed slices {tol}"
    return out


def _ours_headers(ev: Evaluation) -> dict[str, str]:
    """The side-by-side tables' ``ours_r025``, ``ours_r05``, ``ours_r5``: our recall at our
    first three tolerances (the paper's are 0.25, 0.5 and 5 m)."""
    return {f"ours_{k}": f"ours {threshold_label(*th)}"
            for k, th in zip(("r025", "r05", "r5"), ev.conf.thresholds)}


def _header(c, headers: dict[str, str]) -> str:
    if isinstance(c, tuple):
        return " ".join(map(str, c))
    return headers.get(str(c)) or _HEADERS.get(str(c), str(c))


def _table(df: pd.DataFrame, index: bool = False, headers: dict[str, str] | None = None) -> str:
    d = df.reset_index() if index else df
    head = "".join(f"<th>{html.escape(_header(c, headers or {}))}</th>" for c in d.columns)
    rows = ["<tr>" + "".join(f"<td>{_fmt(r[c])}</td>" for c in d.columns) + "</tr>"
            for r in d.to_dict("records")]  # to_dict keeps each column's type (iterrows would upcast ints)
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"


def _summary_table(ev: Evaluation) -> str:
    s = ev.summary.copy()
    s.index = [POLICY_NAMES.get(p, p) for p in s.index]
    s.index.name = "Method"
    cols = list(s.columns)
    ranked = [POLICY_NAMES[p] for p in ev.summary.index if not p.startswith("oracle")]
    head1 = "<th rowspan=2>Method</th>" + "".join(
        f"<th colspan={sum(1 for c in cols if c[0] == lg)}>{html.escape(lg)}</th>"
        for lg in dict.fromkeys(c[0] for c in cols))
    head2 = "".join(f"<th>{html.escape(c[1])}</th>" for c in cols)
    best = s.loc[ranked].max(axis=0)
    rows = []
    for name, r in s.iterrows():
        cls = ' class="ours"' if name == POLICY_NAMES["dynamic"] else ""
        cells = "".join(
            f'<td{" class=best" if name in ranked and np.isfinite(v) and np.isclose(v, best[c]) else ""}>{_fmt(v)}</td>'
            for c, v in r.items())
        rows.append(f"<tr{cls}><td>{html.escape(name)}</td>{cells}</tr>")
    return f"<div class=wide><table><tr>{head1}</tr><tr>{head2}</tr>{''.join(rows)}</table></div>"


def _failures_table(ev: Evaluation) -> str:
    f = ev.failures.copy()
    f["Method"] = f["policy"].map(POLICY_NAMES)
    f["cell"] = [f"{a}/{b} ({c:.1f} km)" for a, b, c in zip(f["failed_slices"], f["total_slices"], f["km_failed"])]
    f["tol"] = [f"{t:g} m, recall < {100 * r:.0f} %" for t, r in zip(f["tolerance_m"], f["failure_recall"])]
    p = f.pivot(index="Method", columns="tol", values="cell").reindex([POLICY_NAMES[x] for x in dict.fromkeys(f["policy"])])
    return _table(p, index=True)


def _kpis(ev: Evaluation) -> str:
    f = ev.failures.set_index(["policy", "tolerance_m"])
    out = []
    for t in [x for x, _ in ev.conf.thresholds]:
        try:
            a = f.loc[("static", t)]
            b = f.loc[("dynamic", t)]
        except KeyError:
            continue
        out.append(f'<div class="kpi">failed slices at {t:g} m<br>static <b>{int(a.failed_slices)}</b> &rarr; '
                   f'dynamic <b>{int(b.failed_slices)}</b> <span class="note">of {int(a.total_slices)}'
                   f' ({a.km_failed:.1f} &rarr; {b.km_failed:.1f} km of road)</span></div>')
    return "".join(out)


def _findings(ev: Evaluation) -> str:
    """The first paragraph: what the run found, in numbers (failed slices of the static and
    the dynamic camera, cameras localized per frame, and the multi-camera alternatives)."""
    f = ev.failures.set_index(["policy", "tolerance_m"])
    comp = ev.compute.set_index("policy")
    tols = [t for t, _ in ev.conf.thresholds]
    lab = [c for c in ev.summary.columns if c[0] == "All"]

    def failed(pol: str) -> str:
        return " / ".join(f"{int(f.loc[(pol, t), 'failed_slices'])}" for t in tols)

    def recall(pol: str) -> str:
        return f"{ev.summary.loc[pol, lab[0]]:.1f} %" if lab else "-"

    def per_frame(pol: str) -> str:
        return f"{comp.loc[pol, 'cameras_per_frame']:.1f}"

    pols = set(ev.failures["policy"])
    if not {"static", "dynamic"} <= pols:
        return ""
    total = int(f.loc[("static", tols[0]), "total_slices"])
    km = float((ev.slices[ev.slices["policy"] == "static"]["length_km"]).sum())
    tol_text = " / ".join(f"{t:g}" for t in tols)
    s = (f"<p><b>What this run found.</b> Over {km:.1f} km of the query traverse in {total} "
         f"slices, the static camera fails {failed('static')} slices at {tol_text} m and the "
         f"per-place (dynamic) camera {failed('dynamic')}, each localizing "
         f"{per_frame('dynamic')} camera per frame; recall at "
         f"{threshold_label(*ev.conf.thresholds[0])}: static {recall('static')}, dynamic "
         f"{recall('dynamic')}.")
    for pol, what in (("inliers", "Query-time selection by inlier count"),
                      ("gpnp", "Multi-camera GPnP")):
        if pol in pols:
            s += (f" {what} fails {failed(pol)} with {recall(pol)}, localizing "
                  f"{per_frame(pol)} cameras per frame.")
    return s + "</p>"


def _prior_note(exp: Path, names: list[str], main: str) -> str:
    """Which coarse prior served each traverse's localization (its results' ``prior``); an
    oracle prior (the ground truth, which no vehicle has) in red."""
    parts = []
    for name in names:
        path = exp / "results" / f"{name}.parquet"
        if not path.exists():
            continue
        cols = pd.read_parquet(path)
        kinds = sorted(set(cols["prior"].dropna())) if "prior" in cols else []
        text = ", ".join(kinds) or "unknown"
        cls = ' class="oracle"' if "oracle" in kinds else ""
        warn = " (ground-truth positions: no vehicle has them)" if "oracle" in kinds else ""
        parts.append(f"<span{cls}>{html.escape(name)}: {html.escape(text)}{warn}</span>")
    out = f'<p class="note">Coarse prior: {"; ".join(parts)}.</p>' if parts else ""
    pf = exp / "eval" / main / "per_frame.parquet"
    unplaced = unplaced_note(pd.read_parquet(pf, columns=["timestamp", "on_route", "place_id"])) \
        if pf.exists() else None
    if unplaced:
        out += f'<p class="note oracle">{html.escape(unplaced)}</p>'
    rec = exp / "eval" / main / "retrieval.csv"
    if rec.exists():
        out += ("<details><summary>Retrieval recall of the prior (a map image within 10 m / "
                "25 m of the true position among the first k candidates)</summary>"
                f"{_table(pd.read_csv(rec))}</details>")
    return out


def _place_phrase(selection: Selection) -> str:
    """How long a place is, as configured (e.g. ``40 m place``)."""
    pc = selection.config.places
    if pc.mode == "frames":
        return f"{pc.length_frames}-frame place"
    return f"{pc.length_m:g} m place"


def _intro(title: str, selection: Selection) -> list[str]:
    """The page title and the one-paragraph description of the method."""
    return [f"<h1>{html.escape(title)}</h1>",
            f'<p class="note">Generated {datetime.now(UTC):%Y-%m-%d %H:%M} UTC by placecam. '
            "Place-specific camera selection (Hausler et al., RA-L 2022): "
            f"per {_place_phrase(selection)}, the camera with "
            "the lowest expected cost c(x) = min(x, x<sub>max</sub>)<sup>p</sup> of its training "
            "translation errors under a Gaussian KDE.</p>"]


def _table1_paper_heading(ev: Evaluation) -> str:
    """Heading of the Table I comparison: our first tolerance against the paper's 0.25 m."""
    ours = ev.conf.thresholds[0][0] if ev.conf.thresholds else PAPER_TOLERANCE_M
    if np.isclose(ours, PAPER_TOLERANCE_M):
        what = f"recall at {PAPER_TOLERANCE_M:g} m, ours / paper"
    else:
        what = f"recall, ours at {ours:g} m / paper at {PAPER_TOLERANCE_M:g} m"
    return f"<h3>Beside the paper (Ford AV, Table I): {what}</h3>"


def _table1_section(ev: Evaluation, main_name: str) -> list[str]:
    """Table I (recall per log) of the main traverse, and the paper's beside it."""
    parts = [f"<h2>Table I: recall (%) per log, traverse <code>{main_name}</code></h2>",
             _summary_table(ev),
             '<p class="note">Best non-oracle value per column shaded. Oracle rows are upper bounds '
             "chosen in hindsight, not deployable policies.</p>"]
    side = table1_side_by_side(ev)
    if len(side):
        parts.append(_table1_paper_heading(ev))
        cell = side.assign(v=[f"{a:.1f} / {b:.1f}" for a, b in zip(side["ours_r025"], side["paper_r025"])])
        piv = cell.pivot(index="method", columns="env", values="v").reindex(list(dict.fromkeys(side["method"])))
        piv = piv[list(dict.fromkeys(side["env"]))]
        parts.append(_table(piv, index=True))
        parts.append("<details><summary>all three tolerances</summary>"
                     + _table(side, headers=_ours_headers(ev)) + "</details>")
        parts.append('<p class="note">Our logs are synthetic stand-ins matched to the paper\'s by '
                     "environment type; the numbers are not expected to be equal, only comparable in shape.</p>")
    return parts


def _failures_section(ev: Evaluation) -> list[str]:
    """Failed slices per policy and tolerance, and the paper's beside them."""
    parts = ["<h2>Failed slices</h2>", _failures_table(ev)]
    fs = failures_side_by_side(ev)
    if len(fs):
        parts.append("<h3>Beside the paper</h3>" + _table(fs))
    return parts


def _table2_sections(evaluations: dict[str, Evaluation], main_name: str) -> list[str]:
    """Table II (and the paper's) for every traverse other than the main one."""
    parts = []
    for name, e in evaluations.items():
        if name == main_name:
            continue
        parts.append(f"<h2>Table II: traverse <code>{html.escape(name)}</code></h2>")
        parts.append(_summary_table(e))
        t2 = table2_side_by_side(e)
        if len(t2):
            parts.append("<h3>Beside the paper (five-year gap, Table II)</h3>"
                         + _table(t2, headers=_ours_headers(e)))
    return parts


def _figures_section(ev: Evaluation, selection: Selection, fig_dir: Path, query=None) -> list[str]:
    """Figures 3-6 and the route map, written to ``fig_dir`` and embedded."""
    parts = ["<h2>Recall per slice (Figures 3 and 4)</h2>"]
    for pol in ("static", "dynamic"):
        if pol in set(ev.slices["policy"]):
            p = figures.plot_slice_recall(ev, pol, fig_dir / f"slices_{pol}.png")
            parts.append(_img(p, f"slices {pol}"))
    parts.append("<h2>Camera per place along the route (Figure 5)</h2>")
    parts.append(_img(figures.plot_place_choices(ev, selection, fig_dir / "place_choices.png"),
                      "place choices"))
    if query is not None:
        parts.append("<h2>Where the static and the dynamic camera differ most (Figure 6)</h2>")
        p = figures.plot_image_pairs(ev, selection, query, fig_dir / "image_pairs.png")
        parts.append(_img(p, "image pairs") if p is not None else
                     '<p class="note">No frame where one of the two cameras succeeds at the '
                     "tightest tolerance and the other fails.</p>")
    parts.append("<h2>Route map</h2>")
    parts.append(_img(figures.plot_route_map(ev, selection, fig_dir / "route_map.png"), "route map"))
    return parts


def _compute_section(ev: Evaluation) -> list[str]:
    """Cameras localized and seconds per frame of each policy."""
    comp = ev.compute[["name", "cameras_per_frame", "seconds_per_frame", "frames"]].copy()
    comp["seconds_per_frame"] = comp["seconds_per_frame"].map(lambda v: f"{v:.3f}")
    comp["cameras_per_frame"] = comp["cameras_per_frame"].map(lambda v: f"{v:.2f}")
    return ["<h2>Compute cost per policy</h2>", _table(comp),
            '<p class="note">Seconds per frame add the localization runtimes (<code>runtime_s</code>) of '
            "the cameras a policy must localize (all of them for query-time selection and GPnP). "
            "When features were extracted beforehand for the whole traverse, as <code>placecam run</code> "
            "does, these runtimes cover retrieval, matching and PnP but not SIFT extraction.</p>"]


def _selection_section(selection: Selection) -> list[str]:
    """How many places chose each camera, and how many fell back."""
    sel_t = selection.table
    counts = sel_t["chosen_camera"].value_counts().reindex(selection.cameras, fill_value=0)
    return ["<h2>Selection</h2>",
            f"<p>{len(sel_t)} places; chosen: " + ", ".join(f"{c} {n}" for c, n in counts.items())
            + f"; {int(sel_t['fallback'].sum())} fell back to their slice's static camera.</p>"]


def _run_sections(map_stats: dict | None, run_info: dict | None) -> list[str]:
    """The map statistics and the run's stages, where given."""
    parts = []
    if map_stats:
        parts.append("<h2>Maps</h2>")
        parts.append(_table(pd.DataFrame.from_dict(map_stats, orient="index"), index=True))
    stages = (run_info or {}).get("stages", {})
    if stages:
        parts.append("<h2>Run</h2>")
        parts.append(_table(pd.DataFrame(
            [{"stage": k, "seconds (when it ran)": v.get("seconds", np.nan),
              "up to date this run": v.get("skipped", False)}
             for k, v in stages.items()])))
    return parts


def _sensitivity_section(exp: Path) -> list[str]:
    """The time-offset study's figures, the calibration study's figures and its recall at the
    first tolerance per level (``sensitivity/``, docs/sensitivity.md); nothing when neither
    ran."""
    csv = exp / "sensitivity" / "calibration.csv"
    out = []
    for v in ("simultaneous", "interpolated"):  # [ablation.time_offset]
        png = exp / "sensitivity" / f"time_offset_{v}.png"
        if png.exists():
            out.append(_img(png, f"recall against the cameras' capture offset ({v})"))
    if out:
        out.insert(0, "<h2>Time offset: cameras captured one after another</h2>")
    if not csv.exists():
        return out
    t = pd.read_csv(csv)
    rec = next((c for c in t.columns if c.startswith("recall_")), None)
    keep = t[t["policy"].isin(["static", "dynamic", "hybrid", "gpnp"])
             | t["policy"].str.startswith("camera:gpnp")]
    wide = keep.pivot_table(index=["rotation_deg", "translation_cm"], columns="policy",
                            values=rec).round(1).reset_index() if rec else pd.DataFrame()
    out += ["<h2>Calibration sensitivity: rig calibration error of rigs.txt</h2>",
            f"<p>Query recall (%) at {html.escape(rec or '')} per level (every policy and "
            "camera: sensitivity/calibration.csv).</p>", _table(wide)]
    for name in ("rotation", "translation"):
        png = exp / "sensitivity" / f"calibration_{name}.png"
        if png.exists():
            out.append(_img(png, f"recall and failed slices against the {name} error"))
    return out


def _arms_section(exp: Path) -> list[str]:
    """The arm selection's compute-accuracy figure and points (``arms/points.csv``, written by
    ``placecam arms -o EXP/arms``, docs/selection.md); nothing without it."""
    from .pareto import pareto_section

    png, pts = pareto_section(exp / "arms" / "points.csv", exp / "eval")
    if png is None:
        return []
    return ["<h2>Arms beyond one camera: compute against accuracy</h2>",
            "<p>Per place the arm minimizing expected cost + lambda x compute, at each lambda "
            "(the line), and the policies (points); cameras localized per frame on the x "
            "axis.</p>", _img(png, "Pareto front of the arm selection"), _table(pts.round(2))]


def _fleet_section(exp: Path) -> list[str]:
    """The fleet replay's table and figures (``fleet/replay.csv``, docs/fleet.md); nothing
    without it."""
    from .fleet import fleet_section

    return fleet_section(exp)


def build_report(
    exp_dir: str | Path,
    evaluations: dict[str, Evaluation],
    selection: Selection,
    query_datasets: dict | None = None,
    ablation: pd.DataFrame | None = None,
    map_stats: dict | None = None,
    run_info: dict | None = None,
    title: str = "placecam experiment",
) -> Path:
    """Write ``report.html`` and its figures (``eval/*.png``) into ``exp_dir``."""
    exp = Path(exp_dir)
    query_datasets = query_datasets or {}
    main_name = "query" if "query" in evaluations else next(iter(evaluations))
    ev = evaluations[main_name]
    parts = [*_intro(title, selection), _findings(ev),
             _prior_note(exp, ["training", *evaluations], main_name), _kpis(ev),
             *_table1_section(ev, main_name),
             *_failures_section(ev),
             *_table2_sections(evaluations, main_name),
             *_figures_section(ev, selection, exp / "eval", query_datasets.get(main_name))]
    if ablation is not None and len(ablation):
        parts.append("<h2>Ablation: cost exponent, bandwidth, ceiling (dynamic policy)</h2>")
        parts.append(_table(ablation.rename(columns=_ablation_headers(list(ablation.columns)))))
    parts += _sensitivity_section(exp)  # [ablation.calibration], when it ran
    parts += _arms_section(exp)  # arm selection (placecam arms -o EXP/arms), when it ran
    parts += _fleet_section(exp)  # the fleet replay (placecam run fleet), when it ran
    parts += [*_compute_section(ev), *_selection_section(selection), *_run_sections(map_stats, run_info)]
    body = "\n".join(parts)
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{CSS}</style></head><body>{body}</body></html>")
    return write_text(exp / "report.html", page)
