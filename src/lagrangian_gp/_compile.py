# SPDX-License-Identifier: MIT
"""``filter_jit`` with XLA compiler options for one function, and the options the package uses.

XLA:CPU compiles the exact fit's value-and-gradient (:mod:`lagrangian_gp.fitting`) markedly
faster with its older loop-fusion emitters (``xla_cpu_use_fusion_emitters=False``), for slightly
slower evaluations: a net gain for a program evaluated a few dozen times, a loss for the long
observer scans. So the option is set on that one function, not through ``XLA_FLAGS`` for the
process; ``docs/benchmarks.md`` ("Fit speed") has the measurements.

An option this jaxlib does not know (an older or newer XLA) is dropped at the first call: the
function is then compiled with XLA's defaults, with the same results.
"""

from __future__ import annotations

import equinox as eqx
import jax

__all__ = ["FAST_COMPILE_CPU", "jit_with_options"]

FAST_COMPILE_CPU = {"xla_cpu_use_fusion_emitters": False}
"""Compiler options for a large program evaluated a few dozen times (the exact fit's objective)."""


class _Static:
    """The non-array part of the arguments as a ``jax.jit`` static argument: equal and hashed
    by its tree structure and leaves (what ``eqx.filter_jit`` keys its compiled programs on)."""

    __slots__ = ("tree", "_key")

    def __init__(self, tree):
        leaves, treedef = jax.tree.flatten(tree, is_leaf=lambda x: x is None)
        self.tree, self._key = tree, (treedef, tuple(leaves))

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, _Static) and self._key == other._key


def jit_with_options(fun, compiler_options: dict):
    """Like ``eqx.filter_jit(fun)`` (arrays traced, everything else static), compiled with
    ``compiler_options``; without them if this XLA rejects one."""

    def call(dyn, static):
        return fun(*eqx.combine(dyn, static.tree))

    plain = jax.jit(call, static_argnums=1)
    try:
        tuned = jax.jit(call, static_argnums=1, compiler_options=dict(compiler_options))
    except TypeError:  # a JAX without per-function compiler options
        tuned = None
    state = {"jit": plain if tuned is None else tuned}

    def wrapped(*args):
        dyn, static = eqx.partition(args, eqx.is_array)
        static = _Static(static)
        try:
            return state["jit"](dyn, static)
        except Exception as exc:  # noqa: BLE001 - only XLA's unknown-option error is handled
            if state["jit"] is plain or "compile option" not in str(exc):
                raise
            state["jit"] = plain  # this XLA does not know an option: its defaults from now on
            return plain(dyn, static)

    wrapped.__wrapped__ = fun
    wrapped.options_in_use = lambda: state["jit"] is not plain  # False once this XLA rejected one
    return wrapped
