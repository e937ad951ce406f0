# SPDX-License-Identifier: MIT
"""Payload identification (lagrangian_gp.payload): the payload regressor against pinocchio,
exact recovery from noise-free residuals (any frame, any payload, with and without an observer),
the LMI on the result, a zero-mass payload, standard errors under correlated noise, the
excitation check, bad input, and the workflow / CLI on small data the tests make."""

import json
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import pinocchio as pin
import pytest
from scipy.signal import lfilter

from lagrangian_gp import payload as P
from lagrangian_gp.baselines import IdentifiedModel, pseudo_inertia
from lagrangian_gp.cli import main
from lagrangian_gp.data import FourierTrajectory
from lagrangian_gp.data.logs import read_log, write_log
from lagrangian_gp.errors import DataError, OptionError
from lagrangian_gp.observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver, StaticGain
from lagrangian_gp.robots import PinocchioRobot, TwoLinkArm, chain_from_pinocchio, urdf_path

FLANGE = "iiwa_link_ee"
# an extra frame on link 5, rotated and offset (a payload mounted off the flange)
TOOL_JOINT = """  <joint name="tool_mount" type="fixed">
    <parent link="iiwa_link_5"/>
    <child link="tool"/>
    <origin rpy="0.4 -1.1 2.3" xyz="0.03 -0.05 0.12"/>
  </joint>
  <link name="tool"/>
</robot>"""
GRIPPER = (1.2, (0.01, 0.0, 0.06), (0.0022, 0.0022, 0.0016))
ODD = (2.7, (-0.04, 0.03, 0.09), (0.011, 0.007, 0.005))


@pytest.fixture(scope="module")
def iiwa():
    text = Path(urdf_path("iiwa14")).read_text().replace("</robot>", TOOL_JOINT)
    return PinocchioRobot.from_urdf(text)


def _states(rng, S, scale=1.0):
    return rng.uniform(-2, 2, (S, 7)), scale * rng.uniform(-1.5, 1.5, (S, 7)), scale**2 * rng.uniform(-5, 5, (S, 7))


def _pin_payload_torque(robot, frame, pl, q, dq, ddq):
    """τ_with − τ_without by pinocchio: the payload added to the parent body's inertia."""
    m = pin.Model(robot.model)
    f = m.frames[m.getFrameId(frame)]
    body = pin.Inertia(pl[0], np.asarray(pl[1], dtype=float), np.diag(pl[2]))
    m.inertias[f.parentJoint] = m.inertias[f.parentJoint] + f.placement.act(body)
    d = m.createData()
    return np.stack([pin.rnea(m, d, a, b, c) for a, b, c in zip(q, dq, ddq)]) - robot.torque(q, dq, ddq)


@pytest.mark.parametrize("frame, pl", [(FLANGE, GRIPPER), ("tool", ODD), ("iiwa_joint_7", ODD)])
def test_payload_regressor_is_pinocchio_with_the_payload_added(iiwa, frame, pl):
    rng = np.random.default_rng(0)
    q, dq, ddq = _states(rng, 20)
    Y = P.payload_regressor(iiwa, frame, q, dq, ddq)
    assert Y.shape == (20, 7, 10)
    pi = P.payload_parameters(*pl)
    np.testing.assert_allclose(Y @ pi, _pin_payload_torque(iiwa, frame, pl, q, dq, ddq), atol=1e-11)
    # the parameter map is pinocchio's SE3 action on an inertia
    _, R, p = P.frame_placement(iiwa, frame)
    body = pin.Inertia(pl[0], np.asarray(pl[1], dtype=float), np.diag(pl[2]))
    moved = pin.SE3(R, p).act(body).toDynamicParameters()
    np.testing.assert_allclose(P.frame_parameter_map(R, p) @ pi, moved, atol=1e-14)


