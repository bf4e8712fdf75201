"""The pure parts of bench.karto_compare: reading /usr/bin/time -v and
karto_carmen's summary, the drifted FLASER log, and the summary figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.karto_compare import parse_karto_summary, parse_time_v, summary, write_drifted
from objectmap.io import open_log

TIME_V = """\
\tCommand being timed: "python -m objectmap run x.clf --out o"
\tUser time (seconds): 12.34
\tSystem time (seconds): 0.56
\tPercent of CPU this job got: 98%
\tElapsed (wall clock) time (h:mm:ss or m:ss): {wall}
\tMaximum resident set size (kbytes): 358400
\tExit status: 0
"""


@pytest.mark.parametrize("wall, seconds", [("0:13.10", 13.1), ("1:02:03", 3723.0)])
def test_time_v_gives_cpu_rss_and_wall(wall, seconds):
    u = parse_time_v(TIME_V.format(wall=wall))
    assert u["cpu_s"] == pytest.approx(12.90)
    assert u["max_rss_mb"] == pytest.approx(350.0)
    assert u["wall_s"] == pytest.approx(seconds)
    assert u["exit_status"] == 0


def test_time_v_without_a_field_names_it():
    text = TIME_V.format(wall="0:01.00").replace("\tMaximum resident set size (kbytes): 358400\n", "")
    with pytest.raises(ValueError, match=r"run\.time: no 'Maximum resident set size \(kbytes\)'"):
        parse_time_v(text, "run.time")
    with pytest.raises(ValueError, match="not a number"):
        parse_time_v(TIME_V.format(wall="soon"))


def test_karto_summary_is_the_last_line():
    out = "karto_carmen: scans 3 processed 1 loops_closed 0 mapper_s 0.5\nkarto_carmen: scans 910 processed 412 loops_closed 7 mapper_s 3.25\n"
    assert parse_karto_summary(out) == {"scans": 910, "processed": 412, "loops_closed": 7, "mapper_s": 3.25}
    with pytest.raises(ValueError, match="k.out: no 'karto_carmen: scans"):
        parse_karto_summary("laser: 180 beams\n", "k.out")


def test_drifted_log_reads_back_exactly_with_a_zero_offset(tmp_path):
    """Both programs must read the same poses to the last digit; the stated
    maximum range and the guessed beam geometry survive the FLASER line."""
    with open_log(Path(__file__).parent / "data" / "intel-head.log") as reader:
        scans = [s for _, s in zip(range(20), reader)]
    rng = np.random.default_rng(4)
    poses = np.cumsum(rng.normal(0.0, 0.1, (len(scans), 3)), axis=0) / 3.0  # digits a 6-decimal print would cut
    path = tmp_path / "drifted.clf"
    write_drifted(path, scans, poses)
    with open_log(path) as reader:
        back = list(reader)
    assert len(back) == len(scans)
    np.testing.assert_array_equal([b.odometry.as_array() for b in back], poses)
    np.testing.assert_array_equal([b.logged_pose.as_array() for b in back], poses)
    for a, b in zip(scans, back):
        np.testing.assert_array_equal(a.ranges, b.ranges)
        np.testing.assert_allclose(a.angles, b.angles, atol=1e-12)
        assert (b.sensor_offset.x, b.sensor_offset.y, b.sensor_offset.theta) == (0.0, 0.0, 0.0)
        assert b.max_range == a.max_range and b.stamp == a.stamp


def _row(name, om_cpu, k_cpu, om_err, k_err):
    usage = {"max_rss_mb": 300.0, "error_m": om_err, "cpu_s": om_cpu}
    return {"log": name, "scans": 100, "objectmap_objects_off": usage,
            "objectmap_objects_on": {**usage, "max_rss_mb": 350.0},
            "karto": {"cpu_s": k_cpu, "max_rss_mb": 20.0, "error_m": k_err}}


def test_summary_ratio_is_total_over_total_and_counts_the_better():
    s = summary([_row("a", 30.0, 10.0, 0.1, 0.2), _row("b", 10.0, 10.0, 0.3, 0.2), _row("c", 20.0, 5.0, 0.1, 0.5)])
    assert s["overall_ratio"] == pytest.approx(60.0 / 25.0)
    assert (s["ratio_min"], s["ratio_max"]) == (1.0, 4.0)
    assert s["median"]["ratio"] == pytest.approx(3.0)
    assert (s["objectmap_better"], s["compared"]) == (2, 3)
