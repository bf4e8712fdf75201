"""The correlative matcher: branch-and-bound over the likelihood-field pyramid, then ICP refinement."""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np

from objectmap.config import MatcherConfig
from objectmap.slam import kernels
from objectmap.slam.matching.reference import (
    _QUANT,
    CorrelativeReference,
    ReferenceMap,
    _as_points,
    _top_level,
    voxel_downsample,
)
from objectmap.slam.matching.refine import _Fit, _MatcherBase, _Window
from objectmap.slam.matching.result import CorrelativeSearch, MatchResult
from objectmap.types import Pose, wrap_angle

# A pose whose likelihood-field score is below this fraction of a perfect fit
# (every point on a wall) is never a match: min_score needs far more.
_SEARCH_FLOOR_FRACTION = 0.15

_BNB_BATCH = 24  # nodes expanded per branch-and-bound round at least (vectorisation vs. waste) …
_BNB_POOL_SHARE = 8  # … and at least 1/8 of the open nodes: wide windows open thousands, and per-round overhead dominates
# (an ACES scan's 2.5 m × 45° window: 1.4 s at 24 nodes per round, about 0.5 s with the pool share)
_RUNNER_UP_TEMPERATURE = 0.02  # a mode explaining 2 % fewer points weighs e⁻¹ as much
_MAX_RUNNER_UP_WEIGHT_LOG = 7.0  # modes weighing < e⁻⁷ are not searched for


