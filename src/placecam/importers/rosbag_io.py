"""Read pose and GNSS topics from ROS1 bags with the pure-Python ``rosbags`` package (no ROS).

Times are returned as integer nanoseconds, either the message header stamp (``clock="header"``)
or the time the bag recorded the message (``clock="bag"``). Message types the bag defines but
the ROS1 Noetic type store lacks are registered from the bag's own definitions.
"""

from __future__ import annotations

import hashlib
import logging
import os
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


POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")
FIX_TYPES = ("sensor_msgs/msg/NavSatFix",)


def read_bag(
    bag: str | Path,
    pose_topic: str,
    fix_topic: str | None = None,
    pose_clock: str = "header",
    fix_clock: str = "header",
) -> tuple[PoseSeries, FixSeries | None]:
    """Poses of ``pose_topic`` (PoseStamped or PoseWithCovarianceStamped) and NavSatFix fixes of
    ``fix_topic`` in one pass over the bag (a Ford AV bag is tens of GB)."""
    bag = Path(bag)
    ts = _typestore()
    reader = _open(bag)
    try:
        pconns = _connections(reader, bag, pose_topic, POSE_TYPES, ts)
        fconns = _connections(reader, bag, fix_topic, FIX_TYPES, ts) if fix_topic else []
        pose_ids = {c.id for c in pconns}
        p_hdr, p_rec, pos, quat = [], [], [], []
        f_hdr, f_rec, fix = [], [], []
        frame_id = ""
        for conn, t, raw in reader.messages(connections=[*pconns, *fconns]):
            try:
                msg = ts.deserialize_ros1(raw, conn.msgtype)
            except Exception as exc:
                raise InputError(f"could not decode a {conn.msgtype} message: {exc}", bag, f"{conn.topic}@{t}") from exc
            if conn.id in pose_ids:
                p = msg.pose.pose if conn.msgtype.endswith("WithCovarianceStamped") else msg.pose
                p_hdr.append(_stamp_ns(msg.header))
                p_rec.append(int(t))
                frame_id = msg.header.frame_id
                pos.append((p.position.x, p.position.y, p.position.z))
                o = p.orientation
                quat.append((o.w, o.x, o.y, o.z))
            else:
                f_hdr.append(_stamp_ns(msg.header))
                f_rec.append(int(t))
                fix.append((msg.latitude, msg.longitude, msg.altitude, msg.status.status))
    finally:
        reader.close()
    if not pos:
        raise InputError(f"topic {pose_topic!r} has no messages", bag)
    t_ns = _pick_time(pose_clock, np.asarray(p_hdr, np.int64), np.asarray(p_rec, np.int64), bag, pose_topic)
    order = np.argsort(t_ns, kind="stable")
    t_ns = t_ns[order]
    position = np.asarray(pos, np.float64)[order]
    qvec = np.asarray(quat, np.float64)[order]
    norms = np.linalg.norm(qvec, axis=1)
    bad = ~np.isfinite(norms) | (norms < 1e-9) | ~np.isfinite(position).all(1)
    if bad.any():
        log.warning("%s: %s: dropping %d poses with invalid values", bag, pose_topic, int(bad.sum()))
        t_ns, position, qvec, norms = t_ns[~bad], position[~bad], qvec[~bad], norms[~bad]
    keep = np.concatenate([[True], np.diff(t_ns) > 0])  # duplicate stamps: keep the first
    poses = PoseSeries(t_ns[keep], position[keep], qvec[keep] / norms[keep, None], frame_id)
    fixes = None
    if fix_topic:
        arr = np.asarray(fix, np.float64).reshape(-1, 4)
        tf = _pick_time(fix_clock, np.asarray(f_hdr, np.int64), np.asarray(f_rec, np.int64), bag, fix_topic)
        o = np.argsort(tf, kind="stable")
        arr = arr[o]
        fixes = FixSeries(tf[o], arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3].astype(np.int64))
    return poses, fixes


def read_pose_topic(bag: str | Path, topic: str, clock: str = "header") -> PoseSeries:
    """All poses of a ``geometry_msgs/PoseStamped`` (or PoseWithCovarianceStamped) topic."""
    return read_bag(bag, topic, None, pose_clock=clock)[0]


