"""Object discovery end to end: synthetic laser scans through SLAM and the
paper's four stages (Modayil & Kuipers, Figures 2, 3 and 5).

The main scenario, in the world frame of ``room_segments()`` (12 m × 8 m):

1. **Survey.** The robot drives the length of the empty room. Every patch of
   floor it sees free becomes *transient*; walls, cabinets and the pillar stay
   *permanent*.
2. **Box 1.** A 0.5 m × 0.3 m box now stands on surveyed floor. The robot
   circles it at 1.5 m, one scan per 15° of bearing (four per 60° bucket of
   paper footnote 3), so its shape model completes and, the library being
   empty, founds category 0.
3. **Bin.** A round bin (a 12-gon of radius 0.3 m) elsewhere on surveyed
   floor is circled too: a different shape.
4. **Box 2.** A second box of the same size, turned by another angle, on
   surveyed floor at the other end of the room, circled: it should be
   recognised as category 0.
5. **Pedestrian.** While the robot leaves, a person (a 0.18 m 8-gon) walks
   across surveyed floor: the amorphous moving object of Figure 5(d).

A second, short scenario has two walkers pass each other side by side, close
enough that their readings fuse into one snapshot (paper §Tracking: trackers
"lose [individuals] when they get too close together").

Ground truth comes from the simulator: for each beam, which prop it hit. The
SLAM map frame is the first scan's sensor frame, so true positions are moved
into it with the first true pose.

Configuration: the paper's defaults (δ_I = 0.5 m, δ_T = 1 m, δ_R = 0.01 m,
δ_M = 0.5, δ_N = 0.1, δ_C = 0.33, six buckets) and the package defaults for
everything else — this small world needs no override. The one override, in
the last test, is explained there. 240 beams over 360° (1.5°) and 15° steps
around each object keep the file fast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from synthetic import Prop, SimFrame, arc_path, box_segments, circle_segments, line_path, room_segments, simulate_run

from objectmap import Pipeline, load_config
from objectmap.objects.image import standard_shape_image
from objectmap.objects.tracking import EndReason
from objectmap.pipeline import StepResult
from objectmap.types import Pose, ReadingLabel

DT_S = 0.5  # 2 Hz: circling at 15° a scan is then 30°/s, 0.8 m/s at 1.5 m
SCAN = {"n_beams": 240, "fov_deg": 360.0, "noise_m": 0.01}
ODOMETRY_NOISE = {"odom_sigma_xy_m": 0.01, "odom_sigma_theta_deg": 0.3}
CIRCLE_STEP_DEG = 15.0
# The room's walls sit on round coordinates. Starting the survey (hence the map
# frame) off the 5 cm cell lattice keeps them from lying exactly on cell edges,
# where half the wall endpoints would fall in the footnote-1 rim in front of
# the wall: an artefact of the synthetic world that no real wall has.
SURVEY_START = (5.013, -0.321)

BOX_W_M, BOX_H_M = 0.5, 0.3
BOX1 = (-3.5, -1.0, 20.0)  # x, y, angle in degrees
BOX2 = (3.6, -1.6, -35.0)
BIN = (-0.5, 1.7, 0.3)  # x, y, radius
PERSON_RADIUS_M = 0.18
PERSON_SPEED_MPS = 0.5
PERSON_EARLY = 5  # the person appears this many scans before the robot leaves
# A tracker is taken to follow a prop when its position is this close to the
# prop's true centre (snapshot centres of a box seen from one side sit up to
# ~0.2 m off its centre).
FOLLOW_M = 0.45


@dataclass(frozen=True, eq=False)
class Run:
    """One scenario driven through the pipeline, with its ground truth."""

    props: tuple[Prop, ...]
    frames: tuple[SimFrame, ...]
    results: tuple[StepResult, ...]
    legs: dict[str, range]  # leg name -> its scan indices
    pipe: Pipeline

    @property
    def to_map(self) -> Pose:
        """World → SLAM map frame (the first scan's sensor frame)."""
        return self.frames[0].pose.inverse()

    def prop(self, name: str) -> int:
        return [p.name for p in self.props].index(name)

    def true_centre(self, name: str, k: int) -> np.ndarray | None:
        c = self.props[self.prop(name)].centre(self.frames[k].scan.stamp)
        return None if c is None else self.to_map.transform(c)[0]

    def follows(self, name: str, k: int) -> list:
        """The TrackStatus of scan k whose position is on prop `name`."""
        c = self.true_centre(name, k)
        if c is None:
            return []
        return [t for t in self.results[k].tracks if math.hypot(t.x - c[0], t.y - c[1]) < FOLLOW_M]

    def tracker_ids(self, name: str, scans) -> set[int]:
        return {t.id for k in scans for t in self.follows(name, k)}

    def label_fractions(self, name: str, scans) -> tuple[int, np.ndarray]:
        """Readings that hit prop `name` over `scans`, and the fraction of them
        with each ReadingLabel (STATIC, DYNAMIC, UNLABELLED)."""
        k_prop = self.prop(name)
        labels = np.concatenate(
            [self.results[k].localized.labels[self.frames[k].hit[self.results[k].localized.beams] == k_prop] for k in scans]
        )
        return len(labels), np.bincount(labels, minlength=len(ReadingLabel)) / max(len(labels), 1)


def _legs(*legs: tuple[str, list[Pose]]) -> tuple[list[Pose], dict[str, range]]:
    poses, spans = [], {}
    for name, leg in legs:
        spans[name] = range(len(poses), len(poses) + len(leg))
        poses += leg
    return poses, spans


def _link(a: Pose, b: Pose, step_m: float) -> list[Pose]:
    """Straight poses strictly between two legs' end and start."""
    return line_path((a.x, a.y), (b.x, b.y), step_m)[1:-1]


def _drive(props: list[Prop], poses: list[Pose], legs: dict[str, range], seed: int, dt_s: float = DT_S,
           overrides: tuple[str, ...] = (), categories=None) -> Run:
    frames = simulate_run(props, poses, dt_s=dt_s, seed=seed, **ODOMETRY_NOISE, **SCAN)
    pipe = Pipeline(load_config(overrides=list(overrides)), categories=categories)
    results = tuple(pipe.step(f.scan) for f in frames)
    pipe.finish()
    return Run(tuple(props), tuple(frames), results, legs, pipe)


def room_scenario() -> Run:
    """The main scenario (module doc), driven through a default pipeline."""
    box1_circle = arc_path(BOX1[:2], 1.5, 170.0, 360.0 + CIRCLE_STEP_DEG, CIRCLE_STEP_DEG)
    bin_circle = arc_path(BIN[:2], 1.4, 200.0, 360.0 + CIRCLE_STEP_DEG, CIRCLE_STEP_DEG)
    box2_circle = arc_path(BOX2[:2], 1.5, 150.0, 360.0 + CIRCLE_STEP_DEG, CIRCLE_STEP_DEG)
    survey = line_path(SURVEY_START, (box1_circle[0].x, box1_circle[0].y), 0.4)[:-1]
    leave = line_path((box2_circle[-1].x, box2_circle[-1].y), (-0.5, -0.6), 0.3)[1:]
    poses, legs = _legs(
        ("survey", survey),
        ("box1", box1_circle),
        ("to_bin", _link(box1_circle[-1], bin_circle[0], 0.4)),
        ("bin", bin_circle),
        ("to_box2", _link(bin_circle[-1], box2_circle[0], 0.4)),
        ("box2", box2_circle),
        ("leave", leave),
    )

    def on(leg: str, scans_early: int = 0) -> float:
        # Just before that leg's first scan, so the prop is there for it.
        return (legs[leg].start - scans_early) * DT_S - DT_S / 2

    props = [
        Prop("room", room_segments()),
        Prop("box1", box_segments(*BOX1[:2], BOX_W_M, BOX_H_M, BOX1[2]), on_s=on("box1")),
        Prop("bin", circle_segments(*BIN, sides=12), on_s=on("to_bin")),
        Prop("box2", box_segments(*BOX2[:2], BOX_W_M, BOX_H_M, BOX2[2]), on_s=on("to_box2")),
        # Walks east along y = −3 from the last few scans of the box-2 circle on.
        Prop("person", circle_segments(-0.5, -3.0, PERSON_RADIUS_M, sides=8), on_s=on("leave", PERSON_EARLY),
             velocity_mps=(PERSON_SPEED_MPS, 0.0)),
    ]
    return _drive(props, poses, legs, seed=1)


@pytest.fixture(scope="module")
def room_run() -> Run:
    return room_scenario()


# ------------------------------------------------------------------ labels
def test_slam_follows_the_true_trajectory(room_run):
    """Precondition for everything below: the map is the world (measured: 6 mm at worst)."""
    run = room_run
    err = [
        math.hypot(*(np.array([r.localized.pose.x, r.localized.pose.y]) - run.to_map.transform([[f.pose.x, f.pose.y]])[0]))
        for r, f in zip(run.results, run.frames, strict=True)
    ]
    assert max(err) < 0.05


def test_new_objects_read_dynamic_and_walls_static(room_run):
    run = room_run
    # The empty room: no reading is dynamic. What stands alone in front of open space when first seen (the
    # pillar) is a first-sight snapshot, but it never shows motion against free space, so no tracker of the
    # survey is proven, reported as anything but unknown, or described.
    survey = run.legs["survey"]
    snaps = [s for k in survey for s in run.results[k].objects.snapshots]
    assert all(s.first_sight for s in snaps)
    assert not any(o.proven for k in survey for o in run.results[k].objects.tracking.observations)
    assert all(t.kind == "unknown" for k in survey for t in run.results[k].tracks)
    survey_ids = {o.track_id for k in survey for o in run.results[k].objects.tracking.observations}
    assert not survey_ids & {r.track_id for r in run.pipe.objects.history.records()}
    # Walls, cabinets and the pillar, over the whole run (measured: 93 % static,
    # 0 % dynamic, the rest on the footnote-1 rim or not yet observed).
    n, (static, dynamic, _) = run.label_fractions("room", range(len(run.frames)))
    assert n > 20000
    assert static > 0.85
    assert dynamic < 0.005
    # Each object stands where free space was seen: its readings are dynamic
    # from the first scan it is there (measured: 100 % for all four).
    for name, leg in (("box1", "box1"), ("bin", "to_bin"), ("box2", "to_box2"), ("person", "leave")):
        scans = range(run.legs[leg].start - (PERSON_EARLY if name == "person" else 0), len(run.frames))
        n, (static, dynamic, _) = run.label_fractions(name, scans)
        assert n > 50, name
        assert dynamic > 0.97, name
        assert static == 0.0, name


# ------------------------------------------------------- still objects
def _only_tracker(run: Run, name: str, scans) -> int:
    ids = run.tracker_ids(name, scans)
    assert len(ids) == 1, f"{name}: followed by trackers {sorted(ids)}, expected one"
    return ids.pop()


def _statuses(run: Run, track_id: int) -> list[tuple[int, object]]:
    """(scan, TrackStatus) of one tracker over its life."""
    return [(k, t) for k, r in enumerate(run.results) for t in r.tracks if t.id == track_id]


def _first_classified(run: Run, track_id: int) -> int:
    return next(k for k, t in _statuses(run, track_id) if t.category is not None)


def test_circled_box_completes_its_model_and_founds_a_category(room_run):
    run = room_run
    circle = run.legs["box1"]
    box = _only_tracker(run, "box1", circle)
    life = _statuses(run, box)
    during = [t for k, t in life if k in circle]
    assert len(during) == len(circle), "one tracker follows the box in every scan of its circle"
    assert not any(t.moving for t in during)
    k = _first_classified(run, box)
    # Measured: classified at the 18th of 26 scans, when the sixth bucket filled.
    assert k in circle
    model = run.results[k].objects.models[box]
    assert model.complete and len(model.bucket_counts) == 6 and min(model.bucket_counts) >= 1
    assert all(t.state in ("tracking", "modelling") and t.category is None for j, t in life if j < k)
    assert all(t.state == "classified" and t.category == 0 for j, t in life if j >= k)
    library = run.pipe.objects.library
    assert library.categories[0].members[0] == box


def test_second_box_joins_the_box_category_and_the_bin_founds_its_own(room_run):
    run = room_run
    objects = run.pipe.objects
    library = objects.library
    box1 = _only_tracker(run, "box1", run.legs["box1"])
    box2 = _only_tracker(run, "box2", run.legs["box2"])
    bin_ = _only_tracker(run, "bin", run.legs["bin"])
    assert len({box1, box2, bin_}) == 3

    k = _first_classified(run, box2)
    assert all(t.category == 0 and t.state == "classified" for j, t in _statuses(run, box2) if j >= k)
    assert box2 in library.categories[0].members
    # Measured: box 2 is recognised from 3 of its 6 buckets, 7 scans into its
    # circle (an incomplete model is compared by d'(instance, category) once
    # it fills incomplete_min_buckets = 3), d' = 0.21 < δ_C; its model is then
    # frozen. (A complete box 2: see the last test.)
    model2 = run.results[k].objects.models[box2]
    assert model2.buckets_filled >= 3
    image2 = standard_shape_image(list(model2.snapshots), objects.cfg.shape.entropy_bins_m)
    d_box2 = library.distances(image2, model2.complete)
    assert d_box2[0] < objects.cfg.categorization.delta_C

    # The bin completes its own model and founds category 1: its distance to
    # the box category is ≥ 0.43 (the library's bound, exact only below δ_C),
    # well above δ_C = 0.33. (A 0.22 m bin came out at 0.333: too close a call.)
    k = _first_classified(run, bin_)
    bin_model = run.results[k].objects.models[bin_]
    assert bin_model.complete
    assert all(t.category == 1 and t.state == "classified" for j, t in _statuses(run, bin_) if j >= k)
    assert library.categories[1].members == (bin_,)
    image_bin = standard_shape_image(list(bin_model.snapshots), objects.cfg.shape.entropy_bins_m)
    assert library.distances(image_bin, True)[0] > objects.cfg.categorization.delta_C
    # Nothing else founded a category: the trackers that later pick the box and
    # the bin up again from afar never complete a model.
    assert len(library) == 2


# --------------------------------------------------------------- the mover
def test_models_are_classified_only_when_they_fill_a_bearing_bucket(room_run):
    """Categorization is event-driven: a model is looked at when it fills a
    new bucket (completing is filling the last), not on every change."""
    run = room_run
    need = run.pipe.config.objects.categorization.incomplete_min_buckets
    due = changed = 0
    for r in run.results:
        for m in r.objects.models.values():
            qualifies = m.category is None and m.snapshots and (m.complete or m.buckets_filled >= need)
            due += bool(qualifies and m.grew)
            changed += bool(qualifies and m.changed)
    counts = run.pipe.objects.counts()
    attempts = sum(v for k, v in counts.items() if k.startswith("classifications_"))
    assert attempts == due and 0 < due < changed


def test_pedestrian_is_an_amorphous_mover(room_run):
    run = room_run
    present = range(run.legs["leave"].start - PERSON_EARLY, len(run.frames))
    person = _only_tracker(run, "person", present)
    life = _statuses(run, person)
    assert len(life) >= len(present) - 1, "followed from (about) its first scan to the last"
    # The moving test compares the position one moving_window_s ago: at
    # 0.5 m/s the tracker is moving from its third scan (1 s, 0.5 m) on.
    assert all(t.moving and t.state == "moving" for _, t in life[2:])
    # A mover after two moving verdicts in a row (experimental.objects.tracking.mover_min_moving_frames), to the end.
    assert all(t.kind == "mover" for _, t in life[3:])
    assert all(t.category is None and t.state != "classified" for _, t in life)
    assert all(person not in c.members for c in run.pipe.objects.library.categories)


# ------------------------------------------------------ world description
def _segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance of each point to the nearest of the segments."""
    a, b = segments[:, :2], segments[:, 2:]
    ab = b - a
    t = np.clip(np.einsum("psk,sk->ps", points[:, None, :] - a[None], ab) / (ab * ab).sum(1), 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - nearest, axis=2).min(axis=1)


def _polygon_area(v: np.ndarray) -> float:
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))


def test_scene_describes_classified_objects_and_the_mover(room_run):
    """scene.json after the run (the pipeline has finished, as ``objectmap run``
    writes it): Figure 5(d)."""
    run = room_run
    box1 = _only_tracker(run, "box1", run.legs["box1"])
    box2 = _only_tracker(run, "box2", run.legs["box2"])
    bin_ = _only_tracker(run, "bin", run.legs["bin"])
    person = _only_tracker(run, "person", range(run.legs["leave"].start, len(run.frames)))
    out = run.pipe.objects.outputs(run.pipe.slam)
    scene = out["scene.json"]
    classified = {o["id"]: o for o in scene["classified_objects"]}
    assert {i: o["category"] for i, o in classified.items()} == {box1: 0, bin_: 1, box2: 0}
    last = len(run.frames) - 1
    for name, tid in (("box1", box1), ("bin", bin_), ("box2", box2)):
        hull = np.array(classified[tid]["hull"])
        truth = run.to_map.transform(run.props[run.prop(name)].segments.reshape(-1, 2)).reshape(-1, 4)
        assert len(hull) >= 4, name
        # The hull of the shape model lies on the object's true outline
        # (measured: within 3 cm).
        assert _segment_distance(hull, truth).max() < 0.06, name
        if name != "box2":  # box 2's model is partial (frozen at 3 buckets), its hull a part of the box
            true_area = _polygon_area(run.to_map.transform(run.props[run.prop(name)].segments[:, :2]))
            assert _polygon_area(hull) == pytest.approx(true_area, rel=0.3), name  # measured +17 %, +10 %
    # The pedestrian is still live at the last scan: an amorphous moving
    # object with its trajectory, near where the person really is.
    moving = {o["id"]: o for o in scene["moving_objects"]}
    assert person in moving
    trajectory = np.array(moving[person]["trajectory"])
    assert len(trajectory) >= 10
    assert np.hypot(*(trajectory[-1, 1:] - run.true_centre("person", last))) < FOLLOW_M
    assert not set(moving) & set(classified)
    assert out["categories.json"]["categories"][0]["members"] == [box1, box2]
    assert out["categories.json"]["categories"][1]["members"] == [bin_]
    objects = {o["id"]: o for o in out["objects.json"]["objects"]}
    assert objects[person]["state"] == "moving" and objects[person]["category"] is None


# --------------------------------------------------------- merge and split
MERGE_DT_S = 0.2  # 5 Hz, so the few tenths of a second the walkers' readings touch span frames
WALKER_SPEED_MPS = 0.7
ROBOT_WATCHES_FROM = (-4.5, -2.45)


# The paper's tracker: a merge ends the trackers it fuses, movers or not.
# The paper's tracker: no claims (tracking does not feed individuation), merges end trackers.
PAPER_MERGES = ("experimental.objects.tracking.movers_survive_merges=false", "experimental.objects.tracking.mover_missing_frames_tolerated=null",
                "experimental.objects.individuation.claims=false")


def merge_scenario(overrides: tuple[str, ...] = PAPER_MERGES) -> Run:
    """Two walkers pass side by side (as the robot sees them), 0.55 m apart
    centre to centre: their readings come within δ_I and fuse into one
    snapshot for a few frames, then separate."""
    survey = line_path((3.013, -2.471), ROBOT_WATCHES_FROM, 0.4)
    # The robot stops and watches down the walkers' lanes, so it sees the two
    # side by side, neither occluding the other.
    watch = [survey[-1]] * 30
    poses, legs = _legs(("survey", survey), ("watch", watch))
    on_s = legs["watch"].start * MERGE_DT_S - MERGE_DT_S / 2
    props = [
        Prop("room", room_segments()),
        Prop("walker_a", circle_segments(-3.3, -2.2, PERSON_RADIUS_M, sides=8), on_s=on_s,
             velocity_mps=(WALKER_SPEED_MPS, 0.0)),
        Prop("walker_b", circle_segments(1.7, -2.75, PERSON_RADIUS_M, sides=8), on_s=on_s,
             velocity_mps=(-WALKER_SPEED_MPS, 0.0)),
    ]
    return _drive(props, poses, legs, seed=2, dt_s=MERGE_DT_S, overrides=overrides)


@pytest.fixture(scope="module")
def merge_run() -> Run:
    return merge_scenario()


def test_walkers_that_merge_end_their_trackers_and_new_ones_start(merge_run):
    run = merge_run
    watch = run.legs["watch"]
    ended_at = {k: run.results[k].objects.tracking.ended for k in watch}
    # The first frame where trackers end: the merge (measured: scan 36).
    k_merge = next(k for k in watch if ended_at[k])
    before = range(watch.start, k_merge)
    a = _only_tracker(run, "walker_a", before)
    b = _only_tracker(run, "walker_b", before)
    assert a != b
    assert set(ended_at[k_merge]) == {a, b}, "both trackers end in the same frame"
    reasons = {f.track_id: f.end_reason for f in run.pipe.objects.tracking.finished()}
    assert reasons[a] == reasons[b] == EndReason.MERGE
    # The fused snapshot is unexplained, so it starts a tracker of its own.
    merged = [o for o in run.results[k_merge].objects.tracking.observations if o.started]
    assert len(merged) == 1 and merged[0].snapshot is not None
    assert merged[0].track_id not in (a, b)
    # Once apart, each walker is followed again — by new trackers (the merged
    # one may continue on the nearer part; the other part starts a tracker).
    after = range(len(run.frames) - 5, len(run.frames))
    a2 = _only_tracker(run, "walker_a", after)
    b2 = _only_tracker(run, "walker_b", after)
    assert len({a, b, a2, b2}) == 4
    first_seen = {tid: next(k for k, _ in _statuses(run, tid)) for tid in (a2, b2)}
    assert min(first_seen.values()) >= k_merge
    assert not any(t.id in (a, b) for k in range(k_merge, len(run.frames)) for t in run.results[k].tracks)
    assert all(t.moving for k in after for t in run.results[k].tracks)


def test_by_default_walkers_keep_their_trackers_through_a_merge():
    # Claims (the default): each mover claims the readings deepest in its predicted extent, so the
    # fused cluster is split between them, every frame; once apart, each walker is followed by the
    # tracker it had before, and no tracker ends.
    run = merge_scenario(())
    watch = run.legs["watch"]
    before = range(watch.start, watch.start + 14)
    after = range(len(run.frames) - 5, len(run.frames))
    a, b = _only_tracker(run, "walker_a", before), _only_tracker(run, "walker_b", before)
    assert a != b
    assert _only_tracker(run, "walker_a", after) == a and _only_tracker(run, "walker_b", after) == b
    assert not any(run.results[k].objects.tracking.ended for k in watch)
    assert all(t.kind == "mover" for k in after for t in run.results[k].tracks)
    # While their readings fuse, both are seen in every frame, each on its own claim.
    fused = range(watch.start + 14, len(run.frames) - 5)
    for k in fused:
        seen = {o.track_id: o.snapshot for o in run.results[k].objects.tracking.observations}
        assert seen[a] is not None and seen[b] is not None
        assert seen[a].claimant == a and seen[b].claimant == b


def test_without_claims_movers_survive_a_merge_on_the_fused_snapshot():
    # movers_survive_merges and mover_missing_frames_tolerated without claims: one mover
    # continues on the fused snapshot, the other misses those frames, and neither ends.
    run = merge_scenario(("experimental.objects.individuation.claims=false",))
    watch = run.legs["watch"]
    before = range(watch.start, watch.start + 14)
    a, b = _only_tracker(run, "walker_a", before), _only_tracker(run, "walker_b", before)
    assert a != b
    assert not any(run.results[k].objects.tracking.ended for k in watch)


# ------------------------------------------------- a library from a past run
def test_learnt_box_category_recognises_a_complete_second_box(room_run):
    """Bootstrap across runs: the library learnt above (round-tripped through
    its JSON form) is given to a fresh pipeline that meets only box 2.

    ``incomplete_min_buckets=6`` (override) makes box 2 wait for a complete
    model, so the symmetric d_C decides, not d' of a partial view as in the
    main run. Measured: complete at the 19th of 26 scans, d_C = 0.22 < δ_C = 0.33
(to the bin category ≥ 0.61).
    """
    from objectmap.objects.categorization import CategoryLibrary

    learnt = room_run.pipe.objects.library
    library = CategoryLibrary.from_json(learnt.to_json(), cfg=learnt.cfg)
    box2_circle = arc_path(BOX2[:2], 1.5, 150.0, 360.0 + CIRCLE_STEP_DEG, CIRCLE_STEP_DEG)
    survey = line_path(SURVEY_START, (1.0, -0.3), 0.4)
    poses, legs = _legs(("survey", survey), ("to_box2", _link(survey[-1], box2_circle[0], 0.4)), ("box2", box2_circle))
    props = [
        Prop("room", room_segments()),
        Prop("box2", box_segments(*BOX2[:2], BOX_W_M, BOX_H_M, BOX2[2]), on_s=legs["box2"].start * DT_S - DT_S / 2),
    ]
    run = _drive(props, poses, legs, seed=3, overrides=("experimental.objects.categorization.incomplete_min_buckets=6",),
                 categories=library)
    pipe = run.pipe
    box = _only_tracker(run, "box2", legs["box2"])
    k = _first_classified(run, box)
    model = run.results[k].objects.models[box]
    assert model.complete
    assert [t.category for j, t in _statuses(run, box) if j == k] == [0]
    image = standard_shape_image(list(model.snapshots), pipe.config.objects.shape.entropy_bins_m)
    d = library.distances(image, True)
    assert d[0] < pipe.config.objects.categorization.delta_C < d[1]
    assert len(library) == 2 and box in library.categories[0].members
