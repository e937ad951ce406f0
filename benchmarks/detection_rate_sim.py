# SPDX-License-Identifier: MIT
"""Alarms at a chosen rate on the simulated iiwa with enough free motion to measure 1/min: the
detection study (``lgp reproduce detection``'s set-up) with ``--free-runs`` contact-free runs of
30 s; the rate threshold of every observer is calibrated on the first half of them and its alarms
counted on the other half (over 20 min for 81 runs) against the Poisson 95 % interval, at 1/min
(split-conformal) and 1/10 min (the Gumbel fit, checked against the measured count), with the
force detected at 90 % on the 11 contact runs at that rate.

Writes ``OUT/detection_rate_sim.json``. Usage: python benchmarks/detection_rate_sim.py [--free-runs 81]
(about 15 min on 2 cores).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from _common import finite_json, parser, write_json


def main():
    ap = parser(__doc__, "benchmarks/results/detection_rate_sim.json")
    ap.add_argument("--free-runs", type=int, default=81, help="contact-free runs of 30 s (default 81: 20 min held out)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    import lagrangian_gp

    lagrangian_gp.configure()
    from lagrangian_gp.studies import detection as SD
    from lagrangian_gp.studies.iiwa_sim import n_cores
    from lagrangian_gp.studies.runner import StudyRunner

    cfg = dataclasses.replace(SD.DetectionConfig(seed=args.seed), n_free=args.free_runs)
    with StudyRunner() as runner:
        if n_cores() > 1:
            runner.open_stream()
        study = SD.detection_study(cfg, runner)
    out = {"setup": {"free_runs": args.free_runs, "run_s": cfg.run_s, "calibration_runs": args.free_runs // 2,
                     "window_s": cfg.rate_window_s, "debounce": cfg.debounce, "release": cfg.release}, "observers": {}}
    for name in SD.OBSERVERS:
        row = {}
        for key, rate, method in (("rate_1_per_min", 1.0, "conformal"), ("rate_0.1_per_min", 0.1, "evt")):
            m, _ = SD.rate_scores(study, name, rate, method)
            row[key] = {k: m[k] for k in ("held_out_alarms", "held_out_minutes", "held_out_expected", "held_out_poisson95", "rate_held",
                                          "force90_collision_N", "force90_all_N", "detection_rate_bins_1", "delay_median_s",
                                          "detected", "n_contacts", "contact_false_alarms", "level")} | {
                "calibration_windows": m["calibration"]["n_windows"]}
            print(f"{name:18s} {key:17s} held-out alarms {m['held_out_alarms']:3d} in {m['held_out_minutes']:.1f} min "
                  f"(expected {m['held_out_expected']:.1f}, 95 % {m['held_out_poisson95']}); F90 collisions "
                  f"{m['force90_collision_N']:.3g} N; delay {1e3 * m['delay_median_s']:.0f} ms", flush=True)
        out["observers"][name] = row
    f_p = out["observers"]["param_mo"]["rate_1_per_min"]["force90_collision_N"]
    out["summary"] = {f"force90_collision_ratio_{n}_vs_pcls_at_1_per_min": (r["rate_1_per_min"]["force90_collision_N"] / f_p
                      if np.isfinite(f_p) else None) for n, r in out["observers"].items()}
    out["setup"]["run_s_total"] = round(time.perf_counter() - t0, 1)

    write_json(finite_json(out), args.out)


if __name__ == "__main__":
    main()
