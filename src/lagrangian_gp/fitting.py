# SPDX-License-Identifier: MIT
r"""Fitting L-GPs to data: checks, hyperparameter optimisation, conditioning.

:func:`fit` (the exact L-GP) has two objectives on the same unconstrained parametrisation
(:class:`~lagrangian_gp.kernels.ParamSpec`, :mod:`lagrangian_gp.optimize`):

* ``"lsq"`` (the paper's method, Sec. V-B): mean squared error of the posterior-mean torque on
  held-out samples ``validation=(q, dq, ddq, tau)``.
* ``"mll"``: negative log marginal likelihood of the training torques (GPML eq. 2.30),
  including the noise-free virtual observations.
* ``"trajectory"``: the RMS error of the model's own forward simulation of an observed
  trajectory, searched from the marginal-likelihood fit (:mod:`lagrangian_gp.trajectory_fit`;
  ``docs/theory.md``, "Trajectory objective").

:func:`fit_sparse` fits a sparse L-GP to every sample of a long log
(:mod:`lagrangian_gp.posterior.sparse`). Optimisation is L-BFGS with exact JAX gradients.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._checks import as_data, as_noise
from ._compile import FAST_COMPILE_CPU, jit_with_options
from ._config import check_float64
from .consistency import checked_fit
from .errors import DataError, OptionError
from .kernels import KernelConfig, ParamSpec, param_specs
from .optimize import lbfgs, pack, unpack
from .posterior.base import AbstractPosterior
from .posterior.exact import factorize, weighted_torque
from .posterior.noise import ConstantNoise, StateNoise, prior_torque
from .posterior.prior import LagrangianPrior
from .posterior.sparse import (
    APPROXIMATIONS,
    CHUNK,
    InducingSizes,
    SparseLagrangianGP,
    check_inducing,
    condition_sparse,
    data_devices,
    n_inducing_variables,
    select_inducing,
    sparse_objective,
)
from .trajectory_fit import Trajectory, TrajectorySearch, fit_trajectory, prepare

__all__ = ["build_prior", "fit", "fit_sparse", "initial_hyperparameters", "noise_specs", "objective"]


# The L-GP prior of constrained hyperparameters ``{name: array}``: what the fit's objectives evaluate
# at each step, ``build_prior(unpack(u, specs), cfg, mean=..., noise=..., jitter=...)`` (the pattern
# of tinygp's ``build_gp``); it is LagrangianPrior.build itself.
build_prior = LagrangianPrior.build


def objective(u, cfg, specs, method, prior, X, tau, noise_tau, noise_ddq, jitter, validation, noise=None):
    """The scalar objective of the unconstrained vector ``u`` (pure, differentiable).

    ``method="mll"``: negative log marginal likelihood per observation; ``"lsq"``: mean squared
    posterior-mean torque error on ``validation = (q, dq, ddq, tau)``. ``noise``: a noise model
    whose coefficients ``u`` also holds (the ``noise_*`` blocks of ``specs``,
    :func:`noise_specs`); ``None``: white noise ``noise_tau``, ``noise_ddq``.
    """
    return _objective_and_factor(u, cfg, specs, method, prior, X, tau, noise_tau, noise_ddq, jitter, validation, noise)[0]


def noise_specs(noise, prior=None) -> tuple[ParamSpec, ...]:
    """The blocks of a noise model that a fit learns with the kernel's hyperparameters: for a
    :class:`~lagrangian_gp.posterior.noise.StateNoise`, its dimensionless coefficients (one per
    joint, log-scaled in [1e-6, 1e6], starting at :data:`NOISE_COEFFICIENT_START`; the load term
    only with a mean robot ``prior``, whose torque it scales); none for white noise."""
    if not isinstance(noise, StateNoise):
        return ()
    n = noise.tau.shape[0]
    names = [c for c in StateNoise.COEFFICIENTS if c != "load" or prior is not None]
    return tuple(ParamSpec(f"noise_{c}", (n,), NOISE_COEFFICIENT_START, 1e-6, 1e6) for c in names)


NOISE_COEFFICIENT_START = 1.0
"""Where a learned state-dependent noise starts: as large as the white floor at the data's RMS
motion on each term (on heteroscedastic two-link data a start at 1e-2 stopped in a local optimum
whose marginal likelihood per observation was 1.72 against 0.71)."""


def _split(values: dict) -> tuple[dict, dict]:
    """The kernel's hyperparameters and the noise model's coefficients (``noise_*``) of one dict."""
    return ({k: v for k, v in values.items() if not k.startswith("noise_")},
            {k: v for k, v in values.items() if k.startswith("noise_")})


def _objective_and_factor(u, cfg, specs, method, prior, X, tau, noise_tau, noise_ddq, jitter, validation, noise=None):
    """``(objective, (L, alpha, ratio))``: :func:`objective` and the factorisation behind it
    (:func:`~lagrangian_gp.posterior.exact.factorize`), which conditioning the fitted model
    reuses instead of building the observation covariance again."""
    hp, coefficients = _split(unpack(u, specs))
    noise = ConstantNoise(noise_tau, noise_ddq) if noise is None else noise.with_coefficients(coefficients)
    lp = build_prior(hp, cfg, mean=prior, noise=noise, jitter=jitter)
    hp = lp.hyperparameters
    A, y = lp.observation_system((*X, tau))
    factor = factorize(A, y)
    L, a, _ = factor
    if method == "mll":
        n_obs = y.shape[0]
        # GPML eq. (2.30), divided by the number of observations for a well-scaled optimum
        val = 0.5 * y @ a + jnp.sum(jnp.log(jnp.diag(L))) + 0.5 * n_obs * jnp.log(2 * jnp.pi)
        return val / n_obs, factor
    vq, vdq, vddq, vtau = validation
    pred = jax.vmap(lambda *x: weighted_torque(hp, cfg, x, X, a))(vq, vdq, vddq)
    pred = pred + jax.vmap(lambda a_, b_, c_: prior_torque(prior, a_, b_, c_))(vq, vdq, vddq)
    return jnp.mean((pred - vtau) ** 2), factor


# One compiled value-and-gradient per (kernel structure, method, data shapes): repeated fits,
# restarts and CLI calls on data of the same size reuse it. The factorisation comes out as an
# auxiliary output, with no gradient. Up to FAST_COMPILE_MAX_OBSERVATIONS training observations
# it is compiled with FAST_COMPILE_CPU (:mod:`lagrangian_gp._compile`): there the compile is most
# of a fit, and it is shorter for slightly slower evaluations; above, the evaluations dominate.
_vg = jax.value_and_grad(_objective_and_factor, has_aux=True)
_exact_value_and_grad = eqx.filter_jit(_vg)
_exact_value_and_grad_fast_compile = jit_with_options(_vg, FAST_COMPILE_CPU)
FAST_COMPILE_MAX_OBSERVATIONS = 1200


class _KeepFactor:
    """A value-and-gradient function for :func:`~lagrangian_gp.optimize.lbfgs` that keeps the
    factorisation of the point with the lowest finite objective seen so far (host copies are
    not made: the arrays stay where JAX put them)."""

    def __init__(self, args):
        self.args, self.best, self.best_x, self.factor = args, np.inf, None, None
        _cfg, _specs, _method, _prior, (q, *_), *_ = args
        small = q.size <= FAST_COMPILE_MAX_OBSERVATIONS  # D n torque observations
        self.value_and_grad = _exact_value_and_grad_fast_compile if small else _exact_value_and_grad

    def __call__(self, u):
        (v, factor), g = self.value_and_grad(u, *self.args)
        fv = float(v)
        if np.isfinite(fv) and fv < self.best:
            self.best, self.best_x, self.factor = fv, np.asarray(u, dtype=np.float64).copy(), factor
        return v, g

    def factor_at(self, x):
        """The kept factorisation if it belongs to ``x``, else a new evaluation's."""
        if self.best_x is not None and np.array_equal(self.best_x, np.asarray(x, dtype=np.float64)):
            return self.factor
        return self.value_and_grad(jnp.asarray(x), *self.args)[0][1]


