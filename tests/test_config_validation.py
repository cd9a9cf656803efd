"""Every value of an experiment's configuration is checked when the file is read, before the
first stage starts: a wrong type, a value out of range, an unknown choice or a typo is an
error naming the file and the option (the probe's cases, and their classes)."""

from __future__ import annotations

import pytest

from placecam.cli import main
from placecam.config import load_config
from placecam.errors import InputError
from placecam.localize import default_conf as localize_defaults

CASES = {
    "p = -1": ("[selection.cost]\np = -1", "selection.cost.p: must be a finite number > 0, got -1"),
    "p = nan": ("[selection.cost]\np = nan", "selection.cost.p: must be a finite number > 0, got nan"),
    "bandwidth -1": ("[selection.cost]\nbandwidth = -1.0",
                     "selection.cost.bandwidth: must be a finite number > 0, got -1.0"),
    "bandwidth inf": ("[selection.cost]\nbandwidth = inf",
                      "selection.cost.bandwidth: must be a finite number > 0, got inf"),
    "x_max 0": ("[selection.cost]\nx_max = 0", "selection.cost.x_max: must be a finite number > 0, got 0"),
    "n_samples 0": ("[selection.cost]\nn_samples = 0",
                    "selection.cost.n_samples: must be a finite integer > 0, got 0"),
    "n_samples 2.5": ("[selection.cost]\nn_samples = 2.5",
                      "selection.cost.n_samples: must be an integer, got 2.5"),
    "unknown method": ('[selection.cost]\nmethod = "fast"',
                       "selection.cost.method: must be one of mc, exact, got 'fast'"),
    "min_samples -3": ("[selection]\nmin_samples = -3",
                       "selection.min_samples: must be a finite integer > 0, got -3"),
    "slice_m 0": ("[selection.places]\nslice_m = 0",
                  "selection.places.slice_m: must be a finite number > 0, got 0"),
    "place mode": ('[selection.places]\nmode = "time"',
                   "selection.places.mode: must be one of distance, frames, got 'time'"),
    "ablation = no": ('ablation = "no"', "ablation: must be true or false, got 'no'"),
    "workers = two": ('workers = "two"', "workers: must be an integer, got 'two'"),
    "workers = 0": ("workers = 0", "workers: must be a finite integer > 0, got 0"),
    "error_frame world": ('error_frame = "world"',
                          "error_frame: must be one of rig, camera, got 'world'"),
    "deprecated frame world": ('frame = "world"',
                               "error_frame: must be one of rig, camera, got 'world'"),
    "thresholds": ("[evaluate]\nthresholds = [[0.25, 2.0], [-1, 5]]",
                   "evaluate.thresholds: must be a finite number > 0, got -1"),
    "failure_recall count": ("[evaluate]\nfailure_recall = [0.3, 0.5]",
                             "evaluate.failure_recall: 2 values for 3 thresholds"),
    "failure_recall > 1": ("[evaluate]\nfailure_recall = [30, 50, 70]",
                           "evaluate.failure_recall: is a fraction (0..1], got 30"),
    "unknown policy": ('[evaluate]\npolicies = ["dynamic", "best"]',
                       "evaluate.policies: unknown policies ['best']; known: random, static, "
                       "num3d, inliers, inlier_ratio, gpnp, dynamic, hybrid, oracle_place, "
                       "oracle_frame, gpnp_alone, gpnp_weighted, gpnp_best2"),
    "weak_cost -1": ("[evaluate]\nweak_cost = -1", "evaluate.weak_cost: must be a finite number > 0, got -1"),
    "typo in localize": ("[localize]\ntop_kk = 3", "localize: unknown option 'top_kk'; valid: "
                         + ", ".join(sorted(localize_defaults))),
    "typo nested": ("[localize.pnp]\nmax_eror_px = 3", "localize.pnp: unknown option "
                    "'max_eror_px'; valid: confidence, estimator, max_error_px, max_num_trials, "
                    "min_num_inliers, seed"),
    "unknown estimator": ('[localize.gpnp]\nestimator = "opencv"',
                          "localize.gpnp.estimator: must be one of pycolmap, poselib, got 'opencv'"),
    "unknown prior": ('[localize]\nprior = "wifi"',
                      "localize.prior: must be one of auto, gnss, gnss+retrieval, global_features, "
                      "retrieval, pairs, oracle, got 'wifi'"),
    "data source": ('[data]\nsource = "ftp"', "data.source: must be one of synth, kapture, got 'ftp'"),
    "data size": ("[data]\nsize = [640]", "data.size: must be [width, height], got [640]"),
    "stretch backwards": ("[data]\nstretches = [[820, 720]]",
                          "data.stretches: stretch 0 (820..720 m) must lie within 0..10000 m, "
                          "after the previous one"),
    "stretches overlap": ("[data]\nscenario = 'paper'\nstretches = [[0, 200], [100, 300]]",
                          "data.stretches: stretch 1 (100..300 m) must lie within 0..10000 m, "
                          "after the previous one"),
    "stretch beyond the route": ("[data]\nstretches = [[9950, 10100]]",
                                 "data.stretches: stretch 0 (9950..10100 m) must lie within "
                                 "0..10000 m, after the previous one"),
    "stretch not a pair": ("[data]\nstretches = [720, 820]", "data.stretches: must be a list of "
                           "[start, end] pairs of route metres, got [720, 820]"),
    "stretches and length": ("[data]\nlength_m = 500\nstretches = [[0, 100]]",
                             "data.stretches: metres of the scenario's own route, so not with a "
                             "length_m (a route of another length is another world)"),
    "no stretch for the time-gap query": (
        "[data]\nscenario = 'paper'\nstretches = [[3410, 3510]]",
        "data.stretches: no stretch lies where the query_timegap traverse drives (0..1000 m of "
        "the route); give one there, or leave that traverse out (data.traverses)"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_value_is_refused_when_the_configuration_is_read(case, tmp_path):
    text, message = CASES[case]
    p = tmp_path / "exp.toml"
    p.write_text(text + "\n")
    with pytest.raises(InputError) as exc:
        load_config(p)
    assert str(exc.value) == f"{p}: {message}"


def test_a_missing_logs_file_is_refused_before_any_stage_runs(tmp_path, capsys):
    for t in ("mapping", "training", "query"):
        (tmp_path / t / "sensors").mkdir(parents=True)
        (tmp_path / t / "sensors" / "sensors.txt").write_text("# kapture format: 1.1\n")
    p = tmp_path / "exp.toml"
    p.write_text('[data]\nsource = "kapture"\nmapping = "mapping"\ntraining = "training"\n'
                 'query = "query"\nlogs = "logs.csv"\n')
    with pytest.raises(SystemExit) as exc:
        main(["run", str(p), "--out", str(tmp_path / "exp")])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path / 'logs.csv'}: logs file not found"
    assert not (tmp_path / "exp" / "run.json").exists()


def test_a_matcher_that_does_not_fit_the_features_is_refused_before_any_stage(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text('[localize]\nmatcher = "lighterglue"\n')  # SIFT features by default
    with pytest.raises(InputError, match=r"exp\.toml: localize\.matcher: lighterglue matches "
                                         r"xfeat features only, and these are sift features"):
        load_config(p)
