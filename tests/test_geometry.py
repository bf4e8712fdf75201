"""objectmap.geometry: point validation, read-only arrays, pose interpolation,
PCA normals and point-to-line ICP, each against a case worked by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from objectmap.geometry import as_points, covariance_in_frame, icp_point_to_line, interpolate_pose, pca_normals, readonly
from objectmap.types import Pose


def test_as_points_accepts_n_by_2_and_names_the_input_when_it_rejects():
    p = as_points([[0, 1], [2, 3]], "corners")
    assert p.dtype == np.float64 and p.shape == (2, 2)
    assert as_points([], "none").shape == (0, 2)
    with pytest.raises(ValueError, match=r"corners: expected an \(n, 2\) array of points, got shape \(3,\)"):
        as_points([1, 2, 3], "corners")
    with pytest.raises(ValueError, match=r"corners: contains non-finite coordinates \(1 of 2 rows\)"):
        as_points([[0, 0], [np.nan, 1]], "corners")


def test_readonly_copies_unless_told_not_to():
    a = np.arange(4.0)
    r = readonly(a)
    assert not r.flags.writeable and a.flags.writeable and r is not a
    assert readonly(a, np.int64).dtype == np.int64
    fresh = np.arange(3)
    same = readonly(fresh, None, copy=False)
    assert same is fresh and not fresh.flags.writeable and same.dtype == fresh.dtype


def test_interpolate_pose_takes_the_short_way_round():
    p0, p1 = Pose(0.0, 0.0, math.radians(179)), Pose(2.0, -2.0, math.radians(-179))
    mid = interpolate_pose(10.0, p0, 12.0, p1, 11.0)
    assert (mid.x, mid.y) == pytest.approx((1.0, -1.0))
    assert abs(abs(mid.theta) - math.pi) < 1e-12  # through 180°, not through 0°
    assert interpolate_pose(10.0, p0, 12.0, p1, 14.0).x == pytest.approx(4.0)  # extrapolates
    assert interpolate_pose(5.0, p0, 5.0, p1, 5.0) is p1


def test_pca_normals_of_an_l_shape():
    # A wall along x (normal ±y) meeting one along y (normal ±x) at the origin.
    xs = np.arange(0.02, 1.0, 0.02)
    pts = np.vstack((np.column_stack((xs, np.zeros_like(xs))), [[0.0, 0.0]], np.column_stack((np.zeros_like(xs), xs))))
    normals, linear = pca_normals(pts)
    assert np.allclose(np.abs(normals[10]), [0.0, 1.0]) and linear[10]
    assert np.allclose(np.abs(normals[-10]), [1.0, 0.0]) and linear[-10]
    assert not linear[len(xs)]  # the corner has no surface direction
    # With a radius, an isolated point has no neighbours and is not line-like.
    far = np.vstack((pts, [[5.0, 5.0]]))
    _, lin_r = pca_normals(far, cKDTree(far), radius=0.1, min_neighbours=4)
    assert not lin_r[-1] and lin_r[10]
    n2, l2 = pca_normals(pts[:2])
    assert n2.shape == (2, 2) and not l2.any()


def test_icp_point_to_line_recovers_a_small_motion_and_reports_a_sliding_direction():
    xs = np.arange(-0.5, 0.5, 0.01)
    box = np.vstack((np.column_stack((xs, np.full_like(xs, -0.3))), np.column_stack((np.full_like(xs, 0.5), xs * 0.6))))
    shift = Pose(0.02, -0.015, math.radians(1.5))
    res = icp_point_to_line(shift.transform(box), box, 0.1)
    assert res.ok and res.overlap > 0.9 and res.rms_m < 1e-3
    undo = res.correction.compose(shift)
    assert undo.translation_norm() < 1e-3 and abs(undo.theta) < math.radians(0.05)
    # One straight wall pins down only the motion across it.
    wall = np.column_stack((xs, np.zeros_like(xs)))
    res = icp_point_to_line(wall + [0.0, 0.02], wall, 0.1)
    assert abs(res.correction.y + 0.02) < 1e-6
    assert res.covariance[0, 0] > 100 * res.covariance[1, 1]
    with pytest.raises(ValueError, match="epsilon_m must be > 0"):
        icp_point_to_line(wall, wall, 0.0)


def test_covariance_in_frame_turns_the_pose_axes_into_the_frame_axes():
    along = np.diag([0.04, 0.0001, 0.001])  # uncertain along the pose's own x
    turned = covariance_in_frame(along, math.pi / 2)  # a pose facing +y: its x is the frame's y
    np.testing.assert_allclose(turned, np.diag([0.0001, 0.04, 0.001]), atol=1e-12)
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T
    np.testing.assert_allclose(covariance_in_frame(covariance_in_frame(cov, 0.7), -0.7), cov, atol=1e-12)
