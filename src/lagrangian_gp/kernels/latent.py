# SPDX-License-Identifier: MIT
r"""The latent GPs of the L-GP prior and their kernels (paper eqs. 9-12).

Independent GP priors on

* the kinetic energy :math:`T(q,\dot q)` with the quadratic-form kernel (paper eq. 12,
  :class:`~lagrangian_gp.kernels.kinetic.KineticLatent`),
* the potential energy :math:`V(q) = G(q) + U(q)`: gravitational (squared exponential) plus an
  optional elastic part that is a quadratic form in ``q`` (:class:`PotentialLatent`),
* the friction torque :math:`\tau_f(\dot q)` (paper eqs. 9-11), a vector-valued GP
  (:class:`FrictionLatent`),
* optional additive scalar GPs on chosen joints' torques (periodic transmission ripple,
  :class:`AdditiveLatent`).

Each latent is a module whose fields are its hyperparameters; :meth:`evaluate` is its covariance
function and its other methods are the closed forms of its blocks. The observed quantities are
functionals of these latents (:mod:`lagrangian_gp.kernels.functionals`); the prior's kernel
(:class:`~lagrangian_gp.kernels.lagrangian.LagrangianKernel`) sums them.

The functions ``*_kernel(hp, cfg)`` and ``*_weighted(hp, cfg)`` give the same covariance
functions for a flat hyperparameter dict (:mod:`lagrangian_gp.kernels.config`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .base import AbstractLatent, se
from .config import KernelConfig, scale_from_vector
from .kinetic import KineticLatent

__all__ = ["kinetic_kernel", "potential_kernel", "friction_kernel", "additive_kernel", "friction_weighted", "additive_weighted", "latents_of",
           "AbstractLatent", "KineticLatent", "PotentialLatent", "FrictionLatent", "AdditiveLatent"]


class PotentialLatent(AbstractLatent):
    r"""The potential-energy GP V = G + U: the gravitational SE :math:`\rho_g^2 k_{SE}(q,q';P_g)`
    (``grav_std``, ``grav_ls``) plus, with ``cfg.elastic``, the elastic quadratic form
    :math:`\tfrac14 (q\circ q')^\top\Theta_U(q,q')(q\circ q')` (``elast_chol``, ``elast_ls``)."""

    cfg: KernelConfig = eqx.field(static=True)
    grav_std: jax.Array | None = None
    grav_ls: jax.Array | None = None
    elast_chol: jax.Array | None = None
    elast_ls: jax.Array | None = None
    NAMES: ClassVar[dict] = {"grav_std": "grav_std", "grav_ls": "grav_ls", "elast_chol": "elast_chol", "elast_ls": "elast_ls"}

    def evaluate(self, x, x2):
        """k_V at ``q = x``, ``q' = x2``."""
        q, q2 = x, x2
        out = []
        if self.cfg.gravity:
            out.append(self.grav_std[0] ** 2 * se(q, q2, self.grav_ls))
        if self.cfg.elastic:
            u = q * q2
            out.append(0.25 * se(q, q2, self.elast_ls) * (u @ scale_from_vector(self.elast_chol, self.cfg.n_dof) @ u))
        return sum(out)

    def _gravity_terms(self, qa, qb):
        """Λ_g = 1/ℓ_g² (1, n), Λ_g z (B, n) and σ_g² k_SE(q_a, q_b) (B,) for z = q_a − q_b, qb (B, n)."""
        lg = (1.0 / self.grav_ls ** 2)[None]
        z = qa[None] - qb
        lz = lg * z
        return lg, lz, self.grav_std[0] ** 2 * jnp.exp(-0.5 * jnp.sum(lz * z, axis=-1))

    def gravity_block(self, qa, qb):
        r"""cov(∇G(q_a), ∇G(q_b)) of the gravitational SE for a batch ``qb`` (B, n): (B, n, n),
        :math:`\sigma_g^2 k_{SE}[\Lambda_g - \Lambda_g z(\Lambda_g z)^\top]`, z = q_a − q_b."""
        lg, lz, kg = self._gravity_terms(qa, qb)
        return kg[:, None, None] * (jnp.diag(lg[0])[None] - lz[:, :, None] * lz[:, None, :])

    def gravity_weighted(self, qa, Qb, A):
        r""":math:`\sum_d \mathrm{cov}(\nabla G(q_a), \nabla G(q_d))\,a_d
        = \sum_d \sigma_g^2 k_{SE,d}[\Lambda_g a_d - \Lambda_g z_d\,(\Lambda_g z_d\cdot a_d)]`, (n,)."""
        lg, lz, kg = self._gravity_terms(qa, Qb)
        return jnp.sum(kg[:, None] * (lg * A - lz * jnp.sum(lz * A, axis=-1, keepdims=True)), axis=0)


