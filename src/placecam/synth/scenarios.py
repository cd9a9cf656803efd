"""Named scenarios: which logs (environment, length) a route has, and its default traverses.

A scenario may render only *stretches* of its route (``stretches``): the world, the rig and
every traverse's plan are those of the whole route, so each frame inside a stretch is the
same frame, with the same pose, traffic, exposure and image bytes, as on the whole route; only
the frames inside the stretches (the mapping drive's widened by the map's margin) are rendered
and written. The ``demo`` scenario is the ``paper`` route rendered this way.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import InputError
from .conditions import CONDITIONS, FLEET_TRAVERSES

ALL_TRAVERSES = ("mapping", "training", "query", "query_timegap")


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    logs: tuple[tuple[str, str, float], ...]  # (log name, environment, length m)
    slice_m: float
    traverses: tuple[str, ...] = ALL_TRAVERSES
    # part of the route the time-gap query drives (as the paper's Table II: one 1 km slice
    # of the highway log); None = the whole route
    timegap_range: tuple[float, float] | None = None
    size: tuple[int, int] = (640, 480)
    # fixed roadside segments {side: [(s_start, length, kind), ...]} (a designed street)
    layout: dict = field(default_factory=dict)
    # (s_start, s_end) along the route centreline: render and write only the frames there;
    # () = the whole route
    stretches: tuple[tuple[float, float], ...] = ()
    # a fleet world: change events of every kind drawn between these dates (its first and
    # last drive, synth/changes.py); None: the time-gap world's changes only
    changes: tuple[str, str] | None = None

    def __post_init__(self) -> None:
        end = 0.0
        for k, (a, b) in enumerate(self.stretches):
            if not (end <= a < b <= self.length_m):
                raise InputError(
                    f"stretch {k} ({a:g}..{b:g} m) must lie within 0..{self.length_m:g} m, "
                    "after the previous one", f"scenario {self.name}")
            end = b

    @property
    def length_m(self) -> float:
        """The route's length (its logs'), whether or not only stretches of it are rendered."""
        return sum(length for _, _, length in self.logs)

    @property
    def road_m(self) -> float:
        """Metres of route that are rendered: the stretches', or the whole route's."""
        if not self.stretches:
            return self.length_m
        return float(sum(b - a for a, b in self.stretches))

    def in_stretches(self, s, margin_m: float = 0.0) -> np.ndarray:
        """Which route positions ``s`` lie in a stretch widened by ``margin_m`` at both ends
        (every position when the scenario has no stretches)."""
        s = np.asarray(s, dtype=np.float64)
        if not self.stretches:
            return np.ones(s.shape, dtype=bool)
        keep = np.zeros(s.shape, dtype=bool)
        for a, b in self.stretches:
            keep |= (s >= a - margin_m) & (s <= b + margin_m)
        return keep

    def scaled(self, length_m: float | None) -> Scenario:
        """The same mix of logs stretched to ``length_m`` in total. A scaled route is another
        world, so a scenario's stretches (positions on its own route) do not carry over: the
        scaled scenario renders its whole route."""
        if length_m is None:
            return self
        f = float(length_m) / self.length_m
        logs = tuple((n, e, round(length * f, 3)) for n, e, length in self.logs)
        tg = (
            None
            if self.timegap_range is None
            else (self.timegap_range[0] * f, self.timegap_range[1] * f)
        )
        return replace(self, logs=logs, slice_m=min(self.slice_m, float(length_m)),
                       timegap_range=tg, stretches=())


def representative_stretch(
    segments: list[dict],
    log: tuple[float, float],
    length_m: float = 100.0,
    within: tuple[float, float] | None = None,
    blocked: list[tuple[float, float]] = (),
    step_m: float = 10.0,
    clear_m: float = 20.0,
) -> tuple[float, float]:
    """The ``length_m`` window of the log ``log`` (s0, s1) whose roadside is nearest the whole
    log's, from the world's layout alone (``World.segments``: kind, side, s_start_m, s_end_m):
    per side, the share of the window each kind of segment covers, against the log's, summed
    as L1 over both sides; the earliest of equals. Windows start every ``step_m``, keep
    ``clear_m`` from the log's ends, lie in ``within`` when given, and neither end falls in an
    interval of ``blocked`` (a GNSS dropout: a cut there would change the prior the localizer
    bridges across it)."""
    s0, s1 = log
    lo, hi = (s0, s1) if within is None else (max(s0, within[0]), min(s1, within[1]))
    starts = np.arange(lo + clear_m, hi - clear_m - length_m + 1e-6, step_m)
    ends = starts + length_m
    ok = np.ones(len(starts), dtype=bool)
    for b0, b1 in blocked:
        ok &= ~((starts >= b0) & (starts <= b1)) & ~((ends >= b0) & (ends <= b1))
    if not ok.any():
        raise InputError(f"no {length_m:g} m window of {s0:g}..{s1:g} m is clear of the dropouts")
    kinds = sorted({sg["kind"] for sg in segments})
    dist = np.zeros(len(starts))
    for side in ("left", "right"):
        sg = [x for x in segments if x["side"] == side]
        a = np.array([x["s_start_m"] for x in sg])
        b = np.array([x["s_end_m"] for x in sg])
        onehot = np.array([[x["kind"] == k for k in kinds] for x in sg], dtype=np.float64)
        cover = np.clip(np.minimum(ends[:, None], b) - np.maximum(starts[:, None], a), 0, None)
        whole = np.clip(np.minimum(s1, b) - np.maximum(s0, a), 0, None)
        dist += np.abs(cover @ onehot / length_m - whole @ onehot / (s1 - s0)).sum(axis=1)
    k = int(np.argmin(np.where(ok, np.round(dist, 9), np.inf)))
    return float(starts[k]), float(ends[k])


ENV_ORDER = ("highway", "airport", "urban", "university", "suburban")
# the paper scenario's route: five logs of 2 km, one per environment
PAPER_LOGS = tuple((f"log{i + 1}", env, 2000.0) for i, env in enumerate(ENV_ORDER))
PAPER_SIZE = (360, 270)
PAPER_TIMEGAP_RANGE = (0.0, 1000.0)
# The demo's stretches: one 100 m window per paper log, fixed by a rule on the world's layout
# and not by any localization or selection result. :func:`representative_stretch` of each log
# of the paper world (seed 0), its roadside nearest the whole log's; the highway's within the
# time-gap query's kilometre (so the demo has a Table II), no end in a GNSS dropout of the
# training, query or time-gap drive. tests/test_synth_stretches.py derives them again.
DEMO_STRETCHES = (
    (480.0, 580.0),  # highway
    (3560.0, 3660.0),  # airport
    (4440.0, 4540.0),  # urban
    (7560.0, 7660.0),  # university
    (9460.0, 9560.0),  # suburban
)



def _fleet(name: str, description: str, logs, slice_m: float, traverses: tuple[str, ...],
           size: tuple[int, int], layout: dict | None = None) -> Scenario:
    """A fleet scenario: the mapping drive, then ``traverses`` (dated in ``CONDITIONS``),
    the world's change events drawn between the first drive and the last."""
    dates = (CONDITIONS[traverses[0]]["date"], CONDITIONS[traverses[-1]]["date"])
    return Scenario(name, description, logs, slice_m=slice_m, traverses=("mapping", *traverses),
                    size=size, layout=layout or {}, changes=dates)


