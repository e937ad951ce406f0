# SPDX-License-Identifier: MIT
"""The data-derived cut-off and noise rules (``lagrangian_gp.data.rules``) on synthetic logs with
a known bandwidth and known noise: NumPy only, no JAX compile."""

import numpy as np
import pytest

from lagrangian_gp.data.preprocess import filter_segment
from lagrangian_gp.data.rules import estimate_noise, motion_band_edge, select_cutoff
from lagrangian_gp.errors import DataError, OptionError

TS = 1e-3
SMALL_HZ = 3.0  # a small velocity component: 0.2 % of the velocity power, but real torque through M q̈


def _log(T=8000, sigma_tau=0.2, sigma_dq=1e-3, seed=0, jitter=0.0, small=True):
    """Two decoupled joints, τ = 2 q̈ + 0.5 q̇ + 3 sin q + noise, at (optionally jittered) stamps.
    Motion: 0.2 and 0.35 Hz sines plus a 3 Hz component with 0.2 % of the velocity power."""
    rng = np.random.default_rng(seed)
    t = TS * np.arange(T) + (jitter * TS * rng.uniform(-0.5, 0.5, T) if jitter else 0.0)
    w = 2 * np.pi * np.array([0.2, 0.35])
    ws = 2 * np.pi * SMALL_HZ
    amp = np.array([1.0, 0.5])
    # velocity power of the small part / total = (a_s ws)^2 / ((amp w)^2 + (a_s ws)^2) ≈ 0.2 %
    a_s = 0.045 * amp * w / ws * small
    q = amp * np.sin(w * t[:, None]) + a_s * np.sin(ws * t[:, None])
    dq_true = amp * w * np.cos(w * t[:, None]) + a_s * ws * np.cos(ws * t[:, None])
    ddq = -amp * w**2 * np.sin(w * t[:, None]) - a_s * ws**2 * np.sin(ws * t[:, None])
    tau = 2.0 * ddq + 0.5 * dq_true + 3.0 * np.sin(q) + sigma_tau * rng.standard_normal(q.shape)
    dq = dq_true + sigma_dq * rng.standard_normal(q.shape)
    return t, q, dq, tau


def _reg(q, dq, ddq):
    S, n = q.shape
    A = np.zeros((S, n, 3 * n))
    for j in range(n):
        A[:, j, 3 * j:3 * j + 3] = np.stack([ddq[:, j], dq[:, j], np.sin(q[:, j])], 1)
    return A


def test_band_edge_finds_a_small_component():
    t, q, dq, tau = _log()
    fb = motion_band_edge([(t, q, dq, tau)])
    assert 2.0 < fb < 4.0, fb  # the 3 Hz component is inside the 99.9 % band, 0.35 Hz alone is not
    t, q, dq, tau = _log(small=False)
    assert motion_band_edge([(t, q, dq, tau)]) < 1.0  # the two slow sines only


def test_cv_cutoff_keeps_the_torque_content_and_rejects_the_noise():
    t, q, dq, tau = _log(sigma_dq=3e-3)
    fc, info = select_cutoff([(t, q, dq, tau)], _reg)
    cv = np.asarray(info["cv_rms_Nm"])
    assert info["rule"] == "cv" and len(cv) == len(info["candidates_hz"]) and info["fc_hz"] == fc
    assert info["band_edge_hz"] <= fc < 0.4 / TS
    assert fc > SMALL_HZ  # a cut-off below the 3 Hz component would remove real torque (M q̈)
    # the optimum is far better than the least and the most filtering
    assert cv.min() < 0.5 * max(cv[0], cv[-1])
    assert cv.min() < 1.3 * 0.2  # close to the torque noise (0.2 Nm): the model is in the regressor's span


def test_cv_cutoff_on_two_segments_and_jittered_stamps():
    """Segments are filtered on their own, at recorded (non-uniform) stamps."""
    t, q, dq, tau = _log(T=10000, sigma_dq=3e-3, jitter=0.3)
    segs = [(t[:5000], q[:5000], dq[:5000], tau[:5000]), (t[5000:] + 1.0, q[5000:], dq[5000:], tau[5000:])]
    fc, _ = select_cutoff(segs, _reg)
    assert SMALL_HZ < fc < 0.4 / TS
    # without a logged dq the rule differentiates q
    fc2, _ = select_cutoff([(s[0], s[1], None, s[3]) for s in segs], _reg)
    assert SMALL_HZ < fc2 < 0.4 / TS


@pytest.mark.parametrize("sigma", [0.05, 0.2])
def test_noise_estimate_recovers_white_torque_noise(sigma):
    t, q, dq, tau = _log(T=20000, sigma_tau=sigma, sigma_dq=2e-3)
    fc = 10.0
    qf, dqf, ddqf = filter_segment(t, q, dq, fc)
    res = tau - (2.0 * ddqf + 0.5 * dqf + 3.0 * np.sin(qf))
    s_tau, _s_ddq = estimate_noise([(t, q, dq, tau)], fc, residual=[res])
    np.testing.assert_allclose(np.sqrt(s_tau), sigma, rtol=0.1)
    # without a prior the torque itself: its content above fc is the noise too (the motion is below fc)
    s_tau0, _ = estimate_noise([(t, q, dq, tau)], fc)
    np.testing.assert_allclose(np.sqrt(s_tau0), sigma, rtol=0.15)


