# SPDX-License-Identifier: MIT
"""Per-joint detection thresholds θ_k: fixed (calibrated on free motion), adaptive to the model's
posterior Σ_τ(x_k), and certified bounds (``docs/theory.md``, "Detection thresholds")."""

from __future__ import annotations

import abc
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..bounds import BoundConstants, beta_finite, check_probability
from ..errors import DataError, OptionError
from ..observers import AbstractMomentumObserver
from ..observers.residual_filter import ResidualFilter, joint_matrices, settling_time
from ..posterior.base import AbstractPosterior
from .checks import (
    check_debounce,
    check_scalar_or_joints,
    check_skip,
    noise_of,
    per_joint,
    skip_samples,
)
from .decision import window_min

__all__ = ["AbstractThreshold", "FixedThreshold", "AdaptiveThreshold", "BoundThreshold", "scan_log_values"]


def scan_log_values(threshold, Sigma, K):
    """θ (T, n) of a whole log from a threshold's one-sample :meth:`~AbstractThreshold.value`: the
    first sample from the initial state (display only, as the streaming ``init`` consumes it),
    then the recursion from the initial state. The definition each threshold's own
    ``log_values`` equals (a batch where it has no state; tested)."""
    s0 = threshold.init_state()
    first = threshold.value(s0, None if Sigma is None else Sigma[0], K[0])[1]
    xs = (K[1:],) if Sigma is None else (K[1:], Sigma[1:])

    def body(s, x):
        return threshold.value(s, x[1] if len(x) == 2 else None, x[0])

    _, rest = jax.lax.scan(body, s0, xs)
    return jnp.concatenate([first[None], rest])


class AbstractThreshold(eqx.Module):
    """A per-joint detection threshold θ_k (n,) from the posterior torque covariance and the gain
    at the step. Built by the user with its parameters; :meth:`resolve` fixes it for one observer
    and sample time (:class:`ContactDetector` does this). Abstract: every method is defined by
    each (final) threshold."""

    @abc.abstractmethod
    def resolve(self, observer: AbstractMomentumObserver, sample_time: float) -> AbstractThreshold:
        """The threshold with its constants for this observer (host work, once)."""

    @property
    @abc.abstractmethod
    def needs_covariance(self) -> bool:
        """Whether :meth:`value` uses the posterior torque covariance Σ_τ(x_k)."""

    @abc.abstractmethod
    def init_state(self):
        """The threshold's own state at the first sample (a scalar; zero when it has none)."""

    @abc.abstractmethod
    def value(self, tstate, Sigma, K):
        """``(tstate, θ (n,))`` at one sample (traceable), given Σ_τ (or ``None``) and the gain K."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """The threshold's settings as a JSON-able dict."""

    @abc.abstractmethod
    def log_values(self, Sigma, K):
        """θ (T, n) of a whole log, equal to :func:`scan_log_values`."""

    @property
    @abc.abstractmethod
    def adapts(self) -> bool:
        """Whether the threshold learns from the residual as it runs (:meth:`update`): then a
        log is decided in one scan with it, not from :meth:`log_values`."""

    @abc.abstractmethod
    def update(self, tstate, r, theta, active, valid):
        """The threshold's state after a decided sample (traceable): the residual r, its own θ
        (before the detector's scales), whether a contact is signalled, whether the sample was valid."""


