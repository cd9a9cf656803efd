"""Inputs the replay, the Dask executor and the arm study refuse: missing arms and fields of a
fleet traverse, malformed scheduler addresses, cameras and cost rows the results lack."""

from __future__ import annotations

import pytest

from placecam.errors import InputError
from placecam.evaluate import arm_study
from placecam.fleet.replay import ReplayConfig, replay
from placecam.selection.arms import ArmConfig, read_arm_costs
from placecam.utils.executor import ExecutorSpec, _connect, executor_spec
from test_arms import CAMS, SCONF
from test_arms import tables as tables  # noqa: F401 (the module fixture)
from test_replay import CONF, fleet

QUICK = dict(CONF, policies=["train_once", "continual_full"])


def _fleet(n_traverses: int = 3):
    return fleet(n_traverses, n=201)


def _raises(traverses, message: str, **conf) -> None:
    with pytest.raises(InputError) as exc:
        replay(traverses, ReplayConfig(**(QUICK | conf)))
    assert str(exc.value) == message


def test_an_arm_missing_from_a_traverse_is_an_error_naming_the_traverse_and_arm():
    tr = _fleet()
    tr[2].results = tr[2].results[tr[2].results["camera"] != "A"]
    _raises(tr, "traverse t2: arm 'A' has no result at frame 1209600000000 (201 of 201 "
            "frames): every arm must be localized on every frame")


def test_an_arm_missing_on_some_frames_names_the_first_frame_without_a_row():
    tr = _fleet()
    r = tr[1].results
    tr[1].results = r[~((r["camera"] == "B") & (r["timestamp"] % 2 == 0))]
    _raises(tr, "traverse t1: arm 'B' has no result at frame 604800000000 (101 of 201 "
            "frames): every arm must be localized on every frame")


def test_a_traverse_with_no_results_is_an_error_not_a_zero_recall():
    tr = _fleet()
    tr[1].results = tr[1].results.iloc[:0]
    _raises(tr, "traverse t1: arm 'A' has no result at frame 604800000000 (201 of 201 "
            "frames): every arm must be localized on every frame")


def test_missing_result_and_frame_columns_name_the_traverse_and_field():
    tr = _fleet()
    tr[1].results = tr[1].results.drop(columns=["r_err_deg"])
    _raises(tr, "traverse t1: results: missing column 'r_err_deg' (need timestamp, camera, "
            "t_err_m, r_err_deg)")
    tr = _fleet()
    tr[1].frames = tr[1].frames.drop(columns=["prior_x", "prior_y", "prior_z"])
    _raises(tr, "traverse t1: frames: missing column 'prior_x' (need timestamp, x, y, z, "
            "prior_x, prior_y, prior_z)")


@pytest.mark.parametrize("value", [float("nan"), "abc", 1.5])
def test_a_time_us_that_is_not_an_integer_names_the_traverse(value):
    tr = _fleet()
    tr[1].time_us = value
    _raises(tr, f"traverse t1: time_us: must be a finite integer (microseconds), got {value!r}")


def test_empty_policies_and_thresholds_are_refused_in_the_config():
    with pytest.raises(InputError) as exc:
        ReplayConfig(policies=[])
    assert str(exc.value) == ("replay.policies: no policy to replay: give at least one, or "
                              "leave it out for the defaults")
    with pytest.raises(InputError) as exc:
        ReplayConfig(thresholds=[], failure_recall=[])
    assert str(exc.value) == ("replay.thresholds: no tolerance to score: give at least one "
                              "(t_err_m, r_err_deg)")


BAD_ADDRESSES = {
    "tcp://127.0.0.1:abc": "invalid literal for int() with base 10: 'abc'",
    "foo://x": "unknown address scheme 'foo' (known schemes: ['inproc', 'tcp', 'tls', 'ucx', "
               "'ws', 'wss'])",
    "tcp://": "missing port number in address ''",
    "inproc://nothing": "an inproc address is reachable only from its own process",
    "tcp://h:99999": "it needs a host and a port 1-65535",
}


@pytest.mark.parametrize("address", list(BAD_ADDRESSES))
def test_a_malformed_scheduler_address_is_refused_where_the_spec_is_made(address):
    with pytest.raises(InputError) as exc:
        executor_spec("dask", address)
    assert str(exc.value) == (f"scheduler: not a Dask scheduler address like tcp://host:8786, "
                              f"got {address!r}: {BAD_ADDRESSES[address]}")


def test_a_scheduler_address_the_client_refuses_is_an_input_error_on_connect():
    spec = ExecutorSpec("dask", "foo://x", 1)  # past the spec's check
    with pytest.raises(InputError, match=r"^scheduler foo://x: cannot reach the Dask scheduler"):
        _connect(spec, {})


def test_the_dry_run_refuses_a_malformed_scheduler(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name("placecam")
    r = subprocess.run([str(exe), "run", "tiny", "-o", str(tmp_path / "x"), "--dry-run",
                        "--executor", "dask", "--scheduler", "tcp://"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip() == (
        "error: --scheduler: not a Dask scheduler address like tcp://host:8786, got 'tcp://': "
        "missing port number in address ''")
    assert not (tmp_path / "x").exists()


def _study(tables, **kw):  # noqa: F811
    res, fr = tables
    return arm_study(res, fr, res, fr, arm_conf=ArmConfig(selection=SCONF), policies=[], **kw)


def test_cameras_not_in_the_training_results_are_an_error_naming_the_option(tables):  # noqa: F811
    with pytest.raises(InputError) as exc:
        _study(tables, cameras=CAMS + ["XX"])
    assert str(exc.value) == "cameras: XX not single cameras of the training results (they " \
        "have A, B, C)"


def test_a_cost_row_naming_an_arm_the_results_lack_names_the_csv_and_row(tables, tmp_path):  # noqa: F811
    p = tmp_path / "costs.csv"
    p.write_text("arm,seconds_per_frame\nA,0.05\nAX,0.1\n")
    with pytest.raises(InputError) as exc:
        _study(tables, cameras=CAMS, costs=read_arm_costs(p))
    assert str(exc.value) == (f"{p}: row 1: arm 'AX' is not an arm of the training results "
                              "(A, B, C, gpnp, gpnp-A-B, gpnp-A-C, gpnp-B-C)")


def test_an_arm_on_two_cost_rows_is_an_error_naming_the_second_row(tmp_path):
    p = tmp_path / "costs.csv"
    p.write_text("arm,seconds_per_frame\nA,0.05\nB,0.1\nA,0.2\n")
    with pytest.raises(InputError) as exc:
        read_arm_costs(p)
    assert str(exc.value) == f"{p}: row 2: arm 'A' is also on row 0: one row per arm"


