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

from ._model import LagrangianGP

__all__ = ["ObserverState", "ObserverOutput", "MomentumObserver", "adaptive_gain", "check_gain", "pin_to_cpu"]


class ObserverState(NamedTuple):
    t_prev: jax.Array
    """Time stamp of the previous accepted sample [s]."""
    p_prev: jax.Array
    """Generalized momentum p = M̂(q) dq at the previous accepted sample."""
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
    valid: jax.Array
    """False when the sample was rejected (NaN/inf, or a time stamp that does not increase):
    the state is then held and ``r`` repeats the last estimate (hold-and-flag)."""


def pin_to_cpu(cpu: int | None = None) -> int:
    """Pin every thread of this process - JAX's and XLA's worker threads included - to one CPU
    core, as a real-time observer loop is deployed (``taskset -c K`` does the same from the shell).

    On a small machine XLA otherwise hands independent parts of one observer step to another
    core and waits for it; measured on 2 cores: the Σ-adaptive PD-MO step of a D = 100 iiwa
    L-GP takes 492 µs median pinned against 737 µs unpinned (``benchmarks/observer_speed.py``).
    Batch work (fitting, ``observer.run`` over a log) is faster unpinned.

    Args:
        cpu: the core; default the last one this process may run on.

    Returns:
        The core used.

    Raises:
        ValueError: if the platform cannot set thread affinities (Linux only) or ``cpu`` is not
            one this process may use.
    """
    import os

    if not hasattr(os, "sched_setaffinity"):
        raise ValueError("pin_to_cpu needs Linux (os.sched_setaffinity); pin the process with your OS's tools instead.")
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[-1] if cpu is None else int(cpu)
    if cpu not in allowed:
        raise ValueError(f"cpu {cpu} is not available to this process; allowed: {allowed}.")
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), {cpu})
        except (ProcessLookupError, PermissionError):  # a thread that just ended
            pass
    return cpu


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
    K: jax.Array
    K1: jax.Array
    K2: jax.Array
    K3: jax.Array
    K_D: jax.Array | None
    adaptive: bool = eqx.field(static=True)
    measured_acceleration: bool = eqx.field(static=True, default=False)

    @classmethod
    def create(cls, model, *, observer: str = "mo", gain: str = "static", K=40.0,
               K1=20.0, K2=20.0, K3=20.0, K_D=20.0, acceleration: str = "estimate"):
        """Build an observer; defaults are the paper's Table II gains (static 40 I, K_{1,2,3} = K_D = 20 I).

        ``acceleration`` feeds Σ_τ(q, dq, ddq) of the adaptive gain: ``"estimate"`` (default,
        online) uses the observer's own estimate M̂⁻¹(τ_m + r − n̂); ``"measured"`` uses the
        filtered measured acceleration passed to :meth:`step`/:meth:`run` (offline logs; the
        gains of a whole log are then computed in one batch).
        """
        n = model.n_dof
        if acceleration not in ("estimate", "measured"):
            raise ValueError(f"acceleration must be 'estimate' or 'measured', got {acceleration!r}.")
        if observer not in ("mo", "pd-mo"):
            raise ValueError(f"observer must be 'mo' or 'pd-mo', got {observer!r}.")
        if gain not in ("static", "adaptive"):
            raise ValueError(f"gain must be 'static' or 'adaptive', got {gain!r}.")
        if gain == "adaptive" and not isinstance(model, LagrangianGP):
            raise ValueError("the adaptive gain needs a posterior covariance: use a fitted L-GP model.")
        mats = {k: jnp.asarray(check_gain(k, v, n)) for k, v in dict(K=K, K1=K1, K2=K2, K3=K3).items()}
        KD = jnp.asarray(check_gain("K_D", K_D, n)) if observer == "pd-mo" else None
        return cls(model=model, K_D=KD, adaptive=gain == "adaptive", measured_acceleration=acceleration == "measured", **mats)

    def _gain(self, q, dq, tau_m, r, M, n_hat, ddq_meas):
        if not self.adaptive:
            return self.K
        if self.measured_acceleration:
            ddq_hat = ddq_meas
        else:
            ddq_hat = jnp.linalg.solve(M, tau_m + r - n_hat)  # remark after eq. (33)
        Sigma = self.model._torque_cov1(q, dq, ddq_hat)[1]
        return adaptive_gain(Sigma, self.K1, self.K2, self.K3)

    def init(self, t0, q0, dq0) -> ObserverState:
        """Observer state at the first sample (r = 0, p̂ = p)."""
        p = self.model.observer_terms(q0, dq0)[1]
        z = jnp.zeros_like(q0)
        return ObserverState(t_prev=jnp.asarray(t0, dtype=q0.dtype), p_prev=p, r=z, s=z)

    def step(self, state: ObserverState, t, q, dq, tau_m, ddq=None, gain=None):
        """One sample: ``(state, t_k, q_k, dq_k, tau_m_k) -> (state, output)``, pure and jittable.

        ``ddq``: measured acceleration (only with ``acceleration="measured"``). ``gain``: a
        precomputed gain for this sample (used by :meth:`run`). A sample with NaN/inf or with
        ``t_k <= t_{k-1}`` is rejected: the state is held and ``output.valid`` is False.
        For online use, jit it once: ``step = jax.jit(lambda *a: observer.step(*a))``.
        """
        ok = jnp.isfinite(t) & jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(dq))
        if ddq is not None:
            ok = ok & jnp.all(jnp.isfinite(ddq))
        # evaluate the model on a safe sample, then select: keeps NaN out of the state
        q_, dq_ = (jnp.where(ok, a, jnp.zeros_like(a)) for a in (q, dq))
        ddq_ = None if ddq is None else jnp.where(ok, ddq, jnp.zeros_like(ddq))
        # the model terms (M̂, p, η̂, n̂); robots and L-GPs share mechanics.observer_terms
        M, p, eta, n_hat = self.model.observer_terms(q_, dq_)
        return self._update(state, t, tau_m, M, p, eta, n_hat, ok, q_, dq_, ddq_, gain)

    def _update(self, state, t, tau_m, M, p, eta, n_hat, ok, q, dq, ddq, gain):
        """The observer recursion given the model terms of the sample (cheap algebra)."""
        dt = t - state.t_prev
        ok = ok & jnp.isfinite(dt) & (dt > 0) & jnp.all(jnp.isfinite(tau_m))
        tau_ = jnp.where(ok, tau_m, jnp.zeros_like(tau_m))
        dt_ = jnp.where(ok, dt, 1.0)
        de = (p - state.p_prev) - dt_ * (tau_ - eta + state.r)  # increment of p − p̂
        K = self._gain(q, dq, tau_, state.r, M, n_hat, ddq) if gain is None else gain
        if self.K_D is None:
            s = state.s
            r = state.r + K @ de
        else:
            s = state.s + K @ de
            r = state.r + dt_ * s + self.K_D @ de
        ddq_hat = jnp.linalg.solve(M, tau_ + r - n_hat)
        new = ObserverState(t_prev=jnp.where(ok, t, state.t_prev), p_prev=p, r=r, s=s)
        new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, state)
        out = ObserverOutput(r=new.r, ddq=jnp.where(ok, ddq_hat, jnp.nan), gain=K, valid=ok)
        return new, out

    def gain_bounds(self) -> tuple[float, float]:
        """(k̲, k̄) of the proportional gain: Lemma 3's range (21) for the adaptive gain, the
        extreme eigenvalues of K for a static one (Theorem 1's ρ = Δ k̄/k̲)."""
        from .observer_theory import lemma3_bounds

        if self.adaptive:
            return lemma3_bounds(self.K1, self.K2, self.K3)
        ev = np.linalg.eigvalsh(np.asarray(self.K))
        return float(ev.min()), float(ev.max())

    def gains(self, q, dq, ddq):
        """Adaptive gains of a whole log from the measured accelerations, (T, n, n), batched."""
        cov = self.model.torque(q, dq, ddq).cov
        return jax.vmap(lambda S: adaptive_gain(S, self.K1, self.K2, self.K3))(jnp.asarray(cov))

    def run(self, t, q, dq, tau_m, ddq=None) -> ObserverOutput:
        """Process a whole log with ``lax.scan``: outputs (T, …); r = 0 at the first sample.

        Raises:
            ValueError: on shape mismatches, NaN/inf samples or time stamps that do not
                strictly increase (offline data are checked up front; use :meth:`step` for the
                streaming hold-and-flag behaviour).
        """
        n = self.model.n_dof
        arrs = {"q": q, "dq": dq, "tau_m": tau_m}
        if self.measured_acceleration:
            if ddq is None:
                raise ValueError("acceleration='measured' needs the measured ddq of the log.")
            arrs["ddq"] = ddq
        arrs = {k: np.asarray(v, dtype=np.float64) for k, v in arrs.items()}
        t = np.asarray(t, dtype=np.float64)
        T = len(t)
        for k, v in arrs.items():
            if v.shape != (T, n):
                raise ValueError(f"{k} must have shape (T, n) = ({T}, {n}) to match t; got {v.shape}.")
            if not np.all(np.isfinite(v)):
                row = int(np.argwhere(~np.isfinite(v))[0, 0])
                raise ValueError(f"{k} contains NaN or inf (first at row {row}); remove or interpolate it first.")
        if t.ndim != 1 or T < 2:
            raise ValueError(f"t must be a 1-D array of at least 2 time stamps, got shape {t.shape}.")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            raise ValueError(f"time stamps must strictly increase; t[{bad[0] + 1}] = {t[bad[0] + 1]} <= t[{bad[0]}] = {t[bad[0]]}.")
        if self.adaptive and self.measured_acceleration:
            K_all = self.gains(arrs["q"], arrs["dq"], arrs["ddq"])
        else:
            K_all = None
        q_, dq_, tau_ = (jnp.asarray(arrs[k]) for k in ("q", "dq", "tau_m"))
        terms = _batch_terms(self, q_, dq_)  # state-independent model terms, batched
        return _scan(self, jnp.asarray(t), q_, dq_, tau_, K_all, *terms)


