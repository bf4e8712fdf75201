"""The simulated world: geometry, the built-in object classes, and motion.

Everything the laser can hit is a **primitive**: a line segment
``[x1, y1, x2, y2]`` or a circle ``[cx, cy, r]``. Walls and furniture are
fixed primitives (hit id 0, :data:`~objectmap.sim.truth.STATIC_WORLD`); each
object or person is an **entity** (hit id k ≥ 1) whose primitives are its
class shape placed at its pose of the moment. Vegetation is :class:`Foliage`,
a region rather than a surface: the sides of its polygons (turned
counter-clockwise, so a beam crossing a side knows whether it enters or
leaves) and its circles, each with the rate 1/mean free path at which a beam
inside meets a leaf. It never moves; what it returns is the static world too.

Motion is planned once, not simulated: the robot's waypoints, each object's
schedule and each person's walk are compiled into a :class:`Timeline`, a
list of legs (stand, turn in place, straight line, circular arc) with exact
closed-form poses, so the pose at any time is a lookup and two runs of a
scenario move everything identically whatever the laser rate.

Object classes (local frame: x forward, metres, before ``scale``), after the
paper's Figure 4 — the shapes a laser sees at about 30 cm above the floor:

``recycling_bin``
    one body: a circle of radius 0.25 (``round``) or a 0.45 × 0.45 box
    (``square``);
``chair``
    four legs of radius 0.02 at the corners of a 0.44 m square;
``wheelchair``
    two large wheels seen edge-on (0.56 × 0.04 boxes, 0.5 m apart centre to
    centre, so less than the paper's δ_I = 0.5 m between their inner faces
    and one snapshot from behind), two casters (radius 0.04) in front and a
    0.32 m footrest ahead of them;
``small_robot``
    a 0.6 × 0.45 body with four 0.22 × 0.08 wheels standing out at its sides.
"""

from __future__ import annotations

import bisect
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from objectmap.sim.scenario import (
    Goto,
    Orbit,
    Pause,
    Person,
    Scenario,
    ScenarioError,
    SceneObject,
)
from objectmap.types import Pose, wrap_angle

#: People turn quickly where their path bends (they do not turn on the spot
#: like a robot, but a turn of a fraction of a second keeps the legs from
#: jumping sideways in one scan).
PERSON_TURN_RATE_DEG_S = 360.0
#: Closer than this to a target, a goto/orbit entry needs no straight leg.
ARRIVED_M = 1e-6


# ----------------------------------------------------------------- geometry
@dataclass(frozen=True, eq=False)
class Shape:
    """Primitives in one frame: ``segments`` (S, 4) and ``circles`` (C, 3)."""

    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        seg = np.asarray(self.segments, dtype=np.float64).reshape(-1, 4)
        circ = np.asarray(self.circles, dtype=np.float64).reshape(-1, 3)
        for a in (seg, circ):
            a.flags.writeable = False
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "circles", circ)

    @property
    def size(self) -> int:
        return len(self.segments) + len(self.circles)

    def placed(self, pose: Pose) -> Shape:
        """This shape moved from its local frame to ``pose``."""
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        rot = np.array([[c, s], [-s, c]])  # row vectors: p @ rot = R p
        t = np.array([pose.x, pose.y])
        seg = np.hstack((self.segments[:, :2] @ rot + t, self.segments[:, 2:] @ rot + t))
        circ = np.column_stack((self.circles[:, :2] @ rot + t, self.circles[:, 2]))
        return Shape(seg, circ)

    def scaled(self, k: float) -> Shape:
        return Shape(self.segments * k, self.circles * k)

    @staticmethod
    def union(shapes: Sequence[Shape]) -> Shape:
        if not shapes:
            return Shape()
        return Shape(np.vstack([s.segments for s in shapes]), np.vstack([s.circles for s in shapes]))


def polyline_segments(points, closed: bool = False) -> np.ndarray:
    """Segments joining consecutive points, and the last to the first if ``closed``."""
    v = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    end = np.roll(v, -1, axis=0) if closed else v[1:]
    start = v if closed else v[:-1]
    seg = np.hstack((start, end))
    return seg[np.any(seg[:, :2] != seg[:, 2:], axis=1)]  # drop zero-length sides


