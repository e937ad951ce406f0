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
  against the generalised momentum :math:`\partial T/\partial\dot q` (n values per point):
  the energy is both cheaper and, per variable, more informative (``docs/benchmarks.md``).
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
(:func:`lagrangian_gp.posterior.noise.noise_blocks`: Σ_τ plus the propagated acceleration noise).

Posterior (whitened, :math:`K_{uu} = L_u L_u^\top`, :math:`A = L_u^{-1} K_{uf}\Lambda^{-1}K_{fu}L_u^{-\top} = U\,\mathrm{diag}(a)\,U^\top`):
mean weights :math:`w = L_u^{-\top}U\mathrm{diag}(1/(1+a))U^\top L_u^{-1} K_{uf}\Lambda^{-1}y` and the
covariance reduction :math:`K_{Fu}(K_{uu}^{-1} - \Sigma^{-1})K_{uF} = \|K_{Fu} R\|^2` with
:math:`R = L_u^{-\top}U\mathrm{diag}(\sqrt{a/(1+a)})` - the same two arrays (``alpha``,
``chol_inv``) the exact model stores, so every method of :class:`~lagrangian_gp.LagrangianGP`
works unchanged. The data enter only through sums over samples, accumulated in chunks: memory is
O(m² + chunk·n·m), time O(D·n·m²) for m inducing variables.

