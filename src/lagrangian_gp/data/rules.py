# SPDX-License-Identifier: MIT
r"""Data-derived preprocessing and noise rules (``docs/theory.md``, "Preprocessing and noise rules").

Nothing here is tuned to one robot: every number is computed from the training logs.

* :func:`motion_band_edge`: the frequency below which 99.9 % of the (noise-floor-corrected)
  joint-velocity power lies.
* :func:`select_cutoff`: the low-pass cut-off for q, q̇ and q̈ by blocked cross-validation of the
  robot's linear torque regressor (least squares) against the *unfiltered* torque, over the
  candidates f_b·√2^k from the band edge f_b up to 0.4 f_s.
* :func:`select_torque_delay`: a delay between the logged torque and the logged positions, by
  the same regressor on held-out time blocks, used only where it beats no delay by more than
  noise could.
* :func:`estimate_noise`: per-joint Σ_τ from the content of the prior's residual (or of the
  torque) above the cut-off, and Σ_q̈ from the velocity-noise density.

A *segment* is one contiguous, gap-free piece of a log, ``(t, q, dq, tau)`` at its recorded
time stamps (``dq`` may be ``None`` when the log has none): each segment is filtered on its
own, never across a gap (:func:`~lagrangian_gp.data.preprocess.filter_segment`).
"""

from __future__ import annotations

import numpy as np

from ..errors import DataError, OptionError
from .preprocess import UniformGrid, filter_segment, lowpass

__all__ = ["motion_band_edge", "select_cutoff", "estimate_noise", "check_segments", "time_series_check", "TIME_SERIES_MISMATCH", "BAND_FRACTION", "CV_FOLDS",
           "CV_MAX_SAMPLES", "CV_STEP", "MAX_CUTOFF_FRACTION", "time_blocks", "selection_blocks", "HELD_OUT_BLOCKS", "HELD_OUT_OF",
           "select_torque_delay", "MAX_TORQUE_DELAY_S"]

HELD_OUT_OF = 5
HELD_OUT_BLOCKS = (1, 3)
"""0-based: blocks 2 and 4 of the 5 contiguous time blocks of the samples are held out (the
do-no-harm check, the load-friction check)."""


def time_blocks(n_total: int, blocks: int = HELD_OUT_OF, held=HELD_OUT_BLOCKS) -> list[tuple[int, int]]:
    """``(start, stop)`` of the blocks ``held`` (0-based) of ``blocks`` contiguous blocks of
    ``n_total`` samples in time order."""
    edges = np.linspace(0, n_total, blocks + 1).round().astype(int)
    return [(int(edges[k]), int(edges[k + 1])) for k in held]


def selection_blocks(n_total: int, blocks: int = HELD_OUT_OF, held=HELD_OUT_BLOCKS) -> np.ndarray:
    """Boolean mask of the held-out selection set: the samples of :func:`time_blocks`."""
    mask = np.zeros(n_total, bool)
    for a, b in time_blocks(n_total, blocks, held):
        mask[a:b] = True
    return mask

BAND_FRACTION = 0.999
"""Share of the velocity power that defines the motion band (:func:`motion_band_edge`)."""
CV_FOLDS = 5
CV_MAX_SAMPLES = 2500
CV_STEP = 2**0.5
MAX_CUTOFF_FRACTION = 0.4
"""Candidate cut-offs stay below this fraction of the sampling rate."""


TIME_SERIES_MISMATCH = 0.5
"""Above this relative mismatch of Δq against the logged q̇ (:func:`time_series_check`) the rows
are not a time series."""


