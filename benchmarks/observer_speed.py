# SPDX-License-Identifier: MIT
"""Speed of one Σ-adaptive L-GP-PD-MO step (7 joints, D = 100) and of a whole log offline.

* streaming: the jitted ``observer.step`` with the posterior covariance at the observer's own
  acceleration estimate, median and 99th percentile over ``--steps`` calls (target: median
  ≤ 600 µs, p99 ≤ 1 ms for real time at 1 kHz); the static-gain step as the baseline;
* offline: ``observer.run`` over a ``--seconds`` log at 1 kHz with ``acceleration="measured"``
  (gains of the whole log in one batch), wall time (target ≤ 30 s for 50 s).

Usage: python benchmarks/observer_speed.py [--steps 1000] [--seconds 50]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import iiwa_lgp, sinusoid_log, write_json


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=50.0)
    ap.add_argument("--out", default="benchmarks/results/observer_speed.json")
    args = ap.parse_args()

    import jax

    from lagrangian_gp.observer import MomentumObserver

    model, rng = iiwa_lgp(100)
    D, n = model.n_data, model.n_dof
    t, qt, dqt, ddqt = sinusoid_log(args.seconds, rng, n)
    T = len(t)
    taut = np.asarray(model.torque(qt[:4096], dqt[:4096], ddqt[:4096]).mean)
    res = {"n_dof": n, "n_data": D, "devices": [str(d) for d in jax.devices()]}
    for label, obs in (
        ("adaptive_pdmo", MomentumObserver.create(model, observer="pd-mo", gain="adaptive")),
        ("static_pdmo", MomentumObserver.create(model, observer="pd-mo")),
    ):
        step = jax.jit(lambda s, *a, _o=obs: _o.step(s, *a))
        st = obs.init(0.0, qt[0], dqt[0])
        jax.block_until_ready(step(st, 1e-3, qt[1], dqt[1], taut[1]))
        ts = []
        for k in range(1, args.steps + 1):
            i = k % 4095 + 1
            t0 = time.perf_counter()
            st, o = step(st, k * 1e-3, qt[i], dqt[i], taut[i])
            jax.block_until_ready(o.r)
            ts.append(time.perf_counter() - t0)
        res[f"{label}_step_median_us"] = float(np.median(ts) * 1e6)
        res[f"{label}_step_p99_us"] = float(np.percentile(ts, 99) * 1e6)
        print(f"{label}: step median {res[f'{label}_step_median_us']:.0f} us, p99 {res[f'{label}_step_p99_us']:.0f} us")
    obs = MomentumObserver.create(model, observer="pd-mo", gain="adaptive", acceleration="measured")
    tau_log = np.tile(taut, (T // 4096 + 1, 1))[:T]
    obs.run(t[:2048], qt[:2048], dqt[:2048], tau_log[:2048], ddq=ddqt[:2048])  # compile
    t0 = time.perf_counter()
    obs.run(t, qt, dqt, tau_log, ddq=ddqt)
    res["offline_run_s"] = time.perf_counter() - t0
    res["offline_samples"] = T
    print(f"offline adaptive PD-MO over {args.seconds:g} s at 1 kHz: {res['offline_run_s']:.1f} s (target <= 30 s)")
    write_json(res, args.out)


if __name__ == "__main__":
    main()
