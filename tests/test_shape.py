"""Shape models (paper §Image Description): d_D by hand, the moved /
distinctive / incompatible rules, bearing buckets, SLAM re-projection and
ICP + GTSAM alignment, and a scripted scene of objects seen from all round
that ends in categories."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from synthetic import box_segments, simulate_scan

from objectmap.config import CategorizationConfig, ShapeConfig
from objectmap.objects.categorization import CategoryLibrary
from objectmap.objects.image import standard_shape_image
from objectmap.objects.alignment import align_snapshots, icp_point_to_line
from objectmap.objects.dissimilarity import PointGroups, d_D, d_D_table, d_D_to_each, d_D_to_union
from objectmap.objects.freespace import FreeSpace
from objectmap.objects.shape import ImageDescription
from objectmap.objects.shape_model import ShapeModel
from objectmap.types import LocalizedScan, Pose, ReadingLabel, Scan, Snapshot, TrackingStep, TrackObservation

EPS = 0.1


# ------------------------------------------------------------------ helpers
def observe(segments, pose: Pose, k: int, rng, believed: Pose | None = None, key: int = -1):
    """Scan the world from `pose`; the snapshot is every return (the world
    holds only the object). `believed` is the pose SLAM reports (noisy)."""
    scan = simulate_scan(segments, pose, n_beams=361, fov_deg=180.0, max_range=8.0, noise_m=0.005,
                         rng=rng, stamp=float(k), index=k)
    est = believed if believed is not None else pose
    local = scan.points()
    pts = est.transform(local)
    beams = np.flatnonzero(scan.valid)
    ls = LocalizedScan(scan, est, key, Pose(), pts, beams, np.full(len(beams), ReadingLabel.DYNAMIC))
    c = pts.mean(axis=0)
    snap = Snapshot(float(k), k, pts, local, c, float(np.hypot(*(pts - c).T).max()), np.array([est.x, est.y]), key)
    return ls, snap


def around(centre, bearing: float, dist: float = 1.5) -> Pose:
    """A sensor `dist` from `centre` at `bearing`, looking at it."""
    return Pose(centre[0] + dist * math.cos(bearing), centre[1] + dist * math.sin(bearing), bearing + math.pi)


def step(stage, tid, snap, ls, k, moving=False, ended=()):
    obs = (TrackObservation(tid, snap, moving, snap.centre if snap is not None else np.zeros(2)),)
    return stage.step(TrackingStep(float(k), k, obs, tuple(ended)), ls)


def circle_model(segments, centre, cfg=None, start=0.0, n=36, seed=0, tid=1):
    """Drive a full circle round a still object, one frame per 10°."""
    rng = np.random.default_rng(seed)
    stage = ImageDescription(cfg or ShapeConfig())
    status = None
    for k in range(n):
        ls, snap = observe(segments, around(centre, start + 2 * math.pi * k / n), k, rng)
        status = step(stage, tid, snap, ls, k)[tid]
    return stage, status


def chair_segments(cx, cy, spacing=0.44, leg=0.04):
    h = spacing / 2
    return np.vstack([box_segments(cx + dx, cy + dy, leg, leg) for dx in (-h, h) for dy in (-h, h)])


# ---------------------------------------------------------------------- d_D
def test_d_D_by_hand_with_saturation_and_asymmetry():
    new = np.array([[0.0, 0.0], [0.05, 0.0], [1.0, 0.0]])
    old = np.array([[0.0, 0.0]])
    # Terms: 0/ε = 0, 0.05/0.1 = 0.5, min(1, 1/0.1) = 1 → mean 0.5.
    assert d_D(new, old, 0.1) == pytest.approx(0.5)
    # The other way round, the single old point is explained exactly.
    assert d_D(old, new, 0.1) == pytest.approx(0.0)
    # A wider ε softens: 0, 0.05/0.5, 1/0.5 → 1 ⇒ (0 + 0.1 + 1) / 3.
    assert d_D(new, old, 0.5) == pytest.approx(1.1 / 3)
    assert d_D(new, np.empty((0, 2)), 0.1) == 1.0


def test_d_D_rejects_bad_input_with_a_clear_message():
    with pytest.raises(ValueError, match="no points"):
        d_D(np.empty((0, 2)), np.zeros((1, 2)), 0.1)
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        d_D(np.zeros((3, 3)), np.zeros((1, 2)), 0.1)
    with pytest.raises(ValueError, match="epsilon_m"):
        d_D(np.zeros((1, 2)), np.zeros((1, 2)), 0.0)


def test_vectorized_tables_match_the_formula_and_the_union_bound_holds():
    rng = np.random.default_rng(3)
    a = [rng.uniform(-0.3, 0.3, (n, 2)) for n in (5, 9, 14)]
    b = [rng.uniform(-0.3, 0.3, (n, 2)) for n in (7, 3)]
    table = d_D_table(PointGroups(a), PointGroups(b), EPS)
    loop = np.array([[d_D(x, y, EPS) for y in b] for x in a])
    np.testing.assert_allclose(table, loop, atol=1e-12)
    bound = d_D_to_union(PointGroups(a), PointGroups(b), EPS)
    assert np.all(bound <= table.min(axis=1) + 1e-12)
    np.testing.assert_allclose(d_D_to_each(a[0], PointGroups(b), EPS), loop[0], atol=1e-12)
    # The model's distinctiveness test agrees with the definition, whichever shortcut it takes.
    stage = ImageDescription(ShapeConfig(align_with_slam=False))
    model = ShapeModel()
    assert model.min_d_D(a[0], EPS) == 1.0 and model.is_distinctive(a[0], EPS, 0.1)
    for k, pts in enumerate(b):
        model.add(stage._entry(_snap(pts, (3.0, 0.0), k)))
    for x, row in zip(a, loop, strict=True):
        assert model.min_d_D(x, EPS) == pytest.approx(row.min())
        for delta in (0.05, row.min(), 0.5, 0.95):
            assert model.is_distinctive(x, EPS, delta) == (row.min() >= delta)


# ---------------------------------------------------------------- free space
def _scan_at_origin(ranges, max_range=8.0):
    # Beams at −90°, −45°, 0°, 45°, 90°; sensor at the origin facing +x.
    s = Scan.from_ranges(0.0, ranges, -math.pi / 2, math.pi / 4, max_range)
    pts = s.points()
    return LocalizedScan(s, Pose(), 0, Pose(), pts, np.flatnonzero(s.valid), np.zeros(len(pts), dtype=np.int8))


def test_free_space_by_hand():
    # A point 1 m straight ahead; ε = 0.1 fans ±5.7°, which only holds the 0° beam
    # (and the bracketing rule keeps it at that beam).
    p = np.array([[1.0, 0.0]])
    assert FreeSpace(_scan_at_origin([2, 2, 2.0, 2, 2])).seen_through(p, EPS)[0]
    # The beam stops just past the point (within ε): still explained.
    assert not FreeSpace(_scan_at_origin([2, 2, 1.05, 2, 2])).seen_through(p, EPS)[0]
    # Something in front of it: occluded, unknown, not contradicted.
    assert not FreeSpace(_scan_at_origin([2, 2, 0.5, 2, 2])).seen_through(p, EPS)[0]
    # No return: free up to the max range.
    assert FreeSpace(_scan_at_origin([2, 2, 8.0, 2, 2])).seen_through(p, EPS)[0]
    # An invalid reading (NaN) says nothing.
    assert not FreeSpace(_scan_at_origin([2, 2, np.nan, 2, 2])).seen_through(p, EPS)[0]
    # Between two beams (22.5°): both bracketing beams must pass beyond it.
    q = np.array([[math.cos(math.pi / 8), math.sin(math.pi / 8)]])
    assert FreeSpace(_scan_at_origin([2, 2, 2, 2, 2])).seen_through(q, EPS)[0]
    assert not FreeSpace(_scan_at_origin([2, 2, 2, 1.0, 2])).seen_through(q, EPS)[0]
    # Behind the sensor (outside the 180° field of view): unknown.
    assert not FreeSpace(_scan_at_origin([2, 2, 2, 2, 2])).seen_through(np.array([[-1.0, 0.0]]), EPS)[0]


def test_free_space_fan_wraps_around_a_full_circle_scan():
    n = 360
    ranges = np.full(n, 3.0)
    ranges[n - 1] = 0.5  # the beam just below +180° is blocked
    s = Scan.from_ranges(0.0, ranges, -math.pi, 2 * math.pi / n, 8.0)
    ls = LocalizedScan(s, Pose(), 0, Pose(), s.points(), np.flatnonzero(s.valid), np.zeros(n, dtype=np.int8))
    free = FreeSpace(ls)
    # A point at 180°, 1 m away: its ±5.7° fan spans the seam and includes the blocked beam.
    assert not free.seen_through(np.array([[-1.0, 0.0]]), EPS)[0]
    assert free.seen_through(np.array([[0.0, -1.0]]), EPS)[0]


# ------------------------------------------------------------ model buckets
def _snap(points, viewpoint, k=0):
    pts = np.asarray(points, dtype=np.float64)
    c = pts.mean(axis=0)
    return Snapshot(float(k), k, pts, pts, c, 0.1, np.asarray(viewpoint, dtype=np.float64))


def test_bucket_counting_and_completeness_from_six_bearings():
    stage = ImageDescription(ShapeConfig(align_with_slam=False))
    ring = 0.2 * np.column_stack((np.cos(np.linspace(0, 2 * math.pi, 60)), np.sin(np.linspace(0, 2 * math.pi, 60))))
    model = ShapeModel(6)
    for k, deg in enumerate((30, 90, 150, 210, 270, 330)):
        b = math.radians(deg)
        entry = stage._entry(_snap(ring, (2 * math.cos(b), 2 * math.sin(b)), k))
        model.add(entry)
        assert model.buckets_filled == k + 1
        assert model.complete == (k == 5)
    np.testing.assert_array_equal(model.buckets(), [0, 1, 2, 3, 4, 5])
    np.testing.assert_allclose(np.degrees(model.bearings()), [30, 90, 150, -150, -90, -30], atol=1e-6)
    np.testing.assert_array_equal(model.bucket_counts(), [1] * 6)


# ---------------------------------------------------------- the three rules
def test_distinctive_snapshot_is_added_and_a_redundant_one_is_not():
    rng = np.random.default_rng(0)
    segs = box_segments(0, 0, 0.4, 0.4)
    stage = ImageDescription(ShapeConfig(align_with_slam=False))
    ls, s0 = observe(segs, around((0, 0), 0.0), 0, rng)
    assert step(stage, 1, s0, ls, 0)[1].event == "added"
    # Same view again (fresh noise): d_D ≈ 0 < δ_N, same bucket → not added.
    ls, s1 = observe(segs, around((0, 0), 0.0), 1, rng)
    st = step(stage, 1, s1, ls, 1)[1]
    assert st.event == "not_distinctive" and st.n_snapshots == 1
    # 45° round, still in the first 60° bucket: a new face is visible → d_D ≥ δ_N, added.
    ls, s2 = observe(segs, around((0, 0), math.radians(45)), 2, rng)
    assert d_D(s2.points, s0.points, EPS) >= 0.1
    st = step(stage, 1, s2, ls, 2)[1]
    assert st.event == "added" and st.n_snapshots == 2 and st.changed


def test_moved_object_discards_the_model():
    rng = np.random.default_rng(1)
    stage = ImageDescription(ShapeConfig(align_with_slam=False))
    view = around((0, 0), 0.0)
    ls, s0 = observe(box_segments(0, 0, 0.4, 0.4), view, 0, rng)
    step(stage, 1, s0, ls, 0)
    ls, s1 = observe(box_segments(0, 0, 0.4, 0.4), around((0, 0), math.radians(30)), 1, rng)
    assert step(stage, 1, s1, ls, 1)[1].n_snapshots == 2  # d_D ≈ 0.3: distinct, not moved
    # The box is pushed 30 cm towards the sensor: its face is now 3ε from where it was.
    pushed = box_segments(0.3 * math.cos(math.radians(30)), 0.3 * math.sin(math.radians(30)), 0.4, 0.4)
    ls, s2 = observe(pushed, around((0, 0), math.radians(30)), 2, rng)
    assert d_D(s2.points, s1.points, EPS) > 0.5
    st = step(stage, 1, s2, ls, 2)[1]
    assert st.event == "moved" and st.n_snapshots == 0 and st.state == "tracking"
    # The next still frame starts a new model.
    ls, s3 = observe(pushed, around((0, 0), math.radians(30)), 3, rng)
    assert step(stage, 1, s3, ls, 3)[1].n_snapshots == 1


def test_moving_tracker_never_grows_a_model_and_loses_its_old_one():
    rng = np.random.default_rng(2)
    stage = ImageDescription(ShapeConfig(align_with_slam=False))
    segs = box_segments(0, 0, 0.4, 0.4)
    ls, s0 = observe(segs, around((0, 0), 0.0), 0, rng)
    assert step(stage, 1, s0, ls, 0)[1].n_snapshots == 1
    for k in range(1, 4):
        ls, s = observe(segs, around((0, 0), k * 1.0), k, rng)
        st = step(stage, 1, s, ls, k, moving=True)[1]
        assert st.event == "moving" and st.n_snapshots == 0 and st.state == "moving"


def test_snapshot_with_a_departed_passer_by_is_dropped_as_incompatible():
    rng = np.random.default_rng(3)
    box = box_segments(0, 0, 0.4, 0.4)
    legs = np.vstack([box_segments(-0.3, y, 0.08, 0.08) for y in (0.4, 0.55)])
    stage = ImageDescription(ShapeConfig(align_with_slam=False))
    # Frame 0: a person stands by the box and is clustered with it.
    ls, s0 = observe(np.vstack([box, legs]), around((0, 0), math.radians(200)), 0, rng)
    step(stage, 1, s0, ls, 0)
    # Frame 1, 30° further round: the person has left. The box-only view is
    # distinctive and added, and its beams pass through where the person
    # stood: snapshot 0 is contradicted in part (its box part is not) and dropped.
    ls, s1 = observe(box, around((0, 0), math.radians(230)), 1, rng)
    through = FreeSpace(ls).seen_through(s0.points, EPS)
    assert 0.1 < through.mean() < 0.5
    assert not FreeSpace(ls).seen_through(s1.points, EPS).any()
    st = step(stage, 1, s1, ls, 1)[1]
    assert st.event == "added" and st.dropped == 1
    assert stage.model(1).snapshots == (s1,)


def test_far_side_of_a_model_is_not_contradicted_by_a_view_of_the_near_side():
    rng = np.random.default_rng(4)
    box = box_segments(0, 0, 0.4, 0.4)
    _, s0 = observe(box, around((0, 0), math.pi), 0, rng)
    ls1, _ = observe(box, around((0, 0), 0.0), 1, rng)
    assert not FreeSpace(ls1).seen_through(s0.points, EPS).any()


def test_ended_trackers_drop_models_but_classified_ones_are_retained():
    rng = np.random.default_rng(5)
    stage = ImageDescription(ShapeConfig(align_with_slam=False))
    segs = box_segments(0, 0, 0.4, 0.4)
    ls, s = observe(segs, around((0, 0), 0.0), 0, rng)
    step(stage, 1, s, ls, 0)
    step(stage, 2, s, ls, 0)
    stage.apply_classification(2, "classified", 7)
    st = step(stage, 2, s, ls, 1)[2]
    assert st.state == "classified" and st.event == "frozen" and st.category == 7
    # Both end: 1 is forgotten, 2's model is kept for the scene.
    stage.step(TrackingStep(2.0, 2, (), (1, 2)), ls)
    assert stage.live_ids == ()
    assert 1 not in stage.retained and stage.retained_categories[2] == 7
    assert stage.model(2) is stage.retained[2] and len(stage.retained[2]) == 1
    with pytest.raises(KeyError, match="no live tracker 1"):
        stage.apply_classification(1, "classified", 0)


# ------------------------------------------------------- SLAM re-projection
class Lookup:
    """A stand-in for the SLAM facade: per-key poses and a covariance."""

    def __init__(self, cov=None):
        self.poses: dict[int, Pose] = {}
        self.cov = cov

    def keyframe_pose(self, key: int) -> Pose:
        return self.poses[key]

    def keyframe_covariance(self, key: int):
        return self.cov


def test_model_is_reprojected_when_slam_moves_a_keyframe():
    rng = np.random.default_rng(6)
    look = Lookup()
    stage = ImageDescription(ShapeConfig(), look)
    segs = box_segments(0, 0, 0.4, 0.4)
    view = around((0, 0), 0.0)
    look.poses[0] = view
    ls, s = observe(segs, view, 0, rng, key=0)
    step(stage, 1, s, ls, 0)
    before = stage.model(1).points().copy()
    # A loop closure shifts keyframe 0 by 5 cm in y: the model follows it.
    look.poses[0] = Pose(view.x, view.y + 0.05, view.theta)
    st = step(stage, 1, None, ls, 1)[1]
    assert st.changed and st.event == "missed"
    np.testing.assert_allclose(stage.model(1).points() - before, [[0.0, 0.05]] * len(before), atol=1e-9)
    bad = ImageDescription(ShapeConfig(), Lookup(cov=np.ones((2, 2))))
    bad.poses.poses[0] = view
    with pytest.raises(ValueError, match=r"keyframe_covariance\(0\)"):
        step(bad, 1, s, ls, 0)


def test_icp_recovers_a_known_misalignment():
    rng = np.random.default_rng(7)
    _, s = observe(box_segments(0, 0, 0.5, 0.3), around((0, 0), 0.7), 0, rng)
    shift = Pose(0.03, -0.02, math.radians(2))
    res = icp_point_to_line(shift.transform(s.points), s.points, EPS)
    assert res.ok
    undo = res.correction.compose(shift)
    assert undo.translation_norm() < 5e-3 and abs(undo.theta) < math.radians(0.3)
    # With one snapshot there is nothing to align against.
    assert align_snapshots([], np.empty(0), EPS) == []


def _spread(snapshots, radius):
    """Mean distance from each model point to the nearest point of another
    snapshot, over points that overlap another snapshot (within `radius`)."""
    out = []
    for i, s in enumerate(snapshots):
        others = np.concatenate([t for j, t in enumerate(snapshots) if j != i])
        d, _ = cKDTree(others).query(s, distance_upper_bound=radius)
        out.append(d[np.isfinite(d)])
    return float(np.concatenate(out).mean())


def test_alignment_reduces_the_spread_of_a_model_built_with_noisy_poses():
    sigma = np.array([0.03, 0.03, math.radians(1.0)])
    segs = box_segments(0, 0, 0.5, 0.3, angle_deg=17)
    results = {}
    for align in (True, False):
        rng = np.random.default_rng(11)
        look = Lookup(cov=np.diag(sigma**2))
        # δ_M = 1 turns the moved test off: independent 3 cm / 1° errors on
        # successive frames would otherwise read as motion.
        stage = ImageDescription(ShapeConfig(align_with_slam=align, delta_M=1.0), look)
        for k in range(36):
            true = around((0, 0), 2 * math.pi * k / 36)
            believed = true.compose(Pose.from_array(rng.normal(0.0, sigma)))
            look.poses[k] = believed
            ls, s = observe(segs, true, k, rng, believed=believed, key=k)
            st = step(stage, 1, s, ls, k)[1]
        assert st.complete
        results[align] = _spread(st.snapshots, 2 * EPS)
    assert results[True] < 0.7 * results[False]


# --------------------------------------------------- scripted scene → classes
def test_scripted_scene_complete_models_become_categories():
    lib = CategoryLibrary(CategorizationConfig(), EPS)
    cfg = ShapeConfig()

    def classify(segments, centre, start=0.0, seed=0):
        stage, st = circle_model(segments, centre, cfg, start=start, seed=seed)
        assert st.complete and st.state == "complete" and st.buckets_filled == 6
        res = lib.classify(standard_shape_image(st.snapshots, cfg.entropy_bins_m), complete=True, member=seed)
        stage.apply_classification(1, res.status, res.category)
        return res

    # A 40 cm box seen from all round: the first of its kind.
    first = classify(box_segments(0, 0, 0.4, 0.4), (0, 0))
    assert first.status == "new" and first.category == 0
    # A similar box elsewhere, turned 30°, circled from another start: same category.
    second = classify(box_segments(3, 1, 0.4, 0.4, angle_deg=30), (3, 1), start=0.4, seed=1)
    assert second.status == "classified" and second.category == 0 and second.distances[0] < 0.33
    # Four chair legs: a different shape, a new category.
    chair = classify(chair_segments(-2, 0), (-2, 0), seed=2)
    assert chair.status == "new" and chair.category == 1 and chair.distances[0] > 0.33
    # A 48 cm box is more than δ_C from the 40 cm one (each face is 4 cm away ⇒ d_C ≈ 0.4).
    big = classify(box_segments(0, 0, 0.48, 0.48), (0, 0), seed=3)
    assert big.status == "new" and big.category == 2
    # A 44 cm box sits between them (≈ 0.2 from both): uncertain.
    mid = classify(box_segments(0, 0, 0.44, 0.44), (0, 0), seed=4)
    assert mid.status == "uncertain" and mid.category is None and set(mid.candidates) == {0, 2}
    assert [c.members for c in lib.categories] == [(0, 1), (2,), (3,)]


# ------------------------------------------------- event-driven shape work
def _circle_with_slam(n=36, seed=12, cfg=None):
    """A box circled once with SLAM poses carrying small errors (one keyframe per frame)."""
    sigma = np.array([0.01, 0.01, math.radians(0.5)])
    rng = np.random.default_rng(seed)
    look = Lookup(cov=np.diag(sigma**2))
    stage = ImageDescription(cfg or ShapeConfig(), look)
    segs = box_segments(0, 0, 0.5, 0.3, angle_deg=17)
    statuses = []
    for k in range(n):
        true = around((0, 0), 2 * math.pi * k / n)
        believed = true.compose(Pose.from_array(rng.normal(0.0, sigma)))
        look.poses[k] = believed
        ls, s = observe(segs, true, k, rng, believed=believed, key=k)
        statuses.append(step(stage, 1, s, ls, k)[1])
    return stage, look, statuses


def test_models_are_aligned_when_they_fill_a_bucket_not_on_every_snapshot():
    stage, _, statuses = _circle_with_slam()
    added = sum(st.event == "added" for st in statuses)
    assert statuses[-1].complete and added > 6
    # Aligned at each new bucket (six) and after every few snapshots, never per snapshot.
    assert 6 <= stage.alignments < added
    filled = [0] + [st.buckets_filled for st in statuses]
    assert [st.grew for st in statuses] == [b > a for a, b in zip(filled, filled[1:])]
    # A frame that filled a bucket hands categorization a fully aligned model.
    model = stage.model(1)
    for k in [i for i, st in enumerate(statuses) if st.grew and st.n_snapshots > 1][-1:]:
        assert statuses[k].changed
    assert all(e.aligned is not None for e in model.entries)


@pytest.mark.parametrize("budget", [0, 1])
def test_alignments_keep_to_the_per_scan_budget_and_none_waits_for_ever(budget):
    # Two trackers on the same views: their alignments fall due on the same frames.
    sigma = np.array([0.01, 0.01, math.radians(0.5)])
    rng = np.random.default_rng(12)
    look = Lookup(cov=np.diag(sigma**2))
    stage = ImageDescription(ShapeConfig(max_alignments_per_scan=budget), look)
    segs = box_segments(0, 0, 0.5, 0.3, angle_deg=17)
    per_frame, waited = [], []
    for k in range(36):
        true = around((0, 0), 2 * math.pi * k / 36)
        believed = true.compose(Pose.from_array(rng.normal(0.0, sigma)))
        look.poses[k] = believed
        ls, snap = observe(segs, true, k, rng, believed=believed, key=k)
        before = stage.alignments
        obs = tuple(TrackObservation(tid, snap, False, snap.centre) for tid in (1, 2))
        stage.step(TrackingStep(float(k), k, obs, ()), ls)
        per_frame.append(stage.alignments - before)
        waited.append(sum(stage._tracks[t].waiting_since is not None for t in (1, 2)))
    if budget == 0:
        assert max(per_frame) == 2 and stage.alignments_deferred == 0
    else:
        assert max(per_frame) == 1 and stage.alignments_deferred > 0
        # A model that waited was aligned on the next frame, before any newer one.
        assert all(w == 0 or nxt == 1 for w, nxt in zip(waited, per_frame[1:]))
    for t in (1, 2):
        assert stage.model(t).complete and all(e.aligned is not None for e in stage.model(t).entries)


def test_pair_links_survive_a_rigid_move_and_are_redone_when_one_snapshot_moves():
    stage, look, statuses = _circle_with_slam()
    tr = stage._tracks[1]
    links = dict(tr.pairs)
    assert links
    before = stage.model(1).points().copy()
    count = stage.alignments
    # A loop closure that moves every keyframe by the same rigid motion.
    shift = Pose(0.3, -0.2, 0.05)
    for k in list(look.poses):
        look.poses[k] = shift.compose(look.poses[k])
    view = around((0, 0), 0.0)
    ls, _ = observe(box_segments(0, 0, 0.5, 0.3, angle_deg=17), view, 99, np.random.default_rng(0),
                    believed=shift.compose(view))
    st = step(stage, 1, None, ls, 99)[1]
    assert st.changed and stage.alignments == count
    assert all(tr.pairs[k] is v for k, v in links.items() if k in tr.pairs) and len(tr.pairs) == len(links)
    np.testing.assert_allclose(stage.model(1).points(), shift.transform(before), atol=1e-9)
    # One keyframe alone moves 5 cm: its links are measured again, the model re-aligned.
    key = stage.model(1).entries[0].snapshot.key
    look.poses[key] = Pose(look.poses[key].x + 0.05, look.poses[key].y, look.poses[key].theta)
    step(stage, 1, None, ls, 100)
    assert stage.alignments == count + 1
    uid = stage.model(1).entries[0].uid
    assert all(tr.pairs[k] is not links.get(k) for k in tr.pairs if uid in k)


def test_standard_image_is_cached_until_the_model_changes():
    stage, _, _ = _circle_with_slam(n=12)
    model = stage.model(1)
    image = stage.standard_image(1)
    assert stage.standard_image(1) is image
    np.testing.assert_allclose(image.points(), standard_shape_image(model.snapshot_points()).points())
    model.remove(np.eye(len(model), dtype=bool)[0])
    assert stage.standard_image(1) is not image
    with pytest.raises(KeyError, match="no live tracker 5"):
        stage.standard_image(5)


def test_incremental_centre_is_the_minimum_enclosing_circle():
    from objectmap.objects.image import minimum_enclosing_circle

    stage, _, _ = _circle_with_slam(n=18, cfg=ShapeConfig(align_with_slam=False))
    model = stage.model(1)
    centre, _ = minimum_enclosing_circle(model.points())
    np.testing.assert_allclose(model.centre(), centre, atol=1e-9)


def test_public_names_of_the_split_modules_are_importable_from_shape():
    from objectmap import geometry
    from objectmap.objects import alignment, dissimilarity, freespace, shape, shape_model

    homes = (geometry, alignment, dissimilarity, freespace, shape_model)
    for name in shape.__all__:
        obj = getattr(shape, name)
        defined_here = getattr(obj, "__module__", None) == shape.__name__
        # Otherwise the very object of a split module (surface_normals is geometry.pca_normals).
        assert defined_here or any(v is obj for m in homes for v in vars(m).values()), name
    assert shape.surface_normals is geometry.pca_normals and shape.d_D is dissimilarity.d_D


def test_closed_form_adjoint_matches_gtsam():
    import gtsam

    from objectmap.objects.alignment import adjoint

    for p in (Pose(0.3, -0.7, 0.4), Pose(-2.0, 1.5, -2.9)):
        np.testing.assert_allclose(adjoint(p), gtsam.Pose2(p.x, p.y, p.theta).AdjointMap(), atol=1e-12)
