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
from objectmap.types import LocalizedScan, Pose, PoseQuality, ReadingLabel, Scan

D, S, U = ReadingLabel.DYNAMIC, ReadingLabel.STATIC, ReadingLabel.UNLABELLED


IDENTITY = Pose()
RELATIVE = Pose(0.1, 0.0, 0.05)


def make_scan(points_sensor, labels, pose=IDENTITY, stamp=12.5, index=7, key=3, relative=RELATIVE):
    """A LocalizedScan whose valid beams end at ``points_sensor`` (sensor frame)."""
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
