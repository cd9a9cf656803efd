"""The demo scenario is the paper route rendered over stretches: in a stretch every frame is
the paper's own (pose, prior, image bytes), only the stretches' frames are written, and the
training route's 100 m slices hold every query frame of the stretches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from placecam.data.kapture_io import read_traverse
from placecam.selection.places import Route, make_segmentation, read_logs
from placecam.synth import SCENARIOS, generate
from placecam.synth.mesh import GROUND_CHUNK
from placecam.synth.render_frames import FrameRenderer, RenderSetup, drawn_route_chunks
from placecam.synth.rig import CAMERA_NAMES, make_rig
from placecam.synth.scenarios import DEMO_STRETCHES, ENV_ORDER
from placecam.synth.stretch_rules import (
    candidate_starts,
    demo_stretches_of_log,
    dropout_intervals,
    representative_stretch,
)
from placecam.synth.writer import EPOCH, STRETCH_MAP_MARGIN_M, build, kept_frames

DATA = Path(__file__).parent / "data"
CAMS = list(CAMERA_NAMES)
# the chosen windows' largest difference from their log, over the four cameras (paper run's
# query drive, percentage points)
WORST_POINTS = {"highway": 2.9, "airport": 6.5, "urban": 6.2, "university": 9.6, "suburban": 4.0}


@pytest.fixture(scope="module")
def paper():
    """The paper scenario's world and drives (no pixels), and the frames the demo keeps."""
    _, world, plans = build("paper", seed=0)
    return world, plans, kept_frames(SCENARIOS["demo"], plans)


@pytest.fixture(scope="module")
def demo(tmp_path_factory, paper):
    """The demo generated with three query frames rendered (the first frame of the first
    stretch, one of the third, the last of the last) and one mapping frame in the map's
    margin before the second stretch; its training traverse written, unrendered."""
    _, p, keep = paper
    sc = SCENARIOS["demo"]
    q = keep["query"]
    s = p["query"].s[q]
    query = [int(q[0]), int(q[np.flatnonzero(s > sc.stretches[2][0])[0] + 40]), int(q[-1])]
    m = keep["mapping"]
    margin = m[p["mapping"].s[m] < sc.stretches[1][0]]
    frames = {"query": query, "mapping": [int(margin[-3])], "training": []}
    out = tmp_path_factory.mktemp("demo")
    generate(out, "demo", seed=0, traverses=["mapping", "training", "query"], frames=frames,
             progress=False, workers=1)
    return out, frames


def test_the_demo_is_the_paper_scenario_at_360x270_over_600_m_of_stretches():
    demo, paper = SCENARIOS["demo"], SCENARIOS["paper"]
    assert demo.logs == paper.logs and demo.layout == paper.layout
    assert demo.size == paper.size == (360, 270)
    assert demo.timegap_range == paper.timegap_range
    assert demo.road_m == 600.0 and demo.slice_m == 100.0
    assert demo.stretches == DEMO_STRETCHES


def test_the_calibration_stretches_are_each_logs_200_m_window_with_the_roadside_nearest_the_whole_logs(paper):
    """The layout rule that fixed the calibration study's stretches, from the world's layout
    and the drives' GNSS dropouts alone: it gives them again, one per environment, the
    highway's within the time-gap query's kilometre."""
    world, p, _ = paper
    sc = SCENARIOS["paper_stretches"]
    blocked = dropout_intervals(p)  # no stretch may end inside a dropout of a bridged prior
    got = tuple(
        representative_stretch(world.segments, (lg.s0, lg.s1), 200.0,
                               sc.timegap_range if lg.env == "highway" else None, blocked)
        for lg in world.logs
    )
    assert got == sc.stretches
    assert [world.log_at(0.5 * (a + b)).env for a, b in got] == list(ENV_ORDER)
    assert sc.timegap_range[0] <= got[0][0] and got[0][1] <= sc.timegap_range[1]


