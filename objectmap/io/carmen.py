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

import dataclasses

import codecs
import contextlib
import gzip
import hashlib
import io
import math
import os
import re
import zlib
from collections import deque
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Self

import numpy as np

from objectmap.io.atomic import atomic_open
from objectmap.io.base import LogSummary
from objectmap.io.errors import FormatError, LineError
from objectmap.types import Pose, Scan, interpolate_pose, wrap_angle  # interpolate_pose: callers import it from here too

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


class CarmenLineError(LineError):
    """One malformed line of a CARMEN log (skippable with ``skip_bad_lines``)."""


class CarmenFormatError(FormatError):
    """A CARMEN log that cannot be used as a whole."""


DEFAULT_MAX_RANGE_M = 81.0  # SICK LMS cm-mode "no echo" is 81.91 m (81.83 m in Intel)
STAMP_TOLERANCE_S = 1e-3  # how far a scan may step back in time before it is an error
ODOM_WAIT_S = 2.0  # longest a RAWLASER scan waits for an ODOM after its stamp
MAX_PENDING_SCANS = 256  # bound on RAWLASER scans waiting for odometry
ODOM_HISTORY = 256  # ODOM messages kept for interpolation
MAX_OFFSET_M = 1.0  # a derived laser offset longer than this is not a mounting offset
MAX_LINE_BYTES = 1 << 20  # a 10,000-beam ROBOTLASER1 with remissions is ~200 kB
MAX_WARNINGS = 10
MAX_MESSAGE_NAMES = 64  # distinct message names counted before lumping into "(other)"
_LISTED_UNKNOWN = 5  # unknown message names a "no scans" error lists
_HEAD_BYTES = 4096  # what is sniffed to tell text from binary

_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
#: Message names of CARMEN and its descendants (GMapping, the Radish logs) that
#: carry nothing this reader uses; any other name is reported as unknown.
KNOWN_MESSAGES = frozenset({
    "ODOM", "PARAM", "TRUEPOS", "SYNC", "NEFF", "GPSNMEA", "GPS", "SONAR", "BUMPER", "IR", "VELOCITY",
    "BASE_VELOCITY", "VECTORMOVE", "ROBOTVELOCITY", "POSITION", "SCANMARK", "POSITIONLASER", "SIMULATOR",
    "REMISSIONFLASER", "REMISSIONRLASER", "REMISSIONLASER3", "REMISSIONLASER4", "LASER5", "RAWLASER5", "IMU",
    "FIDUCIAL", "TIME", "COMMENT",
})
_PARAM_NAME = re.compile(r"[A-Za-z0-9_.\-]+\Z")
_LASER_MESSAGES: dict[str, tuple[int, str]] = {
    "FLASER": (1, "old"),
    "RLASER": (2, "old"),
    "ROBOTLASER1": (1, "robot"),
    "ROBOTLASER2": (2, "robot"),
    "RAWLASER1": (1, "raw"),
    "RAWLASER2": (2, "raw"),
    "RAWLASER3": (3, "raw"),
    "RAWLASER4": (4, "raw"),
}
_LASER_WORD = {1: "front", 2: "rear", 3: "laser3", 4: "laser4"}
_OLD_TRAILING = "x y theta odom_x odom_y odom_theta ipc_timestamp ipc_hostname logger_timestamp"
_ROBOT_TRAILING = (
    "laser_pose_x laser_pose_y laser_pose_theta robot_pose_x robot_pose_y robot_pose_theta "
    "tv rv forward_safety side_safety turn_axis ipc_timestamp ipc_hostname logger_timestamp"
)
_RAW_TRAILING = "ipc_timestamp ipc_hostname logger_timestamp"
_NEW_HEADER = ("laser_type", "start_angle", "fov", "angular_res", "max_range", "accuracy", "remission_mode")


# ---------------------------------------------------------------- geometry
def _wrap(theta: float) -> float:
    """Wrap into [-π, π), leaving angles already inside untouched (so values
    read from a log come back bit-exact instead of re-rounded by the modulo)."""
    return theta if -math.pi <= theta < math.pi else float(wrap_angle(theta))


def guess_old_laser_geometry(
    num_beams: int, fov_rad: float | None = None, resolution_rad: float | None = None
) -> tuple[float, float]:
    """(angle_min, angle_increment) of an old-style FLASER/RLASER message.

    Without PARAMs this is CARMEN's SICK guess: the first beam at −π/2 and
    1°, 0.5° or 0.25° between beams for 180/181, 360/361, 400/401 readings
    (the even counts are the device with its last beam dropped); else π
    spread over the n−1 gaps. A resolution PARAM sets the increment; a fov
    PARAM sets the span and centres it on forward."""
    if num_beams < 1:
        raise ValueError(f"num_beams must be at least 1, got {num_beams}")
    gaps = max(num_beams - 1, 1)
    if fov_rad is not None:
        increment = resolution_rad if resolution_rad is not None else fov_rad / gaps
        return -0.5 * fov_rad, increment
    if resolution_rad is not None:
        increment = resolution_rad
    elif num_beams in (180, 181):
        increment = math.radians(1.0)
    elif num_beams in (360, 361):
        increment = math.radians(0.5)
    elif num_beams in (400, 401):
        increment = math.radians(0.25)
    else:
        return -0.5 * math.pi, math.pi / gaps
    # An odd SICK count spans (n-1) increments; an even one is the odd device
    # minus its last beam, so its nominal span is n increments.
    span = increment * (num_beams if num_beams % 2 == 0 else num_beams - 1)
    return -0.5 * span, increment





# ---------------------------------------------------------------- records
@dataclass(frozen=True, slots=True)
class _LaserRecord:
    """A parsed laser line with everything its Scan needs except, for a
    RAWLASER line, the odometry (filled in from ODOM messages later)."""

    stamp: float
    ranges: np.ndarray
    angle_min: float
    increment: float
    max_range: float
    offset: Pose
    odometry: Pose | None = None
    logged_pose: Pose | None = None


