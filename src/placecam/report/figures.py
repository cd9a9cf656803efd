"""Matplotlib figures of an evaluation: per-slice recall, place choices, route map, image pairs."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ..evaluate import Evaluation, threshold_label  # noqa: E402
from ..selection.policies import POLICY_NAMES  # noqa: E402
from ..selection.table import Selection  # noqa: E402

CAMERA_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf"]
OK_COLOUR, FAIL_COLOUR = "#4c72b0", "#d62728"


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path


def plot_slice_recall(ev: Evaluation, policy: str, path: Path, title: str | None = None) -> Path:
    """Recall per slice at each tolerance; failed slices in red (the paper's Figs 3 and 4)."""
    sl = ev.slices[ev.slices["policy"] == policy].sort_values("slice_id")
    T = len(ev.conf.thresholds)
    fig, axes = plt.subplots(T, 1, figsize=(max(6.0, 0.35 * len(sl) + 2), 1.9 * T), sharex=True)
    axes = np.atleast_1d(axes)
    x = np.arange(len(sl))
    for j, ax in enumerate(axes):
        rec = 100 * sl[f"recall_{j}"].to_numpy()
        failed = sl[f"failed_{j}"].to_numpy(bool)
        ax.bar(x, rec, color=np.where(failed, FAIL_COLOUR, OK_COLOUR), width=0.8)
        thr = 100 * ev.conf.failure_recall[j]
        ax.axhline(thr, color="k", ls="--", lw=0.8)
        t, r = ev.conf.thresholds[j]
        ax.set_ylabel(f"{threshold_label(t, r)}\nrecall %")
        ax.set_ylim(0, 100)
        ax.text(1.0, 1.02, f"{int(failed.sum())} of {len(sl)} slices below {thr:.0f} %",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=8,
                color=FAIL_COLOUR if failed.any() else "k")
    labels = [f"{lg}\n{i}" for lg, i in zip(sl["log"], sl["slice_id"])]
    axes[-1].set_xticks(x)
    axes[-1].set_xticklabels(labels, fontsize=7)
    fig.suptitle(title or f"Recall per slice: {POLICY_NAMES.get(policy, policy)}", y=1.0)
    fig.tight_layout()
    return _save(fig, path)


def per_place_recall(ev: Evaluation, policy: str, level: int = 0) -> pd.Series:
    """Query recall per assigned place for a policy (index: the evaluation's place_id, the
    place's row in the selection)."""
    pf = ev.per_frame[(ev.per_frame["policy"] == policy) & (ev.per_frame["place_id"] >= 0)]
    return pf.groupby("place_id")[f"recalled_{level}"].mean() * 100.0


def _cut_gaps(s: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Place centres ``s`` with the gaps of a route recorded in stretches cut out (a jump of
    more than two place strides shrinks to one stride): (positions, where each cut lies)."""
    d = np.diff(s)
    gap = d > 2 * width
    shrink = np.concatenate([[0.0], np.cumsum(np.where(gap, d - width, 0.0))])
    x = s - shrink
    return x, x[1:][gap] - width / 2


def _with_breaks(x: np.ndarray, y: np.ndarray, cuts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x, y`` with a NaN at each cut, so a step line does not run across it."""
    if not len(cuts):
        return x, y
    i = np.searchsorted(x, cuts)
    return np.insert(x, i, cuts), np.insert(np.asarray(y, float), i, np.nan)


def place_axis(sel: Selection) -> tuple[pd.Series, np.ndarray, float]:
    """Figure 5's axis: each place's centre in metres along the route, the gaps of a route
    recorded in stretches cut out (by place row), where the cuts lie, and the place stride.
    Figure 6 names its places by the same metres."""
    s_route = sel.places.centre_s
    width = max(float(np.median(np.diff(s_route))) if len(s_route) > 1 else 10.0, 1e-3)
    x, cuts = _cut_gaps(s_route, width)
    return pd.Series(x), cuts, width  # by place row, as the evaluation's place_id counts


def slice_label(log: str, slice_id: int) -> str:
    """How the figures name a slice: ``log1/0``."""
    return f"{log}/{int(slice_id)}"


def slice_names(sel: Selection) -> pd.Series:
    """The slice of every place, by place row (:func:`slice_label`)."""
    names = {int(r.slice_id): slice_label(r.log, r.slice_id)
             for r in sel.segmentation.slices.itertuples()}
    return pd.Series([names.get(int(k), str(k)) for k in sel.table["slice_id"]])


def plot_place_choices(ev: Evaluation, sel: Selection, path: Path) -> Path:
    """Figure 5 over the whole route, in metres: the camera chosen per place (the static
    camera of each slice drawn behind it), and the query recall per place of the static and
    the dynamic camera at the tightest tolerance; slice boundaries as vertical lines. A route
    recorded in stretches is drawn with the gaps between them cut out (dashed lines)."""
    t = sel.table
    cams = sel.cameras
    s_route = sel.places.centre_s
    x, cuts, width = place_axis(sel)
    s = x.to_numpy()
    fig, axes = plt.subplots(2, 1, figsize=(10.0, 5.5), sharex=True,
                             gridspec_kw={"height_ratios": [1, 1.6]})
    ci = pd.Index(cams).get_indexer(t["chosen_camera"])
    static = pd.Index(cams).get_indexer([sel.static_by_slice.get(int(k), sel.global_static)
                                         for k in t["slice_id"]])
    axes[0].step(*_with_breaks(s, static, cuts), where="mid", color=FAIL_COLOUR, lw=1.2,
                 label="static (per slice)")
    axes[0].scatter(s, ci, marker="s", s=9, color="#1f3b8f", label="dynamic (chosen)", zorder=3)
    fb = t["fallback"].to_numpy(bool)
    if fb.any():
        axes[0].scatter(s[fb], ci[fb], marker="x", color="k", s=14, label="fell back", zorder=4)
    axes[0].set_yticks(range(len(cams)))
    axes[0].set_yticklabels(cams)
    axes[0].set_ylim(-0.5, len(cams) - 0.5)
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    tol = threshold_label(*ev.conf.thresholds[0])
    axes[0].set_title(f"Camera per place, and query recall per place at {tol}", pad=16)
    sl = sel.segmentation.slices
    mids = np.interp(0.5 * (sl["s_start_m"] + sl["s_end_m"]).to_numpy(), s_route, s)
    size = 7 if len(sl) <= 12 else 6  # the paper's 20 slices of 1 km: names of 7 letters
    for mid, r in zip(mids if len(sl) <= 30 else [], sl.itertuples()):  # above each middle
        axes[0].text(float(mid), 1.02, slice_label(r.log, r.slice_id), fontsize=size,
                     ha="center", va="bottom", color="#444444",
                     transform=axes[0].get_xaxis_transform())
    for pol, colour, lw in (("static", "#aaaaaa", 3.0), ("dynamic", OK_COLOUR, 1.3)):
        rec = per_place_recall(ev, pol).reindex(range(len(t))).to_numpy()  # by place row
        axes[1].step(*_with_breaks(s, rec, cuts), where="mid", color=colour, lw=lw,
                     label=POLICY_NAMES[pol])
    axes[1].set_ylim(-2, 102)
    axes[1].set_ylabel("recall per place (%)")
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    edges = np.interp(sel.segmentation.slices["s_start_m"].to_numpy()[1:], s_route, s)
    edges = [e for e in edges if not len(cuts) or np.abs(cuts - e).min() > width]  # at a cut
    for ax in axes:
        for edge in edges:
            ax.axvline(edge, color="#cccccc", lw=0.8, zorder=0)
        for cut in cuts:
            ax.axvline(cut, color="#888888", lw=0.8, ls="--", zorder=0)
    axes[-1].set_xlabel("position along the route (m)" if not len(cuts) else
                        "position along the recorded stretches (m; dashed: a gap cut out)")
    axes[-1].set_xlim(float(s.min()) - width, float(s.max()) + width)
    return _save(fig, path)


def plot_route_map(ev: Evaluation, sel: Selection, path: Path, policy: str = "dynamic") -> Path:
    """The route coloured by the chosen camera per place, failed slices marked in red."""
    route = sel.places.route
    fig, ax = plt.subplots(figsize=(7.5, 6.0))
    cams = sel.cameras
    centre_s = sel.places.centre_s
    s = route.s
    owner = np.clip(np.searchsorted(centre_s, s), 0, len(centre_s) - 1) if len(centre_s) else np.zeros(len(s), int)
    # nearest centre per route vertex
    if len(centre_s) > 1:
        left = np.clip(owner - 1, 0, len(centre_s) - 1)
        owner = np.where(np.abs(s - centre_s[left]) < np.abs(s - centre_s[owner]), left, owner)
    chosen = sel.table["chosen_camera"].to_numpy()
    for j, c in enumerate(cams):
        m = chosen[owner] == c if len(chosen) else np.zeros(len(s), bool)
        if not m.any():
            continue
        ax.scatter(route.xyz[m, 0], route.xyz[m, 1], s=4, color=CAMERA_COLOURS[j % len(CAMERA_COLOURS)], label=c)
    sl = ev.slices[(ev.slices["policy"] == policy)]
    first = True
    for r in sl[sl["failed_0"]].itertuples():
        m = (s >= r.s_start_m) & (s <= r.s_end_m)
        ax.plot(route.xyz[m, 0], route.xyz[m, 1], color=FAIL_COLOUR, lw=6, alpha=0.35,
                label=f"failed slice ({policy}, {threshold_label(*ev.conf.thresholds[0])})" if first else None)
        first = False
    for r in sel.segmentation.slices.itertuples():
        p = route.point_at(np.array([r.s_start_m]))[0]
        ax.annotate(slice_label(r.log, r.slice_id), p[:2], fontsize=7, color="#444444")
    xy = route.xyz[:, :2]
    pad = 0.05 * max(float(np.ptp(xy[:, 0])), float(np.ptp(xy[:, 1])), 1.0)
    ax.set_xlim(xy[:, 0].min() - pad, xy[:, 0].max() + pad)
    ax.set_ylim(xy[:, 1].min() - pad, xy[:, 1].max() + pad)
    ax.set_aspect("equal", adjustable="box")  # one metre is as long in x as in y
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=8, markerscale=3, loc="best")
    ax.set_title("Route: camera chosen per place")
    return _save(fig, path)


def contrasting_frames(ev: Evaluation, n: int = 3) -> pd.DataFrame:
    """Frames of distinct places where the static and the dynamic camera differ most: first
    those where static fails and dynamic succeeds at the tightest tolerance (largest gap in
    translation error first), then the reverse, if any (at most one in three). Columns:
    timestamp, place_id, s_m, camera, t_err_m, camera_static, t_err_m_static, case."""
    pf = ev.per_frame
    dyn = pf[pf["policy"] == "dynamic"].set_index("timestamp")
    sta = pf[pf["policy"] == "static"].set_index("timestamp")
    static = sta[["camera", "recalled_0", "t_err_m"]].add_suffix("_static")
    both = dyn.join(static, how="inner")
    both = both[(both["place_id"] >= 0) & (both["camera"] != both["camera_static"])]
    cap = 1e3  # a failure counts as a 1 km error when ranking
    gap = (np.minimum(both["t_err_m_static"], cap) - np.minimum(both["t_err_m"], cap)).abs()
    both = both.assign(gap=gap.to_numpy())
    wins = both[both["recalled_0"] & ~both["recalled_0_static"]].assign(case="static fails")
    losses = both[~both["recalled_0"] & both["recalled_0_static"]].assign(case="dynamic fails")
    n_loss = min(len(losses["place_id"].unique()), max(1, n // 3)) if len(losses) else 0
    out = []
    for part, k in ((wins, n - n_loss), (losses, n_loss)):
        best = part.sort_values("gap", ascending=False).drop_duplicates("place_id").head(k)
        out.append(best)
    cols = ["place_id", "s_m", "camera", "t_err_m", "camera_static", "t_err_m_static", "case"]
    return pd.concat(out).reset_index()[["timestamp", *cols]]


def _error_text(t: float) -> str:
    return "failed" if not np.isfinite(t) else f"{t:.2f} m"


def plot_image_pairs(ev: Evaluation, sel: Selection, query, path: Path, n: int = 3) -> Path | None:
    """Figure 6: the query images of :func:`contrasting_frames`, static camera left, dynamic
    right, each titled with its translation error and its place as Figure 5 names it (the
    slice, and the place's metres on Figure 5's axis)."""
    from PIL import Image

    picks = contrasting_frames(ev, n)
    if picks.empty:
        return None
    x = place_axis(sel)[0]
    names = slice_names(sel)
    frames = query.frame_by_timestamp()
    fig, axes = plt.subplots(len(picks), 2, figsize=(8.0, 3.0 * len(picks)), squeeze=False)
    for row, r in zip(axes, picks.itertuples(index=False)):
        fr = frames.get(int(r.timestamp))
        for ax, cam, terr, label in ((row[0], r.camera_static, r.t_err_m_static, "static"),
                                     (row[1], r.camera, r.t_err_m, "dynamic")):
            if fr is not None and cam in fr.images and query.image_path(fr, cam).exists():
                ax.imshow(np.asarray(Image.open(query.image_path(fr, cam))))
            k = int(r.place_id)  # the evaluation's place row
            ax.set_title(f"{r.case}: {names.iloc[k]}, place at {x.iloc[k]:.0f} m\n"
                         f"{label} camera {cam}: {_error_text(terr)}", fontsize=8.5)
            ax.axis("off")
    return _save(fig, path)
