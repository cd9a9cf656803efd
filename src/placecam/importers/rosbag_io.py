"""Read pose and GNSS topics from ROS1 bags with the pure-Python ``rosbags`` package (no ROS).

Times are returned as integer nanoseconds, either the message header stamp (``clock="header"``)
or the time the bag recorded the message (``clock="bag"``). Message types the bag defines but
the ROS1 Noetic type store lacks are registered from the bag's own definitions.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

log = logging.getLogger(__name__)

CLOCKS = ("header", "bag")


@dataclass
class PoseSeries:
    """A stamped pose topic: ``t_ns`` [N] sorted, ``position`` [N x 3], ``qvec`` [N x 4] (w, x, y, z)."""

    t_ns: np.ndarray
    position: np.ndarray
    qvec: np.ndarray
    frame_id: str = ""


@dataclass
class FixSeries:
    """A NavSatFix topic: ``t_ns`` [N] sorted, latitude/longitude (deg), altitude (m), status [N]."""

    t_ns: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    status: np.ndarray


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC)


def _open(bag: Path):
    from rosbags.rosbag1 import Reader

    if not Path(bag).is_file():
        raise InputError("ROS bag not found", bag)
    try:
        reader = Reader(bag)
        reader.open()
    except Exception as exc:
        raise InputError(f"could not open ROS1 bag: {exc}", bag) from exc
    return reader


def _connections(reader, bag: Path, topic: str, want_types: tuple[str, ...], typestore):
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = sorted({c.topic for c in reader.connections})
        raise InputError(
            f"topic {topic!r} is not in the bag (topics: {', '.join(have) or 'none'})", bag
        )
    for c in conns:
        if c.msgtype not in want_types:
            raise InputError(
                f"topic {topic!r} has type {c.msgtype}, expected {' or '.join(want_types)}", bag
            )
        if c.msgtype not in typestore.types and c.msgdef is not None:
            from rosbags.typesys import get_types_from_msg

            typestore.register(get_types_from_msg(c.msgdef.data, c.msgtype))
    return conns


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _pick_time(clock: str, header_ns: np.ndarray, bag_ns: np.ndarray, bag: Path, topic: str):
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {CLOCKS}, got {clock!r}")
    if clock == "header":
        if len(header_ns) and np.all(header_ns == 0):
            log.warning("%s: %s has no header stamps; using the bag's record times", bag, topic)
            return bag_ns
        return header_ns
    return bag_ns


def read_pose_topic(bag: str | Path, topic: str, clock: str = "header") -> PoseSeries:
    """All poses of a ``geometry_msgs/PoseStamped`` (or PoseWithCovarianceStamped) topic."""
    bag = Path(bag)
    ts = _typestore()
    reader = _open(bag)
    try:
        types = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")
        conns = _connections(reader, bag, topic, types, ts)
        hdr, rec, pos, quat = [], [], [], []
        frame_id = ""
        for conn, t, raw in reader.messages(connections=conns):
            try:
                msg = ts.deserialize_ros1(raw, conn.msgtype)
            except Exception as exc:
                raise InputError(f"could not decode a {conn.msgtype} message: {exc}", bag, f"{topic}@{t}") from exc
            p = msg.pose.pose if conn.msgtype.endswith("WithCovarianceStamped") else msg.pose
            hdr.append(_stamp_ns(msg.header))
            rec.append(int(t))
            frame_id = msg.header.frame_id
            pos.append((p.position.x, p.position.y, p.position.z))
            o = p.orientation
            quat.append((o.w, o.x, o.y, o.z))
    finally:
        reader.close()
    if not pos:
        raise InputError(f"topic {topic!r} has no messages", bag)
    t_ns = _pick_time(clock, np.asarray(hdr, np.int64), np.asarray(rec, np.int64), bag, topic)
    order = np.argsort(t_ns, kind="stable")
    t_ns = t_ns[order]
    position = np.asarray(pos, np.float64)[order]
    qvec = np.asarray(quat, np.float64)[order]
    norms = np.linalg.norm(qvec, axis=1)
    bad = ~np.isfinite(norms) | (norms < 1e-9) | ~np.isfinite(position).all(1)
    if bad.any():
        log.warning("%s: %s: dropping %d poses with invalid values", bag, topic, int(bad.sum()))
        t_ns, position, qvec, norms = t_ns[~bad], position[~bad], qvec[~bad], norms[~bad]
    # drop duplicate stamps (keep the first)
    keep = np.concatenate([[True], np.diff(t_ns) > 0])
    return PoseSeries(t_ns[keep], position[keep], qvec[keep] / norms[keep, None], frame_id)


def read_fix_topic(bag: str | Path, topic: str, clock: str = "header") -> FixSeries:
    """All fixes of a ``sensor_msgs/NavSatFix`` topic (including ones without a fix)."""
    bag = Path(bag)
    ts = _typestore()
    reader = _open(bag)
    try:
        conns = _connections(reader, bag, topic, ("sensor_msgs/msg/NavSatFix",), ts)
        hdr, rec, vals = [], [], []
        for conn, t, raw in reader.messages(connections=conns):
            try:
                msg = ts.deserialize_ros1(raw, conn.msgtype)
            except Exception as exc:
                raise InputError(f"could not decode a NavSatFix message: {exc}", bag, f"{topic}@{t}") from exc
            hdr.append(_stamp_ns(msg.header))
            rec.append(int(t))
            vals.append((msg.latitude, msg.longitude, msg.altitude, msg.status.status))
    finally:
        reader.close()
    arr = np.asarray(vals, np.float64).reshape(-1, 4)
    t_ns = _pick_time(clock, np.asarray(hdr, np.int64), np.asarray(rec, np.int64), bag, topic)
    order = np.argsort(t_ns, kind="stable")
    arr = arr[order]
    return FixSeries(t_ns[order], arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3].astype(np.int64))


def bag_topics(bag: str | Path) -> dict[str, str]:
    """Topic name -> message type of every connection in the bag."""
    reader = _open(Path(bag))
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()
