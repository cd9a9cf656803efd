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


FINGERPRINT = Path(__file__).parent / "data" / "fingerprint_tiny_e2e.json"


def test_outputs_equal_the_stored_fingerprint(tiny):
    """Data, features, maps, results (runtime aside), selection and evaluation tables are the
    same values as the stored fingerprint: a change of code that changes a number fails here.
    After a deliberate change (a new world version, a new default), store the new one with
    ``python -c "from placecam.utils.fingerprint import output_fingerprint; ..."``."""
    exp, _, _ = tiny
    want = json.loads(FINGERPRINT.read_text())
    got = output_fingerprint(exp)
    assert {k: got.get(k) for k in want} == want
    assert set(got) == set(want)


def test_second_run_skips_every_stage(tiny):
    exp, _, conf = tiny
    lines = []
    run_experiment(conf, exp, echo=lines.append)
    assert all("up to date" in ln for ln in lines if ln.startswith("[")), lines
