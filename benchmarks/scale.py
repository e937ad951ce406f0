# SPDX-License-Identifier: MIT
"""Scale: the exact L-GP up to D = 2000 and the sparse L-GP on a whole 20 s, 1 kHz log (iiwa).

On the simulated iiwa study's logs and hyperparameters (torque least squares at D = 100):

* **exact L-GP** at each ``--exact`` D (equidistant excitation samples), each in a fresh
  process: conditioning time, the process's peak resident memory (and its increase over a
  process that only loads the data), validation RMS, one-state posterior (mean + covariance)
  time;
* **sparse L-GP** (:func:`lagrangian_gp.fit_sparse`) on every excitation sample, once per
  ``--inducing`` size (``M`` inputs per block, or ``K,P,F,A`` kinetic, potential, friction,
  additive inputs): fit time (target ≤ 2 min on 2 cores), validation RMS (target: no worse
  than the exact D = 100), the posterior (mean + covariance) against the exact D = 100 model
  in the same process (target ≥ 5x faster): one state per call and per state of a 2048-state
  batch; one adaptive L-GP-PD-MO step for both (issue 4's streaming target is ≤ 600 µs
  median) and the sparse model's offline adaptive PD-MO over a 50 s, 1 kHz log (issue 4:
  ≤ 30 s);
* **pinned** (a child process on one core, ``observer.pin_to_cpu``, as a real-time loop runs):
  the one-state posterior of every model again, and what a single call costs whatever the
  model: the per-call floor (the public method's checks and the dispatch of a jitted no-op
  that takes the model), the rigid-body prior's torque and the prior block K(x, x), each
  jitted alone.

Validation RMS: against the measured torque on the 30 s validation trajectory at 50 Hz.
Usage: python benchmarks/scale.py [--exact 100,500,1000,2000] [--inducing 20 20,5,5,5]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import parser, write_json

from lagrangian_gp.studies.common import time_call

EDGE = 100


def _val(z):
    idx = np.arange(EDGE, len(z["va_q"]) - EDGE, 20)
    return tuple(z[f"va_{k}"][idx] for k in ("q", "dq", "ddq", "tau"))


def _rms(pred, tau):
    return float(np.sqrt(np.mean((np.asarray(pred) - tau) ** 2)))


def _run_child(*argv) -> tuple[dict | None, str | None]:
    """Run this script with ``argv`` in a fresh process: (its JSON result, None) or (None, why it failed)."""
    p = subprocess.run([sys.executable, __file__, *argv], capture_output=True, text=True)
    if p.returncode != 0:
        return None, p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"rc {p.returncode}"
    return json.loads(p.stdout.strip().splitlines()[-1]), None


def child(D: int, folder: str) -> dict:
    """Condition the exact L-GP on D samples in this (fresh) process; peak memory included."""
    import jax

    import lagrangian_gp as lgp

    z = np.load(Path(folder) / "logs.npz")
    ref = lgp.load(Path(folder) / "exact100.npz")
    out = {"D": D, "rss_after_load_GB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}
    if D == 0:
        return out
    N = len(z["tr_q"])
    idx = np.linspace(EDGE, N - EDGE - 1, D).astype(int)
    X = tuple(z[f"tr_{k}"][idx] for k in ("q", "dq", "ddq"))
    t = time.perf_counter()
    m = ref.with_data(*X, z["tr_tau"][idx])
    jax.block_until_ready(m.chol_inv)
    out["condition_s"] = time.perf_counter() - t
    out["n_observations"] = int(m.alpha.shape[0])
    vq, vdq, vddq, vtau = _val(z)
    out["val_rms_Nm"] = _rms(m.torque_mean(vq, vdq, vddq), vtau)
    x1 = (vq[10], vdq[10], vddq[10])
    out["posterior_one_state"] = time_call(lambda: jax.block_until_ready(m.torque(*x1).cov), 5 if D >= 1000 else 30)
    out["peak_rss_GB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return out


def pinned_child(folder: str, names: list[str]) -> dict:
    """One-state posterior of the saved models, and the costs every single call shares, in this
    process pinned to one core before JAX starts."""
    from lagrangian_gp.observers import pin_to_cpu

    pin_to_cpu()
    import jax
    import jax.numpy as jnp

    import lagrangian_gp as lgp
    from lagrangian_gp import kernels as K
    from lagrangian_gp.protocol import JittedCore, query

    z = np.load(Path(folder) / "logs.npz")
    vq, vdq, vddq, _ = _val(z)
    x1 = (vq[10], vdq[10], vddq[10])
    xj = tuple(jnp.asarray(a) for a in x1)
    out = {}
    core = jax.jit(lambda m, q, dq, ddq: m.torque_at(q, dq, ddq))
    noop = JittedCore(jax.jit(lambda m, q, dq, ddq: q), None)  # a jitted core that does nothing
    # what every single call of this prior and kernel computes: the prior's torque and K(x, x)
    shared = JittedCore(jax.jit(lambda m, q, dq, ddq: (m.prior.torque(q, dq, ddq),
                                             K.torque_cross_block(m.hyperparameters, m.cfg, (q, dq, ddq), (q, dq, ddq)))), None)
    for name in names:
        m = lgp.load(Path(folder) / f"{name}.npz")
        r = {
            "public_one_state": time_call(lambda m=m: jax.block_until_ready(m.torque(*x1).cov), 1000),
            "jitted_core": time_call(lambda m=m: jax.block_until_ready(core(m, *xj)), 1000),
        }
        if name == "exact100":  # the same prior and kernel as every sparse model here
            for key, c in (("per_call_floor", noop), ("shared_single_call", shared)):
                r[key] = time_call(lambda m=m, c=c: jax.block_until_ready(
                    query(m, "torque", c, q=x1[0], dq=x1[1], ddq=x1[2])), 1000)
        out[name] = r
    return out


def main():
    ap = parser(__doc__, "benchmarks/results/scale.json")
    ap.add_argument("--exact", default="100,500,1000,2000", help="data sizes of the exact L-GP")
    ap.add_argument("--inducing", nargs="+", default=["20", "20,5,5,5"],
                    help="sparse L-GP inducing sizes, each M (inputs per block) or K,P,F,A")
    ap.add_argument("--child", nargs=2, metavar=("D", "FOLDER"), help=argparse.SUPPRESS)
    ap.add_argument("--pinned-child", nargs="+", metavar="FOLDER NAME", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(int(args.child[0]), args.child[1])))
        return
    if args.pinned_child:
        print(json.dumps(pinned_child(args.pinned_child[0], args.pinned_child[1:])))
        return

    import jax

    import lagrangian_gp as lgp
    from lagrangian_gp.observers import CovarianceAdaptiveGain, PDMomentumObserver
    from lagrangian_gp.posterior import InducingSizes
    from lagrangian_gp.studies.iiwa_identification import IiwaConfig, iiwa_study

    sizes = [InducingSizes.parse(spec) for spec in args.inducing]  # refuse a bad size before the study
    t0 = time.perf_counter()
    st = iiwa_study(IiwaConfig())
    ref = st.lgp
    tr, va = st.logs["train"], st.logs["val"]
    res = {"devices": [str(d) for d in jax.devices()], "hyperparameters": "iiwa study, torque least squares at D = 100",
           "study_s": time.perf_counter() - t0, "exact": []}
    folder_ctx = tempfile.TemporaryDirectory()
    folder = folder_ctx.name
    ref.save(Path(folder) / "exact100.npz")
    np.savez(Path(folder) / "logs.npz", **{f"tr_{k}": tr[k] for k in ("q", "dq", "ddq", "tau")},
             **{f"va_{k}": va[k] for k in ("q", "dq", "ddq", "tau")})
    for D in [0] + [int(x) for x in args.exact.split(",")]:
        r, failed = _run_child("--child", str(D), folder)
        if failed:
            res["exact"].append({"D": D, "failed": failed})
            print(f"exact D = {D}: failed ({failed})", flush=True)
            continue
        if D == 0:
            res["baseline_rss_GB"] = r["rss_after_load_GB"]
            continue
        r["rss_increase_GB"] = r["peak_rss_GB"] - res["baseline_rss_GB"]
        res["exact"].append(r)
        print(f"exact D = {D}: condition {r['condition_s']:.1f} s, peak RSS {r['peak_rss_GB']:.2f} GB "
              f"(+{r['rss_increase_GB']:.2f}), validation RMS {r['val_rms_Nm']:.3f} Nm, one state "
              f"{r['posterior_one_state']['median_us']:.0f} µs", flush=True)

    z = {f"va_{k}": va[k] for k in ("q", "dq", "ddq", "tau")}
    vq, vdq, vddq, vtau = _val(z)
    x1 = (vq[10], vdq[10], vddq[10])
    xb = tuple(np.resize(a, (2048, a.shape[1])) for a in (vq, vdq, vddq))  # a batch of 2048 validation states

    def posterior_times(m) -> dict:
        obs = PDMomentumObserver(m, CovarianceAdaptiveGain())
        state = obs.init(0.0, *(np.asarray(a) for a in x1[:2]))
        step = jax.jit(lambda st_, *a, _o=obs: _o.step(st_, *a))
        return {
            "posterior_one_state": time_call(lambda: jax.block_until_ready(m.torque(*x1).cov), 300),
            "posterior_batched_per_sample_us": time_call(lambda: jax.block_until_ready(m.torque(*xb).cov), 5)["median_us"] / len(xb[0]),
            "adaptive_pdmo_step": time_call(lambda: jax.block_until_ready(step(state, 0.001, x1[0], x1[1], np.zeros(7))[1].r), 300),
        }

    # the baseline: the exact D = 100 model in this process
    base = {"val_rms_Nm": _rms(ref.torque_mean(vq, vdq, vddq), vtau), **posterior_times(ref)}
    res["exact100_baseline"] = base
    # issue 4's offline target with the sparse model: a 50 s, 1 kHz log (the validation log, tiled)
    T = 50_000
    rep = lambda a: np.concatenate([a] * (T // len(a) + 1))[:T]  # noqa: E731
    lq, ldq, lddq, ltau = (rep(va[k]) for k in ("q", "dq", "ddq", "tau"))
    lt = np.arange(T) / 1000.0
    all_idx = np.arange(EDGE, len(tr["q"]) - EDGE)
    res["sparse"] = []
    names = ["exact100"]
    for spec, sz in zip(args.inducing, sizes):
        t = time.perf_counter()
        sp = lgp.fit_sparse(*(tr[k][all_idx] for k in ("q", "dq", "ddq", "tau")), inducing=sz, prior=lgp.LagrangianPrior.of(ref))
        fit_s = time.perf_counter() - t
        s = {"inducing": spec, "inducing_sizes": sp.info["inducing_sizes"], "n_data": int(len(all_idx)),
             "n_inducing": sp.n_inducing, "fit_s": fit_s, "val_rms_Nm": _rms(sp.torque_mean(vq, vdq, vddq), vtau),
             "exact100_val_rms_Nm": base["val_rms_Nm"], **posterior_times(sp)}
        obs = PDMomentumObserver(sp, CovarianceAdaptiveGain(measured_acceleration=True))
        obs.run(lt[:2048], lq[:2048], ldq[:2048], ltau[:2048], ddq=lddq[:2048])  # compile
        t = time.perf_counter()
        obs.run(lt, lq, ldq, ltau, ddq=lddq)
        s["offline_pdmo_50s_s"] = time.perf_counter() - t
        s["posterior_speedup"] = base["posterior_one_state"]["median_us"] / s["posterior_one_state"]["median_us"]
        s["posterior_batched_speedup"] = base["posterior_batched_per_sample_us"] / s["posterior_batched_per_sample_us"]
        s["pdmo_step_speedup"] = base["adaptive_pdmo_step"]["median_us"] / s["adaptive_pdmo_step"]["median_us"]
        name = "sparse_" + spec.replace(",", "_")
        sp.save(Path(folder) / f"{name}.npz")
        names.append(name)
        res["sparse"].append(s)
        print(f"sparse L-GP {spec} on {s['n_data']} samples (m = {s['n_inducing']}): fit {fit_s:.1f} s, validation RMS "
              f"{s['val_rms_Nm']:.3f} Nm (exact D = 100: {base['val_rms_Nm']:.3f}); one-state posterior "
              f"{s['posterior_one_state']['median_us']:.0f} vs {base['posterior_one_state']['median_us']:.0f} µs "
              f"({s['posterior_speedup']:.2f}x), batched {s['posterior_batched_per_sample_us']:.1f} vs "
              f"{base['posterior_batched_per_sample_us']:.1f} µs per state ({s['posterior_batched_speedup']:.1f}x); "
              f"adaptive PD-MO step {s['adaptive_pdmo_step']['median_us']:.0f} vs "
              f"{base['adaptive_pdmo_step']['median_us']:.0f} µs; offline adaptive PD-MO over 50 s "
              f"{s['offline_pdmo_50s_s']:.1f} s", flush=True)
    # the one-state posterior again, pinned to one core, with the costs every call shares
    pin, failed = _run_child("--pinned-child", folder, *names)
    if failed:
        res["pinned"] = {"failed": failed}
    else:
        e = pin["exact100"]
        for name, s in zip(names[1:], res["sparse"]):
            s["pinned_public_one_state"] = pin[name]["public_one_state"]
            s["pinned_jitted_core"] = pin[name]["jitted_core"]
            s["posterior_speedup_pinned"] = e["public_one_state"]["median_us"] / pin[name]["public_one_state"]["median_us"]
        res["exact100_baseline"]["pinned"] = e
        shared = e["shared_single_call"]["median_us"]
        res["pinned_single_call_speedup_bound"] = e["public_one_state"]["median_us"] / shared
        print(f"pinned: exact D = 100 one state {e['public_one_state']['median_us']:.0f} µs (jitted core "
              f"{e['jitted_core']['median_us']:.0f}); " + "; ".join(
                  f"{s['inducing']}: {s['pinned_public_one_state']['median_us']:.0f} µs ({s['posterior_speedup_pinned']:.2f}x)"
                  for s in res["sparse"])
              + f"; a call computing only what every model shares (prior torque, K(x, x)) {shared:.0f} µs, of which "
              f"the per-call floor {e['per_call_floor']['median_us']:.0f} µs: a single call's speed-up is at most "
              f"{res['pinned_single_call_speedup_bound']:.1f}x", flush=True)
    folder_ctx.cleanup()
    write_json(res, args.out)


if __name__ == "__main__":
    main()