def box(cx: float, cy: float, length: float, width: float) -> Shape:
    """An axis-aligned ``length`` (x) × ``width`` (y) rectangle centred on (cx, cy)."""
    hl, hw = length / 2.0, width / 2.0
    corners = [(cx - hl, cy - hw), (cx + hl, cy - hw), (cx + hl, cy + hw), (cx - hl, cy + hw)]
    return Shape(polyline_segments(corners, closed=True))


def circle(cx: float, cy: float, r: float) -> Shape:
    return Shape(circles=[[cx, cy, r]])


def object_shape(cls: str, shape: str | None = None, scale: float = 1.0) -> Shape:
    """The local-frame shape of a built-in class (module doc)."""
    if cls == "recycling_bin":
        body = box(0.0, 0.0, 0.45, 0.45) if shape == "square" else circle(0.0, 0.0, 0.25)
        parts = [body]
    elif cls == "chair":
        parts = [circle(sx * 0.22, sy * 0.22, 0.02) for sx in (-1, 1) for sy in (-1, 1)]
    elif cls == "wheelchair":
        parts = [box(-0.1, sy * 0.25, 0.56, 0.04) for sy in (-1, 1)]
        parts += [circle(0.28, sy * 0.2, 0.04) for sy in (-1, 1)]
        parts.append(box(0.46, 0.0, 0.06, 0.32))
    elif cls == "small_robot":
        parts = [box(0.0, 0.0, 0.6, 0.45)]
        parts += [box(sx * 0.2, sy * 0.265, 0.22, 0.08) for sx in (-1, 1) for sy in (-1, 1)]
    else:
        raise ValueError(f"unknown object class {cls!r}")
    return Shape.union(parts).scaled(scale)


@dataclass(frozen=True, eq=False)
class Foliage:
    """Vegetation: polygon sides ``segments`` (S, 4), each polygon
    counter-clockwise, and ``circles`` (C, 3), with the leaf rate (1/m, the
    inverse of the mean free path) of the foliage each belongs to."""

    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    segment_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    circle_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        arrays = {
            "segments": np.asarray(self.segments, dtype=np.float64).reshape(-1, 4),
            "segment_rate": np.asarray(self.segment_rate, dtype=np.float64).reshape(-1),
            "circles": np.asarray(self.circles, dtype=np.float64).reshape(-1, 3),
            "circle_rate": np.asarray(self.circle_rate, dtype=np.float64).reshape(-1),
        }
        if len(arrays["segments"]) != len(arrays["segment_rate"]) or len(arrays["circles"]) != len(arrays["circle_rate"]):
            raise ValueError("foliage: one rate per segment and per circle")
        for name, a in arrays.items():
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def size(self) -> int:
        return len(self.segments) + len(self.circles)


def foliage(scenario: Scenario) -> Foliage:
    """The scenario's vegetation (see :class:`~objectmap.sim.scenario.Vegetation`)."""
    segs, seg_rate, circles, circle_rate = [], [], [], []
    for v in scenario.world.vegetation:
        rate = 1.0 / v.mean_free_path_m
        if v.polygon_m is not None:
            pts = np.asarray(v.polygon_m, dtype=np.float64)
            nxt = np.roll(pts, -1, axis=0)
            if np.sum(pts[:, 0] * nxt[:, 1] - nxt[:, 0] * pts[:, 1]) < 0.0:
                pts = pts[::-1]
            sides = polyline_segments(pts, closed=True)
            segs.append(sides)
            seg_rate.append(np.full(len(sides), rate))
        else:
            circles.append([v.centre_m[0], v.centre_m[1], v.radius_m])
            circle_rate.append(rate)
    return Foliage(
        np.vstack(segs) if segs else np.zeros((0, 4)),
        np.concatenate(seg_rate) if seg_rate else np.zeros(0),
        np.array(circles).reshape(-1, 3),
        np.array(circle_rate),
    )


def static_shape(scenario: Scenario) -> Shape:
    """Walls and furniture: the part of the world that never moves."""
    segs = [polyline_segments(w.points_m, w.closed) for w in scenario.world.walls]
    circles = []
    for f in scenario.world.furniture:
        if f.polygon_m is not None:
            segs.append(polyline_segments(f.polygon_m, closed=True))
        else:
            circles.append([f.centre_m[0], f.centre_m[1], f.radius_m])
    return Shape(np.vstack(segs) if segs else np.zeros((0, 4)), np.array(circles).reshape(-1, 3))


