"""PoseGraph: keyframes and factors added, iSAM2 updated, the saved state written and restored, estimates and
marginals read (the package doc describes the graph; :mod:`objectmap.slam.graph.rejection` judges the closures)."""

from __future__ import annotations

import math

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from objectmap.config import GraphConfig, LoopClosureConfig
from objectmap.slam.graph.factors import (
    _BETWEEN_KINDS,
    _POSE2_DOF,
    FACTOR_KINDS,
    REJECTIONS,
    LoopClosureRecord,
    _check_pose,
    _Factor,
    check_covariance,
    chi2_quantile,
    from_pose2,
    relative_pose_covariance,
    robust_kernel,
    to_pose2,
)
from objectmap.slam.graph.rejection import _ClosureRejection
from objectmap.types import Pose


class PoseGraph(_ClosureRejection):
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

    def add_prior(self, key: int, measured: Pose, covariance: np.ndarray) -> None:
        """A unary measurement of keyframe ``key``'s pose in the map frame (a match in a fixed map), with
        Gaussian noise ``covariance`` in the pose's own axes."""
        self._check_open()
        key = self._check_key_type(key)
        if key not in self._initial:
            raise ValueError(f"add_prior: keyframe {key} does not exist")
        _check_pose(measured, f"add_prior({key})")
        cov = check_covariance(covariance, f"add_prior({key})")
        noise = gtsam.noiseModel.Gaussian.Covariance(cov)
        self._push(_Factor("prior", key, key, measured, cov, gtsam.PriorFactorPose2(X(key), to_pose2(measured), noise)))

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
        one that brings in loop closures, the gates of :mod:`objectmap.slam.graph.rejection`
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