def _batch_terms(obs, q, dq, chunk: int = 256):
    """M̂, p, η̂, n̂ of a whole log in padded chunks (they do not depend on the observer state)."""
    T = q.shape[0]
    pad = (-T) % chunk
    qp = jnp.concatenate([q, jnp.repeat(q[-1:], pad, axis=0)]) if pad else q
    dqp = jnp.concatenate([dq, jnp.repeat(dq[-1:], pad, axis=0)]) if pad else dq
    outs = [_terms_batched(obs, qp[i : i + chunk], dqp[i : i + chunk]) for i in range(0, T + pad, chunk)]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs)[:T], *outs)


@eqx.filter_jit
def _terms_batched(obs, q, dq):
    return jax.vmap(obs.model.observer_terms)(q, dq)


@eqx.filter_jit
def _scan(obs, t, q, dq, tau_m, K_all, M, p, eta, n_hat):
    n = q.shape[1]
    state = ObserverState(t_prev=t[0], p_prev=p[0], r=jnp.zeros(n), s=jnp.zeros(n))
    ok = jnp.array(True)

    def body(st, x):
        tk, qk, dqk, tmk, Mk, pk, ek, nk = x[:8]
        Kk = x[8] if len(x) == 9 else None
        return obs._update(st, tk, tmk, Mk, pk, ek, nk, ok, qk, dqk, None, Kk)

    xs = (t[1:], q[1:], dq[1:], tau_m[1:], M[1:], p[1:], eta[1:], n_hat[1:]) + (() if K_all is None else (K_all[1:],))
    _, out = jax.lax.scan(body, state, xs)
    K0 = obs._gain(q[0], dq[0], tau_m[0], jnp.zeros(n), M[0], n_hat[0], None) if K_all is None else K_all[0]
    first = ObserverOutput(r=jnp.zeros(n), ddq=jnp.linalg.solve(M[0], tau_m[0] - n_hat[0]), gain=K0, valid=jnp.array(True))
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, out)
