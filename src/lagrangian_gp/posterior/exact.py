# SPDX-License-Identifier: MIT
r"""The exact L-GP posterior: conditioning on every torque observation (paper eq. 13).

The torque vector is stacked sample-major, ``y[d * n_dof + j] = tau[d, j]``, followed by the
``1 + n_dof`` noise-free virtual observations G(0) = 0, ∇G(0) = 0 of the residual potential
(when enabled). With the covariance A of all observations (Gram matrix + per-sample noise
blocks + jitter) and A = L Lᵀ, the posterior weights are α = A⁻¹(y − m) and the covariance
reduction of a functional with cross-covariance C is (C L⁻ᵀ)(C L⁻ᵀ)ᵀ (GPML Alg. 2.1).
"""

from __future__ import annotations

import hashlib
import json
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from ..errors import ModelFileError, ModelFileWarning, NumericalError
from ..kernels import (
    Functional,
    KernelConfig,
    LagrangianKernel,
    cross_covariance,
    torque_cross_block,
    torque_cross_weighted,
    torque_functional,
    virtual_functional,
    virtual_torque_cross,
)
from ..records import ModelRecord
from ..robots.base import AbstractRobot
from .base import AbstractPosterior, ClosedFormWeights, posterior_record, read_noise_model, read_posterior_record, record_version
from .noise import AbstractNoise, ConstantNoise, given_noise, prior_torque, recorded_noise

__all__ = ["LagrangianGP", "condition", "factorize", "triangular_inverse", "build_system", "observation_system", "cross_gram", "gram_matrix", "cross_observations", "weighted_torque", "triangle_blocks"]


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


def weighted_torque(hp, cfg: KernelConfig, x, X, alpha):
    r"""The GP part of the posterior-mean torque at one state ``x``, (n,):
    :math:`\sum_d \mathrm{cov}(\tau(x), \tau(x_d))\,\alpha_d` over the training samples
    (:func:`~lagrangian_gp.kernels.torque_cross_weighted`) plus the virtual observations' term:
    ``cross_observations(x) @ alpha`` without the (n, N) cross-covariance."""
    D, n = X[0].shape
    out = torque_cross_weighted(hp, cfg, x, X, alpha[: D * n].reshape(D, n))
    if cfg.gravity_constraints:
        out = out + virtual_torque_cross(hp, cfg, x) @ alpha[D * n :]
    return out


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
    """The full covariance A of all observations (torques + virtual) and the residual targets,
    with white torque and acceleration noise (:class:`~lagrangian_gp.posterior.noise.ConstantNoise`)."""
    return observation_system(hp, cfg, prior, ConstantNoise(noise_tau, noise_ddq), X, tau, jitter)


