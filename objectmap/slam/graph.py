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

Outliers — the χ² gates
-----------------------
One wrong closure must not wreck the map, and a robust kernel alone does not
guarantee it: its weight is computed at the current estimate, so a wrong
closure arriving while the map is uncertain drags the estimate towards
itself and then looks like an inlier. The reverse also happens: a *correct*
closure arriving after some drift is many of its own σ away from the
estimate, and a Cauchy kernel of width 1σ then ignores it. Each closure
is therefore judged by the test that is right for it:

The statistic is the **innovation χ²**: with ``h = X(i)⁻¹ X(j)`` predicted
by the rest of the graph with covariance ``Σ_h`` (from the joint marginal of
``X(i), X(j)``), ``ν = log(Z⁻¹ ĥ)`` and ``χ² = νᵀ (Σ_h + Σ_Z)⁻¹ ν``. For a
correct closure with calibrated covariances it follows a chi-square law with
3 degrees of freedom, so the gate is its 99% quantile, ``χ²₃(0.99) = 11.34``
(``chi2_gate_probability``) — 1% of correct closures are lost, which costs
little, while a wrong one is caught as soon as its error is large against
what the map already knows.

1. *Innovation gate.* A new closure is tested against the graph before it
   enters iSAM2; above the gate it never touches the estimate.
2. *Warm start.* A closure that passes enters iSAM2 as its plain Gaussian
   factor, so it can pull the map into place, and is swapped for its robust
   factor afterwards (where, absorbed, it sits at a weight near 1).
3. *Switching off* (switchable-constraint-like). After every update that
   adds a closure, iSAM2 is iterated to convergence and each active
   closure's plain χ² ``rᵀ Σ_Z⁻¹ r`` under the current estimate is checked.
   Under the gate it is consistent. Above it, the closure is a suspect, and
   its *leave-one-out* innovation χ² (what the test above would say if it
   were taken out; see :func:`leave_one_out_chi2`) decides. While some
   suspect fails, the worst is removed from iSAM2 (``removeFactorIndices``),
   the graph re-optimised and the rest tested again: one at a time, because
   a single bad closure drags its neighbours' residuals up with it.
