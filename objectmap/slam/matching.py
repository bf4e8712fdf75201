"""Scan matching: where was the laser, given a reference map of points?

Both the SLAM front end (scan → local map of recent keyframes) and the loop
closer (keyframe → older submap, wide window) ask the same question: given
scan points ``p_i`` in the sensor frame, a reference point cloud in the map
frame and a guess, find the sensor pose ``T = (x, y, θ)`` that puts
``T(p_i) = R(θ) p_i + t`` onto the reference. Two matchers answer it through
one contract, :class:`ScanMatcher`, chosen by name from :data:`MATCHERS`.

Correlative search (:class:`CorrelativeMatcher`, Olson 2009)
    The reference is rasterised once into a *likelihood field*
    ``L(c) = exp(−d(c)² / 2σ²)``, ``d`` the distance from cell ``c`` to the
    nearest reference point. The score of a pose is ``Σ_i L(T(p_i))``, a
    smoothed count of scan points that land on the map. It is evaluated at
    every rotation step and every fine-cell translation of the window, but
    not one by one: a pyramid of tables ``L_b(c) = max over the b×b block of
    cells starting at c of L`` gives, for a whole b×b block of translations,
    an *upper bound* of the score at any of them (each point takes its best
    cell in the block independently). Best-first branch and bound over those
    blocks then only descends into blocks whose bound beats the best exact
    score found, so the result equals the exhaustive search. The best cell is
    refined to sub-cell precision by point-to-line ICP.

Point-to-line ICP (:class:`IcpMatcher`, and the refinement above)
    Each scan point ``q_i = T(p_i)`` is paired with its nearest reference point
    ``m_i`` (a KD-tree), whose normal ``n_i`` comes from PCA of its
    neighbours. The residual ``r_i = n_iᵀ (q_i − m_i)`` is the distance to the
    local wall, which — unlike the distance to the point — does not pull the
    scan towards where the (thinned) reference happens to have samples. With
    ``J_i = ∂r_i/∂(x, y, θ) = [n_x, n_y, n_iᵀ R(θ + π/2) p_i]`` a
    Gauss–Newton step solves ``(JᵀWJ) δ = −JᵀW r``; W holds Huber weights so
    outliers (people, clutter) pull linearly, not quadratically.

Covariance
    Around the optimum the cost is ``½ Σ w_i r_i² / σ²`` with σ the range noise
    (``point_sigma_m``), so the Laplace approximation gives
    ``Σ = (JᵀWJ / σ²)⁻¹``. Along a direction the geometry cannot see (the axis
    of a corridor) JᵀWJ has a near-zero eigenvalue and Σ blows up; the search
    window ``w`` acts as a weak prior (``1/w²`` added to the information), so
    that variance stays finite and at most ``w²``. A correlative match whose
    score surface has a second mode (the best pose outside the peak scoring
    almost as well) adds the spread of that two-mode mixture, ``ω(1 − ω) ΔΔᵀ``.

Success
    A match succeeds when enough points remain after thinning, the inlier
    fraction (:attr:`MatchResult.score`) reaches ``min_score``, and the fit is
    well conditioned: the weakest direction of JᵀWJ (θ scaled by the scan's
    radius of gyration so all three axes are in metres) must carry the
    information of at least :data:`MIN_INFORMATION` perfectly aligned points.
    A single wall, a corridor or an empty map fail instead of answering
    confidently.

Costs: ``prepare`` stamps the field point by point, O(M), and derives the
pyramid levels from it, O(raster area), where the raster is the local map's
bounding box plus a rim, bounded by the sensor's range and the number of
keyframes; ``match`` is O(N · nodes explored). Neither grows with the log.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np
from scipy.spatial import cKDTree

from objectmap.config import MatcherConfig
from objectmap.slam import kernels
from objectmap.types import Pose, wrap_angle

__all__ = [
    "MATCHERS",
    "MIN_INFORMATION",
    "MIN_SCAN_POINTS",
    "CorrelativeMatcher",
    "CorrelativeReference",
    "CorrelativeSearch",
    "IcpMatcher",
    "MatchResult",
    "ReferenceMap",
    "ScanMatcher",
    "make_matcher",
    "voxel_downsample",
]

MIN_SCAN_POINTS = 10
"""A scan with fewer points than this after thinning is not matched at all.
Sparse logs have open-space scans of 15 points (edmonton; seed 1: heading
drift 5.7° -> 3.1° over 340 steps when they match), and the annotated bag
two of 15 and 18 that, unmatched, left SLAM to the motion model (people
MOTA -6.8 % -> -17.3 %). On a narrow laser with dropouts such scans are
mostly a person's legs: Slam never searches them wide (see
``_WIDE_SEARCH_MIN_POINTS`` in mapping.py; simulated ``follow``: ATE
1.39 m with the wide search, 0.35 m without it, 0.12 m not matching them)."""

MIN_INFORMATION = 8.0
"""Smallest eigenvalue of the (θ-scaled) information JᵀWJ a successful match
needs: the weakest direction must be pinned as well as by this many points
whose normals lie exactly along it."""

MAX_GRID_CELLS = 64_000_000
"""Refuse to rasterise references whose bounding box would need more cells
(e.g. 200 m × 200 m at 2.5 cm): that is a caller passing a whole map."""

# A pose whose likelihood-field score is below this fraction of a perfect fit
# (every point on a wall) is never a match: min_score needs far more.
_SEARCH_FLOOR_FRACTION = 0.15
COVARIANCE_INFLATION = 4.0  # MatchResult.graph_covariance: fit covariances are optimistic
_QUANT = 255  # likelihood tables are uint8: 4× less memory and cache than float32
_FIELD_CUTOFF_SIGMAS = 3.0  # beyond 3σ the field is 0 (exp(−4.5) ≈ 1 %)
_NORMAL_NEIGHBOURS = 8  # PCA over the nearest 8 reference points …
_NORMAL_RADIUS_M = 1.0  # … within 1 m: far walls are sampled sparsely, not curved
_PLANAR_EIGEN_RATIO = 0.15  # λ_min/λ_max below this: the neighbourhood is a line
_FILL_MAX_HALF_M = 0.5  # the field is filled along a wall at most this far from a return (a 1 m gap)
_HUBER_SIGMAS = 1.5
_STEP_TOL = np.array([1e-4, 1e-4, 1e-5])  # ICP has converged when a step is below this (m, m, rad) …
_STEP_TOL_SD = 0.1  # … or below this fraction of the fit's standard deviations
_TOP_BLOCKS_PER_AXIS = 4  # the branch-and-bound starts from ≤ 4×4 blocks per rotation
_BNB_BATCH = 24  # nodes expanded per branch-and-bound round at least (vectorisation vs. waste) …
_BNB_POOL_SHARE = 8  # … and at least 1/8 of the open nodes: wide windows open thousands, and per-round overhead dominates
# (an ACES scan's 2.5 m × 45° window: 1.4 s at 24 nodes per round, about 0.5 s with the pool share)
_RUNNER_UP_TEMPERATURE = 0.02  # a mode explaining 2 % fewer points weighs e⁻¹ as much
_MAX_RUNNER_UP_WEIGHT_LOG = 7.0  # modes weighing < e⁻⁷ are not searched for
_WEAK_AXIS_COSINE = 0.7  # an axis this much in the weakest direction of the information is the blind one


# ---------------------------------------------------------------- results
@dataclass(frozen=True)
class MatchResult:
    """The outcome of one match.

    ``pose`` is the sensor pose in the reference (map) frame; ``covariance``
    its (3, 3) covariance over (x [m], y [m], θ [rad]) in the *map* axes
    (see :meth:`covariance_local` for the pose's own axes, where GTSAM's
    Pose2 noise lives). ``score`` is the fraction of thinned scan points
    within the inlier distance, ``max(2 fine cells, 2 point_sigma_m)``, of
    the reference's walls after the fit. ``iterations`` counts ICP
    iterations; ``reason`` says why a failed match failed.
    """

    pose: Pose
    covariance: np.ndarray
    score: float
    success: bool
    iterations: int
    reason: str = ""
    degenerate: bool = False  # aligned (score passed) but some direction is unconstrained
    information: np.ndarray | None = None  # JᵀWJ of the fit alone (map axes, no window prior), for fusing with a prior
    window_edge: tuple[bool, bool, bool] = (False, False, False)  # per axis (x, y, θ): the search's optimum lay on the window's border

    def __post_init__(self) -> None:
        cov = np.array(self.covariance, dtype=np.float64).reshape(3, 3)
        cov.flags.writeable = False
        object.__setattr__(self, "covariance", cov)
        if self.information is not None:
            info = np.array(self.information, dtype=np.float64).reshape(3, 3)
            info.flags.writeable = False
            object.__setattr__(self, "information", info)

    @property
    def at_window_edge(self) -> bool:
        """The optimum lay on the window's border: the truth may lie beyond it."""
        return any(self.window_edge)

    def edge_on_pinned_axes(self) -> bool:
        """On the window's border along an axis the scan pins. Along the
        axis a degenerate match cannot see (a corridor's), the optimum lies
        anywhere, the border included, and says nothing."""
        if not (self.degenerate and self.information is not None):
            return self.at_window_edge
        _, vectors = np.linalg.eigh(self.information)
        return bool(np.any(np.asarray(self.window_edge) & (np.abs(vectors[:, 0]) < _WEAK_AXIS_COSINE)))

    def fused_with(self, prior: Pose, prior_covariance: np.ndarray) -> Pose:
        """The pose that weighs this match against a prior by their
        information: ``x = g + (I_m + Σ_g⁻¹)⁻¹ I_m (m − g)``.

        Along directions the scan pins, the match wins; along those it
        cannot see (a corridor's axis, open space) the prior keeps the pose,
        instead of wherever the search window happened to let it slide."""
        if self.information is None:
            return self.pose
        g = prior.as_array()
        d = self.pose.as_array() - g
        d[2] = float(wrap_angle(d[2]))
        gain = np.linalg.solve(self.information + np.linalg.inv(prior_covariance), self.information)
        x = g + gain @ d
        return Pose(float(x[0]), float(x[1]), float(wrap_angle(x[2])))

    def covariance_local(self) -> np.ndarray:
        """The covariance in the pose's own axes: ``A Σ Aᵀ`` with
        ``A = diag(R(θ)ᵀ, 1)`` (a small map-frame shift ``δt`` is the
        body-frame shift ``R(θ)ᵀ δt``)."""
        c, s = math.cos(self.pose.theta), math.sin(self.pose.theta)
        a = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        return a @ self.covariance @ a.T

    def graph_covariance(self, min_xy_sigma_m: float, min_theta_sigma_rad: float) -> np.ndarray:
        """The covariance a pose-graph factor should carry: in the pose's own
        axes, inflated by :data:`COVARIANCE_INFLATION` and floored. A fit's
        curvature is optimistic (thinned points are correlated, maps are
        discretised), so the graph must not trust it more than the sensor."""
        cov = self.covariance_local()
        cov = 0.5 * (cov + cov.T) * COVARIANCE_INFLATION
        return cov + np.diag([min_xy_sigma_m**2, min_xy_sigma_m**2, min_theta_sigma_rad**2])


