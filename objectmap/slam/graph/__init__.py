"""The pose graph: keyframe poses on GTSAM, solved incrementally by iSAM2.

Every keyframe ``k`` is one unknown, the sensor pose ``X(k)`` ∈ SE(2) in the
map frame. Measurements are factors between unknowns:

* a prior on the first keyframe pins the map frame (without it the graph
  is free to slide, and the linear system is singular);
* ``odometry`` and ``match`` factors between consecutive keyframes — a
  ``BetweenFactorPose2`` whose residual is ``r = log(Z⁻¹ · X(i)⁻¹ · X(j))``,
  weighted by the inverse of the measurement covariance ``Σ_Z``, given in
  the tangent space of the relative pose (x, y along frame ``i`` rotated
  into the relative pose's own axes, and θ — GTSAM's convention);
* loop closures, the same kind of factor between keyframes far apart in
  time, behind a robust M-estimator (Cauchy, Huber or DCS).

The estimate is the nonlinear least-squares solution
``argmin_X Σ_f ρ_f(r_fᵀ Σ_f⁻¹ r_f)``. iSAM2 keeps the square-root information
matrix as a Bayes tree and re-eliminates only the cliques that new factors
touch, so an ordinary keyframe costs the same at the start and the end of a
long log.

Loop closures are judged before and after they touch the estimate: the χ²
gates and GNC of :mod:`objectmap.slam.graph.rejection`.
"""

from __future__ import annotations

from objectmap.slam.graph.factors import (
    LoopClosureRecord,
    leave_one_out_chi2,
    relative_pose_covariance,
    robust_kernel,
    to_pose2,
)
from objectmap.slam.graph.pose_graph import PoseGraph

__all__ = [
    "LoopClosureRecord",
    "PoseGraph",
    "leave_one_out_chi2",
    "relative_pose_covariance",
    "robust_kernel",
    "to_pose2",
]
