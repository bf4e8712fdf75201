"""The standard shape image (Modayil & Kuipers, §Image Description).

A shape model is a set of snapshots in the map frame, so two models of the
same kind of object differ by an unknown rigid motion. Before they can be
compared, each is put into a *canonical frame*:

1. **Rotation.** The primary axis of the readings is turned onto the y-axis by
   choosing the rotation θ that minimises the entropy of the projection of all
   points onto the x-axis. An elongated outline projected across its long axis
   piles up into a few histogram bins (low entropy); projected along it, it
   spreads out (high entropy). Projections at θ and θ + π are mirror images
   with equal entropy, so θ is searched over [0, π): first every degree, then
   finely around the best degree.

   The histogram uses linear ("cloud-in-cell") binning: a point at fractional
   bin position k + f adds 1 − f to bin k and f to bin k + 1. Entropy is then
   continuous in θ, so the fine search means something instead of jumping
   with the bin phase.

2. **Translation.** The points are shifted so that the farthest point is as
   close to the origin as possible: the minimax centre, which is the centre
   of the minimum enclosing circle (Welzl's algorithm, below). Unlike the
   centroid it does not move with how densely each side was sampled.

3. **The remaining ambiguity.** Entropy cannot tell θ from θ + π: the image
   and its 180° turn about the origin (which stays the minimax centre) are
   equally canonical. We resolve it deterministically by choosing the turn
   that puts the centre of mass at positive y (then positive x, if y ties).
   That rule is unstable for nearly symmetric shapes, so the categorizer also
   compares the turned image (:meth:`StandardImage.flipped`) and keeps the
   smaller distance; the rule only makes stored images reproducible.
   (Near-square outlines also have two almost equal entropy minima 90° apart;
   for such shapes either choice gives a similar image.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from objectmap.compiled import njit_cached
from scipy.spatial import ConvexHull, QhullError

from objectmap.geometry import as_points, readonly

COARSE_STEP_DEG = 1.0
FINE_STEP_DEG = 0.02


def _rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


# ------------------------------------------------------------------ entropy
def projection_entropy(points: np.ndarray, angles: np.ndarray, bin_m: float) -> np.ndarray:
    """Entropy (nats) of the x-projection of `points` rotated by each angle.

    Row ``a`` of the work is x' = cos θ_a · x − sin θ_a · y for every point,
    binned from its minimum with width `bin_m` (linear binning, module doc).
    """
    pts = as_points(points, "points")
    if bin_m <= 0:
        raise ValueError(f"bin_m must be > 0, got {bin_m}")
    angles = np.atleast_1d(np.asarray(angles, dtype=np.float64))
    counts = _projection_counts(np.ascontiguousarray(pts), np.cos(angles), np.sin(angles), float(bin_m))
    p = counts / len(pts)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, p * np.log(p), 0.0)
    return -terms.sum(axis=1)


@njit_cached(nogil=True)
def _projection_counts(pts, cos_a, sin_a, bin_m):
    """The (angles × bins) linear-binned histograms of the projections.

    Compiled: in numpy this is five (points × angles) temporaries and two
    bincounts, and a 1081-beam laser's model holds thousands of points
    (18 ms a call, twice per standard image). Each bin sums its weights in
    point order, the two halves (1 − f into k, f into k + 1) apart and then
    added, exactly as two bincounts do, so the result is bit-identical."""
    n, m = pts.shape[0], cos_a.shape[0]
    lo = np.empty(m)
    top = 0
    for a in range(m):
        c, s = cos_a[a], sin_a[a]
        x_min, x_max = np.inf, -np.inf
        for i in range(n):
            x = pts[i, 0] * c - pts[i, 1] * s
            x_min = min(x_min, x)
            x_max = max(x_max, x)
        lo[a] = x_min
        # (x − x_min) / bin_m is monotone in x, so the top bin is the farthest point's.
        top = max(top, int(math.floor((x_max - x_min) / bin_m)))
    nb = top + 2
    low = np.zeros((m, nb))
    high = np.zeros((m, nb))
    for a in range(m):
        c, s = cos_a[a], sin_a[a]
        for i in range(n):
            u = (pts[i, 0] * c - pts[i, 1] * s - lo[a]) / bin_m
            k = int(math.floor(u))
            f = u - k
            low[a, k] += 1.0 - f
            high[a, k + 1] += f
    return low + high


def primary_axis_rotation(points: np.ndarray, bin_m: float) -> float:
    """The rotation θ ∈ [0, π) that minimises the x-projection entropy."""
    coarse = np.deg2rad(np.arange(0.0, 180.0, COARSE_STEP_DEG))
    best = coarse[int(np.argmin(projection_entropy(points, coarse, bin_m)))]
    half = math.radians(COARSE_STEP_DEG)
    fine = best + np.arange(-half, half + 1e-12, math.radians(FINE_STEP_DEG))
    theta = fine[int(np.argmin(projection_entropy(points, fine, bin_m)))]
    return float(theta % math.pi)


# --------------------------------------------------- minimum enclosing circle
# Welzl's loops run over the few hull vertices, one point at a time: plain
# floats are several times faster there than numpy calls on tiny slices.
def _circle_two(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float, float]:
    return 0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * math.hypot(a[0] - b[0], a[1] - b[1])


def _circle_three(a, b, c) -> tuple[float, float, float]:
    """Circumcircle; for (nearly) collinear points, the circle on the farthest pair."""
    bx, by = b[0] - a[0], b[1] - a[1]
    cx, cy = c[0] - a[0], c[1] - a[1]
    d = 2.0 * (bx * cy - by * cx)
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    if abs(d) <= 1e-12 * max(max(b2, c2), 1e-300):
        return max((_circle_two(a, b), _circle_two(a, c), _circle_two(b, c)), key=lambda cr: cr[2])
    ux = (cy * b2 - by * c2) / d
    uy = (bx * c2 - cx * b2) / d
    return a[0] + ux, a[1] + uy, math.hypot(ux, uy)


def _next_outside(p: list, start: int, stop: int, circle: tuple[float, float, float]) -> int:
    """Index of the first point in p[start:stop] outside the circle, else stop."""
    cx, cy, r = circle
    limit = r * (1.0 + 1e-9) + 1e-12
    for k in range(start, stop):
        x, y = p[k]
        if math.hypot(x - cx, y - cy) > limit:
            return k
    return stop


def minimum_enclosing_circle(points: np.ndarray, *, on_hull: bool = False) -> tuple[np.ndarray, float]:
    """Centre and radius of the smallest circle containing every point.

    Only convex-hull vertices can lie on that circle, so the hull is taken
    first. Then Welzl's incremental algorithm (in its iterative, move-free
    form): scan the points in random order; whenever one falls outside the
    current circle it must lie on the boundary of the circle of the points
    seen so far, so rebuild that circle with it fixed on the boundary (and,
    one level down, with two points fixed; three fix a circle). In expected
    linear time; the shuffle uses a fixed seed so results are reproducible.
    ``on_hull``: the points are already the convex-hull vertices.
    """
    p = as_points(points, "points")
    if len(p) == 0:
        raise ValueError("points: the minimum enclosing circle of no points is undefined")
    if len(p) > 3 and not on_hull:
        try:
            p = p[ConvexHull(p).vertices]
        except QhullError:
            # Collinear (or all equal): the circle on the two extreme points.
            axis = p[int(np.argmax(np.hypot(*(p - p[0]).T)))] - p[0]
            s = p @ axis
            cx, cy, r = _circle_two(tuple(p[int(np.argmin(s))]), tuple(p[int(np.argmax(s))]))
            return np.array([cx, cy]), float(r)
    elif len(p) <= 3:
        p = np.unique(p, axis=0)
    if len(p) == 1:
        return p[0].copy(), 0.0
    pts = [(float(x), float(y)) for x, y in p[np.random.default_rng(0).permutation(len(p))]]
    n = len(pts)
    circle = (pts[0][0], pts[0][1], 0.0)
    i = _next_outside(pts, 1, n, circle)
    while i < n:
        circle = (pts[i][0], pts[i][1], 0.0)
        j = _next_outside(pts, 0, i, circle)
        while j < i:
            circle = _circle_two(pts[i], pts[j])
            k = _next_outside(pts, 0, j, circle)
            while k < j:
                circle = _circle_three(pts[i], pts[j], pts[k])
                k = _next_outside(pts, k + 1, j, circle)
            j = _next_outside(pts, j + 1, i, circle)
        i = _next_outside(pts, i + 1, n, circle)
    return np.array(circle[:2], dtype=np.float64), float(circle[2])


# ------------------------------------------------------------ the image type
@dataclass(frozen=True, eq=False)
class StandardImage:
    """A shape model in its canonical frame.

    A map-frame point p maps to ``R(rotation_rad) @ p + translation``;
    ``radius_m`` is the radius of the minimum enclosing circle, now centred
    at the origin. ``snapshots`` are read-only (n_i, 2) arrays.
    """

    snapshots: tuple[np.ndarray, ...]
    rotation_rad: float
    translation: np.ndarray
    radius_m: float

    def __post_init__(self) -> None:
        if not self.snapshots:
            raise ValueError("StandardImage: needs at least one snapshot")
        snaps = tuple(readonly(as_points(s, f"snapshots[{k}]")) for k, s in enumerate(self.snapshots))
        for k, s in enumerate(snaps):
            if len(s) == 0:
                raise ValueError(f"StandardImage: snapshots[{k}] has no points")
        object.__setattr__(self, "snapshots", snaps)
        t = np.asarray(self.translation, dtype=np.float64).reshape(-1)
        if t.shape != (2,):
            raise ValueError(f"StandardImage: translation must have 2 entries, got {t.shape}")
        object.__setattr__(self, "translation", readonly(t))

    def points(self) -> np.ndarray:
        return np.concatenate(self.snapshots)

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        return as_points(points, "points") @ _rotation(self.rotation_rad).T + self.translation

    def to_map(self, points: np.ndarray) -> np.ndarray:
        return (as_points(points, "points") - self.translation) @ _rotation(self.rotation_rad)

    def flipped(self) -> StandardImage:
        """The same image turned by 180° about the origin (the other canonical choice)."""
        theta = (self.rotation_rad + 2.0 * math.pi) % (2.0 * math.pi) - math.pi
        return StandardImage(tuple(-s for s in self.snapshots), float(theta), -self.translation, self.radius_m)

    def to_json(self, decimals: int = 5) -> dict:
        return {
            "rotation_rad": round(self.rotation_rad, 9),
            "translation": [round(float(v), decimals) for v in self.translation],
            "radius_m": round(self.radius_m, decimals),
            "snapshots": [np.round(s, decimals).tolist() for s in self.snapshots],
        }


def standard_shape_image(model_snapshots: Sequence[np.ndarray], entropy_bins_m: float = 0.05) -> StandardImage:
    """Put a shape model's snapshots (map frame) into the canonical frame.

    See the module docstring for the three steps and the 180° rule.
    """
    if len(model_snapshots) == 0:
        raise ValueError("standard_shape_image: the shape model has no snapshots")
    snaps = [as_points(s, f"model_snapshots[{k}]") for k, s in enumerate(model_snapshots)]
    for k, s in enumerate(snaps):
        if len(s) == 0:
            raise ValueError(f"standard_shape_image: model_snapshots[{k}] has no points")
    allp = np.concatenate(snaps)
    theta = primary_axis_rotation(allp, entropy_bins_m)
    rot = _rotation(theta)
    centre, radius = minimum_enclosing_circle(allp @ rot.T)
    t = -centre
    canon = allp @ rot.T + t
    tol = 1e-9 * max(radius, 1e-9)
    my, mx = canon[:, 1].mean(), canon[:, 0].mean()
    if my < -tol or (abs(my) <= tol and mx < -tol):
        # A half turn about the origin: R(θ + π) p + (−t) = −(R(θ) p + t).
        theta, rot, t = theta + math.pi, -rot, -t
    theta = (theta + math.pi) % (2.0 * math.pi) - math.pi
    return StandardImage(tuple(s @ rot.T + t for s in snaps), float(theta), t, radius)
