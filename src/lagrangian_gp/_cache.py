# SPDX-License-Identifier: MIT
"""JAX's persistent compilation cache for the package: compile once per machine, not per process.

Every ``lgp`` command (and every Python process that imports the package) would otherwise
compile its JAX functions from scratch. At import the package points JAX's persistent cache at
:func:`cache_dir`, unless the user has configured one already (``JAX_COMPILATION_CACHE_DIR`` or
``jax.config.jax_compilation_cache_dir``). The folder is ``$LAGRANGIAN_GP_CACHE_DIR`` if set,
else ``$XDG_CACHE_HOME/lagrangian_gp/jax`` (``~/.cache/lagrangian_gp/jax``);
``LAGRANGIAN_GP_CACHE_DIR=off`` (or ``0``, ``none``, empty) disables it. Entries are keyed by
JAX on the computation, the JAX/XLA version and the device: a stale entry is never used. The
folder may be deleted at any time.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

__all__ = ["cache_dir", "enable_compilation_cache", "DISABLED_VALUES"]

DISABLED_VALUES = ("", "0", "off", "none", "false", "no")


def cache_dir() -> Path | None:
    """The compilation cache folder the package uses, or ``None`` when it is disabled."""
    value = os.environ.get("LAGRANGIAN_GP_CACHE_DIR")
    if value is not None:
        return None if value.strip().lower() in DISABLED_VALUES else Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "lagrangian_gp" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` (see the module doc);
    returns the folder, or ``None`` if disabled, already configured by the user, or not
    writable (then JAX compiles in memory as usual)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir:
        return None
    path = cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    # cache every compilation that takes noticeable time; small entries are cheap to keep
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
