# SPDX-License-Identifier: MIT
"""The PCC soft-arm model (a robot model of the library): mechanical structure and its LS fit."""

import jax
import jax.numpy as jnp
import numpy as np

from lagrangian_gp.robots.pcc import PCCSoftArm, pcc_regressor_fit


def test_pcc_model_is_mechanical():
    arm = PCCSoftArm()
    rng = np.random.default_rng(1)
    for q in [np.zeros(4), rng.uniform(-2, 2, 4)]:
        q, dq = jnp.asarray(q), jnp.asarray(rng.normal(size=4))
        M = np.asarray(arm.mass_matrix(q))
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 0
        C = np.asarray(arm.coriolis_matrix(q, dq))
        Mdot = np.asarray(jax.jvp(arm.mass_matrix, (q,), (dq,))[1])
        np.testing.assert_allclose(Mdot - 2 * C, -(Mdot - 2 * C).T, atol=1e-12)
    # at the hanging configuration gravity exerts no torque
    np.testing.assert_allclose(np.asarray(arm.gravity(jnp.zeros(4))), 0.0, atol=1e-14)


def test_pcc_least_squares_recovers_its_own_parameters():
    truth = PCCSoftArm(mass=[0.3, 0.2, 0.25, 0.2], inertia=[0.002, 0.001, 0.0015, 0.001], stiffness=[0.5, 0.3, 0.4, 0.35], damping=0.05)
    rng = np.random.default_rng(2)
    q, dq, ddq = (rng.uniform(-1, 1, (30, 4)) for _ in range(3))
    tau = np.asarray(jax.vmap(truth.torque)(q, dq, ddq))
    fit, rms = pcc_regressor_fit(q, dq, ddq, tau)
    assert rms < 1e-10
    np.testing.assert_allclose(np.asarray(fit.stiffness), np.asarray(truth.stiffness), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(fit.mass), np.asarray(truth.mass), rtol=1e-6)
