# SPDX-License-Identifier: MIT
r"""Deep Lagrangian Networks (DeLaN; Lutter, Ritter and Peters, ICLR 2019): a neural network
peer of the L-GP with the same structure, written for this package in equinox and trained with
optax (the ``delan`` extra).

The robot is a Lagrangian system whose energies are neural networks of q:

* kinetic energy T = ½ q̇ᵀ M(q) q̇ with M(q) = m (L(q) L(q)ᵀ + ε I): L lower triangular with a
  positive diagonal (softplus plus ε), so M ≻ 0 at every q by construction;
* potential energy V(q) = v · V_net(q) (gravity and elasticity, ĝ = ∂V/∂q);
* friction τ_f = d ⊙ q̇ + c ⊙ tanh(s q̇) with d, c ≥ 0 (softplus): dissipative, q̇ᵀτ_f ≥ 0.

One multilayer perceptron of the normalised q (``depth`` hidden layers of ``width`` units,
softplus activations: smooth, so the second derivatives of T exist) outputs the n + n(n−1)/2
entries of L and V_net. The
torque is the Euler-Lagrange operator of T − V plus τ_f (:class:`~lagrangian_gp.robots.AbstractRobot`:
M, C, g and the observers' terms come from the energies by autodiff).

The scales are rules of the data: q is normalised by its mean and standard deviation, m by
RMS(τ)/RMS(q̈) and v by RMS(τ) times the mean standard deviation of q (an energy), and the loss
is the torque error in units of each joint's torque standard deviation. Training: Adam on
minibatches of every training row outside two of ten contiguous time blocks, which are held out;
each epoch is scored on them and the parameters of the best held-out epoch are kept (early
stopping after ``patience`` epochs without improvement). ``model.info`` reports the epochs.
"""

from __future__ import annotations

import json
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_data
from ..errors import ModelFileError, OptionError
from ..protocol import AbstractTorqueModel, Gaussian, QueryMethod, jitted_core, query
from ..records import ModelRecord
from ..robots.base import AbstractRobot

__all__ = ["DeLaN", "DeLaNRobot", "fit_delan"]

COULOMB_SHARPNESS = 100.0
"""s [s/rad] of the smooth sign tanh(s q̇), as the package's parametric and GP friction."""
EPS = 1e-3
"""ε: the smallest diagonal entry of L and the floor ε I of M/m."""
HELD_BLOCKS, BLOCKS = (2, 7), 10
"""0-based: blocks 3 and 8 of 10 contiguous time blocks of the training rows score the epochs."""


class DeLaNRobot(AbstractRobot):
    """The DeLaN energies and friction (module docstring), one sample."""

    weights: tuple
    biases: tuple
    viscous_raw: jax.Array
    coulomb_raw: jax.Array
    q_mean: jax.Array
    q_scale: jax.Array
    m_scale: jax.Array
    v_scale: jax.Array
    n_dof: int = eqx.field(static=True)

    def _outputs(self, q):
        h = (q - self.q_mean) / self.q_scale
        for W, b in zip(self.weights[:-1], self.biases[:-1]):
            h = jax.nn.softplus(W @ h + b)
        return self.weights[-1] @ h + self.biases[-1]

    def cholesky_factor(self, q):
        """L(q): lower triangular, positive diagonal."""
        n = self.n_dof
        o = self._outputs(q)
        diag = jax.nn.softplus(o[:n]) + EPS
        rows, cols = np.tril_indices(n, -1)
        L = jnp.zeros((n, n), dtype=o.dtype).at[rows, cols].set(o[n : n + len(rows)])
        return L + jnp.diag(diag)

    def kinetic_energy(self, q, dq):
        L = self.cholesky_factor(q)
        u = L.T @ dq
        return 0.5 * self.m_scale * (u @ u + EPS * dq @ dq)

    def potential_energy(self, q):
        return self.v_scale * self._outputs(q)[-1]

    def friction(self, dq):
        return jax.nn.softplus(self.viscous_raw) * dq + jax.nn.softplus(self.coulomb_raw) * jnp.tanh(COULOMB_SHARPNESS * dq)


