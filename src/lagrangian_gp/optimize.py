# SPDX-License-Identifier: MIT
r"""Hyperparameter optimisation shared by every model: packing and L-BFGS.

The optimiser works on an unconstrained flat vector ``u``; :func:`unpack` maps it to the
constrained (physical) hyperparameters block by block (:class:`~lagrangian_gp.kernels.ParamSpec`:
``lo + (hi - lo)·sigmoid(u)``, in log space for scales), so every box bound holds by
construction. :func:`lbfgs` minimises a value-and-gradient function with SciPy's L-BFGS-B.
"""

from __future__ import annotations

import functools
import sys

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

from .errors import NumericalError
from .kernels import ParamSpec

__all__ = ["pack", "unpack", "lbfgs", "REJECTED"]

REJECTED = 1e25
"""The objective value returned for a trial point where the model cannot be evaluated (a Gram
matrix that is not positive definite): the line search then backtracks."""


def unpack(u, specs: list[ParamSpec]) -> dict:
    """Unconstrained flat vector -> dict of constrained hyperparameters."""
    return _unpack(u, tuple(specs))


def pack(hp: dict, specs: list[ParamSpec]):
    """Dict of constrained hyperparameters -> unconstrained flat vector."""
    return _pack({s.name: hp[s.name] for s in specs}, tuple(specs))


# One compiled program per set of blocks (inside a traced objective they are inlined): called
# eagerly, the dozen element-wise operations per block would each be compiled on first use.
@functools.partial(jax.jit, static_argnums=1)
def _unpack(u, specs: tuple[ParamSpec, ...]) -> dict:
    out, i = {}, 0
    for s in specs:
        k = int(np.prod(s.shape))
        out[s.name] = s.to_constrained(u[i : i + k].reshape(s.shape))
        i += k
    return out


@functools.partial(jax.jit, static_argnums=1)
def _pack(hp: dict, specs: tuple[ParamSpec, ...]):
    return jnp.concatenate([jnp.ravel(s.to_unconstrained(hp[s.name])) for s in specs])


def lbfgs(value_and_grad, u0, max_iter: int, *, progress: bool = False, label: str = "fit", bounds=None):
    """Minimise ``value_and_grad(u) -> (value, gradient)`` from ``u0`` with L-BFGS-B.

    Trial points where the value or gradient is not finite (a failed Cholesky factorisation)
    are rejected with :data:`REJECTED`, so the line search backtracks. ``bounds``: SciPy's
    ``[(lo, hi), ...]`` box per entry of ``u`` (``None``: unbounded, the packed parametrisation
    of :func:`unpack` needs none).

    Returns:
        SciPy's ``OptimizeResult``.

    Raises:
        NumericalError: if no evaluated point had a finite objective.
    """
    state = {"last_grad": np.zeros_like(u0), "it": 0, "best": np.inf}

    def fun(u):
        v, g = value_and_grad(jnp.asarray(u))
        v, g = float(v), np.asarray(g, dtype=np.float64)
        if not (np.isfinite(v) and np.all(np.isfinite(g))):
            return REJECTED, state["last_grad"]
        state["last_grad"] = g
        state["best"] = min(state["best"], v)
        return v, g

    def cb(_):
        state["it"] += 1
        if progress and (state["it"] % 10 == 0 or state["it"] == 1):
            print(f"  [lgp {label}] iter {state['it']:4d}/{max_iter}  objective {state['best']:.6g}", file=sys.stderr, flush=True)

    res = scipy.optimize.minimize(fun, u0, jac=True, method="L-BFGS-B", callback=cb, bounds=bounds,
                                  options={"maxiter": max_iter})
    if not np.isfinite(res.fun) or res.fun >= REJECTED:
        raise NumericalError(
            "hyperparameter optimisation found no point where the Gram matrix is positive "
            "definite; increase `jitter` or the noise, or give other initial hyperparameters."
        )
    return res
