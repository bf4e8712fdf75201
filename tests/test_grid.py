"""Occupancy grid: ray casting, the paper's transient/permanent labels,
growth, and following moved submap anchors without re-casting."""

from __future__ import annotations

import itertools
import copy
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

import objectmap.slam.grid as grid_module
from objectmap.config import GridConfig
from objectmap.slam.grid import OccupancyGrid, traverse
from objectmap.types import CellLabel, Pose, ReadingLabel

NONE = np.empty((0, 2))


def sigmoid(l: float) -> float:
    return 1.0 - 1.0 / (1.0 + math.exp(l))


def make(**kw) -> OccupancyGrid:
    # Hand-checked cell indices assume beams free every crossed cell up to the
    # hit and that no-return beams clear: the margin and the limit are tested apart.
    kw.setdefault("free_margin_m", 0.0)
    kw.setdefault("max_range_clear_m", 8.0)
    return OccupancyGrid(GridConfig(resolution_m=kw.pop("resolution_m", 0.1), **kw))


def simulate(pose: Pose, segments, n_beams=361, fov=math.pi, max_range=8.0):
    """Ideal laser against line segments (x1, y1, x2, y2): (endpoints, no-return points), sensor frame."""
    seg = np.asarray(segments, dtype=float).reshape(-1, 4)
    angles = np.linspace(-fov / 2, fov / 2, n_beams)
    d = np.column_stack((np.cos(angles + pose.theta), np.sin(angles + pose.theta)))
    a, e = seg[:, :2], seg[:, 2:] - seg[:, :2]
    w = a - [pose.x, pose.y]
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]) / denom
        s = (w[None, :, 0] * d[:, None, 1] - w[None, :, 1] * d[:, None, 0]) / denom
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (s >= 0) & (s <= 1)
    r = np.where(hit, t, np.inf).min(axis=1, initial=np.inf)
    local = np.column_stack((np.cos(angles), np.sin(angles)))
    ok = r < max_range
    return local[ok] * r[ok, None], local[~ok] * max_range


def box(x0, y0, x1, y1):
    return [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]


def cells_of(g: OccupancyGrid, points) -> set[tuple[int, int]]:
    r, c = g.world_to_cell(np.asarray(points, dtype=float).reshape(-1, 2))
    return set(zip(r.tolist(), c.tolist()))


def observed_cells(g: OccupancyGrid) -> set[tuple[int, int]]:
    return set(map(tuple, np.argwhere(g.observed()).tolist()))


# ------------------------------------------------------------------ rays
def test_single_diagonal_ray_frees_crossed_cells_and_occupies_the_end():
    g = make()
    # Sensor at the centre of cell (0, 0), return at the centre of cell
    # (row 2, col 3): in cell units from (0.5, 0.5) to (3.5, 2.5), the ray
    # crosses x = 1, 2, 3 at y = 0.83, 1.5, 2.17 and y = 1, 2 at x = 1.25, 2.75.
    g.insert(0, Pose(), Pose(0.05, 0.05, 0.0), np.array([[0.3, 0.2]]), NONE)
    r0, c0 = g.world_to_cell(np.array([[0.05, 0.05]]))
    rel = {(r - r0[0], c - c0[0]) for r, c in observed_cells(g)}
    assert rel == {(0, 0), (0, 1), (1, 1), (1, 2), (2, 2), (2, 3)}
    p = g.probability()
    for dr, dc in [(0, 0), (0, 1), (1, 1), (1, 2), (2, 2)]:
        assert p[r0[0] + dr, c0[0] + dc] == pytest.approx(sigmoid(-0.4))
    assert p[r0[0] + 2, c0[0] + 3] == pytest.approx(sigmoid(0.85))
    assert np.isnan(p[~g.observed()]).all()


def test_axis_aligned_ray():
    g = make()
    g.insert(0, Pose(1.0, 2.0, 0.0), Pose(0.05, 0.05, 0.0), np.array([[0.5, 0.0]]), NONE)
    (r,), (c,) = g.world_to_cell(np.array([[1.05, 2.05]]))
    p = g.probability()
    assert observed_cells(g) == {(r, c + k) for k in range(6)}
    assert np.allclose(p[r, c : c + 5], sigmoid(-0.4))
    assert p[r, c + 5] == pytest.approx(sigmoid(0.85))


def test_max_range_points_clear_but_never_occupy():
    g = make(max_range_clear_m=1.0)
    g.insert(0, Pose(), Pose(0.05, 0.05, 0.0), NONE, np.array([[0.4, 0.0], [0.0, 3.0]]))
    (r,), (c,) = g.world_to_cell(np.array([[0.05, 0.05]]))
    obs = observed_cells(g)
    assert {(r, c + k) for k in range(5)} <= obs  # end cell of the free beam included
    # The 3 m beam is cut at max_range_clear_m = 1 m: rows r .. r+10.
    assert {(r + k, c) for k in range(11)} <= obs and (r + 11, c) not in obs
    assert len(obs) == 5 + 11 - 1
    assert np.nanmax(g.probability()) < 0.5
    assert g.stats().cells_permanent == len(obs)  # observed, not yet unoccupied


def test_empty_scan_changes_nothing():
    g = make()
    g.insert(0, Pose(), Pose(), NONE, NONE)
    assert g.shape == (0, 0) and g.stats().cells_observed == 0


def test_a_cell_gets_one_update_per_scan_and_the_hit_wins():
    g = make()
    # 40 beams from one sensor along row 0: 20 end in col 5, 20 cross it and end in col 8.
    ends = np.column_stack((np.linspace(0.46, 0.54, 20), np.zeros(20)))
    through = np.column_stack((np.linspace(0.76, 0.84, 20), np.zeros(20)))
    g.insert(0, Pose(), Pose(0.05, 0.05, 0.0), np.vstack((ends, through)), NONE)
    (r,), (c,) = g.world_to_cell(np.array([[0.05, 0.05]]))
    p = g.probability()
    assert observed_cells(g) == {(r, c + k) for k in range(9)}
    assert p[r, c] == pytest.approx(sigmoid(-0.4))  # crossed by 40 beams, one free update
    assert p[r, c + 5] == pytest.approx(sigmoid(0.85))  # hit 20 times and crossed 20 times: one hit
    assert p[r, c + 8] == pytest.approx(sigmoid(0.85))


