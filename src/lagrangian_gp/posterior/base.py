# SPDX-License-Identifier: MIT
r"""What every L-GP posterior shares: the predicted mechanics as linear functionals of the latents.

An L-GP posterior (exact: :class:`~lagrangian_gp.posterior.exact.LagrangianGP`; sparse:
:class:`~lagrangian_gp.posterior.sparse.SparseLagrangianGP`) conditions the latent energies on
*conditioning variables* - the torque observations and the virtual observations G(0), ∇G(0) for
the exact model, inducing variables for the sparse one. Every predicted quantity is a linear
functional F of the latents (:mod:`lagrangian_gp.kernels.functionals`), so with the
cross-covariance C = cov(F, u) of F with the conditioning variables u (paper eq. 13),

.. math:: \mathbb E[F] = m_F + C\alpha, \qquad \mathrm{cov}(F) = K(F, F) - (CR)(CR)^\top

where α and R come from conditioning (GPML Alg. 2.1 for the exact model: α = A⁻¹(y − m),
R = L⁻ᵀ with A = LLᵀ). :class:`AbstractPosterior` implements everything from three abstract
pieces - :meth:`~AbstractPosterior.observation_cross`,
:meth:`~AbstractPosterior.torque_observation_cross` and :meth:`~AbstractPosterior.whiten` -
and one optional capability, :attr:`~AbstractPosterior.closed_form_weights` (the posterior
means as closed-form sums over torque observations, the exact model's fast path).

Structure (``docs/theory.md``, "Posterior"): M̂ is the Hessian in q̇ of the posterior kinetic
energy (symmetric), Ĉ is its Christoffel form (dM̂/dt − 2Ĉ skew), ĝ = ∇V̂, and the torque mean is
M̂q̈ + Ĉq̇ + ĝ + τ̂_f + ê.

Two families of methods:

* ``*_at`` (``torque_at``, ``mass_matrix_at``, ...): one state, pure JAX, no input checks;
  usable inside ``jit``, ``vmap`` and ``lax.scan`` (the observers use them).
* the unsuffixed public methods (``torque``, ``mass_matrix``, ...): one sample ``(n,)`` or a
  batch ``(B, n)`` of NumPy or JAX arrays, checked, dispatched to jitted cores.
"""


import abc
import dataclasses
import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import mechanics
from .._checks import as_state_array
from ..kernels import (
    Functional,
    KernelConfig,
    additive_functional,
    friction_functional,
    gravity_functional,
    kinetic_energy_functional,
    LagrangianKernel,
    mass_functional,
    param_specs,
    potential_energy_functional,
    static_functional,
)
from ..errors import ModelFileError, OptionError
from ..protocol import AbstractTorqueModel, Gaussian, QueryMethod, jitted_core, query
from ..records import ModelRecord
from ..robots.base import AbstractRobot
from ..robots.serialization import robot_from_record, robot_to_record
from .noise import NOISE_MODELS, AbstractNoise, ConstantNoise, noise_from_arrays, prior_torque

__all__ = ["AbstractPosterior", "ClosedFormWeights", "posterior_record", "read_posterior_record", "read_noise_model", "record_version"]


class ClosedFormWeights(eqx.Module):
    """The posterior means as sums over torque observations: the data ``X = (q, dq, ddq)``
    (each (D, n)), the weight of each torque observation ``A`` (D, n) and the weights of the
    virtual observations ``virtual`` (1 + n,) or an empty array."""

    X: tuple
    A: jax.Array
    virtual: jax.Array


def _mirror_upper(m):
    """The symmetric matrix with m's upper triangle (selected, not computed: exactly symmetric)."""
    n = m.shape[-1]
    upper = np.triu(np.ones((n, n), dtype=bool))
    return jnp.where(upper, m, m.T)


