"""Configuration, stage caching and the report, without running the image pipeline."""

from pathlib import Path

import numpy as np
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


def test_a_stage_runs_exactly_when_its_configuration_inputs_or_dependencies_change(tmp_path):
    calls = []
    out, out_b = tmp_path / "a.txt", tmp_path / "b.txt"
    data = tmp_path / "data"
    data.mkdir()
    (data / "records.txt").write_text("1, FL, FL/1.jpg\n")

    def fn():
        calls.append("a")
        out.write_text("x")

    def fn_b():
        calls.append("b")
        out_b.write_text("b")

    conf = preset("tiny")

    def both(key, r=None):
        r = r or Runner(tmp_path, conf, echo=lambda s: None)
        r.stage("a", key, [], [out], fn, inputs={"data": data})
        r.stage("b", {}, ["a"], [out_b], fn_b)
        return r

    both({"v": 1})
    assert calls == ["a", "b"]
    both({"v": 1})  # a new run reads run.json: nothing changed
    assert calls == ["a", "b"]
    both({"v": 2})  # configuration changed: a, and b after it
    assert calls == ["a", "b", "a", "b"]
    (data / "records.txt").write_text("1, FL, FL/2.jpg\n")  # the input's content changed
    both({"v": 2})
    assert calls[-2:] == ["a", "b"] and len(calls) == 6
    out.unlink()  # a missing output re-runs its stage; same key, so b stays up to date
    both({"v": 2})
    assert calls[-1] == "a" and len(calls) == 7
    lines = []
    r = Runner(tmp_path, conf, echo=lines.append, dry_run=True)
    (data / "extra.txt").write_text("new")
    both({"v": 2}, r)
    assert lines == ["[a] would run: its input changed: data", "[b] would run: after a"]
    assert len(calls) == 7  # a dry run runs nothing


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


def test_the_report_opens_with_what_the_run_found_and_contrasts_the_two_cameras(tmp_path):
    from placecam.report.figures import contrasting_frames

    sel = select(results=DATA / "training_results.csv", frames=DATA / "training_frames.csv",
                 out=tmp_path, logs=DATA / "logs.csv",
                 conf=SelectionConfig(places=PlaceConfig(slice_m=300))).selection
    ev = evaluate(results=DATA / "query_results.csv", frames=DATA / "query_frames.csv",
                  selection=tmp_path / "selection.json", out=tmp_path / "eval").evaluation
    c = contrasting_frames(ev, 3)
    # Figure 6: frames of distinct places, static failing first, then (one) the reverse
    assert list(c["case"]) == ["static fails", "static fails", "dynamic fails"]
    assert c["place_id"].is_unique
    wins = c[c["case"] == "static fails"]
    assert (~np.isfinite(wins["t_err_m_static"]) | (wins["t_err_m_static"] > 0.25)).all()
    assert (wins["t_err_m"] <= 0.25).all()
    html = build_report(tmp_path, {"query": ev}, sel, title="example").read_text()
    first = html.split("What this run found.</b>")[1].split("</p>")[0]
    assert "in 2 slices, the static camera fails 0 / 0 / 0 slices at 0.25 / 0.5 / 5 m" in first
    assert "each localizing 1.0 camera per frame" in first


def test_figure_6_names_a_place_by_its_slice_and_its_metres_on_figure_5s_axis(tmp_path):
    """On one continuous route Figure 5's axis is the route metres of the place centres; every
    place is named by the log and slice the route map labels (``log1/0``)."""
    from placecam.report.figures import place_axis, slice_names

    sel = select(results=DATA / "training_results.csv", frames=DATA / "training_frames.csv",
                 out=tmp_path, logs=DATA / "logs.csv",
                 conf=SelectionConfig(places=PlaceConfig(slice_m=300))).selection
    x, cuts, stride = place_axis(sel)
    assert len(cuts) == 0 and stride == 10.0
    np.testing.assert_allclose(x.to_numpy(), sel.places.centre_s)
    names = slice_names(sel)
    slices = sel.segmentation.slices
    assert list(dict.fromkeys(names)) == [f"{r.log}/{r.slice_id}" for r in slices.itertuples()]
    assert len(names) == len(x) == len(sel.table)  # by place row


def test_the_tables_beside_the_papers_head_our_columns_with_our_own_tolerances():
    """Our first tolerance of 0.1 m stands beside the paper's 0.25 m: the header says 0.1 m."""
    from types import SimpleNamespace

    from placecam.report.html import _header, _ours_headers

    ev = SimpleNamespace(conf=SimpleNamespace(thresholds=[(0.1, 1.0), (0.5, 5.0), (5.0, 10.0)]))
    h = _ours_headers(ev)
    assert h == {"ours_r025": "ours .1m/1deg", "ours_r05": "ours .5m/5deg",
                 "ours_r5": "ours 5m/10deg"}
    assert _header("paper_r025", h) == "paper .25 m" and _header("ours_km", h) == "ours: km failed"