def observation_system(hp, cfg: KernelConfig, prior, noise: AbstractNoise, X, tau, jitter):
    """``(A, y)``: the covariance of all observations (torque samples, then the virtual ones) for
    the kernel ``(hp, cfg)``, the mean robot ``prior`` and the noise model ``noise``, plus
    ``jitter`` on the diagonal; and the targets y (the torques less the prior mean, then zeros)."""
    q, dq, ddq = X
    D, n = q.shape
    G = gram_matrix(hp, cfg, X)
    Nb = noise.blocks(LagrangianKernel.from_hyperparameters(hp, cfg), prior, q, dq, ddq)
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
    noise_model: AbstractNoise | None = None
    """The prior's noise model when it is not white (``None``: white ``noise_tau``, ``noise_ddq``)."""

    def observation_cross(self, F: Functional):
        hp, cfg = self.hyperparameters, self.cfg
        C = _cross_torque_data(hp, cfg, F, (self.q, self.dq, self.ddq))
        if cfg.gravity_constraints:
            vf = virtual_functional(cfg.n_dof, self.q.dtype)
            C = jnp.concatenate([C, self.kernel.cross_covariance(F, vf)], axis=1)
        return C

    def torque_observation_cross(self, q, dq, ddq):
        """cov(τ(x), all observations), (n, N): :meth:`~lagrangian_gp.kernels.LagrangianKernel.torque_block`
        over the data (closed form unless ``cfg.closed_forms`` is False) and the virtual
        observations."""
        kernel, x = self.kernel, (q, dq, ddq)
        blocks = kernel.torque_block(x, (self.q, self.dq, self.ddq))  # (D, n, n)
        C = jnp.transpose(blocks, (1, 0, 2)).reshape(self.cfg.n_dof, -1)
        if self.cfg.gravity_constraints:
            C = jnp.concatenate([C, kernel.virtual_cross(x)], axis=1)
        return C

    def torque_mean_at(self, q, dq, ddq):
        """Posterior-mean torque at one state, (n,): the cross-covariance contracted with α as
        it is formed (:func:`weighted_torque`), not the (n, N) cross-covariance times α."""
        x = (q, dq, ddq)
        return self.plus_prior(weighted_torque(self.hyperparameters, self.cfg, x, (self.q, self.dq, self.ddq), self.alpha),
                                "torque", q, dq, ddq)

    def whiten(self, C):
        """C L⁻ᵀ: by block rows of the triangle when stored (the product is memory-bound, and half
        of L⁻¹ is zeros). A posterior conditioned for its mean only
        (:meth:`~lagrangian_gp.posterior.prior.LagrangianPrior.condition_mean`) has no factor and
        refuses."""
        if self.chol_inv.shape[0] != C.shape[-1]:
            raise NumericalError(
                "this L-GP was conditioned for its posterior mean only (no covariance factor: "
                "LagrangianPrior.condition_mean); condition it with LagrangianPrior.condition for covariances"
            )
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
                         noise_ddq=self.noise_ddq, jitter=self.jitter, noise=self.noise_model)

    def to_record(self) -> ModelRecord:
        """The model as data. Up to :data:`FACTOR_STORE_MAX_N` observations the record also
        holds the factorisation (α and the lower triangle of L⁻¹) with a SHA-256 digest of it
        and of everything it was computed from, so that loading skips the conditioning."""
        header, arrays = posterior_record(self)
        Li = np.asarray(self.chol_inv)
        N = Li.shape[0]
        if 0 < N <= FACTOR_STORE_MAX_N and Li.shape == (N, N) and self.alpha.shape == (N,):
            arrays["alpha"] = np.asarray(self.alpha)
            arrays["chol_inv_tril"] = Li[np.tril_indices(N)]
            header["factor_digest"] = _factor_digest(header, arrays)
        return ModelRecord(kind="LagrangianGP", header=header, arrays=arrays, version=record_version(header))

    @classmethod
    def from_record(cls, record: ModelRecord) -> "LagrangianGP":
        """Rebuild a saved model. With a stored factorisation whose digest matches, α and L⁻¹
        are read (the loaded model is the saved one, bit for bit); otherwise (older files,
        large models) the model is re-conditioned from the stored data and hyperparameters,
        which is deterministic. A digest that does not match (an edited or damaged file) gives
        a :class:`~lagrangian_gp.errors.ModelFileWarning` and re-conditioning."""
        cfg, hp, prior, X, tau, noise_tau, noise_ddq, jitter, meta = read_posterior_record(record)
        noise = read_noise_model(record, cfg.n_dof)
        stored = _stored_factor(record, X[0].shape[0] * cfg.n_dof + cfg.n_virtual)
        if stored is not None:
            return _posterior(hp, cfg, X, tau, prior, noise_tau, noise_ddq, jitter, meta, *stored, noise=noise)
        return condition(hp, cfg, X, tau, prior=prior, noise_tau=noise_tau, noise_ddq=noise_ddq, jitter=jitter, meta=meta,
                         noise=noise)


FACTOR_STORE_MAX_N = 2500
"""Largest number of observations whose factorisation a saved exact L-GP stores (the lower
triangle of L⁻¹: 25 MB at the limit); larger models are re-conditioned on load."""


