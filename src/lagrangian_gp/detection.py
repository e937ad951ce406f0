# SPDX-License-Identifier: MIT
r"""Contact and collision detection on a momentum observer's residual, with fixed,
uncertainty-adaptive or certified thresholds (``docs/theory.md``, "Detection thresholds").

A :class:`ContactDetector` wraps a :class:`~lagrangian_gp.observers.MomentumObserver` or
:class:`~lagrangian_gp.observers.PDMomentumObserver` (on any model the observers take) and
compares the residual r_k, the observer's estimate of τ_ext, with a per-joint threshold θ_k:

* :class:`FixedThreshold` ``(per_joint)``: constant θ_j, the classical practice;
  :meth:`FixedThreshold.calibrate` sets θ_j to the smallest value with no alarm on a
  contact-free log, times a margin;
* :class:`AdaptiveThreshold` ``(kappa, floor)``: θ_j = κ_j √(g∞,j Σ_τ,jj(x_k) + g₂,j σ²_n,j) +
  floor_j, the residual's steady-state standard deviation under the L-GP's posterior Σ_τ(x_k)
  and the torque noise σ²_n: g∞ and g₂ are the squared H∞ and H₂ norms of the observer's
  per-joint residual filter (model error and white sensor noise pass it differently);
* :class:`BoundThreshold`: a certified bound on ‖r_k‖ when τ_ext = 0, the discrete-time
  Theorem 1 (MO) or a common quadratic Lyapunov certificate (PD-MO) driven by Lemma 1's local
  model-error bound Δ(x_k) = β √λ_max(Σ_τ(x_k) + Σ_n) (or Lemma 2's with the model's bound
  constants): no false alarm with probability ≥ 1 − δ over the states it covers. Conservative.

The decision (per sample): joint j is *significant* when |r_j| > θ_j; a contact starts when a
joint has been significant for ``debounce`` consecutive samples and ends when no joint exceeds
``release``·θ_j (hysteresis). The **isolated link** is the highest joint that has been
significant (for ``debounce`` samples) during the contact: a contact on link k only excites
joints ≤ k (τ_ext = J_kᵀ F).

Streaming: ``state = det.init(t0, q0, dq0)`` and ``state, out = det.step(state, t, q, dq, tau_m)``
(pure, jit it once); a NaN sample or a non-increasing time stamp is held and flagged as in the
observers. Offline: ``det.run(t, q, dq, tau_m)``. :func:`contact_events` turns the per-sample
flags into events, :func:`reference_events` reads a log's labels and :func:`score_events`
scores detections against them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .bounds import BoundConstants, beta_finite, check_probability
from .errors import DataError, OptionError
from .observers import AbstractMomentumObserver, MomentumObserver, ObserverOutput, ObserverState, PDMomentumObserver
from .observers.momentum import acceleration_estimate
from .posterior.base import AbstractPosterior

__all__ = [
    "AbstractThreshold",
    "FixedThreshold",
    "AdaptiveThreshold",
    "BoundThreshold",
    "ContactDetector",
    "DetectorState",
    "DetectorOutput",
    "ResidualFilter",
    "Events",
    "decide",
    "decision_ratios",
    "decide_ratios",
    "ratio_maxima",
    "contact_events",
    "settling_time",
    "reference_events",
    "score_events",
]


# ----------------------------------------------------------------------------- residual filter
def _joint_matrices(form, k, kd, T):
    """Per-joint state-space matrices (A (…, m, m), b (…, m)) of the residual recursion with
    input w = τ_ext + τ̃ + noise, for proportional gains k (…,): MO m = 1, PD-MO m = 2."""
    xp = jnp if isinstance(k, jax.Array) else np
    k = xp.asarray(k)
    if form == "mo":
        return (1.0 - T * k)[..., None, None], (T * k)[..., None]
    kd = xp.broadcast_to(xp.asarray(kd), k.shape)
    a00 = 1.0 - T * T * k - T * kd
    A = xp.stack([xp.stack([a00, xp.full(k.shape, T)], -1), xp.stack([-T * k, xp.ones(k.shape)], -1)], -2)
    b = xp.stack([T * T * k + T * kd, T * k], -1)
    return A, b


def _h2_squared(form, k, kd, T):
    """Squared H₂ norm of w → r per joint: Var(r_j) / σ² for white input of variance σ²."""
    if form == "mo":
        return T * k / (2.0 - T * k)
    xp = jnp if isinstance(k, jax.Array) else np
    A, b = _joint_matrices(form, k, kd, T)
    # P = A P Aᵀ + b bᵀ  <=>  (I - A ⊗ A) vec P = vec(b bᵀ)
    AA = xp.einsum("...ij,...kl->...ikjl", A, A).reshape(A.shape[:-2] + (4, 4))
    rhs = (b[..., :, None] * b[..., None, :]).reshape(b.shape[:-1] + (4,))
    P = xp.linalg.solve(xp.broadcast_to(xp.eye(4), AA.shape) - AA, rhs[..., None])[..., 0]
    return P[..., 0]


def _hinf_squared(form, k, kd, T, n_freq: int = 4000):
    """Squared H∞ norm of w → r per joint (host): the largest |H(e^{iω})|² on a grid of [0, π]."""
    k = np.asarray(k, dtype=np.float64)
    if form == "mo":
        return np.ones_like(k)  # a first-order low-pass: peak gain 1 at DC
    A, b = _joint_matrices(form, k, kd, T)
    z = np.exp(1j * np.concatenate([[0.0], np.logspace(-7, np.log10(np.pi), n_freq)]))[:, None]
    a00, a01, a10, a11 = (A[None, :, i, j] for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
    det = (z - a00) * (z - a11) - a01 * a10
    H = ((z - a11) * b[None, :, 0] + a01 * b[None, :, 1]) / det  # first entry of (zI − A)⁻¹ b
    return np.max(np.abs(H), axis=0) ** 2


def _spectral_radius(form, k, kd, T):
    A, _ = _joint_matrices(form, np.asarray(k, dtype=np.float64), kd, T)
    return float(np.max(np.abs(np.linalg.eigvals(A))))


class ResidualFilter(eqx.Module):
    """The observer's residual as a per-joint linear filter of w = τ_ext + τ̃ + ν (the model error
    τ̃ and the torque noise ν), at the nominal sample time: MO r_k = (1 − T k) r_{k−1} + T k w_k;
    PD-MO with the state (r, s) (``docs/theory.md``, "Detection thresholds"). ``k`` is the
    joint's diagonal entry of the proportional gain at the step."""

    form: str = eqx.field(static=True)
    sample_time: float
    kd: jax.Array
    """The PD-MO's derivative gain per joint (diagonal of K_D; zeros for the MO)."""
    hinf2: jax.Array
    """Squared H∞ norm per joint (the largest over the proportional gain's range)."""
    spectral_radius: float
    """The filter's spectral radius, the largest over the proportional gain's range (its slowest decay)."""

    @classmethod
    def of(cls, observer: AbstractMomentumObserver, sample_time: float) -> ResidualFilter:
        n = observer.n_dof
        if isinstance(observer, PDMomentumObserver):
            form, kd = "pd", np.diag(np.asarray(observer.K_D))
        elif isinstance(observer, MomentumObserver):
            form, kd = "mo", np.zeros(n)
        else:
            raise OptionError(f"a ContactDetector needs a MomentumObserver or PDMomentumObserver, got {type(observer).__name__}.")
        lo, hi = observer.gain_bounds()
        T = float(sample_time)
        rho = max(_spectral_radius(form, np.full(n, k), kd, T) for k in (lo, hi))
        if not rho < 1.0 or T * hi >= 1.0:
            raise OptionError(f"sample_time {T:g} s is too long for the gains (T·k̄ = {T * hi:.3g}): the residual filter is not stable.")
        ks = np.linspace(lo, hi, 5)
        hinf2 = np.max(np.stack([_hinf_squared(form, np.full(n, k), kd, T) for k in ks]), axis=0)
        return cls(form=form, sample_time=T, kd=jnp.asarray(kd), hinf2=jnp.asarray(hinf2), spectral_radius=rho)

    def h2_squared(self, K):
        """Squared H₂ norm per joint (n,) at the gain matrix K (its diagonal), traceable."""
        return _h2_squared(self.form, jnp.diagonal(K), self.kd, self.sample_time)


