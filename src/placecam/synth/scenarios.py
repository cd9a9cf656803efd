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


# stretches are metres of the scenario's own route; a route of another length is another world
STRETCHES_WITH_LENGTH = ("metres of the scenario's own route, so not with a length_m (a route "
                         "of another length is another world)")


def check_stretches(stretches, length_m: float, where: str) -> None:
    """Stretches lie on the route (0..``length_m``), each after the one before it."""
    end = 0.0
    for k, (a, b) in enumerate(stretches):
        if not (end <= a < b <= length_m):
            raise InputError(f"stretch {k} ({a:g}..{b:g} m) must lie within 0..{length_m:g} m, "
                             "after the previous one", where)
        end = b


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
        check_stretches(self.stretches, self.length_m, f"scenario {self.name}")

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

    def with_stretches(self, stretches, where: str = "data.stretches") -> Scenario:
        """The scenario rendered only over ``stretches`` ([[start, end], ...] metres of its own
        route, ascending; [] = the whole route) instead of its own."""
        try:
            pairs = tuple((float(a), float(b)) for a, b in stretches)
        except (TypeError, ValueError):
            raise InputError(f"must be a list of [start, end] pairs of route metres, got "
                             f"{stretches!r}", where) from None
        check_stretches(pairs, self.length_m, where)
        return replace(self, stretches=pairs)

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


ENV_ORDER = ("highway", "airport", "urban", "university", "suburban")
# the paper scenario's route: five logs of 2 km, one per environment
PAPER_LOGS = tuple((f"log{i + 1}", env, 2000.0) for i, env in enumerate(ENV_ORDER))
PAPER_SIZE = (360, 270)
PAPER_TIMEGAP_RANGE = (0.0, 1000.0)
# The demo's stretches (docs/demo.md): 100 m windows of the paper route, one per log and two
# on the highway, whose four cameras' recall on a full paper run's query drive is nearest the
# whole log's (stretch_rules.recall_matched_stretches on tests/data/paper_windows.csv, from
# benchmarks/demo_stretches.py; tests/test_synth_stretches.py derives them again). Which camera
# a policy chooses, or how any policy scores, was not looked at. The highway's first lies in the
# time-gap query's kilometre (the demo's Table II), which is easier than the rest of the log, so
# a second highway window is needed to represent the log; no window ends in a GNSS dropout.
DEMO_STRETCH_COUNT = {"highway": 2}  # windows per environment (1 where not named)
DEMO_STRETCHES = (
    (720.0, 820.0),  # highway, in the time-gap query's kilometre
    (1200.0, 1300.0),  # highway
    (3410.0, 3510.0),  # airport
    (5220.0, 5320.0),  # urban
    (6710.0, 6810.0),  # university
    (9750.0, 9850.0),  # suburban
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
        "the paper route, rendered over six 100 m stretches (one per environment, two on the "
        "highway; 600 m): the demo's default",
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
    # stretches (1 km), one per log, fixed by the layout rule (stretch_rules.
    # representative_stretch with a 200 m window: roadside nearest the whole log's, the
    # highway's in the time-gap query's kilometre, no end in a GNSS dropout), not by any
    # result; in 100 m slices. tests/test_synth_stretches.py derives them again.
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
