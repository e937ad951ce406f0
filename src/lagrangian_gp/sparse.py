# SPDX-License-Identifier: MIT
r"""Sparse L-GP: inducing variables in the Lagrangian's input space, learning from whole logs.

The exact L-GP conditions on ``D·n`` torque observations and costs O((D n)³). The sparse L-GP
summarises the latent energies by *inducing variables* - linear functionals of the same latent
GPs at inducing inputs in (q, dq) - and lets every torque sample inform them through the same
Euler-Lagrange operator. All covariances with inducing variables are defined by
:func:`lagrangian_gp.kernels.cross_covariance` (autodiff of the scalar kernels); the hot ones -
the torque-inducing block (:func:`inducing_torque_cross`) and the torque-torque prior block
K_dd - are evaluated in closed form unless ``KernelConfig.closed_forms`` is False (tested
against autodiff). The posterior keeps the
L-GP's structure: :math:`\hat M` is the dq-Hessian of one posterior kinetic energy (symmetric),
:math:`\hat C` is its Christoffel form (:math:`\dot{\hat M}-2\hat C` skew), and the split into
:math:`\hat M, \hat C, \hat g, \hat\tau_f, \hat e` and the torque covariance Σ_τ(x) for the
adaptive observers are unchanged.

Inducing variables ``u`` (one block per latent, each at its own inputs):

* **kinetic**: the kinetic energy :math:`T(q_z, \dot q_z) = \tfrac12\dot q_z^\top M(q_z)\dot q_z`
  at points :math:`(q_z, \dot q_z)` (one value per point). Measured on the simulated iiwa
  (20 000 samples, 20 kinetic points) against the generalised momentum :math:`\partial T/\partial\dot q`
  (n values per point): validation RMS 0.352 vs 0.366 Nm, one-sample posterior 640 vs 910 µs -
  the energy is both cheaper and, per variable, more informative.
* **potential**: the potential torque :math:`\partial V/\partial q` at points :math:`q_z`
  (n values per point).
* **friction**: :math:`\tau_f(\dot q_z)` at velocity points (n values per point; the diagonal
  friction GP is n one-dimensional GPs, so the points act per joint).
* **additive**: the transmission GPs of the periodic joints at points (q_z, dq_z).
* **virtual**: G(0) and ∇G(0), the noise-free virtual observations of the exact model (they are
  inducing variables *and* observed, with the Gram jitter as their noise).

Inducing inputs rule (:func:`select_inducing`): greedy farthest-point sampling among the
training states in the kernel's length-scale units of each block (k-center: the largest distance
from any training state to its nearest inducing input is at most twice the optimum), starting
from the state nearest the data mean. Deterministic.

Approximations (``approximation=``):

* ``"vfe"`` (Titsias 2009): the optimal Gaussian q(u) for fixed hyperparameters; its posterior
  is the DTC one, its objective the evidence lower bound
  :math:`\log\mathcal N(y\mid 0, Q_{ff}+\Lambda) - \tfrac12\sum_d \mathrm{tr}(\Lambda_d^{-1}(K_{dd}-Q_{dd}))`.
* ``"fitc"`` (Snelson & Ghahramani 2006, per-sample blocks): the n×n block of
  :math:`K_{ff}-Q_{ff}` at each sample is added to that sample's noise, which keeps the predictive
  variance honest where few inducing variables see the data; its objective is the
  log-likelihood :math:`\log\mathcal N(y\mid 0, Q_{ff}+\Lambda+\mathrm{blkdiag}(K_{ff}-Q_{ff}))`.

Both use the per-sample torque noise blocks Λ_d of the exact model
(:func:`lagrangian_gp._model.noise_blocks`: Σ_τ plus the propagated acceleration noise).

Posterior (whitened, :math:`K_{uu} = L_u L_u^\top`, :math:`A = L_u^{-1} K_{uf}\Lambda^{-1}K_{fu}L_u^{-\top} = U\,\mathrm{diag}(a)\,U^\top`):
mean weights :math:`w = L_u^{-\top}U\mathrm{diag}(1/(1+a))U^\top L_u^{-1} K_{uf}\Lambda^{-1}y` and the
covariance reduction :math:`K_{Fu}(K_{uu}^{-1} - \Sigma^{-1})K_{uF} = \|K_{Fu} R\|^2` with
:math:`R = L_u^{-\top}U\mathrm{diag}(\sqrt{a/(1+a)})` - the same two arrays (``alpha``,
``chol_inv``) the exact model stores, so every method of :class:`~lagrangian_gp.LagrangianGP`
works unchanged. The data enter only through sums over samples, accumulated in chunks: memory is
O(m² + chunk·n·m), time O(D·n·m²) for m inducing variables.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _model
from . import kernels as K
from ._model import LagrangianGP
from ._validate import as_data, as_noise
from .fit import _lbfgs, initial_hyperparameters, pack, unpack
from .kernels import KernelConfig

__all__ = [
    "SparseLagrangianGP",
    "InducingSizes",
    "select_inducing",
    "inducing_cross",
    "inducing_torque_cross",
    "inducing_gram",
    "sparse_objective",
    "condition_sparse",
    "fit_sparse",
    "n_inducing_variables",
    "APPROXIMATIONS",
]

APPROXIMATIONS = ("vfe", "fitc")
CHUNK = 256  # data samples per accumulation step


# ----------------------------------------------------------------------------- inducing blocks
def _kinetic_f(z):
    n = z.shape[-1] // 2
    qz, dqz = z[:n], z[n:]
    return K.Functional(T=lambda f: f(qz, dqz)[..., None], V=None, F=None, E=None, size=1)


def _additive_f(z):
    n = z.shape[-1] // 2
    return K.additive_functional(z[:n], z[n:])


# block -> the functional at one inducing input (potential: ∂V/∂q(q_z); friction: τ_f(dq_z))
_BLOCKS = {"kinetic": _kinetic_f, "potential": K.gravity_functional, "friction": K.friction_functional, "additive": _additive_f}
# block -> what one row of its inducing inputs holds
_ROWS = {"kinetic": "[q, dq]", "potential": "q", "friction": "dq", "additive": "[q, dq]"}


def _block_columns(cfg: KernelConfig, name: str) -> np.ndarray:
    """Which outputs of a block's functional are nonzero latents (the rest would make K_uu singular)."""
    if name == "additive":
        return np.asarray(cfg.periodic_joints, dtype=int)
    if name == "kinetic":
        return np.arange(1)
    return np.arange(cfg.n_dof)


