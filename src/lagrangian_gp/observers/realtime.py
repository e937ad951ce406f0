# SPDX-License-Identifier: MIT
"""Running an observer as a real-time loop: pinning the process to one CPU core."""

from __future__ import annotations

import os

from ..errors import OptionError

__all__ = ["pin_to_cpu"]


def pin_to_cpu(cpu: int | None = None) -> int:
    """Pin every thread of this process - JAX's and XLA's worker threads included - to one CPU
    core, as a real-time observer loop is deployed (``taskset -c K`` does the same from the shell).

    On a small machine XLA otherwise hands independent parts of one observer step to another
    core and waits for it (``docs/benchmarks.md`` has the measured difference). Call it before
    the first JAX computation, so that XLA sizes its thread pool to the core. Batch work
    (fitting, ``observer.run`` over a log) is faster unpinned.

    Args:
        cpu: the core; default the last one this process may run on.

    Returns:
        The core used.

    Raises:
        ValueError: if the platform cannot set thread affinities (Linux only) or ``cpu`` is not
            one this process may use.
    """
    if not hasattr(os, "sched_setaffinity"):
        raise OptionError("pin_to_cpu needs Linux (os.sched_setaffinity); pin the process with your OS's tools instead.")
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[-1] if cpu is None else int(cpu)
    if cpu not in allowed:
        raise OptionError(f"cpu {cpu} is not available to this process; allowed: {allowed}.")
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), {cpu})
        except (ProcessLookupError, PermissionError):  # a thread that just ended
            pass
    return cpu

