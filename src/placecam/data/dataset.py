"""The in-memory model of a traverse: cameras, rig, frames with poses, images and GNSS priors."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..utils.geometry import Pose

# Number of intrinsic parameters of each COLMAP camera model (without width and height).
CAMERA_MODEL_NUM_PARAMS = {
    "SIMPLE_PINHOLE": 3,
    "PINHOLE": 4,
    "SIMPLE_RADIAL": 4,
    "RADIAL": 5,
    "OPENCV": 8,
    "OPENCV_FISHEYE": 8,
    "FULL_OPENCV": 12,
}


@dataclass
class Camera:
    """A camera's intrinsics in COLMAP's model naming (``params`` without width/height)."""

    name: str
    model: str
    width: int
    height: int
    params: np.ndarray

    def __post_init__(self) -> None:
        self.params = np.asarray(self.params, dtype=np.float64)
        want = CAMERA_MODEL_NUM_PARAMS.get(self.model)
        if want is None:
            raise ValueError(f"camera {self.name}: unsupported camera model {self.model!r}")
        if len(self.params) != want:
            raise ValueError(
                f"camera {self.name}: model {self.model} takes {want} parameters, got {len(self.params)}"
            )

    def to_pycolmap(self, camera_id: int = 1):
        """The camera as a ``pycolmap.Camera``."""
        import pycolmap

        return pycolmap.Camera(
            model=self.model,
            width=int(self.width),
            height=int(self.height),
            params=self.params.tolist(),
            camera_id=camera_id,
        )

    def to_poselib(self) -> dict:
        """The camera as PoseLib's camera dictionary."""
        return {
            "model": self.model,
            "width": int(self.width),
            "height": int(self.height),
            "params": self.params.tolist(),
        }


@dataclass
class Frame:
    """One timestamp of a traverse.

    ``cam_from_world`` holds the ground-truth (or mapping) pose of each camera with an image;
    ``rig_from_world`` is set when the dataset has a rig trajectory. ``images`` maps camera
    name to the image path relative to the traverse's image folder. ``gnss`` is the coarse
    prior position in the dataset's local metric frame, or None (no fix).
    """

    timestamp: int
    images: dict[str, str]
    cam_from_world: dict[str, Pose] = field(default_factory=dict)
    rig_from_world: Pose | None = None
    gnss: np.ndarray | None = None


@dataclass
class Traverse:
    """A kapture dataset in memory: one drive along the route."""

    name: str
    root: Path
    cameras: dict[str, Camera]
    frames: list[Frame]
    cam_from_rig: dict[str, Pose] = field(default_factory=dict)
    rig_id: str | None = None

    @property
    def image_dir(self) -> Path:
        return Path(self.root) / "sensors" / "records_data"

    def image_path(self, frame: Frame, camera: str) -> Path:
        return self.image_dir / frame.images[camera]

    @property
    def camera_names(self) -> list[str]:
        return sorted(self.cameras)

    def has_ground_truth(self) -> bool:
        return any(f.cam_from_world or f.rig_from_world is not None for f in self.frames)

    def frame_positions(self) -> np.ndarray:
        """Ground-truth position per frame [N x 3]: the rig origin, else the mean camera centre."""
        out = np.full((len(self.frames), 3), np.nan)
        for i, f in enumerate(self.frames):
            if f.rig_from_world is not None:
                out[i] = f.rig_from_world.center
            elif f.cam_from_world:
                out[i] = np.mean([p.center for p in f.cam_from_world.values()], axis=0)
        return out

    def gnss_positions(self) -> np.ndarray:
        """GNSS prior per frame [N x 3], NaN where there is no fix."""
        out = np.full((len(self.frames), 3), np.nan)
        for i, f in enumerate(self.frames):
            if f.gnss is not None:
                out[i] = f.gnss
        return out

    def frame_by_timestamp(self) -> dict[int, Frame]:
        return {f.timestamp: f for f in self.frames}
