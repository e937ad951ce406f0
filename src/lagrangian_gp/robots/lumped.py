# SPDX-License-Identifier: MIT
r"""A lumped mechanical model for data without a robot description: what the L-GP's mean is when
there is no URDF (``docs/theory.md``, "A mean without a URDF").

.. math:: \tau = M_0\ddot q + \nabla V(q) + F_v\dot q + F_c\,\arctan(d_s\dot q)

with a constant inertia M₀ ≻ 0 (no Coriolis torque), a potential V that is a trigonometric
polynomial of the joint angles (per joint cos q_j, sin q_j; per pair j < k cos and sin of
q_j ± q_k: the terms a serial arm's gravity torque is made of, to second order), and viscous and
Coulomb friction with non-negative coefficients (dissipative). Every such model is a mechanical
system: positive kinetic energy, a conservative potential force, passive friction. It is fitted
to every sample of the logs by a convex program (:func:`fit_lumped`): least squares on the
torques, weighted per joint by the torque's spread, with M₀ ⪰ ε I and F_v, F_c ⪰ 0, the potential's
coefficients shrunk by a ridge chosen by blocked cross-validation on contiguous time blocks.
"""

from __future__ import annotations

import cvxpy as cp
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..errors import DataError, NumericalError
from .base import AbstractRobot

__all__ = ["LumpedArm", "LumpedFit", "fit_lumped", "potential_features"]

COULOMB_SHARPNESS = 100.0  # d_s [s/rad], as the L-GP's Coulomb GP (KernelConfig.coulomb_sharpness)
RIDGE_GRID = (1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)  # relative to the mean diagonal of the normal matrix
CV_BLOCKS = 5


def _pairs(n: int):
    return [(j, k) for j in range(n) for k in range(j + 1, n)]


def potential_features(q, xp=np):
    """The potential's features φ(q), (…, F): cos q_j, sin q_j, then for each pair j < k in turn
    cos(q_j + q_k), sin(q_j + q_k), cos(q_j − q_k), sin(q_j − q_k)."""
    n = q.shape[-1]
    cols = [xp.cos(q), xp.sin(q)]
    pairs = _pairs(n)
    if pairs:
        j, k = (np.array(a) for a in zip(*pairs))
        s, d = q[..., j] + q[..., k], q[..., j] - q[..., k]
        per_pair = xp.stack([xp.cos(s), xp.sin(s), xp.cos(d), xp.sin(d)], axis=-1)  # (…, P, 4): pair-major
        cols.append(per_pair.reshape(per_pair.shape[:-2] + (4 * len(pairs),)))
    return xp.concatenate(cols, axis=-1)


def _potential_jacobian(q):
    """∂φ/∂q, (T, F, n), of :func:`potential_features` (NumPy, for the regression)."""
    T, n = q.shape
    pairs = _pairs(n)
    F = 2 * n + 4 * len(pairs)
    J = np.zeros((T, F, n))
    idx = np.arange(n)
    J[:, idx, idx] = -np.sin(q)
    J[:, n + idx, idx] = np.cos(q)
    for p, (j, k) in enumerate(pairs):
        s, d = q[:, j] + q[:, k], q[:, j] - q[:, k]
        base = 2 * n + 4 * p
        for col, val, sign_k in ((0, -np.sin(s), 1.0), (1, np.cos(s), 1.0), (2, -np.sin(d), -1.0), (3, np.cos(d), -1.0)):
            J[:, base + col, j] = val
            J[:, base + col, k] = sign_k * val
    return J


class LumpedArm(AbstractRobot):
    """The lumped model of the module docstring (a storable prior mean)."""

    n_dof: int = eqx.field(static=True)
    inertia: jnp.ndarray
    potential: jnp.ndarray
    viscous: jnp.ndarray
    coulomb: jnp.ndarray
    coulomb_sharpness: float = COULOMB_SHARPNESS

    def kinetic_energy(self, q, dq):
        return 0.5 * dq @ (self.inertia @ dq)

    def potential_energy(self, q):
        return potential_features(q, jnp) @ self.potential

    def friction(self, dq):
        return self.viscous * dq + self.coulomb * jnp.arctan(self.coulomb_sharpness * dq)


def _design(q, dq, ddq):
    """The regressor A (T, n, P) of τ on θ = (vech M₀, potential coefficients, F_v, F_c)."""
    T, n = q.shape
    rows, cols = np.tril_indices(n)
    AM = np.zeros((T, n, len(rows)))
    for p, (i, j) in enumerate(zip(rows, cols)):  # τ_i += M_ij q̈_j, τ_j += M_ji q̈_i (symmetric)
        AM[:, i, p] += ddq[:, j]
        if i != j:
            AM[:, j, p] += ddq[:, i]
    AV = np.swapaxes(_potential_jacobian(q), 1, 2)  # (T, n, F): ∇V = Jᵀ c
    eye = np.eye(n)[None]
    Av = eye * dq[:, None, :]
    Ac = eye * np.arctan(COULOMB_SHARPNESS * dq)[:, None, :]
    return np.concatenate([AM, AV, Av, Ac], axis=2), len(rows), AV.shape[2]


class LumpedFit:
    """A fitted :class:`LumpedArm` with what the fit report says of it (the ``pcls`` prior's
    counterpart without a URDF): ``robot``, :meth:`torque_mean`, :meth:`summary`."""

    def __init__(self, robot: LumpedArm, info: dict):
        self.robot, self.info = robot, info

    @property
    def n_dof(self) -> int:
        return self.robot.n_dof

    def to_chain(self) -> LumpedArm:
        """The model as the L-GP's prior mean (the name the PC-LS prior's method has)."""
        return self.robot

    def torque_mean(self, q, dq, ddq):
        q, dq, ddq = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, dq, ddq))
        A, _, _ = _design(q, dq, ddq)
        return A @ self.info["theta"]

    def summary(self) -> dict:
        return {k: v for k, v in self.info.items() if k != "theta"}


