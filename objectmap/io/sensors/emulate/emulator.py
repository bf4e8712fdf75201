"""The emulator on a pseudo-terminal: the port, the host it serves, the scan stream and the faults."""

from __future__ import annotations

import abc
import fcntl
import math
import os
import select
import struct
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import numpy as np

from objectmap.io.sensors.emulate.faults import EmulatorCounts, EmulatorError, FaultPlan
from objectmap.types import Scan

_CHUNK = 4096
_MAX_BACKLOG = 1 << 18  # bytes queued for a host that does not read; beyond it real-rate scans are lost
_REOPEN_DRAIN_S = 2.0  # longest a reopen waits for the host to read more of what was sent
# Closing the master hangs the slave up and drops what the host has not read,
# and bytes written to the master reach the slave's queue (where FIONREAD sees
# them) through a kernel work item: a queue seen empty counts as read only
# this long after the last write (a loaded machine delays that work).
_DRAIN_QUIET_S = 0.5
# pyserial flushes the input queue right after it opens a port, so a scan sent
# the moment a host appears may be thrown away by the host itself. The stream
# waits until the host has spoken (every driver's handshake does), or this long
# for a host that only listens.
_HOST_QUIET_S = 1.0

_SPEEDS = {getattr(termios, f"B{b}"): b for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000)
           if hasattr(termios, f"B{b}")}


@dataclass
class _Frame:
    """One scan telegram before faults: its bytes, where one may be dropped,
    and how to spoil its checksum."""

    data: bytes
    drop_span: tuple[int, int]
    checksum_at: int  # index of a checksum byte
    checksum_values: bytes = field(default=b"")  # allowed replacement bytes (Hokuyo: sum characters)


