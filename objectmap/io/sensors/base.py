"""The driver interface shared by every serial laser: open a port, stream
:class:`~objectmap.types.Scan` objects, survive what serial links do.

A driver owns one port, named by path (``/dev/ttyUSB0``, a ``/dev/pts/N`` of
an emulator, a stable symlink) or by any pyserial URL (``socket://host:port``
for a serial-to-network server, ``rfc2217://...``). It is opened explicitly
with :meth:`SerialDriver.open`; nothing touches a port before that.

What a serial link does, and what the driver does about it
----------------------------------------------------------
*Garbage* (line noise, a wrong baud rate, a half telegram left from before):
the byte stream is searched for the next plausible frame start; every run of
discarded bytes that ends at a good frame is one *resync*
(:attr:`SensorStats.resyncs`, :attr:`SensorStats.bytes_skipped`). Bytes
before the first good frame after opening the port (or changing its baud
rate) are leftovers, not faults, and are not counted.

*Corruption*: a frame whose checksum does not match is a *checksum error*
and is dropped; scanning resumes one byte after its start, so a good frame
right behind it is never lost. A frame that is well formed but inconsistent
(wrong value count, a dropped byte caught by the length check) is a *bad
telegram*; :attr:`SensorStats.telegrams_bad` counts both kinds.

*Stalls*: no byte for ``stall_s`` while streaming is one stall; the driver
keeps reading, and after ``restart_after_s`` of silence it asks the sensor to
stream again (a sensor that reset itself stops streaming).

*Disconnects*: when the port fails (a USB adapter unplugged, the emulator's
pty closed) the complete frames already received are kept, the port is
closed, and the path is polled with exponential backoff (from 50 ms up to
``reconnect_max_s``) until it exists and the handshake succeeds again.

Only :meth:`SerialDriver.open` raises for a port that is missing or a sensor
that does not answer (a :class:`SensorError` naming the port and what was
expected). After a first successful open, every failure is survived and
counted.

Time
----
``Scan.stamp`` is the *host receive time* of the telegram's last byte: the
wall clock (``time.time()`` when the port was opened) carried forward by the
monotonic clock, so stamps never step back when NTP adjusts the wall clock.
"Receive time" is when the read that delivered that byte returned, so it
includes the sensor's transmission, the OS's latency and the reader
thread's wake-up (it shares the interpreter with the pipeline: a few ms,
more while a long GTSAM call holds the interpreter; see
``bench/live_latency.py``).

Sensors that have a clock of their own (Hokuyo: 24-bit milliseconds) also
give ``Scan.sensor_stamp``: that clock in seconds, unwrapped, and
:class:`~objectmap.io.sensors.clock.ClockOffset` estimates ``host − sensor`` as a running minimum (the
least-delayed telegram is the best estimate of the true offset), allowed to
creep up by a bounded drift so a sensor clock that runs slow is followed.
With ``stamps="sensor"`` the driver stamps scans ``sensor_stamp + offset``
instead: the jitter of USB and of the OS's scheduling is removed, the
offset's own error remains. The SICK LMS2xx has no clock in its
measured-value telegram, so its scans always carry host time and
``sensor_stamp`` None. Each :class:`Reading` keeps both times and the offset.
"""

from __future__ import annotations

import abc
import math
import os
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from typing import Any, Literal, Self

import serial
from serial import SerialException

from objectmap.errors import InputError
from objectmap.io.sensors.clock import ClockOffset
from objectmap.types import Pose, Scan

_BACKOFF_START_S = 0.05
_MAX_BUFFER = 1 << 16  # a flood of garbage never grows the buffer past this


class SensorError(InputError):
    """A serial laser that is missing, silent or not the sensor expected.

    The message names the port and what was expected there."""

    def __init__(self, port: str, message: str) -> None:
        self.port = str(port)
        self.message = message
        super().__init__(f"{self.port}: {message}")


