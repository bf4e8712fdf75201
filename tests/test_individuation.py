"""Individuation: clustering dynamic endpoints into snapshots (paper §Individuation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from objectmap.config import IndividuationConfig
from objectmap.objects.individuation import (
    Individuation,
    cluster,
    cluster_extents,
    snapshot_extent,
)
from objectmap.types import Claim, LocalizedScan, Pose, PoseQuality, ReadingLabel, Scan

D, S, U = ReadingLabel.DYNAMIC, ReadingLabel.STATIC, ReadingLabel.UNLABELLED


IDENTITY = Pose()
RELATIVE = Pose(0.1, 0.0, 0.05)


def make_scan(points_sensor, labels, pose=IDENTITY, stamp=12.5, index=7, key=3, relative=RELATIVE,
              occupied=None, seen_free=None):
    """A LocalizedScan whose valid beams end at ``points_sensor`` (sensor frame); ``occupied`` and
    ``seen_free`` are the grid's per-reading masks (None: no grid's word, as the paper's pipeline)."""
    pts = np.asarray(points_sensor, dtype=float)
    ranges = np.hypot(pts[:, 0], pts[:, 1])
    angles = np.arctan2(pts[:, 1], pts[:, 0])
    n = len(pts)
    scan = Scan(stamp, angles, ranges, np.ones(n, bool), np.zeros(n, bool), max_range=30.0, index=index)
    return LocalizedScan(
        scan=scan,
        pose=pose,
        key=key,
        relative=relative,
        endpoints=pose.transform(pts),
        beams=np.arange(n),
        labels=np.asarray(labels, dtype=np.int8),
        occupied=None if occupied is None else np.asarray(occupied, dtype=bool),
        seen_free=None if seen_free is None else np.asarray(seen_free, dtype=bool),
    )


# ------------------------------------------------------------------ cluster
def test_points_exactly_delta_apart_are_not_close():
    assert cluster([[0.0, 0.0], [0.5, 0.0]], 0.5).tolist() == [0, 1]
    assert cluster([[0.0, 0.0], [0.0, -0.25]], 0.25).tolist() == [0, 1]


def test_points_just_under_delta_are_close():
    assert cluster([[0.0, 0.0], [0.4999, 0.0]], 0.5).tolist() == [0, 0]


def test_chain_joins_by_transitive_closure():
    # Each link is 0.4 < 0.5; the ends are 1.2 apart yet in one cluster.
    # The last point is 0.8 from the chain: a cluster of its own.
    pts = [[0.0, 0.0], [0.4, 0.0], [0.8, 0.0], [1.2, 0.0], [2.0, 0.0]]
    assert cluster(pts, 0.5).tolist() == [0, 0, 0, 0, 1]


def test_labels_numbered_by_first_point():
    pts = [[5.0, 5.0], [0.0, 0.0], [5.1, 5.0], [0.1, 0.0], [9.0, 9.0]]
    assert cluster(pts, 0.5).tolist() == [0, 1, 0, 1, 2]


def test_cluster_empty_and_single():
    assert cluster(np.zeros((0, 2)), 0.5).shape == (0,)
    assert cluster([[1.0, 2.0]], 0.5).tolist() == [0]


def test_cluster_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        cluster([1.0, 2.0, 3.0], 0.5)
    with pytest.raises(ValueError, match="delta"):
        cluster([[0.0, 0.0]], 0.0)
    with pytest.raises(ValueError, match="finite"):
        cluster([[0.0, np.nan]], 0.5)


def test_cluster_matches_brute_force_components():
    rng = np.random.default_rng(4)
    pts = rng.uniform(0, 5, size=(200, 2))
    labels = cluster(pts, 0.3)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    close = d < 0.3
    # Same cluster ⇔ connected by the transitive closure of `close`.
    reach = close.copy()
    for _ in range(8):  # repeated squaring: paths up to 256 links
        reach = (reach.astype(np.int32) @ reach.astype(np.int32)) > 0
    assert np.array_equal(labels[:, None] == labels[None, :], reach)