def test_repeated_hits_drive_probability_up_to_the_clamp():
    g = make()
    seen = []
    for _ in range(8):
        g.insert(0, Pose(), Pose(0.05, 0.05, 0.0), np.array([[1.0, 0.0]]), NONE)
        (r,), (c,) = g.world_to_cell(np.array([[1.05, 0.05]]))
        seen.append(g.probability()[r, c])
    assert all(b > a for a, b in itertools.pairwise(seen[:5]))
    assert seen[-1] == pytest.approx(sigmoid(4.0)) and seen[-2] == pytest.approx(sigmoid(4.0))


def test_traverse_is_exact_against_dense_sampling():
    rng = np.random.default_rng(7)
    for _ in range(100):
        u0, v0 = rng.uniform(-5, 5, 2)
        u1, v1 = rng.uniform(-30, 30, (2, 1))
        rows, cols = traverse(u0, v0, u1, v1)
        got = set(zip(rows.tolist(), cols.tolist()))
        n_expected = 1 + abs(math.floor(u1[0]) - math.floor(u0)) + abs(math.floor(v1[0]) - math.floor(v0))
        assert len(got) == len(rows) == n_expected  # one new cell per line crossing, no repeats
        t = np.linspace(0.0, 1.0, 20001)
        sampled = set(zip(np.floor(v0 + t * (v1[0] - v0)).astype(int).tolist(),
                          np.floor(u0 + t * (u1[0] - u0)).astype(int).tolist()))
        assert sampled <= got


# --------------------------------------------------------------- labels
def test_cell_seen_free_becomes_transient_for_good():
    g = make(neighbour_rule=False)
    sensor = Pose(0.05, 0.05, 0.0)
    target = np.array([[1.05, 0.05]])
    for _ in range(5):  # occupied: 5 × 0.85 clamps at l = 4
        g.insert(0, Pose(), sensor, np.array([[1.0, 0.0]]), NONE)
    (r,), (c,) = g.world_to_cell(target)
    # Each pass-through adds -0.4; below p = 0.2 (l = -1.386) needs l = 4 - 0.4 k < -1.386: k = 14.
    for k in range(1, 15):
        assert g.cell_labels()[r, c] == CellLabel.PERMANENT, k
        g.insert(0, Pose(), sensor, np.array([[2.0, 0.0]]), NONE)
    assert g.cell_labels()[r, c] == CellLabel.TRANSIENT
    for _ in range(50):  # occupied again for a long time: still transient
        g.insert(0, Pose(), sensor, np.array([[1.0, 0.0]]), NONE)
    assert g.probability()[r, c] > 0.95
    assert g.cell_labels()[r, c] == CellLabel.TRANSIENT
    assert g.label_readings(target)[0] == ReadingLabel.DYNAMIC


def test_room_walls_permanent_floor_transient_outside_unknown():
    g = make()
    room = box(-1.97, -1.47, 2.03, 1.53)
    pts, free = simulate(Pose(0.03, 0.02, 0.0), room, fov=2 * math.pi)
    for _ in range(6):
        g.insert(0, Pose(), Pose(0.03, 0.02, 0.0), pts, free)
    lab = g.cell_labels()
    wall = np.array(sorted(cells_of(g, Pose(0.03, 0.02, 0.0).transform(pts))))
    assert (lab[wall[:, 0], wall[:, 1]] == CellLabel.PERMANENT).mean() > 0.95
    inner = cells_of(g, np.stack(np.meshgrid(np.arange(-1.5, 1.5, 0.1), np.arange(-1.0, 1.0, 0.1)), -1).reshape(-1, 2) + 0.05)
    inner = np.array(sorted(inner))
    assert (lab[inner[:, 0], inner[:, 1]] == CellLabel.TRANSIENT).all()
    outside = cells_of(g, [[2.6, 0.0], [0.0, -2.0], [-2.5, 1.9]])
    assert all(lab[rc] == CellLabel.UNKNOWN for rc in outside)
    s = g.stats()
    assert s.cells_observed == np.count_nonzero(lab != CellLabel.UNKNOWN)
    assert s.cells_transient == np.count_nonzero(lab == CellLabel.TRANSIENT)
    assert s.cells_permanent == np.count_nonzero(lab == CellLabel.PERMANENT)
    assert s.cells_rim == np.count_nonzero(lab == CellLabel.RIM)
    assert s.submaps == s.records == 1 and s.record_entries == s.cells_observed


@pytest.mark.parametrize("rule", [True, False])
def test_neighbour_rule_leaves_a_rim_along_a_wall(rule):
    g = make(neighbour_rule=rule)
    wall = [[-3.0, 1.02, 3.0, 1.02]]  # cells of row y ∈ [1.0, 1.1) are hit
    sensor = Pose(0.0, 0.05, math.pi / 2)  # looking up at the wall
    pts, free = simulate(sensor, wall, fov=math.radians(140))
    for _ in range(6):
        g.insert(0, Pose(), sensor, pts, free)
    xs = np.arange(-0.5, 0.5, 0.1) + 0.05

    def row(y: float) -> tuple[np.ndarray, np.ndarray]:
        return g.world_to_cell(np.column_stack((xs, np.full_like(xs, y))))

    lab = g.cell_labels()
    assert (lab[row(1.05)] == CellLabel.PERMANENT).all()  # the wall
    # The row grazing the wall was seen free as often as any other ...
    assert (g.probability()[row(0.95)] < 0.2).all()
    # ... but with the rule its upper neighbours are the wall.
    assert (lab[row(0.95)] == (CellLabel.RIM if rule else CellLabel.TRANSIENT)).all()
    assert (lab[row(0.85)] == CellLabel.TRANSIENT).all()
    readings = g.label_readings(np.column_stack((xs, np.full_like(xs, 0.95))))
    assert (readings == (ReadingLabel.UNLABELLED if rule else ReadingLabel.DYNAMIC)).all()