4. *GNC at the end* (:meth:`PoseGraph.finalize`): ``gtsam.GncLMOptimizer``
   with a truncated-least-squares loss whose inlier threshold on ½χ² is the
   same quantile. The prior and every odometry/match factor are known
   inliers; every closure — including switched-off ones — is judged, then
   each closure GNC dropped gets the innovation test against GNC's solution
   (TLS compares plain residuals, so it can drop a correct closure whose σ
   is much smaller than the map's), and a final Levenberg–Marquardt with
   the plain χ² gate produces the estimate. For a Gaussian fit the plain χ²
   never exceeds the leave-one-out one, so this last gate only removes what
   the stricter test would too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from scipy.special import gammaincinv

from objectmap.config import GraphConfig, LoopClosureConfig
from objectmap.types import Pose

FactorKind = Literal["prior", "odometry", "match", "loop"]
_BETWEEN_KINDS = ("odometry", "match")
#: Factor kinds and closure verdicts by their code in a saved state (append only: codes are a file format).
FACTOR_KINDS: tuple[FactorKind, ...] = ("prior", "odometry", "match", "loop")
REJECTIONS = (None, "innovation", "isam2_chi2", "gnc", "final_chi2")

# A closure's residual has 3 degrees of freedom (x, y, θ).
_POSE2_DOF = 3
# Joint marginals (one per suspect closure) computed per switching-off round at most.
_MAX_TESTS_PER_ROUND = 8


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


# ------------------------------------------------------------------ the graph
class PoseGraph:
    """Pose2 keyframes X(k) (sensor poses in the map frame) on iSAM2; batch LM at the end.

    Per keyframe: :meth:`add_keyframe`, one or more :meth:`add_between`,
    perhaps :meth:`add_loop`, then :meth:`update`. Read estimates with
    :meth:`pose` / :meth:`poses`. :meth:`finalize` runs the final batch
    optimisation; afterwards the graph is read-only.

    ``reject_outliers=False`` turns every gate and GNC off, leaving only the
    robust kernel (for ablations). ``chi2_gate_probability`` is the quantile
    of χ²₃ used by all gates; ``max_extra_iterations`` bounds the extra
    iSAM2 iterations after an update that adds or removes closures.
    """

    def __init__(
        self,
        cfg: GraphConfig,
        loop_cfg: LoopClosureConfig,
        *,
        reject_outliers: bool = True,
        chi2_gate_probability: float = 0.99,
        max_extra_iterations: int = 10,
    ) -> None:
        if not 0.0 < chi2_gate_probability < 1.0:
            raise ValueError(f"chi2_gate_probability must be in (0, 1), got {chi2_gate_probability}")
        if max_extra_iterations < 0:
            raise ValueError(f"max_extra_iterations must be ≥ 0, got {max_extra_iterations}")
        self.cfg = cfg
        self.loop_cfg = loop_cfg
        self.reject_outliers = reject_outliers
        self.chi2_gate_probability = chi2_gate_probability
        self.chi2_gate = chi2_quantile(chi2_gate_probability, _POSE2_DOF)
        self.max_extra_iterations = max_extra_iterations
        self._kernel = robust_kernel(loop_cfg.robust_kernel, loop_cfg.robust_kernel_width)

        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(cfg.isam2_relinearize_threshold)
        params.relinearizeSkip = 1  # check relinearisation at every update: the extra iterations rely on it
        # QR, not Cholesky: on a long chain without closures the newest pose is
        # uncertain by hundreds of metres while each step is known to
        # centimetres, and Cholesky of the normal equations (condition number
        # squared) then fails as "indeterminate" a few hundred metres in; QR
        # of the Jacobian does not, for ~1.4x the cost of a closure update.
        params.setFactorization("QR")
        self._isam = gtsam.ISAM2(params)

        self._initial: dict[int, Pose] = {}  # every keyframe's initial guess, in insertion order
        self._in_isam: set[int] = set()
        self._pending_keys: list[int] = []
        self._pending_factors: list[_Factor] = []
        self._factors: list[_Factor] = []
        self._loops: list[_Factor] = []

        self._pose_cache: dict[int, Pose] = {}
        self._cov_cache: dict[int, np.ndarray] = {}
        self._revision = 0

        self._final_values: gtsam.Values | None = None
        self._final_graph: gtsam.NonlinearFactorGraph | None = None
        self._final_marginals: gtsam.Marginals | None = None
        self._finalized = False

    # ------------------------------------------------------------ building
    def add_keyframe(self, key: int, initial: Pose, *, prior: bool = False) -> None:
        """Add the unknown X(key) with an initial guess. The first keyframe
        always gets a PriorFactorPose2 at ``initial`` (``prior_xy_sigma_m``,
        ``prior_theta_sigma_deg``) that anchors the map frame; ``prior=True``
        adds one to any keyframe."""
        self._check_open()
        key = self._check_key_type(key)
        if key in self._initial:
            raise ValueError(f"add_keyframe: keyframe {key} already exists")
        _check_pose(initial, f"add_keyframe({key})")
        first = not self._initial
        self._initial[key] = initial
        self._pending_keys.append(key)
        if prior or first:
            sx = self.cfg.prior_xy_sigma_m
            st = math.radians(self.cfg.prior_theta_sigma_deg)
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sx, sx, st]))
            factor = gtsam.PriorFactorPose2(X(key), to_pose2(initial), noise)
            self._push(_Factor("prior", key, key, initial, np.diag([sx * sx, sx * sx, st * st]), factor))

    def add_between(self, i: int, j: int, measured: Pose, covariance: np.ndarray, kind: str) -> None:
        """Relative measurement ``measured`` = pose of j in i's frame, from
        odometry or a scan match (``kind``), with Gaussian noise ``covariance``."""
        self._check_open()
        if kind not in _BETWEEN_KINDS:
            raise ValueError(f"add_between: kind must be one of {_BETWEEN_KINDS}, got {kind!r} (use add_loop for closures)")
        i, j = self._check_pair(i, j, "add_between")
        _check_pose(measured, f"add_between({i}, {j})")
        cov = check_covariance(covariance, f"add_between({i}, {j})")
        noise = gtsam.noiseModel.Gaussian.Covariance(cov)
        self._push(_Factor(kind, i, j, measured, cov, gtsam.BetweenFactorPose2(X(i), X(j), to_pose2(measured), noise)))

    def add_loop(self, i: int, j: int, measured: Pose, covariance: np.ndarray) -> int:
        """Loop closure ``measured`` = pose of j in i's frame, behind the
        configured robust kernel. Returns its closure id (see :meth:`closures`)."""
        self._check_open()
        i, j = self._check_pair(i, j, "add_loop")
        _check_pose(measured, f"add_loop({i}, {j})")
        cov = check_covariance(covariance, f"add_loop({i}, {j})")
        gaussian_noise = gtsam.noiseModel.Gaussian.Covariance(cov)
        robust_noise = gtsam.noiseModel.Robust.Create(self._kernel, gaussian_noise)
        z = to_pose2(measured)
        rec = _Factor(
            "loop",
            i,
            j,
            measured,
            cov,
            gtsam.BetweenFactorPose2(X(i), X(j), z, robust_noise),
            gaussian=gtsam.BetweenFactorPose2(X(i), X(j), z, gaussian_noise),
            information=np.linalg.inv(cov),
            closure_id=len(self._loops),
        )
        self._loops.append(rec)
        self._push(rec)
        return rec.closure_id

    # ------------------------------------------------- saved state (objectmap.slam.state)
    def state_arrays(self) -> dict[str, np.ndarray]:
        """Keyframe estimates and every factor (rejected closures too, with
        why) as plain arrays, for a saved run state."""
        poses = self.poses()
        fs = self._factors
        return {
            "kf_keys": np.array(list(poses), dtype=np.int64),
            "kf_poses": np.array([p.as_array() for p in poses.values()], dtype=np.float64).reshape(-1, 3),
            "f_kind": np.array([FACTOR_KINDS.index(f.kind) for f in fs], dtype=np.int8),
            "f_ij": np.array([(f.i, f.j) for f in fs], dtype=np.int64).reshape(-1, 2),
            "f_measured": np.array([f.measured.as_array() for f in fs], dtype=np.float64).reshape(-1, 3),
            "f_covariance": np.array([f.covariance for f in fs], dtype=np.float64).reshape(-1, 3, 3),
            "f_active": np.array([f.active for f in fs], dtype=bool),
            "f_rejected_by": np.array([REJECTIONS.index(f.rejected_by) for f in fs], dtype=np.int8),
        }

    def restore(self, a: dict[str, np.ndarray]) -> None:
        """The graph :meth:`state_arrays` gave, into this empty graph, in one
        iSAM2 update from the saved estimates. The closures keep the verdicts
        of the run that judged them (no gate runs again here); the final
        batch optimisation judges them all once more. Raises ValueError for
        arrays that do not fit together."""
        if self._initial:
            raise RuntimeError("PoseGraph.restore: the graph is not empty")
        keys, poses = np.asarray(a["kf_keys"]), np.asarray(a["kf_poses"], dtype=np.float64)
        kinds, ij = np.asarray(a["f_kind"]), np.asarray(a["f_ij"])
        n = len(kinds)
        if poses.shape != (len(keys), 3) or not np.isfinite(poses).all():
            raise ValueError("kf_poses must hold one finite (x, y, theta) per entry of kf_keys")
        for name, shape in (("f_ij", (n, 2)), ("f_measured", (n, 3)), ("f_covariance", (n, 3, 3)), ("f_active", (n,)),
                            ("f_rejected_by", (n,))):
            if np.shape(a[name]) != shape:
                raise ValueError(f"{name} has shape {np.shape(a[name])}, expected {shape}")
        if n and (kinds.min() < 0 or kinds.max() >= len(FACTOR_KINDS)):
            raise ValueError(f"f_kind holds codes outside 0..{len(FACTOR_KINDS) - 1}")
        rejected = np.asarray(a["f_rejected_by"])
        if n and (rejected.min() < 0 or rejected.max() >= len(REJECTIONS)):
            raise ValueError(f"f_rejected_by holds codes outside 0..{len(REJECTIONS) - 1}")
        for k, p in zip(keys.tolist(), poses, strict=True):
            k = self._check_key_type(k)
            if k in self._initial:
                raise ValueError(f"kf_keys lists keyframe {k} twice")
            self._initial[k] = Pose.from_array(p)
            self._pending_keys.append(k)
        covs = np.asarray(a["f_covariance"], dtype=np.float64)
        if not np.isfinite(covs).all() or not np.allclose(covs, covs.transpose(0, 2, 1)):
            raise ValueError("f_covariance holds a covariance that is not finite or not symmetric")
        try:
            np.linalg.cholesky(covs)  # every factor's at once
        except np.linalg.LinAlgError:
            raise ValueError("f_covariance holds a covariance that is not positive definite") from None
        if n and not np.isin(ij, keys).all():
            raise ValueError("f_ij names keyframes that kf_keys does not list")
        infos = np.linalg.inv(covs) if n else covs
        for code, (i, j), z, cov, info, active, why in zip(kinds.tolist(), ij.tolist(), a["f_measured"], covs, infos,
                                                           a["f_active"].tolist(), rejected.tolist(), strict=True):
            kind, measured = FACTOR_KINDS[code], Pose.from_array(z)
            noise = gtsam.noiseModel.Gaussian.Covariance(cov)
            if kind == "prior":
                self._push(_Factor("prior", i, i, measured, cov, gtsam.PriorFactorPose2(X(i), to_pose2(measured), noise)))
                continue
            between = gtsam.BetweenFactorPose2(X(i), X(j), to_pose2(measured), noise)
            if kind != "loop":
                self._push(_Factor(kind, i, j, measured, cov, between))
                continue
            robust = gtsam.BetweenFactorPose2(X(i), X(j), to_pose2(measured),
                                              gtsam.noiseModel.Robust.Create(self._kernel, noise))
            rec = _Factor("loop", i, j, measured, cov, robust, gaussian=between, information=info,
                          closure_id=len(self._loops), active=bool(active), rejected_by=REJECTIONS[why])
            self._loops.append(rec)
            self._push(rec)
        self._insert([f for f in self._pending_factors if f.active])
        self._pending_factors.clear()
        self._revision += 1

    # ------------------------------------------------------------ solving
    def update(self) -> None:
        """One iSAM2 update with everything added since the last one; after
        one that brings in loop closures, the gates of the module docstring
        and extra iterations until no variable needs relinearising (a closure
        moves poses far from their linearisation point)."""
        self._check_open()
        constrained = {f.i for f in self._pending_factors} | {f.j for f in self._pending_factors}
        lonely = [k for k in self._pending_keys if k not in constrained]
        if lonely:
            raise ValueError(f"update: keyframe(s) {lonely} have no factor; add a between factor first")
        loops = [f for f in self._pending_factors if f.kind == "loop"]
        if self.reject_outliers and loops:
            # The chain first, so every closure is tested against an estimate
            # and a marginal that include both of its ends.
            others = [f for f in self._pending_factors if f.kind != "loop"]
            if others or self._pending_keys:
                self._insert(others)
            loops = self._innovation_gate(loops)
            for f in loops:
                f.warm = True
            if loops:
                self._insert(loops)
        else:
            self._insert(self._pending_factors)
        self._pending_factors.clear()
        if loops:
            self._iterate()
            if self.reject_outliers:
                self._switch_off_inconsistent()
                self._make_robust()
            self._revision += 1

    def _insert(self, factors: list[_Factor]) -> None:
        graph = gtsam.NonlinearFactorGraph()
        for f in factors:
            graph.add(f.gaussian if f.warm else f.factor)
        values = gtsam.Values()
        for k in self._pending_keys:
            values.insert(X(k), to_pose2(self._initial[k]))
        result = self._isam.update(graph, values)
        for f, index in zip(factors, result.getNewFactorsIndices(), strict=True):
            f.isam_index = int(index)
        self._in_isam.update(self._pending_keys)
        self._pending_keys.clear()
        self._invalidate()

    def _iterate(self) -> None:
        for _ in range(self.max_extra_iterations):
            result = self._isam.update()
            self._invalidate()
            if result.getVariablesRelinearized() == 0:
                break

    def _innovation_gate(self, loops: list[_Factor]) -> list[_Factor]:
        """Gate 1: keep the new closures whose innovation χ² is under the gate."""
        kept = []
        for f in loops:
            pi, pj = self.pose(f.i), self.pose(f.j)
            f.chi2 = f.plain_chi2(pi, pj)
            f.chi2_innovation = leave_one_out_chi2(f.residual(pi, pj), f.covariance, self.relative_covariance(f.i, f.j), 0.0)
            if f.chi2_innovation > self.chi2_gate:
                f.active, f.rejected_by = False, "innovation"
            else:
                kept.append(f)
        return kept

    def _switch_off_inconsistent(self) -> None:
        """Gate 3: while a suspect fails its leave-one-out test, remove the
        worst and re-optimise. At most ``_MAX_TESTS_PER_ROUND`` joint
        marginals per round, and a closure that passed is not tested again
        until its residual has grown by a gate's worth."""
        while True:
            active = [f for f in self._loops if f.active and f.isam_index is not None]
            for f in active:
                f.chi2 = f.plain_chi2(self.pose(f.i), self.pose(f.j))
            suspects = sorted(
                (
                    f
                    for f in active
                    if f.chi2 > self.chi2_gate
                    and not (f.cleared_chi2 is not None and f.chi2 <= f.cleared_chi2 + self.chi2_gate)
                ),
                key=lambda f: f.chi2,
                reverse=True,
            )
            failing = []
            for f in suspects[:_MAX_TESTS_PER_ROUND]:
                pi, pj = self.pose(f.i), self.pose(f.j)
                r = f.residual(pi, pj)
                w = 1.0 if f.warm else float(self._kernel.weight(math.sqrt(max(f.chi2, 0.0))))
                f.chi2_innovation = leave_one_out_chi2(r, f.covariance, self.relative_covariance(f.i, f.j), w)
                if f.chi2_innovation > self.chi2_gate:
                    failing.append(f)
                else:
                    f.cleared_chi2 = f.chi2
            if not failing:
                return
            worst = max(failing, key=lambda f: f.chi2_innovation)
            self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [worst.isam_index])
            worst.active, worst.rejected_by, worst.isam_index = False, "isam2_chi2", None
            self._invalidate()
            self._iterate()

    def _make_robust(self) -> None:
        """Gate 2's second half: swap the closures that entered as Gaussian
        for their robust factor."""
        warm = [f for f in self._loops if f.active and f.warm]
        if not warm:
            return
        robust = gtsam.NonlinearFactorGraph()
        for f in warm:
            robust.add(f.factor)
        result = self._isam.update(robust, gtsam.Values(), [f.isam_index for f in warm])
        for f, index in zip(warm, result.getNewFactorsIndices(), strict=True):
            f.isam_index, f.warm = int(index), False
        self._invalidate()
        self._iterate()

    def finalize(self) -> None:
        """Batch optimisation of everything, from the iSAM2 estimate (when
        ``cfg.final_batch``): GNC over the closures, a second chance for the
        ones it dropped, then Levenberg–Marquardt with the χ² gate. With
        rejection off, plain LM over the same robust factors iSAM2 used.
        Afterwards the graph is read-only."""
        if self._finalized:
            return
        if self._pending_factors or self._pending_keys:
            self.update()
        if not self.cfg.final_batch or not self._in_isam:
            self._finalized = True
            return
        values = self._isam.calculateEstimate()
        if self.reject_outliers and self._loops:
            values = self._run_gnc(values)
            self._readmit(values)
        self._final_values = self._final_lm(values)
        self._finalized = True
        self._revision += 1
        self._invalidate()

    def _base_graph(self) -> gtsam.NonlinearFactorGraph:
        graph = gtsam.NonlinearFactorGraph()
        for f in self._factors:
            if f.kind != "loop":
                graph.add(f.factor)
        return graph

    def _run_gnc(self, initial: gtsam.Values) -> gtsam.Values:
        graph = self._base_graph()
        known_inliers = list(range(graph.size()))
        slots = []
        for f in self._loops:
            slots.append(graph.size())
            graph.add(f.gaussian)  # GNC supplies its own robust loss
        params = gtsam.GncLMParams(gtsam.LevenbergMarquardtParams())
        params.setKnownInliers(known_inliers)
        params.setLossType(gtsam.GncLossType.TLS)
        gnc = gtsam.GncLMOptimizer(graph, initial, params)
        gnc.setInlierCostThresholdsAtProbability(self.chi2_gate_probability)
        values = gnc.optimize()
        weights = np.asarray(gnc.getWeights()).ravel()
        for f, slot in zip(self._loops, slots, strict=True):
            if weights[slot] >= 0.5:
                f.active, f.rejected_by = True, None
            elif f.active:
                f.active, f.rejected_by = False, "gnc"
        return values

    def _readmit(self, values: gtsam.Values) -> None:
        """Innovation test for every closure GNC left out, against GNC's
        solution and the marginals of its inlier graph."""
        out = [f for f in self._loops if not f.active]
        if not out:
            return
        graph = self._base_graph()
        for f in self._loops:
            if f.active:
                graph.add(f.gaussian)
        marginals = gtsam.Marginals(graph, values)
        for f in out:
            pi, pj = values.atPose2(X(f.i)), values.atPose2(X(f.j))
            joint = marginals.jointMarginalCovariance([X(f.i), X(f.j)])
            sigma_h = relative_pose_covariance(joint, X(f.i), X(f.j), pi.between(pj))
            r = f.residual(from_pose2(pi), from_pose2(pj))
            f.chi2_innovation = leave_one_out_chi2(r, f.covariance, sigma_h, 0.0)
            if f.chi2_innovation <= self.chi2_gate:
                f.active, f.rejected_by = True, None

    def _final_lm(self, initial: gtsam.Values) -> gtsam.Values:
        """Levenberg–Marquardt over the base graph and the active closures.

        With rejection on, the closures that survived the gates count at
        their Gaussian weight (a Cauchy kernel of width 1σ would keep
        pushing correct closures in mild tension with the rest away from
        their measurement, and has several local minima), and the plain χ²
        gate, worst first, catches anything that still disagrees. Without
        rejection the robust factors iSAM2 used are kept."""
        params = gtsam.LevenbergMarquardtParams()
        params.setRelativeErrorTol(1e-7)
        params.setAbsoluteErrorTol(1e-9)
        values = initial
        while True:
            graph = self._base_graph()
            active = [f for f in self._loops if f.active]
            for f in active:
                graph.add(f.gaussian if self.reject_outliers else f.factor)
            values = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
            self._final_graph = graph
            for f in active:
                f.chi2 = f.plain_chi2(from_pose2(values.atPose2(X(f.i))), from_pose2(values.atPose2(X(f.j))))
            if not self.reject_outliers or not active:
                return values
            worst = max(active, key=lambda f: f.chi2)
            if not worst.chi2 > self.chi2_gate:
                return values
            worst.active, worst.rejected_by = False, "final_chi2"

    # ------------------------------------------------------------ reading
    def pose(self, key: int) -> Pose:
        """Current estimate of X(key) (its initial guess until its first update)."""
        cached = self._pose_cache.get(key)
        if cached is not None:
            return cached
        if key not in self._initial:
            raise KeyError(f"pose: no keyframe {key}")
        if self._final_values is not None:
            out = from_pose2(self._final_values.atPose2(X(key)))
        elif key in self._in_isam:
            out = from_pose2(self._isam.calculateEstimatePose2(X(key)))
        else:
            out = self._initial[key]
        self._pose_cache[key] = out
        return out

    def poses(self) -> dict[int, Pose]:
        """All keyframe estimates, in insertion order (one full back-substitution)."""
        if self._final_values is not None:
            values = self._final_values
        elif self._in_isam:
            values = self._isam.calculateEstimate()
        else:
            values = None
        out = {}
        for k, initial in self._initial.items():
            out[k] = from_pose2(values.atPose2(X(k))) if values is not None and k in self._in_isam else initial
        self._pose_cache.update(out)
        return out

    def marginal_covariance(self, key: int) -> np.ndarray:
        """(3, 3) marginal covariance of X(key) in its tangent space (x, y
        along the pose's own axes, θ), from iSAM2 — or, after
        :meth:`finalize`, from the final batch graph. Cached until the next
        update; returns a copy."""
        cached = self._cov_cache.get(key)
        if cached is None:
            self._check_optimised(key, "marginal_covariance")
            if self._final_values is not None:
                cov = self._marginals().marginalCovariance(X(key))
            else:
                cov = self._isam.marginalCovariance(X(key))
            cached = self._cov_cache[key] = np.array(cov, dtype=np.float64)
        return cached.copy()

    def relative_covariance(self, i: int, j: int) -> np.ndarray:
        """(3, 3) covariance of the relative pose X(i)⁻¹ X(j) in its tangent
        space (:func:`relative_pose_covariance`), from the joint marginal of
        the pair. Costs a walk of the Bayes tree between the two keys."""
        i, j = self._check_pair(i, j, "relative_covariance")
        for k in (i, j):
            self._check_optimised(k, "relative_covariance")
        source = self._marginals() if self._final_values is not None else self._isam
        joint = source.jointMarginalCovariance([X(i), X(j)])
        return relative_pose_covariance(joint, X(i), X(j), to_pose2(self.pose(i)).between(to_pose2(self.pose(j))))

    def closures(self) -> list[LoopClosureRecord]:
        """Every loop closure ever added, with its current status."""
        return [
            LoopClosureRecord(
                id=f.closure_id,
                i=f.i,
                j=f.j,
                measured=f.measured,
                covariance=f.covariance.copy(),
                status="active" if f.active else "rejected",
                chi2=f.chi2,
                chi2_innovation=f.chi2_innovation,
                rejected_by=f.rejected_by,
            )
            for f in self._loops
        ]

    def to_g2o(self) -> str:
        """The graph in g2o format: ``VERTEX_SE2 id x y θ`` per keyframe
        (current estimate), ``EDGE_SE2 i j dx dy dθ I11 I12 I13 I22 I23 I33``
        (the upper triangle of Σ⁻¹) per active odometry/match/closure factor,
        rejected closures left out, and ``FIX id`` for each prior — after the
        edges, since GTSAM's readG2o stops at the first line it does not
        know. The run folder writes it (:mod:`objectmap.runfolder.writer`)."""
        lines = [f"VERTEX_SE2 {k} {p.x:.9g} {p.y:.9g} {p.theta:.9g}" for k, p in self.poses().items()]
        fixed = []
        for f in self._factors:
            if f.kind == "prior":
                fixed.append(f"FIX {f.i}")
            elif f.active:
                info = np.linalg.inv(f.covariance)
                tri = (info[0, 0], info[0, 1], info[0, 2], info[1, 1], info[1, 2], info[2, 2])
                z = f.measured
                numbers = " ".join(f"{v:.9g}" for v in (z.x, z.y, z.theta, *tri))
                lines.append(f"EDGE_SE2 {f.i} {f.j} {numbers}")
        lines.extend(fixed)
        return "\n".join(lines) + "\n"

    @property
    def num_keyframes(self) -> int:
        return len(self._initial)

    @property
    def num_factors(self) -> int:
        """Factors in the graph now: priors, odometry/match factors and the
        active closures (pending ones included)."""
        return sum(1 for f in self._factors if f.active)

    @property
    def revision(self) -> int:
        """Increases whenever old estimates may have moved a lot (closures
        added or removed, :meth:`finalize`): a cue for caches of keyframe
        positions, such as the loop closer's spatial index, to refresh."""
        return self._revision

    @property
    def finalized(self) -> bool:
        return self._finalized

    # ------------------------------------------------------------ internals
    def _push(self, f: _Factor) -> None:
        self._factors.append(f)
        self._pending_factors.append(f)

    def _marginals(self) -> gtsam.Marginals:
        if self._final_marginals is None:
            self._final_marginals = gtsam.Marginals(self._final_graph, self._final_values)
        return self._final_marginals

    def _invalidate(self) -> None:
        self._pose_cache.clear()
        self._cov_cache.clear()
        self._final_marginals = None

    def _check_open(self) -> None:
        if self._finalized:
            raise RuntimeError("PoseGraph: the graph has been finalized and is read-only")

    def _check_optimised(self, key: int, what: str) -> None:
        if key not in self._initial:
            raise KeyError(f"{what}: no keyframe {key}")
        if key not in self._in_isam:
            raise ValueError(f"{what}: keyframe {key} has not been optimised yet; call update() first")

    @staticmethod
    def _check_key_type(key) -> int:
        if isinstance(key, bool) or not isinstance(key, (int, np.integer)):
            raise TypeError(f"keyframe key must be an int, got {type(key).__name__}")
        key = int(key)
        if key < 0:
            raise ValueError(f"keyframe key must be ≥ 0, got {key}")
        return key

    def _check_pair(self, i: int, j: int, what: str) -> tuple[int, int]:
        i, j = self._check_key_type(i), self._check_key_type(j)
        if i == j:
            raise ValueError(f"{what}: a factor needs two different keyframes, got {i} twice")
        for k in (i, j):
            if k not in self._initial:
                raise KeyError(f"{what}: no keyframe {k}; add_keyframe it first")
        return i, j
