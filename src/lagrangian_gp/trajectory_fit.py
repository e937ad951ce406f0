# SPDX-License-Identifier: MIT
r"""Hyperparameters by the re-simulated trajectory error (``fit(..., method="trajectory")``).

The marginal likelihood or held-out torques of samples from one trajectory barely constrain
some directions of a model that decide how it *simulates* (on a soft robot: the split of the
torque between the potential and the damping, to which a step response is very sensitive).
This module selects hyperparameters θ by the error of the model's own forward simulation
against observed positions (``docs/theory.md``, "Trajectory objective"):

.. math:: J(\theta) = \sqrt{\tfrac{1}{Kn}\sum_{k,j} (\hat q_j(t_k;\theta) - q^{obs}_j(t_k))^2}

with :math:`\hat q(\cdot;\theta)` the solution of :math:`\ddot q = \hat M^{-1}(\tau(t) - \hat C\dot q
- \hat g - \hat\tau_f - \hat e)` of the L-GP conditioned with hyperparameters θ on the training
torques, from the observed initial state.

* **Data**: :class:`Trajectory` (observation times, observed positions, initial state, input
  torque), checked and laid on the solver's step grid by :func:`prepare`.
* **Solver**: :func:`radau_rollout`, a fixed-step 3-stage Radau IIA collocation method (order
  5, L-stable, stiffly accurate) with a fixed number of simplified-Newton iterations per step;
  the learned dynamics of a soft robot are stiff. :func:`simulate` runs it for any robot model
  or posterior.
* **Objective**: :class:`TrajectoryProblem`: the map θ → Gram matrix → Cholesky factor → α →
  rollout → J as one traced function (one compile serves every trial point and every input
  torque of the same length), its gradient by automatic differentiation of the discrete
  solution.
* **Search**: :func:`fit_trajectory`; derivative-free Powell over one log-scale factor per
  hyperparameter block by default, Nelder-Mead, or L-BFGS-B on the gradient
  (``docs/theory.md``, "Trajectory search").

A trial point whose last Newton correction stays above ``newton_tol`` in some step is a solver
failure (objective +inf); the selected model is re-simulated at half the step and rejected with
a :class:`~lagrangian_gp.errors.NumericalError` if its objective moves by more than
``step_tol``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

from .errors import DataError, NumericalError, OptionError
from .kernels import KernelConfig, ParamSpec
from .optimize import REJECTED, lbfgs
from .posterior.base import AbstractPosterior
from .posterior.exact import LagrangianGP
from .posterior.noise import ConstantNoise
from .posterior.prior import LagrangianPrior
from .robots.base import AbstractRobot

__all__ = [
    "Trajectory",
    "TrajectorySearch",
    "PreparedTrajectory",
    "TrajectoryProblem",
    "SCALE_BOX",
    "prepare",
    "radau_rollout",
    "simulate",
    "search_layout",
    "bisected",
    "trajectory_objective",
    "conditioned_mean_model",
    "fit_trajectory",
]

SCALE_BOX = 7.0
"""A ``coordinates="scales"`` factor stays within exp(±7) ≈ 1/1100 … 1100 of its start value
(and inside the spec's box)."""

SEARCHES = ("powell", "nelder-mead", "lbfgs")
DEFAULT_MAX_ITER = {"powell": 3, "nelder-mead": 200, "lbfgs": 50}


# ----------------------------------------------------------------------------- the data
@dataclasses.dataclass(frozen=True)
class Trajectory:
    r"""An observed trajectory to re-simulate: positions at times, the initial state and input.

    Attributes:
        t: observation times (K,) [s], strictly increasing, all after ``t0``.
        q: observed positions (K, n) [rad] at ``t``.
        q0, dq0: the initial state (n,) at ``t0`` (required: the simulation starts there).
        tau: the applied torque [Nm]: a constant (scalar or (n,)), a callable ``tau(t) -> (n,)``
            (NumPy, evaluated on the host at the solver's stage times), or a pair
            ``(t_tau, tau_values)`` of samples (T,), (T, n), linearly interpolated and held
            constant outside ``t_tau``.
        t0: initial time [s].
    """

    t: Any
    q: Any
    q0: Any
    dq0: Any
    tau: Any
    t0: float = 0.0

    @classmethod
    def coerce(cls, x) -> "Trajectory":
        """A :class:`Trajectory`, or a tuple ``(t, q_observed, q0, dq0, tau[, t0])`` / a dict
        of its fields (:class:`~lagrangian_gp.errors.OptionError` otherwise)."""
        if isinstance(x, cls):
            return x
        if isinstance(x, dict):
            bad = set(x) - {f.name for f in dataclasses.fields(cls)}
            if bad:
                raise OptionError(f"trajectory: unknown fields {sorted(bad)}; a trajectory has t, q, q0, dq0, tau, t0.")
            try:
                return cls(**x)
            except TypeError as exc:
                raise OptionError(f"trajectory: {exc}") from None
        if isinstance(x, (tuple, list)) and len(x) in (5, 6):
            return cls(*x)
        raise OptionError(
            "trajectory must be a Trajectory, a dict of its fields or a tuple "
            f"(t, q_observed, q0, dq0, tau[, t0]); got {type(x).__name__}"
            + (f" of length {len(x)}" if isinstance(x, (tuple, list)) else "") + "."
        )


@dataclasses.dataclass(frozen=True)
class TrajectorySearch:
    """Settings of the trajectory-error search (``fit(..., trajectory_options=...)``).

    Attributes:
        params: names of the searched hyperparameter blocks (the others stay at their start
            values); ``None``: every block but the kinetic GP's (``kin_*``: its corrections
            decide whether M̂ stays positive definite). Names from
            :func:`lagrangian_gp.kernels.param_specs`.
        search: ``"powell"`` (sweeps of SciPy's bounded Powell, each restarted from the best
            point), ``"nelder-mead"`` or ``"lbfgs"`` (L-BFGS-B on the exact gradient).
        coordinates: ``"scales"`` (one log-scale factor per block on its start value) or
            ``"full"`` (every entry: log value for a log-scaled spec, else the value, boxed by
            the spec's bounds); see :func:`search_layout`.
        max_iter: iterations of the search; ``None``: 3 Powell sweeps, 200 Nelder-Mead or 50
            L-BFGS iterations. 0: no search (the start is only checked).
        max_step: largest solver step [s]; ``None``: (t[-1] − t0) / 400.
        newton_iter: simplified-Newton iterations per Radau step (≥ 1).
        newton_tol: largest accepted last Newton correction (relative to 1 + |x|) in any step: a
            trial point above it counts as a solver failure, a start above it raises
            :class:`~lagrangian_gp.errors.NumericalError`.
        step_tol: largest accepted relative change of the selected model's objective when the
            step is halved (the a-posteriori accuracy check).
        progress: print the search's progress to stderr.
    """

    params: tuple[str, ...] | None = None
    search: str = "powell"
    coordinates: str = "scales"
    max_iter: int | None = None
    max_step: float | None = None
    newton_iter: int = 6
    newton_tol: float = 1e-3
    step_tol: float = 0.05
    progress: bool = False

    def __post_init__(self):
        if self.search not in SEARCHES:
            raise OptionError(f"trajectory_options search must be one of {list(SEARCHES)}, got {self.search!r}.")
        if self.coordinates not in ("scales", "full"):
            raise OptionError(f"trajectory_options coordinates must be 'scales' or 'full', got {self.coordinates!r}.")
        if self.max_iter is not None and not (isinstance(self.max_iter, (int, np.integer)) and self.max_iter >= 0):
            raise OptionError(f"trajectory_options max_iter must be an integer >= 0 or None, got {self.max_iter!r}.")
        if not (isinstance(self.newton_iter, (int, np.integer)) and self.newton_iter >= 1):
            raise OptionError(f"trajectory_options newton_iter must be an integer >= 1, got {self.newton_iter!r}.")
        for name in ("newton_tol", "step_tol") + (("max_step",) if self.max_step is not None else ()):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
                raise OptionError(f"trajectory_options {name} must be a positive number, got {v!r}.")
        if self.params is not None and (isinstance(self.params, str) or not all(isinstance(p, str) for p in self.params)):
            raise OptionError(f"trajectory_options params must be a sequence of block names, got {self.params!r}.")

    @property
    def iterations(self) -> int:
        """``max_iter``, or the search's default."""
        return DEFAULT_MAX_ITER[self.search] if self.max_iter is None else int(self.max_iter)

    @classmethod
    def coerce(cls, x) -> "TrajectorySearch":
        """A :class:`TrajectorySearch` from ``None`` (the defaults), itself or a dict of its fields."""
        if x is None:
            return cls()
        if isinstance(x, cls):
            return x
        if isinstance(x, dict):
            known = [f.name for f in dataclasses.fields(cls)]
            bad = set(x) - set(known)
            if bad:
                raise OptionError(f"unknown trajectory_options {sorted(bad)}; known: {known}.")
            x = dict(x)
            if x.get("params") is not None and not isinstance(x["params"], str):
                x["params"] = tuple(x["params"])
            return cls(**x)
        raise OptionError(f"trajectory_options must be a dict or a TrajectorySearch, got {type(x).__name__}.")


def _finite(name, a):
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(np.atleast_1d(a)))[0]
        raise DataError(f"trajectory: {name} contains NaN or inf (first at index {tuple(int(i) for i in bad)}).")


