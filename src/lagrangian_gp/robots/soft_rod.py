# SPDX-License-Identifier: MIT
r"""The planar soft robot of the paper (Sec. V-A): an FEM rod as ground truth and the
piecewise-constant-curvature (PCC) model of Della Santina et al. (REFERENCES §5).

**FEM rod** (:class:`FEMRod`): a planar serial chain of N_FEM = 100 rigid links discretising a
rod of unit mass and length (link i: length l = 1/N, mass 1/N, COM at l/2, I_zz = m l²/12),
gravity 9.81 m/s² along +x (at q = 0 the rod hangs along gravity), joint torques
τ_i = −k q_i − d q̇_i + a with k = 10 Nm/rad, d = 1 Nm s/rad and the same step a on every
element. The chain is a pinocchio model (ABA for q̈, ``computeABADerivatives`` for the exact
Jacobian), integrated by scipy's stiff ``Radau`` solver: the last link's joint has
ω = √(k/(m l²/3)) ≈ 5.5·10³ rad/s, far too stiff for an explicit step.

**CC coordinates**: 4 segments of 25 elements; a segment's bending angle is the sum of its
element angles (likewise rates and accelerations). The generalised torque on a CC coordinate
is a (virtual work Σ_i a δq_i = Σ_n a δq_n).

**PCC model** (:class:`PCCSoftArm`): segment n (length L_n, mass μ_n at the chord midpoint,
rotational inertia I_n) with bending angle q_n,
:math:`p_n = \mathrm{tip}_{n-1} + L_n\frac{\sin(q_n/2)}{q_n}[\cos,\sin](\theta_{n-1} + q_n/2)`,
:math:`\omega_n = \dot\theta_{n-1} + \dot q_n/2`; T = ½Σ(μ‖ṗ‖² + I ω²), gravity
U = −gΣμ p_x, springs ½Σk q², dampers d q̇. M, C, g come from autodiff
(:class:`~lagrangian_gp.robots.AbstractRobot`); sin(q/2)/q is evaluated by its Taylor series
near 0 (:func:`_half_sinc`).
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .base import AbstractRobot

__all__ = ["FEMRod", "PCCSoftArm", "cc_coordinates", "pcc_regressor_fit"]


@dataclasses.dataclass(frozen=True)
class FEMRod:
    """The FEM rod ground truth; see the module docstring. ``n_links`` = N_FEM."""

    n_links: int = 100
    stiffness: float = 10.0
    damping: float = 1.0
    gravity: float = 9.81
    mass: float = 1.0
    length: float = 1.0

    def pinocchio_model(self):
        import pinocchio as pin

        N = self.n_links
        m, l = self.mass / N, self.length / N
        model = pin.Model()
        model.gravity.linear = np.array([self.gravity, 0.0, 0.0])
        parent = 0
        inertia = pin.Inertia(m, np.array([l / 2, 0.0, 0.0]), np.diag([1e-12, m * l**2 / 12, m * l**2 / 12]))
        for i in range(N):
            placement = pin.SE3(np.eye(3), np.array([l if i else 0.0, 0.0, 0.0]))
            parent = model.addJoint(parent, pin.JointModelRZ(), placement, f"j{i}")
            model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
        return model

    def simulate(self, a: float, T: float = 4.0, n_out: int = 401, *, rtol: float = 1e-8, atol: float = 1e-10,
                 damping: float | None = None, q0=None, progress: bool = False) -> dict:
        """Step response from rest (or from ``q0``) under the torque a on every element.

        Returns:
            dict with ``t`` (n_out,), element ``q, dq, ddq`` (n_out, N), and the solver's
            ``nfev``, ``njev`` and wall time.
        """
        import pinocchio as pin
        from scipy.integrate import solve_ivp

        model = self.pinocchio_model()
        data = model.createData()
        N = self.n_links
        k, d = self.stiffness, self.damping if damping is None else damping

        def tau(q, v):
            return -k * q - d * v + a

        def rhs(_, x):
            q, v = x[:N], x[N:]
            return np.concatenate([v, pin.aba(model, data, q, v, tau(q, v))])

        def jac(_, x):
            q, v = x[:N], x[N:]
            pin.computeABADerivatives(model, data, q, v, tau(q, v))
            Minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
            J = np.zeros((2 * N, 2 * N))
            J[:N, N:] = np.eye(N)
            J[N:, :N] = np.asarray(data.ddq_dq) - k * Minv
            J[N:, N:] = np.asarray(data.ddq_dv) - d * Minv
            return J

        x0 = np.zeros(2 * N) if q0 is None else np.concatenate([np.asarray(q0, dtype=float), np.zeros(N)])
        t_eval = np.linspace(0.0, T, n_out)
        t0 = time.perf_counter()
        sol = solve_ivp(rhs, (0.0, T), x0, method="Radau", t_eval=t_eval, jac=jac, rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"FEM rod integration failed: {sol.message}")
        q, v = sol.y[:N].T, sol.y[N:].T
        ddq = np.stack([pin.aba(model, data, qi, vi, tau(qi, vi)) for qi, vi in zip(q, v)])
        wall = time.perf_counter() - t0
        if progress:
            print(f"  [soft] FEM rod a = {a:g} Nm: {T:g} s in {wall:.1f} s ({sol.nfev} rhs, {sol.njev} Jacobians)", flush=True)
        return {"t": sol.t, "q": q, "dq": v, "ddq": ddq, "nfev": int(sol.nfev), "njev": int(sol.njev), "wall_s": wall}

    def energy(self, q, dq) -> np.ndarray:
        """Kinetic + gravitational + spring energy (T,) [J] (pinocchio)."""
        import pinocchio as pin

        model = self.pinocchio_model()
        data = model.createData()
        out = []
        for qi, vi in zip(np.atleast_2d(q), np.atleast_2d(dq)):
            out.append(pin.computeKineticEnergy(model, data, qi, vi) + pin.computePotentialEnergy(model, data, qi) + 0.5 * self.stiffness * qi @ qi)
        return np.asarray(out)

    def gravity_torque(self, q) -> np.ndarray:
        import pinocchio as pin

        model = self.pinocchio_model()
        data = model.createData()
        return np.stack([np.asarray(pin.computeGeneralizedGravity(model, data, qi)) for qi in np.atleast_2d(q)])

    def backbone(self, q) -> np.ndarray:
        """Joint positions (T, N + 1, 2) of the element chain [m]."""
        q = np.atleast_2d(q)
        th = np.cumsum(q, axis=1)
        l = self.length / self.n_links
        steps = l * np.stack([np.cos(th), np.sin(th)], axis=-1)
        return np.concatenate([np.zeros((len(q), 1, 2)), np.cumsum(steps, axis=1)], axis=1)


def cc_coordinates(x, n_segments: int = 4) -> np.ndarray:
    """Sum the element angles (or rates, accelerations) of each segment: (T, N) -> (T, n_segments)."""
    x = np.atleast_2d(x)
    N = x.shape[1]
    if N % n_segments:
        raise ValueError(f"{N} elements do not split into {n_segments} equal segments")
    return x.reshape(len(x), n_segments, N // n_segments).sum(axis=2)


def _half_sinc(q):
    """sin(q/2)/q, accurate with all its derivatives near 0.

    ``jnp.sinc``'s derivatives lose all precision for tiny nonzero arguments (the quotient rule
    cancels: at q = 1e-20 the model's forward dynamics came out 5·10⁴ times too large, NaN below
    1e-150), so |q| < 1e-2 uses the Taylor series ½ − q²/48 + q⁴/3840 − q⁶/645120 (error < 1e-17),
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