def _active_blocks(cfg: KernelConfig) -> tuple[str, ...]:
    out = ["kinetic"]
    if cfg.gravity or cfg.elastic:
        out.append("potential")
    if cfg.friction != "none":
        out.append("friction")
    if cfg.periodic_joints:
        out.append("additive")
    return tuple(out)


def inducing_cross(hp, cfg: KernelConfig, F: K.Functional, Z: dict):
    """cov(F, u) for the inducing variables at inputs ``Z`` (dict block -> (M_b, dim_b)), (F.size, m).

    Column order: the blocks in the order of ``Z`` (sample-major inside a block), then the
    virtual observations G(0), ∇G(0) when the kernel has them.
    """
    cols = []
    for name, pts in Z.items():
        sel = _block_columns(cfg, name)
        blk = jax.vmap(lambda z: K.cross_covariance(hp, cfg, F, _BLOCKS[name](z))[:, sel])(pts)  # (M, F, s)
        cols.append(jnp.transpose(blk, (1, 0, 2)).reshape(F.size, -1))
    if cfg.gravity_constraints:
        cols.append(K.cross_covariance(hp, cfg, F, K.virtual_functional(cfg.n_dof, hp["kin_chol"].dtype)))
    return jnp.concatenate(cols, axis=1)


def inducing_torque_cross(hp, cfg: KernelConfig, x, Z: dict):
    """cov(τ(x), u), (n, m): :func:`inducing_cross` of the torque functional with the blocks in
    closed form (kernels.kinetic_energy_cross, potential_torque_block; friction and additive
    kernels are not differentiated) - the hot path of prediction, observers and the sparse
    statistics; tested against :func:`inducing_cross`."""
    if not cfg.closed_forms:
        return inducing_cross(hp, cfg, K.torque_functional(*x), Z)
    q, dq, _ = x
    n = cfg.n_dof
    Kf, Ke = K.friction_kernel(hp, cfg), K.additive_kernel(hp, cfg)
    cols = []
    for name, pts in Z.items():
        sel = _block_columns(cfg, name)
        if name == "kinetic":
            cols.append(K.kinetic_energy_cross(hp, cfg, x, pts[:, :n], pts[:, n:]))
            continue
        if name == "potential":
            blk = K.potential_torque_block(hp, cfg, q, pts)  # (M, n, n)
        elif name == "friction":
            blk = jax.vmap(lambda dqz: Kf(dq, dqz))(pts)
        else:
            blk = jax.vmap(lambda z: Ke(q, dq, z[:n], z[n:]))(pts)
        blk = blk[..., sel]
        cols.append(jnp.transpose(blk, (1, 0, 2)).reshape(n, -1))
    if cfg.gravity_constraints:
        cols.append(_model.virtual_cross(hp, cfg, x))
    return jnp.concatenate(cols, axis=1)


