# SPDX-License-Identifier: MIT
"""JAX's persistent compilation cache for the package: compile once per machine, not per process.

Every ``lgp`` command (and every Python process that imports the package) would otherwise
compile its JAX functions from scratch. At import the package points JAX's persistent cache at
:func:`cache_dir`, unless the user has configured one already (``JAX_COMPILATION_CACHE_DIR`` or
``jax.config.jax_compilation_cache_dir``). The folder is ``$LAGRANGIAN_GP_CACHE_DIR`` if set
(``default``: the default folder), else ``$XDG_CACHE_HOME/lagrangian_gp/jax``
(``~/.cache/lagrangian_gp/jax``); ``LAGRANGIAN_GP_CACHE_DIR=off`` (or ``0``, ``none``, empty)
disables it. Entries are keyed by JAX on the computation, the JAX/XLA version and the device: a
stale entry is never used. The folder may be deleted at any time.

The cache is bounded (:data:`MAX_SIZE_BYTES`, least-recently-used entries evicted), which also
makes JAX lock the folder (``filelock``) around every read and write, so that parallel processes
can share it (unbounded, JAX writes entries in place while others may read them). Entries
written without the bound (by another JAX setting or an older version) get their access-time
files at import. Without ``filelock`` the cache stays off.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import jax

__all__ = ["cache_dir", "enable_compilation_cache", "DISABLED_VALUES", "MAX_SIZE_BYTES"]

DISABLED_VALUES = ("", "0", "off", "none", "false", "no")
MAX_SIZE_BYTES = 2 * 1024**3
"""Size bound of the cache folder; also what turns on JAX's cross-process file lock."""


def cache_dir() -> Path | None:
    """The compilation cache folder the package uses, or ``None`` when it is disabled."""
    value = os.environ.get("LAGRANGIAN_GP_CACHE_DIR")
    if value is not None and value.strip().lower() in DISABLED_VALUES:
        return None
    if value is not None and value.strip().lower() != "default":
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "lagrangian_gp" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` (see the module doc);
    returns the folder, or ``None`` if disabled, already configured by the user, not
    writable, or ``filelock`` is missing (then JAX compiles in memory as usual)."""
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
    if importlib.util.find_spec("filelock") is None:  # no cross-process lock: no shared cache
        return None
    try:
        _adopt_unbounded_entries(path)
    except Exception:  # noqa: BLE001 - a cache that cannot be prepared is simply not used
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_compilation_cache_max_size", MAX_SIZE_BYTES)
    # cache every compilation that takes noticeable time; small entries are cheap to keep
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def _adopt_unbounded_entries(path: Path) -> None:
    """Give entries written by an unbounded cache (an older version of the package, or JAX
    configured without a size bound: no ``KEY-atime`` file beside ``KEY-cache``) their
    access-time file, from the entry's modification time, so that JAX's bounded cache orders
    them for eviction instead of failing on them. One directory listing per import; the files
    are written under JAX's own lock file."""
    names = {entry.name for entry in path.iterdir()}
    missing = [n[: -len("-cache")] for n in names if n.endswith("-cache") and n[: -len("-cache")] + "-atime" not in names]
    if not missing:
        return
    import filelock

    with filelock.FileLock(str(path / ".lockfile"), timeout=10):
        for key in missing:
            entry, atime = path / f"{key}-cache", path / f"{key}-atime"
            if entry.exists() and not atime.exists():
                atime.write_bytes(int(entry.stat().st_mtime_ns).to_bytes(8, "little"))
