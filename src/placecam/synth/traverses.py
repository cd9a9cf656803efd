"""Trajectories of the drives: frames every ~1 m, speed, lanes, body motion, GNSS, traffic.

Everything here is drawn from generators seeded by (seed, traverse), so a traverse is the
same whatever else is generated. Magnitudes (documented in docs/synth.md):

* frame spacing 1 m along the route, +/-5 % trigger jitter; speed per environment with
  +/-15 % slow variation (sets timestamps and motion blur);
* lane: each traverse picks its lane per log (multi-lane roads) plus a per-traverse offset
  of +/-0.8 m and a 0.25 m slow lateral wander; lane changes take ~40 m; a later traverse
  keeps within ``MAX_LATERAL_OFFSET_M`` (3 m) of the mapping drive, so a lane change between
  traverses shifts the car by 1-3 m, as on the paper's routes;
* body motion: yaw 0.3 deg, pitch 0.3 deg, roll 0.3 deg, height 2 cm (slow AR(1));
* mapping poses written with lidar-SLAM-like error: 3 cm per horizontal axis, 2 cm vertical,
  0.1 deg yaw, 0.05 deg pitch/roll, correlated over ~30 m; training/query poses are exact;
* GNSS prior: correlated error (sigma ``gnss_sigma_m`` per axis, ~50 m correlation) plus
  0.3 m white noise; dropouts of 10-60 frames at a per-environment rate;
* traffic: vehicles in the adjacent lanes overtaking, being overtaken or oncoming, different
  in every traverse;
* parked cars at the kerb (urban, university, suburban): a new set in every traverse.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..utils.geometry import Pose, matrix_to_quat
from .conditions import FLEET_TRAVERSES
from .environments import ENVIRONMENTS
from .rig import RIG_HEIGHT_M
from .scene import World

# length, width, height of the box vehicles (moving traffic and parked cars)
VEHICLE_SIZES_M = {
    "car": (4.6, 1.8, 1.5),
    "van": (5.5, 2.0, 2.4),
    "truck": (11.0, 2.5, 3.8),
    "bus": (12.0, 2.5, 3.2),
}
SLAM_POS_SIGMA_M = (0.03, 0.03, 0.02)
SLAM_ROT_SIGMA_DEG = (0.05, 0.05, 0.1)  # roll, pitch, yaw
# The index that seeds a traverse's drive, sensors and image noise: the paper scenarios' four
# traverses 0-3, the fleet's drives 10, 11, ... (synth.conditions.FLEET_SCHEDULE).
TRAVERSE_INDEX = {"mapping": 0, "training": 1, "query": 2, "query_timegap": 3,
                  **{name: 10 + k for k, name in enumerate(FLEET_TRAVERSES)}}
MAX_LATERAL_OFFSET_M = 3.0  # of a later traverse from the mapping drive at the same s


@dataclass
class TraversePlan:
    name: str
    s: np.ndarray  # [N] along the centreline
    d: np.ndarray  # [N] lateral offset (left +)
    timestamps: np.ndarray  # [N] int, microseconds
    speed: np.ndarray  # [N] m/s
    rig_from_world: list[Pose]  # true
    written_rig_from_world: list[Pose]  # what trajectories.txt holds
    velocity: np.ndarray  # [N x 3] world m/s
    gnss: np.ndarray  # [N x 3], NaN = dropout
    vehicles: list[dict] = field(default_factory=list)
    dropouts: list[dict] = field(default_factory=list)
    lanes: list[dict] = field(default_factory=list)

    @property
    def positions(self) -> np.ndarray:
        return np.array([p.center for p in self.rig_from_world])

    def cumulative_distance(self) -> np.ndarray:
        """Arc length along the rig positions: the same measure as ``placecam.selection.places.Route``."""
        from ..utils.geometry import route_arclength

        return route_arclength(self.positions)


def rig_pose_at(plan: TraversePlan, i: int, dt_us: int = 0, written: bool = False) -> Pose:
    """``rig_from_world`` ``dt_us`` microseconds after frame ``i`` (an unsynchronized camera's
    capture time): the frame's own pose for 0, else the pose between the two planned frames
    around that time (rotation slerp, position lerp: :func:`placecam.data.time_groups.
    interpolate_pose`); after the last frame, its attitude moved on at its velocity.
    ``written``: of the poses trajectories.txt holds (the mapping drive's SLAM-like estimate)
    instead of the true ones."""
    poses = plan.written_rig_from_world if written else plan.rig_from_world
    if dt_us == 0:
        return poses[i]
    from ..data.time_groups import interpolate_pose

    t = int(plan.timestamps[i]) + int(dt_us)
    k = int(np.searchsorted(plan.timestamps, t, side="right")) - 1
    if k >= len(poses) - 1:
        last = poses[-1]
        centre = last.center + plan.velocity[-1] * (t - int(plan.timestamps[-1])) / 1e6
        return Pose(last.qvec, -last.R @ centre)
    t0, t1 = int(plan.timestamps[k]), int(plan.timestamps[k + 1])
    return interpolate_pose(poses[k], poses[k + 1], (t - t0) / (t1 - t0))


def _ar1(rng, n, sigma, corr):
    x = np.empty(n)
    v = rng.normal(0, sigma)
    a = np.sqrt(1 - corr**2)
    w = rng.normal(0, sigma, n)
    for i in range(n):
        v = corr * v + a * w[i]
        x[i] = v
    return x


def _smooth_steps(s, s_change, values, ramp=40.0):
    """Piecewise-constant ``values`` switching at ``s_change`` with a smooth ~ramp m blend."""
    out = np.full_like(s, values[0], dtype=np.float64)
    for sc, v0, v1 in zip(s_change, values[:-1], values[1:], strict=True):
        x = np.clip((s - sc) / ramp + 0.5, 0, 1)
        x = x * x * (3 - 2 * x)
        out += (v1 - v0) * x
    return out


def plan_traverse(
    world: World,
    name: str,
    seed: int,
    s_range: tuple[float, float],
    gnss_sigma_m: float = 2.0,
    reference: TraversePlan | None = None,
) -> TraversePlan:
    """The drive ``name`` over ``s_range``; ``reference`` (the mapping drive) bounds its
    lateral offset to :data:`MAX_LATERAL_OFFSET_M`."""
    rng = np.random.default_rng([seed, 10, TRAVERSE_INDEX.get(name, 9)])
    s0, s1 = s_range
    start = s0 + rng.uniform(0, 1.0)
    n = int(np.floor(s1 - start)) + 1
    s = start + np.arange(n) + np.concatenate([[0], rng.uniform(-0.05, 0.05, n - 1)])
    envs = world.env_at(s)
    # lanes: one choice per log (and a mid-log change on multi-lane roads, sometimes)
    change_s, lane_vals, lanes = [], [], []
    for lg in world.logs:
        env = ENVIRONMENTS[lg.env]
        pts = [max(lg.s0, s0)]
        if env.lanes > 1 and rng.random() < 0.5:
            pts.append(float(rng.uniform(lg.s0, lg.s1)))
        for p in pts:
            k = int(rng.integers(env.lanes))
            d = -(env.median / 2 + (k + 0.5) * env.lane_w)
            if lane_vals:
                change_s.append(p)
            lane_vals.append(d)
            lanes.append({"from_s_m": round(p, 2), "lane_index": k, "centre_d_m": round(d, 3)})
    d_lane = _smooth_steps(s, change_s, lane_vals)
    bias = rng.uniform(-0.8, 0.8)
    wander = _ar1(rng, n, 0.25, 0.97)
    d = d_lane + bias + wander
    if reference is not None:
        d_ref = np.interp(s, reference.s, reference.d)
        d = np.clip(d, d_ref - MAX_LATERAL_OFFSET_M, d_ref + MAX_LATERAL_OFFSET_M)
    # keep inside the carriageway
    half = np.array([e.half_lanes for e in envs])
    med = np.array([e.median / 2 for e in envs])
    d = np.clip(d, -(half - 1.0), -(med + 0.9))
    # speed and timestamps
    v_env = np.array([e.speed_mps for e in envs])
    v_env = np.convolve(np.pad(v_env, 25, mode="edge"), np.ones(51) / 51, mode="valid")
    speed = v_env * np.clip(1 + _ar1(rng, n, 0.15, 0.98), 0.5, 1.3)
    ds = np.diff(s, prepend=s[0])
    t = np.cumsum(ds / speed)
    timestamps = (np.round(t * 1e6)).astype(np.int64) + 1_000_000 * (
        1 + TRAVERSE_INDEX.get(name, 9)
    )
    # body pose
    c, tan, nrm, h = world.route.frame(s)
    xy = c + d[:, None] * nrm
    dd = np.gradient(d, s)
    yaw = h + np.arctan(dd) + np.radians(_ar1(rng, n, 0.3, 0.9))
    pitch = np.radians(_ar1(rng, n, 0.3, 0.9))
    roll = np.radians(_ar1(rng, n, 0.3, 0.9))
    z = RIG_HEIGHT_M + _ar1(rng, n, 0.02, 0.9)
    pos = np.c_[xy, z]
    true = _rig_poses(roll, pitch, yaw, pos)
    velocity = np.empty((n, 3))
    for i in range(n):  # per frame, as the poses' angles: the same bits as ever
        velocity[i] = np.r_[np.cos(yaw[i]), np.sin(yaw[i]), 0.0] * speed[i]
    written = true
    if name == "mapping":
        written = _slam_error(rng, true, pos, roll, pitch, yaw, s)
    gnss, dropouts = _gnss(rng, pos, s, envs, gnss_sigma_m, timestamps)
    plan = TraversePlan(
        name, s, d, timestamps, speed, true, written, velocity, gnss, dropouts=dropouts, lanes=lanes
    )
    plan.vehicles = _traffic(rng, world, plan) + _parked_cars(rng, world, plan)
    return plan


def _rpy(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    # pitch up = nose up: rotation about the rig's y (left) axis by -pitch
    Ry = np.array([[cp, 0, -sp], [0, 1, 0], [sp, 0, cp]])
    return Rz @ Ry @ Rx


def _rig_poses(roll, pitch, yaw, pos) -> list[Pose]:
    """rig_from_world of each frame, from the rig's attitude and position in the world; the
    quaternions of all frames in one call (the same values as one frame at a time)."""
    R = [_rpy(r, p, y).T for r, p, y in zip(roll, pitch, yaw, strict=True)]  # rig_from_world
    q = matrix_to_quat(np.stack(R)) if R else np.zeros((0, 4))
    return [Pose(q[i], -R[i] @ pos[i]) for i in range(len(R))]


def _slam_error(rng, true, pos, roll, pitch, yaw, s):
    n = len(true)
    corr = np.exp(-1.0 / 30.0)
    e_pos = np.stack([_ar1(rng, n, sg, corr) for sg in SLAM_POS_SIGMA_M], 1)
    e_rot = np.stack([np.radians(_ar1(rng, n, sg, corr)) for sg in SLAM_ROT_SIGMA_DEG], 1)
    return _rig_poses(roll + e_rot[:, 0], pitch + e_rot[:, 1], yaw + e_rot[:, 2], pos + e_pos)


def _gnss(rng, pos, s, envs, sigma, timestamps):
    n = len(pos)
    corr = np.exp(-1.0 / 50.0)
    err = np.stack([_ar1(rng, n, sigma, corr) for _ in range(3)], 1)
    err[:, 2] *= 0.5
    g = pos + err + rng.normal(0, 0.3, (n, 3))
    dropouts = []
    i = 0
    while i < n:
        rate = envs[i].gnss_dropout_per_km / 1000.0
        if rng.random() < rate:
            k = int(rng.integers(10, 61))
            g[i : i + k] = np.nan
            dropouts.append(
                {
                    "from_timestamp": int(timestamps[i]),
                    "to_timestamp": int(timestamps[min(i + k, n) - 1]),
                    "s_m": round(float(s[i]), 2),
                    "frames": int(min(k, n - i)),
                }
            )
            i += k
        i += 1
    return g, dropouts


def _traffic(rng, world: World, plan: TraversePlan) -> list[dict]:
    """Vehicles driving near the ego vehicle: a different set in every traverse."""
    out = []
    s, t = plan.s, plan.timestamps / 1e6
    i = 0
    n = len(s)
    while i < n:
        env = world.env_at(s[i])[0]
        if rng.random() < env.traffic_per_km / 1000.0:
            kind = rng.choice(["car", "van", "truck", "bus"], p=[0.5, 0.2, 0.2, 0.1])
            length, width, height = VEHICLE_SIZES_M[kind]
            ego_d = plan.d[i]
            opts = []
            for k in range(env.lanes):
                dl = -(env.median / 2 + (k + 0.5) * env.lane_w)
                if abs(dl - ego_d) > 2.2:
                    opts.append(("same", dl))
            opts.append(("oncoming", env.median / 2 + 0.5 * env.lane_w))
            direction, lane_d = opts[int(rng.integers(len(opts)))]
            if direction == "same":
                rel0 = float(rng.uniform(-25, 25))
                vrel = float(rng.choice([-1, 1]) * rng.uniform(0.5, 3.0))
            else:
                rel0 = float(rng.uniform(40, 120))
                vrel = -2.0 * float(plan.speed[i])
            out.append(
                {
                    "kind": str(kind),
                    "direction": direction,
                    "d_m": round(float(lane_d), 3),
                    "frame": i,
                    "t0_s": float(t[i]),
                    "rel0_m": rel0,
                    "vrel_mps": vrel,
                    "length_m": length,
                    "width_m": width,
                    "height_m": height,
                    "tint": [float(v) for v in rng.uniform(0.15, 1.0, 3)],
                    "timestamp": int(plan.timestamps[i]),
                    "s_m": round(float(s[i]), 2),
                }
            )
            i += 40
        i += 1
    return out


def _parked_cars(rng, world: World, plan: TraversePlan) -> list[dict]:
    """Cars parked at the kerb on both sides: a new set in every traverse (a street is never
    parked the same way twice), about ``parked_per_km`` per side of each environment (gaps
    drawn at that rate, plus the car's own length). A spot next to a persistent parked truck
    or a pole of the same side is left free."""
    out = []
    s0, s1 = float(plan.s[0]), float(plan.s[-1])
    for side, name in ((1.0, "left"), (-1.0, "right")):
        blocked = [
            (o["s"] - o["length"] / 2 - 1.0, o["s"] + o["length"] / 2 + 1.0)
            if o["kind"] == "truck"
            else (o["s"] - 0.5, o["s"] + 0.5)
            for o in world.objects
            if o["kind"] in ("truck", "pole") and o.get("side") == name
        ]
        s = s0
        while s < s1:
            env = world.env_at(s)[0]
            if env.parked_per_km <= 0:
                s += 5.0
                continue
            s += float(rng.exponential(1000.0 / env.parked_per_km))
            kind = str(rng.choice(["car", "van"], p=[0.8, 0.2]))
            length, width, height = VEHICLE_SIZES_M[kind]
            tint = [float(v) for v in rng.uniform(0.15, 1.0, 3)]
            env = world.env_at(s)[0]
            lo, hi = s - length / 2, s + length / 2
            if s >= s1 or env.parked_per_km <= 0 or any(a < hi and lo < b for a, b in blocked):
                continue
            out.append(
                {
                    "kind": kind,
                    "direction": "parked",
                    "d_m": round(float(side * (env.half_lanes + 1.2)), 3),
                    "s_m": round(s, 2),
                    "length_m": length,
                    "width_m": width,
                    "height_m": height,
                    "tint": tint,
                }
            )
            s += length + 1.0
    return out


def vehicles_at(plan: TraversePlan, i: int, world: World, dt_us: int = 0):
    """(s, d, heading offset, vehicle dict) of the traffic around frame ``i``, ``dt_us``
    microseconds after it (an unsynchronized camera's capture: the ego vehicle's route
    position then, interpolated in time, plus each vehicle's relative position then)."""
    t = plan.timestamps[i] / 1e6
    s_ego = plan.s[i]
    if dt_us:
        t_us = int(plan.timestamps[i]) + int(dt_us)
        t, s_ego = t_us / 1e6, float(np.interp(t_us, plan.timestamps, plan.s))
    out = []
    for v in plan.vehicles:
        if v["direction"] == "parked":
            if abs(v["s_m"] - plan.s[i]) < 150:
                out.append((v["s_m"], v["d_m"], 0.0, v))
            continue
        if v["frame"] > i:
            continue
        rel = v["rel0_m"] + v["vrel_mps"] * (t - v["t0_s"])
        if abs(rel) > 150 or i - v["frame"] > 400:
            continue
        out.append((s_ego + rel, v["d_m"], 0.0 if v["direction"] == "same" else np.pi, v))
    return out
