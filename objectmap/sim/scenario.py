"""Scenario files: the YAML description of a simulated world and run.

A scenario says what the world is made of (walls, furniture, vegetation),
what the robot carries (a laser, drifting odometry or none), where it drives,
and what else lives there over time (objects of the built-in classes,
pedestrians)::

    name: lab
    seed: 1
    duration_s: 100
    world:
      walls: [{points_m: [[-8, -6], [8, -6], [8, 6], [-8, 6]], closed: true}]
      furniture: [{name: pillar, centre_m: [0, 0], radius_m: 0.25}]
      vegetation: [{name: shrub, centre_m: [3, 4], radius_m: 0.4, mean_free_path_m: 2}]
    laser: {fov_deg: 270, beams: 541, rate_hz: 15}
    robot:
      start: {x_m: -6, y_m: -4, theta_deg: 0}
      waypoints:
        - {x_m: 6, y_m: -4}                                  # kind: goto is the default
        - {kind: pause, duration_s: 2}
        - {kind: orbit, centre_m: [4, 0], radius_m: 1.3, turns: 1.1}
    objects:
      - {name: bin, class: recycling_bin, shape: round, appear_s: 20, pose: {x_m: 4, y_m: 0}}
    people:
      - name: ann
        appear_s: 3
        path: [{x_m: -5, y_m: 3}, {x_m: 0, y_m: 3, pause_s: 2}, {x_m: 5, y_m: 3, speed_mps: 0.6}]

A scenario may start from another: ``extends: lab`` (a built-in name, or a
path relative to the file) takes every key of that one, and the file's own
keys replace or, for mappings, refine them (``laser: {beams: 1081}`` keeps the
base laser's other settings).

Every key carries its unit (``_m``, ``_deg``, ``_s``, ``_hz``, ``_mps``);
unknown keys are errors. :func:`load_scenario` takes a path or the name of a
built-in scenario (``objectmap/sim/scenarios/NAME.yaml``) and raises
:class:`ScenarioError` naming the file and the dotted key, e.g.
``lab.yaml: objects[2].class: expected one of 'recycling_bin', 'chair',
'wheelchair', 'small_robot', got 'sofa'``.

The models only check what a single value can get wrong; checks across keys
(unique names, times in order) are in :func:`_check`, with the same kind of
message.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

from objectmap.errors import InputError
from objectmap.userfile import load_yaml_file

OBJECT_CLASSES = ("recycling_bin", "chair", "wheelchair", "small_robot")
BIN_SHAPES = ("round", "square")
WAYPOINT_KINDS = ("goto", "pause", "orbit")

Point = tuple[float, float]


class ScenarioError(InputError):
    """A scenario file (or name) that cannot be used; the message names the
    file and the dotted key and says what was expected."""


class _Model(BaseModel):
    # No coordinate, time or speed of a scenario is meaningfully NaN or infinite (a wall at NaN would vanish).
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True, allow_inf_nan=False)


# ---------------------------------------------------------------------- world
class Wall(_Model):
    """A polyline of wall (a polygon when ``closed``), zero thickness: only the
    faces the laser sees matter."""

    points_m: list[Point] = Field(min_length=2)
    closed: bool = False


class _Outline(_Model):
    """A closed polygon, or a circle given by ``centre_m`` and ``radius_m``."""

    name: str = ""
    polygon_m: list[Point] | None = Field(None, min_length=3)
    centre_m: Point | None = None
    radius_m: float | None = Field(None, gt=0.0)

    @model_validator(mode="after")
    def _one_shape(self) -> _Outline:
        circle = self.centre_m is not None or self.radius_m is not None
        if self.polygon_m is not None and circle:
            raise ValueError("give either polygon_m or centre_m + radius_m, not both")
        if self.polygon_m is None and not (self.centre_m is not None and self.radius_m is not None):
            raise ValueError("expected polygon_m, or both centre_m and radius_m")
        return self


class Furniture(_Outline):
    """Static furniture: a closed polygon, or a circle (a pillar, a round table
    leg)."""


class Vegetation(_Outline):
    """Foliage the laser partly sees through: a circle (a shrub) or a simple
    polygon (a hedge). A beam that enters it is returned by a leaf at a depth
    into it drawn from an exponential law of mean ``mean_free_path_m``, or
    passes through when that depth exceeds the way through, and then hits
    whatever lies behind: a shrub's few returns differ from scan to scan."""

    mean_free_path_m: float = Field(gt=0.0, le=1000.0)

    @field_validator("polygon_m")
    @classmethod
    def _simple(cls, points: list[Point] | None) -> list[Point] | None:
        # Where a beam is inside the foliage is told by which way it crosses each side:
        # that needs an inside, which a flat or self-crossing outline does not have.
        if points is None:
            return points
        v = np.asarray(points, dtype=np.float64)
        w = np.roll(v, -1, axis=0)
        n = len(v)
        for i in range(n):
            for j in range(i + 2, n):
                if i == 0 and j == n - 1:
                    continue  # the first and the last side share a corner
                if _sides_cross(v[i], w[i], v[j], w[j]):
                    raise ValueError(f"expected a simple polygon, but side {i} crosses side {j}")
        if abs(float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))) < 1e-9:
            raise ValueError("expected a polygon that encloses an area, got one of zero area")
        return points


