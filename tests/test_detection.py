# SPDX-License-Identifier: MIT
"""Contact detection (`lagrangian_gp.detection`, `lgp detect`): exact delays of the residual
dynamics, isolation on a chain, calibration, the adaptive and certified thresholds, streaming
hold-and-flag, events and scores, the log's contact labels, and every CLI error."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import rounding
from two_link_logs import exact_motor_torque

import lagrangian_gp as lgp
from lagrangian_gp.errors import DataError, OptionError
from lagrangian_gp.internal import calibrate_detector, run_detector
from lagrangian_gp.cli import main
from lagrangian_gp.data.logs import load_log, read_log, write_log
from lagrangian_gp.detection.decision import decide_scan as _decide_scan  # the scan the detector runs, against the NumPy path
from lagrangian_gp.detection import (
    AdaptiveThreshold,
    BoundThreshold,
    ContactDetector,
    FixedThreshold,
    ResidualFilter,
    contact_events,
    decide,
    decide_ratios,
    decision_ratios,
    decide_scales,
    reference_events,
    score_events,
    settling_time,
)
from lagrangian_gp.observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver, StaticGain
from lagrangian_gp.robots import TwoLinkArm, chain_from_urdf, urdf_path

TS = 1e-3


def _exact_tau_m(robot, q, dq, tau_ext, Ts=TS):
    """The motor torque that makes the MO's residual the exact first-order filter of τ_ext."""
    return exact_motor_torque(robot, q, dq, tau_ext, Ts)


def _motion(T, n=2, Ts=TS):
    t = np.arange(T) * Ts
    w = np.array([2.0, 3.0, 1.3, 2.2, 1.7, 2.6, 1.1])[:n]
    a = np.array([0.5, 0.3, 0.4, 0.3, 0.5, 0.4, 0.3])[:n]
    return t, a * np.sin(w * t[:, None]), a * w * np.cos(w * t[:, None])


@pytest.fixture(scope="module")
def arm():
    return TwoLinkArm()


def _first_exceed(A, theta, a):
    """The first m ≥ 0 with A(1 − a^{m+1}) > θ (the MO's step response, sample m after onset)."""
    m = int(np.ceil(np.log(1 - theta / A) / np.log(a))) - 1
    while A * (1 - a ** (m + 1)) <= theta:
        m += 1
    while m > 0 and A * (1 - a**m) > theta:
        m -= 1
    return m


@pytest.mark.parametrize("debounce", [1, 3])
def test_step_is_detected_with_the_exact_first_order_delay(arm, debounce):
    t, q, dq = _motion(1200)
    k0, A = 500, np.array([2.0, -1.5])
    tau_ext = np.zeros_like(q)
    tau_ext[k0:] = A
    tau_m = _exact_tau_m(arm, q, dq, tau_ext)
    K = np.array([40.0, 25.0])
    theta = np.array([1.0, 1.0])
    det = ContactDetector(MomentumObserver(arm, StaticGain(np.diag(K))), FixedThreshold(theta), debounce=debounce)
    out = det.run(t, q, dq, tau_m)
    # residual: r_{k0+m} = A (1 − a^{m+1}), a = 1 − Ts k (closed form of the discrete MO)
    m = np.arange(200)
    for j in range(2):
        a = 1 - TS * K[j]
        np.testing.assert_allclose(np.asarray(out.r)[k0 + m, j], A[j] * (1 - a ** (m + 1)), atol=1e-9)
    # alarm: the first joint to exceed its threshold, held for `debounce` samples
    m_star = min(_first_exceed(abs(A[j]), theta[j], 1 - TS * K[j]) for j in range(2))
    ev = contact_events(t, out.contact, out.link, out.r)
    assert len(ev) == 1 and ev.start[0] == k0 + m_star + debounce - 1
    delay = ev.start_s[0] - t[k0]
    np.testing.assert_allclose(delay, (m_star + debounce - 1) * TS, atol=1e-12)
    # the continuous-time delay −ln(1 − θ/A)/k is met within two samples (debounce 1)
    if debounce == 1:
        assert abs(delay - (-np.log(1 - 1.0 / 2.0) / 40.0)) <= 2 * TS
    assert ev.link[0] == 2 and np.all(np.asarray(out.contact)[:k0] == 0)


def test_impulse_detected_iff_its_first_sample_exceeds(arm):
    t, q, dq = _motion(800)
    for A, expect in ((30.0, True), (20.0, False)):  # r_{k0} = Ts k A: 1.2 Nm or 0.8 Nm against θ = 1
        tau_ext = np.zeros_like(q)
        tau_ext[400, 0] = A
        det = ContactDetector(MomentumObserver(arm), FixedThreshold(1.0))
        out = det.run(t, q, dq, _exact_tau_m(arm, q, dq, tau_ext))
        np.testing.assert_allclose(np.asarray(out.r)[400, 0], TS * 40 * A, atol=1e-9)
        ev = contact_events(t, out.contact, out.link, out.r)
        assert (len(ev) == 1 and ev.start[0] == 400 and ev.link[0] == 1) if expect else len(ev) == 0


def test_pd_mo_detection_follows_its_second_order_recursion(arm):
    t, q, dq = _motion(1000)
    k0 = 300
    tau_ext = np.zeros_like(q)
    tau_ext[k0:, 1] = 1.5
    det = ContactDetector(PDMomentumObserver(arm, StaticGain(40.0), K_D=20.0), FixedThreshold(0.8))
    out = det.run(t, q, dq, _exact_tau_m(arm, q, dq, tau_ext))
    e, s, r = 0.0, 0.0, []
    for _ in range(300):  # Δe_k = Ts(τ_ext − r_{k−1})
        de = TS * (1.5 - e)
        s = s + 40.0 * de
        e = e + TS * s + 20.0 * de
        r.append(e)
    first = int(np.argmax(np.asarray(r) > 0.8))
    ev = contact_events(t, out.contact, out.link, out.r)
    assert ev.start[0] == k0 + first and ev.link[0] == 2


def test_contact_on_link_k_leaves_higher_joints_at_zero_and_is_isolated():
    """The iiwa chain, an exact model: τ_ext = J_kᵀF from a point on link k (pinocchio) is zero on
    joints > k, the residual there stays zero, and the isolated link is k."""
    import pinocchio as pin

    from lagrangian_gp.studies.detection import Contact, contact_torques

    chain = chain_from_urdf(urdf_path("iiwa14"), viscous=[0.3] * 7)
    model = pin.buildModelFromUrdf(urdf_path("iiwa14"))
    t, q, dq = _motion(400, 7)
    obs = MomentumObserver(chain)
    for k in (3, 5, 7):
        c = Contact(k, (0.02, 0.06, 0.05), tuple(np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])),
                    "push", 0.1, 0.25, 30.0, 0.05)
        tau_ext, label = contact_torques(model, t, q, [c])
        assert np.all(tau_ext[:, k:] == 0) and np.abs(tau_ext[:, k - 1]).max() > 0.1 and set(np.unique(label)) == {0, k}
        # J_pᵀF is the virtual work of F at the world point: finite differences of its position
        i = 200
        data = model.createData()

        def world_point(qq):
            pin.forwardKinematics(model, data, qq)
            return data.oMi[k].act(np.asarray(c.point))

        h = 1e-6
        F = c.force(t[i]) * np.asarray(c.direction)
        fd = [F @ (world_point(q[i] + h * np.eye(7)[j]) - world_point(q[i] - h * np.eye(7)[j])) / (2 * h) for j in range(7)]
        np.testing.assert_allclose(tau_ext[i], fd, atol=1e-6)
        det = ContactDetector(obs, FixedThreshold(0.05))
        out = det.run(t, q, dq, _exact_tau_m(chain, q, dq, tau_ext))
        if k < 7:
            assert np.max(np.abs(np.asarray(out.r)[:, k:])) < 1e-8
        ev = contact_events(t, out.contact, out.link, out.r)
        assert len(ev) == 1 and ev.link[0] == k


