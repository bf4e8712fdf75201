"""Run a scenario: stream scans with their truth, or write a simulation folder.

:class:`Simulator` yields one :class:`Frame` per laser scan — the
:class:`~objectmap.types.Scan` exactly as the CARMEN reader returns it after a
round trip through ``log.clf`` (ranges to 10⁻⁵ m, poses to 10⁻⁶ m / 10⁻⁷ rad,
stamps to 10⁻⁶ s), plus that scan's ground truth — without keeping the log in
memory. :func:`simulate` writes a folder::

    log.clf      what the robot sensed: ROBOTLASER1 lines (odometry with drift,
                 laser pose = odometry ∘ mounting), or RAWLASER1 lines (the laser
                 alone) for a robot without odometry, and PARAM lines for the laser
    truth.tum    the true sensor pose of every scan, world frame, same stamps
    truth.npz    per-beam hit ids, entity poses and motion (objectmap.sim.truth)
    truth.json   the entities (id, name, kind, class), scenario, seed, laser

Scan k is taken at ``t = k / rate_hz`` for ``t ≤ duration_s``. The same
scenario and seed give the same bytes in every file: all randomness comes
from one :class:`numpy.random.SeedSequence`, split into independent streams
(odometry, range noise, dropouts, mixed pixels, foliage), each drawing a
fixed number of values per scan. Streams are only ever appended to
:data:`STREAMS`: the seed sequence's children go by index, so a new stream
leaves the draws of the older ones, and every older scenario's bytes, as
they were.

Odometry starts at (0, 0, 0), as a robot's wheel odometry does, not at the
true start pose: the world frame is known only to the truth files.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from objectmap.io.carmen import write_carmen
from objectmap.io.tum import write_tum
from objectmap.sim.laser import LaserSensor
from objectmap.sim.scenario import Odometry, Scenario, ScenarioError, load_scenario
from objectmap.sim.truth import MOVING_SPEED_MPS, Entity, Truth, write_truth
from objectmap.sim.world import SimWorld
from objectmap.types import Pose, Scan, wrap_angle

#: The CARMEN reader's default minimum range (``objectmap run`` uses the same
#: through ``sensor.min_range_m``).
MIN_RANGE_M = 0.05
STREAMS = ("odometry", "noise", "dropout", "mixed", "foliage")
FILES = ("log.clf", "truth.tum", "truth.npz", "truth.json")


@dataclass(frozen=True, eq=False)
class Frame:
    """One simulated scan and its truth (world frame).

    ``beam_entity`` is what each beam hit (−1 none, 0 static world, k entity
    k); ``entity_poses`` (E, 3) is NaN for entities not in the world."""

    scan: Scan
    robot_pose: Pose
    sensor_pose: Pose
    beam_entity: np.ndarray
    entity_poses: np.ndarray
    entity_moving: np.ndarray

    @property
    def stamp(self) -> float:
        return self.scan.stamp


@dataclass(frozen=True)
class SimulationSummary:
    """What :func:`simulate` wrote."""

    out_dir: Path
    scenario: str
    seed: int
    scans: int
    duration_s: float
    beams: int
    objects: int
    people: int
    entity_beams: int  # beams (over all scans) that hit an object or person
    wall_s: float
    files: tuple[str, ...] = FILES


def _log_number(v: float, digits: int) -> float:
    """The value a CARMEN log hands back for ``v`` written to ``digits`` decimals."""
    return float(f"{v:.{digits}f}")


def _log_angle(theta: float) -> float:
    # As the reader: wrap only what lies outside [-π, π), keeping the rest bit-exact.
    theta = _log_number(theta, 7)
    return theta if -math.pi <= theta < math.pi else float(wrap_angle(theta))


def _log_pose(p: Pose) -> Pose:
    return Pose(_log_number(p.x, 6), _log_number(p.y, 6), _log_angle(p.theta))


def odometry_step(step: Pose, cfg: Odometry, z: np.ndarray) -> Pose:
    """The odometry increment reported for a true increment ``step`` (robot
    frame), with the biases and the random-walk noise of ``cfg``; ``z`` holds
    four standard normal draws."""
    d = math.hypot(step.x, step.y)
    turn = abs(step.theta)
    sxy = cfg.sigma_xy_m_per_m * math.sqrt(d)
    dtheta = (
        step.theta * (1.0 + cfg.theta_scale_bias)
        + math.radians(cfg.theta_bias_deg_per_m) * d
        + math.radians(cfg.sigma_theta_deg_per_rad) * math.sqrt(turn) * z[2]
        + math.radians(cfg.sigma_theta_deg_per_m) * math.sqrt(d) * z[3]
    )
    k = 1.0 + cfg.scale_bias
    return Pose(step.x * k + sxy * z[0], step.y * k + sxy * z[1], dtheta)


class Simulator:
    """Stream the frames of a scenario (iterate it; each iteration starts
    over, identically). ``seed`` and ``duration_s`` override the scenario's."""

    def __init__(self, scenario: Scenario | str | os.PathLike, seed: int | None = None,
                 duration_s: float | None = None) -> None:
        source = "scenario"
        if not isinstance(scenario, Scenario):
            source = Path(os.fspath(scenario)).name
            scenario = load_scenario(scenario)
        if seed is not None and seed < 0:
            raise ScenarioError(f"--seed: expected an integer ≥ 0, got {seed}")
        if duration_s is not None and not duration_s > 0:
            raise ScenarioError(f"--duration-s: expected a duration > 0 s, got {duration_s}")
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else int(seed)
        self.duration_s = scenario.duration_s if duration_s is None else float(duration_s)
        self.world = SimWorld(scenario, source)
        self.laser = LaserSensor(scenario.laser)
        m = scenario.laser.mounting
        self.mounting = Pose(m.x_m, m.y_m, math.radians(m.theta_deg))
        # The offset as read back from the log's PARAM lines (9 decimals).
        self.sensor_offset = Pose(
            _log_number(self.mounting.x, 9), _log_number(self.mounting.y, 9), _log_angle(_log_number(self.mounting.theta, 9))
        )
        self.max_range = _log_number(scenario.laser.max_range_m, 5)

    # ------------------------------------------------------------ metadata
    @property
    def rate_hz(self) -> float:
        return self.scenario.laser.rate_hz

    @property
    def scans(self) -> int:
        return math.floor(self.duration_s * self.rate_hz + 1e-9) + 1

    def stamp(self, k: int) -> float:
        return _log_number(k / self.rate_hz, 6)

    @property
    def entities(self) -> tuple[Entity, ...]:
        return tuple(Entity(e.id, e.name, e.kind, e.cls) for e in self.world.entities)

    def laser_info(self) -> dict:
        """The laser as truth.json records it."""
        return {
            **self.scenario.laser.model_dump(mode="json"),
            "angle_min_rad": self.laser.angle_min,
            "angle_increment_rad": self.laser.increment,
            "min_range_m": MIN_RANGE_M,
        }

    def carmen_params(self) -> dict[str, float]:
        """PARAM lines describing the laser (the reader takes the geometry from
        the ROBOTLASER1 lines themselves; these document it for other tools)."""
        laser = self.scenario.laser
        return {
            "robot_front_laser_max": float(laser.max_range_m),
            "laser_front_laser_fov": float(laser.fov_deg),
            "laser_front_laser_resolution": float(math.degrees(self.laser.increment)),
        }

    # ------------------------------------------------------------ frames
    def __iter__(self) -> Iterator[Frame]:
        rngs = dict(zip(STREAMS, (np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(len(STREAMS)))))
        cfg = self.scenario.odometry
        n_entities = len(self.world.entities)
        odom = Pose()
        previous: Pose | None = None
        for k in range(self.scans):
            stamp = self.stamp(k)
            robot, _, _ = self.world.robot.at(stamp)
            z = rngs["odometry"].standard_normal(4)  # drawn without odometry too: a fixed count per scan, whatever the robot has
            if previous is not None:
                odom = odom.compose(odometry_step(previous.between(robot), cfg, z))
            previous = robot
            sensor = robot.compose(self.mounting)
            shape, seg_ids, circ_ids, states = self.world.at(stamp)
            ranges, hit = self.laser.measure(shape, seg_ids, circ_ids, sensor, rngs, self.world.foliage)
            poses = np.full((n_entities, 3), np.nan)
            moving = np.zeros(n_entities, dtype=bool)
            for i, st in enumerate(states):
                if st.pose is not None:
                    poses[i] = st.pose.as_array()
                    moving[i] = st.speed > MOVING_SPEED_MPS
            odometry = _log_pose(odom) if cfg.enabled else None
            scan = Scan.from_ranges(
                stamp,
                ranges,
                self.laser.angle_min,
                self.laser.increment,
                self.max_range,
                MIN_RANGE_M,
                odometry=odometry,
                sensor_offset=self.sensor_offset,
                logged_pose=None if odometry is None else _log_pose(odometry.compose(self.sensor_offset)),
                index=k,
            )
            yield Frame(scan, robot, sensor, hit, poses, moving)