@dataclass
class _LaserParams:
    """The PARAM values that shape the chosen laser's scans."""

    offset_x: float | None = None
    offset_y: float | None = None
    offset_theta: float | None = None
    max_range: float | None = None
    fov_rad: float | None = None
    resolution_rad: float | None = None

    def offset(self) -> Pose | None:
        if self.offset_x is None and self.offset_y is None and self.offset_theta is None:
            return None
        return Pose(self.offset_x or 0.0, self.offset_y or 0.0, _wrap(self.offset_theta or 0.0))


def _param_table(laser: int) -> dict[str, str]:
    """PARAM name → the :class:`_LaserParams` field it sets, for one laser."""
    w = _LASER_WORD[laser]
    table: dict[str, str] = {}
    for stem in (f"robot_{w}laser", f"robot_{w}_laser"):
        table[f"{stem}_offset"] = "offset_x"
        table[f"{stem}_side_offset"] = "offset_y"
        table[f"{stem}_angular_offset"] = "offset_theta"
        table[f"{stem}_theta_offset"] = "offset_theta"
    for stem in (f"robot_{w}_laser", f"laser_{w}_laser"):
        table[f"{stem}_max"] = "max_range"
        table[f"{stem}_fov"] = "fov_rad"
        table[f"{stem}_resolution"] = "resolution_rad"
    return table