SETTLE_TOLERANCE = 1e-3


def settling_time(observer: AbstractMomentumObserver, sample_time: float = 1e-3) -> float:
    """The time [s] the observer's residual filter takes to forget its start (the residual at
    zero and any transient of the log's first samples) to ``SETTLE_TOLERANCE``: N·T_s with
    ρᴺ ≤ 10⁻³, ρ the filter's spectral radius at the slowest gain of its range (0.17 s for the
    MO at 40/s and 1 kHz). Calibration skips it (:meth:`FixedThreshold.calibrate`,
    :meth:`ContactDetector.calibrate`): thresholds follow the settled residual, not the start."""
    rho = ResidualFilter.of(observer, sample_time).spectral_radius
    return float(math.ceil(math.log(SETTLE_TOLERANCE) / math.log(rho)) * float(sample_time))


def _skip_samples(t, skip_s):
    """The first sample index at or after t[0] + skip_s (at least 1: r = 0 at the first sample)."""
    t = np.asarray(t, dtype=np.float64)
    i = int(np.searchsorted(t, t[0] + float(skip_s) - 1e-12))
    if i >= len(t) - 1:
        raise DataError(f"the calibration log is {t[-1] - t[0]:.3g} s long, not longer than the observer's start-up "
                        f"({float(skip_s):.3g} s) that calibration skips; record a longer contact-free log or pass skip_s=0.")
    return max(i, 1)


