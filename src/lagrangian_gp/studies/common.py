# SPDX-License-Identifier: MIT
"""Helpers the studies share: progress lines and timing."""

from __future__ import annotations

import gc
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


def release_compiled_programs(fraction: float = 0.5) -> bool:
    """Drop JAX's compiled programs (``jax.clear_caches``) when this process holds more than
    ``fraction`` of the memory mappings the kernel allows.

    Every XLA:CPU executable keeps about 20 memory mappings alive while its function is cached; a
    long process that compiles thousands of programs (a test suite, every reproduction in one
    run) reaches Linux's default ``vm.max_map_count`` of 65 530 and then crashes inside XLA (a
    segmentation fault). Dropping the caches releases the mappings; functions used again are
    recompiled. Returns whether the caches were dropped."""
    n, limit = _mapped_regions()
    if limit <= 0 or n <= fraction * limit:
        return False
    import jax

    jax.clear_caches()
    gc.collect()
    return True
