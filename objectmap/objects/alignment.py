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

from objectmap.geometry import IcpResult, icp_point_to_line
from objectmap.types import Pose

if TYPE_CHECKING:
    from objectmap.objects.shape_model import ModelSnapshot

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


def g2(p: Pose) -> gtsam.Pose2:
    return gtsam.Pose2(p.x, p.y, p.theta)


def adjoint(p: Pose) -> np.ndarray:
    """GTSAM's Pose2 adjoint map [[R, (y, −x)ᵀ], [0, 1]] without building a Pose2."""
    c, s = math.cos(p.theta), math.sin(p.theta)
    return np.array([[c, -s, p.y], [s, c, -p.x], [0.0, 0.0, 1.0]])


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