# ------------------------------------------------------------------- motion
@dataclass(frozen=True)
class Leg:
    """One piece of a planned motion over ``t0 ≤ t < t1``.

    ``kind`` is ``stay``, ``turn`` (heading changes at ``omega`` rad/s),
    ``line`` (velocity ``vx, vy``; heading stays ``theta0``) or ``arc``
    (round ``centre`` at ``radius``, bearing from ``bearing0`` at ``omega``
    rad/s, heading along the circle). ``s0`` is the distance travelled
    before the leg (a person's gait phase follows it)."""

    kind: str
    t0: float
    t1: float
    x0: float
    y0: float
    theta0: float
    s0: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    omega: float = 0.0
    centre: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0
    bearing0: float = 0.0

    @property
    def speed(self) -> float:
        if self.kind == "line":
            return math.hypot(self.vx, self.vy)
        if self.kind == "arc":
            return abs(self.omega) * self.radius
        return 0.0

    def at(self, t: float) -> tuple[Pose, float, float]:
        """(pose, distance travelled, speed) at ``t`` (clamped to the leg)."""
        dt = min(max(t - self.t0, 0.0), self.t1 - self.t0)
        if self.kind == "turn":
            return Pose(self.x0, self.y0, float(wrap_angle(self.theta0 + self.omega * dt))), self.s0, 0.0
        if self.kind == "line":
            v = self.speed
            return Pose(self.x0 + self.vx * dt, self.y0 + self.vy * dt, self.theta0), self.s0 + v * dt, v
        if self.kind == "arc":
            b = self.bearing0 + self.omega * dt
            x = self.centre[0] + self.radius * math.cos(b)
            y = self.centre[1] + self.radius * math.sin(b)
            heading = b + math.copysign(math.pi / 2.0, self.omega)
            return Pose(x, y, float(wrap_angle(heading))), self.s0 + self.speed * dt, self.speed
        return Pose(self.x0, self.y0, self.theta0), self.s0, 0.0


class Timeline:
    """A planned motion: contiguous :class:`Leg` s from ``start`` on; before
    the first leg the first pose holds, after the last the last pose holds."""

    def __init__(self, legs: Sequence[Leg]) -> None:
        if not legs:
            raise ValueError("a timeline needs at least one leg")
        self.legs = tuple(legs)
        self._t0 = [leg.t0 for leg in self.legs]

    @property
    def end_s(self) -> float:
        """When the last finite leg ends (the plan is done; it holds from here)."""
        finite = [leg.t1 for leg in self.legs if math.isfinite(leg.t1)]
        return finite[-1] if finite else self.legs[0].t0

    def at(self, t: float) -> tuple[Pose, float, float]:
        i = max(0, bisect.bisect_right(self._t0, t) - 1)
        return self.legs[i].at(t)


class _Planner:
    """Builds a :class:`Timeline` leg by leg from a start time and pose."""

    def __init__(self, t: float, pose: Pose) -> None:
        self.t = t
        self.pose = pose
        self.s = 0.0
        self.legs: list[Leg] = []

    def _add(self, leg: Leg) -> None:
        self.legs.append(leg)
        self.t = leg.t1
        self.pose, self.s, _ = leg.at(leg.t1)

    def stay(self, duration: float) -> None:
        if duration > 0:
            p = self.pose
            self._add(Leg("stay", self.t, self.t + duration, p.x, p.y, p.theta, self.s))

    def stay_until(self, t: float) -> None:
        self.stay(t - self.t)

    def turn_to(self, theta: float, rate: float) -> None:
        delta = float(wrap_angle(theta - self.pose.theta))
        if abs(delta) < 1e-12:
            return
        p = self.pose
        self._add(Leg("turn", self.t, self.t + abs(delta) / rate, p.x, p.y, p.theta, self.s,
                      omega=math.copysign(rate, delta)))
        # Land exactly on the requested heading, not on its float re-derivation.
        self.pose = Pose(p.x, p.y, float(wrap_angle(theta)))

    def line_to(self, x: float, y: float, speed: float) -> None:
        p = self.pose
        dx, dy = x - p.x, y - p.y
        d = math.hypot(dx, dy)
        if d < ARRIVED_M:
            return
        self._add(Leg("line", self.t, self.t + d / speed, p.x, p.y, p.theta, self.s,
                      vx=dx / d * speed, vy=dy / d * speed))
        self.pose = Pose(x, y, p.theta)

    def drive_to(self, x: float, y: float, speed: float, turn_rate: float) -> None:
        """Turn to face (x, y), then drive there."""
        p = self.pose
        if math.hypot(x - p.x, y - p.y) < ARRIVED_M:
            return
        self.turn_to(math.atan2(y - p.y, x - p.x), turn_rate)
        self.line_to(x, y, speed)

    def arc(self, centre: tuple[float, float], radius: float, sweep: float, speed: float) -> None:
        """Round ``centre`` through ``sweep`` radians (ccw if positive), from
        the current pose's bearing; the pose must be on the circle, tangent."""
        p = self.pose
        b0 = math.atan2(p.y - centre[1], p.x - centre[0])
        omega = math.copysign(speed / radius, sweep)
        self._add(Leg("arc", self.t, self.t + abs(sweep) / abs(omega), p.x, p.y, p.theta, self.s,
                      omega=omega, centre=(float(centre[0]), float(centre[1])), radius=radius, bearing0=b0))

    def timeline(self) -> Timeline:
        self.stay(math.inf)
        return Timeline(self.legs)


