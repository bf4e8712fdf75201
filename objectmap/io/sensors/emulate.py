"""Software lasers on a pseudo-terminal: a SICK LMS2xx and a Hokuyo (SCIP 2.0)
that replay a log through a real serial device path.

An emulator opens an ``os.openpty()`` pair and serves the slave side, so a
driver opens it exactly as it would open ``/dev/ttyUSB0``: the path is
:attr:`Emulator.device` (``/dev/pts/N``), or a stable symlink
(:attr:`Emulator.path`) when ``link`` is given. It answers the protocol's
requests (SICK: baud-rate changes, continuous mode on/off, variant;
Hokuyo: VV, PP, II, BM, QT, MD/MS, GD/GS, RS) and streams the log's scans
while streaming is on.

Timing. The log's own stamps set the schedule (or ``hz`` scans per second),
played ``speed`` × real time; ``speed=0`` sends as fast as the reader takes
them (a full pty buffer holds the next scan back, so nothing is lost). The
replay clock runs only while the sensor streams and the port is up, so a
driver that connects late, a stall or a reopen never costs scans: every scan
is sent exactly once (``loop`` starts the log again at its end). After the host
opens the port, scans wait until it has sent something (or for 1 s), because
pyserial flushes a port's input just after opening it.

A SICK emulator also emulates the baud rate: it powers up at 9600 (or
``baud``) and, while the host's port (the pty's termios, which the master
side can read) is set to another rate, it ignores what the host sends and
what it sends arrives as noise, as on a real line.

Faults (:class:`FaultPlan`, seeded) are injected into scan telegrams only and
counted in :attr:`Emulator.counts`: a burst of random *garbage* bytes before
a telegram; a *corrupted* checksum (SICK: the CRC; Hokuyo: one data line's
sum); one *dropped* byte inside the values; a *stall* (silence for S seconds
before scan K, requests left unanswered until it ends); a *reopen* (before
scan K the emulator waits until the host has read everything sent, removes
the link, closes the pty — the host sees the device vanish —, and after D
seconds opens a new pty and points the link at it; the sensor keeps its
state, as one behind an unplugged USB adapter does). Checksum and drop
faults are never put on the log's last scan, so every fault injected can be
seen by a reader (it needs the next bytes to judge a truncated telegram).
"""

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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Self

import numpy as np

from objectmap.errors import InputError
from objectmap.io.sensors import hokuyo as scip
from objectmap.io.sensors import sick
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


class EmulatorError(InputError):
    """A log an emulator cannot replay, or a fault specification it cannot parse."""