def inducing_gram(hp, cfg: KernelConfig, Z: dict):
    """K_uu, (m, m), symmetric; same ordering as :func:`inducing_cross`."""
    rows = []
    for name, pts in Z.items():
        sel = _block_columns(cfg, name)
        blk = jax.vmap(lambda z: inducing_cross(hp, cfg, _BLOCKS[name](z), Z)[sel])(pts)  # (M, s, m)
        rows.append(blk.reshape(-1, blk.shape[-1]))
    if cfg.gravity_constraints:
        rows.append(inducing_cross(hp, cfg, K.virtual_functional(cfg.n_dof, hp["kin_chol"].dtype), Z))
    G = jnp.concatenate(rows, axis=0)
    return 0.5 * (G + G.T)


def n_inducing_variables(cfg: KernelConfig, Z: dict) -> int:
    m = sum(len(_block_columns(cfg, k)) * np.shape(v)[0] for k, v in Z.items())
    return int(m + cfg.n_virtual)


# ----------------------------------------------------------------------------- inducing inputs
@dataclasses.dataclass(frozen=True)
class InducingSizes:
    """Number of inducing inputs per block; ``from_total`` splits one budget M."""

    kinetic: int
    potential: int
    friction: int
    additive: int

    @classmethod
    def from_total(cls, M: int, cfg: KernelConfig | None = None) -> "InducingSizes":
        """M inducing *inputs* for the kinetic, potential and additive blocks each and ⌈M/2⌉ for
        friction (one-dimensional per joint). With M = 20 on the 7-joint iiwa (Coulomb friction,
        3 periodic joints): m = 20 + 140 + 70 + 60 + 8 = 298 inducing variables. The split does
        not depend on the kernel; ``cfg`` is accepted for compatibility."""
        M = int(M)
        if M < 1:
            raise ValueError(f"the number of inducing inputs must be >= 1, got {M}.")
        return cls(kinetic=M, potential=M, friction=max(1, math.ceil(M / 2)), additive=M)

    @classmethod
    def parse(cls, spec) -> "InducingSizes":
        """An :class:`InducingSizes` from ``M`` (an int or ``"20"``: :meth:`from_total`) or
        ``"K,P,F,A"`` (kinetic, potential, friction, additive inputs, e.g. ``"20,5,5,5"``: 113
        inducing variables on the 7-joint iiwa instead of 298, see the README's scale section)."""
        if isinstance(spec, InducingSizes):
            return spec
        text = str(spec).strip()
        try:
            vals = None if isinstance(spec, bool) else [int(p) for p in text.split(",")]
        except ValueError:
            vals = None
        if vals is None or len(vals) not in (1, 4):
            raise ValueError(
                f"inducing sizes must be M (inputs per block, e.g. 20) or K,P,F,A (kinetic, potential, "
                f"friction, additive inputs, e.g. 20,5,5,5), got {spec!r}."
            )
        if len(vals) == 1:
            return cls.from_total(vals[0])
        if min(vals) < 1:
            raise ValueError(f"every block needs >= 1 inducing input in K,P,F,A, got {text!r}.")
        return cls(*vals)