def _as_array(name, x, shape=None):
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"trajectory: {name} must be numeric, got {type(x).__name__}: {exc}") from None
    if shape is not None and a.shape != shape:
        raise DataError(f"trajectory: {name} must have shape {shape}, got {a.shape}.")
    _finite(name, a)
    return a


def _step_grid(t0, t_obs, max_step):
    """Step end times containing every observation time: (grid (S + 1,), index of each t_obs)."""
    edges = np.concatenate([[t0], t_obs])
    pieces, idx, i = [np.array([t0])], [], 0
    for a, b in zip(edges[:-1], edges[1:]):
        m = max(1, int(np.ceil((b - a) / max_step - 1e-9)))
        pieces.append(a + (b - a) * np.arange(1, m + 1) / m)
        i += m
        idx.append(i)
    return np.concatenate(pieces), np.asarray(idx)


def _tau_at(tau, times, n):
    """The applied torque at the given times, (len(times), n), from any accepted form."""
    if callable(tau):
        try:
            out = np.stack([np.broadcast_to(np.asarray(tau(float(s)), dtype=np.float64), (n,)) for s in times])
        except Exception as exc:  # noqa: BLE001 - re-raised naming the input
            raise DataError(f"trajectory: tau(t) failed or did not return {n} torques: {exc}") from None
    elif isinstance(tau, (tuple, list)) and len(tau) == 2 and np.ndim(tau[0]) == 1:
        tt = _as_array("tau times", tau[0])
        tv = _as_array("tau values", tau[1])
        if tv.ndim == 1:
            tv = tv[:, None]
        if tv.shape not in ((len(tt), n), (len(tt), 1)):
            raise DataError(f"trajectory: tau values must have shape ({len(tt)}, {n}), got {tv.shape}.")
        if len(tt) < 1 or np.any(np.diff(tt) <= 0):
            raise DataError("trajectory: tau times must be non-empty and strictly increasing.")
        out = np.stack([np.interp(times, tt, tv[:, min(j, tv.shape[1] - 1)]) for j in range(n)], axis=1)
    else:
        try:
            c = np.broadcast_to(np.asarray(tau, dtype=np.float64), (n,))
        except (TypeError, ValueError):
            raise DataError(
                f"trajectory: tau must be a constant (scalar or ({n},)), a callable tau(t) or a pair "
                f"(t_tau, tau_values); got {type(tau).__name__} of shape {np.shape(tau)}."
            ) from None
        out = np.broadcast_to(c, (len(times), n))
    _finite("tau", out)
    return np.ascontiguousarray(out)


