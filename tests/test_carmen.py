"""CARMEN reader and writer: real fixtures, synthetic corner cases, errors,
round trips and fuzzing (the parser may only ever raise its own errors)."""

from __future__ import annotations

import gzip
import io
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from objectmap.io import open_log
from objectmap.io.carmen import (
    DEFAULT_MAX_RANGE_M,
    ODOM_WAIT_S,
    CarmenFormatError,
    CarmenLineError,
    CarmenReader,
    CarmenWriter,
    guess_old_laser_geometry,
    interpolate_pose,
    write_carmen,
)
from objectmap.io.errors import FormatError, LineError
from objectmap.types import Pose, Scan

DATA = Path(__file__).parent / "data"
MIT = DATA / "mit-csail-head.clf.gz"
MIT_RELATIONS = DATA / "mit-csail-head.relations"
FR079 = DATA / "fr079-excerpt.clf"
INTEL = DATA / "intel-head.log"
OUR_ERRORS = (CarmenLineError, CarmenFormatError)
FUZZ = settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def write(tmp_path: Path, text: str, name: str = "log.clf") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def flaser(ranges, pose=(0.0, 0.0, 0.0), odom=None, stamp=1.0, name="FLASER") -> str:
    odom = pose if odom is None else odom
    nums = " ".join(f"{r:g}" for r in ranges)
    p = " ".join(f"{v:.6f}" for v in (*pose, *odom))
    return f"{name} {len(ranges)} {nums} {p} {stamp:.6f} host {stamp:.6f}"


def rawlaser(ranges, stamp, start=-1.0, res=0.5, max_range=20.0) -> str:
    nums = " ".join(f"{r:g}" for r in ranges)
    fov = res * (len(ranges) - 1)
    return f"RAWLASER1 0 {start} {fov} {res} {max_range} 0.01 0 {len(ranges)} {nums} 0 {stamp:.6f} h {stamp:.6f}"


def odom(x, y, theta, stamp) -> str:
    return f"ODOM {x} {y} {theta} 0 0 0 {stamp:.6f} h {stamp:.6f}"


# ------------------------------------------------------------------ fixtures
def test_mit_csail_head_gz():
    reader = CarmenReader(MIT)
    scans = list(reader)
    assert len(scans) == 300 and reader.skipped == 0 and reader.message_kind == "FLASER"
    assert [s.index for s in scans] == list(range(300))
    stamps = np.array([s.stamp for s in scans])
    assert np.all(np.diff(stamps) > 0)
    assert stamps[0] == pytest.approx(1134864629.895182, abs=1e-6)
    s = scans[0]
    assert s.num_beams == 361 and s.max_range == DEFAULT_MAX_RANGE_M and s.min_range == 0.05
    # 361 beams: CARMEN's SICK guess, -90° .. +90° in 0.5° steps.
    assert s.angles[0] == pytest.approx(-math.pi / 2) and s.angles[-1] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(np.diff(s.angles), math.radians(0.5))
    # 81.91 is "no echo": free space evidence, never an obstacle.
    all_r = np.concatenate([x.ranges for x in scans])
    all_nr = np.concatenate([x.no_return for x in scans])
    all_valid = np.concatenate([x.valid for x in scans])
    assert np.all(all_nr == (all_r >= 81.0)) and np.any(all_r == 81.91)
    assert not np.any(all_valid & all_nr) and np.all(all_valid == ((all_r > 0.05) & (all_r < 81.0)))
    # Raw log: the laser pose is the odometry, so the derived offset is zero.
    assert all(x.odometry == x.logged_pose for x in scans)
    assert all(x.sensor_offset == Pose() for x in scans)
    summary = reader.summary()
    assert summary.scans == 300 and summary.beams == {361} and summary.has_odometry
    assert summary.field_of_view_deg == pytest.approx(180.5)  # 361 beams, each 0.5° wide
    assert summary.messages == {"#": 3, "FLASER": 300}
    assert summary.duration_s == pytest.approx(63.8, abs=0.01)


