# SPDX-License-Identifier: MIT
"""Helpers the studies share: progress lines and timing."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time

import numpy as np

__all__ = ["progress", "time_call"]


def progress(tag: str, msg: str, t0: float) -> None:
    """Print ``  [tag] msg (elapsed s)`` to stdout, flushed (long studies show their progress)."""
    print(f"  [{tag}] {msg} ({time.perf_counter() - t0:.1f} s)", flush=True)


def time_call(fn, repeats: int) -> dict:
    """Wall-clock of ``fn()`` over ``repeats`` calls after one warm-up: median, 25/75/99 % [µs]."""
    fn()  # compile / warm
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    ts = np.asarray(ts) * 1e6
    p25, p75, p99 = np.percentile(ts, [25, 75, 99])
    return {"median_us": float(np.median(ts)), "p25_us": float(p25), "p75_us": float(p75), "p99_us": float(p99), "repeats": repeats}


def _mapped_regions() -> tuple[int, int]:
    """(memory mappings of this process, the kernel's limit ``vm.max_map_count``); (0, 0) where
    ``/proc`` does not say (not Linux)."""
    try:
        with open("/proc/self/maps") as fh:
            n = sum(1 for _ in fh)
        with open("/proc/sys/vm/max_map_count") as fh:
            return n, int(fh.read().strip())
    except (OSError, ValueError):
        return 0, 0


def return_freed_memory() -> bool:
    """Give the memory that Python and XLA have freed back to the operating system (glibc's
    ``malloc_trim(0)``, after a garbage collection); ``False`` where the C library has no such
    call (not glibc).

    glibc keeps freed heap memory for reuse: a process that ran the two-link reproductions held
    1.9 GB after ``jax.clear_caches`` and a garbage collection although nothing used it, and
    0.5 GB after the trim. Calling this between long stages (after
    :func:`release_compiled_programs`) keeps the resident memory of a long process near what it
    uses."""
    gc.collect()
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
    except (OSError, AttributeError):
        return False
    trim.argtypes = [ctypes.c_size_t]
    trim(0)
    return True


def resident_gb() -> float:
    """This process's resident memory [GB] (Linux ``/proc``; 0.0 elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e9
    except (OSError, ValueError, IndexError):
        return 0.0


def release_compiled_programs(fraction: float = 0.5, max_resident_gb: float | None = None) -> bool:
    """Drop JAX's compiled programs (``jax.clear_caches``) when this process holds more than
    ``fraction`` of the memory mappings the kernel allows, or (with ``max_resident_gb``) more
    resident memory than that.

    Every XLA:CPU executable keeps about 20 memory mappings alive while its function is cached; a
    long process that compiles thousands of programs (a test suite, every reproduction in one
    run) reaches Linux's default ``vm.max_map_count`` of 65 530 and then crashes inside XLA (a
    segmentation fault). JAX's caches also keep memory alive (the two-link ``coverage``
    reproduction leaves 1.1 GB that only ``jax.clear_caches`` frees). Dropping the caches
    releases both; functions used again are recompiled (from the persistent compilation cache
    when it is on). Returns whether the caches were dropped."""
    n, limit = _mapped_regions()
    near_maps = limit > 0 and n > fraction * limit
    if not near_maps and not (max_resident_gb is not None and resident_gb() > max_resident_gb):
        return False
    import jax

    jax.clear_caches()
    gc.collect()
    return True
