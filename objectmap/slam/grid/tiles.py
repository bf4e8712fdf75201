"""The grid's cells, stored by tiles: memory follows the cells a beam or a replay wrote, not the bounding box.

A building's map is a few corridors and rooms inside a bounding box that is mostly never seen: on the
long logs 77–95 % of the box. The grid keeps its window (origin and shape on the world lattice, what
``map.yaml`` describes and what flat cell indices count in) exactly as a dense array would, but stores
only the tiles of :data:`TILE` × :data:`TILE` cells that something wrote into. Row 0 of each pool is
all zeros and is never written: a cell of a tile never allocated reads as unknown (log-odds 0, no flag).

Tiles sit on the absolute lattice (tile ``(iy >> 6, ix >> 6)``), so growing the window re-indexes the
tiles without moving a cell. Writers allocate first (:meth:`TiledCells.allocate_cells`,
:meth:`TiledCells.allocate_boxes`); the compiled replays count a write into an unallocated tile, and
the grid treats any as a bug.
"""

from __future__ import annotations

import numpy as np

from objectmap.slam import kernels

SHIFT = 6
TILE = 1 << SHIFT  # 3.2 m at 5 cm, the base layer's tile too (objectmap.slam.grid.fold)
_MASK = TILE - 1


class TiledCells:
    """Log-odds and flags of a window of the absolute lattice, in pools of tiles.

    ``offset`` (iy, ix) is the absolute cell of window cell [0, 0] and ``shape`` (h, w) the window's size;
    ``index[ty, tx]`` is the pool row of absolute tile ``(ty + t0[0], tx + t0[1])`` (0: not allocated).
    ``lo`` and ``fl`` are the pools, (capacity, TILE, TILE); rows ``1 .. n - 1`` are in use."""

    def __init__(self, logodds_dtype=np.int16) -> None:
        self.offset = (0, 0)
        self.shape = (0, 0)
        self.t0 = (0, 0)
        self.index = np.zeros((0, 0), dtype=np.int32)
        self.lo = np.zeros((1, TILE, TILE), dtype=logodds_dtype)
        self.fl = np.zeros((1, TILE, TILE), dtype=np.uint8)
        self.n = 1

    # ------------------------------------------------------------ the window
    def regrow(self, origin: tuple[int, int], shape: tuple[int, int]) -> None:
        """The window moved to ``origin`` and grew to ``shape`` (it holds the old one): the tile index is
        re-made around the same tiles; no cell moves."""
        (oy, ox), (h, w) = (int(origin[0]), int(origin[1])), (int(shape[0]), int(shape[1]))
        t0 = (oy >> SHIFT, ox >> SHIFT)
        nty, ntx = ((oy + h - 1) >> SHIFT) - t0[0] + 1, ((ox + w - 1) >> SHIFT) - t0[1] + 1
        index = np.zeros((nty, ntx), dtype=np.int32)
        if self.index.size:
            r, c = self.t0[0] - t0[0], self.t0[1] - t0[1]
            oh, ow = self.index.shape
            if r < 0 or c < 0 or r + oh > nty or c + ow > ntx:
                raise ValueError("TiledCells.regrow: the new window must hold the old one")
            index[r : r + oh, c : c + ow] = self.index
        self.offset, self.shape, self.t0, self.index = (oy, ox), (h, w), t0, index

    @property
    def tiles(self) -> int:
        """Tiles allocated."""
        return self.n - 1

    # ------------------------------------------------------------ allocation
    def _reserve(self, need: int) -> None:
        cap = len(self.lo)
        if need <= cap:
            return
        new_cap = max(need, cap + cap // 2, 64)
        for name in ("lo", "fl"):
            old = getattr(self, name)
            grown = np.zeros((new_cap, TILE, TILE), dtype=old.dtype)
            grown[: self.n] = old[: self.n]
            setattr(self, name, grown)

    def _allocate(self, ty: np.ndarray, tx: np.ndarray) -> None:
        """Allocate the tiles at index positions (ty, tx) not allocated yet (duplicates allowed)."""
        if not len(ty):
            return
        keys = ty.astype(np.int64) * self.index.shape[1] + tx
        keys = keys[self.index.reshape(-1)[keys] == 0]
        if not len(keys):
            return
        keys = np.unique(keys)
        k = len(keys)
        self._reserve(self.n + k)
        self.lo[self.n : self.n + k] = 0  # rows given back by clear() may hold old cells
        self.fl[self.n : self.n + k] = 0
        self.index.reshape(-1)[keys] = np.arange(self.n, self.n + k, dtype=np.int32)
        self.n += k

    def allocate_cells(self, iy: np.ndarray, ix: np.ndarray) -> None:
        """Allocate the tiles of absolute cells (iy, ix), which lie in the window."""
        self._allocate((np.asarray(iy, dtype=np.int64) >> SHIFT) - self.t0[0],
                       (np.asarray(ix, dtype=np.int64) >> SHIFT) - self.t0[1])

    def allocate_boxes(self, boxes) -> None:
        """Allocate every tile under the boxes (rows iy0, iy1, ix0, ix1: absolute, inclusive), clipped to
        the window."""
        b = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
        if not len(b) or not self.index.size:
            return
        oy, ox = self.offset
        h, w = self.shape
        y0, y1 = np.clip(b[:, 0], oy, oy + h - 1), np.clip(b[:, 1], oy, oy + h - 1)
        x0, x1 = np.clip(b[:, 2], ox, ox + w - 1), np.clip(b[:, 3], ox, ox + w - 1)
        keep = (y0 <= y1) & (x0 <= x1)
        ty0, ty1 = (y0[keep] >> SHIFT) - self.t0[0], (y1[keep] >> SHIFT) - self.t0[0]
        tx0, tx1 = (x0[keep] >> SHIFT) - self.t0[1], (x1[keep] >> SHIFT) - self.t0[1]
        ny, nx = ty1 - ty0 + 1, tx1 - tx0 + 1
        counts = ny * nx
        total = int(counts.sum())
        if not total:
            return
        box = np.repeat(np.arange(len(counts)), counts)
        k = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        self._allocate(ty0[box] + k // nx[box], tx0[box] + k % nx[box])

    def clear(self) -> None:
        """Every cell unknown again; the pools keep their capacity."""
        self.index[:] = 0
        self.n = 1

    # ------------------------------------------------------------ addressing
    def addresses(self, iy, ix) -> np.ndarray:
        """Positions in :attr:`lo_flat` / :attr:`fl_flat` of absolute cells (iy, ix) inside the window (a cell
        of a tile not allocated reads row 0's zeros)."""
        iy = np.ascontiguousarray(iy, dtype=np.int64).reshape(-1)
        ix = np.ascontiguousarray(ix, dtype=np.int64).reshape(-1)
        return kernels.tile_addresses(iy, ix, self.index, self.t0[0], self.t0[1])

    @property
    def lo_flat(self) -> np.ndarray:
        return self.lo.reshape(-1)

    @property
    def fl_flat(self) -> np.ndarray:
        return self.fl.reshape(-1)

    # ------------------------------------------------------------ rasters of the window
    def paint(self, per_tile: np.ndarray, fill, dtype, *, flip_rows: bool = False) -> np.ndarray:
        """An (h, w) raster of the window: ``per_tile[k]`` (TILE × TILE) where pool row k is allocated,
        ``fill`` elsewhere; with ``flip_rows`` its row 0 is the window's last (an image's top is max y).
        ``per_tile`` is computed on the pools and written tile by tile, so a whole-map output costs its
        own raster and no other array of the window's size."""
        h, w = self.shape
        out = np.full((h, w), fill, dtype=dtype)
        oy, ox = self.offset
        for ty, tx in zip(*np.nonzero(self.index)):
            y0, x0 = (int(ty) + self.t0[0]) * TILE - oy, (int(tx) + self.t0[1]) * TILE - ox  # window rows, cols
            ya, yb, xa, xb = max(y0, 0), min(y0 + TILE, h), max(x0, 0), min(x0 + TILE, w)
            block = per_tile[self.index[ty, tx], ya - y0 : yb - y0, xa - x0 : xb - x0]
            if flip_rows:
                out[h - yb : h - ya, xa:xb] = block[::-1]
            else:
                out[ya:yb, xa:xb] = block
        return out

    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        """(log-odds, flags) as (h, w) arrays: copies, for tools and tests."""
        return self.paint(self.lo, 0, self.lo.dtype), self.paint(self.fl, 0, np.uint8)

    # ------------------------------------------------------------ saved state
    def to_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The tiles that hold anything: absolute tile coordinates (k, 2) int64, and their log-odds and
        flags (k, TILE, TILE), in pool order."""
        ty, tx = np.nonzero(self.index)
        rows = self.index[ty, tx]
        order = np.argsort(rows, kind="stable")
        ty, tx, rows = ty[order], tx[order], rows[order]
        used = (self.fl[rows] != 0).any(axis=(1, 2)) | (self.lo[rows] != 0).any(axis=(1, 2))
        ty, tx, rows = ty[used], tx[used], rows[used]
        yx = np.stack((ty + self.t0[0], tx + self.t0[1]), axis=1).astype(np.int64).reshape(-1, 2)
        return yx, self.lo[rows], self.fl[rows]

    @classmethod
    def from_tiles(cls, offset, shape, yx, lo: np.ndarray, fl: np.ndarray) -> TiledCells:
        """:meth:`to_arrays`' tiles on a window; ValueError where they do not fit it."""
        cells = cls(lo.dtype)
        cells.regrow((int(offset[0]), int(offset[1])), (int(shape[0]), int(shape[1])))
        yx = np.asarray(yx, dtype=np.int64).reshape(-1, 2)
        k = len(yx)
        if lo.shape != (k, TILE, TILE) or fl.shape != (k, TILE, TILE):
            raise ValueError(f"the saved grid's tiles must be ({k}, {TILE}, {TILE}) arrays, one per tile")
        if k:
            ty, tx = yx[:, 0] - cells.t0[0], yx[:, 1] - cells.t0[1]
            nty, ntx = cells.index.shape
            if (ty < 0).any() or (ty >= nty).any() or (tx < 0).any() or (tx >= ntx).any():
                raise ValueError("a saved tile lies outside the saved grid's window")
            if len(np.unique(ty * ntx + tx)) != k:
                raise ValueError("the saved grid holds a tile twice")
            cells._reserve(k + 1)
            cells.lo[1 : k + 1], cells.fl[1 : k + 1] = lo, fl
            cells.index[ty, tx] = np.arange(1, k + 1, dtype=np.int32)
            cells.n = k + 1
        return cells

    @classmethod
    def from_dense(cls, offset, lo: np.ndarray, fl: np.ndarray) -> TiledCells:
        """The cells of dense (h, w) arrays whose cell [0, 0] is absolute ``offset``; all-zero tiles are not
        stored."""
        cells = cls(lo.dtype)
        h, w = lo.shape
        if not h or not w:
            return cells
        cells.regrow((int(offset[0]), int(offset[1])), (h, w))
        nty, ntx = cells.index.shape
        r0, c0 = cells.offset[0] - cells.t0[0] * TILE, cells.offset[1] - cells.t0[1] * TILE

        def by_tile(src: np.ndarray) -> np.ndarray:
            big = np.zeros((nty * TILE, ntx * TILE), dtype=src.dtype)
            big[r0 : r0 + h, c0 : c0 + w] = src
            return big.reshape(nty, TILE, ntx, TILE).transpose(0, 2, 1, 3)

        lo_t, fl_t = by_tile(lo), by_tile(fl)
        ty, tx = np.nonzero((lo_t != 0).any(axis=(2, 3)) | (fl_t != 0).any(axis=(2, 3)))
        k = len(ty)
        cells._reserve(k + 1)
        cells.lo[1 : k + 1], cells.fl[1 : k + 1] = lo_t[ty, tx], fl_t[ty, tx]
        cells.index[ty, tx] = np.arange(1, k + 1, dtype=np.int32)
        cells.n = k + 1
        return cells


def checked_replay(raised: np.ndarray) -> np.ndarray:
    """A compiled replay's counts of flags gained (the first three), once it is clear that every entry found
    its tile allocated (the fourth count is zero)."""
    if raised[3]:
        raise RuntimeError(f"grid replay: {int(raised[3])} entries fell in tiles that were not allocated")
    return raised[:3]


def reach_boxes(wx: np.ndarray, wy: np.ndarray) -> np.ndarray:
    """The cells a replay can write, per record: rows (iy0, iy1, ix0, ix1), absolute and inclusive, from the
    corners (wx, wy; (n, 4), in cells) of its cells' outer edges at their placement. A destination cell gets
    an entry when its centre maps into the entry's cell, so its centre lies inside that rectangle; the
    slack covers the rounding of the compiled replay's own floor. Tighter than the replay's box (one cell
    of margin), which on a tile that did not move would reach into all eight neighbouring tiles."""
    slack = 1e-6
    return np.stack((np.ceil(wy.min(axis=1) - 0.5 - slack), np.floor(wy.max(axis=1) - 0.5 + slack),
                     np.ceil(wx.min(axis=1) - 0.5 - slack), np.floor(wx.max(axis=1) - 0.5 + slack)),
                    axis=1).astype(np.int64).reshape(-1, 4)
