# SPDX-License-Identifier: MIT
r"""The conditioned L-GP: prior structure + data -> posterior over the robot's dynamics.

Observation model (paper eqs. 4, 10): for each training sample d,

.. math:: \tau_d = m_\tau(x_d) + \mathcal L_{x_d} T + \nabla V(q_d) + \tau_f(\dot q_d) + e(q_d,\dot q_d)
          + \epsilon_d

with :math:`m_\tau` the parametric prior mean (a robot model or zero). The L-GP's latent GPs
model the *residual* about that prior. The torque vector is stacked sample-major,
``y[d * n_dof + j] = tau[d, j]``, followed by the ``1 + n_dof`` noise-free virtual observations
G(0) = 0, ∇G(0) = 0 of the residual potential (when enabled).
"""

from __future__ import annotations

import functools
import json
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import kernels as K
from . import mechanics
from ._validate import as_state_array
from .kernels import KernelConfig
from .robots.base import AbstractRobot

__all__ = ["Gaussian", "LagrangianGP", "condition", "cross_gram", "gram_matrix", "noise_blocks"]


class Gaussian(NamedTuple):
    """A Gaussian marginal: ``mean`` (..., m) and ``cov`` (..., m, m); batched per sample."""

    mean: jax.Array
    """Posterior mean."""
    cov: jax.Array
    """Posterior covariance (per sample for batched queries)."""


class _plain_method:
    """A method whose lookup on an instance is a ``functools.partial`` (≈ 1 µs), not equinox's
    ``BoundMethod`` module (≈ 30 µs pinned, measured; equinox wraps every bound method so that
    it is a pytree). For the public query methods, which a 1 kHz loop calls once per sample;
    they are never passed to a JAX transform themselves (their jitted cores are). On the class
    the plain function is returned (names, docs and signatures for users and the API docs)."""

    def __init__(self, fn):
        self.fn = fn

    def __get__(self, obj, objtype=None):
        return self.fn if obj is None else functools.partial(self.fn, obj)


def _torque_f(x):
    return K.torque_functional(*x)


def _cross_torque_data(hp, cfg, F: K.Functional, X):
    """cov(F, τ(x_d)) for all training samples, shape (F.size, D * n_dof), sample-major."""
    blocks = jax.vmap(lambda xd: K.cross_covariance(hp, cfg, F, _torque_f(xd)))(X)  # (D, m, n)
    D, m, n = blocks.shape
    return jnp.transpose(blocks, (1, 0, 2)).reshape(m, D * n)


# Above this many sample pairs the Gram matrix is built in row chunks (lax.map): one vmap over
# all pairs keeps every pair's autodiff intermediates alive at once (measured: 5.5 GB for
# D = 1000, out of memory at D = 2000 on 23 GB), a chunk of rows keeps only its own.
GRAM_PAIRS_UNCHUNKED = 250_000
GRAM_ROW_CHUNK = 32


def cross_gram(hp, cfg: KernelConfig, Xa, Xb):
    """Torque cross-covariance K(Xa, Xb), shape (Da·n, Db·n), ordering ``row = d*n + j``."""

    def rows(xa_rows):  # (R, ...) -> (R, Db, n, n); the closed-form block broadcasts over Xb
        return jax.vmap(lambda *xa: K.torque_cross_block(hp, cfg, xa, Xb))(*xa_rows)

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
        Cv = jax.vmap(lambda *x: virtual_cross(hp, cfg, x))(*Xq)
        C = jnp.concatenate([C, Cv.reshape(-1, cfg.n_virtual)], axis=1)
    return C


def virtual_cross(hp, cfg: KernelConfig, x):
    """cov(τ(x), [G(0), ∇G(0)]), (n, 1 + n): only the potential latent enters, so it is
    ∂/∂q of the potential kernel's cross-covariance with the virtual functional."""
    vf = K.virtual_functional(cfg.n_dof, x[0].dtype)
    return K.cross_covariance(hp, cfg, K.gravity_functional(x[0]), vf)