def _farthest_points(Y: np.ndarray, M: int) -> np.ndarray:
    """Greedy k-center: M row indices of Y, the first nearest the mean, each next the farthest."""
    M = min(M, len(Y))
    idx = np.empty(M, dtype=int)
    idx[0] = int(np.argmin(np.sum((Y - Y.mean(0)) ** 2, axis=1)))
    d = np.sum((Y - Y[idx[0]]) ** 2, axis=1)
    for k in range(1, M):
        idx[k] = int(np.argmax(d))
        d = np.minimum(d, np.sum((Y - Y[idx[k]]) ** 2, axis=1))
    return idx


def select_inducing(hp, cfg: KernelConfig, q, dq, sizes: InducingSizes) -> dict:
    """Inducing inputs by farthest-point sampling of the training states, per block, in the
    block's length-scale units (kinetic: q / kin_ls and dq scaled to unit RMS; potential:
    q / grav_ls; friction: dq / visc_ls; additive: the periodic joints' (q, dq) in their
    per_ls / per_vel_ls units). Returns ``{block: (M_b, dim_b)}``."""
    q, dq = np.asarray(q, dtype=np.float64), np.asarray(dq, dtype=np.float64)
    hp = {k: np.asarray(v) for k, v in hp.items()}
    dq_scale = np.sqrt(np.mean(dq**2, axis=0)) + 1e-12
    Z = {}
    for name in _active_blocks(cfg):
        M = getattr(sizes, name)
        if M <= 0:
            continue
        if name == "kinetic":
            Y = np.concatenate([q / hp["kin_ls"], dq / dq_scale], axis=1)
            Z[name] = np.concatenate([q, dq], axis=1)[_farthest_points(Y, M)]
        elif name == "potential":
            ls = hp["grav_ls"] if cfg.gravity else hp["elast_ls"]
            Z[name] = q[_farthest_points(q / ls, M)]
        elif name == "friction":
            Z[name] = dq[_farthest_points(dq / hp["visc_ls"], M)]
        else:
            j = np.asarray(cfg.periodic_joints)
            ang = 2 * np.pi * q[:, j] / hp["per_period"]
            Y = np.concatenate([np.cos(ang) / hp["per_ls"], np.sin(ang) / hp["per_ls"], dq[:, j] / hp["per_vel_ls"]], axis=1)
            Z[name] = np.concatenate([q, dq], axis=1)[_farthest_points(Y, M)]
    return Z


