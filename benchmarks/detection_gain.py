# SPDX-License-Identifier: MIT
"""Contact detection against the observer's gain: the static-gain MO on the L-GP and on PC-LS,
each with its calibrated fixed threshold, at K = 40 (the study's), 80, 160 and 320 /s, on the
simulated runs of ``lgp reproduce detection`` (full size unless ``--small``).

For a static gain the MO's residual is a linear filter of the momentum signal d
(``MomentumObserver.momentum_signal``, which does not depend on the gain), so each log's model
terms are evaluated once per model and every gain reruns only the filter
(``MomentumObserver.linear_response``). Thresholds: ``FixedThreshold.from_residual`` on the
calibration run (margin and debounce of :class:`~lagrangian_gp.studies.detection.DetectionConfig`);
scores exactly as the study (``studies.detection.evaluate_detector``): F₉₀ at zero false alarms
over the free runs, the median delay from contact onset, the detection rate. K = 40 reproduces
the study's ``lgp_mo_static`` / ``param_mo`` fixed-threshold rows.

Usage: python benchmarks/detection_gain.py [--gains 40,80,160,320] [--small]
"""

from __future__ import annotations

import os
import time

import numpy as np
from _common import parser, write_json


def main():
    ap = parser(__doc__, "benchmarks/results/detection_gain.json")
    ap.add_argument("--gains", default="40,80,160,320", help="static MO gains K [1/s], comma-separated")
    ap.add_argument("--small", action="store_true", help="the study's small runs (a quick check)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    gains = [float(g) for g in args.gains.split(",")]
    if not gains or min(gains) <= 0:
        ap.error("--gains must be positive numbers")
    from lagrangian_gp.detection import FixedThreshold, reference_events
    from lagrangian_gp.observers import MomentumObserver, StaticGain
    from lagrangian_gp.studies.detection import DetectionConfig, detection_logs, evaluate_detector, scoring_window
    from lagrangian_gp.studies.iiwa_identification import IiwaConfig, iiwa_study

    t0 = time.perf_counter()
    cfg = DetectionConfig(seed=args.seed, small=args.small).sized()
    st = iiwa_study(IiwaConfig(seed=cfg.seed, small=cfg.small))
    logs = detection_logs(cfg)
    runs = [("calibration", logs["calibration"])] + [("free", L) for L in logs["free"]] + [("contact", L) for L in logs["contact"]]
    print(f"simulated {len(runs)} runs ({time.perf_counter() - t0:.0f} s)", flush=True)

    refs = [reference_events(L["t"][scoring_window(L, cfg)], contact=L["contact"][scoring_window(L, cfg)], tau_ext=L["tau_ext"][scoring_window(L, cfg)])
            for kind, L in runs if kind == "contact"]
    keys = ("force90_all_zero_fa_N", "force90_collision_zero_fa_N", "force90_push_zero_fa_N", "delay_median_zero_fa_s",
            "delay_median_collision_zero_fa_s", "delay_p95_zero_fa_s", "detection_rate_all_zero_fa_1", "zero_fa_scale_1")
    res = {}
    for name, model in (("lgp", st.lgp), ("pcls", st.pcls.to_chain())):
        signals = [MomentumObserver(model).momentum_signal(L["t"], L["q"], L["dq"], L["tau"]) for _, L in runs]
        res[name] = {}
        for K in gains:
            obs = MomentumObserver(model, StaticGain(K))
            r_all = [obs.linear_response(L["t"], d) for (_, L), d in zip(runs, signals)]
            # calibrated on the calibration run's scored samples (after the start-up), as the study
            theta = np.asarray(FixedThreshold.from_residual(r_all[0][scoring_window(runs[0][1], cfg)], margin=cfg.margin,
                                                            debounce=cfg.debounce).per_joint)
            free, contact, refs_left = [], [], iter(refs)
            for (kind, L), r in zip(runs, r_all):
                w = scoring_window(L, cfg)
                item = (L["t"][w], r[w].astype(np.float32), np.broadcast_to(theta, r[w].shape).astype(np.float32))
                if kind == "free":
                    free.append(item)
                elif kind == "contact":
                    contact.append((*item, next(refs_left), L["contacts"]))
            m, _, _ = evaluate_detector(free, contact, cfg)
            res[name][f"{K:g}"] = {k: m[k] for k in keys} | {"threshold_Nm": theta.tolist()}
            print(f"{name} MO, K = {K:g}/s: F90 all {m['force90_all_zero_fa_N']:.2f} N, collisions "
                  f"{m['force90_collision_zero_fa_N']:.2f} N; median delay {1e3 * m['delay_median_zero_fa_s']:.1f} ms "
                  f"(collisions {1e3 * m['delay_median_collision_zero_fa_s']:.1f} ms) ({time.perf_counter() - t0:.0f} s)", flush=True)
    res["lgp_over_pcls_force90_collision"] = {k: res["lgp"][k]["force90_collision_zero_fa_N"] / res["pcls"][k]["force90_collision_zero_fa_N"]
                                              for k in res["lgp"]}
    res["setup"] = {"gains": gains, "small": args.small, "seed": args.seed, "runs": {"free": len(logs["free"]), "contact": len(logs["contact"])},
                    "events": int(sum(len(r.start_s) for r in refs)), "cpu_count": os.cpu_count(),
                    "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "seconds": time.perf_counter() - t0}
    write_json(res, args.out)


if __name__ == "__main__":
    main()
