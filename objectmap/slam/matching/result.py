"""What a match returns (MatchResult, with its covariance for the pose graph) and the correlative search window."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from objectmap.types import Pose, wrap_angle

MIN_SCAN_POINTS = 10
"""A scan with fewer points than this after thinning is not matched at all.
Sparse logs have open-space scans of 15 points (edmonton; seed 1: heading
drift 5.7° -> 3.1° over 340 steps when they match), and the annotated bag
two of 15 and 18 that, unmatched, left SLAM to the motion model (people
MOTA -6.8 % -> -17.3 %). On a narrow laser with dropouts such scans are
mostly a person's legs: Slam never searches them wide (see
``_WIDE_SEARCH_MIN_POINTS`` in mapping/registration.py; simulated ``follow``: ATE
1.39 m with the wide search, 0.35 m without it, 0.12 m not matching them)."""

MIN_INFORMATION = 8.0
"""Smallest eigenvalue of the (θ-scaled) information JᵀWJ a successful match
needs: the weakest direction must be pinned as well as by this many points
whose normals lie exactly along it."""

COVARIANCE_INFLATION = 4.0  # MatchResult.graph_covariance: fit covariances are optimistic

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
