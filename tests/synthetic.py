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
from dataclasses import dataclass, replace

import numpy as np

from objectmap.types import Pose, Scan, wrap_angle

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


# ------------------------------------------------------------ changing worlds
# The helpers below build worlds that change over time (objects appearing,
# people walking through), drive a robot along a path in them, and report for
# every beam which object it hit, so a test can score labels against truth.

def circle_segments(cx: float, cy: float, radius: float, sides: int = 12) -> np.ndarray:
    """A regular ``sides``-gon inscribed in the circle of ``radius`` about (cx, cy):
    a round bin, a pillar or a person's outline as line segments."""
    if sides < 3:
        raise ValueError(f"a circle needs at least 3 sides, got {sides}")
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    return _circle_segments(cx, cy, radius, sides)


def raycast_hits(segments: np.ndarray, origin, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`raycast` plus, per ray, the index of the segment it hit first
    (−1 where it hit nothing). The same ``t`` test, so the ranges agree exactly."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    angles = np.asarray(angles, dtype=np.float64)
    if len(seg) == 0:
        return np.full(len(angles), np.inf), np.full(len(angles), -1, dtype=np.int64)
    o = np.asarray(origin, dtype=np.float64)
    d = np.column_stack((np.cos(angles), np.sin(angles)))
    a = seg[:, :2]
    e = seg[:, 2:] - a
    ao = a - o
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    ao_x_e = ao[:, 0] * e[:, 1] - ao[:, 1] * e[:, 0]
    ao_x_d = ao[None, :, 0] * d[:, None, 1] - ao[None, :, 1] * d[:, None, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ao_x_e[None, :] / denom
        u = ao_x_d / denom
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
    t = np.where(hit, t, np.inf)
    first = np.argmin(t, axis=1)
    ranges = t[np.arange(len(angles)), first]
    return ranges, np.where(np.isfinite(ranges), first, -1)


@dataclass(frozen=True, eq=False)
class Prop:
    """One thing in a changing world: ``segments`` (world frame, as placed at
    time ``on_s``, or at time 0 if it is always there), present for
    ``on_s ≤ t < off_s`` and translating at ``velocity_mps`` meanwhile."""

    name: str
    segments: np.ndarray
    on_s: float = -math.inf
    off_s: float = math.inf
    velocity_mps: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        seg = np.asarray(self.segments, dtype=np.float64)
        if seg.ndim != 2 or seg.shape[1] != 4 or len(seg) == 0:
            raise ValueError(f"Prop {self.name!r}: segments must be a non-empty (S, 4) array, got {seg.shape}")
        if not self.on_s < self.off_s:
            raise ValueError(f"Prop {self.name!r}: on_s {self.on_s} must be before off_s {self.off_s}")
        object.__setattr__(self, "segments", seg)

    def at(self, t: float) -> np.ndarray | None:
        """The segments at time ``t``, or None when the prop is absent."""
        if not self.on_s <= t < self.off_s:
            return None
        dt = t - (self.on_s if math.isfinite(self.on_s) else 0.0)
        shift = np.array(self.velocity_mps, dtype=np.float64) * dt
        return self.segments + np.concatenate((shift, shift))

    def centre(self, t: float) -> np.ndarray | None:
        """Mean of the segments' start points at time ``t`` (the centre of a
        box or regular polygon), or None when absent."""
        s = self.at(t)
        return None if s is None else s[:, :2].mean(axis=0)


def world_at(props: list[Prop], t: float) -> tuple[np.ndarray, np.ndarray]:
    """All segments present at time ``t`` and, per segment, the index of its prop."""
    segs, owner = [], []
    for k, p in enumerate(props):
        s = p.at(t)
        if s is not None:
            segs.append(s)
            owner.append(np.full(len(s), k, dtype=np.int64))
    if not segs:
        return np.empty((0, 4)), np.empty(0, dtype=np.int64)
    return np.vstack(segs), np.concatenate(owner)


@dataclass(frozen=True, eq=False)
class SimFrame:
    """One simulated scan with its ground truth: the true sensor ``pose`` and,
    per beam, the index of the prop the beam hit (−1: nothing, a no-return)."""

    scan: Scan
    pose: Pose
    hit: np.ndarray


def line_path(start, end, step_m: float) -> list[Pose]:
    """Poses from ``start`` to ``end`` (both included) about ``step_m`` apart,
    heading along the line."""
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    length = float(np.hypot(*(b - a)))
    if not step_m > 0 or length == 0.0:
        raise ValueError(f"line_path: need step_m > 0 and distinct ends, got step {step_m}, length {length}")
    n = max(1, math.ceil(length / step_m))
    heading = math.atan2(b[1] - a[1], b[0] - a[0])
    return [Pose(*(a + (b - a) * k / n), heading) for k in range(n + 1)]


def arc_path(centre, radius_m: float, start_deg: float, sweep_deg: float, step_deg: float) -> list[Pose]:
    """Poses on a circle of ``radius_m`` about ``centre``, from bearing
    ``start_deg`` through ``sweep_deg`` (counter-clockwise if positive) in steps
    of ``step_deg``, heading along the circle (the object stays abeam)."""
    if not radius_m > 0 or not step_deg > 0 or sweep_deg == 0:
        raise ValueError(f"arc_path: need radius_m > 0, step_deg > 0, sweep_deg ≠ 0; got {radius_m}, {step_deg}, {sweep_deg}")
    n = max(1, round(abs(sweep_deg) / step_deg))
    direction = math.copysign(1.0, sweep_deg)
    out = []
    for k in range(n + 1):
        b = math.radians(start_deg + sweep_deg * k / n)
        x, y = centre[0] + radius_m * math.cos(b), centre[1] + radius_m * math.sin(b)
        out.append(Pose(x, y, float(wrap_angle(b + direction * math.pi / 2.0))))
    return out


def simulate_run(
    props: list[Prop],
    poses: list[Pose],
    *,
    dt_s: float = 0.2,
    start_stamp: float = 0.0,
    odom_sigma_xy_m: float = 0.0,
    odom_sigma_theta_deg: float = 0.0,
    seed: int = 0,
    **scan_kwargs,
) -> list[SimFrame]:
    """Drive the sensor through ``poses`` (one scan every ``dt_s``) in the
    changing world of ``props``.

    Each scan carries ``index`` k, ``stamp`` = start + k·dt and, as
    ``odometry``, the true motion integrated with seeded Gaussian noise per
    step (σ = ``odom_sigma_xy_m`` per axis and ``odom_sigma_theta_deg``), so
    odometry drifts the way wheel odometry does while each step stays close
    to the truth. ``scan_kwargs`` go to :func:`simulate_scan`.
    """
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    rng = np.random.default_rng(seed)
    frames: list[SimFrame] = []
    odom = poses[0] if poses else Pose()
    sigma = np.array([odom_sigma_xy_m, odom_sigma_xy_m, math.radians(odom_sigma_theta_deg)])
    for k, pose in enumerate(poses):
        if k:
            step = poses[k - 1].between(pose)
            odom = odom.compose(Pose.from_array(step.as_array() + sigma * rng.standard_normal(3)))
        stamp = start_stamp + k * dt_s
        segments, owner = world_at(props, stamp)
        scan = simulate_scan(segments, pose, rng=rng, stamp=stamp, index=k, **scan_kwargs)
        _, first = raycast_hits(segments, (pose.x, pose.y), scan.angles + pose.theta)
        hit = np.where(first >= 0, owner[np.maximum(first, 0)] if len(owner) else -1, -1)
        hit = np.where(scan.no_return, -1, hit)
        frames.append(SimFrame(replace(scan, odometry=odom), pose, hit))
    return frames


__all__ += ["Prop", "SimFrame", "arc_path", "circle_segments", "line_path", "raycast_hits", "simulate_run", "world_at"]
