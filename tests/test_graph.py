"""PoseGraph: drift and closures on a square loop, outlier rejection, marginals, g2o."""

from __future__ import annotations

import dataclasses
import itertools
import math

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from objectmap.config import GraphConfig, LoopClosureConfig
from objectmap.slam.graph import PoseGraph, robust_kernel, to_pose2
from objectmap.types import Pose

ODOM_XY_SIGMA_M = 0.02
ODOM_THETA_SIGMA_RAD = math.radians(1.0)
ODOM_COV = np.diag([ODOM_XY_SIGMA_M**2, ODOM_XY_SIGMA_M**2, ODOM_THETA_SIGMA_RAD**2])
LOOP_XY_SIGMA_M = 0.03
LOOP_THETA_SIGMA_RAD = math.radians(0.5)
LOOP_COV = np.diag([LOOP_XY_SIGMA_M**2, LOOP_XY_SIGMA_M**2, LOOP_THETA_SIGMA_RAD**2])


def square_path(laps: int, side_m: float = 6.0, step_m: float = 0.5) -> list[Pose]:
    """Ground-truth keyframe poses driving ``laps`` times round a square."""
    per_side = round(side_m / step_m)
    poses, p = [], Pose()
    for _ in range(4 * laps):
        for k in range(per_side):
            poses.append(p)
            turn = math.pi / 2 if k == per_side - 1 else 0.0
            p = p.compose(Pose(step_m, 0.0, turn))
    poses.append(p)  # back at the start
    return poses


def noisy(rel: Pose, rng, sxy: float, sth: float) -> Pose:
    n = rng.normal(0.0, 1.0, 3) * (sxy, sxy, sth)
    return rel.compose(Pose(*n))


@dataclasses.dataclass
class World:
    truth: list[Pose]
    odometry: list[Pose]  # odometry[k] = measured pose of k+1 in k's frame
    rng: np.random.Generator

    def true_closure(self, i: int, j: int) -> tuple[int, int, Pose]:
        return i, j, noisy(self.truth[i].between(self.truth[j]), self.rng, LOOP_XY_SIGMA_M, LOOP_THETA_SIGMA_RAD)


def make_world(laps: int, seed: int) -> World:
    rng = np.random.default_rng(seed)
    truth = square_path(laps)
    odo = [noisy(a.between(b), rng, ODOM_XY_SIGMA_M, ODOM_THETA_SIGMA_RAD) for a, b in itertools.pairwise(truth)]
    return World(truth, odo, rng)


def build(world: World, loops=(), *, reject_outliers: bool = True, kernel: str = "cauchy"):
    """Feed the graph keyframe by keyframe, as SLAM does; each closure
    arrives with its newer keyframe. Returns the graph (not finalized), the
    incremental estimate at the end and the closure id of each of ``loops``."""
    g = PoseGraph(GraphConfig(), LoopClosureConfig(robust_kernel=kernel), reject_outliers=reject_outliers)
    g.add_keyframe(0, world.truth[0])
    g.update()
    by_j: dict[int, list] = {}
    for n, (i, j, z) in enumerate(loops):
        by_j.setdefault(j, []).append((n, i, z))
    ids = [-1] * len(loops)
    for k, z in enumerate(world.odometry):
        g.add_keyframe(k + 1, g.pose(k).compose(z))
        g.add_between(k, k + 1, z, ODOM_COV, "odometry")
        g.update()
        for n, i, zl in by_j.get(k + 1, ()):
            ids[n] = g.add_loop(i, k + 1, zl, LOOP_COV)
        if k + 1 in by_j:
            g.update()
    return g, g.poses(), ids


def rms_xy(a: dict[int, Pose], b) -> float:
    keys = range(len(a))
    return float(np.sqrt(np.mean([(a[k].x - b[k].x) ** 2 + (a[k].y - b[k].y) ** 2 for k in keys])))


def end_error(est: dict[int, Pose], truth: list[Pose]) -> float:
    k = len(truth) - 1
    return math.hypot(est[k].x - truth[k].x, est[k].y - truth[k].y)


