"""Serial laser drivers and their emulators: protocol codecs against published
vectors, then end to end through a real pseudo-terminal."""

from __future__ import annotations

import itertools
import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from objectmap.io.sensors import SensorError, make_driver, sick
from objectmap.io.sensors import hokuyo as scip
from objectmap.io.sensors.base import ClockOffset
from objectmap.io.sensors.emulate import (
    EmulatorError,
    FaultPlan,
    HokuyoEmulator,
    SickEmulator,
    load_scans,
)
from objectmap.types import Scan

DATA = Path(__file__).parent / "data"
N = 30


@pytest.fixture(scope="module")
def scans() -> list[Scan]:
    """The first scans of MIT CSAIL: 361 beams over 180°, ranges in cm, no-return at 81.91 m."""
    return load_scans(DATA / "mit-csail-head.clf.gz")[:N]


def read_all(driver, emulator, *, limit_s: float = 20.0, quiet_s: float = 0.6):
    """Read until the emulator has sent its whole log and the line has been quiet."""
    got = []
    t0 = time.monotonic()
    done_at = None
    while time.monotonic() - t0 < limit_s:
        if done_at is None and emulator.finished.is_set():
            done_at = time.monotonic()
        if done_at is not None and time.monotonic() - done_at > quiet_s:
            break
        r = driver.read(0.1)
        if r is not None:
            got.append(r)
    return got


def match_log(readings, log) -> list[int]:
    """Which log scan each reading is (by its ranges), checking the order."""
    index, out = 0, []
    for r in readings:
        while index < len(log) and not np.array_equal(r.scan.ranges[: log[index].num_beams][log[index].valid],
                                                       log[index].ranges[log[index].valid]):
            index += 1
        assert index < len(log), "a received scan matches no later log scan"
        out.append(index)
        index += 1
    return out


# ---------------------------------------------------------------- SICK codec
@pytest.mark.parametrize(
    "frame",
    [
        "02 00 01 00 10 34 12",  # reset (SICK telegram listing)
        "02 80 03 00 a0 00 10 16 0a",  # the sensor's reply to a baud-rate change
        "02 00 02 00 20 42 52 08",  # 9600 baud
        "02 00 02 00 20 41 51 08",  # 19200
        "02 00 02 00 20 40 50 08",  # 38400
        "02 00 02 00 20 48 58 08",  # 500000
        "02 00 02 00 20 24 34 08",  # continuous output
        "02 00 02 00 20 25 35 08",  # stop it
    ],
)
def test_sick_crc_matches_published_telegrams(frame):
    raw = bytes.fromhex(frame)
    assert sick.crc16(raw[:-2]) == raw[-2] | raw[-1] << 8
    status = raw[1] & 0x80
    t = sick.decode_telegram(raw, has_status=bool(status))
    again = sick.encode_telegram(t.command, t.data, address=t.address, status=t.status)
    assert again == raw


def test_sick_decode_rejects_a_bad_crc():
    raw = bytearray(sick.encode_telegram(0x20, b"\x24"))
    raw[-1] ^= 0x01
    with pytest.raises(sick.SickFrameError, match="CRC"):
        sick.decode_telegram(bytes(raw), has_status=False)


def test_sick_measured_values_round_trip_with_units_flags_and_partial_scans():
    rng = np.random.default_rng(1)
    codes = rng.integers(0, 8192, 361).astype(np.uint16)
    flags = rng.integers(0, 8, 361).astype(np.uint8)
    frame = sick.encode_measured_values(codes, 0.001, flags=flags, partial_index=2, partial=True, status=0x10)
    # header: STX, 0x80, LEN = 1 + 2 + 722 + 1 = 726 = 0x02D6, 0xB0; count word 361 | mm (bit 14) | partial
    assert frame[:5] == bytes.fromhex("02 80 d6 02 b0")
    word = frame[5] | frame[6] << 8
    assert word & 0x3FF == 361 and word >> 14 == sick.UNIT_MM and (word >> 11) & 3 == 2 and word & 0x2000
    t = sick.decode_telegram(frame, has_status=True)
    mv = sick.decode_measured_values(t.data, t.status)
    assert np.array_equal(mv.codes, codes) and np.array_equal(mv.flags, flags)
    assert (mv.unit_m, mv.partial_index, mv.partial, mv.status) == (0.001, 2, True, 0x10)


