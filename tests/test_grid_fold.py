"""Settled submaps folded into the base layer (grid.fold_after_submaps): records that grow with the area."""

from __future__ import annotations

import math

import numpy as np

from objectmap.config import GridConfig
from objectmap.slam.grid import OccupancyGrid
from objectmap.slam.grid.fold import TILE_CELLS
from objectmap.types import Pose
from test_grid import ROOM, _same_grid, simulate

PATH = [Pose(0.1 * k, 0.03 * k, 0.05 * k) for k in range(4)]  # sensor poses relative to their anchor
# Passes up and down the room: submap k's anchor, as inserted.
ANCHORS = [Pose(0.5 + 1.2 * (k % 5), 0.3 * (k % 3) - 0.3, 0.4 * k) for k in range(15)]


def make(fold: int | None) -> OccupancyGrid:
    return OccupancyGrid(GridConfig(resolution_m=0.1, free_margin_m=0.0, max_range_clear_m=8.0, fold_after_submaps=fold))


def fill(g: OccupancyGrid, subs) -> OccupancyGrid:
    for sub in subs:
        for rel in PATH:
            pts, free = simulate(ANCHORS[sub].compose(rel), ROOM, fov=2 * math.pi)
            g.insert(sub, ANCHORS[sub], rel, pts, free)
    return g


def tiles(g: OccupancyGrid) -> int:
    return sum(r.folded for lst in g._records.values() for r in lst)


def test_folding_changes_no_cell_and_a_common_move_replays_the_same_grid():
    plain, folded = fill(make(None), range(12)), fill(make(2), range(12))
    assert tiles(folded) > 0 and tiles(plain) == 0
    _same_grid(folded, plain)  # a fold only rewrites the records
    # Every anchor moved by the same whole-cell shift: each record and each tile moves exactly, and the
    # tiles' sums telescope like the records they replaced.
    shift = {sub: Pose(a.x + 1.0, a.y - 0.5, a.theta) for sub, a in enumerate(ANCHORS[:12])}
    assert plain.update_anchors(shift) and folded.update_anchors(shift)
    _same_grid(folded, plain)


def test_the_records_grow_with_the_area_not_with_the_passes():
    plain, folded = make(None), make(2)
    entries = []
    for upto in (5, 10, 15):
        fill(plain, range(upto - 5, upto))
        fill(folded, range(upto - 5, upto))
        entries.append((plain.stats().record_entries, folded.stats().record_entries))
    observed = folded.stats().cells_observed
    assert entries[2][0] > 2.5 * entries[0][0]  # one entry per cell per submap that touched it
    # Base tiles: one entry per cell, plus the submaps not yet settled.
    assert entries[2][1] < 1.2 * entries[1][1]
    assert entries[2][1] < 4 * observed < entries[2][0]


def test_a_tile_follows_the_anchor_nearest_to_it():
    g = fill(make(1), range(6))
    for lst in g._records.values():
        for t in (r for r in lst if r.folded):
            centre = (np.array(t.base[::-1]) + 0.5) * g.resolution
            d = {s: math.hypot(p.x - centre[0], p.y - centre[1]) for s, p in g._anchor_pose.items() if s <= 4}
            assert d[t.owner_submap] == min(d.values())
            assert t.bounds()[0] // TILE_CELLS == t.bounds()[1] // TILE_CELLS  # within one tile


def test_a_fold_waits_for_a_deferred_recomposition():
    def unfolded(g):
        return sorted(sub for sub, lst in g._records.items() if any(not r.folded for r in lst))

    g = fill(make(1), range(3))
    assert unfolded(g) == [2]  # submaps 0 and 1 are one submap older than the newest
    assert g.request_recompose({0: Pose(0.9, 0.3, -0.3)}) and g.recomposing
    fill(g, [3])  # submap 2 is due, but the pending job holds the records
    assert g.recomposing and unfolded(g) == [2, 3]
    while g.recomposing:
        g.advance(10_000)
    fill(g, [4])  # one submap a scan: 2, then 3
    assert unfolded(g) == [4]


def test_a_saved_grid_with_base_tiles_restores_and_keeps_mapping_the_same():
    g = fill(make(2), range(10))
    saved = {k: np.asarray(v).copy() for k, v in g.state_arrays().items()}
    back = make(2)
    back.restore_arrays(saved)
    _same_grid(back, g)
    assert tiles(back) == tiles(g) and back._base.keys() == g._base.keys()
    assert back.stats().submaps == g.stats().submaps == 10
    for grid in (g, back):
        fill(grid, range(10, 13))
        grid.update_anchors({sub: Pose(a.x + 0.3, a.y, a.theta) for sub, a in enumerate(ANCHORS[:13])})
    _same_grid(back, g)
    assert back.stats().record_entries == g.stats().record_entries


def test_a_deferred_recomposition_of_base_tiles_ends_in_the_grid_update_anchors_gives():
    at_once, deferred = fill(make(2), range(10)), fill(make(2), range(10))
    moved = {sub: Pose(a.x + 0.37, a.y - 0.21, a.theta + 0.03) for sub, a in enumerate(ANCHORS[:10])}
    assert at_once.update_anchors(moved)
    assert deferred.request_recompose(moved)
    calls = 0
    while deferred.recomposing:
        deferred.advance(max_cells=3000)  # a few tiles a call
        calls += 1
    assert calls > tiles(deferred) // 4
    _same_grid(deferred, at_once)


def test_the_tiles_boxes_and_transforms_in_one_pass_are_the_records_own():
    g = fill(make(2), range(8))
    g.update_anchors({sub: Pose(a.x + 0.21, a.y + 0.13, a.theta - 0.02) for sub, a in enumerate(ANCHORS[:8])})
    ts = [r for lst in g._records.values() for r in lst if r.folded]
    boxes, inverse, reach = g._tile_geometry(ts)
    for t, box, inv, r in zip(ts, boxes, inverse, reach):
        assert tuple(box) == g._placement(t)[0]
        np.testing.assert_allclose(inv, g._prepare_replay(t)[2], rtol=0, atol=1e-9)
        assert tuple(r) == tuple(g._reach([t])[0])
        assert box[0] <= r[0] <= r[1] <= box[1] and box[2] <= r[2] <= r[3] <= box[3]  # within the replay's box
