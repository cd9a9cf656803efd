"""Ford AV calibration files: camera extrinsics (TransformStamped YAML) and intrinsics (K, P).

Layout (Ford/AVData ``ford_demo/scripts/extrinsics_broadcast.sh`` and its readers):
``camera<Name>_body.yaml`` holds ``header.frame_id`` (the parent, ``body``), ``child_frame_id``,
``transform.translation.{x,y,z}`` and ``transform.rotation.{x,y,z,w}``; it is published with
``static_transform_publisher`` as the child's pose in the parent, i.e. ``body_from_camera``
(x_body = R x_cam + t). ``camera<Name>Intrinsics.yaml`` holds a flattened 3x3 ``K`` and a 3x4 ``P``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..utils.geometry import Pose

# placecam camera name -> Ford's camera name in the calibration file names
FORD_CAMERA_NAMES = {
    "FL": "FrontLeft",
    "FR": "FrontRight",
    "SL": "SideLeft",
    "SR": "SideRight",
    "RL": "RearLeft",
    "RR": "RearRight",
}

EXTRINSICS_PATTERN = "camera{name}_body.yaml"
INTRINSICS_PATTERN = "camera{name}Intrinsics.yaml"


def _load_yaml(path: Path) -> dict:
    import yaml

    if not path.is_file():
        raise InputError("calibration file not found", path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except Exception as exc:
        raise InputError(f"not a readable YAML file: {exc}", path) from exc
    if not isinstance(data, dict):
        raise InputError("expected a YAML mapping", path)
    return data


def _field(data: dict, path: Path, *keys: str):
    cur = data
    for k in keys:
        if not isinstance(cur, dict) or k not in cur:
            raise InputError(f"missing field {'.'.join(keys)}", path)
        cur = cur[k]
    try:
        return float(cur)
    except (TypeError, ValueError) as exc:
        raise InputError(f"field {'.'.join(keys)} is not a number: {cur!r}", path) from exc


def read_extrinsics(
    path: str | Path, parent_frame: str | None = "body", direction: str = "parent_from_child"
) -> Pose:
    """``body_from_camera`` from a TransformStamped YAML file.

    ``direction="parent_from_child"`` (ROS tf semantics, the default) reads the transform as the
    child's pose in the parent frame; ``"child_from_parent"`` inverts it. When the file names a
    parent frame (``header.frame_id``) it must equal ``parent_frame`` (skip with None).
    """
    path = Path(path)
    data = _load_yaml(path)
    t = [_field(data, path, "transform", "translation", k) for k in "xyz"]
    q = [_field(data, path, "transform", "rotation", k) for k in "xyzw"]
    qvec = np.array([q[3], q[0], q[1], q[2]])
    if not np.isfinite(qvec).all() or np.linalg.norm(qvec) < 1e-9:
        raise InputError(f"invalid rotation quaternion {q}", path)
    frame = (data.get("header") or {}).get("frame_id") if isinstance(data.get("header"), dict) else None
    if parent_frame is not None and frame not in (None, "") and str(frame).strip("/") != parent_frame:
        raise InputError(
            f"transform parent frame is {frame!r}, expected {parent_frame!r}", path
        )
    pose = Pose(qvec, np.array(t))
    if direction == "parent_from_child":
        return pose
    if direction == "child_from_parent":
        return pose.inverse()
    raise ValueError(f"direction must be parent_from_child or child_from_parent, got {direction!r}")


def read_intrinsics(path: str | Path, key: str = "K") -> np.ndarray:
    """PINHOLE parameters ``[fx, fy, cx, cy]`` from the flattened ``K`` (3x3) or ``P`` (3x4)."""
    path = Path(path)
    data = _load_yaml(path)
    if key not in data:
        raise InputError(f"missing field {key}", path)
    raw = data[key]
    if isinstance(raw, dict) and "data" in raw:  # OpenCV/ROS camera_info style {rows, cols, data}
        raw = raw["data"]
    try:
        vals = np.asarray(raw, dtype=np.float64).ravel()
    except (TypeError, ValueError) as exc:
        raise InputError(f"field {key} is not a list of numbers", path) from exc
    want = {"K": 9, "P": 12}.get(key, len(vals))
    if len(vals) != want:
        raise InputError(f"field {key} has {len(vals)} values, expected {want}", path)
    M = vals.reshape(3, -1)
    fx, fy, cx, cy = M[0, 0], M[1, 1], M[0, 2], M[1, 2]
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise InputError(f"{key} has invalid focal lengths ({fx}, {fy})", path)
    if abs(M[0, 1]) > 1e-6 * fx:
        raise InputError(f"{key} has a skew term ({M[0, 1]}); PINHOLE cannot represent it", path)
    return np.array([fx, fy, cx, cy])


def find_calibration_dir(candidates: list[Path], cameras: list[str]) -> Path:
    """The first candidate folder holding the extrinsics of every requested camera."""
    names = [EXTRINSICS_PATTERN.format(name=FORD_CAMERA_NAMES.get(c, c)) for c in cameras]
    for d in candidates:
        if d.is_dir() and all((d / n).is_file() for n in names):
            return d
    tried = ", ".join(str(c) for c in candidates)
    raise InputError(
        f"no calibration folder with {', '.join(names)} (tried: {tried}); pass --calib",
        candidates[0] if candidates else None,
    )
