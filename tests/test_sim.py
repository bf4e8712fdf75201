"""The 2D laser world simulator (objectmap.sim): geometry, vegetation, people,
odometry (and its absence), determinism, the CARMEN round trip, scenario
errors, the shipped scenarios and ``objectmap simulate``.

Worlds here are tiny and runs last a second or two, so the file stays fast.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from objectmap.cli import main
from objectmap.io import open_log
from objectmap.io.tum import read_tum
from objectmap.sim import (
    NO_RETURN,
    STATIC_WORLD,
    ScenarioError,
    Simulator,
    builtin_scenarios,
    load_scenario,
    read_truth,
    scenario_from_dict,
    simulate,
)
from objectmap.sim.laser import LaserSensor, foliage_ranges, raycast
from objectmap.sim.scenario import Laser
from objectmap.sim.simulate import FILES, STREAMS, odometry_step
from objectmap.sim.world import Foliage, PersonEntity, Shape, SimWorld, foliage, object_shape
from objectmap.types import Pose, wrap_angle

QUIET_LASER = {"range_noise_sigma_m": 0.0, "dropout_probability": 0.0, "mixed_pixels": {"enabled": False}}
STILL_ODOMETRY = {"sigma_xy_m_per_m": 0.0, "sigma_theta_deg_per_rad": 0.0, "sigma_theta_deg_per_m": 0.0}


def _room(**extra) -> dict:
    """A 10 m × 8 m room, the robot in the middle facing +x."""
    base = {
        "name": "room",
        "seed": 4,
        "duration_s": 1.0,
        "world": {"walls": [{"points_m": [[-5, -4], [5, -4], [5, 4], [-5, 4]], "closed": True}]},
        "robot": {"start": {"x_m": 0.0, "y_m": 0.0, "theta_deg": 0.0}},
    }
    base.update(extra)
    return base


# ------------------------------------------------------------------ geometry
def _dense(origin, angles, shape: Shape) -> np.ndarray:
    """Brute force: every beam against every primitive."""
    o = np.asarray(origin, dtype=float)
    d = np.column_stack((np.cos(angles), np.sin(angles)))
    out = np.full(len(angles), np.inf)
    for x1, y1, x2, y2 in shape.segments:
        a, e = np.array([x1, y1]) - o, np.array([x2 - x1, y2 - y1])
        den = d[:, 0] * e[1] - d[:, 1] * e[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (a[0] * e[1] - a[1] * e[0]) / den
            u = (a[0] * d[:, 1] - a[1] * d[:, 0]) / den
        ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
        out = np.where(ok, np.minimum(out, t), out)
    for cx, cy, r in shape.circles:
        c = np.array([cx, cy]) - o
        b = d @ c
        h = c @ c - r * r
        disc = b * b - h
        t = np.where(h < 0, b + np.sqrt(np.maximum(disc, 0)), b - np.sqrt(np.maximum(disc, 0)))
        ok = (disc >= 0) & (t > 1e-9)
        out = np.where(ok, np.minimum(out, t), out)
    return out


def test_beam_hits_the_nearest_surface_with_known_ranges():
    # A wall across x = 2, a post at (1, 0.5) in front of it, a drum behind it at (3, 0).
    wall = [[2.0, -1.0, 2.0, 1.0]]
    shape = Shape(wall, [[1.0, 0.5, 0.1], [3.0, 0.0, 0.3]])
    at_post = math.atan2(0.5, 1.0)
    angles = np.array([-0.3, 0.0, 0.2, at_post])
    r, k = raycast((0.0, 0.0), angles, shape)
    assert r[1] == pytest.approx(2.0, abs=1e-12) and k[1] == 0  # the wall, not the drum behind it
    assert r[3] == pytest.approx(math.hypot(1.0, 0.5) - 0.1, abs=1e-12) and k[3] == 1  # the post
    assert r[0] == pytest.approx(2.0 / math.cos(0.3), abs=1e-12) and k[0] == 0
    assert 2 not in k  # the drum is hidden everywhere
    # Beams that meet nothing: +inf and index -1; from inside a circle the ray leaves through its rim.
    r, k = raycast((0.0, 0.0), np.array([math.pi / 2, math.pi]), shape)
    assert np.all(np.isinf(r)) and np.all(k == -1)
    r, _ = raycast((3.1, 0.0), np.array([0.0]), shape)
    assert r[0] == pytest.approx(0.2, abs=1e-12)


def test_culled_raycast_equals_every_beam_against_every_primitive():
    rng = np.random.default_rng(7)
    for _ in range(60):
        ends = rng.uniform(-8, 8, (40, 2))
        seg = np.hstack((ends, ends + rng.uniform(-3, 3, (40, 2))))
        circ = np.column_stack((rng.uniform(-8, 8, (12, 2)), rng.uniform(0.02, 1.0, 12)))
        shape = Shape(seg, circ)
        origin = rng.uniform(-4, 4, 2)
        fov = rng.choice([math.pi, 1.5 * math.pi, 2 * math.pi * 359 / 360])
        angles = rng.uniform(-4, 4) + np.linspace(-fov / 2, fov / 2, int(rng.integers(30, 400)))
        r, _ = raycast(origin, angles, shape)
        ref = _dense(origin, angles, shape)
        assert np.array_equal(np.isfinite(r), np.isfinite(ref))
        np.testing.assert_allclose(r[np.isfinite(r)], ref[np.isfinite(ref)], atol=1e-9)


def test_hit_ids_name_the_static_world_and_each_entity():
    s = scenario_from_dict(_room(
        laser={**QUIET_LASER, "fov_deg": 360, "beams": 360},
        objects=[{"name": "bin", "class": "recycling_bin", "appear_s": 0.5, "pose": {"x_m": 2.0, "y_m": 0.0}}],
        people=[{"name": "pat", "path": [{"x_m": 0.0, "y_m": 2.5}]}],
    ))
    frames = list(Simulator(s, duration_s=1.0))
    before, after = frames[0], frames[-1]
    assert set(np.unique(before.beam_entity)) == {STATIC_WORLD, 2}  # the bin is not there yet
    assert set(np.unique(after.beam_entity)) == {STATIC_WORLD, 1, 2}
    forward = np.argmin(np.abs(after.scan.angles))
    assert after.beam_entity[forward] == 1
    # The bin is a circle of radius 0.25 at 2 m; the sensor sits 0.15 m ahead of the robot's centre.
    assert after.scan.ranges[forward] == pytest.approx(2.0 - 0.25 - 0.15, abs=1e-5)
    assert np.isnan(before.entity_poses[0]).all() and after.entity_poses[0].tolist() == [2.0, 0.0, 0.0]
    assert not after.entity_moving.any()


def test_no_returns_dropouts_and_mixed_pixels():
    laser = LaserSensor(Laser(fov_deg=180, beams=181, max_range_m=10, range_noise_sigma_m=0.0, dropout_probability=0.0,
                              mixed_pixels={"enabled": True, "probability": 1.0, "min_jump_m": 0.3}))
    # A box 1 m ahead in front of a wall 4 m ahead; nothing to either side.
    shape = Shape.union([Shape([[4.0, -2.0, 4.0, 2.0]]), object_shape("small_robot").placed(Pose(1.3, 0.0, math.pi / 2))])
    seg_ids = np.array([0] + [1] * (len(shape.segments) - 1), dtype=np.int32)
    rngs = {k: np.random.default_rng(i) for i, k in enumerate(("noise", "dropout", "mixed", "foliage"))}
    r, hit = laser.measure(shape, seg_ids, np.zeros(0, dtype=np.int32), Pose(), rngs)
    side = np.abs(laser.angles) > math.radians(80)
    assert np.all(r[side] == 10.0) and np.all(hit[side] == NO_RETURN)
    true_r, _ = raycast((0, 0), laser.angles, shape)
    with np.errstate(invalid="ignore"):
        changed = np.flatnonzero(np.isfinite(true_r) & (np.abs(r - true_r) > 1e-4))
    assert len(changed) >= 2  # each depth edge of the box yields a mixed pixel
    for i in changed:  # between the foreground and the background of its edge
        assert min(true_r[i - 1:i + 2]) < r[i] < max(true_r[i - 1:i + 2])
    dropper = LaserSensor(Laser(fov_deg=90, beams=2001, max_range_m=10, range_noise_sigma_m=0.0,
                                dropout_probability=0.25, mixed_pixels={"enabled": False}))
    r, hit = dropper.measure(Shape([[4.0, -5.0, 4.0, 5.0]]), np.zeros(1, dtype=np.int32), np.zeros(0, dtype=np.int32),
                             Pose(), rngs)
    gone = hit == NO_RETURN
    assert 0.2 < gone.mean() < 0.3 and np.all(r[gone] == 10.0) and np.all(r[~gone] < 10.0)


# --------------------------------------------------------------- vegetation
def _inside_polygon(x: float, y: float, poly) -> bool:
    inside = False
    for (x1, y1), (x2, y2) in zip(poly, poly[1:] + poly[:1]):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def _leaf_walk(origin, angle, polygons, circles, reach, depth) -> float:
    """One beam, the slow way: cut it wherever it meets any foliage outline,
    ask each piece's midpoint which foliage it lies in, and walk the pieces
    until the optical depth reaches ``depth``."""
    o, d = np.asarray(origin, dtype=float), np.array([math.cos(angle), math.sin(angle)])
    cuts = {0.0, reach}
    for poly, _ in polygons:
        for a, b in zip(poly, poly[1:] + poly[:1]):
            a, e = np.asarray(a, dtype=float) - o, np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
            den = d[0] * e[1] - d[1] * e[0]
            if abs(den) > 1e-12:
                t, u = (a[0] * e[1] - a[1] * e[0]) / den, (a[0] * d[1] - a[1] * d[0]) / den
                if 0.0 < t < reach and 0.0 <= u <= 1.0:
                    cuts.add(float(t))
    for (cx, cy, r), _ in circles:
        b = d @ (np.array([cx, cy]) - o)
        disc = b * b - ((cx - o[0]) ** 2 + (cy - o[1]) ** 2 - r * r)
        if disc > 0:
            cuts.update(float(t) for t in (b - math.sqrt(disc), b + math.sqrt(disc)) if 0.0 < t < reach)
    cuts = sorted(cuts)
    tau = 0.0
    for t0, t1 in zip(cuts, cuts[1:]):
        x, y = o + d * (t0 + t1) / 2.0
        rate = sum(k for poly, k in polygons if _inside_polygon(x, y, poly))
        rate += sum(k for (cx, cy, r), k in circles if math.hypot(x - cx, y - cy) < r)
        if rate > 0 and tau + rate * (t1 - t0) > depth:
            return t0 + (depth - tau) / rate
        tau += rate * (t1 - t0)
    return math.inf


def test_leaves_stop_a_beam_where_its_optical_depth_reaches_the_draw():
    # Overlapping shrubs and hedges of both windings, the origin sometimes inside one:
    # every beam against a beam-by-beam walk through the same foliage.
    rng = np.random.default_rng(11)
    for _ in range(12):
        polygons = []
        for _ in range(2):
            # Corners at jittered bearings less than π apart round a centre: star-shaped, so simple.
            centre, turn = rng.uniform(-3, 3, 2), 2 * math.pi * (np.arange(6) + rng.uniform(0, 0.8, 6)) / 6
            pts = centre + rng.uniform(0.4, 1.8, 6)[:, None] * np.column_stack((np.cos(turn), np.sin(turn)))
            pts = pts if rng.random() < 0.5 else pts[::-1]
            polygons.append(([tuple(p) for p in pts.tolist()], float(rng.uniform(0.2, 3.0))))
        circles = [((*rng.uniform(-3, 3, 2).tolist(), float(rng.uniform(0.2, 1.0))), float(rng.uniform(0.2, 3.0)))
                   for _ in range(3)]
        scenario = scenario_from_dict(_room(world={"vegetation": [
            *({"polygon_m": poly, "mean_free_path_m": 1.0 / k} for poly, k in polygons),
            *({"centre_m": c[:2], "radius_m": c[2], "mean_free_path_m": 1.0 / k} for c, k in circles),
        ]}))
        origin = tuple(rng.uniform(-2, 2, 2))
        angles = np.linspace(-math.pi, 0.99 * math.pi, 60)
        reach = np.full(60, 6.0)
        depth = rng.exponential(size=60)
        got = foliage_ranges(origin, angles, foliage(scenario), reach, depth)
        want = np.array([_leaf_walk(origin, a, polygons, circles, 6.0, z) for a, z in zip(angles, depth)])
        assert np.array_equal(np.isfinite(got), np.isfinite(want))
        np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=1e-9)
    assert np.all(np.isinf(foliage_ranges((0, 0), angles, Foliage(), reach, depth)))


SHRUB = {"name": "shrub", "centre_m": [2.5, 0.0], "radius_m": 0.4, "mean_free_path_m": 1.0}


def _shrub_room(vegetation=(SHRUB,), **extra) -> dict:
    """The robot at (0, 0) facing ``vegetation`` (by default a shrub 2.5 m
    ahead, radius 0.4 m, mean free path 1 m), the room's wall 5 m ahead
    behind it; a quiet 30° laser."""
    return _room(
        duration_s=2.0,
        world={"walls": [{"points_m": [[-5, -4], [5, -4], [5, 4], [-5, 4]], "closed": True}], "vegetation": list(vegetation)},
        laser={**QUIET_LASER, "fov_deg": 30, "beams": 121, "max_range_m": 8},
        **extra,
    )


def test_a_shrub_returns_points_that_jitter_between_scans_and_lets_some_beams_through():
    s = scenario_from_dict(_shrub_room())
    frames = list(Simulator(s))
    again = list(Simulator(s))
    assert all(np.array_equal(a.scan.ranges, b.scan.ranges) for a, b in zip(frames, again))  # seeded
    other = list(Simulator(s, seed=8))
    assert not np.array_equal(frames[3].scan.ranges, other[3].scan.ranges)
    # The exact chord of every beam through the shrub, from the sensor 0.15 m ahead of the robot's centre.
    sensor = (0.15, 0.0)
    angles = frames[0].scan.angles
    b = (2.5 - sensor[0]) * np.cos(angles)
    disc = b * b - ((2.5 - sensor[0]) ** 2 - 0.4 ** 2)
    through = disc > 0
    near, far = b - np.sqrt(np.maximum(disc, 0)), b + np.sqrt(np.maximum(disc, 0))
    wall = (5.0 - sensor[0]) / np.cos(angles)
    r = np.array([f.scan.ranges for f in frames])[:, through]
    hit = np.array([f.beam_entity for f in frames])[:, through]
    leaf = (r >= near[through] - 1e-5) & (r <= far[through] + 1e-5)
    passed = np.abs(r - wall[through]) < 1e-5
    assert np.all(leaf ^ passed)  # each beam either stops inside the shrub or reaches the wall
    assert np.all(hit == STATIC_WORLD)  # leaves and the wall are both the static world
    # P(through) = exp(-chord / mean free path), here 0.51 averaged over the beams
    expected = float(np.mean(np.exp(-(far - near)[through] / 1.0)))
    assert passed.mean() == pytest.approx(expected, abs=0.05)
    # A beam returned by leaves in one scan returns elsewhere, or passes, in the next.
    assert np.mean(np.any(np.abs(np.diff(r, axis=0)) > 0.01, axis=0)) > 0.9
    # Beams that miss the shrub are untouched by it.
    clear = np.array([f.scan.ranges for f in frames])[:, ~through & (np.abs(angles) < math.radians(14))]
    assert np.allclose(clear, wall[~through & (np.abs(angles) < math.radians(14))], atol=1e-5)


def test_a_beam_through_a_hedge_hits_the_person_behind_it():
    hedge = {"name": "hedge", "polygon_m": [[1.5, -1.0], [1.5, 1.0], [2.0, 1.0], [2.0, -1.0]], "mean_free_path_m": 0.8}
    pat = [{"name": "pat", "path": [{"x_m": 3.0, "y_m": 0.0}]}]
    s = scenario_from_dict(_shrub_room([hedge], people=pat))
    frames = list(Simulator(s))
    hit = np.concatenate([f.beam_entity for f in frames])
    r = np.concatenate([f.scan.ranges for f in frames])
    x = 0.15 + r * np.cos(np.concatenate([f.scan.angles for f in frames]))  # how far ahead each return lies
    static = hit == STATIC_WORLD
    in_hedge = static & (x < 4.0)
    assert np.all((x[in_hedge] > 1.5 - 1e-4) & (x[in_hedge] < 2.0 + 1e-4))  # the leaves, or the wall at 5 m
    assert np.allclose(x[static & ~in_hedge], 5.0, atol=1e-4)
    on_pat = hit == 1
    assert np.all(np.abs(x[on_pat] - 3.0) < 0.25)  # the legs, behind the hedge
    assert in_hedge.sum() > 20 and on_pat.sum() > 20
    # Without the hedge the person's beams are all there is; with it, some of them stop in the leaves.
    bare = scenario_from_dict(_shrub_room([], people=pat))
    bare_hit = np.concatenate([f.beam_entity for f in Simulator(bare)])
    assert 0 < on_pat.sum() < (bare_hit == 1).sum()


def test_foliage_draws_one_value_per_beam_whatever_the_world_holds():
    # A second shrub changes the beams that meet it and no other: every stream (noise,
    # dropouts, foliage) draws the same values per scan with one shrub or two.
    laser = {"fov_deg": 90, "beams": 181, "max_range_m": 8, "mixed_pixels": {"enabled": False},
             "dropout_probability": 0.1}
    left = {"name": "left", "centre_m": [2.0, 1.2], "radius_m": 0.3, "mean_free_path_m": 1.0}
    right = {"name": "right", "centre_m": [2.0, -1.2], "radius_m": 0.3, "mean_free_path_m": 1.0}
    walls = [{"points_m": [[-5, -4], [5, -4], [5, 4], [-5, 4]], "closed": True}]
    one = list(Simulator(scenario_from_dict(_room(duration_s=1.0, laser=laser, world={"walls": walls, "vegetation": [left]}))))
    two = list(Simulator(scenario_from_dict(_room(duration_s=1.0, laser=laser,
                                                  world={"walls": walls, "vegetation": [left, right]}))))
    angles = one[0].scan.angles
    rel = np.arctan2(-1.2, 2.0 - 0.15)
    half = math.asin(0.3 / math.hypot(2.0 - 0.15, 1.2))
    sees_right = np.abs(angles - rel) <= half
    differs = False
    for a, b in zip(one, two):
        assert np.array_equal(a.scan.ranges[~sees_right], b.scan.ranges[~sees_right])
        differs |= not np.array_equal(a.scan.ranges[sees_right], b.scan.ranges[sees_right])
    assert differs


# ------------------------------------------------------------------- people
def test_legs_swing_alternately_over_half_a_gait_cycle():
    s = scenario_from_dict(_room(people=[{
        "name": "walker", "speed_mps": 1.0, "gait_cycle_m": 1.2, "swing_m": 0.15, "leg_spacing_m": 0.25,
        "path": [{"x_m": -4.0, "y_m": 2.0}, {"x_m": 4.0, "y_m": 2.0}],
    }]))
    world = SimWorld(s)
    walker = world.entities[0]
    assert isinstance(walker, PersonEntity)
    # From phase -π/2 (left leg back, right forward) to +π/2 is half a cycle: 0.6 m, 0.6 s.
    t0 = 0.9  # distance 0.9 m = 3/4 cycle: phase 3π/2 ≡ -π/2
    forward = []
    for t in np.linspace(t0, t0 + 0.6, 13):
        st = walker.state(t)
        legs = st.shape.circles[:, :2]
        local = st.pose.inverse().transform(legs)
        forward.append(local[:, 0])
        assert local[:, 1] == pytest.approx([0.125, -0.125], abs=1e-9)  # side by side
        assert legs.mean(axis=0) == pytest.approx([st.pose.x, st.pose.y], abs=1e-9)  # the pose is their midpoint
        assert st.speed == pytest.approx(1.0)
    forward = np.array(forward)
    assert np.all(np.diff(forward[:, 0]) > 0) and np.all(np.diff(forward[:, 1]) < 0)
    assert forward[0] == pytest.approx([-0.15, 0.15], abs=1e-9) and forward[-1] == pytest.approx([0.15, -0.15], abs=1e-9)


def test_people_pause_change_speed_and_leave():
    s = scenario_from_dict(_room(duration_s=8.0, people=[{
        "name": "p", "appear_s": 1.0, "speed_mps": 1.0,
        "path": [{"x_m": -4, "y_m": 3}, {"x_m": -2, "y_m": 3, "pause_s": 1.0, "speed_mps": 2.0}, {"x_m": 2, "y_m": 3}],
    }]))
    p = SimWorld(s).entities[0]
    assert p.state(0.5).pose is None
    assert p.state(2.0).pose.x == pytest.approx(-3.0) and p.state(2.0).speed == pytest.approx(1.0)
    assert p.state(3.5).pose.x == pytest.approx(-2.0) and p.state(3.5).speed == 0.0  # pausing
    assert p.state(4.5).speed == pytest.approx(2.0)
    assert p.state(6.0).pose is None  # reached the end at 5 s and left


def test_orbit_circles_its_centre_at_the_radius():
    s = scenario_from_dict(_room(duration_s=30, robot={
        "start": {"x_m": -3.0, "y_m": 0.0}, "speed_mps": 0.5,
        "waypoints": [{"kind": "orbit", "centre_m": [1.0, 0.0], "radius_m": 1.2, "turns": 1.0}],
    }))
    legs = SimWorld(s).robot.legs
    arc = next(leg for leg in legs if leg.kind == "arc")
    ts = np.linspace(arc.t0, arc.t1, 50)
    poses = [SimWorld(s).robot.at(t)[0] for t in ts]
    radius = [math.hypot(p.x - 1.0, p.y) for p in poses]
    assert radius == pytest.approx([1.2] * 50, abs=1e-9)
    bearings = np.unwrap([math.atan2(p.y, p.x - 1.0) for p in poses])
    assert bearings[-1] - bearings[0] == pytest.approx(2 * math.pi)
    heading_vs_tangent = [float(wrap_angle(p.theta - (b + math.pi / 2))) for p, b in zip(poses, bearings)]
    assert heading_vs_tangent == pytest.approx([0.0] * 50, abs=1e-9)
    assert arc.speed == pytest.approx(0.5)


# ------------------------------------------------------------------ odometry
def test_odometry_without_noise_follows_the_truth_and_bias_makes_it_drift():
    z = np.zeros(4)
    step = Pose(0.1, 0.01, 0.05)
    from objectmap.sim.scenario import Odometry

    assert odometry_step(step, Odometry(**STILL_ODOMETRY), z) == step
    biased = odometry_step(step, Odometry(**STILL_ODOMETRY, scale_bias=0.02, theta_bias_deg_per_m=1.0), z)
    assert biased.x == pytest.approx(0.102) and biased.theta == pytest.approx(0.05 + math.radians(1.0) * math.hypot(0.1, 0.01))

    drive = {"start": {"x_m": -4, "y_m": -3}, "speed_mps": 0.8, "waypoints": [{"x_m": 3, "y_m": -3}, {"x_m": 3, "y_m": 2}]}
    exact = list(Simulator(scenario_from_dict(_room(duration_s=12, odometry=STILL_ODOMETRY, robot=drive))))
    first = exact[0].robot_pose
    for f in exact[::20]:
        rel = first.between(f.robot_pose)
        assert f.scan.odometry.as_array() == pytest.approx(rel.as_array(), abs=2e-6)
    drifting = list(Simulator(scenario_from_dict(_room(duration_s=12, robot=drive,
                                                       odometry={"theta_bias_deg_per_m": 0.5, "scale_bias": 0.02}))))
    end = first.between(drifting[-1].robot_pose)
    assert abs(drifting[-1].scan.odometry.theta - end.theta) > math.radians(2.0)


# --------------------------------------------------- determinism, round trip
def _digests(folder) -> dict[str, str]:
    return {name: hashlib.sha256((folder / name).read_bytes()).hexdigest() for name in FILES}


def _busy_room(**extra) -> dict:
    return _room(
        duration_s=2.0,
        objects=[{"name": "chair", "class": "chair", "pose": {"x_m": 2.5, "y_m": 1.0, "theta_deg": 20}}],
        people=[{"name": "pat", "path": [{"x_m": 3, "y_m": -2}, {"x_m": -3, "y_m": -2}]}],
        robot={"start": {"x_m": -2, "y_m": 0}, "waypoints": [{"x_m": 1, "y_m": 0.5}]},
        **extra,
    )


def test_same_seed_same_bytes_other_seed_other_log(tmp_path):
    s = scenario_from_dict(_busy_room())
    a, b, c = simulate(s, tmp_path / "a"), simulate(s, tmp_path / "b"), simulate(s, tmp_path / "c", seed=99)
    assert a.scans == b.scans == c.scans == 31
    assert _digests(tmp_path / "a") == _digests(tmp_path / "b")
    other = _digests(tmp_path / "c")
    assert other["log.clf"] != _digests(tmp_path / "a")["log.clf"]
    assert other["truth.tum"] == _digests(tmp_path / "a")["truth.tum"]  # the plan does not depend on the seed
    assert read_truth(tmp_path / "c").seed == 99


def test_log_reads_back_as_the_simulated_scans_with_the_truth_stamps(tmp_path):
    s = scenario_from_dict(_busy_room())
    frames = list(Simulator(s))
    simulate(s, tmp_path)
    truth = read_truth(tmp_path)
    with open_log(tmp_path / "log.clf") as log:
        back = list(log)
    assert len(back) == len(frames) == truth.scans
    assert np.array_equal([b.stamp for b in back], truth.stamps)
    for f, b in zip(frames, back):
        a = f.scan
        assert a.stamp == b.stamp and a.index == b.index
        assert np.array_equal(a.ranges, b.ranges) and np.array_equal(a.angles, b.angles)
        assert np.array_equal(a.valid, b.valid) and np.array_equal(a.no_return, b.no_return)
        assert a.odometry == b.odometry and a.sensor_offset == b.sensor_offset and a.logged_pose == b.logged_pose
        assert (a.max_range, a.min_range) == (b.max_range, b.min_range)
    assert back[0].sensor_offset == Pose(0.15, 0.0, 0.0)
    stamps, poses = read_tum(tmp_path / "truth.tum")
    assert np.array_equal(stamps, truth.stamps)
    np.testing.assert_allclose(poses, truth.sensor_poses, atol=1e-6)
    assert truth.beam_entity.shape == (len(frames), 181)
    assert [e.name for e in truth.entities] == ["chair", "pat"] and truth.entities[0].cls == "chair"
    assert truth.entities[1].kind == "person" and truth.entity_moving[:, 1].all()
    # Beams truth says hit nothing are the no-return beams of the log.
    assert np.array_equal(truth.beam_entity == NO_RETURN, np.array([b.no_return for b in back]))


def test_simulated_log_runs_through_objectmap_run(tmp_path, capsys):
    simulate(scenario_from_dict(_busy_room()), tmp_path / "sim")
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "sim" / "log.clf"), "--out", str(out), "--quiet"]) == 0
    assert "31 scans" in capsys.readouterr().out
    stamps, _ = read_tum(out / "trajectory.tum")
    assert np.array_equal(stamps, read_truth(tmp_path / "sim").stamps)


def test_a_robot_without_odometry_logs_the_laser_alone(tmp_path):
    with_odo = scenario_from_dict(_busy_room())
    without = scenario_from_dict(_busy_room(odometry={"enabled": False}))
    simulate(with_odo, tmp_path / "odo")
    simulate(without, tmp_path / "raw")
    text = (tmp_path / "raw" / "log.clf").read_text()
    kinds = {line.split()[0] for line in text.splitlines() if line and not line.startswith("#")}
    assert kinds == {"PARAM", "RAWLASER1"}
    with open_log(tmp_path / "raw" / "log.clf") as log:
        back = list(log)
    frames = list(Simulator(without))
    assert len(back) == len(frames) == 31
    assert all(b.odometry is None and b.logged_pose is None for b in back)
    assert back[0].sensor_offset == Pose(0.15, 0.0, 0.0)  # the mounting is still stated (PARAM lines)
    with open_log(tmp_path / "odo" / "log.clf") as log:
        odo_back = list(log)
    for f, b, o in zip(frames, back, odo_back):
        assert f.scan.odometry is None
        assert np.array_equal(f.scan.ranges, b.ranges)
        assert np.array_equal(b.ranges, o.ranges) and b.stamp == o.stamp  # the laser does not care
    for name in ("truth.tum", "truth.npz", "truth.json"):
        assert (tmp_path / "raw" / name).read_bytes() == (tmp_path / "odo" / name).read_bytes()


def test_scenarios_without_vegetation_give_the_bytes_they_gave_before_it(tmp_path):
    # Digests of the first second of two built-in scenarios, taken with the simulator
    # before vegetation and its random stream existed: the new stream is spawned after
    # the others, so their draws, and these logs, are what they were.
    digests = {
        "lab": ("c45afc4007c857dfc2aa89e79fda2f718e7905499ea1f9b79d3ca698ca0a46ef", "7c006f22dfc96ac8"),
        "follow": ("6b904125de436ca2f1cd8695bbe558ba212998b0537c043e02c081447cb3cfad", "7a11ce516affd865"),
    }
    assert STREAMS[:4] == ("odometry", "noise", "dropout", "mixed")
    for name, (log_digest, beams_digest) in digests.items():
        out = simulate(name, tmp_path / name, duration_s=1.0).out_dir
        assert hashlib.sha256((out / "log.clf").read_bytes()).hexdigest() == log_digest, name
        assert hashlib.sha256(read_truth(out).beam_entity.tobytes()).hexdigest()[:16] == beams_digest, name


# ---------------------------------------------------------- scenario errors
def _write(tmp_path, text: str, name: str = "lab.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_scenario_errors_name_the_file_and_the_dotted_key(tmp_path):
    good = (
        "name: lab\nduration_s: 5\nworld: {walls: [{points_m: [[0, 0], [1, 0]]}]}\n"
        "objects:\n"
        "  - {name: a, class: chair, pose: {x_m: 1, y_m: 1}}\n"
        "  - {name: b, class: wheelchair, pose: {x_m: 2, y_m: 1}}\n"
    )
    assert len(load_scenario(_write(tmp_path, good)).objects) == 2
    cases = {
        "  - {name: c, class: sofa, pose: {x_m: 3, y_m: 1}}\n":
            "lab.yaml: objects[2].class: expected one of 'recycling_bin', 'chair', 'wheelchair', 'small_robot', got 'sofa'",
        "  - {name: c, class: chair, colour: red, pose: {x_m: 3, y_m: 1}}\n": "lab.yaml: objects[2].colour: unknown key",
        "  - {name: a, class: chair, pose: {x_m: 3, y_m: 1}}\n": "lab.yaml: objects[2].name: 'a' is already the name of objects[0]",
        "  - {name: c, class: chair, shape: round, pose: {x_m: 3, y_m: 1}}\n": "lab.yaml: objects[2].shape: only a recycling_bin",
        "  - {name: c, class: chair, appear_s: 5, leave_s: 2, pose: {x_m: 3, y_m: 1}}\n": "lab.yaml: objects[2].leave_s: expected a time after",
        "  - {name: c, class: chair, pose: {x_m: 3}}\n": "lab.yaml: objects[2].pose.y_m: required, missing",
    }
    for line, message in cases.items():
        with pytest.raises(ScenarioError) as err:
            load_scenario(_write(tmp_path, good + line))
        assert message in str(err.value)
    with pytest.raises(ScenarioError, match=r"lab\.yaml: robot\.waypoints\[1\]\.radius_m: expected a number > 0\.2, got 0\.1"):
        load_scenario(_write(tmp_path, good + "robot: {waypoints: [{x_m: 1, y_m: 1}, {kind: orbit, centre_m: [1, 1], radius_m: 0.1}]}\n"))
    with pytest.raises(ScenarioError, match=r"lab\.yaml: robot\.waypoints\[0\]: expected kind to be one of 'goto', 'pause', 'orbit'"):
        load_scenario(_write(tmp_path, good + "robot: {waypoints: [{kind: fly, x_m: 1}]}\n"))
    with pytest.raises(ScenarioError, match=r"lab\.yaml: laser\.beams: expected a number ≥ 2, got 1"):
        load_scenario(_write(tmp_path, good + "laser: {beams: 1}\n"))
    with pytest.raises(ScenarioError, match=r"lab\.yaml:\d+: not valid YAML"):
        load_scenario(_write(tmp_path, "name: lab\nduration_s: 5\nworld: [\n"))
    with pytest.raises(ScenarioError, match=r"nowhere: no such file, and not a built-in scenario \(built-in: .*lab"):
        load_scenario("nowhere")
    with pytest.raises(ScenarioError, match=r"moves\[1\]\.start_s: expected a time at or after 6\.000 s"):
        Simulator(scenario_from_dict(_room(objects=[{
            "name": "r", "class": "small_robot", "pose": {"x_m": 0, "y_m": 2},
            "moves": [{"start_s": 1, "path_m": [[2, 2]], "speed_mps": 0.4}, {"start_s": 3, "path_m": [[0, 2]]}],
        }])))


def test_vegetation_and_odometry_errors_name_the_key(tmp_path):
    head = "name: park\nduration_s: 5\n"
    ok = head + "world:\n  vegetation:\n    - {name: box, centre_m: [1, 1], radius_m: 0.5, mean_free_path_m: 2}\n"
    assert load_scenario(_write(tmp_path, ok, "park.yaml")).world.vegetation[0].mean_free_path_m == 2
    cases = {
        "    - {centre_m: [1, 1], radius_m: 0.5}\n":
            "park.yaml: world.vegetation[1].mean_free_path_m: required, missing",
        "    - {centre_m: [1, 1], radius_m: 0.5, mean_free_path_m: 0}\n":
            "park.yaml: world.vegetation[1].mean_free_path_m: expected a number > 0.0, got 0",
        "    - {centre_m: [1, 1], mean_free_path_m: 1}\n":
            "park.yaml: world.vegetation[1]: expected polygon_m, or both centre_m and radius_m",
        "    - {polygon_m: [[0, 0], [2, 2], [2, 0], [0, 2]], mean_free_path_m: 1}\n":
            "park.yaml: world.vegetation[1].polygon_m: expected a simple polygon, but side 0 crosses side 2",
        "    - {polygon_m: [[0, 0], [1, 1], [2, 2]], mean_free_path_m: 1}\n":
            "park.yaml: world.vegetation[1].polygon_m: expected a polygon that encloses an area",
        "    - {polygon_m: [[0, 0], [1, 0], [1, 1]], mean_free_path_m: 1, density: 3}\n":
            "park.yaml: world.vegetation[1].density: unknown key",
    }
    for line, message in cases.items():
        with pytest.raises(ScenarioError) as err:
            load_scenario(_write(tmp_path, ok + line, "park.yaml"))
        assert message in str(err.value)
    with pytest.raises(ScenarioError, match=r"park\.yaml: odometry\.enabled: Input should be a valid boolean.*got 'maybe'"):
        load_scenario(_write(tmp_path, ok + "odometry: {enabled: maybe}\n", "park.yaml"))
    with pytest.raises(ScenarioError, match=r"park\.yaml: odometry\.enable: unknown key"):
        load_scenario(_write(tmp_path, ok + "odometry: {enable: false}\n", "park.yaml"))


def test_a_scenario_extends_another_and_refines_its_mappings(tmp_path):
    lab = load_scenario("lab")
    fast = load_scenario("lab_utm30")
    assert (fast.laser.beams, fast.laser.rate_hz, fast.laser.max_range_m) == (1081, 40, 30)
    assert fast.laser.fov_deg == lab.laser.fov_deg and fast.laser.mixed_pixels == lab.laser.mixed_pixels
    assert fast.world == lab.world and fast.objects == lab.objects and fast.name == "lab_utm30"
    base = _write(tmp_path, "name: base\nduration_s: 5\nworld: {walls: [{points_m: [[0, 0], [1, 0]]}]}\n"
                  "laser: {beams: 90, fov_deg: 90}\n", "base.yaml")
    child = load_scenario(_write(tmp_path, f"extends: {base.name}\nname: child\nlaser: {{beams: 45}}\n", "child.yaml"))
    assert (child.name, child.duration_s, child.laser.beams, child.laser.fov_deg) == ("child", 5, 45, 90)
    with pytest.raises(ScenarioError, match=r"child\.yaml: extends: 'nope' is neither a file next to it nor a built-in"):
        load_scenario(_write(tmp_path, "extends: nope\n", "child.yaml"))
    _write(tmp_path, "extends: b.yaml\nname: a\n", "a.yaml")
    with pytest.raises(ScenarioError, match=r"b\.yaml: extends: a cycle \(b\.yaml -> a\.yaml -> b\.yaml\)"):
        load_scenario(_write(tmp_path, "extends: a.yaml\nname: b\n", "b.yaml"))
    with pytest.raises(ScenarioError, match=r"child\.yaml: extends: expected the name"):
        load_scenario(_write(tmp_path, "extends: [lab]\n", "child.yaml"))


def test_objects_move_along_their_path_and_stop():
    s = scenario_from_dict(_room(duration_s=12, objects=[{
        "name": "r", "class": "small_robot", "pose": {"x_m": 0, "y_m": 2}, "leave_s": 10,
        "moves": [{"start_s": 1, "path_m": [[2, 2]], "speed_mps": 0.5, "turn_with_path": True}],
    }]))
    r = SimWorld(s).entities[0]
    assert r.state(0.5).speed == 0.0 and r.state(3.0).pose.x == pytest.approx(1.0) and r.state(3.0).speed == 0.5
    assert r.state(8.0).pose.x == pytest.approx(2.0) and r.state(8.0).speed == 0.0
    assert r.state(10.0).pose is None


# ------------------------------------------------------- shipped scenarios
def test_every_shipped_scenario_loads_and_simulates_a_few_seconds(tmp_path):
    names = builtin_scenarios()
    assert {"hallway", "lab", "long_loop", "crowd"} <= set(names)
    for name in names:
        s = load_scenario(name)
        assert s.name == name and 30 <= s.duration_s <= 150
        summary = simulate(name, tmp_path / name, duration_s=1.0)
        truth = read_truth(tmp_path / name)
        assert summary.scans == truth.scans == int(s.laser.rate_hz) + 1
        assert len(truth.entities) == len(s.objects) + len(s.people)
        static = truth.beam_entity == STATIC_WORLD
        if name == "outdoor":  # open space: most beams see nothing, every scan some leaves, posts and the guide
            assert (static.sum(axis=1) >= 5).all() and (truth.beam_entity == 1).sum(axis=1).min() >= 10
        else:
            assert static.mean() > 0.5  # the robot starts inside its walls


def test_the_outdoor_scenario_follows_a_guide_who_stops_with_a_narrow_laser_and_no_odometry(tmp_path):
    s = load_scenario("outdoor")
    assert (s.laser.fov_deg, s.laser.max_range_m, s.laser.rate_hz, s.odometry.enabled) == (86, 5.6, 10, False)
    assert 120 <= s.duration_s <= 140 and s.world.vegetation and s.people[0].name == "guide"
    guide = SimWorld(s).entities[0]
    robot = SimWorld(s).robot
    gaps = []
    for t in np.arange(0.0, s.duration_s, 0.5):
        g, r = guide.state(t), robot.at(t)[0]
        gaps.append(math.hypot(g.pose.x - r.x, g.pose.y - r.y))
    # The guide walks about 1.5-2 m ahead (closer across a corner, further just after one)
    # and stops 3-10 s at a time, several times.
    assert 0.9 <= min(gaps) and max(gaps) <= 2.5 and 1.5 <= float(np.median(gaps)) <= 2.0
    stays = [leg.t1 - leg.t0 for leg in guide.timeline.legs if leg.kind == "stay" and math.isfinite(leg.t1)]
    stops = [d for d in stays if d >= 1.0]
    assert len(stops) >= 3 and all(3.0 <= d <= 10.0 for d in stops)
    summary = simulate("outdoor", tmp_path, duration_s=3.0)
    with open_log(tmp_path / "log.clf") as log:
        scans = list(log)
    assert len(scans) == summary.scans == 31 and all(x.odometry is None for x in scans)


# ----------------------------------------------------------------------- CLI
def test_cli_simulate_writes_the_files_and_lists_the_builtins(tmp_path, capsys):
    out = tmp_path / "crowd"
    assert main(["simulate", "crowd", "--out", str(out), "--duration-s", "1", "--seed", "3"]) == 0
    said = capsys.readouterr().out
    assert "simulated crowd (seed 3): 16 scans" in said and str(out.resolve()) in said
    assert all((out / f).is_file() for f in FILES)
    assert read_truth(out).seed == 3
    assert main(["simulate", "--list"]) == 0
    listed = capsys.readouterr().out
    assert all(name in listed for name in ("hallway", "lab", "long_loop", "crowd"))
    bad = _write(tmp_path, "name: x\nduration_s: 1\nworld: {}\nobjects: [{name: s, class: sofa, pose: {x_m: 0, y_m: 0}}]\n",
                 "bad.yaml")
    assert main(["simulate", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "objectmap: error: bad.yaml: objects[0].class: expected one of" in err and "Traceback" not in err
    assert main(["simulate", "crowd"]) == 2