# ----------------------------------------------------------- snapshot extent
def test_snapshot_extent_by_hand():
    # μ = ((0+2+1)/3, (0+0+3)/3) = (1, 1); distances √2, √2, 2 → r = 2.
    centre, radius = snapshot_extent([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]])
    assert np.allclose(centre, [1.0, 1.0])
    assert radius == pytest.approx(2.0)


def test_snapshot_extent_single_point_and_empty():
    centre, radius = snapshot_extent([[3.0, -1.0]])
    assert np.allclose(centre, [3.0, -1.0]) and radius == 0.0
    with pytest.raises(ValueError, match="at least one point"):
        snapshot_extent(np.zeros((0, 2)))


def test_cluster_extents_match_snapshot_extent():
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 4, size=(60, 2))
    labels = cluster(pts, 0.4)
    centres, radii = cluster_extents(pts, labels)
    for k in range(labels.max() + 1):
        c, r = snapshot_extent(pts[labels == k])
        assert np.allclose(centres[k], c) and radii[k] == pytest.approx(r)
    with pytest.raises(ValueError, match="gaps"):
        cluster_extents([[0.0, 0.0], [1.0, 1.0]], [0, 2])


# --------------------------------------------------------------- Individuation
def test_only_dynamic_readings_make_snapshots():
    # Beams 0-2 dynamic around (2, 0); beam 3 static and beam 4 unlabelled lie
    # right next to them (0.1 m) but must neither join nor form snapshots
    # (the paper's rule: first sight off).
    pts = [[2.0, 0.0], [2.0, 0.2], [2.2, 0.1], [2.1, -0.1], [2.0, 0.3]]
    scan = make_scan(pts, [D, D, D, S, U])
    snaps = Individuation(IndividuationConfig(delta_I_m=0.5, first_sight=False)).step(scan)
    assert len(snaps) == 1
    assert snaps[0].size == 3
    assert np.allclose(snaps[0].points, pts[:3])


def test_snapshot_fields_with_a_moved_robot():
    pose = Pose(1.0, 2.0, math.pi / 2)
    # Two dynamic clusters in the sensor frame, at x≈1 and x≈3 (2 m apart).
    pts = [[1.0, 0.0], [1.0, 0.2], [1.2, 0.1], [3.0, 0.0], [3.0, 0.2]]
    scan = make_scan(pts, [D] * 5, pose=pose, stamp=4.25, index=11, key=9, relative=Pose(0.3, 0.0, 0.1))
    snaps = Individuation(IndividuationConfig(delta_I_m=0.5)).step(scan)
    assert [s.size for s in snaps] == [3, 2]
    a, b = snaps
    # Map frame: rotate by 90° and shift by (1, 2): sensor (x, y) → (1 − y, 2 + x).
    assert np.allclose(a.points, [[1.0, 3.0], [0.8, 3.0], [0.9, 3.2]])
    assert np.allclose(a.points_sensor, pts[:3])
    assert np.allclose(b.points_sensor, pts[3:])
    assert np.allclose(a.centre, [0.9, (3.0 + 3.0 + 3.2) / 3])
    assert a.radius == pytest.approx(3.2 - (3.0 + 3.0 + 3.2) / 3)  # the (0.9, 3.2) reading is farthest
    assert np.allclose(b.centre, [0.9, 5.0]) and b.radius == pytest.approx(0.1)
    for s in snaps:
        assert s.stamp == 4.25 and s.scan_index == 11 and s.key == 9
        assert s.relative == Pose(0.3, 0.0, 0.1)
        assert np.allclose(s.viewpoint, [1.0, 2.0])


def test_snapshots_ordered_by_smallest_beam():
    # Cluster X owns beams 0 and 3, cluster Y beams 1 and 2 → X first.
    pts = [[2.0, 0.0], [5.0, 0.0], [5.1, 0.0], [2.1, 0.0]]
    scan = make_scan(pts, [D] * 4)
    snaps = Individuation(IndividuationConfig(delta_I_m=0.5)).step(scan)
    assert [tuple(np.round(s.centre, 3)) for s in snaps] == [(2.05, 0.0), (5.05, 0.0)]