def test_gzip_is_told_by_magic_bytes_not_suffix(tmp_path):
    plain_name = tmp_path / "no-suffix.clf"
    shutil.copy(MIT, plain_name)
    a = list(CarmenReader(MIT))
    b = list(CarmenReader(plain_name))
    assert len(a) == len(b) == 300
    np.testing.assert_array_equal(a[-1].ranges, b[-1].ranges)
    gz_but_plain = tmp_path / "plain.clf.gz"
    shutil.copy(FR079, gz_but_plain)
    assert len(list(CarmenReader(gz_but_plain))) == 7


def test_mit_relations_excerpt_matches_scans():
    stamps = np.array([s.stamp for s in CarmenReader(MIT)])
    rel = np.loadtxt(MIT_RELATIONS)
    assert rel.shape == (154, 8)
    for column in (0, 1):
        nearest = np.abs(stamps[None, :] - rel[:, column, None]).min(axis=1)
        assert nearest.max() < 1e-4


def test_fr079_param_offset_max_range_and_resolution():
    reader = CarmenReader(FR079)
    scans = list(reader)
    assert len(scans) == 7 and {s.num_beams for s in scans} == {360}
    s = scans[0]
    # PARAM laser_front_laser_resolution 0.5: -90° .. +89.5° (last beam dropped).
    assert s.angles[0] == pytest.approx(-math.pi / 2)
    assert s.angles[-1] == pytest.approx(math.radians(89.5))
    assert s.max_range == pytest.approx(80.99)  # PARAM robot_front_laser_max
    assert s.sensor_offset == Pose(-0.04, 0.0, 0.0)  # PARAM robot_frontlaser_offset
    assert s.odometry == Pose(-3.034287, 8.291214, -3.120965)
    assert s.logged_pose == Pose(-2.994295, 8.292039, -3.120965)
    for x in scans:  # the laser pose of the log is odometry ∘ offset
        np.testing.assert_allclose(x.sensor_odometry().as_array(), x.logged_pose.as_array(), atol=2e-5)
    r = np.concatenate([x.ranges for x in scans])
    nr = np.concatenate([x.no_return for x in scans])
    assert np.any(r == 81.91) and np.all(nr == (r >= 80.99 - 1e-3))
    assert s.stamp == pytest.approx(1211.520329)
    summary = reader.summary()
    assert summary.messages == {"#": 11, "PARAM": 187, "FLASER": 7, "ODOM": 15}
    assert summary.max_range_m == pytest.approx(80.99) and summary.field_of_view_deg == pytest.approx(180.0)


def test_fr079_offset_derived_without_params(tmp_path):
    lines = [ln for ln in FR079.read_text().splitlines() if not ln.startswith("PARAM")]
    scans = list(CarmenReader(write(tmp_path, "\n".join(lines) + "\n")))
    off = scans[0].sensor_offset
    assert (off.x, off.y, off.theta) == pytest.approx((-0.04, 0.0, 0.0), abs=2e-5)
    assert all(s.sensor_offset == off for s in scans)  # derived once, then held
    assert scans[0].max_range == DEFAULT_MAX_RANGE_M  # no PARAM: 81 m convention
    assert scans[0].angles[-1] == pytest.approx(math.radians(89.5))  # CARMEN guess for 360 beams


def test_derived_offset_too_long_is_refused(tmp_path):
    text = flaser([1.0, 2.0, 3.0], pose=(5.0, 0.0, 0.0), odom=(0.0, 0.0, 0.0)) + "\n"
    reader = CarmenReader(write(tmp_path, text))
    (scan,) = list(reader)
    assert scan.sensor_offset == Pose() and scan.logged_pose == Pose(5.0, 0.0, 0.0)
    assert reader.notes and "too far for a mounting offset" in reader.notes[0]


def test_intel_head():
    reader = CarmenReader(INTEL)
    scans = list(reader)
    assert len(scans) == 60 and reader.skipped == 0
    assert np.all(np.diff([s.stamp for s in scans]) > 0)
    s = scans[0]
    # 180 beams: 1° apart from -90°, the 181st (+90°) dropped, as CARMEN guesses.
    assert s.angles[0] == pytest.approx(-math.pi / 2) and s.angles[-1] == pytest.approx(math.radians(89.0))
    r = np.concatenate([x.ranges for x in scans])
    nr = np.concatenate([x.no_return for x in scans])
    assert np.any(r == 81.83) and np.all(nr == (r >= 81.0))
    # Corrected log: echo ODOMs stamped 0 are out of order and set aside.
    assert reader.odom_out_of_order > 0
    summary = reader.summary()
    assert summary.messages["NEFF"] == 59 and summary.messages["FLASER"] == 60
    assert summary.messages["ODOM (out of order, ignored)"] == reader.odom_out_of_order