def test_label_readings_bin_in_formerly_free_space_is_dynamic_wall_static():
    g = make()
    room = box(-2.97, -1.97, 3.03, 2.03)
    sensor = Pose(-1.0, 0.0, 0.0)
    assert (g.label_readings(np.array([[0.0, 0.0], [1.0, 1.0]])) == ReadingLabel.UNLABELLED).all()
    pts, free = simulate(sensor, room, fov=2 * math.pi)
    for _ in range(6):
        g.insert(0, Pose(), sensor, pts, free)
    trash_bin = box(0.8, -0.3, 1.4, 0.3)
    pts2, free2 = simulate(sensor, room + trash_bin, fov=2 * math.pi)
    world = sensor.transform(pts2)
    on_bin = (np.abs(world[:, 0] - 1.1) <= 0.31) & (np.abs(world[:, 1]) <= 0.31)
    labels = g.label_readings(world)  # before inserting this scan
    assert on_bin.sum() >= 15
    assert (labels[on_bin] == ReadingLabel.DYNAMIC).all()
    assert (labels[~on_bin] == ReadingLabel.STATIC).mean() > 0.95
    for _ in range(30):  # the bin stays put: its readings stay dynamic
        g.insert(0, Pose(), sensor, pts2, free2)
    labels = g.label_readings(world)
    assert (labels[on_bin] == ReadingLabel.DYNAMIC).all()
    outside = g.label_readings(np.array([[50.0, 50.0], [2.9, 2.5]]))  # off the grid; never observed
    assert (outside == ReadingLabel.UNLABELLED).all()
    assert labels.dtype == np.int8


# --------------------------------------------------------------- growth
def test_growth_keeps_old_content_at_the_same_world_coordinates():
    g = make()
    room = box(-1.97, -1.47, 2.03, 1.53)
    pts, free = simulate(Pose(0.0, 0.0, 0.3), room, fov=2 * math.pi)
    for _ in range(5):
        g.insert(0, Pose(), Pose(0.0, 0.0, 0.3), pts, free)
    shape0, origin0 = g.shape, g.origin
    ys, xs = np.nonzero(g.observed())
    world = np.column_stack((origin0[0] + (xs + 0.5) * 0.1, origin0[1] + (ys + 0.5) * 0.1))
    p0, lab0 = g.probability()[ys, xs], g.cell_labels()[ys, xs]
    far = Pose(40.0, -25.0, 1.0)
    pts2, free2 = simulate(Pose(), box(-1.0, -1.0, 1.0, 1.0), fov=2 * math.pi)
    g.insert(1, far, Pose(), pts2, free2)
    assert g.shape[0] > shape0[0] and g.shape[1] > shape0[1]
    assert g.origin[0] <= origin0[0] and g.origin[1] <= origin0[1]
    shift = (np.array(origin0) - np.array(g.origin)) / 0.1
    assert np.allclose(shift, np.round(shift))  # whole cells
    r, c = g.world_to_cell(world)
    assert np.array_equal(g.probability()[r, c], p0)
    assert np.array_equal(g.cell_labels()[r, c], lab0)
    assert g.label_readings(far.transform(pts2)).tolist().count(ReadingLabel.STATIC) > 0.9 * len(pts2)


# ------------------------------------------------------ following anchors
ROOM = box(-0.97, -1.97, 7.03, 2.53) + box(2.53, -0.47, 3.33, 0.43)  # walls off cell edges
PATH = [Pose(0.1 * k, 0.03 * k, 0.05 * k) for k in range(6)]  # sensor poses relative to their anchor


def build(anchors_used: dict[int, Pose], anchors_true: dict[int, Pose], **kw) -> OccupancyGrid:
    """Two submaps, scans simulated from the true anchors, inserted with `anchors_used`."""
    g = make(**kw)
    for sub in (0, 1):
        for rel in PATH:
            pts, free = simulate(anchors_true[sub].compose(rel), ROOM, fov=2 * math.pi)
            g.insert(sub, anchors_used[sub], rel, pts, free)
    return g


TRUE = {0: Pose(0.0, 0.0, 0.0), 1: Pose(3.0, 1.2, 0.4)}
WRONG = {0: TRUE[0], 1: Pose(3.25, 1.05, 0.47)}  # drift of 25 cm and 4°


def occupied_world(g: OccupancyGrid) -> np.ndarray:
    ys, xs = np.nonzero(g.probability() > g.cfg.occupied_probability)
    return np.column_stack((g.origin[0] + xs * g.resolution, g.origin[1] + ys * g.resolution))


def cells_apart(a: np.ndarray, b: np.ndarray, res: float) -> np.ndarray:
    """For each occupied cell of a, the Chebyshev distance in cells to the nearest one of b."""
    d, _ = cKDTree(b).query(a, p=np.inf)
    return np.round(d / res)


def test_update_anchors_moves_a_submap_like_inserting_with_corrected_poses():
    reference = build(TRUE, TRUE)
    g = build(WRONG, TRUE)
    ref_occ = occupied_world(reference)
    assert (cells_apart(occupied_world(g), ref_occ, 0.1) > 1).mean() > 0.1  # visibly wrong before
    assert g.update_anchors(TRUE) is True
    occ = occupied_world(g)
    assert (cells_apart(occ, ref_occ, 0.1) <= 1).mean() > 0.99
    assert (cells_apart(ref_occ, occ, 0.1) <= 1).mean() > 0.99
    # Labels follow too: cells transient in the reference are transient here.
    centres = cell_centres(reference)
    r, c = g.world_to_cell(centres)
    inside = (r >= 0) & (r < g.shape[0]) & (c >= 0) & (c < g.shape[1])
    ref_lab = reference.cell_labels().ravel()
    got_lab = np.where(inside, g.cell_labels()[r.clip(0, g.shape[0] - 1), c.clip(0, g.shape[1] - 1)], CellLabel.UNKNOWN)
    ref_t = ref_lab == CellLabel.TRANSIENT
    assert (got_lab[ref_t] == CellLabel.TRANSIENT).mean() > 0.97


