"""CARMEN log files: a streaming reader and a writer.

A CARMEN log (``.clf``/``.log``, optionally gzipped) is ASCII text with one
message per line::

    message_name [message contents] ipc_timestamp ipc_hostname logger_timestamp

The messages this module understands (field lists as CARMEN writes them):

``FLASER`` / ``RLASER`` (old style, front / rear laser)
    ``num_readings [ranges] x y theta odom_x odom_y odom_theta`` — ``x y
    theta`` is the pose of the *laser* as the logging program saw it (raw
    odometry with the mounting offset applied, or a corrected pose in the
    ``*-corrected`` logs); ``odom_*`` is the robot's raw odometry.
``ROBOTLASER1`` / ``ROBOTLASER2`` (new style, front / rear)
    ``laser_type start_angle fov angular_res max_range accuracy
    remission_mode num_readings [ranges] num_remissions [remissions]
    laser_pose_x y theta robot_pose_x y theta tv rv forward_safety
    side_safety turn_axis``.
``RAWLASER1`` … ``RAWLASER4``
    The same geometry header and readings, but no pose at all.
``ODOM``
    ``x y theta tv rv accel``: the robot's odometry.
``TRUEPOS``
    ``true_x true_y true_theta odom_x odom_y odom_theta`` (simulator ground
    truth); validated and counted, not attached to scans.
``PARAM``
    ``name value``: the robot's configuration. The laser mounting offset, the
    maximum range, the field of view and the angular resolution are taken
    from here (see below). Every other PARAM is counted and ignored.

Everything else (``SYNC``, ``NEFF``, …) is counted in :meth:`CarmenReader.summary`
and ignored; ``#`` lines are comments.

Conventions, and why
--------------------
*Beam geometry of old-style messages.* FLASER lines carry only ranges, so the
angles must be guessed the way CARMEN's own ``carmen_laser_guess_fov`` /
``carmen_laser_guess_angle_increment`` do for a SICK LMS: the first beam
points at −90° and the beams are 1° apart for 180/181 readings, 0.5° for
360/361 and 0.25° for 400/401. So 181 and 361 beams span exactly 180°, while
180 and 360 beams are a 180° device with its last beam dropped (−90° … +89°,
resp. +89.5°). For any other count the 180° are spread evenly:
increment = π/(n−1). A ``*_laser_resolution`` PARAM (degrees) replaces the
increment and a ``*_laser_fov`` PARAM replaces the span (the scan is then
centred on forward: first beam at −fov/2). CARMEN writes the fov in degrees,
but some logs (MIT CSAIL) hold radians, so a value ≤ 2π is read as radians.

*Maximum range.* ``robot_front_laser_max`` / ``laser_front_laser_max``
(metres) when the log has it. Otherwise 81.0 m: a SICK LMS in centimetre
mode reports "no echo" as 81.91 m (81.83 m in the Intel logs), so readings
from 81 m up are no-return beams. ROBOTLASER/RAWLASER messages state their
own ``max_range``. ``max_range=`` given to the reader overrides all of these.

*Poses.* ``Scan.odometry`` is the robot's odometry: ``odom_*`` of a FLASER,
``robot_pose`` of a ROBOTLASER. The laser pose the line states becomes
``Scan.logged_pose`` (kept for evaluation). ``Scan.sensor_offset`` comes from
the ``robot_frontlaser_offset`` / ``_side_offset`` / ``_angular_offset``
PARAMs (metres, metres, radians; ``robot_front_laser_*`` and
``_theta_offset`` spellings are accepted) when the log has any of them.
Otherwise it is derived once, from the first laser line of the stream, as
``odometry⁻¹ ∘ laser_pose`` (this recovers the −4 cm of Freiburg 079, whose
FLASER poses sit ahead of the odometry) and then held fixed: deriving it per
line would, in a corrected log, fold the correction into the offset and leak
the ground truth into ``sensor_odometry()``. A derived offset longer than
1 m cannot be a mounting offset (the log's poses are not odometry), so the
identity is used then and a note is added to :attr:`CarmenReader.notes`.

RAWLASER scans carry no pose: their odometry is interpolated from the ODOM
messages around their stamp (linear in x, y; along the shorter arc in θ).
A scan waits in a small buffer until an ODOM at or after its stamp arrives;
when none comes within :data:`ODOM_WAIT_S` (or the file ends) it gets the
last ODOM before it. Before the first ODOM it gets the first one; in a log
without ODOM its odometry is None.

*One laser, one message kind.* The reader yields the scans of one laser
(``laser=1``, the front laser, by default). New-style loggers write the same
sweep twice, as RAWLASER1 and ROBOTLASER1, so only one message kind is
streamed: the first pose-carrying kind (FLASER or ROBOTLASER1) of that laser
in the file, else RAWLASER1. The others are counted and ignored.

*Stamps.* A message's time is its ``ipc_timestamp`` (third-from-last field).
Scans are streamed in time order: a scan more than 1 ms earlier than the one
before keeps its place in the file and is stamped with the previous scan's
stamp, and counted (:attr:`CarmenReader.stamps_clamped`, with the first few
lines in :attr:`CarmenReader.notes`). Corrected logs often carry stamps that
are zero, repeated or garbage (uint32 wrap-around); the scans themselves are
good, and SLAM does not depend on stamps. ODOM messages out of time order (corrected logs
interleave echoes of the corrected pose stamped 0) are dropped from the
interpolation and counted (:attr:`CarmenReader.odom_out_of_order`). PARAM
stamps are not checked (loggers stamp them in another time base).

Errors
------
Every error names the file and the 1-based line and says what was expected,
so the CLI can print it as it is. A malformed line raises
:class:`CarmenLineError` (a :class:`~objectmap.io.errors.LineError`), which
``skip_bad_lines=True`` turns into a count (:attr:`CarmenReader.skipped`) and
a note in :attr:`CarmenReader.warnings`. An unreadable, empty or binary file,
a broken gzip stream, or a file without laser messages raises
:class:`CarmenFormatError`. No other exception escapes the reader.
"""

from __future__ import annotations

from objectmap.io.carmen.errors import CarmenFormatError, CarmenLineError
from objectmap.io.carmen.messages import DEFAULT_MAX_RANGE_M, ODOM_WAIT_S, STAMP_TOLERANCE_S, guess_old_laser_geometry
from objectmap.io.carmen.reader import CarmenReader
from objectmap.io.carmen.writer import CarmenWriter, write_carmen
from objectmap.types import interpolate_pose  # callers import it from here too

__all__ = [
    "DEFAULT_MAX_RANGE_M",
    "CarmenFormatError",
    "CarmenLineError",
    "CarmenReader",
    "CarmenWriter",
    "guess_old_laser_geometry",
    "interpolate_pose",
    "write_carmen",
]
