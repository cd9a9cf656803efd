"""The demo (the README's first command) gives the stored values: images, frames, keypoints,
3D points, localized images and their errors, the chosen cameras, recall and failed slices,
within the tolerances that hold across machines (placecam.utils.fingerprint)."""

import json
from pathlib import Path

import pytest

from placecam.config import preset
from placecam.experiment import run_experiment
from placecam.utils.fingerprint import output_summary, summary_mismatches

SUMMARY = Path(__file__).parent / "data" / "summary_demo.json"


@pytest.mark.slow
def test_the_demo_gives_its_stored_summary(tmp_path):
    conf = preset("demo")
    run_experiment(conf, tmp_path / "demo", echo=lambda s: None)
    got = output_summary(tmp_path / "demo")
    assert summary_mismatches(got, json.loads(SUMMARY.read_text())) == {}
    # docs/demo.md's Table I: the per-place camera 5 points above the static one at 0.25 m
    assert got["eval/query/dynamic/.25m/2deg/recall"] == pytest.approx(78.0, abs=2.0)
    assert got["eval/query/static/.25m/2deg/recall"] == pytest.approx(73.0, abs=2.0)
