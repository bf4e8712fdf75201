"""Settled submaps folded into a base layer: the records then grow with the area mapped, not with the scans."""

from __future__ import annotations

import numpy as np

from objectmap.slam import kernels
from objectmap.slam.grid.cells import _LOGODDS
from objectmap.slam.grid.records import _Record
from objectmap.slam.grid.tiles import TILE, TiledCells, checked_replay, reach_boxes
from objectmap.types import Pose

# Base tiles are squares of this many cells on the world lattice (3.2 m at 5 cm): small enough that a tile
# moved rigidly with its nearest anchor follows a trajectory the graph bends, large enough that a tile's
# record costs little beyond its entries.
TILE_CELLS = TILE


class _Folding:
    """The part of :class:`~objectmap.slam.grid.OccupancyGrid` that folds settled submaps into the base layer.

    A submap ``grid.fold_after_submaps`` submaps older than the newest gives up its records: what they did
    is added, at their current placement, to the base tiles under them, and each tile is a record of its
    own that follows the settled anchor nearest to it. A place seen on a hundred passes then costs one
    entry per cell, not a hundred. What is given up: a folded submap no longer moves on its own; after a
    later closure it moves with its tile's anchor (see the package doc, "The base layer")."""

    def _fold_settled(self) -> None:
        """Fold the oldest record not folded yet, once its submap is at least ``fold_after_submaps`` older than
        the newest: one record a scan (a long-range submap's records all at once would stall the scan), never
        while a deferred re-composition holds the records. Oldest first keeps the folded records a prefix of
        every cell's history. O(1) when nothing is due."""
        keep = self.cfg.fold_after_submaps
        if keep is None or self._job is not None or not self._settling:
            return
        sub, rec = self._settling[0]
        if sub > self._newest_submap - keep or rec is self._slots.owner:
            return
        self._settling.popleft()
        self._fold(sub, rec)

    def _fold(self, sub: int, rec: _Record) -> None:
        rest = [r for r in self._records[sub] if r is not rec]
        if rest:
            self._records[sub] = rest
        else:
            del self._records[sub]
        if not rec.n:
            return
        box, _ = self._placement(rec)
        y0, y1, x0, x1 = box
        # The tiles already under the record are merged with it, so a cell keeps one entry.
        old = [t for ty in range(y0 // TILE_CELLS, y1 // TILE_CELLS + 1)
               for tx in range(x0 // TILE_CELLS, x1 // TILE_CELLS + 1) for t in self._base.get((ty, tx), ())]
        if old:
            ob, inverse, old_reach = self._tile_geometry(old)
            y0, y1 = min(y0, int(ob[:, 0].min())), max(y1, int(ob[:, 1].max()))
            x0, x1 = min(x0, int(ob[:, 2].min())), max(x1, int(ob[:, 3].max()))
        # Tiles are cut on the tile lattice: the canvas starts and ends on tile edges.
        y0, x0 = (y0 // TILE_CELLS) * TILE_CELLS, (x0 // TILE_CELLS) * TILE_CELLS
        y1, x1 = (y1 // TILE_CELLS + 1) * TILE_CELLS - 1, (x1 // TILE_CELLS + 1) * TILE_CELLS - 1
        canvas = TiledCells(np.int32)
        canvas.regrow((y0, x0), (y1 - y0 + 1, x1 - x0 + 1))
        # Only the tiles the replays below write: a long-range submap's box is mostly cells it never saw.
        canvas.allocate_boxes(np.concatenate((old_reach, self._reach([rec]))) if old else self._reach([rec]))
        wide = np.iinfo(np.int32)
        # Sums: nothing is clamped until the grid replays them. The tiles are older than the record.
        if old:
            self._replay_tiles(canvas, old, ob, inverse, int(wide.min), int(wide.max))
        raster, origin, t = self._prepare_replay(rec)
        checked_replay(kernels.replay_record(canvas.index, canvas.lo, canvas.fl, canvas.t0, raster, rec.delta.astype(np.int32),
                                       rec.flags, tuple(int(b) for b in box), origin, t, int(wide.min), int(wide.max)))
        for tile in old:
            key = self._tile_key(tile)
            self._base[key].remove(tile)
            if not self._base[key]:
                del self._base[key]
            lst = self._records[tile.owner_submap]
            lst.remove(tile)
            if not lst:
                del self._records[tile.owner_submap]
        self._add_tiles(canvas, max(r.seq for r in old + [rec]), sub)

    def _add_tiles(self, canvas: TiledCells, seq, sub: int) -> None:
        """The canvas (sums of log-odds changes and flags, every tile under it allocated) cut into tile records,
        one per tile with a cell it observed; each follows the settled anchor (submap ``sub`` or older) nearest to
        its centre. Cut a few rows of tiles at a time: the cells of a long-range submap's box number millions."""
        subs, centres = zip(*((s, (p.x, p.y)) for s, p in self._anchor_pose.items() if s <= sub))
        subs, centres = np.array(subs), np.array(centres) / self.resolution
        band = 4
        for r0 in range(0, canvas.index.shape[0], band):
            self._cut(canvas, r0, band, seq, subs, centres)

    def _cut(self, canvas: TiledCells, r0: int, band: int, seq, subs, centres) -> None:
        T = TILE_CELLS
        rows_of_tiles = canvas.index[r0 : r0 + band]
        ty, tx = np.nonzero(rows_of_tiles)
        pool_rows = rows_of_tiles[ty, tx]
        # Tile by tile (row-major), then cell by cell within a tile: the cells come out grouped by tile.
        k, r, c = (a.astype(np.int32) for a in np.nonzero(canvas.fl[pool_rows]))
        if not len(k):
            return
        d = np.clip(canvas.lo[pool_rows[k], r, c], np.iinfo(_LOGODDS).min, np.iinfo(_LOGODDS).max).astype(_LOGODDS)
        f = canvas.fl[pool_rows[k], r, c]
        starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
        ends = np.r_[starts[1:], len(k)]
        keys = [(int(ty[k[s]]) + r0 + canvas.t0[0], int(tx[k[s]]) + canvas.t0[1]) for s in starts]
        tile_xy = (np.array(keys, dtype=float)[:, ::-1] + 0.5) * T
        d2 = ((tile_xy[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)
        nearest = subs[np.argmin(d2, axis=1)]
        half = T // 2
        dy, dx = (r - half).astype(self._coord_dtype), (c - half).astype(self._coord_dtype)
        lo_r, hi_r = np.minimum.reduceat(r, starts), np.maximum.reduceat(r, starts)
        lo_c, hi_c = np.minimum.reduceat(c, starts), np.maximum.reduceat(c, starts)
        for i, (k, s, e, near) in enumerate(zip(keys, starts, ends, nearest)):
            follow = int(near)
            tile = _Record(seq, self._anchor_pose[follow], (k[0] * T + half, k[1] * T + half), self._coord_dtype)
            tile.owner_submap = follow
            tile._dy, tile._dx, tile._delta, tile._flags = dy[s:e].copy(), dx[s:e].copy(), d[s:e].copy(), f[s:e].copy()
            tile.n = e - s
            y, x = k[0] * T, k[1] * T
            tile.cells_box = (y + int(lo_r[i]), y + int(hi_r[i]), x + int(lo_c[i]), x + int(hi_c[i]))
            self._records.setdefault(follow, []).append(tile)
            self._base.setdefault(k, []).append(tile)

    def _tile_geometry(self, tiles: list[_Record]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each tile's destination box (as ``_placement`` gives it), its T⁻¹ (cos, sin, x, y in cells) and the
        cells its replay can write (:func:`~objectmap.slam.grid.tiles.reach_boxes`, what to allocate), for all
        tiles in one pass of numpy instead of a Pose chain each."""
        if not tiles:
            return np.zeros((0, 4), dtype=np.int64), np.zeros((0, 4)), np.zeros((0, 4), dtype=np.int64)
        ref = np.array([t.ref.as_array() for t in tiles], dtype=np.float64).reshape(-1, 3)
        placed = np.array([t.placed.as_array() for t in tiles], dtype=np.float64).reshape(-1, 3)
        t = _compose(placed, _inverse(ref))
        inv = _compose(ref, _inverse(placed))
        b = np.array([tl.cells_box for tl in tiles], dtype=np.int64).reshape(-1, 4)
        sy0, sx0, sy1, sx1 = b[:, 0], b[:, 2], b[:, 1] + 1, b[:, 3] + 1
        cx = np.stack((sx0, sx1, sx0, sx1), axis=1) * self.resolution
        cy = np.stack((sy0, sy0, sy1, sy1), axis=1) * self.resolution
        c, s = np.cos(t[:, 2:3]), np.sin(t[:, 2:3])
        wx, wy = c * cx - s * cy + t[:, 0:1], s * cx + c * cy + t[:, 1:2]
        boxes = np.stack((np.floor(wy.min(axis=1) / self.resolution) - 1, np.floor(wy.max(axis=1) / self.resolution) + 1,
                          np.floor(wx.min(axis=1) / self.resolution) - 1, np.floor(wx.max(axis=1) / self.resolution) + 1),
                         axis=1).astype(np.int64)
        inverse = np.stack((np.cos(inv[:, 2]), np.sin(inv[:, 2]), inv[:, 0] / self.resolution, inv[:, 1] / self.resolution), axis=1)
        return boxes, inverse, reach_boxes(wx / self.resolution, wy / self.resolution)

    @staticmethod
    def _replay_tiles(cells: TiledCells, tiles: list[_Record], boxes, inverse, l_min: int, l_max: int) -> np.ndarray:
        """The tiles replayed at their placements (``boxes``, ``inverse`` from :meth:`_tile_geometry`; the
        tiles of ``cells`` under them allocated): ``l ← clamp(l + Δ)``; returns the cells that gained each flag,
        as ``_replay`` does."""
        raised = np.zeros(3, dtype=np.int64)
        counts = np.array([t.n for t in tiles], dtype=np.int64)
        # A call's entries are copied into one array: in groups of about a million, not the whole base layer.
        group = np.cumsum(counts) // (1 << 20)
        for g in np.unique(group):
            idx = np.flatnonzero(group == g)
            part = [tiles[i] for i in idx]
            starts = np.zeros(len(part) + 1, dtype=np.int64)
            starts[1:] = np.cumsum(counts[idx])
            raised += checked_replay(kernels.replay_tiles(
                cells.index, cells.lo, cells.fl, cells.t0, starts, np.concatenate([t.iy for t in part]),
                np.concatenate([t.ix for t in part]), np.concatenate([t.delta for t in part]).astype(np.int32),
                np.concatenate([t.flags for t in part]), boxes[idx], inverse[idx], l_min, l_max,
            ))  # fmt: skip
        return raised

    @staticmethod
    def _tile_key(tile: _Record) -> tuple[int, int]:
        return tile.base[0] // TILE_CELLS, tile.base[1] // TILE_CELLS

    def _note_anchors(self, anchors: dict[int, Pose]) -> None:
        for sub, pose in anchors.items():
            if sub in self._anchor_pose:
                self._anchor_pose[sub] = pose


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a ∘ b of (N, 3) poses (x, y, theta), as :meth:`Pose.compose`."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    th = np.arctan2(np.sin(a[:, 2] + b[:, 2]), np.cos(a[:, 2] + b[:, 2]))
    return np.stack((a[:, 0] + c * b[:, 0] - s * b[:, 1], a[:, 1] + s * b[:, 0] + c * b[:, 1], th), axis=1)


def _inverse(p: np.ndarray) -> np.ndarray:
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    return np.stack((-c * p[:, 0] - s * p[:, 1], s * p[:, 0] - c * p[:, 1], -p[:, 2]), axis=1)
