"""SLAM on logs unlike the one it was developed on: sparse scans metres and
tens of degrees apart, stamps that say nothing (zero, equal), no odometry,
and corridors whose axis the laser cannot see (issue 14)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from objectmap.config import load_config
from objectmap.slam.mapping import Slam
from objectmap.types import Pose, PoseQuality
from synthetic import corridor_segments, room_segments, simulate_scan


def _slam(*overrides: str) -> Slam:
    cfg = load_config(overrides=["slam.loop_closure.enabled=false", *overrides])
    return Slam(cfg.slam, cfg.grid)


def _relative_errors(estimated: list[Pose], truth: list[Pose]) -> tuple[float, float]:
    """Largest position (m) and heading (°) error of the estimate in the frame of the first pose."""
    t0, e0 = truth[0], estimated[0]
    dxy, dth = 0.0, 0.0
    for e, t in zip(estimated, truth):
        a, b = e0.between(e), t0.between(t)
        dxy = max(dxy, math.hypot(a.x - b.x, a.y - b.y))
        dth = max(dth, abs(math.degrees(float(np.angle(np.exp(1j * (a.theta - b.theta)))))))
    return dxy, dth


def test_two_scans_two_metres_and_thirty_degrees_apart_match_without_odometry():
    world = room_segments()
    truth = [Pose(-3.0, -1.0, 0.2), Pose(-1.2, -0.2, 0.2 + math.radians(30.0))]
    assert truth[0].between(truth[1]).translation_norm() == pytest.approx(1.97, abs=0.05)
    rng = np.random.default_rng(3)
    scans = [simulate_scan(world, p, rng=rng, stamp=0.0, index=i) for i, p in enumerate(truth)]
    slam = _slam()
    out = [slam.step(s) for s in scans]
    assert out[1].pose_quality is PoseQuality.CONSTRAINED
    dxy, dth = _relative_errors([o.pose for o in out], truth)
    assert dxy < 0.05 and dth < 0.5
    assert slam.counts.wide_searches == 1 and slam.counts.matches_failed == 0


@pytest.mark.parametrize("stamps", ["zero", "equal", "clamped"])
def test_stamps_that_say_nothing_leave_the_motion_model_sane(stamps):
    # A sparse log: 0.6 m and 8° per scan, no odometry, stamps that cannot
    # give a velocity. The last step repeated is the prior.
    world = room_segments()
    truth = [Pose(-4.0 + 0.6 * k, -2.0 + 0.25 * k, math.radians(8.0 * k)) for k in range(9)]
    value = {"zero": 0.0, "equal": 1234.5, "clamped": 17.0}[stamps]
    rng = np.random.default_rng(5)
    scans = [simulate_scan(world, p, rng=rng, stamp=value, index=i) for i, p in enumerate(truth)]
    slam = _slam()
    out = [slam.step(s) for s in scans]
    assert slam.counts.matches_failed == 0
    assert all(o.pose_quality is PoseQuality.CONSTRAINED for o in out)
    dxy, dth = _relative_errors([o.pose for o in out], truth)
    assert dxy < 0.05 and dth < 0.5
    stamps_out, poses = slam.poses()
    assert np.all(np.isfinite(poses)) and np.all(stamps_out == value)


def _corridor_run(with_odometry: bool):
    world = corridor_segments(length_m=200.0, width_m=2.4)
    truth = [Pose(0.5 * k, 0.3 * math.sin(0.3 * k), math.radians(3.0 * math.sin(0.5 * k))) for k in range(30)]
    rng = np.random.default_rng(11)
    scans = []
    odom = Pose()
    for k, p in enumerate(truth):
        s = simulate_scan(world, p, rng=rng, stamp=0.1 * k, index=k)
        if with_odometry:
            if k:
                step = truth[k - 1].between(p)
                odom = odom.compose(Pose(1.05 * step.x, 1.05 * step.y, step.theta))  # 5 % scale error
            s = dataclasses.replace(s, odometry=odom)
        scans.append(s)
    slam = _slam()
    return slam, [slam.step(s) for s in scans], truth


def test_a_corridor_without_odometry_is_degenerate_and_the_pose_does_not_slide():
    slam, out, truth = _corridor_run(with_odometry=False)
    assert slam.counts.matches_degenerate >= len(out) // 2
    assert sum(o.pose_quality is PoseQuality.DEGENERATE for o in out) == slam.counts.matches_degenerate
    # Across the corridor and in heading the walls pin the pose ...
    for o, t in zip(out, truth):
        assert abs(o.pose.y - t.y) < 0.05
        assert abs(math.degrees(o.pose.theta - t.theta)) < 1.0
    # ... along it nothing does: the estimate must not jump ahead of the robot
    # (a wide search window would let it slide anywhere along the walls).
    x = np.array([o.pose.x for o in out])
    assert np.all(np.abs(np.diff(x)) <= 0.5 + 0.1)
    assert np.all(x <= np.array([t.x for t in truth]) + 0.1)


def test_a_corridor_with_odometry_takes_the_axis_from_odometry():
    slam, out, truth = _corridor_run(with_odometry=True)
    assert slam.counts.matches_degenerate >= len(out) // 2
    for o, t in zip(out, truth):
        assert abs(o.pose.y - t.y) < 0.05
        # along the axis: odometry's 5 % scale error, not a slide to the window's edge
        assert abs(o.pose.x - t.x) <= 0.06 * t.x + 0.3  # far grazing returns give the axis a little information


def test_a_scan_of_a_few_returns_is_never_searched_wide():
    # 2 m and 30° from the last scan, no odometry: the full scan needs the wide
    # search (above). Kept to 14 returns (a narrow laser seeing a person's legs
    # looks like this), a 2.5 m window would fit them somewhere: not searched.
    world = room_segments()
    truth = [Pose(-3.0, -1.0, 0.2), Pose(-1.2, -0.2, 0.2 + math.radians(30.0))]
    rng = np.random.default_rng(3)
    scans = [simulate_scan(world, p, rng=rng, stamp=0.0, index=i) for i, p in enumerate(truth)]
    s = scans[1]
    keep = np.zeros(len(s.ranges), dtype=bool)
    keep[np.linspace(0, len(keep) - 1, 14).astype(int)] = True
    ranges = np.where(keep, s.ranges, s.max_range)  # the rest: max-range readings, no return
    few = dataclasses.replace(s, ranges=ranges, valid=keep & s.valid, no_return=~keep | s.no_return)
    assert np.count_nonzero(few.valid) == 14
    slam = _slam()
    slam.step(scans[0])
    slam.step(few)
    assert slam.counts.wide_searches == 0
