"""Occupancy grid with the paper's transient / permanent cell labels.

The grid
--------
Each cell holds the log-odds ``l = log(p / (1 - p))`` that it is occupied
(Moravec 1988). A beam is evidence that every cell it crosses is empty and
that the cell of its endpoint is occupied, so one scan adds ``log_odds_free``
(< 0) to the crossed cells and ``log_odds_occupied`` (> 0) to the endpoint
cells, then clamps ``l`` to ``[log_odds_min, log_odds_max]``. The clamp is
what makes the grid forget: a cell that was occupied for a long time needs
only ``(l_max - l_threshold) / |l_free|`` free observations to look empty, which
is the paper's "changes in occupancy are quickly washed out". A cell with
``l = 0`` (p = 0.5) that no beam has touched is *unknown*. Log-odds are
stored in thousandths as int16, so every update is an exact integer sum (and
replaying records, below, gives back the live grid bit for bit), and a cell
costs 3 bytes with its flags: an outdoor campus log maps tens of millions.
A record entry (below) costs 7 bytes: int16 offsets of its cell from the
record's base, its int16 change and its flags.

Within one scan a cell gets at most one free and one occupied update, however
many beams cross it (beams fan out from one point, so cells near the sensor
are crossed by dozens of them); when a cell is both crossed and hit, the hit
wins, because the endpoint is the only direct evidence a beam gives.

A beam with no return is evidence of free space only as far as it can be
trusted: up to ``max_range_clear_m`` (0 by default: dark surfaces, glass and
dropouts make such beams pass through real walls), and, between two valid
returns, up to the bound its neighbours give (``bounded_free_sensor``, see
:meth:`objectmap.types.Scan.flanked_free_points`), which stops short of any
straight surface through those returns.

Beams are traversed exactly (Amanatides & Woo): the cells a segment visits are
the start cell plus the cell entered at each crossing of a vertical or a
horizontal grid line. The crossings with the vertical lines are at known
parameters ``t = (x_k - x_0) / dx``, so the cell entered there is
``(floor(y(t)), x_k ± 1)`` — no marching loop, no sort, one vectorized
expression for all beams of a scan.

The paper's labels (section Individuation)
------------------------------------------
A cell is *transient* once its probability has *ever* fallen below
``unoccupied_probability``, i.e. ``l < logit(unoccupied_probability)``, and it
stays transient for good; an observed cell that never did is *permanent*.
Footnote 1 adds, against small localization errors, that a cell turns
transient only if all its 8 neighbours are below the threshold at the same
moment; a cell that was below the threshold alone is left on the thin *rim*
of unlabelled cells around permanent structure. The footnote says a cell
"may also require" this, and ``grid.rim_rule`` chooses among readings of it:
the neighbours below the threshold at the same moment (``simultaneous``), or
each now or at some earlier moment (``ever_free``: a person standing where
the robot once saw free space fills some neighbours back in, which would
keep their cells on the rim), or the rim only next to permanent cells
(``permanent_only``: a neighbour blocks only when it was observed and never
unoccupied); ``grid.rim_width_m`` sets the neighbourhood in metres rather than
in cells. Only the cells a scan touches
are checked, so labelling costs as much as the scan, never the map.

A reading is *static* when its endpoint lies in a permanent cell, *dynamic* in
a transient one, unlabelled otherwise (unknown cell or rim).

Following the pose graph (submaps)
----------------------------------
After a loop closure the keyframe poses move, and the grid must move with
them without re-casting a single ray. Each scan belongs to a submap anchored
on a keyframe; the grid keeps, per submap, a sparse record of what the
submap's scans did: for every cell they touched, the change in log-odds they
*actually applied* (after clamping), and the labels they *raised* (observed,
below threshold, transient). Records are merged per cell as scans arrive, so
a record holds one entry per cell its submap touched.

Why applied changes, replayed in order: the live grid is
``l_k = clamp(l_{k-1} + Δ_k)`` scan after scan, and the applied changes
``l_k − l_{k−1}`` telescope, so replaying the records in the order they were
made, ``l ← clamp(l + Δ_record)``, gives back the live grid exactly when no
anchor moved (given that submaps are filled one after another, as SLAM does). (Summing raw increments and clamping once would not: a wall
seen 1000 times would sum to +850 and never clear again.) When anchors
moved, every record is rigidly re-placed and the same replay gives the
corrected grid. Why only the labels a scan raised: while the grid is
misaligned, a cell may be below the threshold only through another submap's
evidence; attributing that to this submap would carry a transient flag onto
its walls once the misalignment is corrected.

A record lives on the world lattice as it was when its scans were inserted
with anchor pose ``R`` (its *reference*; equivalently, cells in the anchor's
frame via ``R⁻¹``); placed with a new anchor ``Q`` its cells move by
``T = Q ∘ R⁻¹``. Re-placing is done by pulling, not pushing: every
destination cell takes the value of the record cell nearest to
``T⁻¹(destination centre)``, nearest-neighbour image resampling. Pushing
each record cell to its nearest destination cell would leave holes and
double-counted cells in a moiré pattern as soon as ``T`` rotates the lattice.
If a submap's anchor estimate drifts by more than the move tolerance between
two of its scans, its later scans start a new record with the new reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from objectmap.config import GridConfig
from objectmap.slam import kernels
from objectmap.types import CellLabel, Pose, ReadingLabel, wrap_angle

__all__ = ["MOVE_TOLERANCE_CELLS", "MOVE_TOLERANCE_DEG", "GridStats", "MapMetadata", "OccupancyGrid", "traverse"]

# Cell flag bits. TRANSIENT implies WAS_FREE implies OBSERVED, everywhere.
_OBSERVED = np.uint8(1)
_WAS_FREE = np.uint8(2)  # has been below the unoccupied threshold
_TRANSIENT = np.uint8(4)  # ... with all 8 neighbours too (or without the rule)
# Scratch bits, set and cleared within one call (never stored, never recorded):
# they deduplicate a scan's cells without a grid-sized scratch array.
_MARK = np.uint8(128)
_HIT = np.uint8(64)
# grazing_margins: a return and its two neighbours lie on one surface when the
# chord through the neighbours is at most this long and the return at most
# this far off it (a grazing wall's returns lie metres apart; a leg, a corner
# or a jump between surfaces bends the chord by more).
_SURFACE_CHORD_MAX_M = 12.0
_SURFACE_BEND_M = 0.1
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


def traverse(u0: float, v0: float, u1: np.ndarray, v1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All cells crossed by the segments from (u0, v0) to each (u1[i], v1[i]).

    Coordinates are in cell units (cell (r, c) is ``[c, c+1) × [r, r+1)``).
    Returns (rows, cols) of the start cell once, then for every segment the
    cell entered at each crossing of a vertical line ``u = k`` and of a
    horizontal line ``v = k``; together these are exactly the cells the
    segment passes through, its end cell included. Order is unspecified and
    cells shared by several segments repeat.
    """
    c0, r0 = math.floor(u0), math.floor(v0)
    du, dv = u1 - u0, v1 - v0
    c1, r1 = np.floor(u1).astype(np.int64), np.floor(v1).astype(np.int64)
    rows = [np.array([r0], dtype=np.int64)]
    cols = [np.array([c0], dtype=np.int64)]
    # The same construction twice: crossings of vertical lines (the column
    # steps, row read off at the crossing) and of horizontal ones.
    for a0, b0, da, db, a1, b1, out_a, out_b in (
        (u0, v0, du, dv, c1, r1, cols, rows),
        (v0, u0, dv, du, r1, c1, rows, cols),
    ):
        ia0, ib0 = math.floor(a0), math.floor(b0)
        n = np.abs(a1 - ia0)
        total = int(n.sum())
        if total == 0:
            continue
        beam = np.repeat(np.arange(len(n)), n)
        j = np.arange(total) - np.repeat(np.cumsum(n) - n, n)
        step = np.sign(a1 - ia0)[beam]
        entered = ia0 + step * (j + 1)
        line = np.where(step > 0, entered, entered + 1)  # the grid line between the two cells
        t = (line - a0) / da[beam]
        b = np.floor(b0 + t * db[beam]).astype(np.int64)
        # At a crossing near a cell corner rounding may put b one cell past
        # the segment; the segment's own b-range bounds it.
        lo = np.minimum(ib0, b1[beam])
        hi = np.maximum(ib0, b1[beam])
        out_a.append(entered)
        out_b.append(np.clip(b, lo, hi))
    return np.concatenate(rows), np.concatenate(cols)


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