class CorrelativeMatcher(_MatcherBase):
    """Multi-resolution correlative search (exact branch and bound over the
    likelihood-field pyramid) refined by point-to-line ICP."""

    name: ClassVar[str] = "correlative"

    def __init__(self, cfg: MatcherConfig | None = None) -> None:
        super().__init__(cfg)
        c = self.cfg
        if c.coarse_resolution_m < c.fine_resolution_m:
            raise ValueError(
                f"coarse_resolution_m ({c.coarse_resolution_m}) must not be finer than "
                f"fine_resolution_m ({c.fine_resolution_m})"
            )
        # The field is as wide as the range noise, but at least a cell, so the
        # score surface is smooth from one cell to the next.
        self.field_sigma_m = max(c.point_sigma_m, c.fine_resolution_m)

    def prepare(self, points: np.ndarray) -> CorrelativeReference:
        c = self.cfg
        return CorrelativeReference(
            _as_points(points, "reference points"),
            c.voxel_m,
            c.fine_resolution_m,
            c.coarse_resolution_m,
            self.field_sigma_m,
            c.search_xy_m,
        )

    def match(
        self,
        points: np.ndarray,
        reference: ReferenceMap,
        initial: Pose,
        *,
        search_xy_m: float | None = None,
        search_theta_deg: float | None = None,
        max_nodes: int | None = None,
        max_search_points: int | None = None,
    ) -> MatchResult:
        window = self._window(search_xy_m, search_theta_deg)
        ref = _require_grid(reference)
        pts, failed = self._precheck(points, ref, initial, window)
        if failed is not None:
            return failed
        # A wide window costs nodes × points table lookups; an even subsample
        # finds the same basin, and the refinement below uses every point.
        stride = 1 if max_search_points is None else max(1, math.ceil(len(pts) / max_search_points))
        found = self._search(pts[::stride], ref, initial, window, max_nodes)
        if found is None:
            reason = f"no pose in the search window puts {_SEARCH_FLOOR_FRACTION:.0%} of the scan on the map"
            return MatchResult(initial, np.linalg.inv(window.prior_information()), 0.0, False, 0, reason)
        edge = _on_window_edge(found, initial, window, ref.resolution_m, math.radians(self.cfg.angle_step_deg))
        result = self._refine(pts, ref, initial, window, found)
        return dataclasses.replace(result, window_edge=tuple(bool(e) for e in edge))

    def _refine(
        self, pts: np.ndarray, ref: CorrelativeReference, initial: Pose, window: _Window, found: CorrelativeSearch
    ) -> MatchResult:
        spread = _mixture_spread(found)
        # The discrete optimum is within a cell and half a rotation step of the
        # answer, so ICP starts at the tightest gate: only points beyond
        # ~25 m (where half a 0.5° step moves them by the gate) pair late.
        fit = self._icp(ref, pts, found.pose, initial, window, self.gate_floor_m)
        refined = self._verdict(ref, pts, fit, window, spread)
        # ICP may slide into another basin along a weakly constrained
        # direction: then return the discrete optimum it started from. "Worse"
        # is judged on the likelihood field (smooth, what the search
        # maximised) with a margin for its cell quantisation, not on the
        # inlier count, which a slightly wrong pose can win by grazing walls
        # the reference never saw.
        def field(pose: Pose) -> float:
            return float(ref.likelihood(pose.transform(pts)).sum())

        if field(refined.pose) < field(found.pose) - _RUNNER_UP_TEMPERATURE * len(pts):
            start = found.pose.as_array()
            pairs = self._pair(ref, pts, start, max(self.gate_floor_m, self.inlier_m + ref.voxel_m))
            fit = _Fit(start, self._information(ref, pairs, self.gate_floor_m), fit.iterations, pairs)
            return self._verdict(ref, pts, fit, window, spread)
        return refined

    def search(
        self,
        points: np.ndarray,
        reference: ReferenceMap,
        initial: Pose,
        *,
        search_xy_m: float | None = None,
        search_theta_deg: float | None = None,
    ) -> CorrelativeSearch:
        """The discrete correlative optimum alone (no refinement, no verdict)."""
        window = self._window(search_xy_m, search_theta_deg)
        ref = _require_grid(reference)
        pts = voxel_downsample(_as_points(points, "scan points"), self.cfg.voxel_m)
        found = self._search(pts, ref, initial, window) if len(pts) and ref.size else None
        return found if found is not None else CorrelativeSearch(initial, 0.0, None, 0.0, len(pts), 0)

    def _search(
        self, pts: np.ndarray, ref: CorrelativeReference, initial: Pose, window: _Window, max_nodes: int | None = None
    ) -> CorrelativeSearch | None:
        res = ref.resolution_m
        step = math.radians(self.cfg.angle_step_deg)
        n_rot = math.floor(window.theta_rad / step + 1e-9)
        angles = initial.theta + step * np.arange(-n_rot, n_rot + 1)
        w_cells = math.ceil(window.xy_m / res - 1e-9)
        level = _top_level(2 * w_cells + 1, ref.coarse_cells)
        ref.table(level)  # builds the pyramid up to the top level once

        # Cell of every point at every rotation, at the guessed translation;
        # translating by whole cells then just adds to these indices.
        c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
        wx = c * pts[:, 0] - s * pts[:, 1] + initial.x
        wy = s * pts[:, 0] + c * pts[:, 1] + initial.y
        scorer = _Scorer(ref, wx, wy, w_cells, ref.block(level))

        starts = np.arange(-w_cells, w_cells + 1, ref.block(level))
        top = tuple(a.ravel() for a in np.meshgrid(np.arange(len(angles)), starts, starts, indexing="ij"))
        top_bound = scorer(level, *top).astype(np.float64)
        n = len(pts)
        # Only poses that put a fair share of the scan on walls are worth
        # finding: the floor prunes a hopeless window (nothing matches) at
        # the coarse levels instead of exploring all of it.
        floor = _SEARCH_FLOOR_FRACTION * n * _QUANT
        budget = self.cfg.max_search_nodes if max_nodes is None else max_nodes
        best, best_score = _branch_and_bound(scorer, level, top, top_bound, w_cells, floor, None, budget)
        if best is None:
            return None

        # Runner-up: the best pose outside the peak (±2°, ±2 coarse cells),
        # searched only down to where its mixture weight would be negligible.
        zone = (
            best,
            max(1, math.ceil(math.radians(2.0) / step - 1e-9)),
            max(2, math.ceil(2.0 * self.cfg.coarse_resolution_m / res - 1e-9)),
        )
        floor_score = best_score - _MAX_RUNNER_UP_WEIGHT_LOG * _RUNNER_UP_TEMPERATURE * n * _QUANT
        second, second_score = _branch_and_bound(
            scorer, level, top, top_bound, w_cells, floor_score, zone, scorer.nodes + budget // 4
        )

        def pose_of(node: tuple[int, int, int]) -> Pose:
            r, dx, dy = node
            return Pose(initial.x + dx * res, initial.y + dy * res, float(wrap_angle(angles[r])))

        runner = None if second is None else pose_of(second)
        return CorrelativeSearch(
            pose_of(best), best_score / _QUANT, runner, second_score / _QUANT if runner else 0.0, n, scorer.nodes
        )