def test_sick_published_header_is_361_values_in_cm():
    # "02 80 D6 02 B0 69 01": the start of a 0.5° scan as other drivers quote it
    mv_word = 0x69 | 0x01 << 8
    assert mv_word & 0x3FF == 361 and mv_word >> 14 == sick.UNIT_CM


def test_sick_codes_and_ranges_keep_invalid_and_no_return_beams():
    r = np.array([0.0, 1.23, 81.91, np.nan, 85.0, 0.5])
    valid = np.array([False, True, False, False, True, True])
    no_return = np.array([False, False, True, False, False, False])
    codes = sick.ranges_to_codes(r, valid, no_return, 0.01)
    assert codes.tolist() == [0, 123, 8191, 0, 8182, 50]  # 85 m is beyond the code space: kept below the errors
    ranges, max_range = sick.codes_to_ranges(sick.MeasuredValues(codes, np.zeros(6, np.uint8), 0.01))
    assert max_range == pytest.approx(81.83)
    scan = Scan.from_ranges(0.0, ranges, -math.pi / 2, math.pi / 360, max_range, 0.05)
    assert scan.valid.tolist() == [False, True, False, False, True, True]
    assert scan.no_return.tolist() == [False, False, True, False, False, False]


def test_sick_variants_give_the_carmen_geometry():
    a0, inc = sick.variant_geometry(361)
    assert a0 == pytest.approx(-math.pi / 2) and inc == pytest.approx(math.radians(0.5))
    a0, inc = sick.variant_geometry(401)
    assert a0 == pytest.approx(math.radians(-50)) and inc == pytest.approx(math.radians(0.25))
    with pytest.raises(sick.SickFrameError, match="variant"):
        sick.variant_geometry(360)


# -------------------------------------------------------------- SCIP codec
def test_scip_checksums_match_the_specification():
    assert scip.with_sum(b"00") == b"00P\n" and scip.with_sum(b"99") == b"99b\n"
    # the URG-04LX PP reply as the SCIP 2.0 specification prints it
    for line in ("DMIN:20;4", "DMAX:5600;_", "ARES:1024;\\", "AMIN:44;7", "AMAX:725;o", "AFRT:384;6", "SCAN:600;e"):
        text, _, s = line.rpartition(";")
        assert chr(scip.checksum(text.encode())) == s


def test_scip_encodings_match_the_specification():
    assert scip.encode(1234, 2) == b"CB" and scip.decode(b"CB") == 1234
    assert scip.encode(5432, 3) == b"1Dh" and scip.decode(b"1Dh") == 5432
    assert scip.encode(16_000_000, 4) == b"m2@0" and scip.decode(b"m2@0") == 16_000_000
    rng = np.random.default_rng(2)
    for chars in (2, 3, 4):
        v = rng.integers(0, 1 << (6 * chars), 500)
        assert np.array_equal(scip.decode_array(scip.encode_array(v, chars), chars), v)
    with pytest.raises(scip.ScipError):
        scip.encode(4096, 2)
    with pytest.raises(scip.ScipError):
        scip.decode_array(b"12345", 3)


def test_scip_scan_reply_round_trip_in_64_character_blocks():
    values = np.arange(100, 100 + 682)
    msg = scip.encode_scan(b"MD0044072501000", 123456, values, 3)
    lines = msg.split(b"\n")
    assert lines[0] == b"MD0044072501000" and lines[1] == b"99b"
    assert all(len(x) == 65 for x in lines[3:-4])  # full blocks: 64 characters and a sum
    reply = scip.parse_reply(msg)
    assert reply.ok and reply.status == b"99"
    assert scip.decode(reply.lines[0]) == 123456
    assert np.array_equal(scip.decode_array(b"".join(reply.lines[1:]), 3), values)
    broken = bytearray(msg)
    broken[len(lines[0]) + 1 + 4 + 6 + 10] ^= 0x01  # one value character of the first block
    assert not scip.parse_reply(bytes(broken)).ok


