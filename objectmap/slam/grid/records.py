"""Submap records: each submap's cell changes, kept to replay at a new anchor, and the windows' growth."""

from __future__ import annotations

import numpy as np

from objectmap.slam.grid.cells import _GROW_MIN_CELLS, _LOGODDS, _MARGIN_CELLS
from objectmap.slam.grid.tiles import TiledCells
from objectmap.types import Pose


def _grown(origin: tuple[int, int], shape: tuple[int, int], box: tuple[int, int, int, int], first_pad: int):
    """Origin and shape of a dense window grown to hold ``box`` (iy0, iy1, ix0,
    ix1; absolute, inclusive), or None if it already does. Empty, it is the box
    plus ``first_pad`` cells around; else each side that overflows grows past
    the box by a quarter of the window (at least _GROW_MIN_CELLS), so that
    growing, which copies the window, is amortised over many scans."""
    (oy, ox), (h, w) = origin, shape
    y0, y1, x0, x1 = box
    if h == 0:
        return (y0 - first_pad, x0 - first_pad), (y1 - y0 + 1 + 2 * first_pad, x1 - x0 + 1 + 2 * first_pad)
    if y0 >= oy and y1 < oy + h and x0 >= ox and x1 < ox + w:
        return None
    sy, sx = max(_GROW_MIN_CELLS, h // 4), max(_GROW_MIN_CELLS, w // 4)
    ny0 = oy if y0 >= oy else y0 - sy
    nx0 = ox if x0 >= ox else x0 - sx
    ny1 = oy + h - 1 if y1 < oy + h else y1 + sy
    nx1 = ox + w - 1 if x1 < ox + w else x1 + sx
    return (ny0, nx0), (ny1 - ny0 + 1, nx1 - nx0 + 1)


class _Record:
    """One submap's contribution, on the world lattice of reference anchor ``ref``.

    Entry i says: absolute lattice cell (iy[i], ix[i]) changed by delta[i] in
    log-odds and raised flags[i], summed / OR-ed over the scans of this
    record. ``placed`` is the anchor pose with which the contribution sits in
    the global grid now. One entry per cell touched: the grid merges a scan
    into the record through a cell -> entry index (see OccupancyGrid._bind).
    """

    __slots__ = ("_delta", "_dx", "_dy", "_flags", "base", "cells_box", "n", "owner_submap", "placed", "ref", "seq")

    def __init__(self, seq: int, ref: Pose, base: tuple[int, int], coord_dtype=np.int16) -> None:
        self.seq = seq
        self.ref = ref
        self.placed = ref
        self.n = 0
        # A base tile (objectmap.slam.grid.fold) holds settled submaps' changes and follows owner_submap's
        # anchor; its bounds() are kept in cells_box, since tiles are many and their geometry is batched.
        self.owner_submap: int | None = None
        self.cells_box: tuple[int, int, int, int] | None = None
        # Cells are kept relative to ``base`` (the centre of the first scan's
        # cells), in int16 where a record cannot span more (4 bytes an entry
        # instead of 8; outdoors records hold more entries than the grid has cells).
        self.base = base
        self._dy = np.empty(0, dtype=coord_dtype)
        self._dx = np.empty(0, dtype=coord_dtype)
        self._delta = np.empty(0, dtype=np.int16)  # thousandths of log-odds
        self._flags = np.empty(0, dtype=np.uint8)

    @property
    def folded(self) -> bool:
        """A base tile, not a submap's own record."""
        return self.owner_submap is not None

    def fits(self, y0: int, y1: int, x0: int, x1: int) -> bool:
        """Can cells in [y0..y1] × [x0..x1] (absolute) be stored?"""
        info = np.iinfo(self._dy.dtype)
        by, bx = self.base
        return info.min <= y0 - by and y1 - by <= info.max and info.min <= x0 - bx and x1 - bx <= info.max

    def bounds(self) -> tuple[int, int, int, int]:
        """(iy0, iy1, ix0, ix1) of the record's cells (absolute, inclusive); needs n > 0."""
        dy, dx = self._dy[: self.n], self._dx[: self.n]
        by, bx = self.base
        return int(dy.min()) + by, int(dy.max()) + by, int(dx.min()) + bx, int(dx.max()) + bx

    @property
    def iy(self) -> np.ndarray:
        return self._dy[: self.n].astype(np.int32) + np.int32(self.base[0])

    @property
    def ix(self) -> np.ndarray:
        return self._dx[: self.n].astype(np.int32) + np.int32(self.base[1])

    @property
    def delta(self) -> np.ndarray:
        return self._delta[: self.n]

    @property
    def flags(self) -> np.ndarray:
        return self._flags[: self.n]

    def add_cells(self, iy: np.ndarray, ix: np.ndarray) -> np.ndarray:
        """Append zeroed entries for new cells; returns their entry indices."""
        k = len(iy)
        if self.n + k > len(self._dy):
            cap = max(2 * len(self._dy), self.n + k, 1024)  # doubling: amortised O(1) per entry
            for name in ("_dy", "_dx", "_delta", "_flags"):
                old = getattr(self, name)
                new = np.zeros(cap, dtype=old.dtype)
                new[: self.n] = old[: self.n]
                setattr(self, name, new)
        idx = np.arange(self.n, self.n + k)
        self._dy[idx], self._dx[idx] = iy - self.base[0], ix - self.base[1]
        self._delta[idx], self._flags[idx] = 0, 0
        self.n += k
        return idx

    def trim(self) -> None:
        """Give back the capacity beyond ``n``: a record that scans stopped
        merging into keeps what it holds for the rest of the run (up to half
        its arrays would be the doubling's slack)."""
        if len(self._dy) > self.n:
            for name in ("_dy", "_dx", "_delta", "_flags"):
                setattr(self, name, getattr(self, name)[: self.n].copy())

    def accumulate(self, entry: np.ndarray, delta: np.ndarray, flags: np.ndarray) -> None:
        """Add one scan's changes to distinct entries."""
        self._delta[entry] += delta
        self._flags[entry] |= flags


class _Recomposition:
    """A deferred re-composition: the records still to replay and the shadow
    grid they are replayed into (absolute lattice offset, growing like the
    grid itself)."""

    def __init__(self, records: list[_Record]) -> None:
        self.records = records
        self.next = 0
        self.again = False
        # The record under way, replayed a band of rows at a time: its
        # placement box (fixed when it was started), the next row, and its
        # prepared raster.
        self.box: tuple[int, int, int, int] | None = None
        self.row = 0
        self.prepared = None
        self.raised = np.zeros(3, dtype=np.int64)  # cells that gained OBSERVED, WAS_FREE, TRANSIENT so far
        self.cells = TiledCells(_LOGODDS)  # the shadow: tiles are allocated as the replays reach them

    def canvas_cover(self, box: tuple[int, int, int, int]) -> None:
        # Sized once for every record at the start (OccupancyGrid._new_job); it
        # grows here only for what was inserted meanwhile, then as the grid does.
        y0, y1, x0, x1 = box[0] - _MARGIN_CELLS, box[1] + _MARGIN_CELLS, box[2] - _MARGIN_CELLS, box[3] + _MARGIN_CELLS
        grown = _grown(self.cells.offset, self.cells.shape, (y0, y1, x0, x1), first_pad=0)
        if grown is not None:
            self.cells.regrow(*grown)


class _SlotWindow:
    """cell -> entry index in the record that scans merge into (-1: none),
    dense over a window of the absolute lattice around that record, not over
    the grid: a campus-sized map is tens of millions of cells, the area one
    submap touches a small part of it. The window grows like the grid
    (amortised) and starts afresh at each new record."""

    def __init__(self) -> None:
        self.owner: _Record | None = None
        self.origin = (0, 0)  # absolute (iy, ix) of array[0, 0]
        self.array = np.full((0, 0), -1, dtype=np.int32)

    def bind(self, rec: _Record) -> None:
        self.owner = rec
        self.origin, self.array = (0, 0), np.full((0, 0), -1, dtype=np.int32)
        if rec.n:
            self.cover(*rec.bounds())

    def cover(self, y0: int, y1: int, x0: int, x1: int) -> None:
        """Grow the window to hold absolute cells [y0..y1] × [x0..x1]."""
        grown = _grown(self.origin, self.array.shape, (y0, y1, x0, x1), first_pad=_GROW_MIN_CELLS)
        if grown is None:
            return
        self.origin, shape = grown
        self.array = np.full(shape, -1, dtype=np.int32)
        rec = self.owner
        if rec is not None and rec.n:
            self.array[rec.iy - self.origin[0], rec.ix - self.origin[1]] = np.arange(rec.n, dtype=np.int32)

    def lookup(self, iy: np.ndarray, ix: np.ndarray) -> np.ndarray:
        return self.array[iy - self.origin[0], ix - self.origin[1]]

    def assign(self, iy: np.ndarray, ix: np.ndarray, entries: np.ndarray) -> None:
        self.array[iy - self.origin[0], ix - self.origin[1]] = entries