@dataclasses.dataclass(frozen=True)
class PreparedTrajectory:
    """A checked trajectory on the solver's step grid (host arrays).

    Attributes:
        h: step sizes (S,) [s].
        tau_stages: the applied torque at the three stage times of each step, (S, 3, n).
        x0: the initial state (q0, dq0) stacked, (2n,).
        q_obs: the observed positions (K, n).
        obs_idx: the grid index of each observation time (K,).
        grid: the step end times (S + 1,) from t0.
    """

    h: np.ndarray
    tau_stages: np.ndarray
    x0: np.ndarray
    q_obs: np.ndarray
    obs_idx: np.ndarray
    grid: np.ndarray


def prepare(traj: Trajectory, n: int, max_step: float | None = None) -> PreparedTrajectory:
    """Check a trajectory of an ``n``-joint system and lay the step grid and stage torques.

    The grid holds every observation time; between two of them the step is at most
    ``max_step`` (default (t[-1] − t0) / 400).

    Raises:
        DataError: a missing initial state, non-numeric or non-finite arrays, wrong shapes,
            times that do not increase strictly after ``t0``, a torque of the wrong form.
        OptionError: a ``max_step`` that is not a positive number.
    """
    traj = Trajectory.coerce(traj)
    if traj.q0 is None or traj.dq0 is None:
        raise DataError("trajectory: the initial state q0 and dq0 is required (the simulation starts there).")
    t = _as_array("t", traj.t)
    if t.ndim != 1 or len(t) < 1:
        raise DataError(f"trajectory: t must be a 1-D array of observation times, got shape {t.shape}.")
    q = _as_array("q_observed", traj.q)
    if q.ndim == 1 and n == 1:
        q = q[:, None]
    if q.shape != (len(t), n):
        raise DataError(f"trajectory: q_observed must have shape ({len(t)}, {n}) (one row per time in t), got {q.shape}.")
    q0 = _as_array("q0", traj.q0, (n,))
    dq0 = _as_array("dq0", traj.dq0, (n,))
    t0 = float(_as_array("t0", traj.t0, ()))
    if np.any(np.diff(t) <= 0) or t[0] <= t0:
        raise DataError(f"trajectory: t must be strictly increasing and after t0 = {t0:g} s.")
    if max_step is None:
        max_step = (t[-1] - t0) / 400
    if not (isinstance(max_step, (int, float, np.floating)) and np.isfinite(max_step) and max_step > 0):
        raise OptionError(f"trajectory: max_step must be a positive number of seconds, got {max_step!r}.")
    grid, idx = _step_grid(t0, t, float(max_step))
    h = np.diff(grid)
    stage_t = grid[:-1, None] + h[:, None] * RADAU_C[None, :]
    tau_st = _tau_at(traj.tau, stage_t.reshape(-1), n).reshape(len(h), 3, n)
    return PreparedTrajectory(h=h, tau_stages=tau_st, x0=np.concatenate([q0, dq0]), q_obs=q, obs_idx=idx, grid=grid)


