"""Inputs that once gave a silently wrong result (exit 0) are errors naming the file or option:
kapture paths without source = 'kapture', a stale prior table, a day half-life on frame-index
times, fractional frame counts; and the inputs a stage reads are its key, the top-level seed
the base of every seed."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
import pytest

from placecam import api
from placecam.cli import main
from placecam.commands.selection import _place_conf
from placecam.config import (
    SEED_KEYS,
    ExperimentConfig,
    as_plain,
    config_from_dict,
    load_config,
    preset,
)
from placecam.errors import InputError
from placecam.localization.priors import save_retrieval_recall
from placecam.localize import default_conf as localize_defaults
from placecam.mapping import default_conf as mapping_defaults
from placecam.selection.cost import CostConfig
from placecam.selection.places import PlaceConfig
from placecam.selection.store import check_day_weighting, select_from_store, update_store
from placecam.selection.table import SelectionConfig

DATA = Path(__file__).parent / "data"
TRAIN = {"results": DATA / "training_results.csv", "frames": DATA / "training_frames.csv"}
EXACT = SelectionConfig(places=PlaceConfig(slice_m=300.0), cost=CostConfig(method="exact"))
KAPTURE_PATH = ("a kapture path, read only with source = 'kapture'; with source = 'synth' "
                "(the default) the synthetic world would be generated instead")
SYNTH_OPTION = ("an option of the synthetic world, read only with source = 'synth'; with "
                "source = 'kapture' it would be ignored")
STALE = "a stale table of another localization (localize again, or remove it)"


def cli(args: list, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    return exc.value.code, capsys.readouterr().err.strip()


# ------------------------------------------------------------------ 1. [data] keys and source

def test_kapture_paths_without_source_kapture_are_refused_naming_the_first(tmp_path, capsys):
    p = tmp_path / "mine.toml"
    p.write_text('name = "my route"\n[data]\nmapping = "/data/route/mapping"\n'
                 'training = "/data/route/training"\nquery = "/data/route/query"\n'
                 'logs = "/data/route/logs.csv"\n')
    code, err = cli(["run", p, "--dry-run", "--out", tmp_path / "exp"], capsys)
    assert (code, err) == (2, f"error: {p}: data.mapping: {KAPTURE_PATH}")
    p.write_text('[data]\nsource = "synth"\nlogs = "logs.csv"\n')
    with pytest.raises(InputError) as exc:
        load_config(p)
    assert str(exc.value) == f"{p}: data.logs: {KAPTURE_PATH}"
    assert not (tmp_path / "exp").exists()


@pytest.mark.parametrize("line", ['scenario = "paper"', "seed = 3", "length_m = 50.0",
                                  "size = [640, 480]", 'traverses = ["query"]',
                                  "gnss_sigma_m = 5.0"])
def test_an_option_of_the_synthetic_world_with_source_kapture_is_refused(tmp_path, line):
    p = tmp_path / "exp.toml"
    p.write_text(f'[data]\nsource = "kapture"\nmapping = "m"\ntraining = "t"\nquery = "q"\n'
                 f"{line}\n")
    with pytest.raises(InputError) as exc:
        load_config(p)
    assert str(exc.value) == f"{p}: data.{line.split()[0]}: {SYNTH_OPTION}"


def test_a_kapture_configuration_and_the_presets_still_read_and_read_back():
    d = {"data": {"source": "kapture", "mapping": "m", "training": "t", "query": "q"}}
    conf = config_from_dict(d)
    assert as_plain(config_from_dict(as_plain(conf))) == as_plain(conf)  # run.json's record
    for name in ("tiny", "demo", "paper", "calibration"):
        assert preset(name).data.source == "synth"


# ------------------------------------------------------------- 2. prior table and retrieval.csv

def _evaluate_inputs(tmp_path: Path) -> tuple[Path, Path]:
    """The example query results (as ``query.csv``) and a selection learned on the example."""
    res = tmp_path / "res" / "query.csv"
    res.parent.mkdir()
    shutil.copy(DATA / "query_results.csv", res)
    api.select(**TRAIN, out=tmp_path / "sel", conf=EXACT)
    return res, tmp_path / "sel"


def _prior(path: Path, traverse: str, timestamps: list[int]) -> None:
    pd.DataFrame({"traverse": traverse, "timestamp": timestamps, "camera": "FL",
                  "prior": "gnss", "rank": 0, "map_image": "m.png",
                  "distance_m": [3.0, 50.0][:len(timestamps)]}).to_csv(path, index=False)


def _evaluate(res: Path, sel: Path, out: Path):
    return api.evaluate(results=res, frames=DATA / "query_frames.csv", selection=sel, out=out)


def test_a_prior_table_of_another_traverse_or_timestamps_is_an_error_naming_it(tmp_path):
    res, sel = _evaluate_inputs(tmp_path)
    prior = res.with_name("query_prior.csv")
    _prior(prior, "old_run", [5000, 5001])
    with pytest.raises(InputError) as exc:
        _evaluate(res, sel, tmp_path / "ev")
    assert str(exc.value) == (f"{prior}: the prior table is of traverse old_run and the results "
                              f"beside it of query: {STALE}")
    assert not (tmp_path / "ev").exists()  # refused before any output is written
    _prior(prior, "query", [1, 5001])
    with pytest.raises(InputError) as exc:
        _evaluate(res, sel, tmp_path / "ev")
    assert str(exc.value) == (f"{prior}: 1 of its 2 rows have a timestamp the results beside "
                              f"it do not have (first: 1): {STALE}")


def test_evaluate_writes_the_recall_of_a_matching_prior_table_and_removes_an_earlier_one(
        tmp_path):
    res, sel = _evaluate_inputs(tmp_path)
    _prior(res.with_name("query_prior.csv"), "query", [5000, 5001])
    ev = _evaluate(res, sel, tmp_path / "ev")
    rec = pd.read_csv(ev.paths["retrieval"])
    assert rec[["traverse", "camera", "images", "recall@1_10m"]].values.tolist() == [
        ["query", "FL", 2, 0.5]]
    res.with_name("query_prior.csv").unlink()
    ev = _evaluate(res, sel, tmp_path / "ev")  # no prior table now: no retrieval.csv
    assert "retrieval" not in ev.paths and not (tmp_path / "ev" / "retrieval.csv").exists()
    assert save_retrieval_recall(None, tmp_path / "ev") is None  # nothing to remove: fine


# ------------------------------------------------------------------ 3. half-life in days

DAY_MESSAGE = ("half-life in days: the store's capture times span {} oldest to newest, less "
               "than one second in microseconds: frame indices, not microsecond times, and "
               "every sample would weigh the same; give a half-life in traverses "
               "(--half-life-traverses)")


def test_a_half_life_in_days_on_frame_index_times_is_refused(tmp_path, capsys):
    update_store(tmp_path / "st", **TRAIN, selection_conf=EXACT)
    with pytest.raises(InputError) as exc:
        select_from_store(tmp_path / "st", None, EXACT, half_life_days=7.0)
    assert str(exc.value) == DAY_MESSAGE.format(599)  # timestamps 1000 .. 1599
    code, err = cli(["select", "--store", tmp_path / "st", "--out", tmp_path / "sel",
                     "--half-life-days", "7"], capsys)
    assert (code, err) == (2, "error: " + DAY_MESSAGE.format(599))
    assert not (tmp_path / "sel").exists()
    sel = select_from_store(tmp_path / "st", None, EXACT, half_life_traverses=2.0)
    assert sel.places.n > 0


def test_a_half_life_in_days_needs_the_store_to_span_one_second():
    with pytest.raises(InputError) as exc:
        check_day_weighting({"a": 0, "b": 500_000}, {"a": 200, "b": 999_999})
    assert str(exc.value) == DAY_MESSAGE.format(999_999)
    check_day_weighting({"a": 0, "b": 500_000}, {"a": 200, "b": 1_000_000})


# ------------------------------------------------------------------ 4. the calibration study

def test_the_calibration_study_evaluation_is_keyed_by_the_logs_it_reads(tmp_path):
    from placecam import experiment
    from placecam.studies.rig_calibration import study_levels

    conf = config_from_dict({"ablation": {"calibration": {"rotation_deg": [0.0],
                                                          "translation_cm": [0.0]}}})
    x = experiment._Experiment(conf, tmp_path / "exp", lambda s: None, dry_run=True)
    seen: dict[str, dict | None] = {}

    def record(name, key, deps, outputs, fn, inputs=None):
        seen[name] = inputs

    x.run.stage = record
    study = conf.calibration_study
    level = study_levels(study.rotation_deg, study.translation_cm, study.levels)[0]
    last = experiment._calibration_level_stages(x, level, study, {})
    assert seen[last] == {"logs": tmp_path / "exp" / "data" / "logs.csv"}


# ------------------------------------------------------------------ 5. the top-level seed

def test_the_top_level_seed_is_the_default_of_every_seed_not_set_on_its_own():
    conf = config_from_dict({"seed": 7, "evaluate": {"seed": 2},
                             "ablation": {"calibration": {"rotation_deg": [0.0]}}})
    assert (conf.seed, conf.data.seed, conf.selection.cost.seed, conf.evaluate.seed) == \
        (7, 7, 7, 2)
    assert conf.calibration_study.seed == 7
    assert conf.mapping == {"seed": 7}
    assert conf.localize == {"pnp": {"seed": 7}, "gpnp": {"seed": 7}, "retrieval": {"seed": 7}}
    assert {k.split(".")[0] for k in SEED_KEYS} == {"data", "selection", "evaluate", "ablation",
                                                    "mapping", "localize"}
    assert as_plain(config_from_dict(as_plain(conf))) == as_plain(conf)  # run.json's record
    kapture = config_from_dict({"seed": 7, "data": {"source": "kapture", "mapping": "m",
                                                    "training": "t", "query": "q"}})
    assert kapture.data.seed == 0 and kapture.selection.cost.seed == 7
    assert config_from_dict({"seed": 7}).calibration_study is None  # no study switched on


def test_without_a_top_level_seed_every_seed_keeps_its_default(tmp_path):
    assert as_plain(config_from_dict({})) == as_plain(ExperimentConfig())  # the presets' case
    assert as_plain(config_from_dict({"seed": 0})) == as_plain(ExperimentConfig())
    assert localize_defaults["pnp"]["seed"] == localize_defaults["gpnp"]["seed"] == \
        localize_defaults["retrieval"]["seed"] == mapping_defaults["seed"] == 0
    p = tmp_path / "exp.toml"
    p.write_text("seed = -1\n")
    with pytest.raises(InputError) as exc:
        load_config(p)
    assert str(exc.value) == f"{p}: seed: must be a finite integer >= 0, got -1"


# ------------------------------------------------------------------ 6. frames mode

@pytest.mark.parametrize("cmd", ["select", "update"])
def test_fractional_frame_counts_in_frames_mode_are_refused(tmp_path, capsys, cmd):
    base = ["select", "--results", TRAIN["results"], "--frames", TRAIN["frames"], "--out",
            tmp_path / "o"] if cmd == "select" else [
        "update", "--store", tmp_path / "st", "--results", TRAIN["results"], "--frames",
        TRAIN["frames"]]
    code, err = cli([*base, "--place-mode", "frames", "--place-length", "40.9"], capsys)
    assert (code, err) == (2, "error: --place-length: must be an integer, got 40.9")
    code, err = cli([*base, "--place-mode", "frames", "--place-stride", "10.7"], capsys)
    assert (code, err) == (2, "error: --place-stride: must be an integer, got 10.7")
    assert not (tmp_path / "o").exists() and not (tmp_path / "st").exists()


def test_whole_frame_counts_and_fractional_metres_are_kept():
    pc = _place_conf("frames", 40.0, 10.0, 1000.0, 30.0)
    assert (pc.length_frames, pc.stride_frames) == (40, 10)
    assert isinstance(pc.length_frames, int)
    pc = _place_conf("distance", 40.9, 10.7, 1000.0, 30.0)
    assert (pc.length_m, pc.stride_m, pc.length_frames) == (40.9, 10.7, 40)


def test_a_tolerance_with_frames_given_as_a_table_is_refused_by_update(tmp_path):
    import pandas as pd

    from placecam.selection.store import update_store

    frames = pd.read_csv("tests/data/training_frames.csv")
    with pytest.raises(InputError) as exc:
        update_store(tmp_path / "store", "tests/data/training_results.csv", frames,
                     time_tolerance_us=5000)
    assert str(exc.value) == ("time_tolerance_us: is 5000, but the frames are a table, whose "
                              "rows are frames already: only a kapture folder's images are "
                              "grouped by time")
    assert not (tmp_path / "store").exists()