def test_reduced_least_squares_equals_the_full_one():
    """The fit works on R of one QR of [A | b]: the same minimiser (all columns and the leading
    mass + first-moment block), AᵀA, singular values, and the same LMI-constrained solution."""
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3000, 10)) * np.logspace(0, 2, 10)
    b = A @ rng.normal(size=10) + rng.normal(size=3000)
    R, z = P._reduced(A, b)
    for cols in (slice(None), slice(0, 4)):
        np.testing.assert_allclose(np.linalg.lstsq(R[cols, cols], z[cols], rcond=None)[0],
                                   np.linalg.lstsq(A[:, cols], b, rcond=None)[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(R.T @ R, A.T @ A, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(P._condition_pair(R), (np.linalg.cond(A), np.linalg.cond(A[:, :4])), rtol=1e-10)
    D = P._scale(0.1)
    np.testing.assert_allclose(P.condition_numbers((A / D).reshape(300, 10, 10)), (np.linalg.cond(A), np.linalg.cond(A[:, :4])), rtol=1e-10)
    b_bad = A @ np.r_[-1.0, np.zeros(9)] + 0.01 * rng.normal(size=3000)  # negative mass: the LMI is active
    th_full = P.lmi_least_squares(A, b_bad, [0], eps=1e-9)[0]
    th_red = P._consistent_lsq(*P._reduced(A, b_bad), 1e-9)
    np.testing.assert_allclose(th_red, th_full, atol=1e-5 * np.abs(th_full).max())


@pytest.mark.parametrize("frame, pl", [(FLANGE, GRIPPER), ("tool", ODD), (FLANGE, (0.35, (0.0, -0.08, 0.01), (2e-4, 5e-4, 4e-4)))])
def test_exact_recovery_from_a_noise_free_residual(iiwa, frame, pl):
    rng = np.random.default_rng(1)
    q, dq, ddq = _states(rng, 60)
    r = -P.payload_regressor(iiwa, frame, q, dq, ddq) @ P.payload_parameters(*pl)  # τ_ext of the payload
    est = P.identify_payload(iiwa, frame, np.arange(60) * 0.01, q, dq, ddq, r, parameters="all")
    assert est.identified == ("mass", "com", "inertia") and est.frame == frame
    np.testing.assert_allclose(est.mass, pl[0], rtol=1e-9)
    np.testing.assert_allclose(est.com, pl[1], atol=1e-9)
    np.testing.assert_allclose(est.inertia, np.diag(pl[2]), atol=1e-9)
    assert est.residual_rms < 1e-9 and est.mass_se < 1e-8
    # the LMI holds on the result: the pseudo-inertia is positive semi-definite
    assert np.linalg.eigvalsh(pseudo_inertia(est.parameters)).min() >= -1e-12
    assert est.lmi_min_eig >= 0
    d = est.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["identified"] == ["mass", "com", "inertia"] and len(d["parameters"]) == 10
    assert "kg" in est.summary() and "±" in est.summary()


def _trajectory(seed, T=3000, dt=1e-3, speed=1.0):
    rng = np.random.default_rng(seed)
    traj = FourierTrajectory(rng.uniform(-0.5, 0.5, 7), speed * rng.standard_normal((7, 3)), speed * rng.standard_normal((7, 3)), 3.0)
    t = np.arange(T) * dt
    return (t, *traj.evaluate(t))


@pytest.mark.parametrize("form", ["mo", "pd-mo"])
def test_exact_recovery_through_the_observer_filter(iiwa, form):
    """r is the observer's filtered estimate of τ_ext; filtering the regressor with the same
    recursion recovers the payload exactly, where the unfiltered fit is biased by the lag."""
    t, q, dq, ddq = _trajectory(2)
    chain = chain_from_pinocchio(iiwa.model)
    obs = MomentumObserver(chain) if form == "mo" else PDMomentumObserver(chain)
    Y = P.payload_regressor(iiwa, "tool", q, dq, ddq)
    r = obs.linear_response(t, -Y @ P.payload_parameters(*ODD))
    est = P.identify_payload_shared(iiwa, "tool", t, q, dq, ddq, r, observer=obs, parameters="all", regressor=Y)
    np.testing.assert_allclose(est.mass, ODD[0], rtol=1e-8)
    np.testing.assert_allclose(est.com, ODD[1], atol=1e-8)
    np.testing.assert_allclose(est.inertia, np.diag(ODD[2]), atol=1e-7)
    assert est.source == f"observer:{form}"
    lagged = P.identify_payload_shared(iiwa, "tool", t, q, dq, ddq, r, parameters="all", regressor=Y)
    assert abs(lagged.mass - ODD[0]) > 1e3 * abs(est.mass - ODD[0])
    # the observer's response to the regressor, computed once and passed: the same estimate
    HY = obs.linear_response(t, Y)
    shared = P.identify_payload_shared(iiwa, "tool", t, q, dq, ddq, r, observer=obs, parameters="all", filtered_regressor=HY)
    np.testing.assert_array_equal(shared.parameters, est.parameters)
    assert shared.source == est.source
    with pytest.raises(OptionError, match="give the observer"):
        P.identify_payload_shared(iiwa, "tool", t, q, dq, ddq, r, filtered_regressor=HY)
    with pytest.raises(DataError, match="filtered_regressor must have shape"):
        P.identify_payload_shared(iiwa, "tool", t, q, dq, ddq, r, observer=obs, filtered_regressor=HY[:, :, :4])
    # the documented keyword of the public function: still works for one release, with a warning
    with pytest.warns(DeprecationWarning, match="moved to lagrangian_gp.internal.identify_payload_shared"):
        old = P.identify_payload(iiwa, "tool", t, q, dq, ddq, r, observer=obs, parameters="all", filtered_regressor=HY)
    np.testing.assert_array_equal(old.parameters, est.parameters)
    with pytest.raises(TypeError, match="unexpected keyword argument 'regresor'"):
        P.identify_payload(iiwa, "tool", t, q, dq, ddq, r, regresor=Y)


def test_observer_linear_response_is_the_observer_on_an_exact_model():
    """run(τ_m − u) − run(τ_m) = linear_response(u) (the observers are linear in τ_m for a static
    gain), and run(τ_m) = linear_response(momentum_signal(τ_m))."""
    rob = TwoLinkArm()
    t = np.arange(1500) * 1e-3
    w = np.array([1.3, 2.1])
    q, dq, ddq = 0.8 * np.sin(w * t[:, None]), 0.8 * w * np.cos(w * t[:, None]), -0.8 * w**2 * np.sin(w * t[:, None])
    tau = np.asarray(jax.vmap(rob.torque)(q, dq, ddq))
    u = np.c_[np.sin(3 * t) + 0.5, 0.3 * np.cos(5 * t)]
    for obs in (MomentumObserver(rob, StaticGain([30.0, 50.0])), PDMomentumObserver(rob, K_D=15.0)):
        r0, r = (np.asarray(obs.run(t, q, dq, x).r) for x in (tau, tau - u))
        np.testing.assert_allclose(r - r0, obs.linear_response(t, u), atol=1e-12)
        np.testing.assert_allclose(r, obs.linear_response(t, obs.momentum_signal(t, q, dq, tau - u)), atol=1e-12)
        assert np.abs(r - u)[500:].max() < 0.2  # it tracks τ_ext (unit steady-state gain)
    with pytest.raises(DataError, match="shape"):
        obs.linear_response(t, u[:, :1])


def test_adaptive_gain_needs_the_runs_gains():
    obs = eqx.tree_at(lambda o: o.gain, MomentumObserver(TwoLinkArm()), CovarianceAdaptiveGain().for_joints(2))
    with pytest.raises(OptionError, match="ObserverOutput.gain"):
        obs.linear_response(np.arange(3) * 1e-3, np.zeros((3, 2)))
    r = obs.linear_response(np.arange(3) * 1e-3, np.ones((3, 2)), np.broadcast_to(30 * np.eye(2), (3, 2, 2)))
    np.testing.assert_allclose(r[1], 30 * 1e-3 * np.ones(2))  # r_1 = K T_s (u_1 − r_0)


def test_zero_mass_payload_gives_zero_within_its_standard_error(iiwa):
    rng = np.random.default_rng(3)
    q, dq, ddq = _states(rng, 400)
    r = 0.1 * rng.standard_normal((400, 7))  # residual noise, no payload
    est = P.identify_payload(iiwa, FLANGE, np.arange(400) * 0.01, q, dq, ddq, r, parameters="all")
    assert 0.0 <= est.mass <= 2 * est.mass_se and est.mass < 0.05
    assert np.linalg.eigvalsh(pseudo_inertia(est.parameters)).min() >= -1e-10  # the LMI is active, and holds
    assert "not significantly" in est.message


def test_standard_errors_account_for_correlated_residuals(iiwa):
    """With AR(1) residual noise (correlation time 20 samples) the errors' spread matches the
    reported standard errors (z-scores of unit size); the independent-sample formula would
    report errors about √39 ≈ 6 times too small."""
    rng = np.random.default_rng(4)
    t, q, dq, ddq = _trajectory(5, T=4000, speed=2.0)
    Y = P.payload_regressor(iiwa, FLANGE, q, dq, ddq)
    pi = P.payload_parameters(*GRIPPER)
    z, ratio = [], []
    a = np.exp(-1 / 20)
    for _ in range(30):
        e = lfilter([np.sqrt(1 - a**2)], [1.0, -a], rng.standard_normal((4000, 7)), axis=0)  # unit-variance AR(1)
        est = P.identify_payload_shared(iiwa, FLANGE, t, q, dq, ddq, -Y @ pi + 0.3 * e, parameters="all", regressor=Y)
        z.append((est.mass - GRIPPER[0]) / est.mass_se)
        ratio.append(est.n_samples / est.effective_samples)
    z = np.asarray(z)
    assert 0.5 < np.std(z) < 1.6 and np.mean(np.abs(z) < 2.5) >= 0.85
    assert 20 < np.median(ratio) < 60  # τ_int of an AR(1) with a = e^(-1/20): (1 + a)/(1 − a) ≈ 39


def test_slow_motion_identifies_mass_and_com_only_and_says_so(iiwa):
    rng = np.random.default_rng(6)
    q, dq, ddq = _states(rng, 80, scale=0.02)
    Y = P.payload_regressor(iiwa, FLANGE, q, dq, ddq)
    r = -Y @ P.payload_parameters(*GRIPPER)
    k_all, k_mc = P.condition_numbers(Y)
    assert k_all > 1e3 > 30 > k_mc
    est = P.identify_payload_shared(iiwa, FLANGE, np.arange(80) * 0.01, q, dq, ddq, r, regressor=Y)
    assert est.identified == ("mass", "com") and "inertia not" in est.message and "condition number" in est.message
    np.testing.assert_allclose(est.mass, GRIPPER[0], rtol=1e-5)
    np.testing.assert_allclose(est.com, GRIPPER[1], atol=1e-5)
    assert np.all(np.isnan(est.inertia)) and np.all(np.isnan(est.parameters[4:]))
    assert json.dumps(est.to_dict(), allow_nan=False)


def test_auto_drops_an_inertia_that_is_excited_but_not_determined(iiwa):
    """Fast motion (κ_all ≈ 100) but a residual error of 1 Nm: the inertia's standard error exceeds
    m ℓ², so "auto" identifies the mass and the COM only and says why; at 0.01 Nm it keeps all 10."""
    rng = np.random.default_rng(12)
    q, dq, ddq = _states(rng, 100)
    Y = P.payload_regressor(iiwa, FLANGE, q, dq, ddq)
    clean = -Y @ P.payload_parameters(*GRIPPER)
    t = np.arange(100) * 0.01
    for noise, want in ((0.01, ("mass", "com", "inertia")), (1.0, ("mass", "com"))):
        est = P.identify_payload_shared(iiwa, FLANGE, t, q, dq, ddq, clean + noise * rng.standard_normal((100, 7)), regressor=Y)
        assert est.identified == want and est.condition_number < 1000
        assert abs(est.mass - GRIPPER[0]) < 3 * est.mass_se
    assert "not determined" in est.message and "standard error" in est.message


def test_one_shot_variant_from_torques(iiwa):
    """τ − model.torque(...) of an exact bare-arm model gives the payload exactly."""
    rng = np.random.default_rng(7)
    q, dq, ddq = _states(rng, 60)
    n = 7
    bare = IdentifiedModel(robot=iiwa, pi=iiwa.dynamic_parameters(), viscous=np.full(n, 0.3), coulomb=np.zeros(n),
                           offset=np.full(n, 0.1), method="pc-ls", n_base=43, lmi_min_eig=np.ones(n), rms_fit=0.0)
    tau = bare.torque_mean(q, dq, ddq) + P.payload_regressor(iiwa, "tool", q, dq, ddq) @ P.payload_parameters(*ODD)
    est = P.identify_payload_from_torques(iiwa, "tool", q, dq, ddq, tau, bare, parameters="all")
    np.testing.assert_allclose([est.mass, *est.com], [ODD[0], *ODD[1]], atol=1e-8)
    assert est.source == "torques" and not est.weighted


def test_weighting_by_a_residual_covariance(iiwa):
    rng = np.random.default_rng(8)
    q, dq, ddq = _states(rng, 300)
    Y = P.payload_regressor(iiwa, FLANGE, q, dq, ddq)
    std = np.where(np.arange(300)[:, None] < 150, 0.02, 2.0) * np.ones(7)  # half the log is 100x noisier
    r = -Y @ P.payload_parameters(*GRIPPER) + std * rng.standard_normal((300, 7))
    Sig = np.einsum("ti,ij->tij", std**2, np.eye(7))
    t = np.arange(300) * 0.01
    w = P.identify_payload_shared(iiwa, FLANGE, t, q, dq, ddq, r, Sig, parameters="mass_com", regressor=Y)
    u = P.identify_payload_shared(iiwa, FLANGE, t, q, dq, ddq, r, parameters="mass_com", regressor=Y)
    assert w.weighted and not u.weighted and w.mass_se < 0.3 * u.mass_se
    assert abs(w.mass - GRIPPER[0]) < 3 * w.mass_se
    with pytest.raises(DataError, match="Sigma_r"):
        P.identify_payload_shared(iiwa, FLANGE, t, q, dq, ddq, r, np.eye(6), regressor=Y)


def test_residual_covariance_through_the_observer(two_link_model):
    """Σ_noise of the MO is the stationary variance of e_k = (1 − T_s k) e_{k−1} + T_s k n_k,
    T_s k σ²/(2 − T_s k); Σ_r adds the L-GP's Σ_τ, evaluated every stride-th sample and held."""
    model, (q, dq, ddq, _) = two_link_model
    obs = MomentumObserver(TwoLinkArm(), StaticGain(40.0))
    Sn = np.diag([0.1, 0.2])
    a = 1e-3 * 40.0
    np.testing.assert_allclose(P.observer_noise_covariance(obs, Sn, 1e-3), Sn * a / (2 - a), rtol=1e-10)
    t = np.arange(12) * 1e-3
    S = P.residual_covariance(model, q[:12], dq[:12], ddq[:12], observer=MomentumObserver(model), t=t, stride=4)
    cov = np.asarray(model.torque(q[[0, 4, 8]], dq[[0, 4, 8]], ddq[[0, 4, 8]]).cov)
    noise = P.observer_noise_covariance(MomentumObserver(model), np.asarray(model.noise_tau), 1e-3)
    np.testing.assert_allclose(S, cov[np.arange(12) // 4] + noise, rtol=1e-10, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(S) > 0)
    without = P.residual_covariance(model, q[:12], dq[:12], ddq[:12], stride=4)  # torque difference: Σ_τ + Σ_n
    np.testing.assert_allclose(without, cov[np.arange(12) // 4] + np.asarray(model.noise_tau), rtol=1e-10, atol=1e-14)
    with pytest.raises(OptionError, match="posterior covariance"):
        P.residual_covariance(TwoLinkArm(), q, dq, ddq)


def test_naive_static_mass(iiwa):
    rng = np.random.default_rng(9)
    q = rng.uniform(-2, 2, (50, 7))
    z = np.zeros_like(q)
    at_origin = (0.8, (0.0, 0.0, 0.0), (1e-3, 1e-3, 1e-3))
    r = -P.payload_regressor(iiwa, FLANGE, q, z, z) @ P.payload_parameters(*at_origin)
    assert P.naive_payload_mass(iiwa, FLANGE, q, z, r) == pytest.approx(0.8, rel=1e-10)
    r = -P.payload_regressor(iiwa, FLANGE, q, z, z) @ P.payload_parameters(*ODD)  # COM away from the frame
    assert abs(P.naive_payload_mass(iiwa, FLANGE, q, z, r) - ODD[0]) > 0.01
    with pytest.raises(DataError, match="no sample at rest"):
        P.naive_payload_mass(iiwa, FLANGE, q, np.ones_like(q), r)


def _one_line(exc_info):
    assert "\n" not in str(exc_info.value)
    return str(exc_info.value)


def test_bad_input_gets_a_one_line_error_naming_the_problem(iiwa):
    rng = np.random.default_rng(10)
    q, dq, ddq = _states(rng, 40)
    t = np.arange(40) * 0.01
    r = np.zeros((40, 7))
    with pytest.raises(OptionError) as e:
        P.identify_payload(iiwa, "flange", t, q, dq, ddq, r)
    msg = _one_line(e)
    assert "unknown frame 'flange'" in msg and FLANGE in msg and "iiwa_link_3" in msg
    with pytest.raises(OptionError, match="fixed to the base") as e:
        P.identify_payload(iiwa, "iiwa_link_0", t, q, dq, ddq, r)
    _one_line(e)
    with pytest.raises(DataError, match="too short") as e:
        P.identify_payload(iiwa, FLANGE, t[:5], q[:5], dq[:5], ddq[:5], r[:5])
    _one_line(e)
    with pytest.raises(DataError, match="too short"):
        P.identify_payload(iiwa, FLANGE, t, q, dq, ddq, r, transient_s=0.3)
    with pytest.raises(DataError, match="7 joints") as e:
        P.identify_payload(iiwa, FLANGE, t, q[:, :6], dq[:, :6], ddq[:, :6], r[:, :6])
    _one_line(e)
    with pytest.raises(DataError, match="r has shape"):
        P.identify_payload(iiwa, FLANGE, t, q, dq, ddq, r[:, :3])
    with pytest.raises(DataError, match="equal shapes"):
        P.identify_payload(iiwa, FLANGE, t, q, dq, ddq, r[:30])
    with pytest.raises(DataError, match="time stamps"):
        P.identify_payload(iiwa, FLANGE, t[:39], q, dq, ddq, r)
    with pytest.raises(DataError, match="NaN"):
        P.identify_payload(iiwa, FLANGE, t, np.where(np.arange(40)[:, None] == 3, np.nan, q), dq, ddq, r)
    # unexciting: the arm standing still in one pose cannot separate mass and COM
    qs = np.broadcast_to(q[0], (40, 7))
    zero = np.zeros((40, 7))
    with pytest.raises(DataError, match="cannot separate") as e:
        P.identify_payload(iiwa, FLANGE, t, qs, zero, zero, r)
    _one_line(e)
    with pytest.raises(OptionError, match="parameters"):
        P.identify_payload(iiwa, FLANGE, t, q, dq, ddq, r, parameters="inertia")
    with pytest.raises(FileNotFoundError, match="URDF file not found"):
        P.identify_payload("/nonexistent/robot.urdf", FLANGE, t, q, dq, ddq, r)


@pytest.fixture(scope="module")
def payload_files(iiwa, tmp_path_factory):
    """A bare-arm PC-LS model file (exact parameters) and a log with a payload at the flange."""
    d = tmp_path_factory.mktemp("payload")
    n = 7
    bare = IdentifiedModel(robot=iiwa, pi=iiwa.dynamic_parameters(), viscous=np.zeros(n), coulomb=np.zeros(n),
                           offset=np.zeros(n), method="pc-ls", n_base=43, lmi_min_eig=np.ones(n), rms_fit=0.0, urdf=iiwa.urdf)
    bare.save(d / "bare.npz", extra={"model": "pcls", "n_dof": n, "cutoff_hz": 20.0})
    t, q, dq, ddq = _trajectory(11, T=1500, speed=1.5)
    tau = bare.torque_mean(q, dq, ddq) + P.payload_regressor(iiwa, FLANGE, q, dq, ddq) @ P.payload_parameters(*GRIPPER)
    write_log(d / "tool.npz", t, q, tau, dq=dq, ddq=ddq)
    (d / "robot.urdf").write_text(iiwa.urdf)
    return d


def test_cli_payload_one_shot_and_json(payload_files, capsys):
    d = payload_files
    args = ["payload", str(d / "bare.npz"), str(d / "tool.npz"), "--urdf", str(d / "robot.urdf"), "--frame", FLANGE]
    assert main(args + ["--observer", "none", "--parameters", "all", "--json", str(d / "p.json")]) == 0
    out = capsys.readouterr().out
    assert "1.2000 ± 0.0000 kg" in out and "COM      [0.0100 ± 0.0000," in out and "0.0600 ± 0.0000] m" in out
    assert "inertia  [2.20e-03 ±" in out and "kg m²" in out
    res = json.loads((d / "p.json").read_text())
    assert res["mass_kg"] == pytest.approx(1.2, rel=1e-8) and res["identified"] == ["mass", "com", "inertia"]
    assert res["model"] == "pcls" and res["observer"] == "none"
    assert main(args + ["--observer", "none", "--parameters", "mass-com", "--json", str(d / "p2.json")]) == 0
    assert "inertia  not identified" in capsys.readouterr().out
    assert json.loads((d / "p2.json").read_text())["inertia_com_kgm2"][0][0] is None
    # never overwrites without --overwrite; an unknown frame is one line naming the frames
    assert main(args + ["--observer", "none", "--json", str(d / "p.json")]) == 1
    assert "exists" in capsys.readouterr().err
    assert main(["payload", str(d / "bare.npz"), str(d / "tool.npz"), "--urdf", str(d / "robot.urdf"), "--frame", "hand"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "unknown frame 'hand'" in err and FLANGE in err


def test_workflow_payload_with_an_observer(payload_files):
    from lagrangian_gp import workflow as W

    d = payload_files
    kind, model, extra = W.load_model(d / "bare.npz")
    log = W.load_log_for_model(extra, d / "tool.npz", 7)
    est = W.payload_log(model, log, d / "robot.urdf", FLANGE, observer="mo", parameters="all")
    # an exact model, but the observer's own discretisation of ṗ adds a small error: close, not exact
    assert est.source == "observer:mo" and abs(est.mass - 1.2) < 0.01 and np.linalg.norm(est.com - GRIPPER[1]) < 2e-3
    with pytest.raises(OptionError, match="observer"):
        W.payload_log(model, log, d / "robot.urdf", FLANGE, observer="kalman")
    with pytest.raises(OptionError, match="unknown frame"):
        W.payload_log(model, log, d / "robot.urdf", "hand")


def test_payload_on_a_log_with_gaps_fits_every_segment(payload_files, capsys):
    """Two recordings in one file: each segment is observed on its own (the observer restarted),
    its own fit equals the fit on the segment cut by hand, and one fit combines them."""
    from lagrangian_gp import workflow as W

    d = payload_files
    raw = read_log(d / "tool.npz")
    t = raw["t"].copy()
    t[800:] += 2.0
    write_log(d / "tool_gap.npz", t, raw["q"], raw["tau"], dq=raw["dq"], ddq=raw["ddq"])
    _, model, extra = W.load_model(d / "bare.npz")
    log = W.load_log_for_model(extra, d / "tool_gap.npz", 7)
    assert len(log.segments) == 2
    est, each = W.payload_log(model, log, d / "robot.urdf", FLANGE, observer="mo", parameters="mass_com", per_segment=True)
    assert len(each) == 2 and abs(est.mass - 1.2) < 0.01
    for (a, b), e in zip(log.segments, each):
        alone = W.payload_log(model, log.take(np.arange(a, b)), d / "robot.urdf", FLANGE, observer="mo", parameters="mass_com")
        # the same operations on the same samples
        np.testing.assert_allclose([e.mass, *e.com], [alone.mass, *alone.com], rtol=1e-10)
    args = ["payload", str(d / "bare.npz"), str(d / "tool_gap.npz"), "--urdf", str(d / "robot.urdf"), "--frame", FLANGE,
            "--parameters", "mass-com", "--json", str(d / "gap.json")]
    assert main(args) == 0
    assert "per segment (2 gap-free segments" in capsys.readouterr().out
    res = json.loads((d / "gap.json").read_text())
    assert len(res["segments"]) == 2 and res["mass_kg"] == pytest.approx(est.mass, rel=1e-10)