# ----------------------------------------------------------------------------- the solver
_S6 = np.sqrt(6.0)
RADAU_C = np.array([(4 - _S6) / 10, (4 + _S6) / 10, 1.0])
"""Stage times of the 3-stage Radau IIA method (fractions of the step)."""
RADAU_A = np.array(
    [
        [(88 - 7 * _S6) / 360, (296 - 169 * _S6) / 1800, (-2 + 3 * _S6) / 225],
        [(296 + 169 * _S6) / 1800, (88 + 7 * _S6) / 360, (-2 - 3 * _S6) / 225],
        [(16 - _S6) / 36, (16 + _S6) / 36, 1.0 / 9],
    ]
)
"""Butcher matrix of the 3-stage Radau IIA method (its last row is the weights: stiffly accurate)."""


def radau_rollout(forward: Callable, x0, h, tau_stages, newton_iter: int = 6):
    r"""Fixed-step 3-stage Radau IIA (order 5, L-stable) for :math:`\ddot q = f(q, \dot q, \tau)`.

    Each step solves the collocation equations Z = h (A ⊗ I) F(x + Z) for the stage increments
    by ``newton_iter`` simplified-Newton iterations with the Jacobian of the right-hand side at
    the step's start; the new state is x + Z₃ (``docs/theory.md``, "Trajectory objective").
    Pure JAX: usable under ``jit``, ``grad`` and ``jvp``.

    Args:
        forward: ``f(q, dq, tau) -> ddq`` for one state (JAX-traceable).
        x0: initial state ``(q0, dq0)`` stacked, (2n,).
        h: step sizes (S,).
        tau_stages: the applied torque at the three stage times of each step, (S, 3, n).
        newton_iter: simplified-Newton iterations per step.

    Returns:
        ``(X, res)``: the states (S + 1, 2n) at the step ends (``X[0] = x0``) and each step's
        last Newton correction relative to 1 + |x| (S,), the convergence check.
    """
    x0 = jnp.asarray(x0)
    m = x0.shape[0]
    n = m // 2
    A = jnp.asarray(RADAU_A, dtype=x0.dtype)
    c = jnp.asarray(RADAU_C, dtype=x0.dtype)

    def rhs(x, tau):
        return jnp.concatenate([x[n:], forward(x[:n], x[n:], tau)])

    def step(x, inp):
        hk, tk = inp
        f0 = rhs(x, tk[2])
        # the simplified-Newton matrix only steers the iteration (its fixed point does not
        # depend on it): no derivative through it, so the gradient is first-order in the dynamics
        J = jax.lax.stop_gradient(jax.jacfwd(rhs)(x, tk[0]))
        lu = jax.scipy.linalg.lu_factor(jnp.eye(3 * m, dtype=x.dtype) - hk * jnp.kron(A, J))

        def newton(_, carry):
            Z, _dZ = carry
            G = Z - hk * (A @ jax.vmap(rhs)(x[None, :] + Z, tk))
            dZ = -jax.scipy.linalg.lu_solve(lu, G.reshape(-1)).reshape(3, m)
            return Z + dZ, dZ

        Z0 = hk * c[:, None] * f0[None, :]  # Z_i ≈ c_i h f(x)
        # a loop, not unrolled: its body compiles once
        Z, dZ = jax.lax.fori_loop(0, newton_iter, newton, (Z0, jnp.zeros_like(Z0)))
        xn = x + Z[2]  # stiffly accurate
        res = jnp.max(jnp.abs(dZ)) / (1.0 + jnp.max(jnp.abs(xn)))
        return xn, (xn, res)

    _, (X, res) = jax.lax.scan(step, x0, (jnp.asarray(h), jnp.asarray(tau_stages)))
    return jnp.concatenate([x0[None], X]), res


def _forward_of(model) -> Callable:
    """The single-state forward dynamics of a posterior (``forward_dynamics_at``) or a robot."""
    if isinstance(model, AbstractPosterior):
        # the fit's metadata is a static field: without it every fitted model of one structure
        # shares the rollout's compile
        return dataclasses.replace(model, meta="{}").forward_dynamics_at
    if isinstance(model, AbstractRobot):
        return model.forward_dynamics
    raise OptionError(f"simulate: expected an L-GP posterior or a robot model, got {type(model).__name__}.")


@eqx.filter_jit
def _rollout(forward, x0, h, tau_stages, newton_iter):
    # a bound method of an equinox module is a pytree: one compile per model structure
    return radau_rollout(forward, x0, h, tau_stages, newton_iter)


def simulate(model, trajectory, *, max_step=None, newton_iter: int = 6, newton_tol: float = 1e-3):
    """Re-simulate ``trajectory`` (:class:`Trajectory`; its ``q`` is used for its shape only)
    with a model's forward dynamics by the Radau IIA of the search (:func:`radau_rollout`).

    Args:
        model: an L-GP posterior (its posterior-mean dynamics) or a robot model.
        trajectory: the initial state, the input and the times to reach.
        max_step, newton_iter: as in :class:`TrajectorySearch`.
        newton_tol: steps whose last Newton correction exceeds it count as failed.

    Returns:
        ``(t_grid, q, dq, newton_residual)``: the solver grid (S + 1,) from t0, the states on it
        (NaN from the first failed step on: a solver failure or a diverging model) and each
        step's last Newton correction (S,).
    """
    fwd = _forward_of(model)
    n = model.n_dof
    prep = prepare(Trajectory.coerce(trajectory), n, max_step)
    Xs, res = _rollout(fwd, jnp.asarray(prep.x0), jnp.asarray(prep.h), jnp.asarray(prep.tau_stages), int(newton_iter))
    Xs, res = np.array(Xs), np.asarray(res)
    bad = ~(np.isfinite(res) & (res <= newton_tol)) | ~np.all(np.isfinite(Xs[1:]), axis=1)
    if bad.any():
        Xs[1 + int(np.argmax(bad)) :] = np.nan
    return prep.grid, Xs[:, :n], Xs[:, n:], res


