# SPDX-License-Identifier: MIT
r"""The unconditioned L-GP as one object: :class:`LagrangianPrior`.

A prior over robot dynamics is the latent GPs (kinetic and potential energy, friction, additive
transmission terms: :mod:`lagrangian_gp.kernels.latent`, each a module whose fields are its
hyperparameters), the parametric mean robot (a rigid-body model, or none), the observation
noise (:class:`~lagrangian_gp.posterior.noise.AbstractNoise`) and the Gram jitter. Conditioning it
on data gives a posterior (paper eq. 13):

.. code-block:: python

    prior = LagrangianPrior.build(hp, KernelConfig(n_dof=2), noise=ConstantNoise(S_tau, S_ddq))
    model = prior.condition((q, dq, ddq, tau))              # exact: LagrangianGP
    sparse = prior.condition_sparse((q, dq, ddq, tau), Z)   # SparseLagrangianGP
    lml = prior.log_marginal_likelihood((q, dq, ddq, tau))

:func:`lagrangian_gp.fit` optimises the unconstrained parameters of
:func:`lagrangian_gp.fitting.build_prior` (the pattern of tinygp's ``build_gp``), and
``LagrangianPrior.of(model)`` gives back the prior a fitted model was conditioned with.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..errors import OptionError
from ..kernels import (
    AdditiveLatent,
    FrictionLatent,
    KernelConfig,
    KineticLatent,
    LagrangianKernel,
    PotentialLatent,
    latents_of,
)
from ..robots.base import AbstractRobot
from .base import AbstractPosterior
from .exact import LagrangianGP, condition, factorize, observation_system
from .noise import AbstractNoise, ConstantNoise, prior_torque, recorded_noise
from .sparse import CHUNK, SparseLagrangianGP, condition_sparse, sparse_objective

__all__ = ["LagrangianPrior"]


def _as_data(data):
    """``(X, tau)`` of a data tuple ``(q, dq, ddq, tau)`` (arrays (D, n))."""
    if not (isinstance(data, (tuple, list)) and len(data) == 4):
        raise OptionError(f"data must be a tuple (q, dq, ddq, tau) of (D, n) arrays, got {type(data).__name__}")
    q, dq, ddq, tau = (jnp.asarray(a) for a in data)
    return (q, dq, ddq), tau


class LagrangianPrior(eqx.Module):
    """The L-GP before data: latent GPs, mean robot, observation noise and jitter (see the module
    docstring). A final module: every field is a pytree leaf or module except the static
    :class:`~lagrangian_gp.kernels.KernelConfig`, so a prior can be built inside a jitted
    objective from traced hyperparameters."""

    cfg: KernelConfig = eqx.field(static=True)
    kinetic: KineticLatent
    potential: PotentialLatent | None
    friction: FrictionLatent | None
    additive: AdditiveLatent | None
    mean: AbstractRobot | None
    noise: AbstractNoise
    jitter: float | jax.Array

    @classmethod
    def build(cls, hyperparameters: dict, cfg: KernelConfig, *, mean: AbstractRobot | None = None,
              noise: AbstractNoise | None = None, jitter=1e-8) -> LagrangianPrior:
        """The prior of configuration ``cfg`` with the flat hyperparameter dict ``hyperparameters``
        (constrained values; names from :func:`~lagrangian_gp.kernels.param_specs`), the mean
        robot ``mean`` (or none), the noise model ``noise`` (default white 0.1 I torque and
        acceleration noise, the defaults of :func:`lagrangian_gp.fit`) and ``jitter`` [Nm²]."""
        if noise is None:
            eye = jnp.eye(cfg.n_dof)
            noise = ConstantNoise(0.1 * eye, 0.1 * eye)
        kinetic, potential, friction, additive = latents_of(dict(hyperparameters), cfg)
        return cls(cfg=cfg, kinetic=kinetic, potential=potential, friction=friction, additive=additive, mean=mean, noise=noise,
                   jitter=jitter)

    @classmethod
    def of(cls, model: AbstractPosterior) -> LagrangianPrior:
        """The prior a fitted model (exact or sparse) was conditioned with: its kernel and
        hyperparameters, mean robot (``model.prior``), noise (``model.noise``) and jitter."""
        if not isinstance(model, AbstractPosterior):
            raise OptionError(f"LagrangianPrior.of needs a fitted L-GP (exact or sparse), got {type(model).__name__}")
        return cls.build(model.hyperparameters, model.cfg, mean=model.prior, noise=model.noise, jitter=model.jitter)

    @property
    def n_dof(self) -> int:
        return self.cfg.n_dof

    @property
    def kernel(self) -> LagrangianKernel:
        """The latents as one kernel object (every covariance block of the prior)."""
        return LagrangianKernel(self.cfg, self.kinetic, self.potential, self.friction, self.additive)

    @property
    def hyperparameters(self) -> dict:
        """The latents' blocks as one flat ``{name: array}`` dict (what the kernels take)."""
        return self.kernel.hyperparameters()

    def mean_torque(self, q, dq, ddq):
        """The mean robot's torque at each state, (D, n) (zero without a mean robot)."""
        return jax.vmap(lambda a, b, c: prior_torque(self.mean, a, b, c))(q, dq, ddq)

    def noise_blocks(self, q, dq, ddq):
        """The (D, n, n) observation-noise covariance of torque samples at the states."""
        return self.noise.blocks(self.kernel, self.mean, q, dq, ddq)

    def observation_system(self, data):
        """``(A, y)``: the covariance of every observation of ``data`` (torque samples, then the
        virtual observations of the potential) and the targets (torques less the mean)."""
        X, tau = _as_data(data)
        return observation_system(self.hyperparameters, self.cfg, self.mean, self.noise, X, tau, self.jitter)

    def log_marginal_likelihood(self, data):
        """log p(τ | q, dq, ddq) of the data's torques under the prior (with the virtual
        observations): −½ yᵀA⁻¹y − ½ log|A| − ½ N log 2π, N observations (GPML eq. 2.30)."""
        A, y = self.observation_system(data)
        L, alpha, _ = factorize(A, y)
        return -(0.5 * y @ alpha + jnp.sum(jnp.log(jnp.diag(L))) + 0.5 * y.shape[0] * jnp.log(2 * jnp.pi))

    def white_noise(self, what: str = "this operation") -> ConstantNoise:
        """The prior's noise if it is white (:class:`ConstantNoise`: what the trajectory objective
        supports), else an OptionError that names ``what`` needed it."""
        if not isinstance(self.noise, ConstantNoise):
            raise OptionError(f"{what} supports white torque and acceleration noise only (ConstantNoise); "
                              f"this prior's noise is {type(self.noise).__name__}")
        return self.noise

    def condition(self, data, *, meta: dict | None = None, factor=None) -> LagrangianGP:
        """The exact posterior on ``data = (q, dq, ddq, tau)`` (every torque observation).
        ``factor``: the ``(L, alpha, ratio)`` of :func:`~lagrangian_gp.posterior.exact.factorize`
        for exactly this prior and data (a fit's last objective evaluation)."""
        X, tau = _as_data(data)
        noise = self.noise
        return condition(self.hyperparameters, self.cfg, X, tau, prior=self.mean, noise_tau=noise.tau, noise_ddq=noise.ddq,
                         jitter=float(self.jitter), meta=meta, factor=factor, noise=noise)

    def condition_mean(self, data) -> LagrangianGP:
        """The exact posterior's *mean* on ``data``, as a traceable function of the prior (inside
        ``jit`` or ``grad``): the weights α only, no covariance factor. Its covariance queries
        raise (what the trajectory search differentiates needs the mean dynamics alone)."""
        X, tau = _as_data(data)
        A, y = self.observation_system(data)
        _, alpha, _ = factorize(A, y)
        noise = self.noise
        q, dq, ddq = X
        return LagrangianGP(cfg=self.cfg, hyperparameters=self.hyperparameters, prior=self.mean, q=q, dq=dq, ddq=ddq, tau=tau,
                            noise_tau=noise.tau, noise_ddq=noise.ddq, jitter=self.jitter, alpha=alpha,
                            chol_inv=jnp.zeros((0, 0), dtype=A.dtype), meta="{}", cov_blocks=None,
                            noise_model=recorded_noise(noise))

    def condition_sparse(self, data, inducing: dict, *, approximation: str = "vfe", chunk: int = CHUNK, devices=None,
                         meta: dict | None = None) -> SparseLagrangianGP:
        """The sparse posterior on every sample of ``data`` with the inducing inputs ``inducing``
        (``{block: array}``, e.g. from :func:`~lagrangian_gp.posterior.sparse.select_inducing`)."""
        X, tau = _as_data(data)
        noise = self.noise
        return condition_sparse(self.hyperparameters, self.cfg, X, tau, inducing, prior=self.mean, noise_tau=noise.tau,
                                noise_ddq=noise.ddq, jitter=float(self.jitter), approximation=approximation, meta=meta,
                                chunk=chunk, devices=devices, noise=noise)

    def sparse_objective(self, data, inducing: dict, *, approximation: str = "vfe", chunk: int = CHUNK, devices=None):
        """The sparse fit's objective on ``data`` (negative VFE bound or FITC likelihood per
        observation; :func:`~lagrangian_gp.posterior.sparse.sparse_objective`)."""
        X, tau = _as_data(data)
        return sparse_objective(self.hyperparameters, self.cfg, self.mean, inducing, X, tau, None, None, self.jitter,
                                approximation, chunk, devices, noise=self.noise)
