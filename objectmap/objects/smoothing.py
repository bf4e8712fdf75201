"""Constant-velocity Kalman filtering and RTS smoothing of tracker centres.

The paper's tracker deliberately has no velocity estimate ("it increases the
complexity of state estimation", §Tracking). This module adds one as an
option: each tracker's snapshot centre μ is treated as a noisy measurement of
a point moving at (nearly) constant velocity.

Model
-----
State ``x = [x, y, vx, vy]ᵀ`` (metres, metres per second). Over a step of
``dt`` seconds the position integrates the velocity::

        ⎡1 0 dt  0⎤
    F = ⎢0 1  0 dt⎥          x_k = F x_{k-1} + w,   w ~ N(0, Q)
        ⎢0 0  1  0⎥
        ⎣0 0  0  1⎦

and the velocity is disturbed by a random acceleration ``a`` held constant
over the step (the *discrete white-noise acceleration* model, Bar-Shalom
§6.3.3): ``w = G a`` with ``G = [dt²/2, dt]ᵀ`` per axis, so per axis
``Q = G Gᵀ σ_a²`` with σ_a = ``acceleration_sigma_mps2``. The measurement is
the position only, ``z = H x + v`` with ``H = [I₂ 0]`` and
``R = σ_z² I₂`` (σ_z = ``measurement_sigma_m``): a snapshot centre is a
centroid of a few laser endpoints, which jitters by centimetres to a
decimetre as the visible part of a body changes.

Predict: ``x⁻ = F x``, ``P⁻ = F P Fᵀ + Q``. Update with innovation
``y = z − H x⁻`` and its covariance ``S = H P⁻ Hᵀ + R``:
``K = P⁻ Hᵀ S⁻¹``, ``x = x⁻ + K y``, ``P = (I − K H) P⁻``.
``S`` is also what the gated tracker uses: a candidate centre ``z`` is
plausible when its Mahalanobis distance ``√(yᵀ S⁻¹ y)`` is within the gate.

Initialisation
--------------
A tracker starts on one snapshot, which fixes the position (variance σ_z²)
but says nothing about the velocity: it starts at zero with a wide standard
deviation (``initial_speed_sigma_mps``, a running person), so the second
snapshot of a track decides the velocity. The first measurement is used
exactly once — as the prior — never fed to ``update`` again.

Smoothing
---------
Offline, a finished track's centres are filtered forward with
``KalmanFilter.batch_filter`` (missed frames are ``None``: predict only) and
then run backwards through the Rauch–Tung–Striebel smoother, which gives
each state the benefit of the measurements after it too::

    P⁻_{k+1} = F_{k+1} P_k F_{k+1}ᵀ + Q_{k+1}
    C_k      = P_k F_{k+1}ᵀ (P⁻_{k+1})⁻¹
    x̂_k      = x_k + C_k (x̂_{k+1} − F_{k+1} x_k)

Frames of a laser log are not evenly spaced, so ``F`` and ``Q`` are built
per step from the actual ``dt``.
"""

from __future__ import annotations

import math

import numpy as np

from objectmap.config import SmoothingConfig

#: Prior standard deviation of a new tracker's speed per axis (m/s): wide
#: enough that the second snapshot, not the prior, decides the velocity.
INITIAL_SPEED_SIGMA_MPS = 5.0

_H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