def gaussian_batch(world: World, loops) -> dict[int, Pose]:
    """The same problem with every closure as a plain Gaussian factor and no
    rejection: what happens without any outlier handling."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01, 0.01, 0.002]))))
    p = world.truth[0]
    values.insert(X(0), gtsam.Pose2(p.x, p.y, p.theta))
    for k, z in enumerate(world.odometry):
        graph.add(gtsam.BetweenFactorPose2(X(k), X(k + 1), gtsam.Pose2(z.x, z.y, z.theta), gtsam.noiseModel.Gaussian.Covariance(ODOM_COV)))
        p = p.compose(z)
        values.insert(X(k + 1), gtsam.Pose2(p.x, p.y, p.theta))
    for i, j, z in loops:
        graph.add(gtsam.BetweenFactorPose2(X(i), X(j), gtsam.Pose2(z.x, z.y, z.theta), gtsam.noiseModel.Gaussian.Covariance(LOOP_COV)))
    out = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    return {k: Pose(out.atPose2(X(k)).x(), out.atPose2(X(k)).y(), out.atPose2(X(k)).theta()) for k in range(len(world.truth))}


# ----------------------------------------------------------------- drift & closure
def test_one_correct_closure_removes_most_of_the_drift():
    world = make_world(laps=1, seed=3)
    last = len(world.truth) - 1

    open_loop, _, _ = build(world)
    open_loop.finalize()
    drift = end_error(open_loop.poses(), world.truth)

    closed, _, _ = build(world, [world.true_closure(0, last)])
    closed.finalize()
    corrected = end_error(closed.poses(), world.truth)

    assert drift > 0.3, f"the odometry should drift visibly, end error only {drift:.3f} m"
    assert corrected * 5 < drift, f"end error {drift:.3f} m → {corrected:.3f} m with the closure"
    assert [c.status for c in closed.closures()] == ["active"]


def test_incremental_estimate_matches_batch_levenberg_marquardt():
    world = make_world(laps=2, seed=5)
    lap = (len(world.truth) - 1) // 2
    loops = [world.true_closure(j - lap, j) for j in range(lap, len(world.truth), 8)]
    # Same factors in both solvers (no rejection changes the set, robust loops both times).
    g, incremental, _ = build(world, loops, reject_outliers=False, kernel="huber")
    g.finalize()
    batch = g.poses()
    worst = max(math.hypot(incremental[k].x - batch[k].x, incremental[k].y - batch[k].y) for k in batch)
    worst_theta = max(abs(float(np.angle(np.exp(1j * (incremental[k].theta - batch[k].theta))))) for k in batch)
    assert worst < 5e-3, f"iSAM2 and batch LM differ by {worst:.4f} m"
    assert worst_theta < math.radians(0.2)


# ----------------------------------------------------------------- outliers
def wrong_closures(world: World, count: int, rng) -> list[tuple[int, int, Pose]]:
    """Closures between random keyframe pairs of the second lap, off from the
    truth by 0.5–2 m and up to ±20° — plausible enough to be perceptual
    aliasing, not absurd."""
    n = len(world.truth)
    lap = (n - 1) // 2
    out = []
    for _ in range(count):
        j = int(rng.integers(lap + 4, n))
        i = int(rng.integers(0, j - 10))
        d, a = rng.uniform(0.5, 2.0), rng.uniform(-math.pi, math.pi)
        offset = Pose(d * math.cos(a), d * math.sin(a), math.radians(rng.uniform(-20.0, 20.0)))
        out.append((i, j, world.truth[i].between(world.truth[j]).compose(offset)))
    return out


@pytest.mark.parametrize("n_wrong", [1, 10])
def test_false_closures_are_rejected_and_the_map_survives(n_wrong):
    world = make_world(laps=2, seed=11)
    lap = (len(world.truth) - 1) // 2
    good = [world.true_closure(j - lap, j) for j in range(lap, len(world.truth), 4)]
    clean_graph, _, _ = build(world, good)
    clean_graph.finalize()
    clean = clean_graph.poses()

    bad = wrong_closures(world, n_wrong, np.random.default_rng(100 + n_wrong))
    loops = good + bad
    g, incremental, ids = build(world, loops)
    wrong_ids, good_ids = set(ids[len(good):]), set(ids[: len(good)])

    def rejected(graph):
        return {c.id for c in graph.closures() if not c.active}

    # The incremental gates already protect the live map; a 99% gate may
    # cost a correct closure now and then, no more.
    assert wrong_ids <= rejected(g)
    assert len(rejected(g) & good_ids) <= 1
    assert rms_xy(incremental, clean) < 0.1

    # After GNC + LM every wrong closure is out and the map is the clean one.
    g.finalize()
    assert wrong_ids <= rejected(g)
    assert len(rejected(g) & good_ids) <= 1
    assert all(c.chi2 <= g.chi2_gate for c in g.closures() if c.active)
    with_rejection = rms_xy(g.poses(), clean)
    assert with_rejection < 0.01

    # Show it: the same closures as plain Gaussian factors wreck the map, and
    # the robust kernel alone leaves a visible error.
    plain = rms_xy(gaussian_batch(world, loops), clean)
    assert plain > 0.2, f"plain Gaussian only {plain:.3f} m off"
    assert plain > 20 * with_rejection
    robust_only, _, _ = build(world, loops, reject_outliers=False)
    robust_only.finalize()
    kernel_only = rms_xy(robust_only.poses(), clean)
    assert with_rejection < kernel_only


def test_innovation_gate_keeps_a_wrong_closure_out_of_the_estimate():
    world = make_world(laps=2, seed=3)
    lap = (len(world.truth) - 1) // 2
    good = [world.true_closure(j - lap, j) for j in range(lap, lap + 20, 4)]
    j = lap + 20
    bad = (j - lap, j, world.truth[j - lap].between(world.truth[j]).compose(Pose(1.0, 0.5, 0.2)))
    before, _, _ = build(world, good)
    g, _, ids = build(world, good + [bad])
    rec = g.closures()[ids[-1]]
    assert rec.rejected_by == "innovation" and rec.chi2_innovation > g.chi2_gate
    # rejected before it was ever inserted: the estimate is untouched
    assert rms_xy(g.poses(), before.poses()) < 1e-9


# ----------------------------------------------------------------- marginals
def test_marginal_covariance_grows_along_odometry_and_shrinks_after_a_closure():
    """Along an odometry chain Σₖ₊₁ = A Σₖ Aᵀ + Q with det A = 1 (an SE(2)
    adjoint), so det Σ grows at every step. The position spread alone need
    not: driving back along a side undoes the lateral error a heading error
    caused, so on the square only the straight first side is checked for it."""
    world = make_world(laps=1, seed=7)
    g = PoseGraph(GraphConfig(), LoopClosureConfig())
    g.add_keyframe(0, world.truth[0])
    g.update()
    volume = [np.linalg.det(g.marginal_covariance(0))]
    spread = [np.trace(g.marginal_covariance(0)[:2, :2])]
    for k, z in enumerate(world.odometry[:30]):
        g.add_keyframe(k + 1, g.pose(k).compose(z))
        g.add_between(k, k + 1, z, ODOM_COV, "odometry")
        g.update()
        cov = g.marginal_covariance(k + 1)
        assert cov.shape == (3, 3) and np.allclose(cov, cov.T)
        volume.append(np.linalg.det(cov))
        spread.append(np.trace(cov[:2, :2]))
    assert np.all(np.diff(volume) > 0), "uncertainty must grow along a pure odometry chain"
    assert np.all(np.diff(spread[:12]) > 0)
    before = g.marginal_covariance(30)
    _, _, z = world.true_closure(0, 30)
    g.add_loop(0, 30, z, LOOP_COV)
    g.update()
    after = g.marginal_covariance(30)
    assert np.trace(after[:2, :2]) < 0.1 * np.trace(before[:2, :2])
    assert np.linalg.det(after) < 0.01 * np.linalg.det(before)
    # cached until the next update, and handed out as a copy
    after[0, 0] = 99.0
    assert g.marginal_covariance(30)[0, 0] != 99.0


def test_relative_covariance_matches_monte_carlo():
    world = make_world(laps=1, seed=2)
    g, _, _ = build(world)
    i, j = 5, 30
    predicted = g.relative_covariance(i, j)
    # Re-draw the odometry noise many times (vectorised SE(2) composition,
    # right-multiplied noise as GTSAM's Between factor has it) and measure
    # the spread of the pose of j in i's frame around the estimate.
    rng = np.random.default_rng(0)
    n = 4000
    x, y, th = np.zeros(n), np.zeros(n), np.zeros(n)
    rel = None
    for k, z in enumerate(world.odometry[:j]):
        if k == i:
            rel = (x.copy(), y.copy(), th.copy())
        e = rng.normal(0.0, 1.0, (3, n)) * np.array([[ODOM_XY_SIGMA_M], [ODOM_XY_SIGMA_M], [ODOM_THETA_SIGMA_RAD]])
        c, s_ = math.cos(z.theta), math.sin(z.theta)
        zx, zy = z.x + c * e[0] - s_ * e[1], z.y + s_ * e[0] + c * e[1]
        x, y = x + np.cos(th) * zx - np.sin(th) * zy, y + np.sin(th) * zx + np.cos(th) * zy
        th = th + z.theta + e[2]
    xi, yi, ti = rel
    dx, dy = x - xi, y - yi
    hx, hy, ht = np.cos(ti) * dx + np.sin(ti) * dy, -np.sin(ti) * dx + np.cos(ti) * dy, th - ti
    h0 = to_pose2(g.pose(i).between(g.pose(j)))
    errors = np.array([h0.localCoordinates(gtsam.Pose2(a, b, c)) for a, b, c in zip(hx, hy, ht)])
    sampled = np.cov(errors.T)
    assert np.allclose(predicted, sampled, rtol=0.1, atol=0.05 * np.abs(predicted).max())


# ----------------------------------------------------------------- g2o
def test_g2o_export_reads_back(tmp_path):
    world = make_world(laps=1, seed=3)
    last = len(world.truth) - 1
    bad = (5, last, world.truth[5].between(world.truth[last]).compose(Pose(1.5, -1.0, 0.3)))
    g, _, _ = build(world, [world.true_closure(0, last), bad])
    g.finalize()
    assert [c.active for c in g.closures()] == [True, False]
    path = tmp_path / "graph.g2o"
    path.write_text(g.to_g2o())
    graph, values = gtsam.readG2o(str(path), False)
    assert values.size() == g.num_keyframes == len(world.truth)
    assert graph.size() == g.num_factors - 1  # every active factor but the prior (written as FIX)
    assert graph.size() == len(world.odometry) + 1
    est = g.poses()
    for k in (0, 17, last):
        p = values.atPose2(k)
        assert math.isclose(p.x(), est[k].x, abs_tol=1e-6) and math.isclose(p.y(), est[k].y, abs_tol=1e-6)
    text = path.read_text().splitlines()
    edge = next(line for line in text if line.startswith("EDGE_SE2 0 1 "))
    info = [float(v) for v in edge.split()[6:]]
    expected = np.linalg.inv(ODOM_COV)
    assert np.allclose(info, [expected[0, 0], 0, 0, expected[1, 1], 0, expected[2, 2]], rtol=1e-6)


# ----------------------------------------------------------------- behaviour & errors
@pytest.mark.parametrize("kernel", ["huber", "dcs"])
def test_other_kernels_close_the_loop(kernel):
    world = make_world(laps=1, seed=3)
    last = len(world.truth) - 1
    g, _, _ = build(world, [world.true_closure(0, last)], kernel=kernel)
    g.finalize()
    assert end_error(g.poses(), world.truth) < 0.1


def test_counts_revision_and_read_only_after_finalize():
    g = PoseGraph(GraphConfig(), LoopClosureConfig())
    g.add_keyframe(0, Pose())  # first keyframe: prior added automatically
    g.add_keyframe(1, Pose(1.0, 0.0, 0.0))
    assert g.pose(1) == Pose(1.0, 0.0, 0.0)  # initial guess until updated
    g.add_between(0, 1, Pose(1.0, 0.0, 0.0), ODOM_COV, "odometry")
    g.add_between(0, 1, Pose(1.01, 0.0, 0.0), ODOM_COV, "match")
    g.update()
    assert g.num_keyframes == 2 and g.num_factors == 3 and g.revision == 0
    g.add_keyframe(2, Pose(2.0, 0.0, 0.0))
    g.add_between(1, 2, Pose(1.0, 0.0, 0.0), ODOM_COV, "odometry")
    cid = g.add_loop(0, 2, Pose(2.0, 0.0, 0.0), LOOP_COV)
    g.update()
    assert cid == 0 and g.revision == 1
    (rec,) = g.closures()
    assert rec.active and rec.i == 0 and rec.j == 2 and rec.chi2 < g.chi2_gate
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.status = "rejected"
    g.finalize()
    assert g.finalized and g.pose(2).x == pytest.approx(2.0, abs=0.02)
    assert g.marginal_covariance(2).shape == (3, 3)
    with pytest.raises(RuntimeError, match="finalized"):
        g.add_keyframe(3, Pose())


def test_bad_input_is_named():
    g = PoseGraph(GraphConfig(), LoopClosureConfig())
    g.add_keyframe(0, Pose())
    g.add_keyframe(1, Pose(1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="already exists"):
        g.add_keyframe(1, Pose())
    with pytest.raises(ValueError, match="non-finite"):
        g.add_keyframe(2, Pose(float("nan"), 0.0, 0.0))
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        g.add_between(0, 1, Pose(1, 0, 0), np.eye(2), "odometry")
    with pytest.raises(ValueError, match="positive definite"):
        g.add_between(0, 1, Pose(1, 0, 0), np.diag([1.0, 1.0, -1.0]), "odometry")
    with pytest.raises(ValueError, match="symmetric"):
        g.add_between(0, 1, Pose(1, 0, 0), np.eye(3) + np.triu(np.ones((3, 3)), 1), "odometry")
    with pytest.raises(ValueError, match="kind"):
        g.add_between(0, 1, Pose(1, 0, 0), ODOM_COV, "loop")
    with pytest.raises(KeyError, match="no keyframe 7"):
        g.add_loop(0, 7, Pose(), LOOP_COV)
    with pytest.raises(ValueError, match="two different"):
        g.add_between(1, 1, Pose(), ODOM_COV, "odometry")
    with pytest.raises(ValueError, match=r"\[1\] have no factor"):
        g.update()
    with pytest.raises(KeyError, match="no keyframe 9"):
        g.pose(9)
    with pytest.raises(ValueError, match="not been optimised"):
        g.marginal_covariance(1)
    with pytest.raises(ValueError, match="robust_kernel"):
        robust_kernel("tukey", 1.0)
