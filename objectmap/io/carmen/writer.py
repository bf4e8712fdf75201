"""The writer: scans, odometry and parameters as a CARMEN log the reader reads back."""

from __future__ import annotations

import gzip
import io
import math
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any, Self

import numpy as np

from objectmap.io.atomic import atomic_open
from objectmap.io.carmen.messages import STAMP_TOLERANCE_S
from objectmap.types import Pose, Scan

_PARAM_NAME = re.compile(r"[A-Za-z0-9_.\-]+\Z")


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