# ----------------------------------------------------------------------------- thresholds
def _per_joint(name, value, n, *, positive=False):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise OptionError(f"{name} must be a number or a ({n},) array, got {value!r:.60}.") from None
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise OptionError(f"{name} must be a number or have one entry per joint ({n},); got shape {a.shape}.")
    if not np.all(np.isfinite(a)) or np.any(a < 0) or (positive and np.any(a <= 0)):
        raise OptionError(f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {a.tolist()}.")
    return a


def _check_scalar_or_joints(name, value, *, positive=False):
    """Eager check of a user value before the joint count is known (a clear ValueError)."""
    if value is None:
        return value
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise OptionError(f"{name} must be a number or a per-joint array, got {value!r:.60}.") from None
    if a.ndim > 1 or not np.all(np.isfinite(a)) or np.any(a < 0) or (positive and np.any(a <= 0)):
        raise OptionError(f"{name} must be finite and {'> 0' if positive else '>= 0'} (a number or one value per joint), got {value!r:.60}.")
    return value


def _noise_of(noise, observer, n):
    """The torque-noise variance per joint: given, or the L-GP's own noise_tau diagonal."""
    if noise is not None:
        return _per_joint("noise", noise, n)
    model = observer.model
    if isinstance(model, AbstractPosterior):
        return np.diag(np.asarray(model.noise.tau))  # the noise model's torque part (white)
    raise OptionError(
        f"the observer's model ({type(model).__name__}) has no noise level: give the torque-noise variance, noise=... [Nm²]."
    )


class AbstractThreshold(eqx.Module):
    """A per-joint detection threshold θ_k (n,) from the posterior torque covariance and the gain
    at the step. Built by the user with its parameters; :meth:`resolve` fixes it for one observer
    and sample time (:class:`ContactDetector` does this)."""

    def resolve(self, observer: AbstractMomentumObserver, sample_time: float) -> AbstractThreshold:
        """The threshold with its constants for this observer (host work, once)."""
        return self

    @property
    def needs_covariance(self) -> bool:
        """Whether :meth:`value` uses the posterior torque covariance Σ_τ(x_k)."""
        return False

    def init_state(self):
        """The threshold's own state at the first sample (a scalar; zero when it has none)."""
        return jnp.zeros(())

    def value(self, tstate, Sigma, K):
        """``(tstate, θ (n,))`` at one sample (traceable), given Σ_τ (or ``None``) and the gain K."""
        raise NotImplementedError

    def describe(self) -> dict:
        """The threshold's settings as a JSON-able dict."""
        return {"kind": type(self).__name__}

    def log_values(self, Sigma, K):
        """θ (T, n) of a whole log: the first sample from the initial state (display only, as the
        streaming ``init`` consumes it), then the recursion from the initial state."""
        s0 = self.init_state()
        first = self.value(s0, None if Sigma is None else Sigma[0], K[0])[1]
        xs = (K[1:],) if Sigma is None else (K[1:], Sigma[1:])

        def body(s, x):
            return self.value(s, x[1] if len(x) == 2 else None, x[0])

        _, rest = jax.lax.scan(body, s0, xs)
        return jnp.concatenate([first[None], rest])


class FixedThreshold(AbstractThreshold):
    """Constant per-joint thresholds θ_j [Nm] (a number for every joint, or (n,)): the classical
    practice. :meth:`calibrate` sets them from a contact-free log."""

    per_joint: jax.Array | float

    def __init__(self, per_joint):
        self.per_joint = _check_scalar_or_joints("FixedThreshold per_joint", per_joint, positive=True)

    def resolve(self, observer, sample_time):
        return FixedThreshold(jnp.asarray(_per_joint("FixedThreshold per_joint", self.per_joint, observer.n_dof, positive=True)))

    def value(self, tstate, Sigma, K):
        return tstate, jnp.broadcast_to(self.per_joint, K.shape[:1])

    def log_values(self, Sigma, K):
        return jnp.broadcast_to(self.per_joint, K.shape[:2])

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
        level = _window_min(r, _check_debounce(debounce)).max(axis=0)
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
        start = _skip_samples(t, settling_time(observer, sample_time) if skip_s is None else _check_skip(skip_s))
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
        self.kappa = _check_scalar_or_joints("AdaptiveThreshold kappa", kappa)
        self.floor = _check_scalar_or_joints("AdaptiveThreshold floor", floor)
        self.noise = _check_scalar_or_joints("AdaptiveThreshold noise", noise)
        self.filter = filter
        self.use_covariance = use_covariance

    def resolve(self, observer, sample_time):
        n = observer.n_dof
        return AdaptiveThreshold(
            jnp.asarray(_per_joint("AdaptiveThreshold kappa", self.kappa, n)),
            jnp.asarray(_per_joint("AdaptiveThreshold floor", self.floor, n)),
            jnp.asarray(_noise_of(self.noise, observer, n)),
            filter=ResidualFilter.of(observer, sample_time),
            use_covariance=isinstance(observer.model, AbstractPosterior),
        )

    @property
    def needs_covariance(self) -> bool:
        return self.use_covariance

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

    verts = [_joint_matrices("pd", np.array(k), k_d, T) for k in (k_low, k_high)]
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
        self.noise = _check_scalar_or_joints("BoundThreshold noise", noise)
        self.floor = _check_scalar_or_joints("BoundThreshold floor", floor)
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
            self.delta, self.n_points, jnp.asarray(_noise_of(self.noise, observer, n)),
            jnp.asarray(_per_joint("BoundThreshold floor", self.floor, n)), c, beta=float(beta), s_d=float(s_d),
            L_d=float(L_d), gamma=float(gamma), c_in=float(c_in),
        )

    @property
    def needs_covariance(self) -> bool:
        return True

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
        """θ (T, n) of a whole log, as :meth:`AbstractThreshold.log_values`: the recursion
        v_k = γ v_{k−1} + c Δ_k over Δ (:meth:`error_bounds`, or ``error_bound`` when given)."""
        d = self.error_bounds(Sigma) if error_bound is None else error_bound
        s0 = self.init_state()

        def body(s, dk):
            v = self.gamma * s + self.c_in * dk
            return v, v

        _, rest = jax.lax.scan(body, s0, d[1:])
        v = jnp.concatenate([(self.gamma * s0 + self.c_in * d[0])[None], rest])
        return v[:, None] + jnp.broadcast_to(self.floor, K.shape[1:2])[None, :]

    def describe(self):
        d = {"kind": "bound", "delta": self.delta, "n_points": self.n_points, "lemma": 1 if self.constants is None else 2}
        for k in ("beta", "gamma", "c_in"):
            d[k] = getattr(self, k)
        if self.gamma is not None:
            d["steady_gain"] = self.c_in / (1.0 - self.gamma)
        return d


