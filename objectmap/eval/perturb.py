"""Synthetic odometry from a corrected trajectory.

The GMapping-corrected logs (Intel, ACES, CSAIL, FR079) carry near-ground-
truth poses but no raw odometry. To test SLAM on them we manufacture the
odometry a real robot would have reported: take the true motion between
consecutive poses,

    u_k = x_k⁻¹ ∘ x_{k+1} = (dx, dy, dθ),

corrupt it the way wheel odometry is corrupted, and integrate the corrupted
increments from the first true pose. Two kinds of error are modelled, after
the velocity-independent odometry motion model of Thrun, Burgard & Fox,
*Probabilistic Robotics* §5.4:

* **random, multiplicative noise** — zero-mean Gaussian with a standard
  deviation proportional to the size of the motion, so a robot at rest
  accumulates no error: per step, each translation component gets
  ``σ_t = trans_sigma_per_m · d`` (``d = ‖(dx, dy)‖``) and the heading
  ``σ_θ = rot_sigma_per_rad · |dθ| + rot_sigma_per_m_deg · d`` (the second
  term is the heading slip that driving straight causes);
* **systematic bias** — a wheel-radius error that scales every translation
  by ``1 + scale_bias``, and a wheel-base / tyre mismatch that turns the
  robot by ``yaw_bias_deg_per_m`` for every metre driven. Bias never averages
  out, which is what makes real odometry drift grow with distance.

Integration is exact and vectorised: headings are a cumulative sum,
``θ_{k+1} = θ_k + dθ'_k``, and positions a cumulative sum of increments
rotated into the world, ``p_{k+1} = p_k + R(θ_k) (dx'_k, dy'_k)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from objectmap.eval.trajectory import _as_poses, relative_poses
from objectmap.types import Pose, Scan, wrap_angle

__all__ = ["perturb_odometry", "perturb_scans"]


def perturb_odometry(
    poses: np.ndarray,
    *,
    seed: int,
    trans_sigma_per_m: float = 0.05,
    rot_sigma_per_rad: float = 0.05,
    rot_sigma_per_m_deg: float = 0.5,
    scale_bias: float = 0.01,
    yaw_bias_deg_per_m: float = 0.2,
) -> np.ndarray:
    """Turn true poses ``(n, 3)`` into drifting synthetic odometry ``(n, 3)``.

    The result starts at ``poses[0]`` and differs from the truth only by the
    accumulated odometry error described in the module docstring. The same
    ``seed`` always gives the same odometry; all noise and bias parameters
    may be zero (zero everything and the truth comes back).
    """
    p = _as_poses(poses, "poses")
    if len(p) == 0:
        raise ValueError("poses is empty: need at least one pose to perturb")
    for name, value in (
        ("trans_sigma_per_m", trans_sigma_per_m),
        ("rot_sigma_per_rad", rot_sigma_per_rad),
        ("rot_sigma_per_m_deg", rot_sigma_per_m_deg),
    ):
        if not (value >= 0 and math.isfinite(value)):
            raise ValueError(f"{name} must be a finite value ≥ 0, got {value}")
    for name, value in (("scale_bias", scale_bias), ("yaw_bias_deg_per_m", yaw_bias_deg_per_m)):
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    if not scale_bias > -1:
        raise ValueError(f"scale_bias must be > -1 (a factor 1 + scale_bias on distance), got {scale_bias}")

    u = relative_poses(p[:-1], p[1:])
    d = np.hypot(u[:, 0], u[:, 1])
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((len(u), 3))  # drawn at once so the stream depends on the seed alone

    sigma_t = trans_sigma_per_m * d
    sigma_r = rot_sigma_per_rad * np.abs(u[:, 2]) + math.radians(rot_sigma_per_m_deg) * d
    dx = (1.0 + scale_bias) * u[:, 0] + sigma_t * noise[:, 0]
    dy = (1.0 + scale_bias) * u[:, 1] + sigma_t * noise[:, 1]
    dth = u[:, 2] + math.radians(yaw_bias_deg_per_m) * d + sigma_r * noise[:, 2]

    # Unwrapped heading before each step; the increments are applied in it.
    theta = p[0, 2] + np.concatenate(([0.0], np.cumsum(dth)))
    c, s = np.cos(theta[:-1]), np.sin(theta[:-1])
    out = np.empty_like(p)
    out[0] = p[0]
    out[1:, 0] = p[0, 0] + np.cumsum(c * dx - s * dy)
    out[1:, 1] = p[0, 1] + np.cumsum(s * dx + c * dy)
    out[:, 2] = wrap_angle(theta)
    out[0, 2] = p[0, 2]
    return out


def perturb_scans(scans: Sequence[Scan], *, seed: int, **strength: float) -> tuple[list[Scan], np.ndarray, np.ndarray]:
    """A corrected log's scans with drifting odometry made from their own
    poses, the true sensor poses ``(n, 3)``, and the perturbed sensor poses.

    The log's pose is the *sensor* pose; odometry is a *base* pose, so the
    truth is moved to the base (x_base = x_sensor ∘ offset⁻¹), perturbed there
    by :func:`perturb_odometry` (``strength`` are its keyword arguments), and
    carried back through the same offset for scoring."""
    if not scans or any(s.logged_pose is None for s in scans):
        raise ValueError("perturbing odometry needs scans that each state their pose (a corrected CARMEN log)")
    truth = np.array([s.logged_pose.as_array() for s in scans])
    base = np.array([s.logged_pose.compose(s.sensor_offset.inverse()).as_array() for s in scans])
    noisy = perturb_odometry(base, seed=seed, **strength)
    out, sensor = [], np.empty_like(noisy)
    for k, s in enumerate(scans):
        odom = Pose.from_array(noisy[k])
        out.append(dataclasses.replace(s, odometry=odom))
        sensor[k] = odom.compose(s.sensor_offset).as_array()
    return out, truth, sensor