def test_open_log_facade_reads_carmen():
    with open_log(FR079) as log:
        assert len(list(log)) == 7 and log.skipped == 0


def test_max_range_override_and_min_range(tmp_path):
    p = write(tmp_path, flaser([0.01, 5.0, 10.0, 81.91]) + "\n")
    (s,) = list(CarmenReader(p, max_range=8.0, min_range=0.02))
    assert s.max_range == 8.0 and s.min_range == 0.02
    assert s.valid.tolist() == [False, True, False, False]
    assert s.no_return.tolist() == [False, False, True, True]


def test_fov_param_in_degrees_or_radians(tmp_path):
    scan_line = flaser([1.0] * 101)
    for value, fov in (("100", math.radians(100)), ("3.14159", 3.14159)):
        text = f"PARAM laser_front_laser_fov {value} 0 h 0\n{scan_line}\n"
        (s,) = list(CarmenReader(write(tmp_path, text)))
        assert s.angles[0] == pytest.approx(-fov / 2) and s.angles[-1] == pytest.approx(fov / 2)


@pytest.mark.parametrize(
    ("n", "first_deg", "last_deg"),
    [
        (181, -90, 90), (180, -90, 89), (361, -90, 90), (360, -90, 89.5),
        (401, -50, 50), (400, -50, 49.75), (541, -90, 90),
    ],
)
def test_old_style_geometry(n, first_deg, last_deg):
    angle_min, inc = guess_old_laser_geometry(n)
    assert math.degrees(angle_min) == pytest.approx(first_deg)
    assert math.degrees(angle_min + inc * (n - 1)) == pytest.approx(last_deg)


# ------------------------------------------------------------------ new style
def test_robotlaser1(tmp_path):
    ranges = "1.0 2.0 30.0 0.01 nan"
    laser = "1.0877583 2.0479426 0.5"  # 0.1 m ahead of the robot, which faces 0.5 rad
    robot = "1.0 2.0 0.5"
    line = (
        f"ROBOTLASER1 0 -0.6 1.2 0.3 30.0 0.01 0 5 {ranges} 2 10 20 {laser} {robot} "
        "0.1 0.0 0.55 0.05 1000000 12.5 host 0.5"
    )
    (s,) = list(CarmenReader(write(tmp_path, line + "\n")))
    np.testing.assert_allclose(s.angles, [-0.6, -0.3, 0.0, 0.3, 0.6])
    assert s.max_range == 30.0 and s.stamp == 12.5
    assert s.valid.tolist() == [True, True, False, False, False]
    assert s.no_return.tolist() == [False, False, True, False, False]
    assert s.odometry == Pose(1.0, 2.0, 0.5) and s.logged_pose == Pose(1.0877583, 2.0479426, 0.5)
    # offset = odom⁻¹ ∘ laser, in the robot frame.
    assert (s.sensor_offset.x, s.sensor_offset.y, s.sensor_offset.theta) == pytest.approx((0.1, 0.0, 0.0), abs=1e-6)
    text = "PARAM robot_frontlaser_offset 0.2 0 h 0\nPARAM robot_frontlaser_side_offset -0.1 0 h 0\n" + line + "\n"
    (s,) = list(CarmenReader(write(tmp_path, text)))
    assert s.sensor_offset == Pose(0.2, -0.1, 0.0)


def test_raw_and_robot_laser_of_one_sweep_yield_once(tmp_path):
    robot = "ROBOTLASER1 0 -0.5 1.0 0.5 20 0.01 0 3 1 2 3 0 0 0 0 0 0 0 0 0 0 0 0 {t} h {t}"
    lines = []
    for t in (1.0, 2.0, 3.0):
        lines += [rawlaser([1, 2, 3], t, start=-0.5), robot.format(t=t)]
    reader = CarmenReader(write(tmp_path, "\n".join(lines) + "\n"))
    scans = list(reader)
    assert len(scans) == 3 and reader.message_kind == "ROBOTLASER1"
    assert all(s.odometry == Pose() for s in scans)


