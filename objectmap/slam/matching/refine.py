"""The matcher interface and the shared refinement: robust point-to-line Gauss-Newton and the fit's information."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from objectmap.config import MatcherConfig
from objectmap.slam.matching.reference import ReferenceMap, _as_points, _positive, voxel_downsample
from objectmap.slam.matching.result import MIN_INFORMATION, MIN_SCAN_POINTS, MatchResult
from objectmap.types import Pose, wrap_angle

_HUBER_SIGMAS = 1.5
_STEP_TOL = np.array([1e-4, 1e-4, 1e-5])  # ICP has converged when a step is below this (m, m, rad) …
_STEP_TOL_SD = 0.1  # … or below this fraction of the fit's standard deviations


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
