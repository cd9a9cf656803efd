"""``placecam run fleet_tiny``: the fleet scenario end to end, from rendering to the replay.

Eight drives over three years are rendered, localized once with every arm and replayed: the
replay table has a row per scored drive (1..7: drive 0 trains every policy) and policy, with
recall and failed slices at every tolerance and the cameras localized per frame; exploration
stays within its budget; a second run recomputes nothing. The end-to-end tests are marked
slow (about 40 s of CPU on 2 cores; several minutes on a loaded machine).
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from placecam.cli import app
from placecam.data.results import RECALL_THRESHOLDS
from placecam.fleet.run import FleetConfig, load_fleet_config, localize_conf, run_fleet

DRIVES = [f"fleet0{k}" for k in range(8)]


@pytest.fixture(scope="module")
def fleet_tiny(tmp_path_factory):
    exp = tmp_path_factory.mktemp("fleet") / "exp"
    conf, fleet = load_fleet_config("fleet_tiny")
    log: list[str] = []
    report = run_fleet(conf, fleet, exp, echo=log.append)
    return exp, conf, fleet, report, log


@pytest.mark.slow
def test_the_replay_has_a_row_per_scored_drive_and_policy_with_every_column(fleet_tiny):
    exp, conf, fleet, report, _ = fleet_tiny
    from placecam.fleet.run import replay_config

    df = pd.read_csv(exp / "fleet" / "replay.csv")
    policies = replay_config(conf, fleet).policy_names
    assert len(policies) >= 8
    assert len(df) == 7 * len(policies)
    assert sorted(df["traverse_index"].unique()) == list(range(1, 8))
    assert list(dict.fromkeys(df["traverse_id"])) == DRIVES[1:]
    assert list(dict.fromkeys(df["date"])) == sorted(set(df["date"]))  # drives in date order
    recall = [f"recall_{t:g}_{r:g}" for t, r in RECALL_THRESHOLDS]
    failed = [f"failed_slices_{j}" for j in range(len(RECALL_THRESHOLDS))]
    percent = [f"failed_slices_percent_{j}" for j in range(len(RECALL_THRESHOLDS))]
    assert set(recall + failed + percent + ["policy", "cameras_per_frame",
                                           "extra_localizations_percent"]) <= set(df.columns)
    assert df[recall + percent].ge(0).all().all() and df[recall + percent].le(100).all().all()
    # recall rises with the tolerance, for every row
    assert (df[recall[1]] >= df[recall[0]]).all() and (df[recall[2]] >= df[recall[1]]).all()
    assert report == exp / "report.html" and report.stat().st_size > 20_000
    for fig in ("recall", "failed_slices", "compute"):
        assert (exp / "fleet" / f"{fig}.png").stat().st_size > 5_000


@pytest.mark.slow
def test_every_drive_is_localized_once_with_every_arm(fleet_tiny):
    exp, conf, fleet, _, _ = fleet_tiny
    from placecam.data.results import read_results

    arms = {"FL", "FR", "SL", "SR", "gpnp"}
    for t in DRIVES:
        r = read_results(exp / "results" / f"{t}.parquet")
        assert set(r["camera"]) >= arms
        per_arm = r.groupby("camera")["timestamp"].nunique()
        assert per_arm.nunique() == 1  # every arm on every frame
        assert 55 <= per_arm.iloc[0] <= 62  # one frame per metre of the 60 m route
    # the GPnP subset arms are asked for where the localizer has them
    loc = localize_conf(conf, FleetConfig(gpnp_subsets=[2, 3]))
    from placecam.localize import default_conf

    assert loc.get("gpnp_subsets") == ([2, 3] if "gpnp_subsets" in default_conf else None)


@pytest.mark.slow
def test_exploration_stays_within_its_budget_and_only_explorers_localize_extra(fleet_tiny):
    exp, conf, fleet, _, _ = fleet_tiny
    df = pd.read_csv(exp / "fleet" / "replay.csv")
    explorers = df["policy"].str.contains("thompson|ucb")
    budget = 100 * (fleet.replay.get("budget", 0.05))
    assert df.loc[explorers, "extra_localizations_percent"].le(budget + 1e-9).all()
    assert df.loc[~explorers, "extra_localizations_percent"].eq(0).all()
    # the hindsight oracle is never beaten on average at the tightest tolerance
    means = df.groupby("policy")["recall_0.25_2"].mean()
    assert means["oracle"] >= means.drop("oracle").max() - 1e-9


@pytest.mark.slow
def test_the_single_camera_replay_localizes_one_camera_per_frame_plus_exploration(fleet_tiny):
    """The paper's deploy setting (fleet/replay_cameras.csv): the arms are the four cameras,
    so a policy localizes one camera per frame, plus what its exploration adds."""
    exp = fleet_tiny[0]
    df = pd.read_csv(exp / "fleet" / "replay_cameras.csv")
    full = pd.read_csv(exp / "fleet" / "replay.csv")
    assert len(df) == len(full) and list(df["policy"]) == list(full["policy"])
    extra = df["extra_localizations_percent"] / 100
    assert np.allclose(df["cameras_per_frame"], 1 + extra, atol=1e-9)
    means = df.groupby("policy")["recall_0.25_2"].mean()
    # in hindsight the best camera per place beats learning it from earlier drives
    assert means["oracle"] > means["train_once"]
    assert means["oracle"] >= means.drop("oracle").max() - 1e-9
    # ... and with all four cameras as one GPnP arm every policy does far better
    assert full.groupby("policy")["recall_0.25_2"].mean()["train_once"] > means["oracle"] + 20


@pytest.mark.slow
def test_a_second_run_recomputes_nothing(fleet_tiny):
    exp, conf, fleet, _, _ = fleet_tiny
    csv = exp / "fleet" / "replay.csv"
    before = csv.stat().st_mtime_ns
    log: list[str] = []
    run_fleet(conf, fleet, exp, echo=log.append)
    stages = [m.group(1) for m in (re.match(r"\[(\w+)\]", s) for s in log) if m]
    assert len(stages) == 1 + 9 + 1 + 8 + 3  # data, features, maps, localize, replay, pareto,
    # report
    assert all(s.endswith("up to date") for s in log if s.startswith("["))
    assert csv.stat().st_mtime_ns == before


@pytest.mark.slow
def test_the_cli_dispatches_the_fleet_preset_to_the_fleet_runner(fleet_tiny):
    exp = fleet_tiny[0]
    res = CliRunner().invoke(app, ["run", "fleet_tiny", "--out", str(exp), "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "[replay] up to date" in res.output and "[pareto] up to date" in res.output


def test_the_cli_rejects_a_bad_fleet_table_before_any_work(tmp_path, capsys):
    from placecam.cli import main

    def run(args):
        with pytest.raises(SystemExit) as exc:
            main([str(a) for a in args])
        return exc.value.code, capsys.readouterr().err

    bad = tmp_path / "bad.toml"
    bad.write_text('[data]\nscenario = "fleet_tiny"\n[fleet]\nsubsets = [2]\n')
    code, err = run(["run", bad, "--out", tmp_path / "x"])
    assert code == 2
    assert err.startswith("error: ") and "unknown keys ['subsets'] in [fleet]" in err
    notfleet = tmp_path / "notfleet.toml"
    notfleet.write_text('[data]\nscenario = "tiny"\n[fleet]\n')
    code, err = run(["run", notfleet, "--out", tmp_path / "y"])
    assert code == 2 and "'tiny' is not a fleet scenario" in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y" / "data").exists()


def test_capture_times_follow_the_drives_dates():
    from placecam.fleet.run import capture_time_us
    from placecam.synth.conditions import CONDITIONS

    scene = {"traverses": {t: {"conditions": CONDITIONS[t]} for t in DRIVES}}
    us = np.array([capture_time_us(scene, t) for t in DRIVES])
    assert np.all(np.diff(us) > 0)
    # 2017-08-11 14:00 UTC
    assert us[0] == (np.datetime64("2017-08-11T14:00") - np.datetime64("1970-01-01T00:00")
                     ).astype("timedelta64[us]").astype(np.int64)