def test_rear_laser_chosen_by_laser_argument(tmp_path):
    text = flaser([1, 2, 3], stamp=1.0, name="RLASER") + "\n"
    p = write(tmp_path, text)
    with pytest.raises(CarmenFormatError, match=r"found RLASER x1 \(choose that laser with laser=\)"):
        list(CarmenReader(p))
    (s,) = list(CarmenReader(p, laser=2))
    assert s.num_beams == 3


# ------------------------------------------------------------------ ODOM interpolation
def test_odom_interpolated_onto_rawlaser(tmp_path):
    lines = [
        rawlaser([1, 2], 0.5),  # before any ODOM: gets the first one
        odom(0, 0, 0, 1.0),
        odom(1, 2, 3.0, 2.0),
        rawlaser([1, 2], 1.25),  # logged after its bracketing ODOM
        rawlaser([1, 2], 2.5),  # waits for the ODOM at 3.0 (look-ahead)
        odom(2, 2, -3.0, 3.0),  # θ crosses ±π: interpolate the short way
        rawlaser([1, 2], 3.0),  # exactly at an ODOM
        rawlaser([1, 2], 3.5),  # after the last ODOM: held
    ]
    scans = list(CarmenReader(write(tmp_path, "\n".join(lines) + "\n")))
    assert [s.stamp for s in scans] == [0.5, 1.25, 2.5, 3.0, 3.5]
    assert [s.index for s in scans] == [0, 1, 2, 3, 4]
    assert scans[0].odometry == Pose(0.0, 0.0, 0.0)
    o = scans[1].odometry
    assert (o.x, o.y, o.theta) == pytest.approx((0.25, 0.5, 0.75))
    o = scans[2].odometry
    short_arc = 3.0 + 0.5 * (2 * math.pi - 6.0)
    assert (o.x, o.y) == pytest.approx((1.5, 2.0))
    assert math.cos(o.theta - short_arc) == pytest.approx(1.0) and abs(o.theta) > 3.0
    assert scans[3].odometry == Pose(2.0, 2.0, -3.0) and scans[4].odometry == Pose(2.0, 2.0, -3.0)
    assert scans[0].logged_pose is None and scans[0].sensor_offset == Pose()


def test_rawlaser_without_any_odom_and_bounded_wait(tmp_path):
    p = write(tmp_path, "\n".join(rawlaser([1.0], t) for t in (1.0, 2.0)) + "\n")
    assert [s.odometry for s in CarmenReader(p)] == [None, None]
    # ODOM stops; scans do not wait for it longer than ODOM_WAIT_S.
    lines = [odom(0, 0, 0, 0.0), odom(1, 0, 0, 1.0)]
    lines += [rawlaser([1.0], 1.0 + 0.5 * k) for k in range(1, 12)]
    reader = CarmenReader(write(tmp_path, "\n".join(lines) + "\n"))
    it = iter(reader)
    first = next(it)
    assert first.stamp == 1.5 and first.odometry == Pose(1.0, 0.0, 0.0)
    assert ODOM_WAIT_S < 5.0
    assert len(list(it)) == 10


def test_interpolate_pose():
    p = interpolate_pose(0.0, Pose(0, 0, math.pi - 0.1), 2.0, Pose(2, 4, -math.pi + 0.1), 1.0)
    assert (p.x, p.y) == pytest.approx((1.0, 2.0)) and abs(p.theta) == pytest.approx(math.pi)
    assert interpolate_pose(1.0, Pose(0, 0, 0), 1.0, Pose(1, 1, 1), 1.0) == Pose(1, 1, 1)


# ------------------------------------------------------------------ errors
def test_wrong_beam_count_names_file_line_and_expectation(tmp_path):
    good = flaser([1.0, 2.0, 3.0], stamp=1.0)
    bad = good.replace("FLASER 3", "FLASER 4")
    p = write(tmp_path, f"# header\n{good}\n{bad}\n")
    with pytest.raises(CarmenLineError) as info:
        list(CarmenReader(p))
    msg = str(info.value)
    assert msg.startswith(f"{p}:3: ")
    assert "expected 4 range values + 9 trailing fields" in msg and "got 12" in msg
    assert info.value.where == "3" and isinstance(info.value, LineError)