# ----------------------------------------------------------------------------- data statistics
def _chunked(X, tau, chunk):
    """Pad the samples to a multiple of ``chunk`` (repeating the last) and a 0/1 weight."""
    q, dq, ddq = X
    D = q.shape[0]
    pad = (-D) % chunk
    w = jnp.concatenate([jnp.ones((D,)), jnp.zeros((pad,))])
    P = lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]).reshape((D + pad) // chunk, chunk, -1)  # noqa: E731
    return P(q), P(dq), P(ddq), P(tau), w.reshape(-1, chunk)


def _statistics(hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation, Lu, chunk):
    """Whitened sums over all samples: A = Σ V_d V_dᵀ, c = Σ V_d Λ̃_d^{-1/2} y_d and the
    scalars of the objective (Σ log|Λ̃_d|, Σ y_dᵀΛ̃_d⁻¹y_d, Σ tr(Λ_d⁻¹(K_dd − Q_dd))), where
    V_d = L_u⁻¹ K_ud Λ̃_d^{-1/2} and Λ̃_d = Λ_d (VFE) or Λ_d + K_dd − Q_dd (FITC)."""
    n = cfg.n_dof
    m = Lu.shape[0]

    def per_sample(q, dq, ddq, t, w):
        Kdu = inducing_torque_cross(hp, cfg, (q, dq, ddq), Z)  # (n, m)
        V = jax.scipy.linalg.solve_triangular(Lu, Kdu.T, lower=True)  # (m, n)
        Lam = _model.noise_blocks(hp, cfg, prior, q[None], noise_tau, noise_ddq)[0]
        y = t - _model._prior_torque(prior, q, dq, ddq)
        Kdd = K.torque_cross_block(hp, cfg, (q, dq, ddq), (q, dq, ddq))
        diff = Kdd - V.T @ V  # K_dd - Q_dd
        diff = 0.5 * (diff + diff.T)
        Lt = Lam + diff if approximation == "fitc" else Lam
        Lc = jnp.linalg.cholesky(Lt)
        Vs = jax.scipy.linalg.solve_triangular(Lc, V.T, lower=True).T  # V Λ̃^{-1/2}: (m, n)
        ys = jax.scipy.linalg.solve_triangular(Lc, y, lower=True)
        sw = jnp.sqrt(w)
        logdet = 2.0 * jnp.sum(jnp.log(jnp.diag(Lc)))
        tr = jnp.trace(jax.scipy.linalg.cho_solve((Lc, True), diff)) if approximation == "vfe" else 0.0
        return Vs * sw, ys * sw, w * logdet, w * (ys @ ys), w * tr

    def body(carry, ch):
        A, c, s1, s2, s3 = carry
        Vs, ys, ld, yy, tr = jax.vmap(per_sample)(*ch)
        Vc = jnp.transpose(Vs, (1, 0, 2)).reshape(m, -1)
        A = A + Vc @ Vc.T
        c = c + Vc @ ys.reshape(-1)
        return (A, c, s1 + ld.sum(), s2 + yy.sum(), s3 + tr.sum()), None

    dt = Lu.dtype
    init = (jnp.zeros((m, m), dt), jnp.zeros((m,), dt), jnp.zeros((), dt), jnp.zeros((), dt), jnp.zeros((), dt))
    chunks = _chunked(X, tau, chunk)
    (A, c, s1, s2, s3), _ = jax.lax.scan(jax.checkpoint(body), init, chunks)
    if cfg.gravity_constraints:
        # the virtual observations [G(0), ∇G(0)] = 0 with noise `jitter`: they are the last
        # n_virtual inducing variables, so K_vu = the last rows of K_uu and Q_vv = K_vv exactly
        nv = cfg.n_virtual
        Vv = Lu[-nv:, :].T / jnp.sqrt(jitter)  # L_u⁻¹ K_uv = L_uᵀ[:, -nv:]
        A = A + Vv @ Vv.T
        s1 = s1 + nv * jnp.log(jitter)
    return 0.5 * (A + A.T), c, s1, s2, s3


def _kuu_chol(hp, cfg, Z, jitter):
    Kuu = inducing_gram(hp, cfg, Z)
    m = Kuu.shape[0]
    # relative jitter: K_uu mixes inertia (kg m²) and torque (Nm) scales
    scale = jnp.mean(jnp.diag(Kuu))
    return jnp.linalg.cholesky(Kuu + (jitter + 1e-10 * scale) * jnp.eye(m, dtype=Kuu.dtype))


def sparse_objective(hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation="vfe", chunk=CHUNK):
    """Negative VFE evidence lower bound or negative FITC log-likelihood per observation (pure,
    differentiable in the hyperparameters ``hp`` and the inducing inputs ``Z``)."""
    Lu = _kuu_chol(hp, cfg, Z, jitter)
    A, c, logdet_lam, yy, tr = _statistics(hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation, Lu, chunk)
    m = A.shape[0]
    LB = jnp.linalg.cholesky(jnp.eye(m, dtype=A.dtype) + A)
    cb = jax.scipy.linalg.solve_triangular(LB, c, lower=True)
    n_obs = X[0].shape[0] * cfg.n_dof + cfg.n_virtual
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diag(LB))) + logdet_lam
    nll = 0.5 * (yy - cb @ cb) + 0.5 * logdet + 0.5 * n_obs * jnp.log(2 * jnp.pi)
    if approximation == "vfe":
        nll = nll + 0.5 * tr
    return nll / n_obs


