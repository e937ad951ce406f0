# SPDX-License-Identifier: MIT
"""One evaluation of the exact L-GP's hyperparameter objectives: held-out least squares against
the marginal likelihood (a 7-joint iiwa14, rigid-body prior, D training samples).

Times, each jitted (``eqx.filter_jit``) and called at the initial hyperparameters of
:func:`lagrangian_gp.fitting.initial_hyperparameters`, the first call (trace + compile) apart
from the median of ``--repeats`` calls: the value and the value + gradient of
:func:`lagrangian_gp.fitting.objective` with ``method="lsq"`` (mean squared posterior-mean error
on 3 held-out samples in each gap between the D training samples, as ``lgp fit`` chooses them)
and with ``method="mll"`` (negative log marginal likelihood). One L-BFGS iteration costs one
value + gradient per line-search step. Measures only; it changes nothing.
Usage: python benchmarks/fit_objective.py [--samples 100] [--repeats 5]
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np
from _common import parser, sinusoid_log, write_json


def main():
    ap = parser(__doc__, "benchmarks/results/fit_objective.json")
    ap.add_argument("--samples", type=int, default=100, help="training samples D (default 100)")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per row (default 5)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.samples < 2 or args.repeats < 1:
        ap.error("--samples must be >= 2 and --repeats >= 1")
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from lagrangian_gp.fitting import initial_hyperparameters, objective
    from lagrangian_gp.kernels import KernelConfig
    from lagrangian_gp.optimize import pack
    from lagrangian_gp.robots import chain_from_urdf, urdf_path
    from lagrangian_gp.workflow import training_indices

    chain = chain_from_urdf(urdf_path("iiwa14"), viscous=[0.5] * 7)
    rng = np.random.default_rng(args.seed)
    _, q, dq, ddq = sinusoid_log(60.0, rng)  # 60 s at 1 kHz, as a log to pick samples from
    tau = np.asarray(jax.jit(jax.vmap(chain.torque))(q, dq, ddq)) + 0.05 * rng.standard_normal(q.shape)
    idx = training_indices(len(q), args.samples)
    a, b = idx[:-1], idx[1:]
    val = np.setdiff1d(np.concatenate([a + ((b - a) * k) // 4 for k in (1, 2, 3)]), idx)
    cfg = KernelConfig(n_dof=7)
    specs, hp = initial_hyperparameters(cfg, None, prior=chain, q=q[idx])
    specs = tuple(specs)
    u = jnp.asarray(pack(hp, specs))
    X = tuple(jnp.asarray(x[idx]) for x in (q, dq, ddq))
    V = tuple(jnp.asarray(x[val]) for x in (q, dq, ddq, tau))
    noise_tau, noise_ddq = 0.1 * jnp.eye(7), 0.1 * jnp.eye(7)
    rest = (chain, X, jnp.asarray(tau[idx]), noise_tau, noise_ddq, 1e-8)
    value = eqx.filter_jit(objective)
    value_grad = eqx.filter_jit(jax.value_and_grad(objective))
    rows = {}
    print(f"D = {args.samples} (N = {7 * args.samples + 8}), {len(val)} held-out samples", flush=True)
    for method in ("mll", "lsq"):
        for what, fn in (("value", value), ("value_and_grad", value_grad)):
            call = lambda fn=fn, method=method: fn(u, cfg, specs, method, *rest, V if method == "lsq" else None)
            t0 = time.perf_counter()
            jax.block_until_ready(call())
            first = time.perf_counter() - t0
            ts = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(call())
                ts.append(time.perf_counter() - t0)
            rows[f"{method}_{what}"] = {"first_call_s": first, "median_s": statistics.median(ts), "s": ts}
            print(f"  {method} {what}: first call {first:.2f} s, median {statistics.median(ts):.3f} s", flush=True)
    res = {"rows": rows, "lsq_over_mll_value_and_grad": rows["lsq_value_and_grad"]["median_s"] / rows["mll_value_and_grad"]["median_s"],
           "setup": {"samples": args.samples, "n_observations": 7 * args.samples + 8, "held_out": len(val),
                     "repeats": args.repeats, "jax": jax.__version__, "cpu_count": os.cpu_count(),
                     "loadavg_1min_end": os.getloadavg()[0], "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}}
    print(f"lsq / mll (value + gradient): {res['lsq_over_mll_value_and_grad']:.1f}x", flush=True)
    write_json(res, args.out)


if __name__ == "__main__":
    main()