@eqx.filter_jit
def _mass_matrices(prior, q):
    """The prior's mass matrix at each row of ``q`` (one compiled program, not one per operation)."""
    return jax.vmap(prior.mass_matrix)(q)


def _kinetic_init_from_prior(prior, q, scale: float, specs) -> np.ndarray:
    """kin_chol (row-major lower triangle of L, S = L Lᵀ) scaled to the prior's inertia."""
    if not (np.isfinite(scale) and scale > 0):
        raise OptionError(f"kinetic_prior_scale must be a positive number or None, got {scale!r}.")
    n = q.shape[1]
    M0 = np.asarray(_mass_matrices(prior, jnp.asarray(q)))
    d = np.abs(np.mean(np.diagonal(M0, axis1=1, axis2=2), axis=0))
    if not np.all(np.isfinite(d)) or np.all(d == 0):
        raise DataError("the prior's mass matrix is not finite or zero on the training q: check the prior model.")
    d = np.maximum(d, 1e-6 * d.max())
    rows, cols = np.tril_indices(n)
    L = np.sqrt(scale * d[rows] / (rows + 1.0))
    spec = next(s for s in specs if s.name == "kin_chol")
    return np.clip(L, spec.lo + 1e-9 * (spec.hi - spec.lo), spec.hi * (1 - 1e-9))


