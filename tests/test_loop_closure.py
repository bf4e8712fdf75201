"""LoopCloser: spatial candidate search, consistency verification, and an
end-to-end loop in a synthetic room with the real matcher."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from objectmap.config import GraphConfig, LoopClosureConfig, MatcherConfig
from objectmap.slam.graph import PoseGraph
from objectmap.slam.loop_closure import (
    RETRY_AFTER_KEYFRAMES,
    GridIndex,
    LoopCandidate,
    LoopCloser,
    cycle_error,
)
from objectmap.slam.matching import MatchResult, make_matcher
from objectmap.types import Pose

ODOM_COV = np.diag([0.02**2, 0.02**2, math.radians(0.3) ** 2])
LOOP_COV = np.diag([0.02**2, 0.02**2, math.radians(0.5) ** 2])


class FakeMatcher:
    """A test double for the ScanMatcher protocol: ``prepare`` remembers the
    submap, ``match`` answers from a script ``(points, initial) -> MatchResult``
    (default: agree with the initial guess) and counts its calls."""

    name = "fake"

    def __init__(self, script=None) -> None:
        self.script = script or (lambda points, initial: MatchResult(initial, LOOP_COV, 0.9, True, 1))
        self.prepared: list[np.ndarray] = []
        self.calls: list[dict] = []

    def prepare(self, points: np.ndarray):
        self.prepared.append(np.asarray(points))
        return len(self.prepared) - 1

    def match(self, points, reference, initial, *, search_xy_m=None, search_theta_deg=None, max_nodes=None, max_search_points=None):
        self.calls.append(
            {"reference": reference, "initial": initial, "search_xy_m": search_xy_m, "search_theta_deg": search_theta_deg}
        )
        return self.script(points, initial)


def chain_graph(truth: list[Pose], odometry: list[Pose] | None = None) -> PoseGraph:
    """Keyframes on an odometry chain (exact odometry unless given)."""
    g = PoseGraph(GraphConfig(), LoopClosureConfig())
    g.add_keyframe(0, truth[0])
    g.update()
    for k in range(1, len(truth)):
        z = truth[k - 1].between(truth[k]) if odometry is None else odometry[k - 1]
        g.add_keyframe(k, g.pose(k - 1).compose(z))
        g.add_between(k - 1, k, z, ODOM_COV, "odometry")
        g.update()
    return g


def lawnmower(rows: int, per_row: int, spacing_m: float = 0.5, row_gap_m: float = 2.0) -> list[Pose]:
    """Back-and-forth rows: many keyframes, most of them far from any one spot."""
    out = []
    for r in range(rows):
        xs = range(per_row) if r % 2 == 0 else range(per_row - 1, -1, -1)
        for c in xs:
            out.append(Pose(c * spacing_m, r * row_gap_m, 0.0 if r % 2 == 0 else math.pi))
    return out


def some_points(n: int = 40) -> np.ndarray:
    a = np.linspace(-1.5, 1.5, n)
    return np.column_stack((3.0 * np.cos(a), 3.0 * np.sin(a)))


# ----------------------------------------------------------------- the hash
def test_grid_index_returns_exactly_the_disc_and_visits_only_nearby_cells():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-50, 50, size=(4000, 2))
    index = GridIndex(1.0)
    for k, (x, y) in enumerate(xy):
        index.insert(k, float(x), float(y))
    keys, visited = index.query(3.3, -7.1, 2.5)
    brute = set(np.flatnonzero(np.hypot(xy[:, 0] - 3.3, xy[:, 1] + 7.1) <= 2.5))
    assert set(keys) == brute
    cells = np.floor(xy).astype(int)
    in_square = (np.abs(cells[:, 0] - 3) <= 3) & (np.abs(cells[:, 1] + 8) <= 3)
    assert visited == int(in_square.sum()) < len(xy) // 50
    with pytest.raises(ValueError, match="already indexed"):
        index.insert(0, 0.0, 0.0)


def test_candidate_search_finds_the_window_and_visits_nothing_else():
    truth = lawnmower(rows=8, per_row=40, spacing_m=1.0, row_gap_m=1.5)  # 320 keyframes over 40 m × 10.5 m
    g = chain_graph(truth)
    cfg = LoopClosureConfig(
        min_keyframe_gap=30, max_candidates=3, submap_keyframes=5, min_search_radius_m=1.5, max_search_radius_m=3.0
    )
    closer = LoopCloser(cfg, FakeMatcher())
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    j = len(truth) - 1
    search = closer.find_candidates(j, g)

    sigma = math.sqrt(np.linalg.eigvalsh(g.marginal_covariance(j)[:2, :2])[-1])
    expected_radius = min(max(cfg.search_sigma * sigma, cfg.min_search_radius_m), cfg.max_search_radius_m)
    assert search.radius_m == pytest.approx(expected_radius)
    here = g.pose(j)
    eligible = range(j - cfg.min_keyframe_gap + 1)
    brute = {k for k in eligible if g.pose(k).between(here).translation_norm() <= search.radius_m}
    assert set(search.within) == brute and brute
    dists = [g.pose(k).between(here).translation_norm() for k in search.within]
    assert dists == sorted(dists)
    # at most max_candidates, nearest first, no two from the same stretch of keyframes
    assert search.candidates[0] == search.within[0]
    assert len(search.candidates) <= cfg.max_candidates
    assert all(abs(a - b) > cfg.submap_keyframes for a in search.candidates for b in search.candidates if a != b)
    # each candidate's own window comes from the covariance relative to it
    for k, w in zip(search.candidates, search.windows_m):
        assert w == pytest.approx(closer.search_radius(j, g, relative_to=k))
        assert g.pose(k).between(here).translation_norm() <= w <= search.radius_m + 1e-9
    # the hash looked at a neighbourhood, not the log
    assert search.visited < len(eligible) / 4

    # A much longer log elsewhere (driven first, 200 m away) does not make
    # the same query cost more.
    far = [Pose(p.x + 200.0, p.y, p.theta) for p in lawnmower(rows=8, per_row=40, spacing_m=1.0, row_gap_m=1.5)]
    g2 = chain_graph(far + truth)
    closer2 = LoopCloser(cfg, FakeMatcher())
    for k in range(len(far) + len(truth)):
        closer2.add_keyframe(k, some_points())
    search2 = closer2.find_candidates(len(far) + len(truth) - 1, g2)
    assert search.radius_m == search2.radius_m == cfg.max_search_radius_m
    assert set(search2.within) == {k + len(far) for k in search.within}
    assert search2.visited == search.visited


def test_recent_keyframes_are_never_candidates():
    truth = [Pose(0.05 * k, 0.0, 0.0) for k in range(60)]  # all within 3 m
    g = chain_graph(truth)
    cfg = LoopClosureConfig(min_keyframe_gap=30, min_search_radius_m=5.0)
    closer = LoopCloser(cfg, FakeMatcher())
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    search = closer.find_candidates(59, g)
    assert set(search.within) == set(range(30))
    assert search.visited == 30


# ----------------------------------------------------------------- matching via detect
def test_detect_matches_at_most_max_candidates_and_keeps_only_good_matches():
    truth = lawnmower(rows=2, per_row=30)
    g = chain_graph(truth)
    scores = iter([0.9, 0.3, 0.95])

    def script(points, initial):
        s = next(scores)
        return MatchResult(initial.compose(Pose(0.01, 0.0, 0.0)), LOOP_COV, s, s > 0.5, 3)

    fake = FakeMatcher(script)
    cfg = LoopClosureConfig(
        min_keyframe_gap=10, max_candidates=2, submap_keyframes=3, verification="none", min_score=0.55, min_search_radius_m=3.5
    )
    closer = LoopCloser(cfg, fake)
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    j = 45  # on the way back along the first row's twin
    out = closer.detect(j, g)
    assert len(fake.calls) == 2
    assert fake.calls[0]["search_theta_deg"] == 30.0
    search = closer.find_candidates(j, g)
    for call, i, w in zip(fake.calls, search.candidates, search.windows_m):
        assert call["search_xy_m"] == w == pytest.approx(closer.search_radius(j, g, relative_to=i))
    assert len(out) == 1  # the 0.3 match is dropped
    c = out[0]
    assert c.j == j and c.verified_with is None
    est = g.pose(c.i).between(g.pose(j))
    assert c.measured.x == pytest.approx(est.compose(Pose(0.01, 0, 0)).x)
    # covariance: inflated and floored, in the pose's own axes
    assert np.all(np.linalg.eigvalsh(c.covariance) > np.linalg.eigvalsh(LOOP_COV).min())
    # The submap is the candidate's ±3 neighbours, in the candidate's frame.
    i_ord = c.i
    assert len(fake.prepared[0]) == 40 * len(range(max(0, i_ord - 3), i_ord + 4))


def test_a_region_that_failed_is_not_retried_at_once():
    truth = lawnmower(rows=2, per_row=30)
    g = chain_graph(truth)
    fake = FakeMatcher(lambda points, initial: MatchResult(initial, LOOP_COV, 0.1, False, 1, "score too low"))
    cfg = LoopClosureConfig(
        min_keyframe_gap=10, max_candidates=1, submap_keyframes=4, verification="none", min_search_radius_m=2.2
    )
    closer = LoopCloser(cfg, fake)
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    assert closer.find_candidates(41, g).candidates  # there is something to try ...
    assert closer.detect(40, g) == [] and len(fake.calls) == 1
    # ... but one keyframe on, the nearest candidate is beside the one that failed: skipped
    assert closer.find_candidates(41, g).candidates == ()
    closer.detect(41, g)
    assert len(fake.calls) == 1 and closer.stats.skipped_after_failure >= 1
    # after RETRY_AFTER_KEYFRAMES the region is tried again
    closer.detect(40 + RETRY_AFTER_KEYFRAMES, g)
    assert len(fake.calls) == 2


# ----------------------------------------------------------------- verification
def revisit_world():
    """Two passes along the same 20 m line: keyframes 0–39 out, 40–79 along it again."""
    first = [Pose(0.5 * k, 0.0, 0.0) for k in range(40)]
    second = [Pose(0.5 * k, 0.05, 0.0) for k in range(40)]
    return first + second


def candidate(truth, i, j, offset: Pose | None = None):
    z = truth[i].between(truth[j]).compose(offset or Pose())
    return LoopCandidate(i, j, z, LOOP_COV, 0.9, z)


def make_closer(truth, **kw):
    cfg = LoopClosureConfig(min_keyframe_gap=20, submap_keyframes=5, **kw)
    closer = LoopCloser(cfg, FakeMatcher())
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    return closer


def test_a_lone_closure_is_held_and_two_consistent_ones_are_released():
    truth = revisit_world()
    g = chain_graph(truth)
    closer = make_closer(truth)
    assert closer.verify(candidate(truth, 10, 50), g) == []
    assert [c.j for c in closer.pending()] == [50]
    released = closer.verify(candidate(truth, 12, 52), g)
    assert [(c.i, c.j) for c in released] == [(10, 50), (12, 52)]
    assert released[0].verified_with == (12, 52) and released[1].verified_with == (10, 50)
    assert closer.pending() == ()
    # a later closure that agrees with a released one goes straight through
    assert [(c.i, c.j) for c in closer.verify(candidate(truth, 14, 54), g)] == [(14, 54)]
    assert closer.stats.released == 3


def test_an_inconsistent_pair_is_not_released():
    truth = revisit_world()
    g = chain_graph(truth)
    closer = make_closer(truth)
    assert closer.verify(candidate(truth, 10, 50), g) == []
    wrong = candidate(truth, 12, 52, offset=Pose(0.6, 0.0, 0.0))  # aliasing one wall segment along
    err = cycle_error(closer.pending()[0], wrong, g)
    assert err.translation_norm() == pytest.approx(0.6, abs=1e-6)
    assert closer.verify(wrong, g) == []
    assert closer.stats.inconsistent_pairs == 1
    assert len(closer.pending()) == 2
    rotated = candidate(truth, 13, 53, offset=Pose(0.0, 0.0, math.radians(5.0)))
    assert closer.verify(rotated, g) == []
    assert closer.stats.inconsistent_pairs == 3


def test_same_scan_twice_or_far_apart_closures_do_not_verify_each_other():
    truth = revisit_world()
    g = chain_graph(truth)
    closer = make_closer(truth)
    closer.verify(candidate(truth, 10, 50), g)
    assert closer.verify(candidate(truth, 11, 50), g) == []  # the same scan j
    assert closer.verify(candidate(truth, 30, 52), g) == []  # a different region i
    assert closer.verify(candidate(truth, 5, 60), g) == []  # j too far on
    assert closer.stats.inconsistent_pairs == 0


def test_held_closures_expire():
    truth = revisit_world()
    g = chain_graph(truth)
    closer = make_closer(truth, verification="consistency")
    closer.verify(candidate(truth, 10, 50), g)
    closer.detect(56, g)  # 6 > submap_keyframes keyframes later; the fake agrees with the graph
    assert all(c.j != 50 for c in closer.pending())
    assert closer.stats.expired == 1


def test_drift_does_not_spoil_verification():
    """The cycle uses the graph's local chains, which stay accurate even when
    the map has drifted a lot between the two passes."""
    truth = revisit_world()
    rng = np.random.default_rng(4)
    odo = []
    for a, b in itertools.pairwise(truth):
        z = a.between(b)
        odo.append(Pose(z.x * 1.03, z.y + 0.002, z.theta + math.radians(0.3) + rng.normal(0, 1e-4)))
    g = chain_graph(truth, odo)
    drift = g.pose(50).between(g.pose(10)).translation_norm() - truth[50].between(truth[10]).translation_norm()
    assert abs(drift) > 0.5 or abs(g.pose(50).y - truth[50].y) > 0.5
    closer = make_closer(truth)
    closer.verify(candidate(truth, 10, 50), g)
    assert len(closer.verify(candidate(truth, 12, 52), g)) == 2


def test_bad_input_is_named():
    closer = LoopCloser(LoopClosureConfig(), FakeMatcher())
    closer.add_keyframe(0, some_points())
    with pytest.raises(ValueError, match="already added"):
        closer.add_keyframe(0, some_points())
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        closer.add_keyframe(1, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="NaN"):
        closer.add_keyframe(2, np.array([[0.0, np.nan]]))
    with pytest.raises(KeyError, match="never added"):
        closer.detect(7, chain_graph([Pose(), Pose(1, 0, 0)]))


# ----------------------------------------------------------------- end to end
def test_end_to_end_loop_in_a_synthetic_room_with_the_real_matcher():
    from synthetic import room_segments, simulate_scan

    corners = [(-4.5, -2.8), (4.0, -2.8), (4.0, 1.8), (-4.5, 1.8)]
    lap = []
    for a, b in zip(corners, corners[1:] + corners[:1]):
        a, b = np.array(a), np.array(b)
        n = round(float(np.linalg.norm(b - a)) / 0.5)
        heading = math.atan2(*(b - a)[::-1])
        lap += [Pose(*(a + (b - a) * k / n), heading) for k in range(n)]
    truth = lap + lap[:12]  # once round the room, and on past the start
    world = room_segments()
    rng = np.random.default_rng(7)
    sxy, sth = 0.02, math.radians(0.5)
    cov = np.diag([sxy**2, sxy**2, sth**2])
    # Odometry that drifts: a bias on top of its noise.
    odometry = [
        a.between(b).compose(Pose(rng.normal(0, sxy) + 0.02, rng.normal(0, sxy), rng.normal(0, sth) + math.radians(0.3)))
        for a, b in itertools.pairwise(truth)
    ]

    cfg = LoopClosureConfig(min_keyframe_gap=15, submap_keyframes=3, max_candidates=2, max_search_radius_m=3.0)
    graph = PoseGraph(GraphConfig(), cfg)
    closer = LoopCloser(cfg, make_matcher(MatcherConfig()))

    def scan(k):
        return simulate_scan(world, truth[k], n_beams=181, max_range=12.0, rng=rng).points()

    graph.add_keyframe(0, truth[0])
    graph.update()
    closer.add_keyframe(0, scan(0))
    released = []
    for k, z in enumerate(odometry):
        j = k + 1
        graph.add_keyframe(j, graph.pose(k).compose(z))
        graph.add_between(k, j, z, cov, "odometry")
        graph.update()
        closer.add_keyframe(j, scan(j))
        if j % 2 == 0:  # every_n_keyframes = 2, as the SLAM loop would call it
            found = closer.detect(j, graph)
            for c in found:
                graph.add_loop(c.i, c.j, c.measured, c.covariance)
            if found:
                graph.update()
            released += found

    assert len(released) >= 3
    for c in released:  # every released closure is right
        err = truth[c.i].between(truth[c.j]).between(c.measured)
        assert err.translation_norm() < 0.05 and abs(err.theta) < math.radians(0.5)
        assert c.verified_with is not None
        assert closer.num_keyframes - c.j < len(truth)  # closures only after the room was driven round
    active = [c for c in graph.closures() if c.active]
    assert len(active) >= len(released) - 1

    dead_reckoning = [truth[0]]
    for z in odometry:
        dead_reckoning.append(dead_reckoning[-1].compose(z))

    def rms(est):
        return float(np.sqrt(np.mean([(est[k].x - t.x) ** 2 + (est[k].y - t.y) ** 2 for k, t in enumerate(truth)])))

    graph.finalize()
    assert rms(graph.poses()) < 0.5 * rms(dead_reckoning)
    # The two passes line up: where a place was recognised, the map now
    # agrees with itself (dead reckoning had drifted apart by decimetres).
    for c in released:
        true_rel = truth[c.i].between(truth[c.j])
        open_err = dead_reckoning[c.i].between(dead_reckoning[c.j]).between(true_rel).translation_norm()
        closed_err = graph.pose(c.i).between(graph.pose(c.j)).between(true_rel).translation_norm()
        assert closed_err < 0.05 and closed_err < 0.2 * open_err


# ----------------------------------------------------------------- the budget
def test_matches_beyond_the_budget_wait_for_later_keyframes_oldest_first():
    truth = lawnmower(rows=4, per_row=30)
    g = chain_graph(truth)
    fake = FakeMatcher(lambda points, initial: MatchResult(initial, LOOP_COV, 0.1, False, 1, "no"))
    cfg = LoopClosureConfig(
        min_keyframe_gap=10, max_candidates=3, submap_keyframes=8, verification="none", min_search_radius_m=6.0,
        max_search_radius_m=6.0, matches_per_keyframe=1, informative_sigma_m=0.0,
    )  # fmt: skip
    closer = LoopCloser(cfg, fake)
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    wanted = closer.find_candidates(100, g).candidates
    assert len(wanted) == 3
    closer = LoopCloser(cfg, fake)
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    closer.detect(100, g)
    assert len(fake.calls) == 1 and closer.queued == 2
    # the next keyframes pay for the rest first, in the order they were found
    closer.detect(101, g)
    closer.detect(102, g)
    first = [g.pose(i).between(g.pose(100)) for i in wanted]
    assert [c["initial"] for c in fake.calls[:3]] == first
    # matches whose keyframe is older than a submap are dropped, not run late
    closer = LoopCloser(cfg, fake)
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    closer.detect(100, g)
    assert closer.queued == 2 and closer.stats.deferred == 2
    fake.calls.clear()
    closer.detect(100 + cfg.submap_keyframes + 1, g)
    assert closer.stats.dropped_stale == 2
    assert len(fake.calls) == 1  # this keyframe's own first candidate: the budget, spent on fresh work
    assert fake.calls[0]["initial"] not in first


def test_candidates_the_graph_already_knows_are_not_matched():
    truth = lawnmower(rows=2, per_row=30)
    g = chain_graph(truth)
    fake = FakeMatcher()
    base = dict(min_keyframe_gap=10, max_candidates=2, submap_keyframes=3, verification="none", min_search_radius_m=3.5)
    closer = LoopCloser(LoopClosureConfig(**base, informative_sigma_m=0.0), fake)
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    assert closer.detect(45, g) and fake.calls
    # with every relative pose known better than the threshold, nothing is matched
    fake.calls.clear()
    closer = LoopCloser(LoopClosureConfig(**base, informative_sigma_m=10.0, informative_sigma_deg=180.0), fake)
    for k in range(len(truth)):
        closer.add_keyframe(k, some_points())
    assert closer.detect(45, g) == [] and fake.calls == []
    assert closer.stats.uninformative > 0


def test_loop_closing_under_the_budget_is_deterministic():
    from synthetic import room_segments, simulate_scan

    from objectmap.config import load_config
    from objectmap.slam.mapping import Slam

    world = room_segments()
    # Along the bottom, a U-turn up the east side, back along the top, a U-turn down the west side.
    lap = (
        [Pose(-4.0 + 0.4 * k, -2.5, 0.0) for k in range(20)]
        + [Pose(3.8, -2.5 + 0.5 * k, math.pi * k / 8) for k in range(1, 8)]
        + [Pose(3.6 - 0.4 * k, 1.5, math.pi) for k in range(20)]
        + [Pose(-4.2, 1.5 - 0.5 * k, math.pi + math.pi * k / 8) for k in range(1, 8)]
    )
    truth = lap + lap
    rng = np.random.default_rng(2)
    scans = []
    for k, p in enumerate(truth):
        s = simulate_scan(world, p, n_beams=181, max_range=12.0, rng=rng, stamp=float(k), index=k)
        scans.append(s)
    cfg = load_config(
        overrides=["experimental.slam.loop_closure.min_keyframe_gap=15", "experimental.slam.loop_closure.matches_per_keyframe=1",
                   "slam.matcher.max_search_nodes=5000"]
    )  # fmt: skip

    def run():
        slam = Slam(cfg.slam, cfg.grid)
        for s in scans:
            slam.step(s)
        slam.finish()
        return slam

    a, b = run(), run()
    assert a.counts.loop_matches > 0
    assert a.counts.__dict__ == b.counts.__dict__
    np.testing.assert_array_equal(a.poses()[1], b.poses()[1])


# ----------------------------------------------------------------- degenerate closures, place radius
def test_degenerate_closures_are_checked_only_along_the_axes_they_pin():
    """A corridor closure (blind along x, the line both passes follow) may
    be off along x by anything; across it, the cycle must still close."""
    truth = revisit_world()
    g = chain_graph(truth)
    closer = make_closer(truth)

    def blind(i, j, offset):
        c = candidate(truth, i, j, offset)
        return LoopCandidate(c.i, c.j, c.measured, c.covariance, c.score, c.initial, (1.0, 0.0))

    assert closer.consistent(blind(10, 50, Pose(0.0, 0.0, 0.0)), blind(12, 52, Pose(0.8, 0.0, 0.0)), g)
    assert not closer.consistent(blind(10, 50, Pose(0.0, 0.0, 0.0)), blind(12, 52, Pose(0.0, 0.6, 0.0)), g)
    assert not closer.consistent(blind(10, 50, Pose()), blind(12, 52, Pose(0.0, 0.0, math.radians(5.0))), g)
    # a pinned closure along x gets no such licence
    assert not closer.consistent(candidate(truth, 10, 50), candidate(truth, 12, 52, Pose(0.8, 0.0, 0.0)), g)
    # blind along two different axes: nothing would be left to check the position by
    c = candidate(truth, 12, 52)
    across = LoopCandidate(c.i, c.j, c.measured, c.covariance, c.score, c.initial, (0.0, 1.0))
    assert not closer.consistent(blind(10, 50, Pose()), across, g)


def test_a_degenerate_match_keeps_the_graphs_estimate_along_its_blind_axis():
    """With accept_degenerate the closure is kept, and along the blind axis it
    says what the graph already believed, not where the window let it slide."""
    truth = revisit_world()
    g = chain_graph(truth)
    info = np.diag([1e-3, 4e4, 4e4])  # pinned across (y) and in θ, blind along x

    def script(points, initial):
        slid = initial.compose(Pose(0.7, 0.02, 0.0))
        return MatchResult(slid, np.diag([1.0, 1e-4, 1e-5]), 0.8, False, 3, "degenerate", True, info)

    for accept, expected in ((False, 0), (True, 1)):
        cfg = LoopClosureConfig(min_keyframe_gap=20, submap_keyframes=5, verification="none", accept_degenerate=accept)
        closer = LoopCloser(cfg, FakeMatcher(script))
        for k in range(len(truth)):
            closer.add_keyframe(k, some_points())
        found = [c for k in range(40, 80) for c in closer.detect(k, g)]
        assert len(found) >= expected and (accept or not found)
        assert closer.stats.degenerate == (len(found) if accept else 0)
        for c in found:
            initial = g.pose(c.i).between(g.pose(c.j))
            d = initial.between(c.measured)
            assert abs(d.x) < 0.05  # not the 0.7 m the window allowed
            assert d.y == pytest.approx(0.02, abs=0.01)  # the pinned axis is the match's


def test_place_radius_admits_nearby_keyframes_beyond_a_tight_window():
    """The second pass runs 1.5 m beside the first on an exact chain: the
    windows are at their 1 m floor, so only the place radius makes the first
    pass a candidate, and the match's window stays the uncertainty's own."""
    first = [Pose(0.5 * k, 0.0, 0.0) for k in range(40)]
    second = [Pose(0.5 * k, 1.5, 0.0) for k in range(40)]
    truth = first + second
    g = chain_graph(truth)
    found = {}
    for place in (0.0, 1.0):
        cfg = LoopClosureConfig(min_keyframe_gap=20, submap_keyframes=5, min_search_radius_m=1.0, place_radius_m=place)
        closer = LoopCloser(cfg, FakeMatcher())
        for k in range(len(truth)):
            closer.add_keyframe(k, some_points())
        found[place] = closer.find_candidates(60, g)
    assert found[0.0].candidates == ()
    assert found[1.0].candidates and all(abs(k - 20) <= 2 for k in found[1.0].candidates)
    for k, w in zip(found[1.0].candidates, found[1.0].windows_m):
        assert w == pytest.approx(1.0)


def test_closures_searched_on_the_next_scan_give_the_same_trajectory_and_spare_the_keyframe_scan():
    from pathlib import Path

    from objectmap.config import load_config
    from objectmap.io import open_log
    from objectmap.slam.mapping import Slam

    with open_log(Path(__file__).parent / "data" / "mit-csail-head.clf.gz") as log:
        scans = list(log)

    def run(on_next_scan: bool):
        cfg = load_config(overrides=[f"experimental.slam.loop_closure.on_next_scan={str(on_next_scan).lower()}"])
        slam = Slam(cfg.slam, cfg.grid)
        searched_in_keyframe_scan = 0
        for s in scans:
            keyframes, t = slam.counts.keyframes, slam.times.loop_closure
            slam.step(s)
            if slam.counts.keyframes > keyframes and slam.times.loop_closure > t:
                searched_in_keyframe_scan += 1
        slam.finish()
        return slam, searched_in_keyframe_scan

    (now, in_own), (before, in_own_before) = run(True), run(False)
    assert now.counts.loop_closures == before.counts.loop_closures > 0
    # The graph sees the same updates in the same order: the same trajectory (to rounding).
    np.testing.assert_allclose(now.poses()[1], before.poses()[1], rtol=0, atol=1e-9)
    # Only a keyframe that follows another at once (the previous one's search opens its scan) pays for one.
    consecutive = sum(1 for a, b in itertools.pairwise(now.trajectory.keys) if b == a + 1)
    assert in_own_before == now.counts.keyframes and in_own <= consecutive < now.counts.keyframes
