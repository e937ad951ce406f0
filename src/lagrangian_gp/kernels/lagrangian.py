# SPDX-License-Identifier: MIT
r"""The kernel of the L-GP prior as one object: :class:`LagrangianKernel`.

The kernel of every observed quantity is the sum over the independent latent GPs (kinetic and
potential energy, friction, additive transmission GPs; :mod:`lagrangian_gp.kernels.latent`) of
two functionals applied to each latent's covariance function. :meth:`LagrangianKernel.cross_covariance`
is that definition (autodiff through the Euler-Lagrange operator, paper eq. 5); the other methods
are the blocks the posterior evaluates D times per call, from the latents' closed forms unless
``KernelConfig(closed_forms=False)``, which runs the definition instead (the tests check one
against the other for every configuration; ``docs/theory.md``, "Closed forms").

.. code-block:: python

    kernel = LagrangianKernel.from_hyperparameters(hp, KernelConfig(n_dof=2))
    K = kernel.torque_block((q, dq, ddq), (Q, DQ, DDQ))   # cov(τ(x), τ(X)), (D, n, n)
    M = kernel.data_mass(q, (Q, DQ, DDQ), A)              # Σ_d a_dᵀ 𝓛_{x_d} ∂²k_T/∂q̇², (n, n)
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .config import KernelConfig
from .functionals import (
    Functional,
    gravity_functional,
    kinetic_energy_functional,
    latent_covariance,
    mass_functional,
    static_functional,
    torque_functional,
    virtual_functional,
)
from .kinetic import KineticLatent
from .latent import AdditiveLatent, FrictionLatent, PotentialLatent, latents_of

__all__ = ["LagrangianKernel"]


def _batched(f, xb):
    """f(*xb) for one sample, vmapped when xb's arrays carry a leading batch axis."""
    return jax.vmap(f)(*xb) if xb[0].ndim > 1 else f(*xb)


def _as_batch(f, xb):
    """Evaluate the batch-only closed form ``f(xb)`` (each array (B, n), result (B, ...)) for one
    sample or a batch: a single sample goes through as a batch of one."""
    if xb[0].ndim > 1:
        return f(xb)
    return f(tuple(a[None] for a in xb))[0]


