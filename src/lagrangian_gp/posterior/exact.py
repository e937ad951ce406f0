# SPDX-License-Identifier: MIT
r"""The exact L-GP posterior: conditioning on every torque observation (paper eq. 13).

The torque vector is stacked sample-major, ``y[d * n_dof + j] = tau[d, j]``, followed by the
``1 + n_dof`` noise-free virtual observations G(0) = 0, ∇G(0) = 0 of the residual potential
(when enabled). With the covariance A of all observations (Gram matrix + per-sample noise
blocks + jitter) and A = L Lᵀ, the posterior weights are α = A⁻¹(y − m) and the covariance
reduction of a functional with cross-covariance C is (C L⁻ᵀ)(C L⁻ᵀ)ᵀ (GPML Alg. 2.1).
"""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import NumericalError
from ..kernels import (
    Functional,
    KernelConfig,
    cross_covariance,
    torque_cross_block,
    torque_functional,
    virtual_functional,
    virtual_torque_cross,
)
from ..records import ModelRecord
from ..robots.base import AbstractRobot
from .base import AbstractPosterior, ClosedFormWeights, posterior_record, read_posterior_record
from .noise import noise_blocks, prior_torque

__all__ = ["LagrangianGP", "condition", "build_system", "cross_gram", "gram_matrix", "cross_observations", "triangle_blocks"]


def _cross_torque_data(hp, cfg, F: Functional, X):
    """cov(F, τ(x_d)) for all training samples, shape (F.size, D * n_dof), sample-major."""
    blocks = jax.vmap(lambda *xd: cross_covariance(hp, cfg, F, torque_functional(*xd)))(*X)  # (D, m, n)
    D, m, n = blocks.shape
    return jnp.transpose(blocks, (1, 0, 2)).reshape(m, D * n)


# Above this many sample pairs the Gram matrix is built in row chunks (lax.map): one vmap over
# all pairs keeps every pair's autodiff intermediates alive at once (it runs out of memory at
# D = 2000 on a 23 GB machine), a chunk of rows keeps only its own.
GRAM_PAIRS_UNCHUNKED = 250_000
GRAM_ROW_CHUNK = 32


