"""Frames of unsynchronized cameras: the images taken within a time tolerance as one frame.

kapture gives every image its own timestamp. Cameras that are triggered together share one,
and a frame (:class:`Frame`) is one timestamp of ``records_camera.txt``. Cameras that are
triggered in turn record each image at its own time, so each of those frames holds one
camera's image and nothing compares or combines the cameras. :func:`group_frames` puts
together the frames whose timestamps lie within ``tolerance_us`` of a group's first (its
**reference**) timestamp, one image per camera, as one frame at the reference timestamp:

- ``images``, ``cam_from_world``: every camera's image and its own ground truth (at its time);
- ``image_timestamps``: every camera's own capture time (left empty when all are at the
  reference time, so synchronized data is unchanged);
- ``rig_from_world``: the rig at the reference time, from the rig trajectory or interpolated
  between its neighbouring poses (rotation slerp, position lerp);
- ``image_rig_from_world``: the rig at each camera's capture time, the same way (the vehicle
  motion that generalized PnP compensates; empty without a rig trajectory);
- ``gnss``: the reference frame's fix.

The rig trajectory is the dataset's rig poses at the timestamps of its camera records (as
:func:`placecam.data.kapture_io.read_traverse` reads them: the poses of trajectories.txt there,
or, for a trajectory on a clock of its own, interpolated to them with :func:`interpolate_pose`);
a time outside its first and last pose is not extrapolated. A tolerance of 0 returns the
traverse as it is.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..utils.geometry import Pose
from ..utils.validate import positive
from .dataset import Frame, Traverse


class RigTrajectory:
    """The rig poses of a traverse in time, and the pose at any time between two of them."""

    def __init__(self, times: np.ndarray, rig_from_world: list[Pose]):
        order = np.argsort(times, kind="stable")
        self.times = np.asarray(times, dtype=np.int64)[order]
        self.poses = [rig_from_world[i] for i in order]

    @classmethod
    def of(cls, frames: list[Frame]) -> RigTrajectory:
        """The rig poses of ``frames`` (those that have one)."""
        have = [f for f in frames if f.rig_from_world is not None]
        return cls(np.array([f.timestamp for f in have], dtype=np.int64),
                   [f.rig_from_world for f in have])

    def at(self, t: int) -> Pose | None:
        """``rig_from_world`` at time ``t``: the trajectory's pose there, else interpolated
        between the neighbouring poses (slerp of the rotation, lerp of the rig's position in
        the world); None outside the trajectory."""
        if not len(self.times) or t < self.times[0] or t > self.times[-1]:
            return None
        k = int(np.searchsorted(self.times, t))
        if self.times[k] == t:
            return self.poses[k]
        return interpolate_pose(self.poses[k - 1], self.poses[k],
                                (t - self.times[k - 1]) / (self.times[k] - self.times[k - 1]))


def interpolate_pose(a: Pose, b: Pose, w: float) -> Pose:
    """The ``x_from_world`` pose a fraction ``w`` (0: ``a``, 1: ``b``) of the way from ``a``
    to ``b``: the rotation slerped, the origin of ``x`` moved on the straight line between."""
    from scipy.spatial.transform import Rotation, Slerp

    wa, wb = a.inverse(), b.inverse()  # world_from_x: its translation is x's origin
    rots = Rotation.from_matrix(np.stack([wa.R, wb.R]))
    R = Slerp([0.0, 1.0], rots)([float(w)]).as_matrix()[0]
    c = (1.0 - w) * wa.tvec + w * wb.tvec
    return Pose.from_Rt(R, c).inverse()


def _groups(frames: list[Frame], tolerance_us: int) -> list[list[Frame]]:
    """Frames in time order, cut into groups: a frame joins the open group when it lies within
    the tolerance of the group's first timestamp and none of its cameras is in the group."""
    groups: list[list[Frame]] = []
    cams: set[str] = set()
    for fr in sorted(frames, key=lambda f: f.timestamp):
        if groups and fr.timestamp - groups[-1][0].timestamp <= tolerance_us \
                and not cams & set(fr.images):
            groups[-1].append(fr)
            cams |= set(fr.images)
        else:
            groups.append([fr])
            cams = set(fr.images)
    return groups


def _merge(group: list[Frame], traj: RigTrajectory) -> Frame:
    """One frame of a group at the first frame's timestamp (see the module docstring)."""
    ref = group[0]
    if len(group) == 1:
        return ref
    out = Frame(timestamp=ref.timestamp, images={}, gnss=ref.gnss)
    for fr in group:
        out.images.update(fr.images)
        out.cam_from_world.update((c, p) for c, p in fr.cam_from_world.items() if c in fr.images)
        for c in fr.images:
            out.image_timestamps[c] = fr.timestamp
            rig = fr.rig_from_world if fr.rig_from_world is not None else traj.at(fr.timestamp)
            if rig is not None:
                out.image_rig_from_world[c] = rig
    out.rig_from_world = ref.rig_from_world if ref.rig_from_world is not None else \
        traj.at(ref.timestamp)
    return out


def group_frames(traverse: Traverse, tolerance_us: int,
                 option: str = "time_tolerance_us") -> Traverse:
    """The traverse with the frames of unsynchronized cameras grouped: the frames within
    ``tolerance_us`` (microseconds, kapture's timestamps) of a group's first timestamp, with
    cameras not yet in the group, become one frame at that timestamp (see the module
    docstring). ``tolerance_us = 0`` returns ``traverse`` itself; a negative or fractional
    one is an error naming ``option``."""
    tolerance_us = positive(tolerance_us, option, integer=True, allow_zero=True)
    if tolerance_us == 0:
        return traverse
    traj = RigTrajectory.of(traverse.frames)
    frames = [_merge(g, traj) for g in _groups(traverse.frames, tolerance_us)]
    return replace(traverse, frames=frames)


def rig_motion(frame: Frame) -> dict[str, Pose]:
    """Per camera taken at another time than the frame's timestamp, the rig's motion from the
    reference time to the camera's time, ``rig(t_c)_from_rig(t_ref)`` (from the rig
    trajectory); cameras whose rig pose at either time is unknown are left out."""
    ref = frame.rig_from_world
    if ref is None:
        return {}
    world_from_ref = ref.inverse()
    return {c: frame.image_rig_from_world[c] * world_from_ref
            for c, t in frame.image_timestamps.items()
            if t != frame.timestamp and c in frame.image_rig_from_world}