class LagrangianKernel(eqx.Module):
    """The latent GPs of an L-GP prior (``None`` where the configuration ``cfg`` leaves one out)
    and the covariance blocks of what they make observable. A final module of pytree leaves
    except the static ``cfg``: it can be built from traced hyperparameters inside ``jit``."""

    cfg: KernelConfig = eqx.field(static=True)
    kinetic: KineticLatent
    potential: PotentialLatent | None
    friction: FrictionLatent | None
    additive: AdditiveLatent | None

    @classmethod
    def from_hyperparameters(cls, hp: dict, cfg: KernelConfig) -> LagrangianKernel:
        """The kernel of ``cfg`` with the flat hyperparameter dict ``hp`` (constrained values)."""
        return cls(cfg, *latents_of(hp, cfg))

    def latents(self) -> tuple:
        """``(kinetic, potential, friction, additive)``."""
        return self.kinetic, self.potential, self.friction, self.additive

    def hyperparameters(self) -> dict:
        """The latents' blocks as one flat ``{name: array}`` dict."""
        out = {}
        for latent in self.latents():
            if latent is not None:
                out.update(latent.hyperparameters())
        return out

    def cross_covariance(self, A: Functional, B: Functional):
        """cov(A[f], B[f]) of two functionals, ``(A.size, B.size)``: the definition of every block."""
        return latent_covariance(*self.latents(), A, B)

    def torque_block(self, xa, xb):
        """cov(τ(x_a), τ(x_b)) of two torque samples ``x = (q, dq, ddq)``, (n, n); ``xb`` may be a
        batch (each (B, n)): then (B, n, n). Kinetic part :meth:`KineticLatent.torque_block`,
        the rest :meth:`static_block`."""
        if not self.cfg.closed_forms:
            return _batched(lambda *x: self.cross_covariance(torque_functional(*xa), torque_functional(*x)), xb)
        return _as_batch(lambda xb: self.kinetic.torque_block(xa, xb) + self.static_block(xa[:2], xb[:2]), xb)

    def torque_weighted(self, xa, Xb, A):
        r""":math:`\sum_d \mathrm{cov}(\tau(x_a), \tau(x_d))\,a_d`, (n,): the GP part of a
        posterior-mean torque (:math:`a = \alpha`, eq. 13) without forming the (D, n, n) blocks
        (``Xb`` each (D, n), ``A`` (D, n)). The definition is
        ``einsum("dik,dk->i", torque_block(xa, Xb), A)``."""
        if not self.cfg.closed_forms:
            return jnp.einsum("dik,dk->i", self.torque_block(xa, Xb), A)
        return self.kinetic.torque_weighted(xa, Xb, A) + self.static_weighted(xa[:2], Xb[:2], A)

    def static_block(self, xa, xb):
        """The non-inertial part of :meth:`torque_block`: cov(∇V + τ_f + e at ``xa = (q_a, dq_a)``,
        τ(x_b)), which is also cov(∇V + τ_f + e, ∇V + τ_f + e) (the kinetic latent does not enter);
        ``xb = (q_b, dq_b)`` with optional batch axes. The gravitational SE in closed form
        (:meth:`potential_block`); friction and additive GPs are not differentiated in either form."""
        if not self.cfg.closed_forms:
            return _batched(lambda *x: self.cross_covariance(static_functional(*xa), static_functional(*x)), xb)
        out = _batched(lambda *x: self._dissipative_block(xa, x), xb)
        if self.potential is not None:
            out = out + self.potential_block(xa[0], xb[0])
        return out

    def _dissipative_block(self, xa, xb):
        """The friction and additive parts of :meth:`static_block` at one pair."""
        out = jnp.zeros((self.cfg.n_dof, self.cfg.n_dof), dtype=xa[0].dtype)
        if self.friction is not None:
            out = out + self.friction.evaluate(xa[1], xb[1])
        if self.additive is not None:
            out = out + self.additive.evaluate((xa[0], xa[1]), (xb[0], xb[1]))
        return out

    def static_weighted(self, xa, Xb, A):
        r""":meth:`static_block` contracted with data-side weights,
        :math:`\sum_d \mathrm{cov}(\nabla V + \tau_f + e\,|_{x_a}, \tau(x_d))\,a_d`, (n,) (``xa =
        (q_a, dq_a)``, ``Xb = (q_d, dq_d)`` each (D, n), ``A`` (D, n)); the elastic potential as
        blocks. The definition is ``einsum("dik,dk->i", static_block(xa, Xb), A)``."""
        cfg = self.cfg
        if not cfg.closed_forms:
            return jnp.einsum("dik,dk->i", self.static_block(xa, Xb), A)
        out = jnp.zeros((cfg.n_dof,), dtype=xa[0].dtype)
        if self.friction is not None:
            out = out + self.friction.weighted(xa[1], Xb[1], A)
        if self.additive is not None:
            out = out + self.additive.weighted(xa[0], xa[1], Xb[0], Xb[1], A)
        if cfg.gravity and not cfg.elastic:
            out = out + self.potential.gravity_weighted(xa[0], Xb[0], A)
        elif cfg.elastic:
            out = out + jnp.einsum("dik,dk->i", self.potential_block(xa[0], Xb[0]), A)
        return out

    def potential_block(self, qa, qb):
        """cov(∇V(q_a), ∇V(q_b)), (n, n), or (B, n, n) for a batch ``qb`` (B, n): the gravitational
        SE in closed form (:meth:`PotentialLatent.gravity_block`), the elastic quadratic form by
        autodiff."""
        cfg = self.cfg
        if not cfg.closed_forms or cfg.elastic:
            return _batched(lambda qb1: self.cross_covariance(gravity_functional(qa), gravity_functional(qb1)), (qb,))
        if not cfg.gravity:
            return jnp.zeros(qb.shape[:-1] + (cfg.n_dof, cfg.n_dof), dtype=qa.dtype)
        return _as_batch(lambda xb: self.potential.gravity_block(qa, xb[0]), (qb,))

    def energy_cross(self, xa, Zq, Zdq):
        """cov(τ(x_a), T(q_z, dq_z)) for M kinetic-energy points, (n, M): the sparse L-GP's kinetic
        inducing block (:meth:`KineticLatent.energy_cross`)."""
        if not self.cfg.closed_forms:
            def one(qz, dqz):
                return self.cross_covariance(torque_functional(*xa), kinetic_energy_functional(qz, dqz))[:, 0]

            return jax.vmap(one)(Zq, Zdq).T
        return self.kinetic.energy_cross(xa, Zq, Zdq)

    def data_mass(self, q, X, A):
        """The kinetic GP's posterior-mean mass matrix from data-side weights at ``q``, (n, n)
        (:meth:`KineticLatent.data_mass`); the definition is the Hessian in q̇ of the contracted
        cross-covariance of T with the data's torques."""
        if not self.cfg.closed_forms:
            def T_hat(dq):
                FT = kinetic_energy_functional(q, dq)
                blocks = jax.vmap(lambda *x: self.cross_covariance(FT, torque_functional(*x))[0])(*X)  # (D, n)
                return jnp.sum(blocks * A)

            return jax.hessian(T_hat)(jnp.zeros_like(q))
        return self.kinetic.data_mass(q, X, A)

    def data_momentum(self, q, dq, X, A):
        """``(M, ∇_q T, Ṁ q̇)`` of the posterior-mean kinetic energy T = ½ q̇ᵀM(q)q̇ from data-side
        weights (:meth:`KineticLatent.data_momentum`); the definition differentiates
        :meth:`data_mass`."""
        if not self.cfg.closed_forms:
            def T_hat(q_, dq_):
                return 0.5 * dq_ @ self.data_mass(q_, X, A) @ dq_

            (dT_dq, _), (_, Mdot_dq) = jax.jvp(jax.grad(T_hat, argnums=(0, 1)), (q, dq), (dq, jnp.zeros_like(dq)))
            return self.data_mass(q, X, A), dT_dq, Mdot_dq
        return self.kinetic.data_momentum(q, dq, X, A)

    def mass_moment(self, q, Z):
        r"""The prior second moment :math:`\mathbb E[M Z M^\top]` of the mass matrix against a
        covariance ``Z`` at ``q`` (n,) or a batch (B, n) (:meth:`KineticLatent.mass_moment`); the
        definition is the fourth derivative of the kinetic kernel (the mass functional on both
        arguments)."""
        n = self.cfg.n_dof
        if not self.cfg.closed_forms:
            def one(qd):
                mf = mass_functional(qd)
                c4 = self.cross_covariance(mf, mf).reshape(n, n, n, n)
                return jnp.einsum("ijkl,jl->ik", c4, Z)

            return jax.vmap(one)(q) if q.ndim > 1 else one(q)
        return self.kinetic.mass_moment(q, Z)

    def virtual_cross(self, x):
        """cov(τ(x), [G(0), ∇G(0)]), (n, 1 + n): the potential torque ∇V(q) against the virtual
        observations of the potential."""
        vf = virtual_functional(self.cfg.n_dof, x[0].dtype)
        return self.cross_covariance(gravity_functional(x[0]), vf)
