"""The demo (the README's first command) gives the stored values: data, features, maps, results
(runtime aside), selection and evaluation, digest for digest."""

import json
from pathlib import Path

import pytest

from placecam.config import preset
from placecam.experiment import run_experiment
from placecam.utils.fingerprint import output_fingerprint

FINGERPRINT = Path(__file__).parent / "data" / "fingerprint_demo.json"


@pytest.mark.slow
def test_the_demo_equals_its_stored_fingerprint(tmp_path):
    conf = preset("demo")
    run_experiment(conf, tmp_path / "demo", echo=lambda s: None)
    got = output_fingerprint(tmp_path / "demo")
    want = json.loads(FINGERPRINT.read_text())
    assert {k: v for k, v in got.items() if got[k] != want.get(k)} == {}
    assert set(got) == set(want)
