# SPDX-License-Identifier: MIT
r"""Excitation trajectories for identification: finite Fourier series (Swevers et al. 1997).

Per joint j, with base pulsation :math:`\omega_f = 2\pi/T_{period}` and L harmonics,

.. math:: q_j(t) = q_{0,j} + \sum_{l=1}^{L} \frac{a_{jl}}{\omega_f l}\sin(\omega_f l t)
                 - \frac{b_{jl}}{\omega_f l}\cos(\omega_f l t),

periodic, band-limited to :math:`L\omega_f`, and analytic in q̇ and q̈.
:func:`design_excitation` draws candidate coefficients, scales each to the joint, velocity and
torque limits (with a margin) and keeps the candidate whose stacked identification regressor
(base columns plus viscous and Coulomb friction columns, column-normalised) has the smallest
condition number.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..robots.pinocchio_robot import base_parameter_columns

__all__ = ["FourierTrajectory", "design_excitation", "base_columns"]


@dataclasses.dataclass(frozen=True)
class FourierTrajectory:
    """q(t) of a finite Fourier series; ``a``, ``b``: (n, L) [rad/s]; ``q0``: (n,) [rad]."""

    q0: np.ndarray
    a: np.ndarray
    b: np.ndarray
    period: float

    @property
    def omega(self) -> float:
        return 2 * np.pi / self.period

    def evaluate(self, t):
        """(q, dq, ddq), each (T, n), at the time stamps ``t`` (T,)."""
        t = np.asarray(t, dtype=np.float64)[:, None, None]
        L = self.a.shape[1]
        wl = self.omega * np.arange(1, L + 1)[None, None, :]
        s, c = np.sin(wl * t), np.cos(wl * t)
        a, b = self.a[None], self.b[None]
        q = self.q0[None] + np.sum(a / wl * s - b / wl * c, axis=-1)
        dq = np.sum(a * c + b * s, axis=-1)
        ddq = np.sum(-a * wl * s + b * wl * c, axis=-1)
        return q, dq, ddq

    def to_dict(self) -> dict:
        return {"q0": self.q0.tolist(), "a": self.a.tolist(), "b": self.b.tolist(), "period_s": self.period}


def base_columns(robot, rng, n_samples: int = 200, tol: float = 1e-8):
    """Indices of a set of base-parameter columns of ``robot.regressor`` (QR with pivoting on
    random states); their number is the number of identifiable (base) inertial parameters."""
    n = robot.n_dof
    q = rng.uniform(-np.pi, np.pi, (n_samples, n))
    dq = rng.uniform(-2, 2, (n_samples, n))
    ddq = rng.uniform(-5, 5, (n_samples, n))
    return base_parameter_columns(robot.regressor(q, dq, ddq).reshape(n_samples * n, -1), tol)


def _conditioning(robot, cols, q, dq, ddq):
    n = robot.n_dof
    Y = robot.regressor(q, dq, ddq)[:, :, cols]  # (S, n, p)
    S = len(q)
    F = np.zeros((S, n, 2 * n))
    F[:, np.arange(n), np.arange(n)] = dq
    F[:, np.arange(n), n + np.arange(n)] = np.sign(dq)
    A = np.concatenate([Y, F], axis=2).reshape(S * n, -1)
    A = A / np.maximum(np.linalg.norm(A, axis=0), 1e-300)
    return float(np.linalg.cond(A))


def design_excitation(
    robot,
    *,
    period: float,
    position_limit,
    velocity_limit,
    effort_limit,
    harmonics: int = 5,
    candidates: int = 24,
    margin: float = 0.75,
    seed: int = 0,
    n_check: int = 200,
) -> tuple[FourierTrajectory, dict]:
    """Choose a Fourier excitation within limits for a well-conditioned regressor.

    Args:
        robot: a :class:`~lagrangian_gp.robots.PinocchioRobot` (regressor and torque; the
            vendor model, since the true one is unknown before identification).
        period: the series' period [s] (the trajectory repeats after it).
        position_limit, velocity_limit, effort_limit: (n,) symmetric limits.
        margin: the fraction of each limit the trajectory may use.
        candidates: number of random candidates; the best-conditioned one is returned.

    Returns:
        ``(trajectory, info)`` with the condition number, the base-parameter count and the
        fraction of each limit used.
    """
    rng = np.random.default_rng(seed)
    n = robot.n_dof
    plim, vlim, elim = (np.asarray(x, dtype=np.float64) for x in (position_limit, velocity_limit, effort_limit))
    cols = base_columns(robot, rng)
    t = np.linspace(0.0, period, n_check, endpoint=False)
    t_dense = np.linspace(0.0, period, 1000 * harmonics, endpoint=False)  # 1000 points per fastest cycle
    best, best_cond, best_info = None, np.inf, None
    for _ in range(candidates):
        q0 = rng.uniform(-0.3, 0.3, n) * plim
        a = rng.standard_normal((n, harmonics))
        b = rng.standard_normal((n, harmonics))
        traj = FourierTrajectory(q0, a, b, period)
        qd, dqd, _ = traj.evaluate(t_dense)
        # one scale per joint: position and velocity within the margin (checked on a dense grid)
        sp = margin * (plim - np.abs(q0)) / np.max(np.abs(qd - q0), axis=0)
        sv = margin * vlim / np.max(np.abs(dqd), axis=0)
        s = np.minimum(sp, sv)
        traj = FourierTrajectory(q0, a * s[:, None], b * s[:, None], period)
        q, dq, ddq = traj.evaluate(t)
        tau = robot.torque(q, dq, ddq)
        st = np.max(np.abs(tau) / (margin * elim))
        if st > 1.0:  # slow the whole motion down in time-scale-free form: shrink amplitudes
            traj = FourierTrajectory(q0, traj.a / st, traj.b / st, period)
            q, dq, ddq = traj.evaluate(t)
            tau = robot.torque(q, dq, ddq)
        cond = _conditioning(robot, cols, q, dq, ddq)
        if cond < best_cond:
            best, best_cond = traj, cond
            best_info = {
                "condition_number": cond,
                "base_parameters": int(len(cols)),
                "position_use_max": float(np.max(np.abs(best.evaluate(t_dense)[0]) / plim)),
                "velocity_use_max": float(np.max(np.abs(best.evaluate(t_dense)[1]) / vlim)),
                "effort_use_max": float(np.max(np.abs(tau) / elim)),
            }
    best_info["candidates"] = candidates
    return best, best_info
