"""``placecam select`` / ``evaluate`` on the shipped example tables, and bad input."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from placecam.api import evaluate, select
from placecam.errors import InputError
from selection_fixtures import frames_table, two_camera_training

DATA = Path(__file__).parent / "data"


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "placecam.cli", *args], capture_output=True, text=True)


def test_readme_example_select_and_evaluate(tmp_path):
    r = run_cli("select", "--results", str(DATA / "training_results.csv"),
                "--frames", str(DATA / "training_frames.csv"), "--logs", str(DATA / "logs.csv"),
                "--slice-m", "300", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "57 places" in r.stdout
    r = run_cli("evaluate", "--results", str(DATA / "query_results.csv"),
                "--frames", str(DATA / "query_frames.csv"),
                "--selection", str(tmp_path / "selection.json"), "--out", str(tmp_path / "eval"))
    assert r.returncode == 0, r.stderr
    assert "| Dynamic cam (Ours) |" in r.stdout
    summary = pd.read_csv(tmp_path / "eval" / "summary.csv")
    assert set(summary["policy"]) >= {"random", "static", "dynamic", "num3d", "inliers",
                                      "inlier_ratio", "gpnp", "hybrid", "oracle_frame", "oracle_place"}
    assert len(summary) == 10 * 3 * 3  # policies x (2 logs + All) x 3 tolerances
    for name in ("summary.md", "summary.tex", "slices.csv", "failures.csv", "compute.csv"):
        assert (tmp_path / "eval" / name).exists()


def test_cli_error_names_the_file_and_exits_2(tmp_path):
    bad = tmp_path / "res.csv"
    pd.DataFrame({"timestamp": [1], "camera": ["A"]}).to_csv(bad, index=False)
    r = run_cli("select", "--results", str(bad), "--frames", str(DATA / "training_frames.csv"),
                "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "res.csv" in r.stderr and "missing columns" in r.stderr


def write(df, path):
    df.to_csv(path, index=False)
    return path


@pytest.fixture
def train(tmp_path):
    res, fr = two_camera_training()
    return write(res, tmp_path / "train.csv"), write(fr, tmp_path / "frames.csv"), res, fr


def test_duplicate_rows_are_rejected_with_the_row(tmp_path, train):
    _, frames, res, _ = train
    p = write(pd.concat([res, res.iloc[[5]]]), tmp_path / "dup.csv")
    with pytest.raises(InputError, match=r"dup.csv: row 402: duplicate row for timestamp 5 camera A"):
        select(results=p, frames=frames, out=tmp_path / "o")


def test_nan_error_for_a_success_is_rejected(tmp_path, train):
    _, frames, res, _ = train
    res = res.copy()
    res.loc[7, "t_err_m"] = np.nan
    p = write(res, tmp_path / "nan.csv")
    with pytest.raises(InputError, match=r"nan.csv: row 7: t_err_m is NaN"):
        select(results=p, frames=frames, out=tmp_path / "o")


def test_unknown_camera_in_query_is_rejected(tmp_path, train):
    tr, frames, res, fr = train
    select(results=tr, frames=frames, out=tmp_path / "sel")
    q = res.copy()
    q.loc[3, "camera"] = "RR"
    p = write(q, tmp_path / "q.csv")
    with pytest.raises(InputError, match=r"q.csv: row 3: unknown cameras \['RR'\]"):
        evaluate(results=p, frames=frames, selection=tmp_path / "sel" / "selection.json", out=tmp_path / "ev")


def test_query_frames_without_ground_truth_are_rejected(tmp_path, train):
    tr, frames, res, fr = train
    select(results=tr, frames=frames, out=tmp_path / "sel")
    f = fr.copy()
    f.loc[4, ["x", "y", "z"]] = np.nan
    fp = write(f, tmp_path / "qf.csv")
    with pytest.raises(InputError, match="query frame 4 has no ground truth"):
        evaluate(results=tr, frames=fp, selection=tmp_path / "sel" / "selection.json", out=tmp_path / "ev")


def test_training_shorter_than_one_place_is_rejected(tmp_path):
    res, fr = two_camera_training(30)
    with pytest.raises(InputError, match="29.0 m long, shorter than one place"):
        select(results=write(res, tmp_path / "r.csv"), frames=write(fr, tmp_path / "f.csv"), out=tmp_path / "o")


def test_results_timestamp_not_in_dataset_is_rejected(tmp_path, train):
    tr, _, res, _ = train
    fp = write(frames_table(150), tmp_path / "short_frames.csv")
    with pytest.raises(InputError, match="timestamp 150 is not a frame of the dataset"):
        select(results=tr, frames=fp, out=tmp_path / "o")