def test_scip_parameters_from_a_pp_reply():
    msg = scip.encode_info(b"PP", [("MODL", "URG-04LX"), ("DMIN", "20"), ("DMAX", "5600"), ("ARES", "1024"),
                                   ("AMIN", "44"), ("AMAX", "725"), ("AFRT", "384"), ("SCAN", "600")])
    assert b"DMIN:20;4\n" in msg and b"AFRT:384;6\n" in msg
    p = scip.ScipParameters.from_info(scip.parse_info(scip.parse_reply(msg)))
    assert (p.dmin_mm, p.dmax_mm, p.ares, p.amin, p.amax, p.afrt) == (20, 5600, 1024, 44, 725, 384)
    assert p.step_angle(384) == 0.0 and p.step_angle(640) == pytest.approx(math.pi / 2)
    r, max_range = scip.values_to_ranges(np.array([5, 20, 1234, 5600, 6000]), p)
    assert r.tolist() == [0.0, 0.02, 1.234, 5.6, 5.6] and max_range == 5.6


# -------------------------------------------------------------------- clock
def test_clock_offset_is_the_least_delayed_sample_across_wraps():
    wrap = 2**24 / 1000.0
    rng = np.random.default_rng(3)
    clock = ClockOffset(wrap)
    true_offset = 1.7e9
    sensor = np.arange(0.0, 40.0, 0.025) + wrap - 20.0  # wraps halfway
    delays = 0.002 + rng.exponential(0.004, len(sensor))
    for t, delay in zip(sensor, delays):
        unwrapped, est = clock.update(t % wrap, true_offset + t + delay)
    assert unwrapped == pytest.approx(sensor[-1])  # continuous across the wrap
    assert 0.002 <= est - true_offset < 0.0025  # the least-delayed telegrams


def test_clock_offset_follows_drift_and_restarts_on_a_sensor_reset():
    clock = ClockOffset(None, max_drift=1e-4)
    for t in np.arange(0.0, 100.0, 0.1):  # sensor runs 50 ppm slow: host - sensor grows
        _, est = clock.update(t, 10.0 + 1.00005 * t)
    assert est == pytest.approx(10.0 + 0.00005 * 99.9, abs=1e-4)
    clock.update(3.0, 500.0)  # the sensor's clock jumped back: a reset
    assert clock.resets == 1 and clock.offset == pytest.approx(497.0)


# ------------------------------------------------------- scripted streams
class ScriptedPort:
    """A serial port for the driver's ``serial_factory``: each write is
    answered by ``reply(request)``; ``stream`` bytes follow the start request."""

    def __init__(self, reply, stream: bytes, start: bytes) -> None:
        self.reply, self.stream, self.start = reply, stream, start
        self.rx = bytearray()
        self.baudrate = 9600

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def read(self, n: int) -> bytes:
        if not self.rx:
            time.sleep(0.005)
        data = bytes(self.rx[:n])
        del self.rx[:n]
        return data

    def write(self, data: bytes) -> int:
        self.rx += self.reply(data)
        if data.startswith(self.start):
            self.rx += self.stream
        return len(data)

    def flush(self) -> None:
        pass

    def reset_input_buffer(self) -> None:
        self.rx.clear()

    def close(self) -> None:
        pass


def drain(driver, n_expected: int) -> list:
    got = []
    end = time.monotonic() + 5.0
    while len(got) < n_expected and time.monotonic() < end:
        r = driver.read(0.05)
        if r is not None:
            got.append(r)
    assert driver.read(0.05) is None
    return got


