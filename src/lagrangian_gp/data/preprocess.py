# SPDX-License-Identifier: MIT
"""Velocities and accelerations from sampled joint positions, as on a real robot."""

from __future__ import annotations

import numpy as np

from ..options import DEFAULT_CUTOFF_HZ

__all__ = ["differentiate", "lowpass", "UniformGrid", "filter_segment"]


def _check_uniform(t):
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or len(t) < 16:
        raise ValueError(f"t must be a 1-D array of at least 16 time stamps, got shape {t.shape}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        raise ValueError(f"time stamps must increase strictly: t[{k + 1}] = {t[k + 1]} after t[{k}] = {t[k]}")
    Ts = float(np.median(dt))
    if np.max(np.abs(dt - Ts)) > 0.05 * Ts:
        raise ValueError(
            f"time stamps are not uniformly spaced (median step {Ts:g} s, range {dt.min():g}-{dt.max():g} s): "
            "resample the log to a fixed rate first"
        )
    return t, Ts


def lowpass(x, Ts: float, cutoff_hz: float, order: int = 4):
    """Zero-phase Butterworth low-pass (``scipy.signal.sosfiltfilt``) along axis 0."""
    from scipy.signal import butter, sosfiltfilt

    nyq = 0.5 / Ts
    if not 0 < cutoff_hz < nyq:
        raise ValueError(f"cutoff_hz must lie in (0, {nyq:g}) Hz (the Nyquist rate), got {cutoff_hz}")
    sos = butter(order, cutoff_hz / nyq, output="sos")
    return sosfiltfilt(sos, np.asarray(x, dtype=np.float64), axis=0)


def differentiate(t, q, *, cutoff_hz: float = DEFAULT_CUTOFF_HZ, order: int = 4):
    r"""(q̇, q̈) from sampled positions: zero-phase Butterworth filter, then central differences.

    The positions are filtered once (order ``order``, cut-off ``cutoff_hz``), differentiated by
    second-order central differences (``numpy.gradient``), and the velocity is filtered and
    differentiated again for q̈. Zero-phase filtering (forward-backward) is an offline operation:
    it needs the whole log, as identification does. Cut-off 20 Hz keeps an excitation of a few Hz
    undistorted and suppresses encoder quantisation noise.

    Args:
        t: (T,) strictly increasing, uniformly spaced time stamps [s].
        q: (T, n) joint positions [rad].

    Returns:
        ``(dq, ddq)``, each (T, n).
    """
    t, Ts = _check_uniform(t)
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] != len(t):
        raise ValueError(f"q must have shape ({len(t)}, n) to match t, got {q.shape}")
    if not np.all(np.isfinite(q)):
        bad = np.argwhere(~np.isfinite(q))[0]
        raise ValueError(f"q contains NaN/inf (first at sample {bad[0]}, joint {bad[1]}): remove or interpolate those samples")
    qf = lowpass(q, Ts, cutoff_hz, order)
    dq = np.gradient(qf, Ts, axis=0)
    ddq = np.gradient(lowpass(dq, Ts, cutoff_hz, order), Ts, axis=0)
    return dq, ddq


class UniformGrid:
    """A contiguous segment's samples on a uniform grid of its median step.

    Filters and derivatives need uniformly spaced samples. When the segment's steps vary by
    more than ``tolerance`` (relative to the median step), :meth:`to_grid` interpolates a signal
    linearly onto ``t[0] + Ts·k`` and :meth:`back` interpolates a result back to the recorded
    time stamps; otherwise both are the identity.
    """

    def __init__(self, t, tolerance: float = 0.01):
        self.t = np.asarray(t, dtype=np.float64)
        step = np.diff(self.t)
        self.Ts = float(np.median(step))
        self.uniform = bool(np.max(np.abs(step - self.Ts)) <= tolerance * self.Ts)
        self.grid = self.t if self.uniform else self.t[0] + self.Ts * np.arange(int(np.floor((self.t[-1] - self.t[0]) / self.Ts + 1e-9)) + 1)

    @staticmethod
    def _interp(x_new, x, a):
        a = np.asarray(a, dtype=np.float64)
        if a.ndim == 1:
            return np.interp(x_new, x, a)
        return np.stack([np.interp(x_new, x, a[:, j]) for j in range(a.shape[1])], axis=1)

    def to_grid(self, a):
        """A signal (T, …) at the recorded stamps, on the grid."""
        return np.asarray(a, dtype=np.float64) if self.uniform else self._interp(self.grid, self.t, a)

    def back(self, a):
        """A signal on the grid, at the recorded stamps."""
        return np.asarray(a, dtype=np.float64) if self.uniform else self._interp(self.t, self.grid, a)

    def lowpass(self, x, cutoff_hz: float, order: int = 4):
        """:func:`lowpass` of a signal at the recorded stamps, on the grid and back."""
        return self.back(lowpass(self.to_grid(x), self.Ts, cutoff_hz, order))


def filter_segment(t, q, dq, cutoff_hz: float, order: int = 4):
    r"""``(q, dq, ddq)`` of one contiguous segment with every input low-passed at ``cutoff_hz``.

    q and a logged dq are low-passed (zero-phase Butterworth of ``order``) and ddq is the central
    difference of the filtered dq. Without a logged dq (``dq=None``), dq and ddq are
    :func:`differentiate`'s (filter q, differentiate; filter dq, differentiate). Non-uniform
    stamps are handled by :class:`UniformGrid`; every output is at the recorded stamps
    (``docs/theory.md``, "Preprocessing and noise rules").
    """
    g = UniformGrid(t)
    qg = g.to_grid(q)
    qf = lowpass(qg, g.Ts, cutoff_hz, order)
    if dq is None:
        dqf, ddq = differentiate(g.grid, qg, cutoff_hz=cutoff_hz, order=order)
    else:
        dqf = lowpass(g.to_grid(dq), g.Ts, cutoff_hz, order)
        ddq = np.gradient(dqf, g.Ts, axis=0)
    return g.back(qf), g.back(dqf), g.back(ddq)
