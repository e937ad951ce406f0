# SPDX-License-Identifier: MIT
r"""The observation model shared by the exact and the sparse posterior: prior mean and noise.

For each training sample d (paper eqs. 4, 10),

.. math:: \tau_d = m_\tau(x_d) + \mathcal L_{x_d} T + \nabla V(q_d) + \tau_f(\dot q_d) + e(q_d,\dot q_d)
          + \epsilon_d,

with :math:`m_\tau` the parametric prior mean (a robot model, or zero) and
:math:`\epsilon_d \sim \mathcal N(0, \Sigma_n(x_d))`: a noise model (:class:`AbstractNoise`;
:class:`ConstantNoise` with :func:`noise_blocks`) gives these blocks.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from ..kernels import KernelConfig, kinetic_mass_moment

__all__ = ["AbstractNoise", "ConstantNoise", "noise_blocks", "prior_torque"]


def prior_torque(prior, q, dq, ddq):
    """The prior mean torque m_τ(x) at one sample: ``prior.torque`` or zero."""
    if prior is None:
        return jnp.zeros_like(q)
    return prior.torque(q, dq, ddq)


def noise_blocks(hp, cfg: KernelConfig, prior, q, noise_tau, noise_ddq):
    r"""Per-sample torque-noise covariance, shape (D, n, n) (``docs/theory.md``, "Noise").

    With measured :math:`\ddot q_m = \ddot q + \zeta`, :math:`\zeta\sim\mathcal N(0, Z)`, the
    torque residual gains :math:`-M(q)\zeta`. Its covariance is approximated by the *prior*
    second moment

    .. math:: \Sigma_n(x_d) = \Sigma_\tau + M_0 Z M_0^\top + \mathbb E[M_{gp} Z M_{gp}^\top],
              \quad \mathbb E[M_{gp}ZM_{gp}^\top]_{ik} = \sum_{jl}\mathrm{cov}(M_{ij},M_{kl})Z_{jl}

    computed exactly from the kinetic kernel (:func:`~lagrangian_gp.kernels.kinetic_mass_moment`:
    a closed form, the same at every q). Approximations: the posterior is
    neglected (the prior moment is used), the product :math:`M\zeta` is treated as Gaussian
    and independent of the latent functions, and only diagonal blocks are affected (the
    acceleration noise is white in time).
    """
    moment = kinetic_mass_moment(hp, cfg, q, noise_ddq)  # (D, n, n)
    if prior is not None:
        M0 = jax.vmap(prior.mass_matrix)(q)
        moment = moment + M0 @ noise_ddq @ jnp.swapaxes(M0, -1, -2)
    return noise_tau[None] + 0.5 * (moment + jnp.swapaxes(moment, -1, -2))


class AbstractNoise(eqx.Module):
    """The observation noise of an L-GP: what a torque sample adds to the latent dynamics.

    A noise model gives, for a batch of states ``x = (q, q̇, q̈)``, the covariance blocks of the
    torque observations there (:meth:`blocks`: what conditioning and the marginal likelihood add
    to the Gram matrix) and the torque-sensor part alone (:meth:`torque`: what reaches a momentum
    observer, which does not use q̈). It may use the prior's mean robot (its mass matrix, its
    torque at the states), never the posterior: the noise is part of the prior. Subclasses are
    final; a state-dependent noise is another subclass."""

    @abc.abstractmethod
    def blocks(self, hp, cfg: KernelConfig, mean, q, dq, ddq):
        """The (D, n, n) noise covariance of the torque observations at the states (each (D, n))
        for the kernel ``(hp, cfg)`` and the prior's mean robot ``mean`` (or ``None``)."""

    @abc.abstractmethod
    def torque(self, q, dq, ddq):
        """The (D, n, n) covariance of the torque measurement's own noise at the states."""


class ConstantNoise(AbstractNoise):
    r"""White torque noise Σ_τ and acceleration noise Σ_q̈, the same at every state (variances,
    (n, n) each): :meth:`blocks` is :func:`noise_blocks` (Σ_τ plus the acceleration noise through
    the prior's second moment of M), :meth:`torque` is Σ_τ."""

    tau: jax.Array
    ddq: jax.Array

    def blocks(self, hp, cfg: KernelConfig, mean, q, dq, ddq):
        return noise_blocks(hp, cfg, mean, q, self.tau, self.ddq)

    def torque(self, q, dq, ddq):
        return jnp.broadcast_to(self.tau, (q.shape[0],) + self.tau.shape)