class FixedThreshold(AbstractThreshold):
    """Constant per-joint thresholds θ_j [Nm] (a number for every joint, or (n,)): the classical
    practice. :meth:`calibrate` sets them from a contact-free log."""

    per_joint: jax.Array | float

    def __init__(self, per_joint):
        self.per_joint = check_scalar_or_joints("FixedThreshold per_joint", per_joint, positive=True)

    def resolve(self, observer, sample_time):
        return FixedThreshold(jnp.asarray(per_joint("FixedThreshold per_joint", self.per_joint, observer.n_dof, positive=True)))

    @property
    def needs_covariance(self) -> bool:
        return False

    def init_state(self):
        return jnp.zeros(())

    def value(self, tstate, Sigma, K):
        return tstate, jnp.broadcast_to(self.per_joint, K.shape[:1])

    def log_values(self, Sigma, K):
        return jnp.broadcast_to(self.per_joint, K.shape[:2])

    @property
    def adapts(self) -> bool:
        return False

    def update(self, tstate, r, theta, active, valid):
        return tstate

    def describe(self):
        return {"kind": "fixed", "per_joint_Nm": np.asarray(self.per_joint, dtype=float).reshape(-1).tolist()}

    @staticmethod
    def from_residual(r, *, margin: float = 1.2, debounce: int = 1) -> FixedThreshold:
        """θ_j = margin · (the smallest threshold with no alarm of joint j on the residual r (T, n)
        of a contact-free log): the largest value that |r_j| exceeds for ``debounce`` consecutive
        samples."""
        r = np.abs(np.asarray(r, dtype=np.float64))
        if r.ndim != 2 or len(r) < 1 or not np.all(np.isfinite(r)):
            raise DataError(f"the calibration residual must be a finite (T, n) array, got shape {r.shape}.")
        if not (np.isfinite(margin) and margin >= 1.0):
            raise OptionError(f"margin must be >= 1 (a factor on the largest free-motion residual), got {margin!r}.")
        level = window_min(r, check_debounce(debounce)).max(axis=0)
        return FixedThreshold(np.maximum(margin * level, 1e-12))

    @classmethod
    def calibrate(cls, observer: AbstractMomentumObserver, t, q, dq, tau_m, ddq=None, *, margin: float = 1.2,
                  debounce: int = 1, skip_s: float | None = None, sample_time: float = 1e-3) -> FixedThreshold:
        """Run ``observer`` over a contact-free log and set each joint's threshold to the smallest
        value with no alarm on it, times ``margin`` (what a careful integrator does), on the
        samples after the observer's start-up: ``skip_s`` seconds, default
        :func:`settling_time` of the observer at ``sample_time``."""
        if not isinstance(observer, AbstractMomentumObserver):
            raise OptionError(f"calibrate needs a momentum observer, got {type(observer).__name__}.")
        out = observer.run(t, q, dq, tau_m, ddq)
        start = skip_samples(t, settling_time(observer, sample_time) if skip_s is None else check_skip(skip_s))
        return cls.from_residual(np.asarray(out.r)[start:], margin=margin, debounce=debounce)


class AdaptiveThreshold(AbstractThreshold):
    r"""θ_j(x_k) = κ_j √(g∞,j Σ_τ,jj(x_k) + g₂,j(K_k) σ²_n,j) + floor_j (``docs/theory.md``,
    "Detection thresholds"): κ standard deviations of the residual that the model error
    (posterior covariance Σ_τ at the current state) and the torque noise σ²_n leave after the
    observer's filter, plus a floor for what neither covers.

    Args:
        kappa: κ ≥ 0, a number or one per joint.
        floor: floor_j ≥ 0 [Nm], a number or one per joint.
        noise: torque-noise variance σ²_n [Nm²] per joint; default the L-GP's ``noise_tau``
            diagonal (required for a model without a covariance, where Σ_τ = 0).
    """

    kappa: jax.Array | float
    floor: jax.Array | float
    noise: jax.Array | float | None
    filter: ResidualFilter | None
    use_covariance: bool = eqx.field(static=True)

    def __init__(self, kappa=5.0, floor=0.0, noise=None, *, filter=None, use_covariance=True):  # noqa: A002
        self.kappa = check_scalar_or_joints("AdaptiveThreshold kappa", kappa)
        self.floor = check_scalar_or_joints("AdaptiveThreshold floor", floor)
        self.noise = check_scalar_or_joints("AdaptiveThreshold noise", noise)
        self.filter = filter
        self.use_covariance = use_covariance

    def resolve(self, observer, sample_time):
        n = observer.n_dof
        return AdaptiveThreshold(
            jnp.asarray(per_joint("AdaptiveThreshold kappa", self.kappa, n)),
            jnp.asarray(per_joint("AdaptiveThreshold floor", self.floor, n)),
            jnp.asarray(noise_of(self.noise, observer, n)),
            filter=ResidualFilter.of(observer, sample_time),
            use_covariance=isinstance(observer.model, AbstractPosterior),
        )

    @property
    def needs_covariance(self) -> bool:
        return self.use_covariance

    def init_state(self):
        return jnp.zeros(())

    def value(self, tstate, Sigma, K):
        var = self.filter.h2_squared(K) * self.noise
        if Sigma is not None:
            var = var + self.filter.hinf2 * jnp.maximum(jnp.diagonal(Sigma), 0.0)
        return tstate, self.kappa * jnp.sqrt(var) + self.floor

    def log_values(self, Sigma, K):
        """θ (T, n) of a whole log: no state, so one batch."""
        if Sigma is None:
            return jax.vmap(lambda k: self.value(0.0, None, k)[1])(K)
        return jax.vmap(lambda S, k: self.value(0.0, S, k)[1])(Sigma, K)

    @property
    def adapts(self) -> bool:
        return False

    def update(self, tstate, r, theta, active, valid):
        return tstate

    def describe(self):
        d = {"kind": "adaptive"}
        for k in ("kappa", "floor", "noise"):
            v = getattr(self, k)
            d[k] = None if v is None else np.asarray(v, dtype=float).reshape(-1).tolist()
        if self.filter is not None:
            d["hinf2"] = np.asarray(self.filter.hinf2).tolist()
        return d


