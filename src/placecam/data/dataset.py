"""The in-memory model of a traverse: cameras, rig, frames with poses, images and GNSS priors."""

from __future__ import annotations

import functools
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..utils.geometry import Pose


@dataclass(frozen=True)
class CameraModel:
    """A COLMAP camera model: its parameter count and where its focal lengths and principal
    point sit among the parameters (``params`` without width/height)."""

    name: str
    model_id: int
    num_params: int
    focal_idxs: tuple[int, ...]
    principal_point_idxs: tuple[int, ...]


@functools.cache
def camera_models() -> dict[str, CameraModel]:
    """Every camera model of the installed pycolmap that has a focal length, in COLMAP's model
    id order (SIMPLE_PINHOLE, PINHOLE, ..., FULL_OPENCV, FOV, ..., EUCM). Spherical models
    without one (EQUIRECTANGULAR) are left out: PnP, GPnP and the epipolar checks need one."""
    import pycolmap

    out = {}
    for name, mid in sorted(pycolmap.CameraModelId.__members__.items(), key=lambda kv: int(kv[1])):
        if int(mid) < 0:  # INVALID
            continue
        cam = pycolmap.Camera.create_from_model_id(0, mid, 1.0, 2, 2)
        if len(cam.focal_length_idxs()):
            out[name] = CameraModel(name, int(mid), len(cam.params),
                                    tuple(int(i) for i in cam.focal_length_idxs()),
                                    tuple(int(i) for i in cam.principal_point_idxs()))
    return out


class _NumParams(Mapping[str, int]):
    """Model name -> number of intrinsic parameters, read from pycolmap on first use (so that
    importing this module stays cheap)."""

    def __getitem__(self, model: str) -> int:
        return camera_models()[model].num_params

    def __iter__(self) -> Iterator[str]:
        return iter(camera_models())

    def __len__(self) -> int:
        return len(camera_models())

    def __repr__(self) -> str:
        return repr(dict(self))


# Number of intrinsic parameters of each supported COLMAP camera model (without width and height).
CAMERA_MODEL_NUM_PARAMS: Mapping[str, int] = _NumParams()


@dataclass
class Camera:
    """A camera's intrinsics in COLMAP's model naming (``params`` without width/height): any
    model of :func:`camera_models`, its distortion included."""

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

    @property
    def focal_length(self) -> float:
        """The mean focal length in pixels (the scale of a pixel threshold in normalized units)."""
        return float(np.mean(self.params[list(camera_models()[self.model].focal_idxs)]))

    def pinhole(self) -> Camera:
        """The PINHOLE camera with this camera's focal lengths and principal point, no
        distortion (the camera of its undistorted, normalized keypoints scaled back to pixels)."""
        m = camera_models()[self.model]
        f = self.params[list(m.focal_idxs)]
        fx, fy = (f[0], f[0]) if len(f) == 1 else (f[0], f[1])
        cx, cy = self.params[list(m.principal_point_idxs)]
        return Camera(self.name, "PINHOLE", self.width, self.height, [fx, fy, cx, cy])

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
        """The camera as PoseLib's camera dictionary (PoseLib 2.0.5 implements only
        SIMPLE_PINHOLE..FULL_OPENCV: see ``localization.pnp`` for the others)."""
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

    A frame of unsynchronized cameras (:func:`placecam.data.time_groups.group_frames`) holds
    images taken at several times: ``image_timestamps`` gives each camera's own capture time
    (empty: every image at ``timestamp``), ``cam_from_world`` each camera's pose at its own
    time, ``rig_from_world`` the rig at ``timestamp``, and ``image_rig_from_world`` the rig
    at each camera's capture time where the rig trajectory gives it (at that time or
    interpolated between its neighbours; empty for synchronized images).
    """

    timestamp: int
    images: dict[str, str]
    cam_from_world: dict[str, Pose] = field(default_factory=dict)
    rig_from_world: Pose | None = None
    gnss: np.ndarray | None = None
    image_timestamps: dict[str, int] = field(default_factory=dict)
    image_rig_from_world: dict[str, Pose] = field(default_factory=dict)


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