# ----------------------------------------------------------------------------- the decision
def _check_debounce(debounce):
    if int(debounce) != debounce or debounce < 1:
        raise OptionError(f"debounce must be an integer number of samples >= 1, got {debounce!r}.")
    return int(debounce)


def _check_skip(skip_s):
    try:
        value = float(skip_s)
    except (TypeError, ValueError):
        value = float("nan")
    if not (np.isfinite(value) and value >= 0.0):
        raise OptionError(f"skip_s must be a number of seconds >= 0 (the start-up calibration skips), got {skip_s!r}.")
    return value


def _check_release(release):
    if not (np.isfinite(release) and 0.0 < release <= 1.0):
        raise OptionError(f"release must be a fraction of the threshold in (0, 1], got {release!r}.")
    return float(release)


def _window_min(a, n):
    """Running minimum over the last n samples along axis 0; zero where fewer than n samples
    precede (no n consecutive significant samples yet). For non-negative a."""
    out = a.copy()
    for m in range(1, n):
        out[m:] = np.minimum(out[m:], a[:-m])
    out[: n - 1] = 0.0
    return out


class DetectorState(NamedTuple):
    observer: ObserverState
    """The observer's state."""
    threshold: jax.Array
    """The threshold's own state (the bound's filter v; zero otherwise)."""
    count: jax.Array
    """Consecutive significant samples per joint (n,)."""
    active: jax.Array
    """Whether a contact is being signalled."""
    link: jax.Array
    """The isolated link of the current contact (1-based; 0 = none)."""


class DetectorOutput(NamedTuple):
    r: jax.Array
    """The observer's residual (external-torque estimate) [Nm], (…, n)."""
    threshold: jax.Array
    """The per-joint threshold used [Nm], (…, n)."""
    contact: jax.Array
    """The contact flag (debounced, with hysteresis)."""
    link: jax.Array
    """The isolated link (1-based: the highest joint significant so far in the contact); 0 = none."""
    ratio: jax.Array
    """max_j |r_j| / θ_j: above 1 at a significant sample."""
    valid: jax.Array
    """False for a held (rejected) sample, as the observer flags it."""


def _decision(count, active, link, r, theta, debounce, release):
    """One sample of the decision (traceable): the new (count, active, link). The link is the
    highest joint significant for ``debounce`` samples so far in the contact."""
    a = jnp.abs(r)
    sig = a > theta
    count = jnp.where(sig, count + 1, 0)
    held = count >= debounce
    onset = jnp.any(held)
    new_active = jnp.where(active, jnp.any(a > release * theta), onset)
    n = r.shape[-1]
    highest = jnp.max(jnp.where(held, jnp.arange(1, n + 1), 0)).astype(link.dtype)
    return count, new_active, jnp.where(new_active, jnp.maximum(jnp.where(active, link, 0), highest), 0).astype(link.dtype)


def decision_ratios(r, threshold, *, debounce: int = 1):
    """``(ratio, held)``, each (T, n): |r_j|/θ_j and its minimum over the last ``debounce``
    samples (zero before that many): the inputs of :func:`decide_ratios`, computed once for a
    sweep of threshold scales."""
    debounce = _check_debounce(debounce)
    r, th = np.abs(np.asarray(r, dtype=np.float64)), np.asarray(threshold, dtype=np.float64)
    if r.ndim != 2 or th.shape != r.shape:
        raise DataError(f"decide: r and threshold must both have shape (T, n), got {r.shape} and {th.shape}.")
    ratio = r / th
    return ratio, _window_min(ratio, debounce)