def _noisy_free_log(arm, T=1500, seed=0, sigma=0.1):
    t, q, dq = _motion(T)
    tau_m = _exact_tau_m(arm, q, dq, np.zeros_like(q)) + sigma * np.random.default_rng(seed).standard_normal(q.shape)
    return t, q, dq, tau_m


@pytest.mark.parametrize("debounce", [1, 2])
def test_calibration_gives_no_alarm_on_its_own_log_and_is_the_smallest(arm, debounce):
    t, q, dq, tau_m = _noisy_free_log(arm)
    wrong = TwoLinkArm(m2=1.2, damping=(0.8, 1.3))  # a model error on top of the noise
    obs = MomentumObserver(wrong)
    for margin in (1.0, 1.2):
        fixed = FixedThreshold.calibrate(obs, t, q, dq, tau_m, margin=margin, debounce=debounce)
        out = ContactDetector(obs, fixed, debounce=debounce).run(t, q, dq, tau_m)
        assert not np.any(np.asarray(out.contact))
    lower = FixedThreshold(np.asarray(FixedThreshold.calibrate(obs, t, q, dq, tau_m, margin=1.0, debounce=debounce).per_joint) * 0.999)
    assert np.any(np.asarray(ContactDetector(obs, lower, debounce=debounce).run(t, q, dq, tau_m).contact))
    # any threshold kind: per-joint scales from the free log
    det = ContactDetector(obs, AdaptiveThreshold(3.0, 0.05, noise=0.01), debounce=debounce).calibrate(t, q, dq, tau_m, margin=1.0)
    assert not np.any(np.asarray(det.run(t, q, dq, tau_m).contact))


def test_calibration_skips_the_observer_start_up(arm):
    """A transient in the first samples (a data edge) does not set the thresholds: calibration
    starts after the residual filter's settling time (ρᴺ ≤ 1e-3), or after skip_s."""
    t, q, dq, tau_m = _noisy_free_log(arm)
    tau_m = tau_m.copy()
    tau_m[1:8] += np.array([30.0, -20.0])  # a start-up spike, far above the free-motion residual
    obs = MomentumObserver(arm)
    assert settling_time(obs) == pytest.approx(math.ceil(math.log(1e-3) / math.log(1 - 1e-3 * 40.0)) * 1e-3)  # 0.170 s
    pd = PDMomentumObserver(arm)
    # the PD-MO (K_P = 40, K_D = 20) has a slow mode: λ² + 20λ + 40 = 0, λ ≈ −2.25 /s → ≈ 3.07 s
    assert settling_time(pd) == pytest.approx(math.log(1e-3) / -2.2540333, rel=0.01)
    r = np.asarray(obs.run(t, q, dq, tau_m).r)
    start = int(np.searchsorted(t, t[0] + settling_time(obs) - 1e-12))
    fixed = FixedThreshold.calibrate(obs, t, q, dq, tau_m, margin=1.0)
    np.testing.assert_allclose(fixed.per_joint, np.abs(r[start:]).max(axis=0))
    assert np.all(np.asarray(fixed.per_joint) < 0.2 * np.abs(r[1:]).max(axis=0))
    whole = FixedThreshold.calibrate(obs, t, q, dq, tau_m, margin=1.0, skip_s=0.0)  # the whole log but r_0 = 0
    np.testing.assert_allclose(whole.per_joint, np.abs(r[1:]).max(axis=0))
    det = ContactDetector(obs, AdaptiveThreshold(3.0, 0.05, noise=0.01)).calibrate(t, q, dq, tau_m, margin=1.0, skip_s=0.5)
    out = det.run(t, q, dq, tau_m)
    assert not np.any(np.asarray(out.contact)[int(np.searchsorted(t, 0.5)):]) and np.any(np.asarray(out.contact)[:50])
    with pytest.raises(OptionError, match="skip_s"):
        FixedThreshold.calibrate(obs, t, q, dq, tau_m, skip_s=-1.0)
    with pytest.raises(DataError, match="start-up"):
        FixedThreshold.calibrate(obs, t[:100], q[:100], dq[:100], tau_m[:100])


def test_residual_variance_follows_the_filter_norms(arm):
    """White torque noise σ² through the observer: Var(r_j) = ‖H‖₂² σ² (docs/theory.md,
    "Detection thresholds"); the MO's ‖H‖₂² = T k/(2 − T k); ‖H‖∞² = 1 (MO), 1.148 (PD-MO 40/20)."""
    sigma = 0.3
    t, q, dq, tau_m = _noisy_free_log(arm, T=40000, seed=3, sigma=sigma)
    for obs in (MomentumObserver(arm, StaticGain(40.0)), PDMomentumObserver(arm, StaticGain(40.0), K_D=20.0)):
        f = ResidualFilter.of(obs, TS)
        g2 = np.asarray(f.h2_squared(np.asarray(obs.gain.K)))
        r = np.asarray(obs.run(t, q, dq, tau_m).r)[2000:]
        np.testing.assert_allclose(r.var(axis=0), g2 * sigma**2, rtol=0.12)
        if isinstance(obs, PDMomentumObserver):
            np.testing.assert_allclose(np.asarray(f.hinf2), 1.1477, atol=2e-3)
        else:
            np.testing.assert_allclose(g2, 0.04 / 1.96, rtol=1e-12)
            np.testing.assert_allclose(np.asarray(f.hinf2), 1.0)


def test_adaptive_threshold_formula(two_link_model):
    model, _ = two_link_model
    obs = MomentumObserver(model, CovarianceAdaptiveGain())
    det = ContactDetector(obs, AdaptiveThreshold([4.0, 5.0], [0.1, 0.2], noise=0.02))
    S = np.array([[0.3, 0.05], [0.05, 0.2]])
    K = np.asarray(obs.gain.matrix_from_covariance(S))
    _, th = det.threshold.value(0.0, S, K)
    g2 = TS * np.diag(K) / (2 - TS * np.diag(K))
    np.testing.assert_allclose(th, np.array([4.0, 5.0]) * np.sqrt(np.diag(S) + g2 * 0.02) + np.array([0.1, 0.2]), rtol=1e-12)
    # the L-GP's own noise variance is the default
    d2 = ContactDetector(obs, AdaptiveThreshold(3.0))
    np.testing.assert_allclose(np.asarray(d2.threshold.noise), np.diag(np.asarray(model.noise_tau)))