_objective_jit = eqx.filter_jit(sparse_objective)


# ----------------------------------------------------------------------------- the model
class SparseLagrangianGP(LagrangianGP):
    r"""A sparse L-GP posterior (see the module doc). Same interface as
    :class:`~lagrangian_gp.LagrangianGP`; the training samples are kept (for saving and
    re-conditioning) but predictions use only the inducing variables.

    Not available for the sparse model: the exact-posterior error bounds of
    :mod:`lagrangian_gp.bounds` (they need the exact Gram matrix), which raise a clear error.
    """

    inducing: dict | None = None
    approximation: str = eqx.field(static=True, default="vfe")

    @property
    def n_inducing(self) -> int:
        """Number of inducing variables m (all blocks, virtual included)."""
        return int(self.alpha.shape[0])

    def _cross(self, F: K.Functional):
        return inducing_cross(self.hyperparameters, self.cfg, F, self.inducing)

    @property
    def _sums_over_data(self) -> bool:
        return False  # alpha weights the inducing variables: the means go through _cross

    def _torque_cross(self, q, dq, ddq):
        return inducing_torque_cross(self.hyperparameters, self.cfg, (q, dq, ddq), self.inducing)

    def with_data(self, q, dq, ddq, tau) -> "SparseLagrangianGP":
        """The same kernel, hyperparameters, prior, noise, inducing inputs and approximation
        conditioned on other data (no fitting)."""
        X = tuple(jnp.asarray(a) for a in (q, dq, ddq))
        return condition_sparse(self.hyperparameters, self.cfg, X, jnp.asarray(tau), self.inducing, prior=self.prior,
                                noise_tau=self.noise_tau, noise_ddq=self.noise_ddq, jitter=self.jitter,
                                approximation=self.approximation)


def condition_sparse(
    hyperparameters: dict,
    cfg: KernelConfig,
    X,
    tau,
    Z: dict,
    *,
    prior=None,
    noise_tau,
    noise_ddq,
    jitter: float,
    approximation: str = "vfe",
    meta: dict | None = None,
    chunk: int = CHUNK,
) -> SparseLagrangianGP:
    """Condition the sparse L-GP on all samples ``X, tau`` with inducing inputs ``Z`` (no
    hyperparameter fitting). Raises ``ValueError`` with what to change when K_uu or the
    per-sample noise is not positive definite."""
    if approximation not in APPROXIMATIONS:
        raise ValueError(f"approximation must be one of {APPROXIMATIONS}, got {approximation!r}.")
    hp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hyperparameters.items()}
    Zj = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in Z.items()}
    alpha, R = _posterior_jit(hp, cfg, prior, Zj, X, tau, noise_tau, noise_ddq, jitter, approximation, chunk)
    if not (bool(jnp.all(jnp.isfinite(alpha))) and bool(jnp.all(jnp.isfinite(R)))):
        raise ValueError(
            f"the sparse L-GP could not be conditioned ({n_inducing_variables(cfg, Zj)} inducing variables): "
            "K_uu or a per-sample noise block is not positive definite. Increase `jitter` (e.g. x100), "
            "use fewer inducing inputs, or increase the torque noise."
        )
    q, dq, ddq = X
    return SparseLagrangianGP(
        cfg=cfg, hyperparameters=hp, prior=prior, q=q, dq=dq, ddq=ddq, tau=tau, noise_tau=noise_tau,
        noise_ddq=noise_ddq, jitter=float(jitter), alpha=alpha, chol_inv=R.T,
        meta=json.dumps(meta or {}, sort_keys=True), inducing=Zj, approximation=approximation,
    )


