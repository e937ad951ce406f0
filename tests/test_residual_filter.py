# SPDX-License-Identifier: MIT
"""The observers' residual filter (lagrangian_gp.observers.residual_filter): its one noise
response (a discrete Lyapunov solve) against its definition, the impulse response of the
observer itself, and the per-joint form the detection thresholds use against the whole one."""

import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import rounding

from lagrangian_gp.errors import OptionError
from lagrangian_gp.observers import (
    CovarianceAdaptiveGain,
    MomentumObserver,
    PDMomentumObserver,
    StaticGain,
)
from lagrangian_gp.observers.residual_filter import (
    ResidualFilter,
    h2_squared_of,
    stationary_noise_covariance,
)
from lagrangian_gp.robots import TwoLinkArm

T = 1e-3
SIGMA_N = np.array([[0.04, 0.01], [0.01, 0.09]])  # correlated torque noise [Nm²]
K_FULL = np.array([[40.0, 5.0], [5.0, 30.0]])


def _impulse_sum(observer, Sigma_n, seconds=10.0):
    """Σ_l H_l Σ_n H_lᵀ over the observer's own impulse response (its linear_response)."""
    n, L = observer.n_dof, int(seconds / T)
    u = np.zeros((L + 1, n, n))
    u[1] = np.eye(n)
    H = observer.linear_response(np.arange(L + 1) * T, u)[1:]
    return np.einsum("lij,jk,lmk->im", H, Sigma_n, H)


@pytest.mark.parametrize("observer", [MomentumObserver(TwoLinkArm(), StaticGain(K_FULL)),
                                      PDMomentumObserver(TwoLinkArm(), StaticGain(K_FULL), K_D=np.diag([20.0, 10.0]))],
                         ids=["mo", "pd-mo"])
def test_noise_response_equals_the_observers_impulse_response(observer):
    got = stationary_noise_covariance(observer, SIGMA_N, T)
    want = _impulse_sum(observer, SIGMA_N)
    # 10 s of the response (ρ^10000 ≈ 0) summed in float64: γ_L relative, L = 10^4 terms; the
    # Lyapunov solve of the (2n)² system adds γ_{(2n)^2} times its condition (1/(1 − ρ²) ≲ 1e3)
    np.testing.assert_allclose(got, want, rtol=rounding(10_000) + rounding(16, 1e3))
    assert np.allclose(got, got.T) and np.linalg.eigvalsh(got).min() > 0


def test_the_per_joint_form_is_the_diagonal_of_the_whole():
    kp, kd = np.array([40.0, 25.0]), np.array([20.0, 10.0])
    for observer, form in ((MomentumObserver(TwoLinkArm(), StaticGain(np.diag(kp))), "mo"),
                           (PDMomentumObserver(TwoLinkArm(), StaticGain(np.diag(kp)), K_D=np.diag(kd)), "pd")):
        whole = stationary_noise_covariance(observer, np.eye(2), T)
        per_joint = h2_squared_of(form, kp, kd, T)
        np.testing.assert_allclose(np.diag(whole), per_joint, rtol=rounding(16, 1e3))
        traced = np.asarray(ResidualFilter.of(observer, T).h2_squared(jnp.diag(jnp.asarray(kp))))
        np.testing.assert_allclose(traced, per_joint, rtol=rounding(16, 1e3))
    np.testing.assert_allclose(h2_squared_of("mo", kp, kd, T), T * kp / (2 - T * kp), rtol=4 * rounding(1))


def test_an_adaptive_gain_needs_its_matrix_and_an_unstable_filter_is_refused(two_link_model):
    adaptive = MomentumObserver(two_link_model[0], CovarianceAdaptiveGain())
    with pytest.raises(OptionError, match="gain matrix"):
        stationary_noise_covariance(adaptive, SIGMA_N, T)
    assert stationary_noise_covariance(adaptive, SIGMA_N, T, K=40.0 * np.eye(2)).shape == (2, 2)
    with pytest.raises(OptionError, match="not stable"):
        stationary_noise_covariance(MomentumObserver(TwoLinkArm(), StaticGain(40.0)), SIGMA_N, 0.06)
