# SPDX-License-Identifier: MIT
"""The standard SE-ARD GP baseline: fits, independent outputs, clear errors."""

import numpy as np
import pytest
from conftest import two_link_data

from lagrangian_gp.segp import fit_standard_gp


def test_standard_gp_fits_and_has_diagonal_covariance():
    rng = np.random.default_rng(0)
    tr = two_link_data(rng, 30, sigma_tau=0.05)
    m = fit_standard_gp(*tr, max_iter=60)
    pred = m.torque(*tr[:3])
    assert np.sqrt(np.mean((np.asarray(pred.mean) - tr[3]) ** 2)) < 0.5
    cov = np.asarray(pred.cov)
    assert cov.shape == (30, 2, 2)
    assert np.all(cov[:, 0, 1] == 0.0) and np.all(cov[:, [0, 1], [0, 1]] >= 0)
    one = m.torque(tr[0][0], tr[1][0], tr[2][0])
    np.testing.assert_allclose(one.mean, pred.mean[0], atol=1e-10)
    with pytest.raises(ValueError, match="joints"):
        m.torque(np.zeros(3), np.zeros(3), np.zeros(3))
