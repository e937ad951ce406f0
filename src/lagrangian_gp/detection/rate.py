# SPDX-License-Identifier: MIT
r"""A threshold calibrated to a stated false-alarm rate (``docs/theory.md``, "Alarms at a chosen rate").

The score of sample k is the observer's residual per joint in units of a cheap spread,

.. math:: s_{j,k} = \frac{|r_{j,k}|}{c_j\,\sigma_j(K_k)}, \qquad
          \sigma_j(K) = \sqrt{g_{2,j}(K)\,\sigma^2_{n,j}},

σ_j the residual filter's stationary response to the model's torque noise (its squared H₂ norm
g₂ at the gain of the step; σ²_n = 1 for a model without a noise level) and c_j a per-joint
scale from the calibration data (the median over windows of the joint's own window maximum, so
that every joint trips alike). Reduced over the joints and the debounce as the decision does
(H_k = max_j min over the last ``debounce`` samples of s_j), the score's maxima over windows of
``window_s`` seconds of contact-free motion set one level λ: θ_j,k = λ c_j σ_j(K_k).

* ``method="conformal"`` (default): λ is the ⌈(n + 1)(1 − p)⌉-th smallest of the n calibration
  window maxima, p = R · window_s / 60. Under exchangeable windows the probability that a new
  window of free motion alarms is at most p (and at least p − 1/(n + 1)): at most R alarms
  per minute, counting alarms that start within ``window_s`` of the previous one's start as one
  (:func:`~lagrangian_gp.detection.contact_events` ``merge_s``). It needs n ≥ (1 − p)/p windows.
* ``method="evt"``: a Gumbel distribution fitted to the window maxima (block maxima of a
  light-tailed score), λ its (1 − p) quantile: rates beyond the data's conformal reach, down to
  a tenth of it, on at least :data:`MIN_EVT_WINDOWS` windows.

``recalibrate=True`` follows slow drift online: the threshold keeps the last n window maxima
(those of its calibration to begin with); every window of the running log replaces the oldest,
and the level becomes the same order statistic of the kept maxima (the conformal level on the
most recent motion; for ``evt`` the highest order statistic the kept maxima hold). A window
whose maximum exceeds ``contact_factor`` times the level is taken for a contact and left out, so
contacts do not raise the level; false alarms (just above the level) are kept, or the level
could only fall.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import DataError, OptionError
from ..observers.residual_filter import ResidualFilter
from ..options import RateMethod, rate_window
from ..posterior.base import AbstractPosterior
from .checks import check_debounce, per_joint
from .decision import window_min
from .thresholds import AbstractThreshold

MAX_KEPT_WINDOWS = 3600
"""The most window maxima an online-recalibrating threshold keeps (an hour of 1 s windows)."""

__all__ = ["MAX_KEPT_WINDOWS", "RateThreshold", "RateCalibration", "RATE_METHODS", "MIN_EVT_WINDOWS", "EVT_REACH", "required_windows",
           "window_maxima", "window_samples", "conformal_order", "conformal_level", "gumbel_level", "check_rate"]

RATE_METHODS = RateMethod.values()
MIN_EVT_WINDOWS = 30
"""The fewest calibration windows a Gumbel fit takes."""
EVT_REACH = 10.0
"""How far below the conformal reach (1/(n+1) per window) the Gumbel fit may extrapolate."""


def check_rate(rate_per_min, window_s):
    """The rate R [alarms/min] and window [s], checked: ``(R, window_s, p)`` with p = R·window/60
    (:func:`lagrangian_gp.options.rate_window`)."""
    return rate_window(rate_per_min, window_s)


def conformal_order(n: int, p: float) -> int:
    """k = ⌈(n + 1)(1 − p)⌉: the order statistic of n window maxima that a new window exceeds with
    probability at most p (it exists when k ≤ n)."""
    return math.ceil((n + 1) * (1.0 - p) - 1e-9)


def window_samples(window_s: float, sample_time: float) -> int:
    """Samples per rate window at the sample time (at least one)."""
    return max(int(round(float(window_s) / float(sample_time))), 1)


def _check_method(method: str) -> str:
    return RateMethod.parse(method, "the rate method").value


def required_windows(rate_per_min, window_s, method: str = "conformal") -> int:
    """The fewest calibration windows a rate needs: conformal ⌈(1 − p)/p⌉ (so that the
    ⌈(n + 1)(1 − p)⌉-th of n maxima exists); EVT the larger of :data:`MIN_EVT_WINDOWS` and
    (1 − p)/(p · EVT_REACH)."""
    _, _, p = check_rate(rate_per_min, window_s)
    if _check_method(method) == "evt":
        return max(MIN_EVT_WINDOWS, math.ceil((1.0 - p) / (p * EVT_REACH) - 1e-9))
    return max(math.ceil((1.0 - p) / p - 1e-9), 1)  # the smallest n with conformal_order(n, p) ≤ n


def window_maxima(scores, window: int):
    """The maxima of ``scores`` (each (T_i,), one per segment) over consecutive windows of
    ``window`` samples; a segment's last, partial window is left out."""
    out = []
    for s in scores:
        s = np.asarray(s, dtype=np.float64)
        m = len(s) // window
        if m:
            out.append(s[: m * window].reshape(m, window).max(axis=1))
    return np.concatenate(out) if out else np.zeros(0)