@dataclass(frozen=True)
class CorrelativeSearch:
    """The discrete optimum of a correlative search, before refinement.

    ``score`` is ``Σ_i L(T(p_i))`` at the best pose (in points, each worth at
    most 1), ``runner_up`` the best pose outside the peak around it (None if
    no other pose comes within ``e⁻⁷`` of it in mixture weight), and
    ``nodes`` how many (rotation, translation block) nodes were scored."""

    pose: Pose
    score: float
    runner_up: Pose | None
    runner_up_score: float
    num_points: int
    nodes: int


# ------------------------------------------------------------- utilities
def _as_points(points, what: str) -> np.ndarray:
    a = np.asarray(points, dtype=np.float64)
    if a.size == 0:
        return np.empty((0, 2))
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{what} must be an (N, 2) array of x, y in metres, got shape {a.shape}")
    if not np.isfinite(a).all():
        bad = int((~np.isfinite(a).all(axis=1)).sum())
        raise ValueError(f"{what} has {bad} row(s) with NaN or infinite coordinates")
    return a


def _positive(value: float, what: str) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{what} must be a positive number, got {value!r}")
    return value


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied ``voxel_m`` square: the centroid of the points in it.

    Thinning equalises the weight of near walls (dense returns) and far ones
    (sparse), and bounds the cost of matching. Output is ordered by voxel."""
    pts = _as_points(points, "points")
    voxel_m = _positive(voxel_m, "voxel_m")
    if len(pts) == 0:
        return pts
    keys = np.floor(pts / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span_y = int(keys[:, 1].max()) + 1
    if (int(keys[:, 0].max()) + 1) * span_y < 2**62:
        _, inverse, counts = np.unique(keys[:, 0] * span_y + keys[:, 1], return_inverse=True, return_counts=True)
    else:  # absurdly wide spans: slower row-wise unique, no overflow
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.empty((len(counts), 2))
    out[:, 0] = np.bincount(inverse, weights=pts[:, 0], minlength=len(counts)) / counts
    out[:, 1] = np.bincount(inverse, weights=pts[:, 1], minlength=len(counts)) / counts
    return out


def _estimate_normals(points: np.ndarray, tree: cKDTree, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normals and a 'lies on a line' flag from PCA of each point's
    neighbours, and the distances to the two nearest of them (inf beyond
    ``radius``), which the field's fill along walls needs too.

    For the 2×2 neighbourhood covariance ``C`` the principal axis is at angle
    ``φ = ½ atan2(2 c_xy, c_xx − c_yy)``; the normal is perpendicular to it.
    The eigenvalues ``½ (tr C ± √((c_xx − c_yy)² + 4 c_xy²))`` say how line-like
    the neighbourhood is: corners and clutter are not, and get point-to-point
    residuals instead."""
    m = len(points)
    k = min(_NORMAL_NEIGHBOURS, m)
    dist, idx = tree.query(points, k=k, distance_upper_bound=radius)
    dist, idx = dist.reshape(m, k), idx.reshape(m, k)
    w = np.isfinite(dist).astype(np.float64)
    nb = points[np.where(idx < m, idx, 0)]  # (M, k, 2)
    cnt = w.sum(axis=1)
    mean = (nb * w[..., None]).sum(axis=1) / cnt[:, None]
    c = (nb - mean[:, None, :]) * w[..., None]
    cxx = (c[..., 0] ** 2).sum(axis=1) / cnt
    cyy = (c[..., 1] ** 2).sum(axis=1) / cnt
    cxy = (c[..., 0] * c[..., 1]).sum(axis=1) / cnt
    phi = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    normals = np.column_stack((-np.sin(phi), np.cos(phi)))
    half_tr = 0.5 * (cxx + cyy)
    root = np.sqrt((0.5 * (cxx - cyy)) ** 2 + cxy**2)
    lam_max, lam_min = half_tr + root, half_tr - root
    planar = (cnt >= 4) & (lam_max > 0) & (lam_min <= _PLANAR_EIGEN_RATIO * lam_max)
    spacing = dist[:, 1:3] if k >= 3 else np.full((m, 2), np.inf)
    return normals, planar, spacing