@dataclass
class SensorStats:
    """What the link did, for ``run.json`` and for tests against injected faults."""

    telegrams_ok: int = 0  # scans decoded
    telegrams_bad: int = 0  # frames dropped: checksum errors + inconsistent frames
    checksum_errors: int = 0
    resyncs: int = 0  # runs of discarded bytes that ended at a good frame
    bytes_skipped: int = 0  # while streaming
    bytes_received: int = 0
    stalls: int = 0
    restarts: int = 0  # streaming re-requested after a long stall
    disconnects: int = 0
    reconnects: int = 0
    bytes_lost_on_disconnect: int = 0  # a partial frame in the buffer when the port failed
    status_errors: int = 0  # sensor replies with an error status (laser, motor ...)
    clock_offset_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, eq=False)
class Reading:
    """One scan as received: the scan plus the timing the driver saw.

    ``host_time`` is the receive time of the telegram's last byte (wall clock
    carried by the monotonic clock; see the module doc), ``host_monotonic``
    the same instant on ``time.monotonic()`` (for latency measurements),
    ``sensor_time`` the sensor's own clock in seconds (unwrapped; None when it
    has none) and ``clock_offset`` the current estimate of host − sensor."""

    scan: Scan
    host_time: float
    host_monotonic: float
    sensor_time: float | None = None
    clock_offset: float | None = None
    sequence: int = 0


def is_url(port: str) -> bool:
    """A pyserial URL (``socket://``, ``rfc2217://``, ``loop://``) rather than a device path."""
    return "://" in port


def socket_connect_timeout_s() -> float:
    """How long pyserial waits for a ``socket://`` peer to take the connection
    (its own constant: a peer that never answers fails after this, not never)."""
    from serial.urlhandler import protocol_socket

    return float(getattr(protocol_socket, "POLL_TIMEOUT", 5))


def _open_failure(port: str, exc: Exception) -> str:
    """Why ``port`` did not open, in terms of what to check."""
    text = str(exc)
    if port.startswith("socket://"):
        if "timed out" in text:
            return (f"no answer within {socket_connect_timeout_s():g} s: nothing at that address took the "
                    "connection (is the serial-to-network server running, is the address right, "
                    "does a firewall drop it?)")
        if "refused" in text:
            return "connection refused: nothing listens at that address and port"
    return f"cannot open the port: {exc}"


