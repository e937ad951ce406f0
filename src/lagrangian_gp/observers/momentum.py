# SPDX-License-Identifier: MIT
r"""Discrete-time momentum observers: the MO (classical and L-GP, Thm 1) and the PD-MO (Thm 2).

Continuous time (paper eqs. 22-23, 34, in their consistent form, ``docs/theory.md``,
"Observers"):

.. math:: p = \hat M(q)\dot q,\qquad \hat\eta = \hat g - \hat C^\top\dot q + \hat\tau_f,\qquad
          \dot{\hat p} = \tau_m - \hat\eta + r

* MO (:class:`MomentumObserver`):    :math:`\dot r = K_O(\Sigma)\,(\dot p - \dot{\hat p})`
* PD-MO (:class:`PDMomentumObserver`): :math:`\dot s = K_P(\Sigma)\,(\dot p - \dot{\hat p})`,
  :math:`\dot r = s + K_D(\dot p - \dot{\hat p})`

Discretisation (**incremental form**, exact for gains that change from step to step): with the
increment of :math:`p - \hat p` over one sample,
:math:`\Delta e_k = (p_k - p_{k-1}) - T_s(\tau_{m,k} - \hat\eta_k + r_{k-1})`,

* MO:    :math:`r_k = r_{k-1} + K_k\,\Delta e_k`
* PD-MO: :math:`s_k = s_{k-1} + K_{P,k}\Delta e_k`, :math:`r_k = r_{k-1} + T_s s_k + K_D\Delta e_k`

For an exact model and constant :math:`\tau_{ext}` the MO error obeys
:math:`e_k = (I - T_sK)e_{k-1}`. The gain is an object (:mod:`lagrangian_gp.observers.gains`):
static, or covariance-adaptive (eq. 20). Both observers run on any model with
``observer_terms(q, dq)``: a robot (:class:`~lagrangian_gp.robots.AbstractRobot`) or an L-GP
posterior; a fitted model of any kind is accepted through its ``observer_model()``.
"""


import abc
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import moved_keywords
from .._config import check_float64
from ..errors import DataError, OptionError
from ..options import DERIVATIVE_GAIN, STATIC_GAIN
from ..posterior.base import AbstractPosterior
from ..protocol import AbstractTorqueModel
from ..robots.base import AbstractRobot
from ..robots.presliding import PreslidingFriction
from ..robots.rigid_body import AbstractSerialChain
from .gains import AbstractGain, StaticGain, check_gain

__all__ = ["ObserverState", "PreslidingObserverState", "ObserverOutput", "AbstractMomentumObserver", "MomentumObserver",
           "PDMomentumObserver", "run_together", "load_friction_torque", "presliding_friction"]


def load_friction_torque(model, dq, tau_m):
    """μ|τ_m|σ(q̇), the Coulomb friction that grows with the torque the drive transmits, of the
    model's chain (its own, or an L-GP's prior chain; :func:`~lagrangian_gp.robots.rigid_body.with_load_friction`)
    at the measured torque τ_m, or None for a model without one (or whose μ is known to be zero):
    what η̂ and n̂ gain at a sample (the model terms take no torque input)."""
    robot = model.prior if isinstance(model, AbstractPosterior) else model
    return robot.load_friction_torque(dq, tau_m) if isinstance(robot, AbstractSerialChain) else None


def presliding_friction(model) -> PreslidingFriction | None:
    """The pre-sliding friction term of a model (a chain's own, an L-GP's prior chain's, or an
    identified model's; :class:`~lagrangian_gp.robots.presliding.PreslidingFriction`), or None: a
    friction with a history state, which the observers carry (:class:`PreslidingObserverState`)."""
    robot = model.prior if isinstance(model, AbstractPosterior) else model
    if isinstance(robot, (AbstractSerialChain, AbstractTorqueModel)):
        return getattr(robot, "presliding", None)
    return None


def acceleration_estimate(M, tau_m, r, n_hat):
    """The observer's acceleration estimate M̂⁻¹(τ_m + r − n̂) (the remark after eq. 33): what the
    covariance-adaptive gain evaluates Σ_τ at online, and ``ObserverOutput.ddq``."""
    return jnp.linalg.solve(M, tau_m + r - n_hat)


class ObserverState(NamedTuple):
    t_prev: jax.Array
    """Time stamp of the previous accepted sample [s]."""
    p_prev: jax.Array
    """Generalized momentum p = M̂(q) dq at the previous accepted sample."""
    r: jax.Array
    """Residual (external-torque estimate) r_{k-1}."""
    s: jax.Array
    """PD integrator state s_{k-1} (zero for the MO)."""


