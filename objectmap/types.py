"""Small frozen value types shared by every stage.

Data flows one way: a reader yields :class:`Scan`; SLAM turns it into a
:class:`LocalizedScan`; the object stages turn that into snapshots and track
states. Arrays inside these types are never modified after construction (they
are made read-only), so a value can be handed to any stage safely.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np


def _frozen(a: np.ndarray | None, dtype=np.float64) -> np.ndarray | None:
    if a is None:
        return None
    out = np.ascontiguousarray(a, dtype=dtype)
    if out is a and a.flags.writeable:
        out = out.copy()
    out.flags.writeable = False
    return out


def wrap_angle(theta):
    """Wrap an angle (or array of angles) into [-pi, pi)."""
    return (np.asarray(theta) + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Pose:
    """A rigid 2D pose (x, y in metres, theta in radians), the SE(2) element
    that maps points of its local frame into its parent frame."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    @classmethod
    def from_array(cls, a) -> "Pose":
        return cls(float(a[0]), float(a[1]), float(a[2]))

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])

    def matrix(self) -> np.ndarray:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])

    def compose(self, other: "Pose") -> "Pose":
        """self ∘ other: `other` expressed in self's frame, lifted to the parent."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            float(wrap_angle(self.theta + other.theta)),
        )

    def inverse(self) -> "Pose":
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose(-c * self.x - s * self.y, s * self.x - c * self.y, float(wrap_angle(-self.theta)))

    def between(self, other: "Pose") -> "Pose":
        """The pose of `other` in self's frame: self⁻¹ ∘ other."""
        return self.inverse().compose(other)

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Map an (N, 2) array of local points into the parent frame."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        c, s = math.cos(self.theta), math.sin(self.theta)
        out = np.empty_like(points)
        out[:, 0] = c * points[:, 0] - s * points[:, 1] + self.x
        out[:, 1] = s * points[:, 0] + c * points[:, 1] + self.y
        return out

    def translation_norm(self) -> float:
        return math.hypot(self.x, self.y)


def interpolate_pose(t0: float, p0: Pose, t1: float, p1: Pose, t: float) -> Pose:
    """The pose at ``t`` between two timed poses: linear in x and y, and in θ
    along the shorter arc from θ0 to θ1 (so −179° → 179° turns 2°, not 358°).
    ``t`` outside [t0, t1] extrapolates linearly; equal stamps give ``p1``."""
    if t1 == t0:
        return p1
    u = (t - t0) / (t1 - t0)
    dtheta = float(wrap_angle(p1.theta - p0.theta))
    return Pose(
        p0.x + u * (p1.x - p0.x),
        p0.y + u * (p1.y - p0.y),
        float(wrap_angle(p0.theta + u * dtheta)),
    )


#: Two readings lie on one surface when their beams are neighbours (one beam between them may have dropped
#: out) and their ranges differ by less than this.
SURFACE_STEP_M = 0.1
SURFACE_BEAM_GAP = 2