def _posterior(hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation, chunk):
    Lu = _kuu_chol(hp, cfg, Z, jitter)
    A, c, *_ = _statistics(hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation, Lu, chunk)
    a, U = jnp.linalg.eigh(A)
    a = jnp.maximum(a, 0.0)
    ut = jax.scipy.linalg.solve_triangular(Lu.T, U, lower=False)  # L_u^{-T} U
    alpha = ut @ ((U.T @ c) / (1.0 + a))
    R = ut * jnp.sqrt(a / (1.0 + a))[None, :]
    return alpha, R


_posterior_jit = eqx.filter_jit(_posterior)


# ----------------------------------------------------------------------------- fitting
def _check_inducing(Z: dict, cfg: KernelConfig) -> dict:
    active = _active_blocks(cfg)
    out = {}
    for name, v in Z.items():
        if name not in active:
            raise ValueError(f"inducing block {name!r} is not part of this kernel; its blocks are {list(active)}.")
        v = np.asarray(v, dtype=np.float64)
        dim = 2 * cfg.n_dof if _ROWS[name] == "[q, dq]" else cfg.n_dof
        if v.ndim != 2 or v.shape[1] != dim or v.shape[0] < 1:
            raise ValueError(
                f"inducing inputs of block {name!r} must have shape (M, {dim}) with M >= 1 "
                f"({_ROWS[name]} per row), got {v.shape}."
            )
        if not np.all(np.isfinite(v)):
            raise ValueError(f"inducing inputs of block {name!r} contain NaN or inf.")
        out[name] = v
    if not out:
        raise ValueError("give at least one inducing block.")
    return out


