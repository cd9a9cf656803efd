"""A selection or results table that would give a silently wrong evaluation is refused or
read as meant: places in any order, two traverses' rows in one table, a minimal selection
without a static camera."""

import json

import pandas as pd
import pytest

from placecam import api
from placecam.errors import InputError

DATA = "tests/data"


@pytest.fixture(scope="module")
def selection(tmp_path_factory):
    out = tmp_path_factory.mktemp("sel")
    api.select(out=out, results=f"{DATA}/training_results.csv",
               frames=f"{DATA}/training_frames.csv", logs=f"{DATA}/logs.csv")
    return out / "selection.json"


def _dynamic(ev_dir):
    s = pd.read_csv(ev_dir / "summary.csv")
    row = s[(s["policy"] == "dynamic") & (s["log"] == "All")]
    return row["recall_percent"].round(1).tolist()


def _evaluate(tmp_path, selection, name="ev", results=f"{DATA}/query_results.csv"):
    out = tmp_path / name
    api.evaluate(results=results, frames=f"{DATA}/query_frames.csv", selection=selection,
                 out=out)
    return out


def test_places_listed_in_reverse_order_give_the_same_evaluation(selection, tmp_path):
    d = json.loads(selection.read_text())
    d["places"] = d["places"][::-1]
    rev = tmp_path / "reversed.json"
    rev.write_text(json.dumps(d))
    want = _dynamic(_evaluate(tmp_path, selection, "a"))
    assert _dynamic(_evaluate(tmp_path, rev, "b")) == want
    assert len(want) == 3 and want[0] > 80.0


def test_two_offroute_limits_in_one_selection_are_refused(selection, tmp_path):
    d = json.loads(selection.read_text())
    bad = tmp_path / "two.json"
    d["max_offroute_m"] = 0.5
    bad.write_text(json.dumps(d))
    with pytest.raises(InputError, match=r"max_offroute_m is a number 0\.5 but "
                                         r"config\.places\.max_offroute_m is 30: give one value"):
        _evaluate(tmp_path, bad)


def test_two_traverses_in_one_results_table_are_refused(selection, tmp_path):
    q = pd.read_csv(f"{DATA}/query_results.csv")
    old = q.assign(traverse="query_old_run", success=False)
    mixed = tmp_path / "mixed.csv"
    pd.concat([q, old], ignore_index=True).to_csv(mixed, index=False)
    with pytest.raises(InputError, match=rf"mixed\.csv: row {len(q)}: a second row for timestamp "
                       r"\d+ camera \w+ \(traverses 'query' and 'query_old_run'\): one results "
                       r"table holds one traverse's rows here"):
        _evaluate(tmp_path, selection, results=mixed)


def test_a_minimal_selection_without_a_static_camera_scores_no_static_policy(tmp_path):
    d = {"places": [{"place_id": 0, "centre_xyz": [20.0, 1.5, 0.0], "chosen_camera": "FL"},
                    {"place_id": 1, "centre_xyz": [300.0, 10.0, 0.0], "chosen_camera": "SL"},
                    {"place_id": 2, "centre_xyz": [580.0, 20.0, 0.0], "chosen_camera": "SR"}],
         "cameras": ["FL", "FR", "SL", "SR"]}
    path = tmp_path / "minimal.json"
    path.write_text(json.dumps(d))
    out = _evaluate(tmp_path, path)
    md = (out / "summary.md").read_text()
    assert "n/a: Static cam: the selection names no static camera (global_static_camera)." in md
    assert len(_dynamic(out)) == 3


def test_arm_names_that_are_no_identifiers_select_and_evaluate(tmp_path):
    """A setting arm (``FL.kp1024``) or a camera named ``cam-FR`` is a column name like any."""
    names = {"FL": "FL.kp1024", "FR": "cam-FR"}
    tr = pd.read_csv(f"{DATA}/training_results.csv").replace({"camera": names})
    q = pd.read_csv(f"{DATA}/query_results.csv").replace({"camera": names})
    tr.to_csv(tmp_path / "t.csv", index=False)
    q.to_csv(tmp_path / "q.csv", index=False)
    api.select(out=tmp_path / "sel", results=tmp_path / "t.csv",
               frames=f"{DATA}/training_frames.csv", logs=f"{DATA}/logs.csv")
    d = json.loads((tmp_path / "sel" / "selection.json").read_text())
    assert {"FL.kp1024", "cam-FR"} <= set(d["cameras"]) == set(d["places"][0]["cost"])
    out = _evaluate(tmp_path, tmp_path / "sel" / "selection.json", results=tmp_path / "q.csv")
    ref = _evaluate(tmp_path, _plain_selection(tmp_path), "ref")
    assert _dynamic(out) == _dynamic(ref)


def _plain_selection(tmp_path):
    api.select(out=tmp_path / "plain", results=f"{DATA}/training_results.csv",
               frames=f"{DATA}/training_frames.csv", logs=f"{DATA}/logs.csv")
    return tmp_path / "plain" / "selection.json"
