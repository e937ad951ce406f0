# SPDX-License-Identifier: MIT
r"""Fig. 12: efficiency of LS, the standard GP and the L-GP over data sizes, plus the sparse L-GP.

On the simulated iiwa study's logs (:func:`~lagrangian_gp.studies.iiwa_identification.iiwa_study`:
20 s excitation, 30 s validation, 1 kHz), for each data size D (equidistant excitation samples):

* **LS**: unconstrained least squares on the base parameters + friction + offsets on the D
  samples (NaN where D·n is too few for the regressor's rank);
* **SE-GP**: one SE-ARD GP per joint with the study's hyperparameters (marginal likelihood at
  D = 100) conditioned on the D samples;
* **L-GP**: the exact L-GP with the study's hyperparameters (torque least squares at D = 100,
  the paper's method) conditioned on the D samples. Both GPs keep their D = 100 hyperparameters:
  refitting at every D would dominate the run (the SE-GP's marginal-likelihood fit alone takes
  minutes at D ≥ 400) and is not what the timing is meant to show; the D = 100 fit times are
  reported separately;
* **sparse L-GP** (beyond the paper): the same hyperparameters, conditioned on *all* excitation
  samples through inducing variables (:func:`lagrangian_gp.fit_sparse`, M = 20 per block).

Reported per model and D: RMS torque error on the training segment and the validation segment
(against the measured torque, as the paper) with the standard deviation of the per-sample
error norm (the shaded band), fit time, and the per-sample prediction time for one state
(mean only, and mean + covariance) as median with the 25-75 % range over repeated calls.
Prediction timings are wall-clock on this machine and include JAX's dispatch.

Small size (tests): the small iiwa study, D in (10, 24), sparse M = 4.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from ..baselines import condition_segp, least_squares
from ..fitting import fit_sparse
from ..posterior.prior import LagrangianPrior
from .common import time_call
from .iiwa_identification import IiwaConfig, iiwa_study
from .runner import StudyRunner, runner_or_new

__all__ = ["run_fig12", "D_FULL"]

D_FULL = (10, 20, 40, 100, 200, 400, 1000)
D_SMALL = (10, 24)
REPEATS = 50


def _fit_timed(fn):
    """(result, first call incl. JAX compilation [s], second call [s])."""
    t = time.perf_counter()
    jax.block_until_ready(fn().alpha)
    first = time.perf_counter() - t
    t = time.perf_counter()
    out = fn()
    jax.block_until_ready(out.alpha)
    return out, first, time.perf_counter() - t


def _errors(pred, tau) -> dict:
    e = np.asarray(pred) - tau
    norm = np.linalg.norm(e, axis=1)
    return {"rms_Nm": float(np.sqrt(np.mean(e**2))), "norm_mean_Nm": float(norm.mean()), "norm_std_Nm": float(norm.std())}


def run_fig12(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Fig. 12 (+ the sparse L-GP): accuracy and timings over D for LS, SE-GP and L-GP."""
    runner = runner_or_new(runner)
    cfg = IiwaConfig(seed=seed, small=small)
    st = iiwa_study(cfg, runner)
    c = st.cfg
    ref = st.lgp  # hyperparameters, prior, noise of the study's D = 100 fit
    tr, va = st.logs["train"], st.logs["val"]
    edge = 100
    get = lambda L, idx: tuple(L[k][idx] for k in ("q", "dq", "ddq", "tau"))  # noqa: E731
    N = len(tr["t"])
    ev_stride = 2 * c.eval_stride  # 50 Hz evaluation grid (the L-GP mean at D = 1000 is the cost)
    ev = {"train": get(tr, np.arange(edge, N - edge, ev_stride)), "val": get(va, np.arange(edge, len(va["t"]) - edge, ev_stride))}
    sizes = D_SMALL if small else D_FULL
    repeats = 5 if small else REPEATS
    rows = {m: [] for m in ("ls", "segp", "lgp")}
    t0 = time.perf_counter()
    x1 = tuple(a[len(a) // 2] for a in ev["val"][:3])  # one validation state for the timings

    for D in sizes:
        idx = np.linspace(edge, N - edge - 1, D).astype(int)
        data = get(tr, idx)
        # LS
        row = {"D": D}
        t = time.perf_counter()
        try:
            ls = least_squares(st.vendor, *data)
            row["fit_s"] = time.perf_counter() - t
            for seg, d in ev.items():
                row[seg] = _errors(ls.torque_mean(*d[:3]), d[3])
            row["predict_mean"] = time_call(lambda: ls.torque_mean(*x1), repeats)
        except ValueError as exc:  # too few samples for the regressor's rank
            row["skipped"] = str(exc).splitlines()[0]
        rows["ls"].append(row)
        # SE-GP
        row = {"D": D}
        gp, row["fit_first_s"], row["fit_s"] = _fit_timed(lambda: condition_segp(st.segp, *data))
        for seg, d in ev.items():
            row[seg] = _errors(gp.torque(*d[:3]).mean, d[3])
        row["predict_mean_cov"] = time_call(lambda: jax.block_until_ready(gp.torque(*x1).mean), repeats)
        rows["segp"].append(row)
        # L-GP (exact), the study's hyperparameters
        row = {"D": D}
        model, row["fit_first_s"], row["fit_s"] = _fit_timed(lambda: ref.with_data(*data))
        for seg, d in ev.items():
            row[seg] = _errors(model.torque_mean(*d[:3]), d[3])
        row["predict_mean"] = time_call(lambda: jax.block_until_ready(model.torque_mean(*x1)), repeats)
        row["predict_mean_cov"] = time_call(lambda: jax.block_until_ready(model.torque(*x1).cov), repeats)
        rows["lgp"].append(row)
        print(f"  [fig12] D = {D}: LS {rows['ls'][-1].get('val', {}).get('rms_Nm', float('nan')):.3g}, "
              f"SE-GP {rows['segp'][-1]['val']['rms_Nm']:.3g}, L-GP {row['val']['rms_Nm']:.3g} Nm validation RMS "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        del model

    # sparse L-GP on every excitation sample
    all_idx = np.arange(edge, N - edge)
    M = 4 if small else 20
    t = time.perf_counter()
    sp = fit_sparse(*get(tr, all_idx), inducing=M, prior=LagrangianPrior.of(ref))
    sparse = {"D": int(len(all_idx)), "inducing_per_block": M, "n_inducing": sp.n_inducing, "fit_s": time.perf_counter() - t}
    for seg, d in ev.items():
        sparse[seg] = _errors(sp.torque_mean(*d[:3]), d[3])
    sparse["predict_mean"] = time_call(lambda: jax.block_until_ready(sp.torque_mean(*x1)), repeats)
    sparse["predict_mean_cov"] = time_call(lambda: jax.block_until_ready(sp.torque(*x1).cov), repeats)
    print(f"  [fig12] sparse L-GP on {sparse['D']} samples (m = {sp.n_inducing}): validation RMS "
          f"{sparse['val']['rms_Nm']:.3g} Nm ({time.perf_counter() - t0:.0f} s)", flush=True)

    metrics = {
        "setup": {
            "data_sizes": list(sizes), "eval_rate_hz": c.rate_hz / ev_stride, "timing_repeats": repeats,
            "lgp_hyperparameters": f"the iiwa study's torque-least-squares fit at D = {c.n_train} (fixed for every D)",
            "lgp_hyperparameter_fit_s": ref.info.get("fit_seconds"),
            "segp_hyperparameters": f"the iiwa study's marginal-likelihood fit at D = {c.n_train} (fixed for every D)",
            "fit_s_means": "conditioning on the D samples with fixed hyperparameters (LS: the least-squares solve), "
            "second call; fit_first_s: the first call, including JAX compilation for the new shape; sparse: one call incl. compilation",
            "note": "errors against the measured torque; *_std = standard deviation of the per-sample error norm; "
            "timings: one state, median and 25-75 % over repeated calls, wall-clock incl. JAX dispatch",
        },
        "ls": rows["ls"], "segp": rows["segp"], "lgp": rows["lgp"], "sparse_lgp": sparse,
    }
    fig = _plot(metrics)
    arrays = {}
    for m in ("ls", "segp", "lgp"):
        arrays[f"{m}_D"] = np.array([r["D"] for r in rows[m]])
        for seg in ("train", "val"):
            arrays[f"{m}_rms_{seg}"] = np.array([r.get(seg, {}).get("rms_Nm", np.nan) for r in rows[m]])
        arrays[f"{m}_fit_s"] = np.array([r.get("fit_s", np.nan) for r in rows[m]])
    return metrics, {"fig12_efficiency": fig}, arrays


def _plot(metrics):
    import matplotlib.pyplot as plt

    colors = {"ls": "tab:orange", "segp": "tab:green", "lgp": "tab:blue"}
    labels = {"ls": "LS", "segp": "SE-GP", "lgp": "L-GP (exact)"}
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    sp = metrics["sparse_lgp"]
    for j, seg in enumerate(("train", "val")):
        a = ax[0, j]
        for m in ("ls", "segp", "lgp"):
            rs = [r for r in metrics[m] if seg in r]
            if not rs:
                continue
            D = np.array([r["D"] for r in rs])
            mu = np.array([r[seg]["norm_mean_Nm"] for r in rs])
            sd = np.array([r[seg]["norm_std_Nm"] for r in rs])
            a.loglog(D, mu, "-o", color=colors[m], label=labels[m], ms=3)
            a.fill_between(D, np.maximum(mu - sd, 1e-3), mu + sd, color=colors[m], alpha=0.15)
        a.errorbar([sp["D"]], [sp[seg]["norm_mean_Nm"]], yerr=[[min(sp[seg]["norm_std_Nm"], 0.9 * sp[seg]["norm_mean_Nm"])], [sp[seg]["norm_std_Nm"]]],
                   fmt="*", color="tab:purple", ms=10, label=f"sparse L-GP (m = {sp['n_inducing']})")
        a.set_title(f"{'training' if seg == 'train' else 'validation'} error ‖τ − τ̂‖")
        a.set_xlabel("data size D")
        a.set_ylabel("Nm")
        a.legend(fontsize=8)
    a = ax[1, 0]
    for m in ("ls", "segp", "lgp"):
        rs = [r for r in metrics[m] if "fit_s" in r]
        a.loglog([r["D"] for r in rs], [r["fit_s"] for r in rs], "-o", color=colors[m], label=labels[m], ms=3)
    a.loglog([sp["D"]], [sp["fit_s"]], "*", color="tab:purple", ms=10, label="sparse L-GP")
    a.set_title("fit time (GPs: conditioning, hyperparameters from D = 100)")
    a.set_xlabel("data size D")
    a.set_ylabel("s")
    a.legend(fontsize=8)
    a = ax[1, 1]
    for m, key, style in (("ls", "predict_mean", "-o"), ("segp", "predict_mean_cov", "-o"), ("lgp", "predict_mean", "--o"), ("lgp", "predict_mean_cov", "-o")):
        rs = [r for r in metrics[m] if key in r]
        if not rs:
            continue
        D = np.array([r["D"] for r in rs])
        med = np.array([r[key]["median_us"] for r in rs])
        a.loglog(D, med, style, color=colors[m], ms=3, label=f"{labels[m]} {'mean' if key == 'predict_mean' else 'mean + cov'}")
        a.fill_between(D, [r[key]["p25_us"] for r in rs], [r[key]["p75_us"] for r in rs], color=colors[m], alpha=0.15)
    for key, mk in (("predict_mean", "x"), ("predict_mean_cov", "*")):
        a.loglog([sp["D"]], [sp[key]["median_us"]], mk, color="tab:purple", ms=9, label=f"sparse L-GP {'mean' if key == 'predict_mean' else 'mean + cov'}")
    a.set_title("prediction time, one state (median, 25-75 %)")
    a.set_xlabel("data size D")
    a.set_ylabel("µs")
    a.legend(fontsize=7)
    fig.suptitle("simulated iiwa: efficiency of LS, SE-GP and L-GP over data sizes (Fig. 12)")
    fig.tight_layout()
    return fig
