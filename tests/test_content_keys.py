"""An experiment re-runs exactly what its changed inputs touch: a query pointed at another
traverse with the same image names is extracted and localized again (never a stale result),
and ``placecam run --dry-run`` says which stages would run and why."""

from __future__ import annotations

import shutil

import pandas as pd
import pytest

from kapture_fixtures import make_dataset
from placecam.cli import main
from placecam.config import load_config
from placecam.experiment import run_experiment


def _config(tmp_path, query):
    toml = tmp_path / "exp.toml"
    toml.write_text(f"""name = "content keys"
workers = 1
ablation = false
[data]
source = "kapture"
mapping = "{tmp_path / 'a' / 'mapping'}"
training = "{tmp_path / 'a' / 'query'}"
query = "{query}"
[selection]
min_samples = 1
[selection.places]
length_m = 2.0
stride_m = 1.0
slice_m = 4.0
""")
    return toml


@pytest.fixture(scope="module")
def two_routes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("keys")
    make_dataset(tmp / "a", n_map=10, n_query=6, seed=0)
    make_dataset(tmp / "b", n_map=10, n_query=6, seed=7)  # other images, the same names
    return tmp


def test_a_query_at_another_path_with_the_same_names_is_extracted_and_localized_again(
        two_routes, capsys):
    """The probe's case: same names, other images; features skipped by name gave 27 %."""
    tmp = two_routes
    exp = tmp / "exp"
    lines = []
    run_experiment(load_config(_config(tmp, tmp / "a" / "query")), exp, echo=lines.append)
    first = pd.read_parquet(exp / "results" / "query.parquet")
    lines.clear()
    run_experiment(load_config(_config(tmp, tmp / "a" / "query")), exp, echo=lines.append)
    assert all("up to date" in ln for ln in lines), lines
    toml = _config(tmp, tmp / "b" / "query")
    main(["run", str(toml), "--out", str(exp), "--dry-run"])
    out = capsys.readouterr().out.splitlines()
    assert "[features_mapping] up to date" in out
    assert "[features_query] would run: its input changed: query" in out
    assert "[localize_query] would run: after features_query" in out
    assert "[localize_training] up to date" in out
    lines.clear()
    run_experiment(load_config(toml), exp, echo=lines.append)
    ran = {ln.split("]")[0][1:] for ln in lines if "running" in ln}
    assert ran == {"features_query", "localize_query", "evaluate_query", "report"}
    second = pd.read_parquet(exp / "results" / "query.parquet")
    fresh = tmp / "fresh"
    run_experiment(load_config(toml), fresh, echo=lambda s: None)
    cols = [c for c in second.columns if c != "runtime_s"]
    pd.testing.assert_frame_equal(second[cols],
                                  pd.read_parquet(fresh / "results" / "query.parquet")[cols])
    assert not first[cols].equals(second[cols])


def test_a_dry_run_of_a_new_folder_runs_nothing(two_routes, tmp_path, capsys):
    toml = _config(two_routes, two_routes / "a" / "query")
    main(["run", str(toml), "--out", str(tmp_path / "new"), "--dry-run"])
    out = capsys.readouterr().out.splitlines()
    assert out[:2] == ["[data] would run: never ran", "[features_mapping] would run: after data"]
    assert "[report] would run: after select, evaluate_query" in out
    assert not (tmp_path / "new").exists()
    shutil.rmtree(tmp_path, ignore_errors=True)
