"""A tiny Ford AV log in the published layout, generated for the importer tests.

Layout written (see docs/fordav.md)::

    root/<date>/<vehicle>/Log<n>/<date>-<vehicle>-Log<n>.bag     /pose_ground_truth, /gps
    root/<date>/<vehicle>/Log<n>/<date>-<vehicle>-Log<n>-<CAM>/<t_us>.png
    root/Calibration-<vehicle>/<vehicle>/camera<Name>_body.yaml, camera<Name>Intrinsics.yaml

The vehicle drives on a circle of radius ``radius_m`` in the NED map frame at ``speed_mps``
(heading = the tangent, body x forward, y right, z down), optionally stopping for a while; the
ground truth is therefore known analytically at any time (:meth:`FordFixture.truth`).
Extrinsics are the ones of Ford/AVData's fusion.urdf (camera optical frames in the body frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from PIL import Image
from scipy.spatial.transform import Rotation

from placecam.importers.enu import enu_to_geodetic

T0_US = 1501822389_000000  # 2017-08-04, microseconds
ORIGIN = (42.294319, -83.223275)
ORIGIN_ALT = 180.0

# fusion.urdf joints: xyz, rpy (body -> camera optical frame), Ford/AVData fusion_description
URDF_CAMERAS = {
    "FrontLeft": ((1.184931, -0.332952, -1.203022), (1.5651, -0.0066, 1.5833)),
    "FrontRight": ((1.1822, 0.2966, -1.1991), (1.5732, 0.0010, 1.5581)),
    "SideLeft": ((1.224634, -0.449533, -1.123144), (1.5757, -0.0041, 0.1495)),
    "SideRight": ((1.242781, 0.410513, -1.127880), (1.5723, 0.0007, 2.9603)),
    "RearLeft": ((1.050033, -0.297993, -1.198604), (1.5569, 0.0133, -1.5919)),
    "RearRight": ((1.057758, 0.240826, -1.205434), (1.5546, -0.0017, -1.6049)),
}
SHORT = {"FL": "FrontLeft", "FR": "FrontRight", "SL": "SideLeft", "SR": "SideRight", "RL": "RearLeft", "RR": "RearRight"}
K_FIXTURE = {"FrontLeft": (820.0, 821.0, 8.1, 4.2), "FrontRight": (830.0, 829.0, 7.9, 3.8),
             "SideLeft": (700.0, 701.0, 8.0, 4.0), "SideRight": (705.0, 706.0, 8.2, 4.1),
             "RearLeft": (810.0, 810.0, 8.0, 4.0), "RearRight": (811.0, 811.0, 8.0, 4.0)}
IMAGE_SIZE = (16, 8)


def body_from_camera(name: str) -> np.ndarray:
    xyz, rpy = URDF_CAMERAS[name]
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()  # URDF: R = Rz(yaw) Ry(pitch) Rx(roll)
    T[:3, 3] = xyz
    return T


@dataclass
class FordFixture:
    root: Path
    date: str = "2017-08-04"
    vehicle: str = "V2"
    log: int = 1
    radius_m: float = 100.0
    speed_mps: float = 10.0
    duration_s: float = 6.0
    stop: tuple[float, float] | None = (3.0, 4.0)  # stationary between these times (s)
    pose_hz: int = 100
    gps_hz: int = 10
    image_hz: int = 20
    image_offset_us: int = 3300  # images are not on pose samples
    cam_jitter_us: dict = field(default_factory=lambda: {"FR": 3, "SL": -2, "SR": 1})
    record_latency_ns: int = 2_000_000  # bag record time = header stamp + 2 ms
    cameras: tuple[str, ...] = ("FL", "FR", "SL", "SR")
    t_start_s: float = 0.0  # shift along the same circle (another drive of the route)
    angle0: float = 0.0
    gps: bool = True
    image_topic: bool = True  # /image_front_left with header stamps = the FL image names

    @property
    def log_id(self) -> str:
        return f"{self.date}-{self.vehicle}-Log{self.log}"

    @property
    def log_dir(self) -> Path:
        return self.root / self.date / self.vehicle / f"Log{self.log}"

    @property
    def calib_dir(self) -> Path:
        return self.root / f"Calibration-{self.vehicle}" / self.vehicle

    @property
    def bag(self) -> Path:
        return self.log_dir / f"{self.log_id}.bag"

    def t0_us(self) -> int:
        return T0_US + int(self.t_start_s * 1e6) + (0 if self.date == "2017-08-04" else 10**12) + self.log * 10**10

    def moving_time(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        if self.stop is None:
            return t
        a, b = self.stop
        return np.minimum(t, a) + np.maximum(t - b, 0.0)

    def truth(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """map_from_body at times (s since the start): positions [N x 3], rotations [N x 3 x 3]."""
        th = self.angle0 + self.speed_mps / self.radius_m * self.moving_time(t_s)
        R = self.radius_m
        pos = np.stack([R * np.sin(th), R * (1 - np.cos(th)), np.full_like(th, -0.5)], axis=1)
        rot = Rotation.from_euler("z", th[:, None]).as_matrix()  # yaw about down: x north -> tangent
        return pos, rot

    def image_times_us(self) -> np.ndarray:
        n = int(self.duration_s * self.image_hz) - 1
        return self.t0_us() + self.image_offset_us + np.arange(n) * (1_000_000 // self.image_hz)

    # ------------------------------------------------------------------------------ writing

    def write(self, extra_image_us: list[int] = ()) -> FordFixture:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.write_calibration()
        self.write_bag()
        self.write_images(list(extra_image_us))
        return self

    def write_calibration(self) -> None:
        self.calib_dir.mkdir(parents=True, exist_ok=True)
        for name in URDF_CAMERAS:
            T = body_from_camera(name)
            qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()
            doc = {
                "header": {"seq": 0, "stamp": {"secs": 0, "nsecs": 0}, "frame_id": "body"},
                "child_frame_id": f"camera_{name}",
                "transform": {
                    "translation": {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3])},
                    "rotation": {"x": float(qx), "y": float(qy), "z": float(qz), "w": float(qw)},
                },
            }
            (self.calib_dir / f"camera{name}_body.yaml").write_text(yaml.safe_dump(doc))
            fx, fy, cx, cy = K_FIXTURE[name]
            intr = {
                "height": IMAGE_SIZE[1], "width": IMAGE_SIZE[0], "distortion_model": "plumb_bob",
                "D": [0.0] * 5,
                "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                "P": [fx + 1, 0.0, cx, 0.0, 0.0, fy + 1, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            }
            (self.calib_dir / f"camera{name}Intrinsics.yaml").write_text(yaml.safe_dump(intr))

    def write_bag(self) -> None:
        from rosbags.rosbag1 import Writer
        from rosbags.typesys import Stores, get_typestore

        ts = get_typestore(Stores.ROS1_NOETIC)
        T = ts.types
        Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
        P, Pt, Q = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
        PS = T["geometry_msgs/msg/PoseStamped"]
        Fix, St = T["sensor_msgs/msg/NavSatFix"], T["sensor_msgs/msg/NavSatStatus"]
        t0_ns = self.t0_us() * 1000

        def hdr(seq, t_ns, frame):
            return Header(seq=seq, stamp=Time(sec=int(t_ns // 10**9), nanosec=int(t_ns % 10**9)), frame_id=frame)

        if self.bag.exists():
            self.bag.unlink()
        msgs = []
        k = np.arange(int(self.duration_s * self.pose_hz) + 1)
        t_ns = t0_ns + k * (10**9 // self.pose_hz)
        pos, rot = self.truth((t_ns - t0_ns) / 1e9)
        quat = Rotation.from_matrix(rot).as_quat()
        for i in range(len(k)):
            m = PS(hdr(i, int(t_ns[i]), "map"), P(Pt(x=pos[i, 0], y=pos[i, 1], z=pos[i, 2]),
                                                 Q(x=quat[i, 0], y=quat[i, 1], z=quat[i, 2], w=quat[i, 3])))
            msgs.append(("/pose_ground_truth", "geometry_msgs/msg/PoseStamped", int(t_ns[i]) + self.record_latency_ns, m))
        if self.gps:
            kg = np.arange(int(self.duration_s * self.gps_hz) + 1)
            tg = t0_ns + kg * (10**9 // self.gps_hz)
            pg, _ = self.truth((tg - t0_ns) / 1e9)
            enu = np.stack([pg[:, 1], pg[:, 0], -pg[:, 2]], axis=1)
            lat, lon, h = enu_to_geodetic(enu, ORIGIN[0], ORIGIN[1], ORIGIN_ALT)
            for i in range(len(kg)):
                m = Fix(hdr(i, int(tg[i]), "gps"), St(status=0, service=1), float(lat[i]), float(lon[i]), float(h[i]),
                        np.zeros(9), 0)
                msgs.append(("/gps", "sensor_msgs/msg/NavSatFix", int(tg[i]) + self.record_latency_ns, m))
        if self.image_topic:
            Img = T["sensor_msgs/msg/Image"]
            for i, t_us in enumerate(self.image_times_us()):
                t = int(t_us) * 1000
                m = Img(hdr(i, t, "camera_front_left"), 2, 4, "mono8", 0, 4, np.zeros(8, np.uint8))
                msgs.append(("/image_front_left", "sensor_msgs/msg/Image", t + self.record_latency_ns, m))
        msgs.sort(key=lambda m: m[2])
        with Writer(self.bag) as w:
            conns = {}
            for topic, typ in {(m[0], m[1]) for m in msgs}:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            for topic, typ, t, m in msgs:
                w.write(conns[topic], t, ts.serialize_ros1(m, typ))

    def write_images(self, extra_us: list[int]) -> None:
        times = [int(t) for t in self.image_times_us()] + list(extra_us)
        rng = np.random.default_rng(self.log)
        for cam in self.cameras:
            d = self.log_dir / f"{self.log_id}-{cam}"
            d.mkdir(parents=True, exist_ok=True)
            for t in times:
                px = rng.integers(0, 255, (IMAGE_SIZE[1], IMAGE_SIZE[0]), dtype=np.uint8)
                Image.fromarray(px).save(d / f"{t + self.cam_jitter_us.get(cam, 0)}.png")
