"""Beams to cells: the cells a beam crosses, and how far short of its return a beam stops being free."""

from __future__ import annotations

import math

import numpy as np

# grazing_margins: a return and its two neighbours lie on one surface when the
# chord through the neighbours is at most this long and the return at most
# this far off it (a grazing wall's returns lie metres apart; a leg, a corner
# or a jump between surfaces bends the chord by more).
_SURFACE_CHORD_MAX_M = 12.0
_SURFACE_BEND_M = 0.1


def traverse(u0: float, v0: float, u1: np.ndarray, v1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All cells crossed by the segments from (u0, v0) to each (u1[i], v1[i]).

    Coordinates are in cell units (cell (r, c) is ``[c, c+1) × [r, r+1)``).
    Returns (rows, cols) of the start cell once, then for every segment the
    cell entered at each crossing of a vertical line ``u = k`` and of a
    horizontal line ``v = k``; together these are exactly the cells the
    segment passes through, its end cell included. Order is unspecified and
    cells shared by several segments repeat.
    """
    c0, r0 = math.floor(u0), math.floor(v0)
    du, dv = u1 - u0, v1 - v0
    c1, r1 = np.floor(u1).astype(np.int64), np.floor(v1).astype(np.int64)
    rows = [np.array([r0], dtype=np.int64)]
    cols = [np.array([c0], dtype=np.int64)]
    # The same construction twice: crossings of vertical lines (the column
    # steps, row read off at the crossing) and of horizontal ones.
    for a0, b0, da, db, a1, b1, out_a, out_b in (
        (u0, v0, du, dv, c1, r1, cols, rows),
        (v0, u0, dv, du, r1, c1, rows, cols),
    ):
        ia0, ib0 = math.floor(a0), math.floor(b0)
        n = np.abs(a1 - ia0)
        total = int(n.sum())
        if total == 0:
            continue
        beam = np.repeat(np.arange(len(n)), n)
        j = np.arange(total) - np.repeat(np.cumsum(n) - n, n)
        step = np.sign(a1 - ia0)[beam]
        entered = ia0 + step * (j + 1)
        line = np.where(step > 0, entered, entered + 1)  # the grid line between the two cells
        t = (line - a0) / da[beam]
        b = np.floor(b0 + t * db[beam]).astype(np.int64)
        # At a crossing near a cell corner rounding may put b one cell past
        # the segment; the segment's own b-range bounds it.
        lo = np.minimum(ib0, b1[beam])
        hi = np.maximum(ib0, b1[beam])
        out_a.append(entered)
        out_b.append(np.clip(b, lo, hi))
    return np.concatenate(rows), np.concatenate(cols)


def grazing_margins(pts: np.ndarray, rng: np.ndarray, margin_m: float, max_m: float,
                    one_sided: bool = False) -> np.ndarray:
    """Per return, how far short of it its beam's free part stops so that it
    stays ``margin_m`` away from the surface it hit, not only from the return.

    A beam meeting a wall at incidence α (between the beam and the wall)
    runs within ``margin_m`` of that wall over the last ``margin_m / sin α``
    of its length. Cut only ``margin_m`` short, a grazing beam still crosses
    the wall's own cells nearer the robot whenever the pose or the range is a
    few centimetres off, and a wall seen down a corridor turns transient
    along its whole length. The wall's direction at a return is the chord
    through its two neighbouring returns when the three lie on one surface
    (``_SURFACE_CHORD_MAX_M``, ``_SURFACE_BEND_M``); elsewhere, and for the
    first and last return, the plain margin. ``max_m`` caps the margin: a
    beam nearly parallel to a wall would otherwise clear nothing.

    With ``one_sided`` a return whose two neighbours do not lie on one
    surface with it takes its direction from a triple it ends instead (it and
    the next two returns on either side, the larger margin if both qualify).
    A long beam's neighbours often hit something else, a person or a nearer
    wall, and the return alone on its wall then kept the plain margin: with a
    30 m laser down a hallway those isolated grazing returns turned the walls
    transient (bench: the hallway scenario at 30 m).
    """
    out = np.full(len(pts), margin_m)
    if len(pts) < 3:
        return out
    prev, nxt, mid = pts[:-2], pts[2:], pts[1:-1]
    chord = nxt - prev
    length = np.hypot(chord[:, 0], chord[:, 1])
    off = mid - prev
    bend = np.abs(chord[:, 0] * off[:, 1] - chord[:, 1] * off[:, 0]) / np.maximum(length, 1e-12)
    same = (length > 0) & (length <= _SURFACE_CHORD_MAX_M) & (bend <= _SURFACE_BEND_M)

    def grazing(t: np.ndarray, i: np.ndarray) -> np.ndarray:
        # Return i's margin from the chord of triple t (the triple through pts t, t+1, t+2).
        q = pts[i]
        sin_a = np.abs(chord[t, 0] * q[:, 1] - chord[t, 1] * q[:, 0]) / np.maximum(length[t] * rng[i], 1e-12)
        return np.minimum(margin_m / np.maximum(sin_a, 1e-6), max_m)

    t = np.flatnonzero(same)
    out[t + 1] = grazing(t, t + 1)
    if one_sided:
        # A return whose own triple fails (a neighbour on another surface, a person or a gap in
        # front of the wall) may still end a triple on one side: the larger margin of the two sides.
        alone = np.ones(len(pts), dtype=bool)
        alone[t + 1] = False
        side = np.zeros(len(pts))
        for i in (t, t + 2):
            ok = alone[i]
            np.maximum.at(side, i[ok], grazing(t[ok], i[ok]))
        out[side > 0] = side[side > 0]
    return out
