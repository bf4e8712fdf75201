"""The occupancy grid: scans inserted, readings and cells labelled, the map exported and saved."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from objectmap.config import GridConfig
from objectmap.slam import kernels
from objectmap.slam.grid.beams import grazing_margins, traverse
from objectmap.slam.grid.cells import (
    _GROW_MIN_CELLS,
    _HIT,
    _LOGODDS,
    _LOGODDS_PER_UNIT,
    _MAP_FREE_THRESH_MAX,
    _MARGIN_CELLS,
    _MARK,
    _OBSERVED,
    _TRANSIENT,
    _WAS_FREE,
    GridStats,
    MapMetadata,
    _logit,
    _moved,
    _points,
)
from objectmap.slam.grid.fold import _Folding
from objectmap.slam.grid.recompose import _FollowingTheGraph
from objectmap.slam.grid.records import _grown, _Recomposition, _Record, _SlotWindow
from objectmap.slam.grid.saved import _Saving
from objectmap.slam.grid.tiles import TILE, TiledCells
from objectmap.types import CellLabel, Pose, ReadingLabel


#: grid.rim_rule as kernels.rim_ok numbers it.
_RIM_RULES = {"simultaneous": 0, "ever_free": 1, "permanent_only": 2}


class OccupancyGrid(_FollowingTheGraph, _Folding, _Saving):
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
        # cell -> entry index of the record scans are merged into (-1: none)
        self._slots = _SlotWindow()
        # Record offsets in int16 when one scan's cells (within max_extent_m of
        # the sensor, both ways) span well under its range, else int32.
        span = 2 * math.ceil(cfg.max_extent_m / self.resolution) + 2 * _MARGIN_CELLS + 2
        self._coord_dtype = np.int16 if span < np.iinfo(np.int16).max else np.int32
        self._cells = TiledCells(_LOGODDS)  # log-odds and flags of the window, by tiles (objectmap.slam.grid.tiles)
        self._records: dict[int, list[_Record]] = {}
        self._base: dict[tuple[int, int], list[_Record]] = {}  # tile -> its base records (objectmap.slam.grid.fold)
        self._anchor_pose: dict[int, Pose] = {}  # every submap's anchor as last placed
        # Records not folded yet, oldest first: the next fold is always the left one (objectmap.slam.grid.fold).
        self._settling: deque[tuple[int, _Record]] = deque()
        self._newest_submap = -1
        self._prior: OccupancyGrid | None = None  # set_prior
        self._prior_frame: Pose | None = None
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
        return self._cells.shape

    @property
    def _offset(self) -> tuple[int, int]:
        """Absolute lattice (iy, ix) of window cell [0, 0]: the cells' own window."""
        return self._cells.offset

    def world_to_cell(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) int64 of the cells containing world points (N, 2).

        Indices may fall outside the array for points outside the mapped area."""
        pts = _points("points", points)
        lattice = np.floor(pts / self.resolution).astype(np.int64)
        return lattice[:, 1] - self._offset[0], lattice[:, 0] - self._offset[1]

    def _ensure(self, iy_lo: int, iy_hi: int, ix_lo: int, ix_hi: int) -> None:
        """Grow the arrays so absolute lattice cells [iy_lo..iy_hi] × [ix_lo..ix_hi] fit."""
        grown = _grown(self._offset, self.shape, (iy_lo, iy_hi, ix_lo, ix_hi), first_pad=_GROW_MIN_CELLS // 2)
        if grown is not None:
            self._cells.regrow(*grown)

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
            if self._slots.owner is not None:
                self._slots.owner.trim()
            self._slots.bind(rec)

    def _distinct(self, cells: np.ndarray, addresses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The distinct values of ``cells`` (flat indices of allocated cells at ``addresses``) and their
        addresses, in O(n) without sorting (a mark bit in the flags, :func:`kernels.distinct_cells`)."""
        first = kernels.distinct_cells(cells, addresses, self._cells.fl_flat, _MARK)
        return cells[first], addresses[first]

    # ---------------------------------------------------------------- labels
    def label_readings(self, endpoints) -> np.ndarray:
        """int8 :class:`ReadingLabel` of world endpoints (N, 2): STATIC in a
        permanent cell, DYNAMIC in a transient one, UNLABELLED in an unknown
        or rim cell or outside the grid."""
        return self.read_readings(endpoints)[0]

    def set_prior(self, prior: "OccupancyGrid | None", frame: Pose | None = None) -> None:
        """Label readings against ``prior`` as well: the map of an earlier session in this grid's map frame,
        which no loop closure moves (a ROS map). A cell it saw free was seen free (the paper's *ever*: a
        reading there is dynamic), one it holds occupied and this grid has not observed is permanent. The
        prior is only read; what this grid maps, saves and draws is its own. None: no prior. ``frame``: the
        prior's frame is not this grid's; a point p here is ``frame.transform(p)`` there."""
        if prior is self:
            raise ValueError("OccupancyGrid.set_prior: a grid cannot be its own prior")
        self._prior = prior
        self._prior_frame = None if frame is None or frame == Pose() else frame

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
        at = self._cells.addresses(rows[inside] + self._offset[0], cols[inside] + self._offset[1])
        f = self._cells.fl_flat[at]
        lab = np.full(len(f), ReadingLabel.UNLABELLED, dtype=np.int8)
        lab[(f & _OBSERVED).astype(bool) & ~(f & _WAS_FREE).astype(bool)] = ReadingLabel.STATIC
        lab[(f & _TRANSIENT).astype(bool)] = ReadingLabel.DYNAMIC
        out[inside] = lab
        lo = self._cells.lo_flat[at]
        held[inside] = lo > 0
        seen_free[inside] = (lo < 0) | ((f & _WAS_FREE) != 0)
        if self._prior is not None:
            there = endpoints if self._prior_frame is None else self._prior_frame.transform(np.asarray(endpoints))
            p_lab, p_held, p_free = self._prior.read_readings(there)
            unseen = out == ReadingLabel.UNLABELLED
            out[p_lab == ReadingLabel.DYNAMIC] = ReadingLabel.DYNAMIC
            out[unseen & (p_lab == ReadingLabel.STATIC)] = ReadingLabel.STATIC
            held |= unseen & p_held
            seen_free |= p_free
        return out, held, seen_free

    def cell_labels(self) -> np.ndarray:
        """(H, W) uint8 :class:`CellLabel` of every cell."""
        f = self._cells.fl
        out = np.full(f.shape, CellLabel.UNKNOWN, dtype=np.uint8)
        out[(f & _OBSERVED) != 0] = CellLabel.PERMANENT
        out[(f & _WAS_FREE) != 0] = CellLabel.RIM
        out[(f & _TRANSIENT) != 0] = CellLabel.TRANSIENT
        return self._cells.paint(out, CellLabel.UNKNOWN, np.uint8)

    def observed(self) -> np.ndarray:
        """(H, W) bool: touched by at least one beam."""
        return self._cells.paint((self._cells.fl & _OBSERVED) != 0, False, bool)

    def probability(self) -> np.ndarray:
        """(H, W) float64 occupancy probability ``1 - 1/(1 + e^l)``; NaN where unknown
        (an observed cell can sit at exactly 0.5, so 0.5 would be ambiguous)."""
        lo, fl = self._cells.dense()
        p = 1.0 - 1.0 / (1.0 + np.exp(lo / _LOGODDS_PER_UNIT))
        p[(fl & _OBSERVED) == 0] = np.nan
        return p

    def map_image(self) -> np.ndarray:
        """uint8 (H, W) image for ROS map_server (trinary, negate = 0), row 0 = max y:
        0 (black) where p > occupied_probability, 254 (white) where
        p < unoccupied_probability, 205 elsewhere and where unknown. Use
        :meth:`map_metadata` for the matching ``map.yaml``."""
        # Thresholds compared in log-odds (p is monotonic in l), tile by tile: no float64
        # probability raster (half a gigabyte for a campus-sized map), no dense copy of the cells.
        lo, seen = self._cells.lo, (self._cells.fl & _OBSERVED) != 0
        img = np.full(lo.shape, 205, dtype=np.uint8)
        img[seen & (lo > self._l_occupied * _LOGODDS_PER_UNIT)] = 0
        img[seen & (lo < self._q_unoccupied)] = 254
        return self._cells.paint(img, 205, np.uint8, flip_rows=True)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(log-odds in thousandths int16, flags uint8) of every cell of the window, as dense (H, W) copies:
        for tools and tests (the grid itself stores only the tiles written, :mod:`objectmap.slam.grid.tiles`)."""
        return self._cells.dense()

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
            submaps=len(self._anchor_pose),
            records=sum(len(recs) for recs in self._records.values()),
            record_entries=sum(r.n for recs in self._records.values() for r in recs),
            cells_stored=self._cells.tiles * TILE * TILE,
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
        pts, free, hits = self._checked_scan(submap, anchor, sensor_in_anchor, points_sensor, free_points_sensor,
                                             bounded_free_sensor, hits)
        if len(pts) + len(free) == 0:
            return  # no beam, no evidence (not even for the sensor's own cell)
        sensor = anchor.compose(sensor_in_anchor)
        pts_w = sensor.transform(pts) / self.resolution  # world, in cell units
        free_w = sensor.transform(free) / self.resolution
        su, sv = sensor.x / self.resolution, sensor.y / self.resolution
        ends = np.concatenate((self._free_ends(sensor, pts), free_w))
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
        self._anchor_pose[int(submap)] = anchor
        self._newest_submap = max(self._newest_submap, int(submap))
        recs = self._records.setdefault(int(submap), [])
        if not recs or _moved(recs[-1].ref, anchor, self.resolution) or not recs[-1].fits(*box):
            # The anchor estimate moved since this record began: cells cast now
            # sit on the lattice of the new anchor, so they start a new record
            # (as they do when the record's int16 offsets cannot reach them).
            recs.append(_Record(self._seq, anchor, ((box[0] + box[1]) // 2, (box[2] + box[3]) // 2), self._coord_dtype))
            self._seq += 1
            if self.cfg.fold_after_submaps is not None:
                self._settling.append((int(submap), recs[-1]))
        rec = recs[-1]
        self._bind(rec)
        (crossed, occupied), addresses = self._cells_of(su, sv, ends, pts_w if hits is None else pts_w[hits])
        touched = np.concatenate((crossed, occupied))
        increment = np.concatenate(
            (np.full(len(crossed), self._q_free, dtype=np.int32), np.full(len(occupied), self._q_occ, dtype=np.int32))
        )
        before, after, recorded = self._update_cells(touched, addresses, increment)
        # Merge into the record: touched cells are distinct, so plain
        # fancy-indexed updates are exact.
        oy, ox = self._offset
        r, c = np.divmod(touched, self.shape[1])
        r += oy
        c += ox
        self._slots.cover(*box)
        entry = self._slots.lookup(r, c)
        fresh = entry < 0
        if fresh.any():
            entry[fresh] = rec.add_cells(r[fresh], c[fresh])
            self._slots.assign(r[fresh], c[fresh], entry[fresh])
        rec.accumulate(entry, after - before, recorded)
        self._fold_settled()

    def _checked_scan(self, submap, anchor, sensor_in_anchor, points_sensor, free_points_sensor, bounded_free_sensor,
                      hits) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """:meth:`insert`'s arguments checked, and its returns, free points and ``hits`` (sensor frame) cut to
        ``max_range_clear_m`` (the free points of no-return beams) and ``max_extent_m``."""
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
        return self._within_extent(pts, free, hits)

    def _free_ends(self, sensor: Pose, pts: np.ndarray) -> np.ndarray:
        """Where the free part of each return's beam ends (world, in cell units)."""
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
        return sensor.transform(pts * keep[:, None]) / self.resolution

    def _cells_of(self, su: float, sv: float, ends: np.ndarray, hit_w: np.ndarray):
        """The distinct cells (flat indices) the beams from the sensor (su, sv) to ``ends`` cross, and those the
        returns ``hit_w`` fall in; a cell both crossed and hit counts as hit only (cell units, world frame). Returns
        (crossed, occupied) and the addresses of both, concatenated; their tiles are allocated here."""
        oy, ox = self._offset
        w = self.shape[1]
        # Cells are found on the absolute lattice (floor(x / resolution), as in
        # world_to_cell) and only then shifted by the integer offset: floor(a - o)
        # can differ from floor(a) - o when a is within rounding of a cell edge.
        rows, cols = traverse(su, sv, ends[:, 0], ends[:, 1])
        hit = np.floor(hit_w).astype(np.int64)
        cells = self._cells
        cells.allocate_cells(np.concatenate((hit[:, 1], rows)), np.concatenate((hit[:, 0], cols)))
        occupied, occ_at = self._distinct((hit[:, 1] - oy) * w + (hit[:, 0] - ox), cells.addresses(hit[:, 1], hit[:, 0]))
        crossed, crossed_at = self._distinct((rows - oy) * w + (cols - ox), cells.addresses(rows, cols))
        # The hit wins over the crossing: drop crossed cells that are also hit.
        fl = cells.fl_flat
        fl[occ_at] |= _HIT
        keep = (fl[crossed_at] & _HIT) == 0
        crossed, crossed_at = crossed[keep], crossed_at[keep]
        fl[occ_at] &= ~_HIT
        return (crossed, occupied), np.concatenate((crossed_at, occ_at))

    def _update_cells(self, touched: np.ndarray, at: np.ndarray, increment: np.ndarray):
        """Add ``increment`` to the log-odds of the distinct cells ``touched`` (flat indices; ``at``: their
        addresses, allocated) and raise their flags; returns their log-odds before and after (int32) and the flags
        the submap's record keeps."""
        fl = self._cells.fl_flat
        lo = self._cells.lo_flat
        before = lo[at].astype(np.int32)
        after = np.clip(before + increment, self._q_min, self._q_max)
        lo[at] = after
        below = after < self._q_unoccupied
        if self.cfg.neighbour_rule:
            qualifies = np.zeros(len(touched), dtype=bool)
            qualifies[below] = self._rim_ok(touched[below])
        else:
            qualifies = below
        seen = np.full(len(touched), _OBSERVED, dtype=np.uint8)
        seen[below] |= _WAS_FREE
        seen[qualifies] |= _TRANSIENT
        old_flags = fl[at]
        new_flags = old_flags | seen
        fl[at] = new_flags
        raised = new_flags & ~old_flags
        self._counts += [np.count_nonzero(raised & bit) for bit in (_OBSERVED, _WAS_FREE, _TRANSIENT)]
        # The record keeps the labels this scan *raised*, not every label it
        # confirmed: when the grid is misaligned, a cell may be below the
        # threshold here only through another submap's evidence, and
        # attributing it to this submap would carry a transient flag onto
        # this submap's walls once the misalignment is corrected.
        return before, after, _OBSERVED | raised

    def _rim_ok(self, cand: np.ndarray) -> np.ndarray:
        """Footnote 1 for the flat cell indices ``cand`` (below the threshold
        now): whether their neighbourhood lets them turn transient, under
        ``grid.rim_rule`` (:func:`kernels.rim_ok`). The window's margin keeps every neighbour inside; a
        neighbour in a tile never written reads unknown."""
        iy, ix = np.divmod(cand, self.shape[1])
        iy += self._offset[0]
        ix += self._offset[1]
        c = self._cells
        return kernels.rim_ok(iy, ix, c.index, c.t0[0], c.t0[1], c.lo, c.fl, self._rim_cells, _RIM_RULES[self.cfg.rim_rule],
                              float(self._q_unoccupied))
