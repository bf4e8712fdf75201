"""A robot-centred occupancy grid with a short memory, for when the map is blind.

The paper's labels need a map that holds still: a cell is transient if it
was *ever* seen free, so a smeared map (a pose that drifted, matches that
pinned nothing) turns walls, trees and hedges transient for good and nearly
every reading comes out dynamic. Outdoors with a short narrow laser and no
odometry that is the normal case: most scan matches are degenerate, and
"ever" spans minutes of drift.

The local grid asks a smaller question over a shorter time, as leg_tracker's
local grid does (Leigh et al. 2015): what holds still against its
surroundings *now*. It is a fixed-size window of the map frame that moves
with the robot (by whole cells, once the robot is ``shift_m`` from its
centre), built from the same beam evidence as the map (free along each beam
up to the free and grazing margins, occupied at its return, the movers'
returns left out), and every cell's log-odds decays towards unknown with the
time constant ``memory_s``. So a wall or a hedge hit again and again *holds
occupied*, whatever the drift a minute ago, and what was smeared fades.

A reading is then

* **static** when its cell holds occupied: evidence of a hit within about
  one memory (log-odds above ``log_odds_occupied / e``);
* **dynamic** when its cell and its 8 neighbours are below the unoccupied
  threshold now: seen free recently, and by more than a stray beam
  (footnote 1's rim, read over the memory instead of for ever);
* **unlabelled** otherwise: not seen lately, or seen both ways.

A cell *holds occupied* and was *seen free* (what individuation asks of a
reading's cell) by the same rule: a hit, or a free crossing, within about
one memory.

Cost: per scan, the cells its beams cross (as for the map) plus one pass
over the window to decay it (a 20 m window at 5 cm is 160 000 cells).
"""

from __future__ import annotations

import math

import numpy as np

from objectmap.config import GridConfig
from objectmap.slam.grid import _logit, grazing_margins, traverse
from objectmap.types import Pose, ReadingLabel

__all__ = ["LocalGrid"]

#: The time a scan is taken to last where the stamps do not say (zero, repeated or backwards): a typical laser's.
_UNSTAMPED_PERIOD_S = 0.1
_FORGET_MEMORIES = 10.0


