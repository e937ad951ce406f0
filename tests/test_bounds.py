# SPDX-License-Identifier: MIT
"""Error bounds: β against mpmath, monotonicity, empirical coverage, Lemma 2 on GP paths."""

import math

import mpmath
import numpy as np
import pytest
from conftest import N_BATCH

from lagrangian_gp import bounds as B

LN10 = math.log(10.0)


def _beta_mpmath(delta, log_M, N):
    mpmath.mp.dps = 40
    a = mpmath.mpf(N) / 2
    t = mpmath.log(delta) - log_M
    f = lambda x: mpmath.log(mpmath.gammainc(a, x, mpmath.inf, regularized=True)) - t  # noqa: E731
    hi = -t + a * mpmath.log(-t + 2) + 60
    return float(mpmath.sqrt(2 * mpmath.findroot(f, (mpmath.mpf("1e-12"), hi), solver="anderson")))


@pytest.mark.parametrize("N", [1, 2, 7, 21])
def test_beta_matches_mpmath_including_extreme_range(N):
    for delta in (0.5, 1e-5, 1e-300):
        for log_M in (0.0, 10.0, 1000 * LN10):
            got = B.beta(delta, log_M, N)
            want = _beta_mpmath(delta, log_M, N)
            assert abs(got - want) <= 1e-10 * want, (N, delta, log_M, got, want)


def test_beta_check_values_from_the_paper():
    # the paper's Fig. 1 set-up: unit ball in R^21, N = 7
    for delta, d, want in [(1e-1, 1e-15, 39.74), (1e-10, 1e-15, 40.26), (1e-5, 1e-2, 18.24), (1e-10, 9, 7.86)]:
        assert round(B.beta(delta, B.log_covering_ball(21, d), 7), 2) == want
    assert abs(B.beta(1e-10, 335 * LN10, 7) - 40.2476) < 5e-5
    assert abs(B.beta(1e-10, 336.26 * LN10, 7) - 40.32) < 5e-3
    # [38]'s β_L = 2 log(M/δ): ratio ≈ 39.5 as the paper plots it, ≈ 1 against its square root
    lm = B.log_covering_ball(21, 1e-15)
    ratio = B.lederer_beta(1e-10, lm) / B.beta(1e-10, lm, 7)
    assert 39 < ratio < 40
    assert 0.95 < math.sqrt(B.lederer_beta(1e-10, lm)) / B.beta(1e-10, lm, 7) < 1.05


def test_monotonicity():
    deltas = [0.5, 0.1, 1e-3, 1e-10, 1e-100, 1e-300]
    b = [B.beta(dl, 50.0, 7) for dl in deltas]
    assert all(x < y for x, y in zip(b, b[1:]))
    ms = [0.0, 1.0, 100.0, 1e4]
    b = [B.beta(0.01, m, 3) for m in ms]
    assert all(x < y for x, y in zip(b, b[1:]))
    ds = [5.0, 1.0, 1e-3, 1e-15]
    cov = [B.log_covering_ball(21, d) for d in ds]
    assert all(x < y for x, y in zip(cov, cov[1:]))
    box = [B.log_covering_box([2.0, 3.0], d) for d in ds]
    assert all(x <= y for x, y in zip(box, box[1:]))
    assert B.log_covering_ball(21, 100.0) == 0.0 and B.log_covering_box([1.0], 10.0) == 0.0


def test_covering_of_a_box_really_covers():
    rng = np.random.default_rng(0)
    sides, d = np.array([1.0, 0.5]), 0.1
    h = 2 * d / math.sqrt(2)
    n = np.maximum(1, np.ceil(sides / h)).astype(int)
    assert math.isclose(math.exp(B.log_covering_box(sides, d)), n.prod())
    grids = [(np.arange(k) + 0.5) * s / k for k, s in zip(n, sides)]
    nodes = np.array(np.meshgrid(*grids, indexing="ij")).reshape(2, -1).T
    x = rng.uniform(0, 1, (2000, 2)) * sides
    dist = np.min(np.linalg.norm(x[:, None] - nodes[None], axis=2), axis=1)
    assert dist.max() <= d


def test_bound_forms_on_gaussian_draws():
    """Ellipsoid: violation frequency = δ; λ_max: ≤ δ; as printed (λ_min): far above δ."""
    rng = np.random.default_rng(1)
    N, delta, n = 7, 0.05, 40000
    A = rng.normal(size=(N, N))
    Sigma = A @ A.T + 0.1 * np.eye(N)
    b = B.beta_finite(delta, 1, N)
    e = rng.multivariate_normal(np.zeros(N), Sigma, size=n)
    ell = B.ellipsoid_statistic(e, np.zeros(N), Sigma)
    se = math.sqrt(delta * (1 - delta) / n)
    assert abs(np.mean(ell > b) - delta) < 4 * se
    norms = np.linalg.norm(e, axis=1)
    assert np.mean(norms > B.bound_radius(Sigma, b, "lambda_max")) < delta
    assert np.mean(norms > B.bound_radius(Sigma, b, "printed")) > 0.5


def _se_mo_kernel(X1, X2, ls, Bm):
    r = (X1[:, None, :] - X2[None, :, :]) / ls
    k = np.exp(-0.5 * np.sum(r * r, axis=-1))
    return np.kron(k, Bm)  # sample-major blocks k(x, x') B