class FrictionLatent(AbstractLatent):
    r"""The dissipative friction GP (eq. 11): viscous :math:`\mathrm{diag}(\dot q)K_v\mathrm{diag}(\dot q')`
    plus, with ``cfg.coulomb``, Coulomb :math:`\mathrm{diag}(h)K_d\mathrm{diag}(h')`,
    :math:`h=\arctan(d_s\dot q)`; each K is N independent SEs (``cfg.friction == "diagonal"``,
    variances ``*_std²``) or a coupled ``S = L Lᵀ`` times one SE (``"full"``, ``*_chol``)."""

    cfg: KernelConfig = eqx.field(static=True)
    visc_std: jax.Array | None = None
    visc_chol: jax.Array | None = None
    visc_ls: jax.Array | None = None
    coul_std: jax.Array | None = None
    coul_chol: jax.Array | None = None
    coul_ls: jax.Array | None = None
    NAMES: ClassVar[dict] = {"visc_std": "visc_std", "visc_chol": "visc_chol", "visc_ls": "visc_ls", "coul_std": "coul_std",
                             "coul_chol": "coul_chol", "coul_ls": "coul_ls"}

    def _parts(self):
        """``(std, chol, length scale, feature φ)`` of each matrix-valued latent: viscous
        φ(q̇) = q̇ and, with ``cfg.coulomb``, Coulomb φ(q̇) = arctan(d_s q̇)."""
        parts = [(self.visc_std, self.visc_chol, self.visc_ls, lambda dq: dq)]
        if self.cfg.coulomb:
            ds = self.cfg.coulomb_sharpness
            parts.append((self.coul_std, self.coul_chol, self.coul_ls, lambda dq: jnp.arctan(ds * dq)))
        return parts

    def evaluate(self, x, x2):
        """The (n, n) covariance of τ_f(q̇ = x) and τ_f(q̇' = x2)."""
        dq, dq2 = x, x2
        out = []
        for std, chol, ls, feature in self._parts():
            if self.cfg.friction == "diagonal":
                r = (dq - dq2) / ls
                kv = std ** 2 * jnp.exp(-0.5 * r * r)  # one SE per joint
                out.append(jnp.diag(feature(dq) * kv * feature(dq2)))
            else:
                out.append(jnp.outer(feature(dq), feature(dq2)) * scale_from_vector(chol, self.cfg.n_dof) * se(dq, dq2, ls))
        return sum(out)

    def weighted(self, dq, DQ, A):
        """``Σ_d evaluate(dq, DQ[d]) @ A[d]``, (n,), without forming the (n, n) blocks: the
        friction GP's part of a posterior mean (data DQ (D, n), weights A (D, n)):
        φ(dq) ∘ Σ_d k_d φ(dq_d) ∘ a_d (diagonal) or φ(dq) ∘ S Σ_d k_SE,d φ(dq_d) ∘ a_d (full)."""
        out = []
        for std, chol, ls, feature in self._parts():
            r = (dq[None] - DQ) / ls[None]
            if self.cfg.friction == "diagonal":
                out.append(feature(dq) * jnp.sum(std[None] ** 2 * jnp.exp(-0.5 * r * r) * feature(DQ) * A, axis=0))
            else:
                k = jnp.exp(-0.5 * jnp.sum(r * r, axis=-1))
                out.append(feature(dq) * (scale_from_vector(chol, self.cfg.n_dof) @ jnp.sum(k[:, None] * feature(DQ) * A, axis=0)))
        return sum(out)