class PreslidingObserverState(NamedTuple):
    """The state of an observer on a model with the pre-sliding friction term: the
    :class:`ObserverState` fields and the term's history."""

    t_prev: jax.Array
    p_prev: jax.Array
    r: jax.Array
    s: jax.Array
    q_prev: jax.Array
    """Positions of the previous accepted sample [rad] (the state's next step is q − q_prev)."""
    h: jax.Array
    """Pre-sliding state h at the previous accepted sample (0 at the first sample)."""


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


def _observer_model(model):
    """The single-sample Lagrangian model of ``model`` (a fitted model's ``observer_model()``)."""
    if isinstance(model, AbstractTorqueModel):
        return model.observer_model()
    if isinstance(model, AbstractRobot):
        return model
    raise OptionError(f"a momentum observer needs a robot model or a fitted model with a mass matrix, got {type(model).__name__}.")


def _resolve_gain(gain, model, name="gain"):
    if not isinstance(gain, AbstractGain):
        raise OptionError(f"{name} must be a StaticGain or CovarianceAdaptiveGain, got {type(gain).__name__}.")
    if gain.needs_covariance and not isinstance(model, AbstractPosterior):
        raise OptionError(
            f"the covariance-adaptive gain needs a posterior covariance: use a fitted L-GP model, not a {type(model).__name__}."
        )
    return gain.for_joints(model.n_dof)


