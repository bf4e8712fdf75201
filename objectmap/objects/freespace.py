"""Free space seen by the current scan, to test old shape-model points
(Modayil & Kuipers, §Image Description: a model snapshot is *incompatible*
when the current scan observes free space where its points were)."""

from __future__ import annotations

import math

import numpy as np

from objectmap.geometry import as_points
from objectmap.types import LocalizedScan

class FreeSpace:
    """How far each beam of one scan saw empty space, to test old points.

    A model point p is *seen through* when every current beam passing within
    a margin m of it, laterally, travelled more than m beyond it: then the
    space around p is now observed empty and p cannot still be there. Beams
    that hit something in front of p (the object's near side, an occluder)
    leave it unknown, so the far side of an object is never contradicted by
    a view of its near side. Demanding the whole ±m fan (and at least the two
    beams bracketing p's bearing) makes the test tolerant of beams grazing a
    silhouette and, with m ≥ ε, of the misalignments d_D already forgives.

    Valid beams are free up to their range, no-return beams up to
    ``no_return_free_m`` (or the sensor's max range, if smaller), invalid
    ones not at all. The fan minimum is a range-minimum query answered by a
    sparse table (min over power-of-two windows), built once per scan;
    360° scans wrap around.
    """

    def __init__(self, scan: LocalizedScan, no_return_free_m: float = 8.0) -> None:
        s = scan.scan
        if s.num_beams == 0:
            raise ValueError("FreeSpace: the scan has no beams")
        angles = np.asarray(s.angles, dtype=np.float64)
        order = np.argsort(angles, kind="stable")
        angles = angles[order]
        free = np.where(s.valid, s.ranges, np.where(s.no_return, min(s.max_range, no_return_free_m), -np.inf))
        free = np.nan_to_num(free[order], nan=-np.inf)
        self.pose = scan.pose
        self._a0 = float(angles[0])
        rel = angles - self._a0
        step = float(np.median(np.diff(rel))) if len(rel) > 1 else 2.0 * math.pi
        circular = rel[-1] + 1.5 * step >= 2.0 * math.pi
        pad = free if circular else np.full_like(free, -np.inf)
        self._rel = np.concatenate((rel - 2.0 * math.pi, rel, rel + 2.0 * math.pi))
        ext = np.concatenate((pad, free, pad))
        levels = [ext]
        width = 1
        while 2 * width <= len(ext):
            prev = levels[-1]
            nxt = np.full_like(prev, np.inf)
            nxt[: len(prev) - width] = np.minimum(prev[: len(prev) - width], prev[width:])
            levels.append(nxt)
            width *= 2
        self._table = np.stack(levels)

    def _fan_min(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        length = hi - lo + 1
        k = np.floor(np.log2(length)).astype(np.int64)
        return np.minimum(self._table[k, lo], self._table[k, hi - (1 << k) + 1])

    def seen_through(self, points: np.ndarray, margin_m: float | np.ndarray) -> np.ndarray:
        """Boolean per map-frame point: the current scan sees through it.

        `margin_m` (a scalar or one per point) is the tolerance both across
        and along the beams: ε, widened by the pose uncertainty when known.
        """
        pts = as_points(points, "points")
        if len(pts) == 0:
            return np.zeros(0, dtype=bool)
        margin = np.broadcast_to(np.asarray(margin_m, dtype=np.float64), (len(pts),))
        local = self.pose.inverse().transform(pts)
        rho = np.hypot(local[:, 0], local[:, 1])
        rel = (np.arctan2(local[:, 1], local[:, 0]) - self._a0) % (2.0 * math.pi)
        half = np.arcsin(np.clip(margin / np.maximum(rho, 1e-12), 0.0, 1.0))
        r = self._rel
        lo = np.searchsorted(r, rel - half, side="left")
        hi = np.searchsorted(r, rel + half, side="right") - 1
        at = np.searchsorted(r, rel, side="left")  # first beam at or after the bearing
        lo = np.minimum(lo, at - 1 + (r[np.minimum(at, len(r) - 1)] == rel))
        hi = np.maximum(hi, at)
        lo = np.clip(lo, 0, len(r) - 1)
        hi = np.clip(hi, lo, len(r) - 1)
        return (rho > margin) & (self._fan_min(lo, hi) > rho + margin)
