# SPDX-License-Identifier: MIT
r"""The observation model shared by the exact and the sparse posterior: prior mean and noise.

For each training sample d (paper eqs. 4, 10),

.. math:: \tau_d = m_\tau(x_d) + \mathcal L_{x_d} T + \nabla V(q_d) + \tau_f(\dot q_d) + e(q_d,\dot q_d)
          + \epsilon_d,

with :math:`m_\tau` the parametric prior mean (a robot model, or zero) and
:math:`\epsilon_d \sim \mathcal N(0, \Sigma_n(x_d))`: a noise model (:class:`AbstractNoise`;
:class:`ConstantNoise` with :func:`noise_blocks`) gives these blocks.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..kernels import KernelConfig, LagrangianKernel

__all__ = ["AbstractNoise", "ConstantNoise", "StateNoise", "NOISE_MODELS", "noise_from_arrays", "noise_blocks", "mean_noise_blocks",
           "prior_torque", "given_noise", "recorded_noise"]


def prior_torque(prior, q, dq, ddq):
    """The prior mean torque m_τ(x) at one sample: ``prior.torque`` or zero."""
    if prior is None:
        return jnp.zeros_like(q)
    return prior.torque(q, dq, ddq)


def noise_blocks(hp, cfg: KernelConfig, prior, q, noise_tau, noise_ddq):
    r"""Per-sample torque-noise covariance, shape (D, n, n) (``docs/theory.md``, "Noise").

    With measured :math:`\ddot q_m = \ddot q + \zeta`, :math:`\zeta\sim\mathcal N(0, Z)`, the
    torque residual gains :math:`-M(q)\zeta`. Its covariance is approximated by the *prior*
    second moment

    .. math:: \Sigma_n(x_d) = \Sigma_\tau + M_0 Z M_0^\top + \mathbb E[M_{gp} Z M_{gp}^\top],
              \quad \mathbb E[M_{gp}ZM_{gp}^\top]_{ik} = \sum_{jl}\mathrm{cov}(M_{ij},M_{kl})Z_{jl}

    computed exactly from the kinetic kernel (:meth:`~lagrangian_gp.kernels.LagrangianKernel.mass_moment`:
    a closed form, the same at every q). Approximations: the posterior is
    neglected (the prior moment is used), the product :math:`M\zeta` is treated as Gaussian
    and independent of the latent functions, and only diagonal blocks are affected (the
    acceleration noise is white in time).
    """
    return mean_noise_blocks(LagrangianKernel.from_hyperparameters(hp, cfg), prior, q, noise_tau, noise_ddq)


def mean_noise_blocks(kernel: LagrangianKernel, prior, q, noise_tau, noise_ddq):
    """:func:`noise_blocks` for the prior's kernel ``kernel``, (D, n, n)."""
    moment = kernel.mass_moment(q, noise_ddq)  # (D, n, n)
    if prior is not None:
        M0 = jax.vmap(prior.mass_matrix)(q)
        moment = moment + M0 @ noise_ddq @ jnp.swapaxes(M0, -1, -2)
    return noise_tau[None] + 0.5 * (moment + jnp.swapaxes(moment, -1, -2))


class AbstractNoise(eqx.Module):
    """The observation noise of an L-GP: what a torque sample adds to the latent dynamics.

    A noise model gives, for a batch of states ``x = (q, q̇, q̈)``, the covariance blocks of the
    torque observations there (:meth:`blocks`: what conditioning and the marginal likelihood add
    to the Gram matrix) and the torque-sensor part alone (:meth:`torque`: what reaches a momentum
    observer, which does not use q̈). It may use the prior's mean robot (its mass matrix, its
    torque at the states), never the posterior: the noise is part of the prior. Every noise model
    has a white floor: torque noise ``tau`` and acceleration noise ``ddq`` (variances, (n, n)),
    what the observers' white-noise formulas use. Subclasses are final; ``NAME`` is the name a
    model file records, and every field is an array saved as ``noise_<field>``."""

    tau: eqx.AbstractVar[jax.Array]
    ddq: eqx.AbstractVar[jax.Array]
    NAME: ClassVar[str] = ""

    @abc.abstractmethod
    def blocks(self, kernel: LagrangianKernel, mean, q, dq, ddq):
        """The (D, n, n) noise covariance of the torque observations at the states (each (D, n))
        for the prior's kernel ``kernel`` and mean robot ``mean`` (or ``None``)."""

    @abc.abstractmethod
    def torque(self, mean, q, dq, ddq):
        """The (D, n, n) covariance of the torque measurement's own noise at the states."""

    def arrays(self) -> dict:
        """The noise model's fields as ``{"noise_<field>": array}`` (what a model file stores)."""
        return {f"noise_{f.name}": np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}


class ConstantNoise(AbstractNoise):
    r"""White torque noise Σ_τ and acceleration noise Σ_q̈, the same at every state (variances,
    (n, n) each): :meth:`blocks` is :func:`noise_blocks` (Σ_τ plus the acceleration noise through
    the prior's second moment of M), :meth:`torque` is Σ_τ."""

    tau: jax.Array
    ddq: jax.Array
    NAME: ClassVar[str] = "constant"

    def blocks(self, kernel: LagrangianKernel, mean, q, dq, ddq):
        return mean_noise_blocks(kernel, mean, q, self.tau, self.ddq)

    def torque(self, mean, q, dq, ddq):
        return jnp.broadcast_to(self.tau, (q.shape[0],) + self.tau.shape)