def test_sick_accounting_is_exact_on_a_known_stream(scans):
    frames = [sick.encode_measured_values(sick.ranges_to_codes(s.ranges, s.valid, s.no_return, 0.01), 0.01)
              for s in scans[:4]]
    corrupted = bytearray(frames[1])
    corrupted[-2] ^= 0x5A
    dropped = frames[2][:100] + frames[2][101:]
    garbage = bytes([0x02, 0x80, 0x10, 0x00, 0x42, 0x99, 0x02, 0x02, 0x17, 0x02])  # false starts included
    stream = garbage + frames[0] + bytes(corrupted) + frames[3] + dropped + frames[0] + frames[3]

    def reply(request: bytes) -> bytes:
        return bytes([sick.ACK]) + sick.encode_telegram(0xA0, b"\x00", address=0x80, status=0x10)

    start = sick.encode_telegram(sick.CMD_MODE, bytes([sick.MODE_CONTINUOUS]))
    driver = sick.SickLMS("scripted", 38400, serial_factory=lambda *a, **k: ScriptedPort(reply, stream, start))
    driver.open()
    got = drain(driver, 4)
    s = driver.stats
    assert len(got) == s.telegrams_ok == 4
    assert s.telegrams_bad == s.checksum_errors == 2
    assert s.bytes_skipped == len(garbage) + len(corrupted) + len(dropped)
    assert s.resyncs == 3  # garbage, the corrupted telegram, the truncated one: each ended at a good telegram
    assert [np.array_equal(r.scan.ranges[:361][x.valid], x.ranges[x.valid]) for r, x in
            zip(got, [scans[0], scans[3], scans[0], scans[3]], strict=True)] == [True] * 4


def test_hokuyo_drops_a_scan_whose_characters_are_out_of_code(scans):
    params = scip.ScipParameters("URG", 20, 81000, 720, 0, 360, 180, 600)
    values = [scip.ranges_to_values(s.ranges, s.valid, s.no_return, params) for s in scans[:2]]
    echo = b"MD0000036001000"
    good = [scip.encode_scan(echo, 1000 + 25 * i, v, 3) for i, v in enumerate(values)]
    # a 0x7f in the first block, its sum fixed so only the decoder can tell
    lines = good[0].split(b"\n")
    block = bytearray(lines[3][:-1])
    block[5] = 0x7F
    lines[3] = bytes(block) + bytes([scip.checksum(block)])
    bad = b"\n".join(lines)
    stream = good[0] + bad + good[1]

    def reply(request: bytes) -> bytes:
        command = request.strip()
        if command == b"PP":
            return scip.encode_info(b"PP", params.fields())
        if command in (b"VV", b"II"):
            return scip.encode_info(command, [("MODL", "URG")])
        return scip.encode_reply(command, b"00")

    driver = make_driver("hokuyo", "scripted", serial_factory=lambda *a, **k: ScriptedPort(reply, stream, echo))
    driver.open()
    got = drain(driver, 2)
    assert len(got) == 2 and driver.stats.telegrams_bad == 1
    assert [r.sensor_time for r in got] == [1.0, 1.025]


# ------------------------------------------------------------ end to end
@pytest.mark.parametrize("emulator_cls, sensor", [(SickEmulator, "sick"), (HokuyoEmulator, "hokuyo")])
def test_every_scan_arrives_through_the_pty(scans, emulator_cls, sensor):
    with emulator_cls(scans, speed=0) as emu:
        driver = make_driver(sensor, emu.path, min_range=0.05).open()
        try:
            got = read_all(driver, emu)
        finally:
            driver.close()
    assert len(got) == emu.counts.scans_sent == N
    for r, s in zip(got, scans):
        assert np.array_equal(r.scan.angles, s.angles)
        assert np.array_equal(r.scan.valid, s.valid) and np.array_equal(r.scan.no_return, s.no_return)
        assert np.array_equal(r.scan.ranges[s.valid], s.ranges[s.valid])  # cm in the log: exact in cm and mm
    stamps = [r.scan.stamp for r in got]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert driver.stats.telegrams_ok == N and driver.stats.telegrams_bad == 0 and driver.stats.resyncs == 0
    if sensor == "hokuyo":
        sensor_times = [r.scan.sensor_stamp for r in got]
        assert all(b >= a for a, b in itertools.pairwise(sensor_times))
        assert got[-1].clock_offset == pytest.approx(got[-1].host_time - got[-1].sensor_time, abs=0.5)
    else:
        assert got[0].scan.sensor_stamp is None  # the LMS2xx has no clock in its telegrams


