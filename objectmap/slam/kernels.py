"""Compiled inner loops of SLAM (numba): the correlative matcher's and the grid's.

Loops numpy cannot express without paying for temporaries it then
throws away:

- **Scoring branch-and-bound nodes.** A node's score is a sum of table
  lookups, one per scan point. In numpy that is an (nodes × points) index
  array, a gather and a row sum: three passes over memory for one sum. A
  wide window scores a few thousand nodes per round, and the rounds are
  sequential (best-first), so the temporaries are rebuilt every round.
- **Stamping the likelihood field.** Each reference point writes the
  maximum of its Gaussian and what is there into a 9 × 9 patch:
  ``np.maximum.at``, numpy's scatter-max, runs element by element at about
  20× the cost of a compiled loop.
- **The pyramid's block maxima over the cells that can be non-zero.** A
  local map of long-range scans is a raster of millions of cells of which
  well under 1 % lie near a wall; numpy's separable maximum passes over all
  of them, several times. Here only the tiles that can hold a non-zero
  maximum are visited (the others stay the zeros they were allocated as).
- **Re-composing the grid.** After a loop closure each submap's record is
  resampled at its new placement: per destination cell an inverse
  transform, a floor, a clip and a lookup, five box-sized temporaries in
  numpy for what is one pass here. The grid's cells are tiled
  (:mod:`objectmap.slam.grid.tiles`), so each cell also looks up its tile.
- **A cell's tile, and its neighbours'.** Addressing a tiled cell is a
  shift, a lookup and a mask; the footnote-1 test reads eight neighbours
  per candidate, which numpy did as eight passes over all candidates.

Compiled once per machine and cached next to this file (``cache=True``), so
only the first import on a fresh clone pays for it (bench/profile_objects
reports the cost). The results are bit-identical to the numpy expressions
they replace, up to the last bit of a float32 exp in the field (tests/test_kernels.py).
"""

from __future__ import annotations

import numpy as np
from numba import uint64

from objectmap.compiled import njit_cached


@njit_cached(nogil=True)
def score_fast(table: np.ndarray, flat0: np.ndarray, rot: np.ndarray, dx: np.ndarray, dy: np.ndarray, sx: int) -> np.ndarray:
    """``Σ_p table[flat0[rot, p] + dy·sx + dx]`` per node: every index is on
    the raster (the caller's zero rim guarantees it)."""
    n_nodes, n_pts = rot.shape[0], flat0.shape[1]
    out = np.empty(n_nodes, dtype=np.int64)
    for k in range(n_nodes):
        row = flat0[rot[k]]
        shift = dy[k] * sx + dx[k]
        acc = np.int64(0)
        for p in range(n_pts):
            acc += table[row[p] + shift]
        out[k] = acc
    return out


@njit_cached(nogil=True)
def score_clipped(
    table: np.ndarray, bx: np.ndarray, by: np.ndarray, rot: np.ndarray, dx: np.ndarray, dy: np.ndarray, sx: int, sy: int
) -> np.ndarray:
    """As :func:`score_fast`, for windows wider than the rim: each point's cell
    is clipped onto the raster first."""
    n_nodes, n_pts = rot.shape[0], bx.shape[1]
    out = np.empty(n_nodes, dtype=np.int64)
    for k in range(n_nodes):
        r = rot[k]
        acc = np.int64(0)
        for p in range(n_pts):
            x = min(max(bx[r, p] + dx[k], 0), sx - 1)
            y = min(max(by[r, p] + dy[k], 0), sy - 1)
            acc += table[y * sx + x]
        out[k] = acc
    return out


@njit_cached(nogil=True)
def stamp_max(table: np.ndarray, rel: np.ndarray, radius: int, sx: int, scale: float, cutoff_cells: float, quant: float) -> None:
    """``table[c] = max(table[c], round(quant · g(dx) g(dy)))`` over each
    point's (2·radius + 1)² patch, ``g(d) = exp(scale · d²)`` for ``d`` (cells,
    to the cell's centre) within ``cutoff_cells``, else 0. ``rel`` holds the
    points in cells from the raster's origin (float32, as the numpy path)."""
    k = 2 * radius + 1
    c2 = np.float32(cutoff_cells * cutoff_cells)
    sc = np.float32(scale)
    q = np.float32(quant)
    gx = np.empty(k, dtype=np.float32)
    gy = np.empty(k, dtype=np.float32)
    for i in range(rel.shape[0]):
        fx, fy = rel[i, 0], rel[i, 1]
        x0 = np.int32(np.floor(fx)) - radius
        y0 = np.int32(np.floor(fy)) - radius
        for j in range(k):
            d = np.float32(x0 + j) + np.float32(0.5) - fx
            d2 = d * d
            gx[j] = np.exp(sc * d2) if d2 <= c2 else np.float32(0.0)
            d = np.float32(y0 + j) + np.float32(0.5) - fy
            d2 = d * d
            gy[j] = np.exp(sc * d2) if d2 <= c2 else np.float32(0.0)
        for a in range(k):
            base = (y0 + a) * sx + x0
            ga = gy[a]
            for b in range(k):
                v = np.uint8(ga * (gx[b] * q) + np.float32(0.5))
                c = base + b
                if v > table[c]:
                    table[c] = v


