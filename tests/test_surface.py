"""Which readings lie on a surface (Scan.on_surface, individuation.surface_run) and which places the
current scan sees through (individuation.seen_through): the evidence first sight uses to tell a body
(a leg, a wall: runs of returns at nearly one range) from leaves and mixed pixels, and a mover that
left from floor still occupied.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from objectmap.objects.individuation import seen_through, surface_run
from objectmap.types import SURFACE_STEP_M, LocalizedScan, Pose, Scan

MAX_RANGE = 10.0
NO = MAX_RANGE  # a no-return beam


def scan_of(ranges, fov_deg: float = 180.0) -> Scan:
    """A scan of len(ranges) beams evenly over fov_deg, centred on the x axis (a full circle for 360)."""
    n = len(ranges)
    if fov_deg >= 360.0:
        start, step = -math.pi, 2 * math.pi / n
    else:
        start, step = -math.radians(fov_deg) / 2, math.radians(fov_deg) / (n - 1)
    return Scan.from_ranges(5.0, np.asarray(ranges, dtype=float), start, step, MAX_RANGE)


def localized(scan: Scan, pose: Pose = Pose()) -> LocalizedScan:
    beams = np.flatnonzero(scan.valid)
    return LocalizedScan(scan, pose, 0, Pose(), pose.transform(scan.points()), beams, np.zeros(len(beams), np.int8))


# --------------------------------------------------------------- on_surface
def test_a_lone_return_between_beams_that_hit_far_away_is_on_no_surface():
    s = scan_of([8.0, 8.0, 2.0, 8.0, 8.0])
    assert s.on_surface().tolist() == [True, True, False, True, True]  # the far wall is a surface itself


def test_neighbouring_returns_at_nearly_one_range_are_on_a_surface():
    s = scan_of([8.0, 2.0, 2.05, 2.02, 5.0])
    assert s.on_surface().tolist() == [False, True, True, True, False]
    # The step between neighbours must stay under SURFACE_STEP_M (0.1 m).
    assert scan_of([2.0, 2.0 + SURFACE_STEP_M * 0.9]).on_surface().tolist() == [True, True]
    assert scan_of([2.0, 2.0 + SURFACE_STEP_M * 1.1]).on_surface().tolist() == [False, False]


def test_one_dropped_beam_between_two_returns_is_tolerated_two_are_not():
    # A no-return and an invalid (NaN) beam are both dropped: only valid readings are listed.
    assert scan_of([2.0, NO, 2.02, 5.0]).on_surface().tolist() == [True, True, False]
    assert scan_of([2.0, np.nan, 2.02]).on_surface().tolist() == [True, True]
    assert scan_of([2.0, NO, NO, 2.02]).on_surface().tolist() == [False, False]
    # A beam that returned from elsewhere is no gap: it breaks the surface.
    assert scan_of([2.0, 6.0, 2.02]).on_surface().tolist() == [False, False, False]


def test_on_surface_has_one_entry_per_valid_reading():
    assert scan_of([NO, NO, NO]).on_surface().tolist() == []
    assert scan_of([NO, 2.0, NO]).on_surface().tolist() == [False]
    s = scan_of([2.0, NO, 2.0, 2.0, np.nan, 7.0])
    assert len(s.on_surface()) == len(s.points()) == 4


# -------------------------------------------------------------- surface_run
def test_surface_run_is_the_longest_run_of_the_beams_given_on_one_surface():
    s = scan_of([2.0] * 6 + [NO] * 3 + [3.0] * 2 + [2.0, 2.05, 2.6])
    assert surface_run(s, np.array([0, 1, 2])) == 3
    assert surface_run(s, np.array([0, 1, 2, 9, 10])) == 3  # two runs, of 3 and 2
    assert surface_run(s, np.array([2, 0, 1])) == 3  # in any order
    assert surface_run(s, np.array([0, 2, 4])) == 3  # every other beam: one skipped beam is tolerated
    assert surface_run(s, np.array([0, 3])) == 1  # two beams between: no surface
    assert surface_run(s, np.array([5, 9])) == 1  # ranges 1 m apart
    assert surface_run(s, np.array([11, 12, 13])) == 2  # the third 0.55 m farther
    assert surface_run(s, np.array([4])) == 1 and surface_run(s, np.array([], dtype=np.int64)) == 0


# ------------------------------------------------------------- seen_through
POSE = Pose(1.0, 2.0, math.pi / 2)  # the map's (x, y) is the sensor's (1 - y, 2 + x)


def _map(points_sensor) -> np.ndarray:
    return POSE.transform(np.asarray(points_sensor, dtype=float))


def test_a_point_the_beam_returns_beyond_is_seen_through():
    ranges = np.full(181, 5.0)  # one beam a degree over 180 degrees, a wall 5 m around
    s = localized(scan_of(ranges), POSE)
    points = _map([[2.0, 0.0], [0.0, 4.0], [4.8, 0.0], [5.5, 0.0]])
    # 2 and 4 m: the beam reaches 5 m, more than the 0.3 m margin beyond; 4.8 m is within the margin, and
    # a point beyond the wall is hidden by it.
    assert seen_through(s, points, 0.3).tolist() == [True, True, False, False]
    assert seen_through(s, points, 0.0).tolist() == [True, True, True, False]


def test_a_no_return_beam_or_a_point_outside_the_field_of_view_says_nothing():
    ranges = np.full(181, 5.0)
    ranges[90] = NO  # straight ahead: nothing came back
    ranges[45] = np.nan  # 45 degrees right: an invalid reading
    s = localized(scan_of(ranges), POSE)
    a = math.radians(-45)
    points = _map([[2.0, 0.0], [2 * math.cos(a), 2 * math.sin(a)], [-2.0, 0.0], [-0.2, -2.0], [0.0, 2.0]])
    # Behind the 180-degree laser, and just behind its right edge (-95.7 degrees, six beams out), is
    # outside the field of view; straight left (the last beam) is inside.
    assert seen_through(s, points, 0.3).tolist() == [False, False, False, False, True]
    assert seen_through(s, np.empty((0, 2)), 0.3).tolist() == []


def test_on_a_full_circle_scan_a_point_straight_behind_is_seen_through():
    s = localized(scan_of(np.full(360, 5.0), fov_deg=360.0))
    behind = np.array([[-2.0, 0.0], [-2.0, 0.001], [-2.0, -0.001]])  # bearings 180, 179.97, -179.97 degrees
    assert seen_through(s, behind, 0.3).tolist() == [True, True, True]
