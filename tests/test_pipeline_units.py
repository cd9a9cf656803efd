"""Configuration, stage caching and the report, without running the image pipeline."""

from pathlib import Path

import pandas as pd
import pytest

from placecam.ablation import ablation
from placecam.api import evaluate, select
from placecam.config import load_config, preset
from placecam.data.frames import read_frames
from placecam.data.results import read_results
from placecam.errors import InputError
from placecam.experiment import Runner
from placecam.report import build_report
from placecam.selection.places import PlaceConfig, read_logs
from placecam.selection.table import SelectionConfig

DATA = Path(__file__).parent / "data"


def test_presets_load_with_paper_defaults():
    c = preset("demo")
    assert c.data.scenario == "demo"
    assert c.selection.cost.p == 2.0 and c.selection.cost.x_max == 2.0
    assert c.selection.cost.bandwidth == 0.1 and c.selection.cost.n_samples == 10_000
    assert c.selection.places.length_m == 40.0 and c.selection.places.stride_m == 10.0
    assert c.evaluate.thresholds == [(0.25, 2.0), (0.5, 5.0), (5.0, 10.0)]


def test_unknown_config_key_names_the_file(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text("[selection.cost]\npp = 3\n")
    with pytest.raises(InputError, match=r"exp.toml: unknown keys \['pp'\] in \[selection.cost\]"):
        load_config(p)


def test_kapture_source_requires_its_traverses(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text('[data]\nsource = "kapture"\nmapping = "m"\n')
    with pytest.raises(InputError, match="data.training"):
        load_config(p)


def test_stage_is_skipped_when_key_and_outputs_are_unchanged(tmp_path):
    calls = []
    out = tmp_path / "a.txt"

    def fn():
        calls.append(1)
        out.write_text("x")

    conf = preset("tiny")
    r = Runner(tmp_path, conf, echo=lambda s: None)
    r.stage("a", {"v": 1}, [], [out], fn)
    r = Runner(tmp_path, conf, echo=lambda s: None)  # a new run reads run.json
    r.stage("a", {"v": 1}, [], [out], fn)
    assert len(calls) == 1
    r.stage("a", {"v": 2}, [], [out], fn)  # changed configuration re-runs
    assert len(calls) == 2
    out.unlink()  # missing output re-runs
    r.stage("a", {"v": 2}, [], [out], fn)
    assert len(calls) == 3
    out_b = tmp_path / "b.txt"
    r.stage("b", {}, ["a"], [out_b], lambda: out_b.write_text("b"))
    assert (tmp_path / "run.json").exists()
    # when a dependency runs again, the stages after it run again too
    import time as _t

    _t.sleep(1.1)
    out.unlink()
    r.stage("a", {"v": 2}, [], [out], fn)
    before = r.state["b"]["finished"]
    _t.sleep(1.1)
    r.stage("b", {}, ["a"], [out_b], lambda: out_b.write_text("b"))
    assert r.state["b"]["finished"] != before


def test_report_and_ablation_on_the_example_tables(tmp_path):
    sel = select(results=DATA / "training_results.csv", frames=DATA / "training_frames.csv",
                 out=tmp_path, logs=DATA / "logs.csv",
                 conf=SelectionConfig(places=PlaceConfig(slice_m=300))).selection
    ev = evaluate(results=DATA / "query_results.csv", frames=DATA / "query_frames.csv",
                  selection=tmp_path / "selection.json", out=tmp_path / "eval").evaluation
    ab = ablation(read_results(DATA / "training_results.csv"), read_frames(DATA / "training_frames.csv"),
                  read_results(DATA / "query_results.csv"), read_frames(DATA / "query_frames.csv"),
                  sel, read_logs(DATA / "logs.csv"))
    assert len(ab) == 8
    base = ab[(ab.p == 2.0) & (ab.bandwidth == 0.1) & (ab.x_max == 2.0)]
    assert (base["places_changed_percent"] == 0.0).all()
    rep = build_report(tmp_path, {"query": ev}, sel, ablation=ab, title="example")
    html = rep.read_text()
    for section in ("Table I", "Failed slices", "Figures 3 and 4", "Figure 5", "Route map",
                    "Ablation", "Compute cost"):
        assert section in html
    for png in ("slices_static.png", "slices_dynamic.png", "place_choices.png", "route_map.png"):
        assert (tmp_path / "eval" / png).stat().st_size > 5000
    assert html.count("data:image/png;base64") == 4
    assert pd.read_csv(tmp_path / "eval" / "failures.csv").shape[0] == 30