def test_the_demo_stretches_are_the_windows_whose_query_recall_is_nearest_each_logs(paper):
    """The rule that fixed DEMO_STRETCHES, from a full paper run's single-camera recall
    (tests/data/paper_windows.csv, written by benchmarks/demo_stretches.py): every candidate
    window of every log is in the table, and the windows (two on the highway, the first in the
    time-gap query's kilometre) whose four cameras' mean query recall is nearest the whole
    log's (L-inf) are the demo's stretches, each camera within 10 points of its log."""
    world, p, _ = paper
    demo = SCENARIOS["demo"]
    table = pd.read_csv(DATA / "paper_windows.csv")
    table = table[table["drive"] == "query"]
    blocked = dropout_intervals(p)
    got = []
    for lg in world.logs:
        t = table[table["log"] == lg.name]
        cand, whole = t[t["window"] == "candidate"], t[t["window"] == "log"]
        assert len(whole) == 1 and (whole["start_m"].iloc[0], whole["end_m"].iloc[0]) == (lg.s0, lg.s1)
        starts = cand["start_m"].to_numpy()
        np.testing.assert_array_equal(starts, candidate_starts((lg.s0, lg.s1), 100.0, None, blocked))
        rec, log_rec = cand[CAMS].to_numpy(), whole[CAMS].to_numpy()[0]
        windows = demo_stretches_of_log(lg.env, starts, rec, log_rec)
        mean = rec[np.isin(starts, [a for a, _ in windows])].mean(axis=0)
        assert np.abs(mean - log_rec).max() <= WORST_POINTS[lg.env] + 0.05  # to 0.1 point
        got += windows
    assert tuple(got) == DEMO_STRETCHES
    assert [world.log_at(0.5 * (a + b)).env for a, b in got] == [
        "highway", "highway", "airport", "urban", "university", "suburban"]
    assert demo.timegap_range[0] <= got[0][0] and got[0][1] <= demo.timegap_range[1]


def test_only_the_frames_in_the_stretches_are_kept_the_mapping_drive_with_its_margin(paper):
    _, p, keep = paper
    sc = SCENARIOS["demo"]
    for name, idx in keep.items():
        s = p[name].s
        m = STRETCH_MAP_MARGIN_M if name == "mapping" else 0.0
        inside = np.zeros(len(s), bool)
        for a, b in sc.stretches:
            inside |= (s >= a - m) & (s <= b + m)
        assert np.array_equal(idx, np.flatnonzero(inside)), name
    # about one frame a metre: 600 (training, query), 600 + 6 x 2 x 10 m (mapping), and the
    # time-gap query over the highway's first stretch only (its kilometre, 0..1000 m)
    assert [len(keep[n]) for n in ("mapping", "training", "query", "query_timegap")] == [
        720, 600, 600, 100]


def test_stretch_frames_have_the_paper_routes_poses_priors_and_image_bytes(demo, paper, tmp_path):
    out, frames = demo
    world, p, keep = paper
    for name in ("mapping", "training", "query"):
        trav = read_traverse(out / name)
        plan = p[name]
        assert [f.timestamp for f in trav.frames] == [int(plan.timestamps[i]) for i in keep[name]]
        for f, i in zip(trav.frames, keep[name], strict=True):
            assert f.images == {c: f"{c}/{i:06d}.jpg" for c in CAMERA_NAMES}  # the route's index
            assert np.allclose(f.rig_from_world.matrix, plan.written_rig_from_world[i].matrix,
                               rtol=0, atol=1e-9)
            g = plan.gnss[i]
            assert (f.gnss is None) == (not np.isfinite(g).all())
            assert f.gnss is None or np.allclose(f.gnss, g, rtol=0, atol=1e-9)
    # the paper's renderer, on the paper's world and drives, draws the same bytes
    renderer = FrameRenderer(RenderSetup(world, make_rig(0, 360, 270), p, EPOCH, 0, 360, 270))
    try:
        for name, idx in frames.items():
            renderer.render_frames(name, idx, tmp_path / name)
            for i in idx:
                for c in CAMERA_NAMES:
                    a = (out / name / "sensors" / "records_data" / c / f"{i:06d}.jpg").read_bytes()
                    b = (tmp_path / name / c / f"{i:06d}.jpg").read_bytes()
                    assert len(a) > 5000 and a == b, (name, c, i)
    finally:
        renderer.release()


def test_the_demo_builds_the_paper_worlds_mesh_only_where_its_frames_look(paper):
    """The demo's renderers build the world's mesh only in the route chunks its frames draw
    (a third of the paper route's), each chunk the same triangles in the same order as the
    whole world's, so its images are the paper's (the test above)."""
    world, p, keep = paper
    chunks = drawn_route_chunks(p, keep)
    assert 180 <= len(chunks) <= 220  # 199 of 537: six stretches, 120 m behind to 450 m ahead
    for epoch in ("2017", "2022"):
        for whole, part in zip(world.mesh(epoch), world.mesh(epoch, chunks), strict=True):
            (v1, ids1, s1), (v2, ids2, s2) = whole, part
            kept = np.isin(ids1, sorted(chunks)) | (ids1 >= GROUND_CHUNK)
            np.testing.assert_array_equal(ids2, ids1[kept])
            for k in np.flatnonzero(kept)[::7]:
                j = int(np.searchsorted(ids2, ids1[k]))
                np.testing.assert_array_equal(v2[s2[j]:s2[j + 1]], v1[s1[k]:s1[k + 1]])