class AbstractMomentumObserver(eqx.Module):
    """A momentum observer on a model (see the module docstring): ``init`` / ``step`` for
    streaming use and ``run`` for a whole log. Subclasses define the form's recursion."""

    model: eqx.AbstractVar[object]
    gain: eqx.AbstractVar[AbstractGain]

    @abc.abstractmethod
    def integrate(self, state: ObserverState, K, de, dt):
        """The form's recursion: ``(r_k, s_k)`` from the previous state, the gain K and the
        momentum-error increment Δe_k over the step dt."""

    @property
    def n_dof(self) -> int:
        return self.model.n_dof

    def gain_bounds(self) -> tuple[float, float]:
        """(k̲, k̄) of the proportional gain: Lemma 3's range (21) for the adaptive gain, the
        extreme eigenvalues of K for a static one (Theorem 1's ρ = Δ k̄/k̲)."""
        return self.gain.bounds()

    def init(self, t0, q0, dq0) -> ObserverState:
        """Observer state at the first sample (r = 0, p̂ = p).

        Raises:
            DataError: for a time stamp or state that is not finite, or a wrong shape.
        """
        check_float64(f"{type(self).__name__}.init")
        n = self.n_dof
        q0, dq0 = (jnp.asarray(a) for a in (q0, dq0))
        if q0.shape != (n,) or dq0.shape != (n,):
            raise DataError(f"init: q0 and dq0 must have shape ({n},), got {q0.shape} and {dq0.shape}.")
        if not (np.ndim(t0) == 0 and np.isfinite(float(t0))):
            raise DataError(f"init: t0 must be a finite time stamp [s], got {t0!r}.")
        if not (bool(jnp.all(jnp.isfinite(q0))) and bool(jnp.all(jnp.isfinite(dq0)))):
            raise DataError("init: q0 and dq0 must be finite (the first sample defines the observer's momentum).")
        return self.initial_state(t0, q0, dq0)

    def initial_state(self, t0, q0, dq0) -> ObserverState:
        """:meth:`init` without its host checks (traceable: what an exported step starts from)."""
        q0 = jnp.asarray(q0)
        z = jnp.zeros_like(q0)
        state = ObserverState(t_prev=jnp.asarray(t0, dtype=q0.dtype), p_prev=self.model.observer_terms(q0, dq0)[1], r=z, s=z)
        if presliding_friction(self.model) is None:
            return state
        return PreslidingObserverState(*state, q_prev=q0, h=z)  # the history before the first sample is unknown: h = 0

    def step(self, state: ObserverState, t, q, dq, tau_m, ddq=None, gain=None, terms=None):
        """One sample: ``(state, t_k, q_k, dq_k, tau_m_k) -> (state, output)``, pure and jittable.

        ``ddq``: measured acceleration (only for a gain with ``measured_acceleration``). ``gain``:
        a precomputed gain for this sample (used by :meth:`run`). ``terms``: the model terms
        ``(M̂, p, η̂, n̂)`` of this sample as ``model.observer_terms`` returns them (at zeros for
        a non-finite q or dq), when the caller has computed them already (the contact detector).
        A sample with NaN/inf or with ``t_k <= t_{k-1}`` is rejected: the state is held and
        ``output.valid`` is False.
        For online use, jit it once: ``step = jax.jit(lambda *a: observer.step(*a))``.
        """
        ok, q_, dq_, ddq_ = self.checked_sample(t, q, dq, tau_m, ddq)
        # the model terms (M̂, p, η̂, n̂); robots and L-GPs share mechanics.observer_terms
        M, p, eta, n_hat = self.model.observer_terms(q_, dq_) if terms is None else terms
        history = self.presliding_step(state, q_)
        if history is None:
            return self._update(state, t, tau_m, M, p, eta, n_hat, ok, q_, dq_, ddq_, gain)
        h, tau_h = history
        new, out = self._update(ObserverState(*state[:4]), t, tau_m, M, p, eta + tau_h, n_hat + tau_h, ok, q_, dq_, ddq_, gain)
        keep = lambda a, b: jnp.where(out.valid, a, b)  # noqa: E731
        return PreslidingObserverState(*new, q_prev=keep(q_, state.q_prev), h=keep(h, state.h)), out

    def presliding_step(self, state, q):
        """``(h_k, F h_k)``: the pre-sliding state after the step to ``q`` and its friction, for a
        model with that term (:func:`presliding_friction`), else None. What :meth:`step` adds to
        η̂ and n̂ (and a detector to n̂ for its covariance)."""
        pre = presliding_friction(self.model)
        if pre is None:
            return None
        if not isinstance(state, PreslidingObserverState):
            raise OptionError("step: this model has the pre-sliding friction term, whose history the observer carries: start from "
                              "the observer's init(t0, q0, dq0) (a PreslidingObserverState), not from a state without it.")
        h = pre.step(state.h, state.q_prev, q)
        return h, pre.torque(h)

    def checked_sample(self, t, q, dq, tau_m, ddq=None):
        """The shape checks and the hold-and-flag rule of :meth:`step` for one sample:
        ``(ok, q, dq, ddq)`` with ``ok`` False for a non-finite t, q, dq or ddq, and those replaced
        by zeros so that the model is evaluated on a safe sample (NaN never reaches the state).

        Raises:
            DataError: a sample whose arrays do not have shape (n,), or a t that is not a scalar.
        """
        n = self.n_dof
        for name, a in (("q", q), ("dq", dq), ("tau_m", tau_m)) + ((("ddq", ddq),) if ddq is not None else ()):
            if jnp.shape(a) != (n,):
                raise DataError(f"step: {name} must have shape ({n},) (one sample of this {n}-joint model), got {jnp.shape(a)}.")
        if jnp.ndim(t) != 0:
            raise DataError(f"step: t must be a scalar time stamp, got shape {jnp.shape(t)}.")
        ok = jnp.isfinite(t) & jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(dq))
        if ddq is not None:
            ok = ok & jnp.all(jnp.isfinite(ddq))
        q_, dq_ = (jnp.where(ok, a, jnp.zeros_like(a)) for a in (q, dq))
        ddq_ = None if ddq is None else jnp.where(ok, ddq, jnp.zeros_like(ddq))
        return ok, q_, dq_, ddq_

    def _gain_at(self, q, dq, tau_m, r, M, n_hat, ddq_measured):
        if not self.gain.needs_covariance:
            return self.gain.matrix(self.model, q, dq, None, ddq_measured)
        return self.gain.matrix(self.model, q, dq, acceleration_estimate(M, tau_m, r, n_hat), ddq_measured)

    @staticmethod
    def accepted_sample(state, t, tau_m, ok):
        """The hold-and-flag rule of a step: ``(ok, τ_m or zeros, dt or 1)``."""
        dt = t - state.t_prev
        ok = ok & jnp.isfinite(dt) & (dt > 0) & jnp.all(jnp.isfinite(tau_m))
        return ok, jnp.where(ok, tau_m, jnp.zeros_like(tau_m)), jnp.where(ok, dt, 1.0)

    def _update(self, state, t, tau_m, M, p, eta, n_hat, ok, q, dq, ddq, gain):
        """The observer recursion given the model terms of the sample (cheap algebra)."""
        ok, tau_, dt_ = self.accepted_sample(state, t, tau_m, ok)
        lf = load_friction_torque(self.model, dq, tau_)
        if lf is not None:  # the drive's torque-dependent friction, at the measured torque
            eta, n_hat = eta + lf, n_hat + lf
        de = (p - state.p_prev) - dt_ * (tau_ - eta + state.r)  # increment of p − p̂
        K = self._gain_at(q, dq, tau_, state.r, M, n_hat, ddq) if gain is None else gain
        r, s = self.integrate(state, K, de, dt_)
        ddq_hat = acceleration_estimate(M, tau_, r, n_hat)
        new = ObserverState(t_prev=jnp.where(ok, t, state.t_prev), p_prev=p, r=r, s=s)
        new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, state)
        out = ObserverOutput(r=new.r, ddq=jnp.where(ok, ddq_hat, jnp.nan), gain=K, valid=ok)
        return new, out

    def log_terms(self, q, dq):
        """The model terms (M̂, p, η̂, n̂) of a whole log (each (T, …)), batched in chunks: they
        do not depend on the observer's state or gain, so observers on one model can share them
        (``run(..., terms=...)``)."""
        return _batch_terms(self, jnp.asarray(q, dtype=jnp.float64), jnp.asarray(dq, dtype=jnp.float64))

    def run(self, t, q, dq, tau_m, ddq=None, **shared) -> ObserverOutput:
        """Process a whole log with ``lax.scan``: outputs (T, …); r = 0 at the first sample.

        (The keywords ``gains`` and ``terms``, for sharing computations between observers, moved
        to :func:`lagrangian_gp.internal.run_observer`; here they still work, with a
        DeprecationWarning, for one release.)

        Raises:
            DataError: on shape mismatches, NaN/inf samples or time stamps that do not strictly
                increase (offline data are checked up front; use :meth:`step` for the streaming
                hold-and-flag behaviour).
        """
        moved_keywords(f"{type(self).__name__}.run", shared, ("gains", "terms"), "lagrangian_gp.internal.run_observer")
        return run_observer(self, t, q, dq, tau_m, ddq, **shared)

    def run_many(self, logs, **shared) -> list[ObserverOutput]:
        """:meth:`run` on several logs, the logs of equal length in one batched scan.

        ``logs``: a sequence of ``(t, q, dq, tau_m)`` or ``(t, q, dq, tau_m, ddq)`` tuples.
        Logs of the same length are stacked and scanned together (``vmap`` over the logs), so a
        gain evaluated at every step (the covariance-adaptive gain with the observer's own
        acceleration estimate: one posterior covariance per step, a memory-bound product with
        L⁻¹) reads the model once per step for all of them. Returns the outputs in the order of
        ``logs``, equal to :meth:`run` on each to rounding. (``gains`` and ``terms`` moved to
        :func:`lagrangian_gp.internal.run_observer_many`; deprecated here.)

        Raises:
            DataError: as :meth:`run`, naming the log.
        """
        moved_keywords(f"{type(self).__name__}.run_many", shared, ("gains", "terms"), "lagrangian_gp.internal.run_observer_many")
        return run_observer_many(self, logs, **shared)

    def _many_inputs(self, who, logs, gains=None, terms=None, *, with_ddq=True):
        """:meth:`_scan_inputs` of every log of ``logs`` (tuples ``(t, q, dq, tau_m[, ddq])``),
        with ``gains`` and ``terms`` None or one entry per log; errors name ``who`` and the log."""
        logs = list(logs)
        for name, extra in (("gains", gains), ("terms", terms)):
            if extra is not None and len(extra) != len(logs):
                raise DataError(f"{who}: {name} must have one entry per log ({len(logs)}); got {len(extra)}.")
        shapes = "a (t, q, dq, tau_m) or (t, q, dq, tau_m, ddq) tuple" if with_ddq else "a (t, q, dq, tau_m) tuple"
        inputs = []
        for i, log in enumerate(logs):
            if not isinstance(log, (tuple, list)) or len(log) not in ((4, 5) if with_ddq else (4,)):
                raise DataError(f"{who}: log {i} must be {shapes}.")
            t, q, dq, tau_m, *ddq = log
            try:
                inputs.append(self._scan_inputs(t, q, dq, tau_m, ddq[0] if ddq else None,
                                                None if gains is None else gains[i], None if terms is None else terms[i]))
            except DataError as exc:
                raise DataError(f"{who}: log {i}: {exc}") from None
        return inputs

    def _scan_inputs(self, t, q, dq, tau_m, ddq, gains, terms):
        """The checked arguments of the scan: (t, q, dq, τ_m, K_all or None, M̂, p, η̂, n̂)."""
        t, arrs = self._checked_log(t, q, dq, tau_m, ddq, needs_ddq=self.gain.needs_measured_acceleration and gains is None)
        T, n = len(t), self.n_dof
        if gains is not None:
            K_all = jnp.asarray(gains, dtype=jnp.float64)
            if K_all.shape != (T, n, n):
                raise DataError(f"gains must have shape (T, n, n) = ({T}, {n}, {n}) to match t; got {K_all.shape}.")
        else:
            K_all = self.gain.log_matrices(self.model, arrs["q"], arrs["dq"], arrs["ddq"]) if "ddq" in arrs else None
        q_, dq_, tau_ = (jnp.asarray(arrs[k]) for k in ("q", "dq", "tau_m"))
        if terms is None:
            terms = _batch_terms(self, q_, dq_)  # state-independent model terms, batched
        elif len(terms) != 4 or any(jnp.shape(a)[:1] != (T,) for a in terms):
            raise DataError(f"terms must be the 4 arrays of log_terms(q, dq) for this log's {T} samples.")
        return (jnp.asarray(t), q_, dq_, tau_, K_all, *_with_history(self.model, arrs["q"], terms))

    def _checked_log(self, t, q, dq, tau_m, ddq=None, *, needs_ddq=False):
        """The checks of :meth:`run`: ``(t (T,), {"q", "dq", "tau_m"[, "ddq"]: (T, n)})`` as float64."""
        n = self.n_dof
        arrs = {"q": q, "dq": dq, "tau_m": tau_m}
        if needs_ddq:
            if ddq is None:
                raise DataError("this gain uses the measured acceleration: pass the log's ddq to run().")
            arrs["ddq"] = ddq
        try:
            arrs = {k: np.asarray(v, dtype=np.float64) for k, v in arrs.items()}
            t = np.asarray(t, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise DataError(f"run: t, q, dq and tau_m must be numeric arrays ({exc}).") from None
        if t.ndim != 1 or len(t) < 2:
            raise DataError(f"t must be a 1-D array of at least 2 time stamps, got shape {t.shape}.")
        T = len(t)
        if not np.all(np.isfinite(t)):
            raise DataError(f"t contains NaN or inf (first at row {int(np.argwhere(~np.isfinite(t))[0, 0])}); every time stamp must be finite.")
        for k, v in arrs.items():
            if v.shape != (T, n):
                raise DataError(f"{k} must have shape (T, n) = ({T}, {n}) to match t; got {v.shape}.")
            if not np.all(np.isfinite(v)):
                row = int(np.argwhere(~np.isfinite(v))[0, 0])
                raise DataError(f"{k} contains NaN or inf (first at row {row}); remove or interpolate it first.")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            raise DataError(f"time stamps must strictly increase; t[{bad[0] + 1}] = {t[bad[0] + 1]} <= t[{bad[0]}] = {t[bad[0]]}.")
        return t, arrs

    def momentum_signal(self, t, q, dq, tau_m):
        r"""The signal the observer filters, d_k = (p_k − p_{k−1})/T_s − (τ_m,k − η̂_k), (T, n), d_0 = 0.

        The momentum-error increment of :meth:`run` is Δe_k = T_s(d_k − r_{k−1}), so for a
        static gain ``run(t, q, dq, tau_m).r`` equals ``linear_response(t, d)``: one evaluation of
        the model terms serves both observer forms and any static gain. For an exact model, d is
        the external torque (up to the discretisation of ṗ).

        Raises:
            DataError: as :meth:`run`.
        """
        t, arrs = self._checked_log(t, q, dq, tau_m)
        q_, dq_ = jnp.asarray(arrs["q"]), jnp.asarray(arrs["dq"])
        _, p, eta, _ = _with_history(self.model, arrs["q"], _batch_terms(self, q_, dq_))
        lf = load_friction_torque(self.model, dq_, jnp.asarray(arrs["tau_m"]))
        p, eta = np.asarray(p), np.asarray(eta if lf is None else eta + lf)
        d = np.zeros_like(arrs["q"])
        d[1:] = np.diff(p, axis=0) / np.diff(t)[:, None] - (arrs["tau_m"][1:] - eta[1:])
        return d

    def linear_response(self, t, u, gains=None):
        r"""The observer's estimate of an external torque u on an exact model: (T, n) or (T, n, p).

        With an exact model the momentum-error increment is Δe_k = T_s(u_k − r_{k−1}), and the
        observer's recursion (:meth:`integrate`, from r_0 = s_0 = 0 as in :meth:`run`) is a
        linear filter of u: r = H u, with unit steady-state gain. Applied to the p columns of a
        regressor Y(t) (``u`` of shape (T, n, p)) it gives the regressor of the residual,
        r ≈ (H Y) π (``docs/theory.md``, "Payload identification").

        Args:
            t: (T,) strictly increasing time stamps [s] (the log's).
            u: (T, n) external torque, or (T, n, p) p torque signals filtered at once.
            gains: (T, n, n) the proportional gain of every sample, ``ObserverOutput.gain`` of the
                :meth:`run` whose residual is modelled; needed for a covariance-adaptive gain.
                ``None``: the static gain.

        Raises:
            DataError: shapes that do not match, or time stamps that do not strictly increase.
            OptionError: an adaptive gain without ``gains``.
        """
        n = self.n_dof
        t = np.asarray(t, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if t.ndim != 1 or len(t) < 2 or not np.all(np.diff(t) > 0):
            raise DataError(f"linear_response: t must hold at least 2 strictly increasing time stamps, got shape {t.shape}.")
        T = len(t)
        if u.ndim not in (2, 3) or u.shape[:2] != (T, n):
            raise DataError(f"linear_response: u must have shape (T, n) or (T, n, p) with (T, n) = ({T}, {n}), got {u.shape}.")
        if gains is None:
            if self.gain.needs_covariance:
                raise OptionError("linear_response: a covariance-adaptive gain varies per sample: pass the gains of the run (ObserverOutput.gain).")
            K_all = jnp.broadcast_to(jnp.asarray(self.gain.matrix(self.model, None, None, None, None)), (T, n, n))
        else:
            K_all = jnp.asarray(np.asarray(gains, dtype=np.float64))
            if K_all.shape != (T, n, n):
                raise DataError(f"linear_response: gains must have shape (T, n, n) = ({T}, {n}, {n}), got {K_all.shape}.")
        squeeze = u.ndim == 2
        u3 = jnp.asarray(u[..., None] if squeeze else u)
        out = _linear_scan(self, jnp.asarray(t), u3, K_all)
        return np.asarray(out[..., 0] if squeeze else out)


class MomentumObserver(AbstractMomentumObserver):
    """The momentum observer (MO): r_k = r_{k-1} + K_k Δe_k (module docstring).

    Args:
        model: a robot model, an L-GP posterior, or any fitted model with a mass matrix.
        gain: a :class:`~lagrangian_gp.observers.StaticGain` (default: the paper's 40 I) or a
            :class:`~lagrangian_gp.observers.CovarianceAdaptiveGain` (needs an L-GP).
    """

    model: object
    gain: AbstractGain

    def __init__(self, model, gain: AbstractGain | None = None):
        self.model = _observer_model(model)
        self.gain = _resolve_gain(StaticGain(STATIC_GAIN) if gain is None else gain, self.model)

    def integrate(self, state, K, de, dt):
        return state.r + K @ de, state.s


class PDMomentumObserver(AbstractMomentumObserver):
    """The PD momentum observer (PD-MO): s_k = s_{k-1} + K_{P,k}Δe_k, r_k = r_{k-1} + T_s s_k + K_D Δe_k.

    Args:
        model: as :class:`MomentumObserver`.
        gain: the proportional gain K_P (default: static 40 I, the paper's Table II).
        K_D: the derivative gain (scalar, diagonal or matrix; default 20 I).
    """

    model: object
    gain: AbstractGain
    K_D: jax.Array

    def __init__(self, model, gain: AbstractGain | None = None, K_D=DERIVATIVE_GAIN):
        self.model = _observer_model(model)
        self.gain = _resolve_gain(StaticGain(STATIC_GAIN) if gain is None else gain, self.model)
        self.K_D = jnp.asarray(check_gain("K_D", K_D, self.model.n_dof))

    def integrate(self, state, K, de, dt):
        s = state.s + K @ de
        return state.r + dt * s + self.K_D @ de, s


# samples per vmapped evaluation of the model terms: a robot model's terms are a few microseconds
# per sample and need large batches to amortise XLA's per-operation cost; a posterior's have
# (chunk, D, n, n) intermediates, which bound its chunk
ROBOT_TERMS_CHUNK = 2048
POSTERIOR_TERMS_CHUNK = 256


def _batch_terms(obs, q, dq, chunk: int | None = None):
    """M̂, p, η̂, n̂ of a whole log in padded chunks (they do not depend on the observer state)."""
    if chunk is None:
        chunk = POSTERIOR_TERMS_CHUNK if isinstance(obs.model, AbstractPosterior) else ROBOT_TERMS_CHUNK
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
def _linear_scan(obs, t, u, K_all):
    """r_k of the observer's recursion driven by Δe_k = T_s(u_k − r_{k−1}), r_0 = 0."""
    z = jnp.zeros(u.shape[1:], dtype=u.dtype)
    state = ObserverState(t_prev=t[0], p_prev=z, r=z, s=z)

    def body(st, x):
        tk, uk, Kk = x
        dt = tk - st.t_prev
        r, s = obs.integrate(st, Kk, dt * (uk - st.r), dt)
        return ObserverState(t_prev=tk, p_prev=st.p_prev, r=r, s=s), r

    _, r = jax.lax.scan(body, state, (t[1:], u[1:], K_all[1:]))
    return jnp.concatenate([z[None], r])


def run_observer(observer: AbstractMomentumObserver, t, q, dq, tau_m, ddq=None, *, gains=None, terms=None) -> ObserverOutput:
    """``observer.run(t, q, dq, tau_m, ddq)`` with computations shared between observers
    (:mod:`lagrangian_gp.internal`): ``gains``, the gain matrices (T, n, n) of every sample when
    computed already (several observers or detectors on one log share one batch of posterior
    covariances; default the gain's own, ``gain.log_matrices`` or per step); ``terms``,
    :meth:`~AbstractMomentumObserver.log_terms` of this log, when computed already by an
    observer on the same model."""
    check_float64(f"{type(observer).__name__}.run")
    return _scan(observer, *observer._scan_inputs(t, q, dq, tau_m, ddq, gains, terms))


def run_observer_many(observer: AbstractMomentumObserver, logs, *, gains=None, terms=None) -> list[ObserverOutput]:
    """``observer.run_many(logs)`` with ``gains`` and ``terms`` (``None`` or one entry, or
    ``None``, per log) as in :func:`run_observer`; DataError on a list whose length is not the
    number of logs."""
    inputs = observer._many_inputs("run_many", logs, gains, terms)
    outs = [None] * len(inputs)
    groups = {}
    for i, x in enumerate(inputs):
        groups.setdefault((len(x[0]), x[4] is None), []).append(i)
    for idx in groups.values():
        if len(idx) == 1:
            outs[idx[0]] = _scan(observer, *inputs[idx[0]])
            continue
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[inputs[i] for i in idx])
        batched = _scan_logs((observer,), *stacked, False)
        for j, i in enumerate(idx):
            outs[i] = jax.tree.map(lambda a, j=j: a[0][j], batched)
    return outs


def run_together(observers, logs, *, terms=None) -> list[list[ObserverOutput]]:
    """Several observers with per-step covariance-adaptive gains on one model, over the same
    logs, in one scan: ``outputs[i][j]`` is ``observers[i].run(*logs[j])`` (equal to rounding).

    At every step each observer's gain needs the posterior covariance at its own acceleration
    estimate (eq. 20 with the remark after eq. 33); here the covariances of all observers (and,
    for logs of one length, of all logs) are evaluated as one batch, so the model is read once
    per step instead of once per observer and log. The observers may differ in form (MO,
    PD-MO) and gain parameters, not in model or in the kind of gain.

    ``logs``: ``(t, q, dq, tau_m)`` tuples as in :meth:`AbstractMomentumObserver.run_many`;
    ``terms``: ``None`` or one :meth:`~AbstractMomentumObserver.log_terms` entry per log.

    Raises:
        OptionError: observers on different models, gains of different kinds, or gains that are
            not evaluated per step (use ``run`` / ``run_many`` for those).
        DataError: as :meth:`AbstractMomentumObserver.run_many`.
    """
    observers = list(observers)
    if not observers or not all(isinstance(o, AbstractMomentumObserver) for o in observers):
        raise OptionError("run_together: observers must be a non-empty sequence of momentum observers.")
    first = observers[0]
    if any(o.model is not first.model for o in observers):
        raise OptionError("run_together: every observer must use the same model object.")
    treedefs = {jax.tree.structure(o.gain) for o in observers}
    if len(treedefs) != 1 or not first.gain.needs_covariance or first.gain.needs_measured_acceleration:
        raise OptionError(
            "run_together: every observer needs a covariance-adaptive gain of the same kind with the observer's own "
            "acceleration estimate (measured_acceleration=False); run the others with run or run_many."
        )
    inputs = first._many_inputs("run_together", logs, terms=terms, with_ddq=False)
    outs = [[None] * len(inputs) for _ in observers]
    groups = {}
    for j, x in enumerate(inputs):
        groups.setdefault(len(x[0]), []).append(j)
    for idx in groups.values():
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[inputs[j] for j in idx])  # K_all None for all
        res = _scan_logs(tuple(observers), *stacked, True)
        for i in range(len(observers)):
            for b, j in enumerate(idx):
                outs[i][j] = jax.tree.map(lambda a, i=i, b=b: a[i][b], res)
    return outs