def initial_hyperparameters(cfg: KernelConfig, hyperparameters=None, *, prior=None, q=None, kinetic_prior_scale=0.01):
    """``(specs, init)``: the kernel's hyperparameter specs and the constrained starting values -
    the defaults of :func:`~lagrangian_gp.kernels.param_specs`, the user's ``hyperparameters``
    (checked: known names, inside their bounds) and, with a ``prior``, the kinetic GP scaled to
    the prior's inertia on the training ``q`` (see ``kinetic_prior_scale`` in :func:`fit`)."""
    specs = tuple(param_specs(cfg))
    init = {s.name: np.full(s.shape, s.init, dtype=np.float64) for s in specs}
    for name, v in (hyperparameters or {}).items():
        spec = next((s for s in specs if s.name == name), None)
        if spec is None:
            raise OptionError(
                f"unknown hyperparameter {name!r}; this kernel has {[s.name for s in specs]}."
            )
        v = np.broadcast_to(np.asarray(v, dtype=np.float64), spec.shape).copy()
        if np.any(v < spec.lo) or np.any(v > spec.hi):
            raise OptionError(
                f"hyperparameter {name!r}={v.tolist()} is outside its bounds "
                f"[{spec.lo}, {spec.hi}]."
            )
        init[name] = v
    if prior is not None and kinetic_prior_scale is not None and "kin_chol" not in (hyperparameters or {}):
        init["kin_chol"] = _kinetic_init_from_prior(prior, q, float(kinetic_prior_scale), specs)
    return specs, init


