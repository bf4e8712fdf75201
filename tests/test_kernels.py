"""The compiled loops of the correlative matcher give what the numpy
expressions they replaced gave (kept here as the oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from objectmap.slam import kernels
from objectmap.slam.grid.tiles import TiledCells


def _numpy_stamp(table, rel, radius, sx, scale, cutoff_cells, quant):
    offs = np.arange(-radius, radius + 1)
    q = np.floor(rel).astype(np.int32)[:, :, None] + offs.astype(np.int32)
    d2 = (q + np.float32(0.5) - rel[:, :, None]) ** 2
    g = np.where(d2 <= np.float32(cutoff_cells * cutoff_cells), np.exp(np.float32(scale) * d2), np.float32(0.0))
    val = (g[:, 1, :, None] * (g[:, 0, None, :] * np.float32(quant)) + np.float32(0.5)).astype(np.uint8)
    flat = q[:, 1, :, None] * np.int32(sx) + q[:, 0, None, :]
    np.maximum.at(table, flat.ravel(), val.ravel())


def test_stamp_matches_numpy_scatter_max():
    rng = np.random.default_rng(3)
    sx, sy, radius = 60, 50, 4
    rel = (rng.uniform(6, 44, size=(300, 2))).astype(np.float32)
    a = np.zeros(sx * sy + 1, np.uint8)
    b = np.zeros(sx * sy + 1, np.uint8)
    kernels.stamp_max(a, rel, radius, sx, -0.5 * (0.025 / 0.03) ** 2, 3.6, 255.0)
    _numpy_stamp(b, rel, radius, sx, -0.5 * (0.025 / 0.03) ** 2, 3.6, 255.0)
    # float32 exp may differ in its last bit between numpy and LLVM: at most one quantum
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 1
    assert np.count_nonzero(a != b) <= 0.001 * a.size
    assert a[-1] == 0  # the trailing zero cell is never written


@pytest.mark.parametrize("clipped", [False, True])
def test_node_scores_match_numpy_gather(clipped):
    rng = np.random.default_rng(4)
    sx, sy = 40, 30
    table = rng.integers(0, 256, size=sx * sy + 1).astype(np.uint8)
    table[-1] = 0
    rot = rng.integers(0, 5, size=200)
    dx = rng.integers(-6, 7, size=200)
    dy = rng.integers(-6, 7, size=200)
    bx = rng.integers(-3, sx + 3, size=(5, 70)).astype(np.int32)
    by = rng.integers(-3, sy + 3, size=(5, 70)).astype(np.int32)
    if clipped:
        got = kernels.score_clipped(table, bx, by, rot, dx, dy, sx, sy)
        x = np.clip(bx[rot] + dx[:, None], 0, sx - 1)
        y = np.clip(by[rot] + dy[:, None], 0, sy - 1)
        want = table[y * sx + x].sum(axis=1, dtype=np.int64)
    else:
        flat0 = (np.clip(by, 6, sy - 7) * sx + np.clip(bx, 6, sx - 7)).astype(np.int32)
        got = kernels.score_fast(table, flat0, rot, dx, dy, sx)
        want = table[flat0[rot] + (dy * sx + dx)[:, None]].sum(axis=1, dtype=np.int64)
    np.testing.assert_array_equal(got, want)


def test_replay_matches_numpy_resampling():
    rng = np.random.default_rng(5)
    raster = np.full((30, 40), -1, dtype=np.int32)  # as the grid passes it
    cells = rng.choice(30 * 40, size=500, replace=False)
    raster.ravel()[cells] = np.arange(500)
    delta = rng.normal(0.0, 1.0, size=500)
    rec_flags = rng.integers(0, 8, size=500).astype(np.uint8)
    box, offset, origin = (3, 40, -2, 45), (0, -5), (1, -3)
    th = 0.3
    inv = (np.cos(th), np.sin(th), 2.7, -1.3)
    lo_b = rng.normal(0.0, 1.0, size=(50, 60))
    fl_b = rng.integers(0, 8, size=(50, 60)).astype(np.uint8)
    before = fl_b.copy()
    cells = TiledCells.from_dense(offset, lo_b, fl_b)  # the grid's cells, by tiles
    cells.allocate_boxes(box)
    raised = kernels.replay_record(cells.index, cells.lo, cells.fl, cells.t0, raster, delta, rec_flags, box, origin, inv,
                                   -2.0, 2.0)
    lo_a, fl_a = cells.dense()

    y0, y1, x0, x1 = box
    c, s, tx, ty = inv
    yd = (np.arange(y0, y1 + 1) + 0.5)[:, None]
    xd = (np.arange(x0, x1 + 1) + 0.5)[None, :]
    cols = np.clip(np.floor(c * xd - s * yd + tx).astype(np.int64) - origin[1], 0, raster.shape[1] - 1)
    rows = np.clip(np.floor(s * xd + c * yd + ty).astype(np.int64) - origin[0], 0, raster.shape[0] - 1)
    entry = raster[rows, cols]
    hit = entry >= 0
    sl = (slice(y0 - offset[0], y1 - offset[0] + 1), slice(x0 - offset[1], x1 - offset[1] + 1))
    lo, fl = lo_b[sl], fl_b[sl]
    lo[hit] = np.clip(lo[hit] + delta[entry[hit]], -2.0, 2.0)
    fl[hit] |= rec_flags[entry[hit]]
    fl[hit & ((fl & 4) != 0)] |= 2  # TRANSIENT implies WAS_FREE
    np.testing.assert_array_equal(lo_a, lo_b)
    np.testing.assert_array_equal(fl_a, fl_b)
    assert hit.any() and not hit.all()
    gained = fl_b & ~before
    assert raised.tolist() == [int(np.count_nonzero(gained & bit)) for bit in (1, 2, 4)] + [0]  # none unallocated


def test_distinct_cells_matches_unique_and_leaves_the_flags_as_they_were():
    rng = np.random.default_rng(7)
    flags = rng.integers(0, 8, size=500).astype(np.uint8)  # the grid's own bits, never the mark
    before = flags.copy()
    cells = rng.integers(0, 500, size=2000).astype(np.int64)
    at = kernels.distinct_cells(cells, cells, flags, np.uint8(128))  # flags addressed by the cell itself
    out = cells[at]
    assert sorted(out.tolist()) == np.unique(cells).tolist()
    first = {}
    for k, c in enumerate(cells.tolist()):
        first.setdefault(c, k)
    assert out.tolist() == sorted(first, key=first.get)  # first occurrences, in order
    assert np.array_equal(flags, before)
    none = np.empty(0, dtype=np.int64)
    assert kernels.distinct_cells(none, none, flags, np.uint8(128)).size == 0