# ------------------------------------------------------------- references
class ReferenceMap:
    """A reference prepared once and matched many times: the thinned points,
    a KD-tree over them and their normals. Read-only after construction."""

    def __init__(self, points: np.ndarray, voxel_m: float) -> None:
        pts = voxel_downsample(points, voxel_m)
        pts.flags.writeable = False
        self.voxel_m = float(voxel_m)
        self.points = pts
        self.tree = cKDTree(pts) if len(pts) else None
        if len(pts):
            normals, planar, spacing = _estimate_normals(pts, self.tree, max(_NORMAL_RADIUS_M, 4.0 * voxel_m))
        else:
            normals, planar, spacing = np.empty((0, 2)), np.empty(0, dtype=bool), np.empty((0, 2))
        normals.flags.writeable = False
        planar.flags.writeable = False
        self.normals = normals
        self.planar = planar
        self._spacing = spacing  # distances to the two nearest neighbours (for the field's fill)

    @property
    def size(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.size} points, voxel {self.voxel_m} m)"


def _block_max(flat: np.ndarray, shape: tuple[int, int], count: int, stride: int = 1) -> np.ndarray:
    """``out(c) = max over i, j < count of t(c + stride·(i, j))`` for a flat
    raster ``t`` of ``shape`` (plus its trailing zero cell); cells beyond the
    raster count as zero. With ``stride = 1`` this is the max over the
    ``count × count`` block starting at ``c``. Separable: rows, then columns,
    the columns straight into the result (a level of an outdoor local map is
    tens of millions of cells: no copy more than needed)."""
    sy, sx = shape
    t = flat[:-1].reshape(sy, sx)
    rows = t.copy()
    for i in range(1, count):
        k = i * stride
        if k < sx:
            np.maximum(rows[:, :-k], t[:, k:], out=rows[:, :-k])
    res = np.empty(sy * sx + 1, dtype=flat.dtype)
    res[-1] = 0
    out = res[:-1].reshape(sy, sx)
    out[:] = rows
    for i in range(1, count):
        k = i * stride
        if k < sy:
            np.maximum(out[:-k, :], rows[k:, :], out=out[:-k, :])
    res.flags.writeable = False
    return res


def _fill_along_walls(points: np.ndarray, normals: np.ndarray, planar: np.ndarray, spacing: np.ndarray, step_m: float) -> np.ndarray:
    """Points every ``step_m`` along each line-like reference point's wall,
    half-way to its neighbours (at most :data:`_FILL_MAX_HALF_M`).

    A far wall is sampled a beam spacing apart (1° at 30 m: 0.5 m), and a
    field stamped from its returns alone is a row of dots a few centimetres
    wide: a scan point on the wall between two of them scores nothing, even
    at the true pose, and an outdoor scan of far returns never reaches the
    search's floor. Filling along the wall (never across it) keeps the
    field as sharp as before in the direction that locates the scan."""
    idx = np.flatnonzero(planar)
    if len(idx) == 0 or len(points) < 3:
        return np.empty((0, 2))
    d = spacing[idx]  # nearest and second-nearest neighbour
    half = np.minimum(np.minimum(0.5 * d[:, 1], d[:, 0]), _FILL_MAX_HALF_M)
    keep = np.isfinite(half) & (half > step_m)
    idx, half = idx[keep], half[keep]
    if len(idx) == 0:
        return np.empty((0, 2))
    n = np.ceil(half / step_m).astype(np.int64)  # sub-points per side
    owner = np.repeat(np.arange(len(idx)), 2 * n)
    start = np.repeat(np.cumsum(2 * n) - 2 * n, 2 * n)
    k = np.arange(len(owner)) - start  # 0 .. 2n-1 within each owner
    nn = n[owner]
    offset = np.where(k < nn, -(k + 1), k - nn + 1) * (half[owner] / nn)
    tangent = np.column_stack((normals[idx, 1], -normals[idx, 0]))
    return points[idx][owner] + tangent[owner] * offset[:, None]


def _top_level(span_cells: int, coarse_cells: int) -> int:
    """The pyramid level whose blocks tile a ``span_cells`` window in at most
    :data:`_TOP_BLOCKS_PER_AXIS` per axis (never below the coarse level 1)."""
    level = 1
    while math.ceil(span_cells / (coarse_cells << (level - 1))) > _TOP_BLOCKS_PER_AXIS:
        level += 1
    return level