def ratio_maxima(ratio, held):
    """``(held_max, ratio_max)``, each (T,): the largest ``held`` and ``ratio`` of each sample
    over the joints (NaN ignored, as the comparisons of :func:`decide_ratios` ignore it), for
    ``decide_ratios(..., maxima=...)`` over a sweep of scales."""
    return np.fmax.reduce(np.asarray(held), axis=1), np.fmax.reduce(np.asarray(ratio), axis=1)


def decide_ratios(ratio, held, *, scale: float = 1.0, release: float = 1.0, maxima=None):
    """The decision with the thresholds × ``scale`` from :func:`decision_ratios`:
    ``(contact (T,), link (T,))``, vectorised over events. ``maxima``: the
    :func:`ratio_maxima` of ``(ratio, held)`` when computed already (a sweep over scales)."""
    release = _check_release(release)
    T, n = ratio.shape
    held_max, ratio_max = ratio_maxima(ratio, held) if maxima is None else maxima
    joints = np.arange(1, n + 1)
    # a contact starts where some joint is significant for `debounce` samples and is released at
    # the first later sample where every joint is at or below the release level
    starts, offs = np.flatnonzero(held_max > scale), np.flatnonzero(~(ratio_max > release * scale))
    contact, link = np.zeros(T, dtype=bool), np.zeros(T, dtype=int)
    k = 0
    while True:
        i = np.searchsorted(starts, k)
        if i >= len(starts):
            break
        s = starts[i]
        j = np.searchsorted(offs, s + 1)
        e = offs[j] if j < len(offs) else T  # released at sample e (inactive there)
        contact[s:e] = True
        highest = np.where(held[s:e] > scale, joints, 0).max(axis=1)  # the highest significant joint
        link[s:e] = np.maximum.accumulate(highest)
        k = e
    return contact, link


def decide(r, threshold, *, debounce: int = 1, release: float = 1.0):
    """The decision over a whole log in NumPy, vectorised over events (equal to the detector's
    own, which the tests check): ``(contact (T,), link (T,))`` from the residual and the
    threshold (T, n), the first row counted as a sample. A fast path for threshold sweeps
    (:func:`decision_ratios` and :func:`decide_ratios` for many scales)."""
    ratio, held = decision_ratios(r, threshold, debounce=debounce)
    return decide_ratios(ratio, held, release=release)