def test_non_numeric_field_names_position_and_text(tmp_path):
    line = flaser([1.0, 2.0, 3.0]).replace("2 ", "two ", 1)
    p = write(tmp_path, line + "\n")
    with pytest.raises(CarmenLineError, match=r":1: FLASER field 4 \(range 2 of 3\): expected a number, got 'two'"):
        list(CarmenReader(p))
    p = write(tmp_path, odom(0, 0, "nan", 1.0) + "\n" + flaser([1.0]) + "\n")
    with pytest.raises(CarmenLineError, match=r":1: ODOM field 4 \(theta\): expected a finite number, got 'nan'"):
        list(CarmenReader(p))
    p = write(tmp_path, flaser([1.0]).replace("FLASER 1", "FLASER 1_0") + "\n")
    with pytest.raises(CarmenLineError, match=r"FLASER field 2 \(num_readings\): expected a non-negative .* got '1_0'"):
        list(CarmenReader(p))


def test_backwards_stamps_are_clamped_not_fatal(tmp_path):
    # Corrected logs carry garbage stamps (infinite-corridor: negative, then a
    # uint32 wrap-around); the scans are good and keep their place in the file.
    lines = [flaser([1.0], stamp=2.0), flaser([1.0], stamp=2.0005), flaser([1.0], stamp=1.5), flaser([2.0], stamp=3.0)]
    p = write(tmp_path, "\n".join(lines) + "\n")
    reader = CarmenReader(p)
    scans = list(reader)
    assert [s.stamp for s in scans] == [2.0, 2.0005, 2.0005, 3.0]
    assert [s.ranges[0] for s in scans] == [1.0, 1.0, 1.0, 2.0]
    assert reader.stamps_clamped == 1 and reader.skipped == 0
    assert any(":3: FLASER timestamp 1.500000 is 0.500500 s earlier" in n for n in reader.notes)
    assert reader.summary().messages["FLASER (stamp before the previous scan's, clamped)"] == 1

def test_truncated_last_line(tmp_path):
    good = flaser([1.0, 2.0], stamp=1.0)
    cut = flaser([1.0, 2.0], stamp=2.0)[:-12]
    p = write(tmp_path, f"{good}\n{cut}")
    with pytest.raises(CarmenLineError, match=r":2: .*truncated last line\?"):
        list(CarmenReader(p))
    reader = CarmenReader(p, skip_bad_lines=True)
    assert len(list(reader)) == 1 and reader.skipped == 1
    # A complete last line without its newline is fine.
    assert len(list(CarmenReader(write(tmp_path, f"{good}\n{good.replace('1.000000', '2.000000')}")))) == 2


def test_empty_binary_missing_and_laserless_files(tmp_path):
    cases = {
        "empty.clf": (b"", "empty file"),
        "blank.clf": (b"\n\n  \n", "no usable laser messages"),
        "binary.clf": (bytes(range(256)) * 8, "binary data, not a CARMEN log"),
        "params.clf": (b"# c\nPARAM a 1 0 h 0\nODOM 0 0 0 0 0 0 1 h 1\n", "no usable laser messages"),
        "empty.clf.gz": (gzip.compress(b""), "empty file"),
        "broken.clf.gz": (gzip.compress(FR079.read_bytes())[:5000], "truncated or corrupt gzip"),
        "notgzip.clf.gz": (b"\x1f\x8b" + b"garbage" * 10, "corrupt gzip"),
    }
    for name, (data, expected) in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(CarmenFormatError, match=expected) as info:
            list(CarmenReader(p))
        assert str(info.value).startswith(str(p)) and isinstance(info.value, FormatError)
        with pytest.raises(CarmenFormatError):
            CarmenReader(p).summary()
    with pytest.raises(CarmenFormatError, match="no such file"):
        CarmenReader(tmp_path / "missing.clf")
    with pytest.raises(CarmenFormatError, match="a folder"):
        CarmenReader(tmp_path)