def _sides_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    """Whether segments ab and cd share a point (touching counts)."""

    def side(p, q, r) -> float:
        return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    def within(p, q, r) -> bool:  # r, collinear with pq, lies on it
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])

    d1, d2, d3, d4 = side(c, d, a), side(c, d, b), side(a, b, c), side(a, b, d)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True
    return any(s == 0.0 and within(p, q, r) for s, p, q, r in ((d1, c, d, a), (d2, c, d, b), (d3, a, b, c), (d4, a, b, d)))


class World(_Model):
    walls: list[Wall] = Field(default_factory=list)
    furniture: list[Furniture] = Field(default_factory=list)
    vegetation: list[Vegetation] = Field(default_factory=list)


# ---------------------------------------------------------------------- laser
class MixedPixels(_Model):
    """Where neighbouring beams see surfaces more than ``min_jump_m`` apart in
    depth, one of the two returns, with ``probability``, a range drawn
    uniformly between the two (a beam footprint straddling the edge)."""

    enabled: bool = True
    probability: float = Field(0.3, ge=0.0, le=1.0)
    min_jump_m: float = Field(0.3, gt=0.0)


class Mounting(_Model):
    """The laser's pose on the robot base (CARMEN's front-laser offset)."""

    x_m: float = 0.15
    y_m: float = 0.0
    theta_deg: float = 0.0


class Laser(_Model):
    """A SICK-LMS-like scanner by default: 180° in 181 beams, 30 m, 15 Hz."""

    fov_deg: float = Field(180.0, gt=0.0, le=360.0)
    beams: int = Field(181, ge=2, le=4000)
    max_range_m: float = Field(30.0, gt=0.1, le=200.0)
    rate_hz: float = Field(15.0, gt=0.0, le=100.0)
    range_noise_sigma_m: float = Field(0.01, ge=0.0)
    dropout_probability: float = Field(0.002, ge=0.0, lt=1.0)
    mixed_pixels: MixedPixels = Field(default_factory=MixedPixels)
    mounting: Mounting = Field(default_factory=Mounting)


# ------------------------------------------------------------------ odometry
class Odometry(_Model):
    """Wheel odometry: true motion plus seeded noise and systematic bias.

    The sigmas are random-walk rates: after ``d`` metres the position error
    from noise has σ ≈ ``sigma_xy_m_per_m``·√d, so the drift does not depend
    on the laser rate. The biases are systematic and accumulate linearly
    (a wrong wheel diameter, uneven wheels): they make the drift SLAM fixes.

    ``enabled: false`` is a robot without odometry: the log holds the laser
    alone (RAWLASER1 lines, no pose), as some real robots' logs do.
    """

    enabled: bool = True
    sigma_xy_m_per_m: float = Field(0.01, ge=0.0)
    sigma_theta_deg_per_rad: float = Field(1.0, ge=0.0)
    sigma_theta_deg_per_m: float = Field(0.3, ge=0.0)
    scale_bias: float = Field(0.0, gt=-0.5, lt=0.5)
    theta_scale_bias: float = Field(0.0, gt=-0.5, lt=0.5)
    theta_bias_deg_per_m: float = Field(0.0, ge=-10.0, le=10.0)