def conformal_level(maxima, p):
    """The ⌈(n + 1)(1 − p)⌉-th smallest of the n window maxima: P(a new window's maximum
    exceeds it) ≤ p for exchangeable windows. DataError when n is too small."""
    m = np.sort(np.asarray(maxima, dtype=np.float64))
    k = conformal_order(len(m), p)
    if k > len(m) or len(m) == 0:
        raise DataError(f"{len(m)} windows cannot set a level exceeded with probability {p:.3g}: at least "
                        f"{math.ceil((1.0 - p) / p - 1e-9)} are needed.")
    return float(m[k - 1])


def gumbel_level(maxima, p):
    """``(level, loc, scale)``: the (1 − p) quantile of a Gumbel distribution fitted to the window
    maxima by maximum likelihood (scipy.stats.gumbel_r)."""
    from scipy import stats

    m = np.asarray(maxima, dtype=np.float64)
    loc, scale = stats.gumbel_r.fit(m)
    if not (np.isfinite(loc) and np.isfinite(scale) and scale > 0):
        raise DataError(f"the Gumbel fit to {len(m)} window maxima failed (loc {loc!r}, scale {scale!r}); use the conformal method.")
    return float(stats.gumbel_r.ppf(1.0 - p, loc, scale)), float(loc), float(scale)


@dataclasses.dataclass(frozen=True)
class RateCalibration:
    """What a rate calibration used and found (all JSON-able through :meth:`to_dict`)."""

    method: str
    n_windows: int
    required_windows: int
    free_minutes: float
    level: float
    segments: int
    calibration_rate_per_min: float
    """The alarm windows per minute on the calibration data itself at the level."""
    gumbel: tuple | None = None
    """``(loc, scale)`` of the EVT fit."""

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["gumbel"] = None if self.gumbel is None else {"loc": self.gumbel[0], "scale": self.gumbel[1]}
        return d