class AbstractPosterior(AbstractTorqueModel):
    r"""An L-GP posterior: the robot's dynamics as a conditioned Lagrangian GP (paper eq. 13).

    .. math:: \hat\tau(x) = \hat M(q)\ddot q + \hat C(q,\dot q)\dot q + \hat g(q)
              + \hat\tau_f(\dot q) + \hat e(q, \dot q)

    ``e`` is the sum of the additive transmission GPs (zero unless configured). The latents
    model the residual about ``prior`` (a robot model or ``None``). Units: SI. See the module
    docstring for the ``*_at`` / public method families.
    """

    cfg: eqx.AbstractVar[KernelConfig]
    hyperparameters: eqx.AbstractVar[dict]
    prior: eqx.AbstractVar[AbstractRobot | None]
    q: eqx.AbstractVar[jax.Array]
    dq: eqx.AbstractVar[jax.Array]
    ddq: eqx.AbstractVar[jax.Array]
    tau: eqx.AbstractVar[jax.Array]
    noise_tau: eqx.AbstractVar[jax.Array]
    noise_ddq: eqx.AbstractVar[jax.Array]
    noise_model: eqx.AbstractVar[AbstractNoise | None]
    jitter: eqx.AbstractVar[float]
    alpha: eqx.AbstractVar[jax.Array]
    meta: eqx.AbstractVar[str]

    has_covariance = True

    # ------------------------------------------------------------------ what a posterior defines
    @abc.abstractmethod
    def observation_cross(self, F: Functional):
        """cov(F, u) of a functional with the conditioning variables, (F.size, m)."""

    @abc.abstractmethod
    def torque_observation_cross(self, q, dq, ddq):
        """cov(τ(x), u) at one state, (n, m): :meth:`observation_cross` of the torque
        functional, by the closed forms of the hot path where the kernel allows."""

    @abc.abstractmethod
    def whiten(self, C):
        """C R for C (k, m), with R such that the covariance reduction is (CR)(CR)ᵀ."""

    @property
    @abc.abstractmethod
    def closed_form_weights(self) -> ClosedFormWeights | None:
        """The conditioning weights as sums over torque observations, when the posterior means
        can be evaluated by the closed forms over the data (the exact model with
        ``cfg.closed_forms``); ``None``: means go through :meth:`observation_cross`."""

    @abc.abstractmethod
    def with_data(self, q, dq, ddq, tau) -> "AbstractPosterior":
        """The same kernel, hyperparameters, prior and noise conditioned on other data."""

    # ------------------------------------------------------------------ shared structure
    @property
    def kernel(self) -> LagrangianKernel:
        """The prior's kernel: the latent GPs with this posterior's hyperparameters."""
        return LagrangianKernel.from_hyperparameters(self.hyperparameters, self.cfg)

    @property
    def n_dof(self) -> int:
        return self.cfg.n_dof

    @property
    def kind(self) -> str:
        return "lgp"

    @property
    def n_data(self) -> int:
        """Number of training samples D."""
        return self.q.shape[0]

    @property
    def info(self) -> dict:
        """Fit metadata (method, objective values, preprocessing) as a dict."""
        return json.loads(self.meta)

    def observer_model(self):
        return self

    @property
    def correction_scale(self) -> float:
        """λ of :meth:`shrink` (1.0 for a model that was never shrunk)."""
        return float(self.info.get("correction_scale", 1.0))

    def shrink(self, lam: float) -> "AbstractPosterior":
        r"""The model with its GP correction scaled by ``lam`` ∈ [0, 1] (``docs/theory.md``, "Do no harm").

        Every posterior-mean part is linear in the weights α (M̂ = M₀ + M_gp(α), Ĉ, ĝ, τ̂_f, ê
        likewise), so α ← λα gives the mechanical system prior + λ·correction: ``lam=0`` is
        the prior mean exactly, ``lam=1`` the GP posterior. It equals the posterior mean of the
        *same* GP given the training targets shrunk toward the prior,
        τ_λ = τ̂_prior + λ(τ − τ̂_prior) (α = A⁻¹(y − m) is linear in y, the virtual targets are
        zero), which is what the model stores, so a saved and loaded model is the shrunk one.
        The posterior covariance does not depend on the targets: it is that of the GP. M̂ stays
        positive definite where both M₀ and the unshrunk M̂ are (a convex combination).
        ``info["correction_scale"]`` records the product of all scales applied.
        """
        lam = float(lam)
        if not (np.isfinite(lam) and 0.0 <= lam <= 1.0):
            raise OptionError(f"the correction scale must be a number in [0, 1], got {lam!r}.")
        m = jax.vmap(lambda a, b, c: prior_torque(self.prior, a, b, c))(self.q, self.dq, self.ddq)
        tau = m + lam * (self.tau - m)
        info = dict(self.info, correction_scale=self.correction_scale * lam)
        return dataclasses.replace(self, alpha=lam * self.alpha, tau=tau, meta=json.dumps(info, sort_keys=True))

    def functional_mean(self, F: Functional):
        """Posterior mean of the GP part of a functional, (F.size,)."""
        return self.observation_cross(F) @ self.alpha

    def _reduced_covariance(self, C, prior_cov):
        """K(F, F) − (CR)(CR)ᵀ for the cross-covariance C of F with u, symmetrised."""
        B = self.whiten(C)
        cov = prior_cov - B @ B.T
        return 0.5 * (cov + cov.T)

    def functional_distribution(self, F: Functional):
        """Posterior ``(mean, cov)`` of the GP part of a functional (prior mean excluded)."""
        C = self.observation_cross(F)
        return C @ self.alpha, self._reduced_covariance(C, self.kernel.cross_covariance(F, F))

    def plus_prior(self, value, name, *args):
        """value + prior.<name>(*args) (the GP models the residual about the prior)."""
        return value if self.prior is None else value + getattr(self.prior, name)(*args)

    def _kinetic_energy_gp(self, q, dq):
        """GP part of T̂(q, dq), exactly quadratic in dq (the virtual observations of the
        potential do not enter)."""
        if self.closed_form_weights is not None:
            return 0.5 * dq @ self._mass_matrix_gp(q) @ dq
        return self.functional_mean(kinetic_energy_functional(q, dq))[0]

    def _mass_matrix_gp(self, q):
        """GP part of M̂(q) = ∂²T̂/∂dq²: the closed form over the data
        (:meth:`~lagrangian_gp.kernels.LagrangianKernel.data_mass`, O(D n²)), or the Hessian of the
        contracted scalar T̂."""
        w = self.closed_form_weights
        if w is not None:
            return self.kernel.data_mass(q, w.X, w.A)
        return jax.hessian(self._kinetic_energy_gp, argnums=1)(q, jnp.zeros_like(q))

    def _potential_energy_gp(self, q):
        return self.functional_mean(potential_energy_functional(q))[0]

    def _non_inertial_gp(self, q, dq):
        """GP part of ĝ + τ̂_f + ê: the non-inertial covariances over the data contracted with
        the weights as they are formed (:meth:`~lagrangian_gp.kernels.LagrangianKernel.static_weighted`),
        plus the virtual observations' - one pass."""
        w = self.closed_form_weights
        if w is None:
            return self.functional_mean(static_functional(q, dq))
        kernel = self.kernel
        out = kernel.static_weighted((q, dq), w.X[:2], w.A)
        if self.cfg.gravity_constraints:
            out = out + kernel.virtual_cross((q, dq)) @ w.virtual
        return out

    # ------------------------------------------------------------------ one state (traceable)
    def _torque_cross_and_covariance(self, q, dq, ddq):
        C = self.torque_observation_cross(q, dq, ddq)
        x = (q, dq, ddq)
        return C, self._reduced_covariance(C, self.kernel.torque_block(x, x))

    def torque_covariance_at(self, q, dq, ddq):
        """Σ_τ(x) = K(x, x) − (CR)(CR)ᵀ at one state, (n, n): what the adaptive observers use."""
        return self._torque_cross_and_covariance(q, dq, ddq)[1]

    def torque_at(self, q, dq, ddq) -> Gaussian:
        """Posterior of the latent torque at one state (see :meth:`torque`)."""
        C, cov = self._torque_cross_and_covariance(q, dq, ddq)
        return Gaussian(self.plus_prior(C @ self.alpha, "torque", q, dq, ddq), cov)

    @property
    def noise(self) -> AbstractNoise:
        """The observation-noise model of the prior this posterior was conditioned with
        (``noise_model``); when that is ``None``, white torque noise ``noise_tau`` and acceleration
        noise ``noise_ddq`` (:class:`~lagrangian_gp.posterior.noise.ConstantNoise`). ``noise_tau``
        and ``noise_ddq`` are always the noise model's white floor."""
        if self.noise_model is not None:
            return self.noise_model
        return ConstantNoise(jnp.asarray(self.noise_tau), jnp.asarray(self.noise_ddq))

    def predictive_torque_at(self, q, dq, ddq) -> Gaussian:
        """Predictive distribution of a torque *measurement* at one state (see
        :meth:`predictive_torque`)."""
        g = self.torque_at(q, dq, ddq)
        return Gaussian(g.mean, g.cov + _noise_blocks_of(self, q[None], dq[None], ddq[None])[0])

    def torque_mean_at(self, q, dq, ddq):
        """Posterior-mean torque at one state, (n,)."""
        return self.plus_prior(self.torque_observation_cross(q, dq, ddq) @ self.alpha, "torque", q, dq, ddq)

    def mass_matrix_at(self, q):
        """M̂(q) at one configuration, (n, n).

        The Hessian of the posterior kinetic energy; its upper triangle is mirrored so that M̂
        is exactly symmetric whatever XLA fuses (0.5 (m + mᵀ) is not, under vmap: m_ij and m_ji
        come from different instruction sequences)."""
        return _mirror_upper(self.plus_prior(self._mass_matrix_gp(q), "mass_matrix", q))

    def mass_matrix_distribution_at(self, q) -> Gaussian:
        n = self.n_dof
        m, c = self.functional_distribution(mass_functional(q))
        m = self.plus_prior(m.reshape(n, n), "mass_matrix", q)
        return Gaussian(0.5 * (m + m.T), c)

    def coriolis_matrix_at(self, q, dq):
        return self.plus_prior(mechanics.coriolis_matrix(self._kinetic_energy_gp)(q, dq), "coriolis_matrix", q, dq)

    def gravity_distribution_at(self, q) -> Gaussian:
        m, c = self.functional_distribution(gravity_functional(q))
        return Gaussian(self.plus_prior(m, "gravity", q), c)

    def gravity_at(self, q):
        # zero (and cheap) when the kernel has no potential latent
        return self.plus_prior(jax.grad(self._potential_energy_gp)(q), "gravity", q)

    def friction_distribution_at(self, dq) -> Gaussian:
        m, c = self.functional_distribution(friction_functional(dq))
        return Gaussian(self.plus_prior(m, "friction", dq), c)

    def friction_at(self, dq):
        return self.plus_prior(self.functional_mean(friction_functional(dq)), "friction", dq)

    def additive_distribution_at(self, q, dq) -> Gaussian:
        return Gaussian(*self.functional_distribution(additive_functional(q, dq)))

    def kinetic_energy_at(self, q, dq):
        return self.plus_prior(self._kinetic_energy_gp(q, dq), "kinetic_energy", q, dq)

    def potential_energy_at(self, q):
        return self.plus_prior(self._potential_energy_gp(q), "potential_energy", q)

    def non_inertial_torque_at(self, q, dq):
        """ĝ + τ̂_f + ê at one state: every non-inertial torque but the Coriolis one."""
        out = self._non_inertial_gp(q, dq)
        if self.prior is not None:
            out = out + self.prior.gravity(q) + self.prior.friction(dq)
        return out

    def observer_terms(self, q, dq):
        """(M̂, p, η̂, n̂) of a momentum-observer update at one state
        (:func:`lagrangian_gp.mechanics.observer_terms`), from the posterior means. With
        closed-form weights the GP part's momentum terms are
        :meth:`~lagrangian_gp.kernels.LagrangianKernel.data_momentum` (the derivatives of T̂ in closed
        form) and the prior's from its ``momentum_terms`` (closed form for the serial chains); the
        terms are linear in T̂."""
        rest = self.non_inertial_torque_at(q, dq)
        w = self.closed_form_weights
        if w is None:
            return mechanics.observer_terms(self.kinetic_energy_at, self.mass_matrix_at(q), rest)(q, dq)
        M, dT_dq, Mdot_dq = self.kernel.data_momentum(q, dq, w.X, w.A)
        p, c = M @ dq, Mdot_dq - dT_dq
        if self.prior is not None:
            p_prior, dT_prior, c_prior = self.prior.momentum_terms(q, dq)
            M, p, dT_dq, c = M + self.prior.mass_matrix(q), p + p_prior, dT_dq + dT_prior, c + c_prior
        return mechanics.assemble_observer_terms(_mirror_upper(M), p, dT_dq, c, rest)

    def nonlinear_effects_at(self, q, dq):
        """Ĉ dq + ĝ + τ̂_f + ê (the torque at zero acceleration), from the posterior energies."""
        return mechanics.momentum_terms(self.kinetic_energy_at)(q, dq)[2] + self.non_inertial_torque_at(q, dq)

    def forward_dynamics_at(self, q, dq, tau):
        return mechanics.forward_dynamics(self.mass_matrix_at(q), self.nonlinear_effects_at(q, dq), tau)

    # ------------------------------------------------------------------ public, batched API
    @QueryMethod
    def torque(self, q, dq, ddq) -> Gaussian:
        """Posterior of the latent joint torque τ(q, dq, ddq) (noise excluded) [Nm].

        Returns:
            ``Gaussian(mean (…, n), cov (…, n, n))``: mean ``M̂ ddq + Ĉ dq + ĝ + τ̂_f + ê`` and
            the full torque covariance Σ_τ(x) used by the adaptive observers.
        """
        return query(self, "torque", _TORQUE, q=q, dq=dq, ddq=ddq)

    @QueryMethod
    def predictive_torque(self, q, dq, ddq) -> Gaussian:
        """Predictive distribution of a measured joint torque at (q, dq, ddq) [Nm]: the posterior
        torque of :meth:`torque` (mean, Σ_τ) plus the observation noise of the model's prior there
        (:attr:`noise`: the torque noise and the acceleration noise through the prior's inertia,
        as in conditioning). What a held-out torque sample scatters with: its ±2σ band is the one
        to compare measured torques with.

        Returns:
            ``Gaussian(mean (…, n), cov (…, n, n))``; the mean is :meth:`torque`'s.
        """
        return query(self, "predictive_torque", _PREDICTIVE, q=q, dq=dq, ddq=ddq)

    def observation_noise(self, q, dq, ddq):
        """The noise of a torque measurement at the states, (…, n, n) [Nm²]: the noise model's
        blocks (torque noise plus the acceleration noise through the prior's inertia), what
        :meth:`predictive_torque` adds to Σ_τ."""
        arrs = [jnp.atleast_2d(jnp.asarray(np.asarray(a, dtype=np.float64))) for a in (q, dq, ddq)]
        out = np.asarray(_noise_blocks(self, *arrs))
        return out if np.ndim(q) > 1 else out[0]

    def torque_noise(self, q, dq, ddq):
        """Covariance of the torque measurement's own noise at the states, (…, n, n) [Nm²] (the
        noise model's torque part: what passes through a momentum observer, which does not
        use q̈)."""
        arrs = [np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, dq, ddq)]
        out = np.asarray(self.noise.torque(self.prior, *arrs))
        return out if np.ndim(q) > 1 else out[0]

    @QueryMethod
    def torque_mean(self, q, dq, ddq):
        """Posterior-mean joint torque only, (…, n) [Nm]: what :meth:`torque` returns as
        ``mean``, without the covariance (one cross-covariance row block, no O(m²) product)."""
        return query(self, "torque_mean", _TORQUE_MEAN, q=q, dq=dq, ddq=ddq)

    @QueryMethod
    def mass_matrix(self, q):
        """Posterior mean M̂(q) [kg m²], (…, n, n); symmetric by construction."""
        return query(self, "mass_matrix", _MASS, q=q)

    @QueryMethod
    def mass_matrix_distribution(self, q) -> Gaussian:
        """Posterior of M̂(q): mean (…, n, n) and covariance of vec(M) (row-major), (…, n², n²)."""
        return query(self, "mass_matrix_distribution", _MASS_DIST, q=q)

    @QueryMethod
    def coriolis_matrix(self, q, dq):
        """Posterior-mean Coriolis matrix Ĉ(q, dq) in Christoffel form, (…, n, n)."""
        return query(self, "coriolis_matrix", _CORIOLIS, q=q, dq=dq)

    @QueryMethod
    def gravity(self, q):
        """Posterior-mean potential torque ĝ(q) = ∂(Ĝ + Û)/∂q [Nm], (…, n)."""
        return query(self, "gravity", _GRAVITY, q=q)

    @QueryMethod
    def gravity_distribution(self, q) -> Gaussian:
        """Posterior of g(q): mean (…, n), covariance (…, n, n)."""
        return query(self, "gravity_distribution", _GRAVITY_DIST, q=q)

    @QueryMethod
    def friction(self, dq):
        """Posterior-mean friction torque τ̂_f(dq) [Nm], (…, n)."""
        return query(self, "friction", _FRICTION, dq=dq)

    @QueryMethod
    def friction_distribution(self, dq) -> Gaussian:
        """Posterior of τ_f(dq): mean (…, n), covariance (…, n, n)."""
        return query(self, "friction_distribution", _FRICTION_DIST, dq=dq)

    @QueryMethod
    def additive_distribution(self, q, dq) -> Gaussian:
        """Posterior of the additive (transmission) GPs ê(q, dq): mean (…, n), cov (…, n, n)."""
        return query(self, "additive_distribution", _ADDITIVE_DIST, q=q, dq=dq)

    @QueryMethod
    def kinetic_energy(self, q, dq):
        """Posterior-mean kinetic energy T̂(q, dq) [J], exactly quadratic in dq, shape (…)."""
        return query(self, "kinetic_energy", _KINETIC, q=q, dq=dq)

    @QueryMethod
    def potential_energy(self, q):
        """Posterior-mean potential energy Ĝ(q) + Û(q) [J], shape (…)."""
        return query(self, "potential_energy", _POTENTIAL, q=q)

    @QueryMethod
    def forward_dynamics(self, q, dq, tau):
        """Learned forward dynamics ddq = M̂⁻¹(τ − Ĉ dq − ĝ − τ̂_f − ê) [rad/s²], (…, n)."""
        return query(self, "forward_dynamics", _FORWARD, q=q, dq=dq, tau=tau)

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