# ---------------------------------------------------------------- reading
class _HashingRaw(io.RawIOBase):
    """A file that computes the sha256 of its bytes as they are read, so a
    run records the checksum of its input without reading it a second time.
    Bytes read again after a seek back (sniffing the head) count once; the
    digest is complete once the end of the file has been read."""

    def __init__(self, raw) -> None:
        self._raw = raw
        self._digest = hashlib.sha256()
        self._hashed = 0
        self._skipped = False  # a seek forward past unread bytes: no whole-file digest
        self.at_end = False

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._raw.seek(offset, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def readinto(self, buffer) -> int:
        pos = self._raw.tell()
        n = self._raw.readinto(buffer)
        if n:
            if pos > self._hashed:
                self._skipped = True
            elif pos + n > self._hashed:
                self._digest.update(memoryview(buffer)[self._hashed - pos : n])
                self._hashed = pos + n
        elif pos >= self._hashed:
            self.at_end = True
        return n

    def sha256(self) -> str | None:
        return self._digest.hexdigest() if self.at_end and not self._skipped else None

    def close(self) -> None:
        self._raw.close()
        super().close()


def _open_binary(path: str, hashing: list | None = None) -> IO[bytes]:
    """Open plain or gzipped (told by the magic bytes, not the suffix). With
    ``hashing`` (a list), the :class:`_HashingRaw` under the stream is appended to it."""
    try:
        raw = open(path, "rb", buffering=0)  # noqa: SIM115 - returned to the caller, who closes it
    except OSError as exc:
        raise CarmenFormatError(path, f"cannot open the file: {exc.strerror or exc}") from None
    hasher = _HashingRaw(raw)
    fh = io.BufferedReader(hasher)
    if hashing is not None:
        hashing.append(hasher)
    try:
        magic = fh.peek(2)[:2]
        if magic == b"\x1f\x8b":
            gz = gzip.GzipFile(fileobj=fh, mode="rb")
            gz.myfileobj = fh  # closing the gzip stream closes the file too
            return gz  # type: ignore[return-value]
        return fh
    except OSError as exc:
        fh.close()
        raise CarmenFormatError(path, f"cannot read the file: {exc.strerror or exc}") from None


def _sniff(path: str, fh: IO[bytes]) -> None:
    """Refuse empty and binary files before parsing line by line."""
    try:
        head = fh.read(_HEAD_BYTES)
        fh.seek(0)
    except (OSError, EOFError, zlib.error) as exc:
        raise CarmenFormatError(path, f"cannot read the file (corrupt gzip?): {exc}") from None
    if not head:
        raise CarmenFormatError(path, "empty file; expected a CARMEN log (one message per line)")
    # Text may hold the odd stray byte (a bad line is a line error); data that
    # is NUL-bearing or more than 1% undecodable or control bytes is binary.
    undecodable = codecs.getincrementaldecoder("utf-8")("replace").decode(head, final=False).count("\ufffd")
    controls = sum(head.count(bytes([c])) for c in range(32) if c not in (9, 10, 12, 13))
    if b"\x00" in head or undecodable + controls > 0.01 * len(head):
        raise CarmenFormatError(path, "binary data, not a CARMEN log (expected ASCII text, one message per line)")


def _lines(path: str, fh: IO[bytes]) -> Iterator[tuple[int, bytes | None, bool]]:
    """(line number, raw bytes or None if over-long, ends with newline)."""
    lineno = 0
    while True:
        try:
            raw = fh.readline(MAX_LINE_BYTES + 1)
            if len(raw) > MAX_LINE_BYTES and not raw.endswith(b"\n"):
                # Drain the rest of the over-long line in bounded pieces.
                while True:
                    rest = fh.readline(MAX_LINE_BYTES)
                    if not rest or rest.endswith(b"\n"):
                        break
                lineno += 1
                yield lineno, None, True
                continue
        except (OSError, EOFError, zlib.error) as exc:
            where = str(lineno + 1)
            raise CarmenFormatError(path, f"reading failed (truncated or corrupt gzip?): {exc}", where) from None
        except ValueError:  # the file was closed under us (CarmenReader.close)
            raise CarmenFormatError(path, "the reader was closed during iteration", str(lineno + 1)) from None
        if not raw:
            return
        lineno += 1
        yield lineno, raw, raw.endswith(b"\n")


def _first_words(path: str) -> Iterator[bytes]:
    """The message names of a file, cheaply (used to choose the message kind)."""
    fh = _open_binary(path)
    try:
        for _, raw, _ in _lines(path, fh):
            if raw:
                head = raw[:32].split(None, 1)
                if head:
                    yield head[0]
    finally:
        fh.close()


class _Pass:
    """One streaming pass over a log: the parser and its bounded state
    (the chosen laser's PARAMs, the last stamp, a short ODOM history and the
    RAWLASER scans waiting for odometry)."""

    def __init__(self, reader: CarmenReader) -> None:
        self.reader = reader
        self.src = reader.path
        self.laser = reader.laser
        self.params = _LaserParams()
        self.param_table = _param_table(reader.laser)
        self.stream_kind: str | None = None
        self.last_stamp: float | None = None
        self.derived_offset: Pose | None = None
        self.odom: deque[tuple[float, Pose]] = deque(maxlen=ODOM_HISTORY)
        self.pending: deque[_LaserRecord] = deque()
        self.messages: dict[str, int] = {}
        self.odom_out_of_order = 0
        self.stamps_clamped = 0
        self.skipped = 0
        self.warnings: list[str] = []
        self.notes: list[str] = []
        self.yielded = 0
        self.lineno = 0
        self.name = ""  # message name of the line being parsed, for error messages
        self.other_lasers: dict[str, int] = {}
        self.unknown: dict[str, list[int]] = {}  # message name -> [lines, first line number]
        self.hasher: _HashingRaw | None = None

    # -------------------------------------------------------------- errors
    def err(self, message: str) -> CarmenLineError:
        return CarmenLineError(self.src, message, str(self.lineno))

    def count(self, name: str) -> None:
        if name not in self.messages and len(self.messages) >= MAX_MESSAGE_NAMES:
            name = "(other)"
        self.messages[name] = self.messages.get(name, 0) + 1

    # -------------------------------------------------------------- fields
    def number(self, tokens: list[str], i: int, label: str, *, finite: bool = True) -> float:
        t = tokens[i]
        try:
            if "_" in t:  # Python's float() would accept "1_000"; a log never has it
                raise ValueError
            v = float(t)
        except ValueError:
            raise self.err(f"{self.name} field {i + 1} ({label}): expected a number, got {t[:40]!r}") from None
        if finite and not math.isfinite(v):
            raise self.err(f"{self.name} field {i + 1} ({label}): expected a finite number, got {t[:40]!r}")
        return v

    def numbers(self, tokens: list[str], a: int, b: int, label: str, *, finite: bool) -> np.ndarray:
        seg = tokens[a:b]
        try:
            if "_" in "".join(seg):
                raise ValueError
            values = np.array(seg, dtype=np.float64)
        except ValueError:
            for k in range(a, b):  # find and name the first bad field
                self.number(tokens, k, f"{label} {k - a + 1} of {b - a}", finite=False)
            raise self.err(f"{self.name} fields {a + 1}-{b} ({label}s): not all numbers") from None
        if finite and not np.all(np.isfinite(values)):
            k = a + int(np.flatnonzero(~np.isfinite(values))[0])
            where = f"{self.name} field {k + 1} ({label} {k - a + 1} of {b - a})"
            raise self.err(f"{where}: expected a finite number, got {tokens[k]!r}")
        return values

    def integer(self, tokens: list[str], i: int, label: str, *, signed: bool = False) -> int:
        t = tokens[i]
        digits = t[1:] if signed and t[:1] in "+-" else t
        if not digits.isdigit() or len(digits) > 9:
            kind = "an integer" if signed else "a non-negative integer"
            raise self.err(f"{self.name} field {i + 1} ({label}): expected {kind} of at most 9 digits, got {t[:40]!r}")
        return int(t)

    def pose(self, tokens: list[str], i: int, prefix: str) -> Pose:
        """Fields i..i+2 as ``{prefix}x {prefix}y {prefix}theta``."""
        return Pose(
            self.number(tokens, i, f"{prefix}x"),
            self.number(tokens, i + 1, f"{prefix}y"),
            _wrap(self.number(tokens, i + 2, f"{prefix}theta")),
        )

    def trailer(self, tokens: list[str], i: int) -> float:
        """Validate ``ipc_timestamp host logger_timestamp`` at i; return the stamp."""
        stamp = self.number(tokens, i, "ipc_timestamp")
        self.number(tokens, i + 2, "logger_timestamp")
        return stamp

    # -------------------------------------------------------------- messages
    def parse_old(self, name: str, tokens: list[str]) -> _LaserRecord:
        if len(tokens) < 2:
            raise self.err(f"{name}: expected num_readings, [ranges], {_OLD_TRAILING}; the line ends after the name")
        n = self.integer(tokens, 1, "num_readings")
        if n < 1:
            raise self.err(f"{name}: num_readings is 0; a laser message needs at least one reading")
        if len(tokens) != 2 + n + 9:
            raise self.err(
                f"{name} with num_readings={n}: expected {n} range values + 9 trailing fields "
                f"({_OLD_TRAILING}), got {len(tokens) - 2}"
            )
        ranges = self.numbers(tokens, 2, 2 + n, "range", finite=False)
        laser_pose = self.pose(tokens, 2 + n, "")
        odometry = self.pose(tokens, 5 + n, "odom_")
        stamp = self.trailer(tokens, 8 + n)
        p = self.params
        try:
            angle_min, increment = guess_old_laser_geometry(n, p.fov_rad, p.resolution_rad)
        except ValueError as exc:  # unreachable for n >= 1; kept so nothing else escapes
            raise self.err(str(exc)) from None
        max_range = p.max_range if p.max_range is not None else DEFAULT_MAX_RANGE_M
        offset = self.offset(odometry, laser_pose)
        return _LaserRecord(stamp, ranges, angle_min, increment, max_range, offset, odometry, laser_pose)

    def parse_new(self, name: str, tokens: list[str], with_poses: bool) -> _LaserRecord:
        trailing_names = _ROBOT_TRAILING if with_poses else _RAW_TRAILING
        trailing = len(trailing_names.split())
        if len(tokens) < 9:
            raise self.err(
                f"{name}: expected {' '.join(_NEW_HEADER)} num_readings before the ranges, "
                f"got {len(tokens) - 1} fields"
            )
        self.integer(tokens, 1, "laser_type", signed=True)
        start_angle = self.number(tokens, 2, "start_angle")
        self.number(tokens, 3, "fov")
        increment = self.number(tokens, 4, "angular_res")
        max_range = self.number(tokens, 5, "max_range")
        self.number(tokens, 6, "accuracy", finite=False)
        self.integer(tokens, 7, "remission_mode", signed=True)
        n = self.integer(tokens, 8, "num_readings")
        if n < 1:
            raise self.err(f"{name}: num_readings is 0; a laser message needs at least one reading")
        if max_range <= 0.0:
            raise self.err(f"{name} field 6 (max_range): expected a positive range, got {tokens[5]!r}")
        i_m = 9 + n
        if len(tokens) <= i_m:
            raise self.err(
                f"{name} with num_readings={n}: expected {n} range values, num_remissions, the remissions "
                f"and {trailing} trailing fields ({trailing_names}), got {len(tokens) - 9} fields after num_readings"
            )
        m = self.integer(tokens, i_m, "num_remissions")
        if len(tokens) != i_m + 1 + m + trailing:
            raise self.err(
                f"{name} with num_readings={n}, num_remissions={m}: expected {n} range values + num_remissions + "
                f"{m} remission values + {trailing} trailing fields ({trailing_names}), "
                f"got {len(tokens) - 9} fields after num_readings"
            )
        ranges = self.numbers(tokens, 9, 9 + n, "range", finite=False)
        self.numbers(tokens, i_m + 1, i_m + 1 + m, "remission", finite=False)
        i = i_m + 1 + m
        if not with_poses:
            stamp = self.trailer(tokens, i)
            offset = self.params.offset() or Pose()
            return _LaserRecord(stamp, ranges, start_angle, increment, max_range, offset)
        laser_pose = self.pose(tokens, i, "laser_pose_")
        robot_pose = self.pose(tokens, i + 3, "robot_pose_")
        for k, label in enumerate(("tv", "rv", "forward_safety", "side_safety", "turn_axis")):
            self.number(tokens, i + 6 + k, label, finite=False)
        stamp = self.trailer(tokens, i + 11)
        offset = self.offset(robot_pose, laser_pose)
        return _LaserRecord(stamp, ranges, start_angle, increment, max_range, offset, robot_pose, laser_pose)

    def offset(self, odometry: Pose, laser_pose: Pose) -> Pose:
        """The PARAM offset, else the one derived from the stream's first line."""
        from_param = self.params.offset()
        if from_param is not None:
            return from_param
        if self.derived_offset is None:
            # Rounded to the log's own precision (1e-6) so that equal poses
            # give an exact zero offset, not 1e-13 of arithmetic noise.
            d = odometry.between(laser_pose)
            derived = Pose(round(d.x, 6) + 0.0, round(d.y, 6) + 0.0, round(d.theta, 6) + 0.0)
            if derived.translation_norm() > MAX_OFFSET_M:
                self.notes.append(
                    f"{self.src}:{self.lineno}: laser pose and odometry are {derived.translation_norm():.2f} m "
                    "apart, too far for a mounting offset; using a zero sensor offset"
                )
                derived = Pose()
            self.derived_offset = derived
        return self.derived_offset

    def parse_param(self, tokens: list[str]) -> None:
        if len(tokens) < 3:
            raise self.err(f"PARAM: expected param_name param_value {_RAW_TRAILING}, got {len(tokens) - 1} fields")
        field = self.param_table.get(tokens[1])
        if field is None:
            return
        value = self.number(tokens, 2, tokens[1])
        if field == "max_range" and value <= 0.0:
            raise self.err(f"PARAM {tokens[1]}: expected a positive range in metres, got {tokens[2]!r}")
        if field == "fov_rad":
            if not 0.0 < value <= 360.0:
                raise self.err(f"PARAM {tokens[1]}: expected a field of view in (0, 360] degrees, got {tokens[2]!r}")
            value = value if value <= 2.0 * math.pi + 1e-3 else math.radians(value)
        if field == "resolution_rad":
            if not 0.0 < value <= 10.0:
                raise self.err(
                    f"PARAM {tokens[1]}: expected an angular resolution in (0, 10] degrees, got {tokens[2]!r}"
                )
            value = math.radians(value)
        setattr(self.params, field, value)

    def parse_odom(self, tokens: list[str]) -> list[_LaserRecord]:
        if len(tokens) != 10:
            raise self.err(f"ODOM: expected 9 fields (x y theta tv rv accel {_RAW_TRAILING}), got {len(tokens) - 1}")
        pose = self.pose(tokens, 1, "")
        for k, label in enumerate(("tv", "rv", "accel")):
            self.number(tokens, 4 + k, label, finite=False)
        stamp = self.trailer(tokens, 7)
        if self.odom and stamp < self.odom[-1][0]:
            self.odom_out_of_order += 1
            return []
        self.odom.append((stamp, pose))
        released = []
        while self.pending and self.pending[0].stamp <= stamp:
            released.append(self.with_odometry(self.pending.popleft()))
        return released

    def parse_truepos(self, tokens: list[str]) -> None:
        if len(tokens) != 10:
            raise self.err(
                f"TRUEPOS: expected 9 fields (true_x true_y true_theta odom_x odom_y odom_theta {_RAW_TRAILING}), "
                f"got {len(tokens) - 1}"
            )
        self.pose(tokens, 1, "true_")
        self.pose(tokens, 4, "odom_")
        self.trailer(tokens, 7)

    # -------------------------------------------------------------- odometry
    def odometry_at(self, t: float) -> Pose | None:
        """Interpolated ODOM at t (held at the ends of the history)."""
        if not self.odom:
            return None
        stamps = np.fromiter((s for s, _ in self.odom), dtype=np.float64, count=len(self.odom))
        i = int(np.searchsorted(stamps, t, side="left"))
        if i == 0:
            return self.odom[0][1]
        if i == len(stamps):
            return self.odom[-1][1]
        if stamps[i] == t:
            return self.odom[i][1]
        (t0, p0), (t1, p1) = self.odom[i - 1], self.odom[i]
        return interpolate_pose(t0, p0, t1, p1, t)

    def with_odometry(self, rec: _LaserRecord) -> _LaserRecord:
        return _LaserRecord(
            rec.stamp, rec.ranges, rec.angle_min, rec.increment, rec.max_range, rec.offset, self.odometry_at(rec.stamp)
        )

    def queue_raw(self, rec: _LaserRecord) -> list[_LaserRecord]:
        if self.odom and self.odom[-1][0] >= rec.stamp:
            return [self.with_odometry(rec)]  # the bracketing ODOM is already here
        self.pending.append(rec)
        released = []
        while self.pending and (
            len(self.pending) > MAX_PENDING_SCANS or rec.stamp - self.pending[0].stamp > ODOM_WAIT_S
        ):
            released.append(self.with_odometry(self.pending.popleft()))
        return released

    # -------------------------------------------------------------- lasers
    def choose_kind(self, name: str) -> str:
        """The message kind streamed for the chosen laser (see module doc)."""
        if _LASER_MESSAGES[name][1] != "raw":
            return name
        wanted = {k.encode() for k, (laser, style) in _LASER_MESSAGES.items() if laser == self.laser and style != "raw"}
        with contextlib.closing(_first_words(self.src)) as words:
            for word in words:
                if word in wanted:
                    return word.decode()
        return name

    def parse_laser(self, name: str, tokens: list[str]) -> list[_LaserRecord]:
        laser, style = _LASER_MESSAGES[name]
        if laser != self.laser:
            self.other_lasers[name] = self.other_lasers.get(name, 0) + 1
            return []
        if self.stream_kind is None:
            self.stream_kind = self.choose_kind(name)
        if name != self.stream_kind:
            return []
        if style == "old":
            rec = self.parse_old(name, tokens)
        else:
            rec = self.parse_new(name, tokens, with_poses=style == "robot")
        if self.last_stamp is not None and rec.stamp < self.last_stamp - STAMP_TOLERANCE_S:
            self.stamps_clamped += 1
            if self.stamps_clamped <= MAX_WARNINGS:
                self.notes.append(
                    f"{self.src}:{self.lineno}: {name} timestamp {rec.stamp:.6f} is {self.last_stamp - rec.stamp:.6f} s "
                    f"earlier than the previous scan's {self.last_stamp:.6f}; stamped {self.last_stamp:.6f} instead"
                )
            rec = dataclasses.replace(rec, stamp=self.last_stamp)
        self.last_stamp = rec.stamp if self.last_stamp is None else max(self.last_stamp, rec.stamp)
        return self.queue_raw(rec) if style == "raw" else [rec]

    def handle(self, raw: bytes | None) -> list[_LaserRecord]:
        if raw is None:
            raise self.err(f"line longer than {MAX_LINE_BYTES} bytes; expected one CARMEN message per line")
        stripped = raw.lstrip()
        if not stripped.strip():
            return []
        if stripped.startswith(b"#"):
            self.count("#")
            return []
        if b"\x00" in raw:
            raise self.err("NUL byte in the line; expected ASCII text")
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError as exc:
            bad = f"byte 0x{raw[exc.start]:02x} at column {exc.start + 1}"
            raise self.err(f"{bad} is not ASCII; expected ASCII text") from None
        tokens = text.split()
        name = tokens[0]
        if not _NAME.match(name):
            raise self.err(f"{name[:40]!r} is not a CARMEN message name (expected e.g. FLASER, ODOM, PARAM)")
        self.name = name
        self.count(name)
        if name not in _LASER_MESSAGES and name not in KNOWN_MESSAGES:
            # Not an error (logs carry sensors this reader does not use), but a
            # typo or corruption must not vanish without a word.
            seen = self.unknown.get(name)
            if seen is not None:
                seen[0] += 1
            elif len(self.unknown) < MAX_MESSAGE_NAMES:
                self.unknown[name] = [1, self.lineno]
            return []
        if name in _LASER_MESSAGES:
            return self.parse_laser(name, tokens)
        if name == "ODOM":
            return self.parse_odom(tokens)
        if name == "PARAM":
            self.parse_param(tokens)
        elif name == "TRUEPOS":
            self.parse_truepos(tokens)
        return []

    # -------------------------------------------------------------- the pass
    def make_scan(self, rec: _LaserRecord) -> Scan:
        reader = self.reader
        scan = Scan.from_ranges(
            rec.stamp,
            rec.ranges,
            rec.angle_min,
            rec.increment,
            reader.max_range if reader.max_range is not None else rec.max_range,
            reader.min_range,
            odometry=rec.odometry,
            sensor_offset=rec.offset,
            logged_pose=rec.logged_pose,
            index=self.yielded,
        )
        self.yielded += 1
        return scan

    def scans(self) -> Iterator[Scan]:
        hashing: list[_HashingRaw] = []
        fh = _open_binary(self.src, hashing)
        self.hasher = hashing[0]
        self.reader._handles.add(fh)
        try:
            _sniff(self.src, fh)
            for lineno, raw, terminated in _lines(self.src, fh):
                self.lineno = lineno
                try:
                    try:
                        ready = self.handle(raw)
                    except CarmenLineError as exc:
                        if terminated:
                            raise
                        raise CarmenLineError(
                            self.src, exc.message + " (the file ends mid-line: truncated last line?)", exc.where
                        ) from None
                except CarmenLineError as exc:
                    if not self.reader.skip_bad_lines:
                        raise
                    self.skipped += 1
                    if len(self.warnings) < MAX_WARNINGS:
                        self.warnings.append(str(exc))
                    continue
                for rec in ready:
                    yield self.make_scan(rec)
            while self.pending:
                yield self.make_scan(self.with_odometry(self.pending.popleft()))
        finally:
            self.reader._handles.discard(fh)
            fh.close()
        if self.yielded == 0:
            raise CarmenFormatError(self.src, self.no_scans_message())

    def no_scans_message(self) -> str:
        kinds = "/".join(k for k, (laser, _) in _LASER_MESSAGES.items() if laser == self.laser)
        msg = f"no usable laser messages for laser {self.laser} ({kinds})"
        if self.skipped:
            msg += f"; {self.skipped} bad lines were skipped"
        if self.other_lasers:
            found = ", ".join(f"{k} x{v}" for k, v in sorted(self.other_lasers.items()))
            msg += f"; found {found} (choose that laser with laser=)"
        if self.unknown:
            # Most likely another format (a DP-SLAM log of Odometry/Laser lines, say): name what it holds.
            kinds = list(self.unknown.items())
            listed = ", ".join(f"{name} ({n} line{'s' if n > 1 else ''} from line {first})"
                               for name, (n, first) in kinds[:_LISTED_UNKNOWN])
            more = f" and {len(kinds) - _LISTED_UNKNOWN} more" if len(kinds) > _LISTED_UNKNOWN else ""
            msg += (f"; line kinds not recognised: {listed}{more} (another format? objectmap reads CARMEN logs "
                    "and ROS bags)")
        return msg


class CarmenReader:
    """Stream the scans of a CARMEN log (plain or gzipped), in time order.

    >>> for scan in CarmenReader("tests/data/fr079-excerpt.clf"):  # doctest: +SKIP
    ...     scan.odometry, scan.sensor_offset, scan.ranges

    Each iteration re-reads the file with bounded memory (one line, ≤ 256
    ODOM messages and ≤ 256 waiting RAWLASER scans at a time). ``laser``
    picks the laser (1 front, 2 rear, 3/4 the RAWLASER3/4 lasers);
    ``max_range`` overrides the log's maximum range (readings at or beyond
    it are no-return beams); readings at or below ``min_range`` are invalid.
    See the module documentation for the conventions."""

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        skip_bad_lines: bool = False,
        min_range: float = 0.05,
        max_range: float | None = None,
        laser: int = 1,
    ) -> None:
        self.path = str(path)
        if not math.isfinite(min_range) or min_range < 0.0:
            raise ValueError(f"min_range must be a finite number >= 0 m, got {min_range}")
        if max_range is not None and not (math.isfinite(max_range) and max_range > min_range):
            raise ValueError(f"max_range must be a finite number > min_range ({min_range} m), got {max_range}")
        if laser not in _LASER_WORD:
            raise ValueError(f"laser must be 1 (front), 2 (rear), 3 or 4, got {laser!r}")
        if not os.path.exists(self.path):
            raise CarmenFormatError(self.path, "no such file")
        if os.path.isdir(self.path):
            raise CarmenFormatError(self.path, "a folder, not a CARMEN log file")
        self.skip_bad_lines = bool(skip_bad_lines)
        self.min_range = float(min_range)
        self.max_range = None if max_range is None else float(max_range)
        self.laser = laser
        self._handles: set[IO[bytes]] = set()
        self._pass: _Pass | None = None  # the latest pass; the attributes below read it live

    @property
    def skipped(self) -> int:
        """Bad lines passed over so far in the latest pass (``skip_bad_lines``)."""
        return self._pass.skipped if self._pass else 0

    @property
    def warnings(self) -> list[str]:
        """The first few skipped lines' error messages."""
        return list(self._pass.warnings) if self._pass else []

    @property
    def input_sha256(self) -> str | None:
        """sha256 of the file's bytes, once the latest pass has read all of them (else None)."""
        return self._pass.hasher.sha256() if self._pass and self._pass.hasher else None

    @property
    def unknown_messages(self) -> dict[str, tuple[int, int]]:
        """Lines ignored for an unknown message name: name -> (lines, first line number)."""
        return {k: (v[0], v[1]) for k, v in self._pass.unknown.items()} if self._pass else {}

    @property
    def notes(self) -> list[str]:
        """Informational notes (e.g. a laser offset that could not be derived)."""
        return list(self._pass.notes) if self._pass else []

    @property
    def stamps_clamped(self) -> int:
        """Scans stamped earlier than the scan before them, re-stamped with its stamp."""
        return self._pass.stamps_clamped if self._pass else 0

    @property
    def odom_out_of_order(self) -> int:
        """ODOM messages dropped from the interpolation for being out of time order."""
        return self._pass.odom_out_of_order if self._pass else 0

    @property
    def message_kind(self) -> str | None:
        """The laser message kind streamed (e.g. ``"FLASER"``), once seen."""
        return self._pass.stream_kind if self._pass else None

    def _run(self) -> tuple[_Pass, Iterator[Scan]]:
        state = _Pass(self)
        self._pass = state
        return state, state.scans()

    def __iter__(self) -> Iterator[Scan]:
        return self._run()[1]

    def scan_count(self) -> int:
        """The laser lines of the kind a pass streams, counted from the message
        names alone (a line skipped as bad is counted all the same)."""
        mine = {k.encode(): style for k, (laser, style) in _LASER_MESSAGES.items() if laser == self.laser}
        counts: dict[bytes, int] = {}  # in the order of first appearance
        with contextlib.closing(_first_words(self.path)) as words:
            for word in words:
                if word in mine:
                    counts[word] = counts.get(word, 0) + 1
        # The kind streamed, as _Pass.choose_kind picks it.
        kind = next(iter(counts), None)
        if kind is not None and mine[kind] == "raw":
            kind = next((k for k in counts if mine[k] != "raw"), kind)
        return counts.get(kind, 0)

    def summary(self) -> LogSummary:
        """What ``objectmap info`` prints, from one streaming pass."""
        state, scans = self._run()
        out = LogSummary(path=self.path, format="carmen")
        fovs: dict[float, int] = {}
        ranges: dict[float, int] = {}
        for scan in scans:
            out.scans += 1
            if out.first_stamp is None:
                out.first_stamp = scan.stamp
            out.last_stamp = scan.stamp
            out.beams.add(scan.num_beams)
            out.has_odometry |= scan.odometry is not None
            for table, value in ((fovs, round(math.degrees(scan.field_of_view), 3)), (ranges, scan.max_range)):
                if value in table or len(table) < 32:
                    table[value] = table.get(value, 0) + 1
        out.field_of_view_deg = max(fovs, key=fovs.get) if fovs else None
        out.max_range_m = max(ranges, key=ranges.get) if ranges else None
        out.messages = dict(state.messages)
        if state.odom_out_of_order:
            out.messages["ODOM (out of order, ignored)"] = state.odom_out_of_order
        if state.stamps_clamped:
            out.messages[f"{state.stream_kind} (stamp before the previous scan's, clamped)"] = state.stamps_clamped
        return out

    def close(self) -> None:
        """Close the files of any iteration still open."""
        for fh in list(self._handles):
            fh.close()
        self._handles.clear()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------- writing
