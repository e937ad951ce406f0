# SPDX-License-Identifier: MIT
r"""The bound forms on a Gaussian :math:`f(x) \sim \mathcal N(\mu(x), \Sigma(x))` and the pieces of
Lemma 2 (paper Sec. III, App. A-B; ``docs/theory.md``, "Error bounds").

Three forms (``form=``, see :data:`BoundForm`):

* ``"ellipsoid"``: :math:`(f-\mu)^\top\Sigma^{-1}(f-\mu) \le \beta^2` - holds with probability
  exactly :math:`1-\delta` per point (what Lemma 1's proof, App. A, establishes);
* ``"lambda_max"``: :math:`\|f-\mu\| \le \beta\sqrt{\bar\lambda(\Sigma)}` - implied by the
  ellipsoid, probability :math:`\ge 1-\delta`; **the default** and the form the observer
  theorems use;
* ``"printed"``: :math:`\|f-\mu\| \le \beta\sqrt{\underline\lambda(\Sigma)}` - Lemma 1-2 as
  printed. **Not a valid bound** (App. A needs :math:`\bar\lambda`, not :math:`\underline\lambda`);
  kept only to reproduce the paper's figures.

References: Lederer, Umlauft, Hirche, NeurIPS 2019; Beckers, Kulić, Hirche, Automatica 2019.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

__all__ = [
    "BoundForm",
    "bound_radius",
    "ellipsoid_statistic",
    "modulus_of_continuity",
    "lipschitz_posterior_mean",
    "lemma2_bound",
    "lederer_gamma",
    "per_dimension_bound",
]

BoundForm = Literal["ellipsoid", "lambda_max", "printed"]


def _check_cov(Sigma):
    S = np.asarray(Sigma, dtype=np.float64)
    if S.ndim < 2 or S.shape[-1] != S.shape[-2]:
        raise ValueError(f"covariance must have shape (..., N, N), got {S.shape}.")
    if not np.all(np.isfinite(S)):
        raise ValueError("covariance contains NaN or inf.")
    if not np.allclose(S, np.swapaxes(S, -1, -2), rtol=1e-8, atol=1e-12 * max(1.0, np.abs(S).max())):
        raise ValueError("covariance must be symmetric; got an asymmetric matrix.")
    ev = np.linalg.eigvalsh(S)
    if np.any(ev < -1e-9 * max(1.0, np.abs(ev).max())):
        raise ValueError(
            f"covariance must be positive semi-definite; smallest eigenvalue {ev.min():.3g}."
        )
    return S, np.maximum(ev, 0.0)


def bound_radius(Sigma, beta_value: float, form: BoundForm = "lambda_max", s_d: float = 0.0):
    r"""Euclidean radius :math:`\beta\sqrt{\lambda(\Sigma) + s(d)}` of the error bound, per sample.

    ``form="lambda_max"`` (valid, probability ≥ 1 − δ) uses the largest eigenvalue;
    ``form="printed"`` the smallest, as printed in the paper - **not a valid bound**.
    For ``form="ellipsoid"`` use :func:`ellipsoid_statistic` (the region is not a ball).
    """
    if form not in ("lambda_max", "printed"):
        raise ValueError(f"form must be 'lambda_max' or 'printed' for a radius, got {form!r}.")
    _, ev = _check_cov(Sigma)
    lam = ev[..., -1] if form == "lambda_max" else ev[..., 0]
    return float(beta_value) * np.sqrt(lam + float(s_d))


def ellipsoid_statistic(f, mu, Sigma):
    r""":math:`\sqrt{(f-\mu)^\top\Sigma^{-1}(f-\mu)}`; the ellipsoid bound holds when ≤ β."""
    S, _ = _check_cov(Sigma)
    e = np.asarray(f, dtype=np.float64) - np.asarray(mu, dtype=np.float64)
    sol = np.linalg.solve(S, e[..., None])[..., 0]
    return np.sqrt(np.maximum(np.sum(e * sol, axis=-1), 0.0))


# ----------------------------------------------------------------------------- Lemma 2 pieces
def modulus_of_continuity(d: float, L_K: float, n_data: int, Ky_inv_fro: float, K_max_fro: float):
    r"""s(d) of eq. (18): :math:`2dL_K(1 + D\|K_y^{-1}\|_F \max\|K(x,x')\|_F)`."""
    d = float(d)
    if not d > 0:
        raise ValueError(f"the discretisation d must be > 0, got {d!r}.")
    return 2.0 * d * L_K * (1.0 + n_data * Ky_inv_fro * K_max_fro)


def lipschitz_posterior_mean(L_K: float, n_data: int, alpha_norm: float) -> float:
    r""":math:`L_\mu = L_K\sqrt D\,\|K_y^{-1}\Delta y\|` (Lemma 2, App. B)."""
    return float(L_K) * math.sqrt(n_data) * float(alpha_norm)


def lemma2_bound(Sigma, beta_value, s_d, L_f, L_mu, d, form: BoundForm = "lambda_max"):
    r"""Δ(x) of eq. (17): :math:`\beta\sqrt{\lambda(\Sigma(x)) + s(d)} + (L_f + L_\mu) d`.

    ``form="lambda_max"`` is the corrected, valid bound; ``"printed"`` uses λ_min as printed
    (not valid, only to reproduce the paper).
    """
    return bound_radius(Sigma, beta_value, form, s_d) + (float(L_f) + float(L_mu)) * float(d)


def lederer_gamma(d, L_mu, L_f, beta_L, L_k, n_data, K_inv_norm, k_max):
    r"""γ(τ) of Lederer et al. [38], Thm 3.1, with τ = d:
    :math:`(L_\mu + L_f)\tau + \sqrt{\beta_L}\,\omega_\sigma(\tau)`,
    :math:`\omega_\sigma(\tau) = \sqrt{2\tau L_k(1 + N\|(K+\sigma^2I)^{-1}\|\max k)}`."""
    omega = math.sqrt(2.0 * d * L_k * (1.0 + n_data * K_inv_norm * k_max))
    return (L_mu + L_f) * d + math.sqrt(beta_L) * omega


def per_dimension_bound(stds, beta_L_per_dim: float, gammas):
    r"""The per-dimension bound of Beckers, Kulić, Hirche (Automatica 2019) for N independent
    scalar GPs, with Lederer et al.'s β_L at δ/N per dimension:
    :math:`\sqrt{\sum_j(\sqrt{\beta_L(d;\delta/N)}\,\sigma_j(x) + \gamma_j(d))^2}`.
    Valid only for a diagonal (uncorrelated) posterior, e.g. the standard GP."""
    s = np.asarray(stds, dtype=np.float64)
    g = np.broadcast_to(np.asarray(gammas, dtype=np.float64), s.shape)
    return np.sqrt(np.sum((math.sqrt(beta_L_per_dim) * s + g) ** 2, axis=-1))


