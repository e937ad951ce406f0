# SPDX-License-Identifier: MIT
"""Parametric identification (LS, physically consistent LS), the regressor, excitation design
and differentiation, on data the tests make from the shipped iiwa14 description."""

import jax
import jax.numpy as jnp
import numpy as np
import pinocchio as pin
import pytest

from lagrangian_gp import baselines as ident
from lagrangian_gp import mechanics
from lagrangian_gp.data import design_excitation, differentiate
from lagrangian_gp.robots import ParametricChain, PinocchioRobot, chain_from_pinocchio, urdf_path


@pytest.fixture(scope="module")
def iiwa():
    return PinocchioRobot.from_urdf(urdf_path("iiwa14"))


def _states(rng, S):
    return rng.uniform(-2, 2, (S, 7)), rng.uniform(-1.5, 1.5, (S, 7)), rng.uniform(-5, 5, (S, 7))


FRICTION = (np.linspace(0.2, 0.8, 7), np.linspace(0.3, 1.2, 7), np.linspace(-0.2, 0.2, 7))  # viscous, Coulomb, offset


def _measured(rb, q, dq, ddq):
    fv, fc, off = FRICTION
    return rb.torque(q, dq, ddq) + fv * dq + fc * (2 / np.pi) * np.arctan(100 * dq) + off


def test_regressor_times_parameters_equals_rnea(iiwa):
    rng = np.random.default_rng(0)
    q, dq, ddq = _states(rng, 5)
    Y = iiwa.regressor(q, dq, ddq)
    np.testing.assert_allclose(Y @ iiwa.dynamic_parameters(), iiwa.torque(q, dq, ddq), atol=1e-10)
    # the identification's stacked regressor with friction and offset columns, too
    th = np.concatenate([iiwa.dynamic_parameters(), *FRICTION])
    A = ident.stacked_regressor(iiwa, q, dq, ddq)
    np.testing.assert_allclose((A @ th).reshape(5, 7), _measured(iiwa, q, dq, ddq), atol=1e-10)


def test_pseudo_inertia_is_psd_exactly_for_physical_links(iiwa):
    pi = iiwa.dynamic_parameters().reshape(7, 10)
    for p in pi:
        assert np.linalg.eigvalsh(ident.pseudo_inertia(p)).min() > 0
    bad = pi[0].copy()
    bad[0] = -1.0  # negative mass
    assert np.linalg.eigvalsh(ident.pseudo_inertia(bad)).min() < 0


def test_least_squares_and_pcls_recover_the_torques(iiwa):
    """On noise-free data of the true rigid body plus friction and offset, both identifications
    reproduce held-out torques; PC-LS satisfies its LMIs and its jittable chain agrees."""
    rng = np.random.default_rng(2)
    q, dq, ddq = _states(rng, 150)
    tau = _measured(iiwa, q, dq, ddq)
    q2, dq2, ddq2 = _states(rng, 10)
    want = _measured(iiwa, q2, dq2, ddq2)
    ls = ident.least_squares(iiwa, q, dq, ddq, tau)
    pc = ident.physically_consistent_least_squares(iiwa, q, dq, ddq, tau)
    np.testing.assert_allclose(ls.torque_mean(q2, dq2, ddq2), want, atol=1e-6)
    np.testing.assert_allclose(pc.torque_mean(q2, dq2, ddq2), want, atol=0.05 * np.abs(want).max())
    assert pc.physically_consistent and np.all(pc.lmi_min_eig >= 1e-6 - 1e-7)
    assert np.all(pc.viscous >= 0) and np.all(pc.coulomb >= 0) and pc.n_base == ls.n_base == 43
    g = pc.torque(q2, dq2, ddq2)  # the protocol: a Gaussian with zero covariance
    assert g.cov.shape == (10, 7, 7) and not np.any(g.cov) and not pc.has_covariance
    np.testing.assert_allclose(pc.torque_mean(q2[0], dq2[0], ddq2[0]), g.mean[0], atol=1e-12)
    chain = pc.to_chain()
    got = np.asarray(jax.vmap(chain.torque)(jnp.asarray(q2), jnp.asarray(dq2), jnp.asarray(ddq2)))
    np.testing.assert_allclose(got, g.mean, atol=1e-8)
    # any identified model (here the LS one, whatever its π) becomes a robot with M, C, g
    robot = ls.to_robot()
    np.testing.assert_allclose(np.asarray(jax.vmap(robot.torque)(q2, dq2, ddq2)), ls.torque_mean(q2, dq2, ddq2), atol=1e-8)
    if not ls.physically_consistent:
        with pytest.raises(ValueError, match="not physically consistent"):
            ls.to_chain()


