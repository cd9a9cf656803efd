"""The demo scenario is the paper route rendered over stretches: in a stretch every frame is
the paper's own (pose, prior, image bytes), only the stretches' frames are written, and the
training route's 100 m slices hold every query frame of the stretches."""

from __future__ import annotations

import numpy as np
import pytest

from placecam.data.kapture_io import read_traverse
from placecam.selection.places import Route, make_segmentation, read_logs
from placecam.synth import SCENARIOS, generate
from placecam.synth.render_frames import FrameRenderer, RenderSetup
from placecam.synth.rig import CAMERA_NAMES, make_rig
from placecam.synth.scenarios import DEMO_STRETCHES, ENV_ORDER, representative_stretch
from placecam.synth.writer import EPOCH, STRETCH_MAP_MARGIN_M, build, kept_frames


@pytest.fixture(scope="module")
def paper():
    """The paper scenario's world and drives (no pixels), and the frames the demo keeps."""
    _, world, plans = build("paper", seed=0)
    return world, plans, kept_frames(SCENARIOS["demo"], plans)


@pytest.fixture(scope="module")
def demo(tmp_path_factory, paper):
    """The demo generated with three query frames rendered (the first frame of the first
    stretch, one of the third, the last of the fifth) and one mapping frame in the map's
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


def test_the_demo_is_the_paper_scenario_at_360x270_over_500_m_of_stretches():
    demo, paper = SCENARIOS["demo"], SCENARIOS["paper"]
    assert demo.logs == paper.logs and demo.layout == paper.layout
    assert demo.size == paper.size == (360, 270)
    assert demo.timegap_range == paper.timegap_range
    assert demo.road_m == 500.0 and demo.slice_m == 100.0
    assert demo.stretches == DEMO_STRETCHES


def test_the_stretches_are_each_logs_window_with_the_roadside_nearest_the_whole_logs(paper):
    """The rule that fixed DEMO_STRETCHES, from the world's layout and the drives' GNSS
    dropouts alone: it gives them again, one per environment, the highway's within the
    time-gap query's kilometre."""
    world, p, _ = paper
    sc = SCENARIOS["demo"]
    blocked = []  # no stretch may end inside a dropout of a drive whose prior is bridged
    for name in ("training", "query", "query_timegap"):
        for d in p[name].dropouts:
            i = int(np.argmin(np.abs(p[name].s - d["s_m"])))
            j = min(i + d["frames"] - 1, len(p[name].s) - 1)
            blocked.append((p[name].s[i] - 1.0, p[name].s[j] + 1.0))
    got = tuple(
        representative_stretch(world.segments, (lg.s0, lg.s1), 100.0,
                               sc.timegap_range if lg.env == "highway" else None, blocked)
        for lg in world.logs
    )
    assert got == DEMO_STRETCHES
    assert [world.log_at(0.5 * (a + b)).env for a, b in got] == list(ENV_ORDER)
    assert sc.timegap_range[0] <= got[0][0] and got[0][1] <= sc.timegap_range[1]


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
    # about one frame a metre: 500 (training, query), 500 + 5 x 2 x 10 m (mapping), and the
    # time-gap query over the highway's stretch only (its kilometre, 0..1000 m)
    assert [len(keep[n]) for n in ("mapping", "training", "query", "query_timegap")] == [
        600, 500, 500, 100]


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


def test_every_query_frame_lies_in_a_100_m_slice_of_its_stretch(demo):
    out, _ = demo
    logs = read_logs(out / "logs.csv")
    assert list(logs["env"]) == ["highway", "airport", "urban", "university", "suburban"]
    train = read_traverse(out / "training")
    route = Route(train.frame_positions())
    seg = make_segmentation(route.length_m, logs, 100.0)
    lengths = (seg.slices["s_end_m"] - seg.slices["s_start_m"]).to_numpy()
    assert len(seg.slices) == 5 and np.all((lengths > 99.0) & (lengths < 103.0))
    # between two stretches the route jumps straight across the 0.8-3 km of road not drawn
    gaps = seg.slices["s_start_m"].to_numpy()[1:] - seg.slices["s_end_m"].to_numpy()[:-1]
    road = np.array([b[0] - a[1] for a, b in zip(DEMO_STRETCHES[:-1], DEMO_STRETCHES[1:])])
    assert np.all((gaps > 0.9 * road) & (gaps < road))
    query = read_traverse(out / "query")
    s, d = route.project(query.frame_positions())
    sl = seg.slice_of(s)
    assert np.all(sl >= 0) and np.all(d < 4.0)
    assert np.abs(np.bincount(sl, minlength=5) - 100).max() <= 1