# ----------------------------------------------------------------------------- the objective
def conditioned_mean_model(hp, cfg, prior, X, tau, noise_tau, noise_ddq, jitter) -> LagrangianGP:
    """The L-GP conditioned on ``(X, tau)`` with hyperparameters ``hp`` as a traceable function
    of ``hp`` (posterior means only): :meth:`LagrangianPrior.condition_mean
    <lagrangian_gp.posterior.prior.LagrangianPrior.condition_mean>` of the prior with mean robot
    ``prior`` and white noise; its covariance queries raise."""
    lp = LagrangianPrior.build(hp, cfg, mean=prior, noise=ConstantNoise(noise_tau, noise_ddq), jitter=jitter)
    return lp.condition_mean((*X, tau))


def search_layout(specs, params, coordinates: str = "scales") -> tuple:
    """``((name, shape, kind), ...)`` of the searched blocks, in the order of ``specs``.

    ``coordinates="full"``: every entry is searched, as log(value) for a log-scaled spec (kind
    ``"log"``) and as the value otherwise (``"lin"``), boxed by the spec's bounds (L-BFGS-B,
    Powell and Nelder-Mead keep the box; unlike :func:`lagrangian_gp.optimize.unpack`'s sigmoid
    there is no saturation at a bound). ``"scales"``: one log-scale factor per block
    (``"scale"``), value = start value · exp(w).
    """
    kind = (lambda s: "log" if s.log else "lin") if coordinates == "full" else (lambda s: "scale")
    return tuple((s.name, tuple(s.shape), kind(s)) for s in specs if s.name in params)


def to_search(hp, specs, layout):
    """``(w, bounds)``: the start ``hp`` in search coordinates and the box (:func:`search_layout`)."""
    by_name = {s.name: s for s in specs}
    w, lo, hi = [], [], []
    for name, shape, kind in layout:
        s = by_name[name]
        v = np.broadcast_to(np.asarray(hp[name], dtype=np.float64), shape).ravel()
        if kind == "log":
            w.append(np.log(np.clip(v, s.lo, s.hi)))
            lo.append(np.full(v.size, np.log(s.lo)))
            hi.append(np.full(v.size, np.log(s.hi)))
        elif kind == "lin":
            w.append(np.clip(v, s.lo, s.hi))
            lo.append(np.full(v.size, s.lo))
            hi.append(np.full(v.size, s.hi))
        else:  # one factor exp(w) on the whole block, kept inside the spec's box
            nz = v[v > 0]
            if nz.size == 0:
                raise OptionError(f"trajectory_options coordinates='scales': block {name!r} is all zeros at the start; "
                                  "a scale factor cannot move it (search it with coordinates='full').")
            w.append(np.zeros(1))
            lo.append(np.array([max(np.log(s.lo / nz.min()) if s.lo > 0 else -SCALE_BOX, -SCALE_BOX)]))
            hi.append(np.array([min(np.log(s.hi / nz.max()), SCALE_BOX)]))
    return np.concatenate(w), list(zip(np.concatenate(lo), np.concatenate(hi)))


def from_search(w, layout, hp_fixed) -> dict:
    """The constrained hyperparameter dict from search coordinates ``w`` (traceable);
    ``hp_fixed`` holds the other blocks and, for ``"scale"`` blocks, their start values."""
    hp, i = dict(hp_fixed), 0
    for name, shape, kind in layout:
        if kind == "scale":
            hp[name] = hp_fixed[name] * jnp.exp(w[i])
            i += 1
            continue
        k = int(np.prod(shape))
        v = w[i : i + k].reshape(shape)
        hp[name] = jnp.exp(v) if kind == "log" else v
        i += k
    return hp


def trajectory_objective(w, hp_fixed, layout, cfg, prior, X, tau, noise_tau, noise_ddq, jitter,
                         h, tau_stages, x0, obs_idx, q_obs, newton_iter: int = 6):
    """``(J, residual, states)``: the RMS [rad] of the re-simulated positions at the observation
    times, the largest last Newton correction of the rollout, and the states on the grid, as a
    pure function of the search coordinates ``w`` (:func:`to_search`); ``docs/theory.md``,
    "Trajectory objective". Static: ``layout``, ``cfg``, ``newton_iter``."""
    hp = from_search(w, layout, hp_fixed)
    model = conditioned_mean_model(hp, cfg, prior, X, tau, noise_tau, noise_ddq, jitter)
    Xs, res = radau_rollout(model.forward_dynamics_at, x0, h, tau_stages, newton_iter)
    n = q_obs.shape[1]
    err = Xs[obs_idx, :n] - q_obs
    return jnp.sqrt(jnp.mean(err * err)), jnp.max(res), Xs


