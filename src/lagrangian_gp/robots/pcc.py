# SPDX-License-Identifier: MIT
r"""The piecewise-constant-curvature (PCC) planar soft arm (Della Santina, Katzschmann, Bicchi,
Rus, "Model-based dynamic feedback control of a planar soft robot", IJRR 2020), as a robot model.

Segment n (length L_n, mass μ_n at the chord midpoint, rotational inertia I_n) with bending angle
q_n: :math:`p_n = \mathrm{tip}_{n-1} + L_n\frac{\sin(q_n/2)}{q_n}[\cos,\sin](\theta_{n-1} + q_n/2)`,
:math:`\omega_n = \dot\theta_{n-1} + \dot q_n/2`; T = ½Σ(μ‖ṗ‖² + I ω²), gravity
U = −gΣμ p_x (gravity along +x: at q = 0 the arm hangs along gravity), springs ½Σk q², dampers
d q̇. M, C, g come from autodiff (:class:`~lagrangian_gp.robots.AbstractRobot`); sin(q/2)/q is
evaluated by its Taylor series near 0 (:func:`_half_sinc`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .base import AbstractRobot

__all__ = ["PCCSoftArm", "pcc_regressor_fit"]


def _half_sinc(q):
    """sin(q/2)/q, accurate with all its derivatives near 0.

    ``jnp.sinc``'s derivatives lose all precision for tiny nonzero arguments (the quotient rule
    cancels, and the forward dynamics become wrong or NaN), so |q| < 1e-2 uses the Taylor series ½ − q²/48 + q⁴/3840 − q⁶/645120 (error < 1e-17),
    and the exact quotient is evaluated at a safe argument elsewhere (the double-where trick).
    """
    small = jnp.abs(q) < 1e-2
    q_safe = jnp.where(small, 1.0, q)
    q2 = q * q
    series = 0.5 - q2 / 48.0 + q2 * q2 / 3840.0 - q2 * q2 * q2 / 645120.0
    return jnp.where(small, series, jnp.sin(q_safe / 2) / q_safe)


class PCCSoftArm(AbstractRobot):
    """Piecewise-constant-curvature planar soft arm (Della Santina et al.), single sample."""

    mass: jax.Array  # μ_n (n,)
    length: jax.Array  # L_n (n,)
    inertia: jax.Array  # I_n (n,)
    stiffness: jax.Array  # k_n (n,)
    damping: jax.Array  # d_n (n,)
    gravity_acc: float
    n_dof: int = eqx.field(static=True)

    def __init__(self, mass=0.25, length=0.25, inertia=None, stiffness=0.4, damping=0.04, gravity_acc=9.81, n_dof=4):
        f = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=jnp.result_type(float)), (n_dof,))  # noqa: E731
        self.n_dof = int(n_dof)
        self.mass, self.length = f(mass), f(length)
        self.inertia = f(self.mass * self.length**2 / 12 if inertia is None else inertia)
        self.stiffness, self.damping = f(stiffness), f(damping)
        self.gravity_acc = float(gravity_acc)

    def _points(self, q):
        th_prev = jnp.concatenate([jnp.zeros(1, dtype=q.dtype), jnp.cumsum(q)[:-1]])
        half = self.length * _half_sinc(q)  # half chord
        ang = th_prev + q / 2
        d = jnp.stack([jnp.cos(ang), jnp.sin(ang)], axis=-1) * half[:, None]
        tips = jnp.cumsum(2 * d, axis=0)
        tip_prev = jnp.concatenate([jnp.zeros((1, 2), dtype=q.dtype), tips[:-1]])
        return tip_prev + d, th_prev

    def kinetic_energy(self, q, dq):
        (p, _), (dp, dth_prev) = jax.jvp(self._points, (q,), (dq,))
        omega = dth_prev + dq / 2
        return 0.5 * jnp.sum(self.mass * jnp.sum(dp * dp, axis=-1) + self.inertia * omega**2)

    def potential_energy(self, q):
        p, _ = self._points(q)
        return -self.gravity_acc * jnp.sum(self.mass * p[:, 0]) + 0.5 * jnp.sum(self.stiffness * q**2)

    def friction(self, dq):
        return self.damping * dq

    def tip_curve(self, q, n_per_segment: int = 10):
        """Backbone points (n·n_per_segment + 1, 2) of the constant-curvature arcs [m]."""
        pts = [jnp.zeros(2)]
        th, base = 0.0, jnp.zeros(2)
        for i in range(self.n_dof):
            s = jnp.linspace(0, 1, n_per_segment + 1)[1:]
            qs = q[i] * s
            chord = self.length[i] * s * _half_sinc(qs) * 2
            ang = th + qs / 2
            seg = base[None, :] + chord[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], axis=-1)
            pts.append(seg)
            base, th = seg[-1], th + q[i]
        return jnp.concatenate([pts[0][None], *pts[1:]])


def pcc_regressor_fit(q, dq, ddq, tau, *, length=0.25, gravity_acc=9.81):
    """Least squares for θ = (μ, I, k, d) per segment (L fixed) on the PCC model, θ ≥ 0.

    τ is linear in θ, so column j of the regressor is τ(q, q̇, q̈; θ = e_j). Returns the fitted
    :class:`PCCSoftArm` and the RMS residual.
    """
    from scipy.optimize import nnls

    q, dq, ddq, tau = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, dq, ddq, tau))
    D, n = q.shape
    cols = []
    for j in range(4 * n):
        th = np.zeros(4 * n)
        th[j] = 1.0
        arm = PCCSoftArm(mass=th[:n], inertia=th[n : 2 * n], stiffness=th[2 * n : 3 * n], damping=th[3 * n :],
                         length=length, gravity_acc=gravity_acc, n_dof=n)
        cols.append(np.asarray(jax.vmap(arm.torque)(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq))).reshape(-1))
    Y = np.stack(cols, axis=1)
    theta, rnorm = nnls(Y, tau.reshape(-1))
    arm = PCCSoftArm(mass=theta[:n], inertia=theta[n : 2 * n], stiffness=theta[2 * n : 3 * n], damping=theta[3 * n :],
                     length=length, gravity_acc=gravity_acc, n_dof=n)
    return arm, float(rnorm / np.sqrt(tau.size))