def robot_timeline(scenario: Scenario) -> Timeline:
    """The robot base's planned motion (see :class:`~objectmap.sim.scenario.Robot`)."""
    robot = scenario.robot
    st = robot.start
    plan = _Planner(0.0, Pose(st.x_m, st.y_m, math.radians(st.theta_deg)))
    rate = math.radians(robot.turn_rate_deg_s)
    for w in robot.waypoints:
        speed = w.speed_mps if not isinstance(w, Pause) and w.speed_mps is not None else robot.speed_mps
        if isinstance(w, Goto):
            plan.drive_to(w.x_m, w.y_m, speed, rate)
            plan.stay(w.pause_s)
        elif isinstance(w, Pause):
            plan.stay(w.duration_s)
        elif isinstance(w, Orbit):
            cx, cy = w.centre_m
            p = plan.pose
            if w.start_deg is not None:
                b0 = math.radians(w.start_deg)
            elif math.hypot(p.x - cx, p.y - cy) > 1e-9:
                b0 = math.atan2(p.y - cy, p.x - cx)
            else:
                b0 = p.theta
            plan.drive_to(cx + w.radius_m * math.cos(b0), cy + w.radius_m * math.sin(b0), speed, rate)
            sign = 1.0 if w.direction == "ccw" else -1.0
            plan.turn_to(b0 + sign * math.pi / 2.0, rate)
            # A differential drive on a circle turns at v/R: keep that within the turn rate.
            v = min(speed, rate * w.radius_m)
            plan.arc((cx, cy), w.radius_m, sign * 2.0 * math.pi * w.turns, v)
    return plan.timeline()


def object_timeline(obj: SceneObject, source: str = "scenario", index: int = 0) -> Timeline:
    """An object's planned motion from ``appear_s`` on."""
    p = obj.pose
    plan = _Planner(obj.appear_s, Pose(p.x_m, p.y_m, math.radians(p.theta_deg)))
    for j, m in enumerate(obj.moves):
        if m.start_s < plan.t - 1e-9:
            raise ScenarioError(
                f"{source}: objects[{index}].moves[{j}].start_s: expected a time at or after {plan.t:.3f} s, "
                f"when the previous move ends, got {m.start_s}"
            )
        plan.stay_until(m.start_s)
        rate = math.radians(m.turn_rate_deg_s)
        for x, y in m.path_m:
            if m.turn_with_path:
                plan.drive_to(x, y, m.speed_mps, rate)
            else:
                plan.line_to(x, y, m.speed_mps)
    return plan.timeline()


def person_timeline(person: Person) -> Timeline:
    """A person's walk from ``appear_s``: along the path, turning quickly at
    bends, standing ``pause_s`` at points; speeds change where a point says."""
    first = person.path[0]
    heading = 0.0
    if len(person.path) > 1:
        nxt = person.path[1]
        heading = math.atan2(nxt.y_m - first.y_m, nxt.x_m - first.x_m)
    plan = _Planner(person.appear_s, Pose(first.x_m, first.y_m, heading))
    speed = first.speed_mps or person.speed_mps
    plan.stay(first.pause_s)
    rate = math.radians(PERSON_TURN_RATE_DEG_S)
    for point in person.path[1:]:
        plan.drive_to(point.x_m, point.y_m, speed, rate)
        speed = point.speed_mps or speed
        plan.stay(point.pause_s)
    return plan.timeline()