class StateNoise(AbstractNoise):
    r"""A torque noise that grows with the motion: the white floor of :class:`ConstantNoise` plus,
    on joint j, the variance

    .. math:: \sigma^2_{\tau,j}\Big[a_j\Big(\frac{\dot q_j}{v_j}\Big)^2 + b_j\Big(\frac{\ddot q_j}{w_j}\Big)^2
              + c_j\Big(\frac{m_{\tau,j}(x)}{t_j}\Big)^2\Big]

    with :math:`\sigma^2_{\tau,j}` the floor's torque variance, :math:`m_\tau` the prior's mean
    robot's torque (never the posterior's), reference magnitudes v, w, t (the data's RMS velocity,
    acceleration and mean torque: ``velocity_scale``, ``acceleration_scale``, ``load_scale``) and
    dimensionless coefficients a, b, c ≥ 0 (``velocity``, ``acceleration``, ``load``) that a fit
    learns with the kernel's hyperparameters (``lagrangian_gp.fit(..., noise_model="state")``).
    It models the part of the error that scales with speed, acceleration and load (friction the
    kernel cannot represent, a signal delay, unmodelled load-dependent losses) as noise, so that
    the predictive covariance is wider where the motion is faster or more loaded. Without a mean
    robot the load term is zero."""

    tau: jax.Array
    ddq: jax.Array
    velocity: jax.Array
    acceleration: jax.Array
    load: jax.Array
    velocity_scale: jax.Array
    acceleration_scale: jax.Array
    load_scale: jax.Array
    NAME: ClassVar[str] = "state"
    COEFFICIENTS: ClassVar[tuple] = ("velocity", "acceleration", "load")

    @classmethod
    def for_data(cls, floor: ConstantNoise, mean, q, dq, ddq, *, coefficient: float = 0.0) -> StateNoise:
        """The noise with the floor ``floor``, reference magnitudes from the data (RMS of each
        joint's velocity, acceleration and mean torque; the largest joint's where one is zero)
        and every coefficient ``coefficient``."""
        def rms(a):
            r = np.sqrt(np.mean(np.asarray(a, dtype=np.float64) ** 2, axis=0))
            return np.where(r > 0, r, max(float(r.max()), 1.0))

        m = np.asarray(jax.vmap(lambda a, b, c: prior_torque(mean, a, b, c))(q, dq, ddq)) if mean is not None else np.ones_like(q)
        n = q.shape[1]
        c = jnp.full((n,), float(coefficient))
        return cls(tau=floor.tau, ddq=floor.ddq, velocity=c, acceleration=c, load=c if mean is not None else jnp.zeros(n),
                   velocity_scale=jnp.asarray(rms(dq)), acceleration_scale=jnp.asarray(rms(ddq)), load_scale=jnp.asarray(rms(m)))

    def variance(self, mean, q, dq, ddq):
        """The state-dependent variance added on each joint, (D, n)."""
        m = jax.vmap(lambda a, b, c: prior_torque(mean, a, b, c))(q, dq, ddq)
        rel = (self.velocity[None] * (dq / self.velocity_scale[None]) ** 2
               + self.acceleration[None] * (ddq / self.acceleration_scale[None]) ** 2
               + self.load[None] * (m / self.load_scale[None]) ** 2)
        return jnp.diagonal(self.tau)[None] * rel

    def blocks(self, kernel: LagrangianKernel, mean, q, dq, ddq):
        v = self.variance(mean, q, dq, ddq)
        return mean_noise_blocks(kernel, mean, q, self.tau, self.ddq) + v[:, :, None] * jnp.eye(q.shape[1], dtype=v.dtype)[None]

    def torque(self, mean, q, dq, ddq):
        v = self.variance(mean, q, dq, ddq)
        return self.tau[None] + v[:, :, None] * jnp.eye(q.shape[1], dtype=v.dtype)[None]

    def with_coefficients(self, values: dict) -> StateNoise:
        """The same noise with the coefficients in ``values`` (``{"noise_velocity": array, ...}``,
        absent names kept)."""
        new = {name: values.get(f"noise_{name}", getattr(self, name)) for name in self.COEFFICIENTS}
        return dataclasses.replace(self, **new)


def given_noise(noise: AbstractNoise | None, noise_tau, noise_ddq) -> AbstractNoise:
    """The noise model a conditioning uses: ``noise`` when given (its white floor then replaces
    ``noise_tau``, ``noise_ddq``), else white noise of those variances."""
    return ConstantNoise(jnp.asarray(noise_tau), jnp.asarray(noise_ddq)) if noise is None else noise


def recorded_noise(noise: AbstractNoise | None) -> AbstractNoise | None:
    """What a posterior keeps as its ``noise_model``: ``None`` for white noise (its
    ``noise_tau``/``noise_ddq`` say it all), else the model."""
    return None if noise is None or isinstance(noise, ConstantNoise) else noise


NOISE_MODELS = {cls.NAME: cls for cls in (ConstantNoise, StateNoise)}
"""The noise models a model file can hold, by the name it records."""


def noise_from_arrays(name: str, arrays: dict) -> AbstractNoise:
    """The noise model ``name`` (:data:`NOISE_MODELS`) from its ``noise_<field>`` arrays."""
    cls = NOISE_MODELS[name]
    return cls(**{f.name: jnp.asarray(arrays[f"noise_{f.name}"]) for f in dataclasses.fields(cls)})
