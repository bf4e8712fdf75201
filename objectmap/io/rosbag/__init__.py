"""Laser scans and odometry from ROS bags.

Reads ROS1 ``.bag`` files and ROS2 bags (a folder holding ``metadata.yaml``
and ``.db3`` (sqlite3) or ``.mcap`` storage, or a lone ``.db3``/``.mcap``
file) through ``rosbags.highlevel.AnyReader``; no ROS installation is needed.
ROS1 bags carry the full text definition of every message type in their
connection records, and AnyReader registers those definitions in its
typestore, so custom types (``leg_tracker/msg/Person``) deserialize like
standard ones. ROS2 bags without embedded definitions fall back to the ROS2
Humble typestore.

What a scan becomes
-------------------
A ``sensor_msgs/msg/LaserScan`` becomes a :class:`~objectmap.types.Scan` whose
beam ``i`` points along ``angle_min + i·angle_increment`` and whose stamp is
the header stamp (``sec + nanosec·1e-9``). Each reading is classified as ROS
REP 117 prescribes (the classification itself is
:meth:`Scan.from_ranges`):

* a finite ``r`` with ``min_range < r < range_max`` is a return (``valid``);
* ``r ≥ range_max`` (within 1 mm) or ``+inf`` means the beam saw nothing in
  range (``no_return``): evidence of free space, never of an obstacle;
* ``0`` (what many drivers write for "no measurement"), negative values,
  ``NaN`` (an error), ``-inf`` (too close to measure) and anything at or below
  ``min_range`` are neither, and are ignored downstream. Zeros must never be
  taken for returns: in the leg_tracker bags ~5 % of the beams are 0.

``min_range`` is applied on top of the driver's ``range_min`` (the larger
wins), which drops echoes from the robot's own body and dust on the window.
``max_range`` overrides ``range_max``: readings at or beyond it become
no-return, i.e. free space up to ``max_range`` along that beam.

Odometry at the scan stamps
---------------------------
A robot publishes its dead-reckoned pose either as ``nav_msgs/msg/Odometry``
messages or as the ``odom → base_link`` transform on ``/tf``, at its own rate
and never exactly at a scan's stamp. The pose at a scan stamp ``t`` is
interpolated between the samples ``(t₀, x₀, y₀, θ₀)`` and ``(t₁, x₁, y₁, θ₁)``
that bracket it, with ``f = (t − t₀)/(t₁ − t₀)``::

    x = x₀ + f·(x₁ − x₀)      y = y₀ + f·(y₁ − y₀)
    θ = θ₀ + f·wrap(θ₁ − θ₀)

``wrap`` takes the short way round, so a heading going from 179° to −179°
passes through 180°, not through 0°. Between samples 10–100 ms apart the
robot's path is nearly straight, so the chord's error is tiny (≈ v·ω·Δt²/8).
Yaw comes from the quaternion as ``atan2(2(wz + xy), w² + x² − y² − z²)``,
which is exact for any non-zero quaternion, unit or not.

A scan gets a pose only if some odometry sample lies within
``max_odom_gap_s`` of its stamp: interpolated when two samples bracket it,
else (before the first sample or after the last) the nearest sample's pose.
Any other scan (say, in an odometry dropout) is dropped, as ROS's own tf
message filters drop data that cannot be transformed, and counted in
:attr:`BagReader.dropped_no_odometry`. A log without any odometry source
yields every scan, with ``odometry=None``.

Streaming, bounded memory
-------------------------
Messages arrive in receive-time order, and a scan is usually received before
the odometry that brackets its stamp. The reader therefore holds each scan
until odometry at or after its stamp has been seen (or until the scans have
run ``_MAX_WAIT_S`` ahead of it, or the bag ends), and keeps only the
odometry samples from the last one before the oldest scan it may still need:
memory is a few scans and a few dozen samples, whatever the log's length.

Laser pose on the robot
-----------------------
``Scan.sensor_offset`` is the pose of the scan's ``header.frame_id`` in the
robot base frame, from ``/tf_static`` or ``/tf``. Before streaming, the reader
reads the first transforms of the bag (at most ``_PREPASS_S`` = 10 s of them) until
the transform chain linking the base frame to the laser frame is complete,
possibly through intermediate frames; the chain is composed in 3D and
projected to the plane (x, y and the heading of the laser's x axis). A laser
mounted upside down (its z axis pointing down) sweeps clockwise in the base
frame, so its beam angles are negated.

The package
-----------
:mod:`~objectmap.io.rosbag.storage` opens the bag (ROS 1 and ROS 2 alike,
through one AnyReader) and streams its messages;
:mod:`~objectmap.io.rosbag.frames` holds tf (frames, quaternions, the tree);
:mod:`~objectmap.io.rosbag.messages` the message types, the odometry samples
and :func:`read_messages`; :mod:`~objectmap.io.rosbag.reader` the
:class:`BagReader`; :mod:`~objectmap.io.rosbag.errors` the errors.
"""

from __future__ import annotations

from objectmap.io.rosbag.errors import BagFormatError, BagMessageError
from objectmap.io.rosbag.frames import normalize_frame, quaternion_yaw
from objectmap.io.rosbag.messages import OdometrySource, read_messages
from objectmap.io.rosbag.reader import BagReader

__all__ = [
    "BagFormatError",
    "BagMessageError",
    "BagReader",
    "OdometrySource",
    "normalize_frame",
    "quaternion_yaw",
    "read_messages",
]