def test_update_anchors_with_unchanged_anchors_is_a_no_op():
    g = build(TRUE, TRUE)
    p, lab = g.probability(), g.cell_labels()
    assert g.update_anchors(TRUE) is False
    nudged = {0: TRUE[0], 1: Pose(TRUE[1].x + 0.02, TRUE[1].y, TRUE[1].theta + math.radians(0.05))}
    assert g.update_anchors(nudged) is False  # below half a cell and 0.1°
    assert g.update_anchors({7: Pose(5.0, 5.0, 1.0)}) is False  # no such submap
    assert np.array_equal(g.probability(), p, equal_nan=True) and np.array_equal(g.cell_labels(), lab)


def cell_centres(g: OccupancyGrid) -> np.ndarray:
    """World centres of every cell of g, row-major."""
    ys, xs = np.mgrid[0 : g.shape[0], 0 : g.shape[1]]
    return np.column_stack((xs.ravel() + 0.5, ys.ravel() + 0.5)) * g.resolution + g.origin


def test_moving_away_and_back_reproduces_the_live_grid_exactly():
    g = build(TRUE, TRUE)
    before_p, before_lab, centres = g.probability(), g.cell_labels(), cell_centres(g)
    away = {0: TRUE[0], 1: Pose(3.6, 0.5, 0.6)}
    assert g.update_anchors(away) is True
    r, c = g.world_to_cell(centres)
    assert not np.array_equal(g.cell_labels()[r, c], before_lab.ravel())
    assert g.update_anchors(TRUE) is True
    r, c = g.world_to_cell(centres)  # the grid may have grown while the submap was away
    assert np.allclose(g.probability()[r, c], before_p.ravel(), equal_nan=True, rtol=0, atol=1e-12)
    assert np.array_equal(g.cell_labels()[r, c], before_lab.ravel())
    assert g.stats().cells_observed == np.count_nonzero(g.observed())


def test_rotating_a_submap_resamples_without_holes():
    g = make()
    anchor = Pose(1.0, -0.5, 0.0)
    rel = Pose(0.4, 0.2, 0.0)
    _, free = simulate(Pose(), [], n_beams=720, fov=2 * math.pi, max_range=3.0)
    for _ in range(5):
        g.insert(0, anchor, rel, NONE, free)
    n0 = g.stats().cells_observed
    turned = Pose(anchor.x, anchor.y, math.radians(30.0))
    assert g.update_anchors({0: turned}) is True
    # Every cell within 2.8 m of the sensor (now at turned ∘ rel) is still observed, free and transient.
    centre = turned.compose(rel)
    xy = cell_centres(g)
    near = np.hypot(xy[:, 0] - centre.x, xy[:, 1] - centre.y) < 2.8
    assert g.observed().ravel()[near].all()
    assert (g.cell_labels().ravel()[near & (np.hypot(xy[:, 0] - centre.x, xy[:, 1] - centre.y) < 2.6)] == CellLabel.TRANSIENT).all()
    assert abs(g.stats().cells_observed - n0) < 0.02 * n0
    assert np.nanmax(g.probability()) < 0.5  # no double-counted cells pushed above the clamp


def test_update_anchors_never_recasts_rays(monkeypatch):
    g = build(WRONG, TRUE)

    def forbidden(*args, **kwargs):
        raise AssertionError("update_anchors re-cast a ray")

    monkeypatch.setattr(grid_module.occupancy, "traverse", forbidden)  # where insert casts its rays
    assert g.update_anchors(TRUE) is True


def test_scans_inserted_after_a_recomposition_follow_later_moves():
    g = build(WRONG, TRUE)
    assert g.update_anchors(TRUE)
    entries = g.stats().record_entries
    pts, free = simulate(TRUE[1].compose(PATH[-1]), ROOM, fov=2 * math.pi)
    # The submap's anchor is now TRUE[1]: this scan is recorded on that lattice
    # (a second record of submap 1), the first record keeps WRONG[1]'s.
    g.insert(1, TRUE[1], PATH[-1], pts, free)
    assert g.stats().record_entries > entries and g.stats().submaps == 2 and g.stats().records == 3
    # Labels raised while the submap was misplaced were recorded with the
    # submap that raised them, so none of them lands on the corrected walls.
    labels = g.label_readings(TRUE[1].compose(PATH[-1]).transform(pts))
    assert (labels == ReadingLabel.STATIC).mean() > 0.85 and (labels == ReadingLabel.DYNAMIC).mean() < 0.01
    assert g.update_anchors(TRUE) is False
    before_p, before_lab, centres = g.probability(), g.cell_labels(), cell_centres(g)
    shifted = {0: TRUE[0], 1: Pose(TRUE[1].x + 0.3, TRUE[1].y - 0.2, TRUE[1].theta + 0.1)}
    assert g.update_anchors(shifted) and g.update_anchors(TRUE)
    r, c = g.world_to_cell(centres)
    assert np.allclose(g.probability()[r, c], before_p.ravel(), equal_nan=True, rtol=0, atol=1e-12)
    assert np.array_equal(g.cell_labels()[r, c], before_lab.ravel())


# ------------------------------------------------------------ map export
def test_map_image_follows_map_server_conventions():
    g = make()
    sensor = Pose(0.0, 0.0, math.pi / 2)
    pts, free = simulate(sensor, [[-2.0, 1.02, 2.0, 1.02]], fov=math.radians(120))
    for _ in range(5):
        g.insert(0, Pose(), sensor, pts, free)
    img = g.map_image()
    p = g.probability()
    assert img.dtype == np.uint8 and img.shape == g.shape
    assert set(np.unique(img).tolist()) == {0, 205, 254}
    flipped = img[::-1]  # back to row 0 = min y
    assert (flipped[p > 0.65] == 0).all() and (flipped[p < 0.2] == 254).all()
    assert (flipped[~g.observed()] == 205).all()
    (r,), (c,) = g.world_to_cell(np.array([[0.05, 1.05]]))  # a wall cell: near the top (max y)
    assert img[g.shape[0] - 1 - r, c] == 0
    (r,), (c,) = g.world_to_cell(np.array([[0.05, 0.45]]))
    assert img[g.shape[0] - 1 - r, c] == 254
    meta = g.map_metadata()
    assert meta.origin[:2] == g.origin and meta.negate == 0
    assert 1 / 255 < meta.free_thresh < 50 / 255 < meta.occupied_thresh  # 254 free, 205 unknown, 0 occupied