Devices: the per-chunk terms of these sums are independent. With more than one JAX device
(``jax.devices()``, or the ``devices=`` given) the chunks are sharded along a 1-D
:class:`jax.sharding.Mesh` (axis :data:`DATA_AXIS`) with :func:`jax.shard_map`: each device
scans its chunks and one all-reduce adds the per-device sums (A, c and the objective's
scalars); everything of size O(m²) after it is replicated. On one device the unsharded scan
runs. The sums are the same up to the order of floating-point additions. Across hosts the
intended launch is ``jax.distributed.initialize()`` in every process and the same call on the
same data there (``jax.devices()`` then spans all processes' devices); that has not been run.
"""

from __future__ import annotations

import dataclasses
import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ModelFileError, NumericalError, OptionError
from ..kernels import (
    Functional,
    KernelConfig,
    LagrangianKernel,
    additive_functional,
    cross_covariance,
    friction_functional,
    gravity_functional,
    kinetic_energy_functional,
    torque_functional,
    virtual_functional,
    virtual_torque_cross,
)
from ..options import Approximation, inducing_spec
from ..records import ModelRecord
from ..robots.base import AbstractRobot
from .base import AbstractPosterior, ClosedFormWeights, posterior_record, read_noise_model, read_posterior_record, record_version
from .noise import AbstractNoise, given_noise, prior_torque, recorded_noise

__all__ = [
    "block_order",
    "SparseLagrangianGP",
    "InducingSizes",
    "select_inducing",
    "inducing_cross",
    "inducing_torque_cross",
    "inducing_gram",
    "sparse_objective",
    "condition_sparse",
    "check_inducing",
    "n_inducing_variables",
    "APPROXIMATIONS",
    "DATA_AXIS",
    "data_devices",
]

APPROXIMATIONS = Approximation.values()
CHUNK = 256  # data samples per accumulation step


# ----------------------------------------------------------------------------- inducing blocks
def _kinetic_f(z):
    n = z.shape[-1] // 2
    qz, dqz = z[:n], z[n:]
    return kinetic_energy_functional(qz, dqz)


def _additive_f(z):
    n = z.shape[-1] // 2
    return additive_functional(z[:n], z[n:])


# block -> the functional at one inducing input (potential: ∂V/∂q(q_z); friction: τ_f(dq_z))
_BLOCKS = {"kinetic": _kinetic_f, "potential": gravity_functional, "friction": friction_functional, "additive": _additive_f}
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


def block_order(Z: dict) -> list:
    """``[(block, inputs), ...]`` of the inducing inputs ``Z`` in the order of the inducing
    variables: the blocks' names sorted. That is the order in which JAX flattens (and rebuilds)
    a dict inside ``jit``, so a model evaluated eagerly, inside ``jit`` with the model as an
    argument, or with the model closed over as constants (a streaming step, an exported step)
    orders its inducing variables alike."""
    return [(name, Z[name]) for name in sorted(Z)]


def inducing_cross(hp, cfg: KernelConfig, F: Functional, Z: dict):
    """cov(F, u) for the inducing variables at inputs ``Z`` (dict block -> (M_b, dim_b)), (F.size, m).

    Column order: the blocks in :func:`block_order` (sample-major inside a block), then the
    virtual observations G(0), ∇G(0) when the kernel has them.
    """
    cols = []
    for name, pts in block_order(Z):
        sel = _block_columns(cfg, name)
        blk = jax.vmap(lambda z: cross_covariance(hp, cfg, F, _BLOCKS[name](z))[:, sel])(pts)  # (M, F, s)
        cols.append(jnp.transpose(blk, (1, 0, 2)).reshape(F.size, -1))
    if cfg.gravity_constraints:
        cols.append(cross_covariance(hp, cfg, F, virtual_functional(cfg.n_dof, hp["kin_chol"].dtype)))
    return jnp.concatenate(cols, axis=1)


def inducing_torque_cross(hp, cfg: KernelConfig, x, Z: dict):
    """cov(τ(x), u), (n, m): :func:`inducing_cross` of the torque functional with the blocks in
    closed form (:meth:`~lagrangian_gp.kernels.LagrangianKernel.energy_cross`,
    :meth:`~lagrangian_gp.kernels.LagrangianKernel.potential_block`; friction and additive
    kernels are not differentiated) - the hot path of prediction, observers and the sparse
    statistics; tested against :func:`inducing_cross`."""
    if not cfg.closed_forms:
        return inducing_cross(hp, cfg, torque_functional(*x), Z)
    q, dq, _ = x
    n = cfg.n_dof
    kernel = LagrangianKernel.from_hyperparameters(hp, cfg)
    cols = []
    for name, pts in block_order(Z):
        sel = _block_columns(cfg, name)
        if name == "kinetic":
            cols.append(kernel.energy_cross(x, pts[:, :n], pts[:, n:]))
            continue
        if name == "potential":
            blk = kernel.potential_block(q, pts)  # (M, n, n)
        elif name == "friction":
            blk = jax.vmap(lambda dqz: kernel.friction.evaluate(dq, dqz))(pts)
        else:
            blk = jax.vmap(lambda z: kernel.additive.evaluate((q, dq), (z[:n], z[n:])))(pts)
        blk = blk[..., sel]
        cols.append(jnp.transpose(blk, (1, 0, 2)).reshape(n, -1))
    if cfg.gravity_constraints:
        cols.append(virtual_torque_cross(hp, cfg, x))
    return jnp.concatenate(cols, axis=1)


def inducing_gram(hp, cfg: KernelConfig, Z: dict):
    """K_uu, (m, m), symmetric; same ordering as :func:`inducing_cross`."""
    rows = []
    for name, pts in block_order(Z):
        sel = _block_columns(cfg, name)
        blk = jax.vmap(lambda z: inducing_cross(hp, cfg, _BLOCKS[name](z), Z)[sel])(pts)  # (M, s, m)
        rows.append(blk.reshape(-1, blk.shape[-1]))
    if cfg.gravity_constraints:
        rows.append(inducing_cross(hp, cfg, virtual_functional(cfg.n_dof, hp["kin_chol"].dtype), Z))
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
    def from_total(cls, M: int) -> "InducingSizes":
        """M inducing *inputs* for the kinetic, potential and additive blocks each and ⌈M/2⌉ for
        friction (one-dimensional per joint). With M = 20 on a 7-joint arm with Coulomb friction
        and 3 periodic joints: m = 20 + 140 + 70 + 60 + 8 = 298 inducing variables."""
        M = int(M)
        if M < 1:
            raise OptionError(f"the number of inducing inputs must be >= 1, got {M}.")
        return cls(kinetic=M, potential=M, friction=max(1, math.ceil(M / 2)), additive=M)

    @classmethod
    def parse(cls, spec) -> "InducingSizes":
        """An :class:`InducingSizes` from ``M`` (an int or ``"20"``: :meth:`from_total`) or
        ``"K,P,F,A"`` (kinetic, potential, friction, additive inputs, e.g. ``"20,5,5,5"``: 113
        inducing variables on the same arm instead of 298)."""
        if isinstance(spec, InducingSizes):
            return spec
        vals = inducing_spec(spec)
        return cls.from_total(vals[0]) if len(vals) == 1 else cls(*vals)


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
DATA_AXIS = "data"  # the mesh axis the data chunks are sharded along


def data_devices(devices=None) -> tuple:
    """The devices the data sums are spread over: ``devices`` (a sequence of ``jax.Device``) or,
    when ``None``, every device of JAX's default backend (``jax.devices()``: with
    ``jax.distributed`` initialised, the devices of all processes)."""
    try:
        devs = tuple(jax.devices() if devices is None else devices)
    except TypeError:
        devs = ()
    if not devs or not all(isinstance(d, jax.Device) for d in devs) or len(set(devs)) != len(devs):
        raise OptionError(f"devices must be a non-empty sequence of distinct jax.Device (e.g. jax.devices()[:1]), got {devices!r}.")
    return devs


def _chunked(X, tau, chunk, multiple=1):
    """Pad the samples (repeating the last, weight 0) to a multiple of ``chunk·multiple`` and
    reshape them into (chunks, chunk, ·) with a 0/1 weight per sample."""
    q, dq, ddq = X
    D = q.shape[0]
    pad = (-D) % (chunk * multiple)
    w = jnp.concatenate([jnp.ones((D,)), jnp.zeros((pad,))])
    P = lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]).reshape((D + pad) // chunk, chunk, -1)  # noqa: E731
    return P(q), P(dq), P(ddq), P(tau), w.reshape(-1, chunk)


def _chunk_sums(params, cfg, approximation, chunks):
    """The sums of :func:`_statistics` over ``chunks`` (a scan, one chunk per step):
    (Σ V_d V_dᵀ, Σ V_d Λ̃_d^{-1/2} y_d, Σ log|Λ̃_d|, Σ y_dᵀΛ̃_d⁻¹y_d, Σ tr(Λ_d⁻¹(K_dd − Q_dd)))."""
    hp, Z, Lu, prior, noise = params
    m = Lu.shape[0]

    kernel = LagrangianKernel.from_hyperparameters(hp, cfg)

    def per_sample(q, dq, ddq, t, w):
        Kdu = inducing_torque_cross(hp, cfg, (q, dq, ddq), Z)  # (n, m)
        V = jax.scipy.linalg.solve_triangular(Lu, Kdu.T, lower=True)  # (m, n)
        Lam = noise.blocks(kernel, prior, q[None], dq[None], ddq[None])[0]
        y = t - prior_torque(prior, q, dq, ddq)
        Kdd = kernel.torque_block((q, dq, ddq), (q, dq, ddq))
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
    sums, _ = jax.lax.scan(jax.checkpoint(body), init, chunks)
    return sums


def _sharded_chunk_sums(params, cfg, approximation, chunks, devices):
    """:func:`_chunk_sums` with the chunks sharded along a 1-D mesh over ``devices``: each device
    scans its own chunks, one ``psum`` (all-reduce) adds the per-device sums. The chunk count
    must be a multiple of ``len(devices)``. ``check_vma=False``: the priors' own scans (e.g. the
    rigid-body recursion) start from device-invariant constants; the sums' gradients are checked
    against the unsharded ones (tests/test_sparse_devices.py)."""
    mesh = jax.sharding.Mesh(np.asarray(devices, dtype=object), (DATA_AXIS,))
    dyn, static = eqx.partition(params, eqx.is_array)

    def local(dyn, chunks):
        sums = _chunk_sums(eqx.combine(dyn, static), cfg, approximation, chunks)
        return jax.tree.map(lambda x: jax.lax.psum(x, DATA_AXIS), sums)

    P = jax.sharding.PartitionSpec
    return jax.shard_map(local, mesh=mesh, in_specs=(P(), P(DATA_AXIS)), out_specs=P(), check_vma=False)(dyn, chunks)


def _statistics(hp, cfg, prior, Z, X, tau, noise: AbstractNoise, jitter, approximation, Lu, chunk, devices=None):
    """Whitened sums over all samples: A = Σ V_d V_dᵀ, c = Σ V_d Λ̃_d^{-1/2} y_d and the
    scalars of the objective (Σ log|Λ̃_d|, Σ y_dᵀΛ̃_d⁻¹y_d, Σ tr(Λ_d⁻¹(K_dd − Q_dd))), where
    V_d = L_u⁻¹ K_ud Λ̃_d^{-1/2} and Λ̃_d = Λ_d (VFE) or Λ_d + K_dd − Q_dd (FITC).

    The per-chunk terms are independent: with more than one of ``devices`` (default: all,
    :func:`data_devices`) the chunks are sharded across them (:func:`_sharded_chunk_sums`);
    with one, the same scan runs unsharded."""
    devs = data_devices(devices)
    params = (hp, Z, Lu, prior, noise)
    chunks = _chunked(X, tau, chunk, len(devs))
    if len(devs) == 1:
        A, c, s1, s2, s3 = _chunk_sums(params, cfg, approximation, chunks)
    else:
        A, c, s1, s2, s3 = _sharded_chunk_sums(params, cfg, approximation, chunks, devs)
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


def sparse_objective(hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation="vfe", chunk=CHUNK, devices=None,
                     noise: AbstractNoise | None = None):
    """Negative VFE evidence lower bound or negative FITC log-likelihood per observation (pure,
    differentiable in the hyperparameters ``hp`` and the inducing inputs ``Z``). The sums over
    the data are spread over ``devices`` (default all; :func:`_statistics`). ``noise``: a noise
    model in place of the white ``noise_tau`` / ``noise_ddq`` (which are then ignored)."""
    noise = given_noise(noise, noise_tau, noise_ddq)
    Lu = _kuu_chol(hp, cfg, Z, jitter)
    A, c, logdet_lam, yy, tr = _statistics(hp, cfg, prior, Z, X, tau, noise, jitter, approximation, Lu, chunk, devices)
    m = A.shape[0]
    LB = jnp.linalg.cholesky(jnp.eye(m, dtype=A.dtype) + A)
    cb = jax.scipy.linalg.solve_triangular(LB, c, lower=True)
    n_obs = X[0].shape[0] * cfg.n_dof + cfg.n_virtual
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diag(LB))) + logdet_lam
    nll = 0.5 * (yy - cb @ cb) + 0.5 * logdet + 0.5 * n_obs * jnp.log(2 * jnp.pi)
    if approximation == "vfe":
        nll = nll + 0.5 * tr
    return nll / n_obs



# ----------------------------------------------------------------------------- the model
class SparseLagrangianGP(AbstractPosterior):
    r"""A sparse L-GP posterior (see the module doc). Interface:
    :class:`~lagrangian_gp.posterior.base.AbstractPosterior`; the training samples are kept (for
    saving and re-conditioning) but predictions use only the inducing variables.

    Not available for the sparse model: the exact-posterior error bounds of
    :mod:`lagrangian_gp.bounds` (they need the exact Gram matrix), which raise a clear error.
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
    """Weights of the inducing variables, (m,)."""
    chol_inv: jax.Array
    """Rᵀ of the whitened covariance reduction (module doc), (m, m)."""
    inducing: dict
    """Inducing inputs per block, ``{block: (M_b, dim_b)}`` (:func:`select_inducing`)."""
    meta: str = eqx.field(static=True)
    approximation: str = eqx.field(static=True, default="vfe")
    noise_model: AbstractNoise | None = None
    """The prior's noise model when it is not white (``None``: white ``noise_tau``, ``noise_ddq``)."""

    @property
    def n_inducing(self) -> int:
        """Number of inducing variables m (all blocks, virtual included)."""
        return int(self.alpha.shape[0])

    def observation_cross(self, F: Functional):
        return inducing_cross(self.hyperparameters, self.cfg, F, self.inducing)

    def torque_observation_cross(self, q, dq, ddq):
        return inducing_torque_cross(self.hyperparameters, self.cfg, (q, dq, ddq), self.inducing)

    def whiten(self, C):
        return C @ self.chol_inv.T

    @property
    def closed_form_weights(self) -> ClosedFormWeights | None:
        return None  # alpha weights the inducing variables: the means go through observation_cross

    def with_data(self, q, dq, ddq, tau) -> "SparseLagrangianGP":
        """The same kernel, hyperparameters, prior, noise, inducing inputs and approximation
        conditioned on other data (no fitting)."""
        X = tuple(jnp.asarray(a) for a in (q, dq, ddq))
        return condition_sparse(self.hyperparameters, self.cfg, X, jnp.asarray(tau), self.inducing, prior=self.prior,
                                noise_tau=self.noise_tau, noise_ddq=self.noise_ddq, jitter=self.jitter,
                                approximation=self.approximation, noise=self.noise_model)

    def to_record(self) -> ModelRecord:
        header, arrays = posterior_record(self)
        # the posterior arrays are stored too: re-conditioning on a whole log costs seconds
        header["approximation"] = self.approximation
        header["inducing_blocks"] = list(self.inducing)
        arrays.update({f"inducing_{k}": np.asarray(v) for k, v in self.inducing.items()})
        arrays.update(alpha=np.asarray(self.alpha), chol_inv=np.asarray(self.chol_inv))
        return ModelRecord(kind="SparseLagrangianGP", header=header, arrays=arrays, version=record_version(header))

    @classmethod
    def from_record(cls, record: ModelRecord) -> "SparseLagrangianGP":
        """Rebuild a saved sparse model from its stored posterior arrays (no re-conditioning)."""
        cfg, hp, prior, X, tau, noise_tau, noise_ddq, jitter, meta = read_posterior_record(record)
        approximation = record.field("approximation", str)
        if approximation not in APPROXIMATIONS:
            raise ModelFileError(f"{record.source}: unknown approximation {approximation!r}; expected one of {APPROXIMATIONS}.")
        blocks = record.field("inducing_blocks", list)
        try:
            Z = check_inducing({k: record.array(f"inducing_{k}", ndim=2) for k in blocks}, cfg)
        except (ModelFileError, OptionError) as exc:
            raise ModelFileError(f"{record.source}: bad inducing inputs: {exc}") from None
        m = n_inducing_variables(cfg, Z)
        alpha = record.array("alpha", shape=(m,))
        chol_inv = record.array("chol_inv", shape=(m, m))
        return cls(cfg=cfg, hyperparameters=hp, prior=prior, q=X[0], dq=X[1], ddq=X[2], tau=tau, noise_tau=noise_tau,
                   noise_ddq=noise_ddq, jitter=jitter, alpha=jnp.asarray(alpha), chol_inv=jnp.asarray(chol_inv),
                   meta=json.dumps(meta, sort_keys=True), inducing={k: jnp.asarray(v) for k, v in Z.items()},
                   approximation=approximation, noise_model=read_noise_model(record, cfg.n_dof))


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
    devices=None,
    noise: AbstractNoise | None = None,
) -> SparseLagrangianGP:
    """Condition the sparse L-GP on all samples ``X, tau`` with inducing inputs ``Z`` (no
    hyperparameter fitting); the sums over the samples are sharded across ``devices`` (a
    sequence of ``jax.Device``; default every device, :func:`data_devices`). ``noise``: a noise
    model for the per-sample blocks in place of the white ``noise_tau`` / ``noise_ddq`` (its
    white floor replaces them; the model records both). Raises :class:`~lagrangian_gp.errors.NumericalError` with what to change when K_uu or the
    per-sample noise is not positive definite."""
    if approximation not in APPROXIMATIONS:
        raise OptionError(f"approximation must be one of {APPROXIMATIONS}, got {approximation!r}.")
    hp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hyperparameters.items()}
    Zj = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in Z.items()}
    devs = data_devices(devices)
    noise = given_noise(noise, noise_tau, noise_ddq)
    alpha, R = _posterior_jit(hp, cfg, prior, Zj, X, tau, noise, jitter, approximation, chunk, devs)
    if not (bool(jnp.all(jnp.isfinite(alpha))) and bool(jnp.all(jnp.isfinite(R)))):
        raise NumericalError(
            f"the sparse L-GP could not be conditioned ({n_inducing_variables(cfg, Zj)} inducing variables): "
            "K_uu or a per-sample noise block is not positive definite. Increase `jitter` (e.g. x100), "
            "use fewer inducing inputs, or increase the torque noise."
        )
    q, dq, ddq = X
    return SparseLagrangianGP(
        cfg=cfg, hyperparameters=hp, prior=prior, q=q, dq=dq, ddq=ddq, tau=tau, noise_tau=noise.tau,
        noise_ddq=noise.ddq, jitter=float(jitter), alpha=alpha, chol_inv=R.T,
        meta=json.dumps(meta or {}, sort_keys=True), inducing=Zj, approximation=approximation,
        noise_model=recorded_noise(noise),
    )


