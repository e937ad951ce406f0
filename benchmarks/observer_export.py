# SPDX-License-Identifier: MIT
"""The exported observer step (``lgp export --format stablehlo``) against the jitted JAX step:
per-step time (p50, p99) called one sample at a time from Python, interleaved, and the
agreement over a 10 s log, for the 7-joint iiwa14 L-GP (D = 100, exact) and its sparse L-GP
(``fit_sparse`` with the exact model's prior on 2000 samples, M = 20 inducing inputs per block:
what ``lgp fit --sparse 20`` writes), each with the static-gain MO and the covariance-adaptive
PD-MO, and the rigid-body chain's MO.

Writes ``OUT`` (default benchmarks/results/observer_export.json). Usage:
python benchmarks/observer_export.py [--steps 2000]
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from _common import iiwa_lgp, parser, sinusoid_log, write_json


def main():
    ap = parser(__doc__, "benchmarks/results/observer_export.json")
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    import jax

    import lagrangian_gp

    lagrangian_gp.configure()
    from lagrangian_gp.exported import export_observer_step, load_exported
    from lagrangian_gp.observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver
    from lagrangian_gp.posterior.prior import LagrangianPrior
    from lagrangian_gp.robots import chain_from_urdf, urdf_path

    model = iiwa_lgp(100)[0]
    chain = chain_from_urdf(urdf_path("iiwa14"), viscous=[0.5] * 7)
    rng = np.random.default_rng(1)
    X = [rng.uniform(-1.5, 1.5, (2000, 7)), rng.uniform(-1, 1, (2000, 7)), rng.uniform(-2, 2, (2000, 7))]
    tau_s = np.asarray(jax.vmap(chain.torque)(*X)) + 0.05 * rng.standard_normal((2000, 7))
    sparse = lagrangian_gp.fit_sparse(*X, tau_s, inducing=20, prior=LagrangianPrior.of(model))
    rng = np.random.default_rng(0)
    t, q, dq, ddq = sinusoid_log(10.0, rng)
    tau = np.asarray(jax.vmap(chain.torque)(q, dq, ddq)) + 0.1 * rng.standard_normal(q.shape)
    cases = {"lgp_mo_static": MomentumObserver(model), "lgp_pdmo_adaptive": PDMomentumObserver(model, CovarianceAdaptiveGain()),
             "sparse_mo_static": MomentumObserver(sparse),
             "sparse_pdmo_adaptive": PDMomentumObserver(sparse, CovarianceAdaptiveGain()),
             "chain_mo_static": MomentumObserver(chain)}
    res = {}
    for name, obs in cases.items():
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "step.stablehlo"
            t0 = time.perf_counter()
            export_observer_step(obs, path, description={"case": name})
            export_s = time.perf_counter() - t0
            size = path.stat().st_size
            ex = load_exported(path)
        r_x, _ = ex.run(t, q, dq, tau)
        r_j = np.asarray(obs.run(t, q, dq, tau).r)
        dev = float(np.max(np.abs(r_x - r_j)) / np.max(np.abs(r_j)))
        xstep = jax.jit(lambda *a, _e=ex: _e.step.call(*a))
        jstep = jax.jit(lambda st, *a, _o=obs: _o.step(st, *a)[0])
        st_x = tuple(ex.init.call(t[0], q[0], dq[0]))
        st_j = obs.init(t[0], q[0], dq[0])
        jax.block_until_ready(xstep(*st_x, t[1], q[1], dq[1], tau[1]))
        jax.block_until_ready(jstep(st_j, t[1], q[1], dq[1], tau[1]))
        tx, tj = [], []
        for k in range(1, min(args.steps, len(t) - 1)):
            for which in ((0, 1) if k % 2 else (1, 0)):
                s = time.perf_counter()
                if which == 0:
                    out = jax.block_until_ready(xstep(*st_x, t[k], q[k], dq[k], tau[k]))
                    st_x = out[:4]
                    tx.append(time.perf_counter() - s)
                else:
                    st_j = jax.block_until_ready(jstep(st_j, t[k], q[k], dq[k], tau[k]))
                    tj.append(time.perf_counter() - s)
        tx, tj = 1e6 * np.asarray(tx), 1e6 * np.asarray(tj)
        res[name] = {"exported_p50_us": float(np.median(tx)), "exported_p99_us": float(np.percentile(tx, 99)),
                     "jax_p50_us": float(np.median(tj)), "jax_p99_us": float(np.percentile(tj, 99)),
                     "ratio_p50_1": float(np.median(tx) / np.median(tj)), "max_rel_deviation_10s_log": dev,
                     "export_s": round(export_s, 2), "file_bytes": int(size)}
        print(f"{name:18s} exported p50 {res[name]['exported_p50_us']:.0f} us p99 {res[name]['exported_p99_us']:.0f} us | "
              f"JAX p50 {res[name]['jax_p50_us']:.0f} us p99 {res[name]['jax_p99_us']:.0f} us | deviation {dev:.1e} | "
              f"{size / 1024:.0f} kB", flush=True)
    write_json({"setup": {"model": "iiwa14 L-GP, D = 100, exact; its sparse L-GP on 2000 samples (M = 20, "
                                   f"{sparse.info['n_inducing']} inducing variables); rigid-body chain", "steps": args.steps,
                          "note": "one sample per call from Python, interleaved; the exported step deserialized by jax.export"},
                "cases": res}, args.out)


if __name__ == "__main__":
    main()
