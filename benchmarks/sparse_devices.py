# SPDX-License-Identifier: MIT
"""The sparse L-GP's data sums on one device against all devices, in the same run.

A 7-joint iiwa14 (rigid-body prior, default hyperparameters) and ``--samples`` states of a
1 kHz sinusoidal log with the chain's torques plus noise; inducing inputs by
:func:`lagrangian_gp.posterior.sparse.select_inducing` (``--inducing`` per block). Timed, after
one warm-up call that compiles (reported apart), median over ``--repeats`` calls:

* ``condition``: :func:`~lagrangian_gp.posterior.sparse.condition_sparse` (the posterior from
  every sample);
* ``objective``: the value and gradient of
  :func:`~lagrangian_gp.posterior.sparse.sparse_objective` (one L-BFGS step's worth of work of
  ``fit_sparse``),

each with ``devices=jax.devices()[:1]`` and with all devices, in one process, and again in a
child process that has a single device (what a plain ``python`` gets). The speed-up is the
single-device median over the all-device median. The largest relative difference of the
results (alpha, the objective, its gradient) is recorded.

On a CPU-only machine the devices are forced with ``--host-devices K`` (sets
``XLA_FLAGS=--xla_force_host_platform_device_count=K`` before JAX starts; the K devices share
the machine's cores). On a GPU node run it with ``--host-devices 0`` (JAX's own devices).
Usage: python benchmarks/sparse_devices.py [--host-devices 2] [--samples 4096] [--inducing 10]
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time


def _args():
    from _common import parser

    ap = parser(__doc__, "benchmarks/results/sparse_devices.json")
    ap.add_argument("--host-devices", type=int, default=2, help="forced host devices (0: JAX's own devices; default 2)")
    ap.add_argument("--samples", type=int, default=4096, help="data samples (default 4096)")
    ap.add_argument("--inducing", type=int, default=10, help="inducing inputs per block (default 10)")
    ap.add_argument("--chunk", type=int, default=32, help="samples per accumulation step (default 32; see the note on forced host devices in docs/benchmarks.md)")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per variant (default 5)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--child", action="store_true", help="(internal) time one device in this process and print JSON")
    return ap


def _problem(samples, inducing, seed):
    import jax
    import jax.numpy as jnp
    import numpy as np
    from _common import sinusoid_log

    from lagrangian_gp.fitting import initial_hyperparameters
    from lagrangian_gp.kernels import KernelConfig
    from lagrangian_gp.posterior.sparse import InducingSizes, select_inducing
    from lagrangian_gp.robots import chain_from_urdf, urdf_path

    chain = chain_from_urdf(urdf_path("iiwa14"), viscous=[0.5] * 7)
    rng = np.random.default_rng(seed)
    _, q, dq, ddq = sinusoid_log(samples / 1000.0, rng)
    tau = np.asarray(jax.jit(jax.vmap(chain.torque))(q, dq, ddq)) + 0.05 * rng.standard_normal(q.shape)
    cfg = KernelConfig(n_dof=7)
    _, hp = initial_hyperparameters(cfg, None, prior=chain, q=q)
    hp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hp.items()}
    Z = {k: jnp.asarray(v) for k, v in select_inducing(hp, cfg, q, dq, InducingSizes.parse(inducing)).items()}
    noise = 0.05**2 * jnp.eye(7)
    X = (jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq))
    return hp, cfg, chain, Z, X, jnp.asarray(tau), noise, 0.1 * jnp.eye(7)


def _median_time(fn, repeats):
    import jax

    t0 = time.perf_counter()
    first = jax.block_until_ready(fn())
    first_s = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return first, first_s, statistics.median(ts), ts


def measure(args, device_sets) -> dict:
    """Time condition and objective+gradient for each named device set; returns the timings."""
    import equinox as eqx
    import numpy as np

    from lagrangian_gp.posterior.sparse import condition_sparse, sparse_objective

    hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq = _problem(args.samples, args.inducing, args.seed)
    jitter = 1e-8
    import jax

    vg = eqx.filter_jit(jax.value_and_grad(sparse_objective))
    out, results = {}, {}
    for name, devs in device_sets.items():
        def cond(devs=devs):
            return condition_sparse(hp, cfg, X, tau, Z, prior=prior, noise_tau=noise_tau, noise_ddq=noise_ddq, jitter=jitter,
                                    chunk=args.chunk, devices=devs).alpha

        def obj(devs=devs):
            return vg(hp, cfg, prior, Z, X, tau, noise_tau, noise_ddq, jitter, "vfe", args.chunk, tuple(devs))

        row = {"devices": len(devs)}
        for what, fn in (("condition", cond), ("objective", obj)):
            res, first_s, med, ts = _median_time(fn, args.repeats)
            results[(name, what)] = res
            row[f"{what}_first_call_s"] = first_s
            row[f"{what}_median_s"] = med
            row[f"{what}_s"] = ts
            print(f"  {name:>8s} ({len(devs)} device(s)) {what}: first call {first_s:.2f} s, median {med:.3f} s", flush=True)
        out[name] = row
    names = list(device_sets)
    if len(names) == 2:
        a, b = names
        rel = lambda x, y: float(np.max(np.abs(np.asarray(x) - np.asarray(y))) / np.max(np.abs(np.asarray(y))))
        (v2, g2), (v1, g1) = results[(b, "objective")], results[(a, "objective")]
        flat = lambda d: np.concatenate([np.ravel(np.asarray(d[k])) for k in sorted(d)])
        out["difference"] = {"alpha_rel": rel(results[(b, "condition")], results[(a, "condition")]),
                             "objective_rel": abs(float(v2 - v1)) / abs(float(v1)), "gradient_rel": rel(flat(g2), flat(g1))}
    return out


def main():
    args = _args().parse_args()
    if args.child:  # a process with JAX's default devices (one CPU device)
        import jax

        print(json.dumps(measure(args, {"single": jax.devices()[:1]})))
        return
    if args.host_devices < 0 or args.samples < 64 or args.inducing < 1 or args.repeats < 1 or args.chunk < 1:
        raise SystemExit("sparse_devices.py: --host-devices >= 0, --samples >= 64, --inducing, --repeats, --chunk >= 1")
    if args.host_devices > 0:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.host_devices}").strip()
    import jax
    from _common import write_json

    devs = jax.devices()
    print(f"{len(devs)} device(s): {devs}; {args.samples} samples, {args.inducing} inducing inputs per block", flush=True)
    if len(devs) < 2:
        raise SystemExit("only one device: nothing to compare (use --host-devices 2 on a CPU)")
    res = {"same_process": measure(args, {"single": devs[:1], "all": devs})}
    sp = res["same_process"]
    for what in ("condition", "objective"):
        res[f"{what}_speedup"] = sp["single"][f"{what}_median_s"] / sp["all"][f"{what}_median_s"]
        print(f"{what}: {len(devs)} devices {res[f'{what}_speedup']:.2f}x faster than one (same process)", flush=True)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    argv = [sys.executable, __file__, "--child", "--samples", str(args.samples), "--inducing", str(args.inducing),
            "--chunk", str(args.chunk), "--repeats", str(args.repeats), "--seed", str(args.seed)]
    if args.host_devices > 0:
        p = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
        if p.returncode == 0:
            res["one_device_process"] = json.loads(p.stdout.strip().splitlines()[-1])["single"]
            for what in ("condition", "objective"):
                res[f"{what}_speedup_vs_one_device_process"] = (res["one_device_process"][f"{what}_median_s"]
                                                               / sp["all"][f"{what}_median_s"])
                print(f"{what}: {res[f'{what}_speedup_vs_one_device_process']:.2f}x against a 1-device process", flush=True)
        else:
            res["one_device_process_error"] = p.stderr.strip()[-1000:]
    res["setup"] = {"devices": [str(d) for d in devs], "host_devices": args.host_devices, "samples": args.samples,
                    "inducing_per_block": args.inducing, "chunk": args.chunk, "repeats": args.repeats, "jax": jax.__version__,
                    "cpu_count": os.cpu_count(), "loadavg_1min_end": os.getloadavg()[0],
                    "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    write_json(res, args.out)


if __name__ == "__main__":
    main()