def _regrown(logodds: np.ndarray, flags: np.ndarray, origin, new_origin, new_shape) -> tuple[np.ndarray, np.ndarray]:
    """The grid arrays on a larger window, their cells where they were."""
    lo = np.zeros(new_shape, dtype=_LOGODDS)
    fl = np.zeros(new_shape, dtype=np.uint8)
    h, w = logodds.shape
    if h:
        r, c = origin[0] - new_origin[0], origin[1] - new_origin[1]
        lo[r : r + h, c : c + w] = logodds
        fl[r : r + h, c : c + w] = flags
    return lo, fl


class _Record:
    """One submap's contribution, on the world lattice of reference anchor ``ref``.

    Entry i says: absolute lattice cell (iy[i], ix[i]) changed by delta[i] in
    log-odds and raised flags[i], summed / OR-ed over the scans of this
    record. ``placed`` is the anchor pose with which the contribution sits in
    the global grid now. One entry per cell touched: the grid merges a scan
    into the record through a cell -> entry index (see OccupancyGrid._bind).
    """

    __slots__ = ("_delta", "_dx", "_dy", "_flags", "base", "n", "placed", "ref", "seq")

    def __init__(self, seq: int, ref: Pose, base: tuple[int, int], coord_dtype=np.int16) -> None:
        self.seq = seq
        self.ref = ref
        self.placed = ref
        self.n = 0
        # Cells are kept relative to ``base`` (the centre of the first scan's
        # cells), in int16 where a record cannot span more (4 bytes an entry
        # instead of 8; outdoors records hold more entries than the grid has cells).
        self.base = base
        self._dy = np.empty(0, dtype=coord_dtype)
        self._dx = np.empty(0, dtype=coord_dtype)
        self._delta = np.empty(0, dtype=np.int16)  # thousandths of log-odds
        self._flags = np.empty(0, dtype=np.uint8)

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
        self.offset = (0, 0)
        self.logodds = np.zeros((0, 0), dtype=_LOGODDS)
        self.flags = np.zeros((0, 0), dtype=np.uint8)

    def canvas_cover(self, box: tuple[int, int, int, int]) -> None:
        # Sized once for every record at the start (OccupancyGrid._new_job); it
        # grows here only for what was inserted meanwhile, then as the grid does.
        y0, y1, x0, x1 = box[0] - _MARGIN_CELLS, box[1] + _MARGIN_CELLS, box[2] - _MARGIN_CELLS, box[3] + _MARGIN_CELLS
        grown = _grown(self.offset, self.logodds.shape, (y0, y1, x0, x1), first_pad=0)
        if grown is not None:
            self.logodds, self.flags = _regrown(self.logodds, self.flags, self.offset, *grown)
            self.offset = grown[0]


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


