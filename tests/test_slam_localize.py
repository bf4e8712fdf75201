"""Slam.localize then Slam.integrate (the object stages decide in between which readings the map must
not learn), which grid labels the readings (experimental.grid.local.mode), and the wide search's acceptance rule.

A robot standing still in the irregular room of tests/synthetic.py. Where a test needs chosen match
qualities, Slam._register is replaced by a script: the blindness rule only reads the quality of each
scan and whether the scan carries odometry.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from objectmap.config import load_config
from objectmap.slam.mapping import Slam
from objectmap.types import Pose, PoseQuality, ReadingLabel, Scan
from synthetic import box_segments, room_segments, simulate_scan

C, G, F = PoseQuality.CONSTRAINED, PoseQuality.DEGENERATE, PoseQuality.FAILED
DT_S = 0.125  # exact in binary, so the blind window below holds exactly 10 scans
TRUE_POSE = Pose(0.013, 0.021, 0.1)
BOX = box_segments(2.0, -0.3, 0.3, 0.3)  # 2 m ahead of the robot, on floor it saw free
# The map is the first scan's sensor frame: where the box lies in it.
BOX_IN_MAP = TRUE_POSE.inverse().transform(np.array([[2.0, -0.3]]))[0]


def _slam(*overrides: str) -> Slam:
    cfg = load_config(overrides=["slam.loop_closure.enabled=false", *overrides])
    return Slam(cfg.slam, cfg.grid)


def _scans(n: int, *, odometry: bool = True, world=None, start: int = 0) -> list[Scan]:
    world = room_segments() if world is None else world
    rng = np.random.default_rng(11 + start)
    out = []
    for k in range(start, start + n):
        s = simulate_scan(world, TRUE_POSE, rng=rng, stamp=100.0 + DT_S * k, index=k)
        out.append(dataclasses.replace(s, odometry=Pose(1.0, 2.0, 0.3)) if odometry else s)
    return out


@pytest.fixture(scope="module")
def room_scans() -> list[Scan]:
    return _scans(64)


@pytest.fixture(scope="module")
def room_scans_without_odometry() -> list[Scan]:
    return _scans(64, odometry=False)


def _step(slam: Slam, scan: Scan, keep_out=None):
    localized = slam.localize(scan)
    slam.integrate(localized, keep_out)
    return localized


# ------------------------------------------------------- localize / integrate
def test_integrate_must_follow_each_localize_with_its_scan(room_scans):
    slam = _slam()
    first = slam.localize(room_scans[0])
    with pytest.raises(RuntimeError, match="scan 0 was localized but never integrated"):
        slam.localize(room_scans[1])
    slam.integrate(first)
    with pytest.raises(RuntimeError, match="expected the scan returned by the last Slam.localize"):
        slam.integrate(first)  # twice
    second = slam.localize(room_scans[1])
    with pytest.raises(RuntimeError, match="expected the scan returned by the last Slam.localize"):
        slam.integrate(first)  # not the last one localized
    slam.integrate(second)
    assert slam.counts.scans == 2 and slam.grid.stats().cells_observed > 0


def test_a_keep_out_of_the_wrong_length_is_refused(room_scans):
    slam = _slam()
    localized = slam.localize(room_scans[0])
    n = len(localized.labels)
    with pytest.raises(ValueError, match=f"keep_out has 3 entries for {n} readings of scan 0"):
        slam.integrate(localized, np.zeros(3, dtype=bool))


def test_a_refused_keep_out_leaves_the_scan_to_integrate(room_scans):
    slam = _slam()
    localized = slam.localize(room_scans[0])
    with pytest.raises(ValueError):
        slam.integrate(localized, np.zeros(3, dtype=bool))
    slam.integrate(localized, np.zeros(len(localized.labels), dtype=bool))
    assert slam.grid.stats().cells_observed > 0


def test_readings_kept_out_clear_space_but_never_become_occupied(room_scans):
    # The robot watches the room, then a box stands 2 m ahead. Integrated with its readings kept out (a
    # mover's), the box's cells never hold occupied; integrated as the map does by default, they do.
    with_box = _scans(6, world=np.vstack((room_segments(), BOX)), start=20)
    held = {}
    for name in ("kept out", "mapped"):
        slam = _slam("experimental.grid.local.mode=map")
        for s in room_scans[:8]:
            _step(slam, s)
        for s in with_box:
            localized = slam.localize(s)
            on_box = np.hypot(*(localized.endpoints - BOX_IN_MAP).T) < 0.25
            assert on_box.sum() >= 5
            slam.integrate(localized, on_box if name == "kept out" else None)
        labels, occupied, seen_free = slam.grid.read_readings(localized.endpoints[on_box])
        held[name] = occupied.mean()
        assert seen_free.all() and (labels == ReadingLabel.DYNAMIC).mean() > 0.8, name  # floor seen free: dynamic
        walls = slam.grid.read_readings(localized.endpoints[~on_box])[1]
        assert walls.mean() > 0.8, name  # the walls are mapped either way
    assert held["kept out"] == 0.0 and held["mapped"] > 0.8


# -------------------------------------------------------- which grid labels
@pytest.mark.parametrize("mode", ["local", "map", "auto"])
def test_mode_local_labels_every_scan_with_the_local_grid_map_and_auto_never_while_pinned(mode, room_scans):
    slam = _slam(f"experimental.grid.local.mode={mode}")
    out = [_step(slam, s) for s in room_scans[:15]]
    assert all(o.pose_quality is C for o in out[1:])  # a still robot in a room: every match pins it
    c = slam.counts
    by_local = 15 if mode == "local" else 0
    assert (c.scans_labelled_by_local_grid, c.scans_labelled_by_map) == (by_local, 15 - by_local)
    assert slam.labels_from_local_grid == (mode == "local")
    assert (slam.local_grid is None) == (mode == "map")
    if mode == "auto":
        # Kept up to date only when it may soon label: never here.
        assert (slam.local_grid.read_readings(out[-1].endpoints)[0] == ReadingLabel.UNLABELLED).all()
    # Walls seen again and again are static for either grid.
    assert np.mean(out[-1].labels == ReadingLabel.STATIC) > 0.8


def test_the_local_grid_leaves_lone_returns_unlabelled(room_scans):
    # A box on floor seen free, and one stray return (a leaf, dust) on that floor between beams that
    # reach the far wall. The map calls both dynamic; the local grid only the box.
    scan = _scans(1, world=np.vstack((room_segments(), BOX)), start=30)[0]
    stray = 110  # 0.61 rad right of the heading: the far wall lies 6.9 m away there
    assert scan.ranges[stray - 1] > 3.0 and scan.ranges[stray + 1] > 3.0
    ranges = scan.ranges.copy()
    ranges[stray] = 1.5
    scan = Scan.from_ranges(scan.stamp, ranges, scan.angles[0], scan.angles[1] - scan.angles[0], scan.max_range,
                            index=scan.index, odometry=scan.odometry)
    labelled = {}
    for mode in ("map", "local"):
        slam = _slam(f"experimental.grid.local.mode={mode}")
        for s in room_scans[:16]:
            _step(slam, s)
        out = slam.localize(scan)
        row = np.searchsorted(out.beams, stray)
        on_box = np.hypot(*(out.endpoints - BOX_IN_MAP).T) < 0.25
        labelled[mode] = (out.labels[row], np.mean(out.labels[on_box] == ReadingLabel.DYNAMIC))
    assert labelled["map"][0] == ReadingLabel.DYNAMIC
    assert labelled["local"][0] == ReadingLabel.UNLABELLED
    assert labelled["map"][1] > 0.8 and labelled["local"][1] > 0.8


def _scripted(slam: Slam, qualities: list[PoseQuality], step_m: float = 0.0) -> None:
    """Replace the scan matcher: scan k gets qualities[k], at the pose it was guessed at, or with
    ``step_m`` at a pose that much farther along x than the scan before (a robot driving)."""
    script = iter(qualities)
    count = iter(range(10**6))

    def register(thinned, guesses):
        k = next(count)
        pose = guesses[0].pose if step_m == 0 else Pose(step_m * k, 0.0, 0.0)
        return pose, 0.5, next(script)

    slam._register = register


def _blind_scans(slam: Slam, scans: list[Scan], qualities: list[PoseQuality], step_m: float = 0.0) -> list[int]:
    _scripted(slam, qualities, step_m)
    blind = []
    for k, s in enumerate(scans[:len(qualities)]):
        _step(slam, s)
        if slam.labels_from_local_grid:
            blind.append(k)
    assert slam.counts.scans_labelled_by_local_grid == len(blind)
    return blind


AUTO = ("experimental.grid.local.mode=auto", "experimental.grid.local.blind_window_s=1.125", "experimental.grid.local.blind_fraction=0.5")
PATTERN = [F, F, C, C, C] * 6  # 4 of any 10 scans not pinned: under blind_fraction, over half of it


def test_auto_turns_blind_when_most_recent_scans_fail_and_sees_again_below_half_that(room_scans):
    # 10 scans in the window. 12 pinned, then failures: blind from the 6th failure in a row (6 of 10 >
    # 0.5). The pattern that follows (4 of 10) keeps it blind (>= 0.25); back to the map once pinned
    # scans bring the window down to 2 of 10 not pinned.
    qualities = [C] * 12 + [F] * 10 + PATTERN + [C] * 12
    blind = _blind_scans(_slam(*AUTO), room_scans, qualities)
    assert blind == list(range(17, 53))


def test_auto_does_not_turn_blind_below_blind_fraction(room_scans):
    assert _blind_scans(_slam(*AUTO), room_scans, [C] * 12 + PATTERN) == []


def test_a_degenerate_match_is_pinned_only_with_odometry_or_a_robot_standing_still(room_scans,
                                                                                   room_scans_without_odometry):
    # Odometry fills in the axis a degenerate match cannot see: pinned. Without it, not pinned while the
    # robot drives; standing still, "where it was" is the right prior: pinned.
    qualities = [C] * 12 + [G] * 12
    assert _blind_scans(_slam(*AUTO), room_scans, qualities, step_m=0.05) == []
    assert _blind_scans(_slam(*AUTO), room_scans_without_odometry, qualities, step_m=0.05) == list(range(17, 24))
    off = _slam(*AUTO, "slam.use_odometry=false")  # odometry in the log but not used: not pinned either
    assert _blind_scans(off, room_scans, qualities, step_m=0.05) == list(range(17, 24))
    assert _blind_scans(_slam(*AUTO), room_scans_without_odometry, qualities) == []  # standing still


def test_no_keyframe_is_searched_for_closures_while_the_map_is_blind(room_scans):
    # The blind pattern above, the robot driving 0.1 m a scan (a keyframe every few scans). A keyframe
    # added while the map is blind is not searched; the ones before and after are.
    slam = _slam(*AUTO, "slam.loop_closure.enabled=true")
    searched = []
    detect = slam.loops.detect
    slam.loops.detect = lambda key, graph: (searched.append(key), detect(key, graph))[1]
    qualities = [C] * 12 + [F] * 10 + PATTERN + [C] * 12
    _scripted(slam, qualities, step_m=0.1)
    blind_keys, seeing_keys = [], []
    for s in room_scans[:len(qualities)]:
        before = slam.counts.keyframes
        _step(slam, s)
        if slam.counts.keyframes > before:
            # Searched on the next scan (loop_closure.on_next_scan), before that scan is judged.
            (blind_keys if slam.labels_from_local_grid else seeing_keys).append(before)
    assert blind_keys and seeing_keys
    assert slam.counts.loop_searches_blind == len(blind_keys)
    assert searched == seeing_keys[:-1]  # the last keyframe's search waits for a scan that never comes


def test_auto_needs_ten_scans_in_the_window_before_it_judges(room_scans):
    # Every scan fails from the start: the first 9 are labelled by the map all the same.
    assert _blind_scans(_slam(*AUTO), room_scans, [F] * 14) == list(range(9, 14))


# ------------------------------------------------------------ wide search
def _fake_match(*, success: bool, degenerate: bool, pose: Pose, score: float) -> SimpleNamespace:
    """What Slam._register and _add_keyframe read of a matcher's result."""
    return SimpleNamespace(
        success=success, degenerate=degenerate, pose=pose, score=score, at_window_edge=False,
        edge_on_pinned_axes=lambda: False, fused_with=lambda prior, cov: pose,
        graph_covariance=lambda min_xy, min_theta: np.diag([1e-4, 1e-4, 1e-5]),
    )


