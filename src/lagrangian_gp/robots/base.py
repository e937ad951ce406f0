# SPDX-License-Identifier: MIT
"""The robot-model interface: energies and friction in, M, C, g and torques out (by autodiff)."""


import abc

import equinox as eqx
import jax.numpy as jnp

from .. import mechanics

__all__ = ["AbstractRobot"]


class AbstractRobot(eqx.Module):
    r"""A Lagrangian robot model defined by its energies and friction, single sample.

    .. math:: M(q)\ddot q + C(q,\dot q)\dot q + g(q) + \tau_f(\dot q) = \tau

    Subclasses implement :meth:`kinetic_energy` (quadratic in ``dq``), :meth:`potential_energy`
    and :meth:`friction`; everything else is derived once in :mod:`lagrangian_gp.mechanics`.
    All methods take one sample, ``q, dq, ddq`` of shape ``(n_dof,)``; use ``jax.vmap`` to batch.
    Units: SI (rad, rad/s, rad/s^2, Nm, J).
    """

    n_dof: eqx.AbstractVar[int]

    @abc.abstractmethod
    def kinetic_energy(self, q, dq):
        """Kinetic energy T(q, dq) [J]."""

    @abc.abstractmethod
    def potential_energy(self, q):
        """Potential energy V(q) = G(q) + U(q) [J]."""

    @abc.abstractmethod
    def friction(self, dq):
        """Dissipative joint torque τ_f(dq) [Nm]."""

    def mass_matrix(self, q):
        """M(q) [kg m^2], shape (n_dof, n_dof)."""
        return mechanics.mass_matrix(self.kinetic_energy)(q)

    def coriolis_matrix(self, q, dq):
        """Christoffel-form C(q, dq), shape (n_dof, n_dof)."""
        return mechanics.coriolis_matrix(self.kinetic_energy)(q, dq)

    def gravity(self, q):
        """g(q) = ∂V/∂q [Nm]."""
        return mechanics.potential_force(self.potential_energy)(q)

    def torque(self, q, dq, ddq):
        """Inverse dynamics τ = 𝓛(T − V) + τ_f [Nm] (paper eq. 2)."""
        tau_c = mechanics.lagrangian_torque(self.kinetic_energy, self.potential_energy)(q, dq, ddq)
        return tau_c + self.friction(dq)

    def forward_dynamics(self, q, dq, tau):
        """ddq = M⁻¹(τ − C dq − g − τ_f) [rad/s^2]."""
        c = self.torque(q, dq, jnp.zeros_like(q))
        return mechanics.forward_dynamics(self.mass_matrix(q), c, tau)

    def momentum_terms(self, q, dq):
        """``(p, ∇_q T, C q̇)``, see :func:`lagrangian_gp.mechanics.momentum_terms`."""
        return mechanics.momentum_terms(self.kinetic_energy)(q, dq)

    def observer_terms(self, q, dq):
        """(M, p, η, n) of a momentum-observer update, see :func:`lagrangian_gp.mechanics.observer_terms`."""
        rest = self.gravity(q) + self.friction(dq)
        return mechanics.assemble_observer_terms(self.mass_matrix(q), *self.momentum_terms(q, dq), rest)

    def total_energy(self, q, dq):
        """T + V [J]."""
        return self.kinetic_energy(q, dq) + self.potential_energy(q)