@dataclass(frozen=True)
class FaultPlan:
    """What to inject, and when. Probabilities are per scan telegram; a scan
    gets at most one of corrupt/drop, and garbage independently of them.
    ``stalls`` and ``reopens`` are ``(before scan index, seconds)`` pairs."""

    garbage: float = 0.0
    corrupt: float = 0.0
    drop: float = 0.0
    stalls: tuple[tuple[int, float], ...] = ()
    reopens: tuple[tuple[int, float], ...] = ()
    seed: int = 0
    garbage_max_bytes: int = 24

    def __post_init__(self) -> None:
        for name in ("garbage", "corrupt", "drop"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise EmulatorError(f"--faults {name}={p}: expected a probability in [0, 1]")
        if self.corrupt + self.drop > 1.0:
            raise EmulatorError("--faults: corrupt + drop must not exceed 1 (one of them per scan)")
        if self.garbage_max_bytes < 1:
            raise EmulatorError("--faults garbage_bytes: expected at least 1")

    @classmethod
    def parse(cls, text: str | None) -> FaultPlan:
        """``garbage=0.05,corrupt=0.02,drop=0.02,stall=2@100,reopen=1.5@200,seed=7``
        (``stall``/``reopen`` may repeat: ``stall=1@50,stall=2@90``)."""
        if not text:
            return cls()
        values: dict[str, Any] = {"stalls": [], "reopens": []}
        for item in text.split(","):
            item = item.strip()
            if not item:
                continue
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep:
                raise EmulatorError(f"--faults {item!r}: expected name=value (garbage, corrupt, drop, stall, reopen, seed)")
            try:
                if key in ("garbage", "corrupt", "drop"):
                    values[key] = float(value)
                elif key == "seed":
                    values["seed"] = int(value)
                elif key == "garbage_bytes":
                    values["garbage_max_bytes"] = int(value)
                elif key in ("stall", "reopen"):
                    seconds, at, index = value.partition("@")
                    if not at:
                        raise ValueError("no @")
                    pair = (int(index), float(seconds))
                    if pair[0] < 0 or pair[1] < 0:
                        raise ValueError("negative")
                    values["stalls" if key == "stall" else "reopens"].append(pair)
                else:
                    raise EmulatorError(
                        f"--faults {item!r}: unknown fault {key!r}; expected garbage, corrupt, drop, stall, reopen, seed"
                    )
            except ValueError:
                shape = "SECONDS@SCAN (e.g. 2@100)" if key in ("stall", "reopen") else "a number"
                raise EmulatorError(f"--faults {item!r}: expected {key}={shape}") from None
        values["stalls"] = tuple(sorted(values["stalls"]))
        values["reopens"] = tuple(sorted(values["reopens"]))
        return cls(**values)


@dataclass
class EmulatorCounts:
    """What was sent and injected (``scans_clean`` = sent without corrupt/drop)."""

    scans_sent: int = 0
    scans_clean: int = 0
    garbage_bursts: int = 0
    garbage_bytes: int = 0
    corrupted: int = 0
    dropped: int = 0
    stalls: int = 0
    reopens: int = 0
    requests: int = 0
    bad_requests: int = 0
    wrong_baud_bytes: int = 0  # host bytes ignored because the host's baud rate differed
    overflow_scans: int = 0  # real-rate scans not sent because the host was not reading
    garbled_scans: int = 0  # scans that went out as noise (host at another baud rate), not in scans_sent
    laps: int = 0
    bytes_sent: int = 0

    def to_dict(self) -> dict[str, int]:
        return asdict(self)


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


# ----------------------------------------------------------------------- SICK
class SickEmulator(Emulator):
    """A SICK LMS2xx: telegrams, CRC, baud changes, continuous mode, variant."""

    sensor = "SICK LMS2xx"

    def __init__(self, scans: Sequence[Scan], *, baud: int = 9600, streaming: bool = False, **kwargs) -> None:
        if baud not in sick.BAUD_CODES:
            raise EmulatorError(f"an LMS2xx runs at {sorted(sick.BAUD_CODES)} baud, not {baud}")
        self.baud = baud
        self._next_baud: int | None = None
        self._continuous = streaming
        super().__init__(scans, **kwargs)

    def _prepare(self) -> None:
        first = self.scans[0]
        n = first.num_beams
        inc = float(np.median(np.diff(first.angles))) if n > 1 else 0.0
        self._pad = 0
        if n in (180, 360) and abs(math.degrees(first.angles[0]) + 90) < 0.01 and abs(math.degrees(inc) - 180 / n) < 1e-3:
            self._pad = 1  # CARMEN drops the last beam of a 181/361-value scan; send it as "no measurement"
        count = n + self._pad
        if count not in sick.VARIANTS:
            raise EmulatorError(
                f"{self.source}: {n} beams is no LMS2xx variant (181/361 over 180°, 101/201/401 over 100°); "
                "replay it with --sensor hokuyo, which takes any geometry"
            )
        angle_min, increment = sick.variant_geometry(count)
        if abs(first.angles[0] - angle_min) > math.radians(0.05) or abs(inc - increment) > math.radians(0.01):
            raise EmulatorError(
                f"{self.source}: beams from {math.degrees(first.angles[0]):.2f}° every {math.degrees(inc):.3f}° "
                f"do not match an LMS2xx {sick.VARIANTS[count][0]}° scan (from {math.degrees(angle_min):.1f}°, "
                f"every {math.degrees(increment):.2f}°); replay it with --sensor hokuyo"
            )
        for i, s in enumerate(self.scans):
            if s.num_beams != n:
                raise EmulatorError(f"{self.source}: scan {i} has {s.num_beams} beams, the first has {n}; one sensor has one geometry")
        self.variant = sick.VARIANTS[count]
        self.unit_m = 0.01 if max(s.max_range for s in self.scans) > 8.183 else 0.001

    def describe(self) -> str:
        fov, res = self.variant
        unit = "cm" if self.unit_m == 0.01 else "mm"
        return f"{super().describe()}, {fov}° at {res / 100:g}°, {unit}, starting at {self.baud} baud"

    def _line_ok(self) -> bool:
        host = self._host_speed()
        return host is None or host == self.baud

    def _on_drained(self) -> None:
        if self._next_baud is not None:
            self.baud, self._next_baud = self._next_baud, None

    def _streaming(self) -> bool:
        return self._continuous and self._next_baud is None

    def _reply(self, command: int, data: bytes) -> None:
        self._send(bytes([sick.ACK]) + sick.encode_telegram(command, data, address=sick.SENSOR_ADDRESS, status=0x10))

    def _handle_input(self) -> None:
        buf = self._in
        while buf:
            if buf[0] != sick.STX:
                at = buf.find(b"\x02")
                del buf[: at if at > 0 else len(buf)]
                continue
            if len(buf) < 4:
                return
            length = buf[2] | buf[3] << 8
            if not 1 <= length <= 64:  # no host request is longer
                del buf[:1]
                continue
            total = length + 6
            if len(buf) < total:
                return
            frame = bytes(buf[:total])
            try:
                request = sick.decode_telegram(frame, has_status=False)
            except sick.SickFrameError:
                self.counts.bad_requests += 1
                self._send(bytes([sick.NAK]))
                del buf[:1]
                continue
            del buf[:total]
            self.counts.requests += 1
            self._answer(request)

    def _answer(self, request: sick.Telegram) -> None:
        command, data = request.command, request.data
        if command == sick.CMD_MODE and len(data) == 1:
            mode = data[0]
            if mode == sick.MODE_CONTINUOUS:
                self._continuous = True
                self._reply(sick.REPLY_MODE, b"\x00")
            elif mode == sick.MODE_ON_REQUEST:
                self._continuous = False
                self._reply(sick.REPLY_MODE, b"\x00")
            elif mode in sick.BAUD_OF_CODE:
                self._reply(sick.REPLY_MODE, b"\x00")
                self._next_baud = sick.BAUD_OF_CODE[mode]  # after the reply has gone out at the old rate
            else:
                self._reply(sick.REPLY_MODE, b"\x01")
        elif command == sick.CMD_VARIANT and len(data) == 4:
            fov, res = int.from_bytes(data[:2], "little"), int.from_bytes(data[2:], "little")
            accepted = (fov, res) == self.variant  # a replayed log cannot change its resolution
            self._reply(sick.REPLY_VARIANT, bytes([1 if accepted else 0]) + data)
        elif command == sick.CMD_REQUEST_VALUES:
            k = min(self._k, len(self.scans) - 1)
            self._send(bytes([sick.ACK]) + self._scan_frame(k).data)
        elif command == sick.CMD_RESET:
            self._continuous = False
            self._send(bytes([sick.ACK]))
            self._next_baud = 9600
        else:
            self._reply(sick.REPLY_NOT_ACKNOWLEDGED, b"")

    def _scan_frame(self, k: int) -> _Frame:
        s = self.scans[k]
        codes = sick.ranges_to_codes(s.ranges, s.valid, s.no_return, self.unit_m)
        if self._pad:
            codes = np.append(codes, np.uint16(0))
        data = sick.encode_measured_values(codes, self.unit_m)
        # values start after STX ADDR LEN LEN CMD WORD WORD; the status and CRC follow them
        return _Frame(data, (7, len(data) - 3), len(data) - 2)


# --------------------------------------------------------------------- Hokuyo
class HokuyoEmulator(Emulator):
    """A Hokuyo URG/UTM speaking SCIP 2.0, with the log's geometry as its PP."""

    sensor = "Hokuyo URG (SCIP 2.0)"

    def __init__(self, scans: Sequence[Scan], *, clock_start_ms: int = 0, **kwargs) -> None:
        self._clock_start_ms = int(clock_start_ms)
        self._laser = False
        self._md: dict | None = None
        super().__init__(scans, **kwargs)

    def _prepare(self) -> None:
        first = self.scans[0]
        n = first.num_beams
        if n < 2:
            raise EmulatorError(f"{self.source}: a scan needs at least 2 beams to have a geometry")
        inc = float((first.angles[-1] - first.angles[0]) / (n - 1))
        if not inc > 0:
            raise EmulatorError(f"{self.source}: beam angles must increase (counter-clockwise)")
        ares = round(2 * math.pi / inc)
        step = 2 * math.pi / ares
        offset = round(float(first.angles[0]) / step)  # first beam's step relative to the front
        afrt = max(0, -offset)
        amin = afrt + offset
        amax = amin + n - 1
        if amax >= ares + afrt:
            raise EmulatorError(f"{self.source}: {n} beams every {math.degrees(inc):.3f}° exceed one revolution")
        emulated = (amin + np.arange(n) - afrt) * step
        self.geometry_error_deg = float(np.degrees(np.max(np.abs(emulated - first.angles))))
        if self.geometry_error_deg > math.degrees(step) / 2:
            raise EmulatorError(
                f"{self.source}: beams every {math.degrees(inc):.4f}° cannot be put on whole steps of a sensor "
                f"(nearest: {ares} steps per turn, off by up to {self.geometry_error_deg:.3f}°)"
            )
        for i, s in enumerate(self.scans):
            if s.num_beams != n:
                raise EmulatorError(f"{self.source}: scan {i} has {s.num_beams} beams, the first has {n}; one sensor has one geometry")
        dmin = max(20, math.ceil(first.min_range * 1000))
        dmax = round(max(s.max_range for s in self.scans) * 1000)
        rate = len(self.scans) / max(self._offsets[-1], 1e-9) if len(self.scans) > 1 else 10.0
        self.params = scip.ScipParameters("objectmap-emulated-URG", dmin, dmax, ares, amin, amax, afrt, round(60 * float(rate)))
        self._values = [scip.ranges_to_values(s.ranges, s.valid, s.no_return, self.params) for s in self.scans]

    def describe(self) -> str:
        p = self.params
        return (f"{super().describe()}, steps {p.amin}…{p.amax} of {p.ares} (front {p.afrt}), "
                f"{p.dmin_mm}…{p.dmax_mm} mm")

    def sensor_ms(self) -> int:
        return (super().sensor_ms() + self._clock_start_ms) % scip.TIMESTAMP_WRAP_MS

    def _streaming(self) -> bool:
        return self._md is not None

    def _reply(self, echo: bytes, status: bytes, body: bytes = b"") -> None:
        self._send(scip.encode_reply(echo, status, body))

    def _handle_input(self) -> None:
        while True:
            cut = min((i for i in (self._in.find(b"\n"), self._in.find(b"\r")) if i >= 0), default=-1)
            if cut < 0:
                if len(self._in) > 256:
                    self._in.clear()
                return
            line = bytes(self._in[:cut])
            del self._in[: cut + 1]
            if line:
                self.counts.requests += 1
                self._answer(line)

    def _answer(self, line: bytes) -> None:
        code = line[:2]
        p = self.params
        if code == b"QT":
            self._md = None
            self._laser = False
            self._reply(line, b"00")
        elif code == b"BM":
            self._reply(line, b"02" if self._laser else b"00")
            self._laser = True
        elif code == b"RS":
            self._md = None
            self._laser = False
            self._reply(line, b"00")
        elif code == b"VV":
            self._send(scip.encode_info(line, [("VEND", "objectmap"), ("PROD", "emulated Hokuyo (SCIP 2.0)"),
                                               ("FIRM", "1.0"), ("PROT", "SCIP 2.0"), ("SERI", "EMU0001")]))
        elif code == b"PP":
            self._send(scip.encode_info(line, p.fields()))
        elif code == b"II":
            self._send(scip.encode_info(line, [("MODL", p.model), ("LASR", "ON" if self._laser else "OFF"),
                                               ("SCSP", str(p.scan_rpm)), ("MESM", "Measuring by Normal Mode"),
                                               ("SBPS", "USB only"), ("TIME", f"{self.sensor_ms():06X}"),
                                               ("STAT", "Stable 000 no error.")]))
        elif code in (b"MD", b"MS", b"GD", b"GS"):
            self._measure(line)
        elif line.startswith(b"SCIP2.0"):
            self._send(line + b"\n0\n\n")
        else:
            self.counts.bad_requests += 1
            self._reply(line, b"0E")

    def _parse_steps(self, line: bytes, digits: int) -> tuple[int, int, int, int, int] | bytes:
        body = line[2:].split(b";")[0]
        if len(body) != digits or not body.isdigit():
            return b"01" if not body[:4].isdigit() else b"02" if not body[4:8].isdigit() else b"03"
        p = self.params
        start, end, cluster = int(body[:4]), int(body[4:8]), max(1, int(body[8:10]))
        if end > p.amax or start < p.amin:
            return b"04"
        if end < start:
            return b"05"
        interval = int(body[10:11]) if digits == 13 else 0
        scans = int(body[11:13]) if digits == 13 else 1
        return start, end, cluster, interval, scans

    def _measure(self, line: bytes) -> None:
        multi = line[:1] == b"M"
        parsed = self._parse_steps(line, 13 if multi else 10)
        if isinstance(parsed, bytes):
            self.counts.bad_requests += 1
            self._reply(line, parsed)
            return
        start, end, cluster, interval, scans = parsed
        chars = 3 if line[1:2] == b"D" else 2
        if not multi:
            self._laser = True
            k = min(max(self._k - 1, 0), len(self.scans) - 1)
            values = self._cluster(self._values[k], start, end, cluster, chars)
            self._send(scip.encode_scan(line, self.sensor_ms(), values, chars, status=b"00"))
            return
        self._reply(line, b"00")
        self._laser = True
        self._md = {"echo": line[:13], "tail": line[15:], "start": start, "end": end, "cluster": cluster,
                    "interval": interval, "remaining": scans, "chars": chars, "skip": 0}

    def _cluster(self, values: np.ndarray, start: int, end: int, cluster: int, chars: int) -> np.ndarray:
        p = self.params
        v = values[start - p.amin : end - p.amin + 1]
        top = (1 << (6 * chars)) - 1
        v = np.minimum(v, top)
        if cluster > 1:
            pad = (-len(v)) % cluster
            groups = np.concatenate((v, np.zeros(pad, dtype=v.dtype))).reshape(-1, cluster)
            # The sensor reports the nearest valid value of a cluster; errors only if all are.
            masked = np.where(groups >= p.dmin_mm, groups, np.iinfo(np.int64).max)
            best = masked.min(axis=1)
            v = np.where(best == np.iinfo(np.int64).max, 0, best)
        return v

    def _scan_frame(self, k: int) -> _Frame | None:
        md = self._md
        if md["skip"] > 0:
            md["skip"] -= 1
            return None
        md["skip"] = md["interval"]
        remaining = md["remaining"]
        if remaining:
            remaining -= 1
            md["remaining"] = remaining
            if remaining == 0:
                self._md = None
                self._laser = False
        echo = md["echo"] + b"%02d" % remaining + md["tail"]
        values = self._cluster(self._values[k], md["start"], md["end"], md["cluster"], md["chars"])
        data = scip.encode_scan(echo, self.sensor_ms(), values, md["chars"])
        head = len(echo) + 1 + 4 + 6  # echo LF, "99b" LF, timestamp line
        # drop a value character (never a sum or LF) from the first data line
        first_line_end = data.index(b"\n", head)
        return _Frame(data, (head, first_line_end - 1), first_line_end - 1, bytes(range(0x30, 0x70)))


# ------------------------------------------------------------------- loading
def load_scans(path: str | os.PathLike, *, format: str | None = None, **options) -> list[Scan]:
    """Every scan of a log, in memory (an emulator replays from a list)."""
    from objectmap.io import open_log

    with open_log(path, format, **options) as reader:
        return list(reader)


def make_emulator(sensor: str, scans: Sequence[Scan], **kwargs) -> Emulator:
    """``sensor`` is ``"sick"`` or ``"hokuyo"``."""
    if sensor == "sick":
        return SickEmulator(scans, **kwargs)
    if sensor == "hokuyo":
        kwargs.pop("baud", None)
        kwargs.pop("streaming", None)
        return HokuyoEmulator(scans, **kwargs)
    raise EmulatorError(f"unknown sensor {sensor!r}; expected sick or hokuyo")
