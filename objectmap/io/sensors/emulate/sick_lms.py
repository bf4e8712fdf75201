"""A SICK LMS2xx on the port: telegrams, the mode and baud switches, measured-value replies."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from objectmap.io.sensors import sick
from objectmap.io.sensors.emulate.emulator import Emulator, _Frame
from objectmap.io.sensors.emulate.faults import EmulatorError
from objectmap.types import Scan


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
