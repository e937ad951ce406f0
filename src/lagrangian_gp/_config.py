# SPDX-License-Identifier: MIT
"""Setting JAX up for the package, explicitly: :func:`configure` (nothing happens at import).

The package fits and evaluates in float64 (a Gram matrix of a few hundred torque observations
has a condition number of 10⁶-10¹⁰: float32 cannot factorise it). JAX's default is float32, and
the switch is process-wide, so the package does not flip it at import: the ``lgp`` command calls
:func:`configure` at its start, and a Python program calls it once after importing the package.
``fit``, ``fit_sparse``, ``load`` and the observers check that float64 is on and raise
:class:`~lagrangian_gp.errors.ConfigurationError` naming the call otherwise, never running in
float32 silently.
"""

from __future__ import annotations

from pathlib import Path

import jax

from ._cache import enable_compilation_cache
from .errors import ConfigurationError

__all__ = ["configure", "check_float64"]


def configure(*, compilation_cache: bool = True) -> Path | None:
    """Enable float64 in JAX (``jax_enable_x64``) and, unless ``compilation_cache=False``, the
    package's persistent compilation cache (:mod:`lagrangian_gp._cache`: compile once per
    machine; ``LAGRANGIAN_GP_CACHE_DIR`` moves or disables it). Call it once, before any JAX
    array is made; calling it again does nothing new. Returns the cache folder, or ``None``."""
    jax.config.update("jax_enable_x64", True)
    return enable_compilation_cache() if compilation_cache else None


def check_float64(what: str) -> None:
    """Raise :class:`ConfigurationError` if JAX runs in float32 (``what`` names the caller)."""
    if not jax.config.jax_enable_x64:
        raise ConfigurationError(
            f"{what} needs JAX in float64, which is off: call lagrangian_gp.configure() once after importing the package "
            "(it enables jax_enable_x64 and the compilation cache), before making any JAX array"
        )