def test_every_query_frame_lies_in_a_100_m_slice_of_its_stretch(demo):
    out, _ = demo
    logs = read_logs(out / "logs.csv")
    assert list(logs["env"]) == ["highway", "highway", "airport", "urban", "university",
                                 "suburban"]
    train = read_traverse(out / "training")
    route = Route(train.frame_positions())
    seg = make_segmentation(route.length_m, logs, 100.0)
    lengths = (seg.slices["s_end_m"] - seg.slices["s_start_m"]).to_numpy()
    assert len(seg.slices) == 6 and np.all((lengths > 99.0) & (lengths < 103.0))
    # between two stretches the route jumps straight across the 0.4-3 km of road not drawn
    gaps = seg.slices["s_start_m"].to_numpy()[1:] - seg.slices["s_end_m"].to_numpy()[:-1]
    road = np.array([b[0] - a[1] for a, b in zip(DEMO_STRETCHES[:-1], DEMO_STRETCHES[1:])])
    assert np.all((gaps > 0.9 * road) & (gaps < road))
    query = read_traverse(out / "query")
    s, d = route.project(query.frame_positions())
    sl = seg.slice_of(s)
    assert np.all(sl >= 0) and np.all(d < 4.0)
    assert np.abs(np.bincount(sl, minlength=6) - 100).max() <= 1


def test_the_demo_config_writes_the_demo_scenarios_six_stretches():
    """configs/demo.toml names its stretches (route metres) and they are DEMO_STRETCHES."""
    from importlib.resources import files

    from placecam.config import load_config

    conf = load_config(files("placecam") / "configs" / "demo.toml")
    assert conf.data.scenario == "demo"
    assert conf.data.stretches == [list(p) for p in DEMO_STRETCHES]
    assert sum(b - a for a, b in conf.data.stretches) == 600.0


def test_stretches_given_to_the_paper_scenario_keep_the_demos_frames(paper):
    """The paper scenario rendered over the demo's stretches keeps the demo's frames (the same
    indices of the same drives); one stretch of the airport keeps its 100 frames only."""
    _, p, keep = paper
    sc, _, plans = build("paper", seed=0, stretches=[list(s) for s in DEMO_STRETCHES])
    assert sc.stretches == DEMO_STRETCHES
    mine = kept_frames(sc, plans)
    assert all(np.array_equal(mine[n], keep[n]) for n in keep)
    sc1, _, plans1 = build("paper", seed=0, stretches=[[3410, 3510]])
    one = kept_frames(sc1, plans1)
    s = plans1["training"].s[one["training"]]
    assert len(one["training"]) == 100 and s.min() >= 3410 and s.max() <= 3510
    assert len(one["query_timegap"]) == 0  # the time-gap query drives the first 1000 m only
    whole = build("demo", seed=0, stretches=[])[0]
    assert whole.stretches == () and whole.road_m == 10000.0


def test_a_folder_rendered_over_other_stretches_is_refused(tmp_path):
    """scene.json records the stretches: another set is refused before any frame is rendered
    (the folder's images would be mixed with frames of other places)."""
    from placecam.errors import InputError

    generate(tmp_path, "demo", seed=0, traverses=["training"], frames={"training": []},
             progress=False, workers=1)
    with pytest.raises(InputError, match="stretches: .* there, .* now"):
        generate(tmp_path, "demo", seed=0, traverses=["training"], frames={"training": []},
                 progress=False, workers=1, stretches=[[720, 820]])


def test_writing_the_scenarios_own_stretches_out_keeps_the_data_stages_key():
    """configs/demo.toml's stretches are the demo scenario's own: an experiment folder of the
    releases before the option keeps its data stage; other stretches are another key."""
    from placecam.config import DataConfig

    own = DataConfig(scenario="demo", stretches=[list(p) for p in DEMO_STRETCHES]).stage_key()
    assert own == DataConfig(scenario="demo").stage_key() and "stretches" not in own
    other = DataConfig(scenario="demo", stretches=[[720, 820]]).stage_key()
    assert other["stretches"] == [[720.0, 820.0]]
    assert DataConfig(scenario="paper", stretches=[]).stage_key() == DataConfig(
        scenario="paper").stage_key()


def test_the_planned_route_positions_follow_the_stretches_scene_json_records():
    """A folder rendered over a stretch of the user's: its frames' route metres are those of
    the stretch (the calibration study and the contact sheet read them)."""
    from placecam.synth.writer import planned_route_s

    scene = {"scenario": "paper", "seed": 0, "gnss_sigma_m": 2.0,
             "stretches": [{"s_start_m": 3410.0, "s_end_m": 3510.0}]}
    s = planned_route_s(Path("data"), scene, "training", 100)
    assert s.min() >= 3410.0 and s.max() <= 3510.0
    from placecam.errors import InputError

    with pytest.raises(InputError, match="training: 100 frames on disk but 600 planned"):
        planned_route_s(Path("data"), {**scene, "scenario": "demo", "stretches": [
            {"s_start_m": a, "s_end_m": b} for a, b in DEMO_STRETCHES]}, "training", 100)