# --------------------------------------------------------------------- robot
class StartPose(_Model):
    x_m: float = 0.0
    y_m: float = 0.0
    theta_deg: float = 0.0


class Goto(_Model):
    """Turn in place towards (x_m, y_m), drive there straight, then wait
    ``pause_s``."""

    kind: Literal["goto"] = "goto"
    x_m: float
    y_m: float
    speed_mps: float | None = Field(None, gt=0.0)
    pause_s: float = Field(0.0, ge=0.0)


class Pause(_Model):
    kind: Literal["pause"]
    duration_s: float = Field(gt=0.0)


class Orbit(_Model):
    """Drive to the circle of ``radius_m`` about ``centre_m`` (at bearing
    ``start_deg`` from the centre, default: the nearest point), turn onto it
    and go round ``turns`` times, so an object at the centre is seen from
    every side and its shape model can complete."""

    kind: Literal["orbit"]
    centre_m: Point
    radius_m: float = Field(gt=0.2)
    turns: float = Field(1.0, gt=0.0, le=10.0)
    direction: Literal["ccw", "cw"] = "ccw"
    start_deg: float | None = None
    speed_mps: float | None = Field(None, gt=0.0)


def _waypoint_kind(value: Any) -> str | None:
    kind = value.get("kind", "goto") if isinstance(value, dict) else getattr(value, "kind", None)
    return kind if kind in WAYPOINT_KINDS else None


Waypoint = Annotated[
    Annotated[Goto, Tag("goto")] | Annotated[Pause, Tag("pause")] | Annotated[Orbit, Tag("orbit")],
    Discriminator(
        _waypoint_kind,
        custom_error_type="waypoint_kind",
        custom_error_message="expected kind to be one of 'goto', 'pause', 'orbit'",
    ),
]


class Robot(_Model):
    """A differential-drive base: it turns in place at ``turn_rate_deg_s`` and
    drives straight lines and circular arcs at ``speed_mps``."""

    start: StartPose = Field(default_factory=StartPose)
    speed_mps: float = Field(0.5, gt=0.0, le=5.0)
    turn_rate_deg_s: float = Field(60.0, gt=0.0, le=720.0)
    waypoints: list[Waypoint] = Field(default_factory=list)


# ------------------------------------------------------------------- objects
class ObjectPose(_Model):
    x_m: float
    y_m: float
    theta_deg: float = 0.0


class Move(_Model):
    """From ``start_s``, go through ``path_m`` at ``speed_mps`` and stop at
    its end. With ``turn_with_path`` the object first turns in place to face
    each leg (a wheelchair, a robot); otherwise it slides keeping its
    orientation (a pushed bin)."""

    start_s: float = Field(ge=0.0)
    path_m: list[Point] = Field(min_length=1)
    speed_mps: float = Field(0.4, gt=0.0, le=5.0)
    turn_with_path: bool = False
    turn_rate_deg_s: float = Field(90.0, gt=0.0, le=720.0)


class SceneObject(_Model):
    """One object of a built-in class (see :mod:`objectmap.sim.world`): it
    appears at ``appear_s`` standing at ``pose``, makes its ``moves`` and
    leaves at ``leave_s`` (never, by default). ``scale`` multiplies the
    class's dimensions; ``shape`` picks a recycling bin's body."""

    name: str = Field(min_length=1)
    cls: Literal["recycling_bin", "chair", "wheelchair", "small_robot"] = Field(alias="class")
    shape: Literal["round", "square"] | None = None
    scale: float = Field(1.0, gt=0.2, le=5.0)
    appear_s: float = Field(0.0, ge=0.0)
    pose: ObjectPose
    moves: list[Move] = Field(default_factory=list)
    leave_s: float | None = Field(None, gt=0.0)


