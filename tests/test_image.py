"""The standard shape image: x-projection entropy, the primary-axis rotation,
the minimum enclosing circle and the minimax translation, the 180° rule."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from objectmap.objects.image import (
    StandardImage,
    minimum_enclosing_circle,
    primary_axis_rotation,
    projection_entropy,
    standard_shape_image,
)


def rectangle_outline(w, h, angle, centre=(0.0, 0.0), step=0.01):
    """Points every `step` metres along a w × h rectangle's outline, rotated and shifted."""
    xs = np.arange(-w / 2, w / 2 + 1e-9, step)
    ys = np.arange(-h / 2, h / 2 + 1e-9, step)
    pts = np.vstack([np.column_stack((xs, np.full_like(xs, -h / 2))), np.column_stack((xs, np.full_like(xs, h / 2))),
                     np.column_stack((np.full_like(ys, -w / 2), ys)), np.column_stack((np.full_like(ys, w / 2), ys))])
    c, s = math.cos(angle), math.sin(angle)
    return pts @ np.array([[c, -s], [s, c]]).T + centre


def _entropy_in_numpy(pts, angles, bin_m):
    """The numpy expression the compiled histogram replaced (five temporaries, two bincounts)."""
    n, m = len(pts), len(angles)
    x = pts[:, :1] * np.cos(angles) - pts[:, 1:] * np.sin(angles)
    u = (x - x.min(axis=0)) / bin_m
    k = np.floor(u).astype(np.int64)
    f = u - k
    nb = int(k.max()) + 2
    block = (np.arange(m) * nb)[None, :]
    counts = np.bincount((k + block).ravel(), weights=(1.0 - f).ravel(), minlength=m * nb)
    counts += np.bincount((k + 1 + block).ravel(), weights=f.ravel(), minlength=m * nb)
    p = counts.reshape(m, nb) / n
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.where(p > 0, p * np.log(p), 0.0).sum(axis=1)


@pytest.mark.parametrize("n", [1, 2, 7, 300, 4000])
def test_compiled_projection_entropy_is_bit_identical_to_numpy(n):
    rng = np.random.default_rng(n)
    pts = rng.normal(size=(n, 2)) * [0.4, 0.1] + [3.0, -2.0]
    angles = np.deg2rad(np.arange(0.0, 180.0, 1.0))
    for bin_m in (0.05, 0.013):
        assert np.array_equal(projection_entropy(pts, angles, bin_m), _entropy_in_numpy(pts, angles, bin_m))


def test_projection_entropy_by_hand():
    b = 0.05
    # Every point at the same x: one bin, no uncertainty.
    same_x = np.array([[0.3, 0.0], [0.3, 1.0], [0.3, -2.0]])
    assert projection_entropy(same_x, [0.0], b)[0] == pytest.approx(0.0)
    # Two points two bins apart, equal mass: ln 2.
    two = np.array([[0.0, 0.0], [2 * b, 0.0]])
    assert projection_entropy(two, [0.0], b)[0] == pytest.approx(math.log(2))
    # Linear binning: a point half-way between bins splits its mass. Bins get
    # point 0 → bin 0 (1), point 1 → bins 0 and 1 (½ each), point 2 → bin 2 (1).
    three = np.array([[0.0, 0.0], [0.5 * b, 0.0], [2 * b, 0.0]])
    p = np.array([1.5, 0.5, 1.0]) / 3
    assert projection_entropy(three, [0.0], b)[0] == pytest.approx(-(p * np.log(p)).sum())
    # Rotating by 90° swaps the axes: the x-projection of same_x becomes its y spread.
    assert projection_entropy(same_x, [math.pi / 2], b)[0] > 0.5


def test_rotated_rectangle_comes_out_with_its_long_axis_on_y():
    for angle in (0.0, 0.35, 1.2, 2.5, -0.8):
        pts = rectangle_outline(0.6, 0.2, angle, centre=(2.0, -1.0))
        img = standard_shape_image([pts[::2], pts[1::2]], entropy_bins_m=0.05)
        canon = img.points()
        extent = canon.max(axis=0) - canon.min(axis=0)
        assert extent[0] == pytest.approx(0.2, abs=0.01) and extent[1] == pytest.approx(0.6, abs=0.01)
        # R(θ) turns the rectangle's long side (its local x axis) onto ±y.
        long_axis = np.array([math.cos(angle), math.sin(angle)])
        turned = np.array([[math.cos(img.rotation_rad), -math.sin(img.rotation_rad)],
                           [math.sin(img.rotation_rad), math.cos(img.rotation_rad)]]) @ long_axis
        assert abs(turned[0]) < math.sin(math.radians(0.5))
        assert 0.0 <= primary_axis_rotation(pts, 0.05) < math.pi


