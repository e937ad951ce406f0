# SPDX-License-Identifier: MIT
"""Wall time of the soft-robot study (issue: 4 s FEM of 100 links ≤ 60 s; whole study ≤ 5 min).

* the FEM rod alone: a 4 s step response of 100 links (Radau with the exact ABA Jacobian),
  median of ``--repeats``; baseline in the same run: the same response of a 25-link rod;
* the whole study as ``lgp reproduce fig7 fig6 fig8`` runs it (three FEM responses, LS, the
  L-GP fit, six re-simulations, figures).

Usage: python benchmarks/soft_study.py [--repeats 3] [--out benchmarks/results/soft_study.json]
"""

from __future__ import annotations

import os

import numpy as np
from _common import parser, time_reproductions, write_json


def main():
    ap = parser(__doc__, "benchmarks/results/soft_study.json")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    from lagrangian_gp.studies.soft_rod import FEMRod

    fem = {n: [FEMRod(n_links=n).simulate(1.0)["wall_s"] for _ in range(args.repeats)] for n in (100, 25)}
    print(f"FEM 4 s, 100 links: median {np.median(fem[100]):.2f} s (25 links: {np.median(fem[25]):.2f} s)")
    total, stages = time_reproductions(("fig7", "fig6", "fig8"))
    write_json(
        {
            "cpu_count": os.cpu_count(),
            "fem_100_links_4s_median_s": float(np.median(fem[100])),
            "fem_100_links_4s_all_s": fem[100],
            "baseline_fem_25_links_4s_median_s": float(np.median(fem[25])),
            "study_total_s": total,
            "study_stages_s": stages,
        },
        args.out,
    )


if __name__ == "__main__":
    main()
