"""The world: logs of environment types along a route, and every object placed beside it.

``World.generate`` lays out the persistent scene (buildings, walls, fields, trees, parked
trucks, signs, ...) from a seeded generator; ``World.mesh(epoch)`` turns the world at a date
into triangles. The world changes through a dated sequence of persistent change events
(``World.events``, :mod:`placecam.synth.changes`): the world at a date applies every event up
to it. The paper's scenarios have the changes drawn with the layout (some facades re-clad,
some trees felled), all dated between the 2017 drives and the ``"2022"`` time-gap query; a
fleet world (``changes=(start, end)``) draws events of every kind on dates of their own.
The layout records where each effect is, for ``scene.json``; nothing that selects or
localizes reads it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .changes import (
    CONE_TINT,
    WorldState,
    as_date,
    events_json,
    fleet_events,
    state_at,
    timegap_events,
)
from .environments import ENVIRONMENTS, Environment
from .mesh import ALPHA, FOLIAGE, GROUND_CHUNK, UP, MeshBuilder
from .route import Route
from .textures import FACADE_LAYERS, LAYERS

CHUNK_M = 20.0
# texture v at the top of a sound wall: in its cap band (v 0.942-1), and far enough under the
# wrap at v = 1 that bilinear taps stay off the texture's bottom row through mip level 5
SOUND_WALL_TOP_V = 0.97
# kerbside furniture: length (along the kerb), width, height in metres; base colour
FURNITURE = ("bin", "hydrant", "newsbox", "bench", "signpost", "planter")
FURNITURE_SIZE_M = {
    "bin": (0.6, 0.6, 1.0),
    "hydrant": (0.35, 0.35, 0.8),
    "newsbox": (0.5, 0.45, 1.1),
    "bench": (1.8, 0.55, 0.9),
    "signpost": (0.08, 0.08, 2.7),
    "planter": (1.2, 1.2, 0.6),
}
FURNITURE_COLOUR = {
    "bin": np.array([0.3, 0.5, 0.35]),
    "hydrant": np.array([1.0, 0.3, 0.2]),
    "newsbox": np.array([0.3, 0.45, 1.0]),
    "bench": np.array([0.6, 0.42, 0.3]),
    "signpost": np.array([1.0, 1.0, 1.0]),
    "planter": np.array([0.7, 0.65, 0.6]),
}
MARGIN_BEFORE = 200.0  # world extends this far before s = 0 and ...
MARGIN_AFTER = 500.0  # ... this far beyond the end (front cameras look ahead)
# an overpass deck: its underside and top (m above the road), its length along the route
DECK_Z0, DECK_Z1, DECK_LENGTH_M = 5.8, 7.4, 12.0


@dataclass
class Log:
    name: str
    env: str
    s0: float
    s1: float


def find_log(logs: list[Log], s) -> Log:
    """The log at route position ``s``: the first that ends beyond it, else the last (the
    route's margins before the first log and after the last belong to those logs)."""
    for lg in logs:
        if s < lg.s1:
            return lg
    return logs[-1]


def _max_curvature(logs: list[Log], sv: np.ndarray) -> np.ndarray:
    """The largest curvature the route may have at each position of ``sv``."""
    out = np.empty_like(sv)
    for i, v in enumerate(sv):
        out[i] = ENVIRONMENTS[find_log(logs, v).env].max_curvature
    return out


@dataclass(frozen=True)
class _Segment:
    """One roadside segment being laid out, and the generator that lays it out."""

    rng: np.random.Generator
    env: Environment
    kind: str
    side: int  # +1 left of the route, -1 right
    s0: float
    s1: float

    @property
    def sd(self) -> str:
        """The side's name, as objects record it."""
        return "left" if self.side > 0 else "right"

    @property
    def edge(self) -> float:
        """Distance of the property line from the centre."""
        return self.env.half_road + self.env.sidewalk


# the method of ``World`` that fills each kind of segment; "field" has none (bare ground)
_FILL_METHODS = {
    "facade": "_fill_facade",
    "repetitive": "_fill_repetitive",
    "blank": "_fill_wall",
    "sound_wall": "_fill_wall",
    "lot": "_fill_lot",
    "parking": "_fill_lot",
    "trees": "_fill_trees",
    "lawn_trees": "_fill_trees",
    "dense_trees": "_fill_trees",
    "campus": "_fill_campus",
    "houses": "_fill_houses",
    "hedge": "_fill_hedge",
    "hangar": "_fill_hangar",
    "billboards": "_fill_billboards",
    "fence_field": "_fill_fence_field",
    "sign_field": "_fill_sign_field",
}
# open kinds that get, half the time, a sparse row of trees 30-60 m beyond the property line
_FAR_TREE_KINDS = ("field", "fence_field", "sign_field", "billboards")


@dataclass
class World:
    seed: int
    logs: list[Log]
    route: Route
    objects: list[dict] = field(default_factory=list)
    segments: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)  # dated changes (synth/changes.py)
    fleet: bool = False  # events of every kind (a fleet world), not the time-gap's only

    @property
    def length(self) -> float:
        return self.logs[-1].s1

    def env_at(self, s) -> list[Environment]:
        """The environment at each route position of ``s`` (a number or an array)."""
        return [ENVIRONMENTS[find_log(self.logs, v).env] for v in np.atleast_1d(s)]

    def log_at(self, s: float) -> Log:
        """The log at route position ``s``."""
        return find_log(self.logs, s)

    # ------------------------------------------------------------------ layout
    @classmethod
    def generate(cls, seed: int, logs: list[tuple[str, str, float]], layout_overrides=None,
                 changes: tuple[str, str] | None = None):
        """``logs``: (name, environment, length_m) in driving order. ``changes``: (first,
        last) date of a fleet's drives, between which change events of every kind are drawn
        (their own generator: the layout is the same); None: the time-gap world's changes."""
        rng = np.random.default_rng([seed, 1])
        lg, s = [], 0.0
        for name, env, length in logs:
            lg.append(Log(name, env, s, s + float(length)))
            s += float(length)
        total = s
        kappa_max = functools.partial(_max_curvature, lg)
        route = Route.generate(rng, -MARGIN_BEFORE, total + MARGIN_AFTER, kappa_max)
        world = cls(seed=seed, logs=lg, route=route)
        world._layout(np.random.default_rng([seed, 2]), layout_overrides or {})
        if changes is None:
            world.events = timegap_events(world.objects)
        else:
            world.fleet = True
            world.events = fleet_events(world, np.random.default_rng([seed, 7]), *changes)
        return world

    def _layout(self, rng: np.random.Generator, overrides: dict) -> None:
        s_lo, s_hi = -MARGIN_BEFORE + 10, self.length + MARGIN_AFTER - 10
        for side in (+1, -1):
            s = s_lo
            forced = list(overrides.get("left" if side > 0 else "right", []))
            while s < s_hi:
                env = self.env_at(s)[0]
                # a forced segment (a scenario's fixed layout) starts where its s says
                if forced and s >= forced[0][0] - 1e-9:
                    s_f, length, kind = forced.pop(0)
                    s = s_f
                else:
                    kinds = list(env.segments)
                    w = np.array([env.segments[k] for k in kinds])
                    kind = kinds[int(rng.choice(len(kinds), p=w / w.sum()))]
                    length = float(rng.uniform(*env.seg_len))
                    if forced:
                        length = min(length, forced[0][0] - s)
                    # segments end at a log boundary, so a log keeps its own character
                    for lgb in self.logs:
                        if s < lgb.s1 < s + length:
                            length = lgb.s1 - s
                    length = max(length, 4.0)
                seg = {
                    "kind": kind,
                    "side": "left" if side > 0 else "right",
                    "s_start_m": round(s, 2),
                    "s_end_m": round(s + length, 2),
                    "env": env.name,
                }
                self.segments.append(seg)
                self._fill(rng, env, kind, side, s, s + length)
                s += length
            self._street_furniture(rng, side, s_lo, s_hi)
        self._distant(rng, s_lo, s_hi)
        self._overpasses(rng, s_lo, s_hi)
        self._clear_under_decks()
        self._patches(np.random.default_rng([self.seed, 4]), s_lo, s_hi)

    def _add(self, **obj) -> None:
        self.objects.append(obj)

    def _stations(self, rng, s, s_hi, every, jitter, skip=20.0):
        """Route positions from ``s`` to ``s_hi`` spaced ``every(env)`` x U(``jitter``) apart,
        with the environment there; where ``every(env)`` is 0 the walk skips ``skip`` metres.
        The caller places its object at each (s, env) before the next step is drawn."""
        while s < s_hi:
            env = self.env_at(s)[0]
            spacing = every(env)
            if spacing <= 0:
                s += skip
                continue
            yield s, env
            s += spacing * rng.uniform(*jitter)

    def _fill(self, rng, env: Environment, kind: str, side: int, s0: float, s1: float) -> None:
        """Place the objects of one roadside segment of ``kind`` on ``side`` (+1 left, -1
        right) between ``s0`` and ``s1``, then its far trees and parked trucks."""
        seg = _Segment(rng, env, kind, side, s0, s1)
        method = _FILL_METHODS.get(kind)  # "field": nothing but ground (and distant scenery)
        if method is not None:
            getattr(self, method)(seg)
        if kind in _FAR_TREE_KINDS and rng.random() < 0.5:
            self._trees(seg, s0, s1, seg.edge + 30, seg.edge + 60, 25.0)
        self._parked_trucks(seg)

    # the pieces the segments are built from
    def _building(
        self,
        seg: _Segment,
        layer: str,
        a: float,
        b: float,
        dnear: float,
        depth: float,
        h: float,
        shop: bool = False,
        tint: tuple | None = None,
        alt: bool = True,
        shop_layer: str = "shopfront",
    ) -> None:
        """A box building from ``a`` to ``b`` along the route, ``dnear`` to ``dnear + depth``
        from the centre; with ``alt``, re-clad in the time-gap epoch with probability 0.3."""
        rng = seg.rng
        changed = alt and rng.random() < 0.3
        self._add(
            kind="building",
            side=seg.sd,
            s0=a,
            s1=b,
            dnear=dnear,
            depth=depth,
            h=h,
            layer=layer,
            u=float(rng.uniform(0, 1)),
            v=float(rng.uniform(0, 1)),
            tint=tint or tuple(rng.uniform(0.85, 1.15, 3)),
            shop=shop,
            shop_layer=shop_layer,
            shop_u=float(rng.uniform(0, 1)),
            changed=bool(changed),
            alt_layer=FACADE_LAYERS[int(rng.integers(len(FACADE_LAYERS)))],
            alt_u=float(rng.uniform(0, 1)),
        )

    def _tree(self, seg: _Segment, s, d, trunk: float, crown: float) -> None:
        """A tree at (``s``, ``d``); its tint, rotation, felling and autumn colour drawn here
        (after the position and size, which the caller draws)."""
        rng = seg.rng
        self._add(
            kind="tree",
            side=seg.sd,
            s=s,
            d=d,
            trunk=trunk,
            crown=crown,
            tint=tuple(rng.uniform(0.8, 1.2, 3)),
            rot=float(rng.uniform(0, np.pi)),
            gone=bool(rng.random() < 0.1),
            autumn=float(rng.uniform(0.5, 1.0)),
        )

    def _trees(self, seg: _Segment, a, b, d0, d1, spacing: float, rows: int = 1) -> None:
        """``rows`` rows of trees from ``a`` to ``b``, about ``spacing`` apart; the first row
        ``d0`` to ``d1`` from the centre, each further row as deep again beyond it."""
        rng = seg.rng
        for _row in range(rows):
            s = a + rng.uniform(0, spacing)
            while s < b:
                d = seg.side * rng.uniform(d0, d1)
                self._tree(seg, s, d, float(rng.uniform(1.8, 3.5)), float(rng.uniform(2.0, 3.5)))
                s += spacing * rng.uniform(0.6, 1.4)
            d0, d1 = d1, d1 + (d1 - d0)

    def _row_of_buildings(
        self, seg: _Segment, layers, dnear_rng, depth_rng, h_rng, w_rng, gap_rng, shop_p=0.0
    ) -> None:
        """Buildings along the segment, each with its layer, setback (``dnear_rng`` beyond the
        property line), depth, height and width drawn from the ranges, ``gap_rng`` apart."""
        rng, s1 = seg.rng, seg.s1
        s = seg.s0 + rng.uniform(0, 2)
        while s < s1 - 4:
            w = min(float(rng.uniform(*w_rng)), s1 - s)
            self._building(
                seg,
                layers[int(rng.integers(len(layers)))],
                s,
                s + w,
                seg.edge + rng.uniform(*dnear_rng),
                rng.uniform(*depth_rng),
                rng.uniform(*h_rng),
                shop=rng.random() < shop_p,
            )
            s += w + rng.uniform(*gap_rng)

    # one method per kind of segment (``_FILL_METHODS``)
    def _fill_facade(self, seg: _Segment) -> None:
        """A street of facades: shops at the foot of tall urban blocks, else set back."""
        if seg.env.name == "urban":
            self._row_of_buildings(
                seg,
                FACADE_LAYERS + ["brick"],
                (0, 0.5),
                (10, 20),
                (9, 24),
                (8, 22),
                (0, 1.5),
                shop_p=0.7,
            )
        else:
            self._row_of_buildings(seg, FACADE_LAYERS, (3, 8), (10, 16), (8, 14), (12, 24), (2, 6))

    def _fill_repetitive(self, seg: _Segment) -> None:
        """One long block of identical windows, in 20 m boxes of the same height."""
        s, s1 = seg.s0, seg.s1
        h = seg.rng.uniform(15, 24)
        while s < s1 - 2:
            b = min(s + 20, s1)
            self._building(
                seg, "facade_repetitive", s, b, seg.edge + 0.3, 15, h, alt=False, tint=(1, 1, 1)
            )
            s = b

    def _fill_wall(self, seg: _Segment) -> None:
        """A blank concrete wall ("blank") or a thin sound wall ("sound_wall"), in 20 m boxes."""
        blank = seg.kind == "blank"
        s, s1 = seg.s0, seg.s1
        h = seg.rng.uniform(7, 12) if blank else seg.rng.uniform(4, 5.5)
        dn = seg.edge + (0.3 if blank else 1.5)
        layer = "concrete" if blank else "sound_wall"
        while s < s1 - 2:
            b = min(s + 20, s1)
            self._building(seg, layer, s, b, dn, 12 if blank else 0.4, h, alt=False, tint=(1, 1, 1))
            s = b

    def _fill_lot(self, seg: _Segment) -> None:
        """Paved ground with persistent parked cars: a vacant lot (urban) has a few, an
        airport car park ("parking") is fuller."""
        rng, side, edge, s0, s1 = seg.rng, seg.side, seg.edge, seg.s0, seg.s1
        self._add(kind="lot", side=seg.sd, s0=s0, s1=s1, d0=edge, d1=edge + 30)
        # bays 2.6 m wide in four rows 6 m apart, each taken with probability ``fill``
        # (a car per 12 m of lot, per 5 m of car park); cars stand nose-in, across the
        # route, so no two overlap
        fill = 0.054 if seg.kind == "lot" else 0.13
        for row in (5.0, 11.0, 17.0, 23.0):
            for s in np.arange(s0 + 2.0, s1 - 2.0, 2.6):
                if rng.random() < fill:
                    self._add(
                        kind="car",
                        side=seg.sd,
                        s=float(s),
                        d=side * (edge + row),
                        heading=float(np.pi / 2 + rng.normal(0, 0.04)),
                        tint=tuple(rng.uniform(0.2, 1.0, 3)),
                    )

    def _fill_trees(self, seg: _Segment) -> None:
        """Trees beside the road: "trees" (on the highway a two-row belt beyond the
        shoulder), "lawn_trees" (sparse, two rows) or "dense_trees" (three close rows)."""
        s0, s1, edge = seg.s0, seg.s1, seg.edge
        if seg.kind == "trees":
            if seg.env.name == "highway":  # a belt of trees and bushes beyond the shoulder
                self._trees(seg, s0, s1, edge + 3, edge + 9, 6.0, rows=2)
            else:
                self._trees(seg, s0, s1, edge + 1, edge + 4, 9.0)
        elif seg.kind == "lawn_trees":
            self._trees(seg, s0, s1, edge + 3, edge + 12, 12.0, rows=2)
        elif seg.kind == "dense_trees":
            self._trees(seg, s0, s1, edge + 0.5, edge + 4, 4.5, rows=3)

    def _fill_campus(self, seg: _Segment) -> None:
        """Large set-back campus buildings, with trees in front."""
        self._row_of_buildings(
            seg, ["campus", "brick", "facade_b"], (8, 22), (15, 30), (10, 16), (18, 25), (6, 15)
        )
        self._trees(seg, seg.s0, seg.s1, seg.edge + 1, seg.edge + 5, 14.0)

    def _fill_houses(self, seg: _Segment) -> None:
        """Detached houses with pitched roofs, most with a tree in the front garden."""
        rng, side, edge, s1 = seg.rng, seg.side, seg.edge, seg.s1
        s = seg.s0 + rng.uniform(0, 4)
        while s < s1 - 8:
            w = float(rng.uniform(9, 14))
            self._add(
                kind="house",
                side=seg.sd,
                s0=s,
                s1=min(s + w, s1),
                dnear=edge + rng.uniform(6, 12),
                depth=float(rng.uniform(8, 11)),
                h=float(rng.uniform(3.0, 5.8)),
                u=float(rng.uniform(0, 1)),
                tint=tuple(rng.uniform(0.7, 1.2, 3)),
                changed=bool(rng.random() < 0.2),
            )
            if rng.random() < 0.6:
                ts = s + rng.uniform(0, w)
                d = side * (edge + rng.uniform(1, 5))
                self._tree(seg, ts, d, float(rng.uniform(2, 3.5)), float(rng.uniform(2.5, 4)))
            s += w + rng.uniform(4, 10)

    def _fill_hedge(self, seg: _Segment) -> None:
        """A hedge along the property line, trees behind it."""
        self._add(
            kind="hedge",
            side=seg.sd,
            s0=seg.s0,
            s1=seg.s1,
            d=seg.side * (seg.edge + 0.8),
            h=float(seg.rng.uniform(1.5, 2.6)),
        )
        self._trees(seg, seg.s0, seg.s1, seg.edge + 6, seg.edge + 12, 10.0)

    def _fill_hangar(self, seg: _Segment) -> None:
        """Corrugated sheds with offices, doors and signs along the front."""
        rng, s1 = seg.rng, seg.s1
        s = seg.s0 + rng.uniform(0, 10)
        while s < s1 - 15:
            w = min(float(rng.uniform(25, 25)), s1 - s)
            self._building(
                seg,
                "corrugated",
                s,
                s + w,
                seg.edge + rng.uniform(8, 30),
                rng.uniform(25, 50),
                rng.uniform(8, 14),
                alt=False,
                tint=tuple(rng.uniform(0.8, 1.1, 3)),
                shop=True,
                shop_layer="hangar_front",
            )
            s += w + rng.uniform(0, 20)

    def _fill_billboards(self, seg: _Segment) -> None:
        """Advertising boards on posts, angled to the traffic."""
        rng, s1 = seg.rng, seg.s1
        s = seg.s0 + rng.uniform(0, 20)
        while s < s1 - 5:
            self._add(
                kind="billboard",
                side=seg.sd,
                s=float(s),
                d=seg.side * (seg.edge + rng.uniform(3, 12)),
                u=float(rng.integers(4)) / 4,  # one of the layer's four boards
                turn=float(rng.uniform(0.2, 0.8)),
            )
            s += rng.uniform(35, 70)

    def _fill_fence_field(self, seg: _Segment) -> None:
        """A field behind a fence 3 m beyond the property line."""
        self._add(kind="fence", side=seg.sd, s0=seg.s0, s1=seg.s1, d=seg.side * (seg.edge + 3.0))

    def _fill_sign_field(self, seg: _Segment) -> None:
        """A field with a roadside sign per 25 m (at least one)."""
        rng, s0, s1 = seg.rng, seg.s0, seg.s1
        for _ in range(max(1, int((s1 - s0) / 25))):
            self._add(
                kind="sign",
                side=seg.sd,
                s=float(rng.uniform(s0, s1)),
                d=seg.side * (seg.edge + 2.0),
                u=float(rng.uniform(0, 1)),
            )

    def _parked_trucks(self, seg: _Segment) -> None:
        """Parked trucks: persistent, at the kerb, the same in every traverse."""
        env, rng = seg.env, seg.rng
        if not env.trucks_per_km > 0:
            return
        n = rng.poisson(env.trucks_per_km * (seg.s1 - seg.s0) / 1000.0)
        for _ in range(n):
            s = float(rng.uniform(seg.s0, seg.s1))
            # just outside the outer lane: in the parking lane, or over the verge
            self._add(
                kind="truck",
                side=seg.sd,
                s=s,
                d=seg.side * (env.half_lanes + 1.35),
                length=float(rng.uniform(7, 10)),
                tint=tuple(rng.uniform(0.9, 1.0, 3)),
            )

    def _street_furniture(self, rng, side, s_lo, s_hi):
        # guardrail posts along the highway shoulders (a repetitive, low structure)
        s = s_lo
        while s < s_hi:
            env = self.env_at(s)[0]
            if env.name == "highway":
                self._add(kind="post", s=s, d=side * (env.half_road + 0.6))
            s += 4.0
        poles = []
        for s, env in self._stations(rng, s_lo, s_hi, lambda e: e.poles_every_m, (0.9, 1.1)):
            poles.append(s)
            self._add(
                kind="pole",
                side="left" if side > 0 else "right",
                s=s,
                d=side * (env.half_road + 0.4),
            )

        # kerbside furniture on sidewalks: persistent, low, textured clutter near the cameras
        # (its own generator, so that it leaves the rest of the layout as it was)
        frng = np.random.default_rng([self.seed, 3, side + 1])
        kerb = lambda e: e.furniture_every_m if e.sidewalk > 0 else 0.0  # noqa: E731
        poles_s = np.asarray(poles)
        for s, env in self._stations(frng, s_lo, s_hi, kerb, (0.4, 1.6)):
            item = FURNITURE[int(frng.integers(len(FURNITURE)))]
            length, width, _ = FURNITURE_SIZE_M[item]
            if item == "signpost":  # its board, when it faces the traffic, spans 0.7 m
                width = 0.75
            # wholly on the sidewalk: 0.3 m back from the kerb, 0.3 m clear of the property line
            room = max(0.0, env.sidewalk - width - 0.6)
            d = env.half_road + 0.3 + width / 2 + frng.uniform(0, 1) * room
            obj = dict(
                kind="furniture",
                side="left" if side > 0 else "right",
                item=item,
                s=float(s),
                d=side * d,
                tint=tuple(frng.uniform(0.6, 1.0, 3) * FURNITURE_COLOUR[item]),
                facing_road=bool(frng.random() < 0.5),
                u=float(frng.uniform(0, 1)),
            )
            # never inside a street-light pole (0.22 m, at half_road + 0.4)
            if len(poles_s) and np.min(np.abs(poles_s - s)) < max(length, width) / 2 + 0.4:
                continue
            self._add(**obj)

    def _distant(self, rng, s_lo, s_hi):
        s = s_lo
        while s < s_hi:
            env = self.env_at(s)[0]
            if env.distant:
                side = rng.choice([-1, 1])
                self._add(
                    kind="distant",
                    s=s,
                    d=float(side * rng.uniform(60, 220)),
                    w=float(rng.uniform(30, 90)),
                    depth=float(rng.uniform(20, 60)),
                    h=float(rng.uniform(15, 60)),
                    u=float(rng.uniform(0, 1)),
                )
            s += rng.uniform(40, 90)

    def _patches(self, rng, s_lo, s_hi):
        """Repaired patches in the asphalt: darker or lighter rectangles across the lanes."""
        for s, env in self._stations(rng, s_lo, s_hi, lambda e: e.patches_every_m, (0.3, 1.7)):
            half = env.half_lanes
            side = 1 if rng.random() < 0.5 else -1
            self._add(
                kind="patch",
                s=float(s),
                d=float(side * rng.uniform(env.median / 2 + 0.3, half - 0.3)),
                length=float(rng.uniform(0.6, 3.5)),
                width=float(rng.uniform(0.4, 2.5)),
                turn=float(rng.normal(0, 0.15)),
                tint=float(rng.choice([0.72, 0.8, 1.18])),
            )

    def _overpasses(self, rng, s_lo, s_hi):
        start = s_lo + rng.uniform(0, 300)
        every = lambda e: e.overpass_every_m  # noqa: E731
        for s, env in self._stations(rng, start, s_hi, every, (0.6, 1.4), skip=50.0):
            self._add(
                kind="overpass",
                s=float(s),
                half=env.half_road + 12.0,
                piers=[0.0, env.half_road + 2.0, -(env.half_road + 2.0)],
                sign=bool(rng.random() < 0.6),
                u=float(rng.uniform(0, 1)),
            )

    def _clear_under_decks(self) -> None:
        """Remove what would stand through an overpass deck (``DECK_Z0`` up, ``DECK_LENGTH_M``
        along the route, ``half`` m either side): poles, trees, billboards, signs, buildings."""
        decks = [(o["s"], o["half"]) for o in self.objects if o["kind"] == "overpass"]
        if not decks:
            return
        reach = {"pole": 1.5, "tree": 4.0, "billboard": 5.0, "sign": 1.0}  # half size, m

        def under(o) -> bool:
            for s_o, half in decks:
                if o["kind"] in reach:
                    r = reach[o["kind"]]
                    if abs(o["s"] - s_o) < DECK_LENGTH_M / 2 + r and abs(o["d"]) < half + r:
                        return True
                elif o["kind"] in ("building", "house"):
                    reach_s = DECK_LENGTH_M / 2 + 1.0
                    if o["s0"] < s_o + reach_s and o["s1"] > s_o - reach_s and o["dnear"] < half:
                        return True
            return False

        self.objects = [o for o in self.objects if not under(o)]

    def effects(self) -> dict:
        """Where each persistent effect is, for scene.json."""
        trucks = [
            {"s_m": round(o["s"], 2), "side": o["side"], "length_m": round(o["length"], 2)}
            for o in self.objects
            if o["kind"] == "truck"
        ]
        changed = [
            {"s_start_m": round(o["s0"], 2), "s_end_m": round(o["s1"], 2), "side": o["side"]}
            for o in self.objects
            if o["kind"] in ("building", "house") and o.get("changed")
        ]
        felled = [
            {"s_m": round(o["s"], 2), "side": o["side"]}
            for o in self.objects
            if o["kind"] == "tree" and o["gone"]
        ]
        out = {
            "roadside_segments": self.segments,
            "parked_trucks": trucks,
            "timegap_changed_facades": changed,
            "timegap_felled_trees": felled,
        }
        if self.fleet:  # the fleet's dated changes (the time-gap keys then say what may change)
            out["change_events"] = events_json(self.events)
        return out

    # ------------------------------------------------------------------ geometry
    def state(self, epoch: str = "2017") -> WorldState:
        """The world at ``epoch`` (a year, its 1 January, or an ISO date): every change event
        up to it applied (:mod:`placecam.synth.changes`)."""
        return state_at(self.events, self.objects, as_date(epoch))

    def mesh(self, epoch: str = "2017", chunks: frozenset[int] | None = None):
        """(opaque, alpha-tested) triangles of the world at ``epoch`` (see :meth:`state`);
        only those of the route chunks ``chunks`` (and the ground plane) when given, each
        kept chunk the same as in the whole world's mesh."""
        st = self.state(epoch)
        mb = MeshBuilder(CHUNK_M, -MARGIN_BEFORE, chunks)
        self._road(mb, st)
        for i, o in enumerate(self.objects):
            o = st.object(i, o)
            if o is not None:
                getattr(self, "_mesh_" + o["kind"])(mb, o)
        for o in st.extra:
            getattr(self, "_mesh_" + o["kind"])(mb, o)
        return mb.build(), mb.build(alpha=True)

    def _road(self, mb: MeshBuilder, st: WorldState | None = None):
        r = self.route
        step = 2.0
        s_vals = np.arange(r.s[0], r.s[-1] - step, step)
        for s in s_vals:
            if not mb.keeps(s):
                continue
            env = self.env_at(s + step / 2)[0]
            hr = env.half_road
            edge = hr + env.sidewalk
            c0, _, n0, _ = r.frame(s)
            c1, _, n1, _ = r.frame(s + step)

            def strip(
                d0, d1, layer, z=0.0, tint=(1, 1, 1), grime=0.0, c0=c0, c1=c1, n0=n0, n1=n1, s=s
            ):
                pts = [c0 + d0 * n0, c1 + d0 * n1, c1 + d1 * n1, c0 + d1 * n0]
                if d0 > d1:
                    pts = pts[::-1]
                mb.ground(s, pts, layer, z=z, tint=tint, grime=grime)

            strip(-hr, hr, "asphalt", grime=0.4)
            if env.sidewalk > 0:
                strip(hr, edge, "paving", z=0.12)
                strip(-edge, -hr, "paving", z=0.12)
                # kerb faces
                mb.wall(s, c1 + hr * n1, c0 + hr * n0, 0, 0.12, "concrete")
                mb.wall(s, c0 - hr * n0, c1 - hr * n1, 0, 0.12, "concrete")
            strip(edge, 60.0, env.ground, z=verge_z(env), grime=0.3)
            strip(-60.0, -edge, env.ground, z=verge_z(env), grime=0.3)
            # markings: dashed lane separators, edge lines, centre line or median barrier
            # (worn or repainted where a change event says so)
            bright, phase = (1.0, 0.0) if st is None else st.marking(s)
            white = (1, 1, 1) if bright == 1.0 else (bright,) * 3
            dash = ((s + phase) % 12.0) < 3.0
            for side in (1, -1):
                for k in range(1, env.lanes):
                    if dash:
                        d = side * (env.median / 2 + k * env.lane_w)
                        strip(d - 0.07, d + 0.07, "marking", z=0.01, tint=white)
                d = side * (env.half_lanes + 0.1)
                strip(d - 0.08, d + 0.08, "marking", z=0.01, tint=white)
            if env.median > 0:
                strip(-env.median / 2 + 0.2, env.median / 2 - 0.2, "grass", z=0.02)
                mb.wall(s, c0 - 0.3 * n0, c1 - 0.3 * n1, 0, 0.9, "barrier", grime=0.3)
                mb.wall(s, c1 + 0.3 * n1, c0 + 0.3 * n0, 0, 0.9, "barrier", grime=0.3)
            else:
                yellow = (1.0, 0.8, 0.2) if bright == 1.0 else (bright, 0.8 * bright, 0.2 * bright)
                for off in (-0.12, 0.12):
                    strip(off - 0.05, off + 0.05, "marking", z=0.01, tint=yellow)
        # one large ground plane under everything, for the far field and the horizon
        lo = r.xy.min(0) - 800
        hi = r.xy.max(0) + 800
        mb.parts.setdefault(GROUND_CHUNK, []).append(
            _plane(lo, hi, z=-0.05, layer="grass")
        )  # last chunk: drawn after the near ones

    def _frame_box(self, s0, s1, dnear, depth, side):
        """Centre, heading, length, width of a box beside the road between s0 and s1."""
        sm = 0.5 * (s0 + s1)
        c, _, n, h = self.route.frame(sm)
        dc = side * (dnear + depth / 2)
        return sm, c + dc * n, float(h), s1 - s0, depth

    def _mesh_building(self, mb, o, later: bool = False):
        """A building as ``o`` has it (the object at the date, :meth:`mesh`); ``later`` is
        the one-epoch world's flag, no longer read (changes are events now)."""
        side = 1 if o["side"] == "left" else -1
        sm, c, h, length, depth = self._frame_box(o["s0"], o["s1"], o["dnear"], o["depth"], side)
        layer, u = o["layer"], o["u"]  # as the date has it (synth/changes.py)
        # blank walls stay blank; sound walls weather a little
        grime = {"concrete": 0.0, "facade_repetitive": 0.0, "sound_wall": 0.35}.get(layer, 0.5)
        mb.box(
            sm,
            c,
            h,
            length + 0.3,
            depth,
            0.0,
            o["h"],
            layer,
            tint=o["tint"],
            u_off=u,
            # a sound wall's cap band (the top of its texture) along the top of the wall
            v_off=SOUND_WALL_TOP_V - o["h"] / LAYERS[layer][1] if layer == "sound_wall" else o["v"],
            grime=grime,
            roof_layer="roof",
        )
        if o["shop"]:
            t = np.array([np.cos(h), np.sin(h)])
            n = np.array([-np.sin(h), np.cos(h)])
            front = c - side * (depth / 2) * n
            a, b = front - side * (length / 2) * t, front + side * (length / 2) * t
            lay = o.get("shop_layer", "shopfront")
            mb.wall(
                sm, a, b, 0.0, LAYERS[lay][1] * 0.9, lay, u_off=o["shop_u"], out=0.05, grime=0.3
            )

    def _mesh_house(self, mb, o):
        side = 1 if o["side"] == "left" else -1
        sm, c, h, length, depth = self._frame_box(o["s0"], o["s1"], o["dnear"], o["depth"], side)
        u = o["u"]
        tint = tuple(np.array(o["tint"]) * 1.0)
        mb.box(
            sm,
            c,
            h,
            length,
            depth,
            0.0,
            o["h"],
            "siding",
            tint=tint,
            u_off=u,
            grime=0.3,
            roof_layer="roof",
        )
        # pitched roof: two sloping quads and two gables
        t = np.array([np.cos(h), np.sin(h)])
        n = np.array([-np.sin(h), np.cos(h)])
        hl, hw, z0, z1 = length / 2, depth / 2, o["h"], o["h"] + 2.5

        def P(a, b, z):
            p = c + a * t + b * n
            return [p[0], p[1], z]

        mb.quad(
            sm,
            [P(-hl, -hw, z0), P(hl, -hw, z0), P(hl, 0, z1), P(-hl, 0, z1)],
            [[0, 0], [length / 8, 0], [length / 8, hw / 8], [0, hw / 8]],
            "roof",
        )
        mb.quad(
            sm,
            [P(hl, hw, z0), P(-hl, hw, z0), P(-hl, 0, z1), P(hl, 0, z1)],
            [[0, 0], [length / 8, 0], [length / 8, hw / 8], [0, hw / 8]],
            "roof",
        )
        for a in (-hl, hl):
            sgn = 1 if a > 0 else -1
            p0, p1, p2 = P(a, -sgn * hw, z0), P(a, sgn * hw, z0), P(a, 0, z1)
            mb.quad(
                sm,
                [p0, p1, p2, p2],
                [[0, 0.5], [1, 0.5], [0.5, 0.8], [0.5, 0.8]],
                "siding",
                tint=tint,
            )

    def _mesh_tree(self, mb, o):
        c = self.route.to_world(o["s"], o["d"])
        tr = 0.18
        mb.box(o["s"], c, 0.0, 2 * tr, 2 * tr, 0.0, o["trunk"] + 1.0, "bark")
        r, zc = o["crown"], o["trunk"] + o["crown"]
        for k in range(3):
            a = o["rot"] + k * np.pi / 3
            dv = np.array([np.cos(a), np.sin(a)]) * r
            p0, p1 = c - dv, c + dv
            mb.quad(
                o["s"],
                [[*p0, zc - r], [*p1, zc - r], [*p1, zc + r], [*p0, zc + r]],
                [[0, 0], [1, 0], [1, 1], [0, 1]],
                "foliage",
                tint=o["tint"],
                mat=FOLIAGE + ALPHA + o["autumn"] * 0.001,
            )

    def _mesh_hedge(self, mb, o):
        s = o["s0"]
        while s < o["s1"] - 0.5:
            b = min(s + 10, o["s1"])
            c, _, n, h = self.route.frame(0.5 * (s + b))
            mb.box(
                s,
                c + o["d"] * n,
                float(h),
                b - s + 0.2,
                1.0,
                0.0,
                o["h"],
                "hedge",
                u_off=s / 6.0,
                roof_layer="hedge",
                mat=FOLIAGE + 0.75 * 0.001,  # season's colour and wind, as tree crowns
            )
            s = b

    def _mesh_fence(self, mb, o):
        side = 1 if o["side"] == "left" else -1
        s = o["s0"]
        while s < o["s1"] - 0.5:
            b = min(s + 6, o["s1"])
            pa = self.route.to_world(s, o["d"])
            pb = self.route.to_world(b, o["d"])
            a_, b_ = (pb, pa) if side > 0 else (pa, pb)
            mb.wall(s, a_, b_, 0.0, 2.0, "fence", mat=ALPHA)
            mb.wall(s, b_, a_, 0.0, 2.0, "fence", mat=ALPHA)
            s = b

    def _mesh_truck(self, mb, o):
        c, _, n, h = self.route.frame(o["s"])
        vehicle(mb, o["s"], c + o["d"] * n, float(h), o["length"], 2.5, 3.6, "truck", o["tint"])

    def _mesh_car(self, mb, o):
        c, _, n, h = self.route.frame(o["s"])
        vehicle(
            mb, o["s"], c + o["d"] * n, float(h) + o["heading"], 4.5, 1.8, 1.5, "paint", o["tint"]
        )

    def _mesh_lot(self, mb, o):
        side = 1 if o["side"] == "left" else -1
        r = self.route
        s = o["s0"]
        # 1 cm above the roadside ground it is laid on (see _road)
        z = verge_z(self.env_at(s)[0]) + 0.01
        while s < o["s1"] - 0.5:
            b = min(s + 5, o["s1"])
            pts = [
                r.to_world(s, side * o["d0"]),
                r.to_world(b, side * o["d0"]),
                r.to_world(b, side * o["d1"]),
                r.to_world(s, side * o["d1"]),
            ]
            if side < 0:
                pts = pts[::-1]
            mb.ground(s, pts, "asphalt", z=z, grime=0.5)
            s = b

    def _mesh_pole(self, mb, o):
        c = self.route.to_world(o["s"], o["d"])
        _, _, n, h = self.route.frame(o["s"])
        mb.box(o["s"], c, float(h), 0.22, 0.22, 0.0, 7.5, "paint", tint=(0.45, 0.45, 0.48))
        side = 1 if o["d"] > 0 else -1
        mb.box(
            o["s"],
            c - side * 1.0 * n,
            float(h) + np.pi / 2,
            2.0,
            0.15,
            7.3,
            7.5,
            "paint",
            tint=(0.45, 0.45, 0.48),
        )

    def _mesh_post(self, mb, o):
        c, _, n, h = self.route.frame(o["s"])
        p = c + o["d"] * n
        mb.box(o["s"], p, float(h), 0.15, 0.15, 0.0, 0.8, "paint", tint=(0.55, 0.55, 0.5))
        mb.box(
            o["s"],
            p - np.sign(o["d"]) * 0.12 * n,
            float(h),
            4.0,
            0.06,
            0.45,
            0.75,
            "paint",
            tint=(0.75, 0.76, 0.78),
        )

    def _mesh_sign(self, mb, o):
        c, t, n, h = self.route.frame(o["s"])
        p = c + o["d"] * n
        for off in (-2.6, 2.6):
            q = p + off * n
            mb.box(o["s"], q, float(h), 0.25, 0.25, 0.0, 5.5, "paint", tint=(0.5, 0.5, 0.5))
        # the board faces the oncoming (ego) traffic: its normal is -t
        a, b = p + 3.0 * n, p - 3.0 * n  # viewer (looking along +t) sees left = +n
        mb.board(o["s"], a, b, 3.0, 5.5, "sign", 0.4, u_off=o["u"])

    def _mesh_patch(self, mb, o):
        c, _, _, h = self.route.frame(o["s"])
        p = self.route.to_world(o["s"], o["d"])
        a = float(h) + o["turn"]
        t = np.array([np.cos(a), np.sin(a)]) * o["length"] / 2
        n = np.array([-np.sin(a), np.cos(a)]) * o["width"] / 2
        pts = [p - t - n, p + t - n, p + t + n, p - t + n]
        mb.ground(
            o["s"], pts, "asphalt", z=0.006, tint=(o["tint"],) * 3, grime=0.4, uv_scale=(5.3, 5.3)
        )

    def _mesh_furniture(self, mb, o):
        c, t, n, h = self.route.frame(o["s"])
        p = c + o["d"] * n
        length, width, height = FURNITURE_SIZE_M[o["item"]]
        if o["item"] != "signpost":
            mb.box(
                o["s"],
                p,
                float(h),
                length,
                width,
                0.12,
                0.12 + height,
                "paint",
                tint=o["tint"],
                grime=0.6,
                u_off=o["u"],
            )
            return
        mb.box(o["s"], p, float(h), 0.08, 0.08, 0.12, 2.7, "paint", tint=(0.5, 0.5, 0.5))
        side = 1 if o["d"] > 0 else -1
        if o["facing_road"]:  # the board's face towards the road
            a, b = p - side * 0.35 * t, p + side * 0.35 * t
            a, b = a - side * 0.06 * n, b - side * 0.06 * n
        else:  # facing the oncoming (ego) traffic
            a, b = p + 0.35 * n, p - 0.35 * n
            a, b = a - 0.06 * t, b - 0.06 * t
        mb.board(o["s"], a, b, 1.9, 2.65, "sign", 0.03, u_off=o["u"], tint=o["tint"])

    def _mesh_billboard(self, mb, o):
        c, t, n, _ = self.route.frame(o["s"])
        side = 1 if o["d"] > 0 else -1
        p = c + o["d"] * n
        # the board's normal: towards the road, turned by ``turn`` towards the ego traffic
        nrm = -side * n * (1 - o["turn"]) - t * o["turn"]
        nrm = nrm / np.linalg.norm(nrm)
        r = np.array([-nrm[1], nrm[0]])  # along the board, a on the viewer's left
        a, b = p - 4.5 * r, p + 4.5 * r
        for q in (p - 3.0 * r, p + 3.0 * r):
            mb.box(o["s"], q, 0.0, 0.3, 0.3, 0.0, 3.2, "paint", tint=(0.4, 0.4, 0.42))
        mb.board(
            o["s"],
            a,
            b,
            3.0,
            6.0,
            "billboard",
            0.2,
            u_off=o["u"],
            grime=0.2,
            back_tint=(0.45, 0.45, 0.45),
        )

    def _mesh_overpass(self, mb, o):
        c, t, n, h = self.route.frame(o["s"])
        # the deck: a concrete box across the road, 12 m wide along the route
        mb.box(
            o["s"],
            c,
            float(h) + np.pi / 2,
            2 * o["half"],
            DECK_LENGTH_M,
            DECK_Z0,
            DECK_Z1,
            "concrete",
            grime=0.9,
            u_off=o["u"],
        )
        w = c + DECK_LENGTH_M / 2 * t
        e = c - DECK_LENGTH_M / 2 * t
        q = [w - o["half"] * n, w + o["half"] * n, e + o["half"] * n, e - o["half"] * n]
        mb.quad(  # the underside, seen when driving below
            o["s"],
            [[*p, DECK_Z0] for p in q],
            [[0, 0], [0, 2 * o["half"] / 16], [0.75, 2 * o["half"] / 16], [0.75, 0]],
            "concrete",
            grime=0.9,
            normal=-UP,
        )
        for d in o["piers"]:
            mb.box(
                o["s"],
                c + d * n,
                float(h),
                8.0,
                1.2,
                0.0,
                DECK_Z0 + 0.4,  # up into the deck: no face in the underside's plane
                "concrete",
                grime=0.9,
                u_off=o["u"] + d / 16.0,
            )
        if o["sign"]:  # a guide sign hung on the deck's face, seen from the ego lanes
            p = c - (DECK_LENGTH_M / 2 + 0.05) * t - 0.5 * o["piers"][1] * n
            mb.wall(o["s"], p + 3.0 * n, p - 3.0 * n, 5.0, 7.3, "sign", u_off=o["u"])

    def _mesh_cone(self, mb, o):
        c, _, _, h = self.route.frame(o["s"])
        p = self.route.to_world(o["s"], o["d"])
        mb.box(o["s"], p, float(h), 0.4, 0.4, 0.0, 0.04, "paint", tint=(0.1, 0.1, 0.1))
        mb.box(o["s"], p, float(h), 0.26, 0.26, 0.04, 0.72, "paint", tint=CONE_TINT, grime=0.2)
        mb.box(o["s"], p, float(h), 0.28, 0.28, 0.42, 0.54, "paint", tint=(0.95, 0.95, 0.95))

    def _mesh_works_barrier(self, mb, o):
        _, _, n, h = self.route.frame(o["s"])
        p = self.route.to_world(o["s"], o["d"])
        mb.box(o["s"], p, float(h), 2.0, 0.1, 0.3, 1.0, "paint", tint=o["tint"], grime=0.3)
        for k in (-0.8, 0.8):
            q = p + k * np.array([np.cos(h), np.sin(h)])
            mb.box(o["s"], q, float(h), 0.12, 0.6, 0.0, 0.3, "paint", tint=(0.2, 0.2, 0.2))

    def _mesh_works_sign(self, mb, o):
        _, _, n, h = self.route.frame(o["s"])
        p = self.route.to_world(o["s"], o["d"])
        mb.box(o["s"], p, float(h), 0.1, 0.1, 0.0, 1.3, "paint", tint=(0.5, 0.5, 0.5))
        a, b = p + 0.6 * n, p - 0.6 * n  # facing the ego traffic (looking along +t)
        mb.board(o["s"], a, b, 1.3, 2.5, "sign", 0.04, u_off=o["u"], tint=(1.0, 0.65, 0.15))

    def _mesh_distant(self, mb, o):
        c, _, n, h = self.route.frame(o["s"])
        mb.box(
            o["s"],
            c + o["d"] * n,
            float(h),
            o["w"],
            o["depth"],
            0.0,
            o["h"],
            "distant",
            u_off=o["u"],
        )


def verge_z(env: Environment) -> float:
    """Height of the roadside ground: at the sidewalk's kerb height where there is one."""
    return 0.02 if env.sidewalk == 0 else 0.1


def vehicle(mb: MeshBuilder, s, centre_xy, heading, length, width, height, layer, tint):
    """A box vehicle: body with wheels suggested by a dark skirt."""
    mb.box(s, centre_xy, heading, length, width, 0.5, height, layer, tint=tint, roof_layer="paint")
    mb.box(
        s, centre_xy, heading, length * 0.9, width * 0.9, 0.0, 0.5, "paint", tint=(0.1, 0.1, 0.1)
    )


def _plane(lo, hi, z, layer):
    mb = MeshBuilder(1e9, 0)
    pts = [[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]
    mb.ground(0.0, pts, layer, z=z)
    return mb.parts[0][0]
