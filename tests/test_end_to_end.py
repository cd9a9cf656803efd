"""The whole experiment on the tiny synthetic route: artefacts, tables and their consistency."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from placecam.config import preset
from placecam.experiment import run_experiment
from placecam.selection.policies import DEFAULT_POLICIES
from placecam.utils.fingerprint import output_fingerprint


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    exp = tmp_path_factory.mktemp("tiny")
    conf = preset("tiny")
    conf.data.length_m = 70.0  # a shorter, smaller tiny route keeps the test to a minute or two
    conf.data.size = [320, 240]
    report = run_experiment(conf, exp, echo=lambda s: None)
    return exp, report, conf


def test_artefacts_exist(tiny):
    exp, report, _ = tiny
    assert report.exists() and report.stat().st_size > 50_000
    for p in ("selection.json", "selection.parquet", "results/training.parquet", "results/query.parquet",
              "maps/stats.json", "features/query.h5", "eval/query/summary.md", "eval/query/summary.tex",
              "eval/query/slices.csv", "eval/query/failures.csv", "eval/query/compute.csv", "run.json"):
        assert (exp / p).exists(), p
    run = json.loads((exp / "run.json").read_text())
    assert {"data", "maps", "localize_training", "select", "evaluate_query", "report"} <= set(run["stages"])
    assert run["versions"]["pycolmap"].startswith("4.2")


def test_tables_have_every_policy_and_threshold(tiny):
    exp, _, conf = tiny
    s = pd.read_csv(exp / "eval" / "query" / "summary.csv")
    assert set(s["policy"]) == set(DEFAULT_POLICIES)
    assert set(s["threshold"]) == {".25m/2deg", ".5m/5deg", "5m/10deg"}


def test_numbers_are_consistent(tiny):
    exp, _, _ = tiny
    s = pd.read_csv(exp / "eval" / "query" / "summary.csv")
    s = s[s["log"] == "All"].pivot(index="policy", columns="threshold", values="recall_percent")
    s = s[[".25m/2deg", ".5m/5deg", "5m/10deg"]]
    assert (s.diff(axis=1).iloc[:, 1:] >= -1e-9).all().all()  # monotone in the tolerance
    single = ["random", "static", "num3d", "inliers", "inlier_ratio", "dynamic", "hybrid", "oracle_place"]
    for pol in single:
        assert (s.loc["oracle_frame"] >= s.loc[pol] - 1e-9).all(), pol
    comp = pd.read_csv(exp / "eval" / "query" / "compute.csv").set_index("policy")
    assert comp.loc["dynamic", "cameras_per_frame"] == 1.0
    assert comp.loc["inliers", "cameras_per_frame"] > 3.0
    res = pd.read_parquet(exp / "results" / "query.parquet")
    assert set(res["camera"]) == {"FL", "FR", "SL", "SR", "gpnp"}
    # The localizer works on the tiny route: the best camera recalls most frames at 5 m
    assert s.loc["oracle_frame", "5m/10deg"] > 80.0
    assert np.isfinite(res.loc[res.success, "t_err_m"]).all()


SUMMARY = Path(__file__).parent / "data" / "summary_tiny_e2e.json"


def test_outputs_give_the_stored_summary(tiny):
    """Images, frames, keypoints, 3D points, localized images and their errors, the chosen
    cameras, recall and failed slices are the stored values within the tolerances that hold
    across machines: a change of code that changes behaviour fails here. After a deliberate
    change (a new world version, a new default), store the new one with
    ``python benchmarks/fingerprint.py EXP --out tests/data/summary_tiny_e2e.json``; for a
    bit-exact check of a refactoring on one machine, compare ``--digests`` before and after."""
    from placecam.utils.fingerprint import output_summary, summary_mismatches

    exp, _, _ = tiny
    want = json.loads(SUMMARY.read_text())
    assert summary_mismatches(output_summary(exp), want) == {}


def test_second_run_skips_every_stage(tiny):
    exp, _, conf = tiny
    lines = []
    run_experiment(conf, exp, echo=lines.append)
    assert all("up to date" in ln for ln in lines if ln.startswith("[")), lines


def test_the_api_runs_every_stage_as_a_notebook_would(tiny, tmp_path):
    """The README's notebook: every stage through placecam.api gives the experiment's outputs."""
    from placecam import api
    from placecam.data.kapture_io import read_traverse

    exp, _, conf = tiny
    nb = tmp_path / "nb"
    data = api.synth(out=nb / "data", scenario="tiny", length_m=conf.data.length_m,
                     size=tuple(conf.data.size), traverses=["mapping", "training", "query"],
                     workers=2, progress=False)
    feats = {t: api.extract_features(traverse=d, out=nb / "features" / f"{t}.h5", workers=2,
                                     progress=False)
             for t, d in data.traverses.items()}
    n_frames = {t: len(read_traverse(d).frames) for t, d in data.traverses.items()}
    assert {t: (f.num_images, f.num_failed) for t, f in feats.items()} == {
        t: (4 * n, 0) for t, n in n_frames.items()}
    maps = api.build_maps(mapping=data.traverses["mapping"], features=feats["mapping"].path,
                          out=nb / "maps")
    assert set(maps.stats["maps"]) == {"FL", "FR", "SL", "SR"}
    res = {t: api.localize(maps_dir=maps.out_dir, query=data.traverses[t],
                           query_features=feats[t].path, out=nb / "results", workers=2,
                           gpnp=t != "training", progress=False)
           for t in ("training", "query")}
    assert res["query"].path == nb / "results" / "query.parquet"
    assert len(res["query"].table) == len(pd.read_parquet(exp / "results" / "query.parquet"))
    sel = api.select(results=res["training"].path, frames=data.traverses["training"], out=nb,
                     logs=data.paths["logs"], conf=conf.selection)
    ev = api.evaluate(results=res["query"].path, frames=data.traverses["query"],
                      selection=sel.paths["json"], out=nb / "eval" / "query", conf=conf.evaluate)
    rep = api.report(exp_dir=nb)
    assert rep.path.exists() and rep.path.stat().st_size > 50_000
    assert (nb / "selection.json").read_bytes() == (exp / "selection.json").read_bytes()
    s = pd.read_csv(exp / "eval" / "query" / "summary.csv").set_index(["policy", "log",
                                                                          "threshold"])
    assert ev.summary.loc["dynamic", ("All", ".25m/2deg")] == pytest.approx(
        s.loc[("dynamic", "All", ".25m/2deg"), "recall_percent"])
    got = output_fingerprint(nb)
    want = output_fingerprint(exp)
    for k in ("results/query.parquet", "results/training.parquet", "selection.parquet",
              "eval/query/summary.csv", "eval/query/failures.csv", "maps/FL", "data/query"):
        assert got[k] == want[k], k