def _scan_log(observers: tuple, t, q, dq, tau_m, K_all, M, p, eta, n_hat, batched: bool):
    """The one observer recursion over one log (traceable): every observer of ``observers`` (on
    one model) from r = 0, outputs stacked (n_obs, T, ...). ``K_all``: ``None`` or the gains
    (n_obs, T, n, n) of every sample; else each step takes the observer's gain at its own state,
    evaluated for all observers as one batch when ``batched`` (covariance-adaptive gains of one
    kind: one posterior covariance per step for all of them)."""
    n, n_obs = q.shape[1], len(observers)
    ok = jnp.array(True)
    z = jnp.zeros(n)
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[o.gain for o in observers]) if batched else None

    def gains(sts, qk, dqk, tau_, Mk, nk):
        if batched:  # one batched posterior covariance for every observer's acceleration estimate
            ests = jnp.stack([acceleration_estimate(Mk, tau_, st.r, nk) for st in sts])
            return list(jax.vmap(lambda g, a: g.matrix(observers[0].model, qk, dqk, a, None))(stacked, ests))
        return [o._gain_at(qk, dqk, tau_, st.r, Mk, nk, None) for o, st in zip(observers, sts)]

    def body(sts, x):
        tk, qk, dqk, tmk, Mk, pk, ek, nk = x[:8]
        if len(x) == 9:
            K = [x[8][i] for i in range(n_obs)]
        else:
            _, tau_, _ = observers[0].accepted_sample(sts[0], tk, tmk, ok)  # the same samples for all
            K = gains(sts, qk, dqk, tau_, Mk, nk)
        new, out = zip(*[o._update(st, tk, tmk, Mk, pk, ek, nk, ok, qk, dqk, None, K[i]) for i, (o, st) in enumerate(zip(observers, sts))])
        return tuple(new), jax.tree.map(lambda *xs: jnp.stack(xs), *out)

    state = tuple(ObserverState(t_prev=t[0], p_prev=p[0], r=z, s=z) for _ in observers)
    xs = (t[1:], q[1:], dq[1:], tau_m[1:], M[1:], p[1:], eta[1:], n_hat[1:]) + (() if K_all is None else (jnp.moveaxis(K_all, 0, 1)[1:],))
    _, out = jax.lax.scan(body, state, xs)  # fields (T-1, n_obs, ...)
    ddq0 = acceleration_estimate(M[0], tau_m[0], z, n_hat[0])  # r_0 = 0
    K0 = K_all[:, 0] if K_all is not None else jnp.stack(gains(state, q[0], dq[0], tau_m[0], M[0], n_hat[0]))
    first = ObserverOutput(r=jnp.zeros((n_obs, n)), ddq=jnp.broadcast_to(ddq0, (n_obs, n)), gain=K0, valid=jnp.ones(n_obs, dtype=bool))
    full = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, out)  # (T, n_obs, ...)
    return jax.tree.map(lambda a: jnp.moveaxis(a, 1, 0), full)


