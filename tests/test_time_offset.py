"""Unsynchronized cameras in the synthetic world (issue 16 item 4, the time-offset ablation):
each camera rendered at the rig pose of its own capture time and recorded at that time; no
offset renders today's bytes; the recorded frames group back into one frame per trigger."""

from __future__ import annotations

import numpy as np
import pytest

from placecam.data.kapture_io import read_traverse
from placecam.data.time_groups import group_frames, rig_motion
from placecam.studies.time_offset import phase_datasets, phases_needed
from placecam.synth import generate
from placecam.synth.render_frames import FrameRenderer, RenderSetup
from placecam.synth.rig import CAMERA_NAMES, capture_offsets_us, make_rig
from placecam.synth.traverses import rig_pose_at
from placecam.synth.writer import EPOCH, build

SIZE = (96, 72)


@pytest.fixture(scope="module")
def tiny():
    return build("tiny", seed=0)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """The tiny query's kapture files, synchronized and with a 30 ms offset (no images)."""
    out = {}
    for d in (0.0, 30.0):
        root = tmp_path_factory.mktemp(f"offset{d:g}")
        generate(root, "tiny", seed=0, size=SIZE, traverses=["query"], frames={"query": []},
                 progress=False, workers=1, capture_offset_ms=d)
        out[d] = root / "query"
    return out


@pytest.fixture(scope="module")
def frame20(tiny):
    """Frame 20 rendered by one renderer with the 30 ms rig (the poses it drew recorded) and
    again with the synchronized rig: camera -> (JPEG bytes, cam_from_world drawn)."""
    sc, world, plans = tiny
    late, sync = make_rig(0, *SIZE, capture_offset_ms=30.0), make_rig(0, *SIZE)
    fr = FrameRenderer(RenderSetup(world, late, plans, EPOCH, 0, *SIZE))
    seen: list = []
    real = fr.renderer.render
    fr.renderer.render = lambda R, t, *a: (seen.append((R.copy(), t.copy())), real(R, t, *a))[1]
    out = {}
    try:
        for name, rig in (("late", late), ("sync", sync)):
            fr.setup.rig = rig
            out[name] = {c: (_jpeg(img), seen[-1]) for c, img in fr.frame_images("query", 20)}
    finally:
        fr.release()
    return out


def _jpeg(img) -> bytes:
    import io

    from PIL import Image

    from placecam.synth.conditions import JPEG_QUALITY

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=JPEG_QUALITY, subsampling=0,
                              optimize=False)
    return buf.getvalue()


def test_the_offset_pattern_is_fl_at_the_trigger_then_each_camera_d_later():
    assert capture_offsets_us(30) == {"FL": 0, "FR": 30_000, "SL": 60_000, "SR": 90_000}
    assert capture_offsets_us(0) == {}


def test_each_camera_is_rendered_at_the_rig_pose_of_its_own_capture_time(tiny, frame20):
    plan = tiny[2]["query"]
    rig = make_rig(0, *SIZE, capture_offset_ms=30.0)
    for k, c in enumerate(CAMERA_NAMES):
        dt = 30_000 * k
        want = rig.true_cam_from_rig[c] * rig_pose_at(plan, 20, dt)
        R, t = frame20["late"][c][1]
        np.testing.assert_allclose(R, want.R, atol=1e-12)
        np.testing.assert_allclose(t, want.tvec, atol=1e-9)
        # the rig there lies on the straight line between the two planned frames around t + dt
        ts = plan.timestamps[20] + dt
        j = int(np.searchsorted(plan.timestamps, ts, side="right")) - 1
        w = (ts - plan.timestamps[j]) / (plan.timestamps[j + 1] - plan.timestamps[j])
        c0, c1 = plan.rig_from_world[j].center, plan.rig_from_world[j + 1].center
        np.testing.assert_allclose(rig_pose_at(plan, 20, dt).center, c0 + w * (c1 - c0),
                                   atol=1e-9)
    # 90 ms after the trigger at the tiny street's ~11 m/s: SR is rendered ~1 m further on
    moved = np.linalg.norm(rig_pose_at(plan, 20, 90_000).center - plan.rig_from_world[20].center)
    assert 0.6 < moved < 1.6, moved


