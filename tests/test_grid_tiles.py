"""The grid's cells by tiles (objectmap.slam.grid.tiles): the same cells as a dense window, stored sparsely."""

import numpy as np
import pytest

from objectmap.slam.grid.tiles import TILE, TiledCells


def _sparse_window(rng, shape=(150, 230)):
    lo = np.zeros(shape, dtype=np.int16)
    fl = np.zeros(shape, dtype=np.uint8)
    # Two patches far apart: most tiles of the window stay empty.
    lo[5:20, 7:40] = rng.integers(-900, 900, size=(15, 33))
    fl[5:20, 7:40] = rng.integers(1, 8, size=(15, 33))
    lo[120:140, 200:225] = rng.integers(-900, 900, size=(20, 25))
    fl[120:140, 200:225] = 1
    return lo, fl


def test_dense_round_trip_stores_only_the_tiles_written():
    rng = np.random.default_rng(3)
    lo, fl = _sparse_window(rng)
    cells = TiledCells.from_dense((-70, 35), lo, fl)  # an origin off the tile lattice
    back_lo, back_fl = cells.dense()
    assert np.array_equal(back_lo, lo) and np.array_equal(back_fl, fl)
    nty, ntx = cells.index.shape
    assert 2 <= cells.tiles <= 8 < nty * ntx
    yx, tlo, tfl = cells.to_arrays()
    again = TiledCells.from_tiles(cells.offset, cells.shape, yx, tlo, tfl)
    assert all(np.array_equal(a, b) for a, b in zip(again.dense(), (lo, fl)))


def test_addresses_read_the_cells_and_unwritten_tiles_read_unknown():
    rng = np.random.default_rng(4)
    lo, fl = _sparse_window(rng)
    oy, ox = -70, 35
    cells = TiledCells.from_dense((oy, ox), lo, fl)
    r = rng.integers(0, lo.shape[0], size=500)
    c = rng.integers(0, lo.shape[1], size=500)
    at = cells.addresses(r + oy, c + ox)
    assert np.array_equal(cells.lo_flat[at], lo[r, c]) and np.array_equal(cells.fl_flat[at], fl[r, c])
    # The grid's flat indices count in the window (row * w + col), so they address the same cells.
    fr, fc = np.divmod(r * lo.shape[1] + c, cells.shape[1])
    assert np.array_equal(cells.addresses(fr + oy, fc + ox), at)


def test_growing_the_window_moves_no_cell_and_writes_land_after_allocation():
    rng = np.random.default_rng(5)
    lo, fl = _sparse_window(rng)
    cells = TiledCells.from_dense((0, 0), lo, fl)
    cells.regrow((-130, -7), (lo.shape[0] + 300, lo.shape[1] + 100))
    big_lo, big_fl = cells.dense()
    assert np.array_equal(big_lo[130 : 130 + lo.shape[0], 7 : 7 + lo.shape[1]], lo)
    assert not big_fl[:130].any() and not big_fl[130 + lo.shape[0] :].any()
    cells.allocate_boxes((-100, -90, -5, 3))  # absolute, inclusive; two tiles across x = 0
    before = cells.tiles
    cells.allocate_cells(np.array([-95, -95]), np.array([0, 1]))  # already allocated
    assert cells.tiles == before
    at = cells.addresses(np.array([-100, -90]), np.array([-5, 3]))
    cells.fl_flat[at] = 7
    _, fl2 = cells.dense()
    assert fl2[30, 2] == 7 and fl2[40, 10] == 7 and np.count_nonzero(fl2) == np.count_nonzero(fl) + 2
    with pytest.raises(ValueError, match="must hold the old one"):
        cells.regrow((0, 0), (10, 10))


def test_paint_fills_what_is_not_stored():
    cells = TiledCells()
    cells.regrow((3, -200), (2 * TILE + 5, 3 * TILE))
    cells.allocate_boxes((10, 10, -150, -150))
    per_tile = np.full(cells.lo.shape, 9, dtype=np.uint8)
    img = cells.paint(per_tile, 205, np.uint8)
    assert img.shape == cells.shape
    assert set(np.unique(img).tolist()) == {9, 205}
    assert np.count_nonzero(img == 9) <= TILE * TILE and img[10 - 3, -150 + 200] == 9


