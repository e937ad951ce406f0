# SPDX-License-Identifier: MIT
r"""The momentum observers' residual as a linear filter of the torque it does not model.

Between samples the observers' residual obeys a linear recursion driven by
w = τ_ext + τ̃ + ν (the external torque, the model error and the torque noise): per joint, for
the MO r_k = (1 − T k) r_{k−1} + T k w_k, for the PD-MO a second-order recursion in (r, s)
(``docs/theory.md``, "Detection thresholds"). What the detection thresholds and the payload
weighting need of it: the state-space matrices (:func:`joint_matrices`), its squared H₂ norm
(the stationary variance under white input, :func:`h2_squared_of`), its squared H∞ norm and
spectral radius, and the time it takes to settle (:func:`settling_time`).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import OptionError
from .gains import StaticGain
from .momentum import AbstractMomentumObserver, MomentumObserver, PDMomentumObserver

__all__ = ["ResidualFilter", "SETTLE_TOLERANCE", "settling_time", "joint_matrices", "recursion_matrices", "stationary_covariance",
           "stationary_noise_covariance", "h2_squared_of", "hinf_squared_of", "spectral_radius_of"]


def joint_matrices(form, k, kd, T):
    """Per-joint state-space matrices (A (…, m, m), b (…, m)) of the residual recursion with
    input w = τ_ext + τ̃ + noise, for proportional gains k (…,): MO m = 1, PD-MO m = 2."""
    xp = jnp if isinstance(k, jax.Array) else np
    k = xp.asarray(k)
    if form == "mo":
        return (1.0 - T * k)[..., None, None], (T * k)[..., None]
    kd = xp.broadcast_to(xp.asarray(kd), k.shape)
    a00 = 1.0 - T * T * k - T * kd
    A = xp.stack([xp.stack([a00, xp.full(k.shape, T)], -1), xp.stack([-T * k, xp.ones(k.shape)], -1)], -2)
    b = xp.stack([T * T * k + T * kd, T * k], -1)
    return A, b


def stationary_covariance(A, B, S):
    """The stationary covariance P = A P Aᵀ + B S Bᵀ of the linear recursion x_k = A x_{k−1} + B w_k
    driven by white w of covariance S (the discrete Lyapunov equation, solved as
    (I − A ⊗ A) vec P = vec(B S Bᵀ)); batched over leading axes, traceable with JAX arrays.
    The one noise response of the residual filter: per joint for the detection thresholds
    (:func:`h2_squared_of`), for the whole observer for payload weighting
    (:func:`stationary_noise_covariance`)."""
    xp = jnp if isinstance(A, jax.Array) else np
    m = A.shape[-1]
    AA = xp.einsum("...ij,...kl->...ikjl", A, A).reshape(A.shape[:-2] + (m * m, m * m))
    Q = (B @ S @ xp.swapaxes(B, -1, -2)).reshape(A.shape[:-2] + (m * m,))
    P = xp.linalg.solve(xp.broadcast_to(xp.eye(m * m), AA.shape) - AA, Q[..., None])[..., 0]
    return P.reshape(A.shape[:-2] + (m, m))


def h2_squared_of(form, k, kd, T):
    """Squared H₂ norm of w → r per joint: Var(r_j) / σ² for white input of variance σ²
    (:func:`stationary_covariance` of the joint's recursion; for the MO its closed form
    T k / (2 − T k))."""
    if form == "mo":
        return T * k / (2.0 - T * k)
    A, b = joint_matrices(form, k, kd, T)
    xp = jnp if isinstance(A, jax.Array) else np
    return stationary_covariance(A, b[..., :, None], xp.ones((1, 1), dtype=A.dtype))[..., 0, 0]


def hinf_squared_of(form, k, kd, T, n_freq: int = 4000):
    """Squared H∞ norm of w → r per joint (host): the largest |H(e^{iω})|² on a grid of [0, π]."""
    k = np.asarray(k, dtype=np.float64)
    if form == "mo":
        return np.ones_like(k)  # a first-order low-pass: peak gain 1 at DC
    A, b = joint_matrices(form, k, kd, T)
    z = np.exp(1j * np.concatenate([[0.0], np.logspace(-7, np.log10(np.pi), n_freq)]))[:, None]
    a00, a01, a10, a11 = (A[None, :, i, j] for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
    det = (z - a00) * (z - a11) - a01 * a10
    H = ((z - a11) * b[None, :, 0] + a01 * b[None, :, 1]) / det  # first entry of (zI − A)⁻¹ b
    return np.max(np.abs(H), axis=0) ** 2


def spectral_radius_of(form, k, kd, T):
    A, _ = joint_matrices(form, np.asarray(k, dtype=np.float64), kd, T)
    return float(np.max(np.abs(np.linalg.eigvals(A))))


class ResidualFilter(eqx.Module):
    """The observer's residual as a per-joint linear filter of w = τ_ext + τ̃ + ν (the model error
    τ̃ and the torque noise ν), at the nominal sample time: MO r_k = (1 − T k) r_{k−1} + T k w_k;
    PD-MO with the state (r, s) (``docs/theory.md``, "Detection thresholds"). ``k`` is the
    joint's diagonal entry of the proportional gain at the step."""

    form: str = eqx.field(static=True)
    sample_time: float
    kd: jax.Array
    """The PD-MO's derivative gain per joint (diagonal of K_D; zeros for the MO)."""
    hinf2: jax.Array
    """Squared H∞ norm per joint (the largest over the proportional gain's range)."""
    spectral_radius: float
    """The filter's spectral radius, the largest over the proportional gain's range (its slowest decay)."""

    @classmethod
    def of(cls, observer: AbstractMomentumObserver, sample_time: float) -> ResidualFilter:
        n = observer.n_dof
        if isinstance(observer, PDMomentumObserver):
            form, kd = "pd", np.diag(np.asarray(observer.K_D))
        elif isinstance(observer, MomentumObserver):
            form, kd = "mo", np.zeros(n)
        else:
            raise OptionError(f"a ContactDetector needs a MomentumObserver or PDMomentumObserver, got {type(observer).__name__}.")
        lo, hi = observer.gain_bounds()
        T = float(sample_time)
        rho = max(spectral_radius_of(form, np.full(n, k), kd, T) for k in (lo, hi))
        if not rho < 1.0 or T * hi >= 1.0:
            raise OptionError(f"sample_time {T:g} s is too long for the gains (T·k̄ = {T * hi:.3g}): the residual filter is not stable.")
        ks = np.linspace(lo, hi, 5)
        hinf2 = np.max(np.stack([hinf_squared_of(form, np.full(n, k), kd, T) for k in ks]), axis=0)
        return cls(form=form, sample_time=T, kd=jnp.asarray(kd), hinf2=jnp.asarray(hinf2), spectral_radius=rho)

    def h2_squared(self, K):
        """Squared H₂ norm per joint (n,) at the gain matrix K (its diagonal), traceable."""
        return h2_squared_of(self.form, jnp.diagonal(K), self.kd, self.sample_time)


