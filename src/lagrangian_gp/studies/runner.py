# SPDX-License-Identifier: MIT
"""What one reproduction shares, passed to the studies explicitly.

A :class:`StudyRunner` holds the results of the study functions it has computed (the fitted
iiwa models, the two-link fits, the detection logs...), keyed by function and configuration,
so that ``lgp reproduce fig4 fig5`` fits the two-link models once and ``lgp demo`` fits the
iiwa models once for all its stages; optionally a
:class:`~lagrangian_gp.studies.iiwa_sim.SimulationStream` (worker processes that simulate
later stages' runs while earlier stages work); and the runs started ahead of the stage that
takes them. Nothing of it is module-global: a runner lives as long as its caller keeps it, and
:meth:`StudyRunner.close` (or ``with``) stops its workers.
"""

from __future__ import annotations

from .iiwa_sim import SimulationStream

__all__ = ["StudyRunner", "runner_or_new"]


class StudyRunner:
    """The shared state of one reproduction (see the module's docstring)."""

    def __init__(self):
        self._results: dict = {}
        self.stream: SimulationStream | None = None
        self.started: dict = {}  # runs started ahead of their stage: key -> (state, iterator)

    def shared(self, fn, *args):
        """``fn(self, *args)``, computed once per runner (``args`` hashable: the configuration)."""
        key = (fn.__module__, fn.__qualname__, args)
        if key not in self._results:
            self._results[key] = fn(self, *args)
        return self._results[key]

    def open_stream(self, workers: int | None = None) -> SimulationStream:
        """Start this runner's :class:`~lagrangian_gp.studies.iiwa_sim.SimulationStream` (a
        running one is closed first) and return it."""
        self.close_stream()
        self.stream = SimulationStream(workers)
        return self.stream

    def close_stream(self) -> None:
        """Stop the runs started ahead and the stream's workers."""
        while self.started:
            self.started.popitem()[1][1].close()
        if self.stream is not None:
            self.stream.close()
        self.stream = None

    def close(self) -> None:
        """Stop the workers and drop the shared results."""
        self.close_stream()
        self._results.clear()

    def __enter__(self) -> "StudyRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def runner_or_new(runner: StudyRunner | None) -> StudyRunner:
    """``runner``, or a new one (whose results are shared within one call only)."""
    return StudyRunner() if runner is None else runner
