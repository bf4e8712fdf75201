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

from objectmap.config import MatcherConfig
from objectmap.slam.matching.correlative import CorrelativeMatcher
from objectmap.slam.matching.icp import IcpMatcher
from objectmap.slam.matching.reference import (
    MAX_GRID_CELLS,
    CorrelativeReference,
    ReferenceMap,
    _block_max,
    voxel_downsample,
)
from objectmap.slam.matching.refine import ScanMatcher
from objectmap.slam.matching.result import (
    COVARIANCE_INFLATION,
    MIN_INFORMATION,
    MIN_SCAN_POINTS,
    CorrelativeSearch,
    MatchResult,
)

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

MATCHERS: dict[str, type] = {CorrelativeMatcher.name: CorrelativeMatcher, IcpMatcher.name: IcpMatcher}
"""Matcher classes by name, so configs and ablations choose one by string."""


def make_matcher(cfg: MatcherConfig) -> ScanMatcher:
    """The matcher ``cfg.name`` names, configured by ``cfg``."""
    try:
        cls = MATCHERS[cfg.name]
    except KeyError:
        raise ValueError(f"unknown matcher {cfg.name!r}; choose one of {sorted(MATCHERS)}") from None
    return cls(cfg)
