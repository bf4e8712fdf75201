"""Closure rejection: the χ² gates and GNC that keep a wrong loop closure out of the estimate.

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
4. *GNC at the end* (:meth:`~objectmap.slam.graph.PoseGraph.finalize`): ``gtsam.GncLMOptimizer``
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

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from objectmap.slam.graph.factors import _Factor, from_pose2, leave_one_out_chi2, relative_pose_covariance

# Joint marginals (one per suspect closure) computed per switching-off round at most.
_MAX_TESTS_PER_ROUND = 8


class _ClosureRejection:
    """The part of :class:`~objectmap.slam.graph.PoseGraph` that judges loop closures: gates 1 to 3 around
    iSAM2's updates, GNC and the final χ² gate in :meth:`~objectmap.slam.graph.PoseGraph.finalize`. It works
    on the graph's closures and iSAM2 and has no state of its own."""

    # ------------------------------------------------------------ around iSAM2's updates (gates 1 to 3)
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

    # ------------------------------------------------------------ finalize (gate 4)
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
