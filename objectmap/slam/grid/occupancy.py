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
from objectmap.slam.grid.records import _grown, _Recomposition, _Record, _regrown, _SlotWindow
from objectmap.slam.state import Parts
from objectmap.types import CellLabel, Pose, ReadingLabel


class OccupancyGrid(_FollowingTheGraph, _Folding):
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
            if self._slots.owner is not None:
                self._slots.owner.trim()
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
        f = self._flags[rows[inside], cols[inside]]
        lab = np.full(len(f), ReadingLabel.UNLABELLED, dtype=np.int8)
        lab[(f & _OBSERVED).astype(bool) & ~(f & _WAS_FREE).astype(bool)] = ReadingLabel.STATIC
        lab[(f & _TRANSIENT).astype(bool)] = ReadingLabel.DYNAMIC
        out[inside] = lab
        lo = self._logodds[rows[inside], cols[inside]]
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
            submaps=len(self._anchor_pose),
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
        crossed, occupied = self._cells_of(su, sv, ends, pts_w if hits is None else pts_w[hits])
        touched = np.concatenate((crossed, occupied))
        increment = np.concatenate(
            (np.full(len(crossed), self._q_free, dtype=np.int32), np.full(len(occupied), self._q_occ, dtype=np.int32))
        )
        before, after, recorded = self._update_cells(touched, increment)
        # Merge into the record: touched cells are distinct, so plain
        # fancy-indexed updates are exact.
        oy, ox = self._offset
        r, c = np.divmod(touched, self._logodds.shape[1])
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

    def _cells_of(self, su: float, sv: float, ends: np.ndarray, hit_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The distinct cells (flat indices) the beams from the sensor (su, sv) to ``ends`` cross, and those the
        returns ``hit_w`` fall in; a cell both crossed and hit counts as hit only (cell units, world frame)."""
        oy, ox = self._offset
        w = self._logodds.shape[1]
        # Cells are found on the absolute lattice (floor(x / resolution), as in
        # world_to_cell) and only then shifted by the integer offset: floor(a - o)
        # can differ from floor(a) - o when a is within rounding of a cell edge.
        rows, cols = traverse(su, sv, ends[:, 0], ends[:, 1])
        hit = np.floor(hit_w).astype(np.int64)
        occupied = self._distinct((hit[:, 1] - oy) * w + (hit[:, 0] - ox))
        crossed = self._distinct((rows - oy) * w + (cols - ox))
        # The hit wins over the crossing: drop crossed cells that are also hit.
        fl = self._flags.reshape(-1)
        fl[occupied] |= _HIT
        crossed = crossed[(fl[crossed] & _HIT) == 0]
        fl[occupied] &= ~_HIT
        return crossed, occupied

    def _update_cells(self, touched: np.ndarray, increment: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Add ``increment`` to the log-odds of the distinct cells ``touched`` and raise their flags; returns their
        log-odds before and after (int32) and the flags the submap's record keeps."""
        w = self._logodds.shape[1]
        fl = self._flags.reshape(-1)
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
        return before, after, _OBSERVED | raised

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

    # ------------------------------------------------- saved state (objectmap.slam.state)
    def state_arrays(self) -> dict[str, np.ndarray]:
        """The cells and every submap's record as plain arrays, for a saved
        run state: enough to keep mapping (records follow the graph as they
        would have) or to label readings against the frozen map. The cells
        and the records' entries are the grid's own arrays, not copies (the
        entries as :class:`~objectmap.slam.state.Parts`): save them before
        the grid changes again."""
        while self._job is not None:
            self.advance(1 << 40)
        recs = sorted((r for lst in self._records.values() for r in lst), key=lambda r: r.seq)
        sub_of = {id(r): sub for sub, lst in self._records.items() for r in lst}
        counts = np.array([r.n for r in recs], dtype=np.int64)

        def cat(name: str, dtype) -> Parts:
            return Parts(tuple(getattr(r, name)[: r.n] for r in recs), np.dtype(dtype))

        prior = {}
        if self._prior is not None:  # a ROS map this run labelled by: the next session reads it too
            p = self._prior
            prior = {"prior_logodds": p._logodds, "prior_flags": p._flags,
                     "prior_offset": np.array(p._offset, dtype=np.int64), "prior_resolution": np.array(p.resolution),
                     "prior_frame": (self._prior_frame or Pose()).as_array()}
        return {
            **prior,
            "grid_logodds": self._logodds,
            "grid_flags": self._flags,
            "grid_offset": np.array(self._offset, dtype=np.int64),
            "grid_resolution": np.array(self.resolution),
            "rec_submap": np.array([sub_of[id(r)] for r in recs], dtype=np.int64),
            "rec_seq": np.array([r.seq for r in recs], dtype=np.int64),
            "rec_ref": np.array([r.ref.as_array() for r in recs], dtype=np.float64).reshape(-1, 3),
            "rec_placed": np.array([r.placed.as_array() for r in recs], dtype=np.float64).reshape(-1, 3),
            "rec_base": np.array([r.base for r in recs], dtype=np.int64).reshape(-1, 2),
            "rec_count": counts,
            "rec_folded": np.array([r.folded for r in recs], dtype=bool),
            "grid_anchor_submap": np.array(list(self._anchor_pose), dtype=np.int64),
            "grid_anchor_pose": np.array([p.as_array() for p in self._anchor_pose.values()], dtype=np.float64).reshape(-1, 3),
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
        a = {k: np.asarray(v) if isinstance(v, Parts) else v for k, v in a.items()}  # state_arrays' own output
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
        folded = np.asarray(a.get("rec_folded", np.zeros(n, dtype=bool)), dtype=bool)
        if folded.shape != (n,):
            raise ValueError(f"rec_folded has shape {folded.shape}, expected {(n,)}")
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
            sub = int(a["rec_submap"][i])
            self._records.setdefault(sub, []).append(rec)
            self._anchor_pose[sub] = rec.placed
            if folded[i]:
                rec.owner_submap, rec.cells_box = sub, rec.bounds() if k else None
                self._base.setdefault(self._tile_key(rec), []).append(rec)
            elif self.cfg.fold_after_submaps is not None:
                self._settling.append((sub, rec))
        if "grid_anchor_submap" in a:
            subs, poses = np.asarray(a["grid_anchor_submap"]), np.asarray(a["grid_anchor_pose"], dtype=np.float64)
            if subs.ndim != 1 or poses.shape != (len(subs), 3):
                raise ValueError(f"grid_anchor_pose has shape {poses.shape}, expected {(len(subs), 3)}")
            self._anchor_pose.update({int(k): Pose.from_array(p) for k, p in zip(subs, poses)})
        self._newest_submap = max(self._anchor_pose, default=-1)
        self._seq = int(a["rec_seq"].max()) + 1 if n else 0
        if "prior_logodds" in a:
            self.set_prior(*self._saved_prior(a))

    def _saved_prior(self, a: dict[str, np.ndarray]) -> tuple["OccupancyGrid", Pose]:
        """The prior map :meth:`state_arrays` saved with the grid (a frozen grid, no records) and its frame."""
        lo, fl = np.asarray(a["prior_logodds"]), np.asarray(a["prior_flags"])
        if lo.ndim != 2 or lo.shape != fl.shape or lo.dtype != _LOGODDS or fl.dtype != np.uint8:
            raise ValueError("prior_logodds and prior_flags must be int16 and uint8 arrays of one 2-D shape")
        res, frame = float(a["prior_resolution"]), np.asarray(a["prior_frame"], dtype=np.float64)
        if not (math.isfinite(res) and res > 0) or frame.shape != (3,) or not np.isfinite(frame).all():
            raise ValueError("prior_resolution must be a positive cell size and prior_frame a finite (x, y, theta)")
        prior = OccupancyGrid(self.cfg.model_copy(update={"resolution_m": res}))
        prior._logodds, prior._flags = lo.copy(), fl.copy()
        prior._offset = (int(a["prior_offset"][0]), int(a["prior_offset"][1]))
        return prior, Pose.from_array(frame)