def transition_matrix(dt: float) -> np.ndarray:
    """The constant-velocity transition F over ``dt`` seconds (state [x, y, vx, vy])."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    return F


def process_noise(dt: float, acceleration_sigma_mps2: float) -> np.ndarray:
    """Q of the discrete white-noise acceleration model over ``dt`` seconds.

    ``order_by_dim=False`` orders the blocks as [x, y, vx, vy], matching F.
    """
    if dt == 0.0:
        return np.zeros((4, 4))
    from filterpy.common import Q_discrete_white_noise

    return Q_discrete_white_noise(
        dim=2, dt=dt, var=acceleration_sigma_mps2**2, block_size=2, order_by_dim=False
    )


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not math.isfinite(dt) or dt < 0.0:
        raise ValueError(f"dt must be a finite, non-negative number of seconds, got {dt!r}")
    return dt


def _as_point(z, name: str = "z") -> np.ndarray:
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    if z.shape != (2,) or not (math.isfinite(z[0]) and math.isfinite(z[1])):
        raise ValueError(f"{name} must be a finite 2D position, got {z!r}")
    return z


def _initial_covariance(measurement_sigma_m: float, initial_speed_sigma_mps: float) -> np.ndarray:
    return np.diag([measurement_sigma_m**2] * 2 + [initial_speed_sigma_mps**2] * 2)


def _make_kf(cfg: SmoothingConfig, z0: np.ndarray, initial_speed_sigma_mps: float):
    # filterpy is imported on first use: it loads scipy.stats, and with it scipy.optimize,
    # integrate and ndimage (35 MB resident), which a run without smoothing never needs.
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.array([[z0[0]], [z0[1]], [0.0], [0.0]])
    kf.P = _initial_covariance(cfg.measurement_sigma_m, initial_speed_sigma_mps)
    kf.H = _H.copy()
    kf.R = np.eye(2) * cfg.measurement_sigma_m**2
    kf.F = np.eye(4)
    kf.Q = np.zeros((4, 4))
    return kf


class ConstantVelocityFilter:
    """A 2D constant-velocity Kalman filter of one tracker's centre.

    Thin wrapper over :class:`filterpy.kalman.KalmanFilter` that rebuilds F
    and Q for each ``dt`` (see the module docstring for the model).

    Parameters
    ----------
    cfg : SmoothingConfig
        σ_z (``measurement_sigma_m``) and σ_a (``acceleration_sigma_mps2``).
    z0 : array_like, shape (2,)
        The first snapshot centre: the prior mean position.
    initial_speed_sigma_mps : float
        Prior standard deviation of each velocity component.
    """

    def __init__(
        self, cfg: SmoothingConfig, z0, *, initial_speed_sigma_mps: float = INITIAL_SPEED_SIGMA_MPS
    ) -> None:
        if not initial_speed_sigma_mps > 0.0:
            raise ValueError(f"initial_speed_sigma_mps must be > 0, got {initial_speed_sigma_mps!r}")
        self._sigma_a = cfg.acceleration_sigma_mps2
        self._kf = _make_kf(cfg, _as_point(z0, "z0"), initial_speed_sigma_mps)
        self._dt: float | None = None  # dt of the cached F, Q (log frames mostly share one dt)

    def predict(self, dt: float) -> None:
        """Propagate the state ``dt`` seconds ahead (x⁻ = F x, P⁻ = F P Fᵀ + Q)."""
        # Frame stamps carry float noise (0.1 vs 0.09999…): reuse F and Q for
        # steps that agree to a nanosecond rather than rebuilding them.
        dt = round(_check_dt(dt), 9)
        if dt != self._dt:
            self._kf.F = transition_matrix(dt)
            self._kf.Q = process_noise(dt, self._sigma_a)
            self._dt = dt
        self._kf.predict()

    def update(self, z) -> None:
        """Fuse a measured centre ``z`` (shape (2,)); ``None`` keeps the prediction."""
        if z is None:
            self._kf.update(None)
            return
        self._kf.update(_as_point(z).reshape(2, 1))

    @property
    def state(self) -> np.ndarray:
        """[x, y, vx, vy] (a copy)."""
        return self._kf.x[:, 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        return self._kf.P.copy()

    @property
    def position(self) -> np.ndarray:
        return self._kf.x[:2, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self._kf.x[2:, 0].copy()

    def innovation_covariance(self) -> np.ndarray:
        """S = H P Hᵀ + R for the current state (call after ``predict``)."""
        return self._kf.P[:2, :2] + self._kf.R

    def mahalanobis(self, z) -> float | np.ndarray:
        """√(yᵀ S⁻¹ y) of the innovation y = z − H x.

        ``z`` is one point (shape (2,), returns a float) or many (shape
        (N, 2), returns shape (N,)) — the gated tracker scores all candidate
        snapshots of a frame at once.
        """
        pts = np.asarray(z, dtype=np.float64)
        single = pts.ndim == 1
        pts = pts.reshape(-1, 2)
        y = pts - self._kf.x[:2, 0]
        S_inv = np.linalg.inv(self.innovation_covariance())
        d = np.sqrt(np.einsum("ni,ij,nj->n", y, S_inv, y))
        return float(d[0]) if single else d


def rts_smooth(
    stamps,
    measurements,
    cfg: SmoothingConfig,
    *,
    initial_speed_sigma_mps: float = INITIAL_SPEED_SIGMA_MPS,
) -> np.ndarray:
    """RTS-smoothed constant-velocity states of one track.

    Parameters
    ----------
    stamps : array_like, shape (n,)
        Frame times in seconds, non-decreasing.
    measurements : array_like, shape (n, 2)
        Snapshot centres; a row of NaN marks a frame the tracker missed
        (predicted through, not updated). Row 0 must be a real measurement:
        a track starts on a snapshot, and it is the filter's prior.
    cfg : SmoothingConfig

    Returns
    -------
    np.ndarray, shape (n, 4)
        Smoothed [x, y, vx, vy] at every stamp.
    """
    t = np.asarray(stamps, dtype=np.float64).reshape(-1)
    zs = np.asarray(measurements, dtype=np.float64)
    n = len(t)
    if zs.shape != (n, 2):
        raise ValueError(f"measurements must have shape ({n}, 2) to match stamps, got {zs.shape}")
    if n == 0:
        return np.zeros((0, 4))
    if not np.all(np.isfinite(t)):
        raise ValueError("stamps must be finite")
    dts = np.diff(t, prepend=t[0])
    if np.any(dts < 0.0):
        k = int(np.argmax(dts < 0.0))
        raise ValueError(f"stamps must be non-decreasing; stamps[{k}]={t[k]} < stamps[{k - 1}]={t[k - 1]}")
    missing = np.isnan(zs).any(axis=1)
    if missing[0]:
        raise ValueError("measurements[0] must be finite: a track starts on a snapshot")
    if not np.all(np.isfinite(zs[~missing])):
        raise ValueError("measurements may hold NaN rows for missed frames but no infinities")

    kf = _make_kf(cfg, zs[0], initial_speed_sigma_mps)
    Fs = [transition_matrix(dt) for dt in dts]
    Qs = [process_noise(dt, cfg.acceleration_sigma_mps2) for dt in dts]
    # Row 0 is already the prior (dt 0, F = I, Q = 0): feeding it to update
    # too would count the first centre twice.
    z_list: list[np.ndarray | None] = [None] + [
        None if missing[i] else zs[i].reshape(2, 1) for i in range(1, n)
    ]
    means, covs, _, _ = kf.batch_filter(z_list, Fs=Fs, Qs=Qs)
    smoothed, _, _, _ = kf.rts_smoother(means, covs, Fs=Fs, Qs=Qs)
    return smoothed.reshape(n, 4)
