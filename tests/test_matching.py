"""Scan matching against synthetic worlds with known poses (tests/synthetic.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from synthetic import (  # tests/ is on sys.path (pytest rootdir-less "prepend" import mode)
    box_segments,
    corridor_segments,
    local_map,
    other_room_segments,
    room_segments,
    simulate_scan,
    wall_segments,
)

from objectmap.config import MatcherConfig
from objectmap.slam.matching import (
    MATCHERS,
    MIN_SCAN_POINTS,
    CorrelativeMatcher,
    CorrelativeReference,
    IcpMatcher,
    MatchResult,
    ReferenceMap,
    ScanMatcher,
    make_matcher,
    voxel_downsample,
)
from objectmap.types import Pose

ROOM = room_segments()
# Twelve keyframes along a short, turning path: the front end's local map.
KEYFRAMES = [Pose(-2.0 + 0.25 * i, -0.5 + 0.05 * i, 0.05 * i) for i in range(12)]
TRUTHS = [Pose(0.3, 0.2, 0.4), Pose(-1.5, -0.2, -0.3), Pose(1.0, -1.0, 0.2)]


def pose_error(truth: Pose, estimate: Pose) -> tuple[float, float]:
    """Translation (m) and absolute rotation (deg) of estimate relative to truth."""
    e = truth.between(estimate)
    return e.translation_norm(), abs(math.degrees(e.theta))


def offset(pose: Pose, dx: float, dy: float, dtheta_deg: float) -> Pose:
    """A guess off by (dx, dy) in map axes and dtheta in heading."""
    return Pose(pose.x + dx, pose.y + dy, pose.theta + math.radians(dtheta_deg))


@pytest.fixture(scope="module")
def room_map() -> np.ndarray:
    return local_map(ROOM, KEYFRAMES, np.random.default_rng(1))


@pytest.fixture(scope="module")
def correlative(room_map):
    m = CorrelativeMatcher(MatcherConfig())
    return m, m.prepare(room_map)


@pytest.fixture(scope="module")
def icp(room_map):
    m = IcpMatcher(MatcherConfig(name="icp"))
    return m, m.prepare(room_map)


def room_scan(truth: Pose, seed: int = 0, **kwargs) -> np.ndarray:
    return simulate_scan(ROOM, truth, rng=np.random.default_rng(seed), **kwargs).points()


# ------------------------------------------------------------- registry
def test_registry_and_factory_build_each_matcher_by_name():
    assert set(MATCHERS) == {"correlative", "icp"}
    for name, cls in MATCHERS.items():
        m = make_matcher(MatcherConfig(name=name))
        assert isinstance(m, cls) and m.name == name
        assert isinstance(m, ScanMatcher)


# -------------------------------------------------------------- voxels
def test_voxel_downsample_keeps_one_centroid_per_voxel():
    pts = np.array([[0.01, 0.01], [0.03, 0.04], [0.12, 0.01], [-0.01, 0.02]])
    out = voxel_downsample(pts, 0.05)
    # voxels: (0,0) holds the first two, (2,0) the third, (-1,0) the fourth
    expected = {(0.02, 0.025), (0.12, 0.01), (-0.01, 0.02)}
    assert {tuple(np.round(p, 6)) for p in out} == expected
    assert voxel_downsample(np.empty((0, 2)), 0.05).shape == (0, 2)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=1, max_size=200),
    st.floats(0.01, 2.0),
)
def test_voxel_downsample_properties(points, voxel):
    pts = np.array(points, dtype=float)
    out = voxel_downsample(pts, voxel)
    cells_in = {tuple(c) for c in np.floor(pts / voxel).astype(int)}
    assert len(out) == len(cells_in)
    # every centroid lies in (the closure of, up to rounding) one of the occupied voxels
    cells = np.array(sorted(cells_in), dtype=float)
    tol = 1e-9 * max(1.0, float(np.abs(pts).max()))
    for p in out:
        inside = np.all((cells * voxel - tol <= p) & (p <= (cells + 1) * voxel + tol), axis=1)
        assert inside.any()


def test_bad_input_is_rejected_with_a_clear_message(correlative):
    m, ref = correlative
    with pytest.raises(ValueError, match="voxel_m must be a positive"):
        voxel_downsample(np.zeros((3, 2)), 0.0)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        m.prepare(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="NaN or infinite"):
        m.match(np.array([[1.0, np.nan]] * 30), ref, Pose())
    with pytest.raises(ValueError, match="search_theta_deg must be at most 180"):
        m.match(room_scan(TRUTHS[0]), ref, TRUTHS[0], search_theta_deg=200.0)
    with pytest.raises(ValueError, match="search_xy_m must be a positive"):
        m.match(room_scan(TRUTHS[0]), ref, TRUTHS[0], search_xy_m=-1.0)
    with pytest.raises(TypeError, match="CorrelativeMatcher.prepare"):
        m.match(room_scan(TRUTHS[0]), IcpMatcher().prepare(np.zeros((0, 2))), TRUTHS[0])
    with pytest.raises(ValueError, match="coarse_resolution_m"):
        CorrelativeMatcher(MatcherConfig(coarse_resolution_m=0.01, fine_resolution_m=0.05))


# ------------------------------------------------------------ accuracy
@pytest.mark.parametrize("truth", TRUTHS)
@pytest.mark.parametrize("guess_offset", [(0.2, -0.15, 8.0), (-0.15, 0.2, -8.0)])
def test_correlative_recovers_known_transform_from_a_far_guess(correlative, truth, guess_offset):
    m, ref = correlative
    r = m.match(room_scan(truth), ref, offset(truth, *guess_offset))
    dt, dth = pose_error(truth, r.pose)
    assert r.success, r.reason
    assert dt < 0.01 and dth < 0.2
    assert r.score > 0.8
    # the covariance is a proper, small (mm, sub-degree) uncertainty
    assert np.allclose(r.covariance, r.covariance.T)
    assert np.all(np.linalg.eigvalsh(r.covariance) > 0)
    assert np.all(np.sqrt(np.diag(r.covariance)) < [0.02, 0.02, math.radians(0.5)])


@pytest.mark.parametrize("truth", TRUTHS)
def test_icp_recovers_known_transform_from_a_close_guess(icp, truth):
    m, ref = icp
    r = m.match(room_scan(truth), ref, offset(truth, 0.05, -0.04, 2.0))
    dt, dth = pose_error(truth, r.pose)
    assert r.success, r.reason
    assert dt < 0.01 and dth < 0.2
    assert 2 <= r.iterations < m.cfg.icp_iterations  # it converged, it did not run out


def test_correlative_recovers_where_icp_alone_cannot(correlative, icp):
    """A guess 0.28 m and 9.5° off: ICP from it slides into a wrong basin; the
    correlative search finds the right one inside its ±0.3 m, ±10° window."""
    truth = TRUTHS[0]
    guess = offset(truth, 0.15, 0.28, 9.5)
    scan = room_scan(truth)
    r_icp = icp[0].match(scan, icp[1], guess)
    r_cor = correlative[0].match(scan, correlative[1], guess)
    assert pose_error(truth, r_icp.pose)[0] > 0.1
    assert not r_icp.success
    dt, dth = pose_error(truth, r_cor.pose)
    assert r_cor.success and dt < 0.01 and dth < 0.2
    assert r_cor.score > r_icp.score + 0.5


@pytest.mark.parametrize("n_beams, fov_deg", [(1081, 270.0), (720, 360.0), (361, 360.0)])
@pytest.mark.parametrize("name", ["correlative", "icp"])
def test_wide_fields_of_view_and_dense_scans(name, n_beams, fov_deg):
    rng = np.random.default_rng(7)
    ref_pts = local_map(ROOM, KEYFRAMES, rng, n_beams=n_beams, fov_deg=fov_deg)
    m = make_matcher(MatcherConfig(name=name))
    ref = m.prepare(ref_pts)
    truth = Pose(-0.5, 0.4, 2.0)  # facing away from where most keyframes looked: needs the full circle
    guess = offset(truth, 0.15, -0.1, 6.0) if name == "correlative" else offset(truth, 0.04, -0.03, 1.5)
    r = m.match(room_scan(truth, 3, n_beams=n_beams, fov_deg=fov_deg), ref, guess)
    dt, dth = pose_error(truth, r.pose)
    assert r.success, r.reason
    assert dt < 0.01 and dth < 0.2


def test_wide_window_recovers_a_large_offset(correlative):
    """The loop closer's window: ±2 m, ±25°."""
    m, ref = correlative
    truth = TRUTHS[1]
    guess = offset(truth, 1.6, -1.3, 22.0)
    r = m.match(room_scan(truth), ref, guess, search_xy_m=2.0, search_theta_deg=25.0)
    dt, dth = pose_error(truth, r.pose)
    assert r.success, r.reason
    assert dt < 0.01 and dth < 0.2
    # the default window cannot reach it
    assert not m.match(room_scan(truth), ref, guess).success