def _on_window_edge(found: CorrelativeSearch, initial: Pose, window: _Window, res: float, step: float) -> np.ndarray:
    """Per axis (x, y, θ): did the search's optimum land within a cell (or a
    rotation step) of its window's border? Then the score may still have been
    rising towards the outside."""
    d = found.pose.as_array() - initial.as_array()
    d[2] = float(wrap_angle(d[2]))
    limit = np.array([window.xy_m - 1.5 * res, window.xy_m - 1.5 * res, window.theta_rad - 1.5 * step])
    return np.abs(d) >= limit


def _require_grid(reference: ReferenceMap) -> CorrelativeReference:
    if not isinstance(reference, CorrelativeReference):
        raise TypeError(
            f"the correlative matcher needs a reference from CorrelativeMatcher.prepare(), got {reference!r}"
        )
    return reference


def _mixture_spread(found: CorrelativeSearch) -> np.ndarray | None:
    """``ω(1 − ω) ΔΔᵀ``: the covariance a two-mode mixture adds to its first
    mode, with the runner-up's weight ``ω = 1 / (1 + e^{(S₁ − S₂)/T})`` and
    ``T`` = 2 % of the points."""
    if found.runner_up is None:
        return None
    temp = _RUNNER_UP_TEMPERATURE * found.num_points
    omega = 1.0 / (1.0 + math.exp(min(700.0, (found.score - found.runner_up_score) / temp)))
    delta = found.runner_up.as_array() - found.pose.as_array()
    delta[2] = float(wrap_angle(delta[2]))
    return omega * (1.0 - omega) * np.outer(delta, delta)


