# SPDX-License-Identifier: MIT
"""Scale: the exact L-GP up to D = 2000 and the sparse L-GP on a whole 20 s, 1 kHz log (iiwa).

On the simulated iiwa study's logs and hyperparameters (torque least squares at D = 100):

* **exact L-GP** at each ``--exact`` D (equidistant excitation samples), each in a fresh
  process: conditioning time, the process's peak resident memory (and its increase over a
  process that only loads the data), validation RMS, one-state posterior (mean + covariance)
  time;
* **sparse L-GP** (:func:`lagrangian_gp.fit_sparse`, ``--inducing`` M per block) on every
  excitation sample: fit time (target ≤ 2 min on 2 cores), validation RMS (target: no worse
  than the exact D = 100), one-state posterior time against the exact D = 100 model in the
  same process (target ≥ 5x faster) and the per-sample time of a 2048-state batch, one adaptive L-GP-PD-MO step for both (issue 4's
  streaming target is ≤ 600 µs median) and the sparse model's offline adaptive PD-MO over a
  50 s, 1 kHz log (issue 4: ≤ 30 s).

Validation RMS: against the measured torque on the 30 s validation trajectory at 50 Hz.
Usage: python benchmarks/scale.py [--exact 100,500,1000,2000] [--inducing 20]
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

from lagrangian_gp.experiments.efficiency import time_call

EDGE = 100


def _val(z):
    idx = np.arange(EDGE, len(z["va_q"]) - EDGE, 20)
    return tuple(z[f"va_{k}"][idx] for k in ("q", "dq", "ddq", "tau"))


def _rms(pred, tau):
    return float(np.sqrt(np.mean((np.asarray(pred) - tau) ** 2)))


def child(D: int, folder: str) -> dict:
    """Condition the exact L-GP on D samples in this (fresh) process; peak memory included."""
    import jax

    import lagrangian_gp as lgp

    z = np.load(Path(folder) / "logs.npz")
    ref = lgp.load(Path(folder) / "ref.npz")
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


def main():
    ap = parser(__doc__, "benchmarks/results/scale.json")
    ap.add_argument("--exact", default="100,500,1000,2000", help="data sizes of the exact L-GP")
    ap.add_argument("--inducing", type=int, default=20, help="sparse L-GP inducing inputs per block")
    ap.add_argument("--child", nargs=2, metavar=("D", "FOLDER"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(int(args.child[0]), args.child[1])))
        return

    import jax

    import lagrangian_gp as lgp
    from lagrangian_gp.experiments.iiwa_identification import IiwaConfig, iiwa_study
    from lagrangian_gp.observer import MomentumObserver

    t0 = time.perf_counter()
    st = iiwa_study(IiwaConfig())
    ref = st["lgp"]
    tr, va = st["logs"]["train"], st["logs"]["val"]
    res = {"devices": [str(d) for d in jax.devices()], "hyperparameters": "iiwa study, torque least squares at D = 100",
           "study_s": time.perf_counter() - t0, "exact": []}
    with tempfile.TemporaryDirectory() as folder:
        ref.save(Path(folder) / "ref.npz")
        np.savez(Path(folder) / "logs.npz", **{f"tr_{k}": tr[k] for k in ("q", "dq", "ddq", "tau")},
                 **{f"va_{k}": va[k] for k in ("q", "dq", "ddq", "tau")})
        for D in [0] + [int(x) for x in args.exact.split(",")]:
            p = subprocess.run([sys.executable, __file__, "--child", str(D), folder], capture_output=True, text=True)
            if p.returncode != 0:
                res["exact"].append({"D": D, "failed": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"rc {p.returncode}"})
                print(f"exact D = {D}: failed ({res['exact'][-1]['failed']})", flush=True)
                continue
            r = json.loads(p.stdout.strip().splitlines()[-1])
            if D == 0:
                res["baseline_rss_GB"] = r["rss_after_load_GB"]
                continue
            r["rss_increase_GB"] = r["peak_rss_GB"] - res["baseline_rss_GB"]
            res["exact"].append(r)
            print(f"exact D = {D}: condition {r['condition_s']:.1f} s, peak RSS {r['peak_rss_GB']:.2f} GB "
                  f"(+{r['rss_increase_GB']:.2f}), validation RMS {r['val_rms_Nm']:.3f} Nm, one state "
                  f"{r['posterior_one_state']['median_us']:.0f} µs", flush=True)

    # the sparse L-GP on every excitation sample, against the exact D = 100 in this process
    z = {f"va_{k}": va[k] for k in ("q", "dq", "ddq", "tau")}
    vq, vdq, vddq, vtau = _val(z)
    all_idx = np.arange(EDGE, len(tr["q"]) - EDGE)
    t = time.perf_counter()
    sp = lgp.fit_sparse(*(tr[k][all_idx] for k in ("q", "dq", "ddq", "tau")), inducing=args.inducing, hyperparameters=ref)
    fit_s = time.perf_counter() - t
    x1 = (vq[10], vdq[10], vddq[10])
    s = {"n_data": int(len(all_idx)), "inducing_per_block": args.inducing, "n_inducing": sp.n_inducing, "fit_s": fit_s,
         "val_rms_Nm": _rms(sp.torque_mean(vq, vdq, vddq), vtau), "exact100_val_rms_Nm": _rms(ref.torque_mean(vq, vdq, vddq), vtau)}
    xb = tuple(np.resize(a, (2048, a.shape[1])) for a in (vq, vdq, vddq))  # a batch of 2048 validation states
    for name, m in (("sparse", sp), ("exact100", ref)):
        s[f"{name}_posterior_one_state"] = time_call(lambda m=m: jax.block_until_ready(m.torque(*x1).cov), 300)
        tb = time_call(lambda m=m: jax.block_until_ready(m.torque(*xb).cov), 5)
        s[f"{name}_posterior_batched_per_sample_us"] = tb["median_us"] / len(xb[0])
        obs = MomentumObserver.create(m, observer="pd-mo", gain="adaptive")
        state = obs.init(0.0, *(np.asarray(a) for a in x1[:2]))
        step = jax.jit(lambda st_, *a, _o=obs: _o.step(st_, *a))
        s[f"{name}_adaptive_pdmo_step"] = time_call(
            lambda step=step, state=state: jax.block_until_ready(step(state, 0.001, x1[0], x1[1], np.zeros(7))[1].r), 300)
    # issue 4's offline target with the sparse model: a 50 s, 1 kHz log (the validation log, tiled)
    T = 50_000
    rep = lambda a: np.concatenate([a] * (T // len(a) + 1))[:T]  # noqa: E731
    lq, ldq, lddq, ltau = (rep(va[k]) for k in ("q", "dq", "ddq", "tau"))
    lt = np.arange(T) / 1000.0
    obs = MomentumObserver.create(sp, observer="pd-mo", gain="adaptive", acceleration="measured")
    obs.run(lt[:2048], lq[:2048], ldq[:2048], ltau[:2048], ddq=lddq[:2048])  # compile
    t = time.perf_counter()
    obs.run(lt, lq, ldq, ltau, ddq=lddq)
    s["sparse_offline_pdmo_50s_s"] = time.perf_counter() - t
    s["posterior_speedup"] = s["exact100_posterior_one_state"]["median_us"] / s["sparse_posterior_one_state"]["median_us"]
    s["posterior_batched_speedup"] = s["exact100_posterior_batched_per_sample_us"] / s["sparse_posterior_batched_per_sample_us"]
    s["pdmo_step_speedup"] = s["exact100_adaptive_pdmo_step"]["median_us"] / s["sparse_adaptive_pdmo_step"]["median_us"]
    res["sparse"] = s
    print(f"sparse L-GP on {s['n_data']} samples (m = {s['n_inducing']}): fit {fit_s:.1f} s, validation RMS "
          f"{s['val_rms_Nm']:.3f} Nm (exact D = 100: {s['exact100_val_rms_Nm']:.3f}); one-state posterior "
          f"{s['sparse_posterior_one_state']['median_us']:.0f} vs {s['exact100_posterior_one_state']['median_us']:.0f} µs "
          f"({s['posterior_speedup']:.2f}x), batched {s['sparse_posterior_batched_per_sample_us']:.0f} vs "
          f"{s['exact100_posterior_batched_per_sample_us']:.0f} µs per sample ({s['posterior_batched_speedup']:.2f}x); adaptive PD-MO step {s['sparse_adaptive_pdmo_step']['median_us']:.0f} vs "
          f"{s['exact100_adaptive_pdmo_step']['median_us']:.0f} µs; offline adaptive PD-MO over 50 s "
          f"{s['sparse_offline_pdmo_50s_s']:.1f} s")
    write_json(res, args.out)


if __name__ == "__main__":
    main()
