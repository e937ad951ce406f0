# SPDX-License-Identifier: MIT
"""The exported observer step (``lgp export --format stablehlo`` and ``--format onnx``) against
the jitted JAX step: per-step time (p50, p99) called one sample at a time from Python,
interleaved (the ONNX graph in onnxruntime with one thread), and the agreement over a 10 s log, for the 7-joint iiwa14 L-GP (D = 100, exact) and its sparse L-GP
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
    from lagrangian_gp.exported_onnx import export_observer_onnx, load_onnx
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
            path, opath = Path(d) / "step.stablehlo", Path(d) / "step.onnx"
            t0 = time.perf_counter()
            export_observer_step(obs, path, description={"case": name})
            export_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            export_observer_onnx(obs, opath, description={"case": name})
            export_onnx_s = time.perf_counter() - t0
            size, osize = path.stat().st_size, opath.stat().st_size
            ex, ox = load_exported(path), load_onnx(opath, threads=1)
        r_j = np.asarray(obs.run(t, q, dq, tau).r)
        scale = np.max(np.abs(r_j))
        dev = float(np.max(np.abs(ex.run(t, q, dq, tau)[0] - r_j)) / scale)
        dev_onnx = float(np.max(np.abs(ox.run(t, q, dq, tau)[0] - r_j)) / scale)
        xstep = jax.jit(lambda *a, _e=ex: _e.step.call(*a))
        jstep = jax.jit(lambda st, *a, _o=obs: _o.step(st, *a)[0])
        st_x = tuple(ex.init.call(t[0], q[0], dq[0]))
        st_j = obs.init(t[0], q[0], dq[0])
        st_o, _ = ox.step(ox.initial_state(), t[0], q[0], dq[0], tau[0], reset=True)
        jax.block_until_ready(xstep(*st_x, t[1], q[1], dq[1], tau[1]))
        jax.block_until_ready(jstep(st_j, t[1], q[1], dq[1], tau[1]))
        times = {"exported": [], "jax": [], "onnx": []}
        for k in range(1, min(args.steps, len(t) - 1)):
            order = ("exported", "jax", "onnx") if k % 2 else ("onnx", "jax", "exported")
            for which in order:
                s = time.perf_counter()
                if which == "exported":
                    st_x = jax.block_until_ready(xstep(*st_x, t[k], q[k], dq[k], tau[k]))[:4]
                elif which == "jax":
                    st_j = jax.block_until_ready(jstep(st_j, t[k], q[k], dq[k], tau[k]))
                else:
                    st_o, _ = ox.step(st_o, t[k], q[k], dq[k], tau[k])
                times[which].append(time.perf_counter() - s)
        tx, tj, to = (1e6 * np.asarray(times[k]) for k in ("exported", "jax", "onnx"))
        res[name] = {"exported_p50_us": float(np.median(tx)), "exported_p99_us": float(np.percentile(tx, 99)),
                     "jax_p50_us": float(np.median(tj)), "jax_p99_us": float(np.percentile(tj, 99)),
                     "onnx_p50_us": float(np.median(to)), "onnx_p99_us": float(np.percentile(to, 99)),
                     "ratio_p50_1": float(np.median(tx) / np.median(tj)), "onnx_ratio_p50": float(np.median(to) / np.median(tj)),
                     "onnx_ratio_p99": float(np.percentile(to, 99) / np.percentile(tj, 99)),
                     "max_rel_deviation_10s_log": dev, "onnx_max_rel_deviation_10s_log": dev_onnx,
                     "export_s": round(export_s, 2), "file_bytes": int(size), "onnx_export_s": round(export_onnx_s, 2),
                     "onnx_file_bytes": int(osize)}
        print(f"{name:20s} JAX p50 {res[name]['jax_p50_us']:.0f} p99 {res[name]['jax_p99_us']:.0f} us | StableHLO p50 "
              f"{res[name]['exported_p50_us']:.0f} p99 {res[name]['exported_p99_us']:.0f} us, {dev:.1e} | ONNX p50 "
              f"{res[name]['onnx_p50_us']:.0f} p99 {res[name]['onnx_p99_us']:.0f} us, {dev_onnx:.1e}, {osize / 1024:.0f} kB", flush=True)
    write_json({"setup": {"model": "iiwa14 L-GP, D = 100, exact; its sparse L-GP on 2000 samples (M = 20, "
                                   f"{sparse.info['n_inducing']} inducing variables); rigid-body chain", "steps": args.steps,
                          "note": "one sample per call from Python, interleaved; the exported step deserialized by jax.export; the ONNX "
                                  "graph in onnxruntime, one intra-op thread, the feed built per call"},
                "cases": res}, args.out)


if __name__ == "__main__":
    main()
