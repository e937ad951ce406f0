# SPDX-License-Identifier: MIT
r"""What every fitted model answers, and the checked, batched query dispatch they share.

Every model kind a user can fit - the L-GP (exact or sparse), the SE-GP baseline and the
parametric LS / PC-LS models - is an :class:`AbstractTorqueModel`:

* ``torque(q, dq, ddq) -> Gaussian``: the predicted joint torque with its covariance (zero for a
  parametric model, diagonal for the SE-GP, full for the L-GP);
* ``torque_mean(q, dq, ddq)``: the mean alone;
* ``kind``: its short name (``lgp``, ``segp``, ``ls``, ``pcls``), a label for files;
* ``has_covariance``: whether ``torque(...).cov`` carries the model's uncertainty;
* ``observer_model()``: the single-sample Lagrangian model a momentum observer runs on (the
  posterior itself, a parametric chain, or a clear error when the model has no mass matrix);
* ``save(path)`` (and ``to_record()`` for :mod:`lagrangian_gp.io`).

Code that consumes models (the workflow, the CLI, the observers) asks for these capabilities,
never for a model's kind.

Query methods take one sample, shape ``(n_dof,)``, or a batch ``(B, n_dof)`` of NumPy or JAX
arrays. :func:`query` checks them (:mod:`lagrangian_gp._checks`) and calls a jitted core
(:func:`jitted_core`): one compile per method and batch shape; batches above
:data:`BATCH_CHUNK` samples go through in padded chunks of that size.
"""


import abc
import functools
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import records
from ._checks import as_state_array

__all__ = ["Gaussian", "AbstractTorqueModel", "QueryMethod", "JittedCore", "jitted_core", "query", "BATCH_CHUNK"]


class Gaussian(NamedTuple):
    """A Gaussian marginal: ``mean`` (..., m) and ``cov`` (..., m, m); batched per sample."""

    mean: jax.Array
    """Mean."""
    cov: jax.Array
    """Covariance (per sample for batched queries)."""


class QueryMethod:
    """A method whose lookup on an instance is a ``functools.partial``, not equinox's
    ``BoundMethod`` module (equinox wraps every bound method into a pytree, which costs tens of
    microseconds per lookup: too much for a query a 1 kHz loop makes once per sample). For the
    public query methods, which are never passed to a JAX transform themselves (their jitted
    cores are). On the class the plain function is returned, with its name, doc and signature."""

    def __init__(self, fn):
        self.fn = fn
        functools.update_wrapper(self, fn)

    def __get__(self, obj, objtype=None):
        return self.fn if obj is None else functools.partial(self.fn, obj)


class AbstractTorqueModel(eqx.Module):
    """The protocol of every fitted model (see the module docstring)."""

    n_dof: eqx.AbstractVar[int]
    has_covariance: eqx.AbstractClassVar[bool]
    """Whether ``torque(...).cov`` is the model's predictive covariance (False: it is zero)."""

    @property
    @abc.abstractmethod
    def kind(self) -> str:
        """The model kind's short name, as the CLI's ``--model`` and result files use it:
        ``"lgp"``, ``"segp"``, ``"ls"`` or ``"pcls"``."""

    @abc.abstractmethod
    def torque(self, q, dq, ddq) -> Gaussian:
        """Predicted joint torque [Nm]: ``Gaussian(mean (…, n), cov (…, n, n))``."""

    @abc.abstractmethod
    def torque_mean(self, q, dq, ddq):
        """Predicted mean joint torque [Nm], (…, n)."""

    @abc.abstractmethod
    def observer_model(self):
        """The single-sample Lagrangian model a momentum observer runs on: anything with
        ``n_dof`` and ``observer_terms(q, dq)`` (an :class:`~lagrangian_gp.robots.AbstractRobot`
        or an L-GP posterior). Raises ``ValueError`` when the model has no mass matrix."""

    @abc.abstractmethod
    def to_record(self) -> records.ModelRecord:
        """The model as a :class:`~lagrangian_gp.records.ModelRecord` (header + arrays)."""

    def save(self, path, *, overwrite: bool = False, extra: dict | None = None) -> None:
        """Write the model to a ``.npz`` file (arrays + a JSON header, no pickle); read it back
        with :func:`lagrangian_gp.load`. Refuses to replace an existing file unless
        ``overwrite=True``; an interrupted save leaves any old file intact. ``extra``: a
        JSON-able dict stored with the model (the CLI keeps the preprocessing there)."""
        records.write_record(path, self.to_record(), overwrite=overwrite, extra=extra)


class JittedCore(NamedTuple):
    """A single-sample function ``fn(model, *arrays)`` jitted once as is and once vmapped."""

    single: Callable
    batched: Callable


def jitted_core(fn) -> JittedCore:
    """Jit ``fn(model, *arrays)`` for one sample and, vmapped over the arrays, for a batch.

    Plain ``jax.jit``: every leaf of the models is an array or a Python number (their static
    structure is in static fields), and ``jax.jit`` dispatches faster than ``eqx.filter_jit``.
    """
    n_arrays = fn.__code__.co_argcount - 1
    return JittedCore(jax.jit(fn), jax.jit(jax.vmap(fn, in_axes=(None,) + (0,) * n_arrays)))


# Batches are evaluated in padded chunks of this many samples: one compile serves every batch
# size above it, and the per-pair intermediates stay in cache (docs/benchmarks.md).
BATCH_CHUNK = 128


def query(model, name: str, core: JittedCore, **arrays):
    """Check the inputs of the public method ``name`` and dispatch its jitted ``core``, single or
    batched. A module-level function, not a method, for the reason of :class:`QueryMethod`."""
    n = model.n_dof
    arrs = [as_state_array(f"{name}: {nm}", a, n) for nm, a in arrays.items()]
    if len({a.shape for a in arrs}) != 1:
        raise ValueError(
            f"{name}: inputs must have equal shapes, got "
            + ", ".join(f"{nm}.shape={a.shape}" for nm, a in zip(arrays, arrs))
        )
    if arrs[0].ndim == 1:
        return core.single(model, *arrs)
    B = arrs[0].shape[0]
    if B <= BATCH_CHUNK:
        return core.batched(model, *arrs)
    pad = (-B) % BATCH_CHUNK
    padded = [np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a for a in arrs]
    outs = [core.batched(model, *(a[i : i + BATCH_CHUNK] for a in padded)) for i in range(0, B + pad, BATCH_CHUNK)]
    # joined on the host: a jnp.concatenate of B / BATCH_CHUNK chunks and the slice [:B] would
    # each compile one XLA call per batch size
    return jax.tree.map(lambda *xs: jnp.asarray(np.concatenate([np.asarray(x) for x in xs])[:B]), *outs)
