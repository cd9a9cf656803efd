"""Acceptance on the synthetic urban street (placecam.synth, scenario ``tiny``), front cameras.

About two minutes (rendering 1,040 images at 640x480, features, maps, localization), so it is
opt-in: ``PLACECAM_ACCEPTANCE=1 pytest tests/test_localize_synth.py``.

Measured (seed 0): on the urban log (s < 70 m) FL median 0.089 m, recall (0.25 m, 2 deg) 100 %;
FR, which faces a field and a blank wall there by design, 0.14 m and 87 %. The floor is the
mapping traverse's own pose error (SLAM-like, 3 cm sigma, plus the rigs.txt calibration
error): with the true mapping poses the same queries give FL 0.054 m / FR 0.11 m; with
upsampled SIFT (first_octave -1) FL 0.067 m / 100 %, FR 0.103 m / 98.6 %.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(os.environ.get("PLACECAM_ACCEPTANCE") != "1",
                       reason="opt-in: set PLACECAM_ACCEPTANCE=1 (about two minutes)"),
]


def test_front_cameras_on_the_synthetic_urban_street(tmp_path_factory):
    synth = pytest.importorskip("placecam.synth.writer")
    from placecam import features, localize, mapping
    from placecam.data.kapture_io import read_traverse

    root = tmp_path_factory.mktemp("synth")
    try:
        data = synth.generate(root / "data", scenario="tiny", traverses=["mapping", "query"],
                              progress=False)
    except Exception as exc:  # no OpenGL context on this machine
        pytest.skip(f"synthetic world unavailable: {exc}")
    cams = ["FL", "FR"]
    mh5 = features.extract_traverse(data["mapping"], root / "mapping.h5", workers=2, cameras=cams,
                        progress=False)
    qh5 = features.extract_traverse(data["query"], root / "query.h5", workers=2, cameras=cams,
                        progress=False)
    mapping.build_maps(data["mapping"], mh5, root / "maps", cameras=cams)
    df = localize.localize_traverse(
        maps_dir=root / "maps", mapping_dir=data["mapping"], query_dir=data["query"],
        query_features=qh5, mapping_features=mh5, out=root / "results.parquet", cameras=cams,
        workers=2, gpnp=False, progress=False)
    q = read_traverse(data["query"])
    x = {f.timestamp: f.rig_from_world.center[0] for f in q.frames}
    urban = df[df["timestamp"].map(x) < 70.0]
    rec = {c: float(((g["t_err_m"] <= 0.25) & (g["r_err_deg"] <= 2.0)).mean())
           for c, g in urban.groupby("camera")}
    med = {c: float(np.median(g["t_err_m"])) for c, g in urban.groupby("camera")}
    assert med["FL"] < 0.1 and rec["FL"] > 0.8, (med, rec)
    # FR faces a field and a blank wall on this stretch: what we reach, see the docstring
    assert med["FR"] < 0.2 and rec["FR"] > 0.75, (med, rec)
