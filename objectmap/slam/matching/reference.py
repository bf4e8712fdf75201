"""The reference a scan is matched against: thinned points with normals, and the likelihood-field pyramid."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from objectmap.slam import kernels

MAX_GRID_CELLS = 64_000_000
"""Refuse to rasterise references whose bounding box would need more cells
(e.g. 200 m × 200 m at 2.5 cm): that is a caller passing a whole map."""

_QUANT = 255  # likelihood tables are uint8: 4× less memory and cache than float32
_FIELD_CUTOFF_SIGMAS = 3.0  # beyond 3σ the field is 0 (exp(−4.5) ≈ 1 %)
_NORMAL_NEIGHBOURS = 8  # PCA over the nearest 8 reference points …
_NORMAL_RADIUS_M = 1.0  # … within 1 m: far walls are sampled sparsely, not curved
_PLANAR_EIGEN_RATIO = 0.15  # λ_min/λ_max below this: the neighbourhood is a line
_FILL_MAX_HALF_M = 0.5  # the field is filled along a wall at most this far from a return (a 1 m gap)

_TOP_BLOCKS_PER_AXIS = 4  # the branch-and-bound starts from ≤ 4×4 blocks per rotation
_TILE = 64  # cells per side of the tiles the pyramid skips when they can only hold zeros


# ------------------------------------------------------------- utilities
def _as_points(points, what: str) -> np.ndarray:
    a = np.asarray(points, dtype=np.float64)
    if a.size == 0:
        return np.empty((0, 2))
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{what} must be an (N, 2) array of x, y in metres, got shape {a.shape}")
    if not np.isfinite(a).all():
        bad = int((~np.isfinite(a).all(axis=1)).sum())
        raise ValueError(f"{what} has {bad} row(s) with NaN or infinite coordinates")
    return a


def _positive(value: float, what: str) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{what} must be a positive number, got {value!r}")
    return value


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied ``voxel_m`` square: the centroid of the points in it.

    Thinning equalises the weight of near walls (dense returns) and far ones
    (sparse), and bounds the cost of matching. Output is ordered by voxel."""
    pts = _as_points(points, "points")
    voxel_m = _positive(voxel_m, "voxel_m")
    if len(pts) == 0:
        return pts
    keys = np.floor(pts / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span_y = int(keys[:, 1].max()) + 1
    if (int(keys[:, 0].max()) + 1) * span_y < 2**62:
        _, inverse, counts = np.unique(keys[:, 0] * span_y + keys[:, 1], return_inverse=True, return_counts=True)
    else:  # absurdly wide spans: slower row-wise unique, no overflow
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.empty((len(counts), 2))
    out[:, 0] = np.bincount(inverse, weights=pts[:, 0], minlength=len(counts)) / counts
    out[:, 1] = np.bincount(inverse, weights=pts[:, 1], minlength=len(counts)) / counts
    return out


def _estimate_normals(points: np.ndarray, tree: cKDTree, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normals and a 'lies on a line' flag from PCA of each point's
    neighbours, and the distances to the two nearest of them (inf beyond
    ``radius``), which the field's fill along walls needs too.

    For the 2×2 neighbourhood covariance ``C`` the principal axis is at angle
    ``φ = ½ atan2(2 c_xy, c_xx − c_yy)``; the normal is perpendicular to it.
    The eigenvalues ``½ (tr C ± √((c_xx − c_yy)² + 4 c_xy²))`` say how line-like
    the neighbourhood is: corners and clutter are not, and get point-to-point
    residuals instead."""
    m = len(points)
    k = min(_NORMAL_NEIGHBOURS, m)
    dist, idx = tree.query(points, k=k, distance_upper_bound=radius)
    dist, idx = dist.reshape(m, k), idx.reshape(m, k)
    w = np.isfinite(dist).astype(np.float64)
    nb = points[np.where(idx < m, idx, 0)]  # (M, k, 2)
    cnt = w.sum(axis=1)
    mean = (nb * w[..., None]).sum(axis=1) / cnt[:, None]
    c = (nb - mean[:, None, :]) * w[..., None]
    cxx = (c[..., 0] ** 2).sum(axis=1) / cnt
    cyy = (c[..., 1] ** 2).sum(axis=1) / cnt
    cxy = (c[..., 0] * c[..., 1]).sum(axis=1) / cnt
    phi = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    normals = np.column_stack((-np.sin(phi), np.cos(phi)))
    half_tr = 0.5 * (cxx + cyy)
    root = np.sqrt((0.5 * (cxx - cyy)) ** 2 + cxy**2)
    lam_max, lam_min = half_tr + root, half_tr - root
    planar = (cnt >= 4) & (lam_max > 0) & (lam_min <= _PLANAR_EIGEN_RATIO * lam_max)
    spacing = dist[:, 1:3] if k >= 3 else np.full((m, 2), np.inf)
    return normals, planar, spacing


# ------------------------------------------------------------- references
class ReferenceMap:
    """A reference prepared once and matched many times: the thinned points,
    a KD-tree over them and their normals. Read-only after construction."""

    def __init__(self, points: np.ndarray, voxel_m: float) -> None:
        pts = voxel_downsample(points, voxel_m)
        pts.flags.writeable = False
        self.voxel_m = float(voxel_m)
        self.points = pts
        self.tree = cKDTree(pts) if len(pts) else None
        if len(pts):
            normals, planar, spacing = _estimate_normals(pts, self.tree, max(_NORMAL_RADIUS_M, 4.0 * voxel_m))
        else:
            normals, planar, spacing = np.empty((0, 2)), np.empty(0, dtype=bool), np.empty((0, 2))
        normals.flags.writeable = False
        planar.flags.writeable = False
        self.normals = normals
        self.planar = planar
        self._spacing = spacing  # distances to the two nearest neighbours (for the field's fill)

    @property
    def size(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.size} points, voxel {self.voxel_m} m)"


def _block_max(flat: np.ndarray, shape: tuple[int, int], count: int, stride: int = 1,
               active: np.ndarray | None = None) -> np.ndarray:
    """``out(c) = max over i, j < count of t(c + stride·(i, j))`` for a flat
    raster ``t`` of ``shape`` (plus its trailing zero cell); cells beyond the
    raster count as zero. With ``stride = 1`` this is the max over the
    ``count × count`` block starting at ``c``.

    ``active`` (:data:`_TILE`-cell tiles, from :func:`_reach_tiles`) marks
    the tiles of the result that can be non-zero; the rest are left the
    zeros they are allocated as. Without it every tile is computed."""
    sy, sx = shape
    if active is None:
        active = np.ones((-(-sy // _TILE), -(-sx // _TILE)), dtype=np.bool_)
    res = np.zeros(sy * sx + 1, dtype=np.uint8)
    if sy and sx:
        kernels.block_max_tiles(flat, sy, sx, count, stride, active, _TILE, res)
    res.flags.writeable = False
    return res


def _point_tiles(rel: np.ndarray, radius: int, shape: tuple[int, int]) -> np.ndarray:
    """The :data:`_TILE`-cell tiles that the stamps of points at ``rel``
    (in cells) reach: a patch of ``2·radius + 1`` cells around each point's cell."""
    sy, sx = shape
    active = np.zeros((-(-sy // _TILE), -(-sx // _TILE)), dtype=np.bool_)
    if len(rel) == 0:
        return active
    cell = np.floor(rel).astype(np.int64)
    lo = np.clip((cell - radius) // _TILE, 0, None)
    hi = np.minimum((cell + radius) // _TILE, [active.shape[1] - 1, active.shape[0] - 1])
    for dy in range(int((hi[:, 1] - lo[:, 1]).max()) + 1):
        ty = np.minimum(lo[:, 1] + dy, hi[:, 1])
        for dx in range(int((hi[:, 0] - lo[:, 0]).max()) + 1):
            active[ty, np.minimum(lo[:, 0] + dx, hi[:, 0])] = True
    return active


def _reach_tiles(active: np.ndarray, reach: int) -> np.ndarray:
    """The tiles whose block maximum reaches a tile of ``active`` (the block at
    ``c`` spans ``c … c + reach`` cells on each axis)."""
    k = -(-reach // _TILE)
    out = active.copy()
    for i in range(1, k + 1):
        out[:-i, :] |= active[i:, :]
    rows = out.copy()
    for i in range(1, k + 1):
        out[:, :-i] |= rows[:, i:]
    return out


def _fill_along_walls(points: np.ndarray, normals: np.ndarray, planar: np.ndarray, spacing: np.ndarray, step_m: float) -> np.ndarray:
    """Points every ``step_m`` along each line-like reference point's wall,
    half-way to its neighbours (at most :data:`_FILL_MAX_HALF_M`).

    A far wall is sampled a beam spacing apart (1° at 30 m: 0.5 m), and a
    field stamped from its returns alone is a row of dots a few centimetres
    wide: a scan point on the wall between two of them scores nothing, even
    at the true pose, and an outdoor scan of far returns never reaches the
    search's floor. Filling along the wall (never across it) keeps the
    field as sharp as before in the direction that locates the scan."""
    idx = np.flatnonzero(planar)
    if len(idx) == 0 or len(points) < 3:
        return np.empty((0, 2))
    d = spacing[idx]  # nearest and second-nearest neighbour
    half = np.minimum(np.minimum(0.5 * d[:, 1], d[:, 0]), _FILL_MAX_HALF_M)
    keep = np.isfinite(half) & (half > step_m)
    idx, half = idx[keep], half[keep]
    if len(idx) == 0:
        return np.empty((0, 2))
    n = np.ceil(half / step_m).astype(np.int64)  # sub-points per side
    owner = np.repeat(np.arange(len(idx)), 2 * n)
    start = np.repeat(np.cumsum(2 * n) - 2 * n, 2 * n)
    k = np.arange(len(owner)) - start  # 0 .. 2n-1 within each owner
    nn = n[owner]
    offset = np.where(k < nn, -(k + 1), k - nn + 1) * (half[owner] / nn)
    tangent = np.column_stack((normals[idx, 1], -normals[idx, 0]))
    return points[idx][owner] + tangent[owner] * offset[:, None]


def _top_level(span_cells: int, coarse_cells: int) -> int:
    """The pyramid level whose blocks tile a ``span_cells`` window in at most
    :data:`_TOP_BLOCKS_PER_AXIS` per axis (never below the coarse level 1)."""
    level = 1
    while math.ceil(span_cells / (coarse_cells << (level - 1))) > _TOP_BLOCKS_PER_AXIS:
        level += 1
    return level


class CorrelativeReference(ReferenceMap):
    """A :class:`ReferenceMap` plus the likelihood-field pyramid of the
    correlative search.

    Level 0 is the field ``L`` at ``fine_resolution_m``; level 1 holds, at every
    fine cell ``c``, the maximum of ``L`` over the ``s × s`` block starting at
    ``c`` (``s`` = coarse / fine resolution); each further level doubles the
    block (``L_2b(c) = max(L_b(c), L_b(c + b·e_x), L_b(c + b·e_y), L_b(c + b·(1,1)))``).
    Tables stay at fine resolution so that a block of translations starting
    at any fine offset has an exact bound. Levels above 1 are built the first
    time a search window needs them, then kept.

    The raster is the reference's bounding box plus a zero rim wide enough
    that, for windows up to ``fast_window_m``, every scan point either stays
    on the raster at all offsets or misses the field at all of them — so the
    search needs no bounds checks. Wider windows clip indices instead.
    """

    def __init__(
        self,
        points: np.ndarray,
        voxel_m: float,
        fine_resolution_m: float,
        coarse_resolution_m: float,
        sigma_m: float,
        fast_window_m: float,
    ) -> None:
        super().__init__(points, voxel_m)
        self.resolution_m = float(fine_resolution_m)
        self.sigma_m = float(sigma_m)
        self.coarse_cells = max(1, round(coarse_resolution_m / fine_resolution_m))
        self.shape = (0, 0)
        self.origin = np.zeros(2)
        self._tables: list[np.ndarray] = []
        self._tiles: list[np.ndarray] = []
        self._blocks: list[int] = []
        w = math.ceil(fast_window_m / self.resolution_m - 1e-9)
        top = self.coarse_cells << (_top_level(2 * w + 1, self.coarse_cells) - 1)
        self.pad_cells = 2 * w + top + 1
        if self.size == 0:
            return
        # The field is drawn from the reference thinned at the fine resolution
        # (not the coarser matching voxel) so its ridges follow the walls.
        field_pts = voxel_downsample(points, min(voxel_m, fine_resolution_m))
        gaps = _fill_along_walls(self.points, self.normals, self.planar, self._spacing, fine_resolution_m)
        if len(gaps):
            field_pts = np.concatenate((field_pts, gaps))
        res = self.resolution_m
        cutoff = _FIELD_CUTOFF_SIGMAS * self.sigma_m
        self._radius = math.ceil(cutoff / res + 0.5)  # cells whose centre can lie within the cutoff
        margin = self._radius + self.coarse_cells + 2 + self.pad_cells
        lo = np.floor(field_pts.min(axis=0) / res) - margin
        hi = np.floor(field_pts.max(axis=0) / res) + margin + 1
        sx, sy = int(hi[0] - lo[0]), int(hi[1] - lo[1])
        if sx * sy > MAX_GRID_CELLS:
            raise ValueError(
                f"reference spans {sx * res:.0f} m × {sy * res:.0f} m, {sx * sy:,} cells at "
                f"fine_resolution_m={res}; more than {MAX_GRID_CELLS:,}: pass a local map, not a whole map"
            )
        self.origin = lo * res
        self.shape = (sy, sx)
        fine, tiles = self._stamp(field_pts, cutoff)
        tiles1 = _reach_tiles(tiles, self.coarse_cells - 1)
        self._tables = [fine, _block_max(fine, self.shape, self.coarse_cells, active=tiles1)]
        self._tiles = [tiles, tiles1]  # where each table can be non-zero
        self._blocks = [1, self.coarse_cells]

    def _stamp(self, pts: np.ndarray, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
        """Rasterise ``L(c) = max over points of exp(−d²/2σ²)``, ``d`` the distance
        from the point to the centre of cell ``c``.

        The Gaussian factorises, ``exp(−(d_x² + d_y²)/2σ²) = g(d_x) g(d_y)``, so
        each point's stamp is the outer product of two short vectors (cut off
        at 3σ per axis), written by a compiled scatter-max
        (:func:`objectmap.slam.kernels.stamp_max`). Each point writes only
        its own neighbourhood at its exact sub-cell position, so this is O(M);
        a distance transform of the rasterised points would be O(area) and
        snap every point to its cell's centre. Also the tiles the stamps reach."""
        res, (sy, sx) = self.resolution_m, self.shape
        table = np.zeros(sx * sy + 1, dtype=np.uint8)  # + one never-written zero cell
        rel = np.ascontiguousarray((pts - self.origin) / res, dtype=np.float32)  # in cells
        scale = -0.5 * (res / self.sigma_m) ** 2
        kernels.stamp_max(table, rel, self._radius, sx, scale, cutoff / res, float(_QUANT))
        table.flags.writeable = False
        return table, _point_tiles(rel, self._radius, self.shape)

    def table(self, level: int) -> tuple[np.ndarray, int]:
        """The flat uint8 table of pyramid ``level`` and its block size in cells."""
        while len(self._tables) <= level:
            b = self._blocks[-1]
            # max over a 2b block = max over the 2×2 b-blocks at offsets {0, b}²
            tiles = _reach_tiles(self._tiles[-1], b)
            self._tables.append(_block_max(self._tables[-1], self.shape, 2, stride=b, active=tiles))
            self._tiles.append(tiles)
            self._blocks.append(2 * b)
        return self._tables[level], self._blocks[level]

    def block(self, level: int) -> int:
        """Block size (fine cells per side) of pyramid ``level``."""
        return 1 if level == 0 else self.coarse_cells << (level - 1)

    def likelihood(self, points_world: np.ndarray) -> np.ndarray:
        """The fine likelihood field ``L`` (in [0, 1]) at world-frame points."""
        pts = _as_points(points_world, "points_world")
        if self.size == 0:
            return np.zeros(len(pts))
        sy, sx = self.shape
        c = np.floor((pts - self.origin) / self.resolution_m).astype(np.int64)
        inside = (c[:, 0] >= 0) & (c[:, 0] < sx) & (c[:, 1] >= 0) & (c[:, 1] < sy)
        flat = np.where(inside, c[:, 1] * sx + c[:, 0], sx * sy)
        return self._tables[0][flat] / _QUANT