def read_fix_topic(bag: str | Path, topic: str, clock: str = "header") -> FixSeries:
    """All fixes of a ``sensor_msgs/NavSatFix`` topic (including ones without a fix)."""
    bag = Path(bag)
    ts = _typestore()
    reader = _open(bag)
    try:
        conns = _connections(reader, bag, topic, FIX_TYPES, ts)
        hdr, rec, vals = [], [], []
        for conn, t, raw in reader.messages(connections=conns):
            msg = ts.deserialize_ros1(raw, conn.msgtype)
            hdr.append(_stamp_ns(msg.header))
            rec.append(int(t))
            vals.append((msg.latitude, msg.longitude, msg.altitude, msg.status.status))
    finally:
        reader.close()
    arr = np.asarray(vals, np.float64).reshape(-1, 4)
    t_ns = _pick_time(clock, np.asarray(hdr, np.int64), np.asarray(rec, np.int64), bag, topic)
    o = np.argsort(t_ns, kind="stable")
    arr = arr[o]
    return FixSeries(t_ns[o], arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3].astype(np.int64))


def concat_poses(series: list[PoseSeries]) -> PoseSeries:
    """Poses of several bags (a split log) in time order."""
    t = np.concatenate([s.t_ns for s in series])
    o = np.argsort(t, kind="stable")
    return PoseSeries(t[o], np.concatenate([s.position for s in series])[o],
                      np.concatenate([s.qvec for s in series])[o], series[0].frame_id)


def concat_fixes(series: list[FixSeries]) -> FixSeries:
    """Fixes of several bags in time order."""
    t = np.concatenate([s.t_ns for s in series])
    o = np.argsort(t, kind="stable")
    return FixSeries(t[o], *(np.concatenate([getattr(s, k) for s in series])[o] for k in ("lat", "lon", "alt", "status")))


def read_bag_cached(
    bag: str | Path, pose_topic: str, fix_topic: str | None, pose_clock: str, fix_clock: str,
    cache_dir: str | Path | None = None,
) -> tuple[PoseSeries, FixSeries | None]:
    """:func:`read_bag`, with the arrays kept in ``cache_dir`` (keyed by the bag's path, size,
    modification time, topics and clocks) so that a resumed import does not read the bag again."""
    if cache_dir is None:
        return read_bag(bag, pose_topic, fix_topic, pose_clock, fix_clock)
    bag = Path(bag)
    st = bag.stat() if bag.is_file() else None
    key = f"{bag.resolve()}|{st.st_size if st else 0}|{st.st_mtime_ns if st else 0}|{pose_topic}|{fix_topic}|{pose_clock}|{fix_clock}"
    path = Path(cache_dir) / f"{bag.stem}-{hashlib.sha1(key.encode()).hexdigest()[:12]}.npz"
    if path.is_file():
        try:
            z = np.load(path, allow_pickle=False)
            poses = PoseSeries(z["p_t"], z["p_pos"], z["p_q"], str(z["p_frame"]))
            fixes = FixSeries(z["f_t"], z["f_lat"], z["f_lon"], z["f_alt"], z["f_status"]) if fix_topic else None
            return poses, fixes
        except Exception:  # a damaged cache is just re-read
            log.warning("%s: unreadable cache, reading the bag again", path)
    poses, fixes = read_bag(bag, pose_topic, fix_topic, pose_clock, fix_clock)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    empty = np.zeros(0)
    np.savez(tmp, p_t=poses.t_ns, p_pos=poses.position, p_q=poses.qvec, p_frame=np.array(poses.frame_id),
             f_t=fixes.t_ns if fixes else empty.astype(np.int64), f_lat=fixes.lat if fixes else empty,
             f_lon=fixes.lon if fixes else empty, f_alt=fixes.alt if fixes else empty,
             f_status=fixes.status if fixes else empty.astype(np.int64))
    os.replace(tmp, path)
    return poses, fixes


def bag_topics(bag: str | Path) -> dict[str, str]:
    """Topic name -> message type of every connection in the bag."""
    reader = _open(Path(bag))
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def header_stamps(bag: str | Path, topic: str, limit: int | None = 200) -> tuple[np.ndarray, np.ndarray]:
    """Header stamps and record times (ns) of the first ``limit`` messages of any stamped topic.

    Only the first 12 bytes of each message are decoded (a ROS1 ``std_msgs/Header`` starts with
    ``uint32 seq, uint32 secs, uint32 nsecs``), so image topics are cheap to inspect.
    """
    import struct

    bag = Path(bag)
    reader = _open(bag)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            have = sorted({c.topic for c in reader.connections})
            raise InputError(f"topic {topic!r} is not in the bag (topics: {', '.join(have) or 'none'})", bag)
        hdr, rec = [], []
        for _, t, raw in reader.messages(connections=conns):
            _, secs, nsecs = struct.unpack_from("<III", raw, 0)
            hdr.append(secs * 1_000_000_000 + nsecs)
            rec.append(int(t))
            if limit is not None and len(hdr) >= limit:
                break
    finally:
        reader.close()
    return np.asarray(hdr, np.int64), np.asarray(rec, np.int64)