_TORQUE = jitted_core(lambda m, q, dq, ddq: m.torque_at(q, dq, ddq))
_TORQUE_MEAN = jitted_core(lambda m, q, dq, ddq: m.torque_mean_at(q, dq, ddq))
def _noise_blocks_of(m, q, dq, ddq):
    """The noise model's observation blocks (D, n, n) at the states, for the model's kernel and mean."""
    return m.noise.blocks(m.kernel, m.prior, q, dq, ddq)


_noise_blocks = eqx.filter_jit(_noise_blocks_of)
_PREDICTIVE = jitted_core(lambda m, q, dq, ddq: m.predictive_torque_at(q, dq, ddq))
_MASS = jitted_core(lambda m, q: m.mass_matrix_at(q))
_MASS_DIST = jitted_core(lambda m, q: m.mass_matrix_distribution_at(q))
_CORIOLIS = jitted_core(lambda m, q, dq: m.coriolis_matrix_at(q, dq))
_GRAVITY = jitted_core(lambda m, q: m.gravity_at(q))
_GRAVITY_DIST = jitted_core(lambda m, q: m.gravity_distribution_at(q))
_FRICTION = jitted_core(lambda m, dq: m.friction_at(dq))
_FRICTION_DIST = jitted_core(lambda m, dq: m.friction_distribution_at(dq))
_ADDITIVE_DIST = jitted_core(lambda m, q, dq: m.additive_distribution_at(q, dq))
_KINETIC = jitted_core(lambda m, q, dq: m.kinetic_energy_at(q, dq))
_POTENTIAL = jitted_core(lambda m, q: m.potential_energy_at(q))
_FORWARD = jitted_core(lambda m, q, dq, tau: m.forward_dynamics_at(q, dq, tau))


