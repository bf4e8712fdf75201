"""Constant-velocity Kalman filter and RTS smoother."""

from __future__ import annotations

import math

import numpy as np
import pytest

from objectmap.config import SmoothingConfig
from objectmap.objects.smoothing import (
    INITIAL_SPEED_SIGMA_MPS,
    ConstantVelocityFilter,
    process_noise,
    rts_smooth,
    transition_matrix,
)

CFG = SmoothingConfig(enabled=True, measurement_sigma_m=0.1, acceleration_sigma_mps2=1.0)


def test_transition_and_process_noise_by_hand():
    F = transition_matrix(0.1)
    assert np.allclose(F @ [1.0, 2.0, 3.0, -4.0], [1.3, 1.6, 3.0, -4.0])
    # Per axis Q = σ² [[dt⁴/4, dt³/2], [dt³/2, dt²]] with σ = 2, dt = 0.1.
    Q = process_noise(0.1, 2.0)
    q_pp, q_pv, q_vv = 4 * 1e-4 / 4, 4 * 1e-3 / 2, 4 * 1e-2
    expected = np.array(
        [[q_pp, 0, q_pv, 0], [0, q_pp, 0, q_pv], [q_pv, 0, q_vv, 0], [0, q_pv, 0, q_vv]]
    )
    assert np.allclose(Q, expected)
    assert np.array_equal(process_noise(0.0, 2.0), np.zeros((4, 4)))


def test_initial_state_and_innovation_covariance_by_hand():
    f = ConstantVelocityFilter(CFG, [1.0, 2.0])
    assert np.allclose(f.position, [1.0, 2.0]) and np.allclose(f.velocity, [0.0, 0.0])
    # S = P_pos + R = σ_z² + σ_z² on the diagonal.
    assert np.allclose(f.innovation_covariance(), np.eye(2) * 0.02)
    # Offset (0.2, 0): √(0.04 / 0.02) = √2.
    assert f.mahalanobis([1.2, 2.0]) == pytest.approx(math.sqrt(2.0))
    f.predict(0.5)
    # P_pos⁻ = σ_z² + dt² σ_v² + σ_a² dt⁴/4, then + R.
    s = 0.01 + 0.25 * INITIAL_SPEED_SIGMA_MPS**2 + 0.0625 / 4 + 0.01
    assert np.allclose(f.innovation_covariance(), np.eye(2) * s)


def test_mahalanobis_of_many_points():
    f = ConstantVelocityFilter(CFG, [0.0, 0.0])
    d = f.mahalanobis(np.array([[0.2, 0.0], [0.0, -0.4], [0.0, 0.0]]))
    assert d.shape == (3,)
    assert np.allclose(d, [math.sqrt(2.0), math.sqrt(8.0), 0.0])


def test_filter_converges_on_constant_velocity_target():
    rng = np.random.default_rng(0)
    v = np.array([1.2, -0.5])
    dt = 0.1
    f = ConstantVelocityFilter(CFG, [0.0, 0.0])
    for k in range(1, 101):
        f.predict(dt)
        f.update(v * k * dt + rng.normal(0.0, 0.05, 2))
    assert np.allclose(f.velocity, v, atol=0.15)
    assert np.allclose(f.position, v * 10.0, atol=0.1)


def test_update_none_keeps_prediction():
    f = ConstantVelocityFilter(CFG, [0.0, 0.0])
    f.predict(0.1)
    f.update([0.1, 0.0])
    f.predict(0.1)
    before = f.state
    f.update(None)
    assert np.array_equal(f.state, before)


def test_filter_rejects_bad_input():
    f = ConstantVelocityFilter(CFG, [0.0, 0.0])
    with pytest.raises(ValueError, match="dt"):
        f.predict(-0.1)
    with pytest.raises(ValueError, match="2D position"):
        f.update([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="z0"):
        ConstantVelocityFilter(CFG, [np.nan, 0.0])


def test_rts_beats_raw_noisy_centres():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.07, 0.12, 120))  # irregular frame times
    truth = np.column_stack((0.8 * t, 2.0 + 0.3 * np.sin(0.5 * t)))
    z = truth + rng.normal(0.0, 0.1, truth.shape)
    smoothed = rts_smooth(t, z, CFG)
    assert smoothed.shape == (120, 4)
    raw_rmse = np.sqrt(np.mean(np.sum((z - truth) ** 2, axis=1)))
    rts_rmse = np.sqrt(np.mean(np.sum((smoothed[:, :2] - truth) ** 2, axis=1)))
    assert rts_rmse < 0.6 * raw_rmse
    assert np.allclose(np.median(smoothed[10:-10, 2]), 0.8, atol=0.1)


def test_rts_with_missed_frames():
    # Exact straight-line centres at 10 Hz with frames 3, 4 and 8 missed.
    t = np.arange(12) * 0.1
    z = np.column_stack((t * 2.0, -t))
    z[[3, 4, 8]] = np.nan
    out = rts_smooth(t, z, CFG)
    assert out.shape == (12, 4) and np.all(np.isfinite(out))
    # The missed frames are bridged along the line.
    assert np.allclose(out[[3, 4, 8], 0], t[[3, 4, 8]] * 2.0, atol=0.01)
    assert np.allclose(out[[3, 4, 8], 1], -t[[3, 4, 8]], atol=0.01)
    assert np.allclose(out[2:, 2:], [2.0, -1.0], atol=0.05)


def test_rts_single_measurement_and_empty():
    out = rts_smooth([5.0], [[1.0, 2.0]], CFG)
    assert np.allclose(out, [[1.0, 2.0, 0.0, 0.0]])
    assert rts_smooth([], np.zeros((0, 2)), CFG).shape == (0, 4)


def test_rts_rejects_bad_input():
    with pytest.raises(ValueError, match="measurements\\[0\\]"):
        rts_smooth([0.0, 0.1], [[np.nan, np.nan], [1.0, 1.0]], CFG)
    with pytest.raises(ValueError, match="shape"):
        rts_smooth([0.0, 0.1], [[0.0, 0.0]], CFG)
    with pytest.raises(ValueError, match="non-decreasing"):
        rts_smooth([0.0, 0.2, 0.1], np.zeros((3, 2)), CFG)
