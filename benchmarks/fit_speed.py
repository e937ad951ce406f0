# SPDX-License-Identifier: MIT
"""Wall time of the exact L-GP fit of the simulated-iiwa study (fig9's fit), this code against a
baseline checkout, in the same run.

Each measurement is a fresh process (``--child``) that runs the identification study of
``lgp reproduce fig9`` (:mod:`lagrangian_gp.studies.iiwa_identification`: simulated excitation,
PC-LS prior, D training samples, held-out least squares with 3 samples in each gap, 30 L-BFGS
iterations) and times the ``fit`` call as a whole (checks, initial values, compilation, the
optimisation and conditioning) and each objective evaluation; the validation RMS of the fitted
L-GP against the simulator's true torque (the fig9 number) shows that the result did not
change. The persistent compilation cache is off in every child (``LAGRANGIAN_GP_CACHE_DIR=off``:
a first fit on a new machine) unless ``--cache warm`` (a folder filled by one unmeasured run
first). Runs alternate baseline and this code ``--repeats`` times; medians are reported.

Usage: python benchmarks/fit_speed.py [--samples 100,300] [--repeats 1] [--baseline-src DIR]
       (DIR: the ``src`` folder of another checkout, e.g. a ``git worktree`` of an older commit)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import parser, write_json

HERE = Path(__file__).resolve().parent


def child(D: int) -> dict:
    """One measured study fit (run in a fresh process)."""
    t_start = time.perf_counter()
    import jax

    import lagrangian_gp.fitting as F
    from lagrangian_gp.studies import iiwa_identification as I

    evals = []
    lbfgs = F.lbfgs

    def counting_lbfgs(vg, *a, **k):
        def timed(u):
            t = time.perf_counter()
            r = vg(u)
            jax.block_until_ready(r)
            evals.append(time.perf_counter() - t)
            return r

        return lbfgs(timed, *a, **k)

    F.lbfgs = counting_lbfgs
    fit, box = I.fit, {}

    def timed_fit(*a, **k):
        t = time.perf_counter()
        m = fit(*a, **k)
        box["fit_s"], box["info"] = time.perf_counter() - t, m.info
        return m

    I.fit = timed_fit
    st = I.iiwa_study(I.IiwaConfig(n_train=D))
    v = st.eval["val"]
    return {"D": D, "fit_s": box["fit_s"], "n_iter": box["info"]["n_iter"], "objective": box["info"]["objective"],
            "evaluations": len(evals), "first_evaluation_s": evals[0], "evaluation_median_s": statistics.median(evals[1:]),
            "val_rms_lgp": float(np.sqrt(np.mean((v["lgp"] - v["true"]) ** 2))), "process_s": time.perf_counter() - t_start}


def run_child(src: str, D: int, cache: str) -> dict:
    env = dict(os.environ, PYTHONPATH=src, LAGRANGIAN_GP_CACHE_DIR=cache)
    with tempfile.NamedTemporaryFile(suffix=".json") as fh:
        subprocess.run([sys.executable, str(HERE / "fit_speed.py"), "--child", str(D), "--out", fh.name], env=env,
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return json.loads(Path(fh.name).read_text())


def main():
    ap = parser(__doc__, "benchmarks/results/fit_speed.json")
    ap.add_argument("--samples", default="100,300", help="comma-separated training-set sizes D (default 100,300)")
    ap.add_argument("--repeats", type=int, default=1, help="measured runs per code and size (default 1)")
    ap.add_argument("--baseline-src", help="the src folder of the baseline checkout (default: no baseline)")
    ap.add_argument("--cache", choices=("off", "warm"), default="off", help="persistent compilation cache (default off)")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)  # one measured fit, in this process
    args = ap.parse_args()
    if args.child:
        Path(args.out).write_text(json.dumps(child(args.child)))
        return
    sizes = [int(s) for s in args.samples.split(",")]
    codes = {"this": str(HERE.parent / "src")}
    if args.baseline_src:
        codes = {"baseline": str(Path(args.baseline_src).resolve()), **codes}
    res = {"sizes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for D in sizes:
            caches = {}
            for name, src in codes.items():
                caches[name] = "off"
                if args.cache == "warm":
                    caches[name] = str(Path(tmp) / f"cache-{name}-{D}")
                    run_child(src, D, caches[name])  # fills the folder, not measured
            runs = {name: [] for name in codes}
            for r in range(args.repeats):
                for name, src in codes.items():
                    out = run_child(src, D, caches[name])
                    runs[name].append(out)
                    print(f"D = {D} [{r + 1}/{args.repeats}] {name}: fit {out['fit_s']:.1f} s, {out['evaluations']} evaluations "
                          f"(first {out['first_evaluation_s']:.1f} s, then median {out['evaluation_median_s']:.3f} s), "
                          f"validation RMS {out['val_rms_lgp']:.5f} Nm", flush=True)
            summary = {name: {"fit_median_s": statistics.median(o["fit_s"] for o in rs),
                              "evaluation_median_s": statistics.median(o["evaluation_median_s"] for o in rs),
                              "first_evaluation_median_s": statistics.median(o["first_evaluation_s"] for o in rs),
                              "val_rms_lgp": rs[0]["val_rms_lgp"], "runs": rs} for name, rs in runs.items()}
            if "baseline" in summary:
                b, t = summary["baseline"], summary["this"]
                summary["speed_up"] = b["fit_median_s"] / t["fit_median_s"]
                summary["val_rms_relative_change"] = (t["val_rms_lgp"] - b["val_rms_lgp"]) / b["val_rms_lgp"]
                print(f"D = {D}: {b['fit_median_s']:.1f} s -> {t['fit_median_s']:.1f} s ({summary['speed_up']:.2f}x), "
                      f"validation RMS change {100 * summary['val_rms_relative_change']:+.4f} %", flush=True)
            res["sizes"][str(D)] = summary
    res["setup"] = {"repeats": args.repeats, "cache": args.cache, "baseline_src": args.baseline_src, "cpu_count": os.cpu_count(),
                    "loadavg_1min_end": os.getloadavg()[0], "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    write_json(res, args.out)


if __name__ == "__main__":
    main()
