"""Alignment of a shape model's snapshots (this project's addition to the paper).

A snapshot is stored in its sensor frame with the SLAM keyframe it hangs
off, so its map points are re-derived as keyframe_pose(key) ∘ relative ∘
points_sensor whenever SLAM moves that keyframe (loop closures sharpen models
built earlier). The remaining misalignment between snapshots is estimated by
pairwise point-to-line ICP of bearing neighbours and fused with the SLAM
priors in a small GTSAM graph (:func:`align_snapshots`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from scipy.spatial import cKDTree

from objectmap.objects.image import as_points
from objectmap.types import Pose

if TYPE_CHECKING:
    from objectmap.objects.shape_model import ModelSnapshot

# ICP: correspondences within ICP_GATE_EPSILONS·ε count; a pair needs this much overlap.
ICP_ITERATIONS = 12
# A step this small has converged: a tenth of a millimetre is far below the
# range noise, and stopping there saves about half the iterations.
ICP_CONVERGED_M = 1e-4
ICP_CONVERGED_RAD = 1e-4
ICP_GATE_EPSILONS = (2.0, 1.0)
ICP_MIN_INLIERS = 6
ICP_MIN_OVERLAP = 0.3
# Laser residuals of neighbouring beams are correlated, so the textbook
# covariance σ²(JᵀJ)⁻¹ is inflated (on σ) by this factor.
ICP_SIGMA_INFLATION = 3.0
ICP_SIGMA_FLOOR_M = 0.003
# A target point is on a line when its neighbourhood's eigenvalue ratio is below this.
ICP_MAX_EIGEN_RATIO = 0.1
# A pair whose ICP correction is this improbable under the two priors
# (χ² with 3 dof at 99 %) is a false match, e.g. a box face matched to another face.
ICP_GATE_CHI2 = 11.34
# Each snapshot is paired with this many bearing neighbours on either side.
ALIGN_NEIGHBOURS = 2
# A SLAM pose that moved less than this is treated as unchanged.
# iSAM2 nudges every keyframe by fractions of a millimetre on each update;
# re-projecting (and re-aligning) a model for that would redo its ICP pairs
# every frame. Below these a snapshot moves less than the range noise.
POSE_EPS_M = 5e-3
POSE_EPS_RAD = 1e-3


@dataclass(frozen=True, eq=False)
class IcpResult:
    """A rigid map-frame correction T (p ↦ R p + t) taking source onto target.

    ``covariance`` is that of the small motion (δx, δy, δθ) about the
    inlier ``centroid`` (map-aligned axes), GTSAM's Pose2 tangent order.
    ``overlap`` is the fraction of source points with a target point within ε.
    """

    correction: Pose
    inliers: int
    overlap: float
    rms_m: float
    centroid: np.ndarray
    covariance: np.ndarray

    @property
    def ok(self) -> bool:
        return self.inliers >= ICP_MIN_INLIERS and self.overlap >= ICP_MIN_OVERLAP


def surface_normals(points: np.ndarray, tree: cKDTree | None = None, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of a laser outline by PCA of each point's k nearest
    neighbours, and whether the neighbourhood is line-like.

    For the 2×2 scatter matrix C of the neighbours, the major axis lies at
    φ = ½·atan2(2C_xy, C_xx − C_yy) and the normal is perpendicular to it.
    Where the eigenvalues are alike (a corner, a blob of noise) there is no
    surface direction and the point is flagged unusable for point-to-line.
    """
    pts = as_points(points, "points")
    n = len(pts)
    if n < 3:
        return np.zeros((n, 2)), np.zeros(n, dtype=bool)
    tree = tree if tree is not None else cKDTree(pts)
    _, idx = tree.query(pts, k=min(k, n))
    nb = pts[idx]
    x = nb - nb.mean(axis=1, keepdims=True)
    cxx, cyy, cxy = (x[..., 0] ** 2).sum(1), (x[..., 1] ** 2).sum(1), (x[..., 0] * x[..., 1]).sum(1)
    phi = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    normals = np.column_stack((-np.sin(phi), np.cos(phi)))
    half_tr, det_root = 0.5 * (cxx + cyy), np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy**2)
    lam_max, lam_min = half_tr + det_root, half_tr - det_root
    linear = lam_min <= ICP_MAX_EIGEN_RATIO * np.maximum(lam_max, 1e-18)
    return normals, linear


