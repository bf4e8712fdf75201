"""A cell's state: the flag bits, log-odds in fixed point, the margins and tolerances, and the grid's summaries."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from objectmap.types import Pose, wrap_angle

# Cell flag bits. TRANSIENT implies WAS_FREE implies OBSERVED, everywhere.
_OBSERVED = np.uint8(1)
_WAS_FREE = np.uint8(2)  # has been below the unoccupied threshold
_TRANSIENT = np.uint8(4)  # ... with all 8 neighbours too (or without the rule)
# Scratch bits, set and cleared within one call (never stored, never recorded):
# they deduplicate a scan's cells without a grid-sized scratch array.
_MARK = np.uint8(128)
_HIT = np.uint8(64)

# Log-odds are kept in thousandths, as int16: 2 bytes a cell instead of 8 (a
# campus-sized map is tens of millions of cells, its records more), integer
# sums that replay exactly, and the same grid on every machine. The config
# bounds |l| by 16, so a cell (±16 000) and a record's net change to it
# (at most l_max − l_min ≤ 32 000) both fit.
_LOGODDS = np.int16
_LOGODDS_PER_UNIT = 1000

# An anchor that moved less than this is treated as unmoved: half a cell of
# translation, and 0.1° of rotation (1.4 cm, a quarter cell, at 8 m range).
MOVE_TOLERANCE_CELLS = 0.5
MOVE_TOLERANCE_DEG = 0.1

# Touched cells are kept this many cells away from the array border, so the
# 3x3 neighbourhood of every touched cell is inside the array.
_MARGIN_CELLS = 2
# Growth adds at least this many cells (or a quarter of the current size) on
# the side that overflowed, so enlarging is amortised over many scans.
_GROW_MIN_CELLS = 64

# map_server (negate = 0) reads a pixel v as p = (255 - v) / 255, so the
# unknown pixel 205 reads as 50/255 ≈ 0.19608; a map.yaml free_thresh must stay
# below that (ROS's default 0.196 does) or unknown cells load as free.
_MAP_FREE_THRESH_MAX = 0.196


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _points(name: str, a) -> np.ndarray:
    """Validate an (N, 2) array of finite coordinates."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.size == 0:
        return arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected an (N, 2) array of points, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ValueError(f"{name}: point {bad} is not finite: {arr[bad].tolist()}")
    return arr


def _moved(a: Pose, b: Pose, resolution: float) -> bool:
    return math.hypot(a.x - b.x, a.y - b.y) > MOVE_TOLERANCE_CELLS * resolution or abs(
        float(wrap_angle(a.theta - b.theta))
    ) > math.radians(MOVE_TOLERANCE_DEG)


@dataclass(frozen=True)
class GridStats:
    """Cell counts of the grid (observed = permanent + rim + transient)."""

    shape: tuple[int, int]
    cells_observed: int
    cells_transient: int
    cells_permanent: int
    cells_rim: int
    submaps: int
    records: int  # a submap has several when its anchor estimate moved while it was filled
    record_entries: int  # cells stored in all records (their memory)
    # Cells of the tiles the grid stores (objectmap.slam.grid.tiles): memory, not content, so not compared (a
    # reloaded grid stores only the tiles that hold anything).
    cells_stored: int = field(default=0, compare=False)


@dataclass(frozen=True)
class MapMetadata:
    """What ``map.yaml`` needs for :meth:`OccupancyGrid.map_image` (ROS map_server).

    ``free_thresh`` is the value that decodes the trinary image exactly: the
    unknown pixel 205 reads as p ≈ 0.196, so a free threshold at or above that
    (e.g. the config's 0.2) would make map_server read unknown cells as free.
    """

    resolution: float
    origin: tuple[float, float, float]
    occupied_thresh: float
    free_thresh: float
    negate: int = 0