def noise_blocks(hp, cfg: KernelConfig, prior, q, noise_tau, noise_ddq):
    r"""Per-sample torque-noise covariance (REFERENCES §1.6), shape (D, n, n).

    With measured :math:`\ddot q_m = \ddot q + \zeta`, :math:`\zeta\sim\mathcal N(0, Z)`, the
    torque residual gains :math:`-M(q)\zeta`. Its covariance is approximated by the *prior*
    second moment

    .. math:: \Sigma_n(x_d) = \Sigma_\tau + M_0 Z M_0^\top + \mathbb E[M_{gp} Z M_{gp}^\top],
              \quad \mathbb E[M_{gp}ZM_{gp}^\top]_{ik} = \sum_{jl}\mathrm{cov}(M_{ij},M_{kl})Z_{jl}

    computed exactly from the kinetic kernel by autodiff. Approximations: the posterior is
    neglected (the prior moment is used), the product :math:`M\zeta` is treated as Gaussian
    and independent of the latent functions, and only diagonal blocks are affected (the
    acceleration noise is white in time).
    """
    n = cfg.n_dof

    def one(qd):
        mf = K.mass_functional(qd)
        c4 = K.cross_covariance(hp, cfg, mf, mf).reshape(n, n, n, n)
        s = jnp.einsum("ijkl,jl->ik", c4, noise_ddq)
        if prior is not None:
            M0 = prior.mass_matrix(qd)
            s = s + M0 @ noise_ddq @ M0.T
        return noise_tau + 0.5 * (s + s.T)

    return jax.vmap(one)(q)


def _mirror_upper(m):
    """The symmetric matrix with m's upper triangle (selected, not computed: exactly symmetric)."""
    n = m.shape[-1]
    upper = np.triu(np.ones((n, n), dtype=bool))
    return jnp.where(upper, m, m.T)


def _prior_torque(prior, q, dq, ddq):
    if prior is None:
        return jnp.zeros_like(q)
    return prior.torque(q, dq, ddq)


def build_system(hp, cfg: KernelConfig, prior, X, tau, noise_tau, noise_ddq, jitter):
    """The full covariance A of all observations (torques + virtual) and the residual targets."""
    q, dq, ddq = X
    D, n = q.shape
    G = gram_matrix(hp, cfg, X)
    Nb = noise_blocks(hp, cfg, prior, q, noise_tau, noise_ddq)
    idx = jnp.arange(D)
    G = G.reshape(D, n, D, n).at[idx, :, idx, :].add(Nb).reshape(D * n, D * n)
    resid = tau - jax.vmap(lambda a, b, c: _prior_torque(prior, a, b, c))(q, dq, ddq)
    y = resid.reshape(D * n)
    if cfg.gravity_constraints:
        vf = K.virtual_functional(n, q.dtype)
        Kv = _cross_torque_data(hp, cfg, vf, X).T  # (D n, 1 + n)
        Kvv = K.cross_covariance(hp, cfg, vf, vf)
        A = jnp.block([[G, Kv], [Kv.T, Kvv]])
        y = jnp.concatenate([y, jnp.zeros((cfg.n_virtual,), dtype=y.dtype)])
    else:
        A = G
    A = A + jitter * jnp.eye(A.shape[0], dtype=A.dtype)
    return A, y