def fit(
    q,
    dq,
    ddq,
    tau,
    *,
    prior=None,
    noise_tau=0.1,
    noise_ddq=0.1,
    kernel: KernelConfig | None = None,
    friction: str = "diagonal",
    coulomb: bool = False,
    gravity: bool = True,
    gravity_constraints: bool = True,
    elastic: bool = False,
    periodic_joints: tuple[int, ...] = (),
    kinetic_ard: bool = False,
    kinetic_prior_scale: float | None = 0.01,
    method: str = "auto",
    validation=None,
    trajectory=None,
    trajectory_options: dict | None = None,
    hyperparameters: dict | None = None,
    optimize: bool = True,
    max_iter: int = 200,
    restarts: int = 0,
    seed: int = 0,
    jitter: float = 1e-8,
    progress: bool = False,
    inertia: str = "scale",
    noise_model: str = "constant",
):
    r"""Fit a physically consistent Lagrangian-GP to joint torque data.

    Args:
        q, dq, ddq, tau: training data, each of shape (D, n_dof), SI units
            (rad, rad/s, rad/s², Nm).
        prior: parametric prior-mean robot (any :class:`~lagrangian_gp.robots.AbstractRobot`,
            e.g. a rigid-body model), or ``None`` for a zero mean. The GP models the residual.
        noise_tau: torque-noise covariance Σ_τ [Nm²]: a variance, a (n,) diagonal or (n, n).
            Default 0.1 I (the paper's iiwa value; 0.1 is the *variance*).
        noise_ddq: acceleration-noise covariance Σ_q̈ [rad²/s⁴], same forms; default 0.1 I.
            Propagated into per-sample torque noise, see :func:`lagrangian_gp.posterior.noise.noise_blocks`.
        kernel: a full :class:`~lagrangian_gp.kernels.KernelConfig`; when given, the keyword
            kernel options below are ignored.
        friction, coulomb, gravity, gravity_constraints, elastic, periodic_joints, kinetic_ard:
            the kernel parts, see :class:`~lagrangian_gp.kernels.KernelConfig`. Defaults suit a
            typical arm: kinetic + gravity GP with G(0)=0, ∇G(0)=0, diagonal viscous friction.
        kinetic_prior_scale: with a ``prior`` and no user ``kin_chol``, the kinetic GP's
            S (the prior variance of each M̂ entry, eq. 12) starts at this fraction of the
            prior's inertia, S_ii = s·M̄0_ii and S_ij = s·√(M̄0_ii M̄0_jj)·√((j+1)/(i+1)) (j < i),
            M̄0 the prior's mass matrix averaged over the training q: a 10 % prior standard
            deviation at the default 0.01. The unscaled default (S_ij = min(i, j) + 1) lets a
            7-joint arm's GP correct the wrist's 0.001 kg m² inertia by ±1 kg m², and M̂ loses
            positive definiteness (``docs/theory.md``, "Kinetic prior scale").
            ``None`` keeps the unscaled default.
        method: ``"lsq"`` (held-out torque least squares, the paper's method; needs
            ``validation``), ``"mll"`` (marginal likelihood), ``"trajectory"`` (the
            re-simulated trajectory error; needs ``trajectory``), or ``"auto"`` (default):
            ``"lsq"`` when ``validation`` is given, else ``"mll"``.
        validation: ``(q, dq, ddq, tau)`` held-out samples for ``"lsq"``.
        trajectory: for ``"trajectory"``: a :class:`~lagrangian_gp.trajectory_fit.Trajectory`
            or a tuple ``(t, q_observed, q0, dq0, tau[, t0])``: observation times (K,) [s],
            observed positions (K, n), the initial state at ``t0`` (default 0) and the input
            torque (a constant, a callable ``tau(t)`` or samples ``(t_tau, tau_values)``). The
            hyperparameters minimise the RMS of the model's own forward simulation (fixed-step
            Radau IIA from the initial state) against ``q_observed`` (``docs/theory.md``,
            "Trajectory objective"). The search starts from the marginal-likelihood fit
            (``max_iter`` L-BFGS iterations from ``hyperparameters``) or, with
            ``trajectory_options={"start": "given"}``, from ``hyperparameters`` themselves.
        trajectory_options: for ``"trajectory"``: ``start`` (``"mll"``, default, or
            ``"given"``) and the fields of
            :class:`~lagrangian_gp.trajectory_fit.TrajectorySearch`: ``params`` (searched
            blocks; default all but ``kin_*``), ``search`` (``"powell"``, default;
            ``"nelder-mead"``; ``"lbfgs"`` on the exact gradient), ``coordinates``
            (``"scales"``, default: one log-scale factor per block; ``"full"``), ``max_iter``
            (default 3 Powell sweeps), ``max_step`` (default span/400 s), ``newton_iter``,
            ``newton_tol``, ``step_tol``, ``progress``. ``model.info`` then records
            ``trajectory_rms_start``, ``trajectory_rms`` and ``trajectory_rms_half_step`` [rad]
            (the selected model at half the step), evaluations and seconds.
        hyperparameters: initial values (constrained, physical units) overriding the defaults,
            ``{name: array}``; names from :func:`~lagrangian_gp.kernels.param_specs`.
        optimize: ``False`` conditions on the initial hyperparameters without fitting.
        max_iter: L-BFGS iterations per start (for ``"trajectory"``: of the
            marginal-likelihood start).
        restarts: extra random starts (initial values perturbed, drawn from ``seed``); the best
            objective wins. With ``restarts=0`` the fit is deterministic.
        seed: seed of the restarts' random perturbations.
        jitter: added to the Gram diagonal [Nm²].
        progress: print optimiser progress to stderr.
        inertia: the positive-inertia check every fit ends with
            (:func:`~lagrangian_gp.consistency.checked_fit`: M̂ at the training states and at
            1000 states in their bounding box, reported in ``model.info["mass_matrix"]``):
            ``"scale"`` (default) falls back toward a positive definite prior mean where M̂ is
            indefinite and warns (:class:`~lagrangian_gp.errors.InertiaWarning`) when there is
            none; ``"report"`` only records the check.
        noise_model: ``"constant"`` (default): white noise ``noise_tau``, ``noise_ddq`` at every
            state; ``"state"``: a :class:`~lagrangian_gp.posterior.noise.StateNoise` with that
            white floor plus a variance growing with each joint's velocity, acceleration and
            (with a ``prior``) mean torque, its coefficients learned with the hyperparameters
            (methods ``"mll"`` and ``"lsq"``); ``model.info["noise_model"]`` records them.

    Returns:
        The conditioned :class:`~lagrangian_gp.LagrangianGP`; ``model.info`` records the method,
        objective, iterations and the inertia check.

    Raises:
        ValueError: on malformed data (shapes, NaN/inf, empty), negative or malformed noise,
            an unknown option, or a Cholesky failure (with what to change).
            For ``"trajectory"``: :class:`~lagrangian_gp.errors.DataError` for a bad trajectory
            (no initial state, non-finite or misshaped arrays, times not increasing),
            :class:`~lagrangian_gp.errors.OptionError` for bad ``trajectory_options``,
            :class:`~lagrangian_gp.errors.NumericalError` when the simulation of the start or
            of the selected model fails (the message names the Newton correction or the
            half-step change).
    """
    check_float64("lagrangian_gp.fit")
    q, dq, ddq, tau = as_data(q, dq, ddq, tau)
    n = q.shape[1]
    options = dict(kinetic_ard=kinetic_ard, gravity=gravity, gravity_constraints=gravity_constraints, elastic=elastic,
                   friction=friction, coulomb=coulomb, periodic_joints=tuple(periodic_joints))
    _check_kernel_options(kernel, options)
    cfg = kernel or KernelConfig(n_dof=n, **options)
    if cfg.n_dof != n:
        raise DataError(f"kernel.n_dof={cfg.n_dof} but the data have {n} joints.")
    if prior is not None and getattr(prior, "n_dof", n) != n:
        raise DataError(f"prior has n_dof={prior.n_dof} but the data have {n} joints.")
    noise_tau = jnp.asarray(as_noise("noise_tau", noise_tau, n))
    noise_ddq = jnp.asarray(as_noise("noise_ddq", noise_ddq, n))
    if not (np.isfinite(jitter) and jitter >= 0):
        raise OptionError(f"jitter must be a finite number >= 0, got {jitter!r}.")
    if method == "auto":
        method = "lsq" if validation is not None else "mll"
    if method not in ("lsq", "mll", "trajectory"):
        raise OptionError(f"method must be 'auto', 'lsq', 'mll' or 'trajectory', got {method!r}.")
    noise = _noise_template(noise_model, noise_tau, noise_ddq, prior, q, dq, ddq, method)
    if method == "trajectory" and optimize:
        return checked_fit(_fit_trajectory(q, dq, ddq, tau, cfg, prior, noise_tau, noise_ddq, jitter, trajectory,
                                           trajectory_options, hyperparameters=hyperparameters,
                                           kinetic_prior_scale=kinetic_prior_scale, max_iter=max_iter, restarts=restarts,
                                           seed=seed, progress=progress), q, inertia)
    val = _validation_data(validation, n) if method == "lsq" else None
    specs, init = initial_hyperparameters(cfg, hyperparameters, prior=prior, q=q, kinetic_prior_scale=kinetic_prior_scale)
    nspecs = noise_specs(noise, prior)
    specs, init = specs + nspecs, {**init, **{s.name: np.full(s.shape, s.init) for s in nspecs}}
    X = (jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq))
    tau_j = jnp.asarray(tau)
    meta = {"method": method if optimize else "none", "n_data": int(q.shape[0]), "seed": seed}
    hp = init
    factor = None
    if optimize:
        args = (cfg, specs, method, prior, X, tau_j, noise_tau, noise_ddq, jnp.asarray(jitter), val, noise)
        hp, factor, found = _minimise_from_starts(_KeepFactor(args), init, specs, max_iter, restarts, seed, progress)
        meta.update(found)
    hp, coefficients = _split(hp)
    if noise is None:
        noise = ConstantNoise(noise_tau, noise_ddq)
    else:
        noise = noise.with_coefficients({k: jnp.asarray(v) for k, v in coefficients.items()})
        meta["noise_model"] = {"kind": noise.NAME, **{c: np.asarray(getattr(noise, c)).tolist() for c in noise.COEFFICIENTS}}
    fitted = build_prior(hp, cfg, mean=prior, noise=noise, jitter=jitter)
    return checked_fit(fitted.condition((*X, tau_j), meta=meta, factor=factor), q, inertia)