# ----------------------------------------------------- branch and bound
def test_branch_and_bound_equals_exhaustive_search(correlative):
    m, ref = correlative
    assert isinstance(ref, CorrelativeReference)
    truth = TRUTHS[0]
    pts = voxel_downsample(room_scan(truth), m.cfg.voxel_m)
    guess = Pose(truth.x + 0.07, truth.y - 0.05, truth.theta + math.radians(1.3))
    found = m.search(pts, ref, guess, search_xy_m=0.1, search_theta_deg=2.0)
    res, step = m.cfg.fine_resolution_m, math.radians(m.cfg.angle_step_deg)
    best = -1.0
    for k in range(-4, 5):
        for dx in range(-4, 5):
            for dy in range(-4, 5):
                pose = Pose(guess.x + dx * res, guess.y + dy * res, guess.theta + k * step)
                best = max(best, float(ref.likelihood(pose.transform(pts)).sum()))
    assert found.score == pytest.approx(best, abs=1e-9)
    assert found.nodes < 9 * 9 * 9  # it pruned rather than visiting every pose


def test_coarse_tables_bound_the_fine_table(correlative):
    _, ref = correlative
    sy, sx = ref.shape
    fine = ref.table(0)[0][:-1].reshape(sy, sx).astype(int)
    for level in (1, 2, 3):
        table, block = ref.table(level)
        coarse = table[:-1].reshape(sy, sx).astype(int)
        # brute-force block maxima on a patch around the map's middle
        y0, x0 = sy // 2 - 20, sx // 2 - 20
        for y in range(y0, y0 + 40, 3):
            for x in range(x0, x0 + 40, 3):
                assert coarse[y, x] == fine[y : y + block, x : x + block].max()


