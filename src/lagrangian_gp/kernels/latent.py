# SPDX-License-Identifier: MIT
r"""The latent GPs of the L-GP prior and their kernels (paper eqs. 9-12).

Independent GP priors on

* the kinetic energy :math:`T(q,\dot q)` with the quadratic-form kernel (paper eq. 12),
* the potential energy :math:`V(q) = G(q) + U(q)`: gravitational (squared exponential) plus an
  optional elastic part that is a quadratic form in ``q``,
* the friction torque :math:`\tau_f(\dot q)` (paper eqs. 9-11), a vector-valued GP,
* optional additive scalar GPs on chosen joints' torques (periodic transmission ripple).

Each ``*_kernel(hp, cfg)`` returns the covariance function of one latent for the
hyperparameters ``hp`` (:mod:`lagrangian_gp.kernels.config`); the observed quantities are
functionals of these latents (:mod:`lagrangian_gp.kernels.functionals`).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .config import KernelConfig, tril_from_vector

__all__ = ["kinetic_kernel", "potential_kernel", "friction_kernel", "additive_kernel", "friction_weighted", "additive_weighted",
           "AbstractLatent", "KineticLatent", "PotentialLatent", "FrictionLatent", "AdditiveLatent"]


def _se(x, x2, ls):
    """exp(−½‖(x − x')/ℓ‖²)."""
    r = (x - x2) / ls
    return jnp.exp(-0.5 * jnp.sum(r * r))


# ----------------------------------------------------------------------------- latent kernels
def kinetic_kernel(hp, cfg: KernelConfig) -> Callable:
    r"""Eq. (12), consistent form: :math:`k_T = \tfrac14 (\dot q\circ\dot q')^\top\Theta(q,q')(\dot q\circ\dot q')`.

    ``Θ(q,q') = k_SE(q,q')·S`` with ``S = L Lᵀ`` element-wise non-negative, so T is exactly
    quadratic in ``dq`` and ``M = ∂²T/∂dq²`` is a matrix-valued GP in ``q`` alone.
    (The printed eq. (12) ends in ``diag(dq) dq``: a typo, ``docs/theory.md``, "Corrections".)
    """
    n = cfg.n_dof
    L = tril_from_vector(hp["kin_chol"], n)  # S = L Lᵀ
    ls = hp["kin_ls"]

    def k(q, dq, q2, dq2):
        u = dq * dq2
        w = L.T @ u  # uᵀ S u = ‖Lᵀu‖²: one matvec in the 4th-order derivative graphs
        return 0.25 * _se(q, q2, ls) * jnp.sum(w * w)

    return k


def potential_kernel(hp, cfg: KernelConfig) -> Callable:
    r"""Kernel of V = G + U: :math:`\rho_g^2 k_{SE}(q,q';P_g)` plus the elastic quadratic form
    :math:`\tfrac14 (q\circ q')^\top\Theta_U(q,q')(q\circ q')`."""
    n = cfg.n_dof
    parts = []
    if cfg.gravity:
        var = hp["grav_std"][0] ** 2
        gls = hp["grav_ls"]
        parts.append(lambda q, q2: var * _se(q, q2, gls))
    if cfg.elastic:
        Le = tril_from_vector(hp["elast_chol"], n)
        Se = Le @ Le.T
        els = hp["elast_ls"]

        def ku(q, q2):
            u = q * q2
            return 0.25 * _se(q, q2, els) * (u @ Se @ u)

        parts.append(ku)

    def k(q, q2):
        return sum(p(q, q2) for p in parts)

    return k


def _matrix_gp(hp, cfg, std_name, chol_name, ls_name, feature):
    """diag(φ(dq)) [S ∘ k_SE(dq, dq')] diag(φ(dq')) with S diagonal or full (eq. 11)."""
    n = cfg.n_dof
    ls = hp[ls_name]
    if cfg.friction == "diagonal":
        var = hp[std_name] ** 2

        def K(dq, dq2):
            r = (dq - dq2) / ls
            kv = var * jnp.exp(-0.5 * r * r)  # one SE per joint
            return jnp.diag(feature(dq) * kv * feature(dq2))

    else:
        L = tril_from_vector(hp[chol_name], n)
        S = L @ L.T

        def K(dq, dq2):
            f1, f2 = feature(dq), feature(dq2)
            return jnp.outer(f1, f2) * S * _se(dq, dq2, ls)

    return K


def _friction_latents(cfg: KernelConfig):
    """The friction GP's matrix-valued latents, ``(std, chol, length-scale names, feature φ)``:
    viscous φ(q̇) = q̇, and with ``cfg.coulomb`` Coulomb φ(q̇) = arctan(d_s q̇)."""
    latents = [("visc_std", "visc_chol", "visc_ls", lambda dq: dq)]
    if cfg.coulomb:
        ds = cfg.coulomb_sharpness
        latents.append(("coul_std", "coul_chol", "coul_ls", lambda dq: jnp.arctan(ds * dq)))
    return latents


def friction_kernel(hp, cfg: KernelConfig) -> Callable | None:
    r"""Dissipative covariance (eq. 11): viscous :math:`\mathrm{diag}(\dot q)K_v\mathrm{diag}(\dot q')`
    plus Coulomb :math:`\mathrm{diag}(h)K_d\mathrm{diag}(h')`, :math:`h=\arctan(d_s\dot q)`."""
    if cfg.friction == "none":
        return None
    parts = [_matrix_gp(hp, cfg, *latent) for latent in _friction_latents(cfg)]

    def K(dq, dq2):
        return sum(p(dq, dq2) for p in parts)

    return K


def _matrix_gp_weighted(hp, cfg, std_name, chol_name, ls_name, feature):
    """Σ_d K(dq, dq_d) a_d of :func:`_matrix_gp` over data DQ (D, n) with weights A (D, n), (n,):
    φ(dq) ∘ Σ_d k_d φ(dq_d) ∘ a_d (diagonal) or φ(dq) ∘ S Σ_d k_SE,d φ(dq_d) ∘ a_d (full)."""
    n = cfg.n_dof
    ls = hp[ls_name][None]
    if cfg.friction == "diagonal":
        var = hp[std_name][None] ** 2

        def K(dq, DQ, A):
            r = (dq[None] - DQ) / ls
            return feature(dq) * jnp.sum(var * jnp.exp(-0.5 * r * r) * feature(DQ) * A, axis=0)

    else:
        L = tril_from_vector(hp[chol_name], n)
        S = L @ L.T

        def K(dq, DQ, A):
            r = (dq[None] - DQ) / ls
            k = jnp.exp(-0.5 * jnp.sum(r * r, axis=-1))
            return feature(dq) * (S @ jnp.sum(k[:, None] * feature(DQ) * A, axis=0))

    return K


def friction_weighted(hp, cfg: KernelConfig) -> Callable | None:
    """``K(dq, DQ, A) = Σ_d friction_kernel(dq, DQ[d]) @ A[d]``, (n,), without forming the (n, n)
    blocks: the friction GP's part of a posterior mean (data-side weights A)."""
    if cfg.friction == "none":
        return None
    parts = [_matrix_gp_weighted(hp, cfg, *latent) for latent in _friction_latents(cfg)]

    def K(dq, DQ, A):
        return sum(p(dq, DQ, A) for p in parts)

    return K


def additive_weighted(hp, cfg: KernelConfig) -> Callable | None:
    """``K(q, dq, Q, DQ, A) = Σ_d additive_kernel(q, dq, Q[d], DQ[d]) @ A[d]``, (n,): the
    additive GPs' part of a posterior mean, one sum per periodic joint."""
    if not cfg.periodic_joints:
        return None
    idx = np.asarray(cfg.periodic_joints)
    n = cfg.n_dof

    def K(q, dq, Q, DQ, A):
        s = jnp.sin(jnp.pi * (q[idx][None] - Q[:, idx]) / hp["per_period"][None])
        kp = jnp.exp(-2.0 * s * s / hp["per_ls"][None] ** 2)
        rv = (dq[idx][None] - DQ[:, idx]) / hp["per_vel_ls"][None]
        kv = jnp.exp(-0.5 * rv * rv)
        vals = jnp.sum(hp["per_std"][None] ** 2 * kp * kv * A[:, idx], axis=0)
        return jnp.zeros((n,), dtype=q.dtype).at[idx].set(vals)

    return K


def additive_kernel(hp, cfg: KernelConfig) -> Callable | None:
    r"""Additive per-joint transmission GPs: for joint j,
    :math:`\sigma^2\exp(-2\sin^2(\pi(q_j-q_j')/p)/\ell^2)\,k_{SE}(\dot q_j,\dot q_j';\ell_v)`."""
    if not cfg.periodic_joints:
        return None
    idx = np.asarray(cfg.periodic_joints)
    n = cfg.n_dof

    def K(q, dq, q2, dq2):
        s = jnp.sin(jnp.pi * (q[idx] - q2[idx]) / hp["per_period"])
        kp = jnp.exp(-2.0 * s * s / hp["per_ls"] ** 2)
        rv = (dq[idx] - dq2[idx]) / hp["per_vel_ls"]
        kv = jnp.exp(-0.5 * rv * rv)
        d = jnp.zeros((n,), dtype=q.dtype).at[idx].set(hp["per_std"] ** 2 * kp * kv)
        return jnp.diag(d)

    return K




# ----------------------------------------------------------------------------- latents as modules
class AbstractLatent(eqx.Module):
    """One latent GP of the L-GP prior as a module: its hyperparameters are its fields (constrained,
    physical values, ``None`` where the configuration has no such block) and :meth:`evaluate` is
    its covariance function at one pair of points. ``NAMES`` maps each field to the name of its
    block in the flat hyperparameter dict (:func:`~lagrangian_gp.kernels.param_specs`)."""

    cfg: eqx.AbstractVar[KernelConfig]
    NAMES: ClassVar[dict] = {}

    @classmethod
    def from_hyperparameters(cls, hp: dict, cfg: KernelConfig):
        """The latent with its blocks taken from the flat dict ``hp`` (absent blocks: ``None``)."""
        return cls(cfg=cfg, **{field: (None if name not in hp else jnp.asarray(hp[name])) for field, name in cls.NAMES.items()})

    def hyperparameters(self) -> dict:
        """The latent's blocks as a flat ``{name: array}`` dict (the fields that are set)."""
        return {name: getattr(self, field) for field, name in self.NAMES.items() if getattr(self, field) is not None}

    @abc.abstractmethod
    def evaluate(self, x, x2):
        """The latent's covariance function at one pair of points."""


class KineticLatent(AbstractLatent):
    """The kinetic-energy GP (eq. 12): S = L Lᵀ from ``chol`` and the SE length scale(s) ``ls``;
    :meth:`evaluate` at ``x = (q, dq)``, ``x2 = (q', dq')`` is :func:`kinetic_kernel`."""

    cfg: KernelConfig = eqx.field(static=True)
    chol: jax.Array | None = None
    ls: jax.Array | None = None
    NAMES: ClassVar[dict] = {"chol": "kin_chol", "ls": "kin_ls"}

    def evaluate(self, x, x2):
        return kinetic_kernel(self.hyperparameters(), self.cfg)(*x, *x2)


class PotentialLatent(AbstractLatent):
    """The potential-energy GP V = G + U (gravitational SE, elastic quadratic form);
    :meth:`evaluate` at ``q``, ``q'`` is :func:`potential_kernel`."""

    cfg: KernelConfig = eqx.field(static=True)
    grav_std: jax.Array | None = None
    grav_ls: jax.Array | None = None
    elast_chol: jax.Array | None = None
    elast_ls: jax.Array | None = None
    NAMES: ClassVar[dict] = {"grav_std": "grav_std", "grav_ls": "grav_ls", "elast_chol": "elast_chol", "elast_ls": "elast_ls"}

    def evaluate(self, x, x2):
        return potential_kernel(self.hyperparameters(), self.cfg)(x, x2)


class FrictionLatent(AbstractLatent):
    """The dissipative friction GP (eqs. 9-11): viscous and, with ``cfg.coulomb``, Coulomb parts;
    :meth:`evaluate` at ``dq``, ``dq'`` is :func:`friction_kernel`, an (n, n) block."""

    cfg: KernelConfig = eqx.field(static=True)
    visc_std: jax.Array | None = None
    visc_chol: jax.Array | None = None
    visc_ls: jax.Array | None = None
    coul_std: jax.Array | None = None
    coul_chol: jax.Array | None = None
    coul_ls: jax.Array | None = None
    NAMES: ClassVar[dict] = {"visc_std": "visc_std", "visc_chol": "visc_chol", "visc_ls": "visc_ls", "coul_std": "coul_std",
                             "coul_chol": "coul_chol", "coul_ls": "coul_ls"}

    def evaluate(self, x, x2):
        return friction_kernel(self.hyperparameters(), self.cfg)(x, x2)


class AdditiveLatent(AbstractLatent):
    """The additive transmission GPs of the periodic joints; :meth:`evaluate` at ``x = (q, dq)``,
    ``x2 = (q', dq')`` is :func:`additive_kernel`, an (n, n) diagonal block."""

    cfg: KernelConfig = eqx.field(static=True)
    per_std: jax.Array | None = None
    per_period: jax.Array | None = None
    per_ls: jax.Array | None = None
    per_vel_ls: jax.Array | None = None
    NAMES: ClassVar[dict] = {"per_std": "per_std", "per_period": "per_period", "per_ls": "per_ls", "per_vel_ls": "per_vel_ls"}

    def evaluate(self, x, x2):
        return additive_kernel(self.hyperparameters(), self.cfg)(*x, *x2)