class LocalGrid:
    """The window, its evidence and its labels (module doc)."""

    def __init__(self, cfg: GridConfig) -> None:
        self.cfg = cfg
        local = cfg.local
        self.resolution = float(local.resolution_m)
        self.size = max(8, math.ceil(local.size_m / self.resolution))
        self._l = np.zeros((self.size, self.size), dtype=np.float32)
        self._offset: tuple[int, int] | None = None  # lattice (row, col) of window cell [0, 0]
        self._l_free = float(cfg.log_odds_free)
        self._l_occ = float(cfg.log_odds_occupied)
        self._l_min, self._l_max = float(cfg.log_odds_min), float(cfg.log_odds_max)
        self._l_unoccupied = _logit(cfg.unoccupied_probability)
        # One hit, or one free crossing, a memory ago: below these the evidence has faded to unknown.
        self._l_held = self._l_occ / math.e
        self._l_seen_free = self._l_free / math.e
        self._shift_cells = max(1, round(local.shift_m / self.resolution))
        self._last_stamp: float | None = None

    # ------------------------------------------------------------- window
    def _follow(self, x: float, y: float) -> None:
        """Centre the window on (x, y) when the robot has left its middle by shift_m or more."""
        r, c = math.floor(y / self.resolution), math.floor(x / self.resolution)
        half = self.size // 2
        if self._offset is None:
            self._offset = (r - half, c - half)
            return
        dr, dc = r - half - self._offset[0], c - half - self._offset[1]
        if abs(dr) < self._shift_cells and abs(dc) < self._shift_cells:
            return
        self._l = _shifted(self._l, dr, dc)
        self._offset = (self._offset[0] + dr, self._offset[1] + dc)

    def _cells(self, world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, inside) of world points in the window."""
        lattice = np.floor(world / self.resolution).astype(np.int64)
        rows, cols = lattice[:, 1] - self._offset[0], lattice[:, 0] - self._offset[1]
        inside = (rows >= 1) & (rows < self.size - 1) & (cols >= 1) & (cols < self.size - 1)
        return rows, cols, inside

    # ------------------------------------------------------------- labels
    def read_readings(self, endpoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(labels, held, seen_free) per world endpoint, as
        :meth:`objectmap.slam.grid.OccupancyGrid.read_readings` gives them (module doc)."""
        n = len(endpoints)
        labels = np.full(n, ReadingLabel.UNLABELLED, dtype=np.int8)
        held = np.zeros(n, dtype=bool)
        seen_free = np.zeros(n, dtype=bool)
        if self._offset is None or n == 0:
            return labels, held, seen_free
        rows, cols, inside = self._cells(np.asarray(endpoints, dtype=np.float64))
        r, c = rows[inside], cols[inside]
        lo = self._l[r, c]
        free_around = np.ones(len(r), dtype=bool)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                free_around &= self._l[r + dy, c + dx] < self._l_unoccupied
        lab = np.full(len(r), ReadingLabel.UNLABELLED, dtype=np.int8)
        lab[lo > self._l_held] = ReadingLabel.STATIC
        lab[free_around] = ReadingLabel.DYNAMIC
        labels[inside] = lab
        held[inside] = lo > self._l_held
        seen_free[inside] = lo < self._l_seen_free
        return labels, held, seen_free

    # ------------------------------------------------------------- evidence
    def insert(self, stamp: float, sensor: Pose, points_sensor: np.ndarray, free_sensor: np.ndarray,
               hits: np.ndarray | None = None) -> None:
        """Decay the window to ``stamp``, then add one scan's evidence: free along every beam (the returns' up
        to their margins, ``free_sensor`` up to their ends), occupied at the returns ``hits`` marks (all by
        default)."""
        self._follow(sensor.x, sensor.y)
        self._decay(stamp)
        pts = np.asarray(points_sensor, dtype=np.float64).reshape(-1, 2)
        free = np.asarray(free_sensor, dtype=np.float64).reshape(-1, 2)
        half = 0.5 * self.size * self.resolution
        if len(pts):
            near = np.hypot(pts[:, 0], pts[:, 1]) <= half * math.sqrt(2.0)
            pts = pts[near]
            hits = None if hits is None else np.asarray(hits, dtype=bool)[near]
        if len(pts) + len(free) == 0:
            return
        cfg = self.cfg
        rng = np.hypot(pts[:, 0], pts[:, 1])
        margin = cfg.free_margin_m
        if cfg.grazing_margin_max_m > margin and len(pts):
            margin = grazing_margins(pts, rng, margin, cfg.grazing_margin_max_m, cfg.grazing_one_sided)
        keep = np.clip(1.0 - margin / np.maximum(rng, 1e-9), 0.0, 1.0)
        ends = sensor.transform(np.concatenate((pts * keep[:, None], free))) / self.resolution
        su, sv = sensor.x / self.resolution, sensor.y / self.resolution
        rows, cols = traverse(su, sv, ends[:, 0], ends[:, 1])
        rows, cols = rows - self._offset[0], cols - self._offset[1]
        ok = (rows >= 0) & (rows < self.size) & (cols >= 0) & (cols < self.size)
        crossed = np.unique(rows[ok] * self.size + cols[ok])
        hit_pts = sensor.transform(pts if hits is None else pts[hits])
        hr, hc, hin = self._cells(hit_pts)
        occupied = np.unique(hr[hin] * self.size + hc[hin])
        crossed = np.setdiff1d(crossed, occupied, assume_unique=True)  # the hit wins over the crossing
        flat = self._l.reshape(-1)
        flat[crossed] = np.maximum(flat[crossed] + self._l_free, self._l_min)
        flat[occupied] = np.minimum(flat[occupied] + self._l_occ, self._l_max)

    def _decay(self, stamp: float) -> None:
        local = self.cfg.local
        dt = _UNSTAMPED_PERIOD_S
        if self._last_stamp is not None and stamp - self._last_stamp > 1e-6:
            # Ten memories forget everything (e^-10 of a clamped cell is far below every threshold).
            dt = min(stamp - self._last_stamp, _FORGET_MEMORIES * local.memory_s)
        self._last_stamp = stamp if self._last_stamp is None else max(stamp, self._last_stamp)
        self._l *= np.float32(math.exp(-dt / local.memory_s))


def _shifted(a: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """``a`` moved by (-dr, -dc) cells (the window moved by (dr, dc)); cells it uncovers are unknown."""
    out = np.zeros_like(a)
    h, w = a.shape
    if abs(dr) >= h or abs(dc) >= w:
        return out
    src_r = slice(max(dr, 0), h + min(dr, 0))
    dst_r = slice(max(-dr, 0), h + min(-dr, 0))
    src_c = slice(max(dc, 0), w + min(dc, 0))
    dst_c = slice(max(-dc, 0), w + min(-dc, 0))
    out[dst_r, dst_c] = a[src_r, src_c]
    return out