def cross_gram(hp, cfg: KernelConfig, Xa, Xb):
    """Torque cross-covariance K(Xa, Xb), shape (Da·n, Db·n), ordering ``row = d*n + j``."""

    def rows(xa_rows):  # (R, ...) -> (R, Db, n, n); the closed-form block broadcasts over Xb
        return jax.vmap(lambda *xa: torque_cross_block(hp, cfg, xa, Xb))(*xa_rows)

    Da, Db = Xa[0].shape[0], Xb[0].shape[0]
    if Da * Db <= GRAM_PAIRS_UNCHUNKED:
        blocks = rows(Xa)  # (Da, Db, n, n)
    else:
        c = GRAM_ROW_CHUNK
        pad = (-Da) % c
        Xp = tuple(jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]).reshape((Da + pad) // c, c, -1) for a in Xa)
        blocks = jax.lax.map(rows, Xp)
        blocks = blocks.reshape((Da + pad,) + blocks.shape[2:])[:Da]
    n = blocks.shape[-1]
    return jnp.transpose(blocks, (0, 2, 1, 3)).reshape(Da * n, Db * n)


def gram_matrix(hp, cfg: KernelConfig, X):
    """Noise-free torque Gram matrix K(X, X), shape (D·n, D·n), ordering ``row = d*n + j``."""
    G = cross_gram(hp, cfg, X, X)
    return 0.5 * (G + G.T)


def cross_observations(hp, cfg: KernelConfig, Xq, X):
    """cov(τ(Xq), all observations): torque samples at X then the virtual ones, (Dq·n, N)."""
    C = cross_gram(hp, cfg, Xq, X)
    if cfg.gravity_constraints:
        Cv = jax.vmap(lambda *x: virtual_torque_cross(hp, cfg, x))(*Xq)
        C = jnp.concatenate([C, Cv.reshape(-1, cfg.n_virtual)], axis=1)
    return C


def build_system(hp, cfg: KernelConfig, prior, X, tau, noise_tau, noise_ddq, jitter):
    """The full covariance A of all observations (torques + virtual) and the residual targets."""
    q, dq, ddq = X
    D, n = q.shape
    G = gram_matrix(hp, cfg, X)
    Nb = noise_blocks(hp, cfg, prior, q, noise_tau, noise_ddq)
    idx = jnp.arange(D)
    G = G.reshape(D, n, D, n).at[idx, :, idx, :].add(Nb).reshape(D * n, D * n)
    resid = tau - jax.vmap(lambda a, b, c: prior_torque(prior, a, b, c))(q, dq, ddq)
    y = resid.reshape(D * n)
    if cfg.gravity_constraints:
        vf = virtual_functional(n, q.dtype)
        Kv = _cross_torque_data(hp, cfg, vf, X).T  # (D n, 1 + n)
        Kvv = cross_covariance(hp, cfg, vf, vf)
        A = jnp.block([[G, Kv], [Kv.T, Kvv]])
        y = jnp.concatenate([y, jnp.zeros((cfg.n_virtual,), dtype=y.dtype)])
    else:
        A = G
    A = A + jitter * jnp.eye(A.shape[0], dtype=A.dtype)
    return A, y


class LagrangianGP(AbstractPosterior):
    r"""A fitted (conditioned) exact Lagrangian-GP: the posterior of paper eq. (13).

    Every quantity is a linear functional of the latent energies, so its posterior mean is
    ``cov(F, y) α`` with ``α = A⁻¹ (y − m)`` and its covariance
    ``cov(F, F) − cov(F, y) A⁻¹ cov(y, F)`` (GPML Alg. 2.1 with ``A = L Lᵀ``).
    Interface: :class:`~lagrangian_gp.posterior.base.AbstractPosterior`.

    Construct with :func:`lagrangian_gp.fit` or :func:`condition`, not directly.
    """

    cfg: KernelConfig = eqx.field(static=True)
    hyperparameters: dict
    prior: AbstractRobot | None
    q: jax.Array
    dq: jax.Array
    ddq: jax.Array
    tau: jax.Array
    noise_tau: jax.Array
    noise_ddq: jax.Array
    jitter: float
    alpha: jax.Array
    chol_inv: jax.Array
    """L⁻¹ of the observation covariance A = L Lᵀ (lower-triangular)."""
    meta: str = eqx.field(static=True)
    cov_blocks: tuple | None = None
    """Block rows of the lower-triangular ``chol_inv``, transposed (:func:`triangle_blocks`): the
    covariance product then reads only the triangle. ``None`` above ``COV_BLOCKS_MAX_N``
    observations: the full ``chol_inv`` is used."""

    def observation_cross(self, F: Functional):
        hp, cfg = self.hyperparameters, self.cfg
        C = _cross_torque_data(hp, cfg, F, (self.q, self.dq, self.ddq))
        if cfg.gravity_constraints:
            vf = virtual_functional(cfg.n_dof, self.q.dtype)
            C = jnp.concatenate([C, cross_covariance(hp, cfg, F, vf)], axis=1)
        return C

    def torque_observation_cross(self, q, dq, ddq):
        """cov(τ(x), all observations), (n, N): :func:`~lagrangian_gp.kernels.torque_cross_block`
        over the data (closed form unless ``cfg.closed_forms`` is False) and the virtual
        observations."""
        hp, cfg, x = self.hyperparameters, self.cfg, (q, dq, ddq)
        blocks = torque_cross_block(hp, cfg, x, (self.q, self.dq, self.ddq))  # (D, n, n)
        C = jnp.transpose(blocks, (1, 0, 2)).reshape(cfg.n_dof, -1)
        if cfg.gravity_constraints:
            C = jnp.concatenate([C, virtual_torque_cross(hp, cfg, x)], axis=1)
        return C

    def whiten(self, C):
        """C L⁻ᵀ: by block rows of the triangle when stored (the product is memory-bound, and half
        of L⁻¹ is zeros)."""
        if self.cov_blocks is None:
            return C @ self.chol_inv.T
        # materialise C once: otherwise XLA re-fuses its producer into every block's operand
        C = jax.lax.optimization_barrier(C)
        return jnp.concatenate([C[..., : blk.shape[0]] @ blk for blk in self.cov_blocks], axis=-1)

    @property
    def closed_form_weights(self) -> ClosedFormWeights | None:
        if not self.cfg.closed_forms:
            return None
        D, n = self.q.shape
        return ClosedFormWeights(X=(self.q, self.dq, self.ddq), A=self.alpha[: D * n].reshape(D, n), virtual=self.alpha[D * n :])

    def with_data(self, q, dq, ddq, tau) -> "LagrangianGP":
        """The same kernel, hyperparameters, prior, noise and jitter conditioned on other data
        (no fitting), e.g. hyperparameters from a small fit applied to a larger data set."""
        X = tuple(jnp.asarray(a) for a in (q, dq, ddq))
        return condition(self.hyperparameters, self.cfg, X, jnp.asarray(tau), prior=self.prior, noise_tau=self.noise_tau,
                         noise_ddq=self.noise_ddq, jitter=self.jitter)

    def to_record(self) -> ModelRecord:
        header, arrays = posterior_record(self)
        return ModelRecord(kind="LagrangianGP", header=header, arrays=arrays)

    @classmethod
    def from_record(cls, record: ModelRecord) -> "LagrangianGP":
        """Rebuild a saved model: re-conditioned from the stored data and hyperparameters, which
        is deterministic (the predictions equal the saved model's)."""
        cfg, hp, prior, X, tau, noise_tau, noise_ddq, jitter, meta = read_posterior_record(record)
        return condition(hp, cfg, X, tau, prior=prior, noise_tau=noise_tau, noise_ddq=noise_ddq, jitter=jitter, meta=meta)


# The covariance product C L⁻ᵀ reads all of L⁻¹ for one sample: it is memory-bound. Stored as
# block rows of the triangle it reads about half (docs/benchmarks.md). Above COV_BLOCKS_MAX_N
# observations the copy would cost too much memory and is not made.
COV_BLOCK_ROWS = 128
COV_BLOCKS_MAX_N = 8192


def triangle_blocks(L_inv, rows: int = COV_BLOCK_ROWS):
    """``(L_inv[a:b, :b].T for each block of rows)`` of a lower-triangular matrix, so that
    ``C @ L_inv.T == concatenate([C[:, :b] @ blk ...], axis=1)`` with b = blk.shape[0]."""
    Ln = np.asarray(L_inv)  # sliced on the host: jnp slicing would compile one XLA call per block shape
    N = Ln.shape[0]
    edges = list(range(0, N, rows)) + [N]
    return tuple(jnp.asarray(np.ascontiguousarray(Ln[a:b, :b].T)) for a, b in zip(edges[:-1], edges[1:]) if b > a)


def condition(
    hyperparameters: dict,
    cfg: KernelConfig,
    X,
    tau,
    *,
    prior=None,
    noise_tau,
    noise_ddq,
    jitter: float,
    meta: dict | None = None,
) -> LagrangianGP:
    """Condition the L-GP prior on data (no hyperparameter fitting).

    Raises:
        NumericalError: if the Cholesky factorisation of the Gram matrix fails.
    """
    hp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hyperparameters.items()}
    A, y = _build_jit(hp, cfg, prior, X, tau, noise_tau, noise_ddq, jitter)
    L = jnp.linalg.cholesky(A)
    # A pivot ratio below ~1e-14 means A is singular to working precision (e.g. duplicate
    # noise-free samples): the factor "succeeds" but alpha would be meaningless.
    pivots = jnp.diag(L) ** 2
    ratio = float(jnp.min(pivots) / jnp.max(jnp.diag(A))) if bool(jnp.all(jnp.isfinite(L))) else 0.0
    if not ratio > 1e-14:
        A_np = np.asarray(A)
        ev = float(np.linalg.eigvalsh(A_np).min()) if np.all(np.isfinite(A_np)) else float("nan")
        raise NumericalError(
            f"Cholesky factorisation of the {A.shape[0]}x{A.shape[0]} Gram matrix failed or is "
            f"singular to working precision (smallest eigenvalue {ev:.3g}, jitter={jitter:g}). "
            "Increase `jitter` (e.g. x100), increase the torque noise, or remove duplicate samples."
        )
    eye = jnp.eye(A.shape[0], dtype=A.dtype)
    L_inv = jax.scipy.linalg.solve_triangular(L, eye, lower=True)
    alpha = jax.scipy.linalg.cho_solve((L, True), y)
    q, dq, ddq = X
    return LagrangianGP(
        cfg=cfg,
        hyperparameters=hp,
        prior=prior,
        q=q,
        dq=dq,
        ddq=ddq,
        tau=tau,
        noise_tau=noise_tau,
        noise_ddq=noise_ddq,
        jitter=float(jitter),
        alpha=alpha,
        chol_inv=L_inv,
        meta=json.dumps(meta or {}, sort_keys=True),
        cov_blocks=triangle_blocks(L_inv) if L_inv.shape[0] <= COV_BLOCKS_MAX_N else None,
    )


_build_jit = eqx.filter_jit(build_system)