def _rms_and_aux(w, *args):
    J, res, _ = trajectory_objective(w, *args)
    return J, (J, res)


# One compile per (kernel structure, searched blocks, data and grid shapes): every trial point,
# every fit with the same structure and every input torque on a grid of the same length reuse it.
# The gradient is forward mode (one tangent per search coordinate, a handful): it compiles
# faster than reverse mode and keeps no per-step residuals of the rollout in memory.
_value = eqx.filter_jit(trajectory_objective)
_value_and_jacfwd = eqx.filter_jit(jax.jacfwd(_rms_and_aux, has_aux=True))


def bisected(prep: PreparedTrajectory, trajectory: Trajectory) -> PreparedTrajectory:
    """``prep`` with every step halved (2S steps; observation k at grid index 2·obs_idx[k]),
    the stage torques evaluated anew from ``trajectory``'s torque."""
    mid = 0.5 * (prep.grid[:-1] + prep.grid[1:])
    grid = np.empty(2 * len(prep.grid) - 1)
    grid[0::2], grid[1::2] = prep.grid, mid
    h = np.diff(grid)
    n = prep.q_obs.shape[1]
    stage_t = grid[:-1, None] + h[:, None] * RADAU_C[None, :]
    tau_st = _tau_at(Trajectory.coerce(trajectory).tau, stage_t.reshape(-1), n).reshape(len(h), 3, n)
    return PreparedTrajectory(h=h, tau_stages=tau_st, x0=prep.x0, q_obs=prep.q_obs, obs_idx=2 * prep.obs_idx, grid=grid)


@dataclasses.dataclass(frozen=True)
class TrajectoryProblem:
    """The trajectory objective of one fit: its data, the searched layout, the start and the box.

    Build with :meth:`build`; :meth:`value` and :meth:`value_and_grad` evaluate J and its
    gradient in search coordinates, :meth:`half_step_value` the same J with every step halved.
    """

    layout: tuple
    w0: np.ndarray
    bounds: list
    hp0: dict
    hp_fixed: dict
    prior: LagrangianPrior  # the unconditioned L-GP at the start hyperparameters (kernel, mean robot, white noise, jitter)
    data: tuple  # (q, dq, ddq, tau) it is conditioned on at every trial point
    trajectory: Trajectory
    prepared: PreparedTrajectory
    newton_iter: int

    @classmethod
    def build(cls, trajectory, hp0: dict, specs: tuple[ParamSpec, ...], cfg: KernelConfig, prior, X, tau, noise_tau,
              noise_ddq, jitter: float, params, coordinates: str = "scales", max_step=None,
              newton_iter: int = 6) -> "TrajectoryProblem":
        """Check the trajectory and the searched ``params`` and lay the problem out.

        Raises:
            DataError, OptionError: a bad trajectory, unknown ``params``, a ``"scales"`` block
                that is zero at the start.
        """
        names = [s.name for s in specs]
        params = tuple(params)
        bad = [p for p in params if p not in names]
        if bad or not params:
            raise OptionError(f"trajectory_options params {bad or '[]'} are not hyperparameters of this kernel; it has {names}.")
        trajectory = Trajectory.coerce(trajectory)
        prep = prepare(trajectory, cfg.n_dof, max_step)
        layout = search_layout(specs, params, coordinates)
        w0, bounds = to_search(hp0, specs, layout)
        searched_full = {name for name, _, kind in layout if kind != "scale"}
        hp_fixed = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hp0.items() if k not in searched_full}
        lp = LagrangianPrior.build(hp0, cfg, mean=prior, noise=ConstantNoise(jnp.asarray(noise_tau), jnp.asarray(noise_ddq)),
                                   jitter=jnp.asarray(float(jitter)))
        data = (*(jnp.asarray(a) for a in X), jnp.asarray(tau))
        return cls(layout=layout, w0=w0, bounds=bounds, hp0={k: np.asarray(v) for k, v in hp0.items()}, hp_fixed=hp_fixed,
                   prior=lp, data=data, trajectory=trajectory, prepared=prep, newton_iter=int(newton_iter))

    @property
    def cfg(self) -> KernelConfig:
        return self.prior.cfg

    def _args(self, h=None, tau_stages=None, x0=None):
        """The arguments of :func:`trajectory_objective` after ``w``."""
        p, lp, white = self.prepared, self.prior, self.prior.white_noise("the trajectory objective")
        model = (lp.mean, tuple(self.data[:3]), self.data[3], white.tau, white.ddq, lp.jitter)
        return (self.hp_fixed, self.layout, lp.cfg, *model, jnp.asarray(p.h if h is None else h),
                jnp.asarray(p.tau_stages if tau_stages is None else tau_stages), jnp.asarray(p.x0 if x0 is None else x0),
                jnp.asarray(p.obs_idx), jnp.asarray(p.q_obs), self.newton_iter)

    def value(self, w) -> tuple[float, float]:
        """``(J, residual)`` at search coordinates ``w``: the RMS [rad] and the largest last
        Newton correction of the rollout."""
        J, res, _ = _value(jnp.asarray(w, dtype=jnp.float64), *self._args())
        return float(J), float(res)

    def value_and_grad(self, w) -> tuple[float, np.ndarray, float]:
        """``(J, dJ/dw, residual)``: the gradient by forward-mode automatic differentiation of
        the discrete rollout (the simplified-Newton matrix held constant)."""
        g, (J, res) = _value_and_jacfwd(jnp.asarray(w, dtype=jnp.float64), *self._args())
        return float(J), np.asarray(g, dtype=np.float64), float(res)

    def states(self, w) -> np.ndarray:
        """The rollout's states on the grid (S + 1, 2n) at search coordinates ``w``."""
        return np.asarray(_value(jnp.asarray(w, dtype=jnp.float64), *self._args())[2])

    def half_step_value(self, w) -> tuple[float, float]:
        """``(J, residual)`` with every step halved (:func:`bisected`), the a-posteriori accuracy
        check. The 2S half steps run as two rollouts of S steps, so the compiled objective of
        :meth:`value` serves them (no new compile)."""
        p = self.prepared
        fine = bisected(p, self.trajectory)
        S = len(p.h)
        wj = jnp.asarray(w, dtype=jnp.float64)
        _, r1, X1 = _value(wj, *self._args(fine.h[:S], fine.tau_stages[:S]))
        X1 = np.asarray(X1)
        _, r2, X2 = _value(wj, *self._args(fine.h[S:], fine.tau_stages[S:], X1[-1]))
        Xs = np.concatenate([X1, np.asarray(X2)[1:]])
        n = p.q_obs.shape[1]
        err = Xs[fine.obs_idx, :n] - p.q_obs
        res = np.array([float(r1), float(r2)])
        return float(np.sqrt(np.mean(err * err))), (float(res.max()) if np.all(np.isfinite(res)) else np.inf)

    def hyperparameters(self, w) -> dict:
        """The full constrained hyperparameter dict at search coordinates ``w``."""
        hp = dict(self.hp0)
        hp.update({k: np.asarray(v) for k, v in from_search(jnp.asarray(w, dtype=jnp.float64), self.layout, self.hp_fixed).items()})
        return hp