def test_no_dynamic_readings_gives_no_snapshots():
    scan = make_scan([[2.0, 0.0], [2.1, 0.0]], [S, U])
    assert Individuation(IndividuationConfig()).step(scan) == ()


def test_mismatched_readings_are_rejected():
    scan = make_scan([[2.0, 0.0], [2.1, 0.0]], [D, D])
    bad = LocalizedScan(scan.scan, scan.pose, scan.key, scan.relative, scan.endpoints, scan.beams, np.array([D], np.int8))
    with pytest.raises(ValueError, match="same readings"):
        Individuation(IndividuationConfig()).step(bad)


@pytest.mark.parametrize("quality", list(PoseQuality))
def test_pose_aware_individuation_takes_no_dynamic_evidence_from_a_poorly_pinned_scan(quality):
    from dataclasses import replace

    scan = replace(make_scan([[2.0, 0.0], [2.0, 0.2], [2.2, 0.1]], [D, D, D]), pose_quality=quality)
    plain, aware = Individuation(IndividuationConfig()), Individuation(IndividuationConfig(pose_aware=True))
    assert len(plain.step(scan)) == 1 and plain.trusts(scan)
    trusted = quality == PoseQuality.CONSTRAINED
    assert aware.trusts(scan) == trusted
    assert len(aware.step(scan)) == (1 if trusted else 0)


# ------------------------------------------------- tracking feeds individuation
# Scans of a laser fan: beam i points at FAN_MIN + i·FAN_INC (2 cm between beams at 2 m). The background is a
# wall 6 m away that the grid holds occupied; tests paint objects on it.
FAN_MIN, FAN_INC, WALL_M = -0.3, 0.01, 6.0


def world(n=100):
    """Per-beam ranges, labels and occupied flags of the held background wall."""
    return np.full(n, WALL_M), np.full(n, S, dtype=np.int8), np.ones(n, dtype=bool)


def fan(ranges, labels, occupied, seen_free=None, stamp=12.5, index=7):
    """A LocalizedScan of the fan: ``ranges`` per beam (inf: nothing within range); ``labels``, ``occupied``
    and ``seen_free`` per beam too, kept for the beams with a return."""
    scan = Scan.from_ranges(stamp, ranges, FAN_MIN, FAN_INC, max_range=30.0, index=index)
    beams = np.flatnonzero(scan.valid)
    r, a = scan.ranges[beams], scan.angles[beams]
    return LocalizedScan(
        scan=scan, pose=IDENTITY, key=3, relative=RELATIVE, endpoints=np.column_stack((r * np.cos(a), r * np.sin(a))),
        beams=beams, labels=np.asarray(labels, np.int8)[beams], occupied=np.asarray(occupied, bool)[beams],
        seen_free=None if seen_free is None else np.asarray(seen_free, bool)[beams],
    )


def line_scan(ys, labels, occupied=False):
    """Readings on the line x = 2 m (sensor frame) at ``ys``: a wall or people side by side, seen face on."""
    ys = np.asarray(ys, dtype=float)
    return make_scan(np.column_stack((np.full(len(ys), 2.0), ys)), labels, pose=IDENTITY,
                     occupied=np.broadcast_to(occupied, ys.shape), seen_free=np.zeros(len(ys), bool))


def person(beams=range(20, 25), r=2.0, label=U):
    """The background with a body on ``beams`` at range ``r``, its cells not held occupied."""
    ranges, labels, occupied = world()
    b = np.asarray(beams)
    ranges[b], labels[b], occupied[b] = r, label, False
    return ranges, labels, occupied


def beams_of(scan, snapshot):
    return scan.beams[snapshot.readings].tolist()


def claim_on(scan, beams, track_id=4, margin=0.3):
    """The claim a mover whose last snapshot was exactly the readings on ``beams`` would hand in."""
    rows = np.flatnonzero(np.isin(scan.beams, beams))
    centre, radius = snapshot_extent(scan.endpoints[rows])
    return Claim(track_id, centre, radius + margin)