# ----------------------------------------------------------------------------- the detector
class ContactDetector(eqx.Module):
    """Contact detection on a momentum observer's residual (module docstring).

    Args:
        observer: a :class:`~lagrangian_gp.observers.MomentumObserver` or
            :class:`~lagrangian_gp.observers.PDMomentumObserver` on any model.
        threshold: a :class:`FixedThreshold`, :class:`AdaptiveThreshold` or :class:`BoundThreshold`.
        sample_time: the nominal sample time [s] the thresholds' filter factors use.
        debounce: consecutive significant samples before a contact is signalled (≥ 1).
        release: a contact ends when every |r_j| ≤ release·θ_j (hysteresis; 1 = none).
        scale: per-joint factors on the threshold (:meth:`calibrate` sets them).
        measured_acceleration: Σ_τ(q, q̇, q̈) at the measured q̈ given to ``step``/``run``
            (offline) instead of the observer's estimate M̂⁻¹(τ_m + r_{k−1} − n̂) (online);
            default: as the observer's covariance-adaptive gain, else the estimate.
    """

    observer: AbstractMomentumObserver
    threshold: AbstractThreshold
    sample_time: float
    release: float
    scale: jax.Array
    debounce: int = eqx.field(static=True)
    measured_acceleration: bool = eqx.field(static=True)

    def __init__(self, observer, threshold, *, sample_time: float = 1e-3, debounce: int = 1, release: float = 1.0,
                 scale=1.0, measured_acceleration: bool | None = None):
        if not isinstance(observer, AbstractMomentumObserver):
            raise OptionError(f"observer must be a MomentumObserver or PDMomentumObserver, got {type(observer).__name__}.")
        if not isinstance(threshold, AbstractThreshold):
            raise OptionError(
                f"threshold must be a FixedThreshold, AdaptiveThreshold or BoundThreshold object, got {type(threshold).__name__} ({threshold!r:.40})."
            )
        if not (np.isfinite(sample_time) and sample_time > 0):
            raise OptionError(f"sample_time must be a positive number of seconds, got {sample_time!r}.")
        self.observer = observer
        self.sample_time = float(sample_time)
        self.debounce = _check_debounce(debounce)
        self.release = _check_release(release)
        self.scale = jnp.asarray(_per_joint("scale", scale, observer.n_dof, positive=True))
        gain = observer.gain
        if measured_acceleration is None:
            measured_acceleration = bool(gain.needs_covariance and gain.needs_measured_acceleration)
        self.measured_acceleration = bool(measured_acceleration)
        self.threshold = threshold.resolve(observer, self.sample_time)

    @property
    def n_dof(self) -> int:
        return self.observer.n_dof

    @property
    def _needs_sigma(self) -> bool:
        return self.threshold.needs_covariance or self.observer.gain.needs_covariance

    @property
    def _shares_sigma(self) -> bool:
        """Whether the gain's Σ_τ is the threshold's (same acceleration), computed once."""
        g = self.observer.gain
        return g.needs_covariance and g.needs_measured_acceleration == self.measured_acceleration

    def describe(self) -> dict:
        """The detector's settings as a JSON-able dict."""
        return {
            "observer": type(self.observer).__name__, "model": type(self.observer.model).__name__,
            "gain": type(self.observer.gain).__name__, "threshold": self.threshold.describe(),
            "scale": np.asarray(self.scale).tolist(), "sample_time_s": self.sample_time, "debounce": self.debounce,
            "release": self.release, "acceleration": "measured" if self.measured_acceleration else "estimate",
        }

    def init(self, t0, q0, dq0) -> DetectorState:
        """Detector state at the first sample (the observer's :meth:`init`; no contact)."""
        n = self.n_dof
        return DetectorState(self.observer.init(t0, q0, dq0), self.threshold.init_state(), jnp.zeros(n, jnp.int32),
                             jnp.array(False), jnp.array(0, jnp.int32))

    def step(self, state: DetectorState, t, q, dq, tau_m, ddq=None):
        """One sample: ``(state, t, q, dq, tau_m[, ddq]) -> (state, DetectorOutput)``, pure and
        jittable (``step = jax.jit(lambda *a: det.step(*a))``). Σ_τ is computed once per sample
        and shared by the covariance-adaptive gain and the threshold. Bad samples are held and
        flagged (``valid`` False, the decision state kept)."""
        obs = self.observer
        if self.measured_acceleration and ddq is None:
            raise DataError("this detector uses the measured acceleration: pass ddq to step().")
        ok, q_, dq_, ddq_ = obs.checked_sample(t, q, dq, tau_m, ddq)
        terms = obs.model.observer_terms(q_, dq_)
        Sigma, K = None, None
        if self._needs_sigma:
            M, _, _, n_hat = terms
            _, tau_, _ = obs.accepted_sample(state.observer, t, tau_m, ok)  # τ_m as the observer's step takes it
            ddq_sigma = ddq_ if self.measured_acceleration else acceleration_estimate(M, tau_, state.observer.r, n_hat)
            Sigma = obs.model.torque_covariance_at(q_, dq_, ddq_sigma)
            if self._shares_sigma:
                K = obs.gain.matrix_from_covariance(Sigma)
        obs_state, out = obs.step(state.observer, t, q, dq, tau_m, ddq=ddq, gain=K, terms=terms)
        tstate, theta = self.threshold.value(state.threshold, Sigma if self.threshold.needs_covariance else None, out.gain)
        theta = theta * self.scale
        count, active, link = _decision(state.count, state.active, state.link, out.r, theta, self.debounce, self.release)
        new = DetectorState(obs_state, tstate, count, active, link)
        v = out.valid
        new = DetectorState(obs_state, *(jnp.where(v, a, b) for a, b in zip(new[1:], state[1:])))
        ratio = jnp.max(jnp.abs(out.r) / theta)
        return new, DetectorOutput(out.r, theta, new.active, new.link, ratio, v)

    def run(self, t, q, dq, tau_m, ddq=None, *, observer_output: ObserverOutput | None = None, covariance=None,
            terms=None, error_bound=None) -> DetectorOutput:
        """Process a whole log: outputs (T, …), equal to :meth:`init` at the first sample and
        :meth:`step` on the rest (the first row shows r = 0 and the threshold there).

        ``observer_output`` (this log's ``observer.run``), ``covariance`` (Σ_τ (T, n, n) at the
        detector's accelerations) and ``terms`` (``observer.log_terms(q, dq)``) may be passed when
        computed already: several detectors on one log then share them. For a
        :class:`BoundThreshold`, ``error_bound`` (T,) is Δ(x_k) along the log
        (``detector.threshold.error_bounds(covariance)``), which bound detectors with the same
        constants (:meth:`BoundThreshold.same_error_bound`) share. Input errors raise as in the
        observer's ``run``.
        """
        obs, model, n = self.observer, self.observer.model, self.n_dof
        if self.measured_acceleration and ddq is None:
            raise DataError("this detector uses the measured acceleration: pass the log's ddq to run().")
        arrs = {}
        for k, v in (("q", q), ("dq", dq), ("tau_m", tau_m)) + ((("ddq", ddq),) if ddq is not None else ()):
            try:
                arrs[k] = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise DataError(f"run: {k} must be a numeric array ({exc}).") from None
        T = len(np.asarray(t))
        Sigma = None
        if covariance is not None:
            Sigma = np.asarray(covariance, dtype=np.float64)
            if Sigma.shape != (T, n, n):
                raise DataError(f"covariance must have shape (T, n, n) = ({T}, {n}, {n}); got {Sigma.shape}.")
        elif self._needs_sigma and self.measured_acceleration:
            Sigma = np.asarray(model.torque(arrs["q"], arrs["dq"], arrs["ddq"]).cov)
        if observer_output is None:
            gains = None
            if Sigma is not None and self._shares_sigma:
                gains = jax.vmap(obs.gain.matrix_from_covariance)(jnp.asarray(Sigma))
            observer_output = obs.run(t, arrs["q"], arrs["dq"], arrs["tau_m"], arrs.get("ddq"), gains=gains, terms=terms)
        out = observer_output
        r = np.asarray(out.r)
        if r.shape != (T, n):
            raise DataError(f"observer_output.r must have shape ({T}, {n}); got {r.shape}.")
        if self.threshold.needs_covariance and Sigma is None:
            # the step's acceleration estimate M̂⁻¹(τ_m + r_{k−1} − n̂), from the log's model terms
            M, _, _, n_hat = obs.log_terms(arrs["q"], arrs["dq"]) if terms is None else terms
            r_prev = np.concatenate([np.zeros((1, n)), r[:-1]])
            ddq_est = np.asarray(jnp.linalg.solve(M, (jnp.asarray(arrs["tau_m"] + r_prev) - n_hat)[..., None])[..., 0])
            Sigma = np.asarray(model.torque(arrs["q"], arrs["dq"], ddq_est).cov)
        S = jnp.asarray(Sigma) if self.threshold.needs_covariance else None
        if error_bound is None:
            theta = _log_thresholds(self.threshold, S, jnp.asarray(out.gain))
        else:
            if not isinstance(self.threshold, BoundThreshold):
                raise OptionError(f"error_bound is for a BoundThreshold; this detector's threshold is a {type(self.threshold).__name__}.")
            d = np.asarray(error_bound, dtype=np.float64)
            if d.shape != (T,) or not np.all(np.isfinite(d)):
                raise DataError(f"error_bound must be a finite (T,) = ({T},) array of Δ(x_k); got shape {d.shape}.")
            theta = _bound_thresholds(self.threshold, S, jnp.asarray(out.gain), jnp.asarray(d))
        theta = theta * self.scale[None, :]
        contact, link = _decide_scan(jnp.asarray(r), theta, jnp.asarray(out.valid), self.debounce, self.release)
        ratio = jnp.max(jnp.abs(jnp.asarray(r)) / theta, axis=1)
        return DetectorOutput(out.r, theta, contact, link, ratio, out.valid)

    def calibrate(self, t, q, dq, tau_m, ddq=None, *, margin: float = 1.2, skip_s: float | None = None,
                  **run_kwargs) -> ContactDetector:
        """The same detector with per-joint threshold scales set on a contact-free log: each joint's
        threshold becomes the smallest with no alarm on it, times ``margin`` (for any threshold
        kind: θ_j,k · c_j with c_j = margin · max_k of |r_j,k| / θ_j,k held for ``debounce``
        samples), over the samples after the observer's start-up (``skip_s`` seconds, default
        :func:`settling_time`)."""
        if not (np.isfinite(margin) and margin >= 1.0):
            raise OptionError(f"margin must be >= 1, got {margin!r}.")
        skip = settling_time(self.observer, self.sample_time) if skip_s is None else _check_skip(skip_s)
        out = self.run(t, q, dq, tau_m, ddq, **run_kwargs)
        start = _skip_samples(t, skip)
        ratio = np.abs(np.asarray(out.r)) / np.asarray(out.threshold)
        c = np.maximum(margin * (1.0 + 1e-9) * _window_min(ratio[start:], self.debounce).max(axis=0), 1e-12)
        return eqx.tree_at(lambda d: d.scale, self, self.scale * jnp.asarray(c))