def test_hokuyo_scans_can_carry_sensor_time_plus_the_offset(scans):
    with HokuyoEmulator(scans[:8], hz=40, clock_start_ms=(1 << 24) - 100) as emu:  # the clock wraps at once
        driver = make_driver("hokuyo", emu.path, stamps="sensor").open()
        try:
            got = read_all(driver, emu)
        finally:
            driver.close()
    assert len(got) == 8
    for r in got:
        assert r.scan.sensor_stamp == r.sensor_time and r.scan.stamp == pytest.approx(r.sensor_time + r.clock_offset, abs=2e-6)
        assert -1e-6 <= r.host_time - r.scan.stamp < 0.5  # stamps are whole microseconds
    times = [r.sensor_time for r in got]
    assert all(0.015 < b - a < 0.035 for a, b in itertools.pairwise(times))  # 40 Hz, across the wrap


@pytest.mark.parametrize("emulator_cls, sensor", [(SickEmulator, "sick"), (HokuyoEmulator, "hokuyo")])
def test_injected_faults_are_counted_and_no_good_scan_is_lost(scans, emulator_cls, sensor):
    faults = FaultPlan(garbage=0.3, corrupt=0.15, drop=0.15, stalls=((12, 0.6),), seed=11)
    with emulator_cls(scans, speed=0, faults=faults) as emu:
        driver = make_driver(sensor, emu.path, min_range=0.05, stall_s=0.3).open()
        try:
            got = read_all(driver, emu)
        finally:
            driver.close()
    c, s = emu.counts, driver.stats
    assert c.scans_sent == N and c.garbage_bursts and c.corrupted and c.dropped and c.stalls == 1
    assert s.telegrams_ok == len(got) == c.scans_clean
    assert s.telegrams_bad == c.corrupted + c.dropped
    if sensor == "sick":
        assert s.checksum_errors == c.corrupted + c.dropped  # a dropped byte shifts the CRC window
    assert s.bytes_skipped >= c.garbage_bytes and s.resyncs >= 1
    assert s.stalls >= 1
    matched = match_log(got, scans)
    assert len(set(matched)) == c.scans_clean  # each good scan once, in order


@pytest.mark.parametrize("emulator_cls, sensor", [(SickEmulator, "sick"), (HokuyoEmulator, "hokuyo")])
def test_the_driver_reconnects_when_the_port_vanishes_and_returns(tmp_path, scans, emulator_cls, sensor,
                                                                  slow_open_flush):
    link = tmp_path / "laser"
    faults = FaultPlan(reopens=((10, 0.4),))
    with emulator_cls(scans, speed=0, faults=faults, link=link) as emu:
        first_device = emu.device
        driver = make_driver(sensor, str(link), min_range=0.05, reconnect_max_s=0.2).open()
        try:
            got = read_all(driver, emu, quiet_s=1.0)
        finally:
            driver.close()
    assert emu.counts.reopens == 1 and first_device
    assert driver.stats.disconnects == 1 and driver.stats.reconnects == 1
    assert len(got) == emu.counts.scans_sent == N
    assert match_log(got, scans) == list(range(N))


def test_sick_negotiates_the_baud_rate(scans, slow_open_flush):
    # power-up state: 9600 and quiet; the driver asks for 38400
    with SickEmulator(scans, speed=0) as emu:
        driver = make_driver("sick", emu.path, 38400).open()
        try:
            first = driver.read(2.0)
        finally:
            driver.close()
        assert driver.info["found_at_baud"] == 9600 and emu.baud == 38400
        assert emu.counts.wrong_baud_bytes > 0  # the probe at 38400 went unheard
        assert first is not None
    # a sensor left streaming at 19200 by an earlier session: what it sends
    # while the driver probes other rates is noise, then every scan arrives
    with SickEmulator(scans[:20], hz=10, baud=19200, streaming=True) as emu:
        driver = make_driver("sick", emu.path, 38400).open()
        try:
            got = read_all(driver, emu)
        finally:
            driver.close()
    assert driver.info["found_at_baud"] == 19200 and emu.baud == 38400
    assert emu.counts.garbled_scans > 0 and driver.stats.telegrams_bad == 0
    assert len(got) == emu.counts.scans_sent == 20 - emu.counts.garbled_scans


