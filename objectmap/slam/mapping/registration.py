"""Registration: where the scan probably is (odometry, the motion model, "where it was") and the match that says
where it is, widened when no guess fits; the motion model learns from every localized scan."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from objectmap.geometry import covariance_in_frame
from objectmap.types import Pose, PoseQuality, Scan

#: The shortest stretch of time a constant-velocity estimate is taken over (s).
VELOCITY_BASELINE_S = 0.1
#: A scan with fewer points is never searched wide: a few returns (a person's legs on a narrow
#: laser) fit somewhere in a 2.5 m window, and a wrong fit there moves the robot by metres.
_WIDE_SEARCH_MIN_POINTS = 20
#: A scan-to-scan step this small is a robot standing still: its prior ("where it was") is right.
_STILL_M = 0.01
_STILL_RAD = math.radians(0.5)
#: Stamps closer than this say nothing about time (zero, repeated or clamped stamps).
_MIN_STAMP_STEP_S = 1e-6


def _is_still(step: Pose) -> bool:
    return step.translation_norm() <= _STILL_M and abs(step.theta) <= _STILL_RAD


#: A later guess's match replaces an earlier one of the same kind only if it
#: explains this much more of the scan: guesses come best first.
_SCORE_MARGIN = 0.05


def _better(a, b) -> bool:
    """Is match ``a`` better than ``b``, found from an earlier guess? Success
    first, then an aligned but degenerate match, then clearly more inliers."""
    ra, rb = (a.success, a.degenerate), (b.success, b.degenerate)
    return ra > rb or (ra == rb and a.score > b.score + _SCORE_MARGIN)


def _settled(match, guess: "_Guess") -> bool:
    """Nothing to gain from other guesses or a wider window: a match that
    aligned the scan, pinned or blind along some axis, with its optimum
    inside the window. Odometry is trusted along the axis a degenerate match
    cannot see, so there only the pinned axes' edges count; from a motion
    model, a degenerate match on any edge is as often a wrong one (part of
    the scan on part of the map) as a corridor."""
    if not (match.success or match.degenerate):
        return False
    return not (match.edge_on_pinned_axes() if guess.source == "odometry" else match.at_window_edge)


def _odometry_covariance(delta: Pose, cfg) -> np.ndarray:
    sxy = 0.01 + cfg.odom_xy_sigma_m * delta.translation_norm()
    sth = (
        math.radians(0.5)
        + math.radians(cfg.odom_theta_sigma_deg) * abs(delta.theta)
        + math.radians(cfg.odom_theta_sigma_deg_per_m) * delta.translation_norm()
    )
    return np.diag([sxy**2, sxy**2, sth**2])


# A motion-model guess (no odometry) is off by up to its own size: a robot
# that moved 1 m last step may stop or turn. Floors keep a still robot's
# window as wide as the configured one.
_MOTION_MODEL_FRACTION = 0.5
_MOTION_MODEL_FLOOR_XY_M = 0.1
_MOTION_MODEL_FLOOR_THETA_RAD = math.radians(5.0)


@dataclass(frozen=True)
class _Guess:
    """Where the scan probably is, how far off that may be (covariance in
    map axes) and who said so."""

    pose: Pose
    covariance: np.ndarray
    source: str  # "odometry", "motion" or "stationary"


def _motion_covariance(step: Pose) -> np.ndarray:
    sxy = _MOTION_MODEL_FLOOR_XY_M + _MOTION_MODEL_FRACTION * step.translation_norm()
    sth = _MOTION_MODEL_FLOOR_THETA_RAD + _MOTION_MODEL_FRACTION * abs(step.theta)
    return np.diag([sxy**2, sxy**2, sth**2])


class _Registration:
    """The part of :class:`~objectmap.slam.mapping.Slam` that registers a scan: the guesses, the match against
    the local map and the motion model. It works on the Slam's matcher, reference and motion state."""

    def _predict(self, scan: Scan) -> list[_Guess]:
        """Initial guesses, best first: odometry when the log has it, then
        the motion model; without odometry, the motion model and "where it
        was".

        The motion model is constant velocity when the stamps can say how
        long the step took, and otherwise the last step repeated: corrected
        logs carry zero, equal or garbage stamps, and a rate nobody can
        assume, so nothing here divides by a time that may be zero."""
        if self._last_pose is None:
            start = self._start_pose if self._start_pose is not None else Pose()
            return [_Guess(start, np.diag([1e-4, 1e-4, 1e-4]), "stationary")]
        guesses = []
        odom = scan.sensor_odometry() if self.cfg.use_odometry else None
        if odom is not None and self._last_odom is not None:
            step = self._last_odom.between(odom)
            pose = self._last_pose.compose(step)
            cov = covariance_in_frame(_odometry_covariance(step, self.cfg.motion), self._last_pose.theta)
            guesses.append(_Guess(pose, cov, "odometry"))
        motion = None
        if self.cfg.motion.model == "constant_velocity":
            step = self._motion_step(scan.stamp)
            if step is not None:
                pose = self._last_pose.compose(step)
                motion = _Guess(pose, covariance_in_frame(_motion_covariance(step), self._last_pose.theta), "motion")
                guesses.append(motion)
        if not guesses or guesses[0].source != "odometry":
            # Odometry stalls and then jumps (MIT CSAIL: 0 for four scans, then
            # 50° at once); the motion model covers that, standing still
            # only a log without odometry, and only when "where it was" lies
            # outside the motion guess's own window (else it searched there).
            still = _Guess(self._last_pose, _motion_covariance(self._last_step), "stationary")
            if motion is None or not self._inside_window(still.pose, motion):
                guesses.append(still)
        return guesses

    def _inside_window(self, pose: Pose, guess: _Guess) -> bool:
        xy_m, theta_deg = self._window(guess)
        d = guess.pose.between(pose)
        return max(abs(d.x), abs(d.y)) <= 0.5 * xy_m and abs(math.degrees(d.theta)) <= 0.5 * theta_deg

    def _motion_step(self, stamp: float) -> Pose | None:
        """The constant-velocity step to ``stamp``: velocity × Δt with usable
        stamps, else the last step again; None for a robot that stood still."""
        dt = stamp - self._last_stamp if self._last_stamp is not None else 0.0
        if self._velocity_valid and dt > _MIN_STAMP_STEP_S:
            v = self._velocity
            step = Pose(v.x * dt, v.y * dt, v.theta * dt)
        else:
            step = self._last_step
        if step.translation_norm() < 1e-4 and abs(step.theta) < 1e-4:
            return None
        return step

    def _register(self, thinned: np.ndarray, guesses: list[_Guess]) -> tuple[Pose, float, PoseQuality]:
        if self._reference is None:
            self._last_match = None
            return guesses[0].pose, float("nan"), PoseQuality.CONSTRAINED
        t0 = time.perf_counter()
        m = self.cfg.matcher
        match, used = None, guesses[0]
        for guess in guesses:
            xy_m, theta_deg = self._window(guess)
            trial = self.matcher.match(thinned, self._reference, guess.pose, search_xy_m=xy_m, search_theta_deg=theta_deg)
            if match is None or _better(trial, match):
                match, used = trial, guess
            if _settled(match, used):
                break
        else:
            # No guess matched inside its window, or the best pose sat on the
            # window's edge: the robot went farther than the prior allows
            # (a long step between sparse scans, a slipping wheel). Search wide
            # before giving up rather than mapping from a wrong pose.
            xy_m, theta_deg = self._window(used)
            if (m.wide_search_xy_m > xy_m or m.wide_search_theta_deg > theta_deg) and len(thinned) >= _WIDE_SEARCH_MIN_POINTS:
                self.counts.wide_searches += 1
                trial = self.matcher.match(
                    thinned, self._reference, used.pose,
                    search_xy_m=max(xy_m, m.wide_search_xy_m), search_theta_deg=max(theta_deg, m.wide_search_theta_deg),
                    max_search_points=m.wide_search_points,
                )  # fmt: skip
                # Only a match that pins every axis: a degenerate one, metres and tens of degrees from every
                # prior, is as often part of the scan laid on part of the map (a narrow laser in a room turned
                # by 37° at once), and a wrong heading bends the map for good.
                if trial.success and _better(trial, match):
                    match = trial
        self.times.matching += time.perf_counter() - t0
        self._last_match = match
        if match.success:
            return match.pose, match.score, PoseQuality.CONSTRAINED
        if match.degenerate:
            # Right across the corridor, blind along it: the prior keeps what
            # the scan cannot see.
            self.counts.matches_degenerate += 1
            return match.fused_with(used.pose, used.covariance), match.score, PoseQuality.DEGENERATE
        self.counts.matches_failed += 1
        return guesses[0].pose, match.score, PoseQuality.FAILED

    def _window(self, guess: _Guess) -> tuple[float, float]:
        """Search half-widths for a guess: as many σ of its uncertainty as
        configured, never narrower than the configured window."""
        m = self.cfg.matcher
        k = m.prior_window_sigmas
        sxy = math.sqrt(max(float(np.linalg.eigvalsh(guess.covariance[:2, :2])[-1]), 0.0))
        sth = math.degrees(math.sqrt(max(float(guess.covariance[2, 2]), 0.0)))
        xy = min(max(m.search_xy_m, k * sxy), max(m.search_xy_m, m.wide_search_xy_m))
        th = min(max(m.search_theta_deg, k * sth), max(m.search_theta_deg, m.wide_search_theta_deg), 180.0)
        return xy, th

    def _remember(self, scan: Scan, pose: Pose) -> None:
        # Velocity over at least VELOCITY_BASELINE_S: over one scan period, a
        # host stamp's jitter (a live sensor, a replay) divides a small motion
        # by a tiny dt, and the prior it feeds predicts the robot metres away.
        while len(self._recent) > 1 and scan.stamp - self._recent[1][0] >= VELOCITY_BASELINE_S:
            self._recent.popleft()
        self._velocity_valid = False
        if self._recent:
            t_old, p_old = self._recent[0]
            dt = scan.stamp - t_old
            if dt > _MIN_STAMP_STEP_S:
                d = p_old.between(pose)
                self._velocity = Pose(d.x / dt, d.y / dt, d.theta / dt)
                self._velocity_valid = True
        if self._last_pose is not None:
            self._last_step = self._last_pose.between(pose)
        self._recent.append((scan.stamp, pose))
        self._last_pose = pose
        self._last_stamp = scan.stamp
        self._last_odom = scan.sensor_odometry() if self.cfg.use_odometry else None