def test_a_claim_takes_the_readings_in_its_gate_whatever_their_label():
    # A person standing on floor the grid never saw free: static-labelled but not held, and unlabelled
    # readings. Without a claim (and without first sight) the paper's individuation sees nothing there.
    ranges, labels, occupied = person()
    labels[20:25] = [S, U, S, U, U]
    scan = fan(ranges, labels, occupied, seen_free=np.isin(np.arange(100), [21]))
    ind = Individuation(IndividuationConfig(first_sight=False))
    assert ind.individuate(scan).snapshots == ()
    found = ind.individuate(scan, [claim_on(scan, range(20, 25))])
    (snap,) = found.snapshots
    assert snap.claimant == 4 and not snap.first_sight
    assert beams_of(scan, snap) == [20, 21, 22, 23, 24]
    assert snap.seen_free == pytest.approx(1 / 5) and snap.surface == 5
    # Its readings are dynamic now; the wall's stay static.
    assert (found.labels[20:25] == D).all() and (np.delete(found.labels, range(20, 25)) == S).all()
    assert (scan.labels[20:25] != D).all()  # the scan itself is not touched


def test_a_claim_never_takes_a_held_reading_unless_it_is_dynamic():
    # The person's first two readings land on cells the grid holds occupied (a wall behind a leg, a pillar):
    # known structure, not the mover's. The third is held too but dynamic: it is the mover's.
    ranges, labels, occupied = person()
    labels[20:25] = [S, S, D, U, U]
    occupied[20:23] = True
    scan = fan(ranges, labels, occupied)
    found = Individuation(IndividuationConfig()).individuate(scan, [claim_on(scan, range(20, 25))])
    (snap,) = found.snapshots
    assert snap.claimant == 4 and beams_of(scan, snap) == [22, 23, 24]
    assert found.labels[20:22].tolist() == [S, S]


def test_a_claim_takes_no_cluster_that_reaches_outside_every_gate():
    # A wall turned dynamic along x = 2, 1.2 m long, through the gate of a mover predicted at (2, 0): the
    # cluster reaches far outside the gate, so none of it is the mover's (it stays one plain snapshot).
    ys = np.arange(-0.6, 0.601, 0.025)
    claim = Claim(4, np.array([2.0, 0.0]), 0.3)
    ind = Individuation(IndividuationConfig())
    wall = line_scan(ys, [D] * len(ys), occupied=True)
    (snap,) = ind.individuate(wall, [claim]).snapshots
    assert snap.claimant is None and snap.size == len(ys)
    # The same readings within the gate alone are the mover's.
    inside = ys[np.abs(ys) <= 0.3 - 1e-9]
    (snap,) = ind.individuate(line_scan(inside, [D] * len(inside), occupied=True), [claim]).snapshots
    assert snap.claimant == 4 and snap.size == len(inside)


def test_a_claim_keeps_only_the_connected_part_reaching_deepest_into_its_extent():
    # A wide gate (a mover that missed scans) holds the mover's body about (2, 0) and, 0.6 m off (beyond
    # δ_I), a patch of clutter at its edge: the clutter does not join the claim and pull its centre.
    body, clutter = np.arange(-0.1, 0.1001, 0.025), np.arange(0.7, 0.7751, 0.025)
    scan = line_scan(np.concatenate((body, clutter)), [U] * len(body) + [D] * len(clutter))
    claim = Claim(4, np.array([2.0, 0.0]), 0.9)
    snaps = Individuation(IndividuationConfig()).individuate(scan, [claim]).snapshots
    assert [(s.claimant, s.size) for s in snaps] == [(4, len(body)), (None, len(clutter))]
    assert np.allclose(snaps[0].centre, [2.0, 0.0])


