# SPDX-License-Identifier: MIT
r"""Discrete-time momentum observers: classical MO, L-GP-MO (Thm 1), L-GP-PD-MO (Thm 2).

Continuous time (paper eqs. 22-23, 34, in the consistent form of REFERENCES §3):

.. math:: p = \hat M(q)\dot q,\qquad \hat\eta = \hat g - \hat C^\top\dot q + \hat\tau_f,\qquad
          \dot{\hat p} = \tau_m - \hat\eta + r

* MO:    :math:`\dot r = K_O(\Sigma)\,(\dot p - \dot{\hat p})`
* PD-MO: :math:`\dot s = K_P(\Sigma)\,(\dot p - \dot{\hat p})`,
  :math:`\dot r = s + K_D(\dot p - \dot{\hat p})`

Discretisation (**incremental form**, exact for gains that change from step to step): with the
increment of :math:`p - \hat p` over one sample,
:math:`\Delta e_k = (p_k - p_{k-1}) - T_s(\tau_{m,k} - \hat\eta_k + r_{k-1})`,

* MO:    :math:`r_k = r_{k-1} + K_k\,\Delta e_k`
* PD-MO: :math:`s_k = s_{k-1} + K_{P,k}\Delta e_k`, :math:`r_k = r_{k-1} + T_s s_k + K_D\Delta e_k`

For an exact model and constant :math:`\tau_{ext}` the MO error obeys
:math:`e_k = (I - T_sK)e_{k-1}`. Covariance-adaptive gain (eq. 20):
:math:`K(\Sigma) = K_3(K_2 + \Sigma_\tau(x))^{-1}K_3 + K_1`, with :math:`\Sigma_\tau` at the current
state and the acceleration estimate :math:`\hat{\ddot q} = \hat M^{-1}(\tau_m + r - \hat n)`
(remark after eq. 33; the default, usable online). This module holds the observer core; the
theory helpers and experiments of the observer issue build on it.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["ObserverState", "ObserverOutput", "MomentumObserver", "adaptive_gain", "check_gain"]


class ObserverState(NamedTuple):
    p_prev: jax.Array
    """Generalized momentum p = M̂(q) dq at the previous sample."""
    r: jax.Array
    """Residual (external-torque estimate) r_{k-1}."""
    s: jax.Array
    """PD integrator state s_{k-1} (zero for the MO)."""


class ObserverOutput(NamedTuple):
    r: jax.Array
    """External-torque estimate r_k [Nm]."""
    ddq: jax.Array
    """Acceleration estimate M̂⁻¹(τ_m + r_k − n̂) [rad/s²]."""
    gain: jax.Array
    """The (proportional) gain used at this step, (n, n)."""


def check_gain(name: str, K, n: int) -> np.ndarray:
    """A gain matrix: scalar (times I), (n,) diagonal or (n, n) symmetric positive definite."""
    K = np.asarray(K, dtype=np.float64)
    if K.ndim == 0:
        K = float(K) * np.eye(n)
    elif K.ndim == 1:
        if K.shape != (n,):
            raise ValueError(f"{name} as a diagonal needs {n} entries, got shape {K.shape}.")
        K = np.diag(K)
    if K.shape != (n, n):
        raise ValueError(f"{name} must be a scalar, (n,) or (n, n) = ({n}, {n}); got {K.shape}.")
    if not np.all(np.isfinite(K)) or not np.allclose(K, K.T):
        raise ValueError(f"{name} must be a finite symmetric matrix, got {K.tolist()}.")
    ev = np.linalg.eigvalsh(K)
    if ev.min() <= 0:
        raise ValueError(f"{name} must be positive definite; its smallest eigenvalue is {ev.min():.3g}.")
    return K


def adaptive_gain(Sigma, K1, K2, K3):
    """K(Σ) = K3 (K2 + Σ)⁻¹ K3 + K1 (eq. 20); eigenvalues in (k̲1, k̄3²/k̲2 + k̄1) (Lemma 3)."""
    return K3 @ jnp.linalg.solve(K2 + Sigma, K3) + K1


class MomentumObserver(eqx.Module):
    r"""A momentum observer on a dynamics model; MO or PD-MO, static or Σ-adaptive gain.

    Args (keyword-only, see :meth:`create`):
        model: a robot (:class:`~lagrangian_gp.robots.AbstractRobot`) or a fitted
            :class:`~lagrangian_gp.LagrangianGP` (posterior means; the covariance for ``adaptive``).
        dt: sample time Ts [s].
        K: static gain (K_O for the MO, K_P for the PD-MO).
        K1, K2, K3: adaptive-gain matrices of eq. (20) (used when ``adaptive``).
        K_D: derivative gain of the PD-MO, or ``None`` for the MO.
    """

    model: object
    dt: float
    K: jax.Array
    K1: jax.Array
    K2: jax.Array
    K3: jax.Array
    K_D: jax.Array | None
    adaptive: bool = eqx.field(static=True)

    @classmethod
    def create(cls, model, *, dt: float, observer: str = "mo", gain: str = "static", K=40.0,
               K1=20.0, K2=20.0, K3=20.0, K_D=20.0):
        """Build an observer; defaults are the paper's Table II gains (static 40 I, K_{1,2,3} = K_D = 20 I)."""
        n = model.n_dof
        if observer not in ("mo", "pd-mo"):
            raise ValueError(f"observer must be 'mo' or 'pd-mo', got {observer!r}.")
        if gain not in ("static", "adaptive"):
            raise ValueError(f"gain must be 'static' or 'adaptive', got {gain!r}.")
        if gain == "adaptive" and not hasattr(model, "_torque1"):
            raise ValueError("the adaptive gain needs a posterior covariance: use a fitted L-GP model.")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive sample time in seconds, got {dt!r}.")
        mats = {k: jnp.asarray(check_gain(k, v, n)) for k, v in dict(K=K, K1=K1, K2=K2, K3=K3).items()}
        KD = jnp.asarray(check_gain("K_D", K_D, n)) if observer == "pd-mo" else None
        return cls(model=model, dt=float(dt), K_D=KD, adaptive=gain == "adaptive", **mats)

    # --- the model's terms, single sample ---
    def _terms(self, q, dq):
        m = self.model
        if hasattr(m, "_mass1"):
            M, C, g, f = m._mass1(q), m._coriolis1(q, dq), m._gravity1(q), m._friction1(dq)
            e = m._additive_cov1(q, dq)[0] if m.cfg.periodic_joints else jnp.zeros_like(q)
        else:
            M, C, g, f = m.mass_matrix(q), m.coriolis_matrix(q, dq), m.gravity(q), m.friction(dq)
            e = jnp.zeros_like(q)
        return M, C, g + f + e

    def _gain(self, q, dq, tau_m, r, M, n_hat):
        if not self.adaptive:
            return self.K
        ddq_hat = jnp.linalg.solve(M, tau_m + r - n_hat)  # remark after eq. (33)
        Sigma = self.model._torque1(q, dq, ddq_hat)[1]
        return adaptive_gain(Sigma, self.K1, self.K2, self.K3)

    def first_output(self, q0, dq0, tau_m0) -> ObserverOutput:
        """The output at the first sample (r = 0), for logs processed from their start."""
        M, C, rest = self._terms(q0, dq0)
        n_hat = C @ dq0 + rest
        z = jnp.zeros_like(q0)
        K = self._gain(q0, dq0, tau_m0, z, M, n_hat)
        return ObserverOutput(r=z, ddq=jnp.linalg.solve(M, tau_m0 - n_hat), gain=K)

    def init(self, q0, dq0) -> ObserverState:
        """Observer state at the first sample (r = 0, p̂ = p)."""
        M, _, _ = self._terms(q0, dq0)
        z = jnp.zeros_like(q0)
        return ObserverState(p_prev=M @ dq0, r=z, s=z)

    def step(self, state: ObserverState, q, dq, tau_m):
        """One sample: ``(state, q_k, dq_k, tau_m_k) -> (state, output)``."""
        M, C, rest = self._terms(q, dq)
        p = M @ dq
        eta = rest - C.T @ dq  # η̂ = ĝ − Ĉᵀdq + τ̂_f (+ ê), eq. (22) corrected
        de = (p - state.p_prev) - self.dt * (tau_m - eta + state.r)
        n_hat = C @ dq + rest
        K = self._gain(q, dq, tau_m, state.r, M, n_hat)
        if self.K_D is None:
            s = state.s
            r = state.r + K @ de
        else:
            s = state.s + K @ de
            r = state.r + self.dt * s + self.K_D @ de
        ddq = jnp.linalg.solve(M, tau_m + r - n_hat)
        return ObserverState(p_prev=p, r=r, s=s), ObserverOutput(r=r, ddq=ddq, gain=K)

    def run(self, q, dq, tau_m) -> ObserverOutput:
        """Process a whole log (T, n) with ``lax.scan``; outputs (T, …), r_0 = 0 at the first sample."""
        q, dq, tau_m = (jnp.asarray(np.asarray(a, dtype=np.float64)) for a in (q, dq, tau_m))
        if not (q.shape == dq.shape == tau_m.shape and q.ndim == 2 and q.shape[1] == self.model.n_dof):
            raise ValueError(
                f"q, dq, tau_m must all have shape (T, {self.model.n_dof}); got {q.shape}, {dq.shape}, {tau_m.shape}."
            )
        if not bool(jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(dq)) & jnp.all(jnp.isfinite(tau_m))):
            raise ValueError("the log contains NaN or inf samples; remove or interpolate them before observing.")
        return _run(self, q, dq, tau_m)


@eqx.filter_jit
def _run(obs, q, dq, tau_m):
    state = obs.init(q[0], dq[0])

    def body(st, x):
        return obs.step(st, *x)

    _, out = jax.lax.scan(body, state, (q[1:], dq[1:], tau_m[1:]))
    first = obs.first_output(q[0], dq[0], tau_m[0])
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, out)