# ---------------------------------------------------------- degeneracy
def test_featureless_inputs_fail_with_a_reason(correlative):
    m, ref = correlative
    empty = m.prepare(np.empty((0, 2)))
    r = m.match(room_scan(TRUTHS[0]), empty, TRUTHS[0])
    assert not r.success and "empty" in r.reason
    few = room_scan(TRUTHS[0])[:: 40][: MIN_SCAN_POINTS - 5]
    r = m.match(few, ref, TRUTHS[0])
    assert not r.success and "too few scan points" in r.reason
    r = m.match(np.empty((0, 2)), ref, TRUTHS[0])
    assert not r.success and r.pose == TRUTHS[0]
    for name in ("correlative", "icp"):
        matcher = make_matcher(MatcherConfig(name=name))
        kf = [Pose(0.3 * i, 0.0, 0.0) for i in range(12)]
        wall = matcher.prepare(local_map(wall_segments(), kf, np.random.default_rng(2)))
        scan = simulate_scan(wall_segments(), Pose(1.0, 0.1, 0.05), rng=np.random.default_rng(3)).points()
        r = matcher.match(scan, wall, Pose(1.1, 0.05, 0.0))
        assert not r.success and "degenerate" in r.reason, name
        assert r.score > 0.9  # it fits the wall well; it just cannot say where along it


@pytest.mark.parametrize("name", ["correlative", "icp"])
def test_corridor_covariance_is_large_along_the_corridor(name):
    world = corridor_segments(length_m=200.0, width_m=2.0)
    m = make_matcher(MatcherConfig(name=name))
    ref = m.prepare(local_map(world, [Pose(0.3 * i, 0.0, 0.0) for i in range(12)], np.random.default_rng(4)))
    truth = Pose(1.0, 0.1, 0.05)
    scan = simulate_scan(world, truth, n_beams=1081, fov_deg=270, rng=np.random.default_rng(5)).points()
    r = m.match(scan, ref, Pose(1.1, 0.05, 0.03))
    assert not r.success and "degenerate" in r.reason
    sd = np.sqrt(np.diag(r.covariance))
    assert sd[0] > 0.05  # metres along the corridor: unknown
    assert sd[0] > 20.0 * sd[1]  # across it: pinned by the walls
    # y and heading are still recovered
    assert abs(r.pose.y - truth.y) < 0.01 and abs(r.pose.theta - truth.theta) < math.radians(0.2)
    # and the ambiguity is in the map frame's x, i.e. along the pose's own x too
    local = r.covariance_local()
    assert local[0, 0] > 20.0 * local[1, 1]