class _Scorer:
    """Sums a pyramid level's table over the scan points for batches of nodes
    ``(rotation, dx, dy)`` (dx, dy: translation in fine cells from the guess)."""

    def __init__(self, ref: CorrelativeReference, wx: np.ndarray, wy: np.ndarray, w_cells: int, top_block: int) -> None:
        self.ref = ref
        self.sy, self.sx = sy, sx = ref.shape
        self.nodes = 0
        self.n_pts = wx.shape[1]
        reach = w_cells + top_block + 1  # beyond this a point misses the raster at every offset
        bx = np.clip(np.floor((wx - ref.origin[0]) / ref.resolution_m), -reach, sx + reach).astype(np.int32)
        by = np.clip(np.floor((wy - ref.origin[1]) / ref.resolution_m), -reach, sy + reach).astype(np.int32)
        self.fast = 2 * w_cells + top_block + 1 <= ref.pad_cells
        if self.fast:
            # The zero rim is wide enough that a point either stays on the
            # raster at every offset or reads zero at every offset and every
            # level; the latter are parked on a zero corner of the rim.
            on = (bx >= w_cells) & (bx < sx - w_cells - top_block) & (by >= w_cells) & (by < sy - w_cells - top_block)
            self.flat0 = np.where(on, by * sx + bx, w_cells * sx + w_cells).astype(np.int32)
        else:
            self.bx, self.by = bx, by

    def __call__(self, level: int, rot: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        table, _ = self.ref.table(level)
        self.nodes += len(rot)
        rot = np.ascontiguousarray(rot, dtype=np.int64)
        dx = np.ascontiguousarray(dx, dtype=np.int64)
        dy = np.ascontiguousarray(dy, dtype=np.int64)
        if self.fast:
            return kernels.score_fast(table, self.flat0, rot, dx, dy, self.sx)
        # Clipping onto the raster's rim is exact on levels 0–1 (the rim
        # is zero) and still an upper bound above (a block reaching in
        # from outside sees a subset of what the rim cell's block sees).
        return kernels.score_clipped(table, self.bx, self.by, rot, dx, dy, self.sx, self.sy)


def _in_zone(nodes: np.ndarray, size: int, zone: tuple[tuple[int, int, int], int, int] | None) -> np.ndarray:
    """Nodes (rows of :func:`_branch_and_bound`'s open-node table) whose whole block lies inside the excluded zone."""
    _, R, _, X, Y = range(5)  # columns of the open-node table
    if zone is None:
        return np.zeros(len(nodes), dtype=bool)
    (zr, zx, zy), rr, rt = zone
    x, y = nodes[:, X], nodes[:, Y]
    return (
        (np.abs(nodes[:, R] - zr) <= rr)
        & (x >= zx - rt) & (x + size - 1 <= zx + rt)
        & (y >= zy - rt) & (y + size - 1 <= zy + rt)
    )  # fmt: skip


def _child_offsets(ref: CorrelativeReference, top_level: int) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Children of a level-l block: the level-(l−1) blocks at these (x, y) offsets, by l."""
    offsets = {}
    for level in range(1, top_level + 1):
        child = ref.block(level - 1)
        o = np.arange(ref.block(level) // child) * child
        offsets[level] = (np.tile(o, len(o)), np.repeat(o, len(o)))
    return offsets


def _branch_and_bound(
    scorer: _Scorer,
    top_level: int,
    top: tuple[np.ndarray, np.ndarray, np.ndarray],
    top_bound: np.ndarray,
    w_cells: int,
    floor_score: float,
    zone: tuple[tuple[int, int, int], int, int] | None,
    max_nodes: int | None = None,
) -> tuple[tuple[int, int, int] | None, float]:
    """Best-first branch and bound over (rotation, translation block) nodes.

    A node's bound (its level's table summed over the points) is ≥ the exact
    score of every fine translation in its block, so once the best exact
    score found beats every open bound it is the optimum of the whole window.
    Nodes are expanded a batch at a time (the best :data:`_BNB_BATCH` bounds,
    or the best 1/:data:`_BNB_POOL_SHARE` of the open nodes when that is more)
    to keep the work in numpy. With ``zone = ((r, x, y), r_radius, xy_radius)``
    poses inside that box are excluded (the runner-up search). Only scores
    above ``floor_score`` count; returns (None, floor_score) if none does."""
    ref = scorer.ref
    B, R, L, X, Y = range(5)  # columns of the open-node table

    offsets = _child_offsets(ref, top_level)
    rot, dx, dy = top
    pool = np.column_stack((top_bound.astype(np.int64), rot, np.full(len(rot), top_level), dx, dy)).astype(np.int64)
    pool = pool[(pool[:, B] > floor_score) & ~_in_zone(pool, ref.block(top_level), zone)]
    best, best_score = None, floor_score
    while len(pool) and pool[:, B].max() > best_score:
        if max_nodes is not None and scorer.nodes >= max_nodes and best is not None:
            # Out of budget (a featureless or aliased window): the best leaf so
            # far stands. The count, not the clock, decides, so every machine
            # gives the same answer.
            break
        batch = max(_BNB_BATCH, len(pool) // _BNB_POOL_SHARE)
        if len(pool) > batch:
            take = np.zeros(len(pool), dtype=bool)
            take[np.argpartition(-pool[:, B], batch - 1)[:batch]] = True
            picked, pool = pool[take], pool[~take]
        else:
            picked, pool = pool, pool[:0]
        grown = [pool]
        for level in range(top_level, 0, -1):
            sel = picked[picked[:, L] == level]
            if not len(sel):
                continue
            ox, oy = offsets[level]
            cr = np.repeat(sel[:, R], len(ox))
            cx = (sel[:, X, None] + ox).ravel()
            cy = (sel[:, Y, None] + oy).ravel()
            inside = (cx <= w_cells) & (cy <= w_cells)  # blocks start at −w_cells and tile upwards
            cr, cx, cy = cr[inside], cx[inside], cy[inside]
            score = scorer(level - 1, cr, cx, cy)
            if level == 1:  # children are leaves: exact scores
                if zone is not None:
                    (zr, zx, zy), rr, rt = zone
                    outside = (np.abs(cr - zr) > rr) | (np.abs(cx - zx) > rt) | (np.abs(cy - zy) > rt)
                    score = np.where(outside, score, np.iinfo(np.int64).min)
                i = int(np.argmax(score))
                if score[i] > best_score:
                    best, best_score = (int(cr[i]), int(cx[i]), int(cy[i])), float(score[i])
            else:
                kids = np.column_stack((score, cr, np.full(len(cr), level - 1), cx, cy))
                grown.append(kids[(score > best_score) & ~_in_zone(kids, ref.block(level - 1), zone)])
        pool = np.concatenate(grown)
        pool = pool[pool[:, B] > best_score]
    return best, best_score