def test_parametric_chain_equals_pinocchio(iiwa):
    rng = np.random.default_rng(5)
    kin = chain_from_pinocchio(iiwa.model)
    pc = ParametricChain(kin.rotation, kin.translation, kin.axis, iiwa.dynamic_parameters().reshape(7, 10), kin.gravity_vector)
    q, dq, ddq = _states(rng, 4)
    np.testing.assert_allclose(np.asarray(jax.vmap(pc.torque)(q, dq, ddq)), iiwa.torque(q, dq, ddq), atol=1e-10)
    # the closed-form (composite rigid body) mass matrix is the Hessian of the kinetic energy, and pinocchio's CRBA
    Mj = np.asarray(jax.vmap(pc.mass_matrix)(jnp.asarray(q)))
    np.testing.assert_allclose(Mj, np.asarray(jax.vmap(mechanics.mass_matrix(pc.kinetic_energy))(jnp.asarray(q))), atol=1e-12)
    np.testing.assert_allclose(Mj, iiwa.mass_matrix(q), atol=1e-10)


def test_identification_bad_input_gets_clear_errors(iiwa):
    rng = np.random.default_rng(3)
    q, dq, ddq = _states(rng, 5)
    tau = iiwa.torque(q, dq, ddq)
    with pytest.raises(ValueError, match="too few samples"):
        ident.least_squares(iiwa, q, dq, ddq, tau)
    q, dq, ddq = _states(rng, 60)
    dq[:, 6] = 0.0  # joint 7 never moves: its friction columns vanish
    tau = iiwa.torque(q, dq, ddq)
    with pytest.raises(ValueError, match="rank-deficient.*joints not moving: \\[7\\]"):
        ident.least_squares(iiwa, q, dq, ddq, tau)
    with pytest.raises(ValueError, match="same shape"):
        ident.least_squares(iiwa, q, dq, ddq, tau[:, :6])
    tau[3, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ident.least_squares(iiwa, q, dq, ddq, tau)
    xml = (
        '<robot name="p"><link name="base"/><link name="l1"><inertial><mass value="1"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        '<joint name="slide" type="prismatic"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="10" velocity="1"/></joint></robot>'
    )
    with pytest.raises(ValueError, match="revolute"):
        ident.least_squares(PinocchioRobot(pin.buildModelFromXML(xml)), np.zeros((20, 1)), np.zeros((20, 1)), np.zeros((20, 1)), np.zeros((20, 1)))
    with pytest.raises(TypeError, match="PinocchioRobot"):
        ident.stacked_regressor(chain_from_pinocchio(iiwa.model), q, dq, ddq)


def test_ripple_periods_found_by_periodogram():
    rng = np.random.default_rng(4)
    q = rng.uniform(-2, 2, (800, 3))
    res = np.sin(6.0 * q) + 0.3 * rng.standard_normal(q.shape)
    np.testing.assert_allclose(ident.ripple_periods(q, res, (0, 1, 2)), 2 * np.pi / 6.0, rtol=0.03)


def test_excitation_stays_inside_limits(iiwa):
    m = iiwa.model
    lim = dict(position_limit=np.asarray(m.upperPositionLimit), velocity_limit=np.asarray(m.velocityLimit),
               effort_limit=np.asarray(m.effortLimit))
    traj, info = design_excitation(iiwa, period=20.0, candidates=4, seed=1, **lim)
    t = np.linspace(0, 20, 2001)
    q, dq, ddq = traj.evaluate(t)
    assert np.all(np.abs(q) <= lim["position_limit"]) and np.all(np.abs(dq) <= 0.75 * lim["velocity_limit"] * (1 + 1e-4))
    np.testing.assert_allclose(np.gradient(q, t, axis=0)[5:-5], dq[5:-5], atol=5e-3)
    np.testing.assert_allclose(q[0], q[-1], atol=1e-9)  # periodic
    assert info["base_parameters"] == 43 and info["condition_number"] < 100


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


def test_load_dependent_friction_is_a_closed_form_that_dissipates():
    """τ = a + μ|τ|σ(q̇) solved in closed form: the identity holds to rounding, μ = 0 returns a
    bit for bit, the friction part's power μ|τ|σ(q̇)q̇ is never negative, and a chain refuses a μ
    outside [0, 1) (the closed form needs |μσ| < 1)."""
    from lagrangian_gp.robots import RigidBodyChain, chain_from_urdf
    from lagrangian_gp.robots.rigid_body import with_load_friction

    rng = np.random.default_rng(3)
    a, dq = rng.normal(0, 20, (500, 7)), rng.normal(0, 1, (500, 7))
    mu = rng.uniform(0, 0.5, 7)
    tau = np.asarray(with_load_friction(a, dq, mu, 100.0))
    s = (2 / np.pi) * np.arctan(100 * dq)
    # a division and a product of O(|τ|) numbers: a few ulp of |τ|
    np.testing.assert_allclose(tau, a + mu * np.abs(tau) * s, rtol=0, atol=8 * np.finfo(float).eps * np.abs(tau).max())
    assert np.array_equal(np.asarray(with_load_friction(a, dq, np.zeros(7), 100.0)), a)
    assert np.all(mu * np.abs(tau) * s * dq >= 0)
    chain = chain_from_urdf(urdf_path("iiwa14"))
    for bad in (-0.1, 1.0, np.nan):
        with pytest.raises(ValueError, match="load_friction must lie in"):
            RigidBodyChain(chain.rotation, chain.translation, chain.axis, np.ones(7), np.zeros((7, 3)), np.tile(np.eye(3), (7, 1, 1)),
                           load_friction=bad)


def test_pcls_identifies_load_dependent_friction_and_the_rule_keeps_it_only_when_it_helps(iiwa, tmp_path):
    """On torques with Coulomb friction growing by μ|τ| (μ = 0.03-0.05, the harmonic-drive
    magnitude of the simulated iiwa), PC-LS with the load column recovers μ and predicts new
    states far better than without; the held-out rule keeps it, and does not keep it on torques
    without it; the model file keeps μ, and a file without it loads as before (μ = None); the
    chain of the model predicts the same torques."""
    import equinox as eqx

    from lagrangian_gp.io import load

    rng = np.random.default_rng(7)
    mu = np.array([0.03, 0.03, 0.03, 0.03, 0.05, 0.05, 0.05])
    base = chain_from_pinocchio(iiwa.model, viscous=FRICTION[0], coulomb=FRICTION[1])
    truth = eqx.tree_at(lambda c: c.load_friction, base, jnp.asarray(mu))
    (q, dq, ddq), (q2, dq2, ddq2) = _states(rng, 1500), _states(rng, 300)
    tau = np.asarray(jax.vmap(truth.torque)(q, dq, ddq)) + 0.05 * rng.standard_normal(q.shape)
    tau2 = np.asarray(jax.vmap(truth.torque)(q2, dq2, ddq2))
    with_lf = ident.physically_consistent_least_squares(iiwa, q, dq, ddq, tau, load_friction=True)
    without = ident.physically_consistent_least_squares(iiwa, q, dq, ddq, tau)
    # μ of the joints that carry large, varying torques; the wrist's small torques leave it close to
    # collinear with its Coulomb term (so μ there is weakly identified), which the prediction shows
    np.testing.assert_allclose(with_lf.load_friction[:4], mu[:4], atol=3e-3)
    rms = lambda m: float(np.sqrt(np.mean((m.torque_mean(q2, dq2, ddq2) - tau2) ** 2)))  # noqa: E731
    assert rms(with_lf) < 0.2 * rms(without) and rms(with_lf) < 0.05  # the sensor noise is 0.05 Nm
    np.testing.assert_allclose(np.asarray(jax.vmap(with_lf.to_chain().torque)(q2, dq2, ddq2)), with_lf.torque_mean(q2, dq2, ddq2),
                               atol=1e-9 * np.abs(tau2).max())
    assert ident.load_friction_check(iiwa, q, dq, ddq, tau)["kept"]
    plain = np.asarray(jax.vmap(base.torque)(q, dq, ddq)) + 0.05 * rng.standard_normal(q.shape)
    assert not ident.load_friction_check(iiwa, q, dq, ddq, plain)["kept"]
    with_lf.save(tmp_path / "lf.npz")
    back = load(tmp_path / "lf.npz")
    np.testing.assert_array_equal(back.load_friction, with_lf.load_friction)
    without.save(tmp_path / "plain.npz")
    assert load(tmp_path / "plain.npz").load_friction is None
