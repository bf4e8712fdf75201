"""A uniform grid hash of 2D positions: the loop closer's index of keyframes, queried with a disc."""

from __future__ import annotations

import math

import numpy as np


class GridIndex:
    """Uniform grid hash of 2D keyframe positions.

    A disc query of radius ``r`` inspects the ``(2⌈r/c⌉ + 1)²`` cells of side
    ``c`` around its centre, so its cost depends on the radius and on how
    many keyframes sit nearby, never on how many exist elsewhere."""

    def __init__(self, cell_m: float) -> None:
        if not cell_m > 0.0:
            raise ValueError(f"GridIndex: cell_m must be positive, got {cell_m}")
        self.cell_m = float(cell_m)
        self._cells: dict[tuple[int, int], list[int]] = {}
        self._where: dict[int, tuple[float, float]] = {}

    def __len__(self) -> int:
        return len(self._where)

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return math.floor(x / self.cell_m), math.floor(y / self.cell_m)

    def insert(self, key: int, x: float, y: float) -> None:
        if key in self._where:
            raise ValueError(f"GridIndex: key {key} is already indexed")
        self._where[key] = (x, y)
        self._cells.setdefault(self._cell(x, y), []).append(key)

    def clear(self) -> None:
        self._cells.clear()
        self._where.clear()

    def query(self, x: float, y: float, radius_m: float) -> tuple[list[int], int]:
        """Keys whose indexed position lies within ``radius_m`` of (x, y), and
        the number of keys inspected."""
        cx, cy = self._cell(x, y)
        reach = math.ceil(radius_m / self.cell_m)
        keys: list[int] = []
        for ix in range(cx - reach, cx + reach + 1):
            for iy in range(cy - reach, cy + reach + 1):
                bucket = self._cells.get((ix, iy))
                if bucket:
                    keys.extend(bucket)
        if not keys:
            return [], 0
        xy = np.array([self._where[k] for k in keys])
        inside = np.hypot(xy[:, 0] - x, xy[:, 1] - y) <= radius_m
        return [k for k, ok in zip(keys, inside) if ok], len(keys)
