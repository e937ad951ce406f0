# SPDX-License-Identifier: MIT
"""The detection options' checks (per-joint values, debounce, release, start-up skip) and the
noise level a threshold takes from the observer's model: shared by the thresholds, the decision
and the detector."""

from __future__ import annotations

import numpy as np

from ..errors import DataError, OptionError
from ..options import integer_at_least, release_fraction
from ..posterior.base import AbstractPosterior

__all__ = ["per_joint", "check_scalar_or_joints", "noise_of", "skip_samples", "check_debounce", "check_skip", "check_release"]


def skip_samples(t, skip_s):
    """The first sample index at or after t[0] + skip_s (at least 1: r = 0 at the first sample)."""
    t = np.asarray(t, dtype=np.float64)
    i = int(np.searchsorted(t, t[0] + float(skip_s) - 1e-12))
    if i >= len(t) - 1:
        raise DataError(f"the calibration log is {t[-1] - t[0]:.3g} s long, not longer than the observer's start-up "
                        f"({float(skip_s):.3g} s) that calibration skips; record a longer contact-free log or pass skip_s=0.")
    return max(i, 1)



def per_joint(name, value, n, *, positive=False):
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


def check_scalar_or_joints(name, value, *, positive=False):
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


def noise_of(noise, observer, n):
    """The torque-noise variance per joint: given, or the L-GP's own noise_tau diagonal."""
    if noise is not None:
        return per_joint("noise", noise, n)
    model = observer.model
    if isinstance(model, AbstractPosterior):
        return np.diag(np.asarray(model.noise.tau))  # the noise model's torque part (white)
    raise OptionError(
        f"the observer's model ({type(model).__name__}) has no noise level: give the torque-noise variance, noise=... [Nm²]."
    )



def check_debounce(debounce):
    return integer_at_least("debounce (samples)", debounce, 1)


def check_skip(skip_s):
    try:
        value = float(skip_s)
    except (TypeError, ValueError):
        value = float("nan")
    if not (np.isfinite(value) and value >= 0.0):
        raise OptionError(f"skip_s must be a number of seconds >= 0 (the start-up calibration skips), got {skip_s!r}.")
    return value


def check_release(release):
    return release_fraction(release)