# -------------------------------------------------------------------- people
class PathPoint(_Model):
    """A point of a walk; ``speed_mps`` (when given) is the walking speed from
    this point on, ``pause_s`` how long the person stands here."""

    x_m: float
    y_m: float
    speed_mps: float | None = Field(None, gt=0.0, le=3.0)
    pause_s: float = Field(0.0, ge=0.0)


class Person(_Model):
    """A pedestrian as the laser sees one at shin height: two legs of
    ``leg_radius_m``, ``leg_spacing_m`` apart side by side, swinging
    ``swing_m`` forward and back in antiphase, one gait cycle (two steps)
    per ``gait_cycle_m`` walked. Appears at the first path point at
    ``appear_s``; leaves at ``leave_s``, by default on reaching the last."""

    name: str = Field(min_length=1)
    appear_s: float = Field(0.0, ge=0.0)
    leave_s: float | None = Field(None, gt=0.0)
    speed_mps: float = Field(1.2, gt=0.0, le=3.0)
    path: list[PathPoint] = Field(min_length=1)
    leg_radius_m: float = Field(0.06, gt=0.0, le=0.3)
    leg_spacing_m: float = Field(0.25, ge=0.0, le=1.0)
    swing_m: float = Field(0.15, ge=0.0, le=0.6)
    gait_cycle_m: float = Field(1.2, gt=0.1, le=5.0)


# ------------------------------------------------------------------ scenario
class Scenario(_Model):
    name: str = Field(min_length=1)
    description: str = ""
    seed: int = Field(0, ge=0)
    duration_s: float = Field(gt=0.0, le=3600.0)
    world: World
    laser: Laser = Field(default_factory=Laser)
    odometry: Odometry = Field(default_factory=Odometry)
    robot: Robot = Field(default_factory=Robot)
    objects: list[SceneObject] = Field(default_factory=list)
    people: list[Person] = Field(default_factory=list)


# ------------------------------------------------------------------- loading
def scenarios_folder() -> Path:
    """Where the built-in scenarios live (package data)."""
    return Path(str(resources.files("objectmap.sim") / "scenarios"))


def builtin_scenarios() -> dict[str, Path]:
    """Built-in scenario name → its YAML file."""
    folder = scenarios_folder()
    return {p.stem: p for p in sorted(folder.glob("*.yaml"))} if folder.is_dir() else {}


def load_scenario(path_or_name: str | os.PathLike) -> Scenario:
    """Read a scenario from a YAML file, or by the name of a built-in one."""
    text = os.fspath(path_or_name)
    path = Path(text)
    if not path.exists():
        builtins = builtin_scenarios()
        if text in builtins:
            path = builtins[text]
        else:
            names = ", ".join(builtins) or "none"
            raise ScenarioError(f"{text}: no such file, and not a built-in scenario (built-in: {names})")
    if path.is_dir():
        raise ScenarioError(f"{path}: a folder, expected a scenario YAML file")
    return scenario_from_dict(_load_extended(path, ()), source=path.name)