def _with_history(model, q, terms):
    """A log's model terms (M̂, p, η̂, n̂) with the pre-sliding friction F h added to η̂ and n̂ at
    the log's states h (h = 0 at the first sample, as a streaming observer starts), for a model
    with that term; else the terms as they are."""
    pre = presliding_friction(model)
    if pre is None:
        return tuple(terms)
    tau_h = jnp.asarray(pre.log_torque(q))
    M, p, eta, n_hat = terms
    return M, p, eta + tau_h, n_hat + tau_h


@eqx.filter_jit
def _scan(obs, t, q, dq, tau_m, K_all, M, p, eta, n_hat):
    """One observer over one log (:func:`_scan_log`)."""
    out = _scan_log((obs,), t, q, dq, tau_m, None if K_all is None else K_all[None], M, p, eta, n_hat, False)
    return jax.tree.map(lambda a: a[0], out)


@eqx.filter_jit
def _scan_logs(observers: tuple, t, q, dq, tau_m, K_all, M, p, eta, n_hat, batched: bool):
    """:func:`_scan_log` over a leading axis of logs of one length (the model is not batched):
    outputs (n_obs, log, T, ...). ``K_all``: ``None`` or one observer's gains per log (log, T, n, n)."""
    def one(t, q, dq, tau_m, K, M, p, eta, n_hat):  # K: None (vmapped as an empty pytree) or one log's (T, n, n)
        return _scan_log(observers, t, q, dq, tau_m, None if K is None else K[None], M, p, eta, n_hat, batched)

    res = jax.vmap(one)(t, q, dq, tau_m, K_all, M, p, eta, n_hat)
    return jax.tree.map(lambda a: jnp.moveaxis(a, 0, 1), res)