@njit_cached(nogil=True)
def block_max_tiles(src: np.ndarray, sy: int, sx: int, count: int, stride: int, active: np.ndarray, tile: int, out: np.ndarray) -> None:
    """``out(c) = max over i, j < count of src(c + stride·(i, j))`` (cells beyond
    the ``sy × sx`` raster count as zero), written only in the ``tile × tile``
    tiles that ``active`` marks; ``out`` holds zeros elsewhere. Separable per
    tile: the row maxima of the tile's rows and the ``(count − 1)·stride``
    rows below it, then their column maxima.

    Indices are unsigned so that LLVM, freed from numba's negative-index
    wraparound, vectorises the inner loops (about 5× here)."""
    reach = (count - 1) * stride
    nty, ntx = active.shape
    buf = np.empty((tile + reach) * tile, dtype=np.uint8)
    for ty in range(nty):
        y0 = ty * tile
        y1 = min(y0 + tile, sy)
        ye = min(y1 + reach, sy)
        for tx in range(ntx):
            if not active[ty, tx]:
                continue
            x0 = tx * tile
            w = uint64(min(x0 + tile, sx) - x0)
            for y in range(y0, ye):
                b = uint64((y - y0) * tile)
                base = uint64(y * sx + x0)
                for x in range(w):
                    buf[b + x] = src[base + x]
                for i in range(1, count):
                    k = i * stride
                    lim = uint64(max(0, min(int(w), sx - x0 - k)))
                    shifted = base + uint64(k)
                    for x in range(lim):
                        buf[b + x] = max(buf[b + x], src[shifted + x])
            for y in range(y0, y1):
                b = uint64((y - y0) * tile)
                o = uint64(y * sx + x0)
                for x in range(w):
                    out[o + x] = buf[b + x]
                for i in range(1, count):
                    k = i * stride
                    if y + k >= sy:
                        break
                    bk = b + uint64(k * tile)
                    for x in range(w):
                        out[o + x] = max(out[o + x], buf[bk + x])


@njit_cached(nogil=True)
def replay_record(
    index: np.ndarray,
    logodds: np.ndarray,
    flags: np.ndarray,
    t0: tuple,
    raster: np.ndarray,
    delta: np.ndarray,
    rec_flags: np.ndarray,
    box: tuple,
    raster_origin: tuple,
    inverse: tuple,
    l_min: int,
    l_max: int,
) -> np.ndarray:
    """One grid record's contribution at its placement, cell by cell of the
    destination ``box`` (iy0, iy1, ix0, ix1; absolute lattice): the record
    entry nearest to T⁻¹(cell centre) is read from ``raster`` (entry index
    per record cell, -1 where none), and ``l ← clamp(l + Δ)``, ``flags |= f``.
    ``inverse`` is T⁻¹ as (cos, sin, x, y) with x, y in cells. The cells are
    tiled (:class:`objectmap.slam.grid.tiles.TiledCells`: ``index`` of pool
    rows from absolute tile ``t0``, pools ``logodds`` and ``flags``). Returns
    how many cells gained each of the grid's flag bits 1, 2 and 4 (OBSERVED,
    WAS_FREE, TRANSIENT), so a re-composed grid's counts need no pass over
    the whole grid, and fourth how many entries fell in a tile not allocated
    (skipped: the caller allocates the box first, so any is a bug)."""
    y0, y1, x0, x1 = box
    sy0, sx0 = raster_origin
    c, s, tx, ty = inverse
    rh, rw = raster.shape
    raised = np.zeros(4, dtype=np.int64)
    for yy in range(y0, y1 + 1):
        yd = yy + 0.5
        trow = (yy >> 6) - t0[0]
        for xx in range(x0, x1 + 1):
            xd = xx + 0.5
            col = min(max(np.int64(np.floor(c * xd - s * yd + tx)) - sx0, 0), rw - 1)
            row = min(max(np.int64(np.floor(s * xd + c * yd + ty)) - sy0, 0), rh - 1)
            e = raster[row, col]
            if e >= 0:
                _add_entry(index, logodds, flags, trow, (xx >> 6) - t0[1], yy & 63, xx & 63, delta[e], rec_flags[e],
                           l_min, l_max, raised)
    return raised


