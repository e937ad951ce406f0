# SPDX-License-Identifier: MIT
"""The base of every latent GP of the L-GP prior: :class:`AbstractLatent`."""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .config import KernelConfig

__all__ = ["AbstractLatent", "se"]


def se(x, x2, ls):
    """exp(−½‖(x − x')/ℓ‖²) of one pair of points."""
    r = (x - x2) / ls
    return jnp.exp(-0.5 * jnp.sum(r * r))


class AbstractLatent(eqx.Module):
    """One latent GP of the L-GP prior as a module: its hyperparameters are its fields (constrained,
    physical values, ``None`` where the configuration has no such block), :meth:`evaluate` is
    its covariance function at one pair of points, and the closed forms of the blocks the
    posterior evaluates D times are its other methods. ``NAMES`` maps each field to the name of
    its block in the flat hyperparameter dict (:func:`~lagrangian_gp.kernels.param_specs`)."""

    cfg: eqx.AbstractVar[KernelConfig]
    NAMES: ClassVar[dict] = {}

    @classmethod
    def from_hyperparameters(cls, hp: dict, cfg: KernelConfig):
        """The latent with its blocks taken from the flat dict ``hp`` (absent blocks: ``None``)."""
        return cls(cfg=cfg, **{field: (None if name not in hp else jnp.asarray(hp[name])) for field, name in cls.NAMES.items()})

    def hyperparameters(self) -> dict:
        """The latent's blocks as a flat ``{name: array}`` dict (the fields that are set)."""
        return {name: getattr(self, field) for field, name in self.NAMES.items() if getattr(self, field) is not None}

    @abc.abstractmethod
    def evaluate(self, x, x2):
        """The latent's covariance function at one pair of points."""