def _noise_template(noise_model, noise_tau, noise_ddq, prior, q, dq, ddq, method):
    """The noise model a fit learns (``None``: white noise, nothing learned) for ``noise_model``."""
    if noise_model == "constant":
        return None
    if noise_model != "state":
        raise OptionError(f"noise_model must be 'constant' or 'state', got {noise_model!r}.")
    if method == "trajectory":
        raise OptionError("noise_model='state' is learned with method 'mll' or 'lsq'; method='trajectory' fits white noise only.")
    return StateNoise.for_data(ConstantNoise(noise_tau, noise_ddq), prior, jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq),
                               coefficient=NOISE_COEFFICIENT_START)


# the keyword kernel options of fit() and their defaults: with kernel= given they must keep them
KERNEL_OPTION_DEFAULTS = dict(kinetic_ard=False, gravity=True, gravity_constraints=True, elastic=False, friction="diagonal",
                              coulomb=False, periodic_joints=())


def _check_kernel_options(kernel, options: dict) -> None:
    """A whole ``kernel=`` configuration and keyword kernel options together are ambiguous: the
    keywords must then keep their defaults (they used to be ignored without a word)."""
    if kernel is None:
        return
    if not isinstance(kernel, KernelConfig):
        raise OptionError(f"kernel must be a KernelConfig, got {type(kernel).__name__}.")
    given = sorted(k for k, v in options.items() if v != KERNEL_OPTION_DEFAULTS[k])
    if given:
        raise OptionError(f"kernel= is a whole KernelConfig; the keyword option(s) {', '.join(given)} would be ignored: "
                          "set them in the KernelConfig (dataclasses.replace(kernel, ...)) instead.")


