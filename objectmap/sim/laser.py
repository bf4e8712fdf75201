"""The simulated laser: one vectorized raycast per scan, then the sensor's
imperfections.

**Raycast.** A beam from ``o`` along the unit vector ``d`` meets the segment
``a + u·e`` (``0 ≤ u ≤ 1``) at ``t = ((a − o) × e) / (d × e)`` with
``u = ((a − o) × d) / (d × e)`` (2D cross products; ``d × e = 0`` is
parallel, no hit), and the circle ``|p − c| = r`` at
``t = b − √(b² − |c − o|² + r²)`` with ``b = d·(c − o)``. A primitive can
only meet the beams inside the angle it subtends from ``o``, a run of
consecutive beams found by binary search, so the exact tests run on those
(beam, primitive) pairs only — a few per beam in a room rather than every
beam against every primitive. Each beam's range is the smallest positive
``t``, and the primitive that gave it names what the beam hit: −1 nothing,
0 the static world, k ≥ 1 entity k.

**Vegetation** is a region, not a surface (:class:`~objectmap.sim.world.Foliage`):
a beam that enters foliage meets leaves as a Poisson process of rate 1/mean
free path, so it is returned at an exponential depth into the foliage, or
passes through when that depth exceeds the way through and hits what lies
behind (:func:`foliage_ranges`). One uniform per beam per scan decides it,
from its own stream, so a shrub returns a few points that differ from scan
to scan, as leaves do. A foliage return is the static world (hit id 0).

**Imperfections**, in this order, each from its own seeded stream so that
switching one off leaves the others' draws unchanged:

1. *mixed pixels*: where neighbouring beams hit surfaces more than
   ``min_jump_m`` apart, with ``probability`` one of the two (chosen at
   random) returns a range uniform between them — the beam footprint
   straddled the edge and the receiver averaged the two echoes (a leaf's
   return is such a surface too). Its hit id stays what its centre ray hit;
2. Gaussian range noise of ``range_noise_sigma_m``;
3. *dropouts*: with ``dropout_probability`` a beam returns nothing (max range,
   hit id −1), as on dark or glancing surfaces;
4. ranges at or beyond max range (within the 1 mm a reader allows) read
   max range with hit id −1.

Ranges are finally rounded to the 10⁻⁵ m a CARMEN log holds, so a simulated
scan equals the scan read back from the log.
"""

from __future__ import annotations

import math

import numpy as np

from objectmap.sim.scenario import Laser
from objectmap.sim.truth import STATIC_WORLD
from objectmap.sim.world import Foliage, Shape
from objectmap.types import Pose

#: Readers treat readings within this of max range as no-return.
NO_RETURN_SLACK_M = 1e-3
#: A hit closer than this is the ray's own origin (a numerical artefact).
MIN_HIT_M = 1e-9
#: Beams this close to a primitive's angular edge are tested exactly anyway.
ANGLE_SLACK_RAD = 1e-9
TWO_PI = 2.0 * math.pi


def beam_geometry(laser: Laser) -> tuple[float, float]:
    """``(angle_min, increment)`` of the beams, centred on forward (a full
    circle starts at −π without repeating the first beam).

    The increment is the fixed point of what a CARMEN round trip does to it
    (the writer stores ``(last − first)/(n − 1)``, the reader rebuilds
    ``first + increment·k``), so the simulated angles are the ones read back."""
    n = laser.beams
    fov = math.radians(laser.fov_deg)
    if laser.fov_deg >= 360.0:
        start, inc = -math.pi, 2.0 * math.pi / n
    else:
        start, inc = -fov / 2.0, fov / (n - 1)
    for _ in range(8):
        angles = start + inc * np.arange(n)
        again = float((angles[-1] - angles[0]) / (n - 1))
        if again == inc:
            break
        inc = again
    return start, inc


