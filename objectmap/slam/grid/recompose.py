"""Following the pose graph: submaps re-composed at their new anchors, at once or a band of rows at a time."""

from __future__ import annotations

import math

import numpy as np

from objectmap.slam import kernels
from objectmap.slam.grid.cells import _MARGIN_CELLS, _moved
from objectmap.slam.grid.records import _Recomposition, _Record
from objectmap.slam.grid.tiles import TiledCells, checked_replay, reach_boxes
from objectmap.types import Pose


class _FollowingTheGraph:
    """The part of :class:`~objectmap.slam.grid.OccupancyGrid` that moves submaps when the pose graph moves
    their anchors: no ray is re-cast, the submaps' records are replayed (see the package doc, "Following the
    pose graph"). It works on the grid's arrays and records and has no state of its own."""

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
        self._note_anchors(anchors)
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
        tiles = [rec for rec in records if rec.folded and rec.n]  # the base layer: older than every record
        placements = [self._placement(rec) for rec in records if rec.n and not rec.folded]
        if not placements and not tiles:
            return
        tile_boxes, tile_inverse, tile_reach = self._tile_geometry(tiles)
        boxes = np.concatenate((tile_boxes, np.array([box for box, _ in placements], dtype=np.int64).reshape(-1, 4)))
        self._ensure(
            int(boxes[:, 0].min()) - _MARGIN_CELLS,
            int(boxes[:, 1].max()) + _MARGIN_CELLS,
            int(boxes[:, 2].min()) - _MARGIN_CELLS,
            int(boxes[:, 3].max()) + _MARGIN_CELLS,
        )
        self._cells.clear()
        self._cells.allocate_boxes(np.concatenate((tile_reach, self._reach([rec for _, rec in placements]))))
        raised = np.zeros(3, dtype=np.int64)
        if tiles:
            raised += self._replay_tiles(self._cells, tiles, tile_boxes, tile_inverse, self._q_min, self._q_max)
        for box, rec in placements:
            raised += self._replay(self._cells, box, rec)
        self._job = None  # whatever was pending is superseded
        self._counts[:] = raised

    def _replay(self, cells: TiledCells, box, rec: _Record, prepared=None) -> np.ndarray:
        """One record's contribution at its placement: l ← clamp(l + Δ), flags |= its flags.

        Nearest-neighbour resampling of the record as an image: the nearest
        record cell to a point is the one containing it, so each destination
        cell reads the entry at floor(T⁻¹ p) from a dense raster of entry
        indices (a compiled loop: the numpy version built five box-sized
        temporaries per record). ``box`` may be any part of the record's
        placement box: cells are independent, so a record can be replayed a
        band of rows at a time (:meth:`advance`). Returns how many cells
        gained OBSERVED, WAS_FREE and TRANSIENT (counts without a pass over
        the grid). The tiles under ``box`` must be allocated."""
        raster, origin, t = prepared if prepared is not None else self._prepare_replay(rec)
        raised = kernels.replay_record(
            cells.index, cells.lo, cells.fl, cells.t0, raster, rec.delta, rec.flags, tuple(int(b) for b in box),
            origin, t, self._q_min, self._q_max,
        )  # fmt: skip
        return checked_replay(raised)

    def _prepare_replay(self, rec: _Record):
        """The raster of entry indices (a one-cell border of -1), its origin and T⁻¹ for :meth:`_replay`."""
        y0, y1, x0, x1 = rec.bounds()
        sy0, sx0 = y0 - 1, x0 - 1
        # int32: a record's entries number far fewer than 2³¹, and the raster spans the record's whole box
        # (tens of MB for a long-range scan's submap), held for as long as a deferred replay takes.
        raster = np.full((y1 - sy0 + 2, x1 - sx0 + 2), -1, dtype=np.int32)
        raster[rec.iy - sy0, rec.ix - sx0] = np.arange(rec.n, dtype=np.int32)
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
        self._note_anchors(anchors)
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
        tiles = [r for r in final if r.folded]
        boxes = [tuple(b) for b in self._tile_geometry(tiles)[0]] + [self._placement(r)[0] for r in final if not r.folded]
        h, w = self.shape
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
            if rec.folded and job.box is None:
                spent += self._advance_tiles(job, max_cells - spent)
                continue
            if job.box is None:
                job.box, _ = self._placement(rec)
                job.row = job.box[0]
                job.prepared = self._prepare_replay(rec)
                job.canvas_cover(job.box)
                job.cells.allocate_boxes(self._reach([rec]))
            y0, y1, x0, x1 = job.box
            width = x1 - x0 + 1
            # A record's box can be tens of millions of cells outdoors: a band
            # of rows at a time keeps each call within the budget.
            rows = max(1, (max_cells - spent) // width)
            last = min(y1, job.row + rows - 1)
            job.raised += self._replay(job.cells, (job.row, last, x0, x1), rec, job.prepared)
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
            job.cells.allocate_boxes(self._reach([rec]))
            job.raised += self._replay(job.cells, box, rec)
        h, w = self.shape
        if h:
            oy, ox = self._offset  # the grid never shrinks
            job.canvas_cover((oy + _MARGIN_CELLS, oy + h - 1 - _MARGIN_CELLS, ox + _MARGIN_CELLS, ox + w - 1 - _MARGIN_CELLS))
        self._cells = job.cells
        self._counts[:] = job.raised  # the shadow started empty: every flag it holds was raised by a replay
        self._job = self._new_job() if job.again else None
        return True

    def _advance_tiles(self, job: _Recomposition, budget: int) -> int:
        """Replay the run of base tiles at ``job.next`` in one call, as many as about ``budget`` cells of
        their boxes allow (at least one); returns the cells their boxes hold."""
        run = []
        for rec in job.records[job.next :]:
            if not rec.folded or len(run) >= 4096:
                break
            run.append(rec)
        boxes, inverse, reach = self._tile_geometry(run)
        area = np.cumsum((boxes[:, 1] - boxes[:, 0] + 1) * (boxes[:, 3] - boxes[:, 2] + 1))
        n = max(1, int(np.searchsorted(area, max(budget, 1), side="right")))
        run, boxes, inverse, reach = run[:n], boxes[:n], inverse[:n], reach[:n]
        job.canvas_cover((int(boxes[:, 0].min()), int(boxes[:, 1].max()), int(boxes[:, 2].min()), int(boxes[:, 3].max())))
        job.cells.allocate_boxes(reach)
        job.raised += self._replay_tiles(job.cells, run, boxes, inverse, self._q_min, self._q_max)
        job.next += n
        return int(area[n - 1])

    def _reach(self, records: list[_Record]) -> np.ndarray:
        """The cells each record's replay can write at its placement (:func:`~objectmap.slam.grid.tiles.reach_boxes`):
        the tiles to allocate before replaying it."""
        if not records:
            return np.zeros((0, 4), dtype=np.int64)
        corners = np.array([self._placed_corners(rec) for rec in records]) / self.resolution
        return reach_boxes(corners[:, :, 0], corners[:, :, 1])

    def _placed_corners(self, rec: _Record) -> np.ndarray:
        """The four corners (x, y in metres) of the outer edges of a record's cells, moved by T = placed ∘ ref⁻¹."""
        t = rec.placed.compose(rec.ref.inverse())
        sy0, sy1, sx0, sx1 = rec.bounds()
        sy1, sx1 = sy1 + 1, sx1 + 1
        return t.transform(np.array([[sx0, sy0], [sx1, sy0], [sx0, sy1], [sx1, sy1]], float) * self.resolution)

    def _placement(self, rec: _Record) -> tuple[tuple[int, int, int, int], _Record]:
        """Destination box (iy0, iy1, ix0, ix1; absolute lattice, inclusive) of a
        record moved by T = placed ∘ ref⁻¹."""
        corners = self._placed_corners(rec)
        lo = np.floor(corners.min(axis=0) / self.resolution).astype(int) - 1
        hi = np.floor(corners.max(axis=0) / self.resolution).astype(int) + 1
        return (int(lo[1]), int(hi[1]), int(lo[0]), int(hi[0])), rec