class Emulator(abc.ABC):
    """The pty, the replay clock, fault injection; protocols subclass it."""

    sensor: str = "laser"

    def __init__(
        self,
        scans: Sequence[Scan],
        *,
        speed: float = 1.0,
        hz: float | None = None,
        faults: FaultPlan | None = None,
        link: str | os.PathLike | None = None,
        loop: bool = False,
        source: str = "log",
    ) -> None:
        scans = list(scans)
        if not scans:
            raise EmulatorError(f"{source}: no scans to replay")
        if speed < 0 or not math.isfinite(speed):
            raise EmulatorError(f"speed must be ≥ 0 (0: as fast as possible), got {speed}")
        if hz is not None and not hz > 0:
            raise EmulatorError(f"hz must be > 0, got {hz}")
        self.source = source
        self.scans = scans
        self.speed = float(speed)
        self.hz = hz
        self.faults = faults or FaultPlan()
        if self.faults.reopens and link is None:
            raise EmulatorError("a reopen fault needs --link PATH: the pty's own path changes when it is recreated")
        self.link = None if link is None else Path(link)
        if self.link is not None and (self.link.exists() or self.link.is_symlink()) and not self.link.is_symlink():
            raise EmulatorError(f"--link {self.link}: exists and is not a symlink; refusing to replace it")
        self.loop = loop
        self.counts = EmulatorCounts()
        self.finished = threading.Event()
        stamps = np.array([s.stamp for s in scans])
        self._offsets = np.arange(len(scans)) / hz if hz else np.maximum.accumulate(stamps - stamps[0])
        self._rng = np.random.default_rng(self.faults.seed)
        self._stalls = dict(self.faults.stalls)
        self._reopens = dict(self.faults.reopens)
        self._k = 0
        self._replay = 0.0
        self._out = bytearray()
        self._in = bytearray()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._stall_until: float | None = None
        self._down_until: float | None = None
        self._draining_since: float | None = None  # a reopen's drain wait: since when the host last read
        self._drain_unread: int | None = None
        self._t0 = time.monotonic()
        self.error: BaseException | None = None
        self._master = -1
        self.connected = False
        self._connected_at = 0.0
        self._heard = False  # the host has sent something since it opened the port
        self._records: deque[tuple[int, dict[str, int]]] = deque()
        self._queued = self._written = 0
        self._last_write = 0.0
        self._prepare()
        self._open_pty()

    # ---------------------------------------------------------- protocol
    @abc.abstractmethod
    def _prepare(self) -> None:
        """Check the log's geometry is representable; precompute what is needed."""

    @abc.abstractmethod
    def _handle_input(self) -> None:
        """Parse ``self._in`` (the host's bytes) and answer through :meth:`_send`."""

    @abc.abstractmethod
    def _streaming(self) -> bool:
        """Whether scans are being sent now."""

    @abc.abstractmethod
    def _scan_frame(self, k: int) -> _Frame | None:
        """Scan ``k`` as sent now (None: skipped, e.g. by a Hokuyo scan interval)."""

    def _line_ok(self) -> bool:
        """False while host and sensor disagree on the line (SICK: baud rate)."""
        return True

    def _on_drained(self) -> None:
        """Called when everything queued has been written (SICK: a baud switch takes effect)."""

    def describe(self) -> str:
        return f"emulated {self.sensor} replaying {self.source} ({len(self.scans)} scans)"

    # --------------------------------------------------------------- pty
    @property
    def path(self) -> str:
        """What a driver should open: the link when there is one, else the device."""
        return str(self.link) if self.link is not None else self.device

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: the host's bytes reach us as sent
        self.device = os.ttyname(slave)
        # Not keeping the slave open lets the master see POLLHUP while no host
        # has the device open: the replay waits for a reader instead of
        # sending scans nobody receives.
        os.close(slave)
        os.set_blocking(master, False)
        self._master = master
        self._poll = select.poll()
        self._poll.register(master, select.POLLIN)
        self.connected = False
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
            os.symlink(self.device, tmp)
            os.replace(tmp, self.link)  # atomic: a reader sees the old link or the new one

    def _close_pty(self) -> None:
        if self.link is not None:
            # The link goes first, so nobody can open a /dev/pts/N that another
            # process may get next.
            try:
                if os.path.islink(self.link):
                    self.link.unlink()
            except FileNotFoundError:
                pass
        if self._master >= 0:
            try:
                os.close(self._master)
            except OSError:
                pass
        self._master = -1
        self.connected = False
        self._discard_output()

    def _host_speed(self) -> int | None:
        """The baud rate the host set on its end (the pty's termios)."""
        try:
            return _SPEEDS.get(termios.tcgetattr(self._master)[4])
        except (termios.error, OSError):
            return None

    def _host_unread(self) -> int | None:
        """Bytes sent that the host has not read yet (the slave's input
        queue); None when the slave cannot be asked (e.g. opened exclusively)."""
        try:
            fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return None
        try:
            raw = fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0")
        except OSError:
            return None
        finally:
            os.close(fd)
        return struct.unpack("i", raw)[0]

    # ---------------------------------------------------------- lifecycle
    def start(self) -> Self:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run_guarded, name=f"emulate-{self.sensor}", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._close_pty()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait_finished(self, timeout: float) -> bool:
        """True once every scan of the log was sent (not with ``loop``)."""
        return self.finished.wait(timeout)

    def sensor_ms(self) -> int:
        """The emulated sensor clock: milliseconds since the emulator started."""
        return int((time.monotonic() - self._t0) * 1000.0)

    def _send(self, data: bytes, record: dict[str, int] | None = None) -> None:
        """Queue bytes; ``record`` (count increments) is applied once the last
        of them has been written, so the counts say what the host was sent."""
        self._out += data
        self._queued += len(data)
        if record:
            self._records.append((self._queued, record))

    def _discard_output(self) -> None:
        """The host went away: what was queued is never sent (nor counted)."""
        self._out.clear()
        self._records.clear()
        self._queued = self._written

    def _wrote(self, n: int, garbled: bool = False) -> None:
        del self._out[:n]
        if n:
            self._last_write = time.monotonic()
        self._written += n
        self.counts.bytes_sent += n
        while self._records and self._records[0][0] <= self._written:
            record = self._records.popleft()[1]
            if garbled:  # arrived as noise at the wrong baud rate: not a scan the host was sent
                self.counts.garbled_scans += record.get("scans_sent", 0)
                continue
            for key, value in record.items():
                setattr(self.counts, key, getattr(self.counts, key) + value)

    # --------------------------------------------------------------- loop
    def _run_guarded(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # noqa: BLE001 - recorded for the owner; a thread cannot raise
            self.error = exc
            self.finished.set()

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if self._down_until is not None:
                if now < self._down_until:
                    time.sleep(min(0.02, self._down_until - now))
                    last = time.monotonic()
                    continue
                self._down_until = None
                self._open_pty()
            if self._stall_until is not None:
                if now < self._stall_until:
                    time.sleep(min(0.02, self._stall_until - now))
                    last = time.monotonic()
                    continue
                self._stall_until = None
            active = self._host_ready(now) and self._streaming() and self._k < len(self.scans)
            if active and self.speed > 0:
                self._replay += (now - last) * self.speed
            last = now
            if active:
                self._emit_due(now)
                if self._down_until is not None or self._stall_until is not None:
                    continue
            self._io(self._wait_time())

    def _host_ready(self, now: float) -> bool:
        """Whether what is sent now reaches the host (see _HOST_QUIET_S)."""
        return self.connected and (self._heard or now - self._connected_at >= _HOST_QUIET_S)

    def _wait_time(self) -> float:
        if not (self._host_ready(time.monotonic()) and self._streaming() and self._k < len(self.scans)):
            return 0.05
        if self._draining_since is not None:
            return 0.01  # a reopen waits for the host to read: look again soon, without spinning
        if self.speed == 0:
            return 0.0 if not self._out else 0.05
        due = (self._offsets[self._k] - self._replay) / self.speed
        return float(min(0.05, max(0.0, due)))

    def _emit_due(self, now: float) -> None:
        while self._k < len(self.scans) and self._streaming():
            if self.speed == 0:
                if self._out:
                    return
            elif self._replay < self._offsets[self._k]:
                return
            k = self._k
            if k in self._stalls:
                seconds = self._stalls.pop(k)
                self.counts.stalls += 1
                self._stall_until = now + seconds
                return
            if k in self._reopens:
                if not self._drained(now):
                    return
                seconds = self._reopens.pop(k)
                self.counts.reopens += 1
                self._close_pty()
                self._down_until = now + seconds
                return
            self._k += 1
            frame = self._scan_frame(k)
            if frame is not None:
                if self.speed > 0 and len(self._out) > _MAX_BACKLOG:
                    self.counts.overflow_scans += 1
                else:
                    self._send(*self._inject(frame, last=k == len(self.scans) - 1 and not self.loop))
            if self._k == len(self.scans):
                if self.loop:
                    self._k = 0
                    self._replay = 0.0
                    self.counts.laps += 1
                else:
                    self.finished.set()
            if self.speed == 0:
                return

    def _drained(self, now: float) -> bool:
        """Before a reopen: has the host read everything sent? Gives up only
        after ``_REOPEN_DRAIN_S`` in which the host read nothing."""
        unread = self._host_unread()
        if self._draining_since is None or unread != self._drain_unread:
            self._draining_since, self._drain_unread = now, unread  # the start, or the host read some
        quiet = now - self._last_write >= _DRAIN_QUIET_S
        if (not self._out and quiet and unread == 0) or now - self._draining_since > _REOPEN_DRAIN_S:
            self._draining_since = None
            return True
        return False

    def _inject(self, frame: _Frame, last: bool) -> tuple[bytes, dict[str, int]]:
        f = self.faults
        rng = self._rng
        record: dict[str, int] = {}
        data = bytearray(frame.data)
        spoiled = False
        u = rng.random()
        if not last and u < f.corrupt:
            at = frame.checksum_at
            if frame.checksum_values:
                choices = [c for c in frame.checksum_values if c != data[at]]
                data[at] = choices[int(rng.integers(len(choices)))]
            else:
                data[at] ^= int(rng.integers(1, 256))
            record["corrupted"] = 1
            spoiled = True
        elif not last and u < f.corrupt + f.drop:
            lo, hi = frame.drop_span
            del data[int(rng.integers(lo, hi))]
            record["dropped"] = 1
            spoiled = True
        out = bytes(data)
        if f.garbage and rng.random() < f.garbage:
            n = int(rng.integers(1, f.garbage_max_bytes + 1))
            out = rng.integers(0, 256, n, dtype=np.uint8).tobytes() + out
            record["garbage_bursts"] = 1
            record["garbage_bytes"] = n
        record["scans_sent"] = 1
        record["scans_clean"] = int(not spoiled)
        return out, record

    def _io(self, timeout: float) -> None:
        if self._master < 0:
            time.sleep(timeout)
            return
        self._poll.modify(self._master, select.POLLIN | (select.POLLOUT if self._out else 0))
        try:
            events = self._poll.poll(timeout * 1000.0)
        except OSError:
            return
        mask = events[0][1] if events else 0
        if mask & select.POLLHUP:
            if self.connected:
                self._discard_output()  # the host closed the port: this never reaches it
            self.connected = False
            time.sleep(0.02)  # POLLHUP stays set while nobody has the port open: do not spin
            return
        if not self.connected:
            self.connected, self._heard, self._connected_at = True, False, time.monotonic()
        if mask & select.POLLIN:
            try:
                data = os.read(self._master, _CHUNK)
            except OSError:
                data = b""
            if data:
                self._heard = True
                if self._line_ok():
                    self._in += data
                    self._handle_input()
                else:
                    self.counts.wrong_baud_bytes += len(data)
        if mask & select.POLLOUT and self._out:
            chunk = bytes(self._out[:_CHUNK])
            garbled = not self._line_ok()
            if garbled:
                chunk = self._rng.integers(0, 256, len(chunk), dtype=np.uint8).tobytes()
            try:
                n = os.write(self._master, chunk)
            except OSError:
                n = 0
            self._wrote(n, garbled)
            if not self._out:
                self._on_drained()
