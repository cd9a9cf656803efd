"""The four-camera rig (the paper's FL, FR, SL, SR subset) and its slightly-off calibration.

Rig frame: x forward, y left, z up, origin on the vehicle's roof centre line, RIG_HEIGHT_M
above the road. Camera frame (COLMAP / kapture): x right, y down, z along the optical axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..data.dataset import Camera
from ..errors import InputError
from ..utils.geometry import Pose

RIG_ID = "rig"
RIG_HEIGHT_M = 1.6
CAMERA_NAMES = ("FL", "FR", "SL", "SR")

# name: (position in rig x, y, z [m], yaw [deg, + = left], pitch [deg, + = up])
MOUNTS: dict[str, tuple[tuple[float, float, float], float, float]] = {
    "FL": ((1.20, 0.25, 0.00), 10.0, -3.0),
    "FR": ((1.20, -0.25, 0.00), -10.0, -3.0),
    "SL": ((0.40, 0.75, -0.10), 90.0, -5.0),
    "SR": ((0.40, -0.75, -0.10), -90.0, -5.0),
}

# The rig calibration written to rigs.txt differs from the true mounting by about this much
# (standard deviation per axis), as a real extrinsic calibration does.
CALIB_ROT_SIGMA_DEG = 0.15
CALIB_POS_SIGMA_M = 0.01
# Unsynchronized capture (the time-offset ablation, docs/sensitivity.md): with an offset of d
# ms, camera k of CAMERA_NAMES (FL, FR, SL, SR) captures at t + k d after the frame's trigger
# t; 0 (every camera at t) is the world's default.


def cam_from_rig(position, yaw_deg: float, pitch_deg: float) -> Pose:
    """The pose of a camera looking along (yaw, pitch) from ``position`` in the rig frame."""
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    fwd = np.array([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), np.sin(p)])
    right = np.array([np.sin(y), -np.cos(y), 0.0])
    down = np.cross(fwd, right)
    R_rig_from_cam = np.stack([right, down, fwd], 1)
    R = R_rig_from_cam.T
    return Pose.from_Rt(R, -R @ np.asarray(position, np.float64))


@dataclass
class Rig:
    cameras: dict[str, Camera]
    true_cam_from_rig: dict[str, Pose]
    calib_cam_from_rig: dict[str, Pose]
    # camera -> capture time after the frame's trigger (microseconds); empty: all at the trigger
    capture_offset_us: dict[str, int] = field(default_factory=dict)

    def offset_us(self, camera: str) -> int:
        """When ``camera`` captures, in microseconds after the frame's trigger."""
        return int(self.capture_offset_us.get(camera, 0))


def capture_offsets_us(offset_ms: float) -> dict[str, int]:
    """Camera -> capture offset (us) of the pattern above; empty for 0 (synchronized)."""
    if not (0.0 <= float(offset_ms) <= 1000.0):
        raise InputError(f"must be between 0 and 1000 ms, got {offset_ms!r}", "capture_offset_ms")
    if float(offset_ms) == 0.0:
        return {}
    return {c: int(round(k * float(offset_ms) * 1000.0)) for k, c in enumerate(CAMERA_NAMES)}


def small_rotation(rng: np.random.Generator, sigma_deg: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(rng.normal(0, sigma_deg, 3))).as_matrix()


def make_rig(seed: int, width: int = 640, height: int = 480, hfov_deg: float = 65.0,
             capture_offset_ms: float = 0.0) -> Rig:
    f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    rng = np.random.default_rng([seed, 3])
    cams, true, calib = {}, {}, {}
    for name in CAMERA_NAMES:
        pos, yaw, pitch = MOUNTS[name]
        cams[name] = Camera(name, "PINHOLE", width, height, np.array([f, f, width / 2, height / 2]))
        true[name] = cam_from_rig(pos, yaw, pitch)
        dR = small_rotation(rng, CALIB_ROT_SIGMA_DEG)
        dt = rng.normal(0, CALIB_POS_SIGMA_M, 3)
        calib[name] = Pose.from_Rt(dR @ true[name].R, dR @ true[name].tvec + dt)
    return Rig(cams, true, calib, capture_offsets_us(capture_offset_ms))