def grazing_margins(pts: np.ndarray, rng: np.ndarray, margin_m: float, max_m: float,
                    one_sided: bool = False) -> np.ndarray:
    """Per return, how far short of it its beam's free part stops so that it
    stays ``margin_m`` away from the surface it hit, not only from the return.

    A beam meeting a wall at incidence α (between the beam and the wall)
    runs within ``margin_m`` of that wall over the last ``margin_m / sin α``
    of its length. Cut only ``margin_m`` short, a grazing beam still crosses
    the wall's own cells nearer the robot whenever the pose or the range is a
    few centimetres off, and a wall seen down a corridor turns transient
    along its whole length. The wall's direction at a return is the chord
    through its two neighbouring returns when the three lie on one surface
    (``_SURFACE_CHORD_MAX_M``, ``_SURFACE_BEND_M``); elsewhere, and for the
    first and last return, the plain margin. ``max_m`` caps the margin: a
    beam nearly parallel to a wall would otherwise clear nothing.

    With ``one_sided`` a return whose two neighbours do not lie on one
    surface with it takes its direction from a triple it ends instead (it and
    the next two returns on either side, the larger margin if both qualify).
    A long beam's neighbours often hit something else, a person or a nearer
    wall, and the return alone on its wall then kept the plain margin: with a
    30 m laser down a hallway those isolated grazing returns turned the walls
    transient (bench: the hallway scenario at 30 m).
    """
    out = np.full(len(pts), margin_m)
    if len(pts) < 3:
        return out
    prev, nxt, mid = pts[:-2], pts[2:], pts[1:-1]
    chord = nxt - prev
    length = np.hypot(chord[:, 0], chord[:, 1])
    off = mid - prev
    bend = np.abs(chord[:, 0] * off[:, 1] - chord[:, 1] * off[:, 0]) / np.maximum(length, 1e-12)
    same = (length > 0) & (length <= _SURFACE_CHORD_MAX_M) & (bend <= _SURFACE_BEND_M)

    def grazing(t: np.ndarray, i: np.ndarray) -> np.ndarray:
        # Return i's margin from the chord of triple t (the triple through pts t, t+1, t+2).
        q = pts[i]
        sin_a = np.abs(chord[t, 0] * q[:, 1] - chord[t, 1] * q[:, 0]) / np.maximum(length[t] * rng[i], 1e-12)
        return np.minimum(margin_m / np.maximum(sin_a, 1e-6), max_m)

    t = np.flatnonzero(same)
    out[t + 1] = grazing(t, t + 1)
    if one_sided:
        # A return whose own triple fails (a neighbour on another surface, a person or a gap in
        # front of the wall) may still end a triple on one side: the larger margin of the two sides.
        alone = np.ones(len(pts), dtype=bool)
        alone[t + 1] = False
        side = np.zeros(len(pts))
        for i in (t, t + 2):
            ok = alone[i]
            np.maximum.at(side, i[ok], grazing(t[ok], i[ok]))
        out[side > 0] = side[side > 0]
    return out


