# SPDX-License-Identifier: MIT
"""The one Euler-Lagrange operator against hand-derived dynamics."""

import jax
import jax.numpy as jnp
import numpy as np

from lagrangian_gp import mechanics
from lagrangian_gp.robots import Pendulum, TwoLinkArm

RNG = np.random.default_rng(7)
STATES = [tuple(jnp.asarray(RNG.uniform(-2, 2, 2)) for _ in range(3)) for _ in range(5)]


def test_pendulum_torque_matches_closed_form():
    p = Pendulum(mass=1.3, length=0.7, damping=0.2)
    both = jax.jit(lambda q, dq, ddq: (p.torque(q, dq, ddq), p.torque_closed_form(q, dq, ddq)))
    for q, dq, ddq in STATES:
        got, want = both(q[:1], dq[:1], ddq[:1])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_two_link_operator_matches_textbook():
    r = TwoLinkArm(m1=1.2, m2=0.8, l1=0.9, lc1=0.4, lc2=0.6, I1=0.2, I2=0.1, damping=(0.3, 0.7))

    @jax.jit
    def both(q, dq, ddq):
        return (
            (r.torque(q, dq, ddq), r.torque_closed_form(q, dq, ddq)),
            (r.mass_matrix(q), r.mass_matrix_closed_form(q)),
            # the textbook C is itself the Christoffel one for this arm
            (r.coriolis_matrix(q, dq), r.coriolis_closed_form(q, dq)),
            (r.gravity(q), r.gravity_closed_form(q)),
        )

    for x in STATES:
        for got, want in both(*x):
            np.testing.assert_allclose(got, want, atol=1e-12)


def test_pinocchio_style_identities_and_skew():
    r = TwoLinkArm()
    C2 = mechanics.coriolis_from_mass(r.mass_matrix)

    @jax.jit
    def quantities(q, dq):
        z = jnp.zeros(2)
        _, dM = jax.jvp(r.mass_matrix, (q,), (dq,))
        c = r.torque(q, dq, z) - r.torque(q, z, z) - r.friction(dq)
        C = r.coriolis_matrix(q, dq)
        p, dT_dq, Cdq = mechanics.momentum_terms(r.kinetic_energy)(q, dq)
        return r.gravity(q), r.torque(q, z, z), C, c, dM - 2 * C, C2(q, dq), (p, dT_dq, Cdq)

    for q, dq, _ in STATES:
        g, tau0, C, c, N, C_from_M, (p, dT_dq, Cdq) = quantities(q, dq)
        # the observer's one-pass terms: p = M dq, Cᵀdq = ∇_q T, C dq
        np.testing.assert_allclose(p, r.mass_matrix(q) @ dq, atol=1e-12)
        np.testing.assert_allclose(dT_dq, C.T @ dq, atol=1e-12)
        np.testing.assert_allclose(Cdq, C @ dq, atol=1e-12)
        np.testing.assert_allclose(g, tau0, atol=1e-12)
        np.testing.assert_allclose(C @ dq, c, atol=1e-12)
        np.testing.assert_allclose(N, -N.T, atol=1e-12)
        np.testing.assert_allclose(C_from_M, C, atol=1e-12)


def test_forward_dynamics_inverts_torque_and_rk4_conserves_energy():
    r = TwoLinkArm(damping=(0.0, 0.0))
    roundtrip = jax.jit(lambda q, dq, ddq: r.forward_dynamics(q, dq, r.torque(q, dq, ddq)))
    for q, dq, ddq in STATES:
        np.testing.assert_allclose(roundtrip(q, dq, ddq), ddq, atol=1e-10)
    q0 = jnp.array([1.0, -0.5])
    qs, dqs = jax.jit(lambda q0: mechanics.rk4_rollout(r.forward_dynamics, q0, jnp.zeros(2), 1e-3, jnp.zeros((2000, 2))))(q0)
    E = jax.vmap(r.total_energy)(qs, dqs)
    assert float(jnp.max(jnp.abs(E - E[0]))) < 1e-6 * float(E[0])