def time_series_check(t, q, dq=None, ddq=None, *, segments=None) -> dict:
    r"""Do the rows form a time series whose logged derivatives belong to it?

    Within each gap-free segment (``segments``: ``(start, stop)`` index pairs, default the whole
    log), the position change between consecutive rows is compared with the logged velocity
    integrated over the step by the trapezoid rule, and the velocity change with the logged
    acceleration likewise:

    .. math:: e_q = \frac{\lVert \Delta q - \tfrac12(\dot q_k + \dot q_{k+1})\Delta t\rVert}{\lVert\Delta q\rVert}

    For a sampled trajectory e_q is of order (ω Δt)² (small); for rows that are independent
    samples (an inverse-dynamics set), or time stamps that are not the rows' own, it is of order
    one or more. Returns ``{"mismatch_q", "mismatch_dq" (or None), "time_series": bool}`` with the
    verdict e_q ≤ :data:`TIME_SERIES_MISMATCH` (and e_q̇ too when q̈ is logged). Without a logged
    q̇ the rows are taken as a time series (nothing to check them against)."""
    t = np.asarray(t, dtype=np.float64)
    if dq is None:
        return {"mismatch_q": None, "mismatch_dq": None, "time_series": True}
    segs = [(0, len(t))] if segments is None else list(segments)

    def mismatch(x, dx):
        num = den = 0.0
        for a, b in segs:
            if b - a < 2:
                continue
            d = np.diff(x[a:b], axis=0)
            pred = 0.5 * (dx[a + 1 : b] + dx[a : b - 1]) * np.diff(t[a:b])[:, None]
            num, den = num + float(np.sum((d - pred) ** 2)), den + float(np.sum(d**2))
        return float(np.sqrt(num / den)) if den > 0 else 0.0

    eq = mismatch(np.asarray(q, dtype=np.float64), np.asarray(dq, dtype=np.float64))
    edq = None if ddq is None else mismatch(np.asarray(dq, dtype=np.float64), np.asarray(ddq, dtype=np.float64))
    ok = eq <= TIME_SERIES_MISMATCH and (edq is None or edq <= TIME_SERIES_MISMATCH)
    return {"mismatch_q": eq, "mismatch_dq": edq, "time_series": bool(ok)}


def check_segments(segments) -> list:
    """The segments as float arrays ``(t (T,), q (T, n), dq (T, n) or None, tau (T, n))``, checked:
    a non-empty list, equal joint counts, increasing stamps, at least 16 samples each, finite."""
    if not isinstance(segments, (list, tuple)) or not segments:
        raise DataError(f"segments must be a non-empty list of (t, q, dq, tau), got {type(segments).__name__}")
    out, n = [], None
    for k, seg in enumerate(segments):
        if len(seg) != 4:
            raise DataError(f"segment {k} must be (t, q, dq, tau), got {len(seg)} items")
        t, q, dq, tau = seg
        t = np.asarray(t, dtype=np.float64)
        q, tau = np.asarray(q, dtype=np.float64), np.asarray(tau, dtype=np.float64)
        dq = None if dq is None else np.asarray(dq, dtype=np.float64)
        if t.ndim != 1 or len(t) < 16:
            raise DataError(f"segment {k}: t must be one-dimensional with at least 16 samples, got shape {t.shape}")
        shapes = {a.shape for a in (q, tau) + (() if dq is None else (dq,))}
        if len(shapes) != 1 or q.ndim != 2 or q.shape[0] != len(t):
            raise DataError(f"segment {k}: q, dq, tau must have shape ({len(t)}, n), got {sorted(shapes)}")
        if n is not None and q.shape[1] != n:
            raise DataError(f"segment {k} has {q.shape[1]} joints, segment 0 has {n}")
        n = q.shape[1]
        if np.any(np.diff(t) <= 0):
            raise DataError(f"segment {k}: time stamps must increase strictly")
        if not all(np.all(np.isfinite(a)) for a in (t, q, tau) + (() if dq is None else (dq,))):
            raise DataError(f"segment {k} contains NaN or inf")
        out.append((t, q, dq, tau))
    return out


def _velocity_on_grid(g: UniformGrid, q, dq):
    """The segment's unfiltered velocity on its grid (central differences of q without a logged dq)."""
    return g.to_grid(dq) if dq is not None else np.gradient(g.to_grid(q), g.Ts, axis=0)


def motion_band_edge(segments, *, fraction: float = BAND_FRACTION, window_s: float = 10.0) -> float:
    """Frequency [Hz] below which ``fraction`` of each joint's velocity power lies; the largest
    over joints.

    The Welch PSD of the mean-free velocity (windows of at most ``window_s``, one common
    frequency grid) is averaged over the segments, weighted by their length; each joint's noise
    floor, its median PSD above f_s/20, is subtracted first. A joint without motion power does
    not count; if none has any, the result is the frequency resolution 1/``window_s``."""
    from scipy.signal import welch

    segs = check_segments(segments)
    grids = [UniformGrid(s[0]) for s in segs]
    Ts = float(np.median([g.Ts for g in grids]))
    nfft = int(2 ** np.ceil(np.log2(window_s / Ts)))
    acc, w, f = 0.0, 0, None
    for g, (_, q, dq, _) in zip(grids, segs):
        v = _velocity_on_grid(g, q, dq)
        f, P = welch(v - v.mean(0), fs=1.0 / g.Ts, nperseg=min(nfft, len(v)), nfft=nfft, axis=0)
        acc, w = acc + len(v) * P, w + len(v)
    P = acc / w
    S = np.maximum(P - np.median(P[f > 0.05 / Ts], axis=0), 0.0)
    tot = S.sum(0)
    edges = [float(np.interp(fraction, np.cumsum(S[:, j]) / tot[j], f)) for j in range(P.shape[1]) if tot[j] > 0]
    return max(edges) if edges else 1.0 / window_s