def test_a_claim_leaves_readings_nearer_another_tracker_to_it():
    # Two bodies fused into one δ_I-cluster on x = 2: the mover's (unlabelled, |y| ≤ 0.1) and a tracked still
    # object's (dynamic, y 0.325..0.475), all within the mover's gate. The other tracker's last snapshot was
    # its readings 5 cm farther away.
    mine = np.arange(-0.1, 0.1001, 0.025)
    theirs = np.arange(0.325, 0.4751, 0.025)
    scan = line_scan(np.concatenate((mine, theirs)), [U] * len(mine) + [D] * len(theirs))
    others = np.column_stack((np.full(len(theirs), 2.05), theirs))
    claim = Claim(4, np.array([2.0, 0.0]), 0.2 + 0.3)
    ind = Individuation(IndividuationConfig())
    claimed, plain = ind.individuate(scan, [claim], others).snapshots
    assert claimed.claimant == 4 and np.allclose(claimed.points[:, 1], mine)
    assert plain.claimant is None and np.allclose(plain.points[:, 1], theirs)
    # Without the other tracker's word, the mover swallows its neighbour.
    (snap,) = ind.individuate(scan, [claim]).snapshots
    assert snap.claimant == 4 and snap.size == len(mine) + len(theirs)


def test_a_claim_may_take_its_part_of_a_cluster_that_reaches_out_only_onto_another_trackers_readings():
    # As above, but the other body reaches out of the gate (to y = 0.9): those readings are the other
    # tracker's (within claim_margin_m of its last snapshot), so they do not make the cluster a wall.
    mine = np.arange(-0.1, 0.1001, 0.025)
    theirs = np.arange(0.325, 0.9001, 0.025)
    scan = line_scan(np.concatenate((mine, theirs)), [U] * len(mine) + [D] * len(theirs))
    others = np.column_stack((np.full(len(theirs), 2.05), theirs))
    claim = Claim(4, np.array([2.0, 0.0]), 0.5)
    assert theirs.max() > claim.radius  # it does reach outside the gate about (2, 0)
    ind = Individuation(IndividuationConfig())
    claimed, plain = ind.individuate(scan, [claim], others).snapshots
    assert claimed.claimant == 4 and np.allclose(claimed.points[:, 1], mine)
    assert plain.claimant is None and plain.size == len(theirs)
    # Readings outside the gate that no tracker explains would: nothing is claimed.
    assert all(s.claimant is None for s in ind.individuate(scan, [claim]).snapshots)


def test_overlapping_claims_split_a_fused_cluster_by_depth_in_each_extent():
    # Two people side by side, 0.3 m apart, their readings one δ_I-cluster; their gates overlap. Each reading
    # goes to the claim whose predicted extent it lies deepest in: here the nearer centre, as both are alike.
    ys = np.arange(-0.2875, 0.29, 0.025)  # no reading exactly half-way
    scan = line_scan(ys, [D] * len(ys))
    left, right = Claim(7, np.array([2.0, -0.15]), 0.4), Claim(9, np.array([2.0, 0.15]), 0.4)
    a, b = Individuation(IndividuationConfig()).individuate(scan, [left, right]).snapshots
    assert (a.claimant, b.claimant) == (7, 9)
    assert np.allclose(a.points[:, 1], ys[ys < 0]) and np.allclose(b.points[:, 1], ys[ys > 0])
    # Without the claims it is one snapshot: the paper's trackers lose people who walk this close.
    assert len(Individuation(IndividuationConfig()).individuate(scan).snapshots) == 1
    # Depth, not nearness: a broad mover (extent 0.4 about y = −0.45) beside a slim one (0.1 about y = 0.15).
    # A reading at y is 0.05 + y outside the broad one's extent and 0.05 − y outside the slim one's, so they
    # part at y = 0, not half-way between the centres (y = −0.15).
    ys = np.arange(-0.7875, 0.29, 0.025)
    scan = line_scan(ys, [D] * len(ys))
    broad, slim = Claim(7, np.array([2.0, -0.45]), 0.4 + 0.3), Claim(9, np.array([2.0, 0.15]), 0.1 + 0.3)
    a, b = Individuation(IndividuationConfig()).individuate(scan, [broad, slim]).snapshots
    assert (a.claimant, b.claimant) == (7, 9)
    assert np.allclose(a.points[:, 1], ys[ys < 0]) and np.allclose(b.points[:, 1], ys[ys > 0])