SCENARIOS: dict[str, Scenario] = {
    "tiny": Scenario(
        "tiny",
        "about 100 m of designed urban street and a little suburb, for tests",
        (("log3", "urban", 70.0), ("log5", "suburban", 40.0)),
        slice_m=110.0,
        layout={
            "left": [(-60.0, 110.0, "facade")],
            "right": [(-60.0, 80.0, "field"), (20.0, 30.0, "blank")],
        },
    ),
    "demo": Scenario(
        "demo",
        "the paper route, rendered over five 100 m stretches (one per environment, 500 m): "
        "the demo's default",
        PAPER_LOGS,
        slice_m=100.0,
        timegap_range=PAPER_TIMEGAP_RANGE,
        size=PAPER_SIZE,
        stretches=DEMO_STRETCHES,
    ),
    "paper": Scenario(
        "paper",
        "five logs of two 1 km slices each, for the paper's tables",
        PAPER_LOGS,
        slice_m=1000.0,
        timegap_range=PAPER_TIMEGAP_RANGE,
        # 360x270 keeps the 10 km experiment (124,000 images) inside 90 minutes on 2 cores
        size=PAPER_SIZE,
    ),
    # The calibration study's stretch (docs/sensitivity.md): the paper route over five 200 m
    # stretches (1 km), one per log, fixed by the demo's rule (representative_stretch with a
    # 200 m window: roadside nearest the whole log's, the highway's in the time-gap query's
    # kilometre, no end in a GNSS dropout), not by any result; in 100 m slices.
    "paper_stretches": Scenario(
        "paper_stretches",
        "the paper route, rendered over five 200 m stretches (one per environment, 1 km): "
        "the calibration and time-offset studies",
        PAPER_LOGS,
        slice_m=100.0,
        traverses=("mapping", "training", "query"),
        timegap_range=PAPER_TIMEGAP_RANGE,
        size=PAPER_SIZE,
        stretches=((330.0, 530.0), (3360.0, 3560.0), (5430.0, 5630.0), (7520.0, 7720.0),
                   (8440.0, 8640.0)),
    ),
    # The fleet (docs/fleet.md): one route driven by a fleet again and again over the years,
    # the world changing between the drives (synth/changes.py); a mapping drive with known
    # poses, then the fleet's drives, each on its date, in its season and weather.
    "fleet_tiny": _fleet(
        "fleet_tiny",
        "60 m of designed urban street and suburb driven by a fleet 8 times over 3 years, at "
        "160x120, for tests",
        (("log3", "urban", 40.0), ("log5", "suburban", 20.0)),
        slice_m=20.0,
        traverses=FLEET_TRAVERSES[:8],
        size=(160, 120),
        layout={
            "left": [(-60.0, 120.0, "facade")],
            "right": [(-60.0, 90.0, "facade"), (30.0, 30.0, "trees"), (60.0, 40.0, "houses")],
        },
    ),
    "fleet": _fleet(
        "fleet",
        "the five environments, 100 m each (500 m), driven by a fleet 10 times over 5 years, "
        "at 360x270: the fleet experiment",
        tuple((f"log{i + 1}", env, 100.0) for i, env in enumerate(ENV_ORDER)),
        slice_m=50.0,
        traverses=FLEET_TRAVERSES,
        size=PAPER_SIZE,
    ),
}
