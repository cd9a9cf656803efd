"""Named scenarios: which logs (environment, length) a route has, and its default traverses."""

from __future__ import annotations

from dataclasses import dataclass, field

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

    @property
    def length_m(self) -> float:
        return sum(length for _, _, length in self.logs)

    def scaled(self, length_m: float | None) -> Scenario:
        """The same mix of logs stretched to ``length_m`` in total."""
        if length_m is None:
            return self
        f = float(length_m) / self.length_m
        logs = tuple((n, e, round(length * f, 3)) for n, e, length in self.logs)
        tg = (
            None
            if self.timegap_range is None
            else (self.timegap_range[0] * f, self.timegap_range[1] * f)
        )
        return Scenario(
            self.name,
            self.description,
            logs,
            min(self.slice_m, float(length_m)),
            self.traverses,
            tg,
            self.size,
            self.layout,
        )


ENV_ORDER = ("highway", "airport", "urban", "university", "suburban")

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
        "five 40 m logs, one per environment (200 m): the demo's default",
        tuple((f"log{i + 1}", env, 40.0) for i, env in enumerate(ENV_ORDER)),
        slice_m=40.0,
        traverses=("mapping", "training", "query"),
        size=(480, 360),
    ),
    "paper": Scenario(
        "paper",
        "five logs of two 1 km slices each, for the paper's tables",
        tuple((f"log{i + 1}", env, 2000.0) for i, env in enumerate(ENV_ORDER)),
        slice_m=1000.0,
        timegap_range=(0.0, 1000.0),
        # 360x270 keeps the 10 km experiment (124,000 images) inside 90 minutes on 2 cores
        size=(360, 270),
    ),
}