def test_bound_threshold_certificates(two_link_model, arm):
    model, _ = two_link_model
    # MO: the discrete Theorem 1 reaches Theorem 1's radius Δ k̄/k̲ for a constant Δ
    for gain in (StaticGain(40.0), CovarianceAdaptiveGain()):
        det = ContactDetector(MomentumObserver(model, gain), BoundThreshold(0.01, n_points=1000, noise=0.0))
        th = det.threshold
        S = np.diag([0.2, 0.1])
        v, val = 0.0, None
        for _ in range(3000):
            v, val = th.value(v, S, np.eye(2))
        Delta = float(th.model_error_bound(S))
        lo, hi = det.observer.gain_bounds()
        np.testing.assert_allclose(val, Delta * hi / lo, rtol=1e-6)
        np.testing.assert_allclose(Delta, lgp.bounds.beta_finite(0.01, 1000, 2) * np.sqrt(0.2), rtol=1e-9)
    # PD-MO: a verified certificate; the bound holds along a free motion of the true arm
    pd = ContactDetector(PDMomentumObserver(model, CovarianceAdaptiveGain()), BoundThreshold(0.01))
    assert 0 < pd.threshold.gamma < 1 and pd.threshold.c_in > 0
    t, q, dq, tau_m = _noisy_free_log(arm, T=600, sigma=0.05)
    for det in (pd, ContactDetector(MomentumObserver(model), BoundThreshold(0.01))):
        out = det.run(t, q, dq, tau_m)
        assert np.all(np.abs(np.asarray(out.r)) <= np.asarray(out.threshold)) and not np.any(np.asarray(out.contact))


def test_bound_thresholds_share_one_error_bound(two_link_model, arm):
    """A bound threshold's log values are its per-sample recursion (the generic definition); a
    precomputed Δ along the log gives the same thresholds, and is shared only between thresholds
    with the same constants."""
    from lagrangian_gp.detection.thresholds import scan_log_values

    model, _ = two_link_model
    t, q, dq, tau_m = _noisy_free_log(arm, T=300, sigma=0.05)
    ddq = np.gradient(dq, TS, axis=0)
    dets = [ContactDetector(MomentumObserver(model, CovarianceAdaptiveGain(measured_acceleration=True)), BoundThreshold(0.01, floor=0.05)),
            ContactDetector(PDMomentumObserver(model, CovarianceAdaptiveGain(measured_acceleration=True)), BoundThreshold(0.01))]
    Sigma = jnp.asarray(model.torque(q, dq, ddq).cov)
    th0, th1 = dets[0].threshold, dets[1].threshold
    assert th0.same_error_bound(th1) and th1.same_error_bound(th0)
    assert th0.gamma != th1.gamma  # different observers: only Δ is shared
    other = ContactDetector(dets[0].observer, BoundThreshold(0.01, noise=0.3)).threshold
    assert not th0.same_error_bound(other) and not th0.same_error_bound(FixedThreshold(1.0))
    Delta = np.asarray(th0.error_bounds(Sigma))
    np.testing.assert_allclose(Delta, [float(th0.model_error_bound(S)) for S in Sigma], rtol=1e-13)
    for det in dets:
        K = jnp.asarray(det.observer.run(t, q, dq, tau_m, ddq).gain)
        # the same recursion in two programs: γ_T rounding, amplified by the recursion's gain 1/(1 − γ)
        tol = rounding(len(t), 1.0 / (1.0 - det.threshold.gamma))
        np.testing.assert_allclose(np.asarray(det.threshold.log_values(Sigma, K)),
                                   np.asarray(scan_log_values(det.threshold, Sigma, K)), rtol=tol)
        a = run_detector(det, t, q, dq, tau_m, ddq, covariance=Sigma)
        b = run_detector(det, t, q, dq, tau_m, ddq, covariance=Sigma, error_bound=Delta)
        for f in ("threshold", "contact", "link", "ratio"):
            np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
    with pytest.raises(DataError, match="error_bound must be a finite"):
        run_detector(dets[0], t, q, dq, tau_m, ddq, covariance=Sigma, error_bound=Delta[:-1])
    with pytest.raises(OptionError, match="error_bound is for a BoundThreshold"):
        run_detector(ContactDetector(dets[0].observer, FixedThreshold(1.0)), t, q, dq, tau_m, ddq, error_bound=Delta)
    # the documented keywords of ContactDetector.run / calibrate: one more release, with a warning
    with pytest.warns(DeprecationWarning, match="moved to lagrangian_gp.internal.run_detector"):
        old = dets[0].run(t, q, dq, tau_m, ddq, covariance=Sigma, error_bound=Delta)
    new = run_detector(dets[0], t, q, dq, tau_m, ddq, covariance=Sigma, error_bound=Delta)
    np.testing.assert_array_equal(np.asarray(old.threshold), np.asarray(new.threshold))
    with pytest.warns(DeprecationWarning, match="internal.calibrate_detector"):
        cal_old = dets[0].calibrate(t, q, dq, tau_m, ddq, covariance=Sigma, skip_s=0.0)
    np.testing.assert_array_equal(np.asarray(cal_old.scale), np.asarray(calibrate_detector(dets[0], t, q, dq, tau_m, ddq, covariance=Sigma,
                                                                                            skip_s=0.0).scale))
    with pytest.raises(TypeError, match="unexpected keyword argument 'output'"):
        dets[0].run(t, q, dq, tau_m, ddq, output=old)


def test_streaming_equals_run(two_link_model, arm):
    model, _ = two_link_model
    t, q, dq = _motion(160)
    tau_ext = np.zeros_like(q)
    tau_ext[60:110] = [6.0, -2.0]
    tau_m = _exact_tau_m(arm, q, dq, tau_ext) + 0.02 * np.random.default_rng(1).standard_normal(q.shape)
    ddq = np.gradient(dq, TS, axis=0)
    cases = [
        ContactDetector(MomentumObserver(model, CovarianceAdaptiveGain()), AdaptiveThreshold(3.0, 0.2), debounce=2, release=0.5),
        ContactDetector(PDMomentumObserver(model, CovarianceAdaptiveGain(measured_acceleration=True)), BoundThreshold(0.5, floor=0.1)),
        ContactDetector(MomentumObserver(model), AdaptiveThreshold(3.0, 0.2), measured_acceleration=True, debounce=3),
        ContactDetector(MomentumObserver(arm), FixedThreshold([0.5, 0.4]), release=0.7),
    ]
    for det in cases:
        out = det.run(t, q, dq, tau_m, ddq)
        st = det.init(t[0], q[0], dq[0])
        step = jax.jit(lambda s, *a, _d=det: _d.step(s, *a))
        rows = []
        for k in range(1, len(t)):
            st, o = step(st, t[k], q[k], dq[k], tau_m[k], ddq[k])
            rows.append(o)
        for f in ("r", "threshold", "ratio"):
            np.testing.assert_allclose(np.stack([getattr(o, f) for o in rows]), np.asarray(getattr(out, f))[1:], rtol=1e-7, atol=1e-9)
        for f in ("contact", "link"):
            np.testing.assert_array_equal(np.stack([getattr(o, f) for o in rows]), np.asarray(getattr(out, f))[1:])
        assert np.asarray(out.contact).any()


def test_streaming_hold_and_flag(arm):
    t, q, dq = _motion(60)
    tau_ext = np.zeros_like(q)
    tau_ext[5:] = [3.0, 0.0]
    tau_m = _exact_tau_m(arm, q, dq, tau_ext)
    det = ContactDetector(MomentumObserver(arm), FixedThreshold(1.0), debounce=4)
    step = jax.jit(lambda *a: det.step(*a))
    st = det.init(t[0], q[0], dq[0])
    outs, states = [], []
    for k in range(1, 60):
        qk, tk = q[k].copy(), t[k]
        if k == 20:
            qk[1] = np.nan
        if k == 30:
            tk = t[29]  # does not increase
        st, o = step(st, tk, qk, dq[k], tau_m[k])
        outs.append(o)
        states.append(st)
    flags = [bool(o.valid) for o in outs]
    assert flags.count(False) == 2 and not flags[19] and not flags[29]
    for k in (19, 29):  # held: the decision state and the residual repeat the previous sample's
        np.testing.assert_array_equal(np.asarray(states[k].count), np.asarray(states[k - 1].count))
        assert bool(outs[k].contact) == bool(outs[k - 1].contact)
        np.testing.assert_array_equal(np.asarray(outs[k].r), np.asarray(outs[k - 1].r))
    assert all(np.all(np.isfinite(np.asarray(o.r))) for o in outs) and bool(outs[-1].contact)


