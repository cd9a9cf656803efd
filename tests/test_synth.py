"""The synthetic world: layout, trajectories, rendering, kapture output, SIFT localizability."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from placecam.errors import InputError
from placecam.synth import SCENARIOS, build, generate
from placecam.synth.mesh import GROUND_CHUNK
from placecam.synth.rig import CAMERA_NAMES
from placecam.synth.writer import WORLD_VERSION
from placecam.utils.geometry import Pose, pose_errors

KAPTURE_FILES = [
    "sensors.txt",
    "rigs.txt",
    "trajectories.txt",
    "records_camera.txt",
    "records_gnss.txt",
]


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """All four traverses of a 30 m route (format checks)."""
    out = tmp_path_factory.mktemp("synth_small")
    generate(out, "tiny", seed=3, length_m=30, size=(320, 240), progress=False)
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """Mapping and query of the tiny scenario shortened to 40 m: a designed urban street
    (s < 25.5 m), then a little suburb."""
    out = tmp_path_factory.mktemp("synth_tiny")
    generate(
        out,
        "tiny",
        seed=0,
        length_m=40,
        size=(480, 360),
        traverses=["mapping", "query"],
        progress=False,
    )
    return out


# ---------------------------------------------------------------- scenarios, plans (no pixels)
def test_scenarios_have_the_documented_extent():
    assert 100 <= SCENARIOS["tiny"].length_m <= 130
    # the demo: the paper's route, rendered only over six 100 m stretches
    assert SCENARIOS["demo"].road_m == 600 and SCENARIOS["demo"].logs == SCENARIOS["paper"].logs
    paper = SCENARIOS["paper"]
    assert [e for _, e, _ in paper.logs] == [
        "highway",
        "airport",
        "urban",
        "university",
        "suburban",
    ]
    assert all(length >= 2 * paper.slice_m for _, _, length in paper.logs)
    assert paper.slice_m == 1000


def test_plans_have_1m_frames_lane_offsets_and_noisy_gnss_with_dropouts():
    _, world, plans = build("demo", seed=1, length_m=1500)
    for name, plan in plans.items():
        ds = np.diff(plan.s)
        assert 0.85 < ds.min() and ds.max() < 1.15, name
        assert np.all(np.diff(plan.timestamps) > 0), name
    q, m = plans["query"], plans["mapping"]
    err = q.gnss - q.positions
    ok = np.isfinite(err).all(1)
    horiz = np.sqrt(np.mean(err[ok, :2] ** 2))
    assert 1.0 < horiz < 3.5  # sigma 2 m per axis (correlated)
    assert sum(len(p.dropouts) for p in plans.values()) >= 1
    assert (~ok).sum() > 0
    # lateral offset between traverses at the same place varies by metres, not centimetres
    d_m = np.interp(q.s, m.s, m.d)
    diff = np.abs(q.d - d_m)
    assert diff.max() > 1.0 and np.median(diff) < 4.0


def test_later_drives_keep_within_3m_of_the_mapping_drive_on_multi_lane_roads():
    # the paper route's highway has three lanes a side (3.7 m): a lane change between
    # traverses moves the car by 1-3 m, never by a whole lane or two
    _, world, plans = build("paper", seed=0, length_m=2500)
    m = plans["mapping"]
    engaged = 0
    for name in ("training", "query", "query_timegap"):
        p = plans[name]
        diff = np.abs(p.d - np.interp(p.s, m.s, m.d))
        assert diff.max() <= 3.0 + 1e-9, name
        on_highway = np.array([e.name == "highway" for e in world.env_at(p.s)])
        # another lane than the mapping drive's: the bound holds the car 3 m off it
        engaged += int(np.sum(diff[on_highway] > 2.99))
    assert engaged > 100


def test_mapping_poses_carry_centimetre_slam_error_and_others_are_exact():
    _, _, plans = build("tiny", seed=0)
    m = plans["mapping"]
    t_err = [
        np.linalg.norm(a.center - b.center)
        for a, b in zip(m.rig_from_world, m.written_rig_from_world)
    ]
    assert 0.01 < np.median(t_err) < 0.10
    q = plans["query"]
    assert all(a is b for a, b in zip(q.rig_from_world, q.written_rig_from_world))


def test_same_layout_for_every_traverse_and_timegap_changes_some_facades():
    _, world, _ = build("demo", seed=0)
    eff = world.effects()
    assert len(eff["timegap_changed_facades"]) > 0
    kinds = {s["kind"] for s in eff["roadside_segments"]}
    assert {"facade", "blank", "field"} <= kinds or {"facade", "field"} <= kinds
    (o17, a17), (o22, a22) = world.mesh("2017"), world.mesh("2022")
    assert len(a22[0]) < len(a17[0])  # some trees felled (foliage is alpha-tested) ...
    assert 0 < len(o17[0]) - len(o22[0]) < 0.1 * len(o17[0])  # ... with their trunks
    layers17 = np.bincount(o17[0][:, 8].astype(int), minlength=32)
    layers22 = np.bincount(o22[0][:, 8].astype(int), minlength=32)
    assert np.abs(layers17 - layers22).sum() > 100  # facades re-clad with other layers


def test_roadside_structure_per_environment_overpasses_billboards_car_parks_furniture():
    from placecam.synth.scenarios import SCENARIOS
    from placecam.synth.scene import FURNITURE_SIZE_M, World

    sc = SCENARIOS["paper"]
    world = World.generate(0, list(sc.logs), sc.layout)
    objs = world.objects

    def count(kind, env):
        return sum(1 for o in objs if o["kind"] == kind and world.env_at(o["s"])[0].name == env)

    # an overpass every ~700 m (x 0.6-1.4) over the 2 km highway log, billboards beside it
    assert 2 <= count("overpass", "highway") <= 5
    assert count("billboard", "highway") >= 6
    # every car park is paved, and holds a parked car per 5 m (airport) or 12 m (urban lot)
    lots = [g for g in world.segments if g["kind"] in ("parking", "lot")]
    assert any(g["env"] == "airport" and g["kind"] == "parking" for g in lots)
    for g in lots:
        paved = [
            o
            for o in objs
            if o["kind"] == "lot"
            and o["side"] == g["side"]
            and abs(o["s0"] - g["s_start_m"]) < 0.01
        ]
        assert len(paved) == 1, g
        cars = [
            o
            for o in objs
            if o["kind"] == "car"
            and o["side"] == g["side"]
            and g["s_start_m"] <= o["s"] <= g["s_end_m"]
        ]
        per = 5 if g["kind"] == "parking" else 12
        expected = (g["s_end_m"] - g["s_start_m"]) / per
        assert abs(len(cars) - expected) <= 3 * np.sqrt(expected) + 1, g
        # in bays: no two cars' footprints (4.5 x 1.8 m, as drawn) intersect on the ground,
        # and every car stands wholly on its lot
        lot = paved[0]
        feet = [_car_footprint(world, o) for o in cars]
        for i in range(len(feet)):
            for j in range(i + 1, len(feet)):
                assert not _quads_overlap(feet[i], feet[j]), (g, cars[i], cars[j])
        for o, f in zip(cars, feet, strict=True):
            c, t, n, _ = world.route.frame(o["s"])
            along, across = (f - c) @ t, np.abs((f - c) @ n)
            assert (along >= lot["s0"] - o["s"] - 0.05).all() and (
                along <= lot["s1"] - o["s"] + 0.05
            ).all(), o
            assert (across >= lot["d0"]).all() and (across <= lot["d1"]).all(), o
    # kerbside furniture: ~9 m apart (x 0.4-1.6) on both urban sidewalks, less the stations
    # next to a street light
    assert 2 * 2000 / 9 * 0.7 < count("furniture", "urban") < 2 * 2000 / 9 * 1.2
    poles = {
        side: np.array([o["s"] for o in objs if o["kind"] == "pole" and o["side"] == side])
        for side in ("left", "right")
    }
    for o in objs:
        if o["kind"] != "furniture":
            continue
        env = world.env_at(o["s"])[0]
        length, width, _ = FURNITURE_SIZE_M[o["item"]]
        width = 0.75 if o["item"] == "signpost" else width
        near, far = abs(o["d"]) - width / 2, abs(o["d"]) + width / 2
        # wholly on the sidewalk, between the kerb and the property line
        assert env.half_road + 0.29 <= near and far <= env.half_road + env.sidewalk - 0.29, o
        assert np.min(np.abs(poles[o["side"]] - o["s"])) >= max(length, width) / 2 + 0.4, o
    # nothing tall stands through an overpass deck (5.8 m up, 12 m long, ``half`` wide)
    for ov in (o for o in objs if o["kind"] == "overpass"):
        for o in objs:
            if o["kind"] in ("pole", "tree", "billboard", "sign"):
                assert not (abs(o["s"] - ov["s"]) < 6.5 and abs(o["d"]) < ov["half"]), o
            if o["kind"] in ("building", "house"):
                clear = o["s1"] < ov["s"] - 6 or o["s0"] > ov["s"] + 6 or o["dnear"] >= ov["half"]
                assert clear, o


def _car_footprint(world, o) -> np.ndarray:
    """The four ground corners [4 x 2] of a parked car as ``_mesh_car`` draws it."""
    c, _, n, h = world.route.frame(o["s"])
    p, a = c + o["d"] * n, float(h) + o["heading"]
    u, v = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    return np.array(
        [p + x * 2.25 * u + y * 0.9 * v for x, y in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    )


def _quads_overlap(p: np.ndarray, q: np.ndarray) -> bool:
    """Separating-axis test of two convex quadrilaterals."""
    for poly in (p, q):
        for k in range(4):
            e = poly[(k + 1) % 4] - poly[k]
            axis = np.array([-e[1], e[0]])
            if (p @ axis).max() < (q @ axis).min() or (q @ axis).max() < (p @ axis).min():
                return False
    return True


def test_the_overlap_test_of_parked_cars_sees_an_overlap():
    a = np.array([[0, 0], [4.5, 0], [4.5, 1.8], [0, 1.8]], float)
    assert _quads_overlap(a, a + [4.0, 1.0]) and not _quads_overlap(a, a + [0.0, 1.85])


def test_a_board_is_a_thin_box_with_no_two_faces_in_one_plane():
    from placecam.synth.mesh import MeshBuilder
    from placecam.synth.textures import LAYER_INDEX

    mb = MeshBuilder(20.0, 0.0)
    mb.board(0.0, [0.0, 4.5], [0.0, -4.5], 3.0, 6.0, "billboard", 0.2)
    v, _, _ = mb.build()
    quads = v.reshape(-1, 6, 14)
    assert len(quads) == 6  # front, back, two ends, top, bottom
    planes = set()
    centre = np.array([0.0, 0.0, 4.5])
    for q in quads:
        n = q[0, 3:6]
        planes.add((tuple(np.round(n, 6)), round(float(q[0, :3] @ n), 6)))
        assert np.allclose((q[:, :3] - q[0, :3]) @ n, 0, atol=1e-5)  # flat ...
        assert (q[:, :3].mean(0) - centre) @ n > 0.09  # ... with its normal outwards
    assert len(planes) == 6
    front = [q for q in quads if q[0, 8] == LAYER_INDEX["billboard"]]
    # seen from -x looking along +x, a = (0, 4.5) is on the viewer's left: the front faces -x,
    # 0.1 m before the board's middle plane, the back 0.1 m behind it
    assert len(front) == 1 and np.allclose(front[0][:, 0], -0.1)
    assert np.allclose(front[0][0, 3:6], [-1, 0, 0])
    back = [q for q in quads if np.allclose(q[0, 3:6], [1, 0, 0])]
    assert len(back) == 1 and np.allclose(back[0][:, 0], 0.1)


def test_sound_walls_carry_their_cap_band_along_the_top():
    from placecam.synth.mesh import MeshBuilder
    from placecam.synth.scene import CHUNK_M, MARGIN_BEFORE, SOUND_WALL_TOP_V, World
    from placecam.synth.textures import LAYER_INDEX

    sc = SCENARIOS["paper"]
    world = World.generate(0, list(sc.logs), sc.layout)
    walls = [o for o in world.objects if o["kind"] == "building" and o["layer"] == "sound_wall"]
    assert len(walls) >= 5
    for o in walls[:5]:
        mb = MeshBuilder(CHUNK_M, -MARGIN_BEFORE)
        world._mesh_building(mb, o, False)
        v, _, _ = mb.build()
        side = v[(v[:, 8] == LAYER_INDEX["sound_wall"]) & (np.abs(v[:, 5]) < 0.5)]
        top = side[np.isclose(side[:, 2], o["h"])]
        # the top of the wall in the texture's cap band (its top 0.35 m of 6 m), and under
        # v = 1 by more than half a texel of mip level 5 (32 of 1024 px), so that bilinear
        # taps do not wrap round to the texture's bottom row
        v_top = np.mod(top[:, 7], 1.0)
        assert len(top) > 0 and np.allclose(v_top, SOUND_WALL_TOP_V, atol=1e-4)
        assert 1.0 - 0.35 / 6.0 < SOUND_WALL_TOP_V < 1.0 - 0.5 / 32


def test_parked_cars_change_between_traverses_and_parked_trucks_do_not():
    from placecam.synth.environments import ENVIRONMENTS
    from placecam.synth.traverses import vehicles_at

    _, world, plans = build("demo", seed=0, length_m=1000)
    # the time-gap drive of the demo's route covers 100 m of highway, where nobody parks
    parked = {n: [v for v in p.vehicles if v["direction"] == "parked"] for n, p in plans.items()
              if n in ("mapping", "training", "query")}
    envs = {n: [world.env_at(v["s_m"])[0].name for v in cars] for n, cars in parked.items()}
    for name, cars in parked.items():
        # urban 25, university 15, suburban 35 gaps per km and side, 200 m each, minus the
        # spots next to trucks and poles: about 15-20 cars
        assert 8 <= len(cars) <= 40, name
        assert set(envs[name]) <= {"urban", "university", "suburban"}, name
        assert all(ENVIRONMENTS[e].parked_per_km > 0 for e in envs[name])
    spots = {n: {(round(v["s_m"]), v["d_m"] > 0) for v in cars} for n, cars in parked.items()}
    shared = len(spots["mapping"] & spots["query"]) / len(spots["mapping"])
    assert shared < 0.15  # a street is never parked the same way twice
    # the parked trucks belong to the world (one list for every traverse)
    assert len(world.effects()["parked_trucks"]) > 0
    # a parked car is drawn whenever the vehicle is within 150 m of it
    q = plans["query"]
    car = parked["query"][0]
    i = int(np.argmin(np.abs(q.s - car["s_m"])))
    assert any(v is car for *_, v in vehicles_at(q, i, world))


# ---------------------------------------------------------------- renderer
def test_renderer_projects_a_point_where_the_pinhole_model_says():
    from placecam.synth.mesh import MeshBuilder
    from placecam.synth.render import Renderer
    from placecam.synth.textures import LAYERS

    W, H = 320, 240
    K = np.array([250.0, 250.0, 160.0, 120.0])
    r = Renderer(W, H, np.full((len(LAYERS), 8, 8, 4), 255, np.uint8))  # all-white layers
    mb = MeshBuilder(1000.0, -1000.0)
    X = np.array([10.0, 1.5312, 0.7731])  # a small white square facing -x, centred at X
    h = 0.1234
    mb.quad(
        0.0,
        [
            [X[0], X[1] + h, X[2] - h],
            [X[0], X[1] - h, X[2] - h],
            [X[0], X[1] - h, X[2] + h],
            [X[0], X[1] + h, X[2] + h],
        ],
        [[0, 0], [1, 0], [1, 1], [0, 1]],
        "marking",
    )
    mb.parts[GROUND_CHUNK] = [np.zeros((0, 14), np.float32)]
    r.set_scene(mb.build(), mb.build(alpha=True), 1000.0, -1000.0)
    # camera at the origin looking along +x (right = -y, down = -z)
    R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    cond = dict(
        sun=(0, 0, 1),
        sun_strength=0.0,
        ambient=1.0,
        season=0.0,
        fog_density=0.0,
        haze=(0, 0, 0),
        wet=0.0,
        exposure=1.0,
        contrast=1.0,
        read_noise=0.0,
        shot_noise=0.0,
        vignette=0.0,
        sky_zenith=(0, 0, 0),
        sky_horizon=(0, 0, 0),
    )
    img = r.render(R, np.zeros(3), K, 0.0, cond, np.zeros(3), 0).astype(float).sum(2)
    r.release()
    pc = R @ X
    u, v = K[0] * pc[0] / pc[2] + K[2], K[1] * pc[1] / pc[2] + K[3]
    half = K[0] * h / pc[2]
    # COLMAP convention: the centre of pixel (i, j) is at (i + 0.5, j + 0.5); the lit pixels
    # are exactly those whose centre falls inside the projected square
    jj, ii = np.mgrid[0:H, 0:W] + 0.5
    expected = (np.abs(ii - u) < half) & (np.abs(jj - v) < half)
    assert expected.sum() >= 25
    assert np.array_equal(img > 300, expected)
    assert u < K[2] and v < K[3]  # the point is to the left (+y) and above: not mirrored
    # the sky is drawn where nothing else is, and only there: a grey sky leaves the square
    grey = dict(cond, sky_zenith=(0.5, 0.5, 0.5), sky_horizon=(0.5, 0.5, 0.5), sun=(0, 0, -1))
    r = Renderer(W, H, np.full((len(LAYERS), 8, 8, 4), 255, np.uint8))
    r.set_scene(mb.build(), mb.build(alpha=True), 1000.0, -1000.0)
    img2 = r.render(R, np.zeros(3), K, 0.0, grey, np.zeros(3), 0).astype(int)
    r.release()
    assert np.abs(img2[~expected] - 127.5).max() <= 1  # 0.5 of 255, in 8 bits
    assert np.array_equal(img2[expected].sum(1), img[expected])  # the square, unchanged


def test_meshes_are_split_by_kind_of_surface_chunk_by_chunk():
    """Each kind of surface (stained, foliage) gets its own program: every triangle lands in
    exactly one kind, in its own chunk, and the ground plane stays the last chunk."""
    from placecam.synth.mesh import FOLIAGE, MeshBuilder
    from placecam.synth.render import SurfaceKind, split_by_kind

    mb = MeshBuilder(20.0, 0.0)
    sq = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    uv = [[0, 0], [1, 0], [1, 1], [0, 1]]
    mb.quad(5.0, sq, uv, "asphalt", grime=0.4)  # chunk 0: stained
    mb.quad(5.0, sq, uv, "paving")  # chunk 0: plain
    mb.quad(45.0, sq, uv, "hedge", mat=FOLIAGE + 0.0007)  # chunk 2: opaque foliage
    mb.quad(45.0, sq, uv, "paving")  # chunk 2: plain
    mb.quad(45.0, sq, uv, "paving")
    mb.parts[GROUND_CHUNK] = [mb.parts[2].pop()]  # the last plain quad as a ground plane
    verts, ids, starts = mb.build()
    assert list(ids) == [0, 2, GROUND_CHUNK] and list(starts) == [0, 12, 24, 30]
    split = {k: (v, i, st) for k, v, i, st in split_by_kind(verts, ids, starts, alpha=False)}
    plain, stained = SurfaceKind(False, False, False), SurfaceKind(False, True, False)
    foliage = SurfaceKind(False, False, True)
    assert list(split) == [plain, foliage, stained]  # drawing order; no empty kind
    assert [list(st) for _, _, st in split.values()] == [[0, 6, 12, 18], [0, 0, 6, 6], [0, 6, 6, 6]]
    assert all(list(i) == list(ids) for _, i, _ in split.values())
    assert sum(len(v) for v, _, _ in split.values()) == len(verts) == 30
    assert np.all(split[stained][0][:, 13] == np.float32(0.4))
    assert np.all(np.floor(split[foliage][0][:, 12] + 1e-4) == FOLIAGE)
    assert split_by_kind(np.zeros((0, 14), np.float32), ids[:0], starts[:1], alpha=True) == []


def test_foliage_moves_with_the_wind_and_facades_stay_put():
    """Leaves are warped by a phase that changes per frame and traverse; walls never move."""
    from placecam.synth.conditions import CONDITIONS
    from placecam.synth.mesh import ALPHA, FOLIAGE, MeshBuilder
    from placecam.synth.render import Renderer
    from placecam.synth.textures import make_textures

    W, H = 320, 240
    K = np.array([200.0, 200.0, 160.0, 120.0])
    r = Renderer(W, H, make_textures(0))
    mb = MeshBuilder(1000.0, -1000.0)
    # a tree crown card (left half of the view) and a facade (right half), 8 m ahead
    mb.quad(
        0.0,
        [[8, 4.5, -2], [8, 0.1, -2], [8, 0.1, 2], [8, 4.5, 2]],
        [[0, 0], [1, 0], [1, 1], [0, 1]],
        "foliage",
        mat=FOLIAGE + ALPHA + 0.0005,
    )
    mb.wall(0.0, [8.0, -0.1], [8.0, -4.5], -2.0, 2.0, "facade_a")
    mb.parts[GROUND_CHUNK] = [np.zeros((0, 14), np.float32)]
    r.set_scene(mb.build(), mb.build(alpha=True), 1000.0, -1000.0)
    R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    cond = dict(CONDITIONS["mapping"], read_noise=0.0, shot_noise=0.0)

    def view(**kw):
        return r.render(R, np.zeros(3), K, 0.0, dict(cond, **kw), np.zeros(3), 0).astype(int)

    a, b = view(sway_phase=0.0), view(sway_phase=2.0)
    still = view(sway=0.0, sway_phase=0.0)
    r.release()
    left, right = np.s_[30:210, 20:140], np.s_[30:210, 180:300]
    moved = np.abs(a[left] - b[left]).max(axis=2) > 20
    assert moved.mean() > 0.05  # leaves move (about 9 % of the crown view by > 20 levels)
    assert np.abs(a[right] - b[right]).max() == 0  # the facade is bit-identical
    assert np.abs(a[left] - still[left]).max(axis=2).mean() > 5  # and sway 0 is no wind


def test_missing_egl_gives_a_clear_error(monkeypatch):
    import moderngl

    from placecam.synth.render import RendererUnavailable, create_context

    def boom(*a, **k):
        raise RuntimeError("no EGL display")

    monkeypatch.setattr(moderngl, "create_standalone_context", boom)
    with pytest.raises(RendererUnavailable, match="EGL"):
        create_context()


# ---------------------------------------------------------------- output format
def test_kapture_reader_loads_every_traverse(small):
    import kapture
    from kapture.io.csv import kapture_from_dir

    for name in ["mapping", "training", "query", "query_timegap"]:
        kd = kapture_from_dir(str(small / name))
        cams = {k: s for k, s in kd.sensors.items() if s.sensor_type == "camera"}
        assert sorted(cams) == sorted(CAMERA_NAMES)
        assert all(s.camera_type == kapture.CameraType.PINHOLE for s in cams.values())
        assert list(kd.rigs.keys()) == ["rig"] and sorted(kd.rigs["rig"].keys()) == sorted(
            CAMERA_NAMES
        )
        ts = sorted(kd.records_camera.keys())
        assert np.all(np.diff(ts) > 0)
        for t in ts:
            assert sorted(kd.records_camera[t].keys()) == sorted(CAMERA_NAMES)
            assert set(kd.trajectories[t].keys()) == {"rig"}
            for cam, fn in kd.records_camera[t].items():
                assert fn.startswith(cam + "/") and fn.endswith(".jpg")
                assert (small / name / "sensors" / "records_data" / fn).is_file()
        assert set(kd.records_gnss.keys()) <= set(ts)


def test_files_follow_the_kapture_text_format(small):
    ncols = {
        "sensors.txt": None,
        "rigs.txt": 9,
        "trajectories.txt": 9,
        "records_camera.txt": 3,
        "records_gnss.txt": 7,
    }
    for name in ["mapping", "query"]:
        for fn in KAPTURE_FILES:
            lines = (small / name / "sensors" / fn).read_text().splitlines()
            assert lines[0] == "# kapture format: 1.1", (name, fn)
            rows = [ln for ln in lines if ln and not ln.startswith("#")]
            assert rows, (name, fn)
            for ln in rows:
                parts = [p.strip() for p in ln.split(",")]
                if ncols[fn] is not None:
                    assert len(parts) == ncols[fn], (name, fn, ln)
        sensors = (small / name / "sensors" / "sensors.txt").read_text()
        assert "FL, FL, camera, PINHOLE, 320, 240," in sensors


def test_gnss_records_are_in_the_pose_frame_near_the_vehicle(small):
    from placecam.data.kapture_io import read_traverse

    t = read_traverse(small / "query")
    g, p = t.gnss_positions(), t.frame_positions()
    ok = np.isfinite(g).all(1)
    assert ok.sum() >= len(g) // 2
    assert np.nanmax(np.linalg.norm(g[ok] - p[ok], axis=1)) < 15.0


def test_rigs_txt_is_slightly_off_from_the_true_mounting(small):
    from placecam.data.kapture_io import read_traverse

    scene = json.loads((small / "scene.json").read_text())
    rig = read_traverse(small / "query").cam_from_rig
    for cam in CAMERA_NAMES:
        tr = scene["rig"]["true_cam_from_rig"][cam]
        true = Pose(np.array(tr["qw_qx_qy_qz"]), np.array(tr["t"]))
        te, re = pose_errors(rig[cam].qvec, rig[cam].tvec, true.qvec, true.tvec)
        assert 0.0 < re[0] < 0.8 and 0.0 < te[0] < 0.06, cam


def test_logs_csv_spans_the_training_trajectory(small):
    from placecam.data.kapture_io import read_traverse

    logs = pd.read_csv(small / "logs.csv")
    assert list(logs.columns) == ["log", "env", "s_start_m", "s_end_m"]
    p = read_traverse(small / "training").frame_positions()
    total = np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))
    assert logs.s_start_m.iloc[0] == 0.0
    assert abs(logs.s_end_m.iloc[-1] - total) < 1e-3
    assert np.allclose(logs.s_end_m.iloc[:-1].values, logs.s_start_m.iloc[1:].values)


def test_same_arguments_give_identical_bytes_and_a_rerun_renders_nothing(tmp_path, monkeypatch):
    import placecam.synth.render_frames as render_frames

    a, b = tmp_path / "a", tmp_path / "b"
    # one renderer in this process, or two renderer processes sharing the frames one by one:
    # the same bytes
    monkeypatch.setattr(render_frames, "FRAMES_PER_TASK", 1)
    for out, workers in ((a, 1), (b, 2)):
        generate(
            out,
            "tiny",
            seed=5,
            length_m=10,
            size=(128, 96),
            traverses=["query"],
            progress=False,
            workers=workers,
        )
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) > 30
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    img = a / "query" / "sensors" / "records_data" / "SR" / "000003.jpg"
    before = img.stat().st_mtime_ns
    generate(a, "tiny", seed=5, length_m=10, size=(128, 96), traverses=["query"], progress=False)
    assert img.stat().st_mtime_ns == before
    # a folder made with other arguments, or by another version of the world, is refused
    from placecam.errors import InputError

    with pytest.raises(InputError, match=r"image_size: \[128, 96\] there, \[160, 120\] now"):
        generate(a, "tiny", seed=5, length_m=10, size=(160, 120), progress=False)
    scene = json.loads((a / "scene.json").read_text())
    (a / "scene.json").write_text(json.dumps({**scene, "world_version": 1}))
    with pytest.raises(InputError, match=f"world_version: 1 there, {WORLD_VERSION} now"):
        generate(a, "tiny", seed=5, length_m=10, size=(128, 96), progress=False)
    assert img.stat().st_mtime_ns == before
    # frames=: a calibration run renders a few frames; a later full call renders the rest,
    # the same bytes as a full run
    c = tmp_path / "c"
    kw = dict(length_m=10, size=(128, 96), traverses=["query"], progress=False)
    generate(c, "tiny", seed=5, frames={"query": [0, 2]}, **kw)
    rendered = sorted(p.name for p in (c / "query/sensors/records_data/SR").iterdir())
    assert rendered == ["000000.jpg", "000002.jpg"]
    assert (c / "query/sensors/records_camera.txt").read_bytes() == (
        b / "query/sensors/records_camera.txt"
    ).read_bytes()
    generate(c, "tiny", seed=5, **kw)
    for f in files:
        assert (c / f).read_bytes() == (b / f).read_bytes(), f


def test_a_renderer_process_that_dies_is_replaced_and_its_frames_rendered_again(
    tmp_path, monkeypatch
):
    import os
    import signal

    import placecam.synth.render_frames as render_frames
    from placecam.synth.render_frames import FramePool, RenderSetup
    from placecam.synth.rig import make_rig
    from placecam.synth.writer import EPOCH

    monkeypatch.setattr(render_frames, "FRAMES_PER_TASK", 1)
    _, world, plans = build("tiny", seed=5, length_m=10)
    setup = RenderSetup(world, make_rig(5, 128, 96), plans, EPOCH, 5, 128, 96)
    todo = list(range(len(plans["query"].s)))
    pool = FramePool(setup, 2)
    killed = []

    def kill_one_worker(n):
        if not killed:  # after the first frame: SIGKILL one renderer process
            pid = next(iter(pool.pool._processes))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    try:
        pool.render("query", todo, tmp_path / "a", on_done=kill_one_worker)
    finally:
        pool.close()
    assert len(killed) == 1
    local = FramePool(setup, 1)
    try:
        local.render("query", todo, tmp_path / "b")
    finally:
        local.close()
    files = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*.jpg"))
    assert len(files) == 4 * len(todo)
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


def test_a_failed_image_write_is_raised_by_the_block_that_wrote_it(tmp_path):
    """JPEG writes run on a thread of their own; an error there is not lost."""
    from placecam.synth.render_frames import FrameRenderer, RenderSetup
    from placecam.synth.rig import make_rig
    from placecam.synth.writer import EPOCH

    _, world, plans = build("tiny", seed=5, length_m=10)
    fr = FrameRenderer(RenderSetup(world, make_rig(5, 64, 48), plans, EPOCH, 5, 64, 48))
    root = tmp_path / "records_data"
    for c in CAMERA_NAMES[:-1]:
        (root / c).mkdir(parents=True)
    (root / CAMERA_NAMES[-1]).write_text("a file where a folder should be")
    try:
        with pytest.raises(InputError, match="a file stands where its folder should be"):
            fr.render_frames("query", [0, 1], root)
        good = tmp_path / "good"
        for c in CAMERA_NAMES:
            (good / c).mkdir(parents=True)
        assert fr.render_frames("query", [2], good) == 1  # the renderer is still usable
    finally:
        fr.release()
    assert (root / CAMERA_NAMES[0] / "000001.jpg").exists()  # the other cameras' images are
    assert len(list(good.rglob("*.jpg"))) == 4


def test_cli_synth_writes_a_dataset(tmp_path):
    from typer.testing import CliRunner

    from placecam.cli import app

    res = CliRunner().invoke(
        app,
        [
            "synth",
            "--out",
            str(tmp_path),
            "--scenario",
            "tiny",
            "--length-m",
            "10",
            "--size",
            "160x120",
            "--traverses",
            "query",
            "--no-progress",
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "query" / "sensors" / "trajectories.txt").is_file()
    assert (tmp_path / "scene.json").is_file() and (tmp_path / "logs.csv").is_file()


# ---------------------------------------------------------------- localizability
# Through the project's own stages (features -> per-camera maps -> localization), as the
# experiment and the calibration run them.
@pytest.fixture(scope="module")
def urban_results(tiny):
    from placecam.calibration import evaluate_stretch

    rows = evaluate_stretch(
        tiny,
        cameras=("FL", "SL", "SR"),
        s_range=(4.0, 24.0),
        query_step=3,
        margin_m=8.0,
        workers=1,
    )
    return pd.DataFrame(rows)


def test_stretch_is_localized_by_the_pipeline_stages(urban_results):
    assert sorted(urban_results.camera.unique()) == ["FL", "SL", "SR"]
    assert urban_results.groupby("camera").size().to_dict() == {"FL": 7, "SL": 7, "SR": 7}
    assert urban_results.s.between(4.0, 24.0).all()
    per_cam = urban_results.groupby("camera").num_map_points.first()
    assert per_cam["SL"] > 500 and per_cam["FL"] > 500  # maps built by placecam.mapping


def test_sift_localizes_urban_query_images_with_median_error_below_25cm(urban_results):
    for cam in ("FL", "SL"):  # the forward view and the camera facing the facades
        r = urban_results[urban_results.camera == cam]
        assert r.success.mean() >= 0.75, cam
        med = r.t_err_m.median()
        assert med < 0.25, (cam, med)


def test_camera_facing_open_field_or_blank_wall_gets_far_fewer_inliers(urban_results):
    # tiny: facades on the left (SL) all along, an open field then a blank wall on the right (SR)
    sl = urban_results[urban_results.camera == "SL"].set_index("frame").num_inliers
    sr = urban_results[urban_results.camera == "SR"].set_index("frame").num_inliers
    assert sl.median() >= 30
    assert sr.median() <= 0.25 * sl.median()
    assert (sr < sl).mean() >= 0.9


def test_calibrate_tabulates_single_camera_recall_per_environment(tiny):
    from placecam.calibration import calibrate, figures

    df, summary = calibrate(tiny, query_step=10, workers=1, cameras=("FL",))
    assert list(summary.index) == ["suburban", "urban"] and list(summary.columns) == ["FL"]
    assert df.groupby("env").size().to_dict() == {"suburban": 1, "urban": 3}
    assert summary.loc["urban", "FL"] >= 66.0
    fig = figures(df)
    assert fig.loc[("urban", "FL"), "frames"] == 3
    assert fig.loc[("urban", "FL"), "median_t_err_m"] < 0.25
    assert fig.loc[("urban", "FL"), "median_inliers"] >= 30


def test_generate_frames_names_a_wrong_traverse_or_frame(tmp_path):
    from placecam.errors import InputError

    kw = dict(length_m=10, size=(64, 48), traverses=["query"], progress=False)
    with pytest.raises(InputError, match="'mapping' is not a traverse being generated"):
        generate(tmp_path / "a", "tiny", frames={"mapping": [0]}, **kw)
    with pytest.raises(InputError, match="query has 10 frames; no frame 10"):
        generate(tmp_path / "a", "tiny", frames={"query": [0, 10]}, **kw)