class CorrelativeReference(ReferenceMap):
    """A :class:`ReferenceMap` plus the likelihood-field pyramid of the
    correlative search.

    Level 0 is the field ``L`` at ``fine_resolution_m``; level 1 holds, at every
    fine cell ``c``, the maximum of ``L`` over the ``s × s`` block starting at
    ``c`` (``s`` = coarse / fine resolution); each further level doubles the
    block (``L_2b(c) = max(L_b(c), L_b(c + b·e_x), L_b(c + b·e_y), L_b(c + b·(1,1)))``).
    Tables stay at fine resolution so that a block of translations starting
    at any fine offset has an exact bound. Levels above 1 are built the first
    time a search window needs them, then kept.

    The raster is the reference's bounding box plus a zero rim wide enough
    that, for windows up to ``fast_window_m``, every scan point either stays
    on the raster at all offsets or misses the field at all of them — so the
    search needs no bounds checks. Wider windows clip indices instead.
    """

    def __init__(
        self,
        points: np.ndarray,
        voxel_m: float,
        fine_resolution_m: float,
        coarse_resolution_m: float,
        sigma_m: float,
        fast_window_m: float,
    ) -> None:
        super().__init__(points, voxel_m)
        self.resolution_m = float(fine_resolution_m)
        self.sigma_m = float(sigma_m)
        self.coarse_cells = max(1, round(coarse_resolution_m / fine_resolution_m))
        self.shape = (0, 0)
        self.origin = np.zeros(2)
        self._tables: list[np.ndarray] = []
        self._blocks: list[int] = []
        w = math.ceil(fast_window_m / self.resolution_m - 1e-9)
        top = self.coarse_cells << (_top_level(2 * w + 1, self.coarse_cells) - 1)
        self.pad_cells = 2 * w + top + 1
        if self.size == 0:
            return
        # The field is drawn from the reference thinned at the fine resolution
        # (not the coarser matching voxel) so its ridges follow the walls.
        field_pts = voxel_downsample(points, min(voxel_m, fine_resolution_m))
        gaps = _fill_along_walls(self.points, self.normals, self.planar, self._spacing, fine_resolution_m)
        if len(gaps):
            field_pts = np.concatenate((field_pts, gaps))
        res = self.resolution_m
        cutoff = _FIELD_CUTOFF_SIGMAS * self.sigma_m
        self._radius = math.ceil(cutoff / res + 0.5)  # cells whose centre can lie within the cutoff
        margin = self._radius + self.coarse_cells + 2 + self.pad_cells
        lo = np.floor(field_pts.min(axis=0) / res) - margin
        hi = np.floor(field_pts.max(axis=0) / res) + margin + 1
        sx, sy = int(hi[0] - lo[0]), int(hi[1] - lo[1])
        if sx * sy > MAX_GRID_CELLS:
            raise ValueError(
                f"reference spans {sx * res:.0f} m × {sy * res:.0f} m, {sx * sy:,} cells at "
                f"fine_resolution_m={res}; more than {MAX_GRID_CELLS:,}: pass a local map, not a whole map"
            )
        self.origin = lo * res
        self.shape = (sy, sx)
        fine = self._stamp(field_pts, cutoff)
        self._tables = [fine, _block_max(fine, self.shape, self.coarse_cells)]
        self._blocks = [1, self.coarse_cells]

    def _stamp(self, pts: np.ndarray, cutoff: float) -> np.ndarray:
        """Rasterise ``L(c) = max over points of exp(−d²/2σ²)``, ``d`` the distance
        from the point to the centre of cell ``c``.

        The Gaussian factorises, ``exp(−(d_x² + d_y²)/2σ²) = g(d_x) g(d_y)``, so
        each point's stamp is the outer product of two short vectors (cut off
        at 3σ per axis), written by a compiled scatter-max
        (:func:`objectmap.slam.kernels.stamp_max`). Each point writes only
        its own neighbourhood at its exact sub-cell position, so this is O(M);
        a distance transform of the rasterised points would be O(area) and
        snap every point to its cell's centre."""
        res, (sy, sx) = self.resolution_m, self.shape
        table = np.zeros(sx * sy + 1, dtype=np.uint8)  # + one never-written zero cell
        rel = np.ascontiguousarray((pts - self.origin) / res, dtype=np.float32)  # in cells
        scale = -0.5 * (res / self.sigma_m) ** 2
        kernels.stamp_max(table, rel, self._radius, sx, scale, cutoff / res, float(_QUANT))
        table.flags.writeable = False
        return table

    def table(self, level: int) -> tuple[np.ndarray, int]:
        """The flat uint8 table of pyramid ``level`` and its block size in cells."""
        while len(self._tables) <= level:
            b = self._blocks[-1]
            # max over a 2b block = max over the 2×2 b-blocks at offsets {0, b}²
            self._tables.append(_block_max(self._tables[-1], self.shape, 2, stride=b))
            self._blocks.append(2 * b)
        return self._tables[level], self._blocks[level]

    def block(self, level: int) -> int:
        """Block size (fine cells per side) of pyramid ``level``."""
        return 1 if level == 0 else self.coarse_cells << (level - 1)

    def likelihood(self, points_world: np.ndarray) -> np.ndarray:
        """The fine likelihood field ``L`` (in [0, 1]) at world-frame points."""
        pts = _as_points(points_world, "points_world")
        if self.size == 0:
            return np.zeros(len(pts))
        sy, sx = self.shape
        c = np.floor((pts - self.origin) / self.resolution_m).astype(np.int64)
        inside = (c[:, 0] >= 0) & (c[:, 0] < sx) & (c[:, 1] >= 0) & (c[:, 1] < sy)
        flat = np.where(inside, c[:, 1] * sx + c[:, 0], sx * sy)
        return self._tables[0][flat] / _QUANT


# --------------------------------------------------------------- matchers
@runtime_checkable
class ScanMatcher(Protocol):
    """What SLAM and the loop closer call; pick one with :func:`make_matcher`."""

    name: str

    def prepare(self, points: np.ndarray) -> ReferenceMap:
        """Build the reference from (M, 2) map-frame points (thinned here)."""
        ...

    def match(
        self,
        points: np.ndarray,
        reference: ReferenceMap,
        initial: Pose,
        *,
        search_xy_m: float | None = None,
        search_theta_deg: float | None = None,
        max_nodes: int | None = None,
        max_search_points: int | None = None,
    ) -> MatchResult:
        """Estimate the sensor pose of (N, 2) sensor-frame ``points`` in the reference frame
        (``max_nodes``: the search's node budget, default ``max_search_nodes``;
        ``max_search_points``: the search scores an even subsample of this many
        points, the refinement uses them all)."""
        ...


@dataclass(frozen=True)
class _Window:
    xy_m: float
    theta_rad: float

    def prior_information(self) -> np.ndarray:
        """The information of a Gaussian as wide as the search window. Added
        to JᵀWJ it bounds the variance of directions the geometry cannot see
        by the window itself, and barely moves well-constrained fits."""
        return np.diag([1.0 / self.xy_m**2, 1.0 / self.xy_m**2, 1.0 / self.theta_rad**2])


@dataclass(frozen=True)
class _Pairs:
    """Scan points ``q`` under a pose, their rotated sensor-frame coordinates
    ``R(θ)p = (rx, ry)``, and the nearest reference point ``j`` at ``dist``
    (``j == size``, ``dist == inf`` where none was within the search radius)."""

    q: np.ndarray
    rx: np.ndarray
    ry: np.ndarray
    dist: np.ndarray
    j: np.ndarray


