# SPDX-License-Identifier: MIT
"""Tolerances derived from the problem, not from one machine's run.

Two computations of the same quantity in float64 that differ only in the order of their floating
point operations (another CPU's vector width, another BLAS thread count, a sum split across
devices, a fused against an unfused program) agree to within the forward error of the
computation: the rounding of each operation (unit roundoff ``U = eps / 2``), accumulated over
the ``n`` terms of the longest sum or factorisation involved (Higham's ``γ_n = n U / (1 - n U)``,
*Accuracy and Stability of Numerical Algorithms*, §3.1), and amplified by the condition number
``κ`` of the problem (a solve with, or a factorisation of, a matrix of condition ``κ``).

So a comparison of two evaluation orders asserts ``rel_error <= rounding(n, κ)``; a comparison
with an independent implementation (autodiff against a closed form, pinocchio against the
package's recursion) uses the same bound with that computation's ``n`` and ``κ``. Each test names
its ``n`` and ``κ`` next to the assertion."""

from __future__ import annotations

import numpy as np

EPS = float(np.finfo(np.float64).eps)  # 2.2e-16
U = EPS / 2  # unit roundoff of float64


def gamma(n: int) -> float:
    """Higham's γ_n = n U / (1 - n U): the worst-case relative error of ``n`` float64 operations
    in sequence (a sum or dot product of ``n`` terms, a Cholesky factor of an ``n × n`` matrix)."""
    n = int(n)
    if n * U >= 1:
        raise ValueError(f"gamma({n}) is unbounded in float64")
    return n * U / (1 - n * U)


def rounding(n: int, condition: float = 1.0) -> float:
    """Relative forward-error bound γ_n · κ of a computation of ``n`` terms whose result has
    condition number ``condition`` with respect to the rounding of those terms."""
    return gamma(n) * max(1.0, float(condition))


def rel_max(a, b) -> float:
    """max |a − b| / max |b|: the relative difference of two arrays, scaled by the largest entry."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), np.finfo(float).tiny))


def observation_condition(model) -> float:
    """κ(A) of an exact L-GP's observation covariance A = L Lᵀ (Gram matrix + noise + jitter),
    from its stored inverse factor: κ(A) = κ(L⁻¹)²."""
    return float(np.linalg.cond(np.asarray(model.chol_inv))) ** 2


def posterior_tolerance(model) -> float:
    """Relative bound γ_N κ(A) on the rounding of an exact L-GP's posterior (its N observations'
    weights α = A⁻¹ y and covariance reductions (C L⁻ᵀ)(C L⁻ᵀ)ᵀ): two evaluation orders of the
    same posterior agree to it, relative to the prior's scale (the posterior covariance is a
    difference of two prior-sized terms, so its error scales with the prior covariance)."""
    return rounding(int(np.asarray(model.chol_inv).shape[0]), observation_condition(model))


def assert_same_posterior(a, b, model, *, prior_cov=None, err_msg=""):
    """Two Gaussians ``a`` and ``b`` (``.mean``, ``.cov``) of ``model``'s posterior computed in
    different orders: the means to :func:`posterior_tolerance` times their scale, the covariances
    to it times ``prior_cov``'s scale (default: their own)."""
    tol = posterior_tolerance(model)
    mean_b, cov_b = np.asarray(b.mean), np.asarray(b.cov)
    np.testing.assert_allclose(np.asarray(a.mean), mean_b, rtol=0, atol=tol * max(1.0, float(np.abs(mean_b).max())),
                               err_msg=err_msg)
    scale = float(np.abs(np.asarray(cov_b if prior_cov is None else prior_cov)).max())
    np.testing.assert_allclose(np.asarray(a.cov), cov_b, rtol=0, atol=tol * max(scale, float(np.abs(cov_b).max())),
                               err_msg=err_msg)


def prior_torque_cov(model, q, dq, ddq):
    """The prior torque covariance K(x, x) of ``model``'s kernel at each query state, (B, n, n)
    (or (n, n) for one state): the scale of the rounding of a posterior covariance there."""
    import jax
    import jax.numpy as jnp

    from lagrangian_gp.kernels import torque_cross_block

    x = tuple(jnp.atleast_2d(jnp.asarray(a)) for a in (q, dq, ddq))
    K = jax.vmap(lambda *xi: torque_cross_block(model.hyperparameters, model.cfg, xi, xi))(*x)
    return np.asarray(K) if np.ndim(q) > 1 else np.asarray(K[0])
