"""Persistent changes of the world over time: a dated sequence of change events.

Every event has a date (ISO ``YYYY-MM-DD``); the world at a date applies every event up to
it, in date order, so a change persists in every later traverse. An event changes objects of
the layout (by index into ``World.objects``), adds objects of its own, or changes the road
markings of a stretch:

* ``facade_reclad`` (a building's facade re-clad: another layer), ``building_replaced`` (a
  new building on the plot: layer, height, tint, shop front), ``house_repainted``;
* ``tree_felled``, ``tree_planted`` (a row of young trees), ``vegetation_grown`` (the trees
  and hedges of a stretch grow: crowns x1.4, trunks +0.5 m, hedges +0.6 m);
* ``roadworks`` (cones along a lane, striped barriers, a works sign) from its date to its
  ``until`` date; from then on the closed strip is resurfaced (fresh, darker asphalt);
* ``markings_worn`` (the lines of a stretch faded) and ``markings_repainted`` (bright again,
  the lane dashes repainted at another phase).

The scenarios of the paper (tiny, demo, paper) have the time-gap world's changes only
(:func:`timegap_events`: the re-clad facades, repainted houses and felled trees drawn with
the layout, all at :data:`TIMEGAP_CHANGES_DATE`); a fleet scenario draws dated events of
every kind (:func:`fleet_events`) from a generator of its own, which leaves the layout as
it was.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .textures import FACADE_LAYERS

# the time-gap query's world (epoch "2022") has every change drawn with the layout; the
# 2017 drives none: the changes are dated between them
TIMEGAP_CHANGES_DATE = "2020-01-01"
# the building layers a replacement or a re-clad may take
REPLACEABLE_LAYERS = (*FACADE_LAYERS, "brick", "campus")
CONE_TINT = (1.0, 0.42, 0.08)
BARRIER_TINTS = ((0.95, 0.12, 0.1), (0.95, 0.95, 0.92))
FRESH_ASPHALT_TINT = 0.7
# mean metres of route per event of each kind drawn anew in a fleet world (at least one each)
FLEET_EVENT_EVERY_M = {"vegetation_grown": 150.0, "tree_planted": 250.0, "roadworks": 400.0,
                       "markings": 300.0}
BUILDING_REPLACED_P = 0.15  # of the buildings not re-clad


def as_date(epoch: str) -> str:
    """An epoch as an ISO date: a year ``"2017"`` is its 1 January; a date stays itself."""
    s = str(epoch)
    try:
        if len(s) == 4 and s.isdigit():
            return f"{s}-01-01"
        return str(np.datetime64(s, "D"))
    except ValueError:
        raise InputError(f"not a year or an ISO date (YYYY-MM-DD): {epoch!r}", "epoch") from None


def timegap_events(objects: list[dict]) -> list[dict]:
    """The time-gap world's changes, drawn with the layout, as events of one date."""
    out = []
    for i, o in enumerate(objects):
        if o["kind"] == "building" and o.get("changed"):
            ev = {"kind": "facade_reclad", "object": i, "layer": o["alt_layer"], "u": o["alt_u"]}
        elif o["kind"] == "house" and o.get("changed"):
            ev = {"kind": "house_repainted", "object": i}
        elif o["kind"] == "tree" and o.get("gone"):
            ev = {"kind": "tree_felled", "object": i}
        else:
            continue
        s0, s1 = (o["s"], o["s"]) if "s" in o else (o["s0"], o["s1"])
        out.append({"id": len(out), "date": TIMEGAP_CHANGES_DATE, **ev, "side": o["side"],
                    "s_start_m": round(float(s0), 2), "s_end_m": round(float(s1), 2)})
    return out


@dataclass
class WorldState:
    """The world at one date: changed objects, objects added, road markings changed."""

    date: str
    overrides: dict[int, dict | None] = field(default_factory=dict)  # None: gone
    extra: list[dict] = field(default_factory=list)
    markings: list[tuple[float, float, float, float]] = field(default_factory=list)

    def object(self, i: int, o: dict) -> dict | None:
        """Object ``i`` (``o`` in the layout) as it stands at the date; None when gone."""
        return self.overrides.get(i, o)

    def marking(self, s: float) -> tuple[float, float]:
        """(brightness factor, dash phase in m) of the markings at route position ``s``."""
        out = (1.0, 0.0)
        for s0, s1, f, ph in self.markings:  # in date order: the latest change wins
            if s0 <= s < s1:
                out = (f, ph)
        return out


