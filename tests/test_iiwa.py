# SPDX-License-Identifier: MIT
"""The simulated iiwa, signal processing, and the identification baselines (issue: iiwa study)."""

import jax
import jax.numpy as jnp
import numpy as np
import pinocchio as pin
import pytest

from lagrangian_gp import identification as ident
from lagrangian_gp.data import design_excitation, differentiate
from lagrangian_gp.experiments.iiwa_identification import IiwaConfig, iiwa_study
from lagrangian_gp.identification import ripple_periods
from lagrangian_gp.robots.iiwa import (
    IiwaEffects,
    SimulatedIiwa,
    _monotone_friction,
    _stribeck_excess,
    friction_torque,
    ripple_torque,
)


@pytest.fixture(scope="session")
def study():
    """The small iiwa study (shared with the CLI test through iiwa_study's cache)."""
    return iiwa_study(IiwaConfig(small=True, seed=0))


@pytest.fixture(scope="module")
def sim():
    return SimulatedIiwa()


def _states(rng, S):
    return rng.uniform(-2, 2, (S, 7)), rng.uniform(-1.5, 1.5, (S, 7)), rng.uniform(-5, 5, (S, 7))


def test_regressor_times_parameters_equals_rnea(sim):
    rng = np.random.default_rng(0)
    rb = sim.true_rigid_body()
    q, dq, ddq = _states(rng, 5)
    Y = rb.regressor(q, dq, ddq)
    np.testing.assert_allclose(Y @ rb.dynamic_parameters(), rb.torque(q, dq, ddq), atol=1e-10)
    # the identification's stacked regressor with friction and offset columns, too
    th = np.concatenate([rb.dynamic_parameters(), np.full(7, 0.3), np.full(7, 0.7), np.arange(7.0)])
    A = ident.stacked_regressor(rb, q, dq, ddq)
    expect = rb.torque(q, dq, ddq) + 0.3 * dq + 0.7 * (2 / np.pi) * np.arctan(100 * dq) + np.arange(7.0)
    np.testing.assert_allclose((A @ th).reshape(5, 7), expect, atol=1e-10)


def test_pseudo_inertia_is_psd_exactly_for_physical_links(sim):
    rb = sim.true_rigid_body()
    pi = rb.dynamic_parameters().reshape(7, 10)
    for p in pi:
        assert np.linalg.eigvalsh(ident.pseudo_inertia(p)).min() > 0
    bad = pi[0].copy()
    bad[0] = -1.0  # negative mass
    assert np.linalg.eigvalsh(ident.pseudo_inertia(bad)).min() < 0