def select_cutoff(segments, regressor, *, folds: int = CV_FOLDS, max_fit_samples: int = CV_MAX_SAMPLES,
                  step: float = CV_STEP, order: int = 4):
    r"""The low-pass cut-off [Hz] for q, q̇, q̈ by blocked cross-validation of a linear torque model.

    Candidates f_k = f_b·step^k (k = 0, 1, …) below 0.4 f_s, with f_b = :func:`motion_band_edge`.
    For each: every segment filtered at f_k (:func:`~lagrangian_gp.data.preprocess.filter_segment`);
    at most ``max_fit_samples`` equidistant samples (time order, over all segments) cut into
    ``folds`` contiguous blocks; least squares (minimum norm) of ``regressor(q, dq, ddq) -> (S, n, p)``
    fitted on the other blocks and scored on each block against the **unfiltered** torque. The
    candidate with the smallest mean held-out MSE wins.

    Why CV and not the spectrum: the torque can hold predictable content far above the velocity's
    band (M q̈ weighs small acceleration components by (2πf)²), so a cut-off placed a margin above
    the motion band removes real torque; CV measures what the robot's model can predict.

    Args:
        segments: list of ``(t, q, dq or None, tau)`` contiguous pieces, unfiltered.
        regressor: ``(q, dq, ddq) -> (S, n, p)``, e.g. the URDF's stacked regressor with friction
            and offset columns (:func:`lagrangian_gp.baselines.stacked_regressor`).

    Returns:
        ``(fc, info)``; ``info``: ``rule``, ``band_edge_hz``, ``candidates_hz`` and their ``cv_rms_Nm``.
    """
    segs = check_segments(segments)
    if not (isinstance(folds, int) and folds >= 2):
        raise OptionError(f"folds must be an integer >= 2, got {folds!r}")
    if not (np.isfinite(step) and step > 1):
        raise OptionError(f"step must be a number > 1, got {step!r}")
    Ts = float(np.median([UniformGrid(s[0]).Ts for s in segs]))
    fb = motion_band_edge(segs)
    top = MAX_CUTOFF_FRACTION / Ts
    cands = []
    f = fb
    while f < top:
        cands.append(float(f))
        f *= step
    if not cands:
        cands = [float(top * 0.999)]
    S = sum(len(s[0]) for s in segs)
    if S < 2 * folds:
        raise DataError(f"the cut-off rule needs at least {2 * folds} samples, got {S}")
    sub = np.arange(0, S, max(1, int(np.ceil(S / max_fit_samples))))
    edges = np.linspace(0, S, folds + 1).round().astype(int)
    fold = np.searchsorted(edges, sub, side="right") - 1
    y = np.concatenate([s[3] for s in segs])[sub]
    curve = []
    for fc in cands:
        parts = [filter_segment(t, q, dq, fc, order) for t, q, dq, _ in segs]
        A = np.asarray(regressor(*(np.concatenate([p[k] for p in parts])[sub] for k in range(3))), dtype=np.float64)
        if A.ndim != 3 or A.shape[:2] != y.shape:
            raise DataError(f"the regressor must return shape ({len(sub)}, {y.shape[1]}, p), got {A.shape}")
        err = []
        for k in range(folds):
            held = fold == k
            th = np.linalg.lstsq(A[~held].reshape(-1, A.shape[-1]), y[~held].reshape(-1), rcond=1e-10)[0]
            err.append(np.mean((A[held] @ th - y[held]) ** 2))
        curve.append(float(np.mean(err)))
    k = int(np.argmin(curve))
    info = {"rule": "cv", "fc_hz": cands[k], "band_edge_hz": float(fb), "candidates_hz": cands,
            "cv_rms_Nm": np.sqrt(curve).tolist(), "folds": folds, "cv_samples": int(len(sub))}
    return cands[k], info