def test_saved_tiles_that_do_not_fit_the_window_are_refused():
    cells = TiledCells.from_dense((0, 0), np.ones((10, 10), dtype=np.int16), np.ones((10, 10), dtype=np.uint8))
    yx, lo, fl = cells.to_arrays()
    with pytest.raises(ValueError, match="outside"):
        TiledCells.from_tiles((0, 0), (10, 10), yx + 5, lo, fl)
    with pytest.raises(ValueError, match="twice"):
        TiledCells.from_tiles((0, 0), (10, 10), np.vstack((yx, yx)), np.concatenate((lo, lo)), np.concatenate((fl, fl)))
    with pytest.raises(ValueError, match="one per tile"):
        TiledCells.from_tiles((0, 0), (10, 10), yx, lo[:0], fl[:0])


def test_a_replay_writes_only_inside_its_reach():
    # The tiles allocated before a replay come from reach_boxes; a replay with every tile allocated must write
    # nothing outside them, whatever the motion (rotations, sub-cell shifts, cells on tile edges).
    from objectmap.slam import kernels
    from objectmap.slam.grid.tiles import reach_boxes

    rng = np.random.default_rng(11)
    for trial in range(20):
        sy0, sx0 = int(rng.integers(-100, 100)), int(rng.integers(-100, 100))
        h, w = int(rng.integers(5, 140)), int(rng.integers(5, 140))
        raster = np.full((h + 2, w + 2), -1, dtype=np.int32)  # a border of -1, as the grid prepares it
        n = int(rng.integers(1, h * w))
        cells = rng.choice(h * w, size=n, replace=False)
        iy, ix = np.divmod(cells, w)
        raster[iy + 1, ix + 1] = np.arange(n)
        th = float(rng.choice([0.0, rng.normal(0.0, 0.2)]))
        shift = rng.normal(0.0, 30.0, size=2) if trial % 3 else np.round(rng.normal(0.0, 30.0, size=2))
        c, s = np.cos(th), np.sin(th)
        # T⁻¹ maps destination cell coordinates to source ones: p_src = R p + t.
        inv = (c, s, float(shift[0]), float(shift[1]))
        src = np.array([[sx0 + ix.min(), sy0 + iy.min()], [sx0 + ix.max() + 1, sy0 + iy.min()],
                        [sx0 + ix.min(), sy0 + iy.max() + 1], [sx0 + ix.max() + 1, sy0 + iy.max() + 1]], float)
        dst = (src - shift) @ np.array([[c, -s], [s, c]])  # T = (T⁻¹)⁻¹: Rᵀ (p − t)
        reach = reach_boxes(dst[None, :, 0], dst[None, :, 1])[0]
        lo_box = np.floor(dst.min(axis=0)).astype(int) - 2
        hi_box = np.ceil(dst.max(axis=0)).astype(int) + 2
        box = (int(lo_box[1]), int(hi_box[1]), int(lo_box[0]), int(hi_box[0]))
        full = TiledCells()
        full.regrow((box[0] - 3, box[2] - 3), (box[1] - box[0] + 7, box[3] - box[2] + 7))
        full.allocate_boxes(box)
        delta = np.ones(n, dtype=np.int16)
        flags = np.ones(n, dtype=np.uint8)
        raised = kernels.replay_record(full.index, full.lo, full.fl, full.t0, raster, delta, flags, box,
                                       (sy0 - 1, sx0 - 1), inv, -1000, 1000)
        _, written = full.dense()
        rows, cols = np.nonzero(written)
        rows, cols = rows + full.offset[0], cols + full.offset[1]
        assert raised[3] == 0 and len(rows)
        assert (rows >= reach[0]).all() and (rows <= reach[1]).all()
        assert (cols >= reach[2]).all() and (cols <= reach[3]).all()


def test_an_address_outside_the_window_is_an_error_not_a_stray_read():
    cells = TiledCells.from_dense((0, 0), np.ones((10, 10), dtype=np.int16), np.ones((10, 10), dtype=np.uint8))
    with pytest.raises(IndexError, match="outside the grid's window"):
        cells.addresses(np.array([0, 500]), np.array([0, 0]))
