# SPDX-License-Identifier: MIT
r"""Linear functionals of the latent GPs and the one formula for their covariances.

Everything the model observes or predicts is a *linear functional* of the latents: a torque
sample is :math:`\mathcal L T + \nabla V + \tau_f + e` (paper eq. 10), the mass matrix is
:math:`\partial^2 T/\partial\dot q^2`, the gravity torque is :math:`\nabla V` and so on. A
:class:`Functional` says which operator acts on each latent; :func:`cross_covariance` applies
two functionals to the two arguments of each latent kernel by autodiff: that is the
*definition* of every covariance in the package (paper eq. 5). The Euler-Lagrange operator is
:func:`lagrangian_gp.mechanics.euler_lagrange`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import mechanics
from .config import KernelConfig
from .latent import latents_of

__all__ = [
    "Functional",
    "torque_functional",
    "static_functional",
    "mass_functional",
    "gravity_functional",
    "friction_functional",
    "additive_functional",
    "virtual_functional",
    "kinetic_energy_functional",
    "potential_energy_functional",
    "apply_operators",
    "cross_covariance",
    "latent_covariance",
    "virtual_torque_cross",
]


class Functional(NamedTuple):
    r"""A linear functional of the latent GPs, evaluated at one point.

    Attributes:
        T: operator on functions ``f(q, dq)`` of the kinetic latent, or ``None``. An operator
            maps a function returning shape ``S`` to an array of shape ``S + (m,)``.
        V: operator on functions ``f(q)`` of the potential latent, or ``None``.
        F: velocity at which the friction latent enters (identity selection), or ``None``.
        E: ``(q, dq)`` at which the additive latents enter, or ``None``.
        size: output dimension m.
    """

    T: Callable | None
    V: Callable | None
    F: jax.Array | None
    E: tuple | None
    size: int


def torque_functional(q, dq, ddq) -> Functional:
    r"""Joint torque at x = (q, dq, ddq): :math:`\mathcal L T + \nabla V + \tau_f + e` (eq. 10)."""
    n = q.shape[-1]
    return Functional(
        T=lambda f: mechanics.euler_lagrange(f)(q, dq, ddq),
        V=lambda f: jax.jacfwd(f)(q),  # 𝓛(−V) = +∂V/∂q
        F=dq,
        E=(q, dq),
        size=n,
    )


def static_functional(q, dq) -> Functional:
    r"""The non-inertial torque :math:`\nabla V + \tau_f + e` at (q, dq): the torque functional
    without its kinetic part (:func:`static_torque_block`)."""
    return Functional(T=None, V=lambda f: jax.jacfwd(f)(q), F=dq, E=(q, dq), size=q.shape[-1])


def mass_functional(q) -> Functional:
    """vec(M(q)) = vec(∂²T/∂dq²), row-major, size N²."""
    n = q.shape[-1]

    def op(f):
        h = jax.hessian(f, argnums=1)(q, jnp.zeros_like(q))  # S + (n, n)
        return h.reshape(h.shape[:-2] + (n * n,))

    return Functional(T=op, V=None, F=None, E=None, size=n * n)


def gravity_functional(q) -> Functional:
    """g(q) = ∂V/∂q."""
    return Functional(T=None, V=lambda f: jax.jacfwd(f)(q), F=None, E=None, size=q.shape[-1])


def friction_functional(dq) -> Functional:
    """τ_f(dq)."""
    return Functional(T=None, V=None, F=dq, E=None, size=dq.shape[-1])


def additive_functional(q, dq) -> Functional:
    """Sum of the additive (transmission) GPs at (q, dq)."""
    return Functional(T=None, V=None, F=None, E=(q, dq), size=q.shape[-1])


def virtual_functional(n: int, dtype) -> Functional:
    """The virtual observations [G(0), ∇G(0)] of the potential latent, size 1 + N."""
    zero = jnp.zeros((n,), dtype=dtype)

    def op(f):
        return jnp.concatenate([f(zero)[..., None], jax.jacfwd(f)(zero)], axis=-1)

    return Functional(T=None, V=op, F=None, E=None, size=1 + n)


def kinetic_energy_functional(q, dq) -> Functional:
    """The kinetic energy T(q, dq) itself (size 1)."""
    return Functional(T=lambda f: f(q, dq)[..., None], V=None, F=None, E=None, size=1)


def potential_energy_functional(q) -> Functional:
    """The potential energy V(q) itself (size 1)."""
    return Functional(T=None, V=lambda f: f(q)[..., None], F=None, E=None, size=1)


def apply_operators(A_op: Callable, B_op: Callable, k: Callable):
    r"""``A_u B_v k(u, v)`` for a scalar kernel ``k(*u, *v)``: shape ``(A.size, B.size)``.

    ``B`` acts on the second argument first, giving a function of ``u`` with shape
    ``(B.size,)``; ``A`` then acts on ``u`` and appends its axis, giving ``(B.size, A.size)``,
    which is transposed. This is eq. (5), :math:`\mathcal T_x K \mathcal T_{x'}^\top`.
    """

    def inner(*u):
        return B_op(lambda *v: k(*u, *v))

    return jnp.swapaxes(A_op(inner), -1, -2)


def latent_covariance(kinetic, potential, friction, additive, A: Functional, B: Functional):
    r"""cov(A[f], B[f]) of two functionals of the latents ``kinetic`` (a
    :class:`~lagrangian_gp.kernels.kinetic.KineticLatent`), ``potential``, ``friction`` and
    ``additive`` (or ``None`` where the prior has none): shape ``(A.size, B.size)``.

    Sum over the independent latents of :func:`apply_operators` (scalar latents T and V) and
    of the matrix kernels of the vector latents (friction, additive GPs).
    """
    out = jnp.zeros((A.size, B.size), dtype=kinetic.chol.dtype)
    if A.T is not None and B.T is not None:
        out = out + apply_operators(A.T, B.T, lambda q, dq, q2, dq2: kinetic.evaluate((q, dq), (q2, dq2)))
    if A.V is not None and B.V is not None and potential is not None:
        out = out + apply_operators(A.V, B.V, potential.evaluate)
    if A.F is not None and B.F is not None and friction is not None:
        out = out + friction.evaluate(A.F, B.F)
    if A.E is not None and B.E is not None and additive is not None:
        out = out + additive.evaluate(A.E, B.E)
    return out


def cross_covariance(hp, cfg: KernelConfig, A: Functional, B: Functional):
    r"""cov(A[f], B[f]) of two functionals of the latent GPs of configuration ``cfg`` with the
    flat hyperparameter dict ``hp``, shape ``(A.size, B.size)``: :func:`latent_covariance`."""
    return latent_covariance(*latents_of(hp, cfg), A, B)


def virtual_torque_cross(hp, cfg: KernelConfig, x):
    """cov(τ(x), [G(0), ∇G(0)]), (n, 1 + n): only the potential latent enters, so it is the
    cross-covariance of the potential torque ∇V(q) with the virtual functional."""
    vf = virtual_functional(cfg.n_dof, x[0].dtype)
    return cross_covariance(hp, cfg, gravity_functional(x[0]), vf)