def test_bad_param_value_and_unknown_message_name(tmp_path):
    p = write(tmp_path, "PARAM robot_front_laser_max far 0 h 0\n" + flaser([1.0]) + "\n")
    expected = r":1: PARAM field 3 \(robot_front_laser_max\): expected a number, got 'far'"
    with pytest.raises(CarmenLineError, match=expected):
        list(CarmenReader(p))
    p = write(tmp_path, "1134864645.9 1134864646.3 0.3 0 0 0 0 0.2\n")
    with pytest.raises(CarmenLineError, match=r":1: '1134864645.9' is not a CARMEN message name"):
        list(CarmenReader(p))


def test_skip_bad_lines_counts_and_keeps_first_warnings(tmp_path):
    lines = []
    for k in range(30):
        line = flaser([1.0, 2.0], stamp=float(k))
        lines.append(line if k % 3 else line.replace("FLASER 2", "FLASER 3"))
    lines.insert(5, "ODOM 1 2 x 0 0 0 1 h 1")
    lines.insert(7, "caf\xe9 au lait")
    p = tmp_path / "log.clf"
    p.write_bytes("\n".join(lines).encode("latin-1") + b"\n")
    reader = CarmenReader(p, skip_bad_lines=True)
    scans = list(reader)
    assert len(scans) == 20 and [s.index for s in scans] == list(range(20))
    assert reader.skipped == 12 and len(reader.warnings) == 10
    assert reader.warnings[0].startswith(f"{p}:1: FLASER with num_readings=3")
    assert any("is not ASCII" in w for w in reader.warnings)
    assert reader.summary().scans == 20 and reader.skipped == 12


def test_overlong_line_is_a_line_error(tmp_path):
    p = tmp_path / "long.clf"
    long_line = b"UNKNOWN " + b"9" * (1 << 20)
    p.write_bytes(b"\n".join([flaser([1.0]).encode(), long_line, flaser([2.0], stamp=2.0).encode()]) + b"\n")
    with pytest.raises(CarmenLineError, match=r":2: line longer than"):
        list(CarmenReader(p))
    reader = CarmenReader(p, skip_bad_lines=True)
    assert [s.ranges[0] for s in reader] == [1.0, 2.0] and reader.skipped == 1


def test_close_stops_an_iteration():
    reader = CarmenReader(MIT)
    it = iter(reader)
    next(it)
    reader.close()
    with pytest.raises(CarmenFormatError):
        list(it)


# ------------------------------------------------------------------ writer
def assert_same_pose(p: Pose, q: Pose, atol: float = 1e-6) -> None:
    assert (p.x, p.y) == pytest.approx((q.x, q.y), abs=atol)
    assert math.remainder(p.theta - q.theta, 2 * math.pi) == pytest.approx(0.0, abs=atol)  # θ and θ±2π agree


def assert_same_scans(a: list[Scan], b: list[Scan]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert y.stamp == pytest.approx(x.stamp, abs=1e-6)
        assert y.num_beams == x.num_beams and y.max_range == pytest.approx(x.max_range, abs=1e-6)
        np.testing.assert_allclose(y.ranges, x.ranges, atol=1e-4, equal_nan=True)
        np.testing.assert_allclose(y.angles, x.angles, atol=1e-9)
        np.testing.assert_array_equal(y.valid, x.valid)
        np.testing.assert_array_equal(y.no_return, x.no_return)
        assert_same_pose(y.sensor_offset, x.sensor_offset)
        if x.odometry is None:
            assert y.odometry is None
        else:
            assert_same_pose(y.odometry, x.odometry)
        if x.logged_pose is not None:
            assert_same_pose(y.logged_pose, x.logged_pose)


@pytest.mark.parametrize("fixture", [FR079, INTEL])
def test_fixture_round_trip(tmp_path, fixture):
    original = list(CarmenReader(fixture))
    for name in ("out.clf", "out.clf.gz"):
        assert write_carmen(tmp_path / name, original) == len(original)
        reader = CarmenReader(tmp_path / name)
        assert_same_scans(original, list(reader))
        assert reader.message_kind == "ROBOTLASER1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.clf", "out.clf.gz"]  # no temp files left


poses = st.builds(
    Pose,
    st.floats(-1e4, 1e4, allow_nan=False),
    st.floats(-1e4, 1e4, allow_nan=False),
    st.floats(-math.pi, math.pi, exclude_max=True),
)