class LagrangianGP(eqx.Module):
    r"""A fitted (conditioned) Lagrangian-GP: the posterior of paper eq. (13).

    .. math:: \hat\tau(x) = \hat M(q)\ddot q + \hat C(q,\dot q)\dot q + \hat g(q)
              + \hat\tau_f(\dot q) + \hat e(q, \dot q)

    Every quantity is a linear functional of the latent energies, so its posterior mean is
    ``cov(F, y) α`` with ``α = A⁻¹ (y − m)`` and its covariance
    ``cov(F, F) − cov(F, y) A⁻¹ cov(y, F)`` (GPML Alg. 2.1 with ``A = L Lᵀ``). :math:`\hat M` is
    the Hessian in ``dq`` of the posterior kinetic energy, hence symmetric; :math:`\hat C` is
    built from the same energy in Christoffel form, so :math:`\dot{\hat M} - 2\hat C` is skew.
    ``e`` is the sum of the additive transmission GPs (zero unless configured).

    Every public method takes one sample, shape ``(n_dof,)``, or a batch ``(B, n_dof)``;
    batched covariances are per sample, ``(B, m, m)``. Units: SI.

    Construct with :func:`lagrangian_gp.fit` or :func:`lagrangian_gp.condition`; do not call
    the constructor directly.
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
    meta: str = eqx.field(static=True, default="{}")
    cov_blocks: tuple | None = None
    """Block rows of the lower-triangular ``chol_inv``, transposed (:func:`triangle_blocks`): the
    covariance product then reads only the triangle (measured 1.8x faster). None (the sparse
    model, or above ``COV_BLOCKS_MAX_N`` observations): the full ``chol_inv`` is used."""

    @property
    def n_dof(self) -> int:
        return self.cfg.n_dof

    @property
    def n_data(self) -> int:
        return self.q.shape[0]

    @property
    def info(self) -> dict:
        """Fit metadata (method, objective values, preprocessing) as a dict."""
        return json.loads(self.meta)

    # ------------------------------------------------------------------ single-sample core
    @property
    def _X(self):
        return self.q, self.dq, self.ddq

    def _torque_cross(self, q, dq, ddq):
        """cov(τ(x), all observations), (n, N): :func:`kernels.torque_cross_block` over the data
        (closed form unless ``cfg.closed_forms`` is False) and the virtual observations."""
        hp, cfg, x = self.hyperparameters, self.cfg, (q, dq, ddq)
        blocks = K.torque_cross_block(hp, cfg, x, self._X)  # (D, n, n)
        C = jnp.transpose(blocks, (1, 0, 2)).reshape(cfg.n_dof, -1)
        if cfg.gravity_constraints:
            C = jnp.concatenate([C, virtual_cross(hp, cfg, x)], axis=1)
        return C

    def _cross(self, F: K.Functional):
        hp, cfg = self.hyperparameters, self.cfg
        C = _cross_torque_data(hp, cfg, F, (self.q, self.dq, self.ddq))
        if cfg.gravity_constraints:
            vf = K.virtual_functional(cfg.n_dof, self.q.dtype)
            C = jnp.concatenate([C, K.cross_covariance(hp, cfg, F, vf)], axis=1)
        return C

    def _mean(self, F: K.Functional):
        return self._cross(F) @ self.alpha

    def _whiten(self, C):
        """C L⁻ᵀ for C (m, N), so that C A⁻¹ Cᵀ = (C L⁻ᵀ)(C L⁻ᵀ)ᵀ: block rows of the triangle
        when stored (the product is memory-bound, and half of L⁻¹ is zeros)."""
        if self.cov_blocks is None:
            return C @ self.chol_inv.T
        # materialise C once: otherwise XLA re-fuses its producer into every block's operand
        C = jax.lax.optimization_barrier(C)
        return jnp.concatenate([C[..., : blk.shape[0]] @ blk for blk in self.cov_blocks], axis=-1)

    def _posterior_cov(self, C, prior_cov):
        """K(F, F) − C A⁻¹ Cᵀ for the cross-covariance C of F with the observations, symmetrised."""
        B = self._whiten(C)
        cov = prior_cov - B @ B.T
        return 0.5 * (cov + cov.T)

    def _gaussian(self, F: K.Functional):
        C = self._cross(F)
        return C @ self.alpha, self._posterior_cov(C, K.cross_covariance(self.hyperparameters, self.cfg, F, F))

    @property
    def _sums_over_data(self) -> bool:
        """Whether the posterior means are closed-form sums over the training samples
        (``alpha`` weights the torque observations); otherwise autodiff of the functionals."""
        return self.cfg.closed_forms

    @property
    def _alpha_data(self):
        """The weights of the torque observations, (D, n) (the virtual ones follow in ``alpha``)."""
        D, n = self.q.shape
        return self.alpha[: D * n].reshape(D, n)

    def _kinetic_gp(self, q, dq):
        """GP part of T̂(q, dq), exactly quadratic in dq (virtual observations of the potential
        do not enter)."""
        if self._sums_over_data:
            return 0.5 * dq @ self._mass_gp(q) @ dq
        return self._mean(K.Functional(T=lambda f: f(q, dq)[..., None], V=None, F=None, E=None, size=1))[0]

    def _mass_gp(self, q):
        """GP part of M̂(q) = ∂²T̂/∂dq²: closed form (:func:`kernels.kinetic_data_mass`, O(D n²)),
        or the Hessian of the contracted scalar T̂ (~6x cheaper than the vec-M functional)."""
        if self._sums_over_data:
            return K.kinetic_data_mass(self.hyperparameters, self.cfg, q, self._X, self._alpha_data)
        return jax.hessian(self._kinetic_gp, argnums=1)(q, jnp.zeros_like(q))

    def _potential_gp(self, q):
        F = K.Functional(T=None, V=lambda f: f(q)[..., None], F=None, E=None, size=1)
        return self._mean(F)[0]

    def _with_prior(self, value, name, *args):
        """value + prior.<name>(*args) (the GP models the residual about the prior)."""
        return value if self.prior is None else value + getattr(self.prior, name)(*args)

    def _torque_cov1(self, q, dq, ddq):
        """Σ_τ(x) = K(x, x) − C A⁻¹ Cᵀ with C = cov(τ(x), y): the observers' covariance."""
        C = self._torque_cross(q, dq, ddq)
        x = (q, dq, ddq)
        return C, self._posterior_cov(C, K.torque_cross_block(self.hyperparameters, self.cfg, x, x))

    def _torque1(self, q, dq, ddq):
        C, c = self._torque_cov1(q, dq, ddq)
        return self._with_prior(C @ self.alpha, "torque", q, dq, ddq), c

    def _torque_mean1(self, q, dq, ddq):
        return self._with_prior(self._torque_cross(q, dq, ddq) @ self.alpha, "torque", q, dq, ddq)

    def _mass1(self, q):
        # M̂ = ∂²T̂/∂dq² of the posterior kinetic energy: the training-side operator contracted
        # with α first (kinetic_data_mass). The upper triangle is mirrored so that M̂ is exactly
        # symmetric whatever XLA fuses (0.5 (m + mᵀ) was not, under vmap: m_ij and m_ji came
        # from different instruction sequences - vector lanes, FMA contraction)
        m = self._with_prior(self._mass_gp(q), "mass_matrix", q)
        return _mirror_upper(m)

    def _mass_cov1(self, q):
        n = self.n_dof
        m, c = self._gaussian(K.mass_functional(q))
        m = self._with_prior(m.reshape(n, n), "mass_matrix", q)
        return 0.5 * (m + m.T), c

    def _coriolis1(self, q, dq):
        return self._with_prior(mechanics.coriolis_matrix(self._kinetic_gp)(q, dq), "coriolis_matrix", q, dq)

    def _gravity_cov1(self, q):
        m, c = self._gaussian(K.gravity_functional(q))
        return self._with_prior(m, "gravity", q), c

    def _gravity1(self, q):
        # zero (and cheap) when the kernel has no potential latent
        return self._with_prior(jax.grad(self._potential_gp)(q), "gravity", q)

    def _friction_cov1(self, dq):
        m, c = self._gaussian(K.friction_functional(dq))
        return self._with_prior(m, "friction", dq), c

    def _friction1(self, dq):
        return self._with_prior(self._mean(K.friction_functional(dq)), "friction", dq)

    def _additive_cov1(self, q, dq):
        return self._gaussian(K.additive_functional(q, dq))

    def _kinetic1(self, q, dq):
        return self._with_prior(self._kinetic_gp(q, dq), "kinetic_energy", q, dq)

    def _potential1(self, q):
        return self._with_prior(self._potential_gp(q), "potential_energy", q)

    def _rest_gp(self, q, dq):
        """GP part of ĝ + τ̂_f + ê: the non-inertial blocks (:func:`kernels.static_torque_block`)
        over the data and the virtual observations, contracted with α - one pass."""
        hp, cfg = self.hyperparameters, self.cfg
        if not self._sums_over_data:
            return self._mean(K.static_functional(q, dq))
        blocks = K.static_torque_block(hp, cfg, (q, dq), (self.q, self.dq))  # (D, n, n)
        out = jnp.einsum("dik,dk->i", blocks, self._alpha_data)
        if cfg.gravity_constraints:
            out = out + virtual_cross(hp, cfg, (q, dq)) @ self.alpha[self._alpha_data.size :]
        return out

    def _rest1(self, q, dq):
        """ĝ + τ̂_f + ê: every non-inertial torque but the Coriolis one (prior included)."""
        out = self._rest_gp(q, dq)
        if self.prior is not None:
            out = out + self.prior.gravity(q) + self.prior.friction(dq)
        return out

    def observer_terms(self, q, dq):
        """(M̂, p, η̂, n̂) of a momentum-observer update from the posterior means (single sample)."""
        return mechanics.observer_terms(self._kinetic1, self._mass1(q), self._rest1(q, dq))(q, dq)

    def _nonlinear1(self, q, dq):
        """Ĉ dq + ĝ + τ̂_f + ê (the torque at zero acceleration), from the posterior energies."""
        return mechanics.momentum_terms(self._kinetic1)(q, dq)[2] + self._rest1(q, dq)

    def _forward1(self, q, dq, tau):
        return mechanics.forward_dynamics(self._mass1(q), self._nonlinear1(q, dq), tau)

    # ------------------------------------------------------------------ public, batched API
    @_plain_method
    def torque(self, q, dq, ddq) -> Gaussian:
        """Posterior of the latent joint torque τ(q, dq, ddq) (noise excluded) [Nm].

        Returns:
            ``Gaussian(mean (…, n), cov (…, n, n))``: mean ``M̂ ddq + Ĉ dq + ĝ + τ̂_f + ê`` and
            the full torque covariance Σ_τ(x) used by the adaptive observers.
        """
        return Gaussian(*_call(self, "torque", _torque_core, q=q, dq=dq, ddq=ddq))

    @_plain_method
    def torque_mean(self, q, dq, ddq):
        """Posterior-mean joint torque only, (…, n) [Nm]: what :meth:`torque` returns as
        ``mean``, without the covariance (the cheap path: one cross-covariance row block, no
        O(N²) product)."""
        return _call(self, "torque_mean", _torque_mean_core, q=q, dq=dq, ddq=ddq)

    @_plain_method
    def mass_matrix(self, q):
        """Posterior mean M̂(q) [kg m²], (…, n, n); symmetric by construction."""
        return _call(self, "mass_matrix", _mass_core, q=q)

    @_plain_method
    def mass_matrix_distribution(self, q) -> Gaussian:
        """Posterior of M̂(q): mean (…, n, n) and covariance of vec(M) (row-major), (…, n², n²)."""
        return Gaussian(*_call(self, "mass_matrix_distribution", _mass_cov_core, q=q))

    @_plain_method
    def coriolis_matrix(self, q, dq):
        """Posterior-mean Coriolis matrix Ĉ(q, dq) in Christoffel form, (…, n, n)."""
        return _call(self, "coriolis_matrix", _coriolis_core, q=q, dq=dq)

    @_plain_method
    def gravity(self, q):
        """Posterior-mean potential torque ĝ(q) = ∂(Ĝ + Û)/∂q [Nm], (…, n)."""
        return _call(self, "gravity", _gravity_core, q=q)

    @_plain_method
    def gravity_distribution(self, q) -> Gaussian:
        """Posterior of g(q): mean (…, n), covariance (…, n, n)."""
        return Gaussian(*_call(self, "gravity_distribution", _gravity_cov_core, q=q))

    @_plain_method
    def friction(self, dq):
        """Posterior-mean friction torque τ̂_f(dq) [Nm], (…, n)."""
        return _call(self, "friction", _friction_core, dq=dq)

    @_plain_method
    def friction_distribution(self, dq) -> Gaussian:
        """Posterior of τ_f(dq): mean (…, n), covariance (…, n, n)."""
        return Gaussian(*_call(self, "friction_distribution", _friction_cov_core, dq=dq))

    @_plain_method
    def additive_distribution(self, q, dq) -> Gaussian:
        """Posterior of the additive (transmission) GPs ê(q, dq): mean (…, n), cov (…, n, n)."""
        return Gaussian(*_call(self, "additive_distribution", _additive_cov_core, q=q, dq=dq))

    @_plain_method
    def kinetic_energy(self, q, dq):
        """Posterior-mean kinetic energy T̂(q, dq) [J], exactly quadratic in dq, shape (…)."""
        return _call(self, "kinetic_energy", _kinetic_core, q=q, dq=dq)

    @_plain_method
    def potential_energy(self, q):
        """Posterior-mean potential energy Ĝ(q) + Û(q) [J], shape (…)."""
        return _call(self, "potential_energy", _potential_core, q=q)

    @_plain_method
    def forward_dynamics(self, q, dq, tau):
        """Learned forward dynamics ddq = M̂⁻¹(τ − Ĉ dq − ĝ − τ̂_f − ê) [rad/s²], (…, n)."""
        return _call(self, "forward_dynamics", _forward_core, q=q, dq=dq, tau=tau)

    def simulate(self, q0, dq0, *, dt: float, n_steps: int | None = None, tau=None):
        """Simulate the learned dynamics with RK4 (:func:`lagrangian_gp.mechanics.rk4_rollout`).

        Args:
            q0, dq0: initial state (n_dof,).
            dt: step [s].
            n_steps: number of steps (unforced, tau = 0) when ``tau`` is not given.
            tau: applied torques (n_steps, n_dof), held over each step.

        Returns:
            ``(q, dq)``, each (n_steps + 1, n_dof).
        """
        q0 = as_state_array("simulate: q0", q0, self.n_dof, allow_batch=False)
        dq0 = as_state_array("simulate: dq0", dq0, self.n_dof, allow_batch=False)
        if tau is None:
            if n_steps is None or int(n_steps) < 1:
                raise ValueError("simulate: give n_steps >= 1 or a torque sequence tau.")
            tau = np.zeros((int(n_steps), self.n_dof))
        tau = np.asarray(tau, dtype=np.float64)
        if tau.ndim != 2 or tau.shape[1] != self.n_dof:
            raise ValueError(f"simulate: tau must have shape (n_steps, {self.n_dof}), got {tau.shape}.")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"simulate: dt must be a positive number of seconds, got {dt!r}.")
        return _simulate(self, jnp.asarray(q0), jnp.asarray(dq0), float(dt), jnp.asarray(tau))

    def with_data(self, q, dq, ddq, tau) -> "LagrangianGP":
        """The same kernel, hyperparameters, prior, noise and jitter conditioned on other data
        (no fitting), e.g. hyperparameters from a small fit applied to a larger data set."""
        X = tuple(jnp.asarray(a) for a in (q, dq, ddq))
        return condition(self.hyperparameters, self.cfg, X, jnp.asarray(tau), prior=self.prior, noise_tau=self.noise_tau,
                         noise_ddq=self.noise_ddq, jitter=self.jitter)

    def save(self, path, *, overwrite: bool = False, extra: dict | None = None) -> None:
        """Save to a ``.npz`` file (arrays + JSON metadata, no pickle); see :func:`load`.
        ``extra``: a JSON-able dict stored with it (:func:`lagrangian_gp._io.read_header`)."""
        from ._io import save_model

        save_model(self, path, overwrite=overwrite, extra=extra)


