"""The paper's published numbers (Tables I-II, failed slices), to stand beside ours."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pandas as pd

from ..evaluate import Evaluation
from ..selection.policies import POLICY_NAMES

PAPER_POLICIES = ["random", "static", "num3d", "inliers", "inlier_ratio", "gpnp", "dynamic"]


def _read(name: str) -> pd.DataFrame:
    with resources.files("placecam.report").joinpath(name).open("r") as f:
        return pd.read_csv(f, comment="#")


def paper_table1() -> pd.DataFrame:
    return _read("paper_table1.csv")


def paper_static_recall() -> dict[str, float]:
    """The paper's static camera: recall (%) at (0.25 m, 2 deg) per environment (lower case),
    the figure a synthetic world's best single camera is held against."""
    p = paper_table1()
    p = p[p["method"] == "Static cam"]
    return dict(zip(p["env"].str.lower(), p["r025"].astype(float), strict=True))


def paper_table2() -> pd.DataFrame:
    return _read("paper_table2.csv")


def paper_slices() -> pd.DataFrame:
    return _read("paper_slices.csv")


def table1_side_by_side(ev: Evaluation) -> pd.DataFrame:
    """Ours vs the paper per environment and tolerance, for the paper's seven methods.

    Our logs are matched to the paper's by environment name (highway, airport, urban,
    university, suburban); logs without a counterpart are left out.
    """
    p = paper_table1()
    p["env_l"] = p["env"].str.lower()
    s = ev.summary
    rows = []
    ours_envs = _log_envs(ev)
    for pol in PAPER_POLICIES:
        if pol not in s.index:
            continue
        name = POLICY_NAMES[pol]
        for log, env in ours_envs.items():
            pr = p[(p["method"] == name) & (p["env_l"] == env)]
            if pr.empty:
                continue
            ths = list(dict.fromkeys(s.columns.get_level_values(1)))
            ours = [s.loc[pol, (log, th)] for th in ths]
            paper = pr[["r025", "r05", "r5"]].to_numpy()[0]
            rows.append({"method": name, "log": log, "env": env,
                         **{f"ours_{k}": v for k, v in zip(["r025", "r05", "r5"], ours)},
                         **{f"paper_{k}": v for k, v in zip(["r025", "r05", "r5"], paper)}})
    return pd.DataFrame(rows)


def _log_envs(ev: Evaluation) -> dict[str, str]:
    sl = ev.slices.drop_duplicates("log")
    return {str(r.log): str(r.env or r.log).lower() for r in sl.itertuples()}


def table2_side_by_side(ev: Evaluation) -> pd.DataFrame:
    """Ours (all logs of the time-gap query) vs the paper's Table II."""
    p = paper_table2()
    s = ev.summary
    ths = list(dict.fromkeys(s.columns.get_level_values(1)))
    rows = []
    for pol in PAPER_POLICIES:
        if pol not in s.index:
            continue
        pr = p[p["method"] == POLICY_NAMES[pol]]
        ours = [s.loc[pol, ("All", th)] for th in ths]
        paper = pr[["r025", "r05", "r5"]].to_numpy()[0] if len(pr) else [np.nan] * 3
        rows.append({"method": POLICY_NAMES[pol],
                     **{f"ours_{k}": v for k, v in zip(["r025", "r05", "r5"], ours)},
                     **{f"paper_{k}": v for k, v in zip(["r025", "r05", "r5"], paper)}})
    return pd.DataFrame(rows)


def failures_side_by_side(ev: Evaluation) -> pd.DataFrame:
    """Failed-slice percentages of static vs dynamic, ours and the paper's."""
    p = paper_slices()
    f = ev.failures
    rows = []
    for pol in ("static", "dynamic"):
        for r in f[f["policy"] == pol].itertuples():
            pr = p[(p["method"] == POLICY_NAMES[pol]) & np.isclose(p["tolerance_m"], r.tolerance_m)]
            rows.append({"method": POLICY_NAMES[pol], "tolerance": f"{r.tolerance_m:g} m",
                         "ours_failed": f"{r.failed_slices}/{r.total_slices}",
                         "ours_percent": r.percent, "ours_km": r.km_failed,
                         "paper_failed": f"{int(pr.failed_slices.iloc[0])}/{int(pr.total_slices.iloc[0])}" if len(pr) else "",
                         "paper_percent": float(pr.percent.iloc[0]) if len(pr) else np.nan})
    return pd.DataFrame(rows)