class DeLaN(AbstractTorqueModel):
    """A fitted DeLaN (:func:`fit_delan`): torque predictions without a covariance, its mass
    matrix (positive definite by construction) and the observers' robot model."""

    robot: DeLaNRobot
    width: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)
    info_json: str = eqx.field(static=True, default="{}")

    has_covariance = False

    @property
    def kind(self) -> str:
        return "delan"

    @property
    def n_dof(self) -> int:
        return self.robot.n_dof

    @property
    def info(self) -> dict:
        """How it was trained: epochs run, the best epoch, its held-out RMS, the rows, seconds."""
        return json.loads(self.info_json)

    @QueryMethod
    def torque_mean(self, q, dq, ddq):
        """Predicted torque [Nm], (…, n)."""
        return query(self, "torque_mean", _TORQUE, q=q, dq=dq, ddq=ddq)

    def torque(self, q, dq, ddq) -> Gaussian:
        """Predicted torque as a :class:`~lagrangian_gp.Gaussian` with zero covariance."""
        mean = np.asarray(self.torque_mean(q, dq, ddq))
        return Gaussian(mean, np.zeros(mean.shape + (mean.shape[-1],)))

    @QueryMethod
    def mass_matrix(self, q):
        """M̂(q) [kg m²], (…, n, n)."""
        return query(self, "mass_matrix", _MASS, q=q)

    def observer_model(self):
        return self.robot

    def to_record(self) -> ModelRecord:
        leaves = jax.tree_util.tree_leaves(self.robot)
        return ModelRecord(kind="DeLaN", header={"n_dof": self.n_dof, "width": self.width, "depth": self.depth, "info": self.info,
                                                 "leaves": len(leaves)},
                           arrays={f"leaf_{i:03d}": np.asarray(a) for i, a in enumerate(leaves)})

    @classmethod
    def from_record(cls, record: ModelRecord) -> DeLaN:
        n, width, depth = (record.field(k, int) for k in ("n_dof", "width", "depth"))
        count = record.field("leaves", int)
        if min(n, width, depth) < 1:
            raise ModelFileError(f"{record.source}: a DeLaN needs n_dof, width and depth >= 1, got {n}, {width}, {depth}.")
        template = _robot(jax.random.PRNGKey(0), n, width, depth, *(np.ones(n) for _ in range(3)), 1.0, 1.0)
        shapes = [np.shape(a) for a in jax.tree_util.tree_leaves(template)]
        if count != len(shapes):
            raise ModelFileError(f"{record.source}: a DeLaN of depth {depth} has {len(shapes)} arrays, the header says {count}.")
        leaves = [jnp.asarray(record.array(f"leaf_{i:03d}", shape=s)) for i, s in enumerate(shapes)]
        robot = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), leaves)
        return cls(robot=robot, width=width, depth=depth, info_json=json.dumps(record.field("info", dict)))


_TORQUE = jitted_core(lambda m, q, dq, ddq: m.robot.torque(q, dq, ddq))
_MASS = jitted_core(lambda m, q: m.robot.mass_matrix(q))