def test_hokuyo_clusters_report_the_nearest_value_at_the_cluster_centre(scans):
    with HokuyoEmulator(scans[:5], speed=0) as emu:
        driver = make_driver("hokuyo", emu.path, cluster=3, min_range=0.05).open()
        try:
            got = read_all(driver, emu)
        finally:
            driver.close()
    assert len(got) == 5
    s, r = scans[0], got[0].scan
    assert r.num_beams == 121  # 361 steps in clusters of 3
    assert r.angles[0] == pytest.approx(s.angles[1]) and r.angles[1] == pytest.approx(s.angles[4])
    # what the sensor does: the nearest non-error value of each cluster (no-return = DMAX is not an error)
    mm = np.where(s.valid, np.rint(s.ranges * 1000), np.where(s.no_return, 81000, np.inf))
    best = np.append(mm, [np.inf, np.inf]).reshape(-1, 3).min(axis=1)
    assert np.array_equal(np.rint(r.ranges * 1000), np.where(np.isfinite(best), best, 0))


def test_a_missing_port_names_the_path():
    with pytest.raises(SensorError, match=r"/dev/does-not-exist: no such device"):
        make_driver("sick", "/dev/does-not-exist").open()


def test_a_silent_port_says_what_was_expected():
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)
        with pytest.raises(SensorError, match=rf"{path}: no SCIP 2.0 reply to QT"):
            make_driver("hokuyo", path, command_timeout=0.2).open()
    finally:
        os.close(slave)
        os.close(master)


def test_fault_specifications_parse_or_say_what_is_wrong():
    plan = FaultPlan.parse("garbage=0.1, corrupt=0.05,drop=0.02,stall=2@100,stall=1@50,reopen=1.5@200,seed=7")
    assert (plan.garbage, plan.corrupt, plan.drop, plan.seed) == (0.1, 0.05, 0.02, 7)
    assert plan.stalls == ((50, 1.0), (100, 2.0)) and plan.reopens == ((200, 1.5),)
    for bad, words in [("garble=1", "unknown fault"), ("stall=2", "SECONDS@SCAN"), ("corrupt=2", "probability"),
                       ("drop", "name=value")]:
        with pytest.raises(EmulatorError, match=words):
            FaultPlan.parse(bad)


def test_emulators_refuse_what_they_cannot_be(tmp_path, scans):
    odd = [Scan.from_ranges(0.0, np.ones(100), -0.8, 0.016, 10.0)]
    with pytest.raises(EmulatorError, match="--sensor hokuyo"):
        SickEmulator(odd)
    with pytest.raises(EmulatorError, match="--link"):
        HokuyoEmulator(scans, faults=FaultPlan(reopens=((1, 1.0),)))
    (tmp_path / "file").write_text("precious")
    with pytest.raises(EmulatorError, match="not a symlink"):
        HokuyoEmulator(scans, link=tmp_path / "file")
    assert (tmp_path / "file").read_text() == "precious"
    emu = HokuyoEmulator(odd)  # any even geometry is a Hokuyo
    try:
        assert emu.params.ares == round(2 * math.pi / 0.016) and emu.geometry_error_deg < 0.5
    finally:
        emu.stop()


def test_threads_are_cleaned_up(scans):
    before = threading.active_count()
    with SickEmulator(scans[:3], speed=0) as emu:
        make_driver("sick", emu.path).open().close()
    assert threading.active_count() == before


def test_a_reopen_waits_until_the_host_has_read_everything_and_gives_up_only_without_progress(scans):
    emu = HokuyoEmulator(scans[:3], speed=0)  # not started: its drain test is driven by hand
    try:
        unread = iter([None, 800, 800, 400, 400, 0, 0])
        emu._host_unread = lambda: next(unread)
        emu._last_write = 100.0
        assert not emu._drained(100.0)  # the slave could not be asked: not drained
        assert not emu._drained(101.0)  # 800 unread
        assert not emu._drained(102.9)  # still 800, but 1.9 s without the host reading
        assert not emu._drained(104.0)  # it read some: the wait goes on
        assert not emu._drained(105.9)
        emu._last_write = 105.7  # the last bytes of the scan before the reopen
        assert not emu._drained(106.0)  # queue empty, but written 0.3 s ago: bytes may still be in flight
        assert emu._drained(106.3)  # empty 0.6 s after the last write
        emu._host_unread = lambda: 5
        assert not emu._drained(200.0) and not emu._drained(201.9) and emu._drained(202.1)  # no progress for 2 s
    finally:
        emu.stop()