def _beam_runs(rel: np.ndarray, lo: np.ndarray, span: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For angular intervals ``[lo, lo + span]`` (radians from the first beam,
    ``lo`` in [0, 2π)), the runs of beams inside them: ``(interval index,
    first beam, count)``, an interval that wraps past 2π giving two runs."""
    lo = lo - ANGLE_SLACK_RAD
    hi = lo + span + 2.0 * ANGLE_SLACK_RAD
    first = np.searchsorted(rel, lo, side="left")
    last = np.searchsorted(rel, np.minimum(hi, TWO_PI), side="right")
    wrap_last = np.searchsorted(rel, hi - TWO_PI, side="right")  # 0 unless it wraps
    owners = np.concatenate((np.arange(len(lo)), np.arange(len(lo))))
    starts = np.concatenate((first, np.zeros(len(lo), dtype=first.dtype)))
    counts = np.concatenate((last - first, np.where(hi > TWO_PI, wrap_last, 0)))
    keep = counts > 0
    return owners[keep], starts[keep], counts[keep]


def _pairs(owners: np.ndarray, starts: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Expand runs into (primitive, beam) pairs."""
    total = int(counts.sum())
    prim = np.repeat(owners, counts)
    offset = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    return prim, np.repeat(starts, counts) + offset


def _segment_candidates(ox: float, oy: float, rel: np.ndarray, a0: float, cos_a: np.ndarray, sin_a: np.ndarray,
                        seg: np.ndarray) -> tuple[np.ndarray, ...]:
    """The (segment, beam) pairs of beams inside a segment's angle from the
    origin, with ``t``, ``u`` and ``d × e`` (module doc) of each; unfiltered."""
    x1, y1, x2, y2 = seg[:, 0] - ox, seg[:, 1] - oy, seg[:, 2] - ox, seg[:, 3] - oy
    cross = x1 * y2 - y1 * x2
    phi1, phi2 = np.arctan2(y1, x1), np.arctan2(y2, x2)
    lo = np.where(cross >= 0.0, phi1, phi2)
    span = np.mod(np.where(cross >= 0.0, phi2 - phi1, phi1 - phi2), TWO_PI)
    span = np.where(span > np.pi, 0.0, span)  # only when the origin is on the segment's line
    k, b = _pairs(*_beam_runs(rel, np.mod(lo - a0, TWO_PI), span))
    dx, dy = cos_a[b], sin_a[b]
    ax, ay = x1[k], y1[k]
    ex, ey = x2[k] - ax, y2[k] - ay
    denom = dx * ey - dy * ex  # d × e
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey - ay * ex) / denom  # (a − o) × e / (d × e)
        u = (ax * dy - ay * dx) / denom  # (a − o) × d / (d × e)
    return k, b, t, u, denom


def _circle_candidates(ox: float, oy: float, rel: np.ndarray, a0: float, cos_a: np.ndarray, sin_a: np.ndarray,
                       circ: np.ndarray) -> tuple[np.ndarray, ...]:
    """The (circle, beam) pairs of beams inside a circle's angle from the
    origin (every beam from inside it), with ``b = d·(c − o)``,
    ``h = |c − o|² − r²``, ``b² − h`` and its root (0 where it is negative):
    the line meets the circle where ``b² ≥ h``, at ``b ∓ √(b² − h)``."""
    cx, cy, r = circ[:, 0] - ox, circ[:, 1] - oy, circ[:, 2]
    dist = np.hypot(cx, cy)
    inside = dist <= r
    with np.errstate(invalid="ignore", divide="ignore"):
        half = np.where(inside, np.pi, np.arcsin(np.minimum(r / dist, 1.0)))
    lo = np.where(inside, 0.0, np.mod(np.arctan2(cy, cx) - half - a0, TWO_PI))
    span = np.where(inside, TWO_PI - ANGLE_SLACK_RAD * 4, 2.0 * half)
    k, b = _pairs(*_beam_runs(rel, lo, span))
    dx, dy = cos_a[b], sin_a[b]
    bb = dx * cx[k] + dy * cy[k]  # d·(c − o)
    h = dist[k] ** 2 - r[k] ** 2  # < 0: the origin is inside, the ray leaves through the far side
    disc = bb * bb - h
    root = np.sqrt(np.maximum(disc, 0.0))
    return k, b, bb, h, disc, root