def test_a_claim_needs_min_points_readings_on_a_surface():
    ind = Individuation(IndividuationConfig(first_sight=False))
    # Two readings of a leg at range: fewer than min_points (3), the mover misses the scan.
    ranges, labels, occupied = person(beams=[20, 21])
    scan = fan(ranges, labels, occupied)
    assert ind.individuate(scan, [Claim(4, scan.endpoints[[20, 21]].mean(axis=0), 0.3)]).snapshots == ()
    assert Individuation(IndividuationConfig(first_sight=False, min_points=2)).individuate(
        scan, [Claim(4, scan.endpoints[[20, 21]].mean(axis=0), 0.3)]).snapshots[0].claimant == 4
    # Five returns in the gate, but scattered (leaves in a hedge): each 0.15 m off its neighbours in range,
    # so no two lie on one surface.
    ranges, labels, occupied = person()
    ranges[20:25] = [2.0, 2.15, 2.0, 2.15, 2.0]
    scan = fan(ranges, labels, occupied)
    claim = Claim(4, scan.endpoints[20:25].mean(axis=0), 0.4)
    assert np.all(np.hypot(*(scan.endpoints[20:25] - claim.centre).T) <= claim.radius)
    assert ind.individuate(scan, [claim]).snapshots == ()
    # On one surface they are a claim.
    ranges[20:25] = 2.0
    (snap,) = ind.individuate(fan(ranges, labels, occupied), [claim]).snapshots
    assert snap.claimant == 4 and snap.size == 5


def test_claims_off_is_the_papers_individuation():
    # A person half dynamic: with claims off, its claim is ignored and only the dynamic readings (beams 20
    # and 24) make a snapshot.
    ranges, labels, occupied = person()
    labels[20:25] = [D, U, S, U, D]
    scan = fan(ranges, labels, occupied)
    claim = claim_on(scan, range(20, 25))
    (snap,) = Individuation(IndividuationConfig(claims=False, first_sight=False)).individuate(scan, [claim]).snapshots
    assert snap.claimant is None and beams_of(scan, snap) == [20, 24]
    (snap,) = Individuation(IndividuationConfig(first_sight=False)).individuate(scan, [claim]).snapshots
    assert snap.claimant == 4 and beams_of(scan, snap) == [20, 21, 22, 23, 24]


# ----------------------------------------------------------------- first sight
def test_an_isolated_body_on_unheld_floor_is_a_first_sight():
    # Five readings on one surface 2 m away, none held, none dynamic, against the wall 6 m behind.
    scan = fan(*person())
    found = Individuation(IndividuationConfig()).individuate(scan)
    (snap,) = found.snapshots
    assert snap.first_sight and snap.claimant is None
    assert beams_of(scan, snap) == [20, 21, 22, 23, 24]
    assert snap.radius <= IndividuationConfig().first_sight_max_radius_m
    # Its readings keep the grid's label until its tracker shows it moved (ObjectDiscovery makes them dynamic).
    assert (found.labels == scan.labels).all()
    # Flanked by beams that return nothing (open space behind) it is one too.
    ranges, labels, occupied = person()
    ranges[[18, 19, 25, 26]] = np.inf
    scan = fan(ranges, labels, occupied)
    (snap,) = Individuation(IndividuationConfig()).individuate(scan).snapshots
    assert snap.first_sight and beams_of(scan, snap) == [20, 21, 22, 23, 24]


# Painters for the parametrized cases below: what else the scan holds beside the body.
def _held(beams, r):
    """Readings at range ``r`` on ``beams``, on cells the grid holds occupied (structure)."""
    def paint(ranges, labels, occupied):
        ranges[beams], labels[beams], occupied[beams] = r, S, True
    return paint


def _ranges(beams, r):
    """The body's own readings moved to ranges ``r``."""
    def paint(ranges, labels, occupied):
        ranges[beams] = r
    return paint