def _num(value: float, digits: int) -> str:
    """Fixed-point with trailing zeros trimmed: compact, and exact to 10^-digits."""
    text = f"{value:.{digits}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _finite(value: float, what: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return v


def _pose_text(pose: Pose, what: str) -> str:
    return " ".join(_num(_finite(v, f"{what}.{k}"), 6) for k, v in zip("xy", (pose.x, pose.y))) + " " + _num(
        _finite(pose.theta, f"{what}.theta"), 7
    )


_WRITER_HEADER = """\
# CARMEN Logfile
# file format is one message per line
# message_name [message contents] ipc_timestamp ipc_hostname logger_timestamp
# message formats defined: PARAM ODOM RAWLASER1 ROBOTLASER1
# PARAM param_name param_value
# ODOM x y theta tv rv accel
# RAWLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode num_readings [range_readings] num_remissions [remission values]
# ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode num_readings [range_readings] num_remissions [remission values] laser_pose_x laser_pose_y laser_pose_theta robot_pose_x robot_pose_y robot_pose_theta laser_tv laser_rv forward_safety_dist side_safty_dist turn_axis
# written by objectmap
"""


class CarmenWriter:
    """Write scans as a CARMEN log that :class:`CarmenReader` reads back.

    Scans with odometry become ``ROBOTLASER1`` lines, the lossless kind: they
    carry start angle, field of view, resolution, max range, the laser pose
    and the robot pose. Scans without odometry become ``RAWLASER1`` lines (no
    pose), which the reader pairs with any ``ODOM`` lines written with
    :meth:`write_odometry`. The first scan fixes the kind; mixing raises.
    The sensor offset is stored as ``robot_frontlaser_*offset`` PARAMs,
    written again whenever it changes. A scan without ``logged_pose`` is
    written with laser pose = odometry ∘ sensor_offset, and so reads back
    with that ``logged_pose``.

    Ranges are written to 10⁻⁵ m, poses to 10⁻⁶ m / 10⁻⁷ rad, stamps to
    10⁻⁶ s, angles exactly. ``path_or_fileobj`` is a path (gzipped when it
    ends in ``.gz`` or ``compress=True``) or an open text or binary file,
    which :meth:`close` leaves open."""

    def __init__(
        self,
        path_or_fileobj: str | os.PathLike | IO[Any],
        *,
        params: Mapping[str, object] | None = None,
        compress: bool | None = None,
        host: str = "objectmap",
    ) -> None:
        if not host or not host.isascii() or any(c.isspace() for c in host):
            raise ValueError(f"host must be one ASCII word, got {host!r}")
        self.host = host
        self._owned: list[IO[Any]] = []  # layers we opened, closed innermost first
        if isinstance(path_or_fileobj, (str, os.PathLike)):
            path = os.fspath(path_or_fileobj)
            gz = path.endswith(".gz") if compress is None else compress
            binary: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed by close()
            self._owned.append(binary)
            self._base: IO[Any] = binary
        else:
            self._base = path_or_fileobj
            gz = bool(compress)
            binary = path_or_fileobj  # type: ignore[assignment]
        if gz:
            if isinstance(self._base, io.TextIOBase):
                raise ValueError("compress=True needs a binary file object, got a text one")
            binary = gzip.GzipFile(fileobj=binary, mode="wb", mtime=0)
            self._owned.append(binary)
        # A text layer put directly on the caller's binary file is detached,
        # not closed, at the end, so the caller's file stays open.
        self._detach_text = False
        if isinstance(binary, io.TextIOBase):
            self._text: IO[str] = binary  # type: ignore[assignment]
        else:
            self._text = io.TextIOWrapper(binary, encoding="ascii", newline="\n", write_through=True)
            self._detach_text = binary is path_or_fileobj
            if not self._detach_text:
                self._owned.append(self._text)
        self._gzip = binary if gz else None
        self._closed = False
        self._mode: str | None = None  # "ROBOTLASER1" or "RAWLASER1", fixed by the first scan
        self._offset: Pose | None = None
        self._first_stamp: float | None = None
        self._last_stamp: float | None = None
        self.scans_written = 0
        self._text.write(_WRITER_HEADER)
        for name, value in (params or {}).items():
            self.write_param(name, value)

    # -------------------------------------------------------------- lines
    def _line(self, text: str) -> None:
        if self._closed:
            raise ValueError("the CarmenWriter is closed")
        self._text.write(text + "\n")

    def _trailer(self, stamp: float) -> str:
        if self._first_stamp is None:
            self._first_stamp = stamp
        return f"{stamp:.6f} {self.host} {stamp - self._first_stamp:.6f}"

    def write_param(self, name: str, value: object, stamp: float = 0.0) -> None:
        """A ``PARAM name value`` line (value: one ASCII word or a number)."""
        text = _num(float(value), 9) if isinstance(value, float) else str(value)
        if not _PARAM_NAME.match(name):
            raise ValueError(f"PARAM name must be one word of letters, digits, '_', '.', '-', got {name!r}")
        if not text or not text.isascii() or any(c.isspace() for c in text):
            raise ValueError(f"PARAM {name} value must be one ASCII word, got {value!r}")
        self._line(f"PARAM {name} {text} {_finite(stamp, 'stamp'):.6f} {self.host} 0")

    def write_odometry(self, stamp: float, pose: Pose, tv: float = 0.0, rv: float = 0.0, accel: float = 0.0) -> None:
        """An ``ODOM x y theta tv rv accel`` line."""
        stamp = _finite(stamp, "ODOM stamp")
        rates = " ".join(_num(_finite(v, k), 6) for k, v in (("tv", tv), ("rv", rv), ("accel", accel)))
        self._line(f"ODOM {_pose_text(pose, 'odometry')} {rates} {self._trailer(stamp)}")

    def write_scan(self, scan: Scan, laser_pose: Pose | None = None) -> None:
        """One scan as a ROBOTLASER1 (with odometry) or RAWLASER1 line.

        ``laser_pose`` (default ``scan.logged_pose``, else odometry ∘ offset)
        is the laser pose stored on a ROBOTLASER1 line."""
        n = scan.num_beams
        if n < 1:
            raise ValueError(f"scan {scan.index} has no beams; CARMEN laser messages need at least one")
        stamp = _finite(scan.stamp, f"scan {scan.index} stamp")
        if self._last_stamp is not None and stamp < self._last_stamp - STAMP_TOLERANCE_S:
            raise ValueError(
                f"scan {scan.index} stamp {stamp:.6f} is earlier than the previous scan's {self._last_stamp:.6f}; "
                "CARMEN readers expect scans in time order"
            )
        mode = "RAWLASER1" if scan.odometry is None else "ROBOTLASER1"
        if self._mode is None:
            self._mode = mode
        elif mode != self._mode:
            has = "has no" if scan.odometry is None else "has"
            raise ValueError(
                f"scan {scan.index} {has} odometry, unlike the first scan; one log holds either "
                "ROBOTLASER1 (with odometry) or RAWLASER1 (without) lines"
            )
        if scan.odometry is None and laser_pose is not None:
            raise ValueError(f"scan {scan.index}: a laser pose needs the robot pose too, but scan.odometry is None")
        angles = scan.angles
        start = _finite(angles[0], f"scan {scan.index} angles[0]")
        increment = float((angles[-1] - angles[0]) / (n - 1)) if n > 1 else 0.0
        if n > 2 and np.max(np.abs(angles - (start + increment * np.arange(n)))) > 1e-6:
            raise ValueError(f"scan {scan.index}: beam angles are not evenly spaced; CARMEN stores start + resolution")
        max_range = _finite(scan.max_range, f"scan {scan.index} max_range")
        if max_range <= 0.0:
            raise ValueError(f"scan {scan.index}: max_range must be positive, got {max_range}")
        offset = scan.sensor_offset
        if self._offset is None or offset != self._offset:
            for suffix, value in (("offset", offset.x), ("side_offset", offset.y), ("angular_offset", offset.theta)):
                value = _finite(value, f"scan {scan.index} sensor_offset")
                self.write_param(f"robot_frontlaser_{suffix}", value, stamp)
            self._offset = offset
        ranges = " ".join(_num(r, 5) for r in scan.ranges.tolist())
        head = (
            f"{mode} 99 {start!r} {increment * (n - 1)!r} {increment!r} {_num(max_range, 6)} 0.01 0 "
            f"{n} {ranges} 0"
        )
        if scan.odometry is None:
            self._line(f"{head} {self._trailer(stamp)}")
        else:
            pose = laser_pose or scan.logged_pose or scan.odometry.compose(offset)
            self._line(
                f"{head} {_pose_text(pose, 'laser_pose')} {_pose_text(scan.odometry, 'odometry')} "
                f"0 0 0 0 0 {self._trailer(stamp)}"
            )
        self._last_stamp = stamp if self._last_stamp is None else max(stamp, self._last_stamp)
        self.scans_written += 1

    # -------------------------------------------------------------- files
    def flush(self, fsync: bool = False) -> None:
        """Push written lines to the OS; with ``fsync`` also to the disk
        (skipped for file objects without a file descriptor). A gzip stream
        is sync-flushed so the file so far decompresses."""
        self._text.flush()
        if self._gzip is not None:
            self._gzip.flush()
        self._base.flush()
        if fsync:
            try:
                fd = self._base.fileno()
            except (AttributeError, OSError, io.UnsupportedOperation):
                return
            os.fsync(fd)

    def close(self) -> None:
        if self._closed:
            return
        self.flush()
        self._closed = True
        if self._detach_text:
            self._text.detach()  # type: ignore[attr-defined]
        for layer in reversed(self._owned):
            layer.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_carmen(
    path: str | os.PathLike,
    scans: Iterable[Scan],
    *,
    params: Mapping[str, object] | None = None,
    compress: bool | None = None,
) -> int:
    """Write ``scans`` to ``path`` atomically (a temporary file in the same
    folder, fsynced, then renamed over ``path``); gzipped when ``path`` ends
    in ``.gz``. Returns how many scans were written."""
    path = Path(path)
    gz = path.name.endswith(".gz") if compress is None else compress
    with atomic_open(path, "wb") as fh, CarmenWriter(fh, params=params, compress=gz) as writer:
        for scan in scans:
            writer.write_scan(scan)
    return writer.scans_written
