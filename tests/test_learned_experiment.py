"""The tiny experiment end to end with XFeat features (placecam[learned]): every stage, every
policy, and a second run that skips every stage."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pandas as pd
import pytest

pytest.importorskip("torch", reason="the learned extras are installed in CI (.ci/run)")
from placecam.learned import base  # noqa: E402

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not base.available("xfeat"), reason="placecam[xfeat] missing")]


@pytest.fixture(scope="module")
def tiny_xfeat(tmp_path_factory):
    from placecam.config import preset
    from placecam.experiment import run_experiment

    exp = tmp_path_factory.mktemp("tiny_xfeat")
    conf = preset("tiny")
    conf.data.length_m = 70.0  # as tests/test_end_to_end.py
    conf.data.size = [320, 240]
    conf.ablation = False
    conf.features = {"extractor": "xfeat", "max_keypoints": 1024}
    conf.mapping = {"matcher": "nn-mutual"}
    # LighterGlue where it counts, on the query images (two map images each keeps CI short)
    conf.localize = {"matcher": "lighterglue", "top_k": 2}
    report = run_experiment(conf, exp, echo=lambda s: None)
    return exp, report, conf


def test_every_stage_runs_with_xfeat(tiny_xfeat):
    exp, report, _ = tiny_xfeat
    assert report.exists()
    with h5py.File(exp / "features" / "query.h5", "r") as f:
        assert f.attrs["extractor"] == "xfeat" and f.attrs["descriptor_dim"] == 64
    stats = json.loads((exp / "maps" / "stats.json").read_text())
    assert stats["conf"]["matcher"] == "nn-mutual"
    assert all(m["num_points3D"] > 500 for m in stats["maps"].values()), stats["maps"]
    res = pd.read_parquet(exp / "results" / "query.parquet")
    assert set(res["camera"]) == {"FL", "FR", "SL", "SR", "gpnp"}
    assert np.isfinite(res.loc[res.success, "t_err_m"]).all()
    s = pd.read_csv(exp / "eval" / "query" / "summary.csv")
    s = s[s["log"] == "All"].pivot(index="policy", columns="threshold", values="recall_percent")
    assert s.loc["oracle_frame", "5m/10deg"] > 80.0
    assert s.loc["dynamic", ".5m/5deg"] > 50.0


def test_a_second_run_skips_every_stage(tiny_xfeat):
    from placecam.experiment import run_experiment

    exp, _, conf = tiny_xfeat
    lines = []
    run_experiment(conf, exp, echo=lines.append)
    assert all("up to date" in ln for ln in lines if ln.startswith("[")), lines