# ----------------------------------------------------------- bad input
def test_bad_input_is_named():
    g = make()
    with pytest.raises(ValueError, match="points_sensor.*shape"):
        g.insert(0, Pose(), Pose(), np.zeros((3, 3)), NONE)
    with pytest.raises(ValueError, match="free_points_sensor: point 1 is not finite"):
        g.insert(0, Pose(), Pose(), NONE, np.array([[1.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(TypeError, match="anchor must be a Pose"):
        g.insert(0, (0, 0, 0), Pose(), NONE, NONE)
    with pytest.raises(TypeError, match="submap must be an int"):
        g.insert("a", Pose(), Pose(), NONE, NONE)
    with pytest.raises(TypeError, match="anchor of submap 3"):
        g.update_anchors({3: (1.0, 2.0, 0.0)})
    with pytest.raises(TypeError, match="GridConfig"):
        OccupancyGrid({"resolution_m": 0.1})
    with pytest.raises(ValueError, match="unoccupied_probability"):
        OccupancyGrid(GridConfig(log_odds_min=-1.0))
    with pytest.raises(ValueError, match="points.*shape"):
        g.label_readings(np.zeros(5))


def test_empty_grid_answers():
    g = make()
    assert g.shape == (0, 0) and g.cell_labels().shape == (0, 0) and g.map_image().shape == (0, 0)
    assert (g.label_readings(np.array([[0.0, 0.0]])) == ReadingLabel.UNLABELLED).all()
    assert g.update_anchors({0: Pose(1.0, 0.0, 0.0)}) is False


def test_free_margin_stops_the_free_ray_short_of_the_return():
    g = make(free_margin_m=0.22)
    g.insert(0, Pose(), Pose(), np.array([[2.05, 0.05]]), np.empty((0, 2)))
    rows, cols = g.world_to_cell(np.array([[x + 0.05, 0.05] for x in np.arange(0, 2.0, 0.1)]))
    p = g.probability()[rows, cols]
    # The free part ends at 1.83 m: cells up to [1.8, 1.9) are freed, the one
    # before the hit gets nothing, the hit is occupied.
    assert np.all(p[:19] < 0.5)
    assert np.isnan(p[19])
    r, c = g.world_to_cell(np.array([[2.05, 0.05]]))
    assert g.probability()[r[0], c[0]] > 0.5


def test_no_return_beams_clear_nothing_with_a_zero_limit():
    g = make(max_range_clear_m=0.0)
    assert g.cfg.max_range_clear_m == 0.0
    g.insert(0, Pose(), Pose(), np.empty((0, 2)), np.array([[5.0, 0.0]]))
    assert g.stats().cells_observed <= 1


@pytest.mark.parametrize("rim_rule", ["simultaneous", "ever_free", "permanent_only"])
def test_every_rim_rule_keeps_a_rim_along_a_wall_and_the_width_is_in_metres(rim_rule):
    wall = [[-3.0, 1.02, 3.0, 1.02]]
    sensor = Pose(0.0, 0.05, math.pi / 2)
    pts, free = simulate(sensor, wall, fov=math.radians(140))
    xs = np.arange(-0.5, 0.5, 0.1) + 0.05
    for width, rim_rows in ((None, (0.95,)), (0.2, (0.95, 0.85))):
        g = make(rim_rule=rim_rule, rim_width_m=width)
        for _ in range(6):
            g.insert(0, Pose(), sensor, pts, free)
        lab = g.cell_labels()
        for y in rim_rows:  # within the rim width of the wall
            assert (lab[g.world_to_cell(np.column_stack((xs, np.full_like(xs, y))))] == CellLabel.RIM).all(), y
        y = rim_rows[-1] - 0.1
        assert (lab[g.world_to_cell(np.column_stack((xs, np.full_like(xs, y))))] == CellLabel.TRANSIENT).all(), y
    with pytest.raises(ValueError, match="rim_width_m"):
        make(rim_width_m=0.5)


@pytest.mark.parametrize(("rim_rule", "label"), [("simultaneous", CellLabel.RIM), ("ever_free", CellLabel.TRANSIENT),
                                                 ("permanent_only", CellLabel.TRANSIENT)])
def test_a_cell_left_by_a_shifting_person_is_rim_only_under_the_simultaneous_rule(rim_rule, label):
    # A small obstacle in cell A (x in [-0.1, 0)), seen free around; it then shifts into cell B next to it
    # (x in [0, 0.1)), which had been seen free. A's neighbour B is occupied now but was unoccupied before.
    g = make(rim_rule=rim_rule)
    sensor = Pose(0.0, 0.05, math.pi / 2)
    wall = [[-3.0, 3.02, 3.0, 3.02]]
    for obstacle, scans in ((box(-0.08, 1.02, -0.02, 1.08), 6), (box(0.02, 1.02, 0.08, 1.08), 16)):
        pts, free = simulate(sensor, wall + obstacle, fov=math.radians(140))
        for _ in range(scans):
            g.insert(0, Pose(), sensor, pts, free)
    a = g.world_to_cell(np.array([[-0.05, 1.05]]))
    assert g.probability()[a][0] < 0.2  # A has been seen free since
    assert g.cell_labels()[a][0] == label


# ------------------------------------------------- no-return beams bounded by neighbours
def _line_ranges(angles, rho, phi):
    """Ranges along ``angles`` to the line {p : p·(cos φ, sin φ) = ρ} (inf where the beam misses it)."""
    c = np.cos(angles - phi)
    with np.errstate(divide="ignore"):
        return np.where(c > 1e-9, rho / c, np.inf)


@pytest.mark.parametrize("phi_deg", [0.0, 20.0, -35.0, 45.0])
@pytest.mark.parametrize("run", [(85, 95), (60, 100), (100, 103)])
def test_flanked_no_returns_stop_short_of_any_straight_surface_through_their_neighbours(phi_deg, run):
    # A straight wall; a run of its beams returns nothing (a dark patch). The
    # bounded points must stay at least the margin short of the wall on every
    # beam, wherever the foot of the perpendicular falls (inside the run for
    # φ = 0, 20°, outside it for 45° and the short run).
    from objectmap.types import Scan

    angles = np.radians(np.linspace(-90.0, 90.0, 181))
    true = _line_ranges(angles, 2.0, math.radians(phi_deg))
    ranges = true.copy()
    ranges[run[0] : run[1]] = np.inf
    scan = Scan.from_ranges(0.0, ranges, angles[0], angles[1] - angles[0], max_range=30.0)
    margin = 0.1
    pts = scan.flanked_free_points(margin)
    assert 0 < len(pts) <= run[1] - run[0]
    reach = np.hypot(pts[:, 0], pts[:, 1])
    beam = np.rint(np.degrees(np.arctan2(pts[:, 1], pts[:, 0])) + 90.0).astype(int)
    assert np.all((beam >= run[0]) & (beam < run[1]))
    assert np.all(reach <= true[beam] - margin + 1e-9)


def test_flanked_no_returns_need_a_return_on_both_sides_and_a_gap_under_90_degrees():
    from objectmap.types import Scan

    angles = np.radians(np.linspace(-90.0, 90.0, 181))
    ranges = np.full(181, 3.0)
    ranges[:10] = np.inf  # the scan's first beams: nothing on their left
    ranges[40:140] = np.inf  # a 101° gap: no bound
    scan = Scan.from_ranges(0.0, ranges, angles[0], angles[1] - angles[0], max_range=30.0)
    assert len(scan.flanked_free_points(0.1)) == 0
    ranges[40:140] = 3.0
    ranges[[60, 61]] = np.inf  # a 3° gap between returns at 3 m: free to 3 cos 3° − 0.1
    scan = Scan.from_ranges(0.0, ranges, angles[0], angles[1] - angles[0], max_range=30.0)
    pts = scan.flanked_free_points(0.1)
    assert np.allclose(np.hypot(pts[:, 0], pts[:, 1]), 3.0 * math.cos(math.radians(3.0)) - 0.1)


def test_bounded_free_points_clear_even_when_no_return_beams_clear_nothing():
    g = make(max_range_clear_m=0.0, neighbour_rule=False)  # one beam: its cells have no free neighbours
    sensor = Pose(0.05, 0.05, 0.0)
    far = np.array([[1.0, 0.0]])
    g.insert(0, Pose(), sensor, NONE, far)  # a plain no-return point is cut to 0 m
    (r,), (c,) = g.world_to_cell(np.array([[0.55, 0.05]]))
    assert not g.observed()[r, c]
    for _ in range(4):  # four free updates: -1.6 < logit(0.2)
        g.insert(0, Pose(), sensor, NONE, NONE, far)
    assert g.probability()[r, c] < 0.2
    assert g.cell_labels()[r, c] == CellLabel.TRANSIENT


# ------------------------------------------------------ re-composing a bit at a time
def _same_grid(a: OccupancyGrid, b: OccupancyGrid) -> None:
    """The same cells, labels and probabilities on the world lattice (the
    arrays may have grown differently)."""

    def cells(g):
        ys, xs = np.nonzero(g.observed())
        oy, ox = round(g.origin[1] / g.resolution), round(g.origin[0] / g.resolution)
        order = np.lexsort((xs + ox, ys + oy))
        ys, xs = ys[order], xs[order]
        return np.column_stack((ys + oy, xs + ox)), g.cell_labels()[ys, xs], g.probability()[ys, xs]

    (ca, la, pa), (cb, lb, pb) = cells(a), cells(b)
    np.testing.assert_array_equal(ca, cb)
    np.testing.assert_array_equal(la, lb)
    np.testing.assert_array_equal(pa, pb)
    sa, sb = a.stats(), b.stats()
    assert (sa.cells_observed, sa.cells_transient, sa.cells_rim) == (sb.cells_observed, sb.cells_transient, sb.cells_rim)
    for g, st in ((a, sa), (b, sb)):  # the counts kept along the way are the grid's own
        labels = g.cell_labels()
        assert st.cells_observed == int(g.observed().sum())
        assert st.cells_transient == int((labels == CellLabel.TRANSIENT).sum())
        assert st.cells_rim == int((labels == CellLabel.RIM).sum())


def test_a_deferred_recomposition_ends_in_the_grid_update_anchors_gives():
    at_once, deferred = build(WRONG, TRUE), build(WRONG, TRUE)
    assert at_once.update_anchors(TRUE) is True
    before = deferred.cell_labels().copy()
    assert deferred.request_recompose(TRUE) is True and deferred.recomposing
    steps = 0
    while deferred.recomposing:
        np.testing.assert_array_equal(deferred.cell_labels(), before)  # readers see the old grid until the swap
        swapped = deferred.advance(max_cells=50)
        steps += 1
        assert swapped == (not deferred.recomposing)
    assert steps >= 1
    _same_grid(deferred, at_once)


def test_scans_inserted_while_recomposing_are_in_the_swapped_grid():
    """Scans keep arriving while a re-composition is under way: the swapped
    grid is what re-composing all records at once at the swap gives, and
    holds those scans. (Their labels were raised against the grid readers
    saw then, so it need not equal a grid that was corrected before them.)"""
    deferred = build(WRONG, TRUE)
    extra = [Pose(0.05 * k, -0.02 * k, -0.03 * k) for k in range(3)]
    deferred.request_recompose(TRUE)
    deferred.advance(max_cells=1)  # one band of rows of one record replayed
    assert deferred.recomposing
    for rel in extra:
        pts, free = simulate(TRUE[1].compose(rel), ROOM, fov=2 * math.pi)
        deferred.insert(1, TRUE[1], rel, pts, free)
    reference = copy.deepcopy(deferred)
    assert reference.update_anchors(TRUE) is True and not reference.recomposing  # the same records, at once
    calls = 0
    while deferred.recomposing:
        deferred.advance(max_cells=1)
        calls += 1
    assert calls > 10  # a record is replayed a band at a time, within the budget
    _same_grid(deferred, reference)
    last = TRUE[1].compose(extra[-1])
    rows, cols = deferred.world_to_cell(last.transform(simulate(last, ROOM, fov=2 * math.pi)[0]))
    assert deferred.observed()[rows, cols].all()
    # and a final update_anchors (the end of a log) finishes a pending one at once
    g = build(WRONG, TRUE)
    g.request_recompose(TRUE)
    assert g.update_anchors(TRUE) is True and not g.recomposing
    reference = build(WRONG, TRUE)
    reference.update_anchors(TRUE)
    _same_grid(g, reference)


def test_a_record_that_cannot_reach_a_scan_starts_a_new_one_and_replay_stays_exact():
    """Record cells are offsets from a base in a small integer type; a scan
    beyond their reach starts a new record of the same submap. Forced here
    with int8 offsets (±12.7 m at 0.1 m) along a 30 m corridor."""
    corridor = [(-1.0, -1.5, 31.0, -1.5), (-1.0, 1.5, 31.0, 1.5), (-1.0, -1.5, -1.0, 1.5), (31.0, -1.5, 31.0, 1.5)]
    anchor = Pose(0.0, 0.0, 0.0)
    small, wide = make(), make()
    small._coord_dtype = np.int8
    for k in range(0, 30, 2):
        rel = Pose(float(k), 0.0, 0.0)
        pts, free = simulate(rel, corridor, max_range=4.0)
        for g in (small, wide):
            g.insert(0, anchor, rel, pts, free)
    assert small.stats().records > wide.stats().records == 1
    np.testing.assert_array_equal(small.cell_labels(), wide.cell_labels())
    np.testing.assert_array_equal(small.probability(), wide.probability())
    live_p, live_lab, centres = small.probability(), small.cell_labels(), cell_centres(small)
    moved = Pose(0.3, -0.2, 0.02)
    assert small.update_anchors({0: moved}) is True and wide.update_anchors({0: moved}) is True
    _same_grid(small, wide)  # the same grid however the records are split
    assert small.update_anchors({0: anchor}) is True
    r, c = small.world_to_cell(centres)  # the grid may have grown while the submap was away
    np.testing.assert_array_equal(small.probability()[r, c], live_p.ravel())
    np.testing.assert_array_equal(small.cell_labels()[r, c], live_lab.ravel())


# ---------------------------------------------------------- grazing beams
def test_grazing_margins_keep_the_free_part_a_margin_away_from_the_surface_hit():
    # Returns along the wall y = 1 seen from the origin; on a straight wall the
    # chord through a return's neighbours is the wall, so sin α = 1 / r.
    x = np.array([0.0, 0.5, 1.0, 2.0, 4.0, 35.0, 37.0, 38.0])
    wall = np.column_stack((x, np.ones_like(x)))
    rng = np.hypot(wall[:, 0], wall[:, 1])
    m = grid_module.grazing_margins(wall, rng, 0.1, 3.0)
    assert m[1:4] == pytest.approx(0.1 * rng[1:4])
    assert m[0] == m[-1] == 0.1  # no neighbour on one side: the plain margin
    assert m[4] == m[5] == 0.1  # a chord 31 m long is not taken for one surface
    assert m[6] == 3.0  # nearly parallel: capped, or the beam would clear nothing
    # Perpendicular incidence gains nothing.
    face = np.column_stack((np.full(5, 2.0), np.linspace(-0.2, 0.2, 5)))
    r = np.hypot(face[:, 0], face[:, 1])
    assert grid_module.grazing_margins(face, r, 0.1, 3.0)[1:-1] == pytest.approx(0.1 * r[1:-1] / 2.0)


def test_grazing_margins_one_sided_cover_a_return_whose_other_neighbour_is_elsewhere():
    # Returns along the wall y = 1, except that the beam after x = 4 hits a person at (1.5, 0.2):
    # the triple centred on x = 4 fails, but x = 4 ends the triple (2, 3, 4) on the wall.
    wall = np.array([[2.0, 1.0], [3.0, 1.0], [4.0, 1.0], [1.5, 0.2], [6.0, 1.0], [7.0, 1.0], [8.0, 1.0]])
    rng = np.hypot(wall[:, 0], wall[:, 1])
    plain = grid_module.grazing_margins(wall, rng, 0.1, 3.0)
    sided = grid_module.grazing_margins(wall, rng, 0.1, 3.0, one_sided=True)
    assert plain[2] == 0.1 and plain[4] == 0.1  # their centred triples cross the person
    assert sided[2] == pytest.approx(0.1 * rng[2]) and sided[4] == pytest.approx(0.1 * rng[4])  # sin α = 1 / r
    assert sided[1] == plain[1] == pytest.approx(0.1 * rng[1])  # a centred triple is used as before
    assert sided[3] == plain[3] == 0.1  # the person's return ends no triple on one surface
    assert sided[0] == pytest.approx(0.1 * rng[0])  # the first return ends the triple (0, 1, 2)


def test_grazing_margins_fall_back_to_the_plain_margin_off_one_surface():
    # A corner (the middle return off the chord by 0.5 m) and neighbours 14 m apart: not one surface.
    corner = np.array([[2.0, 0.5], [2.5, 1.0], [2.0, 1.5]])
    far = np.array([[1.0, 1.0], [8.0, 1.0], [15.0, 1.0]])
    for pts in (corner, far):
        assert grid_module.grazing_margins(pts, np.hypot(*pts.T), 0.1, 3.0).tolist() == [0.1, 0.1, 0.1]
    assert grid_module.grazing_margins(np.zeros((2, 2)), np.zeros(2), 0.1, 3.0).tolist() == [0.1, 0.1]


@pytest.mark.parametrize("grazing_max_m", [0.0, 3.0])
def test_a_wall_seen_down_a_corridor_stays_permanent_with_the_grazing_margin(grazing_max_m):
    # A robot drives down a corridor; its pose is off by a few centimetres across the
    # wall from scan to scan (what any SLAM leaves). Beams far down the corridor graze
    # the side walls: cut only free_margin_m short, they cross the walls' own cells,
    # which leave the permanent label (to the rim here; transient where a wall is thick).
    g = OccupancyGrid(GridConfig(resolution_m=0.05, free_margin_m=0.1, grazing_margin_max_m=grazing_max_m))
    walls = [[-1.0, 1.0, 30.0, 1.0], [-1.0, -1.0, 30.0, -1.0]]
    rng = np.random.default_rng(3)
    for x in np.arange(0.0, 6.0, 0.25):
        pts, _ = simulate(Pose(x, 0.0, 0.0), walls, n_beams=181, max_range=8.0)
        believed = Pose(x, rng.normal(0.0, 0.03), math.radians(rng.normal(0.0, 0.3)))
        g.insert(0, Pose(), believed, pts, NONE)
    pts, _ = simulate(Pose(6.0, 0.0, 0.0), walls, n_beams=181, max_range=8.0)
    labels = g.label_readings(Pose(6.0, 0.0, 0.0).transform(pts))
    static = np.mean(labels == ReadingLabel.STATIC)
    assert not np.any(labels == ReadingLabel.DYNAMIC)
    if grazing_max_m == 0.0:
        assert static < 0.5
    else:
        # Every reading the grid has an opinion of is static: none lies in a cell some beam
        # cleared (rim). The rest fall in cells no earlier beam reached: far down the walls,
        # where only grazing returns at the laser's reach saw them.
        rows, cols = g.world_to_cell(Pose(6.0, 0.0, 0.0).transform(pts))
        cells = g.cell_labels()[rows, cols]
        assert not np.any((cells == CellLabel.RIM) | (cells == CellLabel.TRANSIENT))
        assert static > 0.85


# ------------------------------------------------ hits: returns that are no obstacle
def test_a_return_marked_no_hit_adds_no_occupied_evidence_but_still_clears_its_beam():
    # Two beams from the centre of a cell: along +x to 0.55 m (a mover's reading, hits False) and along
    # +y to 0.55 m (a wall's). The plain 0.1 m margin: each beam frees the cells up to 0.45 m.
    g = make(free_margin_m=0.1, grazing_margin_max_m=0.0)
    sensor = Pose(0.05, 0.05, 0.0)
    g.insert(0, Pose(), sensor, np.array([[0.5, 0.0], [0.0, 0.5]]), NONE, hits=[False, True])
    (r,), (c,) = g.world_to_cell(np.array([[0.05, 0.05]]))
    p = g.probability()
    assert np.allclose(p[r, c + 1 : c + 5], sigmoid(-0.4))  # the mover's beam cleared the floor before it
    assert np.isnan(p[r, c + 5])  # and its endpoint learned nothing
    assert np.allclose(p[r + 1 : r + 5, c], sigmoid(-0.4))
    assert p[r + 5, c] == pytest.approx(sigmoid(0.85))  # the wall's endpoint is occupied as always
    # Without the mask both endpoints are occupied.
    every = make(free_margin_m=0.1, grazing_margin_max_m=0.0)
    every.insert(0, Pose(), sensor, np.array([[0.5, 0.0], [0.0, 0.5]]), NONE)
    assert every.probability()[r, c + 5] == pytest.approx(sigmoid(0.85))
    # All hits False: a scan that is all mover is free space and nothing else.
    movers = make(free_margin_m=0.1, grazing_margin_max_m=0.0)
    movers.insert(0, Pose(), sensor, np.array([[0.5, 0.0], [0.0, 0.5]]), NONE, hits=np.zeros(2, bool))
    assert np.nanmax(movers.probability()) < 0.5 and movers.stats().cells_observed == 9


def test_hits_stay_with_their_returns_when_far_returns_are_dropped():
    # max_extent_m drops the middle return (3 m away): the mask must be dropped with it, or the wall's
    # True would land on the mover's reading.
    g = make(max_extent_m=1.0)
    g.insert(0, Pose(), Pose(0.05, 0.05, 0.0), np.array([[0.5, 0.0], [3.0, 0.3], [0.0, 0.5]]), NONE,
             hits=[False, True, True])
    (r,), (c,) = g.world_to_cell(np.array([[0.05, 0.05]]))
    p = g.probability()
    assert p[r + 5, c] == pytest.approx(sigmoid(0.85))
    assert not p[r, c + 5] > 0.5  # crossed by its own beam (no margin here), never hit


def test_a_hits_mask_of_the_wrong_length_is_refused():
    g = make()
    with pytest.raises(ValueError, match="hits has 1 entries for 2 points"):
        g.insert(0, Pose(), Pose(), np.array([[0.5, 0.0], [0.0, 0.5]]), NONE, hits=[True])
    assert g.stats().cells_observed == 0


def test_read_readings_says_what_each_cell_holds_and_whether_it_was_seen_free():
    g = make(neighbour_rule=False)
    sensor = Pose(0.05, 0.05, 0.0)
    for _ in range(5):
        g.insert(0, Pose(), sensor, np.array([[1.0, 0.0], [0.0, 1.0]]), NONE)  # two walls, l = 4
    for _ in range(15):  # beams through the first wall's cell until it fell below p = 0.2 ...
        g.insert(0, Pose(), sensor, np.array([[2.0, 0.0]]), NONE)
    for _ in range(20):  # ... then something stands there for long: held again, but it was free once
        g.insert(0, Pose(), sensor, np.array([[1.0, 0.0]]), NONE)
    g.insert(0, Pose(), sensor, np.array([[0.0, -1.0]]), NONE)  # one beam over floor never seen before
    points = np.array([
        [1.05, 0.05],  # was free, held again: dynamic
        [0.05, 1.05],  # a wall never crossed: static, held
        [0.05, -0.45],  # crossed once: still permanent (static), but leaning free
        [1.55, 0.05],  # crossed 15 times: transient floor
        [0.55, 0.55],  # inside the grid, never observed
        [40.0, 40.0],  # outside the grid
    ])
    labels, held, seen_free = g.read_readings(points)
    assert labels.tolist() == [ReadingLabel.DYNAMIC, ReadingLabel.STATIC, ReadingLabel.STATIC,
                               ReadingLabel.DYNAMIC, ReadingLabel.UNLABELLED, ReadingLabel.UNLABELLED]
    assert held.tolist() == [True, True, False, False, False, False]
    assert seen_free.tolist() == [True, False, True, True, False, False]
    assert labels.tolist() == g.label_readings(points).tolist()
    assert held.dtype == seen_free.dtype == bool