@eqx.filter_jit
def _simulate(model, q0, dq0, dt, taus):
    return mechanics.rk4_rollout(model.forward_dynamics_at, q0, dq0, dt, taus)


def posterior_record(model) -> tuple[dict, dict]:
    """The header fields and arrays every posterior record has (data, noise, hyperparameters, prior)."""
    header = {
        "kernel": model.cfg.to_dict(),
        "jitter": float(model.jitter),
        "hyperparameters": sorted(model.hyperparameters),
        "meta": model.info,
        "prior": None,
    }
    arrays = {k: np.asarray(getattr(model, k)) for k in ("q", "dq", "ddq", "tau", "noise_tau", "noise_ddq")}
    if model.noise_model is not None and not isinstance(model.noise_model, ConstantNoise):
        if NOISE_MODELS.get(model.noise_model.NAME) is not type(model.noise_model):
            raise ModelFileError(f"a model with the noise model {type(model.noise_model).__name__} cannot be saved: a model file "
                                 f"holds one of {sorted(NOISE_MODELS)} ({', '.join(c.__name__ for c in NOISE_MODELS.values())}).")
        header["noise_model"] = model.noise_model.NAME
        arrays.update(model.noise_model.arrays())
    for k, v in model.hyperparameters.items():
        arrays[f"hp_{k}"] = np.asarray(v)
    if model.prior is not None:
        spec, parr = robot_to_record(model.prior, "prior_")
        header["prior"] = spec
        arrays.update(parr)
    return header, arrays


