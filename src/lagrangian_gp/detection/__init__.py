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
* :class:`RateThreshold` ``(rate_per_min, window_s)``: θ_j,k = λ c_j σ_j(K_k), the residual in
  units of its noise response, with the per-joint scales c_j and the level λ calibrated on
  contact-free motion (split-conformal quantile or a Gumbel fit of window maxima) so that free
  motion alarms at the chosen rate; :meth:`ContactDetector.calibrate` sets them;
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

Modules: :mod:`~lagrangian_gp.detection.thresholds`, :mod:`~lagrangian_gp.detection.decision`,
:mod:`~lagrangian_gp.detection.rate`, :mod:`~lagrangian_gp.detection.detector`,
:mod:`~lagrangian_gp.detection.events` (the residual
filter they share with payload identification: :mod:`lagrangian_gp.observers.residual_filter`).
"""

from ..observers.residual_filter import ResidualFilter as ResidualFilter
from ..observers.residual_filter import settling_time as settling_time
from .decision import decide as decide
from .decision import decide_scales as decide_scales
from .decision import decide_ratios as decide_ratios
from .decision import decision_ratios as decision_ratios
from .decision import ratio_maxima as ratio_maxima
from .detector import ContactDetector as ContactDetector
from .detector import DetectorOutput as DetectorOutput
from .detector import DetectorState as DetectorState
from .events import Events as Events
from .events import contact_events as contact_events
from .events import reference_events as reference_events
from .events import score_events as score_events
from .rate import RateCalibration as RateCalibration
from .rate import RateThreshold as RateThreshold
from .rate import required_windows as required_windows
from .thresholds import AbstractThreshold as AbstractThreshold
from .thresholds import AdaptiveThreshold as AdaptiveThreshold
from .thresholds import BoundThreshold as BoundThreshold
from .thresholds import FixedThreshold as FixedThreshold

__all__ = [
    "AbstractThreshold",
    "FixedThreshold",
    "AdaptiveThreshold",
    "BoundThreshold",
    "RateThreshold",
    "RateCalibration",
    "required_windows",
    "ContactDetector",
    "DetectorState",
    "DetectorOutput",
    "ResidualFilter",
    "Events",
    "decide",
    "decide_scales",
    "decision_ratios",
    "decide_ratios",
    "ratio_maxima",
    "contact_events",
    "settling_time",
    "reference_events",
    "score_events",
]
