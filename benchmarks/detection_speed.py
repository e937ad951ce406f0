# SPDX-License-Identifier: MIT
"""What a contact detector adds to the observer step (7 joints, D = 100 L-GP, 1 kHz).

For each pair (observer, threshold) the jitted ``observer.step`` and the jitted
``detector.step`` on the same observer are called alternately, sample after sample, over
``--steps`` samples (interleaved, so that load that drifts over seconds affects both alike, and
in alternating order);
reported: the median of each, and the median and p90 of the per-sample difference (target:
the detector adds ≤ 50 µs). Pairs:

* ``lgp_mo_adaptive + adaptive``: Σ-adaptive L-GP MO, AdaptiveThreshold: the detector computes
  Σ_τ once and shares it with the gain;
* ``lgp_pdmo_adaptive + bound``: Σ-adaptive L-GP PD-MO, BoundThreshold (λ_max of a 7 × 7 matrix);
* ``chain_mo + fixed``: the classical MO on a rigid-body chain, FixedThreshold;
* ``lgp_mo_static + adaptive``: a static-gain L-GP MO, whose step has no Σ_τ: here the
  threshold needs its own (the extra cost of a posterior covariance);
* ``lgp_mo_static + rate``, ``lgp_mo_adaptive + rate``, ``chain_mo + rate``: the
  rate-calibrated threshold (``RateThreshold``, the residual in units of its noise response:
  no Σ_τ of its own) on the static and Σ-adaptive L-GP MO and on the chain MO.

``--pin`` pins this process to one core before JAX starts (``observers.pin_to_cpu``), as a
real-time loop runs.

Usage: python benchmarks/detection_speed.py [--steps 2000] [--pin]
"""

from __future__ import annotations

import time

import numpy as np
from _common import iiwa_lgp, parser, sinusoid_log, write_json


def _pairs(model, chain):
    from lagrangian_gp.detection import AdaptiveThreshold, BoundThreshold, ContactDetector, FixedThreshold, RateThreshold
    from lagrangian_gp.observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver

    mo_a = MomentumObserver(model, CovarianceAdaptiveGain())
    pd_a = PDMomentumObserver(model, CovarianceAdaptiveGain())
    mo_c = MomentumObserver(chain)
    mo_s = MomentumObserver(model)
    rate = RateThreshold(1.0, 1.0, noise=0.04, level=4.0, joint_scale=np.ones(model.n_dof))
    return {
        "lgp_mo_adaptive+adaptive": (mo_a, ContactDetector(mo_a, AdaptiveThreshold(5.0), debounce=2, release=0.8)),
        "lgp_pdmo_adaptive+bound": (pd_a, ContactDetector(pd_a, BoundThreshold(0.01), debounce=2, release=0.8)),
        "chain_mo+fixed": (mo_c, ContactDetector(mo_c, FixedThreshold(2.0), debounce=2, release=0.8)),
        "lgp_mo_static+adaptive": (mo_s, ContactDetector(mo_s, AdaptiveThreshold(5.0), debounce=2, release=0.8)),
        # a calibrated rate threshold's step (its level and scales as calibration sets them)
        "lgp_mo_static+rate": (mo_s, ContactDetector(mo_s, rate, debounce=2, release=0.8)),
        "lgp_mo_adaptive+rate": (mo_a, ContactDetector(mo_a, rate, debounce=2, release=0.8)),
        "chain_mo+rate": (mo_c, ContactDetector(mo_c, rate, debounce=2, release=0.8)),
    }


def _timed(step, state, field, times, log):
    """``call(k, i)``: one ``step`` on sample i of ``log`` = (q, dq, tau) at t = k ms, from the
    state the previous call left; its wall time (until ``field`` of the output is ready) is
    appended to ``times``."""
    box = [state]

    def call(k, i):
        t0 = time.perf_counter()
        box[0], out = step(box[0], k * 1e-3, *(a[i] for a in log))
        getattr(out, field).block_until_ready()
        times.append(time.perf_counter() - t0)

    return call


def main():
    ap = parser(__doc__, "benchmarks/results/detection_speed.json")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--pin", action="store_true", help="pin to one core before JAX starts")
    args = ap.parse_args()
    res = {"steps": args.steps}
    if args.pin:
        from lagrangian_gp.observers import pin_to_cpu

        res["pinned_cpu"] = pin_to_cpu()
    import jax

    from lagrangian_gp.robots import chain_from_urdf, urdf_path

    model, rng = iiwa_lgp(100)
    chain = chain_from_urdf(urdf_path("iiwa14"), viscous=[0.5] * 7)
    t, q, dq, ddq = sinusoid_log(5.0, rng, 7)
    tau = np.asarray(model.torque(q[:4096], dq[:4096], ddq[:4096]).mean)
    res["devices"] = [str(d) for d in jax.devices()]
    for name, (obs, det) in _pairs(model, chain).items():
        s_obs = jax.jit(lambda s, *a, _o=obs: _o.step(s, *a))
        s_det = jax.jit(lambda s, *a, _d=det: _d.step(s, *a))
        st_o, st_d = obs.init(0.0, q[0], dq[0]), det.init(0.0, q[0], dq[0])
        jax.block_until_ready(s_obs(st_o, 1e-3, q[1], dq[1], tau[1]))
        jax.block_until_ready(s_det(st_d, 1e-3, q[1], dq[1], tau[1]))
        to, td = [], []
        call_obs = _timed(s_obs, st_o, "r", to, (q, dq, tau))
        call_det = _timed(s_det, st_d, "contact", td, (q, dq, tau))

        for k in range(1, args.steps + 1):  # alternate which goes first: no order bias
            i = k % 4095 + 1
            for f in ((call_obs, call_det) if k % 2 else (call_det, call_obs)):
                f(k, i)
        to, td = np.asarray(to) * 1e6, np.asarray(td) * 1e6
        diff = td - to
        res[name] = {
            "observer_step_median_us": float(np.median(to)),
            "detector_step_median_us": float(np.median(td)),
            "added_median_us": float(np.median(diff)),
            "added_p90_us": float(np.percentile(diff, 90)),
            "observer_step_p99_us": float(np.percentile(to, 99)),
            "detector_step_p99_us": float(np.percentile(td, 99)),
        }
        print(f"{name}: observer {np.median(to):.0f} us, detector {np.median(td):.0f} us, added median {np.median(diff):.0f} us "
              f"(p90 {np.percentile(diff, 90):.0f}); target <= 50 us")
    write_json(res, args.out)


if __name__ == "__main__":
    main()