@pytest.mark.parametrize(
    "body, paint, cfg, first",
    [
        # A held reading 0.3 m from its end (within δ_I): the body touches known structure.
        (range(20, 25), _held([26], 2.3), {}, False),
        (range(20, 25), _held([26], 2.6), {}, True),  # 0.6 m: beyond δ_I
        # The beams beside it return at nearly its range (0.2 m farther, less than the 0.3 m jump): a wall
        # continuing. δ_I 0.1 so that the flank, not the neighbour test, is what decides.
        (range(20, 25), _held([25, 26], 2.2), {"delta_I_m": 0.1}, False),
        (range(20, 25), _held([25, 26], 2.4), {"delta_I_m": 0.1}, True),
        # Only one of the two beams on a side returns near: the other may be a mixed pixel, the side is open.
        (range(20, 25), _held([25, 26], [2.2, 6.0]), {"delta_I_m": 0.1}, True),
        # 45 beams at 2 m: about 0.88 m wide, radius 0.44 m > 0.35 m (a wall coming into view).
        (range(20, 65), None, {}, False),
        (range(20, 65), None, {"first_sight_max_radius_m": 0.5}, True),
        # Two readings: fewer than min_points.
        ([20, 21], None, {}, False),
        ([20, 21], None, {"min_points": 2}, True),
        # Lone returns, 0.15 m apart in range: no two neighbouring beams on one surface.
        (range(20, 25), _ranges(range(20, 25), [2.0, 2.15, 2.0, 2.15, 2.0]), {}, False),
        (range(20, 25), None, {"first_sight": False}, False),
    ],
    ids=["held-neighbour", "held-beyond-delta", "flank-continues", "flank-jumps", "one-flank-beam-open",
         "too-wide", "too-wide-allowed", "too-few", "too-few-allowed", "lone-returns", "off"],
)
def test_what_is_not_a_first_sight(body, paint, cfg, first):
    """Each way a cluster of unheld readings fails to be a first sight, beside the near miss that is one."""
    ranges, labels, occupied = person(beams=body)
    if paint is not None:
        paint(ranges, labels, occupied)
    scan = fan(ranges, labels, occupied)
    found = Individuation(IndividuationConfig(**cfg)).individuate(scan)
    if first:
        (snap,) = found.snapshots
        assert snap.first_sight and beams_of(scan, snap) == list(body)
    else:
        assert found.snapshots == ()
        assert not (found.labels == D).any()  # nothing turned dynamic


def test_unheld_readings_next_to_a_dynamic_cluster_join_it():
    # A person half on floor seen free often enough to be transient (beams 20-21 dynamic), half on floor seen
    # free too rarely: one body, one snapshot, not a first sight (it has dynamic evidence).
    ranges, labels, occupied = person()
    labels[20:22] = D
    scan = fan(ranges, labels, occupied, seen_free=np.zeros(100, bool))
    found = Individuation(IndividuationConfig()).individuate(scan)
    (snap,) = found.snapshots
    assert not snap.first_sight and snap.claimant is None
    assert beams_of(scan, snap) == [20, 21, 22, 23, 24] and (found.labels[20:25] == D).all()
    assert snap.seen_free == pytest.approx(2 / 5)  # the dynamic readings' cells were seen free
    # Without first sight, the paper's rule: the dynamic readings alone.
    (snap,) = Individuation(IndividuationConfig(first_sight=False)).individuate(scan).snapshots
    assert beams_of(scan, snap) == [20, 21]