def simulate(
    scenario: Scenario | str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    seed: int | None = None,
    duration_s: float | None = None,
) -> SimulationSummary:
    """Simulate ``scenario`` into ``out_dir`` (created): log.clf, truth.tum,
    truth.npz, truth.json, each written atomically."""
    t0 = time.perf_counter()
    sim = Simulator(scenario, seed=seed, duration_s=duration_s)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stamps: list[float] = []
    sensor_poses: list[np.ndarray] = []
    beams: list[np.ndarray] = []
    entity_poses: list[np.ndarray] = []
    entity_moving: list[np.ndarray] = []

    def scans() -> Iterator[Scan]:
        for f in sim:
            stamps.append(f.stamp)
            sensor_poses.append(f.sensor_pose.as_array())
            beams.append(f.beam_entity)
            entity_poses.append(f.entity_poses)
            entity_moving.append(f.entity_moving)
            yield f.scan

    write_carmen(out / "log.clf", scans(), params=sim.carmen_params())
    n, e = len(stamps), len(sim.entities)
    truth = Truth(
        stamps=np.asarray(stamps),
        sensor_poses=np.asarray(sensor_poses).reshape(n, 3),
        beam_entity=np.asarray(beams, dtype=np.int32).reshape(n, sim.laser.cfg.beams),
        entity_poses=np.asarray(entity_poses).reshape(n, e, 3),
        entity_moving=np.asarray(entity_moving, dtype=bool).reshape(n, e),
        entities=sim.entities,
        scenario=sim.scenario.name,
        seed=sim.seed,
        laser=sim.laser_info(),
    )
    write_tum(out / "truth.tum", truth.stamps, truth.sensor_poses)
    write_truth(out, truth)
    return SimulationSummary(
        out_dir=out,
        scenario=sim.scenario.name,
        seed=sim.seed,
        scans=n,
        duration_s=float(truth.stamps[-1] - truth.stamps[0]) if n else 0.0,
        beams=sim.laser.cfg.beams,
        objects=sum(x.kind == "object" for x in sim.entities),
        people=sum(x.kind == "person" for x in sim.entities),
        entity_beams=int((truth.beam_entity > 0).sum()),
        wall_s=time.perf_counter() - t0,
    )
