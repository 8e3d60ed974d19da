"""The velocity trim finds a vehicle's velocity-estimate bias from its own telemetry."""

from __future__ import annotations

import numpy as np

from gcs.swarm.velocity_trim import MAX_BIAS_MPS, SETTLE_S, VelocityTrim


def _fly(
    trim: VelocityTrim,
    bias: np.ndarray,
    seconds: float,
    *,
    rate_hz: float = 10.0,
    noise_m: float = 0.0,
    t0: float = 0.0,
    seed: int = 0,
    repeat_each: int = 1,
) -> None:
    """Two vehicles turning circles at 2 m/s; they report true velocity + ``bias``."""
    rng = np.random.default_rng(seed)
    n = bias.shape[0]
    for t in np.arange(t0, t0 + seconds, 1.0 / rate_hz):
        phase = 0.2 * t + np.arange(n)
        p = np.stack([10 * np.sin(phase), -10 * np.cos(phase), np.full(n, 5.0)], axis=1)
        v = np.stack([2 * np.cos(phase), 2 * np.sin(phase), np.zeros(n)], axis=1)
        p = p + rng.normal(0.0, noise_m, p.shape)
        for _ in range(repeat_each):  # a tick may see the same sample again
            trim.update(np.full(n, t), p, v + bias)


def test_a_steady_bias_is_found_in_turning_flight_with_noisy_positions() -> None:
    bias = np.array([[0.15, -0.05, 0.0], [-0.19, 0.02, 0.0]])
    trim = VelocityTrim(2)
    _fly(trim, bias, 12.0, noise_m=0.02, repeat_each=2)
    got = trim.bias
    assert np.abs(got[:, :2] - bias[:, :2]).max() < 0.02, got
    assert (got[:, 2] == 0.0).all()  # horizontal only


def test_no_bias_reads_near_zero() -> None:
    trim = VelocityTrim(2)
    _fly(trim, np.zeros((2, 3)), 12.0, noise_m=0.02, seed=1)
    assert np.hypot(*trim.bias[:, :2].T).max() < 0.02


def test_nothing_is_used_before_it_settles() -> None:
    trim = VelocityTrim(2)
    _fly(trim, np.full((2, 3), 0.2), SETTLE_S * 0.8)
    assert (trim.bias == 0.0).all()
    assert np.isfinite(trim.raw).all()  # it is estimating, just not yet trusted


def test_a_large_bias_is_capped() -> None:
    trim = VelocityTrim(1)
    _fly(trim, np.array([[1.5, 0.0, 0.0]]), 10.0)  # above the cap, below a reset
    assert np.hypot(*trim.bias[0, :2]) == np.float64(MAX_BIAS_MPS)


def test_a_gap_in_the_samples_restarts_the_window() -> None:
    trim = VelocityTrim(1)
    _fly(trim, np.array([[0.2, 0.0, 0.0]]), 6.0)
    assert trim.bias[0, 0] > 0.15
    _fly(trim, np.array([[0.2, 0.0, 0.0]]), 1.0, t0=20.0)  # link back after 14 s
    assert (trim.bias == 0.0).all()


def test_unknown_samples_are_skipped() -> None:
    trim = VelocityTrim(2)
    nan = np.full((2, 3), np.nan)
    trim.update(np.array([0.0, np.nan]), nan, nan)
    assert np.isnan(trim.raw).all() and (trim.bias == 0.0).all()


def test_a_position_jump_restarts_the_window_instead_of_reading_as_bias() -> None:
    trim = VelocityTrim(1)
    _fly(trim, np.zeros((1, 3)), 6.0)
    t, p = 6.0, trim._p[0].copy()  # the estimator resets its position 3 m east, at rest
    trim.update(np.array([t + 0.1]), np.array([[p[0] + 3.0, p[1], 5.0]]), np.zeros((1, 3)))
    assert (trim.bias == 0.0).all() and np.isnan(trim.raw).all()
