# SPDX-License-Identifier: MIT
r"""The standard black-box baseline: independent squared-exponential ARD GPs, one per joint.

For joint j, :math:`\tau_j(x) \sim \mathcal{GP}(m_j(x), \sigma_j^2 \exp(-\tfrac12\|(x-x')/\ell_j\|^2))`
on the input :math:`x = (q, \dot q, \ddot q) \in \mathbb R^{3N}`, with Gaussian noise
:math:`\sigma_{n,j}^2`. Hyperparameters by marginal likelihood (GPML eq. 2.30, summed over the
independent joints). Its posterior covariance is diagonal across joints: no correlations, no
mass matrix - exactly what the paper compares the L-GP against.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._model import Gaussian, _plain_method
from ._validate import as_data, as_state_array
from .fit import _lbfgs, pack, unpack
from .kernels import ParamSpec

__all__ = ["StandardGP", "fit_standard_gp", "condition_standard_gp"]


def _se_gram(Xa, Xb, std, ls):
    r = (Xa[:, None, :] - Xb[None, :, :]) / ls[None, None, :]
    return std**2 * jnp.exp(-0.5 * jnp.sum(r * r, axis=-1))


class StandardGP(eqx.Module):
    """A fitted independent-output SE-ARD GP on x = (q, dq, ddq)."""

    X: jax.Array  # (D, 3n)
    alpha: jax.Array  # (n, D)
    chol_inv: jax.Array  # (n, D, D)
    signal_std: jax.Array  # (n,)
    length_scales: jax.Array  # (n, 3n)
    noise_std: jax.Array  # (n,)
    prior: object = None

    @property
    def n_dof(self) -> int:
        return self.alpha.shape[0]

    def save(self, path, *, overwrite: bool = False, extra: dict | None = None) -> None:
        """Save to ``.npz`` (arrays + JSON header, no pickle); :func:`lagrangian_gp.load` reads it."""
        from ._io import save_standard_gp

        save_standard_gp(self, path, overwrite=overwrite, extra=extra)

    def _torque1(self, q, dq, ddq):
        x = jnp.concatenate([q, dq, ddq])[None, :]

        def per_joint(a, Li, s, ls):
            k = _se_gram(x, self.X, s, ls)[0]  # (D,)
            v = Li @ k
            return k @ a, s**2 - v @ v

        mean, var = jax.vmap(per_joint)(self.alpha, self.chol_inv, self.signal_std, self.length_scales)
        if self.prior is not None:
            mean = mean + self.prior.torque(q, dq, ddq)
        return mean, jnp.diag(jnp.maximum(var, 0.0))

    @_plain_method
    def torque(self, q, dq, ddq) -> Gaussian:
        """Posterior of the joint torque [Nm]; covariance diagonal (independent joints)."""
        arrs = [as_state_array(f"torque: {nm}", a, self.n_dof) for nm, a in zip(("q", "dq", "ddq"), (q, dq, ddq))]
        if len({a.shape for a in arrs}) != 1:
            raise ValueError(f"torque: q, dq, ddq must have equal shapes, got {[a.shape for a in arrs]}.")
        if arrs[0].ndim == 2:
            return Gaussian(*_batched(self, *arrs))
        return Gaussian(*_single(self, *arrs))


# plain jax.jit as for the L-GP (every leaf is an array or a Python number): the timing
# comparisons of Fig. 12 then pay the same dispatch for both models
_single = jax.jit(lambda m, q, dq, ddq: m._torque1(q, dq, ddq))
_batched = jax.jit(jax.vmap(lambda m, q, dq, ddq: m._torque1(q, dq, ddq), in_axes=(None, 0, 0, 0)))


def fit_standard_gp(q, dq, ddq, tau, *, prior=None, max_iter: int = 300, jitter: float = 1e-8):
    """Fit one SE-ARD GP per joint by marginal likelihood (signal, length scales and noise)."""
    q, dq, ddq, tau = as_data(q, dq, ddq, tau)
    n = q.shape[1]
    X = jnp.asarray(np.concatenate([q, dq, ddq], axis=1))
    resid = tau
    if prior is not None:
        resid = tau - np.asarray(jax.vmap(prior.torque)(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq)))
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

    vg = jax.jit(jax.value_and_grad(nll))
    res = _lbfgs(vg, np.asarray(pack(init, specs)), max_iter, False, label="segp")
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
        raise ValueError("standard GP: Cholesky failed; increase `jitter` or check for duplicate samples.")
    return StandardGP(X=X, alpha=alpha, chol_inv=Li, signal_std=signal_std, length_scales=length_scales,
                      noise_std=noise_std, prior=prior)


def condition_standard_gp(model: StandardGP, q, dq, ddq, tau, *, jitter: float = 1e-8) -> StandardGP:
    """``model``'s hyperparameters and prior, conditioned on other data (no fitting)."""
    q, dq, ddq, tau = as_data(q, dq, ddq, tau)
    if q.shape[1] != model.n_dof:
        raise ValueError(f"the model has {model.n_dof} joints but the data have {q.shape[1]}.")
    X = jnp.asarray(np.concatenate([q, dq, ddq], axis=1))
    resid = tau
    if model.prior is not None:
        resid = tau - np.asarray(jax.vmap(model.prior.torque)(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq)))
    return _condition(X, jnp.asarray(resid.T), model.signal_std, model.length_scales, model.noise_std, model.prior, jitter)
