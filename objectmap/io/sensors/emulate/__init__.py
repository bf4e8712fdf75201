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

import os
from collections.abc import Sequence

from objectmap.io.sensors.emulate.emulator import Emulator
from objectmap.io.sensors.emulate.faults import EmulatorCounts, EmulatorError, FaultPlan
from objectmap.io.sensors.emulate.hokuyo_scip import HokuyoEmulator
from objectmap.io.sensors.emulate.sick_lms import SickEmulator
from objectmap.types import Scan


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