@eqx.filter_jit
def _log_thresholds(threshold, Sigma, K):
    return threshold.log_values(Sigma, K)


@eqx.filter_jit
def _bound_thresholds(threshold, Sigma, K, error_bound):
    return threshold.log_values(Sigma, K, error_bound)


@eqx.filter_jit
def _decide_scan(r, theta, valid, debounce, release):
    n = r.shape[1]

    def body(st, x):
        rk, thk, vk = x
        count, active, link = st
        new = _decision(count, active, link, rk, thk, debounce, release)
        new = tuple(jnp.where(vk, a, b) for a, b in zip(new, st))
        return new, (new[1], new[2])

    st0 = (jnp.zeros(n, jnp.int32), jnp.array(False), jnp.array(0, jnp.int32))
    _, (c, lk) = jax.lax.scan(body, st0, (r[1:], theta[1:], valid[1:]))
    return jnp.concatenate([jnp.zeros(1, bool), c]), jnp.concatenate([jnp.zeros(1, jnp.int32), lk])


# ----------------------------------------------------------------------------- events and scores
@dataclasses.dataclass(frozen=True)
class Events:
    """Contact events of one log: index arrays into the log (``end`` is the last active sample),
    times [s], the peak residual norm [Nm] and the (isolated or labelled) link per event."""

    start: np.ndarray
    end: np.ndarray
    start_s: np.ndarray
    end_s: np.ndarray
    peak_Nm: np.ndarray
    link: np.ndarray

    def __len__(self) -> int:
        return int(len(self.start))


