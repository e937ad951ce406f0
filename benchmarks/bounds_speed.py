# SPDX-License-Identifier: MIT
"""Speed of the error-bound arithmetic and of Δ(x) along a long trajectory.

* one β(δ, M) evaluation (eq. 16), in the ordinary and in the deep-tail (δ/M < 1e-310) regime,
  median over 2000 calls; scipy's gammainccinv in the ordinary regime as the baseline;
* Δ(x(t)) of Lemma 2 along a T-second, 1 kHz trajectory of a 7-joint L-GP (D = 100) on the
  shipped iiwa14 (batched posterior covariance + eigenvalues), wall time, and the dense
  covariance floor of the same run: the (T·1000·7 × 708)·(708 × 708) GEMM alone.

Usage: python benchmarks/bounds_speed.py [--seconds 50] [--out benchmarks/results/bounds_speed.json]
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
from _common import iiwa_lgp, sinusoid_log, write_json


def _median_us(fn, n):
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1e6)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=50.0, help="trajectory length [s] at 1 kHz")
    ap.add_argument("--out", default="benchmarks/results/bounds_speed.json")
    args = ap.parse_args()

    import jax
    import scipy.special as sp

    from lagrangian_gp import bounds as B

    res = {"environment": {"jax": jax.__version__, "devices": [str(d) for d in jax.devices()], "cpu_count": os.cpu_count(), "dtype": "float64"}}
    lm_deep = 335 * math.log(10)
    res["beta_ordinary_us"] = _median_us(lambda: B.beta(0.05, math.log(100), 7), 2000)
    res["beta_deep_tail_us"] = _median_us(lambda: B.beta(1e-10, lm_deep, 7), 2000)
    res["scipy_gammainccinv_us"] = _median_us(lambda: sp.gammainccinv(3.5, 0.05 / 100), 2000)
    print(f"beta: ordinary {res['beta_ordinary_us']:.1f} us, deep tail {res['beta_deep_tail_us']:.1f} us (scipy gammainccinv {res['scipy_gammainccinv_us']:.1f} us)")

    model, rng = iiwa_lgp(100)
    D, n = model.n_data, model.n_dof
    t, qt, dqt, ddqt = sinusoid_log(args.seconds, rng, n)
    T = len(t)
    consts = B.BoundConstants(delta=1e-10, d=1e-15, log_M=lm_deep, beta=B.beta(1e-10, lm_deep, 7), L_K=1.0, L_mu=1.0, L_f=1.0,
                              Ky_inv_fro=1.0, K_max_fro=1.0, s_d=0.0, n_data=D, domain="benchmark (constants fixed: timing only)")
    B.trajectory_bound(model, qt[:2048], dqt[:2048], ddqt[:2048], consts)  # compile
    t0 = time.perf_counter()
    Delta, _, _ = B.trajectory_bound(model, qt, dqt, ddqt, consts)
    res["trajectory_bound_s"] = time.perf_counter() - t0
    Nobs = model.alpha.shape[0]
    A = rng.standard_normal((2048 * n, Nobs))
    Bm = rng.standard_normal((Nobs, Nobs))
    t0 = time.perf_counter()
    for _ in range(math.ceil(T / 2048)):
        A @ Bm
    res["gemm_floor_s"] = time.perf_counter() - t0
    res["trajectory_samples"] = T
    res["ratio_trajectory_over_gemm"] = res["trajectory_bound_s"] / res["gemm_floor_s"]
    print(f"Delta along {args.seconds:g} s at 1 kHz ({T} samples, D = {D}): {res['trajectory_bound_s']:.1f} s "
          f"(dense covariance GEMM floor {res['gemm_floor_s']:.1f} s, ratio {res['ratio_trajectory_over_gemm']:.2f}); target <= 30 s")
    write_json(res, args.out)


if __name__ == "__main__":
    main()
