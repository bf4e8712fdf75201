"""Synthetic 2D worlds and a vectorized laser simulator, for tests.

A world is an (S, 4) array of line segments ``[x1, y1, x2, y2]`` in metres.
:func:`simulate_scan` casts one ray per beam against every segment at once
and returns a :class:`~objectmap.types.Scan` exactly as a reader would, so
any stage can be tested against a world whose geometry and poses are known.

Ray–segment intersection: a beam from ``o`` along the unit vector ``d`` meets
the segment ``a + u·e`` (``e = b − a``, ``0 ≤ u ≤ 1``) where
``o + t·d = a + u·e``. Taking the 2D cross product ``×`` of both sides with
``e`` and with ``d`` eliminates one unknown each::

    t = ((a − o) × e) / (d × e),     u = ((a − o) × d) / (d × e)

``d × e = 0`` means parallel (no hit). The range of a beam is the smallest
positive ``t`` over all segments it meets.
"""

from __future__ import annotations

import math

import numpy as np

from objectmap.types import Pose, Scan

__all__ = [
    "box_segments",
    "corridor_segments",
    "local_map",
    "other_room_segments",
    "polygon_segments",
    "raycast",
    "room_segments",
    "simulate_scan",
    "wall_segments",
]


def polygon_segments(vertices, closed: bool = True) -> np.ndarray:
    """Segments joining consecutive ``vertices`` ((K, 2)), closing the loop if asked."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 2)
    if len(v) < 2:
        raise ValueError(f"a polygon needs at least 2 vertices, got {len(v)}")
    end = np.roll(v, -1, axis=0) if closed else v[1:]
    start = v if closed else v[:-1]
    return np.hstack((start, end))


def box_segments(cx: float, cy: float, width: float, height: float, angle_deg: float = 0.0) -> np.ndarray:
    """The four sides of a (possibly rotated) rectangle centred on (cx, cy)."""
    hw, hh = width / 2.0, height / 2.0
    corners = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]])
    return polygon_segments(Pose(cx, cy, math.radians(angle_deg)).transform(corners))


def _circle_segments(cx: float, cy: float, radius: float, sides: int = 12) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, sides, endpoint=False)
    return polygon_segments(np.column_stack((cx + radius * np.cos(a), cy + radius * np.sin(a))))


def room_segments() -> np.ndarray:
    """An irregular 12 m × 8 m room: an alcove, a slanted wall, two cabinets
    and a round pillar, so that no pose is ambiguous."""
    outline = polygon_segments(
        [(-6, -4), (3, -4), (3, -5.5), (5, -5.5), (5, -4), (6, -4), (6, 1.5), (4.5, 4), (-6, 4)]
    )
    return np.vstack(
        (
            outline,
            box_segments(-3.5, 2.6, 2.0, 0.8),
            box_segments(2.0, 1.0, 0.6, 1.2, angle_deg=25.0),
            _circle_segments(-1.0, -1.5, 0.25),
        )
    )


def other_room_segments() -> np.ndarray:
    """A world unrelated to :func:`room_segments`: a hexagonal hall whose walls
    run at other angles, with a few scattered, rotated crates."""
    a = np.radians(np.arange(6) * 60.0 + 17.0)
    hall = polygon_segments(np.column_stack((7.0 * np.cos(a), 5.5 * np.sin(a))))
    crates = [box_segments(x, y, 0.5, 0.5, angle_deg=ang) for x, y, ang in ((-2, 2, 40), (3, -1, 10), (0.5, -3, 65))]
    return np.vstack([hall, *crates])


def corridor_segments(length_m: float = 200.0, width_m: float = 2.0) -> np.ndarray:
    """Two parallel walls along x, ``width_m`` apart: geometry that pins y and θ
    but says nothing about x."""
    h = width_m / 2.0
    return np.array([[-length_m / 2, -h, length_m / 2, -h], [-length_m / 2, h, length_m / 2, h]])


def wall_segments(length_m: float = 200.0, offset_m: float = 2.0) -> np.ndarray:
    """One straight wall along x at ``y = offset_m``."""
    return np.array([[-length_m / 2, offset_m, length_m / 2, offset_m]])


def raycast(segments: np.ndarray, origin, angles: np.ndarray) -> np.ndarray:
    """Distance from ``origin`` along each world-frame angle to the first segment
    hit (+inf where a ray hits nothing). Vectorized over beams × segments."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    o = np.asarray(origin, dtype=np.float64)
    d = np.column_stack((np.cos(angles), np.sin(angles)))  # (B, 2)
    a = seg[:, :2]
    e = seg[:, 2:] - a  # (S, 2)
    ao = a - o  # (S, 2)
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # d × e, (B, S)
    ao_x_e = ao[:, 0] * e[:, 1] - ao[:, 1] * e[:, 0]  # (S,)
    ao_x_d = ao[None, :, 0] * d[:, None, 1] - ao[None, :, 1] * d[:, None, 0]  # (B, S)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ao_x_e[None, :] / denom
        u = ao_x_d / denom
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
    return np.where(hit, t, np.inf).min(axis=1)


def simulate_scan(
    segments: np.ndarray,
    pose: Pose,
    n_beams: int = 361,
    fov_deg: float = 180.0,
    max_range: float = 30.0,
    noise_m: float = 0.01,
    rng: np.random.Generator | None = None,
    stamp: float = 0.0,
    index: int = 0,
) -> Scan:
    """A laser scan taken by a sensor at ``pose`` (world frame) in the world of
    ``segments``, with Gaussian range noise ``noise_m``.

    Beams span ``fov_deg`` centred on the sensor's x axis (a full circle for
    360°, without repeating the first beam). Beams that hit nothing within
    ``max_range`` read ``max_range`` and are flagged no-return, as real
    loggers do."""
    if n_beams < 2:
        raise ValueError(f"n_beams must be at least 2, got {n_beams}")
    if not 0.0 < fov_deg <= 360.0:
        raise ValueError(f"fov_deg must be in (0, 360], got {fov_deg}")
    rng = rng if rng is not None else np.random.default_rng(0)
    fov = math.radians(fov_deg)
    if fov_deg >= 360.0:
        angle_min, increment = -math.pi, 2.0 * math.pi / n_beams
    else:
        angle_min, increment = -fov / 2.0, fov / (n_beams - 1)
    angles = angle_min + increment * np.arange(n_beams)
    ranges = raycast(segments, (pose.x, pose.y), angles + pose.theta)
    hit = np.isfinite(ranges)
    ranges = np.where(hit, ranges + noise_m * rng.standard_normal(n_beams), max_range)
    ranges = np.where(ranges >= max_range, max_range, ranges)
    return Scan.from_ranges(stamp, ranges, angle_min, increment, max_range, 0.0, index=index)


def local_map(
    segments: np.ndarray,
    poses: list[Pose],
    rng: np.random.Generator | None = None,
    **scan_kwargs,
) -> np.ndarray:
    """World-frame endpoints of scans taken from each of ``poses``: a stand-in
    for the SLAM front end's local map of recent keyframes."""
    rng = rng if rng is not None else np.random.default_rng(0)
    clouds = [p.transform(simulate_scan(segments, p, rng=rng, **scan_kwargs).points()) for p in poses]
    return np.concatenate(clouds) if clouds else np.empty((0, 2))
