# SPDX-License-Identifier: MIT
"""The SE-GP baseline against an independent NumPy posterior, and clear errors."""

import numpy as np
import pytest
from conftest import two_link_data

from lagrangian_gp.baselines import SEGP, condition_segp, fit_segp


def _numpy_posterior(m: SEGP, Y, x):
    """Independent GPML Alg. 2.1 per joint in NumPy, from the fitted hyperparameters and the
    training targets Y (D, n): mean and variance at the inputs x (B, 3n)."""
    X = np.asarray(m.X)
    D = X.shape[0]
    means, variances = [], []
    for j in range(m.n_dof):
        s, ls, sn = float(m.signal_std[j]), np.asarray(m.length_scales[j]), float(m.noise_std[j])
        k = lambda a, b: s**2 * np.exp(-0.5 * np.sum(((a[:, None] - b[None]) / ls) ** 2, axis=-1))  # noqa: E731
        A = k(X, X) + (sn**2 + 1e-8) * np.eye(D)
        Ks = k(x, X)
        means.append(Ks @ np.linalg.solve(A, Y[:, j]))
        variances.append(s**2 - np.einsum("bd,db->b", Ks, np.linalg.solve(A, Ks.T)))
    return np.stack(means, axis=1), np.stack(variances, axis=1)


def test_segp_matches_an_independent_numpy_posterior():
    rng = np.random.default_rng(0)
    tr = two_link_data(rng, 30, sigma_tau=0.05)
    m = fit_segp(*tr, max_iter=60)
    te = two_link_data(rng, 12)
    pred = m.torque(*te[:3])
    x = np.concatenate(te[:3], axis=1)
    mean, var = _numpy_posterior(m, tr[3], x)
    np.testing.assert_allclose(np.asarray(pred.mean), mean, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(np.diagonal(np.asarray(pred.cov), axis1=1, axis2=2), np.maximum(var, 0.0), rtol=1e-6, atol=1e-9)
    # the weights reproduce the training targets through the kernel: mean at the data ≈ targets
    assert np.sqrt(np.mean((np.asarray(m.torque(*tr[:3]).mean) - tr[3]) ** 2)) < 0.5
    # conditioning on other data with the same hyperparameters gives that data's posterior
    m2 = condition_segp(m, *te)
    np.testing.assert_allclose(np.asarray(m2.signal_std), np.asarray(m.signal_std))
    assert np.sqrt(np.mean((np.asarray(m2.torque(*te[:3]).mean) - te[3]) ** 2)) < np.sqrt(np.mean((mean - te[3]) ** 2))
    one = m.torque(te[0][0], te[1][0], te[2][0])
    np.testing.assert_allclose(one.mean, pred.mean[0], atol=1e-10)
    assert m.kind == "segp" and m.has_covariance


def test_segp_errors():
    rng = np.random.default_rng(1)
    m = fit_segp(*two_link_data(rng, 10), max_iter=5)
    with pytest.raises(ValueError, match="joints"):
        m.torque(np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="no mass matrix"):
        m.observer_model()