def record_version(header: dict) -> int:
    """The oldest file-format version that reads a posterior record with ``header`` right: 2 with
    a noise model (a version-1 reader would take its white floor for the whole noise), else 1."""
    return 2 if "noise_model" in header else 1


def read_noise_model(record: ModelRecord, n: int) -> AbstractNoise | None:
    """The noise model a posterior record names (``None`` for white noise, which the arrays
    ``noise_tau``/``noise_ddq`` hold; files written before noise models were recorded)."""
    name = record.field("noise_model", str, optional=True)
    if name is None:
        return None
    if name not in NOISE_MODELS:
        raise ModelFileError(f"{record.source}: unknown noise model {name!r}; this version knows {sorted(NOISE_MODELS)}. "
                             "Upgrade lagrangian_gp or refit the model.")
    cls = NOISE_MODELS[name]
    arrays = {}
    for f in dataclasses.fields(cls):
        v = record.array(f"noise_{f.name}", shape=(n, n) if f.name in ("tau", "ddq") else (n,))
        if not np.all(np.isfinite(v)) or (f.name not in ("tau", "ddq") and np.any(v < 0)):
            raise ModelFileError(f"{record.source}: the noise model's {f.name!r} must be finite and non-negative, got {v.tolist()}.")
        arrays[f"noise_{f.name}"] = v
    return noise_from_arrays(name, arrays)


