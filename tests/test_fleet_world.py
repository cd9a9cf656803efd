"""The fleet's world: persistent, dated change events and conditions per drive.

A change event applies from its date on, in every later drive and in none before (measured on
the world's records, its mesh and the pixels of a fixed camera); every drive has its own date,
season and weather; the same seed gives the same events, triangles and image bytes; the
paper's scenarios keep only the time-gap world's changes.
"""

from __future__ import annotations

import numpy as np
import pytest

from placecam.synth.changes import TIMEGAP_CHANGES_DATE, as_date
from placecam.synth.conditions import CONDITIONS
from placecam.synth.writer import build

FLEET = "fleet_tiny"


@pytest.fixture(scope="module")
def fleet():
    return build(FLEET, seed=0)


def _dates(sc) -> list[str]:
    return [CONDITIONS[t]["date"] for t in sc.traverses if t != "mapping"]


def _replaced_on_route(world, dates):
    """A building replaced on the rendered route at a date with drives before and after it."""
    for ev in world.events:
        if ev["kind"] != "building_replaced":
            continue
        o = world.objects[ev["object"]]
        if 0 <= o["s0"] and o["s1"] <= world.length and dates[0] < ev["date"] <= dates[-1]:
            return ev
    raise AssertionError("no building replaced on the route between the drives")


@pytest.fixture(scope="module")
def renderer():
    """One renderer (one OpenGL context, the textures made once) for the module."""
    from placecam.synth.render import Renderer
    from placecam.synth.textures import make_textures

    r = Renderer(96, 72, make_textures(0))
    yield r
    r.release()


def _render(r, world, rig, plan, i: int, camera: str, date: str) -> np.ndarray:
    """Camera ``camera`` at frame ``i`` of ``plan``, the world at ``date``, no sensor noise."""
    from placecam.synth.scene import CHUNK_M, MARGIN_BEFORE

    r.set_scene(*world.mesh(date), CHUNK_M, -MARGIN_BEFORE)
    r.set_dynamic(None)
    P = rig.true_cam_from_rig[camera] * plan.rig_from_world[i]
    cond = dict(CONDITIONS["mapping"], read_noise=0.0, shot_noise=0.0)
    return r.render(P.R, P.tvec, rig.cameras[camera].params, float(plan.s[i]), cond,
                    np.zeros(3), 1).astype(np.float64)


def test_a_replaced_facade_is_replaced_in_every_drive_after_its_date_and_in_none_before(fleet):
    sc, world, _ = fleet
    dates = _dates(sc)
    ev = _replaced_on_route(world, dates)
    i, new = ev["object"], ev["new"]
    before = [d for d in dates if d < ev["date"]]
    after = [d for d in dates if d >= ev["date"]]
    assert len(before) >= 1 and len(after) >= 1
    layer0 = world.objects[i]["layer"]
    assert new["layer"] != layer0
    for d in before:
        assert world.state(d).object(i, world.objects[i])["layer"] == layer0
    for d in after:
        o = world.state(d).object(i, world.objects[i])
        assert (o["layer"], o["h"]) == (new["layer"], new["h"])
    # the mesh: the facade's layer index gains triangles exactly from the event's date on
    from placecam.synth.mesh import LAYER_INDEX

    def n_layer(d):
        return int(np.sum(world.mesh(d)[0][0][:, 8] == LAYER_INDEX[new["layer"]]))

    counts = {d: n_layer(d) for d in (before[-1], after[0])}
    assert counts[after[0]] > counts[before[-1]]


def test_a_fixed_camera_sees_the_replaced_facade_from_its_date_on_and_never_before(fleet,
                                                                                    renderer):
    from placecam.synth.rig import make_rig

    sc, world, plans = fleet
    dates = _dates(sc)
    ev = _replaced_on_route(world, dates)
    o = world.objects[ev["object"]]
    cam = "SL" if o["side"] == "left" else "SR"
    m = plans["mapping"]
    i = int(np.argmin(np.abs(m.s - 0.5 * (o["s0"] + o["s1"]))))
    rig = make_rig(0, 96, 72)
    day = np.datetime64(ev["date"])
    pre = _render(renderer, world, rig, m, i, cam, str(day - 1))
    post = _render(renderer, world, rig, m, i, cam, ev["date"])
    mask = np.abs(post - pre).sum(axis=2) > 30  # the pixels the replacement changed
    assert mask.mean() > 0.1  # the facade fills a good part of the side camera's view
    for d in dates:
        img = _render(renderer, world, rig, m, i, cam, d)
        to_pre = np.abs(img - pre)[mask].mean()
        to_post = np.abs(img - post)[mask].mean()
        if d < ev["date"]:
            assert to_pre < 0.2 * to_post, d
        else:
            assert to_post < 0.2 * to_pre, d