class AdditiveLatent(AbstractLatent):
    r"""The additive transmission GPs of the periodic joints ``cfg.periodic_joints``: for joint j,
    :math:`\sigma^2\exp(-2\sin^2(\pi(q_j-q_j')/p)/\ell^2)\,k_{SE}(\dot q_j,\dot q_j';\ell_v)`."""

    cfg: KernelConfig = eqx.field(static=True)
    per_std: jax.Array | None = None
    per_period: jax.Array | None = None
    per_ls: jax.Array | None = None
    per_vel_ls: jax.Array | None = None
    NAMES: ClassVar[dict] = {"per_std": "per_std", "per_period": "per_period", "per_ls": "per_ls", "per_vel_ls": "per_vel_ls"}

    def evaluate(self, x, x2):
        """The (n, n) diagonal covariance at ``x = (q, dq)``, ``x2 = (q', dq')``."""
        (q, dq), (q2, dq2) = x, x2
        idx = np.asarray(self.cfg.periodic_joints)
        s = jnp.sin(jnp.pi * (q[idx] - q2[idx]) / self.per_period)
        kp = jnp.exp(-2.0 * s * s / self.per_ls ** 2)
        rv = (dq[idx] - dq2[idx]) / self.per_vel_ls
        kv = jnp.exp(-0.5 * rv * rv)
        d = jnp.zeros((self.cfg.n_dof,), dtype=q.dtype).at[idx].set(self.per_std ** 2 * kp * kv)
        return jnp.diag(d)

    def weighted(self, q, dq, Q, DQ, A):
        """``Σ_d evaluate((q, dq), (Q[d], DQ[d])) @ A[d]``, (n,): one sum per periodic joint."""
        idx = np.asarray(self.cfg.periodic_joints)
        s = jnp.sin(jnp.pi * (q[idx][None] - Q[:, idx]) / self.per_period[None])
        kp = jnp.exp(-2.0 * s * s / self.per_ls[None] ** 2)
        rv = (dq[idx][None] - DQ[:, idx]) / self.per_vel_ls[None]
        kv = jnp.exp(-0.5 * rv * rv)
        vals = jnp.sum(self.per_std[None] ** 2 * kp * kv * A[:, idx], axis=0)
        return jnp.zeros((self.cfg.n_dof,), dtype=q.dtype).at[idx].set(vals)


# ----------------------------------------------------------------------------- flat-dict form
def latents_of(hp, cfg: KernelConfig):
    """``(kinetic, potential, friction, additive)`` latents of configuration ``cfg`` with the
    blocks of the flat dict ``hp``; a latent the configuration leaves out is ``None``."""
    return (KineticLatent.from_hyperparameters(hp, cfg),
            PotentialLatent.from_hyperparameters(hp, cfg) if (cfg.gravity or cfg.elastic) else None,
            FrictionLatent.from_hyperparameters(hp, cfg) if cfg.friction != "none" else None,
            AdditiveLatent.from_hyperparameters(hp, cfg) if cfg.periodic_joints else None)


def kinetic_kernel(hp, cfg: KernelConfig) -> Callable:
    """``k(q, dq, q', dq')``: :meth:`KineticLatent.evaluate` for the flat dict ``hp``."""
    latent = KineticLatent.from_hyperparameters(hp, cfg)
    return lambda q, dq, q2, dq2: latent.evaluate((q, dq), (q2, dq2))


def potential_kernel(hp, cfg: KernelConfig) -> Callable:
    """``k(q, q')``: :meth:`PotentialLatent.evaluate` for the flat dict ``hp``."""
    return PotentialLatent.from_hyperparameters(hp, cfg).evaluate


def friction_kernel(hp, cfg: KernelConfig) -> Callable | None:
    """``K(dq, dq')``, (n, n): :meth:`FrictionLatent.evaluate` for ``hp`` (``None`` without friction)."""
    return None if cfg.friction == "none" else FrictionLatent.from_hyperparameters(hp, cfg).evaluate


def friction_weighted(hp, cfg: KernelConfig) -> Callable | None:
    """``K(dq, DQ, A)``, (n,): :meth:`FrictionLatent.weighted` for ``hp`` (``None`` without friction)."""
    return None if cfg.friction == "none" else FrictionLatent.from_hyperparameters(hp, cfg).weighted


def additive_kernel(hp, cfg: KernelConfig) -> Callable | None:
    """``K(q, dq, q', dq')``, (n, n): :meth:`AdditiveLatent.evaluate` for ``hp`` (``None``
    without periodic joints)."""
    if not cfg.periodic_joints:
        return None
    latent = AdditiveLatent.from_hyperparameters(hp, cfg)
    return lambda q, dq, q2, dq2: latent.evaluate((q, dq), (q2, dq2))


def additive_weighted(hp, cfg: KernelConfig) -> Callable | None:
    """``K(q, dq, Q, DQ, A)``, (n,): :meth:`AdditiveLatent.weighted` for ``hp`` (``None``
    without periodic joints)."""
    return AdditiveLatent.from_hyperparameters(hp, cfg).weighted if cfg.periodic_joints else None