def _beams(angles: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """``(angles − first, first, cos, sin)`` of increasing beam angles."""
    a0 = float(angles[0])
    rel = angles - a0
    if np.any(np.diff(rel) <= 0.0) or rel[-1] >= TWO_PI:
        raise ValueError("raycast: angles must increase and span less than 2π")
    return rel, a0, np.cos(angles), np.sin(angles)


def raycast(origin: tuple[float, float], angles: np.ndarray, shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Range along each world-frame angle from ``origin`` to the nearest
    primitive (+inf for none), and that primitive's index (segments first,
    then circles; −1 for none).

    ``angles`` must increase and span less than a full turn, as a laser's do.
    Each primitive only meets the beams inside the angle it subtends from
    ``origin``, a run of consecutive beams, so the exact test runs on those
    (beam, primitive) pairs only: a few per beam in a room, instead of every
    beam against every primitive."""
    angles = np.asarray(angles, dtype=np.float64)
    n = len(angles)
    ox, oy = float(origin[0]), float(origin[1])
    best = np.full(n, np.inf)
    index = np.full(n, -1, dtype=np.int64)
    if n == 0 or shape.size == 0:
        return best, index
    rel, a0, cos_a, sin_a = _beams(angles)
    ts, beams, prims = [], [], []

    seg = shape.segments
    if len(seg):
        k, b, t, u, denom = _segment_candidates(ox, oy, rel, a0, cos_a, sin_a, seg)
        ok = (np.abs(denom) > 1e-12) & (t > MIN_HIT_M) & (u >= 0.0) & (u <= 1.0)
        ts.append(t[ok]), beams.append(b[ok]), prims.append(k[ok])

    circ = shape.circles
    if len(circ):
        k, b, bb, h, disc, root = _circle_candidates(ox, oy, rel, a0, cos_a, sin_a, circ)
        t = np.where(h < 0.0, bb + root, bb - root)
        ok = (disc >= 0.0) & (t > MIN_HIT_M)
        ts.append(t[ok]), beams.append(b[ok]), prims.append(k[ok] + len(seg))

    t, b, k = np.concatenate(ts), np.concatenate(beams), np.concatenate(prims)
    np.minimum.at(best, b, t)
    nearest = t == best[b]
    # Ties (two primitives meeting exactly where the beam lands) go to the lower index.
    chosen = np.full(n, np.iinfo(np.int64).max)
    np.minimum.at(chosen, b[nearest], k[nearest])
    index = np.where(np.isfinite(best), chosen, -1)
    return best, index


def foliage_ranges(origin: tuple[float, float], angles: np.ndarray, foliage: Foliage, reach: np.ndarray,
                   depth: np.ndarray) -> np.ndarray:
    """Where a leaf returns each beam before ``reach`` (+inf where none does).

    Leaves are met as a Poisson process along the beam whose rate is the sum
    of the leaf rates of the foliage the beam is inside, so one standard
    exponential draw per beam (``depth``) decides it: the beam is returned
    where the accumulated optical depth ∫ rate dt reaches it. In a single
    shrub that is an exponential depth of mean the mean free path, and a
    beam passes through when the depth exceeds the way through; overlapping
    foliage adds up. The rate changes only where the beam crosses a polygon
    side (entering where ``d × e < 0``, the sides being counter-clockwise)
    or a circle, so each beam's optical depth is piecewise linear between
    those crossings and the return lies on one of its pieces."""
    angles = np.asarray(angles, dtype=np.float64)
    n = len(angles)
    out = np.full(n, np.inf)
    if n == 0 or foliage.size == 0:
        return out
    ox, oy = float(origin[0]), float(origin[1])
    rel, a0, cos_a, sin_a = _beams(angles)
    ts, beams, steps = [], [], []
    if len(foliage.segments):
        k, b, t, u, denom = _segment_candidates(ox, oy, rel, a0, cos_a, sin_a, foliage.segments)
        # Half-open in u, so a beam through a corner crosses one of its two sides, not both.
        ok = (np.abs(denom) > 1e-12) & (t > MIN_HIT_M) & (u >= 0.0) & (u < 1.0)
        rate = foliage.segment_rate[k[ok]]
        ts.append(t[ok]), beams.append(b[ok]), steps.append(np.where(denom[ok] < 0.0, rate, -rate))
    if len(foliage.circles):
        k, b, bb, h, disc, root = _circle_candidates(ox, oy, rel, a0, cos_a, sin_a, foliage.circles)
        rate = foliage.circle_rate[k]
        near, far = bb - root, bb + root
        enters = (disc > 0.0) & (near > MIN_HIT_M)
        leaves = (disc > 0.0) & (far > MIN_HIT_M)
        ts += [near[enters], far[leaves]]
        beams += [b[enters], b[leaves]]
        steps += [rate[enters], -rate[leaves]]
    t, b, step = np.concatenate(ts), np.concatenate(beams), np.concatenate(steps)
    # Far from every foliage the rate is 0, so the crossings ahead of a beam sum to minus its rate at the origin.
    rate0 = -np.bincount(b, weights=step, minlength=n)
    rate0 = np.where(np.abs(rate0) < 1e-9, 0.0, rate0)  # the float residue of sums that cancel
    ahead = t < reach[b]
    # Each beam ends at its reach: the last piece runs from its last crossing there.
    t = np.concatenate((t[ahead], reach))
    b = np.concatenate((b[ahead], np.arange(n)))
    step = np.concatenate((step[ahead], np.zeros(n)))
    order = np.lexsort((t, b))
    t, b, step = t[order], b[order], step[order]
    first = np.ones(len(b), dtype=bool)
    first[1:] = b[1:] != b[:-1]
    start = np.flatnonzero(first)[np.cumsum(first) - 1]  # the index of each beam's first crossing
    after = rate0[b] + _cumsum_from(step, start)
    after = np.where(np.abs(after) < 1e-9, 0.0, after)
    before = np.empty_like(after)
    before[0] = 0.0
    before[1:] = after[:-1]
    before = np.maximum(np.where(first, rate0[b], before), 0.0)  # a beam grazing a corner may count one side only
    t_prev = np.empty_like(t)
    t_prev[0] = 0.0
    t_prev[1:] = t[:-1]
    t_prev = np.where(first, 0.0, t_prev)
    gain = before * (t - t_prev)
    tau = _cumsum_from(gain, start)  # optical depth at each crossing
    tau_prev = tau - gain
    d = depth[b]
    stop = (gain > 0.0) & (tau_prev <= d) & (d < tau)
    with np.errstate(divide="ignore", invalid="ignore"):
        where = t_prev + (d - tau_prev) / before
    out[b[stop]] = np.minimum(where[stop], t[stop])
    return out


def _cumsum_from(x: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Running sums of ``x`` restarting at each group's first index ``start``."""
    c = np.cumsum(x)
    base = np.where(start > 0, c[np.maximum(start - 1, 0)], 0.0)
    return c - base


class LaserSensor:
    """A scanner with the configured beams and imperfections (module doc)."""

    def __init__(self, cfg: Laser) -> None:
        self.cfg = cfg
        self.angle_min, self.increment = beam_geometry(cfg)
        self.angles = self.angle_min + self.increment * np.arange(cfg.beams)
        self.angles.flags.writeable = False

    def measure(
        self,
        shape: Shape,
        segment_ids: np.ndarray,
        circle_ids: np.ndarray,
        sensor_pose: Pose,
        rngs: dict[str, np.random.Generator],
        foliage: Foliage | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(ranges, hit ids)`` of one scan taken from ``sensor_pose``.

        ``rngs`` holds the ``noise``, ``dropout``, ``mixed`` and ``foliage``
        streams; each draws a fixed number of values per scan whatever the
        world holds, so the streams stay aligned between scenarios that
        differ in content."""
        cfg = self.cfg
        n = cfg.beams
        origin = (sensor_pose.x, sensor_pose.y)
        angles = self.angles + sensor_pose.theta
        true_r, prim = raycast(origin, angles, shape)
        ids = np.concatenate((segment_ids, circle_ids)).astype(np.int32)
        hit = np.where(prim >= 0, ids[np.maximum(prim, 0)] if len(ids) else -1, -1).astype(np.int32)

        # -log(1 - u) for u in [0, 1): a standard exponential, never infinite.
        depth = -np.log1p(-rngs["foliage"].random(n))
        if foliage is not None and foliage.size:
            leaf = foliage_ranges(origin, angles, foliage, np.minimum(true_r, cfg.max_range_m), depth)
            stopped = leaf < true_r
            true_r = np.where(stopped, leaf, true_r)
            hit = np.where(stopped, STATIC_WORLD, hit).astype(np.int32)
        r = true_r.copy()

        pick, frac, choose = rngs["mixed"].random((3, n - 1))
        mp = cfg.mixed_pixels
        if mp.enabled and mp.probability > 0.0:
            a, b = true_r[:-1], true_r[1:]
            with np.errstate(invalid="ignore"):  # inf − inf where neither beam hits
                jump = np.abs(a - b)
            edge = np.isfinite(a) & np.isfinite(b) & (jump > mp.min_jump_m) & (pick < mp.probability)
            pairs = np.flatnonzero(edge)
            beams = pairs + (choose[pairs] < 0.5)
            r[beams] = a[pairs] + frac[pairs] * (b[pairs] - a[pairs])

        r = r + cfg.range_noise_sigma_m * rngs["noise"].standard_normal(n)
        dropped = rngs["dropout"].random(n) < cfg.dropout_probability
        gone = dropped | ~np.isfinite(r) | (r >= cfg.max_range_m - NO_RETURN_SLACK_M)
        r = np.where(gone, cfg.max_range_m, np.maximum(r, 0.0))
        hit = np.where(gone, -1, hit).astype(np.int32)
        return _carmen_ranges(r), hit


def _carmen_ranges(r: np.ndarray) -> np.ndarray:
    """Round as the CARMEN writer prints ranges (10⁻⁵ m, decimal), so that the
    values equal the ones read back bit for bit.

    ``rint(r·10⁵) / 10⁵`` is the double nearest that decimal (an exact integer
    divided by an exact power of ten, correctly rounded); only where r·10⁵
    lies a hair from a half could ``rint`` pick the other integer than the
    decimal printer, so those few go through the printer itself."""
    scaled = r * 1e5
    out = np.rint(scaled) / 1e5
    close = np.flatnonzero(np.abs(scaled - np.floor(scaled) - 0.5) < 1e-6)
    for i in close.tolist():
        out[i] = float(f"{r[i]:.5f}")
    return out
