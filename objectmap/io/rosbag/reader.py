"""The streaming reader: topics and frames chosen when opened, scans paired with the odometry at their stamps."""

from __future__ import annotations

import bisect
import contextlib
import itertools
import math
from collections import deque
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Self

import numpy as np

from objectmap.io.bagzip import extracted_bag
from objectmap.io.base import LogSummary
from objectmap.io.rosbag.errors import _READ_ERRORS, BagFormatError, BagMessageError
from objectmap.io.rosbag.frames import _odometry_pairs, _TfTree, normalize_frame, quaternion_yaw
from objectmap.io.rosbag.messages import LASER_SCAN, ODOMETRY, TF_MESSAGE, OdometrySource, _Sample, _stamp
from objectmap.io.rosbag.storage import _bag_kind, _describe_topics, _open_any_reader, _stream, _topics_of_type
from objectmap.types import Pose, Scan, wrap_angle

_MAX_WARNINGS = 20
# How far (in scan time) the scans may run ahead of a scan still waiting for
# odometry before it is released anyway: covers odometry recorded late.
_MAX_WAIT_S = 2.0
# How much of the bag's transforms the pre-pass reads before giving up on
# finding the base → laser chain (static transforms come in the first second).
_PREPASS_S = 10.0


class BagReader:
    """Streams :class:`~objectmap.types.Scan` objects out of a ROS bag (see the
    module docstring for the conventions).

    ``scan_topic``: the LaserScan topic; needed only when the bag has several.
    ``odom_topic``: an Odometry topic, or a TFMessage topic (``"/tf"``) to read
    the odometry from the ``odom_frame → base_frame`` transform; by default the
    bag's only Odometry topic, else ``/tf`` when it holds such a transform.
    ``odom_frame``/``base_frame``: the frames of that transform (found by name
    otherwise: a parent like ``odom``, a child like ``base_link`` or
    ``base_footprint``); ``base_frame`` is also the frame ``sensor_offset`` is
    expressed in (by default the Odometry messages' ``child_frame_id``).
    ``skip_bad_lines``: skip bad messages (counted in :attr:`skipped`) instead
    of raising :class:`BagMessageError`. ``min_range``/``max_range`` (m): see
    the module docstring. ``max_odom_gap_s``: how far the nearest odometry
    sample may be from a scan's stamp for the scan to get a pose.

    The bag is opened, and the topics and frames chosen, in the constructor,
    so a bag that cannot be used fails there with a :class:`BagFormatError`.
    Iterating again re-reads the bag from the start.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        scan_topic: str | None = None,
        odom_topic: str | None = None,
        odom_frame: str | None = None,
        base_frame: str | None = None,
        skip_bad_lines: bool = False,
        min_range: float = 0.05,
        max_range: float | None = None,
        max_odom_gap_s: float = 0.25,
    ) -> None:
        if not (math.isfinite(min_range) and min_range >= 0.0):
            raise ValueError(f"min_range must be a finite number >= 0 m, got {min_range!r}")
        if max_range is not None and not (math.isfinite(max_range) and max_range > min_range):
            raise ValueError(f"max_range must be finite and > min_range ({min_range} m), got {max_range!r}")
        if not (math.isfinite(max_odom_gap_s) and max_odom_gap_s >= 0.0):
            raise ValueError(f"max_odom_gap_s must be a finite number >= 0 s, got {max_odom_gap_s!r}")
        self.path = str(path)
        self.skip_bad_lines = skip_bad_lines
        self.min_range = float(min_range)
        self.max_range = None if max_range is None else float(max_range)
        self.max_odom_gap_s = float(max_odom_gap_s)
        self.skipped = 0
        self.warnings: list[str] = []
        self.dropped_no_odometry = 0
        self.odometry: OdometrySource | None = None
        self.sensor_offset = Pose()
        self._flip_angles = False
        self._warned: set[str] = set()
        self._closed = False

        # A .bag.zip is read from its extracted member, removed again on close.
        self._extracted = contextlib.ExitStack()
        try:
            self._bag_path, self._reader = _open_any_reader(self._extracted.enter_context(extracted_bag(path)))
        except BaseException:
            self._extracted.close()
            raise
        try:
            self.format = _bag_kind(self._bag_path)
            self.scan_topic = self._choose_scan_topic(scan_topic)
            self._scan_conns = [c for c in self._reader.connections if c.topic == self.scan_topic]
            self.laser_frame = self._first_scan_frame()
            self._resolve_frames(odom_topic, odom_frame, base_frame)
        except BaseException:
            self.close()
            raise
        # What the constructor found stays at the head of every pass's warnings.
        self._setup_warnings = list(self.warnings)

    # ------------------------------------------------------------------ setup

    def _stream(self, conns) -> Iterator[tuple[object, int, bytes, int]]:
        return _stream(self._reader, self.path, conns)

    def _choose_scan_topic(self, scan_topic: str | None) -> str:
        candidates = _topics_of_type(self._reader, LASER_SCAN)
        if not candidates:
            raise BagFormatError(
                self.path, f"no {LASER_SCAN} topic in the bag; topics: {_describe_topics(self._reader)}"
            )
        if scan_topic is not None:
            if scan_topic not in candidates:
                raise BagFormatError(
                    self.path,
                    f"scan_topic {scan_topic!r} is not a {LASER_SCAN} topic of the bag; "
                    f"LaserScan topics: {', '.join(candidates)}",
                )
            return scan_topic
        if len(candidates) > 1:
            raise BagFormatError(
                self.path, f"several {LASER_SCAN} topics, choose one with scan_topic: {', '.join(candidates)}"
            )
        return candidates[0]

    def _first_header_frames(self, topic: str) -> tuple[str, str]:
        """(header.frame_id, child_frame_id or "") of the first decodable message."""
        conns = [c for c in self._reader.connections if c.topic == topic]
        for conn, _, raw, _ in itertools.islice(self._stream(conns), 100):
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except _READ_ERRORS:
                continue  # a bad message: the streaming pass will report it
            return normalize_frame(msg.header.frame_id), normalize_frame(getattr(msg, "child_frame_id", ""))
        return "", ""

    def _first_scan_frame(self) -> str:
        """The laser's tf frame, from the first decodable scan message."""
        return self._first_header_frames(self.scan_topic)[0]

    def _resolve_frames(self, odom_topic: str | None, odom_frame: str | None, base_frame: str | None) -> None:
        """Choose the odometry source, then read the first transforms to find
        the base → laser chain (and, for odometry on tf, its frames)."""
        odom_frame = None if odom_frame is None else normalize_frame(odom_frame)
        base_frame = None if base_frame is None else normalize_frame(base_frame)
        odometry_topics = _topics_of_type(self._reader, ODOMETRY)
        tf_topics = _topics_of_type(self._reader, TF_MESSAGE)
        tf_odom_topic: str | None = None
        if odom_topic is not None:
            if odom_topic in tf_topics:
                tf_odom_topic = odom_topic
            elif odom_topic not in odometry_topics:
                raise BagFormatError(
                    self.path,
                    f"odom_topic {odom_topic!r} is neither a {ODOMETRY} nor a {TF_MESSAGE} topic of the bag; "
                    f"topics: {_describe_topics(self._reader)}",
                )
        elif len(odometry_topics) > 1:
            raise BagFormatError(
                self.path, f"several {ODOMETRY} topics, choose one with odom_topic: {', '.join(odometry_topics)}"
            )
        elif odometry_topics:
            odom_topic = odometry_topics[0]
        elif tf_topics:
            tf_odom_topic = "/tf" if "/tf" in tf_topics else tf_topics[0]

        if odom_topic is not None and tf_odom_topic is None:
            parent, child = self._first_header_frames(odom_topic)
            base_frame = base_frame or child
            self.odometry = OdometrySource(odom_topic, ODOMETRY, odom_frame or parent, base_frame)

        tree = self._prepass_tf(tf_topics, tf_odom_topic is not None, odom_frame, base_frame)

        if tf_odom_topic is not None:
            pairs = _odometry_pairs(tree, odom_frame, base_frame)
            if len(pairs) == 1:
                odom_frame, base_frame = pairs[0]
                self.odometry = OdometrySource(tf_odom_topic, TF_MESSAGE, odom_frame, base_frame)
            elif len(pairs) > 1:
                raise BagFormatError(
                    self.path,
                    f"several odometry-like transforms on {tf_odom_topic}, choose with odom_frame/base_frame: "
                    + ", ".join(f"{p} -> {c}" for p, c in pairs),
                )
            elif odom_topic is not None or odom_frame is not None:
                # Asked for explicitly, so its absence is an error, not "no odometry".
                raise BagFormatError(
                    self.path,
                    f"no odometry transform {odom_frame or '<odom>'} -> {base_frame or '<base_link>'} on "
                    f"{tf_odom_topic}; transforms seen: "
                    + (", ".join(f"{p} -> {c}" for p, c in tree.edges()) or "none"),
                )

        base = self.odometry.base_frame if self.odometry else base_frame
        if base and self.laser_frame and base != self.laser_frame:
            offset = tree.lookup(base, self.laser_frame)
            if offset is None:
                self._warn(
                    f"no transform links {base} to the laser frame {self.laser_frame} "
                    f"in the first {_PREPASS_S:.0f} s of tf; sensor_offset is the identity"
                )
            else:
                self._set_offset(offset)

    def _prepass_tf(
        self, tf_topics: list[str], need_odom: bool, odom_frame: str | None, base_frame: str | None
    ) -> _TfTree:
        """Read the first transforms until the frames we need are linked (or
        ``_PREPASS_S`` of them have gone by)."""
        tree = _TfTree()
        conns = [c for c in self._reader.connections if c.topic in tf_topics]

        def linked() -> bool:
            base = self.odometry.base_frame if self.odometry else base_frame
            if need_odom:
                pairs = _odometry_pairs(tree, odom_frame, base_frame)
                if not pairs:
                    return False
                base = pairs[0][1]
            if not base or not self.laser_frame or base == self.laser_frame:
                return True
            return tree.lookup(base, self.laser_frame) is not None

        first_ns: int | None = None
        for conn, t_ns, raw, _ in self._stream(conns):
            first_ns = t_ns if first_ns is None else first_ns
            if (t_ns - first_ns) * 1e-9 > _PREPASS_S:
                break
            try:
                transforms = self._reader.deserialize(raw, conn.msgtype).transforms
                for transform in transforms:
                    tree.add(transform)
            except (*_READ_ERRORS, AttributeError):
                continue  # one bad tf message does not hide the others
            if linked():
                break
        return tree

    def _set_offset(self, m: np.ndarray) -> None:
        """Project a 3D base → laser transform to the plane: position, and the
        heading of the laser's x axis."""
        yaw = math.atan2(m[1, 0], m[0, 0])
        self.sensor_offset = Pose(float(m[0, 3]), float(m[1, 3]), float(wrap_angle(yaw)))
        if m[2, 2] < 0.0:
            self._flip_angles = True
            self._warn(f"laser frame {self.laser_frame} is mounted upside down; beam angles are negated")
        elif m[2, 2] < math.cos(math.radians(5.0)):
            tilt = math.degrees(math.acos(min(1.0, m[2, 2])))
            self._warn(f"laser frame {self.laser_frame} is tilted {tilt:.1f} deg; scans are treated as planar")

    def _warn(self, message: str) -> None:
        if len(self.warnings) < _MAX_WARNINGS:
            self.warnings.append(message)

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._warn(message)

    def _start_pass(self) -> None:
        self.skipped = 0
        self.dropped_no_odometry = 0
        self.warnings = list(self._setup_warnings)
        self._warned = set()

    # --------------------------------------------------------------- decoding

    def _bad(self, topic: str, index: int, message: str) -> None:
        """Raise, or count and remember, a bad message."""
        err = BagMessageError(self.path, message, f"{topic}#{index}")
        if not self.skip_bad_lines:
            raise err
        self.skipped += 1
        self._warn(str(err))

    def _decode_scan(self, conn, raw, t_ns: int, index: int) -> Scan | None:
        """LaserScan → Scan (no odometry yet, index 0), or None if skipped."""
        try:
            msg = self._reader.deserialize(raw, conn.msgtype)
            ranges = np.asarray(msg.ranges, dtype=np.float64)
            angle_min = float(msg.angle_min)
            angle_increment = float(msg.angle_increment)
            range_min = float(msg.range_min)
            range_max = float(msg.range_max)
            stamp = _stamp(msg.header)
            frame = normalize_frame(msg.header.frame_id)
        except (*_READ_ERRORS, AttributeError, TypeError) as err:
            self._bad(conn.topic, index, f"cannot decode {conn.msgtype}: {err}")
            return None
        if ranges.ndim != 1 or len(ranges) == 0:
            self._bad(conn.topic, index, "LaserScan has no ranges")
            return None
        if not (math.isfinite(angle_min) and math.isfinite(angle_increment) and angle_increment != 0.0):
            self._bad(
                conn.topic,
                index,
                f"LaserScan angles unusable: angle_min={angle_min}, angle_increment={angle_increment}",
            )
            return None
        max_range = self.max_range if self.max_range is not None else range_max
        if not (math.isfinite(max_range) and max_range > 0.0):
            self._bad(conn.topic, index, f"LaserScan range_max={range_max} is not a positive finite number")
            return None
        min_range = max(range_min if math.isfinite(range_min) else 0.0, self.min_range)
        if stamp <= 0.0:
            # A driver that never filled the header: the receive time is the best we have.
            stamp = t_ns * 1e-9
            self._warn_once("stamp", f"{conn.topic}#{index}: header stamp is zero; using the bag's receive time")
        if frame != self.laser_frame:
            self._warn_once(
                "frame", f"{conn.topic}#{index}: frame {frame!r} differs from the first scan's {self.laser_frame!r}"
            )
        if self._flip_angles:
            angle_min, angle_increment = -angle_min, -angle_increment
        return Scan.from_ranges(
            stamp,
            ranges,
            angle_min,
            angle_increment,
            max_range=max_range,
            min_range=min_range,
            sensor_offset=self.sensor_offset,
        )

    def _decode_odometry(self, conn, raw, t_ns: int, index: int) -> list[_Sample]:
        """Odometry or TFMessage → the samples of the odometry transform in it."""
        src = self.odometry
        assert src is not None
        try:
            msg = self._reader.deserialize(raw, conn.msgtype)
            if src.msgtype == ODOMETRY:
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                poses = [(_stamp(msg.header), p.x, p.y, q)]
            else:
                poses = [
                    (_stamp(t.header), t.transform.translation.x, t.transform.translation.y, t.transform.rotation)
                    for t in msg.transforms
                    if normalize_frame(t.header.frame_id) == src.odom_frame
                    and normalize_frame(t.child_frame_id) == src.base_frame
                ]
        except (*_READ_ERRORS, AttributeError, TypeError) as err:
            self._bad(conn.topic, index, f"cannot decode {conn.msgtype}: {err}")
            return []
        out = []
        for stamp, x, y, q in poses:
            qn = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(qn) and qn > 1e-12):
                self._bad(conn.topic, index, f"odometry pose is not finite or has a zero quaternion: x={x}, y={y}")
                continue
            out.append(_Sample(stamp if stamp > 0.0 else t_ns * 1e-9, x, y, quaternion_yaw(q.x, q.y, q.z, q.w)))
        return out

    # -------------------------------------------------------------- streaming

    def _pose_at(self, stamps: list[float], samples: list[_Sample], t: float) -> Pose | None:
        """Odometry at ``t``: interpolated between the bracketing samples, or
        the nearest one; None unless a sample lies within ``max_odom_gap_s``."""
        i = bisect.bisect_left(stamps, t)
        before = samples[i - 1] if i > 0 else None
        after = samples[i] if i < len(samples) else None
        gap = min(
            t - before.stamp if before else math.inf,
            after.stamp - t if after else math.inf,
        )
        if gap > self.max_odom_gap_s:
            return None
        if after is not None and after.stamp == t:
            return Pose(after.x, after.y, after.theta)
        if before is None or after is None:
            s = before or after
            return Pose(s.x, s.y, s.theta)
        f = (t - before.stamp) / (after.stamp - before.stamp)
        theta = before.theta + f * float(wrap_angle(after.theta - before.theta))
        return Pose(
            before.x + f * (after.x - before.x),
            before.y + f * (after.y - before.y),
            float(wrap_angle(theta)),
        )

    def __iter__(self) -> Iterator[Scan]:
        self._start_pass()
        if self.odometry is None:
            yield from self._iter_without_odometry()
            return
        odom_conns = [c for c in self._reader.connections if c.topic == self.odometry.topic]
        pending: deque[Scan] = deque()  # scans waiting for odometry past their stamp
        samples: list[_Sample] = []  # the odometry window, in stamp order
        stamps: list[float] = []  # their stamps, for bisection
        emitted = 0

        def release(scan: Scan) -> Scan | None:
            nonlocal emitted
            pose = self._pose_at(stamps, samples, scan.stamp)
            if pose is None:
                self.dropped_no_odometry += 1
                self._warn_once(
                    "dropped",
                    f"scan at t={scan.stamp:.3f} has no odometry within {self.max_odom_gap_s} s; "
                    "such scans are dropped (see dropped_no_odometry)",
                )
                return None
            emitted += 1
            return replace(scan, odometry=pose, index=emitted - 1)

        last_scan = -math.inf
        for kind, item in self._decoded(self._scan_conns + odom_conns):
            if kind == "scan":
                last_scan = item.stamp
                pending.append(item)
                # Odometry that never comes must not make us hold scans forever.
                while pending and item.stamp - pending[0].stamp > _MAX_WAIT_S:
                    if (out := release(pending.popleft())) is not None:
                        yield out
            else:
                if samples and item.stamp <= samples[-1].stamp:
                    continue  # a repeat or out of order: keep the timeline monotonic
                samples.append(item)
                stamps.append(item.stamp)
                while pending and stamps[-1] >= pending[0].stamp:
                    if (out := release(pending.popleft())) is not None:
                        yield out
            if stamps:
                # Keep the last sample before the oldest stamp any scan may still
                # need: the oldest pending scan, else the next scan (never before
                # the last one), and never more than _MAX_WAIT_S of samples.
                need = pending[0].stamp if pending else max(last_scan, stamps[-1] - _MAX_WAIT_S)
                k = bisect.bisect_right(stamps, need) - 1
                if k > 0:
                    del samples[:k]
                    del stamps[:k]
        while pending:
            if (out := release(pending.popleft())) is not None:
                yield out

    def _iter_without_odometry(self) -> Iterator[Scan]:
        for index, (_, scan) in enumerate(self._decoded(self._scan_conns)):
            yield replace(scan, index=index)

    def _decoded(self, conns) -> Iterator[tuple[str, Scan | _Sample]]:
        """("scan", Scan) and ("odom", _Sample) in receive order, bad messages
        raised or skipped, scans whose stamp goes back in time rejected."""
        last_stamp = -math.inf
        for conn, t_ns, raw, index in self._stream(conns):
            if conn.topic != self.scan_topic:
                for sample in self._decode_odometry(conn, raw, t_ns, index):
                    yield "odom", sample
                continue
            scan = self._decode_scan(conn, raw, t_ns, index)
            if scan is None:
                continue
            if scan.stamp < last_stamp:
                self._bad(
                    conn.topic, index, f"scan stamp {scan.stamp:.6f} goes back in time (previous {last_stamp:.6f})"
                )
                continue
            last_stamp = scan.stamp
            yield "scan", scan

    # ---------------------------------------------------------------- summary

    def scan_count(self) -> int:
        """The scan topic's messages, from the bag's index (scans dropped
        for want of odometry are counted all the same)."""
        return sum(c.msgcount for c in self._scan_conns)

    def summary(self) -> LogSummary:
        """Message counts from the bag's index, plus one pass over the scan
        topic for stamps, beam counts, field of view and range."""
        self._start_pass()
        out = LogSummary(path=self.path, format=self.format, has_odometry=self.odometry is not None)
        for topic, info in sorted(self._reader.topics.items()):
            out.messages[f"{topic} ({info.msgtype})"] = info.msgcount
        fov = 0.0
        for _, scan in self._decoded(self._scan_conns):
            out.scans += 1
            out.first_stamp = scan.stamp if out.first_stamp is None else out.first_stamp
            out.last_stamp = scan.stamp
            out.beams.add(scan.num_beams)
            fov = max(fov, scan.field_of_view)
            out.max_range_m = max(out.max_range_m or 0.0, scan.max_range)
        out.field_of_view_deg = math.degrees(fov) if out.scans else None
        return out

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if not self._closed:
            self._closed = True
            if self._reader.stack is not None:  # AnyReader.close() refuses a closed reader
                self._reader.close()
            self._extracted.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
