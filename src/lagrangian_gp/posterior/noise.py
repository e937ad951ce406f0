# SPDX-License-Identifier: MIT
r"""The observation model shared by the exact and the sparse posterior: prior mean and noise.

For each training sample d (paper eqs. 4, 10),

.. math:: \tau_d = m_\tau(x_d) + \mathcal L_{x_d} T + \nabla V(q_d) + \tau_f(\dot q_d) + e(q_d,\dot q_d)
          + \epsilon_d,

with :math:`m_\tau` the parametric prior mean (a robot model, or zero) and
:math:`\epsilon_d \sim \mathcal N(0, \Sigma_n(x_d))` (:func:`noise_blocks`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..kernels import KernelConfig, kinetic_mass_moment

__all__ = ["noise_blocks", "prior_torque"]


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