class SerialDriver(abc.ABC):
    """A laser on a serial port: ``open()``, then ``read()`` or iterate.

    Subclasses implement the protocol: :meth:`_handshake` (after the port is
    opened: find the sensor, configure it, start streaming), :meth:`_restart`
    (ask for streaming again after a long stall) and :meth:`_extract` (take
    the next complete frame off ``self._buf``, return a :class:`Reading` for a
    scan, handle anything else, or return None when more bytes are needed).

    Parameters
    ----------
    port
        Device path or pyserial URL.
    baud
        The baud rate to run at (the protocol's default when None).
    min_range, max_range
        ``min_range`` marks shorter readings invalid (as ``sensor.min_range_m``
        does for logs); ``max_range`` overrides the sensor's own limit.
    sensor_offset
        The laser's pose on the robot base, copied into every scan.
    stamps
        ``"host"`` (default) or ``"sensor"``: see the module doc.
    read_timeout
        Longest a :meth:`read` call blocks waiting for bytes, unless given.
    stall_s, restart_after_s, reconnect_max_s
        Stall detection, re-requesting the stream, longest reconnect backoff.
    serial_factory
        ``(port, baudrate, timeout) -> serial port``; pyserial's
        ``serial_for_url`` by default (tests may pass a fake).
    """

    protocol: str = "serial laser"
    default_baud: int = 9600

    def __init__(
        self,
        port: str,
        baud: int | None = None,
        *,
        min_range: float = 0.0,
        max_range: float | None = None,
        sensor_offset: Pose | None = None,
        stamps: Literal["host", "sensor"] = "host",
        read_timeout: float = 0.1,
        stall_s: float = 1.0,
        restart_after_s: float | None = None,
        reconnect_max_s: float = 2.0,
        serial_factory: Callable[..., Any] | None = None,
    ) -> None:
        if stamps not in ("host", "sensor"):
            raise ValueError(f"stamps must be 'host' or 'sensor', got {stamps!r}")
        self.port_name = str(port)
        self.baud = int(baud) if baud is not None else self.default_baud
        self.min_range = float(min_range)
        self.max_range_override = max_range
        self.sensor_offset = sensor_offset or Pose()
        self.stamps = stamps
        self.read_timeout = float(read_timeout)
        self.stall_s = float(stall_s)
        self.restart_after_s = float(restart_after_s) if restart_after_s is not None else 2.0 * self.stall_s
        self.reconnect_max_s = float(reconnect_max_s)
        self._factory = serial_factory
        self.stats = SensorStats()
        self.info: dict[str, Any] = {}  # what the sensor said about itself
        #: Called (from the reading thread) with one line when the link drops and when it is back.
        self.on_link: Callable[[str], None] | None = None
        self._dropped_at: float | None = None
        self.clock = ClockOffset(self.clock_wrap_s)
        self._port: Any = None
        self._opened_once = False
        self._closed = False
        self._buf = bytearray()
        self._buf_base = 0  # absolute stream offset of _buf[0]
        self._chunks: deque[tuple[int, float]] = deque()  # (absolute end offset, monotonic time)
        self._pending: deque[Reading] = deque()
        self._skipping = False
        self._fresh = True  # nothing good seen since the port was (re)opened
        self._handshaking = False
        self._sequence = 0
        self._mono0 = time.monotonic()
        self._wall0 = time.time()
        self._last_rx = self._mono0
        self._in_stall = False
        self._last_restart = self._mono0
        self._next_attempt = 0.0
        self._backoff = _BACKOFF_START_S
        self._last_stamp = -math.inf

    # ------------------------------------------------------------ protocol
    clock_wrap_s: float | None = None  # how often the sensor's clock wraps (None: no clock)

    @abc.abstractmethod
    def _handshake(self) -> None:
        """Port just opened: find the sensor, configure it, start streaming.
        Raise :class:`SensorError` when it does not answer as expected."""

    @abc.abstractmethod
    def _restart(self) -> None:
        """Ask a silent sensor to stream again (after a long stall)."""

    @abc.abstractmethod
    def _extract(self) -> Reading | None:
        """Take the next frame off ``self._buf`` (see the class doc)."""

    # ---------------------------------------------------------- open/close
    def open(self) -> Self:
        """Open the port and run the handshake; raises :class:`SensorError`."""
        if self._closed:
            raise SensorError(self.port_name, "the driver was closed; make a new one")
        if not self._path_exists():
            raise SensorError(
                self.port_name,
                f"no such device; expected the {self.protocol}'s serial port (e.g. /dev/ttyUSB0, /dev/ttyACM0) "
                "or the path `objectmap emulate` printed",
            )
        try:
            self._connect()
        except (SerialException, OSError) as exc:
            self._close_port()
            raise SensorError(self.port_name, _open_failure(self.port_name, exc)) from None
        except SensorError:
            self._close_port()
            raise
        self._opened_once = True
        return self

    def close(self) -> None:
        self._closed = True
        self._close_port()

    def __enter__(self) -> Self:
        return self if self._port is not None else self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _path_exists(self) -> bool:
        # URLs and injected ports are for pyserial / the factory to judge
        return self._factory is not None or is_url(self.port_name) or os.path.exists(self.port_name)

    @property
    def connected(self) -> bool:
        return self._port is not None

    def _open_port(self, baud: int) -> Any:
        if self._factory is not None:
            return self._factory(self.port_name, baudrate=baud, timeout=min(0.05, self.read_timeout))
        return serial.serial_for_url(self.port_name, baudrate=baud, timeout=min(0.05, self.read_timeout), write_timeout=1.0)

    def _connect(self) -> None:
        self._port = self._open_port(self.baud)
        self._buf.clear()
        self._chunks.clear()
        self._skipping = False
        self._fresh = True
        self._handshaking = True
        try:
            self._handshake()
        finally:
            self._handshaking = False
        now = time.monotonic()
        self._last_rx = now
        self._last_restart = now
        self._in_stall = False

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (SerialException, OSError):
                pass

    # ----------------------------------------------------------- streaming
    def read(self, timeout: float | None = None) -> Reading | None:
        """The next scan, or None when none arrived within ``timeout``
        seconds (``read_timeout`` by default). Never raises for link trouble
        once opened: it resyncs, counts stalls and reconnects."""
        if self._pending:
            return self._pending.popleft()
        if not self._opened_once:
            raise SensorError(self.port_name, "read() before open()")
        deadline = time.monotonic() + (self.read_timeout if timeout is None else timeout)
        while True:
            if self._port is not None:
                reading = self._extract_guarded()
                if reading is not None:
                    return reading
            if self._pending:
                return self._pending.popleft()
            now = time.monotonic()
            if self._port is None:
                if self._closed:
                    return None
                if now >= self._next_attempt:
                    self._try_reconnect()
                    if self._pending:
                        return self._pending.popleft()
                    continue
                wait = min(self._next_attempt, deadline) - now
                if wait > 0:
                    time.sleep(wait)
                if time.monotonic() >= deadline:
                    return None
                continue
            if now >= deadline:
                self._check_stall(now)
                return None
            if not self._receive(deadline - now):
                if self._port is None:
                    # Just dropped: hand back before reconnecting, so the caller
                    # can act (the live session syncs its recording) first.
                    return self._pending.popleft() if self._pending else None
                self._check_stall(time.monotonic())

    def __iter__(self) -> Iterator[Scan]:
        """Scans until :meth:`close` (timeouts are waited through)."""
        while not self._closed:
            reading = self.read()
            if reading is not None:
                yield reading.scan

    def _extract_guarded(self) -> Reading | None:
        reading = self._extract()
        if len(self._buf) > _MAX_BUFFER:
            self._skip(len(self._buf) - _MAX_BUFFER // 2)
        return reading

    def _receive(self, wait: float) -> bool:
        """Read what the port has (waiting up to ``wait``); False if nothing came."""
        port = self._port
        end = time.monotonic() + max(0.0, wait)
        try:
            while True:
                waiting = port.in_waiting
                data = port.read(waiting if waiting > 0 else 1)
                if data:
                    break
                if time.monotonic() >= end:
                    return False
        except (SerialException, OSError) as exc:
            self._drop(exc)
            return False
        now = time.monotonic()
        self._buf += data
        self._chunks.append((self._buf_base + len(self._buf), now))
        self.stats.bytes_received += len(data)
        self._last_rx = now
        self._in_stall = False
        return True

    def _check_stall(self, now: float) -> None:
        if self._port is None or self._handshaking:
            return
        silent = now - self._last_rx
        if silent >= self.stall_s and not self._in_stall:
            self._in_stall = True
            self.stats.stalls += 1
        if self._in_stall and silent >= self.restart_after_s and now - self._last_restart >= self.restart_after_s:
            self._last_restart = now
            self.stats.restarts += 1
            try:
                self._restart()
            except (SerialException, OSError) as exc:
                self._drop(exc)

    def _write(self, data: bytes) -> None:
        """Send bytes; a failure drops the link (the caller sees no exception
        while streaming; the handshake turns it into a SensorError)."""
        if self._port is None:
            raise SerialException("port is not open")
        self._port.write(data)
        flush = getattr(self._port, "flush", None)
        if flush is not None:
            flush()

    # ---------------------------------------------------------- reconnects
    def _drop(self, exc: BaseException) -> None:
        """The port failed: keep complete frames, close, schedule a reconnect."""
        self.info["last_disconnect"] = f"{type(exc).__name__}: {exc}"
        while True:
            reading = self._extract()
            if reading is None:
                break
            self._pending.append(reading)
        self.stats.bytes_lost_on_disconnect += len(self._buf)
        self._consume_raw(len(self._buf))
        self._skipping = False
        self._close_port()
        self.stats.disconnects += 1
        self._backoff = _BACKOFF_START_S
        self._next_attempt = time.monotonic() + self._backoff
        self._dropped_at = time.monotonic()
        self._tell(f"{self.port_name}: disconnected ({type(exc).__name__}: {exc}); reconnecting")

    def _tell(self, text: str) -> None:
        if self.on_link is not None:
            try:
                self.on_link(text)
            except Exception:  # noqa: BLE001 - a message must not stop the link
                pass

    def _try_reconnect(self) -> None:
        if self._path_exists():
            try:
                self._connect()
            except (SerialException, OSError, SensorError):
                self._close_port()
            else:
                self.stats.reconnects += 1
                self.clock.reset()
                self._backoff = _BACKOFF_START_S
                gone = "" if self._dropped_at is None else f" after {time.monotonic() - self._dropped_at:.1f} s"
                self._tell(f"{self.port_name}: reconnected{gone}")
                return
        self._backoff = min(self.reconnect_max_s, self._backoff * 2.0)
        self._next_attempt = time.monotonic() + self._backoff

    # ------------------------------------------------------------- buffers
    def _arrival(self, end: int) -> float:
        """Monotonic time at which the byte before buffer index ``end`` arrived."""
        target = self._buf_base + end
        for chunk_end, t in self._chunks:
            if chunk_end >= target:
                return t
        return self._chunks[-1][1] if self._chunks else time.monotonic()

    def _consume_raw(self, n: int) -> None:
        if n <= 0:
            return
        del self._buf[:n]
        self._buf_base += n
        while self._chunks and self._chunks[0][0] <= self._buf_base:
            self._chunks.popleft()

    def _skip(self, n: int) -> None:
        """Discard ``n`` bytes that are not part of a good frame. Bytes before
        the first good frame after (re)opening the port or changing its baud
        rate are left over from before, not link faults: not counted."""
        if n <= 0:
            return
        if not self._fresh:
            self.stats.bytes_skipped += n
            self._skipping = True
        self._consume_raw(n)

    def _consume(self, n: int) -> None:
        """Take a good frame of ``n`` bytes off the buffer (ends a resync)."""
        if self._skipping:
            self.stats.resyncs += 1
            self._skipping = False
        self._fresh = False
        self._consume_raw(n)

    def _bad_frame(self, checksum: bool) -> None:
        self.stats.telegrams_bad += 1
        if checksum:
            self.stats.checksum_errors += 1

    # --------------------------------------------------------------- scans
    def _host_wall(self, mono: float) -> float:
        return self._wall0 + (mono - self._mono0)

    def _reading(
        self,
        ranges,
        angle_min: float,
        angle_increment: float,
        max_range: float,
        received: float,
        sensor_raw_s: float | None = None,
    ) -> Reading:
        """Build the :class:`Reading` of one decoded scan received at monotonic ``received``."""
        host = self._host_wall(received)
        sensor_time = offset = None
        if sensor_raw_s is not None:
            sensor_time, offset = self.clock.update(sensor_raw_s, host)
            self.stats.clock_offset_s = offset
        stamp = sensor_time + offset if self.stamps == "sensor" and sensor_time is not None else host
        # Scans must come in time order (CARMEN, SLAM); a corrected stamp can
        # land a hair before the previous one right after the offset drops.
        # Whole microseconds: what a CARMEN recording holds, so replaying it
        # feeds SLAM the very same stamps (its motion prior uses them).
        stamp = round(max(stamp, self._last_stamp + 1e-6), 6)
        self._last_stamp = stamp
        if self.max_range_override is not None:
            max_range = float(self.max_range_override)
        scan = Scan.from_ranges(
            stamp,
            ranges,
            angle_min,
            angle_increment,
            max_range,
            self.min_range,
            sensor_offset=self.sensor_offset,
            index=self._sequence,
            sensor_stamp=sensor_time,
        )
        reading = Reading(scan, host, received, sensor_time, offset, self._sequence)
        self._sequence += 1
        self.stats.telegrams_ok += 1
        return reading

    # ------------------------------------------------------------- helpers
    def _wait_for(self, predicate: Callable[[], Any], timeout: float) -> Any:
        """Handshake helper: read and parse until ``predicate()`` is truthy or
        ``timeout`` passes (scans decoded meanwhile are kept for :meth:`read`)."""
        end = time.monotonic() + timeout
        while True:
            while True:
                before = len(self._buf)
                reading = self._extract()
                if reading is not None:
                    self._pending.append(reading)
                result = predicate()
                if result:
                    return result
                if reading is None and len(self._buf) == before:
                    break  # nothing more to parse: read
            left = end - time.monotonic()
            if left <= 0 or self._port is None:
                return None
            port = self._port
            waiting = port.in_waiting
            data = port.read(waiting if waiting > 0 else 1)
            if data:
                self._buf += data
                self._chunks.append((self._buf_base + len(self._buf), time.monotonic()))
                self.stats.bytes_received += len(data)

