"""Slicing the Ford AV logs into ~1 km stretches where mapping, training and query overlap."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree

from fordav_fixture import FordFixture
from placecam.data.dataset import Camera, Frame, Traverse
from placecam.data.kapture_io import read_traverse
from placecam.importers.fordav import (
    EXPERIMENT_MARKER,
    PAPER_TRAVERSES,
    FordAVConfig,
    import_experiment,
)
from placecam.importers.slices import crop_to_slices, overlapping_slices, write_logs_csv
from placecam.importers.trajectory import cumulative_distance
from placecam.selection.places import make_segmentation, read_logs
from placecam.utils.geometry import Pose


def line_traverse(name: str, xs: np.ndarray, y: float = 0.0) -> Traverse:
    cam = Camera("FL", "PINHOLE", 10, 10, [5.0, 5.0, 5.0, 5.0])
    frames = [
        Frame(timestamp=int(i), images={"FL": f"FL/{i}.png"}, rig_from_world=Pose(np.array([1.0, 0, 0, 0]), -np.array([x, y, 0.0])))
        for i, x in enumerate(xs)
    ]
    return Traverse(name, Path(name), {"FL": cam}, frames, {"FL": Pose.identity()}, "rig")


@pytest.fixture()
def three_lines():
    x = np.arange(0.0, 3000.0 + 0.5, 2.0)
    q = np.concatenate([np.arange(0.0, 1200.5, 2.0), np.arange(1800.0, 3000.5, 2.0)])
    return {
        "mapping": line_traverse("mapping", x + 0.3, y=1.0),
        "training": line_traverse("training", x),
        "query": line_traverse("query", q + 0.5, y=-2.0),
    }


def test_slices_cover_only_where_every_traverse_passes(three_lines):
    sl = overlapping_slices(three_lines, "training", slice_m=1000.0, max_gap_m=10.0)
    # the query misses x in (1200.5, 1800): the training is covered on [0, ~1210] and [~1790, 3000]
    assert len(sl) == 2
    assert (sl[0].s_start_m, sl[0].s_end_m) == pytest.approx((0.0, 1210.0), abs=2.0)
    assert (sl[1].s_start_m, sl[1].s_end_m) == pytest.approx((1790.0, 3000.0), abs=2.0)
    # shorter slices: each covered run becomes equal parts of about slice_m
    sl = overlapping_slices(three_lines, "training", slice_m=500.0, max_gap_m=10.0)
    assert [s.length_m for s in sl] == pytest.approx([605.0] * 4, abs=3.0)
    assert sl[1].s_start_m == sl[0].s_end_m and sl[3].s_start_m == sl[2].s_end_m  # contiguous
    # a run shorter than min_slice_m is dropped
    assert overlapping_slices(three_lines, "training", slice_m=5000.0, max_gap_m=10.0) == []


def test_cropping_keeps_the_overlap_and_measures_slices_along_the_cropped_training(three_lines):
    sl = overlapping_slices(three_lines, "training", slice_m=1000.0, max_gap_m=10.0)
    cropped, moved = crop_to_slices(three_lines, sl, "training", max_gap_m=10.0)
    tr = cropped["training"]
    x = tr.frame_positions()[:, 0]
    assert x.min() == pytest.approx(0.0) and x.max() == pytest.approx(3000.0)
    assert not ((x > 1212) & (x < 1788)).any()
    xm = cropped["mapping"].frame_positions()[:, 0]
    assert not ((xm > 1221) & (xm < 1779)).any() and len(xm) < len(three_lines["mapping"].frames)
    s = cumulative_distance(tr.frame_positions())
    assert moved[1].s_start_m == pytest.approx(s[moved[1].frame_start])
    assert moved[1].s_end_m == pytest.approx(s[-1])
    # the query keeps everything it has (all of it is near the training)
    assert len(cropped["query"].frames) == len(three_lines["query"].frames)


def test_logs_csv_has_one_row_per_slice_and_places_reads_it(three_lines, tmp_path):
    sl = overlapping_slices(three_lines, "training", slice_m=1000.0, max_gap_m=10.0)
    for s in sl:
        s.log, s.env = "1", "Highway"
    path = write_logs_csv(sl, tmp_path / "logs.csv")
    df = pd.read_csv(path)
    assert list(df.columns) == ["log", "env", "s_start_m", "s_end_m"] and len(df) == 2
    seg = make_segmentation(3000.0, read_logs(path), slice_m=1000.0)
    assert len(seg.slices) == 2


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    root = tmp_path_factory.mktemp("fordav_root")
    cams = ("FL", "SL")
    common = dict(cameras=cams, stop=None, duration_s=6.0)
    for log, a0 in [(1, 0.0), (2, 3.0)]:  # log 2 is on the far side of the circle
        FordFixture(root, "2017-08-04", "V2", log, angle0=a0, **common).write()
        FordFixture(root, "2017-08-04", "V3", log, angle0=a0 + 0.002, **common).write()
        FordFixture(root, "2017-10-26", "V2", log, angle0=a0 + 0.2, **common).write()  # starts 20 m later
    # a second query drive of log 1 only (as the paper's 2022 one), over the whole route
    FordFixture(root, "2022-05-03", "V5", 1, angle0=-0.1, duration_s=8.0, cameras=cams, stop=None).write()
    out = tmp_path_factory.mktemp("exp") / "data"
    travs = {**PAPER_TRAVERSES, "query_timegap": ("2022-05-03", "V5")}
    summary = import_experiment(root, out, logs=[1, 2], traverses=travs, cfg=FordAVConfig(cameras=cams),
                                slice_m=20.0, max_gap_m=2.0)
    return root, out, summary


def test_experiment_writes_three_overlapping_traverses_and_logs_csv(experiment):
    _, out, summary = experiment
    trs = {k: read_traverse(out / k) for k in ("mapping", "training", "query")}
    pos = {k: t.frame_positions() for k, t in trs.items()}
    for other in ("mapping", "query"):  # every kept frame is near a training frame and back
        for a, b in ((other, "training"), ("training", other)):
            d, _ = cKDTree(pos[b]).query(pos[a])
            assert d.max() <= 2.0 + 1e-6, (a, b)
    # 60 m drives, the query starts 20 m later: ~40 m of each log is shared
    s = cumulative_distance(pos["training"])
    logs = pd.read_csv(out / "logs.csv")
    assert logs["log"].astype(str).tolist() == ["1", "1", "2", "2"]
    assert logs["env"].tolist() == ["Highway", "Highway", "Airport", "Airport"]
    lengths = (logs["s_end_m"] - logs["s_start_m"]).to_numpy()
    assert lengths == pytest.approx(20.0, abs=1.5)
    assert logs["s_end_m"].iloc[-1] == pytest.approx(s[-1], abs=1e-3)
    assert summary["slices"] == 4
    # slice boundaries are at training frames, measured along the written training traverse
    for v in np.concatenate([logs["s_start_m"], logs["s_end_m"]]):
        assert np.min(np.abs(s - v)) < 1e-3
    assert trs["training"].cameras["FL"].params.tolist() == trs["mapping"].cameras["FL"].params.tolist()
    assert all(f.gnss is not None for f in trs["query"].frames)


def test_second_query_is_cropped_to_the_slices_without_deciding_them(experiment):
    _, out, _ = experiment
    q2 = read_traverse(out / "query_timegap")
    tr = read_traverse(out / "training")
    d, _ = cKDTree(tr.frame_positions()).query(q2.frame_positions())
    assert d.max() <= 2.0 + 1e-6
    # log 1 only (log 2 is ~190 m away): about the 40 m shared by the three main drives
    assert np.ptp(q2.frame_positions()[:, 0]) < 50 and len(q2.frames) == pytest.approx(42, abs=4)


def test_finished_experiment_is_not_redone(experiment):
    root, out, summary = experiment
    stamp = (out / EXPERIMENT_MARKER).stat().st_mtime_ns
    travs = {**PAPER_TRAVERSES, "query_timegap": ("2022-05-03", "V5")}
    again = import_experiment(root, out, logs=[1, 2], traverses=travs, cfg=FordAVConfig(cameras=("FL", "SL")),
                              slice_m=20.0, max_gap_m=2.0)
    assert again["slices"] == summary["slices"]
    assert (out / EXPERIMENT_MARKER).stat().st_mtime_ns == stamp


def test_experiment_cli_on_one_log(experiment, tmp_path):
    from typer.testing import CliRunner

    from placecam.cli import app

    root, _, _ = experiment
    r = CliRunner().invoke(app, ["import", "fordav-experiment", "--root", str(root), "--out", str(tmp_path / "d"),
                                 "--logs", "1", "--cameras", "FL,SL", "--slice-m", "20", "--max-gap-m", "2"])
    assert r.exit_code == 0, r.output
    assert "2 slices" in r.output
    assert len(pd.read_csv(tmp_path / "d" / "logs.csv")) == 2