def _brute_force_circle(p):
    """Smallest circle through 2 or 3 of the points that contains them all."""
    best = None
    cands = []
    for a, b in itertools.combinations(p, 2):
        cands.append(((a + b) / 2, np.hypot(*(a - b)) / 2))
    for a, b, c in itertools.combinations(p, 3):
        d = 2 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
        if abs(d) < 1e-12:
            continue
        ux = ((a @ a) * (b[1] - c[1]) + (b @ b) * (c[1] - a[1]) + (c @ c) * (a[1] - b[1])) / d
        uy = ((a @ a) * (c[0] - b[0]) + (b @ b) * (a[0] - c[0]) + (c @ c) * (b[0] - a[0])) / d
        u = np.array([ux, uy])
        cands.append((u, np.hypot(*(a - u))))
    for u, r in cands:
        if np.all(np.hypot(*(p - u).T) <= r + 1e-9) and (best is None or r < best[1]):
            best = (u, r)
    return best


def test_minimum_enclosing_circle_by_hand_and_against_brute_force():
    centre, r = minimum_enclosing_circle(np.array([[0.0, 0.0], [2.0, 0.0]]))
    np.testing.assert_allclose(centre, [1.0, 0.0])
    assert r == pytest.approx(1.0)
    # An equilateral triangle's circle is its circumcircle: radius side/√3.
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, math.sqrt(3) / 2]])
    centre, r = minimum_enclosing_circle(tri)
    np.testing.assert_allclose(centre, [0.5, math.sqrt(3) / 6], atol=1e-12)
    assert r == pytest.approx(1 / math.sqrt(3))
    # An obtuse triangle's circle is on its longest side, not its circumcircle.
    centre, r = minimum_enclosing_circle(np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 0.5]]))
    np.testing.assert_allclose(centre, [2.0, 0.0])
    # Collinear points and duplicates.
    centre, r = minimum_enclosing_circle(np.array([[0.0, 0.0], [1.0, 1.0], [3.0, 3.0], [1.0, 1.0]]))
    np.testing.assert_allclose(centre, [1.5, 1.5])
    assert minimum_enclosing_circle(np.array([[0.2, 0.3]]))[1] == 0.0
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = rng.normal(size=(int(rng.integers(3, 12)), 2))
        centre, r = minimum_enclosing_circle(p)
        bc, br = _brute_force_circle(p)
        assert r == pytest.approx(br, rel=1e-9)
        np.testing.assert_allclose(centre, bc, atol=1e-9)
    big = rng.normal(size=(500, 2))
    centre, r = minimum_enclosing_circle(big)
    d = np.hypot(*(big - centre).T)
    assert d.max() <= r * (1 + 1e-9) and np.sum(d > r * (1 - 1e-9)) >= 2
    with pytest.raises(ValueError, match="no points"):
        minimum_enclosing_circle(np.empty((0, 2)))


def test_minimax_translation_puts_the_enclosing_circle_at_the_origin():
    rng = np.random.default_rng(1)
    # An L-shaped object: its centroid and minimax centre differ.
    pts = np.vstack([rectangle_outline(0.8, 0.1, 0.0, (0.0, 0.0)), rectangle_outline(0.1, 0.5, 0.0, (-0.35, 0.3))])
    pts = pts + rng.normal(0, 0.002, pts.shape) + [5.0, 3.0]
    img = standard_shape_image([pts[: len(pts) // 2], pts[len(pts) // 2:]])
    centre, r = minimum_enclosing_circle(img.points())
    np.testing.assert_allclose(centre, [0.0, 0.0], atol=1e-9)
    assert r == pytest.approx(img.radius_m)
    assert np.linalg.norm(img.points().mean(axis=0)) > 0.02  # the centroid is elsewhere
    # The map ↔ canonical transforms are inverse to each other and match the snapshots.
    np.testing.assert_allclose(img.to_canonical(pts[: len(pts) // 2]), img.snapshots[0], atol=1e-12)
    np.testing.assert_allclose(img.to_map(img.snapshots[1]), pts[len(pts) // 2:], atol=1e-12)


def test_half_turn_ambiguity_is_resolved_by_the_centre_of_mass_rule():
    # A "T": the heavy bar must end up at positive y whichever way it started.
    bar = rectangle_outline(0.6, 0.05, 0.0, (0.0, 0.3))
    stem = rectangle_outline(0.05, 0.6, 0.0, (0.0, 0.0))
    t = np.vstack([bar, stem[::3]])
    for angle in (0.0, math.pi, 0.7, 0.7 + math.pi):
        c, s = math.cos(angle), math.sin(angle)
        img = standard_shape_image([t @ np.array([[c, -s], [s, c]]).T])
        assert img.points()[:, 1].mean() > 0
        flipped = img.flipped()
        np.testing.assert_allclose(flipped.points(), -img.points())
        np.testing.assert_allclose(flipped.to_canonical(t @ np.array([[c, -s], [s, c]]).T), flipped.snapshots[0],
                                   atol=1e-12)
        assert -math.pi <= flipped.rotation_rad < math.pi


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="no snapshots"):
        standard_shape_image([])
    with pytest.raises(ValueError, match=r"model_snapshots\[1\]"):
        standard_shape_image([np.zeros((3, 2)), np.zeros((3, 3))])
    with pytest.raises(ValueError, match=r"model_snapshots\[0\] has no points"):
        standard_shape_image([np.empty((0, 2))])
    with pytest.raises(ValueError, match="translation"):
        StandardImage((np.zeros((2, 2)),), 0.0, np.zeros(3), 0.0)
