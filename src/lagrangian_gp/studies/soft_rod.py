# SPDX-License-Identifier: MIT
r"""The planar soft robot of the paper (Sec. V-A): an FEM rod as ground truth and its mapping to
the constant-curvature (CC) coordinates of the PCC model (Della Santina et al., IJRR 2020).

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

The PCC model itself is a robot model of the library: :class:`lagrangian_gp.robots.pcc.PCCSoftArm`.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

__all__ = ["FEMRod", "cc_coordinates"]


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