@njit_cached(nogil=True, inline="always")
def _add_entry(index, logodds, flags, trow, tcol, r, c, delta, rec_flags, l_min, l_max, raised) -> None:
    """One replayed entry into its cell (tile ``index[trow, tcol]``, cell (r, c) in it): ``l ← clamp(l + Δ)``,
    flags raised, and the bits gained counted."""
    t = index[trow, tcol]
    if t <= 0:
        raised[3] += 1
        return
    v = logodds[t, r, c] + delta
    logodds[t, r, c] = min(max(v, l_min), l_max)
    old = np.int64(flags[t, r, c])
    new = old | np.int64(rec_flags)
    if new & 4:
        # TRANSIENT implies WAS_FREE: a record moved by a closure can
        # bring one without the other (they came from different scans).
        new = new | 2
    if new != old:
        gained = new & ~old
        for b in range(3):
            if gained & (1 << b):
                raised[b] += 1
        flags[t, r, c] = new


@njit_cached(nogil=True)
def replay_tiles(
    index: np.ndarray,
    logodds: np.ndarray,
    flags: np.ndarray,
    t0: tuple,
    starts: np.ndarray,
    iy: np.ndarray,
    ix: np.ndarray,
    delta: np.ndarray,
    rec_flags: np.ndarray,
    boxes: np.ndarray,
    inverse: np.ndarray,
    l_min: int,
    l_max: int,
) -> np.ndarray:
    """:func:`replay_record` for many small records at once (the grid's base tiles): record k holds the
    entries ``starts[k]:starts[k + 1]`` of the concatenated absolute cells ``iy``, ``ix`` and their
    ``delta``, ``rec_flags``; its destination box is ``boxes[k]`` and its T⁻¹ ``inverse[k]`` (cos, sin,
    x, y in cells). Each record's raster of entry indices is built here, so thousands of tiles cost one
    call, not thousands of rasters and calls. Returns the counts as :func:`replay_record` does."""
    raised = np.zeros(4, dtype=np.int64)
    for k in range(len(starts) - 1):
        a, b = starts[k], starts[k + 1]
        if a == b:
            continue
        ymin, ymax, xmin, xmax = iy[a], iy[a], ix[a], ix[a]
        for e in range(a, b):
            ymin, ymax = min(ymin, iy[e]), max(ymax, iy[e])
            xmin, xmax = min(xmin, ix[e]), max(xmax, ix[e])
        sy0, sx0 = np.int64(ymin) - 1, np.int64(xmin) - 1
        rh, rw = np.int64(ymax) - sy0 + 2, np.int64(xmax) - sx0 + 2
        raster = np.full(rh * rw, -1, dtype=np.int64)
        for e in range(a, b):
            raster[(np.int64(iy[e]) - sy0) * rw + np.int64(ix[e]) - sx0] = e
        c, s, tx, ty = inverse[k, 0], inverse[k, 1], inverse[k, 2], inverse[k, 3]
        for yy in range(boxes[k, 0], boxes[k, 1] + 1):
            yd = yy + 0.5
            trow = (yy >> 6) - t0[0]
            for xx in range(boxes[k, 2], boxes[k, 3] + 1):
                xd = xx + 0.5
                col = min(max(np.int64(np.floor(c * xd - s * yd + tx)) - sx0, 0), rw - 1)
                row = min(max(np.int64(np.floor(s * xd + c * yd + ty)) - sy0, 0), rh - 1)
                e = raster[row * rw + col]
                if e >= 0:
                    _add_entry(index, logodds, flags, trow, (xx >> 6) - t0[1], yy & 63, xx & 63, delta[e],
                               rec_flags[e], l_min, l_max, raised)
    return raised


@njit_cached(nogil=True)
def distinct_cells(cells: np.ndarray, addresses: np.ndarray, flags: np.ndarray, mark: np.uint8) -> np.ndarray:
    """The positions in ``cells`` of the first occurrence of each distinct
    value, in order, in O(len(cells)): ``addresses[i]`` is where cell i's
    flags are in ``flags`` (one per cell), a cell is kept when its ``mark``
    bit is not yet set, and the marks are cleared again before returning, so
    ``flags`` is unchanged. The mark lives in the grid's own flags, so
    deduplicating needs no grid-sized scratch array."""
    out = np.empty(len(cells), dtype=np.int64)
    n = 0
    for i in range(len(cells)):
        a = addresses[i]
        if flags[a] & mark == 0:
            flags[a] |= mark
            out[n] = i
            n += 1
    clear = ~mark
    for k in range(n):
        flags[addresses[out[k]]] &= clear
    return out[:n]


