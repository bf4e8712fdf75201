"""The sensor clock against the host's: a running estimate of their offset, the sensor's wraps unwrapped."""

from __future__ import annotations


class ClockOffset:
    """Running estimate of ``host − sensor`` from pairs of clock readings.

    Each pair gives an upper bound of the true offset (transport delay is
    never negative), so the estimate is the running minimum. Two real clocks
    drift apart; ``max_drift`` (default 100 ppm, a generous crystal) lets the
    estimate rise by that much per second of sensor time, so a sensor clock
    that runs slow does not leave it stuck at an old minimum. A sensor clock
    that wraps (``wrap_s``, e.g. 2²⁴ ms) is unwrapped; a jump backwards of
    more than a second that is not a wrap is a sensor reset and restarts the
    estimate."""

    def __init__(self, wrap_s: float | None = None, *, max_drift: float = 1e-4) -> None:
        self.wrap_s = wrap_s
        self.max_drift = max_drift
        self.reset()

    def reset(self) -> None:
        self._last_raw: float | None = None
        self._epoch = 0.0  # whole wraps added so far
        self._last_sensor: float | None = None
        self.offset: float | None = None
        self.resets = 0

    def unwrap(self, raw: float) -> float:
        """The sensor time in seconds, continuous across wraps."""
        if self._last_raw is not None:
            back = self._last_raw - raw
            if self.wrap_s is not None and back > self.wrap_s / 2:
                self._epoch += self.wrap_s
            elif back > 1.0:  # not a wrap: the sensor restarted its clock
                self._epoch = 0.0
                self._last_sensor = None
                self.offset = None
                self.resets += 1
        self._last_raw = raw
        return raw + self._epoch

    def update(self, raw_sensor_s: float, host_s: float) -> tuple[float, float]:
        """Feed one pair; returns ``(unwrapped sensor time, offset estimate)``."""
        sensor = self.unwrap(raw_sensor_s)
        sample = host_s - sensor
        if self.offset is None or self._last_sensor is None:
            self.offset = sample
        else:
            allowed = self.offset + self.max_drift * max(0.0, sensor - self._last_sensor)
            self.offset = min(sample, allowed)
        self._last_sensor = sensor
        return sensor, self.offset