def state_at(events: list[dict], objects: list[dict], date: str) -> WorldState:
    """The world at ``date`` (ISO): every event up to it applied, in date order."""
    st = WorldState(date)
    for ev in sorted(events, key=lambda e: (e["date"], e["id"])):
        if ev["date"] > date:
            break
        _apply(st, ev, objects, date)
    return st


def _current(st: WorldState, objects: list[dict], i: int) -> dict | None:
    return st.overrides.get(i, objects[i])


def _apply(st: WorldState, ev: dict, objects: list[dict], date: str) -> None:
    kind = ev["kind"]
    if kind in ("facade_reclad", "building_replaced", "house_repainted", "tree_felled"):
        cur = _current(st, objects, ev["object"])
        if cur is None:
            return
        if kind == "facade_reclad":
            new = dict(cur, layer=ev["layer"], u=ev["u"])
        elif kind == "building_replaced":
            new = dict(cur, **ev["new"])
        elif kind == "house_repainted":
            new = dict(cur, u=cur["u"] + 0.5, tint=tuple(np.array(cur["tint"]) * 0.8))
        else:
            new = None
        st.overrides[ev["object"]] = new
    elif kind == "vegetation_grown":
        for i in ev["objects"]:
            cur = _current(st, objects, i)
            if cur is None:
                continue
            if cur["kind"] == "tree":
                st.overrides[i] = dict(cur, crown=cur["crown"] * 1.4, trunk=cur["trunk"] + 0.5)
            else:  # a hedge
                st.overrides[i] = dict(cur, h=cur["h"] + 0.6)
    elif kind == "tree_planted":
        st.extra.extend(ev["trees"])
    elif kind == "roadworks":
        st.extra.extend(ev["site"] if date < ev["until"] else ev["resurfaced"])
    elif kind in ("markings_worn", "markings_repainted"):
        st.markings.append((ev["s_start_m"], ev["s_end_m"], ev["brightness"], ev["dash_phase_m"]))


# ---------------------------------------------------------------- a fleet world's events
def _dates(rng: np.random.Generator, n: int, start: str, end: str) -> list[str]:
    """``n`` dates drawn uniformly after ``start`` up to ``end``."""
    a, b = np.datetime64(start, "D"), np.datetime64(end, "D")
    days = max(1, int((b - a).astype(int)))
    return [str(a + int(k)) for k in rng.integers(1, days + 1, n)]


def _count(rng: np.random.Generator, length_m: float, every_m: float) -> int:
    return max(1, int(rng.poisson(length_m / every_m)))


def fleet_events(world, rng: np.random.Generator, start: str, end: str) -> list[dict]:
    """Dated change events of every kind for a fleet world, between ``start`` and ``end``
    (the first and last drive): the layout's own changes (re-clad facades, repainted houses,
    felled trees) on dates of their own, and new ones: buildings replaced, trees planted,
    vegetation grown, roadworks, markings worn and repainted. Each kind at least once on the
    route (0 .. ``world.length``) when the layout has anything it can change there."""
    evs: list[dict] = []
    objects = world.objects
    legacy = timegap_events(objects)
    for ev, d in zip(legacy, _dates(rng, len(legacy), start, end), strict=True):
        evs.append(dict(ev, date=d))
    evs += _replaced_buildings(rng, objects, world.length, start, end)
    evs += _grown(rng, objects, world.length, start, end)
    evs += _planted(rng, world, start, end)
    evs += _roadworks(rng, world, start, end)
    evs += _markings(rng, world.length, start, end)
    return [dict(ev, id=k) for k, ev in enumerate(evs)]


def _on_route(o: dict, length: float) -> bool:
    s = o["s"] if "s" in o else 0.5 * (o["s0"] + o["s1"])
    return 0.0 <= s <= length


