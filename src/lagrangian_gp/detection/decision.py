# SPDX-License-Identifier: MIT
"""The contact decision: joint j is significant when |r_j| > θ_j; a contact starts when a joint
has been significant for ``debounce`` consecutive samples and ends when no joint exceeds
``release``·θ_j; the isolated link is the highest joint significant during the contact.

One implementation: the step (:func:`decision_step`, traceable: the streaming detector and the
exported step), its scan over a log (:func:`decide_scan`, what the detector runs offline), and
that scan vmapped over threshold scales for sweeps (:func:`decide_scales`; :func:`decide` is its
one-scale case). The NumPy sweep of earlier releases (:func:`decision_ratios`,
:func:`decide_ratios`, :func:`ratio_maxima`) is deprecated."""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import DataError
from .checks import check_debounce, check_release

__all__ = ["decision_step", "decide_scan", "decide_scales", "decide", "decision_ratios", "ratio_maxima", "decide_ratios", "window_min"]


def _numpy_sweep_deprecated(name):
    warnings.warn(f"{name} (the NumPy decision sweep) is deprecated and goes in the next release: decide_scales gives the "
                  "decision at many threshold scales in one vmapped scan (the detector's own decision).", DeprecationWarning,
                  stacklevel=3)


def window_min(a, n):
    """Running minimum over the last n samples along axis 0; zero where fewer than n samples
    precede (no n consecutive significant samples yet). For non-negative a."""
    out = a.copy()
    for m in range(1, n):
        out[m:] = np.minimum(out[m:], a[:-m])
    out[: n - 1] = 0.0
    return out



def decision_step(count, active, link, r, theta, debounce, release):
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
    sweep of threshold scales. Deprecated: :func:`decide_scales`."""
    _numpy_sweep_deprecated("decision_ratios")
    debounce = check_debounce(debounce)
    r, th = np.abs(np.asarray(r, dtype=np.float64)), np.asarray(threshold, dtype=np.float64)
    if r.ndim != 2 or th.shape != r.shape:
        raise DataError(f"decide: r and threshold must both have shape (T, n), got {r.shape} and {th.shape}.")
    ratio = r / th
    return ratio, window_min(ratio, debounce)


def ratio_maxima(ratio, held):
    """``(held_max, ratio_max)``, each (T,): the largest ``held`` and ``ratio`` of each sample
    over the joints (NaN ignored, as the comparisons of :func:`decide_ratios` ignore it), for
    ``decide_ratios(..., maxima=...)`` over a sweep of scales. Deprecated: :func:`decide_scales`."""
    _numpy_sweep_deprecated("ratio_maxima")
    return _maxima(ratio, held)


def _maxima(ratio, held):
    return np.fmax.reduce(np.asarray(held), axis=1), np.fmax.reduce(np.asarray(ratio), axis=1)


def decide_ratios(ratio, held, *, scale: float = 1.0, release: float = 1.0, maxima=None):
    """The decision with the thresholds × ``scale`` from :func:`decision_ratios`:
    ``(contact (T,), link (T,))``, vectorised over events. ``maxima``: the
    :func:`ratio_maxima` of ``(ratio, held)`` when computed already (a sweep over scales).
    Deprecated: :func:`decide_scales`."""
    _numpy_sweep_deprecated("decide_ratios")
    release = check_release(release)
    T, n = ratio.shape
    held_max, ratio_max = _maxima(ratio, held) if maxima is None else maxima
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
    """The decision over a whole log: ``(contact (T,), link (T,))`` from the residual and the
    threshold (T, n), the first row counted as a sample (:func:`decide_scales` at scale 1)."""
    contact, link = decide_scales(r, threshold, [1.0], debounce=debounce, release=release)
    return contact[0], link[0]


def decide_scales(r, threshold, scales, *, debounce: int = 1, release: float = 1.0):
    """The decision over a whole log at every threshold scale s of ``scales`` (θ·s): ``(contact
    (S, T), link (S, T))`` as NumPy arrays, the first row counted as a sample (unlike the
    detector's run, whose first row is its initial state). One :func:`decide_scan` vmapped over
    the scales: a sweep (a ROC curve, the smallest scale without false alarms) at the cost of
    about one scan. A non-finite r or θ makes no joint significant at that sample."""
    debounce, release = check_debounce(debounce), check_release(release)
    r, th = np.asarray(r, dtype=np.float64), np.asarray(threshold, dtype=np.float64)
    if r.ndim != 2 or th.shape != r.shape:
        raise DataError(f"decide: r and threshold must both have shape (T, n), got {r.shape} and {th.shape}.")
    s = np.asarray(scales, dtype=np.float64).reshape(-1)
    if s.size == 0 or not np.all(np.isfinite(s) & (s > 0)):
        raise DataError(f"decide: scales must be positive finite numbers, got {np.asarray(scales).tolist()!r:.80}.")
    # a row before the first, never significant, so that the scan's initial state precedes row 0
    r0 = jnp.asarray(np.concatenate([np.zeros((1, r.shape[1])), r]))
    th0 = jnp.asarray(np.concatenate([np.full((1, r.shape[1]), np.inf), th]))
    contact, link = _decide_scales(r0, th0, jnp.ones(len(r0), dtype=bool), jnp.asarray(s), debounce, release)
    return np.asarray(contact)[:, 1:], np.asarray(link)[:, 1:]


@eqx.filter_jit
def _decide_scales(r, theta, valid, scales, debounce, release):
    return jax.vmap(lambda sc: decide_scan(r, theta * sc, valid, debounce, release))(scales)



@eqx.filter_jit
def decide_scan(r, theta, valid, debounce, release):
    n = r.shape[1]

    def body(st, x):
        rk, thk, vk = x
        count, active, link = st
        new = decision_step(count, active, link, rk, thk, debounce, release)
        new = tuple(jnp.where(vk, a, b) for a, b in zip(new, st))
        return new, (new[1], new[2])

    st0 = (jnp.zeros(n, jnp.int32), jnp.array(False), jnp.array(0, jnp.int32))
    _, (c, lk) = jax.lax.scan(body, st0, (r[1:], theta[1:], valid[1:]))
    return jnp.concatenate([jnp.zeros(1, bool), c]), jnp.concatenate([jnp.zeros(1, jnp.int32), lk])


