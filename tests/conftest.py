"""Fixtures shared by the serial-link tests (test_sensors, test_live)."""

from __future__ import annotations

import sys
import time

import pytest


@pytest.fixture(params=[False, True], ids=["flush-fast", "flush-slow"])
def slow_open_flush(request, monkeypatch):
    """pyserial flushes a port's input right after opening it; on a loaded
    machine that can come long after the open. A scan the emulator sent in
    between was thrown away by the host (CI lost one this way)."""
    if request.param:
        import serial.serialposix

        flush = serial.serialposix.Serial._reset_input_buffer

        def late_flush(self):
            if sys._getframe(1).f_code.co_name == "open":  # not a driver's own flush after a baud change
                time.sleep(0.1)
            flush(self)

        monkeypatch.setattr(serial.serialposix.Serial, "_reset_input_buffer", late_flush)
    return request.param