def _robot(key, n, width, depth, q_mean, q_scale, viscous, m_scale, v_scale) -> DeLaNRobot:
    sizes = [n] + [width] * depth + [n + n * (n - 1) // 2 + 1]
    keys = jax.random.split(key, len(sizes) - 1)
    weights = tuple(jax.random.uniform(k, (b, a), jnp.float64, -1.0, 1.0) * np.sqrt(6.0 / (a + b))  # Glorot uniform
                    for k, a, b in zip(keys, sizes[:-1], sizes[1:]))
    biases = tuple(jnp.zeros(b, dtype=jnp.float64) for b in sizes[1:])
    raw = lambda x: jnp.log(jnp.expm1(jnp.maximum(jnp.asarray(x, dtype=jnp.float64), 1e-6)))  # noqa: E731 inverse softplus
    return DeLaNRobot(weights=weights, biases=biases, viscous_raw=raw(viscous), coulomb_raw=raw(0.1 * np.asarray(viscous)),
                      q_mean=jnp.asarray(q_mean, dtype=jnp.float64), q_scale=jnp.asarray(q_scale, dtype=jnp.float64),
                      m_scale=jnp.asarray(m_scale, dtype=jnp.float64), v_scale=jnp.asarray(v_scale, dtype=jnp.float64), n_dof=n)


def held_out_rows(T: int) -> np.ndarray:
    """Boolean mask of the rows that score the epochs: blocks 3 and 8 of 10 contiguous time blocks."""
    edges = np.linspace(0, T, BLOCKS + 1).round().astype(int)
    return np.isin(np.searchsorted(edges, np.arange(T), side="right") - 1, HELD_BLOCKS)


def fit_delan(q, dq, ddq, tau, *, width: int = 64, depth: int = 2, epochs: int = 2000, patience: int = 100, batch: int = 128,
              learning_rate: float = 1e-3, seed: int = 0, progress: bool = False) -> DeLaN:
    """Train a DeLaN on rows (T, n) of a log in time order (module docstring): Adam on the rows
    outside the held-out blocks, the parameters of the best held-out epoch kept. Needs ``optax``
    (``pip install lagrangian-gp[delan]``)."""
    try:
        import optax
    except ImportError as e:  # an optional dependency
        raise OptionError("fit_delan needs optax: pip install 'lagrangian-gp[delan]' (or pip install optax)") from e
    q, dq, ddq, tau = (np.asarray(a, dtype=np.float64) for a in as_data(q, dq, ddq, tau))
    T, n = q.shape
    if T < 2 * BLOCKS or min(epochs, patience, batch, width, depth) < 1 or not learning_rate > 0:
        raise OptionError(f"fit_delan needs at least {2 * BLOCKS} rows (got {T}); epochs, patience, batch, width and depth >= 1 "
                          f"and a positive learning rate (got {epochs}, {patience}, {batch}, {width}, {depth}, {learning_rate}).")
    model = _robot(jax.random.PRNGKey(seed), n, width, depth, *_scales(q, dq, ddq, tau))
    held = held_out_rows(T)
    fit_rows, val_rows = np.flatnonzero(~held), np.flatnonzero(held)
    X = tuple(jnp.asarray(a) for a in (q, dq, ddq, tau))
    w = jnp.asarray(1.0 / np.maximum(np.std(tau, axis=0), 1e-6))

    def loss(robot, rows):
        pred = jax.vmap(robot.torque)(*(a[rows] for a in X[:3]))
        return jnp.mean(((pred - X[3][rows]) * w[None]) ** 2)

    t0 = time.perf_counter()
    best, best_loss, best_epoch, ran, size = _train(model, loss, optax.adam(learning_rate), fit_rows, val_rows, epochs, patience,
                                                    batch, seed, progress)
    if not np.isfinite(best_loss):
        raise OptionError(f"fit_delan: the held-out loss was not finite from the first epoch (learning rate {learning_rate}); "
                          "lower the learning rate")
    pred = np.asarray(jax.vmap(best.torque)(*(a[jnp.asarray(val_rows)] for a in X[:3])))
    info = {"epochs_run": ran, "best_epoch": best_epoch, "held_out_loss": best_loss,
            "held_out_rms_Nm": float(np.sqrt(np.mean((pred - tau[val_rows]) ** 2))), "fit_rows": int(len(fit_rows)),
            "held_out_rows": int(len(val_rows)), "batch": size, "learning_rate": learning_rate,
            "fit_seconds": round(time.perf_counter() - t0, 2)}
    return DeLaN(robot=best, width=width, depth=depth, info_json=json.dumps(info))


def _scales(q, dq, ddq, tau):
    """The network's normalisation from the data (module docstring): q's mean and standard
    deviation, the viscous start (a tenth of RMS(τ)/RMS(q̇)), m and v."""
    rms = lambda a: np.sqrt(np.mean(a**2, axis=0))  # noqa: E731
    q_sd = np.maximum(np.std(q, axis=0), 1e-3)
    t = np.maximum(rms(tau), 1e-6)
    m_scale = float(np.exp(np.mean(np.log(t / np.maximum(rms(ddq), 1e-6)))))
    return q.mean(0), q_sd, 0.1 * t / np.maximum(rms(dq), 1e-3), m_scale, float(np.mean(t) * np.mean(q_sd))


def _train(model, loss, opt, fit_rows, val_rows, epochs, patience, batch, seed, progress):
    """Adam epochs over shuffled minibatches of ``fit_rows``, scored on ``val_rows``; returns
    ``(best model, its held-out loss, its epoch, epochs run, minibatch size)``."""

    static = eqx.partition(model, eqx.is_array)[1]  # the activation functions: not carried through the scan

    @eqx.filter_jit
    def epoch(robot, state, order):
        def step(carry, rows):
            p, s = carry
            upd, s = opt.update(eqx.filter_grad(loss)(eqx.combine(p, static), rows), s, p)
            return (eqx.apply_updates(p, upd), s), None

        with jax.numpy_dtype_promotion("standard"):  # optax mixes its int32 step count with floats
            (p, state), _ = jax.lax.scan(step, (eqx.filter(robot, eqx.is_array), state), order)
        robot = eqx.combine(p, static)
        return robot, state, loss(robot, jnp.asarray(val_rows))

    steps = max(1, len(fit_rows) // min(batch, len(fit_rows)))
    size = len(fit_rows) // steps
    rng = np.random.default_rng(seed)
    with jax.numpy_dtype_promotion("standard"):
        state = opt.init(eqx.filter(model, eqx.is_array))
    best, best_loss, best_epoch, ran = model, np.inf, 0, 0
    for ep in range(1, epochs + 1):
        order = jnp.asarray(rng.permutation(fit_rows)[: steps * size].reshape(steps, size))
        model, state, val = epoch(model, state, order)
        ran, val = ep, float(val)
        if not np.isfinite(val):
            break
        if val < best_loss:
            best, best_loss, best_epoch = model, val, ep
        elif ep - best_epoch >= patience:
            break
        if progress and ep % 10 == 0:
            print(f"[fit delan] epoch {ep}: held-out loss {val:.4g} (best {best_loss:.4g} at epoch {best_epoch})", flush=True)
    return best, best_loss, best_epoch, ran, size