def test_decision_sweep_equals_the_scan_at_every_scale():
    """decide_scales (one scan vmapped over threshold scales, what the studies score with) row by
    row equals the detector's scan at θ·s, and equals the NumPy sweep of earlier releases (an
    independent implementation, deprecated: it warns)."""
    rng = np.random.default_rng(0)
    T, n = 3000, 3
    base = np.cumsum(rng.standard_normal((T, n)), axis=0) * 0.05
    r = base + np.where(rng.uniform(size=(T, 1)) < 0.02, 3.0, 0.0) * rng.standard_normal((T, n))
    th = 1.0 + 0.3 * np.abs(np.sin(np.arange(T) / 50.0))[:, None] * np.ones(n)
    r[0] = 0.0  # the scan's first row is its initial state; the sweep counts row 0 as a sample
    scales = (1.0, 0.7, 1.6, 1e3)  # 1e3: no contact at all
    for debounce, release in ((1, 1.0), (3, 0.6), (5, 0.3)):
        cs, ls = decide_scales(r, th, scales, debounce=debounce, release=release)
        assert cs[0].sum() > 10
        with pytest.warns(DeprecationWarning, match="NumPy decision sweep"):
            ratio, held = decision_ratios(r, th, debounce=debounce)
        for i, scale in enumerate(scales):
            c, lk = _decide_scan(jax.numpy.asarray(r), jax.numpy.asarray(scale * th), jax.numpy.ones(T, bool), debounce, release)
            np.testing.assert_array_equal(np.asarray(c), cs[i])
            np.testing.assert_array_equal(np.asarray(lk), ls[i])
            with pytest.warns(DeprecationWarning):
                c3, l3 = decide_ratios(ratio, held, scale=scale, release=release)
            np.testing.assert_array_equal(c3, cs[i])
            np.testing.assert_array_equal(l3, ls[i])
            ev = contact_events(np.arange(T) * 1e-3, cs[i], ls[i], r)
            ev2 = contact_events(np.arange(T) * 1e-3, cs[i], ls[i], None, r_norm=np.linalg.norm(r, axis=1))
            assert (len(ev) >= 1) == (scale < 100) and ev.start.tolist() == ev2.start.tolist() and np.array_equal(ev.peak_Nm, ev2.peak_Nm)
    # row 0 is a sample of the sweep: a log that starts in contact is in contact from row 0
    hot = np.full((20, n), 5.0)
    assert decide(hot, np.ones((20, n)))[0][0]
    with pytest.raises(DataError, match="scales must be positive"):
        decide_scales(r, th, [1.0, -1.0])


def test_numpy_decision_without_a_release_or_a_start():
    """A contact that is never released runs to the end of the log; no significant sample, no
    contact; both equal the scan."""
    T, n = 400, 2
    th = np.ones((T, n))
    r = np.zeros((T, n))
    r[50:, 1] = 5.0  # joint 2 significant from sample 50 to the end
    r[120:, 0] = 3.0  # joint 1 as well from sample 120: the link stays the highest joint, 2
    for rr in (r, np.zeros((T, n)), np.full((T, n), 9.0)):
        rr = rr.copy()
        rr[0] = 0.0
        c, lk = _decide_scan(jax.numpy.asarray(rr), jax.numpy.asarray(th), jax.numpy.ones(T, bool), 3, 0.5)
        c2, l2 = decide(rr, th, debounce=3, release=0.5)
        np.testing.assert_array_equal(np.asarray(c), c2)
        np.testing.assert_array_equal(np.asarray(lk), l2)
    c2, l2 = decide(r, th, debounce=3, release=0.5)
    assert c2[52:].all() and not c2[:52].any() and l2[-1] == 2


def test_events_references_and_scores():
    t = np.arange(2000) * 1e-3
    label = np.zeros(2000, int)
    label[200:300], label[1000:1020] = 3, 1
    tau_ext = np.zeros((2000, 4))
    tau_ext[200:300, :3] = [1.0, 0.5, 2.0]
    tau_ext[1000:1020, 0] = 4.0
    ref = reference_events(t, contact=label, tau_ext=tau_ext)
    assert ref.start.tolist() == [200, 1000] and ref.link.tolist() == [3, 1] and ref.peak_Nm[1] == 4.0
    ref2 = reference_events(t, tau_ext=tau_ext)
    assert ref2.start.tolist() == [200, 1000] and ref2.link.tolist() == [3, 1]
    contact = np.zeros(2000, bool)
    contact[212:280] = True  # detects the first, 12 ms late, isolates link 3
    contact[1500:1510] = True  # a false alarm
    link = np.where(contact, 3, 0)
    det = contact_events(t, contact, link, np.ones((2000, 4)))
    sc = score_events(t, det, ref, grace_s=0.1)
    assert sc["n_reference_detected"] == 1 and sc["detection_rate"] == 0.5 and sc["false_alarms"] == 1
    np.testing.assert_allclose(sc["delay_median_s"], 0.012)
    assert sc["isolation_accuracy"] == 1.0 and sc["free_minutes"] > 0


def test_contact_labels_in_log_files(tmp_path):
    t = np.arange(40) * 1e-3
    q, tau = np.zeros((40, 2)), np.zeros((40, 2))
    label = np.zeros(40, int)
    label[10:15] = 2
    for ext in ("csv", "npz"):
        write_log(tmp_path / f"l.{ext}", t, q, tau, contact=label)
        assert read_log(tmp_path / f"l.{ext}")["contact"].tolist() == label.tolist()
        assert load_log(tmp_path / f"l.{ext}").contact.tolist() == label.tolist()
    # non-uniform time stamps: the label stays with its recorded sample (nothing interpolated)
    tj = t + np.r_[0, np.random.default_rng(0).uniform(-3e-4, 3e-4, 38), 0]
    write_log(tmp_path / "j.csv", tj, q, tau, contact=label)
    lg = load_log(tmp_path / "j.csv")
    assert lg.preprocessing["resampled"] and lg.contact.tolist() == label.tolist()
    for bad, match in ((1.5, "'contact': 1.5; the contact label is 0"), (3, r"link number 1\.\.2"), (-1, "'contact': -1;")):
        lb = label.astype(float)
        lb[12] = bad
        write_log(tmp_path / "b.csv", t, q, tau, contact=lb, overwrite=True)
        with pytest.raises(ValueError, match=match):
            read_log(tmp_path / "b.csv")


