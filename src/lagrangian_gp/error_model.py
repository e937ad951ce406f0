# SPDX-License-Identifier: MIT
r"""A state-dependent error model for a fitted torque model: the variance of its error on new
samples, learned from held-out residuals (``docs/theory.md``, "An error model that tracks the error").

Per joint j, with features φ(x) = (1, |q̇_j|, |q̈_j|, |τ̂_j|) (each scaled by its spread on the
data),

.. math:: \sigma^2_j(x) = \exp(w_j^\top \varphi_j(x)),

fitted by maximum likelihood of the residuals r_j ~ N(0, σ²_j(x)) with a small ridge on the
non-constant weights: L(w) = Σ_i [φ_iᵀw + r_i² e^{−φ_iᵀw}] + ρ‖w_{1:}‖², convex in w (a sum of
linear and exponential terms), solved by Newton's method with a backtracking line search. The
residuals are those of the model on samples it was not fitted on (the do-no-harm check's held-out
blocks, or other logs), so the scale is calibrated there.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import DataError

__all__ = ["ErrorModel", "fit_error_model", "FEATURES", "coverage_report"]

FEATURES = ("1", "|dq|", "|ddq|", "|tau_hat|")
RIDGE = 1e-2


def _features(dq, ddq, tau_hat, scale):
    """(S, n, 4) features of each joint, the non-constant ones divided by ``scale`` (n, 3)."""
    dq, ddq, tau_hat = (np.abs(np.atleast_2d(np.asarray(a, dtype=np.float64))) for a in (dq, ddq, tau_hat))
    return np.stack([np.ones_like(dq), dq / scale[:, 0], ddq / scale[:, 1], tau_hat / scale[:, 2]], axis=-1)


@dataclasses.dataclass(frozen=True)
class ErrorModel:
    """σ²_j(x) = exp(w_jᵀφ_j(x)) per joint (module docstring); ``weights`` (n, 4), ``scale``
    (n, 3) of the features, and the samples it was fitted on."""

    weights: np.ndarray
    scale: np.ndarray
    n_samples: int
    source: str = ""

    def variance(self, dq, ddq, tau_hat) -> np.ndarray:
        """σ²(x) (S, n) at states with the model's predicted torque τ̂ (S, n)."""
        phi = _features(dq, ddq, tau_hat, self.scale)
        return np.exp(np.clip(np.einsum("snf,nf->sn", phi, self.weights), -700.0, 700.0))

    def std(self, dq, ddq, tau_hat) -> np.ndarray:
        return np.sqrt(self.variance(dq, ddq, tau_hat))

    def to_dict(self) -> dict:
        return {"features": list(FEATURES), "weights": np.asarray(self.weights).tolist(), "scale": np.asarray(self.scale).tolist(),
                "n_samples": int(self.n_samples), "source": self.source}

    @classmethod
    def from_dict(cls, d: dict) -> ErrorModel:
        w, s = np.asarray(d["weights"], dtype=np.float64), np.asarray(d["scale"], dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != len(FEATURES) or s.shape != (w.shape[0], 3) or not (np.all(np.isfinite(w)) and np.all(s > 0)):
            raise DataError(f"an error model needs weights (n, {len(FEATURES)}) and positive scales (n, 3); got {w.shape}, {s.shape}")
        return cls(w, s, int(d.get("n_samples", 0)), str(d.get("source", "")))


def _newton(phi, r2, ridge, max_iter=100):
    """argmin_w Σ [φw + r² e^{−φw}] + ridge‖w_{1:}‖² (convex) by damped Newton."""
    R = np.diag([0.0] + [ridge] * (phi.shape[1] - 1))
    w = np.zeros(phi.shape[1])
    w[0] = np.log(max(np.mean(r2), 1e-300))

    def loss(w):
        z = phi @ w
        return float(np.sum(z + r2 * np.exp(-np.clip(z, -700, 700))) + w @ R @ w)

    f = loss(w)
    for _ in range(max_iter):
        e = r2 * np.exp(-np.clip(phi @ w, -700, 700))
        g = phi.T @ (1.0 - e) + 2 * R @ w
        H = (phi * e[:, None]).T @ phi + 2 * R + 1e-12 * np.eye(len(w))
        step = np.linalg.solve(H, g)
        t = 1.0
        while t > 1e-10:
            cand = w - t * step
            fc = loss(cand)
            if fc <= f - 1e-4 * t * (g @ step):
                break
            t *= 0.5
        else:
            break
        converged = abs(f - fc) <= 1e-12 * max(abs(f), 1.0)
        w, f = cand, fc
        if converged:
            break
    return w


def fit_error_model(residual, dq, ddq, tau_hat, *, ridge: float = RIDGE, source: str = "") -> ErrorModel:
    """The error model of residuals (S, n) on held-out samples with their q̇, q̈ and the model's
    τ̂ there (module docstring). DataError for fewer than 20 samples or non-finite input."""
    r = np.atleast_2d(np.asarray(residual, dtype=np.float64))
    arrs = [np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (dq, ddq, tau_hat)]
    if any(a.shape != r.shape for a in arrs) or not all(np.all(np.isfinite(a)) for a in (r, *arrs)):
        raise DataError(f"the error model needs finite residuals, dq, ddq and tau_hat of one shape (S, n); got {r.shape}, "
                        f"{[a.shape for a in arrs]}")
    S, n = r.shape
    if S < 20:
        raise DataError(f"the error model needs at least 20 held-out samples, got {S}")
    scale = np.stack([np.maximum(np.std(np.abs(a), axis=0), 1e-12) for a in arrs], axis=1)  # (n, 3)
    phi = _features(*arrs, scale)
    w = np.stack([_newton(phi[:, j], r[:, j] ** 2, ridge) for j in range(n)])
    return ErrorModel(w, scale, S, source)


def coverage_report(error, std) -> dict:
    """How a predictive standard deviation tracks the error on samples (S, n): the ±2σ coverage
    overall, per joint and within each tercile of σ (per joint, then pooled), and the Spearman
    correlation of σ with |error| per joint (its median too)."""
    from scipy import stats

    e, s = np.abs(np.asarray(error, dtype=np.float64)), np.asarray(std, dtype=np.float64)
    inside = e <= 2.0 * s
    terc = np.zeros_like(inside, dtype=int)
    for j in range(e.shape[1]):
        terc[:, j] = np.searchsorted(np.quantile(s[:, j], [1 / 3, 2 / 3]), s[:, j], side="right")
    rho = [float(stats.spearmanr(s[:, j], e[:, j]).statistic) if np.ptp(s[:, j]) > 0 else float("nan") for j in range(e.shape[1])]
    return {"coverage_2sigma": float(inside.mean()), "coverage_2sigma_joints": inside.mean(axis=0).tolist(),
            "coverage_2sigma_terciles": [float(inside[terc == k].mean()) for k in range(3)], "nominal": 0.9545,
            "spearman_std_abs_error_joints": rho, "spearman_median": float(np.nanmedian(rho)) if np.any(np.isfinite(rho)) else float("nan")}
