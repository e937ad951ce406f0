# SPDX-License-Identifier: MIT
"""Closed-form test robots: a damped pendulum and the planar two-link elbow arm.

Both are defined by their energies (so the shared Euler-Lagrange operator gives their dynamics)
and additionally expose hand-derived ``*_closed_form`` methods used as independent references in
the tests.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .base import AbstractRobot

__all__ = ["Pendulum", "TwoLinkArm"]


class Pendulum(AbstractRobot):
    r"""Point-mass pendulum hanging down at q = 0: :math:`m l^2 \ddot q + m g_0 l \sin q + d\dot q = \tau`."""

    mass: float = 1.0  # kg
    length: float = 1.0  # m
    g0: float = 9.81  # m/s^2
    damping: float = 0.0  # Nm s/rad
    n_dof: int = eqx.field(static=True, default=1)

    def kinetic_energy(self, q, dq):
        return 0.5 * self.mass * self.length**2 * dq[0] ** 2

    def potential_energy(self, q):
        return self.mass * self.g0 * self.length * (1.0 - jnp.cos(q[0]))

    def friction(self, dq):
        return self.damping * dq

    def torque_closed_form(self, q, dq, ddq):
        m, l = self.mass, self.length
        return m * l**2 * ddq + m * self.g0 * l * jnp.sin(q) + self.damping * dq


class TwoLinkArm(AbstractRobot):
    r"""Planar two-link elbow arm (Spong, Hutchinson, Vidyasagar, *Robot Modeling and Control*, p. 164).

    Hanging-down convention: q = 0 is the stable equilibrium, V(0) = 0, g(0) = 0.
    Link inertias :math:`I_i` are about the centre of mass; the paper's authors use
    :math:`I_i = m_i l_i^2/3`, the default here. Damping :math:`\tau_f = D\dot q` with
    ``D = diag(damping)`` ("unit damping elements at each joint").
    """

    m1: float = 1.0  # kg
    m2: float = 1.0
    l1: float = 1.0  # m
    l2: float = 1.0
    lc1: float = 0.5  # m, centre of mass distance
    lc2: float = 0.5
    I1: float = 1.0 / 3.0  # kg m^2
    I2: float = 1.0 / 3.0
    g0: float = 10.0  # m/s^2
    damping: tuple = (1.0, 1.0)  # Nm s/rad
    n_dof: int = eqx.field(static=True, default=2)

    def _abd(self):
        a = self.I1 + self.I2 + self.m1 * self.lc1**2 + self.m2 * (self.l1**2 + self.lc2**2)
        b = self.m2 * self.l1 * self.lc2
        d = self.I2 + self.m2 * self.lc2**2
        return a, b, d

    def kinetic_energy(self, q, dq):
        return 0.5 * dq @ self.mass_matrix_closed_form(q) @ dq

    def potential_energy(self, q):
        k1 = (self.m1 * self.lc1 + self.m2 * self.l1) * self.g0
        k2 = self.m2 * self.lc2 * self.g0
        return k1 * (1.0 - jnp.cos(q[0])) + k2 * (1.0 - jnp.cos(q[0] + q[1]))

    def friction(self, dq):
        return jnp.asarray(self.damping, dtype=dq.dtype) * dq

    # --- hand-derived references (textbook form) ---
    def mass_matrix_closed_form(self, q):
        a, b, d = self._abd()
        c2 = jnp.cos(q[1])
        return jnp.array([[a + 2 * b * c2, d + b * c2], [d + b * c2, d]])

    def coriolis_closed_form(self, q, dq):
        _, b, _ = self._abd()
        h = b * jnp.sin(q[1])
        return jnp.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0 * dq[0]]])

    def gravity_closed_form(self, q):
        k1 = (self.m1 * self.lc1 + self.m2 * self.l1) * self.g0
        k2 = self.m2 * self.lc2 * self.g0
        s12 = jnp.sin(q[0] + q[1])
        return jnp.array([k1 * jnp.sin(q[0]) + k2 * s12, k2 * s12])

    def torque_closed_form(self, q, dq, ddq):
        return (
            self.mass_matrix_closed_form(q) @ ddq
            + self.coriolis_closed_form(q, dq) @ dq
            + self.gravity_closed_form(q)
            + self.friction(dq)
        )
