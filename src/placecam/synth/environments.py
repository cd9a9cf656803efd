"""The five environment types (stand-ins for the paper's five Ford AV logs) and their layout.

Each environment fixes the road cross-section, the speed, and the mix of roadside segment
kinds on each side. Nothing here refers to cameras: what a camera sees follows from where
the geometry is.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Environment:
    name: str
    lanes: int  # lanes per direction
    lane_w: float
    median: float  # width of the median strip (0 = painted centre line)
    shoulder: float  # from the outer lane edge to the kerb / verge
    sidewalk: float
    speed_mps: float
    ground: str  # texture layer of the roadside ground
    segments: dict[str, float] = field(default_factory=dict)  # kind -> weight
    seg_len: tuple[float, float] = (25.0, 80.0)
    trucks_per_km: float = 0.0  # parked trucks per side (the same in every traverse)
    parked_per_km: float = 0.0  # parked cars per side, drawn anew for every traverse
    poles_every_m: float = 0.0
    overpass_every_m: float = 0.0  # bridges over the road (0: none)
    furniture_every_m: float = 0.0  # kerbside bins, hydrants, sign posts, benches (0: none)
    patches_every_m: float = 0.0  # repaired patches in the road surface (0: none)
    distant: bool = False
    max_curvature: float = 1 / 400.0
    gnss_dropout_per_km: float = 1.0
    traffic_per_km: float = 4.0  # moving vehicles near the ego vehicle, per traverse

    @property
    def half_road(self) -> float:
        return self.lanes * self.lane_w + self.median / 2 + self.shoulder

    @property
    def half_lanes(self) -> float:
        """From the centre line to the outer edge of the outer lane (no shoulder)."""
        return self.median / 2 + self.lanes * self.lane_w


ENVIRONMENTS: dict[str, Environment] = {
    "highway": Environment(
        "highway",
        lanes=3,
        lane_w=3.7,
        median=4.0,
        shoulder=3.0,
        sidewalk=0.0,
        speed_mps=25.0,
        ground="grass",
        segments={
            "field": 0.15,
            "sound_wall": 0.2,
            "trees": 0.25,
            "sign_field": 0.15,
            "fence_field": 0.1,
            "billboards": 0.15,
        },
        seg_len=(40.0, 140.0),
        poles_every_m=60.0,
        patches_every_m=4.0,
        overpass_every_m=700.0,
        distant=True,
        max_curvature=1 / 900.0,
        gnss_dropout_per_km=0.5,
        traffic_per_km=6.0,
    ),
    "airport": Environment(
        "airport",
        lanes=2,
        lane_w=3.6,
        median=2.0,
        shoulder=2.0,
        sidewalk=0.0,
        speed_mps=18.0,
        ground="gravel",
        segments={"field": 0.35, "fence_field": 0.25, "hangar": 0.25, "parking": 0.15},
        seg_len=(40.0, 120.0),
        poles_every_m=45.0,
        patches_every_m=6.0,
        distant=True,
        max_curvature=1 / 600.0,
        gnss_dropout_per_km=0.5,
        traffic_per_km=3.0,
    ),
    "urban": Environment(
        "urban",
        lanes=2,
        lane_w=3.2,
        median=0.0,
        shoulder=2.5,
        sidewalk=3.0,
        speed_mps=11.0,
        ground="paving",
        segments={"facade": 0.5, "repetitive": 0.14, "blank": 0.14, "lot": 0.12, "trees": 0.1},
        seg_len=(20.0, 60.0),
        trucks_per_km=5.0,
        poles_every_m=25.0,
        patches_every_m=12.0,
        furniture_every_m=9.0,
        max_curvature=1 / 300.0,
        gnss_dropout_per_km=3.0,
        parked_per_km=25.0,
        traffic_per_km=8.0,
    ),
    "university": Environment(
        "university",
        lanes=1,
        lane_w=3.5,
        median=0.0,
        shoulder=1.8,
        sidewalk=2.0,
        speed_mps=12.0,
        ground="grass",
        segments={"campus": 0.4, "lawn_trees": 0.3, "blank": 0.1, "facade": 0.1, "field": 0.1},
        seg_len=(25.0, 70.0),
        trucks_per_km=3.0,
        poles_every_m=30.0,
        max_curvature=1 / 300.0,
        gnss_dropout_per_km=1.5,
        parked_per_km=15.0,
        traffic_per_km=4.0,
    ),
    "suburban": Environment(
        "suburban",
        lanes=1,
        lane_w=3.8,
        median=0.0,
        shoulder=1.0,
        sidewalk=1.5,
        speed_mps=13.0,
        ground="grass",
        segments={"houses": 0.4, "dense_trees": 0.4, "hedge": 0.15, "field": 0.05},
        seg_len=(25.0, 70.0),
        trucks_per_km=3.0,
        poles_every_m=35.0,
        max_curvature=1 / 300.0,
        gnss_dropout_per_km=1.0,
        parked_per_km=35.0,
        traffic_per_km=3.0,
    ),
}