def _replaced_buildings(rng, objects, length, start, end) -> list[dict]:
    cand = [i for i, o in enumerate(objects) if o["kind"] == "building" and not o["changed"]
            and o["layer"] in REPLACEABLE_LAYERS]
    pick = [i for i in cand if rng.random() < BUILDING_REPLACED_P]
    on_route = [i for i in cand if _on_route(objects[i], length)]
    if on_route and not any(_on_route(objects[i], length) for i in pick):
        pick.append(on_route[int(rng.integers(len(on_route)))])
    out = []
    for i, d in zip(sorted(pick), _dates(rng, len(pick), start, end), strict=True):
        o = objects[i]
        others = [x for x in REPLACEABLE_LAYERS if x != o["layer"]]
        new = {"layer": others[int(rng.integers(len(others)))], "u": float(rng.uniform(0, 1)),
               "v": float(rng.uniform(0, 1)), "h": float(o["h"] * rng.uniform(0.7, 1.5)),
               "tint": tuple(float(v) for v in rng.uniform(0.85, 1.15, 3)),
               "shop": bool(rng.random() < 0.5), "shop_u": float(rng.uniform(0, 1))}
        out.append({"date": d, "kind": "building_replaced", "object": i, "side": o["side"],
                    "s_start_m": round(o["s0"], 2), "s_end_m": round(o["s1"], 2), "new": new})
    return out


def _grown(rng, objects, length, start, end) -> list[dict]:
    trees = [i for i, o in enumerate(objects) if o["kind"] == "tree" and _on_route(o, length)]
    if not trees:
        return []
    out = []
    for d in _dates(rng, _count(rng, length, FLEET_EVENT_EVERY_M["vegetation_grown"]), start, end):
        c = objects[trees[int(rng.integers(len(trees)))]]
        s0, s1 = c["s"] - rng.uniform(20, 50), c["s"] + rng.uniform(20, 50)
        idx = [i for i, o in enumerate(objects) if o.get("side") == c["side"]
               and ((o["kind"] == "tree" and s0 <= o["s"] <= s1)
                    or (o["kind"] == "hedge" and o["s0"] < s1 and o["s1"] > s0))]
        out.append({"date": d, "kind": "vegetation_grown", "side": c["side"],
                    "s_start_m": round(float(s0), 2), "s_end_m": round(float(s1), 2),
                    "objects": idx})
    return out


# roadside kinds with room for a row of young trees just beyond the property line
_PLANTABLE = ("field", "lot", "parking", "lawn_trees", "trees", "fence_field", "sign_field",
              "houses", "campus", "hedge", "billboards")


def _planted(rng, world, start, end) -> list[dict]:
    segs = [g for g in world.segments if g["kind"] in _PLANTABLE
            and g["s_end_m"] - g["s_start_m"] >= 30 and g["s_start_m"] < world.length
            and g["s_end_m"] > 0]
    if not segs:
        return []
    out = []
    for d in _dates(rng, _count(rng, world.length, FLEET_EVENT_EVERY_M["tree_planted"]), start,
                    end):
        g = segs[int(rng.integers(len(segs)))]
        env = world.env_at(0.5 * (g["s_start_m"] + g["s_end_m"]))[0]
        side = 1 if g["side"] == "left" else -1
        dd = side * (env.half_road + env.sidewalk + 1.8)
        s = max(g["s_start_m"], 0.0) + rng.uniform(2, 8)
        trees = []
        while s < min(g["s_end_m"], world.length) - 2 and len(trees) < 6:
            trees.append({"kind": "tree", "side": g["side"], "s": float(s), "d": float(dd),
                          "trunk": float(rng.uniform(1.4, 2.0)),
                          "crown": float(rng.uniform(1.2, 1.8)),
                          "tint": tuple(float(v) for v in rng.uniform(0.85, 1.2, 3)),
                          "rot": float(rng.uniform(0, np.pi)), "gone": False,
                          "autumn": float(rng.uniform(0.5, 1.0))})
            s += rng.uniform(7, 10)
        if trees:
            out.append({"date": d, "kind": "tree_planted", "side": g["side"],
                        "s_start_m": round(trees[0]["s"], 2), "s_end_m": round(trees[-1]["s"], 2),
                        "trees": trees})
    return out


