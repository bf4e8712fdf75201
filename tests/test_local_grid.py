"""The robot-centred local grid (objectmap/slam/local_grid.py): evidence with a short memory, labels
from what holds still now, a window that follows the robot by whole cells, the movers' returns left out.

Cells of 0.1 m in a 4 m window (40 cells, the robot within 0.5 m of its centre) and beams that free
every cell up to their return (no margin) unless a test says otherwise, so cells can be counted by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from objectmap.config import GridConfig, LocalGridConfig
from objectmap.slam.local_grid import LocalGrid
from objectmap.types import Pose, ReadingLabel

S, D, U = ReadingLabel.STATIC, ReadingLabel.DYNAMIC, ReadingLabel.UNLABELLED
NONE = np.empty((0, 2))
SENSOR = Pose(0.05, 0.05, 0.0)  # the centre of a cell


def make(memory_s: float = 1.0, free_margin_m: float = 0.0, **local) -> LocalGrid:
    local = {"size_m": 4.0, "resolution_m": 0.1, "shift_m": 0.5, "memory_s": memory_s, **local}
    return LocalGrid(GridConfig(resolution_m=0.1, free_margin_m=free_margin_m, grazing_margin_max_m=0.0,
                                local=LocalGridConfig(**local)))


def labels(g: LocalGrid, *points) -> list[int]:
    return g.read_readings(np.array(points, dtype=float))[0].tolist()


def fan(range_m: float, half_deg: float = 20.0, beams: int = 41) -> np.ndarray:
    """Sensor-frame returns of a wall arc ``range_m`` ahead, one beam a degree."""
    a = np.radians(np.linspace(-half_deg, half_deg, beams))
    return range_m * np.column_stack((np.cos(a), np.sin(a)))


def test_nothing_inserted_reads_unlabelled():
    lab, held, seen_free = make().read_readings(np.array([[1.0, 0.0], [0.0, 0.0]]))
    assert lab.tolist() == [U, U] and not held.any() and not seen_free.any()


def test_a_cell_hit_once_reads_static_and_its_evidence_decays_with_the_memory():
    g = make(memory_s=1.0)
    g.insert(0.0, SENSOR, np.array([[1.0, 0.0]]), NONE)
    lab, held, seen_free = g.read_readings(np.array([[1.05, 0.05]]))
    assert (lab.tolist(), held.tolist(), seen_free.tolist()) == ([S], [True], [False])
    # One beam through it a memory later: the hit (0.85) has decayed by e to 0.31, less than the beam's
    # free evidence (0.4), so the cell no longer holds occupied (-0.09: neither held nor seen free, both
    # needing a hit or a crossing within about a memory). Without the decay it would (0.45).
    g.insert(1.0, SENSOR, np.array([[2.0, 0.0]]), NONE)
    lab, held, seen_free = g.read_readings(np.array([[1.05, 0.05]]))
    assert held.tolist() == [False] and seen_free.tolist() == [False] and lab.tolist() == [U]
    forever = make(memory_s=1000.0)
    forever.insert(0.0, SENSOR, np.array([[1.0, 0.0]]), NONE)
    forever.insert(1.0, SENSOR, np.array([[2.0, 0.0]]), NONE)
    assert labels(forever, [1.05, 0.05]) == [S]


def test_a_cell_hit_once_and_not_seen_since_is_unlabelled_a_few_memories_later():
    g = make(memory_s=1.0)
    g.insert(0.0, SENSOR, np.array([[1.0, 0.0]]), NONE)
    assert labels(g, [1.05, 0.05]) == [S]
    for k in range(1, 51):  # 5 s of scans that look elsewhere (a wall behind the robot)
        g.insert(0.1 * k, SENSOR, np.array([[-1.0, 0.0]]), NONE)
    assert labels(g, [-0.95, 0.05]) == [S]  # what is seen again and again holds
    assert labels(g, [1.05, 0.05]) == [U]


def test_floor_seen_free_over_several_scans_reads_dynamic_then_fades():
    g = make(memory_s=1.0)
    for k in range(8):
        g.insert(0.1 * k, SENSOR, fan(1.5), NONE)
    floor, wall, rim = [0.85, 0.05], [1.55, 0.05], [1.45, 0.05]
    lab, held, seen_free = g.read_readings(np.array([floor, wall, rim]))
    assert lab.tolist() == [D, S, U]  # the cell before the wall is free, but its neighbour holds: the rim
    assert held.tolist() == [False, True, False] and seen_free.tolist() == [True, False, True]
    # One glance is not enough: a cell crossed once (-0.4) is not yet below p = 0.2 (-1.39).
    once = make(memory_s=1.0)
    once.insert(0.0, SENSOR, fan(1.5), NONE)
    assert labels(once, floor) == [U]
    # Unseen for three memories (beams elsewhere), the floor is no longer known to be free now.
    for k in range(1, 4):
        g.insert(0.7 + k, SENSOR, np.array([[-1.0, 0.0]]), NONE)
    assert labels(g, floor) == [U]


def test_the_window_follows_the_robot_by_whole_cells_and_forgets_what_it_uncovers():
    g = make(memory_s=1000.0)  # no forgetting over time here
    ahead, behind = [1.05, 0.05], [-1.75, 0.05]  # window columns 30 and 2 of 40
    g.insert(0.0, SENSOR, np.array([[1.0, 0.0], [-1.8, 0.0]]), NONE)
    assert labels(g, ahead, behind, [1.15, 0.05]) == [S, S, U]

    def move_to(x: float, t: float) -> None:
        g.insert(t, Pose(x, 0.05, 0.0), NONE, NONE)  # no beam: only the window moves

    move_to(0.45, 1.0)  # 4 cells from the centre: the window stays
    assert labels(g, ahead, behind) == [S, S]
    move_to(0.55, 2.0)  # 5 cells (shift_m): the window moves 5 cells and `behind` falls out of it
    assert labels(g, ahead, behind, [1.15, 0.05], [0.95, 0.05]) == [S, U, U, U]
    move_to(0.05, 3.0)  # back: the window covers `behind` again, but what it held there is gone
    assert labels(g, ahead, behind) == [S, U]
    assert g.read_readings(np.array([behind]))[2].tolist() == [False]


def test_returns_marked_no_hit_clear_their_beam_and_leave_their_endpoint_unknown():
    # The plain 0.1 m margin: the free part of a 1 m beam ends at 0.95 m, short of the return's cell.
    g = make(free_margin_m=0.1)
    for k in range(8):
        g.insert(0.1 * k, SENSOR, fan(1.0), NONE, hits=np.zeros(41, bool))
    lab, held, seen_free = g.read_readings(np.array([[1.05, 0.05], [0.55, 0.05]]))
    assert held.tolist() == [False, False] and lab.tolist() == [U, D]
    every = make(free_margin_m=0.1)
    for k in range(8):
        every.insert(0.1 * k, SENSOR, fan(1.0), NONE)
    assert labels(every, [1.05, 0.05], [0.55, 0.05]) == [S, D]


def test_hits_stay_with_their_returns_when_far_returns_are_dropped():
    # The return 10 m away lies beyond the window's reach and is dropped, with its entry of the mask.
    g = make()
    g.insert(0.0, SENSOR, np.array([[0.5, 0.0], [10.0, 0.0], [0.0, 0.5]]), NONE, hits=[False, True, True])
    assert labels(g, [0.55, 0.05], [0.05, 0.55]) == [U, S]
    assert g.read_readings(np.array([[0.55, 0.05]]))[1].tolist() == [False]


def test_no_return_beams_clear_without_occupying():
    g = make()
    free = fan(1.2)  # as points at the end of no-return beams
    for k in range(8):
        g.insert(0.1 * k, SENSOR, NONE, free)
    lab, held, _ = g.read_readings(np.array([[0.85, 0.05], [1.15, 0.05]]))
    assert lab.tolist()[0] == D and not held.any()