@dataclass(frozen=True)
class _Fit:
    pose: np.ndarray  # (x, y, θ)
    information: np.ndarray  # JᵀWJ at the pose, in σ⁻² (residuals are divided by σ)
    iterations: int
    pairs: _Pairs  # the pairing at ``pose``, searched wide enough for the score


class _MatcherBase:
    """Shared input checks, point-to-line ICP and the verdict; subclasses
    provide ``prepare`` and ``match``."""

    name: ClassVar[str] = ""

    def __init__(self, cfg: MatcherConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else MatcherConfig(name=self.name)
        c = self.cfg
        # An inlier lies within about two fine cells of a wall (or 2σ of
        # range noise when that is larger). Walls are measured point-to-line,
        # so the spacing of the thinned reference along a wall does not count.
        self.inlier_m = max(2.0 * c.fine_resolution_m, 2.0 * c.point_sigma_m)
        # Correspondences at the optimum are never farther apart than noise + half a voxel.
        self.gate_floor_m = min(c.icp_max_correspondence_m, 3.0 * c.point_sigma_m + 0.5 * c.voxel_m)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.cfg!r})"

    # ------------------------------------------------------------ inputs
    def _window(self, search_xy_m: float | None, search_theta_deg: float | None) -> _Window:
        xy = _positive(self.cfg.search_xy_m if search_xy_m is None else search_xy_m, "search_xy_m")
        th = _positive(self.cfg.search_theta_deg if search_theta_deg is None else search_theta_deg, "search_theta_deg")
        if th > 180.0:
            raise ValueError(f"search_theta_deg must be at most 180, got {th}")
        return _Window(xy, math.radians(th))

    def _precheck(self, points, reference, initial: Pose, window: _Window) -> tuple[np.ndarray, MatchResult | None]:
        """Thin the scan; an early failure when there is nothing to match."""
        if not isinstance(reference, ReferenceMap):
            raise TypeError(f"reference must come from {type(self).__name__}.prepare(), got {type(reference).__name__}")
        if not isinstance(initial, Pose):
            raise TypeError(f"initial must be a Pose, got {type(initial).__name__}")
        pts = voxel_downsample(_as_points(points, "scan points"), self.cfg.voxel_m)
        reason = ""
        if reference.size == 0:
            reason = "reference map is empty"
        elif len(pts) < MIN_SCAN_POINTS:
            reason = f"too few scan points: {len(pts)} after thinning to voxel_m={self.cfg.voxel_m} (need {MIN_SCAN_POINTS})"
        if not reason:
            return pts, None
        return pts, MatchResult(initial, np.linalg.inv(window.prior_information()), 0.0, False, 0, reason)

    # ---------------------------------------------------------- ICP core
    def _pair(self, ref: ReferenceMap, pts: np.ndarray, pose: np.ndarray, radius: float) -> _Pairs:
        """Each scan point under ``pose`` and its nearest reference point within ``radius``."""
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        rx = c * pts[:, 0] - s * pts[:, 1]  # R(θ) p
        ry = s * pts[:, 0] + c * pts[:, 1]
        q = np.column_stack((rx + x, ry + y))
        dist, j = ref.tree.query(q, distance_upper_bound=radius)
        return _Pairs(q, rx, ry, dist, j)

    def _rows(self, ref: ReferenceMap, pairs: _Pairs, gate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Residuals (in units of σ), their Jacobian rows and Huber weights of
        the pairs closer than ``gate``.

        A scan point paired with a line-like reference neighbourhood gets the
        point-to-line residual ``nᵀe``; one paired with a corner or clutter
        gets its point-to-point distance ``|e|``, which is the same formula
        with ``n = e/|e|`` (the gradient of ``|e|``)."""
        ok = pairs.dist <= gate
        j = pairs.j[ok]
        e = pairs.q[ok] - ref.points[j]
        n = ref.normals[j].copy()
        point = ~ref.planar[j]
        if point.any():
            d = pairs.dist[ok][point]
            n[point] = np.where(d[:, None] > 1e-12, e[point] / np.maximum(d, 1e-12)[:, None], (1.0, 0.0))
        sigma = self.cfg.point_sigma_m
        res = np.einsum("ij,ij->i", n, e) / sigma
        # ∂q/∂θ = R(θ + π/2) p = (−ry, rx)
        jac = np.column_stack((n[:, 0], n[:, 1], n[:, 1] * pairs.rx[ok] - n[:, 0] * pairs.ry[ok])) / sigma
        w = np.minimum(1.0, _HUBER_SIGMAS / np.maximum(np.abs(res), 1e-12))
        return res, jac, w

    def _information(self, ref: ReferenceMap, pairs: _Pairs, gate: float) -> np.ndarray:
        _, jac, w = self._rows(ref, pairs, gate)
        return (jac * w[:, None]).T @ jac

    def _icp(self, ref: ReferenceMap, pts: np.ndarray, start: Pose, prior: Pose, window: _Window, gate: float) -> _Fit:
        """Iteratively reweighted Gauss–Newton on the point-to-line cost
        ``½ Σ ρ_Huber(r_i) + ½ ‖T − prior‖²_window``.

        The correspondence gate starts at ``gate`` and shrinks towards three
        robust standard deviations of the residuals (never below the
        noise + voxel floor), so a far start still finds its walls while the
        final fit is not pulled by whatever lies just beyond them.

        Nearest neighbours flip between reference samples, so near the optimum
        the steps stop shrinking and may alternate (a 2-cycle). ICP stops when
        a step is small against the fit's own standard deviations, or, on an
        alternating step, at the midpoint of the cycle."""
        pose = start.as_array()
        mu = prior.as_array()
        p_info = window.prior_information()
        prev_step: np.ndarray | None = None
        it = 0
        for it in range(1, self.cfg.icp_iterations + 1):
            res, jac, w = self._rows(ref, self._pair(ref, pts, pose, gate), gate)
            if len(res) < 3:
                break
            jw = jac * w[:, None]
            diff = pose - mu
            diff[2] = float(wrap_angle(diff[2]))
            cov = np.linalg.inv(jw.T @ jac + p_info)
            step = -cov @ (jw.T @ res + p_info @ diff)
            # Beyond the gate every pairing would change anyway: take a bounded step.
            norm = math.hypot(step[0], step[1])
            if norm > gate:
                step *= gate / norm
            sd = np.sqrt(np.diag(cov))
            k = len(res) // 5
            # Robust spread from the 20 % quantile of |r| (0.2533 σ for a
            # Gaussian): unlike the median it holds with most points unmatched.
            spread = float(np.partition(np.abs(res), k)[k]) / 0.2533 * self.cfg.point_sigma_m
            new_gate = max(self.gate_floor_m, min(gate, 3.0 * spread + 0.5 * self.cfg.voxel_m))
            settled = new_gate == gate
            z, z_prev = step / sd, None if prev_step is None else prev_step / sd
            if settled and z_prev is not None and np.all(np.abs(z) <= 2.0) and z @ z_prev < -0.5 * (z @ z):
                pose = pose + 0.5 * step  # a 2-cycle: its midpoint is the fixed point
                break
            pose = pose + step
            pose[2] = float(wrap_angle(pose[2]))
            if settled and np.all(np.abs(step) <= np.maximum(_STEP_TOL, _STEP_TOL_SD * sd)):
                break
            gate, prev_step = new_gate, step
        pose[2] = float(wrap_angle(pose[2]))
        # One last pairing at the answer serves the information and the score.
        pairs = self._pair(ref, pts, pose, max(gate, self.inlier_m + ref.voxel_m))
        return _Fit(pose, self._information(ref, pairs, gate), it, pairs)

    # ----------------------------------------------------------- verdict
    def _inlier_fraction(self, ref: ReferenceMap, pairs: _Pairs) -> float:
        """Fraction of points within ``inlier_m`` of the reference's walls
        (point-to-line for line-like neighbourhoods, else point-to-point);
        ``pairs`` must have been searched at least ``inlier_m + voxel`` wide."""
        ok = pairs.dist <= self.inlier_m + ref.voxel_m
        jj = pairs.j[ok]
        line = np.abs(np.einsum("ij,ij->i", ref.normals[jj], pairs.q[ok] - ref.points[jj]))
        dist = np.where(ref.planar[jj], line, pairs.dist[ok])
        return float(np.count_nonzero(dist <= self.inlier_m)) / len(pairs.q)

    def _verdict(
        self, ref: ReferenceMap, pts: np.ndarray, fit: _Fit, window: _Window, extra_cov: np.ndarray | None = None
    ) -> MatchResult:
        pose = Pose.from_array(fit.pose)
        score = self._inlier_fraction(ref, fit.pairs)
        cov = np.linalg.inv(fit.information + window.prior_information())
        if extra_cov is not None:
            cov = cov + extra_cov
        cov = 0.5 * (cov + cov.T)
        # In σ² × information each perfectly aligned point is worth 1 along its
        # normal; θ is scaled by the scan's radius of gyration so a rotation
        # counts by how far it moves the points.
        sigma = self.cfg.point_sigma_m
        rho = max(0.1, float(np.sqrt(np.mean(np.sum(pts**2, axis=1)))))
        scale = np.array([1.0, 1.0, 1.0 / rho])
        weakest = float(np.linalg.eigvalsh(sigma**2 * fit.information * np.outer(scale, scale))[0])
        reasons = []
        if score < self.cfg.min_score:
            reasons.append(f"score {score:.2f} < min_score {self.cfg.min_score:.2f}")
        if weakest < MIN_INFORMATION:
            reasons.append(
                f"degenerate geometry: the weakest direction is pinned by {weakest:.1f} equivalent points "
                f"(need {MIN_INFORMATION:g}), as for a single wall, a corridor or a featureless map"
            )
        degenerate = weakest < MIN_INFORMATION and score >= self.cfg.min_score
        return MatchResult(pose, cov, score, not reasons, fit.iterations, "; ".join(reasons), degenerate, fit.information)


class IcpMatcher(_MatcherBase):
    """Point-to-line ICP from the initial guess alone (the "no coarse search"
    ablation). It converges only from guesses inside the basin of the walls
    it sees, roughly ``icp_max_correspondence_m``. The search window only
    bounds its covariance (as a prior), it is not searched."""

    name: ClassVar[str] = "icp"

    def prepare(self, points: np.ndarray) -> ReferenceMap:
        return ReferenceMap(_as_points(points, "reference points"), self.cfg.voxel_m)

    def match(
        self,
        points: np.ndarray,
        reference: ReferenceMap,
        initial: Pose,
        *,
        search_xy_m: float | None = None,
        search_theta_deg: float | None = None,
        max_nodes: int | None = None,
        max_search_points: int | None = None,
    ) -> MatchResult:
        window = self._window(search_xy_m, search_theta_deg)
        pts, failed = self._precheck(points, reference, initial, window)
        if failed is not None:
            return failed
        fit = self._icp(reference, pts, initial, initial, window, self.cfg.icp_max_correspondence_m)
        return self._verdict(reference, pts, fit, window)


class CorrelativeMatcher(_MatcherBase):
    """Multi-resolution correlative search (exact branch and bound over the
    likelihood-field pyramid) refined by point-to-line ICP."""

    name: ClassVar[str] = "correlative"

    def __init__(self, cfg: MatcherConfig | None = None) -> None:
        super().__init__(cfg)
        c = self.cfg
        if c.coarse_resolution_m < c.fine_resolution_m:
            raise ValueError(
                f"coarse_resolution_m ({c.coarse_resolution_m}) must not be finer than "
                f"fine_resolution_m ({c.fine_resolution_m})"
            )
        # The field is as wide as the range noise, but at least a cell, so the
        # score surface is smooth from one cell to the next.
        self.field_sigma_m = max(c.point_sigma_m, c.fine_resolution_m)

    def prepare(self, points: np.ndarray) -> CorrelativeReference:
        c = self.cfg
        return CorrelativeReference(
            _as_points(points, "reference points"),
            c.voxel_m,
            c.fine_resolution_m,
            c.coarse_resolution_m,
            self.field_sigma_m,
            c.search_xy_m,
        )

    def match(
        self,
        points: np.ndarray,
        reference: ReferenceMap,
        initial: Pose,
        *,
        search_xy_m: float | None = None,
        search_theta_deg: float | None = None,
        max_nodes: int | None = None,
        max_search_points: int | None = None,
    ) -> MatchResult:
        window = self._window(search_xy_m, search_theta_deg)
        ref = _require_grid(reference)
        pts, failed = self._precheck(points, ref, initial, window)
        if failed is not None:
            return failed
        # A wide window costs nodes × points table lookups; an even subsample
        # finds the same basin, and the refinement below uses every point.
        stride = 1 if max_search_points is None else max(1, math.ceil(len(pts) / max_search_points))
        found = self._search(pts[::stride], ref, initial, window, max_nodes)
        if found is None:
            reason = f"no pose in the search window puts {_SEARCH_FLOOR_FRACTION:.0%} of the scan on the map"
            return MatchResult(initial, np.linalg.inv(window.prior_information()), 0.0, False, 0, reason)
        edge = _on_window_edge(found, initial, window, ref.resolution_m, math.radians(self.cfg.angle_step_deg))
        result = self._refine(pts, ref, initial, window, found)
        return dataclasses.replace(result, window_edge=tuple(bool(e) for e in edge))

    def _refine(
        self, pts: np.ndarray, ref: CorrelativeReference, initial: Pose, window: _Window, found: CorrelativeSearch
    ) -> MatchResult:
        spread = _mixture_spread(found)
        # The discrete optimum is within a cell and half a rotation step of the
        # answer, so ICP starts at the tightest gate: only points beyond
        # ~25 m (where half a 0.5° step moves them by the gate) pair late.
        fit = self._icp(ref, pts, found.pose, initial, window, self.gate_floor_m)
        refined = self._verdict(ref, pts, fit, window, spread)
        # ICP may slide into another basin along a weakly constrained
        # direction: then return the discrete optimum it started from. "Worse"
        # is judged on the likelihood field (smooth, what the search
        # maximised) with a margin for its cell quantisation, not on the
        # inlier count, which a slightly wrong pose can win by grazing walls
        # the reference never saw.
        def field(pose: Pose) -> float:
            return float(ref.likelihood(pose.transform(pts)).sum())

        if field(refined.pose) < field(found.pose) - _RUNNER_UP_TEMPERATURE * len(pts):
            start = found.pose.as_array()
            pairs = self._pair(ref, pts, start, max(self.gate_floor_m, self.inlier_m + ref.voxel_m))
            fit = _Fit(start, self._information(ref, pairs, self.gate_floor_m), fit.iterations, pairs)
            return self._verdict(ref, pts, fit, window, spread)
        return refined

    def search(
        self,
        points: np.ndarray,
        reference: ReferenceMap,
        initial: Pose,
        *,
        search_xy_m: float | None = None,
        search_theta_deg: float | None = None,
    ) -> CorrelativeSearch:
        """The discrete correlative optimum alone (no refinement, no verdict)."""
        window = self._window(search_xy_m, search_theta_deg)
        ref = _require_grid(reference)
        pts = voxel_downsample(_as_points(points, "scan points"), self.cfg.voxel_m)
        found = self._search(pts, ref, initial, window) if len(pts) and ref.size else None
        return found if found is not None else CorrelativeSearch(initial, 0.0, None, 0.0, len(pts), 0)

    def _search(
        self, pts: np.ndarray, ref: CorrelativeReference, initial: Pose, window: _Window, max_nodes: int | None = None
    ) -> CorrelativeSearch | None:
        res = ref.resolution_m
        step = math.radians(self.cfg.angle_step_deg)
        n_rot = math.floor(window.theta_rad / step + 1e-9)
        angles = initial.theta + step * np.arange(-n_rot, n_rot + 1)
        w_cells = math.ceil(window.xy_m / res - 1e-9)
        level = _top_level(2 * w_cells + 1, ref.coarse_cells)
        ref.table(level)  # builds the pyramid up to the top level once

        # Cell of every point at every rotation, at the guessed translation;
        # translating by whole cells then just adds to these indices.
        c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
        wx = c * pts[:, 0] - s * pts[:, 1] + initial.x
        wy = s * pts[:, 0] + c * pts[:, 1] + initial.y
        scorer = _Scorer(ref, wx, wy, w_cells, ref.block(level))

        starts = np.arange(-w_cells, w_cells + 1, ref.block(level))
        top = tuple(a.ravel() for a in np.meshgrid(np.arange(len(angles)), starts, starts, indexing="ij"))
        top_bound = scorer(level, *top).astype(np.float64)
        n = len(pts)
        # Only poses that put a fair share of the scan on walls are worth
        # finding: the floor prunes a hopeless window (nothing matches) at
        # the coarse levels instead of exploring all of it.
        floor = _SEARCH_FLOOR_FRACTION * n * _QUANT
        budget = self.cfg.max_search_nodes if max_nodes is None else max_nodes
        best, best_score = _branch_and_bound(scorer, level, top, top_bound, w_cells, floor, None, budget)
        if best is None:
            return None

        # Runner-up: the best pose outside the peak (±2°, ±2 coarse cells),
        # searched only down to where its mixture weight would be negligible.
        zone = (
            best,
            max(1, math.ceil(math.radians(2.0) / step - 1e-9)),
            max(2, math.ceil(2.0 * self.cfg.coarse_resolution_m / res - 1e-9)),
        )
        floor_score = best_score - _MAX_RUNNER_UP_WEIGHT_LOG * _RUNNER_UP_TEMPERATURE * n * _QUANT
        second, second_score = _branch_and_bound(
            scorer, level, top, top_bound, w_cells, floor_score, zone, scorer.nodes + budget // 4
        )

        def pose_of(node: tuple[int, int, int]) -> Pose:
            r, dx, dy = node
            return Pose(initial.x + dx * res, initial.y + dy * res, float(wrap_angle(angles[r])))

        runner = None if second is None else pose_of(second)
        return CorrelativeSearch(
            pose_of(best), best_score / _QUANT, runner, second_score / _QUANT if runner else 0.0, n, scorer.nodes
        )


def _on_window_edge(found: CorrelativeSearch, initial: Pose, window: _Window, res: float, step: float) -> np.ndarray:
    """Per axis (x, y, θ): did the search's optimum land within a cell (or a
    rotation step) of its window's border? Then the score may still have been
    rising towards the outside."""
    d = found.pose.as_array() - initial.as_array()
    d[2] = float(wrap_angle(d[2]))
    limit = np.array([window.xy_m - 1.5 * res, window.xy_m - 1.5 * res, window.theta_rad - 1.5 * step])
    return np.abs(d) >= limit


def _require_grid(reference: ReferenceMap) -> CorrelativeReference:
    if not isinstance(reference, CorrelativeReference):
        raise TypeError(
            f"the correlative matcher needs a reference from CorrelativeMatcher.prepare(), got {reference!r}"
        )
    return reference


def _mixture_spread(found: CorrelativeSearch) -> np.ndarray | None:
    """``ω(1 − ω) ΔΔᵀ``: the covariance a two-mode mixture adds to its first
    mode, with the runner-up's weight ``ω = 1 / (1 + e^{(S₁ − S₂)/T})`` and
    ``T`` = 2 % of the points."""
    if found.runner_up is None:
        return None
    temp = _RUNNER_UP_TEMPERATURE * found.num_points
    omega = 1.0 / (1.0 + math.exp(min(700.0, (found.score - found.runner_up_score) / temp)))
    delta = found.runner_up.as_array() - found.pose.as_array()
    delta[2] = float(wrap_angle(delta[2]))
    return omega * (1.0 - omega) * np.outer(delta, delta)


class _Scorer:
    """Sums a pyramid level's table over the scan points for batches of nodes
    ``(rotation, dx, dy)`` (dx, dy: translation in fine cells from the guess)."""

    def __init__(self, ref: CorrelativeReference, wx: np.ndarray, wy: np.ndarray, w_cells: int, top_block: int) -> None:
        self.ref = ref
        self.sy, self.sx = sy, sx = ref.shape
        self.nodes = 0
        self.n_pts = wx.shape[1]
        reach = w_cells + top_block + 1  # beyond this a point misses the raster at every offset
        bx = np.clip(np.floor((wx - ref.origin[0]) / ref.resolution_m), -reach, sx + reach).astype(np.int32)
        by = np.clip(np.floor((wy - ref.origin[1]) / ref.resolution_m), -reach, sy + reach).astype(np.int32)
        self.fast = 2 * w_cells + top_block + 1 <= ref.pad_cells
        if self.fast:
            # The zero rim is wide enough that a point either stays on the
            # raster at every offset or reads zero at every offset and every
            # level; the latter are parked on a zero corner of the rim.
            on = (bx >= w_cells) & (bx < sx - w_cells - top_block) & (by >= w_cells) & (by < sy - w_cells - top_block)
            self.flat0 = np.where(on, by * sx + bx, w_cells * sx + w_cells).astype(np.int32)
        else:
            self.bx, self.by = bx, by

    def __call__(self, level: int, rot: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        table, _ = self.ref.table(level)
        self.nodes += len(rot)
        rot = np.ascontiguousarray(rot, dtype=np.int64)
        dx = np.ascontiguousarray(dx, dtype=np.int64)
        dy = np.ascontiguousarray(dy, dtype=np.int64)
        if self.fast:
            return kernels.score_fast(table, self.flat0, rot, dx, dy, self.sx)
        # Clipping onto the raster's rim is exact on levels 0–1 (the rim
        # is zero) and still an upper bound above (a block reaching in
        # from outside sees a subset of what the rim cell's block sees).
        return kernels.score_clipped(table, self.bx, self.by, rot, dx, dy, self.sx, self.sy)


def _branch_and_bound(
    scorer: _Scorer,
    top_level: int,
    top: tuple[np.ndarray, np.ndarray, np.ndarray],
    top_bound: np.ndarray,
    w_cells: int,
    floor_score: float,
    zone: tuple[tuple[int, int, int], int, int] | None,
    max_nodes: int | None = None,
) -> tuple[tuple[int, int, int] | None, float]:
    """Best-first branch and bound over (rotation, translation block) nodes.

    A node's bound (its level's table summed over the points) is ≥ the exact
    score of every fine translation in its block, so once the best exact
    score found beats every open bound it is the optimum of the whole window.
    Nodes are expanded a batch at a time (the best :data:`_BNB_BATCH` bounds,
    or the best 1/:data:`_BNB_POOL_SHARE` of the open nodes when that is more)
    to keep the work in numpy. With ``zone = ((r, x, y), r_radius, xy_radius)``
    poses inside that box are excluded (the runner-up search). Only scores
    above ``floor_score`` count; returns (None, floor_score) if none does."""
    ref = scorer.ref
    B, R, L, X, Y = range(5)  # columns of the open-node table

    def in_zone(nodes: np.ndarray, size: int) -> np.ndarray:
        """Nodes whose whole block lies inside the excluded zone."""
        if zone is None:
            return np.zeros(len(nodes), dtype=bool)
        (zr, zx, zy), rr, rt = zone
        x, y = nodes[:, X], nodes[:, Y]
        return (
            (np.abs(nodes[:, R] - zr) <= rr)
            & (x >= zx - rt) & (x + size - 1 <= zx + rt)
            & (y >= zy - rt) & (y + size - 1 <= zy + rt)
        )  # fmt: skip

    # children of a level-l block: the level-(l−1) blocks at these offsets
    offsets = {}
    for level in range(1, top_level + 1):
        child = ref.block(level - 1)
        o = np.arange(ref.block(level) // child) * child
        offsets[level] = (np.tile(o, len(o)), np.repeat(o, len(o)))

    rot, dx, dy = top
    pool = np.column_stack((top_bound.astype(np.int64), rot, np.full(len(rot), top_level), dx, dy)).astype(np.int64)
    pool = pool[(pool[:, B] > floor_score) & ~in_zone(pool, ref.block(top_level))]
    best, best_score = None, floor_score
    while len(pool) and pool[:, B].max() > best_score:
        if max_nodes is not None and scorer.nodes >= max_nodes and best is not None:
            # Out of budget (a featureless or aliased window): the best leaf so
            # far stands. The count, not the clock, decides, so every machine
            # gives the same answer.
            break
        batch = max(_BNB_BATCH, len(pool) // _BNB_POOL_SHARE)
        if len(pool) > batch:
            take = np.zeros(len(pool), dtype=bool)
            take[np.argpartition(-pool[:, B], batch - 1)[:batch]] = True
            picked, pool = pool[take], pool[~take]
        else:
            picked, pool = pool, pool[:0]
        grown = [pool]
        for level in range(top_level, 0, -1):
            sel = picked[picked[:, L] == level]
            if not len(sel):
                continue
            ox, oy = offsets[level]
            cr = np.repeat(sel[:, R], len(ox))
            cx = (sel[:, X, None] + ox).ravel()
            cy = (sel[:, Y, None] + oy).ravel()
            inside = (cx <= w_cells) & (cy <= w_cells)  # blocks start at −w_cells and tile upwards
            cr, cx, cy = cr[inside], cx[inside], cy[inside]
            score = scorer(level - 1, cr, cx, cy)
            if level == 1:  # children are leaves: exact scores
                if zone is not None:
                    (zr, zx, zy), rr, rt = zone
                    outside = (np.abs(cr - zr) > rr) | (np.abs(cx - zx) > rt) | (np.abs(cy - zy) > rt)
                    score = np.where(outside, score, np.iinfo(np.int64).min)
                i = int(np.argmax(score))
                if score[i] > best_score:
                    best, best_score = (int(cr[i]), int(cx[i]), int(cy[i])), float(score[i])
            else:
                kids = np.column_stack((score, cr, np.full(len(cr), level - 1), cx, cy))
                grown.append(kids[(score > best_score) & ~in_zone(kids, ref.block(level - 1))])
        pool = np.concatenate(grown)
        pool = pool[pool[:, B] > best_score]
    return best, best_score


MATCHERS: dict[str, type] = {CorrelativeMatcher.name: CorrelativeMatcher, IcpMatcher.name: IcpMatcher}
"""Matcher classes by name, so configs and ablations choose one by string."""


def make_matcher(cfg: MatcherConfig) -> ScanMatcher:
    """The matcher ``cfg.name`` names, configured by ``cfg``."""
    try:
        cls = MATCHERS[cfg.name]
    except KeyError:
        raise ValueError(f"unknown matcher {cfg.name!r}; choose one of {sorted(MATCHERS)}") from None
    return cls(cfg)