@st.composite
def scan_lists(draw):
    n_scans = draw(st.integers(1, 4))
    n = draw(st.integers(1, 40))
    with_odometry = draw(st.booleans())
    max_range = draw(st.integers(1_000, 100_000)) / 1000.0
    start = draw(st.floats(-math.pi, 0.0))
    inc = draw(st.floats(1e-4, 0.05))
    offset = draw(poses) if draw(st.booleans()) else Pose()
    t = draw(st.floats(0.0, 2e9))
    out = []
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))  # ranges in bulk: cheaper than per-beam draws
    for k in range(n_scans):
        t += draw(st.floats(0.0, 10.0))
        # Ranges on a 1 mm grid (so the masks cannot flip on rounding), some
        # exactly at max range, plus the special values a log can hold.
        ranges = rng.integers(0, 120_000, n) / 1000.0
        ranges[rng.random(n) < 0.1] = max_range
        special = rng.random(n) < 0.15
        ranges[special] = rng.choice([math.inf, math.nan, -1.0], int(special.sum()))
        out.append(
            Scan.from_ranges(
                t,
                ranges,
                start,
                inc,
                max_range,
                0.05,
                odometry=draw(poses) if with_odometry else None,
                sensor_offset=offset,
                logged_pose=draw(poses) if with_odometry and draw(st.booleans()) else None,
                index=k,
            )
        )
    return out


@FUZZ
@given(scans=scan_lists())
def test_writer_round_trip_property(tmp_path_factory, scans):
    path = tmp_path_factory.mktemp("rt") / "scans.clf"
    with CarmenWriter(path) as writer:  # write_carmen would fsync every example
        for scan in scans:
            writer.write_scan(scan)
    back = list(CarmenReader(path))
    assert_same_scans(scans, back)
    for x, y in zip(scans, back):
        if x.odometry is not None and x.logged_pose is None:  # written as odometry ∘ offset
            assert_same_pose(y.logged_pose, x.odometry.compose(x.sensor_offset), atol=1e-5)


def test_writer_file_objects_params_and_odometry(tmp_path):
    scans = list(CarmenReader(FR079))
    text = io.StringIO()
    with CarmenWriter(text, params={"robot_front_laser_max": 80.99, "note": "x"}) as w:
        for s in scans:
            w.write_odometry(s.stamp - 0.01, s.odometry, tv=0.1)
            w.write_scan(s)
    assert not text.closed and text.getvalue().startswith("# CARMEN Logfile")
    p = write(tmp_path, text.getvalue())
    summary = CarmenReader(p).summary()
    assert summary.messages["ODOM"] == 7 and summary.messages["ROBOTLASER1"] == 7
    assert_same_scans(scans, list(CarmenReader(p)))
    raw = io.BytesIO()
    with CarmenWriter(raw, compress=True) as w:
        w.write_scan(scans[0])
    assert not raw.closed
    (tmp_path / "b.gz").write_bytes(raw.getvalue())
    assert_same_scans(scans[:1], list(CarmenReader(tmp_path / "b.gz")))


def test_writer_rawlaser_with_odom_lines(tmp_path):
    scans = [Scan.from_ranges(float(t), [1.0, 2.0], -0.1, 0.2, 10.0) for t in (1, 2)]
    path = tmp_path / "raw.clf"
    with CarmenWriter(path) as w:
        w.write_odometry(0.5, Pose(0, 0, 0))
        for s in scans:
            w.write_scan(s)
        w.write_odometry(2.5, Pose(2, 0, 0))
    back = list(CarmenReader(path))
    assert [b.odometry.x for b in back] == pytest.approx([0.5, 1.5])
    assert all(b.logged_pose is None for b in back)


def test_writer_flush_makes_lines_readable_while_open(tmp_path):
    scans = list(CarmenReader(FR079))
    path = tmp_path / "live.clf"
    w = CarmenWriter(path)
    w.write_scan(scans[0])
    w.write_scan(scans[1])
    w.flush(fsync=True)
    assert len(list(CarmenReader(path))) == 2
    w.close()
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.write_scan(scans[2])