def _call(model, name, core, **args):
    """Check the inputs of a public method and dispatch its jitted core, single or batched.
    A module-level function, not a method, for the reason of :class:`_plain_method`."""
    names = list(args)
    n = model.cfg.n_dof
    arrs = [as_state_array(f"{name}: {nm}", a, n) for nm, a in args.items()]
    if len({a.shape for a in arrs}) != 1:
        raise ValueError(
            f"{name}: inputs must have equal shapes, got "
            + ", ".join(f"{nm}.shape={a.shape}" for nm, a in zip(names, arrs))
        )
    batched = arrs[0].ndim == 2
    return _dispatch(core, model, batched, *arrs)


def _mk(fn):
    # plain jax.jit: every leaf of a LagrangianGP is an array or a Python number (the kernel
    # structure is a static field), and jax.jit dispatches faster than eqx.filter_jit
    single = jax.jit(fn)
    batched = jax.jit(jax.vmap(fn, in_axes=(None,) + (0,) * (fn.__code__.co_argcount - 1)))
    return single, batched


_torque_core = _mk(lambda m, q, dq, ddq: m._torque1(q, dq, ddq))
_torque_mean_core = _mk(lambda m, q, dq, ddq: m._torque_mean1(q, dq, ddq))
_mass_core = _mk(lambda m, q: m._mass1(q))
_mass_cov_core = _mk(lambda m, q: m._mass_cov1(q))
_coriolis_core = _mk(lambda m, q, dq: m._coriolis1(q, dq))
_gravity_core = _mk(lambda m, q: m._gravity1(q))
_gravity_cov_core = _mk(lambda m, q: m._gravity_cov1(q))
_friction_core = _mk(lambda m, dq: m._friction1(dq))
_friction_cov_core = _mk(lambda m, dq: m._friction_cov1(dq))
_additive_cov_core = _mk(lambda m, q, dq: m._additive_cov1(q, dq))
_kinetic_core = _mk(lambda m, q, dq: m._kinetic1(q, dq))
_potential_core = _mk(lambda m, q: m._potential1(q))
_forward_core = _mk(lambda m, q, dq, tau: m._forward1(q, dq, tau))