class OccupancyGrid:
    """A growing log-odds occupancy grid with transient/permanent labels.

    Array layout: ``array[row, col]`` is the cell whose lower-left corner is
    ``origin + (col, row) * resolution`` — rows go with y (row 0 = smallest
    y), columns with x. Cells sit on a world-fixed lattice (cell edges at
    integer multiples of ``resolution``), so growing the array shifts
    ``origin`` by whole cells and never resamples anything. The array is
    empty (0 × 0) until the first :meth:`insert`.

    Call :meth:`label_readings` with a scan's endpoints before inserting that
    scan, then :meth:`insert`; after the pose graph moves the anchors, call
    :meth:`update_anchors`.
    """

    def __init__(self, cfg: GridConfig) -> None:
        if not isinstance(cfg, GridConfig):
            raise TypeError(f"OccupancyGrid needs a GridConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.resolution = float(cfg.resolution_m)
        self._l_free = float(cfg.log_odds_free)
        self._l_occ = float(cfg.log_odds_occupied)
        self._l_min = float(cfg.log_odds_min)
        self._l_max = float(cfg.log_odds_max)
        self._l_unoccupied = _logit(cfg.unoccupied_probability)
        self._l_occupied = _logit(cfg.occupied_probability)
        # The same in the grid's own fixed point (thousandths of log-odds).
        q = _LOGODDS_PER_UNIT
        self._q_free, self._q_occ = round(self._l_free * q), round(self._l_occ * q)
        self._q_min, self._q_max = round(self._l_min * q), round(self._l_max * q)
        self._q_unoccupied = self._l_unoccupied * q
        if self._l_min >= self._l_unoccupied:
            raise ValueError(
                f"grid.log_odds_min = {self._l_min} cannot reach grid.unoccupied_probability = "
                f"{cfg.unoccupied_probability} (log-odds {self._l_unoccupied:.3f}): no cell could ever become transient"
            )
        if self._l_max <= self._l_occupied:
            raise ValueError(
                f"grid.log_odds_max = {self._l_max} cannot reach grid.occupied_probability = "
                f"{cfg.occupied_probability} (log-odds {self._l_occupied:.3f}): no cell could ever be occupied"
            )
        self._offset = (0, 0)  # absolute lattice (iy, ix) of array cell [0, 0]
        # cell -> entry index of the record scans are merged into (-1: none)
        self._slots = _SlotWindow()
        # Record offsets in int16 when one scan's cells (within max_extent_m of
        # the sensor, both ways) span well under its range, else int32.
        span = 2 * math.ceil(cfg.max_extent_m / self.resolution) + 2 * _MARGIN_CELLS + 2
        self._coord_dtype = np.int16 if span < np.iinfo(np.int16).max else np.int32
        self._logodds = np.zeros((0, 0), dtype=_LOGODDS)
        self._flags = np.zeros((0, 0), dtype=np.uint8)
        self._records: dict[int, list[_Record]] = {}
        self._seq = 0
        self._counts = np.zeros(3, dtype=np.int64)  # cells with OBSERVED, WAS_FREE, TRANSIENT
        self._job: _Recomposition | None = None  # a deferred re-composition under way (request_recompose)
        rim = 1 if cfg.rim_width_m is None else max(1, round(cfg.rim_width_m / self.resolution))
        if rim > _MARGIN_CELLS:
            raise ValueError(f"grid.rim_width_m = {cfg.rim_width_m} m is {rim} cells at {self.resolution} m; "
                             f"at most {_MARGIN_CELLS} cells ({_MARGIN_CELLS * self.resolution:g} m) are supported")
        self._rim_cells = rim

    # --------------------------------------------------------------- geometry
    @property
    def origin(self) -> tuple[float, float]:
        """World (x, y) of the lower-left corner of cell [0, 0]."""
        return (self._offset[1] * self.resolution, self._offset[0] * self.resolution)

    @property
    def shape(self) -> tuple[int, int]:
        return self._logodds.shape

    def world_to_cell(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) int64 of the cells containing world points (N, 2).

        Indices may fall outside the array for points outside the mapped area."""
        pts = _points("points", points)
        lattice = np.floor(pts / self.resolution).astype(np.int64)
        return lattice[:, 1] - self._offset[0], lattice[:, 0] - self._offset[1]

    def _ensure(self, iy_lo: int, iy_hi: int, ix_lo: int, ix_hi: int) -> None:
        """Grow the arrays so absolute lattice cells [iy_lo..iy_hi] × [ix_lo..ix_hi] fit."""
        grown = _grown(self._offset, self._logodds.shape, (iy_lo, iy_hi, ix_lo, ix_hi), first_pad=_GROW_MIN_CELLS // 2)
        if grown is not None:
            self._logodds, self._flags = _regrown(self._logodds, self._flags, self._offset, *grown)
            self._offset = grown[0]

    def _within_extent(self, pts: np.ndarray, free: np.ndarray, hits: np.ndarray | None = None):
        """Keep the map within ``max_extent_m`` of the trajectory: returns
        farther from the sensor are dropped (with their ``hits`` entry), free
        points pulled in to it. The array only grows to hold what is inserted,
        so this bounds its size whatever a corrupt reading claims."""
        limit = self.cfg.max_extent_m
        if len(pts):
            near = np.hypot(pts[:, 0], pts[:, 1]) <= limit
            if not near.all():
                pts = pts[near]
                hits = hits[near] if hits is not None else None
        if len(free):
            reach = np.hypot(free[:, 0], free[:, 1])
            far = reach > limit
            if far.any():
                free = free.copy()
                free[far] *= (limit / reach[far])[:, None]
        return pts, free, hits

    def _bind(self, rec: _Record) -> None:
        """Make ``rec`` the record that new scans merge into: a scan then merges
        in O(cells it touched), with no sorting, through the cell -> entry
        window (:class:`_SlotWindow`), rebuilt only when a new record starts."""
        if self._slots.owner is not rec:
            self._slots.bind(rec)

    def _distinct(self, cells: np.ndarray) -> np.ndarray:
        """The distinct values of ``cells`` (linear indices), in O(n) without
        sorting (a mark bit in the flags, :func:`kernels.distinct_cells`)."""
        return kernels.distinct_cells(cells, self._flags.reshape(-1), _MARK)

    # ---------------------------------------------------------------- labels
    def label_readings(self, endpoints) -> np.ndarray:
        """int8 :class:`ReadingLabel` of world endpoints (N, 2): STATIC in a
        permanent cell, DYNAMIC in a transient one, UNLABELLED in an unknown
        or rim cell or outside the grid."""
        return self.read_readings(endpoints)[0]

    def read_readings(self, endpoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`label_readings` and, per endpoint, whether its cell *holds
        occupied* now (more evidence of a hit than of free space: log-odds
        above 0) and whether it was *seen free* (below the unoccupied
        threshold once, or leaning free now). A permanent cell that beams
        only crossed a few times leans free without having turned transient;
        something standing there was not there before."""
        rows, cols = self.world_to_cell(endpoints)
        out = np.full(len(rows), ReadingLabel.UNLABELLED, dtype=np.int8)
        held = np.zeros(len(rows), dtype=bool)
        seen_free = np.zeros(len(rows), dtype=bool)
        h, w = self.shape
        inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        f = self._flags[rows[inside], cols[inside]]
        lab = np.full(len(f), ReadingLabel.UNLABELLED, dtype=np.int8)
        lab[(f & _OBSERVED).astype(bool) & ~(f & _WAS_FREE).astype(bool)] = ReadingLabel.STATIC
        lab[(f & _TRANSIENT).astype(bool)] = ReadingLabel.DYNAMIC
        out[inside] = lab
        lo = self._logodds[rows[inside], cols[inside]]
        held[inside] = lo > 0
        seen_free[inside] = (lo < 0) | ((f & _WAS_FREE) != 0)
        return out, held, seen_free

    def cell_labels(self) -> np.ndarray:
        """(H, W) uint8 :class:`CellLabel` of every cell."""
        f = self._flags
        out = np.full(f.shape, CellLabel.UNKNOWN, dtype=np.uint8)
        out[(f & _OBSERVED) != 0] = CellLabel.PERMANENT
        out[(f & _WAS_FREE) != 0] = CellLabel.RIM
        out[(f & _TRANSIENT) != 0] = CellLabel.TRANSIENT
        return out

    def observed(self) -> np.ndarray:
        """(H, W) bool: touched by at least one beam."""
        return (self._flags & _OBSERVED) != 0

    def probability(self) -> np.ndarray:
        """(H, W) float64 occupancy probability ``1 - 1/(1 + e^l)``; NaN where unknown
        (an observed cell can sit at exactly 0.5, so 0.5 would be ambiguous)."""
        p = 1.0 - 1.0 / (1.0 + np.exp(self._logodds / _LOGODDS_PER_UNIT))
        p[~self.observed()] = np.nan
        return p

    def map_image(self) -> np.ndarray:
        """uint8 (H, W) image for ROS map_server (trinary, negate = 0), row 0 = max y:
        0 (black) where p > occupied_probability, 254 (white) where
        p < unoccupied_probability, 205 elsewhere and where unknown. Use
        :meth:`map_metadata` for the matching ``map.yaml``."""
        # Thresholds compared in log-odds (p is monotonic in l): no float64
        # probability raster, which for a campus-sized map is half a gigabyte.
        lo, seen = self._logodds, self.observed()
        img = np.full(lo.shape, 205, dtype=np.uint8)
        img[seen & (lo > self._l_occupied * _LOGODDS_PER_UNIT)] = 0
        img[seen & (lo < self._q_unoccupied)] = 254
        return np.ascontiguousarray(img[::-1])

    def map_metadata(self) -> MapMetadata:
        return MapMetadata(
            resolution=self.resolution,
            origin=(*self.origin, 0.0),
            occupied_thresh=float(self.cfg.occupied_probability),
            free_thresh=float(min(self.cfg.unoccupied_probability, _MAP_FREE_THRESH_MAX)),
        )

    def stats(self) -> GridStats:
        n_obs, n_free, n_trans = (int(c) for c in self._counts)
        return GridStats(
            shape=self.shape,
            cells_observed=n_obs,
            cells_transient=n_trans,
            cells_permanent=n_obs - n_free,
            cells_rim=n_free - n_trans,
            submaps=len(self._records),
            records=sum(len(recs) for recs in self._records.values()),
            record_entries=sum(r.n for recs in self._records.values() for r in recs),
        )

    # ---------------------------------------------------------------- insert
    def insert(
        self,
        submap: int,
        anchor: Pose,
        sensor_in_anchor: Pose,
        points_sensor,
        free_points_sensor,
        bounded_free_sensor=None,
        hits=None,
    ) -> None:
        """Integrate one scan into the grid and into submap ``submap``'s record.

        The sensor pose in the world is ``anchor ∘ sensor_in_anchor``.
        ``points_sensor`` (N, 2) are endpoints of real returns (free along the
        beam, occupied at the end); ``free_points_sensor`` (K, 2) are points
        along no-return beams (free along the beam and at the end, no
        obstacle), shortened to ``max_range_clear_m`` if farther.
        ``bounded_free_sensor`` (M, 2), optional, are no-return points whose
        distance is already bounded by the neighbouring returns
        (:meth:`Scan.flanked_free_points`): free like the others, but never
        shortened, since their bound does not depend on trusting the beam.
        ``hits`` (N,) bool, optional, says which returns are evidence of an
        obstacle; the others are free along their beam like every return, but
        their endpoint adds nothing (the readings of a mover, which the map
        must not learn as structure). Cost is proportional to the cells the
        beams cross.
        """
        if isinstance(submap, bool) or not isinstance(submap, (int, np.integer)):
            raise TypeError(f"insert: submap must be an int, got {submap!r}")
        for name, pose in (("anchor", anchor), ("sensor_in_anchor", sensor_in_anchor)):
            if not isinstance(pose, Pose):
                raise TypeError(f"insert: {name} must be a Pose, got {type(pose).__name__}")
        pts = _points("points_sensor", points_sensor)
        if hits is not None:
            hits = np.asarray(hits, dtype=bool).reshape(-1)
            if len(hits) != len(pts):
                raise ValueError(f"insert: hits has {len(hits)} entries for {len(pts)} points")
        free = _points("free_points_sensor", free_points_sensor)
        reach = np.hypot(free[:, 0], free[:, 1])
        too_far = reach > self.cfg.max_range_clear_m
        if too_far.any():
            free = free.copy()
            free[too_far] *= (self.cfg.max_range_clear_m / reach[too_far])[:, None]
        if bounded_free_sensor is not None:
            free = np.concatenate((free, _points("bounded_free_sensor", bounded_free_sensor)))
        pts, free, hits = self._within_extent(pts, free, hits)
        if len(pts) + len(free) == 0:
            return  # no beam, no evidence (not even for the sensor's own cell)
        sensor = anchor.compose(sensor_in_anchor)
        pts_w = sensor.transform(pts) / self.resolution  # world, in cell units
        free_w = sensor.transform(free) / self.resolution
        su, sv = sensor.x / self.resolution, sensor.y / self.resolution
        # A return's own range noise and the pose error scatter its endpoint
        # around the surface: the free part of the beam stops short of it by
        # free_margin_m, so a wall is not carved (and made transient) by the
        # very beams that see it; a beam grazing that wall stops farther short
        # (grazing_margins).
        rng = np.hypot(pts[:, 0], pts[:, 1])
        margin = self.cfg.free_margin_m
        if self.cfg.grazing_margin_max_m > margin:
            margin = grazing_margins(pts, rng, margin, self.cfg.grazing_margin_max_m, self.cfg.grazing_one_sided)
        keep = np.clip(1.0 - margin / np.maximum(rng, 1e-9), 0.0, 1.0)
        short_w = sensor.transform(pts * keep[:, None]) / self.resolution

        ends = np.concatenate((short_w, free_w))
        us = np.append(ends[:, 0], su)
        vs = np.append(ends[:, 1], sv)
        us = np.append(us, pts_w[:, 0])
        vs = np.append(vs, pts_w[:, 1])
        box = (
            math.floor(vs.min()) - _MARGIN_CELLS,
            math.floor(vs.max()) + _MARGIN_CELLS,
            math.floor(us.min()) - _MARGIN_CELLS,
            math.floor(us.max()) + _MARGIN_CELLS,
        )
        self._ensure(*box)
        recs = self._records.setdefault(int(submap), [])
        if not recs or _moved(recs[-1].ref, anchor, self.resolution) or not recs[-1].fits(*box):
            # The anchor estimate moved since this record began: cells cast now
            # sit on the lattice of the new anchor, so they start a new record
            # (as they do when the record's int16 offsets cannot reach them).
            recs.append(_Record(self._seq, anchor, ((box[0] + box[1]) // 2, (box[2] + box[3]) // 2), self._coord_dtype))
            self._seq += 1
        rec = recs[-1]
        self._bind(rec)
        oy, ox = self._offset
        w = self._logodds.shape[1]
        # Cells are found on the absolute lattice (floor(x / resolution), as in
        # world_to_cell) and only then shifted by the integer offset: floor(a - o)
        # can differ from floor(a) - o when a is within rounding of a cell edge.
        rows, cols = traverse(su, sv, ends[:, 0], ends[:, 1])
        hit = np.floor(pts_w if hits is None else pts_w[hits]).astype(np.int64)
        occupied = self._distinct((hit[:, 1] - oy) * w + (hit[:, 0] - ox))
        crossed = self._distinct((rows - oy) * w + (cols - ox))
        # The hit wins over the crossing: drop crossed cells that are also hit.
        fl = self._flags.reshape(-1)
        fl[occupied] |= _HIT
        crossed = crossed[(fl[crossed] & _HIT) == 0]
        fl[occupied] &= ~_HIT
        touched = np.concatenate((crossed, occupied))
        increment = np.concatenate(
            (np.full(len(crossed), self._q_free, dtype=np.int32), np.full(len(occupied), self._q_occ, dtype=np.int32))
        )

        lo = self._logodds.reshape(-1)
        before = lo[touched].astype(np.int32)
        after = np.clip(before + increment, self._q_min, self._q_max)
        lo[touched] = after
        below = after < self._q_unoccupied
        if self.cfg.neighbour_rule:
            qualifies = np.zeros(len(touched), dtype=bool)
            qualifies[below] = self._rim_ok(touched[below], lo, fl, w)
        else:
            qualifies = below
        seen = np.full(len(touched), _OBSERVED, dtype=np.uint8)
        seen[below] |= _WAS_FREE
        seen[qualifies] |= _TRANSIENT
        old_flags = fl[touched]
        new_flags = old_flags | seen
        fl[touched] = new_flags
        raised = new_flags & ~old_flags
        self._counts += [np.count_nonzero(raised & bit) for bit in (_OBSERVED, _WAS_FREE, _TRANSIENT)]
        # The record keeps the labels this scan *raised*, not every label it
        # confirmed: when the grid is misaligned, a cell may be below the
        # threshold here only through another submap's evidence, and
        # attributing it to this submap would carry a transient flag onto
        # this submap's walls once the misalignment is corrected.
        recorded = _OBSERVED | raised

        # Merge into the record: touched cells are distinct, so plain
        # fancy-indexed updates are exact.
        r, c = np.divmod(touched, w)
        r += oy
        c += ox
        self._slots.cover(*box)
        entry = self._slots.lookup(r, c)
        fresh = entry < 0
        if fresh.any():
            entry[fresh] = rec.add_cells(r[fresh], c[fresh])
            self._slots.assign(r[fresh], c[fresh], entry[fresh])
        rec.accumulate(entry, after - before, recorded)

    def _rim_ok(self, cand: np.ndarray, lo: np.ndarray, fl: np.ndarray, w: int) -> np.ndarray:
        """Footnote 1 for the flat cell indices ``cand`` (below the threshold
        now): whether their neighbourhood lets them turn transient, under
        ``grid.rim_rule``. The array margin keeps every neighbour inside."""
        r = self._rim_cells
        rule = self.cfg.rim_rule
        ok = np.ones(len(cand), dtype=bool)
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                if dy == 0 and dx == 0:
                    continue
                n = cand + dy * w + dx
                if rule == "simultaneous":
                    ok &= lo[n] < self._q_unoccupied
                elif rule == "ever_free":
                    ok &= (lo[n] < self._q_unoccupied) | ((fl[n] & _WAS_FREE) != 0)
                else:  # permanent_only: observed and never unoccupied blocks; unknown does not
                    ok &= ~(((fl[n] & _OBSERVED) != 0) & ((fl[n] & _WAS_FREE) == 0) & (lo[n] >= self._q_unoccupied))
        return ok

    # ------------------------------------------------------- follow the graph
    def update_anchors(self, anchors: dict[int, Pose]) -> bool:
        """Move submaps to newly optimized anchor poses (submap id -> pose).

        If any submap's anchor moved by more than MOVE_TOLERANCE_CELLS cells
        or MOVE_TOLERANCE_DEG degrees from where it is placed, the whole grid
        is re-composed from the submap records with the new anchors (submaps
        missing from ``anchors`` keep their placement; ids without a record are
        ignored) and True is returned; otherwise nothing changes and False is
        returned. No ray is re-cast: cost is proportional to the records.
        """
        for sub, pose in anchors.items():
            if not isinstance(pose, Pose):
                raise TypeError(f"update_anchors: anchor of submap {sub!r} must be a Pose, got {type(pose).__name__}")
        recs = [(sub, r) for sub, lst in self._records.items() for r in lst]
        moved = any(sub in anchors and _moved(anchors[sub], r.placed, self.resolution) for sub, r in recs)
        if not moved and self._job is None:  # a pending deferred one is finished here too
            return False
        for sub, r in recs:
            if sub in anchors:
                r.placed = anchors[sub]
        self._recompose(sorted((r for _, r in recs), key=lambda r: r.seq))
        return True

    def _recompose(self, records: list[_Record]) -> None:
        """Replay records in the order they were made: l ← clamp(l + Δ_record)."""
        placements = [self._placement(rec) for rec in records if rec.n]
        if not placements:
            return
        boxes = np.array([box for box, _ in placements])
        self._ensure(
            int(boxes[:, 0].min()) - _MARGIN_CELLS,
            int(boxes[:, 1].max()) + _MARGIN_CELLS,
            int(boxes[:, 2].min()) - _MARGIN_CELLS,
            int(boxes[:, 3].max()) + _MARGIN_CELLS,
        )
        self._logodds[:] = 0
        self._flags[:] = 0
        raised = np.zeros(3, dtype=np.int64)
        for box, rec in placements:
            raised += self._replay(self._logodds, self._flags, self._offset, box, rec)
        self._job = None  # whatever was pending is superseded
        self._counts[:] = raised

    def _replay(self, logodds: np.ndarray, flags: np.ndarray, offset, box, rec: _Record, prepared=None) -> np.ndarray:
        """One record's contribution at its placement: l ← clamp(l + Δ), flags |= its flags.

        Nearest-neighbour resampling of the record as an image: the nearest
        record cell to a point is the one containing it, so each destination
        cell reads the entry at floor(T⁻¹ p) from a dense raster of entry
        indices (a compiled loop: the numpy version built five box-sized
        temporaries per record). ``box`` may be any part of the record's
        placement box: cells are independent, so a record can be replayed a
        band of rows at a time (:meth:`advance`). Returns how many cells
        gained OBSERVED, WAS_FREE and TRANSIENT (counts without a pass over
        the grid)."""
        raster, origin, t = prepared if prepared is not None else self._prepare_replay(rec)
        return kernels.replay_record(
            logodds, flags, raster, rec.delta, rec.flags, tuple(int(b) for b in box), (int(offset[0]), int(offset[1])),
            origin, t, self._q_min, self._q_max,
        )  # fmt: skip

    def _prepare_replay(self, rec: _Record):
        """The raster of entry indices (a one-cell border of -1), its origin and T⁻¹ for :meth:`_replay`."""
        y0, y1, x0, x1 = rec.bounds()
        sy0, sx0 = y0 - 1, x0 - 1
        raster = np.full((y1 - sy0 + 2, x1 - sx0 + 2), -1, dtype=np.int64)
        raster[rec.iy - sy0, rec.ix - sx0] = np.arange(rec.n)
        inv = rec.ref.compose(rec.placed.inverse())  # T⁻¹
        t = (math.cos(inv.theta), math.sin(inv.theta), inv.x / self.resolution, inv.y / self.resolution)
        return raster, (sy0, sx0), t

    # ------------------------------------------- follow the graph, a bit at a time
    def request_recompose(self, anchors: dict[int, Pose]) -> bool:
        """:meth:`update_anchors` without the stall: the new placements are
        recorded now, and the grid is re-composed into a shadow buffer by
        :meth:`advance`, a bounded number of cells per call, then swapped in.
        Meanwhile readers see the grid as it was (and what was inserted
        since). Returns True if anything moved."""
        for sub, pose in anchors.items():
            if not isinstance(pose, Pose):
                raise TypeError(f"request_recompose: anchor of submap {sub!r} must be a Pose, got {type(pose).__name__}")
        recs = [(sub, r) for sub, lst in self._records.items() for r in lst]
        if not any(sub in anchors and _moved(anchors[sub], r.placed, self.resolution) for sub, r in recs):
            return False
        for sub, r in recs:
            if sub in anchors:
                r.placed = anchors[sub]
        if self._job is None:
            self._job = self._new_job()
        else:
            self._job.again = True  # placements changed under it: another pass follows the swap
        return True

    @property
    def recomposing(self) -> bool:
        """A deferred re-composition is under way (request_recompose, advance)."""
        return self._job is not None

    def _new_job(self) -> "_Recomposition":
        # Every record but the one scans still merge into is final; replaying
        # them in order first, and the changing ones at the swap, gives the
        # same grid as update_anchors would at the swap.
        final = sorted((r for lst in self._records.values() for r in lst if r.n and r is not self._slots.owner), key=lambda r: r.seq)
        job = _Recomposition(final)
        boxes = [self._placement(r)[0] for r in final]
        h, w = self._logodds.shape
        if h:
            oy, ox = self._offset
            boxes.append((oy + _MARGIN_CELLS, oy + h - 1 - _MARGIN_CELLS, ox + _MARGIN_CELLS, ox + w - 1 - _MARGIN_CELLS))
        if boxes:
            b = np.array(boxes)
            job.canvas_cover((int(b[:, 0].min()), int(b[:, 1].max()), int(b[:, 2].min()), int(b[:, 3].max())))
        return job

    def advance(self, max_cells: int) -> bool:
        """Replay pending records until about ``max_cells`` cells were
        written (at least one record), and swap the shadow in once all are
        done. Returns True on the call that swapped. The budget is a count,
        so the same log re-composes at the same scans on every machine."""
        job = self._job
        if job is None:
            return False
        spent = 0
        while job.next < len(job.records) and (spent == 0 or spent < max_cells):
            rec = job.records[job.next]
            if job.box is None:
                job.box, _ = self._placement(rec)
                job.row = job.box[0]
                job.prepared = self._prepare_replay(rec)
                job.canvas_cover(job.box)
            y0, y1, x0, x1 = job.box
            width = x1 - x0 + 1
            # A record's box can be tens of millions of cells outdoors: a band
            # of rows at a time keeps each call within the budget.
            rows = max(1, (max_cells - spent) // width)
            last = min(y1, job.row + rows - 1)
            job.raised += self._replay(job.logodds, job.flags, job.offset, (job.row, last, x0, x1), rec, job.prepared)
            spent += (last - job.row + 1) * width
            job.row = last + 1
            if job.row > y1:
                job.next += 1
                job.box, job.prepared = None, None
        if job.next < len(job.records):
            return False
        done = {id(r) for r in job.records}
        rest = sorted((r for lst in self._records.values() for r in lst if r.n and id(r) not in done), key=lambda r: r.seq)
        final = [r for r in rest if r is not self._slots.owner]
        if final:
            # Records finished while this job ran (a long job outdoors sees
            # several submaps end): replayed in bands like the others, not
            # all at the swap. They are newer than every record in the job,
            # so appending them keeps the replay in the order of creation.
            job.records.extend(final)
            return False
        for rec in rest:  # the record scans still merge into: it is final only at the swap
            box, _ = self._placement(rec)
            job.canvas_cover(box)
            job.raised += self._replay(job.logodds, job.flags, job.offset, box, rec)
        h, w = self._logodds.shape
        if h:
            oy, ox = self._offset  # the grid never shrinks
            job.canvas_cover((oy + _MARGIN_CELLS, oy + h - 1 - _MARGIN_CELLS, ox + _MARGIN_CELLS, ox + w - 1 - _MARGIN_CELLS))
        self._logodds, self._flags, self._offset = job.logodds, job.flags, job.offset
        self._counts[:] = job.raised  # the shadow started empty: every flag it holds was raised by a replay
        self._job = self._new_job() if job.again else None
        return True

    def _placement(self, rec: _Record) -> tuple[tuple[int, int, int, int], _Record]:
        """Destination box (iy0, iy1, ix0, ix1; absolute lattice, inclusive) of a
        record moved by T = placed ∘ ref⁻¹."""
        t = rec.placed.compose(rec.ref.inverse())
        sy0, sy1, sx0, sx1 = rec.bounds()
        sy1, sx1 = sy1 + 1, sx1 + 1
        corners = t.transform(np.array([[sx0, sy0], [sx1, sy0], [sx0, sy1], [sx1, sy1]], float) * self.resolution)
        lo = np.floor(corners.min(axis=0) / self.resolution).astype(int) - 1
        hi = np.floor(corners.max(axis=0) / self.resolution).astype(int) + 1
        return (int(lo[1]), int(hi[1]), int(lo[0]), int(hi[0])), rec


    # ------------------------------------------------- saved state (objectmap.slam.state)
    def state_arrays(self) -> dict[str, np.ndarray]:
        """The cells and every submap's record as plain arrays, for a saved
        run state: enough to keep mapping (records follow the graph as they
        would have) or to label readings against the frozen map."""
        while self._job is not None:
            self.advance(1 << 40)
        recs = sorted((r for lst in self._records.values() for r in lst), key=lambda r: r.seq)
        sub_of = {id(r): sub for sub, lst in self._records.items() for r in lst}
        counts = np.array([r.n for r in recs], dtype=np.int64)

        def cat(name: str, dtype) -> np.ndarray:
            parts = [getattr(r, name)[: r.n].astype(dtype) for r in recs]
            return np.concatenate(parts) if parts else np.empty(0, dtype=dtype)

        return {
            "grid_logodds": self._logodds.copy(),
            "grid_flags": self._flags.copy(),
            "grid_offset": np.array(self._offset, dtype=np.int64),
            "grid_resolution": np.array(self.resolution),
            "rec_submap": np.array([sub_of[id(r)] for r in recs], dtype=np.int64),
            "rec_seq": np.array([r.seq for r in recs], dtype=np.int64),
            "rec_ref": np.array([r.ref.as_array() for r in recs], dtype=np.float64).reshape(-1, 3),
            "rec_placed": np.array([r.placed.as_array() for r in recs], dtype=np.float64).reshape(-1, 3),
            "rec_base": np.array([r.base for r in recs], dtype=np.int64).reshape(-1, 2),
            "rec_count": counts,
            "rec_dy": cat("_dy", self._coord_dtype),
            "rec_dx": cat("_dx", self._coord_dtype),
            "rec_delta": cat("_delta", np.int16),
            "rec_flags": cat("_flags", np.uint8),
        }

    def restore_arrays(self, a: dict[str, np.ndarray]) -> None:
        """The grid :meth:`state_arrays` gave, on a fresh grid of the same resolution.
        Raises ValueError (what is inconsistent) for arrays that do not fit together."""
        if self._records or self.shape[0]:
            raise RuntimeError("OccupancyGrid.restore_arrays: the grid is not empty")
        if not math.isclose(float(a["grid_resolution"]), self.resolution, rel_tol=1e-9):
            raise ValueError(f"the saved grid has cells of {float(a['grid_resolution']):g} m, this configuration "
                             f"{self.resolution:g} m (grid.resolution_m)")
        lo, fl = np.asarray(a["grid_logodds"]), np.asarray(a["grid_flags"])
        if lo.ndim != 2 or lo.shape != fl.shape or lo.dtype != _LOGODDS or fl.dtype != np.uint8:
            raise ValueError("grid_logodds and grid_flags must be int16 and uint8 arrays of one 2-D shape")
        counts = np.asarray(a["rec_count"], dtype=np.int64)
        n = len(counts)
        for name, shape in (("rec_submap", (n,)), ("rec_seq", (n,)), ("rec_ref", (n, 3)), ("rec_placed", (n, 3)),
                            ("rec_base", (n, 2))):
            if np.shape(a[name]) != shape:
                raise ValueError(f"{name} has shape {np.shape(a[name])}, expected {shape}")
        total = int(counts.sum()) if n else 0
        if (counts < 0).any() or any(len(a[k]) != total for k in ("rec_dy", "rec_dx", "rec_delta", "rec_flags")):
            raise ValueError(f"the records' entry arrays do not hold the {total} entries rec_count says")
        info = np.iinfo(self._coord_dtype)
        for k in ("rec_dy", "rec_dx"):
            if total and (int(a[k].min()) < info.min or int(a[k].max()) > info.max):
                raise ValueError(f"{k} holds offsets beyond this grid's record range")
        self._logodds, self._flags = lo.copy(), fl.copy()
        self._offset = (int(a["grid_offset"][0]), int(a["grid_offset"][1]))
        self._counts = np.array([np.count_nonzero(fl & bit) for bit in (_OBSERVED, _WAS_FREE, _TRANSIENT)], dtype=np.int64)
        start = 0
        for i in range(n):
            rec = _Record(int(a["rec_seq"][i]), Pose.from_array(a["rec_ref"][i]),
                          (int(a["rec_base"][i][0]), int(a["rec_base"][i][1])), self._coord_dtype)
            rec.placed = Pose.from_array(a["rec_placed"][i])
            k = int(counts[i])
            sl = slice(start, start + k)
            rec._dy = a["rec_dy"][sl].astype(self._coord_dtype)
            rec._dx = a["rec_dx"][sl].astype(self._coord_dtype)
            rec._delta = a["rec_delta"][sl].astype(np.int16)
            rec._flags = a["rec_flags"][sl].astype(np.uint8)
            rec.n = k
            start += k
            self._records.setdefault(int(a["rec_submap"][i]), []).append(rec)
        self._seq = int(a["rec_seq"].max()) + 1 if n else 0