def test_each_camera_is_recorded_at_its_own_capture_time_with_the_rigs_pose_then(
        written, tiny):
    plan = tiny[2]["query"]
    tr = read_traverse(written[30.0])
    by_name = {fr.images[c]: (fr, c) for fr in tr.frames for c in fr.images}
    for i in (0, 20, 21, len(plan.s) - 1):
        for k, c in enumerate(CAMERA_NAMES):
            fr, _ = by_name[f"{c}/{i:06d}.jpg"]
            assert fr.timestamp == plan.timestamps[i] + 30_000 * k
            want = rig_pose_at(plan, i, 30_000 * k, written=True)
            np.testing.assert_allclose(fr.rig_from_world.tvec, want.tvec, atol=1e-9)
            assert (fr.gnss is not None) == (k == 0 and np.isfinite(plan.gnss[i]).all())


def test_no_offset_renders_todays_pose_and_the_trigger_camera_is_unchanged_by_one(
        tiny, frame20, written):
    plan = tiny[2]["query"]
    sync = make_rig(0, *SIZE)
    for c in CAMERA_NAMES:  # no offset: every camera at the frame's own pose, as before
        np.testing.assert_array_equal(frame20["sync"][c][1][1],
                                      (sync.true_cam_from_rig[c] * plan.rig_from_world[20]).tvec)
    assert frame20["late"]["FL"][0] == frame20["sync"]["FL"][0]  # FL captures at the trigger
    for c in CAMERA_NAMES[1:]:
        assert frame20["late"][c][0] != frame20["sync"][c][0]
    # synchronized: one record per frame and camera at the trigger, as before the offsets
    assert len(read_traverse(written[0.0]).frames) == len(read_traverse(written[30.0]).frames) // 4


def test_the_records_group_back_into_one_frame_per_trigger_with_the_rigs_motion(written,
                                                                                   tmp_path):
    tr = read_traverse(written[30.0])
    sync = read_traverse(written[0.0])
    trig = np.array([f.timestamp for f in sync.frames], np.int64)
    k = phases_needed(trig, 90_000)  # frames ~1 m (~90 ms) apart on the tiny street
    assert k >= 2
    grouped = []
    for p in phase_datasets(written[30.0], written[0.0], k, tmp_path):
        grouped += group_frames(read_traverse(p), 90_000).frames
    assert sorted(f.timestamp for f in grouped) == sorted(trig.tolist())
    for fr in grouped:
        assert sorted(fr.images) == sorted(CAMERA_NAMES)
        assert {c: t - fr.timestamp for c, t in fr.image_timestamps.items()} == \
            capture_offsets_us(30)
        motion = rig_motion(fr)  # rig(t_c) from rig(t): the SR camera ~1 m further on
        assert set(motion) == {"FR", "SL", "SR"}
        assert 0.5 < np.linalg.norm(motion["SR"].tvec) < 1.8
    # grouping the offset records by time alone, in one dataset, would mix frames
    assert len(group_frames(tr, 90_000).frames) != len(trig)


@pytest.mark.parametrize("block, message", [
    ({"offsets_ms": [0, -10]}, "ablation.time_offset.offsets_ms: must be a finite number >= 0, "
                               "got -10"),
    ({"offsets_ms": [10, 10]}, "ablation.time_offset.offsets_ms: offsets must be distinct and at "
                               "most 300 ms, got [10, 10]"),
    ({"frame_step": 0}, "ablation.time_offset.frame_step: must be"),
])
def test_a_bad_time_offset_block_names_the_option(block, message):
    from placecam.config import config_from_dict
    from placecam.errors import InputError

    with pytest.raises(InputError) as exc:
        config_from_dict({"ablation": {"time_offset": block}})
    assert message in str(exc.value)
