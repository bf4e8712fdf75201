"""A Hokuyo URG on the port: SCIP 2.0 commands and measurement replies."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from objectmap.io.sensors import hokuyo as scip
from objectmap.io.sensors.emulate.emulator import Emulator, _Frame
from objectmap.io.sensors.emulate.faults import EmulatorError
from objectmap.types import Scan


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
