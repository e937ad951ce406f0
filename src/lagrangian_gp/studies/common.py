# SPDX-License-Identifier: MIT
"""Helpers the studies share: progress lines and timing."""

from __future__ import annotations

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