def fit_sparse(
    q,
    dq,
    ddq,
    tau,
    *,
    inducing=20,
    approximation: str = "vfe",
    hyperparameters=None,
    prior=None,
    noise_tau=0.1,
    noise_ddq=0.1,
    kernel: KernelConfig | None = None,
    kinetic_prior_scale: float | None = 0.01,
    optimize: bool | None = None,
    max_iter: int = 50,
    objective_samples: int = 2000,
    jitter: float = 1e-8,
    progress: bool = False,
    chunk: int = CHUNK,
    **kernel_options,
) -> SparseLagrangianGP:
    r"""Fit a sparse L-GP to *all* the torque samples (e.g. a whole 1 kHz log).

    Args:
        q, dq, ddq, tau: training data (D, n_dof), SI units.
        inducing: the inducing inputs: a number M (:meth:`InducingSizes.from_total`, placed by
            :func:`select_inducing`), an :class:`InducingSizes` or its text ``"K,P,F,A"``
            (:meth:`InducingSizes.parse`), or a dict ``{block: array}``
            of explicit inputs (kinetic/additive rows ``[q, dq]``, potential ``q``, friction ``dq``).
        approximation: ``"vfe"`` (default; Titsias' variational posterior and bound) or ``"fitc"``.
        hyperparameters: a fitted exact :class:`~lagrangian_gp.LagrangianGP` (its kernel,
            hyperparameters, prior, noise and jitter are reused - the recommended route:
            hyperparameters from a D ≈ 100 exact fit, the posterior from every sample), a dict
            of initial hyperparameters, or ``None`` for the defaults of
            :func:`~lagrangian_gp.kernels.param_specs`.
        prior, noise_tau, noise_ddq, kernel, kinetic_prior_scale, jitter, ``**kernel_options``:
            as in :func:`lagrangian_gp.fit` (ignored when ``hyperparameters`` is a fitted model).
        optimize: minimise the sparse objective (negative ELBO / FITC likelihood) over the
            hyperparameters with L-BFGS before conditioning; default: only when
            ``hyperparameters`` is not a fitted model. The inducing inputs stay at the rule's
            places for the initial hyperparameters.
        max_iter: L-BFGS iterations.
        objective_samples: the objective is evaluated on at most this many equidistant samples
            (its cost is linear in them); the posterior always uses all samples.
        progress: print progress to stderr.
        chunk: samples per accumulation step (memory O(chunk·n·m)).

    Returns:
        :class:`SparseLagrangianGP`; ``model.info`` records the approximation, the inducing
        sizes, the objective and the timings.
    """
    q, dq, ddq, tau = as_data(q, dq, ddq, tau)
    D, n = q.shape
    if approximation not in APPROXIMATIONS:
        raise ValueError(f"approximation must be one of {APPROXIMATIONS}, got {approximation!r}.")
    t0 = time.perf_counter()
    if isinstance(hyperparameters, LagrangianGP):
        src = hyperparameters
        if src.n_dof != n:
            raise ValueError(f"the model given as hyperparameters has {src.n_dof} joints but the data have {n}.")
        cfg, hp, prior = src.cfg, dict(src.hyperparameters), src.prior
        Sig_tau, Sig_ddq, jitter = src.noise_tau, src.noise_ddq, src.jitter
        optimize = False if optimize is None else optimize
    else:
        cfg = kernel or KernelConfig(n_dof=n, **kernel_options)
        if cfg.n_dof != n:
            raise ValueError(f"kernel.n_dof={cfg.n_dof} but the data have {n} joints.")
        if prior is not None and getattr(prior, "n_dof", n) != n:
            raise ValueError(f"prior has n_dof={prior.n_dof} but the data have {n} joints.")
        _, hp = initial_hyperparameters(cfg, hyperparameters, prior=prior, q=q, kinetic_prior_scale=kinetic_prior_scale)
        Sig_tau = jnp.asarray(as_noise("noise_tau", noise_tau, n))
        Sig_ddq = jnp.asarray(as_noise("noise_ddq", noise_ddq, n))
        optimize = True if optimize is None else optimize
    if not (np.isfinite(jitter) and jitter > 0):
        raise ValueError(f"jitter must be a finite number > 0 for the sparse L-GP, got {jitter!r}.")
    if isinstance(inducing, dict):
        Z = _check_inducing(inducing, cfg)
    else:
        sz = InducingSizes.parse(inducing)
        Z = select_inducing(hp, cfg, q, dq, sz)
    sizes = {k: int(v.shape[0]) for k, v in Z.items()}
    Zj = {k: jnp.asarray(v) for k, v in Z.items()}
    hp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hp.items()}
    X = (jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq))
    tau_j = jnp.asarray(tau)
    meta = {"method": "sparse", "approximation": approximation, "n_data": int(D), "inducing_sizes": sizes,
            "n_inducing": n_inducing_variables(cfg, Zj)}
    if optimize:
        specs = tuple(K.param_specs(cfg))
        sub = np.unique(np.linspace(0, D - 1, min(D, int(objective_samples))).round().astype(int))
        Xs = tuple(a[sub] for a in X)
        args = (cfg, specs, prior, Zj, Xs, tau_j[sub], Sig_tau, Sig_ddq, float(jitter), approximation, chunk)
        u0 = np.asarray(pack(hp, specs))
        res = _lbfgs(lambda u: _sparse_vg(u, *args), u0, max_iter, progress, label="sparse")
        hp = unpack(jnp.asarray(res.x), specs)
        meta.update(objective=float(res.fun), n_iter=int(res.nit), converged=bool(res.success), objective_samples=int(len(sub)),
                    optimise_seconds=round(time.perf_counter() - t0, 3))
    if progress:
        print(f"  [lgp fit sparse] conditioning on {D} samples with {meta['n_inducing']} inducing variables",
              file=sys.stderr, flush=True)
    t1 = time.perf_counter()
    model = condition_sparse(hp, cfg, X, tau_j, Zj, prior=prior, noise_tau=Sig_tau, noise_ddq=Sig_ddq, jitter=jitter,
                             approximation=approximation, meta=meta, chunk=chunk)
    jax.block_until_ready(model.alpha)
    info = dict(meta, condition_seconds=round(time.perf_counter() - t1, 3), fit_seconds=round(time.perf_counter() - t0, 3))
    return dataclasses.replace(model, meta=json.dumps(info, sort_keys=True))


def _unconstrained_objective(u, cfg, specs, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation, chunk):
    hp = unpack(u, specs)
    return sparse_objective(hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation, chunk)


_sparse_vg = eqx.filter_jit(jax.value_and_grad(_unconstrained_objective))