def recursion_matrices(observer: AbstractMomentumObserver, K, sample_time: float):
    """``(A, B)`` of the observer's residual recursion on an exact model for the proportional gain
    matrix K (n, n) at the sample time T: the state x = r (MO) or (r, s) (PD-MO), driven by the
    torque w it does not model (x_k = A x_{k−1} + B w_k, r the first n states; the joint-wise
    form is :func:`joint_matrices`)."""
    n, T = observer.n_dof, float(sample_time)
    K, eye = np.asarray(K, dtype=np.float64), np.eye(observer.n_dof)
    if isinstance(observer, PDMomentumObserver):
        KD = np.asarray(observer.K_D, dtype=np.float64)
        A = np.block([[eye - T * T * K - T * KD, T * eye], [-T * K, eye]])
        return A, np.vstack([T * T * K + T * KD, T * K])
    if not isinstance(observer, MomentumObserver):
        raise OptionError(f"the residual filter needs a MomentumObserver or PDMomentumObserver, got {type(observer).__name__}.")
    return eye - T * K, T * K[:, :n]


def stationary_noise_covariance(observer: AbstractMomentumObserver, noise_tau, sample_time: float, K=None):
    """The stationary covariance (n, n) of the observer's residual driven by white torque noise of
    covariance ``noise_tau`` (n, n) per sample, at the gain K (default: the observer's static gain):
    :func:`stationary_covariance` of :func:`recursion_matrices`."""
    n = observer.n_dof
    if K is None:
        if not isinstance(observer.gain, StaticGain):
            raise OptionError("the stationary noise response of an adaptive gain needs the gain matrix K (e.g. the mean of a run's gains).")
        K = observer.gain.K
    A, B = recursion_matrices(observer, K, sample_time)
    if not np.max(np.abs(np.linalg.eigvals(A))) < 1.0:
        raise OptionError(f"sample_time {float(sample_time):g} s is too long for the gains: the residual filter is not stable.")
    return stationary_covariance(A, B, np.asarray(noise_tau, dtype=np.float64))[:n, :n]


SETTLE_TOLERANCE = 1e-3


def settling_time(observer: AbstractMomentumObserver, sample_time: float = 1e-3) -> float:
    """The time [s] the observer's residual filter takes to forget its start (the residual at
    zero and any transient of the log's first samples) to ``SETTLE_TOLERANCE``: N·T_s with
    ρᴺ ≤ 10⁻³, ρ the filter's spectral radius at the slowest gain of its range (0.17 s for the
    MO at 40/s and 1 kHz). Calibration skips it (:meth:`FixedThreshold.calibrate`,
    :meth:`ContactDetector.calibrate`): thresholds follow the settled residual, not the start."""
    rho = ResidualFilter.of(observer, sample_time).spectral_radius
    return float(math.ceil(math.log(SETTLE_TOLERANCE) / math.log(rho)) * float(sample_time))

