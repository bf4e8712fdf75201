"""No-return sentinels (objectmap.io.sentinel), pooled over scans: a fixed range below the
maximum that means "no return" is found and read as a no-return; a real
wall seen from a still robot, at one exact range in every scan, is not."""

from __future__ import annotations

import math

import numpy as np

from objectmap import open_log
from objectmap.io.sentinel import SentinelDetector
from objectmap.types import Scan


def _write_log(path, scans_ranges, max_range=81.91):
    lines = []
    for k, ranges in enumerate(scans_ranges):
        nums = " ".join(f"{r:.3f}" for r in ranges)
        pose = f"{0.1 * k:.3f} 0.0 0.0"
        lines.append(f"FLASER {len(ranges)} {nums} {pose} {pose} {k * 0.2:.6f} host {k * 0.2:.6f}")
    path.write_text(f"PARAM robot_front_laser_max {max_range} nohost 0\n" + "\n".join(lines) + "\n")
    return path


def _moving_room(n_scans=80, beams=181, sentinel=32.767, seed=0):
    """A robot driving along a hall: near walls return, open bearings (a
    third of them) read the sentinel."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_scans):
        r = 4.0 + 2.0 * np.abs(np.sin(np.linspace(0, math.pi, beams) + 0.05 * k)) + rng.normal(0, 0.01, beams)
        open_ = rng.random(beams) < 0.33
        r[open_] = sentinel
        out.append(r)
    return out


def test_a_sentinel_range_becomes_no_return_in_every_scan(tmp_path):
    path = _write_log(tmp_path / "s.clf", _moving_room())
    with open_log(path) as log:
        scans = list(log)
        report = log.quality
    assert report["no_return_sentinels_m"] == [32.767]
    assert report["sentinel_readings"] > 0.3 * 80 * 181 * 0.9
    for s in scans:  # the held-back warm-up scans too
        assert not np.any(s.valid & np.isclose(s.ranges, 32.767))
        assert np.all(s.no_return[np.isclose(s.ranges, 32.767)])
        assert s.valid.sum() > 0.5 * s.num_beams


def test_a_sentinel_on_one_or_two_beams_a_scan_is_found_over_many_scans():
    # ACES: 50.0 m on 1.5 beams a scan on average, in open space only.
    rng = np.random.default_rng(4)
    det = SentinelDetector()
    for k in range(120):
        r = 3.0 + 10.0 * rng.random(181)
        r[rng.choice(181, rng.integers(0, 4), replace=False)] = 50.0
        det.add(Scan.from_ranges(float(k), r, -math.pi / 2, math.pi / 180, 81.0))
    assert det.sentinels() == (50.0,)


def test_a_log_without_sentinels_is_untouched(tmp_path):
    rng = np.random.default_rng(1)
    ranges = [30.0 + 10.0 * rng.random(181) for _ in range(70)]  # far, but never twice the same
    path = _write_log(tmp_path / "n.clf", ranges)
    with open_log(path) as log:
        scans = list(log)
        assert log.quality["no_return_sentinels_m"] == [] and log.quality["sentinel_readings"] == 0
    assert all(s.valid.all() for s in scans)


def test_a_still_robot_seeing_one_wall_at_one_exact_range_is_not_a_sentinel():
    # A stationary laser (leg_tracker's demo bag): the same far wall returns
    # the same millimetres at the same few bearings in every scan.
    det = SentinelDetector()
    angles = np.linspace(-math.pi / 2, math.pi / 2, 181)
    with np.errstate(divide="ignore"):  # a 4 m × 6 m box: flat walls give a spread of ranges
        base = np.minimum(4.0 / np.abs(np.cos(angles)), 3.0 / np.abs(np.sin(angles)))
    base = np.round(base, 3)  # symmetric bearings repeat a value: twice, never at eight bearings
    for k in range(200):
        s = Scan.from_ranges(0.1 * k, base, -math.pi / 2, math.pi / 180, 5.6)
        det.add(s)
    assert det.sentinels() == ()


def test_run_json_reports_the_sentinels_and_info_prints_them(tmp_path, capsys):
    import json

    from objectmap.cli import main

    path = _write_log(tmp_path / "s.clf", _moving_room(n_scans=70))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--set", "objects.enabled=false",
                 "--set", "slam.loop_closure.enabled=false", "--set", "output.progress=false"]) == 0  # fmt: skip
    info = json.loads((out / "run.json").read_text())["input_quality"]
    assert info["no_return_sentinels_m"] == [32.767]
    assert info["sentinel_readings"] > 0
    capsys.readouterr()
    assert main(["info", str(path)]) == 0
    assert "no-return sentinels: 32.767 m" in capsys.readouterr().out


def test_a_log_that_quantises_its_ranges_has_no_sentinels():
    # edmonton: ranges in 5 cm steps up to a 10 m max, so every far value
    # repeats at many bearings in every scan; none stands out from the rest.
    rng = np.random.default_rng(6)
    det = SentinelDetector()
    for k in range(200):
        r = np.round((2.0 + 7.9 * rng.random(361)) / 0.05) * 0.05
        det.add(Scan.from_ranges(float(k), r, -math.pi / 2, math.pi / 360, 10.0))
    assert det.sentinels() == ()
