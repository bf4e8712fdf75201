"""One pass over a log: each line parsed into odometry, parameters and laser messages, and scans made of them."""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections import deque
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from objectmap.io.carmen.errors import CarmenFormatError, CarmenLineError
from objectmap.io.carmen.lines import _first_words, _HashingRaw, _lines, _open_binary, _sniff
from objectmap.io.carmen.messages import (
    _LASER_MESSAGES,
    _LISTED_UNKNOWN,
    _NAME,
    _NEW_HEADER,
    _OLD_TRAILING,
    _RAW_TRAILING,
    _ROBOT_TRAILING,
    DEFAULT_MAX_RANGE_M,
    KNOWN_MESSAGES,
    MAX_LINE_BYTES,
    MAX_MESSAGE_NAMES,
    MAX_OFFSET_M,
    MAX_PENDING_SCANS,
    MAX_WARNINGS,
    ODOM_HISTORY,
    ODOM_WAIT_S,
    STAMP_TOLERANCE_S,
    _LaserParams,
    _LaserRecord,
    _param_table,
    _wrap,
    guess_old_laser_geometry,
)
from objectmap.types import Pose, Scan, interpolate_pose

if TYPE_CHECKING:  # the reader runs a pass; a pass reports to its reader
    from objectmap.io.carmen.reader import CarmenReader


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