class RateThreshold(AbstractThreshold):
    """θ_j,k = λ c_j σ_j(K_k), with λ and c_j calibrated on contact-free motion so that free motion
    alarms at ``rate_per_min`` (module docstring). Made with the rate; a
    :class:`~lagrangian_gp.detection.ContactDetector` with it must be calibrated
    (:meth:`~lagrangian_gp.detection.ContactDetector.calibrate`) before it runs.

    Args:
        rate_per_min: the false-alarm rate R [alarms per minute of contact-free motion].
        window_s: the window [s] over which the score's maxima are taken; alarms starting within
            it of the previous one are one alarm. Long against the residual filter's settling
            time, short against 1/R.
        method: ``"conformal"`` or ``"evt"``.
        noise: torque-noise variance σ²_n [Nm²] per joint in the spread; default the L-GP's
            torque noise, or 1 for a model without one (c_j carries the units).
    """

    rate_per_min: float
    window_s: float
    method: str = eqx.field(static=True)
    noise: jax.Array | float | None
    level: float | None
    joint_scale: jax.Array | None
    filter: ResidualFilter | None
    calibration: RateCalibration | None = eqx.field(static=True)
    recalibrate: bool = eqx.field(static=True)
    kept: jax.Array | None
    """Online recalibration: the window maxima kept (the calibration's last ones to begin with)."""
    order: int = eqx.field(static=True)
    """Online recalibration: the level is the ``order``-th smallest kept maximum (1-based)."""
    window: int = eqx.field(static=True)
    """Samples per window (the sample time's)."""
    debounce: int = eqx.field(static=True)
    contact_factor: float = eqx.field(static=True)
    """Online recalibration: a window whose maximum exceeds this many levels is a contact, not kept."""

    def __init__(self, rate_per_min=1.0, window_s=1.0, method="conformal", noise=None, *, level=None, joint_scale=None,
                 filter=None, calibration=None, recalibrate: bool = False, kept=None, order: int = 0, window: int = 0,
                 debounce: int = 1, contact_factor: float = 2.0):  # noqa: A002
        if not (math.isfinite(float(contact_factor)) and float(contact_factor) > 1.0):
            raise OptionError(f"contact_factor must be a number > 1 (a window above that many levels is a contact), got {contact_factor!r}.")
        self.contact_factor = float(contact_factor)
        self.rate_per_min, self.window_s, _ = check_rate(rate_per_min, window_s)
        self.method = _check_method(method)
        if noise is not None:
            a = np.asarray(noise, dtype=np.float64)
            if not (a.ndim <= 1 and np.all(np.isfinite(a)) and np.all(a > 0)):
                raise OptionError(f"RateThreshold noise must be a positive variance [Nm²] (a number or one per joint), got {noise!r:.60}.")
        self.noise = noise
        self.level, self.joint_scale, self.filter, self.calibration = level, joint_scale, filter, calibration
        self.recalibrate, self.kept, self.order, self.window, self.debounce = bool(recalibrate), kept, int(order), int(window), int(debounce)

    @property
    def calibrated(self) -> bool:
        return self.level is not None

    def resolve(self, observer, sample_time):
        n = observer.n_dof
        model = observer.model
        if self.noise is not None:
            noise = per_joint("RateThreshold noise", self.noise, n, positive=True)
        elif isinstance(model, AbstractPosterior):
            noise = np.maximum(np.diag(np.asarray(model.noise.tau)), np.finfo(float).tiny)
        else:
            noise = np.ones(n)
        scale = None if self.joint_scale is None else jnp.asarray(per_joint("joint_scale", self.joint_scale, n, positive=True))
        return RateThreshold(self.rate_per_min, self.window_s, self.method, jnp.asarray(noise), level=self.level,
                             joint_scale=scale, filter=ResidualFilter.of(observer, sample_time), calibration=self.calibration,
                             recalibrate=self.recalibrate, kept=self.kept, order=self.order,
                             window=window_samples(self.window_s, sample_time), debounce=self.debounce,
                             contact_factor=self.contact_factor)

    @property
    def needs_covariance(self) -> bool:
        return False

    def init_state(self):
        if not self.adapts:
            return jnp.zeros(())
        n = self.noise.shape[0]
        # (kept maxima, next slot, window max, samples in the window, level, the last `debounce` ratios)
        return (self.kept, jnp.array(0, jnp.int32), jnp.zeros(()), jnp.array(0, jnp.int32),
                jnp.asarray(self.level, dtype=jnp.float64), jnp.zeros((self.debounce, n)))

    @property
    def adapts(self) -> bool:
        return bool(self.recalibrate and self.kept is not None)

    def update(self, tstate, r, theta, active, valid):
        """Online recalibration (``recalibrate``): the window's maximum score, and at the window's
        end (unless it looks like a contact) the kept maxima and the level."""
        if not self.adapts:
            return tstate
        kept, slot, wmax, wn, level, recent = tstate
        ratio = jnp.abs(r) / (theta / level)  # |r_j| / (c_j σ_j)
        recent = jnp.where(valid, jnp.concatenate([recent[1:], ratio[None]]), recent)
        score = jnp.max(jnp.min(recent, axis=0))
        wmax = jnp.where(valid, jnp.maximum(wmax, score), wmax)
        wn = wn + valid.astype(jnp.int32)
        end = wn >= self.window

        def close(args):
            kept, slot, level = args
            keep = wmax <= self.contact_factor * level
            kept = jnp.where(keep, kept.at[slot].set(wmax), kept)
            slot = jnp.where(keep, (slot + 1) % kept.shape[0], slot)
            return kept, slot, jnp.where(keep, jnp.sort(kept)[self.order - 1], level)

        kept, slot, level = jax.lax.cond(end, close, lambda a: a, (kept, slot, level))
        zero = jnp.zeros_like(wmax)
        return (kept, slot, jnp.where(end, zero, wmax), jnp.where(end, 0, wn), level, recent)

    def spread(self, K):
        """σ_j(K) (n,): the residual's stationary standard deviation under the torque noise."""
        return jnp.sqrt(self.filter.h2_squared(K) * self.noise)

    def value(self, tstate, Sigma, K):
        if self.adapts:
            level = tstate[4]  # the online level
        else:
            level = 1.0 if self.level is None else self.level
        scale = 1.0 if self.joint_scale is None else self.joint_scale
        return tstate, level * scale * self.spread(K)

    def log_values(self, Sigma, K):
        return jax.vmap(lambda k: self.value(0.0, None, k)[1])(K)

    def describe(self):
        d = {"kind": "rate", "false_alarm_rate_per_min": self.rate_per_min, "window_s": self.window_s, "method": self.method,
             "recalibrate": self.recalibrate, "contact_factor": self.contact_factor if self.recalibrate else None,
             "level": self.level, "noise": None if self.noise is None else np.asarray(self.noise, dtype=float).reshape(-1).tolist(),
             "joint_scale": None if self.joint_scale is None else np.asarray(self.joint_scale, dtype=float).tolist()}
        if self.calibration is not None:
            d["calibration"] = self.calibration.to_dict()
        return d

    def calibrate_scores(self, ratios, sample_time: float, *, debounce: int = 1) -> RateThreshold:
        """This (resolved) threshold with c_j and λ set from contact-free ratios |r_j|/σ_j, one
        (T_i, n) array per segment of free motion after the observer's start-up. DataError when
        the data holds fewer windows than the rate needs (the message says how much)."""
        debounce = check_debounce(debounce)
        R, w, p = check_rate(self.rate_per_min, self.window_s)
        win = window_samples(w, sample_time)
        need = required_windows(R, w, self.method)
        ratios = [np.nan_to_num(np.abs(np.asarray(a, dtype=np.float64)), nan=0.0, posinf=0.0) for a in ratios]
        held = [window_min(a, debounce) for a in ratios if len(a)]
        n_win = sum(len(h) // win for h in held)
        minutes = n_win * w / 60.0
        if n_win < need:
            raise DataError(
                f"a false-alarm rate of {R:g}/min with {w:g} s windows needs at least {need} windows of contact-free motion "
                f"({need * w:.0f} s after the observer's start-up in each segment, {self.method} method); the calibration "
                f"data has {sum(len(h) for h in held) * float(sample_time):.1f} s ({n_win} windows). Record more free motion, "
                f"allow a higher rate"
                + ("" if self.method == "evt" else ", or use the evt method") + ".")
        per_joint_max = np.stack([window_maxima([h[:, j] for h in held], win) for j in range(held[0].shape[1])], axis=1)
        c = np.median(per_joint_max, axis=0)
        c = np.where(c > 0, c, max(float(c.max()), 1e-300))
        scores = [np.max(h / c, axis=1) for h in held]
        maxima = window_maxima(scores, win)
        gumbel = None
        if self.method == "conformal":
            level = conformal_level(maxima, p)
        else:
            level, loc, sc = gumbel_level(maxima, p)
            gumbel = (loc, sc)
        level = max(level, 1e-300)
        kept = order = None
        if self.recalibrate:  # online: the last maxima, and the conformal order statistic of that many
            kept = maxima[-MAX_KEPT_WINDOWS:]
            order = min(conformal_order(len(kept), p), len(kept))  # beyond the reach (evt): the highest kept
            level = float(np.sort(kept)[order - 1]) if self.method == "conformal" else level
        cal = RateCalibration(self.method, int(len(maxima)), int(need), float(minutes), float(level), len(held),
                              float(np.count_nonzero(maxima > level) / minutes) if minutes > 0 else float("nan"), gumbel)
        return RateThreshold(R, w, self.method, self.noise, level=float(level), joint_scale=jnp.asarray(c), filter=self.filter,
                             calibration=cal, recalibrate=self.recalibrate, kept=None if kept is None else jnp.asarray(kept),
                             order=order or 0, window=self.window or win, debounce=debounce, contact_factor=self.contact_factor)