def _factor_digest(header: dict, arrays: dict) -> str:
    """SHA-256 over the conditioning inputs of a record (kernel, jitter, prior description,
    every array, in name order) and its stored factorisation."""
    h = hashlib.sha256()
    fixed = {k: header.get(k) for k in ("kernel", "jitter", "prior", "hyperparameters")}
    if "noise_model" in header:  # files without one (white noise) keep their digest
        fixed["noise_model"] = header["noise_model"]
    h.update(json.dumps(fixed, sort_keys=True, default=str).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _stored_factor(record: ModelRecord, n_obs: int):
    """``(alpha, chol_inv)`` from a record whose stored factorisation is complete and matches its
    digest; ``None`` when the file has none (re-condition)."""
    digest = record.field("factor_digest", str, optional=True)
    if digest is None:
        return None
    have = {k: record.arrays[k] for k in ("alpha", "chol_inv_tril") if k in record.arrays}
    ok = len(have) == 2 and digest == _factor_digest(record.header, record.arrays)
    if ok:
        try:
            alpha = record.array("alpha", shape=(n_obs,))
            tril = record.array("chol_inv_tril", shape=(n_obs * (n_obs + 1) // 2,))
        except ModelFileError:
            ok = False
    if not ok:
        warnings.warn(f"{record.source}: the stored factorisation does not match the file's data (an edited or damaged "
                      "file); the model is re-conditioned from its data.", ModelFileWarning, stacklevel=2)
        return None
    Li = np.zeros((n_obs, n_obs))
    Li[np.tril_indices(n_obs)] = tril
    return alpha, Li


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


def factorize(A, y):
    """``(L, alpha, ratio)`` of the observation covariance ``A`` and targets ``y``: the Cholesky
    factor A = L Lᵀ, α = A⁻¹y and the smallest pivot over the largest diagonal entry
    (min diag(L)² / max diag(A)), below about 1e-14 when A is singular to working precision.
    Pure: the exact fit's objective computes the same triple at every evaluation
    (:mod:`lagrangian_gp.fitting`), and :func:`condition` takes it from there instead of building
    A again."""
    L = jnp.linalg.cholesky(A)
    alpha = jax.scipy.linalg.cho_solve((L, True), y)
    ratio = jnp.min(jnp.diag(L) ** 2) / jnp.max(jnp.diag(A))
    ratio = jnp.where(jnp.all(jnp.isfinite(L)) & jnp.isfinite(ratio), ratio, 0.0)
    return L, alpha, ratio


def _check_factor(ratio, A_fn, jitter):
    """Raise :class:`NumericalError` when the pivot ratio says the factorisation failed or A is
    singular (e.g. duplicate noise-free samples: the factor "succeeds" but α is meaningless)."""
    if float(ratio) > 1e-14:
        return
    A_np = np.asarray(A_fn())
    ev = float(np.linalg.eigvalsh(A_np).min()) if np.all(np.isfinite(A_np)) else float("nan")
    raise NumericalError(
        f"Cholesky factorisation of the {A_np.shape[0]}x{A_np.shape[0]} Gram matrix failed or is "
        f"singular to working precision (smallest eigenvalue {ev:.3g}, jitter={jitter:g}). "
        "Increase `jitter` (e.g. x100), increase the torque noise, or remove duplicate samples."
    )


def triangular_inverse(L) -> np.ndarray:
    """L⁻¹ of a lower-triangular factor, on the host (LAPACK ``dtrtri``: no XLA program to
    compile for each size)."""
    Ln = np.array(L, dtype=np.float64, order="F")
    inv, info = scipy.linalg.lapack.dtrtri(Ln, lower=1)
    if info != 0:
        raise NumericalError(f"the {Ln.shape[0]}x{Ln.shape[0]} Cholesky factor is singular (LAPACK dtrtri info {info}).")
    return np.tril(inv)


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
    factor=None,
    noise: AbstractNoise | None = None,
) -> LagrangianGP:
    """Condition the L-GP prior on data (no hyperparameter fitting).

    ``factor``: ``(L, alpha, ratio)`` of :func:`factorize` for exactly these hyperparameters and
    data (a fit's last objective evaluation); ``None`` (default) builds and factorises the
    observation covariance. ``noise``: a noise model for the per-sample blocks in place of the
    white ``noise_tau`` / ``noise_ddq`` (its white floor replaces them; the model records both).

    Raises:
        NumericalError: if the Cholesky factorisation of the Gram matrix fails.
    """
    hp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hyperparameters.items()}
    noise = given_noise(noise, noise_tau, noise_ddq)
    build = lambda: _build_jit(hp, cfg, prior, noise, X, tau, jitter)  # noqa: E731
    if factor is None:
        A, y = build()
        factor = _factorize_jit(A, y)
        A_fn = lambda: A  # noqa: E731
    else:
        A_fn = lambda: build()[0]  # noqa: E731
    L, alpha, ratio = factor
    _check_factor(ratio, A_fn, jitter)
    return _posterior(hp, cfg, X, tau, prior, noise.tau, noise.ddq, jitter, meta, alpha, triangular_inverse(L), noise=noise)


def _posterior(hp, cfg, X, tau, prior, noise_tau, noise_ddq, jitter, meta, alpha, L_inv, *, noise=None) -> LagrangianGP:
    """The conditioned model from its weights α and L⁻¹ (:func:`condition`, or a model file's
    stored factorisation); ``hp`` as float64 arrays."""
    L_inv = np.asarray(L_inv)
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
        alpha=jnp.asarray(alpha),
        chol_inv=jnp.asarray(L_inv),
        meta=json.dumps(meta or {}, sort_keys=True),
        cov_blocks=triangle_blocks(L_inv) if L_inv.shape[0] <= COV_BLOCKS_MAX_N else None,
        noise_model=recorded_noise(noise),
    )


_factorize_jit = jax.jit(factorize)
_build_jit = eqx.filter_jit(observation_system)