def _weighted(A, tau):
    """Rows of every joint scaled by 1 / the joint's torque spread: a 0.1 Nm wrist counts as much
    as a 20 Nm shoulder."""
    w = 1.0 / np.maximum(np.std(tau, axis=0), 1e-6 * max(float(np.std(tau)), 1e-300))
    return (A * w[None, :, None]).reshape(-1, A.shape[2]), (tau * w[None, :]).reshape(-1)


def _ridge_penalty(P, nM, nV, lam_rel, G):
    """Diagonal ridge on the potential's coefficients, ``lam_rel`` times the normal matrix's mean diagonal."""
    d = np.zeros(P)
    d[nM : nM + nV] = lam_rel * float(np.mean(np.diag(G)))
    return d


def _cv_ridge(A, tau, nM, nV) -> tuple[float, dict]:
    """The ridge (of RIDGE_GRID) with the smallest blocked-CV error over CV_BLOCKS contiguous
    time blocks (unconstrained least squares: the choice only sets the potential's smoothness)."""
    T = A.shape[0]
    edges = np.linspace(0, T, CV_BLOCKS + 1).round().astype(int)
    errs = {}
    for lam in RIDGE_GRID:
        sse = 0.0
        for a, b in zip(edges[:-1], edges[1:]):
            keep = np.ones(T, bool)
            keep[a:b] = False
            Aw, yw = _weighted(A[keep], tau[keep])
            G = Aw.T @ Aw
            theta = np.linalg.solve(G + np.diag(_ridge_penalty(A.shape[2], nM, nV, lam, G)) + 1e-12 * np.trace(G) * np.eye(len(G)),
                                    Aw.T @ yw)
            At, yt = _weighted(A[a:b], tau[a:b])
            sse += float(np.sum((At @ theta - yt) ** 2))
        errs[lam] = sse
    best = min(errs, key=errs.get)
    return best, {str(k): v for k, v in errs.items()}


def fit_lumped(q, dq, ddq, tau) -> LumpedFit:
    """Fit a :class:`LumpedArm` to time-ordered samples (each (T, n)); see the module docstring.

    The inertia floor ε is a thousandth of the data's own inertia scale, RMS(τ)/RMS(q̈) per joint
    (its smallest): M₀ ⪰ ε I is then strictly positive definite without constraining a real arm.

    Raises:
        DataError: fewer samples than parameters, or a joint that never accelerates.
        NumericalError: the convex program did not solve.
    """
    q, dq, ddq, tau = (np.asarray(a, dtype=np.float64) for a in (q, dq, ddq, tau))
    T, n = q.shape
    A, nM, nV = _design(q, dq, ddq)
    P = A.shape[2]
    if T * n < 2 * P:
        raise DataError(f"the lumped model without a URDF has {P} parameters; the logs have {T} samples of {n} joints: "
                        f"give at least {int(np.ceil(2 * P / n))} samples")
    acc = np.sqrt(np.mean(ddq**2, axis=0))
    if np.any(acc <= 0):
        raise DataError(f"joint(s) {np.flatnonzero(acc <= 0) + 1} never accelerate in the logs: no inertia can be fitted")
    eps = 1e-3 * float(np.min(np.sqrt(np.mean(tau**2, axis=0)) / acc))
    lam, cv = _cv_ridge(A, tau, nM, nV)
    Aw, yw = _weighted(A, tau)
    Q, R = np.linalg.qr(Aw)
    z = Q.T @ yw
    G = R.T @ R
    ridge = np.sqrt(_ridge_penalty(P, nM, nV, lam, G))
    theta = cp.Variable(P)
    M = cp.Variable((n, n), symmetric=True)
    rows, cols = np.tril_indices(n)
    cons = [M >> eps * np.eye(n), theta[nM + nV :] >= 0]
    cons += [theta[p] == M[i, j] for p, (i, j) in enumerate(zip(rows, cols))]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(R @ theta - z) + cp.sum_squares(cp.multiply(ridge, theta))), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise NumericalError(f"the lumped model's convex program failed: {exc}") from None
    if theta.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
        raise NumericalError(f"the lumped model's convex program ended {prob.status!r}")
    th = np.asarray(theta.value, dtype=np.float64)
    Mv = np.zeros((n, n))
    Mv[rows, cols] = th[:nM]
    Mv = Mv + np.tril(Mv, -1).T
    fv, fc = np.maximum(th[nM + nV : nM + nV + n], 0.0), np.maximum(th[nM + nV + n :], 0.0)
    th = np.concatenate([th[:nM], th[nM : nM + nV], fv, fc])
    robot = LumpedArm(n_dof=n, inertia=jnp.asarray(Mv), potential=jnp.asarray(th[nM : nM + nV]), viscous=jnp.asarray(fv),
                      coulomb=jnp.asarray(fc))
    rms = float(np.sqrt(np.mean((A @ th - tau) ** 2)))
    info = {"method": "lumped", "n_parameters": int(P), "inertia_min_eig": float(np.linalg.eigvalsh(Mv).min()),
            "inertia_floor": eps, "ridge": lam, "ridge_cv_sse": cv, "rms_fit_Nm": rms, "viscous": fv.tolist(),
            "coulomb": fc.tolist(), "theta": th}
    return LumpedFit(robot, info)
