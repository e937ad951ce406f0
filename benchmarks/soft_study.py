# SPDX-License-Identifier: MIT
"""Wall and CPU time of the soft-robot study (targets: 4 s FEM of 100 links ≤ 60 s; whole study
≤ 5 min on 2 cores).

* the FEM rod alone: a 4 s step response of 100 links (Radau with the exact ABA Jacobian),
  median of ``--repeats``; baseline in the same run: the same response of a 25-link rod;
* the whole study as ``lgp reproduce fig7 fig6 fig8`` runs it (six FEM responses, LS, the
  marginal-likelihood and the trajectory-error L-GP fits, 24 re-simulations, figures), per
  reproduction, with the process's CPU time (``time.process_time``: all threads, so it does not
  grow with other processes' load as the wall time does) and the study's own split (FEM, fits,
  re-simulations).

Usage: python benchmarks/soft_study.py [--repeats 3] [--out benchmarks/results/soft_study.json]
"""

from __future__ import annotations

import os
import time

import numpy as np
from _common import parser, time_reproductions, write_json


def main():
    ap = parser(__doc__, "benchmarks/results/soft_study.json")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    from lagrangian_gp.studies.soft_robot import SoftConfig, soft_study
    from lagrangian_gp.studies.soft_rod import FEMRod

    fem = {n: [FEMRod(n_links=n).simulate(1.0)["wall_s"] for _ in range(args.repeats)] for n in (100, 25)}
    print(f"FEM 4 s, 100 links: median {np.median(fem[100]):.2f} s (25 links: {np.median(fem[25]):.2f} s)")
    cpu0 = time.process_time()
    total, stages = time_reproductions(("fig7", "fig6", "fig8"))
    cpu = time.process_time() - cpu0
    split = soft_study(SoftConfig()).get("timing", {})  # the run above, from the study's cache
    print(f"study CPU time: {cpu:.1f} s; " + ", ".join(f"{k} {v['cpu_s']:.1f} s CPU / {v['wall_s']:.1f} s wall"
                                                      for k, v in split.items()))
    write_json(
        {
            "cpu_count": os.cpu_count(),
            "load_average_1min_at_end": os.getloadavg()[0],
            "fem_100_links_4s_median_s": float(np.median(fem[100])),
            "fem_100_links_4s_all_s": fem[100],
            "baseline_fem_25_links_4s_median_s": float(np.median(fem[25])),
            "study_total_s": total,
            "study_total_cpu_s": cpu,
            "study_stages_s": stages,
            "study_split": split,
            "trajectory_iter": SoftConfig().trajectory_iter,
        },
        args.out,
    )


if __name__ == "__main__":
    main()