def surface_joins(beams: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """For readings on increasing ``beams`` at ``ranges``, whether each lies on one surface with the next
    (:data:`SURFACE_STEP_M`, :data:`SURFACE_BEAM_GAP`): one entry fewer than readings."""
    return (np.diff(beams) <= SURFACE_BEAM_GAP) & (np.abs(np.diff(ranges)) < SURFACE_STEP_M)


@dataclass(frozen=True, eq=False)
class Scan:
    """One sweep of a 2D laser rangefinder.

    Beam ``i`` points along ``angles[i]`` (radians, sensor frame, x forward,
    counter-clockwise positive) and measured ``ranges[i]`` metres.

    ``valid[i]`` is true only for a real return strictly inside
    (``min_range``, ``max_range``) and finite. ``no_return[i]`` is true for a
    beam that saw nothing within ``max_range`` (a max-range reading or +inf):
    it is evidence of free space along the beam but never an obstacle. NaN,
    negative and too-short readings are neither.

    ``odometry`` is the robot base pose in the odometry frame at ``stamp``
    (None when the log has none); ``sensor_offset`` is the laser pose on the
    robot base. ``logged_pose`` is the sensor pose the log itself states
    (e.g. a GMapping-corrected CARMEN log), kept for evaluation only.
    ``sensor_stamp`` is the scan's time on the sensor's own clock (s) when a
    driver reads one (a Hokuyo's timestamp, a SICK's scan counter); ``stamp``
    is then the host's receive time (see :mod:`objectmap.io.sensors`).
    """

    stamp: float
    angles: np.ndarray
    ranges: np.ndarray
    valid: np.ndarray
    no_return: np.ndarray
    max_range: float
    min_range: float = 0.0
    odometry: Pose | None = None
    sensor_offset: Pose = field(default_factory=Pose)
    logged_pose: Pose | None = None
    index: int = 0
    sensor_stamp: float | None = None

    def __post_init__(self) -> None:
        n = len(self.ranges)
        for name in ("angles", "ranges"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        for name in ("valid", "no_return"):
            object.__setattr__(self, name, _frozen(getattr(self, name), dtype=bool))
        for name in ("angles", "valid", "no_return"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Scan.{name} has {len(getattr(self, name))} entries, ranges has {n}")

    @classmethod
    def from_ranges(
        cls,
        stamp: float,
        ranges,
        angle_min: float,
        angle_increment: float,
        max_range: float,
        min_range: float = 0.0,
        **kwargs,
    ) -> "Scan":
        """Build a scan from raw ranges, classifying each beam (see class doc).

        A reading at or above ``max_range`` (within 1 mm, as loggers round it)
        or +inf is a no-return beam."""
        r = np.asarray(ranges, dtype=np.float64)
        angles = angle_min + angle_increment * np.arange(len(r))
        with np.errstate(invalid="ignore"):
            no_return = (r >= max_range - 1e-3) | np.isposinf(r)
            valid = np.isfinite(r) & (r > min_range) & ~no_return
        return cls(stamp, angles, r, valid, no_return, float(max_range), float(min_range), **kwargs)

    @property
    def num_beams(self) -> int:
        return len(self.ranges)

    @property
    def field_of_view(self) -> float:
        """Angular span in radians, including one beam's width."""
        if self.num_beams < 2:
            return 0.0
        return float(abs(self.angles[-1] - self.angles[0]) * self.num_beams / (self.num_beams - 1))

    def points(self) -> np.ndarray:
        """(N_valid, 2) endpoints of the valid beams in the sensor frame."""
        r = self.ranges[self.valid]
        a = self.angles[self.valid]
        return np.column_stack((r * np.cos(a), r * np.sin(a)))

    def free_points(self, limit: float) -> np.ndarray:
        """(K, 2) points at ``min(limit, max_range)`` along the no-return beams."""
        d = min(limit, self.max_range)
        a = self.angles[self.no_return]
        return np.column_stack((d * np.cos(a), d * np.sin(a)))

    def flanked_free_points(self, margin: float) -> np.ndarray:
        """(K, 2) points along no-return beams that lie between two valid returns,
        each at the distance the beam is known to be free.

        A no-return beam is ambiguous: nothing within range, or a surface that
        sent nothing back (dark, specular, glass, grazing). Between two valid
        beams it is bounded, though, if the surface it missed is taken to be
        no nearer than the straight segment joining the nearest valid returns
        on either side, at ranges r_L, r_R and angles θ_L, θ_R. Along the beam
        that segment is at least ``min(r_L, r_R)·cos(θ_R − θ_L)`` away: if the
        foot of the perpendicular from the sensor to its line lies outside the
        gap, the range along the segment runs monotonically from r_L to r_R;
        if inside, the range is at least that foot distance ρ, and
        ρ = r_L·cos(θ_L − θ_foot) ≥ r_L·cos(θ_R − θ_L) (likewise for r_R). The
        beam is free up to that bound less ``margin``, the distance every real
        return's free part stops short of its surface, so the beam never
        carves a straight surface through its neighbours' returns. Gaps of 90°
        or more bound nothing; beams with a valid beam on one side only (at the
        ends of the scan) are skipped.
        """
        n = self.num_beams
        idx = np.arange(n)
        # Nearest valid beam at or before / at or after each beam.
        left = np.maximum.accumulate(np.where(self.valid, idx, -1))
        right = np.minimum.accumulate(np.where(self.valid, idx, n)[::-1])[::-1]
        beam = np.flatnonzero(self.no_return & (left >= 0) & (right < n))
        lo, hi = left[beam], right[beam]
        gap = np.minimum(np.abs(self.angles[hi] - self.angles[lo]), np.pi / 2)
        reach = np.minimum(self.ranges[lo], self.ranges[hi]) * np.cos(gap) - margin
        keep = reach > 0
        a, reach = self.angles[beam[keep]], reach[keep]
        return np.column_stack((reach * np.cos(a), reach * np.sin(a)))

    def on_surface(self) -> np.ndarray:
        """Per valid reading (in beam order, as :meth:`points`), whether a
        neighbouring beam's reading lies on one surface with it
        (:data:`SURFACE_STEP_M`, :data:`SURFACE_BEAM_GAP`). A lone return
        among beams that went elsewhere is a leaf, a mixed pixel or dust more
        often than a body: a leg or a wall gives runs of them."""
        beams = np.flatnonzero(self.valid)
        near = np.zeros(len(beams), dtype=bool)
        if len(beams) < 2:
            return near
        joined = surface_joins(beams, self.ranges[beams])
        near[:-1] |= joined
        near[1:] |= joined
        return near

    def sensor_odometry(self) -> Pose | None:
        """Odometry of the sensor itself (robot odometry ∘ sensor offset)."""
        return None if self.odometry is None else self.odometry.compose(self.sensor_offset)


class ReadingLabel(enum.IntEnum):
    """The paper's label of one range reading (section Individuation)."""

    STATIC = 0  # endpoint in a permanent cell
    DYNAMIC = 1  # endpoint in a transient cell
    UNLABELLED = 2  # endpoint in an unknown cell or the footnote-1 rim


class PoseQuality(enum.IntEnum):
    """How well SLAM pinned one scan's pose (``LocalizedScan.pose_quality``).

    The object stages read it to refuse evidence that rests on a bad pose: a
    reading that lands on free space because the pose is off is not motion."""

    CONSTRAINED = 0  # the match pinned every direction (or the first scan: the map starts there)
    DEGENERATE = 1  # aligned across the structure, but a direction (a corridor's axis) came from the prior
    FAILED = 2  # no match: the pose is the prior (odometry or motion model) alone


class CellLabel(enum.IntEnum):
    """The paper's label of one grid cell (section Individuation)."""

    UNKNOWN = 0  # never observed
    PERMANENT = 1  # observed, never unoccupied
    TRANSIENT = 2  # has been unoccupied at some time
    RIM = 3  # unoccupied once, but a neighbour never was (footnote 1)


@dataclass(frozen=True, eq=False)
class LocalizedScan:
    """What SLAM hands the object stages for one scan.

    ``pose`` is the sensor pose in the map frame as estimated now. It equals
    ``keyframe pose(key) ∘ relative``; asking SLAM for the latest optimized
    pose of ``key`` re-projects this scan after loop closures.
    ``endpoints`` are the world-frame endpoints of the valid beams
    (``beams`` indexes them into the scan's arrays) and ``labels`` their
    :class:`ReadingLabel`; ``occupied`` says, per reading, whether the grid
    holds its cell occupied (more evidence of a hit than of free space)
    before this scan, whatever its label, and ``seen_free`` whether the cell
    was ever seen free or leans free now (None: not known).
    """

    scan: Scan
    pose: Pose
    key: int
    relative: Pose
    endpoints: np.ndarray
    beams: np.ndarray
    labels: np.ndarray
    is_keyframe: bool = False
    match_score: float = float("nan")
    loop_closed: bool = False
    pose_quality: PoseQuality = PoseQuality.CONSTRAINED
    occupied: np.ndarray | None = None
    seen_free: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "endpoints", _frozen(self.endpoints))
        object.__setattr__(self, "beams", _frozen(self.beams, dtype=np.int64))
        object.__setattr__(self, "labels", _frozen(self.labels, dtype=np.int8))
        object.__setattr__(self, "occupied", _frozen(self.occupied, dtype=bool))
        object.__setattr__(self, "seen_free", _frozen(self.seen_free, dtype=bool))

    def points_sensor(self, rows=None) -> np.ndarray:
        """Endpoints in the sensor frame (for re-projection with newer poses); with ``rows``, of those readings."""
        beams = self.beams if rows is None else self.beams[rows]
        r = self.scan.ranges[beams]
        a = self.scan.angles[beams]
        return np.column_stack((r * np.cos(a), r * np.sin(a)))


@dataclass(frozen=True, eq=False)
class Snapshot:
    """An object snapshot S_{i,t}: one cluster of dynamic readings in one scan
    (paper, section Individuation), with its centre of mass μ and radius r.

    ``points`` are in the map frame; ``points_sensor`` the same readings in the
    sensor frame of scan ``scan_index``, whose pose is ``key ∘ relative`` in
    SLAM terms, so the snapshot can be re-projected with optimized poses.
    ``viewpoint`` is the sensor position (map frame) it was seen from.
    ``readings`` indexes its readings among the scan's (``LocalizedScan``
    rows; None when not made from one). ``claimant`` is the mover whose
    prediction claimed these readings (None: clustered as the paper does);
    ``first_sight`` marks a cluster of readings on floor the grid does not
    hold occupied, none of them dynamic yet; ``seen_free`` is the share of
    its readings on cells the grid saw free before (dynamic ones included;
    None: not known); ``surface`` the longest run of its readings on
    neighbouring beams that lie on one surface (None: not known), which a
    solid body gives and scattered returns (leaves, grass) do not;
    ``stands_out`` whether at both ends of its beams the next beams return
    nothing or reach farther (None: not known), which a body in the open
    does and a patch of a longer wall does not.
    """

    stamp: float
    scan_index: int
    points: np.ndarray
    points_sensor: np.ndarray
    centre: np.ndarray
    radius: float
    viewpoint: np.ndarray
    key: int = -1
    relative: Pose = field(default_factory=Pose)
    readings: np.ndarray | None = None
    claimant: int | None = None
    first_sight: bool = False
    seen_free: float | None = None
    surface: int | None = None
    stands_out: bool | None = None

    def __post_init__(self) -> None:
        for name in ("points", "points_sensor", "centre", "viewpoint"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        object.__setattr__(self, "readings", _frozen(self.readings, dtype=np.int64))

    @property
    def size(self) -> int:
        return len(self.points)


@dataclass(frozen=True, eq=False)
class Claim:
    """What a confirmed mover expects of the next scan: its readings lie
    within ``radius`` of ``centre`` (map frame), its position predicted to
    that scan's stamp. Individuation gives it those readings, whatever the
    grid calls them (paper §Conclusions: "using tracking to aid in
    individuation")."""

    track_id: int
    centre: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _frozen(self.centre))


class TrackerState(str, enum.Enum):
    """Where a tracker stands in the paper's ontology."""

    TRACKING = "tracking"  # followed, no stable shape yet (amorphous)
    MOVING = "moving"  # displacement over the window exceeds the threshold
    MODELLING = "modelling"  # still, accumulating a shape model
    COMPLETE = "complete"  # shape model complete (six bearing buckets)
    CLASSIFIED = "classified"  # matched exactly one category
    UNCERTAIN = "uncertain"  # within δ_C of several categories
    ENDED = "ended"


# What a track is, in the paper's ontology (Figure 5(d)): a mover (seen to move,
# no stable shape model: a pedestrian), an object (still, or classified into a
# shape category), or unknown (too young to say).
TRACK_KINDS = ("mover", "object", "unknown")


@dataclass(frozen=True)
class TrackStatus:
    """One tracker's state after a scan, as written to ``tracks.jsonl``.

    ``moving`` is "moving now"; ``kind`` is one of :data:`TRACK_KINDS`.
    ``radius`` is the last snapshot's (kept through missed scans), so every
    field written is finite. ``missed`` counts the scans in a row, up to this
    one, without a snapshot of the tracker (0: seen in this scan).
    """

    id: int
    x: float
    y: float
    radius: float
    moving: bool
    state: str
    category: int | None = None
    vx: float | None = None
    vy: float | None = None
    age: int = 0
    missed: int = 0
    kind: str = "unknown"

    def __post_init__(self) -> None:
        if self.kind not in TRACK_KINDS:
            raise ValueError(f"track {self.id}: kind must be one of {TRACK_KINDS}, got {self.kind!r}")

    def to_json(self) -> dict:
        out = {
            "id": self.id,
            "x": round(self.x, 4),
            "y": round(self.y, 4),
            "radius": round(self.radius, 4) if math.isfinite(self.radius) else None,
            "moving": self.moving,
            "state": self.state,
            "category": self.category,
            "kind": self.kind,
            "missed": self.missed,
        }
        if self.vx is not None and self.vy is not None:
            out["vx"] = round(self.vx, 4)
            out["vy"] = round(self.vy, 4)
        return out


@dataclass(frozen=True, eq=False)
class TrackObservation:
    """One live tracker T_k after a frame (paper §Tracking).

    ``snapshot`` is T_k(t), the unique clear successor assigned this frame,
    or None when the tracker missed this frame (it survives up to the
    configured number of missing frames). ``position``/``velocity`` are the
    Kalman-filtered estimates when smoothing is on, else the raw centre and
    None.
    """

    track_id: int
    snapshot: Snapshot | None
    moving: bool
    position: np.ndarray
    velocity: np.ndarray | None = None
    started: bool = False
    missed: int = 0
    age: int = 0
    mover: bool = False  # seen to move (a confirmed mover); stays true while it stands, until the track ends
    young: bool = True  # younger than the moving window: too young to say whether it moves
    proven: bool = True  # False for a tracker born at first sight until it shows motion against free space

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _frozen(self.position))
        object.__setattr__(self, "velocity", _frozen(self.velocity))


@dataclass(frozen=True, eq=False)
class TrackingStep:
    """All trackers after one frame; ``ended`` lists trackers that ended in
    it (no successor for too long, or a merge/split)."""

    stamp: float
    scan_index: int
    observations: tuple[TrackObservation, ...]
    ended: tuple[int, ...] = ()
