"""The messages the reader understands, what it makes of them, and any topic's messages as they are."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from objectmap.io.rosbag.errors import _READ_ERRORS, BagFormatError, BagMessageError
from objectmap.io.rosbag.storage import _describe_topics, _open_any_reader, _stream

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"


@dataclass(frozen=True)
class OdometrySource:
    """Where the robot's odometry comes from: an Odometry topic, or the
    ``odom_frame → base_frame`` transform on a TFMessage topic."""

    topic: str
    msgtype: str
    odom_frame: str
    base_frame: str


@dataclass(frozen=True)
class _Sample:
    """One odometry sample: base pose in the odometry frame at ``stamp``."""

    stamp: float
    x: float
    y: float
    theta: float


def _stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def read_messages(path: str | Path, topic: str) -> Iterator[tuple[float, object]]:
    """Yield ``(stamp, message)`` for every message on ``topic``, in receive order.

    ``stamp`` is the header stamp (s) when the message has a non-zero one, else
    the bag's receive time. ``leg_tracker/msg/Person`` on
    ``/ground_truth_people_tracks`` has no header: its receive time falls
    within 10 ms of the header stamp of the scan it annotates (measured on
    general_tracking_moving_1.bag, where scans are 133 ms apart), so match
    annotations to the nearest scan stamp. ``message.pose.position`` is the
    person in the laser frame, ``message.id`` the person.
    A message that cannot be decoded raises :class:`BagMessageError`.
    """
    _, reader = _open_any_reader(path)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise BagFormatError(str(path), f"no topic {topic!r} in the bag; topics: {_describe_topics(reader)}")
        for conn, t_ns, raw, index in _stream(reader, str(path), conns):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except _READ_ERRORS as err:
                raise BagMessageError(str(path), f"cannot decode {conn.msgtype}: {err}", f"{topic}#{index}") from err
            header = getattr(msg, "header", None)
            stamp = _stamp(header) if hasattr(header, "stamp") else 0.0
            yield (stamp if stamp > 0.0 else t_ns * 1e-9), msg
    finally:
        reader.close()