def _validation_data(validation, n: int) -> tuple:
    """The held-out samples of ``method="lsq"``, checked: ``(q, dq, ddq, tau)`` with ``n`` joints."""
    if validation is None:
        raise OptionError("method='lsq' needs validation=(q, dq, ddq, tau) held-out samples.")
    val = tuple(jnp.asarray(a) for a in as_data(*validation, what="validation data"))
    if val[0].shape[1] != n:
        raise DataError(f"validation data have {val[0].shape[1]} joints, training data {n}.")
    return val


def _minimise_from_starts(vg, init: dict, specs, max_iter: int, restarts: int, seed: int, progress: bool):
    """L-BFGS from ``init`` and ``restarts`` random perturbations of it (drawn from ``seed``) on
    the objective ``vg`` (a :class:`_KeepFactor`): ``(hyperparameters, factor, record)`` of the
    best start."""
    u0 = np.asarray(pack(init, specs))
    rng = np.random.default_rng(seed)
    starts = [u0] + [u0 + rng.normal(0.0, 1.0, u0.shape) for _ in range(restarts)]
    best = None
    t0 = time.perf_counter()
    for k, us in enumerate(starts):
        res = lbfgs(vg, us, max_iter, progress=progress, label=f"fit start {k + 1}/{len(starts)}")
        if best is None or res.fun < best.fun:
            best = res
    record = dict(objective=float(best.fun), n_iter=int(best.nit), converged=bool(best.success),
                  fit_seconds=round(time.perf_counter() - t0, 3), restarts=restarts)
    return unpack(jnp.asarray(best.x), specs), vg.factor_at(best.x), record


