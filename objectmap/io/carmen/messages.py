"""The CARMEN messages this reader knows: their names and fields, the limits, and the laser geometry of the old ones."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from objectmap.types import Pose, wrap_angle

DEFAULT_MAX_RANGE_M = 81.0  # SICK LMS cm-mode "no echo" is 81.91 m (81.83 m in Intel)
STAMP_TOLERANCE_S = 1e-3  # how far a scan may step back in time before it is an error
ODOM_WAIT_S = 2.0  # longest a RAWLASER scan waits for an ODOM after its stamp
MAX_PENDING_SCANS = 256  # bound on RAWLASER scans waiting for odometry
ODOM_HISTORY = 256  # ODOM messages kept for interpolation
MAX_OFFSET_M = 1.0  # a derived laser offset longer than this is not a mounting offset
MAX_LINE_BYTES = 1 << 20  # a 10,000-beam ROBOTLASER1 with remissions is ~200 kB
MAX_WARNINGS = 10
MAX_MESSAGE_NAMES = 64  # distinct message names counted before lumping into "(other)"
_LISTED_UNKNOWN = 5  # unknown message names a "no scans" error lists
_HEAD_BYTES = 4096  # what is sniffed to tell text from binary

_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
#: Message names of CARMEN and its descendants (GMapping, the Radish logs) that
#: carry nothing this reader uses; any other name is reported as unknown.
KNOWN_MESSAGES = frozenset({
    "ODOM", "PARAM", "TRUEPOS", "SYNC", "NEFF", "GPSNMEA", "GPS", "SONAR", "BUMPER", "IR", "VELOCITY",
    "BASE_VELOCITY", "VECTORMOVE", "ROBOTVELOCITY", "POSITION", "SCANMARK", "POSITIONLASER", "SIMULATOR",
    "REMISSIONFLASER", "REMISSIONRLASER", "REMISSIONLASER3", "REMISSIONLASER4", "LASER5", "RAWLASER5", "IMU",
    "FIDUCIAL", "TIME", "COMMENT",
})

_LASER_MESSAGES: dict[str, tuple[int, str]] = {
    "FLASER": (1, "old"),
    "RLASER": (2, "old"),
    "ROBOTLASER1": (1, "robot"),
    "ROBOTLASER2": (2, "robot"),
    "RAWLASER1": (1, "raw"),
    "RAWLASER2": (2, "raw"),
    "RAWLASER3": (3, "raw"),
    "RAWLASER4": (4, "raw"),
}
_LASER_WORD = {1: "front", 2: "rear", 3: "laser3", 4: "laser4"}
_OLD_TRAILING = "x y theta odom_x odom_y odom_theta ipc_timestamp ipc_hostname logger_timestamp"
_ROBOT_TRAILING = (
    "laser_pose_x laser_pose_y laser_pose_theta robot_pose_x robot_pose_y robot_pose_theta "
    "tv rv forward_safety side_safety turn_axis ipc_timestamp ipc_hostname logger_timestamp"
)
_RAW_TRAILING = "ipc_timestamp ipc_hostname logger_timestamp"
_NEW_HEADER = ("laser_type", "start_angle", "fov", "angular_res", "max_range", "accuracy", "remission_mode")


# ---------------------------------------------------------------- geometry
def _wrap(theta: float) -> float:
    """Wrap into [-π, π), leaving angles already inside untouched (so values
    read from a log come back bit-exact instead of re-rounded by the modulo)."""
    return theta if -math.pi <= theta < math.pi else float(wrap_angle(theta))


def guess_old_laser_geometry(
    num_beams: int, fov_rad: float | None = None, resolution_rad: float | None = None
) -> tuple[float, float]:
    """(angle_min, angle_increment) of an old-style FLASER/RLASER message.

    Without PARAMs this is CARMEN's SICK guess: the first beam at −π/2 and
    1°, 0.5° or 0.25° between beams for 180/181, 360/361, 400/401 readings
    (the even counts are the device with its last beam dropped); else π
    spread over the n−1 gaps. A resolution PARAM sets the increment; a fov
    PARAM sets the span and centres it on forward."""
    if num_beams < 1:
        raise ValueError(f"num_beams must be at least 1, got {num_beams}")
    gaps = max(num_beams - 1, 1)
    if fov_rad is not None:
        increment = resolution_rad if resolution_rad is not None else fov_rad / gaps
        return -0.5 * fov_rad, increment
    if resolution_rad is not None:
        increment = resolution_rad
    elif num_beams in (180, 181):
        increment = math.radians(1.0)
    elif num_beams in (360, 361):
        increment = math.radians(0.5)
    elif num_beams in (400, 401):
        increment = math.radians(0.25)
    else:
        return -0.5 * math.pi, math.pi / gaps
    # An odd SICK count spans (n-1) increments; an even one is the odd device
    # minus its last beam, so its nominal span is n increments.
    span = increment * (num_beams if num_beams % 2 == 0 else num_beams - 1)
    return -0.5 * span, increment





# ---------------------------------------------------------------- records
@dataclass(frozen=True, slots=True)
class _LaserRecord:
    """A parsed laser line with everything its Scan needs except, for a
    RAWLASER line, the odometry (filled in from ODOM messages later)."""

    stamp: float
    ranges: np.ndarray
    angle_min: float
    increment: float
    max_range: float
    offset: Pose
    odometry: Pose | None = None
    logged_pose: Pose | None = None


@dataclass
class _LaserParams:
    """The PARAM values that shape the chosen laser's scans."""

    offset_x: float | None = None
    offset_y: float | None = None
    offset_theta: float | None = None
    max_range: float | None = None
    fov_rad: float | None = None
    resolution_rad: float | None = None

    def offset(self) -> Pose | None:
        if self.offset_x is None and self.offset_y is None and self.offset_theta is None:
            return None
        return Pose(self.offset_x or 0.0, self.offset_y or 0.0, _wrap(self.offset_theta or 0.0))


def _param_table(laser: int) -> dict[str, str]:
    """PARAM name → the :class:`_LaserParams` field it sets, for one laser."""
    w = _LASER_WORD[laser]
    table: dict[str, str] = {}
    for stem in (f"robot_{w}laser", f"robot_{w}_laser"):
        table[f"{stem}_offset"] = "offset_x"
        table[f"{stem}_side_offset"] = "offset_y"
        table[f"{stem}_angular_offset"] = "offset_theta"
        table[f"{stem}_theta_offset"] = "offset_theta"
    for stem in (f"robot_{w}_laser", f"laser_{w}_laser"):
        table[f"{stem}_max"] = "max_range"
        table[f"{stem}_fov"] = "fov_rad"
        table[f"{stem}_resolution"] = "resolution_rad"
    return table