# ------------------------------------------------------------------ entities
@dataclass(frozen=True, eq=False)
class EntityState:
    """Where an entity is at one instant; ``pose`` is None while it is absent."""

    pose: Pose | None
    speed: float
    shape: Shape | None


class SimEntity(ABC):
    """An object or a person: its id (≥ 1), timeline and presence interval;
    subclasses say what shape it has at a pose."""

    def __init__(self, entity_id: int, name: str, kind: str, cls: str, timeline: Timeline,
                 appear_s: float, leave_s: float) -> None:
        self.id = entity_id
        self.name = name
        self.kind = kind
        self.cls = cls
        self.timeline = timeline
        self.appear_s = appear_s
        self.leave_s = leave_s

    def present(self, t: float) -> bool:
        return self.appear_s <= t < self.leave_s

    @abstractmethod
    def shape_at(self, pose: Pose, distance: float) -> Shape:
        """The primitives at ``pose``, ``distance`` metres into its motion."""

    def state(self, t: float) -> EntityState:
        if not self.present(t):
            return EntityState(None, 0.0, None)
        pose, s, speed = self.timeline.at(t)
        return EntityState(pose, speed, self.shape_at(pose, s))


class ObjectEntity(SimEntity):
    def __init__(self, entity_id: int, obj: SceneObject, source: str, index: int) -> None:
        leave = obj.leave_s if obj.leave_s is not None else math.inf
        super().__init__(entity_id, obj.name, "object", obj.cls, object_timeline(obj, source, index), obj.appear_s, leave)
        self.local = object_shape(obj.cls, obj.shape, obj.scale)

    def shape_at(self, pose: Pose, distance: float) -> Shape:
        return self.local.placed(pose)


class PersonEntity(SimEntity):
    """Two legs; the entity pose is their midpoint, heading along the walk."""

    def __init__(self, entity_id: int, person: Person) -> None:
        timeline = person_timeline(person)
        leave = person.leave_s if person.leave_s is not None else timeline.end_s
        if leave <= person.appear_s:  # a one-point path and no leave_s: stands for good
            leave = math.inf
        super().__init__(entity_id, person.name, "person", "person", timeline, person.appear_s, leave)
        self.person = person

    def leg_offsets(self, distance: float) -> np.ndarray:
        """(2, 2) leg centres in the person's frame (x forward, y left) after
        walking ``distance``: side by side, swinging in antiphase."""
        p = self.person
        phase = 2.0 * math.pi * distance / p.gait_cycle_m
        forward = p.swing_m * math.sin(phase)
        return np.array([[forward, p.leg_spacing_m / 2.0], [-forward, -p.leg_spacing_m / 2.0]])

    def shape_at(self, pose: Pose, distance: float) -> Shape:
        legs = pose.transform(self.leg_offsets(distance))
        r = self.person.leg_radius_m
        return Shape(circles=np.column_stack((legs, [r, r])))


def build_entities(scenario: Scenario, source: str = "scenario") -> tuple[SimEntity, ...]:
    """Objects first (ids 1..), then people, in file order."""
    out: list[SimEntity] = []
    for i, obj in enumerate(scenario.objects):
        out.append(ObjectEntity(len(out) + 1, obj, source, i))
    for person in scenario.people:
        out.append(PersonEntity(len(out) + 1, person))
    return tuple(out)


class SimWorld:
    """The static primitives plus the entities, assembled per instant, and
    the vegetation."""

    def __init__(self, scenario: Scenario, source: str = "scenario") -> None:
        self.static = static_shape(scenario)
        self.foliage = foliage(scenario)
        self.entities = build_entities(scenario, source)
        self.robot = robot_timeline(scenario)

    def at(self, t: float) -> tuple[Shape, np.ndarray, np.ndarray, list[EntityState]]:
        """Everything at time ``t``: the primitives, the hit id of each segment
        and of each circle (0 static, k entity), and each entity's state."""
        states = [e.state(t) for e in self.entities]
        shapes = [self.static]
        seg_ids = [np.zeros(len(self.static.segments), dtype=np.int32)]
        circ_ids = [np.zeros(len(self.static.circles), dtype=np.int32)]
        for e, st in zip(self.entities, states):
            if st.shape is not None:
                shapes.append(st.shape)
                seg_ids.append(np.full(len(st.shape.segments), e.id, dtype=np.int32))
                circ_ids.append(np.full(len(st.shape.circles), e.id, dtype=np.int32))
        return Shape.union(shapes), np.concatenate(seg_ids), np.concatenate(circ_ids), states