def test_every_drive_has_its_date_season_and_weather_over_several_years(fleet):
    sc, _, _ = fleet
    drives = [t for t in sc.traverses if t != "mapping"]
    assert len(drives) == 8
    dates = _dates(sc)
    assert dates == sorted(dates) and len(set(dates)) == len(dates)
    span_days = int((np.datetime64(dates[-1]) - np.datetime64(dates[0])).astype(int))
    assert span_days > 3 * 365
    cond = [CONDITIONS[t] for t in drives]
    assert len({c["weather"] for c in cond}) >= 4  # summer, autumn, overcast, winter, rain
    assert {c["season"] for c in cond} >= {0.0, 0.8, 1.0}
    assert max(c["wet"] for c in cond) == 1.0 and min(c["wet"] for c in cond) == 0.0
    assert len({tuple(np.round(c["sun"], 3)) for c in cond}) == len(drives)
    # the change events fall between the first drive and the last
    assert sc.changes == (dates[0], dates[-1])


def test_roadworks_stand_from_their_date_until_their_end_then_leave_new_asphalt(fleet):
    _, world, _ = fleet
    ev = next(e for e in world.events if e["kind"] == "roadworks")
    start, until = np.datetime64(ev["date"]), np.datetime64(ev["until"])
    mid = str(start + (until - start) // 2)

    def extra(d):
        return [o["kind"] for o in world.state(d).extra]

    assert "cone" not in extra(str(start - 1))
    during = extra(mid)
    assert during.count("cone") >= 7 and "works_barrier" in during and "works_sign" in during
    later = extra(str(until))
    assert "cone" not in later and later.count("patch") >= 6


def test_worn_markings_are_dimmed_from_their_date_on(fleet):
    _, world, _ = fleet
    ev = next(e for e in world.events if e["kind"] == "markings_worn")
    s = 0.5 * (ev["s_start_m"] + ev["s_end_m"])
    day = np.datetime64(ev["date"])
    assert world.state(str(day - 1)).marking(s) == (1.0, 0.0)
    assert world.state(ev["date"]).marking(s) == (ev["brightness"], 0.0)
    assert 0.3 < ev["brightness"] < 0.6


def test_the_same_seed_gives_the_same_events_triangles_and_images(fleet, renderer):
    from placecam.synth.rig import make_rig

    sc, world, plans = fleet
    _, again, plans2 = build(FLEET, seed=0)
    assert again.events == world.events
    d = _dates(sc)[5]
    a, b = world.mesh(d), again.mesh(d)
    assert all(np.array_equal(x, y) for x, y in zip(a[0] + a[1], b[0] + b[1], strict=True))
    rig = make_rig(0, 96, 72)
    img1 = _render(renderer, world, rig, plans["fleet05"], 40, "FL", d)
    img2 = _render(renderer, again, rig, plans2["fleet05"], 40, "FL", d)
    assert np.array_equal(img1, img2)
    _, other, _ = build(FLEET, seed=1)
    assert [e["date"] for e in other.events] != [e["date"] for e in world.events]


def test_the_paper_scenarios_keep_only_the_timegap_changes():
    _, world, _ = build("tiny", seed=0)
    assert {e["kind"] for e in world.events} <= {"facade_reclad", "house_repainted",
                                                 "tree_felled"}
    assert {e["date"] for e in world.events} == {TIMEGAP_CHANGES_DATE}
    assert "2017-12-31" < TIMEGAP_CHANGES_DATE < as_date("2022")
    assert "change_events" not in world.effects()
    # the 2017 drives see none of them, the 2022 query all
    assert world.state("2017").overrides == {}
    assert len(world.state("2022").overrides) == len(world.events)


def test_a_bad_epoch_is_an_input_error(fleet):
    from placecam.errors import InputError

    with pytest.raises(InputError, match="not a year or an ISO date"):
        fleet[1].mesh("last spring")
