# SPDX-License-Identifier: MIT
"""What the package's own studies and benchmarks use beyond the public API.

These functions let several observers, detectors or payload fits on one log share what they
have in common (the model terms along the log, one batch of posterior covariances, the observer's
output, the filtered payload regressor): the reproductions run hundreds of detectors over the
same logs. They are public to the studies and benchmarks and tested like the rest, but not part
of the user API: they may change between releases without a deprecation period. Users call
``observer.run``, ``detector.run`` / ``calibrate`` and ``identify_payload``, which compute
everything themselves.

* :func:`run_observer`, :func:`run_observer_many`: an observer's run with precomputed gains
  (T, n, n) and model terms (``observer.log_terms(q, dq)``).
* :func:`run_together`: several covariance-adaptive observers on one model in one scan.
* :func:`run_detector`, :func:`calibrate_detector`: a detector's run or calibration with the
  observer's output, Σ_τ along the log, the model terms and (bound thresholds) Δ(x_k) given.
* :func:`identify_payload_shared`: a payload fit with the (filtered) regressor given.
"""

from __future__ import annotations

from .detection.detector import calibrate_detector, run_detector
from .observers.momentum import run_observer, run_observer_many, run_together
from .payload import identify_payload_shared

__all__ = ["run_observer", "run_observer_many", "run_together", "run_detector", "calibrate_detector", "identify_payload_shared"]