def _load_extended(path: Path, chain: tuple[Path, ...]) -> Any:
    """A scenario file's mapping, with ``extends: BASE`` (a built-in name or a
    path relative to the file) resolved: the file's keys are merged into the
    base's, mappings key by key, anything else (lists included) replaced."""
    data = load_yaml_file(path, ScenarioError, "scenario")
    if not isinstance(data, dict) or "extends" not in data:
        return data
    base_name = data.pop("extends")
    if not isinstance(base_name, str) or not base_name:
        raise ScenarioError(f"{path.name}: extends: expected the name of a built-in scenario or a YAML path, "
                            f"got {base_name!r}")
    base_path = path.parent / base_name
    if not base_path.is_file():
        builtins = builtin_scenarios()
        if base_name not in builtins:
            raise ScenarioError(f"{path.name}: extends: {base_name!r} is neither a file next to it nor a built-in "
                                f"scenario ({', '.join(builtins) or 'none'})")
        base_path = builtins[base_name]
    chain = (*chain, path.resolve())
    if base_path.resolve() in chain:
        cycle = " -> ".join(p.name for p in (*chain, base_path))
        raise ScenarioError(f"{chain[0].name}: extends: a cycle ({cycle})")
    base = _load_extended(base_path, chain)
    if not isinstance(base, dict):
        raise ScenarioError(f"{base_path.name}: expected a mapping at the top level (extended by {path.name})")
    return _merged(base, data)


def _merged(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def scenario_from_dict(data: Any, source: str = "scenario") -> Scenario:
    """Validate a parsed scenario; ``source`` names it in error messages."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a mapping (name, duration_s, world, ...) at the top level, "
                            f"got {type(data).__name__}")
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format_errors(source, exc)) from None
    _check(scenario, source)
    return scenario


def _key(loc: tuple) -> str:
    """``('objects', 2, 'class')`` → ``objects[2].class``; the union tags
    pydantic puts in waypoint locations are dropped."""
    out = ""
    prev: Any = None
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif isinstance(prev, int) and part in WAYPOINT_KINDS:
            continue
        else:
            out += ("." if out else "") + str(part)
        prev = part
    return out


def _describe(err: dict) -> str:
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    if kind == "literal_error":
        return f"expected one of {ctx.get('expected', '').replace(' or ', ', ')}"
    if kind == "missing":
        return "required, missing"
    if kind == "extra_forbidden":
        return "unknown key"
    for bound, word in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
        if bound in ctx:
            return f"expected a number {word} {ctx[bound]}"
    msg = str(err.get("msg", kind))
    return msg.removeprefix("Value error, ")


def _format_errors(source: str, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        key = _key(tuple(err.get("loc", ())))
        got = err.get("input")
        shown = "" if err.get("type") == "missing" or isinstance(got, (dict, list)) else f", got {got!r}"
        lines.append(f"{source}: {key or '(top level)'}: {_describe(err)}{shown}")
    return "\n".join(lines)


def _check(s: Scenario, source: str) -> None:
    """Checks across keys, with the same messages as the model's."""

    def fail(key: str, what: str) -> None:
        raise ScenarioError(f"{source}: {key}: {what}")

    seen: dict[str, str] = {}
    for group, items in (("objects", s.objects), ("people", s.people)):
        for i, item in enumerate(items):
            key = f"{group}[{i}].name"
            if item.name in seen:
                fail(key, f"{item.name!r} is already the name of {seen[item.name]}; names must be unique")
            seen[item.name] = key.removesuffix(".name")
    for i, o in enumerate(s.objects):
        if o.shape is not None and o.cls != "recycling_bin":
            fail(f"objects[{i}].shape", f"only a recycling_bin has a shape (round or square), not a {o.cls}")
        if o.leave_s is not None and o.leave_s <= o.appear_s:
            fail(f"objects[{i}].leave_s", f"expected a time after appear_s ({o.appear_s}), got {o.leave_s}")
        for j, m in enumerate(o.moves):
            if m.start_s < o.appear_s:
                fail(f"objects[{i}].moves[{j}].start_s", f"expected a time at or after appear_s ({o.appear_s}), got {m.start_s}")
            if j and m.start_s < o.moves[j - 1].start_s:
                fail(f"objects[{i}].moves[{j}].start_s", f"expected moves in time order, but moves[{j - 1}] starts at "
                     f"{o.moves[j - 1].start_s}")
    for i, p in enumerate(s.people):
        if p.leave_s is not None and p.leave_s <= p.appear_s:
            fail(f"people[{i}].leave_s", f"expected a time after appear_s ({p.appear_s}), got {p.leave_s}")
