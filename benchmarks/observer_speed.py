# SPDX-License-Identifier: MIT
"""Speed of one Σ-adaptive L-GP-PD-MO step (7 joints, D = 100) and of a whole log offline.

* streaming: the jitted ``observer.step`` with the posterior covariance at the observer's own
  acceleration estimate, median and 99th percentile over ``--steps`` calls (target: median
  ≤ 600 µs, p99 ≤ 1 ms for real time at 1 kHz); the static-gain step as the baseline. Measured
  twice in the same run: in this process (XLA may spread a step over every core) and in a
  child process pinned to one core before JAX starts (``observer.pin_to_cpu``), as a
  real-time loop is deployed (keys ``*_pinned``);
* what the adaptive step spends its time on: the model terms (M̂, p, η̂, n̂), the torque
  cross-covariance with the data, the covariance product with the triangle of L⁻¹, each jitted
  alone (pinned);
* offline: ``observer.run`` over a ``--seconds`` log at 1 kHz with ``acceleration="measured"``
  (gains of the whole log in one batch), wall time, unpinned (target ≤ 30 s for 50 s).

Usage: python benchmarks/observer_speed.py [--steps 2000] [--seconds 50]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from _common import iiwa_lgp, parser, sinusoid_log, write_json


def _stream(step, st, qt, dqt, taut, n_steps):
    import jax

    ts = []
    for k in range(1, n_steps + 1):
        i = k % 4095 + 1
        t0 = time.perf_counter()
        st, o = step(st, k * 1e-3, qt[i], dqt[i], taut[i])
        jax.block_until_ready(o.r)
        ts.append(time.perf_counter() - t0)
    return np.asarray(ts) * 1e6


def _median_us(f, *args, n=1000):
    import jax

    from lagrangian_gp.studies.common import time_call

    return time_call(lambda: jax.block_until_ready(f(*args)), n)["median_us"]


def main():
    ap = parser(__doc__, "benchmarks/results/observer_speed.json")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=50.0)
    ap.add_argument("--pinned-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.pinned_child:
        from lagrangian_gp.observers import pin_to_cpu

        pin_to_cpu()  # before JAX starts: XLA then sizes its thread pool to one core

    import jax
    import jax.numpy as jnp

    from lagrangian_gp import kernels as K
    from lagrangian_gp.observers import CovarianceAdaptiveGain, PDMomentumObserver

    model, rng = iiwa_lgp(100)
    D, n = model.n_data, model.n_dof
    t, qt, dqt, ddqt = sinusoid_log(args.seconds, rng, n)
    T = len(t)
    taut = np.asarray(model.torque(qt[:4096], dqt[:4096], ddqt[:4096]).mean)
    res = {"n_dof": n, "n_data": D, "devices": [str(d) for d in jax.devices()], "steps": args.steps}
    observers = {
        "adaptive_pdmo": PDMomentumObserver(model, CovarianceAdaptiveGain()),
        "static_pdmo": PDMomentumObserver(model),
    }
    steps = {k: jax.jit(lambda s, *a, _o=o: _o.step(s, *a)) for k, o in observers.items()}
    states = {k: o.init(0.0, qt[0], dqt[0]) for k, o in observers.items()}
    for k in observers:
        jax.block_until_ready(steps[k](states[k], 1e-3, qt[1], dqt[1], taut[1]))

    def stream(suffix):
        for k in observers:
            ts = _stream(steps[k], states[k], qt, dqt, taut, args.steps)
            res[f"{k}_step_median_us{suffix}"] = float(np.median(ts))
            res[f"{k}_step_p99_us{suffix}"] = float(np.percentile(ts, 99))
            print(f"{k}{suffix}: step median {np.median(ts):.0f} us, p99 {np.percentile(ts, 99):.0f} us")

    if not args.pinned_child:
        stream("")  # XLA may spread one step over every core
        obs = PDMomentumObserver(model, CovarianceAdaptiveGain(measured_acceleration=True))
        tau_log = np.tile(taut, (T // 4096 + 1, 1))[:T]
        obs.run(t[:2048], qt[:2048], dqt[:2048], tau_log[:2048], ddq=ddqt[:2048])  # compile
        t0 = time.perf_counter()
        obs.run(t, qt, dqt, tau_log, ddq=ddqt)
        res["offline_run_s"] = time.perf_counter() - t0
        res["offline_samples"] = T
        print(f"offline adaptive PD-MO over {args.seconds:g} s at 1 kHz: {res['offline_run_s']:.1f} s (target <= 30 s)")
        # the same streaming loop in a process pinned to one core from the start
        import json
        import subprocess
        import sys
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            child = Path(tmp) / "pinned.json"
            subprocess.run([sys.executable, __file__, "--pinned-child", "--steps", str(args.steps), "--seconds", "5",
                            "--out", str(child)], check=True)
            res.update(json.loads(child.read_text()))
        write_json(res, args.out)
        return

    res = {"pinned_cpu": sorted(os.sched_getaffinity(0))[0]}
    stream("_pinned")
    # where the adaptive step's time goes (each part jitted alone, pinned)
    q, dq, ddq = (jnp.asarray(a[7]) for a in (qt, dqt, ddqt))
    C = model.torque_observation_cross(q, dq, ddq)
    x = (q, dq, ddq)
    parts = {
        "model_terms": _median_us(jax.jit(lambda m, q, dq: m.observer_terms(q, dq)), model, q, dq),
        "torque_cross_covariance": _median_us(jax.jit(lambda m, q, dq, ddq: m.torque_observation_cross(q, dq, ddq)), model, q, dq, ddq),
        "covariance_product": _median_us(jax.jit(lambda m, C: (lambda B: B @ B.T)(m.whiten(C))), model, C),
        "prior_block_K_xx": _median_us(jax.jit(lambda m, x: K.torque_cross_block(m.hyperparameters, m.cfg, x, x)), model, x),
        "torque_covariance_total": _median_us(jax.jit(lambda m, q, dq, ddq: m.torque_covariance_at(q, dq, ddq)), model, q, dq, ddq),
    }
    res["adaptive_step_parts_median_us_pinned"] = parts
    print("adaptive step, parts (pinned, each jitted alone): " + ", ".join(f"{k} {v:.0f} us" for k, v in parts.items()))
    write_json(res, args.out)


if __name__ == "__main__":
    main()