def test_periodic_world_inflates_the_correlative_covariance():
    """Crates every 1.5 m along a corridor: a ±2 m window holds three equally
    good poses. ICP's curvature says x is pinned (each crate fixes it
    locally); the correlative search sees the other modes and says not."""
    crates = [box_segments(x, y, 0.3, 0.3) for x in np.arange(-40.0, 41.0, 1.5) for y in (-1.3, 1.3)]
    world = np.vstack([corridor_segments(200.0, 3.0), *crates])
    kf = [Pose(0.3 * i, 0.0, 0.0) for i in range(12)]
    ref_pts = local_map(world, kf, np.random.default_rng(2), fov_deg=360.0)
    truth = Pose(1.0, 0.1, 0.05)
    scan = simulate_scan(world, truth, fov_deg=360.0, rng=np.random.default_rng(3)).points()
    guess = Pose(1.2, 0.0, 0.0)
    cor = CorrelativeMatcher()
    ref = cor.prepare(ref_pts)
    found = cor.search(scan, ref, guess, search_xy_m=2.0, search_theta_deg=10.0)
    assert found.runner_up is not None
    assert abs(abs(found.runner_up.x - found.pose.x) - 1.5) < 0.05
    r_cor = cor.match(scan, ref, guess, search_xy_m=2.0, search_theta_deg=10.0)
    r_icp = IcpMatcher().match(scan, IcpMatcher().prepare(ref_pts), guess, search_xy_m=2.0, search_theta_deg=10.0)
    assert pose_error(truth, r_cor.pose)[0] < 0.01
    assert math.sqrt(r_cor.covariance[0, 0]) > 0.3
    assert math.sqrt(r_icp.covariance[0, 0]) < 0.02
    assert math.sqrt(r_cor.covariance[1, 1]) < 0.02  # across the corridor there is no ambiguity


def test_clipped_and_padded_lookups_agree(room_map):
    """A window wider than the reference was padded for takes the clipping
    path; it must find the same optimum as a reference padded for it."""
    narrow = CorrelativeMatcher(MatcherConfig(search_xy_m=0.05))
    wide = CorrelativeMatcher(MatcherConfig(search_xy_m=0.5))
    truth = TRUTHS[2]
    guess = offset(truth, -0.2, 0.25, 5.0)
    a = narrow.search(room_scan(truth), narrow.prepare(room_map), guess, search_xy_m=0.5)
    b = wide.search(room_scan(truth), wide.prepare(room_map), guess, search_xy_m=0.5)
    assert a.score == pytest.approx(b.score, abs=1e-9)
    assert pose_error(a.pose, b.pose) == pytest.approx((0.0, 0.0), abs=1e-9)


def test_covariance_local_rotates_into_the_pose_axes():
    cov = np.diag([4.0, 1.0, 0.1])
    r = MatchResult(Pose(0.0, 0.0, math.pi / 2), cov, 1.0, True, 1)
    # facing +y, the map's x axis is the pose's −y axis
    assert np.allclose(r.covariance_local(), np.diag([1.0, 4.0, 0.1]))


# --------------------------------------------------------------- score
@pytest.mark.parametrize("name", ["correlative", "icp"])
def test_score_is_high_for_the_right_map_and_low_for_an_unrelated_one(name, room_map):
    m = make_matcher(MatcherConfig(name=name))
    truth = TRUTHS[0]
    scan = room_scan(truth)
    right = m.match(scan, m.prepare(room_map), offset(truth, 0.02, 0.02, 1.0))
    other = local_map(other_room_segments(), [Pose(0.2 * i, 0.1 * i, 0.1 * i) for i in range(12)], np.random.default_rng(6))
    wrong = m.match(scan, m.prepare(other), truth)
    assert right.success and right.score > 0.9
    # A wall of the other room may line up with one of the scan (a degenerate
    # match at best); the scan as a whole never does.
    assert not wrong.success and wrong.score < 0.5 * right.score
    assert wrong.score < m.cfg.min_score or wrong.degenerate


def test_match_result_is_frozen_and_read_only(correlative):
    m, ref = correlative
    r = m.match(room_scan(TRUTHS[0]), ref, TRUTHS[0])
    assert isinstance(r, MatchResult) and isinstance(ref, ReferenceMap)
    with pytest.raises(AttributeError):
        r.score = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        r.covariance[0, 0] = 1.0
    # the reference is reusable: matching again gives the same answer
    again = m.match(room_scan(TRUTHS[0]), ref, TRUTHS[0])
    assert again.pose == r.pose and again.score == r.score