def test_simulator_satisfies_rigid_body_identity_plus_documented_effects(study):
    sim, log = study["sim"], study["logs"]["train"]
    fx = sim.effects
    k = np.arange(0, len(log["t"]), 37)
    rb = sim.true_rigid_body()
    q, dq, ddq, dqn = (log[x][k] for x in ("q_true", "dq_true", "ddq_true", "dq_next_true"))
    rhs = rb.torque(q, dq, ddq) + _monotone_friction(dqn, fx)[0] + _stribeck_excess(dq, fx) + ripple_torque(q, dq, fx)
    np.testing.assert_allclose(log["tau_motor"][k] + log["tau_ext"][k], rhs, atol=1e-6)
    # the documented friction = monotone + Stribeck parts; ripple only on joints 2-4
    v = np.linspace(-1, 1, 41)[:, None] * np.ones(7)
    dv, fc, fs = (np.asarray(a) for a in (fx.viscous, fx.coulomb, fx.stribeck))
    documented = dv * v + (fc + (fs - fc) * np.exp(-((v / fx.stribeck_velocity) ** 2))) * np.tanh(v / fx.sign_smoothing)
    np.testing.assert_allclose(friction_torque(v, fx), documented, atol=1e-12)
    np.testing.assert_allclose(_monotone_friction(v, fx)[0] + _stribeck_excess(v, fx), documented, atol=1e-12)
    # the implicit step's ingredients: slope = d value / dq̇ and potential' = value
    h = 1e-7
    val, slope, psi = _monotone_friction(v, fx)
    np.testing.assert_allclose((_monotone_friction(v + h, fx)[0] - _monotone_friction(v - h, fx)[0]) / (2 * h), slope, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose((_monotone_friction(v + h, fx)[2] - _monotone_friction(v - h, fx)[2]) / (2 * h), val, atol=1e-6)
    r = ripple_torque(q, dq, fx)
    assert np.all(r[:, [0, 4, 5, 6]] == 0) and np.all(np.abs(r[:, 1:4]).max(axis=0) > 0.1)
    # integration: q_{k+1} = q_k + Ts dq_{k+1}
    Ts = log["t"][1] - log["t"][0]
    np.testing.assert_allclose(log["q_true"][1:], log["q_true"][:-1] + Ts * log["dq_next_true"][:-1], atol=1e-12)
    # the logged signals are measured: quantised q, noisy torque with offset, derived dq and ddq
    res = fx.encoder_resolution
    assert np.allclose(log["q"] / res, np.round(log["q"] / res))
    noise = log["tau"] - log["tau_motor"] - np.asarray(fx.sensor_offset)
    assert abs(np.std(noise) - fx.sensor_noise_std) < 0.02
    inner = slice(100, -100)
    assert np.sqrt(np.mean((log["dq"] - log["dq_true"])[inner] ** 2)) < 0.02
    assert log["saturation"] < 1.0


def test_simulator_is_seeded_and_rejects_bad_input(sim):
    t = np.arange(50) * 1e-3
    ref = [np.zeros((50, 7))] * 3
    a, b = sim.simulate(t, *ref, seed=3), sim.simulate(t, *ref, seed=3)
    np.testing.assert_array_equal(a["tau"], b["tau"])
    with pytest.raises(ValueError, match="shape"):
        sim.simulate(t, np.zeros((49, 7)), *ref[1:])
    with pytest.raises(ValueError, match="uniformly"):
        sim.simulate(np.r_[t[:-1], 1.0], *ref)


def test_differentiate_recovers_derivatives_and_rejects_bad_time():
    t = np.arange(4000) * 1e-3
    w = 2 * np.pi * 0.5
    q = np.stack([np.sin(w * t), np.cos(2 * w * t)], axis=1)
    dq, ddq = differentiate(t, q)
    inner = slice(200, -200)
    np.testing.assert_allclose(dq[inner, 0], w * np.cos(w * t[inner]), atol=1e-4)
    np.testing.assert_allclose(ddq[inner, 1], -4 * w**2 * np.cos(2 * w * t[inner]), atol=1e-2)
    with pytest.raises(ValueError, match="increase"):
        differentiate(t[::-1], q)
    with pytest.raises(ValueError, match="NaN"):
        differentiate(t, np.where(t[:, None] > 1, np.nan, q))
    with pytest.raises(ValueError, match="cutoff"):
        differentiate(t, q, cutoff_hz=900.0)


def test_excitation_stays_inside_limits(sim):
    traj, info = design_excitation(
        sim.vendor(), period=20.0, position_limit=sim.position_limit, velocity_limit=sim.velocity_limit,
        effort_limit=sim.effort_limit, candidates=4, seed=1,
    )
    t = np.linspace(0, 20, 2001)
    q, dq, ddq = traj.evaluate(t)
    assert np.all(np.abs(q) <= sim.position_limit) and np.all(np.abs(dq) <= 0.75 * sim.velocity_limit * (1 + 1e-4))
    np.testing.assert_allclose(np.gradient(q, t, axis=0)[5:-5], dq[5:-5], atol=5e-3)
    np.testing.assert_allclose(q[0], q[-1], atol=1e-9)  # periodic
    assert info["base_parameters"] == 43 and info["condition_number"] < 100


def test_pcls_satisfies_lmis_and_beats_vendor_and_ls_is_not_physical(study):
    pc, ls = study["pcls"], study["ls"]
    assert pc.physically_consistent and np.all(pc.lmi_min_eig >= 1e-6 - 1e-7)
    assert np.all(pc.viscous >= 0) and np.all(pc.coulomb >= 0)
    assert pc.n_base == ls.n_base == 43
    ev = study["eval"]["val"]
    rms = lambda m: np.sqrt(np.mean((ev[m] - ev["tau"]) ** 2))  # noqa: E731
    assert rms("pcls") < 0.5 * rms("vendor")
    # the jittable chain of the PC-LS model predicts what the regressor model predicts
    chain = pc.to_chain()
    q, dq, ddq = ev["q"][:8], ev["dq"][:8], ev["ddq"][:8]
    got = np.asarray(jax.vmap(chain.torque)(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq)))
    np.testing.assert_allclose(got, pc.torque(q, dq, ddq), atol=1e-8)
    if not ls.physically_consistent:
        with pytest.raises(ValueError, match="not physically consistent"):
            ls.to_chain()


