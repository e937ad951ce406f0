# SPDX-License-Identifier: MIT
r"""The standard black-box baseline, the SE-GP: independent squared-exponential ARD GPs, one per joint.

For joint j, :math:`\tau_j(x) \sim \mathcal{GP}(m_j(x), \sigma_j^2 \exp(-\tfrac12\|(x-x')/\ell_j\|^2))`
on the input :math:`x = (q, \dot q, \ddot q) \in \mathbb R^{3N}`, with Gaussian noise
:math:`\sigma_{n,j}^2`. Hyperparameters by marginal likelihood (GPML eq. 2.30, summed over the
independent joints). Its posterior covariance is diagonal across joints: no correlations, no
mass matrix - what the paper compares the L-GP against. Model kind ``"segp"`` in the CLI
(``--model segp``; ``gp`` is accepted as well) and the result files.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_data
from ..errors import DataError, ModelFileError, NumericalError
from ..kernels import ParamSpec
from ..optimize import lbfgs, pack, unpack
from ..protocol import AbstractTorqueModel, Gaussian, QueryMethod, jitted_core, query
from ..records import ModelRecord
from ..robots.base import AbstractRobot
from ..robots.serialization import robot_from_record, robot_to_record

__all__ = ["SEGP", "fit_segp", "condition_segp"]


def _se_gram(Xa, Xb, std, ls):
    r = (Xa[:, None, :] - Xb[None, :, :]) / ls[None, None, :]
    return std**2 * jnp.exp(-0.5 * jnp.sum(r * r, axis=-1))


_ARRAYS = ("X", "alpha", "chol_inv", "signal_std", "length_scales", "noise_std")


class SEGP(AbstractTorqueModel):
    """A fitted independent-output SE-ARD GP on x = (q, dq, ddq) (see the module docstring)."""

    X: jax.Array
    """Training inputs (D, 3n)."""
    alpha: jax.Array
    """Weights per joint (n, D)."""
    chol_inv: jax.Array
    """Inverse Cholesky factors per joint (n, D, D)."""
    signal_std: jax.Array
    """σ_j (n,) [Nm]."""
    length_scales: jax.Array
    """ℓ_j (n, 3n)."""
    noise_std: jax.Array
    """σ_n,j (n,) [Nm]."""
    prior: AbstractRobot | None = None

    has_covariance = True

    @property
    def kind(self) -> str:
        return "segp"

    @property
    def n_dof(self) -> int:
        return self.alpha.shape[0]

    def torque_at(self, q, dq, ddq) -> Gaussian:
        """Posterior at one state: mean (n,), diagonal covariance (n, n)."""
        x = jnp.concatenate([q, dq, ddq])[None, :]

        def per_joint(a, Li, s, ls):
            k = _se_gram(x, self.X, s, ls)[0]  # (D,)
            v = Li @ k
            return k @ a, s**2 - v @ v

        mean, var = jax.vmap(per_joint)(self.alpha, self.chol_inv, self.signal_std, self.length_scales)
        if self.prior is not None:
            mean = mean + self.prior.torque(q, dq, ddq)
        return Gaussian(mean, jnp.diag(jnp.maximum(var, 0.0)))

    @QueryMethod
    def torque(self, q, dq, ddq) -> Gaussian:
        """Posterior of the joint torque [Nm]; covariance diagonal (independent joints)."""
        return query(self, "torque", _TORQUE, q=q, dq=dq, ddq=ddq)

    @QueryMethod
    def torque_mean(self, q, dq, ddq):
        """Posterior-mean joint torque [Nm], (…, n)."""
        return query(self, "torque", _TORQUE, q=q, dq=dq, ddq=ddq).mean

    def observation_noise(self, q, dq, ddq):
        """The noise of a torque measurement at the states, (…, n, n) [Nm²]: the fitted
        per-joint noise variances, the same at every state."""
        shape = np.shape(q)[:-1] + (self.n_dof, self.n_dof)
        return np.broadcast_to(np.diag(np.square(np.asarray(self.noise_std))), shape)

    def predictive_torque(self, q, dq, ddq) -> Gaussian:
        """Predictive distribution of a measured torque: :meth:`torque` plus the noise."""
        g = self.torque(q, dq, ddq)
        return Gaussian(g.mean, g.cov + self.observation_noise(q, dq, ddq))

    def observer_model(self):
        raise ValueError(
            "an SE-GP predicts torques only: it has no mass matrix, so no momentum observer can run on it. "
            "Use an L-GP or a parametric (ls/pcls) model."
        )

    def to_record(self) -> ModelRecord:
        header = {"prior": None}
        arrays = {k: np.asarray(getattr(self, k)) for k in _ARRAYS}
        if self.prior is not None:
            spec, parr = robot_to_record(self.prior, "prior_")
            header["prior"] = spec
            arrays.update(parr)
        return ModelRecord(kind="SEGP", header=header, arrays=arrays)

    @classmethod
    def from_record(cls, record: ModelRecord) -> "SEGP":
        X = record.array("X", ndim=2)
        D, m = X.shape
        if m % 3:
            raise ModelFileError(f"{record.source}: array 'X' must have 3n columns (q, dq, ddq), got {m}.")
        n = m // 3
        arr = {
            "X": X,
            "alpha": record.array("alpha", shape=(n, D)),
            "chol_inv": record.array("chol_inv", shape=(n, D, D)),
            "signal_std": record.array("signal_std", shape=(n,)),
            "length_scales": record.array("length_scales", shape=(n, m)),
            "noise_std": record.array("noise_std", shape=(n,)),
        }
        spec = record.field("prior", dict, optional=True)
        prior = None if spec is None else robot_from_record(spec, record, "prior_")
        return cls(**{k: jnp.asarray(v) for k, v in arr.items()}, prior=prior)


# plain jax.jit as for the L-GP (every leaf is an array or a Python number): timing comparisons
# then pay the same dispatch for both models
_TORQUE = jitted_core(lambda m, q, dq, ddq: m.torque_at(q, dq, ddq))


def _residual_targets(prior, q, dq, ddq, tau):
    if prior is None:
        return tau
    return tau - np.asarray(jax.vmap(prior.torque)(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq)))


def fit_segp(q, dq, ddq, tau, *, prior=None, max_iter: int = 300, jitter: float = 1e-8) -> SEGP:
    """Fit one SE-ARD GP per joint by marginal likelihood (signal, length scales and noise)."""
    q, dq, ddq, tau = as_data(q, dq, ddq, tau)
    n = q.shape[1]
    X = jnp.asarray(np.concatenate([q, dq, ddq], axis=1))
    resid = _residual_targets(prior, q, dq, ddq, tau)
    Y = jnp.asarray(resid.T)  # (n, D)
    D = X.shape[0]
    xscale = np.maximum(np.std(np.asarray(X), axis=0), 1e-3)
    yscale = np.maximum(np.std(resid, axis=0), 1e-3)
    specs = [
        ParamSpec("signal_std", (n,), 1.0, 1e-3, 1e3),
        ParamSpec("ls", (n, X.shape[1]), 1.0, 1e-2, 1e3),
        ParamSpec("noise_std", (n,), 0.1, 1e-4, 1e1),
    ]
    init = {
        "signal_std": jnp.asarray(yscale),
        "ls": jnp.asarray(np.tile(xscale, (n, 1))),
        "noise_std": jnp.asarray(0.1 * yscale),
    }

    def nll(u):
        hp = unpack(u, specs)

        def one(y, s, ls, sn):
            A = _se_gram(X, X, s, ls) + (sn**2 + jitter) * jnp.eye(D)
            L = jnp.linalg.cholesky(A)
            a = jax.scipy.linalg.cho_solve((L, True), y)
            return 0.5 * y @ a + jnp.sum(jnp.log(jnp.diag(L))) + 0.5 * D * jnp.log(2 * jnp.pi)

        return jnp.sum(jax.vmap(one)(Y, hp["signal_std"], hp["ls"], hp["noise_std"])) / (n * D)

    res = lbfgs(jax.jit(jax.value_and_grad(nll)), np.asarray(pack(init, specs)), max_iter, label="fit segp")
    hp = unpack(jnp.asarray(res.x), specs)
    return _condition(X, Y, hp["signal_std"], hp["ls"], hp["noise_std"], prior, jitter)


def _condition(X, Y, signal_std, length_scales, noise_std, prior, jitter):
    D = X.shape[0]

    def cond(y, s, ls, sn):
        A = _se_gram(X, X, s, ls) + (sn**2 + jitter) * jnp.eye(D)
        L = jnp.linalg.cholesky(A)
        Li = jax.scipy.linalg.solve_triangular(L, jnp.eye(D), lower=True)
        return Li.T @ (Li @ y), Li

    alpha, Li = jax.vmap(cond)(Y, signal_std, length_scales, noise_std)
    if not bool(jnp.all(jnp.isfinite(Li))):
        raise NumericalError("SE-GP: Cholesky failed; increase `jitter` or check for duplicate samples.")
    return SEGP(X=X, alpha=alpha, chol_inv=Li, signal_std=signal_std, length_scales=length_scales, noise_std=noise_std, prior=prior)


def condition_segp(model: SEGP, q, dq, ddq, tau, *, jitter: float = 1e-8) -> SEGP:
    """``model``'s hyperparameters and prior, conditioned on other data (no fitting)."""
    q, dq, ddq, tau = as_data(q, dq, ddq, tau)
    if q.shape[1] != model.n_dof:
        raise DataError(f"the model has {model.n_dof} joints but the data have {q.shape[1]}.")
    X = jnp.asarray(np.concatenate([q, dq, ddq], axis=1))
    resid = _residual_targets(model.prior, q, dq, ddq, tau)
    return _condition(X, jnp.asarray(resid.T), model.signal_std, model.length_scales, model.noise_std, model.prior, jitter)
