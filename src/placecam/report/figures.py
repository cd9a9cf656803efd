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
    """Query recall per assigned place for a policy (index: place_id)."""
    pf = ev.per_frame[(ev.per_frame["policy"] == policy) & (ev.per_frame["place_id"] >= 0)]
    return pf.groupby("place_id")[f"recalled_{level}"].mean() * 100.0


def pick_slice(ev: Evaluation) -> int:
    """The slice where dynamic gains most over static at the tightest tolerance."""
    sl = ev.slices.pivot(index="slice_id", columns="policy", values="recall_0")
    if "dynamic" in sl and "static" in sl:
        return int((sl["dynamic"] - sl["static"]).idxmax())
    return int(sl.index[0])


def plot_place_choices(ev: Evaluation, sel: Selection, slice_id: int, path: Path) -> Path:
    """For one slice: chosen camera per place, and recall per place dynamic vs static (Fig. 5)."""
    t = sel.table[sel.table["slice_id"] == slice_id]
    cams = sel.cameras
    static = sel.static_by_slice[slice_id]
    fig, axes = plt.subplots(3, 1, figsize=(max(6.0, 0.18 * len(t) + 2), 6.0), sharex=True)
    ci = pd.Index(cams).get_indexer(t["chosen_camera"])
    axes[0].scatter(t["place_id"], ci, marker="s", color="#1f3b8f", label="dynamic (chosen)")
    axes[0].axhline(cams.index(static), color=FAIL_COLOUR, lw=1.5, label=f"static ({static})")
    fb = t["fallback"].to_numpy(bool)
    if fb.any():
        axes[0].scatter(t["place_id"][fb], ci[fb], marker="x", color="k", label="fell back")
    axes[0].set_yticks(range(len(cams)))
    axes[0].set_yticklabels(cams)
    axes[0].set_ylim(-0.5, len(cams) - 0.5)
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[0].set_title(f"Slice {slice_id}: camera per place and query recall at "
                      f"{threshold_label(*ev.conf.thresholds[0])}")
    for ax, pol in zip(axes[1:], ["dynamic", "static"]):
        rec = per_place_recall(ev, pol).reindex(t["place_id"])
        ax.bar(t["place_id"], rec.to_numpy(), color=OK_COLOUR if pol == "dynamic" else "#999999")
        ax.set_ylim(0, 100)
        ax.set_ylabel(f"{pol}\nrecall %")
    axes[-1].set_xlabel("place")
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
        ax.annotate(f"{r.log}/{r.slice_id}", p[:2], fontsize=7, color="#444444")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=8, markerscale=3, loc="best")
    ax.set_title("Route: camera chosen per place")
    return _save(fig, path)


def plot_image_pairs(ev: Evaluation, sel: Selection, query, path: Path, n: int = 3) -> Path | None:
    """Query images where the dynamic camera differs from the static one (Fig. 6)."""
    from PIL import Image

    pf = ev.per_frame
    dyn = pf[pf["policy"] == "dynamic"].set_index("timestamp")
    sta = pf[pf["policy"] == "static"].set_index("timestamp")
    both = dyn.merge(sta[["camera", "recalled_0", "t_err_m"]], left_index=True, right_index=True,
                     how="left", suffixes=("", "_static"))
    diff = both[(both["camera"] != both["camera_static"]) & (both["camera"] != "") & (both["place_id"] >= 0)]
    if diff.empty:
        return None
    places = diff["place_id"].drop_duplicates().to_numpy()
    picks = places[np.linspace(0, len(places) - 1, min(n, len(places))).round().astype(int)]
    frames = query.frame_by_timestamp()
    fig, axes = plt.subplots(len(picks), 2, figsize=(8.0, 3.0 * len(picks)), squeeze=False)
    centre = sel.places.centre_s
    for row, pid in zip(axes, picks):
        d = diff[diff["place_id"] == pid]
        ts = int(d.index[np.argmin(np.abs(d["s_m"].to_numpy() - centre[pid]))])
        r = d.loc[ts]
        for ax, cam, terr, label in ((row[0], r["camera_static"], r["t_err_m_static"], "static"),
                                     (row[1], r["camera"], r["t_err_m"], "dynamic")):
            fr = frames.get(ts)
            if fr is not None and cam in fr.images and query.image_path(fr, cam).exists():
                ax.imshow(np.asarray(Image.open(query.image_path(fr, cam))))
            err = "failed" if not np.isfinite(terr) else f"{terr:.2f} m"
            ax.set_title(f"place {pid}, {label}: {cam} ({err})", fontsize=9)
            ax.axis("off")
    return _save(fig, path)