# ----------------------------------------------------------------------------- the search
class _Search:
    """The bookkeeping of one trajectory search: evaluations, iterations and the best point
    seen (each search method may end on a worse point than the best it visited)."""

    def __init__(self, prob, opt, value, best, t_start):
        self.prob, self.opt, self.value, self.best, self.t_start = prob, opt, value, best, t_start
        self.nfev, self.it = 1, 0
        self.lo = np.array([b[0] for b in prob.bounds])
        self.hi = np.array([b[1] for b in prob.bounds])

    def keep(self, v, w):
        if v < self.best[0]:
            self.best = (v, np.array(w, dtype=np.float64))

    def f(self, w):
        w = np.clip(w, self.lo, self.hi)
        self.nfev += 1
        v, _ = self.value(w)
        if not np.isfinite(v):
            return REJECTED
        self.keep(v, w)
        return v

    def fg(self, w):
        self.nfev += 1
        w = np.clip(np.asarray(w, dtype=np.float64), self.lo, self.hi)
        v, g, r = self.prob.value_and_grad(w)
        if not (np.isfinite(v) and r <= self.opt.newton_tol and np.all(np.isfinite(g))):
            return np.inf, g  # rejected by lbfgs (REJECTED: its line search backtracks)
        self.keep(v, w)
        return v, g

    def callback(self, *_):
        self.it += 1
        if self.opt.progress:
            print(f"  [lgp fit trajectory] iter {self.it:4d}  RMS {np.degrees(self.best[0]):.4g} deg  "
                  f"({self.nfev} evaluations, {time.perf_counter() - self.t_start:.1f} s)", file=sys.stderr, flush=True)

    def run(self, w0, max_iter: int) -> str:
        """Run the options' search method from ``w0``; returns the optimiser's message."""
        opt, bounds = self.opt, self.prob.bounds
        if max_iter <= 0:
            return "no search (max_iter = 0)"
        if opt.search == "lbfgs":
            res = lbfgs(self.fg, w0, max_iter, progress=opt.progress, label="fit trajectory", bounds=bounds)
            self.it = int(res.nit)
        elif opt.search == "powell":
            # max_iter sweeps of SciPy's bounded Powell, each restarted from the best point seen:
            # its golden-section line search over the whole box explores, but can end a sweep on
            # a worse point than it started from and then stop; the restart keeps every gain
            for _ in range(max_iter):
                res = scipy.optimize.minimize(self.f, self.best[1], method="Powell", bounds=bounds, callback=self.callback,
                                              options={"maxiter": 1, "xtol": 1e-3, "ftol": 1e-6})
        else:  # Nelder-Mead; SciPy's default simplex moves a zero coordinate by 2.5e-4 only
            simplex = np.clip(np.vstack([w0, w0 + 0.5 * np.eye(len(w0))]), self.lo, self.hi)
            res = scipy.optimize.minimize(self.f, w0, method="Nelder-Mead", bounds=bounds, callback=self.callback,
                                          options={"maxiter": max_iter, "xatol": 1e-4, "fatol": 1e-10,
                                                   "initial_simplex": simplex})
        return str(res.message)