def _mo_certificate(k_low, k_high, T):
    """Discrete Theorem 1: ‖r_k‖ ≤ v_k, v_k = (1 − T k̲) v_{k−1} + T k̄ Δ_k."""
    return 1.0 - T * k_low, T * k_high


def _pd_certificate(k_low, k_high, k_d, T, n_grid: int = 8, n_refine: int = 12):
    r"""A common Lyapunov certificate of the PD-MO's per-joint recursion x_k = A(k)x_{k−1} + b(k)w_k
    for every k_P in [k̲, k̄] (P ⊗ I makes it hold for matrix gains with eigenvalues there, in any
    basis): AᵀPA ⪯ γ²P at both vertices, (P⁻¹)₀₀ ≤ 1, minimising max bᵀPb; then
    ‖r_k‖ ≤ v_k with v_k = γ v_{k−1} + c Δ_k. Returns (γ, c) with the smallest steady gain
    c/(1 − γ), over a grid of γ refined by golden-section search (cvxpy + Clarabel), every
    certificate re-checked numerically."""
    import cvxpy as cp

    verts = [joint_matrices("pd", np.array(k), k_d, T) for k in (k_low, k_high)]
    rho = max(np.max(np.abs(np.linalg.eigvals(A))) for A, _ in verts)
    e0 = np.array([[1.0], [0.0]])

    def certify(gam):
        P = cp.Variable((2, 2), symmetric=True)
        t = cp.Variable()
        cons = [P >> 1e-9 * np.eye(2), cp.bmat([[P, e0], [e0.T, np.ones((1, 1))]]) >> 0]
        for A, b in verts:
            cons += [cp.bmat([[gam**2 * P, A.T @ P], [P @ A, P]]) >> 0, cp.quad_form(b, P) <= t]
        prob = cp.Problem(cp.Minimize(t), cons)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.SolverError:
            return None
        if prob.status not in ("optimal", "optimal_inaccurate") or P.value is None:
            return None
        Pv = 0.5 * (P.value + P.value.T)
        ev = np.linalg.eigvalsh(Pv)
        # verify (never trust the solver alone): contraction at both vertices
        if ev.min() <= 0 or any(np.linalg.eigvalsh(A.T @ Pv @ A - gam**2 * Pv).max() > 1e-9 * ev.max() for A, _ in verts):
            return None
        c_out = math.sqrt(np.linalg.inv(Pv)[0, 0])
        return max(math.sqrt(b @ Pv @ b) for _, b in verts) * c_out

    def gain(u):  # u in (0, 1): γ = 1 − (1 − ρ)u
        c = certify(1.0 - (1.0 - rho) * u)
        return (math.inf, None) if c is None else (c / ((1.0 - rho) * u), c)

    us = np.linspace(0.05, 0.95, n_grid)
    vals = [gain(u)[0] for u in us]
    i = int(np.argmin(vals))
    if not math.isfinite(vals[i]):
        raise OptionError("no Lyapunov certificate found for the PD-MO's residual at these gains and sample time.")
    a, b = us[max(i - 1, 0)] if i > 0 else 0.01, us[min(i + 1, n_grid - 1)] if i < n_grid - 1 else 0.995
    g = (math.sqrt(5) - 1) / 2
    best_u, best = us[i], vals[i]
    for _ in range(n_refine):  # golden section on the steady gain
        x1, x2 = b - g * (b - a), a + g * (b - a)
        f1, f2 = gain(x1)[0], gain(x2)[0]
        if f1 < f2:
            b = x2
        else:
            a = x1
        for x, f in ((x1, f1), (x2, f2)):
            if f < best:
                best_u, best = x, f
    c = gain(best_u)[1]
    return float(1.0 - (1.0 - rho) * best_u), float(c)