def icp_point_to_line(source: np.ndarray, target: np.ndarray, epsilon_m: float,
                      target_tree: cKDTree | None = None,
                      target_normals: tuple[np.ndarray, np.ndarray] | None = None,
                      iterations: int = ICP_ITERATIONS) -> IcpResult:
    """Point-to-line ICP in 2D (Gauss–Newton on the distance to the target's
    local tangent line).

    Each iteration pairs every moved source point p with its nearest target
    point q within a gate (2ε for the first half of the iterations, then ε),
    and linearises the residual r = n·(p − q) in a small motion
    (δx, δy, δθ) about the centroid c: ∂r/∂ξ = (n_x, n_y, n·perp(p − c)).
    Solving JᵀJ ξ = −Jᵀr moves the points along the normals only, so a
    surface can slide along itself — and JᵀJ says so: its inverse (scaled by
    the residual variance) is the covariance, large along any direction the
    overlap does not pin down (a single straight face). A very weak prior
    (1 m, 1 rad) keeps it invertible.
    """
    src = as_points(source, "source")
    tgt = as_points(target, "target")
    tree = target_tree if target_tree is not None else cKDTree(tgt)
    normals, linear = target_normals if target_normals is not None else surface_normals(tgt, tree)
    m = len(tgt)
    # A miss comes back as index m: one extra "not line-like" slot makes the
    # gate and the line test a single lookup.
    usable = np.append(linear, False)
    offset = np.append(np.einsum("ij,ij->i", normals, tgt), 0.0)
    nrm_ext = np.vstack((normals, np.zeros((1, 2))))
    R, t = np.eye(2), np.zeros(2)
    half = max(1, iterations // 2)

    def pairs(gate: float):
        moved = src @ R.T + t
        _, idx = tree.query(moved, k=1, distance_upper_bound=gate)
        near = idx < m
        use = usable[idx]
        p, j = moved[use], idx[use]
        nrm = nrm_ext[j]
        c = p.mean(axis=0) if len(p) else moved.mean(axis=0)
        J = np.empty((len(p), 3))
        J[:, :2] = nrm
        J[:, 2] = nrm[:, 1] * (p[:, 0] - c[0]) - nrm[:, 0] * (p[:, 1] - c[1])
        r = np.einsum("ij,ij->i", nrm, p) - offset[j]  # n·(p − q)
        return near, J, r, c

    phase_end = half
    for it in range(iterations):
        gate = ICP_GATE_EPSILONS[0 if it < phase_end else 1] * epsilon_m
        _, J, r, c = pairs(gate)
        if len(r) < 3:
            break
        xi = -np.linalg.solve(J.T @ J + 1e-9 * np.eye(3), J.T @ r)
        ct, st = math.cos(xi[2]), math.sin(xi[2])
        dR = np.array([[ct, -st], [st, ct]])
        dt = c + xi[:2] - dR @ c  # p ↦ dR (p − c) + c + δ
        R, t = dR @ R, dR @ t + dt
        if abs(xi[2]) < ICP_CONVERGED_RAD and math.hypot(xi[0], xi[1]) < ICP_CONVERGED_M:
            if it >= phase_end:
                break
            phase_end = it + 1  # converged within the wide gate: go on with the narrow one
    near, J, r, c = pairs(ICP_GATE_EPSILONS[1] * epsilon_m)
    n = len(r)
    var = max(float(r @ r) / max(n - 3, 1), ICP_SIGMA_FLOOR_M**2) if n else 1.0
    info = J.T @ J / var + np.eye(3)  # + the weak (1 m, 1 rad) prior
    cov = ICP_SIGMA_INFLATION**2 * np.linalg.inv(info)
    rms = float(np.sqrt(np.mean(r**2))) if n else float("inf")
    corr = Pose(float(t[0]), float(t[1]), math.atan2(R[1, 0], R[0, 0]))
    return IcpResult(corr, n, float(near.mean()) if len(near) else 0.0, rms, c, cov)


def g2(p: Pose) -> gtsam.Pose2:
    return gtsam.Pose2(p.x, p.y, p.theta)


def _between_covariance(res: IcpResult, target_pose: Pose) -> np.ndarray:
    """Covariance of the relative pose Z = (T∘P_a)⁻¹∘P_b implied by ICP noise.

    ICP's error is a small motion D = exp(ξ) about the centroid frame C
    (covariance Σ_D from the point-to-line information). With A = C⁻¹∘T∘P_a
    and B = C⁻¹∘P_b, Z = A⁻¹ exp(−ξ) B = (A⁻¹B)·exp(−Ad_{B⁻¹} ξ), so in
    GTSAM's right-perturbation convention Σ_Z = Ad_{B⁻¹} Σ_D Ad_{B⁻¹}ᵀ: the
    lever arm from object to sensor turns rotational uncertainty into
    translational.
    """
    c = gtsam.Pose2(float(res.centroid[0]), float(res.centroid[1]), 0.0)
    ad = c.between(g2(target_pose)).inverse().AdjointMap()
    return ad @ res.covariance @ ad.T


def point_covariance(pose: Pose, cov: np.ndarray, point: np.ndarray) -> np.ndarray:
    """3×3 covariance of (map position, heading) of a point fixed in the frame
    of `pose`, when the pose has body-frame covariance `cov`.

    A body-frame error ξ moves the map point c = P∘q by R·(ξ_xy + ξ_θ·perp(q))
    (perp(q) = (−q_y, q_x)) and turns it by ξ_θ, so the Jacobian is
    J = [[R, R·perp(q)], [0, 1]] and the covariance J Σ Jᵀ.
    """
    q = pose.inverse().transform(np.asarray(point, dtype=np.float64).reshape(1, 2))[0]
    ct, st = math.cos(pose.theta), math.sin(pose.theta)
    R = np.array([[ct, -st], [st, ct]])
    J = np.zeros((3, 3))
    J[:2, :2] = R
    J[:2, 2] = R @ np.array([-q[1], q[0]])
    J[2, 2] = 1.0
    return J @ cov @ J.T


def _plausible(res: IcpResult, a: ModelSnapshot, b: ModelSnapshot) -> bool:
    """Is the ICP correction within what the two pose priors allow?

    The correction moves the overlap's centroid c by Δc and turns it by Δθ.
    Both snapshots' pose errors contribute to that (:func:`point_covariance`),
    so Σ = Σ_a(c) + Σ_b(c) and the test is the χ² gate on
    (Δc, Δθ)ᵀ Σ⁻¹ (Δc, Δθ).
    """
    c = res.centroid  # where the overlap's centroid ended up
    before = res.correction.inverse().transform(c[None])[0]
    v = np.array([c[0] - before[0], c[1] - before[1], res.correction.theta])
    cov = point_covariance(a.pose, a.prior_cov, c) + point_covariance(b.pose, b.prior_cov, c)
    return float(v @ np.linalg.solve(cov, v)) <= ICP_GATE_CHI2


def _neighbour_pairs(bearings: np.ndarray) -> list[tuple[int, int]]:
    """Each snapshot with its ALIGN_NEIGHBOURS successors in bearing order."""
    n = len(bearings)
    order = np.argsort(bearings, kind="stable")
    pairs = set()
    for k in range(n):
        for step in range(1, min(ALIGN_NEIGHBOURS, n - 1) + 1):
            a, b = int(order[k]), int(order[(k + step) % n])
            if a != b:
                pairs.add((min(a, b), max(a, b)))
    return sorted(pairs)


@dataclass(frozen=True, eq=False)
class PairLink:
    """What one pairwise ICP contributes to the graph: the measured relative
    pose of the two sensors and its covariance, or nothing (``z is None``)
    when the overlap was too small or the correction implausible."""

    icp: IcpResult
    z: Pose | None
    covariance: np.ndarray | None
    relative: Pose | None = None  # P_a⁻¹∘P_b when measured: the ICP depends on nothing else

    def still_valid(self, a: ModelSnapshot, b: ModelSnapshot) -> bool:
        """Do a and b still sit as they did when this link was measured?"""
        if self.relative is None:
            return False
        d = self.relative.between(a.pose.between(b.pose))
        return d.translation_norm() <= POSE_EPS_M and abs(d.theta) <= POSE_EPS_RAD


def pair_link(a: ModelSnapshot, b: ModelSnapshot, epsilon_m: float) -> PairLink:
    """ICP of snapshot a onto b, turned into a BetweenFactor measurement.

    If ICP moves a's points by T, a's sensor really sat at T∘P_a, so the
    relative pose of b seen from a is Z = (T∘P_a)⁻¹∘P_b.
    """
    res = icp_point_to_line(a.slam_points, b.slam_points, epsilon_m, b.slam_tree(), b.slam_normals())
    relative = a.pose.between(b.pose)
    if not res.ok or not _plausible(res, a, b):
        return PairLink(res, None, None, relative)
    z = res.correction.compose(a.pose).between(b.pose)
    return PairLink(res, z, _between_covariance(res, b.pose), relative)


def align_snapshots(entries: Sequence[ModelSnapshot], bearings: np.ndarray, epsilon_m: float,
                    cache: dict[tuple[int, int], PairLink] | None = None) -> list[Pose]:
    """Refine the snapshots' sensor poses so the snapshots agree.

    One Pose2 per snapshot, initialised at and pulled towards its SLAM pose
    by a PriorFactorPose2 with the SLAM marginal covariance; one
    BetweenFactorPose2 (Huber-robust) per pair of bearing neighbours whose ICP
    overlapped plausibly (:func:`pair_link`). Levenberg–Marquardt balances
    the two: well-measured overlaps pull snapshots together, the priors fix
    the gauge and every direction ICP cannot see. `cache` keeps pair links
    between calls (key: the two snapshots' uids); the caller evicts pairs
    whose poses moved, so a new snapshot costs only its own few ICPs.
    """
    n = len(entries)
    if n < 2:
        return [e.pose for e in entries]
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k, e in enumerate(entries):
        values.insert(k, g2(e.pose))
        graph.add(gtsam.PriorFactorPose2(k, g2(e.pose), gtsam.noiseModel.Gaussian.Covariance(e.prior_cov)))
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
    links = 0
    for a, b in _neighbour_pairs(bearings):
        ea, eb = entries[a], entries[b]
        key = (ea.uid, eb.uid)
        link = cache.get(key) if cache is not None else None
        if link is None:
            link = pair_link(ea, eb, epsilon_m)
            if cache is not None:
                cache[key] = link
        if link.z is None:
            continue
        noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Gaussian.Covariance(link.covariance))
        graph.add(gtsam.BetweenFactorPose2(a, b, g2(link.z), noise))
        links += 1
    if links == 0:
        return [e.pose for e in entries]
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(30)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    out = []
    for k in range(n):
        p = result.atPose2(k)
        out.append(Pose(p.x(), p.y(), p.theta()))
    return out