def read_posterior_record(record: ModelRecord):
    """The checked common content of a posterior record: ``(cfg, hp, prior, X, tau, noise_tau,
    noise_ddq, jitter, meta)`` (:class:`~lagrangian_gp.errors.ModelFileError` if anything is
    missing or malformed)."""
    kernel = record.field("kernel", dict)
    try:
        cfg = KernelConfig.from_dict(kernel)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{record.source}: the header's kernel is not a valid kernel configuration ({exc}).") from None
    names = record.field("hyperparameters", list)
    if not all(isinstance(n, str) for n in names):
        raise ModelFileError(f"{record.source}: the header's hyperparameters must be a list of names, got {names!r:.80}.")
    specs = {s.name: s for s in param_specs(cfg)}
    if sorted(names) != sorted(specs):
        raise ModelFileError(f"{record.source}: the file's hyperparameters {sorted(names)} do not match its kernel's {sorted(specs)}.")
    hp = {}
    for k in names:
        v = record.array(f"hp_{k}", shape=specs[k].shape)
        if np.any(v < specs[k].lo) or np.any(v > specs[k].hi):
            raise ModelFileError(f"{record.source}: hyperparameter {k!r} = {v.tolist()} is outside its bounds [{specs[k].lo}, {specs[k].hi}].")
        hp[k] = jnp.asarray(v)
    n = cfg.n_dof
    q = record.array("q", shape=(None, n))
    D = q.shape[0]
    if D < 1:
        raise ModelFileError(f"{record.source}: the model has no training samples (q has shape {q.shape}).")
    X = (jnp.asarray(q), jnp.asarray(record.array("dq", shape=(D, n))), jnp.asarray(record.array("ddq", shape=(D, n))))
    tau = jnp.asarray(record.array("tau", shape=(D, n)))
    noise_tau = jnp.asarray(record.array("noise_tau", shape=(n, n)))
    noise_ddq = jnp.asarray(record.array("noise_ddq", shape=(n, n)))
    jitter = record.field("jitter", (int, float))
    if not (np.isfinite(jitter) and jitter >= 0):
        raise ModelFileError(f"{record.source}: the jitter must be a finite number >= 0, got {jitter!r}.")
    meta = record.field("meta", dict, optional=True) or {}
    spec = record.field("prior", dict, optional=True)
    prior = None if spec is None else robot_from_record(spec, record, "prior_")
    if prior is not None and prior.n_dof != n:
        raise ModelFileError(f"{record.source}: the prior has {prior.n_dof} joints but the kernel {n}.")
    return cfg, hp, prior, X, tau, noise_tau, noise_ddq, float(jitter), meta
