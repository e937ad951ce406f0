# SPDX-License-Identifier: MIT
r"""The scaling factor β of the multidimensional error bound and the covering numbers (paper
eqs. 14, 16; ``docs/theory.md``, "Error bounds").

For :math:`\epsilon \sim \mathcal N(0, I_N)`, :math:`\Pr\{\|\epsilon\| > \rho\} = Q(N/2, \rho^2/2)`
with :math:`Q` the regularised upper incomplete gamma function. With a union bound over
:math:`M` points, :math:`\beta = \sqrt{2\,Q^{-1}(N/2, \delta/M)}`. :math:`\delta/M` reaches
1e-345 and below, where ``scipy.special.gammainccinv`` returns ``inf``: :func:`beta` solves
:math:`\log Q(N/2, x) = \log\delta - \log M` in log space (Newton on a continued fraction).
Baseline: Lederer, Umlauft, Hirche, NeurIPS 2019, Thm 3.1 (:func:`lederer_beta`).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.special as sp

__all__ = ["log_upper_gamma_regularized", "beta", "beta_finite", "log_covering_ball", "log_covering_box", "lederer_beta", "check_probability"]


def check_probability(name, delta):
    """δ as a float in the open interval (0, 1), or a ValueError naming ``name``."""
    d = float(delta)
    if not (0.0 < d < 1.0) or not math.isfinite(d):
        raise ValueError(f"{name} must lie in the open interval (0, 1), got {delta!r}.")
    return d


def _check_dim(N):
    if int(N) != N or N < 1:
        raise ValueError(f"the output dimension N must be an integer >= 1, got {N!r}.")
    return int(N)


def _log_q_cf(a: float, x: float) -> float:
    """log Q(a, x) by the Lentz continued fraction for Γ(a, x) (valid for x > a + 1)."""
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 500):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return -x + a * math.log(x) - math.lgamma(a) + math.log(h)


def log_upper_gamma_regularized(a: float, x: float) -> float:
    r""":math:`\log Q(a, x)`, accurate where :math:`Q` underflows double precision."""
    if x <= 0:
        return 0.0
    q = float(sp.gammaincc(a, x))
    if q > 1e-280:
        return math.log(q)
    return _log_q_cf(a, x)


def _log_q_and_dlog(a, x):
    lq = log_upper_gamma_regularized(a, x)
    # d/dx log Q = −x^{a−1} e^{−x} / (Γ(a) Q)
    dlq = -math.exp((a - 1.0) * math.log(x) - x - math.lgamma(a) - lq)
    return lq, dlq


def beta(delta: float, log_M: float, N: int) -> float:
    r"""Scaling factor of eqs. (14)/(16): :math:`\beta = \sqrt{2 Q^{-1}(N/2, \delta/M)}`.

    Args:
        delta: violation probability δ ∈ (0, 1), down to 1e-300 and below.
        log_M: natural log of the number of points M ≥ 1 (|X| or the covering number M_d);
            log space so that M = 10^1000 is representable.
        N: output dimension.

    Returns:
        β ≥ 0.
    """
    delta = check_probability("delta", delta)
    N = _check_dim(N)
    log_M = float(log_M)
    if not math.isfinite(log_M) or log_M < 0:
        raise ValueError(f"log_M must be a finite number >= 0 (M >= 1 points), got {log_M!r}.")
    a = 0.5 * N
    target = math.log(delta) - log_M  # log Q(a, x) = target, target < 0
    p = math.exp(target)
    if p > 1e-300:
        x = float(sp.gammainccinv(a, p))
        if math.isfinite(x) and x > 0:
            # one Newton polish in log space
            lq, dlq = _log_q_and_dlog(a, x)
            x = max(x - (lq - target) / dlq, 0.5 * x)
            return math.sqrt(2.0 * x)
    # deep tail: log Q ≈ −x + (a−1) log x − lgamma(a) for large x; Newton from the asymptote
    x = -target
    for _ in range(3):
        x = -target + (a - 1.0) * math.log(max(x, 1.0)) - math.lgamma(a)
    x = max(x, a + 2.0)
    for _ in range(100):
        lq, dlq = _log_q_and_dlog(a, x)
        step = (lq - target) / dlq
        x_new = x - step
        if x_new <= a + 1.0:
            x_new = 0.5 * (x + a + 1.0)
        if abs(x_new - x) <= 1e-14 * x:
            x = x_new
            break
        x = x_new
    return math.sqrt(2.0 * x)


def beta_finite(delta: float, n_points: int, N: int) -> float:
    """β of Lemma 1 on a finite set of ``n_points`` points (eq. 14)."""
    if int(n_points) != n_points or n_points < 1:
        raise ValueError(f"n_points must be an integer >= 1, got {n_points!r}.")
    return beta(delta, math.log(n_points), N)


def log_covering_ball(dim: int, d: float, radius: float = 1.0) -> float:
    r"""log of the covering-number bound :math:`M_d \le (2c\sqrt{M}/d)^M` of a ball of radius
    ``c`` in :math:`\mathbb R^M` (paper, after Fig. 1); ``0`` (one point) for :math:`d \ge 2c\sqrt M`."""
    dim = _check_dim(dim)
    d = float(d)
    if not (d > 0 and math.isfinite(d)):
        raise ValueError(f"the discretisation d must be a positive number, got {d!r}.")
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius!r}.")
    return max(0.0, dim * math.log(2.0 * radius * math.sqrt(dim) / d))


def log_covering_box(side_lengths, d: float) -> float:
    r"""log of the number of points of a grid d-covering the box :math:`\prod_i [0, r_i]`.

    A grid of spacing :math:`h = 2d/\sqrt M` puts every point within Euclidean distance d of a
    node (half-diagonal of a cell); :math:`M_d = \prod_i \lceil r_i/h \rceil`.
    """
    r = np.asarray(side_lengths, dtype=np.float64).ravel()
    if r.size < 1 or np.any(~np.isfinite(r)) or np.any(r < 0):
        raise ValueError(f"side_lengths must be finite numbers >= 0, got {r.tolist()}.")
    d = float(d)
    if not (d > 0 and math.isfinite(d)):
        raise ValueError(f"the discretisation d must be a positive number, got {d!r}.")
    h = 2.0 * d / math.sqrt(r.size)
    return float(np.sum(np.log(np.maximum(1.0, np.ceil(r / h)))))


def lederer_beta(delta: float, log_M: float) -> float:
    r"""Lederer et al. [38], Thm 3.1: :math:`\beta_L = 2\log(M/\delta)`. It scales σ as
    :math:`\sqrt{\beta_L}\,\sigma` - the paper's Fig. 1 plots :math:`\beta_L` itself."""
    delta = check_probability("delta", delta)
    return 2.0 * (float(log_M) - math.log(delta))