@pytest.mark.parametrize("p", [1, 2])
def test_lemma2_holds_on_sampled_gp_paths(p):
    """Multi-output SE GP (N = 2, correlated outputs) on [0, 1]^p: sup over a dense grid of
    ‖f − μ‖ − Δ(x) > 0 in at most a fraction δ of posterior draws."""
    rng = np.random.default_rng(2 + p)
    N, ls, noise, delta = 2, 0.3, 0.05**2, 0.1
    Bm = np.array([[1.0, 0.8], [0.8, 1.0]])
    Xtr = rng.uniform(0, 1, (8, p))
    ytr = rng.normal(size=8 * N)
    Ky = _se_mo_kernel(Xtr, Xtr, ls, Bm) + noise * np.eye(8 * N)
    Ky_inv = np.linalg.inv(Ky)
    alpha = Ky_inv @ ytr
    g = np.linspace(0, 1, 60 if p == 1 else 20)
    Xg = g[:, None] if p == 1 else np.array(np.meshgrid(g, g)).reshape(2, -1).T
    Ks = _se_mo_kernel(Xg, Xtr, ls, Bm)
    mean = (Ks @ alpha).reshape(-1, N)
    cov = _se_mo_kernel(Xg, Xg, ls, Bm) - Ks @ Ky_inv @ Ks.T
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    draws = (V * np.sqrt(np.maximum(w, 0))) @ rng.standard_normal((len(w), 3000))
    f = mean[None] + draws.T.reshape(3000, -1, N)
    covs = np.stack([cov[N * i : N * i + N, N * i : N * i + N] for i in range(len(Xg))])
    # Lemma 2 constants with the paper's tiny discretisation (the grid points are a subset of the
    # compact set, so checking them tests the bound); L_K by finite differences
    d = 1e-9
    h = 1e-6
    LK = max(
        np.linalg.norm(_se_mo_kernel(Xg[i : i + 1] + h * np.eye(p)[k], Xtr, ls, Bm) - _se_mo_kernel(Xg[i : i + 1], Xtr, ls, Bm)) / h
        for i in range(len(Xg))
        for k in range(p)
    ) * math.sqrt(p)
    s_d = B.modulus_of_continuity(d, LK, 8, np.linalg.norm(Ky_inv), np.trace(Bm))
    L_mu = B.lipschitz_posterior_mean(LK, 8, np.linalg.norm(alpha))
    seg = g[1] - g[0]
    L_f = max(np.max(np.linalg.norm(np.diff(f.reshape(3000, *(len(g),) * p, N), axis=a + 1), axis=-1)) for a in range(p)) / seg
    beta = B.beta(delta, B.log_covering_box([1.0] * p, d), N)
    Delta = B.lemma2_bound(covs, beta, s_d, L_f, L_mu, d)
    viol = np.any(np.linalg.norm(f - mean[None], axis=2) > Delta[None], axis=1)
    assert viol.mean() <= delta
    # the bound is not vacuous: within a small factor of the largest error seen
    assert Delta.max() < 20 * np.max(np.linalg.norm(f - mean[None], axis=2))


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match="delta must lie in the open interval"):
        B.beta(1.0, 1.0, 2)
    with pytest.raises(ValueError, match="delta"):
        B.beta(0.0, 1.0, 2)
    with pytest.raises(ValueError, match="output dimension N"):
        B.beta(0.1, 1.0, 0)
    with pytest.raises(ValueError, match="log_M"):
        B.beta(0.1, -1.0, 2)
    with pytest.raises(ValueError, match="discretisation d"):
        B.log_covering_ball(3, 0.0)
    with pytest.raises(ValueError, match="discretisation d"):
        B.modulus_of_continuity(-1.0, 1.0, 1, 1.0, 1.0)
    with pytest.raises(ValueError, match="symmetric"):
        B.bound_radius(np.array([[1.0, 0.5], [0.0, 1.0]]), 1.0)
    with pytest.raises(ValueError, match="positive semi-definite"):
        B.bound_radius(np.array([[1.0, 0.0], [0.0, -1.0]]), 1.0)
    with pytest.raises(ValueError, match="form"):
        B.bound_radius(np.eye(2), 1.0, form="lambda_min")


def test_bounds_of_a_fitted_lgp(two_link_model, robot, query_states):
    model, _ = two_link_model
    q, dq, ddq = query_states
    X = np.concatenate([q, dq, ddq], axis=1)
    L_tau = B.torque_lipschitz(robot.torque, X, 2)
    consts = B.model_bound_constants(model, X, delta=1e-3, d=1e-6, log_M=B.log_covering_box([2, 2, 3, 3, 8, 8], 1e-6), L_f=L_tau, domain="test box")
    assert consts.L_K > 0 and consts.Ky_inv_fro > 0 and consts.K_max_fro > 0 and consts.beta > 0
    import jax

    tau_true = np.asarray(jax.vmap(robot.torque)(q, dq, ddq))
    Delta, mean, cov = B.trajectory_bound(model, q, dq, ddq, consts)
    assert Delta.shape == (N_BATCH,)
    assert np.all(np.linalg.norm(mean - tau_true, axis=1) <= Delta)
    # derivative bound: posterior of ∂τ/∂x is PSD and its mean is the Jacobian of the mean
    jm, jc = B.torque_jacobian_distribution(model, q[0], dq[0], ddq[0])
    assert np.linalg.eigvalsh(np.asarray(jc)).min() > -1e-8
    h = 1e-6
    e = np.zeros(2)
    e[1] = h
    fd = (np.asarray(model.torque(q[0], dq[0] + e, ddq[0]).mean) - np.asarray(model.torque(q[0], dq[0] - e, ddq[0]).mean)) / (2 * h)
    np.testing.assert_allclose(np.asarray(jm).reshape(2, 6)[:, 3], fd, atol=1e-5)
    xdot = np.ones(6)
    assert B.derivative_bound(model, q[0], dq[0], ddq[0], xdot, B.beta_finite(1e-3, 1, 12)) > 0