def _roadworks(rng, world, start, end) -> list[dict]:
    out = []
    L = world.length
    n = _count(rng, L, FLEET_EVENT_EVERY_M["roadworks"])
    for d in _dates(rng, n, start, end):
        length = float(rng.uniform(30, 60))
        s0 = float(rng.uniform(min(10.0, L / 4), max(L - length - 5, L / 4 + 1)))
        side = "left" if rng.random() < 0.5 else "right"
        until = str(np.datetime64(d) + int(rng.integers(120, 400)))
        site, resurfaced = roadworks_site(world, s0, s0 + length, side, rng)
        out.append({"date": d, "until": until, "kind": "roadworks", "side": side,
                    "s_start_m": round(s0, 2), "s_end_m": round(s0 + length, 2),
                    "closure": "oncoming lane" if side == "left" else "shoulder",
                    "site": site, "resurfaced": resurfaced})
    return out


def roadworks_site(world, s0: float, s1: float, side: str, rng) -> tuple[list[dict], list[dict]]:
    """The objects of a works site from ``s0`` to ``s1``: on the ``left`` a closure of the
    oncoming lane nearest the centre (cones along the centre line, barriers across the lane),
    on the ``right`` the shoulder (cones along the edge line, barriers at the kerb); and the
    fresh asphalt left where the works were."""
    env = world.env_at(0.5 * (s0 + s1))[0]
    if side == "left":
        d_cone, d_bar = env.median / 2 + 0.4, env.median / 2 + 0.8 * env.lane_w
        lo, hi = env.median / 2 + 0.2, env.median / 2 + env.lane_w
    else:
        d_cone = -(env.half_lanes + 0.35)
        d_bar = -(env.half_road + (0.4 if env.sidewalk > 0 else -0.5))
        lo, hi = env.half_lanes + 0.1, env.half_road - 0.2
    site = [{"kind": "cone", "s": float(s), "d": float(d_cone)} for s in np.arange(s0, s1, 4.0)]
    for k, s in enumerate(np.arange(s0 + 2.0, s1 - 2.0, 2.2)):
        site.append({"kind": "works_barrier", "s": float(s), "d": float(d_bar),
                     "tint": BARRIER_TINTS[k % 2]})
    sg = 1 if side == "left" else -1
    site.append({"kind": "works_sign", "s": float(s0 - 8.0), "d": float(d_bar),
                 "u": float(rng.uniform(0, 1)), "facing": sg})
    dm, w = sg * 0.5 * (lo + hi), hi - lo
    resurfaced = [{"kind": "patch", "s": float(s + 2.5), "d": float(dm), "length": 5.05,
                   "width": float(w), "turn": 0.0, "tint": FRESH_ASPHALT_TINT}
                  for s in np.arange(s0, s1, 5.0)]
    return site, resurfaced


def _markings(rng, length, start, end) -> list[dict]:
    out = []
    for d in _dates(rng, _count(rng, length, FLEET_EVENT_EVERY_M["markings"]), start, end):
        ml = float(rng.uniform(60, 150))
        s0 = float(rng.uniform(0, max(1.0, length - ml)))
        out.append({"date": d, "kind": "markings_worn", "s_start_m": round(s0, 2),
                    "s_end_m": round(s0 + ml, 2), "brightness": round(float(rng.uniform(0.35,
                                                                                 0.55)), 3),
                    "dash_phase_m": 0.0})
        d2 = str(np.datetime64(d) + int(rng.integers(100, 700)))
        if rng.random() < 0.7 and d2 <= end:
            out.append({"date": d2, "kind": "markings_repainted", "s_start_m": round(s0, 2),
                        "s_end_m": round(s0 + ml, 2), "brightness": 1.0,
                        "dash_phase_m": round(float(rng.uniform(3, 9)), 2)})
    return out


def events_json(events: list[dict]) -> list[dict]:
    """The events for scene.json: what, where and when (not the objects they add)."""
    keep = ("id", "date", "until", "kind", "object", "side", "s_start_m", "s_end_m", "closure",
            "brightness", "dash_phase_m", "layer")
    out = []
    for ev in events:
        j = {k: ev[k] for k in keep if k in ev}
        if "new" in ev:
            j["new_layer"] = ev["new"]["layer"]
            j["new_height_m"] = round(ev["new"]["h"], 2)
        if "trees" in ev:
            j["trees"] = len(ev["trees"])
        if "objects" in ev:
            j["objects"] = len(ev["objects"])
        out.append(j)
    return out