def _segments(flag):
    f = np.concatenate([[False], np.asarray(flag, dtype=bool), [False]])
    d = np.diff(f.astype(np.int8))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1


def contact_events(t, contact, link, r, *, r_norm=None) -> Events:
    """Events from per-sample detector outputs: each run of ``contact``, its start and end time,
    the peak ‖r‖ in it and the highest isolated link in it. ``r_norm``: ‖r‖ per sample (T,) when
    computed already (then ``r`` is not read)."""
    t, link = np.asarray(t), np.asarray(link)
    rn = np.linalg.norm(np.asarray(r), axis=-1) if r_norm is None else np.asarray(r_norm)
    s, e = _segments(contact)
    peak = np.array([rn[a : b + 1].max() for a, b in zip(s, e)]) if len(s) else np.zeros(0)
    lk = np.array([link[a : b + 1].max() for a, b in zip(s, e)], dtype=int) if len(s) else np.zeros(0, int)
    return Events(s, e, t[s], t[e], peak, lk)


def reference_events(t, *, contact=None, tau_ext=None, level: float = 0.1) -> Events:
    """The labelled contacts of a log: runs of ``contact`` > 0 (the label is the link, 0 = none),
    or else of ‖τ_ext‖ > ``level`` [Nm] with the highest joint whose |τ_ext_j| exceeds 10⁻⁶ of
    the event's peak as the link (a contact on link k leaves joints > k at zero)."""
    t = np.asarray(t)
    if contact is not None:
        c = np.asarray(contact)
        s, e = _segments(c > 0)
        lk = np.array([c[a : b + 1].max() for a, b in zip(s, e)], dtype=int) if len(s) else np.zeros(0, int)
        peak = np.full(len(s), np.nan)
        if tau_ext is not None:
            te = np.linalg.norm(np.asarray(tau_ext), axis=1)
            peak = np.array([te[a : b + 1].max() for a, b in zip(s, e)]) if len(s) else peak
        return Events(s, e, t[s], t[e], peak, lk)
    if tau_ext is None:
        raise DataError("reference_events needs contact labels or tau_ext.")
    te = np.abs(np.asarray(tau_ext))
    nrm = np.linalg.norm(te, axis=1)
    s, e = _segments(nrm > level)
    peak, lk = np.zeros(len(s)), np.zeros(len(s), dtype=int)
    for i, (a, b) in enumerate(zip(s, e)):
        seg = te[a : b + 1].max(axis=0)
        peak[i] = nrm[a : b + 1].max()
        lk[i] = int(np.flatnonzero(seg > 1e-6 * seg.max())[-1]) + 1
    return Events(s, e, t[s], t[e], peak, lk)


def score_events(t, detected: Events, reference: Events, *, grace_s: float = 0.5) -> dict:
    """Score detections against labelled contacts.

    A reference contact i is **detected** when a detected event overlaps [onset_i, end_i +
    grace]; its delay is the first signalled time in that window minus the onset, its isolation
    is correct when that event's link equals the label. A detected event overlapping no such
    window is a **false alarm**; the rate is per minute of the log outside the windows.

    Returns a dict of summary scores and per-reference arrays ``detected``, ``delay_s``, ``link``.
    """
    t = np.asarray(t)
    T = len(t)
    dt = float(np.median(np.diff(t))) if T > 1 else 0.0
    w_end = np.searchsorted(t, reference.end_s + grace_s, side="right") - 1 if len(reference) else np.zeros(0, int)
    hit = np.zeros(len(reference), dtype=bool)
    delay = np.full(len(reference), np.nan)
    iso = np.zeros(len(reference), dtype=int)
    matched = np.zeros(len(detected), dtype=bool)
    for i in range(len(reference)):
        a, b = reference.start[i], w_end[i]
        ov = np.flatnonzero((detected.start <= b) & (detected.end >= a))
        if len(ov):
            hit[i] = True
            matched[ov] = True
            j = ov[0]
            delay[i] = max(t[detected.start[j]] - t[a], 0.0)
            iso[i] = detected.link[j]
    covered = np.zeros(T, dtype=bool)
    for a, b in zip(reference.start, w_end):
        covered[a : b + 1] = True
    free_min = (np.count_nonzero(~covered) * dt) / 60.0
    n_fa = int(np.count_nonzero(~matched))
    d = delay[hit]
    out = {
        "n_reference": int(len(reference)),
        "n_detected_events": int(len(detected)),
        "n_reference_detected": int(hit.sum()),
        "detection_rate": float(hit.mean()) if len(reference) else float("nan"),
        "false_alarms": n_fa,
        "free_minutes": free_min,
        "false_alarms_per_min": n_fa / free_min if free_min > 0 else float("nan"),
        "delay_median_s": float(np.median(d)) if len(d) else float("nan"),
        "delay_p95_s": float(np.percentile(d, 95)) if len(d) else float("nan"),
        "isolation_accuracy": float(np.mean(iso[hit] == reference.link[hit])) if hit.any() else float("nan"),
        "grace_s": grace_s,
    }
    return out | {"detected": hit, "delay_s": delay, "link": iso}
