# SPDX-License-Identifier: MIT
"""The contact detector: a momentum observer, a threshold and the decision, streaming
(``init`` / ``step``) or over a whole log (``run``)."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_segments, moved_keywords
from ..errors import DataError, OptionError
from ..observers import AbstractMomentumObserver, ObserverOutput, ObserverState
from ..observers.momentum import acceleration_estimate, run_observer
from ..observers.residual_filter import settling_time
from .checks import check_debounce, check_release, check_skip, per_joint, skip_samples
from .decision import decide_scan, decision_step, window_min
from .rate import RateThreshold
from .thresholds import AbstractThreshold, BoundThreshold

__all__ = ["ContactDetector", "DetectorState", "DetectorOutput"]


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
                f"threshold must be a FixedThreshold, AdaptiveThreshold, BoundThreshold or RateThreshold object, got {type(threshold).__name__} ({threshold!r:.40})."
            )
        if not (np.isfinite(sample_time) and sample_time > 0):
            raise OptionError(f"sample_time must be a positive number of seconds, got {sample_time!r}.")
        self.observer = observer
        self.sample_time = float(sample_time)
        self.debounce = check_debounce(debounce)
        self.release = check_release(release)
        self.scale = jnp.asarray(per_joint("scale", scale, observer.n_dof, positive=True))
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
        """Detector state at the first sample (the observer's :meth:`init`, with its checks; no contact)."""
        self._check_ready()
        return self._with_observer_state(self.observer.init(t0, q0, dq0))

    def initial_state(self, t0, q0, dq0) -> DetectorState:
        """:meth:`init` without its host checks (traceable: what an exported step starts from)."""
        return self._with_observer_state(self.observer.initial_state(t0, q0, dq0))

    def _with_observer_state(self, obs_state) -> DetectorState:
        return DetectorState(obs_state, self.threshold.init_state(), jnp.zeros(self.n_dof, jnp.int32), jnp.array(False),
                             jnp.array(0, jnp.int32))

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
            history = obs.presliding_step(state.observer, q_)
            n_hat = n_hat if history is None else n_hat + history[1]  # as the observer's step takes n̂
            _, tau_, _ = obs.accepted_sample(state.observer, t, tau_m, ok)  # τ_m as the observer's step takes it
            ddq_sigma = ddq_ if self.measured_acceleration else acceleration_estimate(M, tau_, state.observer.r, n_hat)
            Sigma = obs.model.torque_covariance_at(q_, dq_, ddq_sigma)
            if self._shares_sigma:
                K = obs.gain.matrix_from_covariance(Sigma)
        obs_state, out = obs.step(state.observer, t, q, dq, tau_m, ddq=ddq, gain=K, terms=terms)
        decided, theta = _threshold_and_decision(self.threshold, self.scale, self.debounce, self.release, tuple(state[1:]), out.r,
                                                 Sigma if self.threshold.needs_covariance else None, out.gain, out.valid)
        new = DetectorState(obs_state, *decided)
        ratio = jnp.max(jnp.abs(out.r) / theta)
        return new, DetectorOutput(out.r, theta, new.active, new.link, ratio, out.valid)

    def run(self, t, q, dq, tau_m, ddq=None, *, segments=None, **shared) -> DetectorOutput:
        """Process a whole log: outputs (T, …), equal to :meth:`init` at the first sample and
        :meth:`step` on the rest (the first row shows r = 0 and the threshold there). Input
        errors raise as in the observer's ``run``.

        ``segments``: ``(start, stop)`` index ranges of a log's contiguous pieces (a log with
        gaps, :attr:`lagrangian_gp.data.RobotLog.segments`): the detector restarts at each
        (observer and decision from their initial state), exactly as runs on the pieces cut by
        hand, and the outputs are concatenated; a piece of one sample is flagged invalid.

        (The keywords ``observer_output``, ``covariance``, ``terms`` and ``error_bound``, for
        sharing computations between detectors on one log, moved to
        :func:`lagrangian_gp.internal.run_detector`; here they still work, with a
        DeprecationWarning, for one release.)
        """
        moved_keywords("ContactDetector.run", shared, SHARED_RUN_KEYWORDS, "lagrangian_gp.internal.run_detector")
        if segments is not None:
            if shared:
                raise OptionError("segments and precomputed observer outputs cannot be combined: give one or the other.")
            self._check_ready()
            return self._run_segments(t, q, dq, tau_m, ddq, segments)
        return run_detector(self, t, q, dq, tau_m, ddq, **shared)

    def _check_ready(self):
        if isinstance(self.threshold, RateThreshold) and not self.threshold.calibrated:
            raise OptionError(
                "this detector's threshold is set by a false-alarm rate and is not calibrated yet: call "
                "detector.calibrate(t, q, dq, tau_m) on contact-free motion first (lgp detect: --calibrate FREE_LOG or "
                "--calibrate-first SECONDS).")

    def _run_segments(self, t, q, dq, tau_m, ddq, segments):
        t = np.asarray(t)
        segs = check_segments(segments, len(t))
        outs = []
        for a, b in segs:
            if b - a < 2:  # nothing to integrate: r = 0, flagged invalid
                n = self.n_dof
                z = jnp.zeros((b - a, n))
                outs.append(DetectorOutput(z, z + jnp.inf, jnp.zeros(b - a, bool), jnp.zeros(b - a, jnp.int32),
                                           jnp.zeros(b - a), jnp.zeros(b - a, bool)))
                continue
            outs.append(self._run(t[a:b], *_piece((q, dq, tau_m, ddq), a, b)))
        return DetectorOutput(*(jnp.concatenate([jnp.asarray(o[i]) for o in outs]) for i in range(len(outs[0]))))

    def _run(self, t, q, dq, tau_m, ddq=None, *, observer_output=None, covariance=None, terms=None, error_bound=None):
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
            observer_output = run_observer(obs, t, arrs["q"], arrs["dq"], arrs["tau_m"], arrs.get("ddq"), gains=gains, terms=terms)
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
        if self.threshold.adapts:  # the threshold learns from the decided samples: one scan with the decision
            theta, contact, link = _adaptive_scan(self.threshold, jnp.asarray(r), jnp.asarray(out.gain), jnp.asarray(out.valid),
                                                  self.scale, self.debounce, self.release)
            ratio = jnp.max(jnp.abs(jnp.asarray(r)) / theta, axis=1)
            return DetectorOutput(out.r, theta, contact, link, ratio, out.valid)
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
        contact, link = decide_scan(jnp.asarray(r), theta, jnp.asarray(out.valid), self.debounce, self.release)
        ratio = jnp.max(jnp.abs(jnp.asarray(r)) / theta, axis=1)
        return DetectorOutput(out.r, theta, contact, link, ratio, out.valid)

    def calibrate(self, t, q, dq, tau_m, ddq=None, *, margin: float = 1.2, skip_s: float | None = None, segments=None,
                  **shared) -> ContactDetector:
        """The same detector calibrated on contact-free motion, over the samples after the
        observer's start-up in each segment (``skip_s`` seconds, default :func:`settling_time`;
        ``segments`` as in :meth:`run`, default the whole log):

        * a :class:`~lagrangian_gp.detection.RateThreshold`: its per-joint scales and level for
          the threshold's false-alarm rate (:meth:`RateThreshold.calibrate_scores`; ``margin``
          is not used). DataError when there is too little free motion for the rate.
        * any other threshold: per-joint scales, each joint's threshold the smallest with no
          alarm on the log, times ``margin`` (θ_j,k · c_j with c_j = margin · max_k of
          |r_j,k| / θ_j,k held for ``debounce`` samples).

        (``observer_output`` and ``covariance`` of the log, when computed already, moved to
        :func:`lagrangian_gp.internal.calibrate_detector`; deprecated here.)
        """
        moved_keywords("ContactDetector.calibrate", shared, ("observer_output", "covariance"), "lagrangian_gp.internal.calibrate_detector")
        return calibrate_detector(self, t, q, dq, tau_m, ddq, margin=margin, skip_s=skip_s, segments=segments, **shared)

    def _calibrate(self, t, q, dq, tau_m, ddq, margin, skip_s, segments, run_kwargs) -> ContactDetector:
        if not (np.isfinite(margin) and margin >= 1.0):
            raise OptionError(f"margin must be >= 1, got {margin!r}.")
        skip = settling_time(self.observer, self.sample_time) if skip_s is None else check_skip(skip_s)
        t = np.asarray(t)
        segs = check_segments([(0, len(t))] if segments is None else segments, len(t))
        ratios = []
        for a, b in segs:
            if b - a < 2 or t[b - 1] - t[a] <= skip:
                continue
            out = self._run(t[a:b], *_piece((q, dq, tau_m, ddq), a, b), **run_kwargs)
            start = skip_samples(t[a:b], skip)
            ratios.append((np.abs(np.asarray(out.r)) / np.asarray(out.threshold))[start:])
        if not ratios:
            raise DataError(f"the calibration log has no piece longer than the observer's start-up ({skip:.3g} s) that "
                            "calibration skips; record a longer contact-free log or pass skip_s=0.")
        if isinstance(self.threshold, RateThreshold):
            thr = self.threshold
            if thr.calibrated:  # recalibration: ratios to the uncalibrated spread
                ratios = [r * (thr.level * np.asarray(thr.joint_scale)) for r in ratios]
            thr = thr.calibrate_scores(ratios, self.sample_time, debounce=self.debounce)
            return eqx.tree_at(lambda d: d.threshold, self, thr)
        c = np.maximum(margin * (1.0 + 1e-9) * np.max([window_min(r, self.debounce).max(axis=0) for r in ratios], axis=0), 1e-12)
        return eqx.tree_at(lambda d: d.scale, self, self.scale * jnp.asarray(c))


SHARED_RUN_KEYWORDS = ("observer_output", "covariance", "terms", "error_bound")


def run_detector(detector: ContactDetector, t, q, dq, tau_m, ddq=None, *, observer_output: ObserverOutput | None = None,
                 covariance=None, terms=None, error_bound=None) -> DetectorOutput:
    """``detector.run(t, q, dq, tau_m, ddq)`` on one contiguous log with computations shared
    between detectors on it (:mod:`lagrangian_gp.internal`): ``observer_output`` (this log's
    ``observer.run``), ``covariance`` (Σ_τ (T, n, n) at the detector's accelerations) and
    ``terms`` (``observer.log_terms(q, dq)``) when computed already; for a
    :class:`BoundThreshold`, ``error_bound`` (T,), Δ(x_k) along the log
    (``detector.threshold.error_bounds(covariance)``), which bound detectors with the same
    constants (:meth:`BoundThreshold.same_error_bound`) share."""
    detector._check_ready()
    return detector._run(t, q, dq, tau_m, ddq, observer_output=observer_output, covariance=covariance, terms=terms,
                         error_bound=error_bound)


def calibrate_detector(detector: ContactDetector, t, q, dq, tau_m, ddq=None, *, margin: float = 1.2, skip_s: float | None = None,
                       segments=None, observer_output: ObserverOutput | None = None, covariance=None) -> ContactDetector:
    """``detector.calibrate(...)`` with the log's ``observer_output`` and ``covariance`` when
    computed already (:func:`run_detector`; a log of one segment)."""
    shared = {k: v for k, v in (("observer_output", observer_output), ("covariance", covariance)) if v is not None}
    if shared and segments is not None and len(segments) != 1:
        raise OptionError("precomputed observer outputs cover one contiguous log: calibrate a log with gaps without them.")
    return detector._calibrate(t, q, dq, tau_m, ddq, margin, skip_s, segments, shared)


def _piece(arrays, a, b):
    """Samples a..b of each array (``None`` stays ``None``)."""
    return tuple(None if x is None else np.asarray(x)[a:b] for x in arrays)


def _threshold_and_decision(threshold, scale, debounce, release, decided, r, Sigma, K, valid):
    """The threshold and the decision at one sample, after the observer: ``decided`` = (the
    threshold's state, count, active, link) before it; returns ``(decided after, θ)``, the state
    held where the sample is not ``valid``. The one step the streaming detector and the scan of a
    learning threshold share."""
    tstate, count, active, link = decided
    tstate_v, theta0 = threshold.value(tstate, Sigma, K)
    theta = theta0 * scale
    count_n, active_n, link_n = decision_step(count, active, link, r, theta, debounce, release)
    new = (threshold.update(tstate_v, r, theta0, active_n, valid), count_n, active_n, link_n)
    held = tuple(jax.tree_util.tree_map(lambda a, b: jnp.where(valid, a, b), x, y) for x, y in zip(new, decided))
    return held, theta


@eqx.filter_jit
def _adaptive_scan(threshold, r, K, valid, scale, debounce, release):
    """θ, contact and link of a log for a threshold that learns as it runs: the detector's
    :meth:`~ContactDetector.step` after the observer (:func:`_threshold_and_decision`) over the
    samples after the first, from the initial states."""
    n = r.shape[1]
    ts0 = threshold.init_state()
    theta_first = threshold.value(ts0, None, K[0])[1] * scale

    def body(decided, x):
        rk, Kk, vk = x
        new, th = _threshold_and_decision(threshold, scale, debounce, release, decided, rk, None, Kk, vk)
        return new, (th, new[2], new[3])

    st0 = (ts0, jnp.zeros(n, jnp.int32), jnp.array(False), jnp.array(0, jnp.int32))
    _, (th, c, lk) = jax.lax.scan(body, st0, (r[1:], K[1:], valid[1:]))
    return (jnp.concatenate([theta_first[None], th]), jnp.concatenate([jnp.zeros(1, bool), c]),
            jnp.concatenate([jnp.zeros(1, jnp.int32), lk]))


@eqx.filter_jit
def _log_thresholds(threshold, Sigma, K):
    return threshold.log_values(Sigma, K)


@eqx.filter_jit
def _bound_thresholds(threshold, Sigma, K, error_bound):
    return threshold.log_values(Sigma, K, error_bound)


