"""The graph's pieces: factor kinds and their codes in a saved state, Pose2 conversions, the covariance and χ²
helpers the gates use, and the records of factors and closures."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np
from scipy.special import gammaincinv

from objectmap.types import Pose

FactorKind = Literal["prior", "odometry", "match", "loop"]
_BETWEEN_KINDS = ("odometry", "match")
#: Factor kinds and closure verdicts by their code in a saved state (append only: codes are a file format).
FACTOR_KINDS: tuple[FactorKind, ...] = ("prior", "odometry", "match", "loop")
REJECTIONS = (None, "innovation", "isam2_chi2", "gnc", "final_chi2")

# A closure's residual has 3 degrees of freedom (x, y, θ).
_POSE2_DOF = 3


# ------------------------------------------------------------------ helpers
def chi2_quantile(probability: float, dof: int) -> float:
    """The ``probability`` quantile of the chi-square law with ``dof`` degrees
    of freedom: χ²_k is a Gamma(k/2, scale 2), so it is 2 P⁻¹(k/2, p) with P
    the regularised lower incomplete gamma function."""
    return float(2.0 * gammaincinv(0.5 * dof, probability))


def to_pose2(pose: Pose) -> gtsam.Pose2:
    return gtsam.Pose2(pose.x, pose.y, pose.theta)


def from_pose2(pose: gtsam.Pose2) -> Pose:
    return Pose(float(pose.x()), float(pose.y()), float(pose.theta()))


def check_covariance(covariance, what: str) -> np.ndarray:
    """Return ``covariance`` as a symmetric positive-definite (3, 3) array.

    Raises ``ValueError`` naming ``what`` when it is the wrong shape, not
    finite, not symmetric or not positive definite (GTSAM would otherwise
    fail much later, deep inside an elimination)."""
    cov = np.asarray(covariance, dtype=np.float64)
    if cov.shape != (3, 3):
        raise ValueError(f"{what}: covariance must be (3, 3), got shape {cov.shape}")
    if not np.all(np.isfinite(cov)):
        raise ValueError(f"{what}: covariance has non-finite entries")
    scale = max(float(np.max(np.abs(cov))), 1e-300)
    if np.max(np.abs(cov - cov.T)) > 1e-9 * scale:
        raise ValueError(f"{what}: covariance is not symmetric")
    cov = 0.5 * (cov + cov.T)
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError(f"{what}: covariance is not positive definite") from None
    return cov


def _check_pose(pose: Pose, what: str) -> None:
    if not isinstance(pose, Pose):
        raise TypeError(f"{what}: expected a Pose, got {type(pose).__name__}")
    if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.theta)):
        raise ValueError(f"{what}: pose has non-finite components {pose}")


def robust_kernel(name: str, width: float):
    """The M-estimator of ``LoopClosureConfig.robust_kernel``; ``width`` is in
    whitened units (Mahalanobis σ), where its influence starts to fall off."""
    m = gtsam.noiseModel.mEstimator
    if name == "cauchy":
        return m.Cauchy.Create(width)
    if name == "huber":
        return m.Huber.Create(width)
    if name == "dcs":
        return m.DCS.Create(width)
    raise ValueError(f"robust_kernel: unknown kernel {name!r} (expected cauchy, huber or dcs)")


def relative_pose_covariance(joint, key_i: int, key_j: int, h: gtsam.Pose2) -> np.ndarray:
    """Covariance of ``h = X(i)⁻¹ X(j)`` in h's tangent space from a joint
    marginal of the pair (``joint.at(a, b)`` blocks, as GTSAM returns them).

    With right perturbations ``X ⊕ ξ = X · Exp(ξ)``,
    ``(X(i) ⊕ ξᵢ)⁻¹ (X(j) ⊕ ξⱼ) ≈ h ⊕ (ξⱼ − Ad(h⁻¹) ξᵢ)``, so with
    ``A = −Ad(h⁻¹)``: ``Σ_h = A Σᵢᵢ Aᵀ + A Σᵢⱼ + Σⱼᵢ Aᵀ + Σⱼⱼ``."""
    s_ii, s_jj, s_ij = joint.at(key_i, key_i), joint.at(key_j, key_j), joint.at(key_i, key_j)
    a = -h.inverse().AdjointMap()
    cov = a @ s_ii @ a.T + a @ s_ij + s_ij.T @ a.T + s_jj
    return 0.5 * (cov + cov.T)


def leave_one_out_chi2(r: np.ndarray, covariance: np.ndarray, sigma_h: np.ndarray, weight: float) -> float:
    """Innovation χ² of a closure as if it were not in the graph.

    Linear-Gaussian reasoning in the tangent space of h = X(i)⁻¹ X(j): ``r``
    is the closure's residual under the current estimate, ``Σ_h`` the
    current covariance of h, and the closure counts in the graph with
    information ``w Λ`` (Λ = Σ_Z⁻¹; ``w`` its robust weight, 0 when it is
    not in the graph). It is the only factor on h alone, so without it the
    graph's information on h is ``Σ_h⁻¹ − w Λ``; call its inverse ``Σ₀``.
    The prediction without the closure sits ``ν = (I + Σ₀ w Λ) r`` from the
    measurement, and ``χ² = νᵀ (Σ₀ + Σ_Z)⁻¹ ν``. For w = 0 that is the plain
    innovation test; for w = 1 it is ``rᵀ Λ (Σ₀ + Σ_Z) Λ r``, never smaller
    than the plain ``rᵀ Λ r``."""
    lam = np.linalg.inv(covariance)
    info_without = np.linalg.inv(sigma_h) - weight * lam
    # Marginal and weight come from slightly different linearisation points:
    # keep the information positive definite.
    vals, vecs = np.linalg.eigh(0.5 * (info_without + info_without.T))
    vals = np.maximum(vals, 1e-9 * max(float(vals.max()), 1e-12))
    sigma_without = (vecs / vals) @ vecs.T
    nu = (np.eye(3) + sigma_without @ (weight * lam)) @ r
    return float(nu @ np.linalg.solve(sigma_without + covariance, nu))


# ------------------------------------------------------------------ records
@dataclass
class _Factor:
    """Book-keeping for one factor: how to rebuild it, where it sits in iSAM2."""

    kind: FactorKind
    i: int
    j: int
    measured: Pose
    covariance: np.ndarray
    factor: gtsam.NonlinearFactor  # as used by iSAM2 (robust for loops)
    gaussian: gtsam.NonlinearFactor | None = None  # loops only: the plain Gaussian version
    information: np.ndarray | None = None
    isam_index: int | None = None
    active: bool = True
    closure_id: int = -1
    chi2: float = float("nan")
    chi2_innovation: float = float("nan")
    cleared_chi2: float | None = None  # plain χ² at which it last passed the leave-one-out test
    warm: bool = False  # in iSAM2 as its Gaussian factor until it has passed the gates
    rejected_by: str | None = None

    def residual(self, pose_i: Pose, pose_j: Pose) -> np.ndarray:
        """r = log(Z⁻¹ · X(i)⁻¹ · X(j)), the factor's unwhitened error."""
        return to_pose2(self.measured).localCoordinates(to_pose2(pose_i).between(to_pose2(pose_j)))

    def plain_chi2(self, pose_i: Pose, pose_j: Pose) -> float:
        r = self.residual(pose_i, pose_j)
        return float(r @ self.information @ r)


@dataclass(frozen=True, eq=False)
class LoopClosureRecord:
    """A loop closure as the report sees it.

    ``status`` is ``"active"`` (in the graph) or ``"rejected"``;
    ``rejected_by`` names the gate that switched it off (``"innovation"``,
    ``"isam2_chi2"``, ``"gnc"`` or ``"final_chi2"``). ``chi2`` is its last
    plain χ² (residual against its own covariance) and ``chi2_innovation``
    its last (leave-one-out) innovation χ²; NaN when never evaluated.
    """

    id: int
    i: int
    j: int
    measured: Pose
    covariance: np.ndarray
    status: str
    chi2: float
    chi2_innovation: float
    rejected_by: str | None = None

    @property
    def active(self) -> bool:
        return self.status == "active"