@pytest.mark.parametrize("wide_success", [False, True])
def test_a_wide_search_is_accepted_only_if_it_pins_every_axis(room_scans, wide_success):
    slam = _slam("experimental.grid.local.mode=map")
    _step(slam, room_scans[0])
    far = Pose(1.2, -0.8, 0.6)  # metres and tens of degrees from every guess
    calls = []

    def match(points, reference, guess, **window):
        wide = "max_search_points" in window
        calls.append(wide)
        if wide:
            return _fake_match(success=wide_success, degenerate=not wide_success, pose=far, score=0.9)
        return _fake_match(success=False, degenerate=False, pose=guess, score=0.1)

    slam.matcher.match = match
    out = _step(slam, room_scans[1])
    assert calls[-1] is True and calls.count(True) == 1  # every guess failed: searched wide once
    assert slam.counts.wide_searches == 1
    if wide_success:
        assert out.pose_quality is C
        assert out.pose.as_array() == pytest.approx(far.as_array(), abs=1e-3)
    else:
        # A degenerate wide match is no better than none: the scan failed, at its guess, and maps nothing.
        assert out.pose_quality is F
        assert (slam.counts.matches_failed, slam.counts.matches_degenerate) == (1, 0)
        assert out.pose.translation_norm() < 0.05
        assert slam.counts.grid_updates_skipped == 1
