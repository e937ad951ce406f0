# SPDX-License-Identifier: MIT
"""Wall time of the simulated-iiwa identification study (issue: ≤ 5 min on 2 cores).

* the simulator alone: 50 s at 1 kHz (computed-torque tracking + implicit friction + logging),
  median of ``--repeats`` runs; the baseline in the same run is a plain loop of the same number
  of pinocchio ``aba`` calls (the cheapest possible forward-dynamics simulation of the arm);
* the whole study as ``lgp reproduce fig9 fig10 table2`` runs it: simulation of both
  trajectories, LS, PC-LS, SE-GP and L-GP fits, evaluation at 100 Hz over 50 s, the bounds
  (constants, Δ along both segments, Δ̃), and the figures, with the time of each stage.

Usage: python benchmarks/iiwa_study.py [--repeats 3] [--out benchmarks/results/iiwa_study.json]
"""

from __future__ import annotations

import os
import time

import numpy as np
from _common import parser, time_reproductions, write_json


def main():
    ap = parser(__doc__, "benchmarks/results/iiwa_study.json")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    import pinocchio as pin

    from lagrangian_gp.data import design_excitation
    from lagrangian_gp.studies.iiwa_sim import SimulatedIiwa

    sim = SimulatedIiwa()
    traj, _ = design_excitation(sim.vendor(), period=20.0, position_limit=sim.position_limit,
                                velocity_limit=sim.velocity_limit, effort_limit=sim.effort_limit)
    t = np.arange(50_000) * 1e-3
    ref = traj.evaluate(t)
    sim_times, aba_times = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        sim.simulate(t, *ref)
        sim_times.append(time.perf_counter() - t0)
        q, v, tau = ref[0][0].copy(), ref[1][0].copy(), np.zeros(7)
        t0 = time.perf_counter()
        for _k in range(len(t)):
            a = pin.aba(sim.model, sim.data, q, v, tau)
            v = v + 1e-3 * a
            q = q + 1e-3 * v
        aba_times.append(time.perf_counter() - t0)
    print(f"simulate 50 s: median {np.median(sim_times):.2f} s (baseline plain aba loop {np.median(aba_times):.2f} s)")

    total, stages = time_reproductions(("fig9", "fig10", "table2"))
    write_json(
        {
            "cpu_count": os.cpu_count(),
            "simulate_50s_median_s": float(np.median(sim_times)),
            "simulate_50s_all_s": sim_times,
            "baseline_aba_loop_50s_median_s": float(np.median(aba_times)),
            "ratio_simulate_vs_aba_loop": float(np.median(sim_times) / np.median(aba_times)),
            "study_total_s": total,
            "study_stages_s": stages,
            "note": "fig9 includes the shared study (simulation, identification, fits, evaluation); fig10 and "
            "table2 reuse it and add the component evaluation and the bound constants / derivative bound",
        },
        args.out,
    )


if __name__ == "__main__":
    main()
