# SPDX-License-Identifier: MIT
r"""Lemma 2's constants and bounds for a fitted exact L-GP, along trajectories, and the derivative
bound of App. C (paper Table II; ``docs/theory.md``, "Error bounds")."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..kernels import cross_covariance, torque_functional
from ..posterior.base import AbstractPosterior
from ..posterior.exact import LagrangianGP
from .forms import BoundForm, bound_radius, lemma2_bound, lipschitz_posterior_mean, modulus_of_continuity
from .scaling import beta, beta_finite, check_probability

__all__ = [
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
    n = model.n_dof

    def cross_x(x):
        return model.observation_cross(torque_functional(*_x_split(x, n)))

    jac_norm = jax.jit(jax.vmap(lambda x: jnp.sqrt(jnp.sum(jax.jacfwd(cross_x)(x) ** 2))))
    Xd = np.asarray(X_domain, dtype=np.float64)
    vals = [np.asarray(jac_norm(jnp.asarray(Xd[i : i + chunk]))) for i in range(0, len(Xd), chunk)]
    return float(np.max(np.concatenate(vals)))


def kernel_max_fro(model, X_domain) -> float:
    r"""max over domain samples of tr K(x, x) ≥ max ‖K(x, x')‖_F (Cauchy-Schwarz for a PSD kernel)."""
    n = model.n_dof
    hp, cfg = model.hyperparameters, model.cfg

    def tr(x):
        f = torque_functional(*_x_split(x, n))
        return jnp.trace(cross_covariance(hp, cfg, f, f))

    return float(jnp.max(jax.jit(jax.vmap(tr))(jnp.asarray(X_domain))))


def _require_exact(model, what):
    if not isinstance(model, LagrangianGP):
        raise ValueError(
            f"{what}: Lemma 1-2's constants (‖K_y⁻¹‖, the data count, ‖α‖) belong to the exact GP "
            f"posterior; got a {type(model).__name__}. Compute the bound constants with an exact L-GP "
            "(lagrangian_gp.fit), e.g. the one whose hyperparameters a sparse model reuses."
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
    if isinstance(torque_fn, AbstractPosterior):
        torque_fn = torque_fn.torque_mean_at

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
    check_probability("delta", delta)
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
    n = model.n_dof
    hp, cfg = model.hyperparameters, model.cfg

    def cross_x(z):
        return model.observation_cross(torque_functional(*_x_split(z, n)))  # (n, N)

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