def _fit_trajectory(q, dq, ddq, tau, cfg, prior, noise_tau, noise_ddq, jitter, trajectory, options, *, hyperparameters,
                    kinetic_prior_scale, max_iter, restarts, seed, progress):
    """``method="trajectory"``: the start (the marginal-likelihood fit, or the given
    hyperparameters), :func:`~lagrangian_gp.trajectory_fit.fit_trajectory`, conditioning."""
    if trajectory is None:
        raise OptionError("method='trajectory' needs trajectory=(t, q_observed, q0, dq0, tau): observation times, "
                          "observed positions, the initial state and the input torque.")
    if isinstance(options, TrajectorySearch):
        start, search = "mll", options
    else:
        if options is not None and not isinstance(options, dict):
            raise OptionError(f"trajectory_options must be a dict, got {type(options).__name__}.")
        options = dict(options or {})
        start = options.pop("start", "mll")
        search = TrajectorySearch.coerce(options)
    if start not in ("mll", "given"):
        raise OptionError(f"trajectory_options start must be 'mll' or 'given', got {start!r}.")
    trajectory = Trajectory.coerce(trajectory)
    prepare(trajectory, cfg.n_dof, search.max_step)  # bad input fails before the (long) start
    t0 = time.perf_counter()
    if start == "mll":
        m0 = fit(q, dq, ddq, tau, prior=prior, noise_tau=noise_tau, noise_ddq=noise_ddq, kernel=cfg, inertia="report",
                 kinetic_prior_scale=kinetic_prior_scale, method="mll", hyperparameters=hyperparameters,
                 max_iter=max_iter, restarts=restarts, seed=seed, jitter=jitter, progress=progress)
        hp0, meta = {k: np.asarray(v) for k, v in m0.hyperparameters.items()}, dict(m0.info)
        meta["mll_objective"] = meta.pop("objective", None)
    else:
        _, hp0 = initial_hyperparameters(cfg, hyperparameters, prior=prior, q=q, kinetic_prior_scale=kinetic_prior_scale)
        meta = {"n_data": int(q.shape[0]), "seed": seed}
    specs = tuple(param_specs(cfg))
    X = (jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq))
    hp, tmeta = fit_trajectory(trajectory, hp0, specs, cfg, prior, X, jnp.asarray(tau), noise_tau, noise_ddq, jitter, search)
    meta.update(tmeta, method="trajectory", trajectory_start=start, objective=tmeta["trajectory_rms"],
                fit_seconds=round(time.perf_counter() - t0, 3))
    fitted = build_prior(hp, cfg, mean=prior, noise=ConstantNoise(noise_tau, noise_ddq), jitter=jitter)
    return fitted.condition((*X, jnp.asarray(tau)), meta=meta)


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
    devices=None,
    inertia: str = "scale",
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
        hyperparameters: a dict of initial hyperparameters, or ``None`` for the defaults of
            :func:`~lagrangian_gp.kernels.param_specs`. (A fitted L-GP here is deprecated: it
            is read as ``prior=LagrangianPrior.of(model)``, with a DeprecationWarning.)
        prior: a :class:`~lagrangian_gp.posterior.prior.LagrangianPrior` (the kernel, its
            hyperparameters, the mean robot, the noise and the jitter in one object; the
            recommended route: ``LagrangianPrior.of(model)`` of a D ≈ 100 exact fit, the
            posterior from every sample); then ``hyperparameters``, the noises, ``kernel``,
            ``kinetic_prior_scale``, ``jitter`` and ``**kernel_options`` must keep their
            defaults (an OptionError otherwise). Or the mean robot alone, as in
            :func:`lagrangian_gp.fit`, with:
        noise_tau, noise_ddq, kernel, kinetic_prior_scale, jitter, ``**kernel_options``:
            as in :func:`lagrangian_gp.fit`.
        optimize: minimise the sparse objective (negative ELBO / FITC likelihood) over the
            hyperparameters with L-BFGS before conditioning; default: only when no
            LagrangianPrior is given. The inducing inputs stay at the rule's
            places for the initial hyperparameters.
        max_iter: L-BFGS iterations.
        objective_samples: the objective is evaluated on at most this many equidistant samples
            (its cost is linear in them); the posterior always uses all samples.
        progress: print progress to stderr.
        chunk: samples per accumulation step (memory O(chunk·n·m)).
        devices: the ``jax.Device`` s the sums over the data chunks are sharded across (the
            objective's and the posterior's; :mod:`lagrangian_gp.posterior.sparse`, "Devices");
            default every device of JAX's default backend. ``jax.devices()[:1]`` forces one.
        inertia: the positive-inertia check, as in :func:`lagrangian_gp.fit`.

    Returns:
        :class:`SparseLagrangianGP`; ``model.info`` records the approximation, the inducing
        sizes, the objective and the timings.
    """
    check_float64("lagrangian_gp.fit_sparse")
    q, dq, ddq, tau = as_data(q, dq, ddq, tau)
    D, n = q.shape
    if approximation not in APPROXIMATIONS:
        raise OptionError(f"approximation must be one of {APPROXIMATIONS}, got {approximation!r}.")
    t0 = time.perf_counter()
    cfg, hp, prior, noise, jitter, optimize = _sparse_setup(
        q, hyperparameters, prior, noise_tau, noise_ddq, kernel, kinetic_prior_scale, jitter, optimize, kernel_options)
    if not (np.isfinite(jitter) and jitter > 0):
        raise OptionError(f"jitter must be a finite number > 0 for the sparse L-GP, got {jitter!r}.")
    if isinstance(inducing, dict):
        Z = check_inducing(inducing, cfg)
    else:
        sz = InducingSizes.parse(inducing)
        Z = select_inducing(hp, cfg, q, dq, sz)
    sizes = {k: int(v.shape[0]) for k, v in Z.items()}
    Zj = {k: jnp.asarray(v) for k, v in Z.items()}
    hp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hp.items()}
    X = (jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq))
    tau_j = jnp.asarray(tau)
    devs = data_devices(devices)
    meta = {"method": "sparse", "approximation": approximation, "n_data": int(D), "inducing_sizes": sizes,
            "n_inducing": n_inducing_variables(cfg, Zj), "devices": len(devs)}
    if optimize:
        specs = tuple(param_specs(cfg))
        sub = np.unique(np.linspace(0, D - 1, min(D, int(objective_samples))).round().astype(int))
        Xs = tuple(a[sub] for a in X)
        args = (cfg, specs, prior, Zj, Xs, tau_j[sub], noise.tau, noise.ddq, float(jitter), approximation, chunk, devs, noise)
        u0 = np.asarray(pack(hp, specs))
        res = lbfgs(lambda u: _sparse_value_and_grad(u, *args), u0, max_iter, progress=progress, label="fit sparse")
        hp = unpack(jnp.asarray(res.x), specs)
        meta.update(objective=float(res.fun), n_iter=int(res.nit), converged=bool(res.success), objective_samples=int(len(sub)),
                    optimise_seconds=round(time.perf_counter() - t0, 3))
    if progress:
        print(f"  [lgp fit sparse] conditioning on {D} samples with {meta['n_inducing']} inducing variables",
              file=sys.stderr, flush=True)
    t1 = time.perf_counter()
    model = condition_sparse(hp, cfg, X, tau_j, Zj, prior=prior, noise_tau=noise.tau, noise_ddq=noise.ddq, jitter=jitter,
                             approximation=approximation, meta=meta, chunk=chunk, devices=devs, noise=noise)
    jax.block_until_ready(model.alpha)
    info = dict(meta, condition_seconds=round(time.perf_counter() - t1, 3), fit_seconds=round(time.perf_counter() - t0, 3))
    return checked_fit(dataclasses.replace(model, meta=json.dumps(info, sort_keys=True)), q, inertia)


def _sparse_setup(q, hyperparameters, prior, noise_tau, noise_ddq, kernel, kinetic_prior_scale, jitter, optimize, kernel_options):
    """What :func:`fit_sparse` starts from: ``(cfg, hp, mean robot, noise model, jitter, optimize)``
    from a :class:`LagrangianPrior` (or, deprecated, a fitted model: its noise model whatever it
    is) or from the keywords (white noise of ``noise_tau``, ``noise_ddq``)."""
    n = q.shape[1]
    if isinstance(hyperparameters, AbstractPosterior):
        warnings.warn("fit_sparse(hyperparameters=<fitted model>) is deprecated: pass the model's prior, "
                      "fit_sparse(..., prior=LagrangianPrior.of(model))", DeprecationWarning, stacklevel=3)
        prior, hyperparameters = LagrangianPrior.of(hyperparameters), None
    if isinstance(prior, LagrangianPrior):
        _check_prior_given(prior, n, hyperparameters, noise_tau, noise_ddq, kernel, kinetic_prior_scale, jitter, kernel_options)
        cfg, hp, mean, jitter = prior.cfg, dict(prior.hyperparameters), prior.mean, float(prior.jitter)
        noise = prior.noise
        prior = mean
        optimize = False if optimize is None else optimize
    else:
        cfg = kernel or KernelConfig(n_dof=n, **kernel_options)
        if cfg.n_dof != n:
            raise DataError(f"kernel.n_dof={cfg.n_dof} but the data have {n} joints.")
        if prior is not None and getattr(prior, "n_dof", n) != n:
            raise DataError(f"prior has n_dof={prior.n_dof} but the data have {n} joints.")
        _, hp = initial_hyperparameters(cfg, hyperparameters, prior=prior, q=q, kinetic_prior_scale=kinetic_prior_scale)
        noise = ConstantNoise(jnp.asarray(as_noise("noise_tau", noise_tau, n)), jnp.asarray(as_noise("noise_ddq", noise_ddq, n)))
        optimize = True if optimize is None else optimize
    return cfg, hp, prior, noise, jitter, optimize


def _check_prior_given(prior: LagrangianPrior, n: int, hyperparameters, noise_tau, noise_ddq, kernel, kinetic_prior_scale,
                       jitter, kernel_options) -> None:
    """With ``prior=LagrangianPrior``, the prior holds the kernel, hyperparameters, noise and
    jitter: the arguments that would otherwise set them must keep their defaults."""
    if prior.n_dof != n:
        raise DataError(f"the prior has {prior.n_dof} joints but the data have {n}.")
    given = [name for name, value, default in (("hyperparameters", hyperparameters, None), ("noise_tau", noise_tau, 0.1),
                                               ("noise_ddq", noise_ddq, 0.1), ("kernel", kernel, None),
                                               ("kinetic_prior_scale", kinetic_prior_scale, 0.01), ("jitter", jitter, 1e-8))
             if not (value is default or (isinstance(value, float) and value == default))]
    given += sorted(kernel_options)
    if given:
        raise OptionError(f"fit_sparse: the prior (a LagrangianPrior) sets the kernel, its hyperparameters, the noise and the "
                          f"jitter; {', '.join(given)} would be ignored: build the prior with them instead.")


def _unconstrained_sparse_objective(u, cfg, specs, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation, chunk,
                                    devices=None, noise=None):
    hp = unpack(u, specs)
    return sparse_objective(hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq, jitter, approximation, chunk, devices, noise=noise)


_sparse_value_and_grad = eqx.filter_jit(jax.value_and_grad(_unconstrained_sparse_objective))