# ------------------------------------------------- the loop through ObjectDiscovery
def test_object_discovery_keeps_movers_out_of_the_map_and_unproven_first_sights_out_of_the_world():
    # Default configuration, 8 Hz. A person walks straight away from the laser on beams 40-44 (dynamic
    # readings, 0.12 m a scan); a pillar the grid never saw (beams 70-74 at 3 m, unheld, not dynamic)
    # stands still: a first sight every scan, never motion against free space.
    from objectmap.config import ObjectsConfig
    from objectmap.objects.discovery import ObjectDiscovery

    disc = ObjectDiscovery(ObjectsConfig())
    walker, pillar = np.arange(40, 45), np.arange(70, 75)
    steps, scans = [], []
    for k in range(14):
        ranges, labels, occupied = world()
        ranges[walker], labels[walker], occupied[walker] = 2.0 + 0.12 * k, D, False
        ranges[pillar], labels[pillar], occupied[pillar] = 3.0, U, False
        scan = fan(ranges, labels, occupied, seen_free=np.isin(np.arange(100), walker), stamp=k * 0.125, index=k)
        scans.append(scan)
        steps.append(disc.step(scan))
    walker_id, pillar_id = 1, 2  # numbered by first beam
    for k, st in enumerate(steps):
        # One tracker each, all along; the pillar is a first sight every scan, the walker never.
        assert [s.first_sight for s in st.snapshots] == [False, True]
        obs = {o.track_id: o for o in st.tracking.observations}
        assert set(obs) == {walker_id, pillar_id} and st.tracking.ended == ()
        w, p = obs[walker_id], obs[pillar_id]
        # The walker is young, then a confirmed mover: its readings are kept out of the map every scan.
        assert w.proven and (w.young or w.mover)
        assert st.keep_out[walker].all()
        # The pillar's tracker is kept out while young (too young to say), then left to the map.
        assert not p.proven and not p.mover
        assert p.young == (k < 8) and st.keep_out[pillar].all() == p.young and st.keep_out[pillar].any() == p.young
        assert not np.delete(st.keep_out, np.concatenate((walker, pillar))).any()  # the wall is mapped
    mover_from = [obs.mover for st in steps for obs in st.tracking.observations if obs.track_id == walker_id].index(True)
    assert mover_from == 4  # moving from scan 3 (0.36 m), two verdicts in a row
    # Once confirmed, the mover claims its next snapshots.
    assert [st.snapshots[0].claimant for st in steps] == [None] * (mover_from + 1) + [walker_id] * (13 - mover_from)
    # The world description knows only the walker; tracks.jsonl has the pillar too, as "unknown".
    assert [r.track_id for r in disc.history.records()] == [walker_id]
    assert {t.id: t.kind for t in steps[-1].tracks} == {walker_id: "mover", pillar_id: "unknown"}
    # Without claims the map learns every reading, the paper's map.
    paper = ObjectDiscovery(ObjectsConfig(individuation=IndividuationConfig(claims=False)))
    assert not any(paper.step(scan).keep_out.any() for scan in scans)


def test_a_fragment_within_delta_I_of_a_claim_is_the_movers_not_a_new_snapshot():
    # A mover's body about (2, 0), claimed by mover 4; 0.2 m off (within δ_I = 0.5) two dynamic readings lie
    # deepest in the gate of mover 9, too few for its claim. One δ_I-cluster with mover 4's claimed readings:
    # no snapshot of their own (mover 9, strayed onto mover 4's legs, would go on beside it on them).
    body, leg = np.arange(-0.1, 0.1001, 0.025), np.array([0.3, 0.325])
    scan = line_scan(np.concatenate((body, leg)), [U] * len(body) + [D] * len(leg))
    claims = [Claim(4, np.array([2.0, 0.0]), 0.25), Claim(9, np.array([2.0, 0.35]), 0.1)]
    ind = Individuation(IndividuationConfig())
    assert [(s.claimant, s.size) for s in ind.individuate(scan, claims).snapshots] == [(4, len(body))]
    # Readings another tracker's last snapshot explains stay that tracker's.
    others = np.column_stack((np.full(len(leg), 2.0), leg + 0.05))
    snaps = ind.individuate(scan, claims, others).snapshots
    assert [(s.claimant, s.size) for s in snaps] == [(4, len(body)), (None, len(leg))]


def test_a_snapshot_says_whether_it_stands_out_from_what_lies_behind_it():
    # A body in front of the wall stands out; a patch of the wall itself turned dynamic does not.
    ind = Individuation(IndividuationConfig())
    (body,) = ind.individuate(fan(*person(label=D))).snapshots
    assert body.stands_out is True
    ranges, labels, occupied = world()
    labels[40:46], occupied[40:46] = D, False
    (patch,) = ind.individuate(fan(ranges, labels, occupied)).snapshots
    assert patch.stands_out is False