def _posterior(hp, cfg, prior, Z, X, tau, noise, jitter, approximation, chunk, devices=None):
    Lu = _kuu_chol(hp, cfg, Z, jitter)
    A, c, *_ = _statistics(hp, cfg, prior, Z, X, tau, noise, jitter, approximation, Lu, chunk, devices)
    a, U = jnp.linalg.eigh(A)
    a = jnp.maximum(a, 0.0)
    ut = jax.scipy.linalg.solve_triangular(Lu.T, U, lower=False)  # L_u^{-T} U
    alpha = ut @ ((U.T @ c) / (1.0 + a))
    R = ut * jnp.sqrt(a / (1.0 + a))[None, :]
    return alpha, R


_posterior_jit = eqx.filter_jit(_posterior)


def check_inducing(Z: dict, cfg: KernelConfig) -> dict:
    """Explicit inducing inputs ``{block: array}``, checked against the kernel's blocks and shapes."""
    active = _active_blocks(cfg)
    out = {}
    for name, v in Z.items():
        if name not in active:
            raise OptionError(f"inducing block {name!r} is not part of this kernel; its blocks are {list(active)}.")
        v = np.asarray(v, dtype=np.float64)
        dim = 2 * cfg.n_dof if _ROWS[name] == "[q, dq]" else cfg.n_dof
        if v.ndim != 2 or v.shape[1] != dim or v.shape[0] < 1:
            raise OptionError(
                f"inducing inputs of block {name!r} must have shape (M, {dim}) with M >= 1 "
                f"({_ROWS[name]} per row), got {v.shape}."
            )
        if not np.all(np.isfinite(v)):
            raise OptionError(f"inducing inputs of block {name!r} contain NaN or inf.")
        out[name] = v
    if not out:
        raise OptionError("give at least one inducing block.")
    return out