@njit_cached(nogil=True)
def tile_addresses(iy: np.ndarray, ix: np.ndarray, index: np.ndarray, t0y: int, t0x: int) -> np.ndarray:
    """Flat positions in the tiled grid's pools of absolute cells (iy, ix)
    (:meth:`objectmap.slam.grid.tiles.TiledCells.addresses`)."""
    out = np.empty(len(iy), dtype=np.int64)
    nty, ntx = index.shape
    for i in range(len(iy)):
        y, x = np.int64(iy[i]), np.int64(ix[i])
        ty, tx = (y >> 6) - t0y, (x >> 6) - t0x
        if ty < 0 or ty >= nty or tx < 0 or tx >= ntx:  # compiled code checks no bounds by itself
            raise IndexError("tile_addresses: a cell outside the grid's window")
        t = np.int64(index[ty, tx])
        out[i] = (t << 12) | ((y & 63) << 6) | (x & 63)
    return out


@njit_cached(nogil=True)
def rim_ok(iy: np.ndarray, ix: np.ndarray, index: np.ndarray, t0y: int, t0x: int, logodds: np.ndarray,
           flags: np.ndarray, radius: int, rule: int, unoccupied: float) -> np.ndarray:
    """The paper's footnote 1 for absolute cells (iy, ix) of the tiled grid: whether every neighbour within
    ``radius`` lets them turn transient. ``rule`` 0 (simultaneous): the neighbour is below ``unoccupied``
    now; 1 (ever_free): now or once (flag 2); 2 (permanent_only): it is not permanent (observed, never
    free) and at or above the threshold. One pass; numpy needed a pass over all candidates per neighbour."""
    n = len(iy)
    ok = np.ones(n, dtype=np.bool_)
    for i in range(n):
        y0, x0 = np.int64(iy[i]), np.int64(ix[i])
        good = True
        for dy in range(-radius, radius + 1):
            if not good:
                break
            for dx in range(-radius, radius + 1):
                if dy == 0 and dx == 0:
                    continue
                y, x = y0 + dy, x0 + dx
                ty, tx = (y >> 6) - t0y, (x >> 6) - t0x
                if ty < 0 or ty >= index.shape[0] or tx < 0 or tx >= index.shape[1]:
                    raise IndexError("rim_ok: a neighbour outside the grid's window")
                t = index[ty, tx]
                lo = logodds[t, y & 63, x & 63]
                fl = flags[t, y & 63, x & 63]
                if rule == 0:
                    good = lo < unoccupied
                elif rule == 1:
                    good = lo < unoccupied or (fl & 2) != 0
                else:
                    good = not ((fl & 1) != 0 and (fl & 2) == 0 and lo >= unoccupied)
                if not good:
                    break
        ok[i] = good
    return ok


def warm_up() -> None:
    """Load (or compile) every kernel for the argument types SLAM passes, so
    the first scan does not pay for it (numba types a read-only array apart
    from a writable one; the tables the search reads are read-only)."""
    table = np.zeros(17, dtype=np.uint8)
    table.flags.writeable = False
    idx = np.zeros((1, 2), dtype=np.int32)
    nodes = np.zeros(1, dtype=np.int64)
    score_fast(table, idx, nodes, nodes, nodes, 4)
    score_clipped(table, idx, idx, nodes, nodes, nodes, 4, 4)
    stamp_max(np.zeros(17, dtype=np.uint8), np.full((1, 2), 2.0, dtype=np.float32), 1, 4, -0.5, 3.0, 255.0)
    distinct_cells(nodes, nodes, np.zeros(1, dtype=np.uint8), np.uint8(128))
    index = np.zeros((1, 1), dtype=np.int32)
    tile_addresses(nodes, nodes, index, 0, 0)
    mid = np.full(1, 32, dtype=np.int64)  # a cell whose neighbours lie in its own tile
    rim_ok(mid, mid, index, 0, 0, np.zeros((1, 64, 64), dtype=np.int16), np.zeros((1, 64, 64), dtype=np.uint8), 1, 0, -0.5)
    raster = np.full((2, 2), -1, dtype=np.int32)
    pool_flags = np.zeros((1, 64, 64), dtype=np.uint8)
    one = np.zeros(2, dtype=np.int64)
    for canvas in (np.int16, np.int32):  # the grid, and a fold's sums (objectmap.slam.grid.fold)
        pool = np.zeros((1, 64, 64), dtype=canvas)
        replay_record(
            index, pool, pool_flags, (0, 0), raster, np.zeros(1, dtype=np.int16 if canvas is np.int16 else np.int32),
            np.zeros(1, dtype=np.uint8), (0, 0, 0, 0), (0, 0), (1.0, 0.0, 0.0, 0.0), -1000, 1000,
        )  # fmt: skip
        replay_tiles(
            index, pool, pool_flags, (0, 0), one, np.zeros(1, dtype=np.int32), np.zeros(1, dtype=np.int32),
            np.zeros(1, dtype=np.int32), np.zeros(1, dtype=np.uint8), np.zeros((1, 4), dtype=np.int64),
            np.zeros((1, 4)), -1000, 1000,
        )  # fmt: skip