def test_hopeless_window_fails_fast_with_a_reason():
    """Nothing of the map lies in the window: the search floor prunes it at
    the coarse levels and the match says why it failed."""
    from objectmap.config import MatcherConfig
    from objectmap.slam.matching import CorrelativeMatcher
    from synthetic import room_segments, simulate_scan

    rng = np.random.default_rng(3)
    scan = simulate_scan(room_segments(), Pose(1.0, 1.0, 0.2), rng=rng)
    far_map = simulate_scan(room_segments(), Pose(1.0, 1.0, 0.2), rng=rng).points() + np.array([40.0, 0.0])
    m = CorrelativeMatcher(MatcherConfig())
    ref = m.prepare(far_map)
    result = m.match(scan.points(), ref, Pose(1.0, 1.0, 0.2), search_xy_m=2.0, search_theta_deg=30.0)
    assert not result.success
    assert "no pose in the search window" in result.reason
    found = m.search(scan.points(), ref, Pose(1.0, 1.0, 0.2), search_xy_m=2.0, search_theta_deg=30.0)
    assert found.score == 0.0 and found.runner_up is None


def test_the_field_is_filled_along_a_sparsely_sampled_wall_and_not_across_it():
    # A far wall seen a beam apart: returns 0.4 m apart along y = 20. Between
    # two of them the field must still say "wall"; 10 cm off the wall it must not.
    m = make_matcher(MatcherConfig())
    xs = np.arange(-4.0, 4.01, 0.4)
    ref = m.prepare(np.column_stack((xs, np.full_like(xs, 20.0))))
    between = np.column_stack((xs[:-1] + 0.2, np.full(len(xs) - 1, 20.0)))
    off = between + (0.0, 0.1)
    assert ref.likelihood(between).min() > 0.5
    assert ref.likelihood(off).max() < 0.05


def _block_max_reference(flat, shape, count, stride):
    """The block maxima by brute force over every offset (zero beyond the raster)."""
    sy, sx = shape
    t = flat[:-1].reshape(sy, sx).astype(np.int64)
    out = np.zeros((sy, sx), dtype=np.int64)
    for i in range(count):
        for j in range(count):
            dy, dx = i * stride, j * stride
            if dy < sy and dx < sx:
                out[: sy - dy, : sx - dx] = np.maximum(out[: sy - dy, : sx - dx], t[dy:, dx:])
    return np.append(out.ravel(), 0).astype(np.uint8)


@pytest.mark.parametrize(
    "shape,count,stride", [((37, 53), 4, 1), ((20, 9), 2, 4), ((5, 64), 2, 32), ((1, 1), 3, 1), ((16, 16), 2, 16), ((33, 29), 3, 2), ((40, 41), 8, 1)]
)
def test_block_max_is_the_max_over_the_block(shape, count, stride):
    from objectmap.slam.matching import _block_max

    rng = np.random.default_rng(sum(shape) + count + stride)
    flat = np.append(rng.integers(0, 256, size=shape[0] * shape[1]).astype(np.uint8), np.uint8(0))
    flat.flags.writeable = False  # the pyramid's tables are read-only
    got = _block_max(flat, shape, count, stride)
    assert got.dtype == np.uint8 and got[-1] == 0 and not got.flags.writeable
    assert np.array_equal(got, _block_max_reference(flat, shape, count, stride))


def test_pyramid_skips_only_tiles_that_hold_zeros():
    """Every level of a reference's pyramid, computed over the tiles its
    points reach, equals the level computed over every cell."""
    from objectmap.slam.matching import CorrelativeReference, _block_max

    rng = np.random.default_rng(11)
    # two walls 30 m apart and a few clutter points: most tiles of the raster stay empty
    wall = np.column_stack((np.linspace(0, 12, 400), np.zeros(400)))
    pts = np.concatenate((wall, wall + (3.0, 30.0), rng.uniform(0, 30, size=(20, 2))))
    ref = CorrelativeReference(pts, 0.05, 0.025, 0.1, 0.05, 1.0)
    for level in range(1, 6):
        table, block = ref.table(level)
        below, _ = ref.table(level - 1)
        count, stride = (ref.coarse_cells, 1) if level == 1 else (2, block // 2)
        assert np.array_equal(table, _block_max(below, ref.shape, count, stride))
    assert np.count_nonzero(ref._tiles[1]) < 0.5 * ref._tiles[1].size
