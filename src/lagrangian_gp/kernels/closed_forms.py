# SPDX-License-Identifier: MIT
r"""The kernel blocks that the hot paths evaluate D times, for a flat hyperparameter dict.

Each function is the method of :class:`~lagrangian_gp.kernels.lagrangian.LagrangianKernel` of the
same block for the kernel of ``cfg`` with the hyperparameters ``hp``: the torque-torque
covariance (:func:`torque_cross_block`: every Gram matrix, prediction and observer step), the
posterior mass matrix (:func:`kinetic_data_mass`), the non-inertial blocks
(:func:`static_torque_block`, :func:`potential_torque_block`) and the sparse model's
kinetic-energy block (:func:`kinetic_energy_cross`). The closed forms themselves are methods of
the latents (:class:`~lagrangian_gp.kernels.kinetic.KineticLatent`,
:class:`~lagrangian_gp.kernels.latent.PotentialLatent`, ...); ``KernelConfig(closed_forms=False)``
runs their autodiff definitions instead (``docs/theory.md``, "Closed forms").
"""

from __future__ import annotations

from .config import KernelConfig
from .lagrangian import LagrangianKernel

__all__ = [
    "torque_cross_block",
    "static_torque_block",
    "static_torque_weighted",
    "potential_torque_block",
    "kinetic_energy_cross",
    "kinetic_data_mass",
    "kinetic_data_momentum",
    "kinetic_mass_moment",
    "torque_cross_weighted",
]


def _kernel(hp, cfg: KernelConfig) -> LagrangianKernel:
    return LagrangianKernel.from_hyperparameters(hp, cfg)


def kinetic_data_mass(hp, cfg: KernelConfig, q, X, A):
    """The kinetic GP's posterior-mean mass matrix from data-side weights: :meth:`LagrangianKernel.data_mass`."""
    return _kernel(hp, cfg).data_mass(q, X, A)


def kinetic_data_momentum(hp, cfg: KernelConfig, q, dq, X, A):
    """``(M, ∇_q T, Ṁ q̇)`` from data-side weights: :meth:`LagrangianKernel.data_momentum`."""
    return _kernel(hp, cfg).data_momentum(q, dq, X, A)


def kinetic_mass_moment(hp, cfg: KernelConfig, q, Z):
    """The prior second moment E[M Z Mᵀ] of the mass matrix: :meth:`LagrangianKernel.mass_moment`."""
    return _kernel(hp, cfg).mass_moment(q, Z)


def torque_cross_block(hp, cfg: KernelConfig, xa, xb):
    """cov(τ(x_a), τ(x_b)), (n, n) or (B, n, n) for a batch ``xb``: :meth:`LagrangianKernel.torque_block`."""
    return _kernel(hp, cfg).torque_block(xa, xb)


def torque_cross_weighted(hp, cfg: KernelConfig, xa, Xb, A):
    """Σ_d cov(τ(x_a), τ(x_d)) a_d, (n,): :meth:`LagrangianKernel.torque_weighted`."""
    return _kernel(hp, cfg).torque_weighted(xa, Xb, A)


def static_torque_weighted(hp, cfg: KernelConfig, xa, Xb, A):
    """The non-inertial block contracted with data-side weights: :meth:`LagrangianKernel.static_weighted`."""
    return _kernel(hp, cfg).static_weighted(xa, Xb, A)


def static_torque_block(hp, cfg: KernelConfig, xa, xb):
    """cov(∇V + τ_f + e at (q_a, dq_a), τ(x_b)): :meth:`LagrangianKernel.static_block`."""
    return _kernel(hp, cfg).static_block(xa, xb)


def potential_torque_block(hp, cfg: KernelConfig, qa, qb):
    """cov(∇V(q_a), ∇V(q_b)): :meth:`LagrangianKernel.potential_block`."""
    return _kernel(hp, cfg).potential_block(qa, qb)


def kinetic_energy_cross(hp, cfg: KernelConfig, xa, Zq, Zdq):
    """cov(τ(x_a), T(q_z, dq_z)), (n, M): :meth:`LagrangianKernel.energy_cross`."""
    return _kernel(hp, cfg).energy_cross(xa, Zq, Zdq)