def estimate_noise(segments, fc: float, *, residual=None, order: int = 4):
    r"""Per-joint noise variances ``(Σ_τ [Nm²], Σ_q̈ [rad²/s⁴])``, each (n,), for a model whose
    inputs are low-passed at ``fc`` and whose torque targets are raw.

    * Σ_τ,j = mean over the segments of (x_j − lowpass(x_j, fc))², divided by (1 − 2 fc/f_s):
      the content above the cut-off that no model on inputs filtered at fc can predict, plus the
      in-band share of a white noise of that density. x is the prior's training residual
      τ − τ̂_prior (``residual``, one (T, n) array per segment; the recommended estimate) or,
      without one, the torque itself.
    * Σ_q̈,j = N_j (2π)² fc³ / 3, with N_j the median Welch PSD of q̇_j − lowpass(q̇_j, fc) over
      [fc, 4 fc] (the one-sided velocity-noise density), differentiated and band-limited at fc.
      Without a logged q̇, the central differences of q stand in for it.

    Both are computed on each segment's uniform grid (:class:`~lagrangian_gp.data.preprocess.UniformGrid`),
    the torque part at the recorded stamps.
    """
    from scipy.signal import welch

    segs = check_segments(segments)
    if residual is not None:
        if len(residual) != len(segs):
            raise DataError(f"residual must have one array per segment ({len(segs)}), got {len(residual)}")
        residual = [np.asarray(r, dtype=np.float64) for r in residual]
        for k, (r, s) in enumerate(zip(residual, segs)):
            if r.shape != s[3].shape:
                raise DataError(f"residual {k} has shape {r.shape}, its segment's torque {s[3].shape}")
    num, cnt, dens, w = 0.0, 0, 0.0, 0
    Ts_all = []
    for k, (t, q, dq, tau) in enumerate(segs):
        g = UniformGrid(t)
        Ts_all.append(g.Ts)
        if not 0 < fc < 0.5 / g.Ts:
            raise OptionError(f"the cut-off {fc!r} Hz must lie below the Nyquist frequency {0.5 / g.Ts:g} Hz")
        x = tau if residual is None else residual[k]
        num = num + np.sum((x - g.lowpass(x, fc, order)) ** 2, axis=0)
        cnt += len(x)
        v = _velocity_on_grid(g, q, dq)
        v = v - lowpass(v, g.Ts, fc, order)
        f, P = welch(v, fs=1.0 / g.Ts, nperseg=min(len(v), int(2 ** np.ceil(np.log2(4.0 / g.Ts)))), axis=0)
        band = (f >= fc) & (f <= 4 * fc)
        if not band.any():
            band = f >= fc
        dens, w = dens + len(v) * np.median(P[band], axis=0), w + len(v)
    fs = 1.0 / float(np.median(Ts_all))
    s_tau = num / cnt / max(1.0 - 2.0 * fc / fs, 1e-3)
    s_ddq = dens / w * (2 * np.pi) ** 2 * fc**3 / 3.0
    return np.asarray(s_tau, dtype=np.float64), np.asarray(s_ddq, dtype=np.float64)


MAX_TORQUE_DELAY_S = 0.02
"""The largest delay between the logged torque and positions :func:`select_torque_delay` tries [s]."""