def _resolved_half_step_value(prob, opt, w_best, v_best) -> float:
    """The a-posteriori accuracy check: the objective at ``w_best`` with every solver step
    halved, which must agree with ``v_best`` to ``opt.step_tol`` (else NumericalError)."""
    v_half, r_half = prob.half_step_value(w_best)
    v_half = v_half if r_half <= opt.newton_tol else np.inf
    if not (np.isfinite(v_half) and abs(v_half - v_best) <= opt.step_tol * max(v_best, 1e-12) + 1e-9):
        raise NumericalError(
            f"trajectory fit: the simulation of the selected model is not resolved by the solver step (RMS "
            f"{v_best:.4g} rad at max_step, {v_half:.4g} rad at half of it, step_tol {opt.step_tol:g}); give a smaller max_step."
        )
    return v_half


def fit_trajectory(trajectory, hp0: dict, specs, cfg: KernelConfig, prior, X, tau, noise_tau, noise_ddq,
                   jitter: float, options=None) -> tuple[dict, dict]:
    """Search the hyperparameters that minimise the trajectory error, from the constrained
    ``hp0`` (``docs/theory.md``, "Trajectory search").

    Args:
        trajectory: a :class:`Trajectory` or its tuple / dict form.
        hp0: the start, constrained hyperparameters ``{name: array}`` of every block.
        specs, cfg, prior, X, tau, noise_tau, noise_ddq, jitter: the L-GP's kernel and training
            data, as in :func:`~lagrangian_gp.posterior.exact.condition`.
        options: a :class:`TrajectorySearch` or a dict of its fields.

    Returns:
        ``(hp, meta)``: the selected constrained hyperparameters and what the search did
        (``trajectory_rms_start``, ``trajectory_rms``, ``trajectory_rms_half_step`` [rad],
        evaluations, iterations, the search coordinates ``trajectory_w``, seconds).

    Raises:
        DataError, OptionError: a bad trajectory or bad options.
        NumericalError: the start's simulation failed (not finite, or a Newton correction above
            ``newton_tol``: the model diverges, its Gram matrix is not positive definite, or its
            dynamics are too sharp for the step); the selected model's simulation is not
            resolved (half the step moves its objective by more than ``step_tol``).
    """
    opt = TrajectorySearch.coerce(options)
    names = [s.name for s in specs]
    by_name = {s.name: s for s in specs}
    params = tuple(nm for nm in names if not nm.startswith("kin_")) if opt.params is None else tuple(opt.params)
    prob = TrajectoryProblem.build(trajectory, hp0, tuple(specs), cfg, prior, X, tau, noise_tau, noise_ddq, jitter, params,
                                   opt.coordinates, opt.max_step, opt.newton_iter)
    max_iter = opt.iterations

    def value(w):
        v, r = prob.value(w)
        # a step whose Newton iteration did not settle is a solver failure, not a model value
        return (v if (np.isfinite(v) and r <= opt.newton_tol) else np.inf), r

    t_start = time.perf_counter()
    w0 = prob.w0
    v0, r0 = value(w0)
    if not np.isfinite(v0):
        raise NumericalError(
            f"trajectory fit: the simulation of the starting model failed (last Newton correction {r0:.3g}, newton_tol "
            f"{opt.newton_tol:g}): the model diverges, its Gram matrix is not positive definite, or its dynamics are too "
            "sharp for the step; start from other hyperparameters or give a smaller max_step."
        )
    search = _Search(prob, opt, value, (v0, w0.copy()), t_start)
    message = search.run(w0, max_iter)
    v_best, w_best = search.best
    _, r_best = value(w_best)
    v_half = _resolved_half_step_value(prob, opt, w_best, v_best)
    meta = {
        "trajectory_rms_start": v0,
        "trajectory_rms": v_best,
        "trajectory_rms_half_step": v_half,
        "trajectory_search": opt.search,
        "trajectory_coordinates": opt.coordinates,
        "trajectory_params": list(params),
        "trajectory_w": np.asarray(w_best).tolist(),
        "trajectory_evaluations": search.nfev,
        "trajectory_iterations": search.it,
        "trajectory_message": message,
        "trajectory_newton_residual": r_best,
        "trajectory_steps": int(len(prob.prepared.h)),
        "trajectory_seconds": round(time.perf_counter() - t_start, 3),
    }
    # inside each spec's box to the last bit (exp(log hi) can round above hi; model files check it)
    hp = {k: (np.clip(v, by_name[k].lo, by_name[k].hi) if k in by_name else v) for k, v in prob.hyperparameters(w_best).items()}
    return hp, meta
