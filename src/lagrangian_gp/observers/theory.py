# SPDX-License-Identifier: MIT
r"""Convergence guarantees of the momentum observers (paper Lemma 3, Theorems 1-2) and the
project's corrections.

* Lemma 3: :math:`\underline k_1 I \prec K(\Sigma) \prec (\bar k_3^2/\underline k_2 + \bar k_1) I`.
* Theorem 1 (MO, :math:`\dot e = -K(e + \tilde\tau)`): radius :math:`\varrho = \Delta\bar k/\underline k`,
  rate :math:`\alpha = \underline k/2` - valid (Young's inequality), but conservative: with
  :math:`V = \tfrac12 e^\top e`, :math:`\dot V \le -\underline k\|e\|^2` for
  :math:`\tilde\tau = 0`, so ‖e‖ decays at rate :math:`\underline k` (:func:`mo_rates`).
* Theorem 2 (PD-MO, eq. 37: :math:`\ddot e + K_D(\dot e + \dot{\tilde\tau}) + K_P(e + \tilde\tau) = 0`):
  the printed rate (35b) is **not valid**: with K_P = 40 I, K_D = 20 I the poles are −2.25 and
  −17.75 s⁻¹, yet Table II reports α^PD = 10.08. :func:`pd_rate_constant` gives the exact rate
  (slowest pole) for constant gains; :func:`pd_certificate` a common quadratic Lyapunov
  function for a proportional gain varying anywhere in [k̲_P, k̄_P] (an LMI at the two vertices,
  cvxpy + Clarabel, bisection on the rate), with the ultimate bound it implies.
  :func:`pd_rate_printed` evaluates (35)-(36) as printed, for the comparison only.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "lemma3_bounds",
    "theorem1",
    "mo_rates",
    "pd_rate_constant",
    "pd_rate_printed",
    "pd_certificate",
]


def _eig(K):
    K = np.atleast_2d(np.asarray(K, dtype=np.float64))
    return np.linalg.eigvalsh(0.5 * (K + K.T))


def lemma3_bounds(K1, K2, K3):
    """(k̲, k̄) of eq. (21): k̲ = λ_min(K1), k̄ = λ_max(K3)²/λ_min(K2) + λ_max(K1)."""
    e1, e2, e3 = _eig(K1), _eig(K2), _eig(K3)
    if e1.min() <= 0 or e2.min() <= 0 or e3.min() <= 0:
        raise ValueError("K1, K2, K3 must be positive definite (Lemma 3).")
    return float(e1.min()), float(e3.max() ** 2 / e2.min() + e1.max())


def theorem1(Delta: float, k_low: float, k_high: float) -> dict:
    """Theorem 1 as printed: ρ = Δ k̄/k̲ and α = k̲/2 (both valid)."""
    if not (k_low > 0 and k_high >= k_low):
        raise ValueError(f"need 0 < k_low <= k_high, got {k_low}, {k_high}.")
    return {"rho": Delta * k_high / k_low, "alpha": 0.5 * k_low}


def mo_rates(K_samples) -> dict:
    """The exact MO error rate: slowest eigenvalue of K over the gains that occur (≥ k̲)."""
    ev = np.concatenate([_eig(K) for K in np.atleast_3d(np.asarray(K_samples))])
    return {"alpha_exact": float(ev.min()), "alpha_printed": 0.5 * float(ev.min())}


def _companion(kp, kd):
    return np.array([[0.0, 1.0], [-kp, -kd]])


def pd_rate_constant(K_P, K_D) -> float:
    """Decay rate of ë + K_D ė + K_P e = 0 for constant gains: −max Re(pole) [1/s]."""
    KP, KD = np.atleast_2d(K_P).astype(float), np.atleast_2d(K_D).astype(float)
    n = KP.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-KP, -KD]])
    return float(-np.max(np.linalg.eigvals(A).real))


def pd_rate_printed(k_P: float, k_D: float, Delta: float = 1.0, Delta_dot: float = 1.0, n_grid: int = 400) -> dict:
    r"""Theorem 2's (35)-(36) as printed, maximised over the feasible (ε, φ) and both roots ϑ.

    **Not a valid rate** (see the module docstring); returned only to compare with Table II.
    """
    best = None
    for eps in np.linspace(1e-4, 1 - 1e-4, n_grid):
        disc = (k_D - eps * (k_P + 1)) ** 2 - 1
        if disc < 0 or eps >= (k_D - 1) / (k_P + 1):
            continue
        for theta in (k_D - eps * (k_P + 1) + math.sqrt(disc), k_D - eps * (k_P + 1) - math.sqrt(disc)):
            if theta <= 0:
                continue
            for phi in np.logspace(-4, 2, 60):
                lim = (2 * k_D - 1 / theta - theta * k_P) / (1 + theta * k_D + phi * (k_P + k_D))
                if not eps < min(1.0, (k_D - 1) / (k_P + 1), lim):
                    continue
                a = (k_D - eps - 1 / (2 * theta) - eps * (theta + phi) / 2 * k_D - (theta + eps * phi) / 2 * k_P) / (1 + eps)
                if a <= 0:
                    continue
                num = (eps / phi + 1 / (theta + eps * phi)) * k_P * Delta**2 + (eps / phi + 1 / (eps * (theta + phi))) * k_D * Delta_dot**2
                rho = math.sqrt(num / (2 * (1 - eps) * a))
                if best is None or a > best["alpha"]:
                    best = {"alpha": a, "rho": rho, "eps": eps, "phi": phi, "theta": theta}
    return best or {"alpha": float("nan"), "rho": float("nan"), "feasible": False}


def pd_certificate(k_P_low: float, k_P_high: float, k_D: float, *, Delta: float = 0.0, Delta_dot: float = 0.0, tol: float = 1e-4) -> dict:
    r"""A valid rate and radius for the PD-MO with K_P(t) = k_P(t) I, k_P ∈ [k̲_P, k̄_P], K_D = k_D I.

    The error dynamics decouple per joint into :math:`\dot x = A(k_P)x + b\,w`,
    :math:`x = (e, \dot e)`, :math:`w = -(k_P\tilde\tau + k_D\dot{\tilde\tau})`. We find the largest α
    for which one :math:`P \succ 0` satisfies :math:`A(k)^\top P + PA(k) \preceq -2\alpha P` at
    both vertices (hence for any time variation inside the interval), by bisection with
    cvxpy + Clarabel. With :math:`v = \|P^{1/2}x\|`, :math:`\dot v \le -\alpha v + \|P^{1/2}b\|\,|w|`, so

    .. math:: \|x(t)\| \le \sqrt{\kappa(P)}\,\|x_0\|e^{-\alpha t} + \varrho,\quad
              \varrho = \frac{\sqrt{\lambda_{max}(P)/\lambda_{min}(P)}\,(\bar k_P\Delta + k_D\tilde\Delta)}{\alpha}

    (per joint; multiply by √n for the stacked error if the per-joint bounds are combined).
    """
    import cvxpy as cp

    if not (0 < k_P_low <= k_P_high and k_D > 0):
        raise ValueError(f"need 0 < k_P_low <= k_P_high and k_D > 0, got {k_P_low}, {k_P_high}, {k_D}.")
    verts = [_companion(k, k_D) for k in (k_P_low, k_P_high)]
    const_rate = min(-np.max(np.linalg.eigvals(A).real) for A in verts)

    def feasible(alpha):
        P = cp.Variable((2, 2), symmetric=True)
        cons = [P >> np.eye(2) * 1e-6, cp.trace(P) == 1.0]
        for A in verts:
            cons.append(A.T @ P + P @ A + 2 * alpha * P << 0)
        prob = cp.Problem(cp.Minimize(0), cons)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.SolverError:
            return None
        if prob.status not in ("optimal", "optimal_inaccurate"):
            return None
        Pv = 0.5 * (P.value + P.value.T)
        # verify the certificate numerically (never trust a solver's "optimal" alone)
        if np.linalg.eigvalsh(Pv).min() <= 0:
            return None
        for A in verts:
            if np.linalg.eigvalsh(A.T @ Pv + Pv @ A + 2 * alpha * Pv).max() > 1e-7:
                return None
        return Pv

    lo, hi, P_best = 0.0, const_rate, None
    while hi - lo > tol * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        Pm = feasible(mid)
        if Pm is None:
            hi = mid
        else:
            lo, P_best = mid, Pm
    if P_best is None:
        return {"alpha": 0.0, "rho": float("inf"), "alpha_constant_slowest": const_rate, "certified": False}
    ev = np.linalg.eigvalsh(P_best)
    w = k_P_high * Delta + k_D * Delta_dot
    rho = math.sqrt(ev.max() / ev.min()) * w / lo if lo > 0 else float("inf")
    return {"alpha": lo, "rho": rho, "alpha_constant_slowest": const_rate, "P": P_best.tolist(), "certified": True}
