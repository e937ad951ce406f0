# SPDX-License-Identifier: MIT
r"""Shared Lagrangian mechanics, written once as function transforms.

Every piece of physics in the package goes through these functions: the analytic test robots,
the JAX rigid-body chain, the kernels of the L-GP (the operator is applied to both arguments of a
scalar kernel) and its posterior mean (the operator is applied to the posterior-mean energies).

Conventions (single sample, no batch axis):

* ``q``, ``dq``, ``ddq``: generalized coordinates [rad or m], velocities [rad/s], accelerations
  [rad/s^2], shape ``(n_dof,)``.
* A *Lagrangian-type* function is ``f(q, dq) -> array`` of any shape ``S``. Operators return an
  array of shape ``S + (n_dof,)``: the generalized-force index is always the **last** axis.

References: paper eqs. (2), (6)-(7), (13); Siciliano et al., *Robotics*, Sec. 7.1-7.2 (Christoffel
symbols).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

__all__ = [
    "euler_lagrange",
    "mass_matrix",
    "coriolis_matrix",
    "coriolis_from_mass",
    "momentum_terms",
    "observer_terms",
    "assemble_observer_terms",
    "potential_force",
    "lagrangian_torque",
    "forward_dynamics",
    "rk4_rollout",
]


def euler_lagrange(f: Callable) -> Callable:
    r"""The Euler-Lagrange operator (paper eq. 6) as a function transform.

    .. math:: (\mathcal{L}f)(q,\dot q,\ddot q) = \frac{d}{dt}\frac{\partial f}{\partial \dot q}
              - \frac{\partial f}{\partial q}
              = \frac{\partial^2 f}{\partial\dot q\,\partial\dot q^\top}\ddot q
              + \frac{\partial^2 f}{\partial\dot q\,\partial q^\top}\dot q
              - \frac{\partial f}{\partial q}

    The total time derivative is one forward-mode JVP of :math:`\partial f/\partial\dot q`
    along the tangent :math:`(\dot q, \ddot q)`.

    Args:
        f: ``f(q, dq) -> array`` of shape ``S``.

    Returns:
        ``op(q, dq, ddq) -> array`` of shape ``S + (n_dof,)``.
    """

    def op(q, dq, ddq):
        if jax.eval_shape(f, q, dq).shape == ():
            # scalar f: one forward-over-reverse pass gives ∂f/∂q (primal) and d/dt ∂f/∂q̇
            # (tangent of ∂f/∂q̇ along (q̇, q̈)); cheaper than n forward passes
            (df_dq, _), (_, ddt_df_ddq) = jax.jvp(jax.grad(f, argnums=(0, 1)), (q, dq), (dq, ddq))
            return ddt_df_ddq - df_dq
        df_ddq = jax.jacfwd(f, argnums=1)  # (q, dq) -> S + (n,)
        _, ddt_df_ddq = jax.jvp(df_ddq, (q, dq), (dq, ddq))
        df_dq = jax.jacfwd(f, argnums=0)(q, dq)
        return ddt_df_ddq - df_dq

    return op


def mass_matrix(kinetic: Callable) -> Callable:
    r"""``M(q) = ∂²T/∂dq∂dqᵀ`` of a kinetic energy that is quadratic in ``dq``.

    Evaluated at ``dq = 0``; for an exactly quadratic ``T`` the Hessian does not depend on ``dq``.
    Forward over forward mode: ``dq`` enters a quadratic energy linearly twice, which is cheaper
    than ``jax.hessian`` (forward over reverse through a kinematic scan), same numbers.

    Args:
        kinetic: ``T(q, dq) -> ()``.

    Returns:
        ``M(q) -> (n_dof, n_dof)``.
    """

    def M(q):
        return jax.jacfwd(jax.jacfwd(kinetic, argnums=1), argnums=1)(q, jnp.zeros_like(q))

    return M


def coriolis_matrix(kinetic: Callable) -> Callable:
    r"""Coriolis matrix in Christoffel form from the kinetic energy.

    .. math:: C = \tfrac12(\dot M + A - A^\top), \quad
              A_{ij} = \frac{\partial^2 T}{\partial \dot q_i\,\partial q_j},\quad
              \dot M = \sum_k \frac{\partial M}{\partial q_k}\dot q_k

    so that :math:`\dot M - 2C = A^\top - A` is skew-symmetric and
    :math:`C\dot q = \dot M\dot q - \nabla_q T` (since :math:`A\dot q = \dot M \dot q` and
    :math:`A^\top\dot q = 2\nabla_q T` for quadratic ``T``).

    Args:
        kinetic: ``T(q, dq) -> ()``, quadratic in ``dq``.

    Returns:
        ``C(q, dq) -> (n_dof, n_dof)``.
    """
    M = mass_matrix(kinetic)
    grad_dq = jax.grad(kinetic, argnums=1)

    def C(q, dq):
        A = jax.jacfwd(grad_dq, argnums=0)(q, dq)  # A[i, j] = d(dT/ddq_i)/dq_j
        _, dM = jax.jvp(M, (q,), (dq,))
        return 0.5 * (dM + A - A.T)

    return C


def coriolis_from_mass(M: Callable) -> Callable:
    r"""Christoffel-form Coriolis matrix from a mass-matrix function ``M(q)``.

    .. math:: C_{ij} = \tfrac12\sum_k\Big(\frac{\partial M_{ij}}{\partial q_k}
              + \frac{\partial M_{ik}}{\partial q_j} - \frac{\partial M_{jk}}{\partial q_i}\Big)\dot q_k
    """

    def C(q, dq):
        dM_dq = jax.jacfwd(M)(q)  # (n, n, n): dM_dq[i, j, k] = dM_ij/dq_k
        dM = dM_dq @ dq
        A = jnp.einsum("ikj,k->ij", dM_dq, dq)  # A_ij = sum_k dM_ik/dq_j dq_k
        return 0.5 * (dM + A - A.T)

    return C


def momentum_terms(kinetic: Callable) -> Callable:
    r"""``(q, dq) -> (p, ∇_q T, C dq)`` of a kinetic energy quadratic in ``dq``, in one pass.

    One forward-over-reverse JVP of :math:`\nabla T` along :math:`(\dot q, 0)` gives the primal
    :math:`(\nabla_q T, p = \nabla_{\dot q}T)` and the tangent :math:`\dot M\dot q`, so
    :math:`C\dot q = \dot M\dot q - \nabla_q T` (Christoffel form) and
    :math:`C^\top\dot q = \nabla_q T` without forming C. This is what a momentum observer needs.
    """

    def terms(q, dq):
        (dT_dq, p), (_, dp) = jax.jvp(jax.grad(kinetic, argnums=(0, 1)), (q, dq), (dq, jnp.zeros_like(dq)))
        return p, dT_dq, dp - dT_dq

    return terms


def observer_terms(kinetic: Callable, mass, rest):
    r"""The model terms of a momentum-observer update at one sample.

    Args:
        kinetic: ``T(q, dq)``; mass: ``M(q)`` at this sample, (n, n); rest: the potential,
            friction and other non-inertial torques ``g + τ_f (+ e)`` at this sample, (n,).

    Returns:
        ``(M, p, η, n)`` with :math:`p = M\dot q`, :math:`\eta = g - C^\top\dot q + \tau_f`
        (paper eq. 22, corrected) and :math:`n = C\dot q + g + \tau_f`.
    """

    def terms(q, dq):
        return assemble_observer_terms(mass, *momentum_terms(kinetic)(q, dq), rest)

    return terms


def assemble_observer_terms(M, p, dT_dq, c, rest):
    r"""``(M, p, η, n)`` of :func:`observer_terms` from the momentum terms ``(p, ∇_qT, Cq̇)``
    (however computed: autodiff, closed form) and the non-inertial torque ``rest``:
    :math:`\eta = \text{rest} - \nabla_q T` (:math:`C^\top\dot q = \nabla_q T`) and
    :math:`n = C\dot q + \text{rest}`."""
    return M, p, rest - dT_dq, c + rest


def potential_force(potential: Callable) -> Callable:
    r"""``g(q) = ∂V/∂q`` of a potential energy ``V(q) -> ()``."""
    return jax.grad(potential)


def lagrangian_torque(kinetic: Callable, potential: Callable) -> Callable:
    r"""Conservative torque ``τ_c = 𝓛(T − V)`` (paper eq. 7) of a kinetic and potential energy."""

    def lagrangian(q, dq):
        return kinetic(q, dq) - potential(q)

    return euler_lagrange(lagrangian)


def forward_dynamics(M, c, tau):
    r"""Solve ``M ddq = tau − c`` for ``ddq`` with a Cholesky factorisation (``M`` SPD).

    Args:
        M: ``(n_dof, n_dof)`` mass matrix.
        c: ``(n_dof,)`` non-inertial torque ``C dq + g + τ_f``.
        tau: ``(n_dof,)`` applied torque.
    """
    cho = jax.scipy.linalg.cho_factor(M)
    return jax.scipy.linalg.cho_solve(cho, tau - c)


def rk4_rollout(ddq_fn: Callable, q0, dq0, dt: float, taus):
    r"""Integrate :math:`\ddot q = f(q, \dot q, \tau)` with classical RK4 at fixed step ``dt``.

    The torque is held constant over each step (zero-order hold), as on a sampled robot.

    Args:
        ddq_fn: single-sample forward dynamics ``f(q, dq, tau) -> ddq``.
        q0, dq0: initial state, shape (n_dof,).
        dt: step [s].
        taus: applied torques, shape (n_steps, n_dof).

    Returns:
        ``(q, dq)`` of shape (n_steps + 1, n_dof) including the initial state.
    """

    def f(state, tau):
        q, dq = state
        return dq, ddq_fn(q, dq, tau)

    def step(state, tau):
        k1 = f(state, tau)
        s2 = jax.tree.map(lambda s, k: s + 0.5 * dt * k, state, k1)
        k2 = f(s2, tau)
        s3 = jax.tree.map(lambda s, k: s + 0.5 * dt * k, state, k2)
        k3 = f(s3, tau)
        s4 = jax.tree.map(lambda s, k: s + dt * k, state, k3)
        k4 = f(s4, tau)
        new = jax.tree.map(
            lambda s, a, b, c, d: s + dt / 6.0 * (a + 2 * b + 2 * c + d), state, k1, k2, k3, k4
        )
        return new, new

    _, (qs, dqs) = jax.lax.scan(step, (q0, dq0), taus)
    return jnp.concatenate([q0[None], qs]), jnp.concatenate([dq0[None], dqs])