def test_bad_threshold_and_detector_options(arm, two_link_model):
    model, _ = two_link_model
    obs = MomentumObserver(arm)
    with pytest.raises(ValueError, match="kappa must be finite and >= 0"):
        AdaptiveThreshold(-1.0)
    with pytest.raises(ValueError, match="kappa"):
        AdaptiveThreshold([3.0, -0.5])
    with pytest.raises(ValueError, match="threshold must be a FixedThreshold, AdaptiveThreshold, BoundThreshold or RateThreshold"):
        ContactDetector(obs, "adaptive")
    with pytest.raises(ValueError, match="threshold must be"):
        ContactDetector(obs, 3.0)
    with pytest.raises(ValueError, match="observer must be"):
        ContactDetector(arm, FixedThreshold(1.0))
    with pytest.raises(ValueError, match="> 0"):
        FixedThreshold(0.0)
    with pytest.raises(ValueError, match=r"one entry per joint \(2,\)"):
        ContactDetector(obs, FixedThreshold([1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="no noise level"):
        ContactDetector(obs, AdaptiveThreshold(3.0))
    with pytest.raises(ValueError, match="posterior covariance"):
        ContactDetector(obs, BoundThreshold())
    with pytest.raises(ValueError, match="debounce"):
        ContactDetector(obs, FixedThreshold(1.0), debounce=0)
    for rel in (0.0, 1.5):
        with pytest.raises(ValueError, match="release"):
            ContactDetector(obs, FixedThreshold(1.0), release=rel)
    with pytest.raises(ValueError, match="not stable"):
        ContactDetector(obs, AdaptiveThreshold(3.0, noise=0.1), sample_time=0.05)
    with pytest.raises(ValueError, match="delta"):
        BoundThreshold(delta=1.5)
    with pytest.raises(ValueError, match="margin"):
        FixedThreshold.from_residual(np.ones((10, 2)), margin=0.5)
    det = ContactDetector(MomentumObserver(model), AdaptiveThreshold(3.0), measured_acceleration=True)
    st = det.init(0.0, np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="measured acceleration"):
        det.step(st, 1e-3, np.zeros(2), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="shape"):
        ContactDetector(obs, FixedThreshold(1.0)).step(ContactDetector(obs, FixedThreshold(1.0)).init(0.0, np.zeros(2), np.zeros(2)),
                                                       1e-3, np.zeros(3), np.zeros(2), np.zeros(2))


# ----------------------------------------------------------------------------- lgp detect
RATE = 200.0
URDF = urdf_path("two_link")


def _urdf_log(T, seed, contacts):
    """The shipped two-link URDF arm (viscous friction), a multi-sine motion, sensor noise and
    piecewise-constant external torques ``contacts = [(t0, t1, link, torque)]``."""
    robot = chain_from_urdf(URDF, viscous=[0.5, 0.3])
    rng = np.random.default_rng(seed)
    t = np.arange(int(T * RATE)) / RATE
    w = 2 * np.pi * np.array([[0.2, 0.55, 1.1], [0.3, 0.7, 1.3]])
    a = np.array([[0.5, 0.25, 0.1], [0.5, 0.25, 0.1]])
    arg = w[None] * t[:, None, None] + rng.uniform(0, 2 * np.pi, w.shape)[None]
    q, dq, ddq = np.sum(a * np.sin(arg), -1), np.sum(a * w * np.cos(arg), -1), -np.sum(a * w**2 * np.sin(arg), -1)
    tau_ext, label = np.zeros_like(q), np.zeros(len(t), int)
    for t0, t1, link, tq in contacts:
        sel = (t >= t0) & (t < t1)
        tau_ext[sel], label[sel] = tq, link
    tau = np.asarray(jax.vmap(robot.torque)(q, dq, ddq)) - tau_ext + 0.05 * rng.standard_normal(q.shape)
    return t, q, tau, dq, ddq, tau_ext, label


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("detect")
    t, q, tau, dq, ddq, _, _ = _urdf_log(8, 0, [])
    write_log(d / "train.csv", t, q, tau, dq=dq, ddq=ddq)
    t, q, tau, dq, ddq, _, _ = _urdf_log(4, 1, [])
    write_log(d / "free.csv", t, q, tau, dq=dq, ddq=ddq)
    t, q, tau, dq, ddq, te, lb = _urdf_log(4, 2, [(1.0, 1.6, 2, [3.0, -2.0]), (2.5, 2.7, 1, [6.0, 0.0])])
    write_log(d / "contact.csv", t, q, tau, dq=dq, ddq=ddq, tau_ext=te, contact=lb)
    write_log(d / "contact_ext.npz", t, q, tau, dq=dq, ddq=ddq, tau_ext=te)
    assert main(["fit", str(d / "train.csv"), "--model", "pcls", "--urdf", URDF, "--out", str(d / "pcls.npz")]) == 0
    # an L-GP with the PC-LS prior on default hyperparameters (no optimisation: quick)
    pcls = lgp.load(d / "pcls.npz")
    tr = read_log(d / "train.csv")
    k = np.linspace(0, len(tr["t"]) - 1, 40).astype(int)
    m = lgp.fit(tr["q"][k], tr["dq"][k], tr["ddq"][k], tr["tau"][k], prior=pcls.to_chain(), noise_tau=0.05**2, optimize=False)
    m.save(d / "lgp.npz", extra={"model": "lgp", "n_dof": 2, "cutoff_hz": 20.0})
    # the sparse L-GP of the same prior on every training sample (what --sparse writes)
    from lagrangian_gp.posterior.prior import LagrangianPrior

    sp = lgp.fit_sparse(tr["q"], tr["dq"], tr["ddq"], tr["tau"], inducing=6, prior=LagrangianPrior.of(m))
    sp.save(d / "sparse.npz", extra={"model": "lgp", "n_dof": 2, "cutoff_hz": 20.0})
    assert main(["fit", str(d / "train.csv"), "--model", "segp", "--samples", "20", "--out", str(d / "segp.npz")]) == 0
    return d


def test_lgp_detect_finds_the_labelled_contacts(cli_files, capsys):
    d = cli_files
    runs = [
        ("pcls", ["--threshold", "fixed", "--calibrate", str(d / "free.csv")]),
        ("lgp", ["--threshold", "adaptive", "--kappa", "5", "--calibrate", str(d / "free.csv")]),
        ("lgp", ["--threshold", "bound", "--observer", "pd-mo", "--gain", "adaptive", "--acceleration", "estimate"]),
    ]
    for i, (kind, extra) in enumerate(runs):
        out, js = d / f"ev{i}.csv", d / f"ev{i}.json"
        assert main(["detect", str(d / f"{kind}.npz"), str(d / "contact.csv"), *extra, "--out", str(out), "--json", str(js)]) == 0
        assert out.read_text().splitlines()[0] == "start_s,end_s,peak_residual_Nm,link,segment"
        m = json.loads(js.read_text())
        assert m["reference"] == "contact column" and m["scores"]["n_reference"] == 2
        if kind == "pcls" or extra[1] == "adaptive":  # calibrated: both contacts found, isolated, no false alarm
            assert m["scores"]["detection_rate"] == 1.0 and m["scores"]["false_alarms"] == 0
            assert m["scores"]["isolation_accuracy"] == 1.0 and m["scores"]["delay_median_s"] < 0.05
            ev = np.atleast_2d(np.loadtxt(out, delimiter=",", skiprows=1))
            assert ev.shape == (2, 5) and ev[:, 3].tolist() == [2, 1] and ev[:, 4].tolist() == [0, 0]
        else:  # the certified bound is conservative: no false alarm
            assert m["scores"]["false_alarms"] == 0
    # a tau_ext reference instead of labels; the same numbers as the Python API
    from lagrangian_gp import workflow as W

    assert main(["detect", str(d / "pcls.npz"), str(d / "contact_ext.npz"), "--threshold", "fixed", "--calibrate",
                 str(d / "free.csv"), "--out", str(d / "e.csv"), "--json", str(d / "e.json")]) == 0
    m = json.loads((d / "e.json").read_text())
    assert m["reference"].startswith("tau_ext") and m["scores"]["detection_rate"] == 1.0
    _, model, ex = W.load_model(d / "pcls.npz")
    ev, _, met = W.detect_log(model, W.load_log_for_model(ex, d / "contact_ext.npz", 2), threshold="fixed",
                              calibration=W.load_log_for_model(ex, d / "free.csv", 2))
    assert met["n_events"] == m["n_events"] and np.allclose(ev.start_s, np.loadtxt(d / "e.csv", delimiter=",", skiprows=1)[:, 0])
    capsys.readouterr()


def test_lgp_detect_errors_are_one_line(cli_files, capsys):
    d = cli_files
    base = [str(d / "pcls.npz"), str(d / "contact.csv")]
    raw = read_log(d / "contact.csv")
    t_gap = raw["t"].copy()
    t_gap[len(t_gap) // 2:] += 1.0  # two recordings in one file
    write_log(d / "gap.csv", t_gap, raw["q"], raw["tau"], dq=raw.get("dq"), ddq=raw.get("ddq"), overwrite=True)
    cases = [
        (["detect", *base, "--out", str(d / "x.csv")], "--calibrate FREE_LOG"),  # safe by default: no uncalibrated run
        (["detect", *base, "--calibrate", str(d / "free.csv"), "--calibrate-first", "1", "--out", str(d / "x.csv")], "not both"),
        (["detect", *base, "--calibrate", str(d / "free.csv"), "--out", str(d / "x.csv")], "needs at least 59 windows"),
        (["detect", *base, "--calibrate-first", "9", "--out", str(d / "x.csv")], "nothing to score"),
        (["detect", *base, "--calibrate-first", "2", "--false-alarm-rate", "30", "--out", str(d / "x.csv")], "contact-free"),
        (["detect", *base, "--threshold", "fixed", "--out", str(d / "x.csv")], "--levels"),
        (["detect", *base, "--threshold", "fixed", "--levels", "1,2,3", "--out", str(d / "x.csv")], "one entry per joint"),
        (["detect", *base, "--threshold", "bound", "--out", str(d / "x.csv")], "posterior covariance"),
        (["detect", *base, "--threshold", "adaptive", "--out", str(d / "x.csv")], "noise"),
        (["detect", *base, "--threshold", "fixed", "--calibrate", str(d / "contact.csv"), "--out", str(d / "x.csv")], "contact-free"),
        (["detect", *base, "--threshold", "fixed", "--calibrate", str(d / "free.csv"), "--margin", "0.5", "--out", str(d / "x.csv")], "margin"),
        (["detect", *base, "--levels", "1,1", "--threshold", "fixed", "--out", str(d / "x.txt")], ".csv"),
        (["detect", str(d / "missing.npz"), str(d / "contact.csv"), "--out", str(d / "x.csv")], "missing.npz"),
        (["detect", str(d / "pcls.npz"), str(d / "nope.csv"), "--levels", "1,1", "--threshold", "fixed", "--out", str(d / "x.csv")], "nope.csv"),
        (["detect", *base, "--gain", "adaptive", "--levels", "1,1", "--threshold", "fixed", "--out", str(d / "x.csv")], "posterior covariance"),
        (["detect", str(d / "segp.npz"), str(d / "contact.csv"), "--out", str(d / "x.csv")], "no mass matrix"),
    ]
    for argv, match in cases:
        assert main(argv) == 1, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("lgp detect: error:") and match in err, (argv, err)
    assert not (d / "x.csv").exists()
    # never overwritten unless asked
    keep = d / "keep.csv"
    keep.write_text("user data")
    ok = ["detect", *base, "--threshold", "fixed", "--levels", "1,1", "--out", str(keep)]
    assert main(ok) == 1 and keep.read_text() == "user data" and "exists" in capsys.readouterr().err
    assert main([*ok, "--overwrite"]) == 0 and keep.read_text().startswith("start_s")
    # malformed option values are refused while parsing: one line, exit status 2
    capsys.readouterr()
    for argv, match in (
        (["detect", *base, "--threshold", "fixed", "--levels", "1,a"], "--levels: must be comma-separated numbers"),
        (["detect", *base, "--threshold", "fixed", "--levels", "1,-1"], "--levels: must be positive"),
        (["detect", str(d / "lgp.npz"), str(d / "contact.csv"), "--kappa", "-2"], "--kappa: must be a positive number"),
        (["detect", *base, "--levels", "1,1", "--threshold", "fixed", "--debounce", "0"], "--debounce: must be an integer >= 1"),
        (["detect", *base, "--delta", "1.5"], "--delta: must be a probability"),
        (["detect", *base, "--calibrate", str(d / "free.csv"), "--false-alarm-rate", "0"], "--false-alarm-rate: must be a positive"),
        (["detect", *base, "--calibrate", str(d / "free.csv"), "--gap-factor", "1"], "--gap-factor: must be a number > 1"),
        (["detect", *base, "--calibrate-first", "-3"], "--calibrate-first: must be a positive"),
    ):
        with pytest.raises(SystemExit) as ei:
            main([*argv, "--out", str(d / "x.csv")])
        err = capsys.readouterr().err.strip()
        assert ei.value.code == 2 and len(err.splitlines()) == 1 and match in err, (argv, err)
    assert not (d / "x.csv").exists()
    with pytest.raises(SystemExit) as ei:
        main(["detect", "--help"])
    assert ei.value.code == 0 and "example" in capsys.readouterr().out


def test_lgp_detect_at_a_rate_on_a_log_with_gaps(cli_files, capsys):
    """The default rate threshold: calibrated on the log's own first seconds (only the rest
    scored) or on a free log; a log with a gap runs per segment, events say their segment."""
    d = cli_files
    js = d / "rate.json"
    argv = ["detect", str(d / "pcls.npz"), str(d / "contact.csv"), "--calibrate-first", "0.9", "--false-alarm-rate", "120",
            "--window", "0.1", "--out", str(d / "rate.csv"), "--json", str(js)]
    assert main(argv) == 0
    m = json.loads(js.read_text())
    assert m["detector"]["threshold"]["kind"] == "rate" and m["false_alarm_rate_per_min"] == 120.0
    assert m["calibration"] == {"source": "first seconds of the log", "first_s": 0.9, "free_minutes": pytest.approx(0.7 / 60),
                                "windows": 7}
    assert m["scored_from_s"] >= 0.9 and m["scores"]["detection_rate"] == 1.0 and m["level"] > 0
    raw = read_log(d / "contact.csv")
    t_gap = raw["t"].copy()
    t_gap[len(t_gap) // 2:] += 1.0  # two recordings in one file: contacts at 1.0 s and 2.5 + 1 s
    write_log(d / "gap2.csv", t_gap, raw["q"], raw["tau"], dq=raw["dq"], ddq=raw["ddq"], contact=raw["contact"])
    assert main(["detect", str(d / "pcls.npz"), str(d / "gap2.csv"), "--calibrate", str(d / "free.csv"), "--false-alarm-rate",
                 "30", "--out", str(d / "gap.csv.out.csv"), "--json", str(d / "gap.json")]) == 0
    m = json.loads((d / "gap.json").read_text())
    assert len(m["segments"]) == 2 and all(s["n_events"] >= 1 for s in m["segments"])
    ev = np.atleast_2d(np.loadtxt(d / "gap.csv.out.csv", delimiter=",", skiprows=1))
    assert ev[:, 4].tolist() == sorted(ev[:, 4].tolist()) and set(ev[:, 4].tolist()) == {0, 1}
    assert m["scores"]["detection_rate"] == 1.0 and m["scores"]["false_alarms"] == 0
    # one gap rule, one option: a large factor joins the two recordings into one segment
    assert main(["detect", str(d / "pcls.npz"), str(d / "gap2.csv"), "--calibrate", str(d / "free.csv"), "--false-alarm-rate",
                 "30", "--gap-factor", "5000", "--out", str(d / "gap1.csv"), "--json", str(d / "gap1.json")]) == 0
    assert len(json.loads((d / "gap1.json").read_text())["segments"]) == 1
    capsys.readouterr()



def test_plots_and_trace_of_a_users_log(cli_files, capsys):
    """--plot on evaluate, observe and detect writes a PNG that reads back with one panel per
    joint (and the ratio panel for detect); --trace has one row per scored sample."""
    import matplotlib.image as mpimg

    d = cli_files
    m, log = str(d / "pcls.npz"), str(d / "contact.csv")
    runs = [
        ["evaluate", m, log, "--plot", str(d / "ev.png")],
        ["observe", str(d / "lgp.npz"), log, "--out", str(d / "ob.csv"), "--plot", str(d / "ob.png")],
        ["detect", m, log, "--calibrate", str(d / "free.csv"), "--false-alarm-rate", "30", "--out", str(d / "ev_p.csv"),
         "--plot", str(d / "det.png"), "--trace", str(d / "trace.csv")],
    ]
    for argv in runs:
        assert main(argv) == 0, argv
    for name, rows in (("ev.png", 2), ("ob.png", 2), ("det.png", 3)):
        img = mpimg.imread(d / name)
        assert img.ndim == 3 and img.shape[0] >= 110 * (1.6 * rows + 1.0) - 2 and img.shape[1] == 1100
        assert img[..., :3].std() > 0.05  # not blank
    tr = np.loadtxt(d / "trace.csv", delimiter=",", skiprows=1)
    header = (d / "trace.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", "r1", "r2", "threshold1", "threshold2", "ratio", "contact", "link", "valid", "segment"]
    assert tr.shape == (len(read_log(d / "contact.csv")["t"]), 10)
    ratio = np.max(np.abs(tr[:, 1:3]) / tr[:, 3:5], axis=1)
    np.testing.assert_allclose(tr[1:, 5], ratio[1:], rtol=1e-9)  # the ratio column is what it says
    assert set(np.unique(tr[:, 6])) <= {0, 1} and tr[:, 6].sum() > 0
    # a plot path with the wrong suffix is refused before any work
    assert main(["evaluate", m, log, "--plot", str(d / "ev.jpg")]) == 1
    assert ".png" in capsys.readouterr().err


@pytest.mark.parametrize("kind,form,gain", [("pcls", "mo", "static"), ("lgp", "mo", "static"), ("lgp", "pd-mo", "adaptive"),
                                            ("sparse", "pd-mo", "adaptive")])
def test_exported_observer_step_equals_the_jax_observer(cli_files, kind, form, gain, capsys):
    """`lgp export --format stablehlo`: the step loaded back from its file, run alone over a log,
    equals the JAX observer to float64 rounding of the same program (≤ 1e-9 relative); its
    manifest names the inputs and outputs; `lgp observe --runtime stablehlo` says the same."""
    from lagrangian_gp import workflow as W
    from lagrangian_gp.exported import INPUTS, OUTPUTS, load_exported

    d = cli_files
    out = d / f"{kind}_{form}_{gain}.stablehlo"
    assert main(["export", str(d / f"{kind}.npz"), "--format", "stablehlo", "--observer", form, "--gain", gain,
                 "--out", str(out), "--overwrite"]) == 0
    ex = load_exported(out)
    assert ex.manifest["functions"]["step"]["inputs"][0].startswith(INPUTS[0][0]) and len(ex.manifest["functions"]["step"]["outputs"]) == len(OUTPUTS)
    assert ex.manifest["observer"] == form and ex.manifest["gain"] == gain and ex.manifest["dtype"] == "float64"
    _, model, extra = W.load_model(d / f"{kind}.npz")
    log = W.load_log_for_model(extra, d / "contact.csv", 2, filter_inputs=False)
    obs = W.create_observer(model, observer=form, gain=gain)
    ref = np.asarray(obs.run(log.t, log.q, log.dq, log.tau).r)
    r, valid = ex.run(log.t, log.q, log.dq, log.tau)
    assert valid.all() and np.max(np.abs(r - ref)) <= 1e-9 * np.max(np.abs(ref))
    js = d / f"obs_{kind}_{form}.json"
    argv = ["observe", str(d / f"{kind}.npz"), str(d / "contact.csv"), "--observer", form, "--gain", gain, "--runtime", "stablehlo",
            "--out", str(d / "obs_x.csv"), "--json", str(js), "--overwrite"]
    assert main(argv) == 0
    m = json.loads(js.read_text())
    assert m["runtime"] == "stablehlo" and m["exported_vs_jax_max_abs_Nm"] <= 1e-9 * np.max(np.abs(ref))
    # never overwritten without --overwrite; the wrong suffix is refused before any work
    assert main(["export", str(d / f"{kind}.npz"), "--format", "stablehlo", "--out", str(out)]) == 1
    assert main(["export", str(d / f"{kind}.npz"), "--format", "stablehlo", "--out", str(d / "x.onnx")]) == 1
    assert ".stablehlo" in capsys.readouterr().err


@pytest.mark.parametrize("kind,form,gain", [("pcls", "mo", "static"), ("lgp", "mo", "static"), ("lgp", "pd-mo", "adaptive"),
                                            ("sparse", "mo", "static")])
def test_onnx_observer_step_equals_the_jax_observer(cli_files, kind, form, gain, capsys):
    """`lgp export --format onnx`: the graph in onnxruntime, one call per sample from its file,
    equals the JAX observer (≤ 1e-9 relative: the same arithmetic in another order, and atan and
    the adaptive gain's solve by their float64 substitutes); every input and output is named and
    documented; `lgp observe --runtime onnx` says the same on the log."""
    pytest.importorskip("onnxruntime")
    from lagrangian_gp import workflow as W
    from lagrangian_gp.exported_onnx import RESET, load_onnx

    d = cli_files
    out = d / f"{kind}_{form}_{gain}.onnx"
    assert main(["export", str(d / f"{kind}.npz"), "--format", "onnx", "--observer", form, "--gain", gain,
                 "--out", str(out), "--overwrite"]) == 0
    ex = load_onnx(out)
    inputs = {i.name: i.shape for i in ex.session.get_inputs()}
    assert list(inputs) == ["t_prev", "p_prev", "r", "s", "t", "q", "dq", "tau_m", RESET[0]] and inputs["q"] == [2]
    assert ex.output_names == ["next_t_prev", "next_p_prev", "next_r", "next_s", "r_out", "valid"]
    import onnx

    graph = onnx.load(str(out)).graph
    assert all(v.doc_string for v in list(graph.input) + list(graph.output))  # shape and unit of each
    assert ex.manifest["observer"] == form and ex.manifest["gain"] == gain and ex.manifest["format"].startswith("ONNX")
    _, model, extra = W.load_model(d / f"{kind}.npz")
    log = W.load_log_for_model(extra, d / "contact.csv", 2, filter_inputs=False)
    ref = np.asarray(W.create_observer(model, observer=form, gain=gain).run(log.t, log.q, log.dq, log.tau).r)
    r, valid = ex.run(log.t, log.q, log.dq, log.tau)
    assert valid.all() and np.max(np.abs(r - ref)) <= 1e-9 * np.max(np.abs(ref))
    # a rejected sample holds the state and says so, as the JAX step does
    state, res = ex.step(ex.initial_state(), log.t[0], log.q[0], log.dq[0], log.tau[0], reset=True)
    held, res = ex.step(state, log.t[0], log.q[1], log.dq[1], log.tau[1])  # a time stamp that does not increase
    assert res["valid"] == 0 and np.array_equal(held["r"], state["r"]) and np.array_equal(held["t_prev"], state["t_prev"])
    # a reset on a sample with NaN is rejected too, and the state passes through unchanged (no NaN in it)
    bad_q = np.where(np.arange(2) == 0, np.nan, log.q[1])
    kept, res = ex.step(state, log.t[1], bad_q, log.dq[1], log.tau[1], reset=True)
    assert res["valid"] == 0 and all(np.array_equal(kept[k], state[k]) for k in state) and np.all(np.isfinite(res["r_out"]))
    if kind == "lgp" and gain == "adaptive":  # the command once (it exports and runs the same graph again)
        js = d / f"obs_onnx_{kind}_{form}.json"
        assert main(["observe", str(d / f"{kind}.npz"), str(d / "contact.csv"), "--observer", form, "--gain", gain, "--runtime",
                     "onnx", "--out", str(d / "obs_onnx.csv"), "--json", str(js), "--overwrite"]) == 0
        m = json.loads(js.read_text())
        assert m["runtime"] == "onnx" and m["exported_vs_jax_max_abs_Nm"] <= 1e-9 * np.max(np.abs(ref))
    # never overwritten without --overwrite; the wrong suffix, or an unknown format, refused before any work
    assert main(["export", str(d / f"{kind}.npz"), "--format", "onnx", "--out", str(out)]) == 1
    assert main(["export", str(d / f"{kind}.npz"), "--format", "onnx", "--out", str(d / "x.stablehlo")]) == 1
    assert ".onnx" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["export", str(d / f"{kind}.npz"), "--format", "tflite", "--out", str(d / "x.tflite")])
    capsys.readouterr()


def test_onnx_detector_step_and_damaged_files(cli_files, tmp_path, capsys):
    """`lgp export --format onnx --detector`: the detector's graph gives the JAX detector's contact
    flags and links exactly and its residual to rounding; an adapting threshold is refused; a file
    that is not an exported step is a ModelFileError, not a traceback."""
    pytest.importorskip("onnxruntime")
    from lagrangian_gp import workflow as W
    from lagrangian_gp.errors import ModelFileError
    from lagrangian_gp.exported_onnx import export_detector_onnx, load_onnx

    d = cli_files
    out = tmp_path / "det.onnx"
    assert main(["export", str(d / "lgp.npz"), "--format", "onnx", "--detector", "--calibrate", str(d / "free.csv"),
                 "--false-alarm-rate", "30", "--debounce", "2", "--out", str(out)]) == 0
    ex = load_onnx(out)
    assert ex.kind == "detector" and "next_count" in ex.output_names and "contact" in ex.output_names
    model, free = _exported_detector_matches(ex, d, "lgp")
    adapting = W.create_detector(model, calibration=free, false_alarm_rate=30.0, recalibrate=True, acceleration="estimate",
                                 sample_time=free.sample_time)
    with pytest.raises(OptionError, match="cannot adapt online"):
        export_detector_onnx(adapting, tmp_path / "a.onnx", description={})
    # a model no observer runs on is refused with what to use instead, and no file is written
    assert main(["export", str(d / "segp.npz"), "--format", "onnx", "--out", str(tmp_path / "segp.onnx")]) == 1
    assert "no mass matrix" in capsys.readouterr().err and not (tmp_path / "segp.onnx").exists()
    for bad in (b"not a graph", (d / "lgp.npz").read_bytes()[:200]):
        (tmp_path / "bad.onnx").write_bytes(bad)
        with pytest.raises(ModelFileError, match="not an ONNX observer step"):
            load_onnx(tmp_path / "bad.onnx")
    capsys.readouterr()


def _exported_detector_matches(ex, d, kind):
    """The exported detector ``ex`` over the contact log against the JAX detector of the model
    ``kind`` calibrated as `lgp export --detector` below did: the same contact flags and links,
    the residual to rounding, the threshold to 1e-12; returns the model and the calibration log
    (for the refusal checks)."""
    from lagrangian_gp import workflow as W

    _, model, extra = W.load_model(d / f"{kind}.npz")
    log = W.load_log_for_model(extra, d / "contact.csv", 2, filter_inputs=False)
    free = W.load_log_for_model(extra, d / "free.csv", 2, filter_inputs=False)
    det = W.create_detector(model, calibration=free, false_alarm_rate=30.0, debounce=2, acceleration="estimate",
                            sample_time=free.sample_time)
    ref = det.run(log.t, log.q, log.dq, log.tau)
    r, valid, contact, link, theta = ex.run(log.t, log.q, log.dq, log.tau)
    np.testing.assert_array_equal(contact, np.asarray(ref.contact))
    np.testing.assert_array_equal(link, np.asarray(ref.link))
    assert valid.all() and contact.any()
    assert np.max(np.abs(r - np.asarray(ref.r))) <= 1e-9 * np.max(np.abs(np.asarray(ref.r)))
    np.testing.assert_allclose(theta[1:], np.asarray(ref.threshold)[1:], rtol=1e-12)
    return model, free


def test_exported_detector_step_equals_the_detector(cli_files, tmp_path, capsys):
    """`lgp export --format stablehlo --detector`: the detector's step (observer, rate threshold
    calibrated at export, decision) run from its file gives the JAX detector's contact flags and
    links exactly and its residual to rounding; a detector that adapts online, or one that needs
    the measured acceleration, is refused."""
    from lagrangian_gp import workflow as W
    from lagrangian_gp.detection import RateThreshold
    from lagrangian_gp.exported import DETECTOR_OUTPUTS, export_detector_step, load_exported

    d = cli_files
    out = tmp_path / "det.stablehlo"
    assert main(["export", str(d / "pcls.npz"), "--format", "stablehlo", "--detector", "--calibrate", str(d / "free.csv"),
                 "--false-alarm-rate", "30", "--debounce", "2", "--out", str(out)]) == 0
    ex = load_exported(out)
    assert ex.kind == "detector" and len(ex.manifest["functions"]["step"]["outputs"]) == len(DETECTOR_OUTPUTS)
    model, free = _exported_detector_matches(ex, d, "pcls")
    adapting = W.create_detector(model, calibration=free, false_alarm_rate=30.0, recalibrate=True, acceleration="estimate",
                                 sample_time=free.sample_time)
    assert isinstance(adapting.threshold, RateThreshold)
    with pytest.raises(OptionError, match="cannot adapt online"):
        export_detector_step(adapting, tmp_path / "a.stablehlo", description={})
    with pytest.raises(OptionError, match="measured acceleration"):
        export_detector_step(W.create_detector(model, calibration=free, false_alarm_rate=30.0, sample_time=free.sample_time),
                             tmp_path / "b.stablehlo", description={})
    capsys.readouterr()