class BoundThreshold(AbstractThreshold):
    r"""A certified bound on ‖r_k‖ in free motion (``docs/theory.md``, "Detection thresholds"):
    θ_k = v_k + floor with v_k = γ v_{k−1} + c Δ(x_k) and the local model-error bound

    .. math:: \Delta(x) = \beta\sqrt{\lambda_{max}(\Sigma_\tau(x) + \Sigma_n) + s(d)} + (L_f + L_\mu) d

    (Lemma 1 with β on ``n_points`` states, s = d = 0; or Lemma 2 with ``constants`` of
    :func:`lagrangian_gp.bounds.model_bound_constants`). MO: γ = 1 − T k̲, c = T k̄ (discrete
    Theorem 1; steady state ρ = Δ k̄/k̲); PD-MO: a common Lyapunov certificate over the gain's
    range. With probability ≥ 1 − δ no false alarm over the covered states (up to the
    discretisation and velocity errors the floor is for); the same threshold for every joint.

    Args:
        delta: violation probability δ.
        n_points: the number of states Lemma 1's union bound covers (default one hour at 1 kHz).
        noise: torque-noise variance [Nm²] per joint in Σ_n (default the L-GP's ``noise_tau``).
        floor: added to every joint [Nm].
        constants: Lemma 2's :class:`~lagrangian_gp.bounds.BoundConstants` (then δ and β are theirs).
    """

    delta: float
    n_points: int = eqx.field(static=True)
    noise: jax.Array | float | None
    floor: jax.Array | float
    constants: BoundConstants | None = eqx.field(static=True)
    beta: float | None
    s_d: float
    L_d: float
    gamma: float | None
    c_in: float | None

    def __init__(self, delta=0.01, n_points=3_600_000, noise=None, floor=0.0, constants=None, *, beta=None, s_d=0.0,
                 L_d=0.0, gamma=None, c_in=None):
        if constants is not None and not isinstance(constants, BoundConstants):
            raise OptionError(f"constants must be lagrangian_gp.bounds.BoundConstants, got {type(constants).__name__}.")
        self.delta = check_probability("delta", delta) if constants is None else constants.delta
        if int(n_points) != n_points or n_points < 1:
            raise OptionError(f"n_points must be an integer >= 1, got {n_points!r}.")
        self.n_points = int(n_points)
        self.noise = check_scalar_or_joints("BoundThreshold noise", noise)
        self.floor = check_scalar_or_joints("BoundThreshold floor", floor)
        self.constants = constants
        self.beta, self.s_d, self.L_d, self.gamma, self.c_in = beta, s_d, L_d, gamma, c_in

    def resolve(self, observer, sample_time):
        model, n = observer.model, observer.n_dof
        if not isinstance(model, AbstractPosterior):
            raise OptionError(
                f"BoundThreshold needs a model with a posterior covariance (an L-GP); the observer's model is a {type(model).__name__}."
            )
        c = self.constants
        if c is None:
            beta, s_d, L_d = beta_finite(self.delta, self.n_points, n), 0.0, 0.0
        else:
            beta, s_d, L_d = c.beta, c.s_d, (c.L_f + c.L_mu) * c.d
        filt = ResidualFilter.of(observer, sample_time)
        lo, hi = observer.gain_bounds()
        T = float(sample_time)
        if filt.form == "mo":
            gamma, c_in = _mo_certificate(lo, hi, T)
        else:
            kd = np.asarray(filt.kd)
            K_D = np.asarray(observer.K_D)
            if not np.allclose(K_D, kd[0] * np.eye(n)):
                raise OptionError("BoundThreshold on a PD-MO needs K_D = k_D I (a scalar derivative gain).")
            gamma, c_in = _pd_certificate(lo, hi, float(kd[0]), T)
        return BoundThreshold(
            self.delta, self.n_points, jnp.asarray(noise_of(self.noise, observer, n)),
            jnp.asarray(per_joint("BoundThreshold floor", self.floor, n)), c, beta=float(beta), s_d=float(s_d),
            L_d=float(L_d), gamma=float(gamma), c_in=float(c_in),
        )

    @property
    def needs_covariance(self) -> bool:
        return True

    def init_state(self):
        return jnp.zeros(())

    def model_error_bound(self, Sigma):
        """Δ(x) at one state from Σ_τ(x) (traceable)."""
        lam = jnp.linalg.eigvalsh(Sigma + jnp.diag(self.noise))[-1]
        return self.beta * jnp.sqrt(jnp.maximum(lam, 0.0) + self.s_d) + self.L_d

    def error_bounds(self, Sigma):
        """Δ(x_k) along a log, (T,), from Σ_τ (T, n, n): what :meth:`log_values` takes. Bound
        thresholds with the same constants (β, s, d and noise: one model, e.g. on several of its
        observers) give the same Δ; :meth:`ContactDetector.run` takes it precomputed
        (``error_bound=``) so that the eigenvalues are solved once."""
        return jax.vmap(self.model_error_bound)(Sigma)

    def same_error_bound(self, other) -> bool:
        """Whether ``other`` (a resolved BoundThreshold) gives the same Δ(x) as this one."""
        return (isinstance(other, BoundThreshold) and (self.beta, self.s_d, self.L_d) == (other.beta, other.s_d, other.L_d)
                and np.array_equal(np.asarray(self.noise), np.asarray(other.noise)))

    def value(self, tstate, Sigma, K):
        v = self.gamma * tstate + self.c_in * self.model_error_bound(Sigma)
        return v, v + self.floor

    def log_values(self, Sigma, K, error_bound=None):
        """θ (T, n) of a whole log, as :func:`scan_log_values`: the recursion
        v_k = γ v_{k−1} + c Δ_k over Δ (:meth:`error_bounds`, or ``error_bound`` when given)."""
        d = self.error_bounds(Sigma) if error_bound is None else error_bound
        s0 = self.init_state()

        def body(s, dk):
            v = self.gamma * s + self.c_in * dk
            return v, v

        _, rest = jax.lax.scan(body, s0, d[1:])
        v = jnp.concatenate([(self.gamma * s0 + self.c_in * d[0])[None], rest])
        return v[:, None] + jnp.broadcast_to(self.floor, K.shape[1:2])[None, :]

    @property
    def adapts(self) -> bool:
        return False

    def update(self, tstate, r, theta, active, valid):
        return tstate

    def describe(self):
        d = {"kind": "bound", "delta": self.delta, "n_points": self.n_points, "lemma": 1 if self.constants is None else 2}
        for k in ("beta", "gamma", "c_in"):
            d[k] = getattr(self, k)
        if self.gamma is not None:
            d["steady_gain"] = self.c_in / (1.0 - self.gamma)
        return d