def select_torque_delay(segments, regressor, *, confirm=None, max_delay_s: float = MAX_TORQUE_DELAY_S,
                        max_samples: int = CV_MAX_SAMPLES, blocks: int = HELD_OUT_OF, held=HELD_OUT_BLOCKS):
    r"""The delay [s] by which the logged torque lags the logged positions, or 0.

    1. Candidate: for every whole number of samples L with |L| T_s ≤ ``max_delay_s`` (L > 0: the
       torque comes late), least squares (minimum norm) of ``regressor`` on the rows that every
       lag can pair inside each segment (at most ``max_samples``, equidistant, in time order),
       with the torque of row k + L on row k, and its in-sample RMS. L* is the lag of the lowest
       RMS. (In-sample, because a least-squares model scored on other time blocks extrapolates,
       and shifts that only mask that extrapolation error then look like delays.)
    2. No delay when L* = 0, or when L* lies at the edge of the range (the curve falls toward
       the edge: it measures something other than a delay).
    3. Confirmation on held-out time blocks: ``confirm(q, dq, ddq, tau_0, tau_L, rows)`` (the
       paired rows, with the torque at no delay and at L*; ``rows``: each one's segment and row
       index) returns the RMS per held-out block of the caller's model fitted outside blocks
       ``held`` of ``blocks``, as ``(with_delay, without)`` or ``(with_delay, without, what the
       model carried)``; default: the same least squares. L* is used only if it lowers the RMS on
       *each* block by more than 1/√(2N) (N the block's torque values: what noise alone could
       give), the rule of the friction terms.

    Args:
        segments: list of ``(t, q, dq, ddq, tau)`` contiguous pieces as the model sees them
            (filtered inputs, measured torque).
        regressor: ``(q, dq, ddq) -> (S, n, p)``, as for :func:`select_cutoff`.

    Returns:
        ``(delay_s, info)``: ``info`` has ``kept``, ``lag_samples``, ``best_lag_samples``,
        ``sample_time_s``, ``candidates`` (lags), ``rms_by_lag_Nm`` (step 1), ``held_out_rms_Nm``
        (``with``, ``without``, per block; when step 3 ran), ``needed_gain``, ``rule``.
    """
    segs = [tuple(np.asarray(a, dtype=np.float64) for a in s) for s in segments]
    if not segs:
        raise DataError("the torque-delay rule needs at least one segment")
    Ts = float(np.median([UniformGrid(s[0]).Ts for s in segs if len(s[0]) > 1]))
    L = int(np.floor(max_delay_s / Ts + 1e-9))
    lags = list(range(-L, L + 1))
    rows = [(i, k) for i, s in enumerate(segs) for k in range(L, len(s[0]) - L)]
    info = {"kept": False, "lag_samples": 0, "best_lag_samples": 0, "sample_time_s": Ts, "candidates": lags,
            "rule": f"least squares of the URDF's regressor with the torque shifted by each lag up to {max_delay_s * 1e3:g} ms "
                    f"(in-sample); the best lag, if inside the range, confirmed on held-out blocks "
                    f"{', '.join(str(k + 1) for k in held)} of {blocks} (lower on each than no delay by more than 1/sqrt(2N))"}
    if L == 0 or len(rows) < 4 * blocks:
        return 0.0, dict(info, note="too few rows, or a sample time above the largest delay: no delay checked")
    pick = np.unique(np.linspace(0, len(rows) - 1, min(len(rows), max_samples)).round().astype(int))
    seg_of, k_of = (np.array([rows[j][c] for j in pick]) for c in (0, 1))
    states = [np.concatenate([segs[i][c][k_of[seg_of == i]] for i in range(len(segs))]) for c in (1, 2, 3)]
    torque = lambda lag: np.concatenate([segs[i][4][k_of[seg_of == i] + lag] for i in range(len(segs))])  # noqa: E731
    A = np.asarray(regressor(*states), dtype=np.float64)
    y0, flat = torque(0), A.reshape(-1, A.shape[-1])
    curve = {}
    for lag in lags:  # in-sample: a model scored on other blocks rewards shifts that only mask its extrapolation error
        y = torque(lag)
        curve[lag] = float(np.sqrt(np.mean((A @ np.linalg.lstsq(flat, y.reshape(-1), rcond=1e-10)[0] - y) ** 2)))
    best = min(lags, key=curve.get)
    info.update(best_lag_samples=int(best), rms_by_lag_Nm={str(g): curve[g] for g in lags})
    if best == 0 or abs(best) == L:
        return 0.0, dict(info, note="no delay" if best == 0 else "the best lag is at the edge of the range: not a delay")
    spans = time_blocks(len(pick), blocks, held)
    if confirm is None:
        out = ~selection_blocks(len(pick), blocks, held)

        def confirm(q, dq, ddq, ya, yb, rows):
            fits = [np.linalg.lstsq(A[out].reshape(-1, A.shape[-1]), y[out].reshape(-1), rcond=1e-10)[0] for y in (yb, ya)]
            return tuple([float(np.sqrt(np.mean((A[a:b] @ th - y[a:b]) ** 2))) for a, b in spans] for th, y in zip(fits, (yb, ya)))

    res = confirm(*states, y0, torque(best), (seg_of, k_of))
    with_, without = res[0], res[1]
    if len(res) > 2:
        info["confirmed_with"] = res[2]
    need = [1.0 / np.sqrt(2.0 * (b - a) * A.shape[1]) for a, b in spans]
    kept = all(w < o * (1 - g) for w, o, g in zip(with_, without, need))
    info.update(kept=bool(kept), lag_samples=int(best) if kept else 0, held_out_rms_Nm={"with": list(with_), "without": list(without)},
                needed_gain=need)
    return (best * Ts if kept else 0.0), info