@eqx.filter_jit
def _simulate(model, q0, dq0, dt, taus):
    return mechanics.rk4_rollout(model._forward1, q0, dq0, dt, taus)


# Large batches are evaluated in chunks of this many samples (the last one padded, so one
# compile serves every batch size above it): the per-pair kernel intermediates then stay in
# cache; measured 2x faster per sample than one 1024-sample call on 2 cores.
BATCH_CHUNK = 256


def _dispatch(core, model, batched, *args):
    single, batch = core
    if not batched:
        return single(model, *args)
    B = args[0].shape[0]
    if B <= BATCH_CHUNK:
        return batch(model, *args)
    pad = (-B) % BATCH_CHUNK
    padded = [np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a for a in args]
    outs = [batch(model, *(a[i : i + BATCH_CHUNK] for a in padded)) for i in range(0, B + pad, BATCH_CHUNK)]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs)[:B], *outs)


# The covariance product C L⁻ᵀ reads all of L⁻¹ for one sample: memory-bound (4 MB for D = 100,
# 7 joints). Stored as block rows of the triangle it reads about half: measured 175 vs 325 µs.
# Above COV_BLOCKS_MAX_N observations the copy would cost too much memory and is not made.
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
        ValueError: if the Cholesky factorisation of the Gram matrix fails.
    """
    hp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hyperparameters.items()}
    A, y = _build_jit(hp, cfg, prior, X, tau, noise_tau, noise_ddq, jitter)
    L = jnp.linalg.cholesky(A)
    # A pivot ratio below ~1e-14 means A is singular to working precision (e.g. duplicate
    # noise-free samples): the factor "succeeds" but alpha would be meaningless.
    pivots = jnp.diag(L) ** 2
    ratio = float(jnp.min(pivots) / jnp.max(jnp.diag(A))) if bool(jnp.all(jnp.isfinite(L))) else 0.0
    if not ratio > 1e-14:
        ev = float(np.linalg.eigvalsh(np.asarray(A)).min())
        raise ValueError(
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
