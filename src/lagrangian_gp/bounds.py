# SPDX-License-Identifier: MIT
r"""Probabilistic model-error bounds for (multi-output) GPs: paper Sec. III, App. A-D.

Scaling factor (eqs. 14, 16). For :math:`\epsilon \sim \mathcal N(0, I_N)`,
:math:`\Pr\{\|\epsilon\| > \rho\} = Q(N/2, \rho^2/2)` with :math:`Q` the regularised upper
incomplete gamma function. With a union bound over :math:`M` points,
:math:`\beta = \sqrt{2\,Q^{-1}(N/2, \delta/M)}`. :math:`\delta/M` reaches 1e-345 and below, where
``scipy.special.gammainccinv`` returns ``inf``: :func:`beta` solves
:math:`\log Q(N/2, x) = \log\delta - \log M` in log space (Newton on a continued fraction).

Three bound forms on :math:`f(x) \sim \mathcal N(\mu(x), \Sigma(x))` (see :class:`BoundForm`):

* ``"ellipsoid"``: :math:`(f-\mu)^\top\Sigma^{-1}(f-\mu) \le \beta^2` - holds with probability
  exactly :math:`1-\delta` per point (what Lemma 1's proof, App. A, establishes);
* ``"lambda_max"``: :math:`\|f-\mu\| \le \beta\sqrt{\bar\lambda(\Sigma)}` - implied by the
  ellipsoid, probability :math:`\ge 1-\delta`; **the default** and the form the observer
  theorems use;
* ``"printed"``: :math:`\|f-\mu\| \le \beta\sqrt{\underline\lambda(\Sigma)}` - Lemma 1-2 as
  printed. **Not a valid bound**: App. A needs
  :math:`\|f-\mu\| \le \sqrt{\bar\lambda(\Sigma)}\|\epsilon\|`, not :math:`\underline\lambda`
  (measured: violated in ~97 % of draws for N = 7, δ = 0.05). Kept only to reproduce the
  paper's figures.

References: Lederer, Umlauft, Hirche, NeurIPS 2019 ([38]); Beckers, Kulić, Hirche, Automatica
2019 ([30]); REFERENCES §2.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import scipy.special as sp

__all__ = [
    "BoundForm",
    "log_upper_gamma_regularized",
    "beta",
    "beta_finite",
    "log_covering_ball",
    "log_covering_box",
    "lederer_beta",
    "bound_radius",
    "ellipsoid_statistic",
    "modulus_of_continuity",
    "lipschitz_posterior_mean",
    "lemma2_bound",
    "lederer_gamma",
    "per_dimension_bound",
    "BoundConstants",
    "kernel_lipschitz",
    "kernel_max_fro",
    "inverse_gram_fro",
    "torque_lipschitz",
    "model_bound_constants",
    "trajectory_bound",
    "torque_jacobian_distribution",
    "derivative_bound",
    "derivative_bound_along",
]

BoundForm = Literal["ellipsoid", "lambda_max", "printed"]
_FORMS = ("ellipsoid", "lambda_max", "printed")


# ----------------------------------------------------------------------------- arithmetic
def _check_prob(name, delta):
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
    delta = _check_prob("delta", delta)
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
    delta = _check_prob("delta", delta)
    return 2.0 * (float(log_M) - math.log(delta))


# ----------------------------------------------------------------------------- bound forms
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
    r"""The [30]-style bound for N independent scalar GPs (REFERENCES §2.4):
    :math:`\sqrt{\sum_j(\sqrt{\beta_L(d;\delta/N)}\,\sigma_j(x) + \gamma_j(d))^2}`.
    Valid only for a diagonal (uncorrelated) posterior, e.g. the standard GP."""
    s = np.asarray(stds, dtype=np.float64)
    g = np.broadcast_to(np.asarray(gammas, dtype=np.float64), s.shape)
    return np.sqrt(np.sum((math.sqrt(beta_L_per_dim) * s + g) ** 2, axis=-1))


# ----------------------------------------------------------------------------- fitted models


@dataclasses.dataclass(frozen=True)
class BoundConstants:
    r"""The constants of Lemma 2 for one fitted model on one domain (paper Table II).

    Attributes:
        delta: violation probability δ.
        d: discretisation constant.
        log_M: natural log of the covering number M_d of the domain.
        beta: β(δ, d) of eq. (16) for the model's output dimension.
        L_K: kernel Lipschitz constant (19), max over domain samples of ‖∂K(x, X)/∂x‖_F.
        L_mu: posterior-mean Lipschitz constant L_K √D ‖α‖.
        L_f: Lipschitz constant of the true torque function (App. D), supplied or estimated.
        Ky_inv_fro: ‖K_y⁻¹‖_F.
        K_max_fro: max over the domain of ‖K(x, x')‖_F, bounded by max_x tr K(x, x) (PSD kernel).
        s_d: the modulus of continuity s(d) of eq. (18).
        n_data: D.
        domain: a description of the domain and covering used.
    """

    delta: float
    d: float
    log_M: float
    beta: float
    L_K: float
    L_mu: float
    L_f: float
    Ky_inv_fro: float
    K_max_fro: float
    s_d: float
    n_data: int
    domain: str

    @property
    def log10_M(self) -> float:
        return self.log_M / math.log(10.0)

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["log10_M"] = self.log10_M
        return out


def _x_split(x, n):
    return x[:n], x[n : 2 * n], x[2 * n :]


def kernel_lipschitz(model, X_domain, *, chunk: int = 64) -> float:
    r"""L_K of eq. (19): max over domain samples of the Frobenius norm of ∂K(x, X)/∂x.

    By the mean-value theorem (App. D, eq. 53) this bounds ‖K(x,·) − K(x',·)‖_F/‖x − x'‖ on the
    segment; it is exact on the samples and approximate between them (state the samples used).
    """
    from .kernels import torque_functional

    n = model.n_dof

    def cross_x(x):
        return model._cross(torque_functional(*_x_split(x, n)))

    jac_norm = jax.jit(jax.vmap(lambda x: jnp.sqrt(jnp.sum(jax.jacfwd(cross_x)(x) ** 2))))
    Xd = np.asarray(X_domain, dtype=np.float64)
    vals = [np.asarray(jac_norm(jnp.asarray(Xd[i : i + chunk]))) for i in range(0, len(Xd), chunk)]
    return float(np.max(np.concatenate(vals)))


def kernel_max_fro(model, X_domain) -> float:
    r"""max over domain samples of tr K(x, x) ≥ max ‖K(x, x')‖_F (Cauchy-Schwarz for a PSD kernel)."""
    from .kernels import cross_covariance, torque_functional

    n = model.n_dof
    hp, cfg = model.hyperparameters, model.cfg

    def tr(x):
        f = torque_functional(*_x_split(x, n))
        return jnp.trace(cross_covariance(hp, cfg, f, f))

    return float(jnp.max(jax.jit(jax.vmap(tr))(jnp.asarray(X_domain))))


def _require_exact(model, what):
    from .sparse import SparseLagrangianGP

    if isinstance(model, SparseLagrangianGP):
        raise ValueError(
            f"{what}: Lemma 1-2's constants (‖K_y⁻¹‖, the data count, ‖α‖) belong to the exact GP "
            "posterior; this is a sparse L-GP. Compute the bound constants with an exact L-GP (lagrangian_gp.fit), "
            "e.g. the one whose hyperparameters the sparse model reuses."
        )


def inverse_gram_fro(model) -> float:
    """‖K_y⁻¹‖_F = ‖L⁻ᵀ L⁻¹‖_F from the stored inverse Cholesky factor."""
    _require_exact(model, "inverse_gram_fro")
    Li = np.asarray(model.chol_inv)
    return float(np.linalg.norm(Li.T @ Li, "fro"))


def torque_lipschitz(torque_fn, X_domain, n_dof: int, *, chunk: int = 256) -> float:
    r"""L_τ of App. D, eq. (55): max over domain samples of ‖∂τ/∂x‖_F, x = (q, dq, ddq).

    Args:
        torque_fn: single-sample ``tau(q, dq, ddq)`` in JAX (e.g. a robot's ``torque``), or a
            fitted :class:`~lagrangian_gp.LagrangianGP`, whose posterior-mean torque is used.
        X_domain: (S, 3 n_dof) samples of the domain.
    """
    if hasattr(torque_fn, "_torque1"):
        model = torque_fn
        torque_fn = lambda q, dq, ddq: model._torque1(q, dq, ddq)[0]  # noqa: E731

    def jn(x):
        J = jax.jacfwd(lambda z: torque_fn(*_x_split(z, n_dof)))(x)
        return jnp.sqrt(jnp.sum(J * J))

    f = jax.jit(jax.vmap(jn))
    Xd = np.asarray(X_domain, dtype=np.float64)
    return float(max(np.max(np.asarray(f(jnp.asarray(Xd[i : i + chunk])))) for i in range(0, len(Xd), chunk)))


def model_bound_constants(
    model,
    X_domain,
    *,
    delta: float,
    d: float,
    log_M: float,
    L_f: float,
    domain: str,
) -> BoundConstants:
    """All Lemma 2 constants of a fitted L-GP (paper Table II) on a sampled domain."""
    _check_prob("delta", delta)
    _require_exact(model, "model_bound_constants")
    N = model.n_dof
    L_K = kernel_lipschitz(model, X_domain)
    Ky = inverse_gram_fro(model)
    Kmax = kernel_max_fro(model, X_domain)
    D = model.n_data
    alpha_norm = float(np.linalg.norm(np.asarray(model.alpha)))
    return BoundConstants(
        delta=float(delta),
        d=float(d),
        log_M=float(log_M),
        beta=beta(delta, log_M, N),
        L_K=L_K,
        L_mu=lipschitz_posterior_mean(L_K, D, alpha_norm),
        L_f=float(L_f),
        Ky_inv_fro=Ky,
        K_max_fro=Kmax,
        s_d=modulus_of_continuity(d, L_K, D, Ky, Kmax),
        n_data=D,
        domain=domain,
    )


def trajectory_bound(model, q, dq, ddq, constants: BoundConstants, *, form: BoundForm = "lambda_max", chunk: int = 8192):
    r"""Δ(x(t)) of Lemma 2 along a trajectory, and the posterior mean and covariance used.

    Returns:
        ``(delta_t (T,), mean (T, n), cov (T, n, n))``; ``form="printed"`` gives the as-printed
        λ_min variant (not a valid bound).
    """
    T = len(q)
    means, covs = [], []
    for i in range(0, T, chunk):
        g = model.torque(q[i : i + chunk], dq[i : i + chunk], ddq[i : i + chunk])
        means.append(np.asarray(g.mean))
        covs.append(np.asarray(g.cov))
    mean, cov = np.concatenate(means), np.concatenate(covs)
    Delta = lemma2_bound(cov, constants.beta, constants.s_d, constants.L_f, constants.L_mu, constants.d, form)
    return Delta, mean, cov


def torque_jacobian_distribution(model, q, dq, ddq):
    r"""Posterior of vec(∂τ/∂x) at one state, x = (q, dq, ddq) (App. C).

    Differentiation is linear, so vec(∂τ/∂x) is a GP with cross-covariance ∂_x K(x, X) and prior
    covariance ∂_x ∂_x' K(x, x'). Returns ``(mean (n·3n,), cov (n·3n, n·3n))``, row-major in
    (joint i, input k).
    """
    x = jnp.concatenate([jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq)])
    return _jac_dist_impl(model, x)


@jax.jit
def _jac_dist_impl(model, x):
    from .kernels import cross_covariance, torque_functional

    n = model.n_dof
    hp, cfg = model.hyperparameters, model.cfg

    def cross_x(z):
        return model._cross(torque_functional(*_x_split(z, n)))  # (n, N)

    Jc = jax.jacfwd(cross_x)(x)  # (n, N, 3n)
    Jc = jnp.transpose(Jc, (0, 2, 1)).reshape(n * 3 * n, -1)  # rows (i, k)

    def k(z1, z2):
        return cross_covariance(hp, cfg, torque_functional(*_x_split(z1, n)), torque_functional(*_x_split(z2, n)))

    P = jax.jacfwd(jax.jacfwd(k, argnums=1), argnums=0)(x, x)  # (n, n, 3n_l, 3n_k)
    P = jnp.transpose(P, (0, 3, 1, 2)).reshape(n * 3 * n, n * 3 * n)
    B = Jc @ model.chol_inv.T
    mean = Jc @ model.alpha
    if model.prior is not None:
        Jp = jax.jacfwd(lambda z: model.prior.torque(*_x_split(z, n)))(x)
        mean = mean + Jp.reshape(-1)
    cov = P - B @ B.T
    return mean, 0.5 * (cov + cov.T)


def derivative_bound(model, q, dq, ddq, xdot, beta_value, *, s_bar: float = 0.0, L_terms: float = 0.0, d: float = 0.0, form: BoundForm = "lambda_max"):
    r"""Bound (50)-(51) on ‖dτ/dt − dμ/dt‖ along a motion: ϱ(x)·‖ẋ‖ with
    :math:`\varrho = \beta\sqrt{\lambda(\Sigma_{\tilde f}(x)) + \bar s(d)} + (L_{\tilde f} + L_{\bar\mu})d`.

    Args:
        xdot: time derivative of x = (q, dq, ddq), shape (3n,).
        beta_value: β for the output dimension n·3n of vec(∂τ/∂x).
        s_bar, L_terms, d: the Lemma 2 extension terms of the derivative GP (0 on a finite set).
    """
    _, cov = torque_jacobian_distribution(model, q, dq, ddq)
    rho = bound_radius(np.asarray(cov), beta_value, form, s_bar) + L_terms * d
    return float(rho * np.linalg.norm(np.asarray(xdot)))


def derivative_bound_along(model, t, q, dq, ddq, idx, delta: float) -> np.ndarray:
    r"""Δ̃ samples of Theorem 2: :func:`derivative_bound` at the states ``idx`` of a uniformly
    sampled motion, with β of Lemma 1 for that finite set (output dimension n·3n) and
    ẋ = (q̇, q̈, d³q), d³q by central differences of ``ddq``. Returns (len(idx),) [Nm/s]; their
    maximum is Δ̃ on that set."""
    q, dq, ddq = (np.asarray(a, dtype=np.float64) for a in (q, dq, ddq))
    idx = np.asarray(idx)
    n = q.shape[1]
    dddq = np.gradient(ddq, float(t[1] - t[0]), axis=0)
    beta_d = beta_finite(delta, len(idx), n * 3 * n)
    return np.asarray([
        derivative_bound(model, q[i], dq[i], ddq[i], np.concatenate([dq[i], ddq[i], dddq[i]]), beta_d) for i in idx
    ])
