# SPDX-License-Identifier: MIT
r"""Observer gains as objects: a static matrix, or the covariance-adaptive gain of paper eq. (20).

* :class:`StaticGain`: a constant symmetric positive-definite K.
* :class:`CovarianceAdaptiveGain`: :math:`K(\Sigma) = K_3(K_2 + \Sigma_\tau(x))^{-1}K_3 + K_1` with
  the L-GP's posterior torque covariance at the current state; by Lemma 3 its eigenvalues lie in
  :math:`(\underline k_1, \bar k_3^2/\underline k_2 + \bar k_1)`. Σ_τ(q, q̇, q̈) needs an
  acceleration: the observer's own estimate :math:`\hat M^{-1}(\tau_m + r - \hat n)` (remark after
  eq. 33; the default, usable online) or, with ``measured_acceleration=True``, a measured q̈
  passed to the observer (offline logs; the gains of a whole log are then computed in one batch).

A gain is given with scalars, diagonals or matrices and resolved to (n, n) matrices for the
model's joint count when the observer is built (:meth:`AbstractGain.for_joints`).
"""


import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import OptionError
from ..options import ADAPTIVE_GAIN, STATIC_GAIN
from .theory import lemma3_bounds

__all__ = ["AbstractGain", "StaticGain", "CovarianceAdaptiveGain", "check_gain", "adaptive_gain"]


def check_gain(name: str, K, n: int) -> np.ndarray:
    """A gain matrix: scalar (times I), (n,) diagonal or (n, n) symmetric positive definite."""
    try:
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise OptionError(f"{name} must be a number, a (n,) diagonal or an (n, n) matrix, got {K!r:.60}.") from None
    if K.ndim == 0:
        K = float(K) * np.eye(n)
    elif K.ndim == 1:
        if K.shape != (n,):
            raise OptionError(f"{name} as a diagonal needs {n} entries, got shape {K.shape}.")
        K = np.diag(K)
    if K.shape != (n, n):
        raise OptionError(f"{name} must be a scalar, (n,) or (n, n) = ({n}, {n}); got {K.shape}.")
    if not np.all(np.isfinite(K)) or not np.allclose(K, K.T):
        raise OptionError(f"{name} must be a finite symmetric matrix, got {K.tolist()}.")
    ev = np.linalg.eigvalsh(K)
    if ev.min() <= 0:
        raise OptionError(f"{name} must be positive definite; its smallest eigenvalue is {ev.min():.3g}.")
    return K


def adaptive_gain(Sigma, K1, K2, K3):
    """K(Σ) = K3 (K2 + Σ)⁻¹ K3 + K1 (eq. 20); eigenvalues in (k̲1, k̄3²/k̲2 + k̄1) (Lemma 3)."""
    return K3 @ jnp.linalg.solve(K2 + Sigma, K3) + K1


class AbstractGain(eqx.Module):
    """The (proportional) gain of a momentum observer: K_O of the MO, K_P of the PD-MO."""

    needs_covariance: eqx.AbstractClassVar[bool]
    """Whether the gain needs the model's posterior torque covariance (an L-GP)."""

    @abc.abstractmethod
    def for_joints(self, n: int) -> "AbstractGain":
        """The gain with every matrix resolved to (n, n) and checked (positive definite)."""

    @property
    @abc.abstractmethod
    def needs_measured_acceleration(self) -> bool:
        """Whether the observer must be given the measured q̈ of every sample."""

    @abc.abstractmethod
    def matrix(self, model, q, dq, ddq_estimate, ddq_measured):
        """The gain matrix (n, n) at one state (traceable), given the observer's acceleration
        estimate and the measured acceleration (``None`` when not given)."""

    @abc.abstractmethod
    def matrix_from_covariance(self, Sigma):
        """The gain matrix (n, n) given the posterior torque covariance Σ_τ at the state
        (traceable; ``Sigma`` is ignored by a gain without ``needs_covariance``). Lets a caller
        that needs Σ_τ itself (the contact detector) compute it once for both."""

    @abc.abstractmethod
    def log_matrices(self, model, q, dq, ddq):
        """The gains (T, n, n) of a whole log when they do not depend on the observer's state
        (computed in one batch), else ``None`` (the observer evaluates :meth:`matrix` per step)."""

    @abc.abstractmethod
    def bounds(self) -> tuple[float, float]:
        """(k̲, k̄): the range of the gain's eigenvalues (Theorem 1's ρ = Δ k̄/k̲)."""


class StaticGain(AbstractGain):
    """A constant gain K (scalar times I, (n,) diagonal or (n, n)); the paper's Table II: 40 I."""

    K: jax.Array | float = STATIC_GAIN

    needs_covariance = False

    def for_joints(self, n: int) -> "StaticGain":
        return StaticGain(K=jnp.asarray(check_gain("K", self.K, n)))

    @property
    def needs_measured_acceleration(self) -> bool:
        return False

    def matrix(self, model, q, dq, ddq_estimate, ddq_measured):
        return self.K

    def matrix_from_covariance(self, Sigma):
        return self.K

    def log_matrices(self, model, q, dq, ddq):
        return None

    def bounds(self) -> tuple[float, float]:
        ev = np.linalg.eigvalsh(np.asarray(self.K))
        return float(ev.min()), float(ev.max())


class CovarianceAdaptiveGain(AbstractGain):
    """K(Σ) = K₃(K₂ + Σ_τ(x))⁻¹K₃ + K₁ (eq. 20); the paper's Table II: K₁ = K₂ = K₃ = 20 I.

    Attributes:
        K1, K2, K3: the matrices of eq. (20) (scalars, diagonals or matrices).
        measured_acceleration: feed Σ_τ with the measured q̈ given to the observer (offline)
            instead of the observer's own estimate (online, the default).
    """

    K1: jax.Array | float = ADAPTIVE_GAIN
    K2: jax.Array | float = ADAPTIVE_GAIN
    K3: jax.Array | float = ADAPTIVE_GAIN
    measured_acceleration: bool = eqx.field(static=True, default=False)

    needs_covariance = True

    def for_joints(self, n: int) -> "CovarianceAdaptiveGain":
        mats = {k: jnp.asarray(check_gain(k, getattr(self, k), n)) for k in ("K1", "K2", "K3")}
        return CovarianceAdaptiveGain(**mats, measured_acceleration=self.measured_acceleration)

    @property
    def needs_measured_acceleration(self) -> bool:
        return self.measured_acceleration

    def matrix(self, model, q, dq, ddq_estimate, ddq_measured):
        ddq = ddq_measured if self.measured_acceleration else ddq_estimate
        return self.matrix_from_covariance(model.torque_covariance_at(q, dq, ddq))

    def matrix_from_covariance(self, Sigma):
        return adaptive_gain(Sigma, self.K1, self.K2, self.K3)

    def log_matrices(self, model, q, dq, ddq):
        if not self.measured_acceleration:
            return None  # Σ_τ at the observer's own acceleration estimate: state-dependent
        cov = model.torque(q, dq, ddq).cov
        return jax.vmap(lambda S: adaptive_gain(S, self.K1, self.K2, self.K3))(jnp.asarray(cov))

    def bounds(self) -> tuple[float, float]:
        return lemma3_bounds(self.K1, self.K2, self.K3)