def test_acceleration_noise_scales_with_the_velocity_noise_and_the_cutoff():
    """Σ_q̈ = N (2π)² fc³ / 3 with N the one-sided white velocity-noise density 2 σ² Ts."""
    sig = 2e-3
    t, q, dq, tau = _log(T=20000, sigma_dq=sig)
    for fc in (5.0, 20.0):
        _, s_ddq = estimate_noise([(t, q, dq, tau)], fc)
        expected = 2 * sig**2 * TS * (2 * np.pi) ** 2 * fc**3 / 3
        np.testing.assert_allclose(s_ddq, expected, rtol=0.25)


def test_rules_reject_bad_input():
    t, q, dq, tau = _log(T=500)
    with pytest.raises(DataError, match="non-empty list"):
        select_cutoff([], _reg)
    with pytest.raises(DataError, match="increase"):
        select_cutoff([(t[::-1], q, dq, tau)], _reg)
    bad = tau.copy()
    bad[10, 0] = np.nan
    with pytest.raises(DataError, match="NaN"):
        estimate_noise([(t, q, dq, bad)], 10.0)
    with pytest.raises(OptionError, match="Nyquist"):
        estimate_noise([(t, q, dq, tau)], 600.0)
    with pytest.raises(DataError, match="one array per segment"):
        estimate_noise([(t, q, dq, tau)], 10.0, residual=[tau, tau])
    with pytest.raises(DataError, match="regressor must return"):
        select_cutoff([(t, q, dq, tau)], lambda q, dq, ddq: np.zeros((len(q), 3)))


def test_a_torque_lag_pairs_rows_inside_each_segment():
    """RobotLog.with_torque_lag: the torque of row k + lag on row k, never across a gap; rows
    without a partner dropped, a segment too short for the lag dropped, none left is an error."""
    from lagrangian_gp.data.logs import RobotLog
    from lagrangian_gp.errors import DataError

    t = np.r_[np.arange(10), 20 + np.arange(6)] * 0.01
    q = np.stack([t, -t], axis=1)
    tau = np.stack([np.arange(16.0), 100 + np.arange(16.0)], axis=1)
    log = RobotLog(t, q, q, q, tau, None, "x", {}, ((0, 10), (10, 16)))
    two = log.with_torque_lag(2)
    assert two.segments == ((0, 8), (8, 12)) and two.preprocessing["torque_lag_samples"] == 2
    np.testing.assert_array_equal(two.tau[:, 0], np.r_[np.arange(2, 10), np.arange(12, 16)])
    np.testing.assert_array_equal(two.t, np.r_[t[:8], t[10:14]])
    np.testing.assert_array_equal(two.rows, np.r_[np.arange(8), np.arange(10, 14)])
    back = log.with_torque_lag(-3)
    np.testing.assert_array_equal(back.tau[:, 0], np.r_[np.arange(0, 7), np.arange(10, 13)])
    np.testing.assert_array_equal(back.q, np.r_[q[3:10], q[13:16]])
    assert log.with_torque_lag(7).segments == ((0, 3),) and log.with_torque_lag(0) is log
    with pytest.raises(DataError, match="leaves no row"):
        log.with_torque_lag(10)


def _linear_log(lag, T=4000, rate=1000.0, seed=0):
    """A 2-joint log whose torque is a linear function of (q, q̇, q̈) plus white noise, logged
    ``lag`` rows late."""
    from lagrangian_gp.data.rules import select_torque_delay  # noqa: F401  (the function under test)

    rng = np.random.default_rng(seed)
    t = np.arange(T) / rate
    w = 2 * np.pi * np.array([[0.4, 1.3], [0.7, 1.9]])
    ph = rng.uniform(0, 2 * np.pi, w.shape)
    q = np.sum(np.sin(w[None] * t[:, None, None] + ph), -1)
    dq = np.sum(w * np.cos(w[None] * t[:, None, None] + ph), -1)
    ddq = -np.sum(w**2 * np.sin(w[None] * t[:, None, None] + ph), -1)
    tau = 3.0 * q + 0.8 * dq + 0.2 * ddq
    late = np.concatenate([np.repeat(tau[:1], lag, axis=0), tau[:-lag]]) if lag else tau
    return [(t, q, dq, ddq, late + 0.02 * rng.standard_normal(tau.shape))]


def _features(q, dq, ddq):
    A = np.zeros(q.shape + (6,))
    for j in range(q.shape[1]):
        A[:, j, 3 * j:3 * j + 3] = np.stack([q[:, j], dq[:, j], ddq[:, j]], -1)
    return A


def test_the_torque_delay_rule_finds_a_delay_and_none_where_there_is_none():
    """A torque logged 4 rows late is found (4 ms at 1 kHz, refitting at the best lag until it
    stays) and confirmed on the held-out blocks; a torque on time gives no delay; a range too
    short to reach the delay puts the best lag at its edge, which is refused."""
    from lagrangian_gp.data.rules import select_torque_delay

    d, info = select_torque_delay(_linear_log(4), _features)
    assert info["kept"] and info["lag_samples"] == 4 and d == pytest.approx(0.004)
    assert all(w < o for w, o in zip(info["held_out_rms_Nm"]["with"], info["held_out_rms_Nm"]["without"]))
    d, info = select_torque_delay(_linear_log(0), _features)
    assert d == 0.0 and not info["kept"]
    d, info = select_torque_delay(_linear_log(12), _features, max_delay_s=0.005)
    assert d == 0.0 and info["best_lag_samples"] == 5 and "edge" in info["note"]