def test_writer_rejects_bad_input(tmp_path):
    with_odom = Scan.from_ranges(2.0, [1.0, 2.0], 0.0, 0.1, 10.0, odometry=Pose())
    without = Scan.from_ranges(3.0, [1.0, 2.0], 0.0, 0.1, 10.0)
    ones, zeros = np.ones(3, bool), np.zeros(3, bool)
    uneven = Scan(4.0, np.array([0.0, 0.1, 0.5]), np.ones(3), ones, zeros, 10.0, odometry=Pose())
    with CarmenWriter(io.StringIO()) as w:
        w.write_scan(with_odom)
        with pytest.raises(ValueError, match="has no odometry, unlike the first scan"):
            w.write_scan(without)
        with pytest.raises(ValueError, match="earlier than the previous scan"):
            w.write_scan(Scan.from_ranges(1.0, [1.0], 0.0, 0.1, 10.0, odometry=Pose()))
        with pytest.raises(ValueError, match="not evenly spaced"):
            w.write_scan(uneven)
        with pytest.raises(ValueError, match="one ASCII word"):
            w.write_param("name", "two words")
        with pytest.raises(ValueError, match="must be finite"):
            w.write_odometry(math.nan, Pose())
    with pytest.raises(ValueError, match="laser pose needs the robot pose"):
        CarmenWriter(io.StringIO()).write_scan(without, laser_pose=Pose())
    target = tmp_path / "keep.clf"
    target.write_text("old")
    with pytest.raises(ValueError):
        write_carmen(target, [with_odom, without])
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["keep.clf"]


# ------------------------------------------------------------------ fuzzing
@FUZZ
@given(data=st.binary(max_size=600), skip=st.booleans())
def test_random_bytes_raise_only_our_errors(tmp_path_factory, data, skip):
    path = tmp_path_factory.mktemp("fuzz") / "random.clf"
    path.write_bytes(data)
    try:
        reader = CarmenReader(path, skip_bad_lines=skip)
        list(reader)
        reader.summary()
    except OUR_ERRORS:
        pass


REAL_LINES = [
    ln for ln in FR079.read_text().splitlines() if ln.startswith(("FLASER", "ODOM", "PARAM robot_front"))
][:6] + [
    "ROBOTLASER1 0 -0.6 1.2 0.3 30.0 0.01 0 5 1 2 30 0.01 nan 2 10 20 1.1 2 0.5 1 2 0.5 0.1 0 0.55 0.05 1e6 12.5 h 0.5",
    rawlaser([1.0, 2.0, 3.0], 13.0),
    "TRUEPOS 1 2 0.3 1 2 0.3 13.5 h 13.5",
]


@st.composite
def mutated_logs(draw):
    lines = list(REAL_LINES)
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(lines) - 1))
        tokens = lines[i].split(" ")
        op = draw(st.sampled_from(["drop", "duplicate", "replace", "truncate", "swap_lines"]))
        j = draw(st.integers(0, len(tokens) - 1))
        if op == "drop":
            del tokens[j]
        elif op == "duplicate":
            tokens.insert(j, tokens[j])
        elif op == "replace":
            tokens[j] = draw(
                st.one_of(
                    st.text(max_size=6),
                    st.sampled_from(["nan", "-inf", "1e999", "-1", "0", "1_0", "0x10", "", "99999999999"]),
                )
            )
        elif op == "truncate":
            lines[i] = lines[i][: draw(st.integers(0, len(lines[i])))]
            continue
        else:
            k = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[k] = lines[k], lines[i]
            continue
        lines[i] = " ".join(tokens)
    end = draw(st.sampled_from(["\n", ""]))
    return "\n".join(lines) + end


@FUZZ
@given(text=mutated_logs(), skip=st.booleans())
def test_mutated_real_lines_raise_only_our_errors(tmp_path_factory, text, skip):
    path = tmp_path_factory.mktemp("mut") / "mutated.clf"
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    try:
        reader = CarmenReader(path, skip_bad_lines=skip)
        for scan in reader:
            assert scan.num_beams >= 1 and math.isfinite(scan.stamp) and scan.max_range > 0
        if skip:
            assert reader.skipped >= 0 and len(reader.warnings) <= 10
    except OUR_ERRORS as exc:
        assert str(exc).startswith(str(path))
