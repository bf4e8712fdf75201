"""Serial laser rangefinders: drivers that stream :class:`~objectmap.types.Scan`
objects from a port, and emulators that serve a log on a pseudo-terminal.

* :mod:`~objectmap.io.sensors.base` — the driver interface, link statistics,
  :class:`SensorError`.
* :mod:`~objectmap.io.sensors.clock` — the clock-offset estimate.
* :mod:`~objectmap.io.sensors.sick` — SICK LMS2xx / PLS binary telegrams.
* :mod:`~objectmap.io.sensors.hokuyo` — Hokuyo URG / UTM, SCIP 2.0.
* :mod:`~objectmap.io.sensors.emulate` — software sensors on ``os.openpty``.

>>> from objectmap.io.sensors import make_driver
>>> with make_driver("sick", "/dev/ttyUSB0", 38400) as laser:   # doctest: +SKIP
...     for scan in laser: ...
"""

from __future__ import annotations

from objectmap.io.sensors.base import (
    Reading,
    SensorError,
    SensorStats,
    SerialDriver,
)
from objectmap.io.sensors.clock import ClockOffset

SENSORS = ("sick", "hokuyo")


def make_driver(sensor: str, port: str, baud: int | None = None, **options) -> SerialDriver:
    """A driver for ``sensor`` (``"sick"`` or ``"hokuyo"``) on ``port`` (not opened yet)."""
    if sensor == "sick":
        from objectmap.io.sensors.sick import SickLMS

        return SickLMS(port, baud, **options)
    if sensor == "hokuyo":
        from objectmap.io.sensors.hokuyo import HokuyoURG

        return HokuyoURG(port, baud, **options)
    raise SensorError(port, f"unknown sensor {sensor!r}; expected one of {', '.join(SENSORS)}")


__all__ = ["SENSORS", "ClockOffset", "Reading", "SensorError", "SensorStats", "SerialDriver", "make_driver"]