def test_identification_recovers_true_parameters_without_effects():
    """With only viscous/Coulomb-free data of the true rigid body, LS reproduces the torques."""
    rng = np.random.default_rng(2)
    rb = SimulatedIiwa().true_rigid_body()
    q, dq, ddq = _states(rng, 120)
    tau = rb.torque(q, dq, ddq)
    m = ident.least_squares(rb, q, dq, ddq, tau)
    q2, dq2, ddq2 = _states(rng, 10)
    np.testing.assert_allclose(m.torque(q2, dq2, ddq2), rb.torque(q2, dq2, ddq2), atol=1e-6)


def test_identification_bad_input_gets_clear_errors(sim):
    rng = np.random.default_rng(3)
    rb = sim.vendor()
    q, dq, ddq = _states(rng, 5)
    tau = rb.torque(q, dq, ddq)
    with pytest.raises(ValueError, match="too few samples"):
        ident.least_squares(rb, q, dq, ddq, tau)
    q, dq, ddq = _states(rng, 60)
    dq[:, 6] = 0.0  # joint 7 never moves: its friction columns vanish
    tau = rb.torque(q, dq, ddq)
    with pytest.raises(ValueError, match="rank-deficient.*joints not moving: \\[7\\]"):
        ident.least_squares(rb, q, dq, ddq, tau)
    with pytest.raises(ValueError, match="same shape"):
        ident.least_squares(rb, q, dq, ddq, tau[:, :6])
    tau[3, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ident.least_squares(rb, q, dq, ddq, tau)
    xml = (
        '<robot name="p"><link name="base"/><link name="l1"><inertial><mass value="1"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        '<joint name="slide" type="prismatic"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="10" velocity="1"/></joint></robot>'
    )
    from lagrangian_gp.robots import PinocchioRobot

    with pytest.raises(ValueError, match="revolute"):
        ident.least_squares(PinocchioRobot(pin.buildModelFromXML(xml)), np.zeros((20, 1)), np.zeros((20, 1)), np.zeros((20, 1)), np.zeros((20, 1)))
    with pytest.raises(TypeError, match="PinocchioRobot"):
        ident.stacked_regressor(sim.vendor_chain(), q, dq, ddq)


def test_ripple_periods_found_by_periodogram():
    rng = np.random.default_rng(4)
    q = rng.uniform(-2, 2, (800, 3))
    res = np.sin(6.0 * q) + 0.3 * rng.standard_normal(q.shape)
    np.testing.assert_allclose(ripple_periods(q, res, (0, 1, 2)), 2 * np.pi / 6.0, rtol=0.03)


def test_effects_are_documented_values():
    fx = IiwaEffects()
    d = fx.to_dict()
    assert d["ripple_joints"] == [1, 2, 3] and len(d["viscous"]) == 7
    assert all(s >= c for s, c in zip(fx.stribeck, fx.coulomb))


def test_parametric_chain_equals_pinocchio_and_ls_models(study, sim):
    from lagrangian_gp.robots import ParametricChain, chain_from_pinocchio

    rng = np.random.default_rng(5)
    rb = sim.true_rigid_body()
    kin = chain_from_pinocchio(sim.model)
    pc = ParametricChain(kin.rotation, kin.translation, kin.axis, rb.dynamic_parameters().reshape(7, 10), kin.gravity_vector)
    q, dq, ddq = _states(rng, 4)
    np.testing.assert_allclose(np.asarray(jax.vmap(pc.torque)(q, dq, ddq)), rb.torque(q, dq, ddq), atol=1e-10)
    # the Jacobian-form mass matrix is the Hessian of the kinetic energy, and pinocchio's CRBA
    from lagrangian_gp import mechanics

    Mj = np.asarray(jax.vmap(pc.mass_matrix)(jnp.asarray(q)))
    np.testing.assert_allclose(Mj, np.asarray(jax.vmap(mechanics.mass_matrix(pc.kinetic_energy))(jnp.asarray(q))), atol=1e-12)
    np.testing.assert_allclose(Mj, rb.mass_matrix(q), atol=1e-10)
    # any identified model (here the non-physical LS one) becomes a robot with M, C, g
    ls = study["ls"]
    robot = ls.to_robot()
    np.testing.assert_allclose(np.asarray(jax.vmap(robot.torque)(q, dq, ddq)), ls.torque(q, dq, ddq), atol=1e-8)
    M = np.asarray(robot.mass_matrix(jnp.asarray(q[0])))
    np.testing.assert_allclose(M, M.T, atol=1e-12)
