"""Every command answers a user's mistake with one line, ``error: <file or option>: <what>``,
and exit code 2, never a traceback; ``-v`` adds the traceback for a developer."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from placecam.cli import main
from placecam.features import default_conf as features_defaults

DATA = Path(__file__).parent / "data"
TRAIN = ["--results", str(DATA / "training_results.csv"),
         "--frames", str(DATA / "training_frames.csv")]


def run_cli(args: list[str], capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    err = capsys.readouterr().err
    return exc.value.code, err


CASES = {
    "synth unknown scenario": (["synth", "--out", "{tmp}/s", "--scenario", "nope"],
                               r"^error: --scenario: unknown scenario 'nope'; known: tiny, demo, paper, paper_stretches, fleet_tiny, fleet$"),
    "synth zero workers": (["synth", "--out", "{tmp}/s", "--scenario", "tiny", "--workers", "0"],
                           r"^error: --workers: must be a finite integer > 0, got 0$"),
    "synth bad size": (["synth", "--out", "{tmp}/s", "--size", "12x"],
                       r"^error: --size: must look like 640x480, got '12x'$"),
    "synth bad stretches": (["synth", "--out", "{tmp}/s", "--stretches", "720..820"],
                            r"^error: --stretches: must look like 720-820,1200-1300 \(route "
                            r"metres\), got '720..820'$"),
    "synth stretch off the route": (["synth", "--out", "{tmp}/s", "--stretches", "9900-10100"],
                                    r"^error: --stretches: stretch 0 \(9900..10100 m\) must lie "
                                    r"within 0..10000 m, after the previous one$"),
    "synth stretches the time-gap query misses": (
        ["synth", "--out", "{tmp}/s", "--scenario", "paper", "--stretches", "3410-3510"],
        r"^error: --stretches: no frame of the query_timegap traverse lies in a stretch \(it "
        r"drives 0..1000 m of the route\); give one there, or leave that traverse out "
        r"\(data.traverses\)$"),
    "synth out is a file": (["synth", "--out", "{file}"],
                            r"^error: --out .*f\.txt: is an existing file, not a folder$"),
    "features out is a folder": (["features", "--traverse", "{tmp}", "--out", "{tmp}"],
                                 r"^error: --out .*: is a folder; give the HDF5 file to write$"),
    "features typo in conf": (["features", "--traverse", "{tmp}", "--out", "{tmp}/f.h5",
                               "--conf", '{"max_keypointz": 5}'],
                              r"^error: features: unknown option 'max_keypointz'; valid: "
                              + re.escape(", ".join(sorted(features_defaults))) + "$"),
    "features bad integer": (["features", "--traverse", "{tmp}", "--out", "{tmp}/f.h5",
                              "--max-keypoints", "many"], r"^error: --max-keypoints: .*integer"),
    "map without mapping": (["map", "--out", "{tmp}/m"],
                            r"^error: --mapping: missing: the kapture mapping dataset$"),
    "map bad conf JSON": (["map", "--mapping", "{tmp}", "--out", "{tmp}/m", "--conf", "{nope"],
                          r"^error: --conf: neither a JSON file nor inline JSON"),
    "localize without maps": (["localize", "--query", "{tmp}", "--out", "{tmp}/r"],
                              r"^error: --maps-dir: missing: the maps folder"),
    "localize bad error frame": (["localize", "--maps-dir", "{tmp}", "--query", "{tmp}",
                                  "--out", "{tmp}/r", "--error-frame", "world"],
                                 r"^error: --error-frame: must be one of rig, camera, got 'world'$"),
    "select zero slice": (["select", *TRAIN, "--out", "{tmp}/o", "--slice-m", "0"],
                          r"^error: --slice-m: must be a finite number > 0, got 0.0$"),
    "select unknown method": (["select", *TRAIN, "--out", "{tmp}/o", "--method", "foo"],
                              r"^error: --method: must be one of mc, exact, got 'foo'$"),
    "select negative p": (["select", *TRAIN, "--out", "{tmp}/o", "--p", "-1"],
                          r"^error: --p: must be a finite number > 0, got -1.0$"),
    "select zero samples": (["select", *TRAIN, "--out", "{tmp}/o", "--n-samples", "0"],
                            r"^error: --n-samples: must be a finite integer > 0, got 0$"),
    "select missing results": (["select", "--results", "{tmp}/nope.csv", "--frames",
                                "{tmp}/nope.csv", "--out", "{tmp}/o"],
                               r"^error: .*nope\.csv: file not found$"),
    "evaluate unknown policy": (["evaluate", "--results", "{tmp}/r.csv", "--frames", "{tmp}",
                                 "--selection", "{tmp}", "--out", "{tmp}/e", "--policies", "foo"],
                                r"^error: --policies: unknown policies \['foo'\]; known: random"),
    "evaluate missing selection": (["evaluate", "--results", str(DATA / "query_results.csv"),
                                    "--frames", str(DATA / "query_frames.csv"),
                                    "--selection", "{tmp}", "--out", "{tmp}/e"],
                                   r"^error: .*selection\.json: selection file not found$"),
    "run missing config": (["run", "{tmp}/nope.toml"],
                           r"^error: .*nope\.toml: configuration file not found$"),
    "run zero workers": (["run", "tiny", "--workers", "0", "--out", "{tmp}/x"],
                         r"^error: --workers: must be a finite integer > 0, got 0$"),
    "run typo in config": (["run", "{toml}", "--out", "{tmp}/x"],
                           r"^error: .*exp\.toml: localize: unknown option 'top_kk'; valid: "),
    "demo zero workers": (["demo", "--workers", "0", "--out", "{tmp}/x"],
                          r"^error: --workers: must be a finite integer > 0, got 0$"),
    "report not a folder": (["report", "{tmp}/nope"], r"^error: .*nope: not an experiment folder$"),
    "import bad clock": (["import", "fordav", "--log", "{tmp}", "--out", "{tmp}/k",
                          "--clock", "wall"],
                         r"^error: --clock: must be one of header, bag, got 'wall'$"),
    "unknown command": (["frobnicate"], r"^error: No such command 'frobnicate'"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_option_value_ends_as_one_error_line_with_exit_code_2(case, tmp_path, capsys):
    args, pattern = CASES[case]
    (tmp_path / "f.txt").write_text("x")
    toml = tmp_path / "exp.toml"
    toml.write_text('[localize]\ntop_kk = 3\n')
    subs = {"{tmp}": str(tmp_path), "{file}": str(tmp_path / "f.txt"), "{toml}": str(toml)}
    for k, v in subs.items():
        args = [a.replace(k, v) for a in args]
    code, err = run_cli(args, capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert re.search(pattern, lines[0]), lines[0]


def test_verbose_shows_the_traceback_for_a_developer(tmp_path, capsys):
    code, err = run_cli(["-v", "select", *TRAIN, "--out", tmp_path / "o", "--slice-m", "0"],
                        capsys)
    assert code == 2
    assert "Traceback (most recent call last)" in err
    assert err.strip().splitlines()[-1] == ("error: --slice-m: must be a finite number > 0, "
                                            "got 0.0")


def test_a_renamed_flag_still_works_with_a_deprecation_warning(tmp_path, capsys):
    main(["select", *TRAIN, "--out", str(tmp_path), "--slice-m", "300", "--seed", "3"])
    assert "warning: --seed is deprecated; use --cost-seed" in capsys.readouterr().err
    sel = json.loads((tmp_path / "selection.json").read_text())
    assert sel["config"]["cost"]["seed"] == 3


def test_a_flag_and_its_old_name_with_different_values_are_refused(tmp_path, capsys):
    code, err = run_cli(["select", *TRAIN, "--out", tmp_path, "--cost-seed", "1",
                         "--seed", "2"], capsys)
    assert code == 2
    assert err.strip() == "error: --seed: give --cost-seed only (--seed is its deprecated name)"
