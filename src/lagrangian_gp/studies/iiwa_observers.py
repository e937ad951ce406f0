# SPDX-License-Identifier: MIT
r"""Disturbance observation on the simulated iiwa (paper Sec. V-C: Table I, Fig. 11).

Two scenarios on the 30 s validation trajectory of the identification study
(:func:`~lagrangian_gp.studies.iiwa_identification.iiwa_study`):

* ``free``: the arm as identified, τ_ext = 0;
* ``gripper``: a Schunk-like payload (:data:`~lagrangian_gp.studies.iiwa_sim.GRIPPER`: 1.2 kg, COM
  (1, 0, 6) cm from the flange, box inertia) mounted at the flange. Its inertial and
  gravitational forces are the external torque. Two references: **exact**, from the simulator,
  τ_ext = −(rnea_with − rnea_without) at the true states; and **as in the paper**, the
  difference of two PC-LS models identified on the same excitation without and with the
  gripper, evaluated at the logged states.

Six observers with the same gains in both scenarios (Table II: static 40 I, K_D = 20 I,
K₁ = K₂ = K₃ = 20 I): ``nominal_mo`` (classical MO on the vendor model, standing in for KUKA's
built-in estimate), ``param_mo`` (classical MO on the PC-LS model), ``lgp_mo_static``,
``lgp_pdmo_static``, ``lgp_mo_adaptive``, ``lgp_pdmo_adaptive`` (adaptive gains with Σ_τ at the
observer's own acceleration estimate). Inputs are the logged signals (quantised q, filtered q̇,
the sensor torque; the last 0.1 s, where the zero-phase filter's end transient corrupts q̇, is
dropped); errors r − τ_ext after a 0.5 s start-up: RMS over joints and time, STD per
joint averaged over joints.

Bounds: for the MO observers, Theorem 1's radius with the local model-error bound,
ρ(x) = (k̄/k̲)·β·√λ_max(Σ_τ(x)) (β of Lemma 1 on the finite set of evaluated states,
δ = 1e-2); for the PD-MO observers, the LMI certificate's radius of
:func:`~lagrangian_gp.observers.theory.pd_certificate` with Δ = max ρ-numerator and the App. C
Δ̃ of ``table2``. Σ_τ is evaluated at 100 Hz and held in between.
"""

from __future__ import annotations

import time

import numpy as np

from .. import bounds as B
from ..internal import run_observer_many
from ..baselines import physically_consistent_least_squares
from ..observers import (
    CovarianceAdaptiveGain,
    MomentumObserver,
    PDMomentumObserver,
    run_together,
)
from ..observers import theory as th
from ..options import ADAPTIVE_GAIN, DERIVATIVE_GAIN, STATIC_GAIN
from .common import progress
from .iiwa_identification import IiwaConfig, derivative_bounds, iiwa_study
from .iiwa_sim import GRIPPER, SimulatedIiwa, prefetch_study_runs, study_simulations
from .runner import StudyRunner, runner_or_new

__all__ = ["observer_study", "prefetch_gripper_runs", "run_table1", "run_fig11", "OBSERVERS", "table1_markdown"]

OBSERVERS = ("nominal_mo", "param_mo", "lgp_mo_static", "lgp_pdmo_static", "lgp_mo_adaptive", "lgp_pdmo_adaptive")
LABELS = {
    "nominal_mo": "Nominal (vendor) MO",
    "param_mo": "Parametric MO (PC-LS)",
    "lgp_mo_static": "Static L-GP-MO",
    "lgp_pdmo_static": "Static L-GP-PD-MO",
    "lgp_mo_adaptive": "Σ-adapt. L-GP-MO",
    "lgp_pdmo_adaptive": "Σ-adapt. L-GP-PD-MO",
}
PAPER_TABLE1 = {  # real iiwa, STD / RMS free, STD / RMS disturbed
    "nominal_mo": (0.7785, 0.8567, 0.8986, 1.0104),
    "param_mo": (0.6330, 0.8062, 0.7151, 0.9109),
    "lgp_mo_static": (0.5699, 0.7624, 0.6475, 0.8753),
    "lgp_pdmo_static": (0.4879, 0.6941, 0.5575, 0.7046),
    "lgp_mo_adaptive": (0.4672, 0.6525, 0.5697, 0.7810),
    "lgp_pdmo_adaptive": (0.4864, 0.6783, 0.5330, 0.6878),
}
TRANSIENT_S = 0.5


def _gripper_jobs(st):
    """The two runs with the gripper: the excitation (for the paper's PC-LS reference) and the
    validation motion; ``(simulator, jobs)`` of :func:`~lagrangian_gp.studies.iiwa_sim.simulations`."""
    c = st.cfg
    t = np.arange(int(round(c.excitation_s * c.rate_hz))) / c.rate_hz
    tv = np.arange(int(round(c.validation_s * c.rate_hz))) / c.rate_hz
    jobs = [((t, *st.excitation.evaluate(t)), {"seed": c.seed + 2}), ((tv, *st.validation.evaluate(tv)), {"seed": c.seed + 3})]
    return SimulatedIiwa(st.sim.effects, payload=GRIPPER), jobs


def prefetch_gripper_runs(cfg: IiwaConfig, runner: StudyRunner) -> None:
    """Submit Table I's gripper runs to the runner's simulation stream (``lgp demo``)."""
    st = iiwa_study(cfg, runner)
    prefetch_study_runs(runner.stream, "table1", st, *_gripper_jobs(st))


def observer_study(cfg: IiwaConfig, runner: StudyRunner | None = None) -> dict:
    """The six observers of Table I and Fig. 11 on the free and the gripper runs. Computed once per ``runner``
    (:class:`~lagrangian_gp.studies.runner.StudyRunner`)."""
    return runner_or_new(runner).shared(_observer_study, cfg)


def _observer_study(runner: StudyRunner, cfg: IiwaConfig) -> dict:
    st = iiwa_study(cfg, runner)
    c = st.cfg
    t0 = time.perf_counter()
    sim_g, jobs = _gripper_jobs(st)
    log_exc, log_val = study_simulations("table1", st, sim_g, jobs, stream=runner.stream)
    # the paper's reference: PC-LS identified with the gripper on the same excitation
    edge = 100
    idx = np.arange(edge, len(log_exc["t"]) - edge, c.id_stride)
    pcls_g = physically_consistent_least_squares(st.vendor, *(log_exc[k][idx] for k in ("q", "dq", "ddq", "tau")))
    logs = {"free": st.logs["val"], "gripper": log_val}
    # drop the last 0.1 s: the zero-phase filter's end transient corrupts the derived dq there
    logs = {sc: {k: (v[:-edge] if isinstance(v, np.ndarray) and v.shape[:1] == L["t"].shape else v) for k, v in L.items()} for sc, L in logs.items()}
    progress("iiwa", "simulated the gripper runs and identified PC-LS with the gripper", st.t0)
    refs = {}
    for sc, L in logs.items():
        exact = -sim_g.payload_torque(L["q_true"], L["dq_true"], L["ddq_true"]) if sc == "gripper" else np.zeros_like(L["q"])
        paper = (
            st.pcls.torque_mean(L["q"], L["dq"], L["ddq"]) - pcls_g.torque_mean(L["q"], L["dq"], L["ddq"])
            if sc == "gripper" else np.zeros_like(L["q"])
        )
        refs[sc] = {"exact": exact, "paper": paper}
    model = st.lgp
    obs = {
        "nominal_mo": MomentumObserver(st.sim.vendor_chain()),
        "param_mo": MomentumObserver(st.pcls.to_chain()),
        "lgp_mo_static": MomentumObserver(model),
        "lgp_pdmo_static": PDMomentumObserver(model),
        "lgp_mo_adaptive": MomentumObserver(model, CovarianceAdaptiveGain()),
        "lgp_pdmo_adaptive": PDMomentumObserver(model, CovarianceAdaptiveGain()),
    }
    res, gains = {}, {}
    # the four L-GP observers share one model: its terms (M̂, p, η̂, n̂) along each log are computed once
    shared = {sc: obs["lgp_mo_static"].log_terms(L["q"], L["dq"]) for sc, L in logs.items()}
    log_args = [(L["t"], L["q"], L["dq"], L["tau"]) for L in logs.values()]
    # the two adaptive observers and both scenarios in one scan: their per-step posterior
    # covariances are evaluated as one batch (observers.momentum.run_together)
    adaptive = ("lgp_mo_adaptive", "lgp_pdmo_adaptive")
    together = dict(zip(adaptive, run_together([obs[k] for k in adaptive], log_args, terms=[shared[sc] for sc in logs])))
    for name, o in obs.items():
        # both scenarios in one batched scan
        outs = together[name] if name in together else run_observer_many(o, log_args, terms=[shared[sc] if o.model is model else None for sc in logs])
        for sc, out in zip(logs, outs):
            res[(sc, name)] = np.asarray(out.r)
            if o.gain.needs_covariance:
                ev = np.linalg.eigvalsh(np.asarray(out.gain)[:: c.eval_stride])
                gains[(sc, name)] = (float(ev.min()), float(ev.max()))
        progress("iiwa", f"{' + '.join(logs)}: {name}", st.t0)
    # posterior covariance along both logs at the evaluation rate
    cov = {}
    for sc, L in logs.items():
        k = np.arange(0, len(L["t"]), c.eval_stride)
        cov[sc] = (k, np.asarray(model.torque(L["q"][k], L["dq"][k], L["ddq"][k]).cov))
    progress("iiwa", f"observer study done ({time.perf_counter() - t0:.0f} s)", st.t0)
    return {"logs": logs, "refs": refs, "residuals": res, "gains": gains, "cov": cov, "pcls_gripper": pcls_g, "cfg": c}


def _bounds(cfg, ob, sc, runner: StudyRunner):
    """Per-sample bound radii (T,) for the MO (Theorem 1, local) and the PD-MO (certificate)."""
    k, cov = ob["cov"][sc]
    T = len(ob["logs"][sc]["t"])
    beta = B.beta_finite(1e-2, len(k), 7)
    local = B.bound_radius(cov, beta, "lambda_max")  # model-error bound at the evaluated states
    local_t = local[np.arange(T) // cfg.sized().eval_stride]  # held between evaluated states
    k_low, k_high = th.lemma3_bounds(ADAPTIVE_GAIN, ADAPTIVE_GAIN, ADAPTIVE_GAIN)  # the adaptive gain's range (Table II)
    _, rates = derivative_bounds(cfg, runner)
    D, Dd = float(local.max()), float(rates.max())
    pd_static = th.pd_certificate(STATIC_GAIN, STATIC_GAIN, DERIVATIVE_GAIN, Delta=D, Delta_dot=Dd)["rho"]
    pd_adapt = th.pd_certificate(k_low, k_high, DERIVATIVE_GAIN, Delta=D, Delta_dot=Dd)["rho"]
    return {
        "lgp_mo_static": th.theorem1(local_t, STATIC_GAIN, STATIC_GAIN)["rho"],
        "lgp_mo_adaptive": th.theorem1(local_t, k_low, k_high)["rho"],
        "lgp_pdmo_static": np.full(T, pd_static),
        "lgp_pdmo_adaptive": np.full(T, pd_adapt),
        "model_error": local_t,
    }


def _table(ob) -> dict:
    out = {name: {} for name in OBSERVERS}
    for sc, L in ob["logs"].items():
        keep = L["t"] >= TRANSIENT_S
        for name in OBSERVERS:
            r = ob["residuals"][(sc, name)]
            for ref, suffix in (("exact", ""), ("paper", "_pclsref")):
                e = (r - ob["refs"][sc][ref])[keep]
                out[name][f"rms_{sc}{suffix}_Nm"] = float(np.sqrt(np.mean(e**2)))
                out[name][f"std_{sc}{suffix}_Nm"] = float(np.mean(np.std(e, axis=0)))
            if (sc, name) in ob["gains"]:
                lo, hi = ob["gains"][(sc, name)]
                out[name][f"gain_min_{sc}_1"], out[name][f"gain_max_{sc}_1"] = lo, hi
    return out


def table1_markdown(metrics: dict) -> str:
    """Table I as Markdown: STD/RMS per scenario (exact reference), the paper's values beside."""
    lines = [
        "| observer | STD free | RMS free | STD gripper | RMS gripper | paper STD / RMS free | paper STD / RMS disturbed |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in OBSERVERS:
        m = metrics[name]
        p = PAPER_TABLE1[name]
        lines.append(
            f"| {LABELS[name]} | {m['std_free_Nm']:.4f} | {m['rms_free_Nm']:.4f} | {m['std_gripper_Nm']:.4f} | "
            f"{m['rms_gripper_Nm']:.4f} | {p[0]:.4f} / {p[1]:.4f} | {p[2]:.4f} / {p[3]:.4f} |"
        )
    return "\n".join(lines) + "\n"


def run_table1(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Table I: STD and RMS of r − τ_ext for six observers, free and with the gripper."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    cfg = IiwaConfig(seed=seed, small=small)
    ob = observer_study(cfg, runner)
    metrics = _table(ob)
    L = ob["logs"]["gripper"]
    ex, pa = ob["refs"]["gripper"]["exact"], ob["refs"]["gripper"]["paper"]
    keep = L["t"] >= TRANSIENT_S
    within = {}
    for sc in ("free", "gripper"):
        bd = _bounds(cfg, ob, sc, runner)
        k2 = ob["logs"][sc]["t"] >= TRANSIENT_S
        for name in ("lgp_mo_static", "lgp_mo_adaptive", "lgp_pdmo_static", "lgp_pdmo_adaptive"):
            err = np.linalg.norm((ob["residuals"][(sc, name)] - ob["refs"][sc]["exact"])[k2], axis=1)
            metrics[name][f"within_bound_{sc}_frac_1"] = float(np.mean(err <= bd[name][k2]))
            metrics[name][f"bound_mean_{sc}_Nm"] = float(np.mean(bd[name][k2]))
        within[sc] = bd
    metrics["reference"] = {
        "gripper_rms_exact_Nm": float(np.sqrt(np.mean(ex[keep] ** 2))),
        "gripper_rms_paper_minus_exact_Nm": float(np.sqrt(np.mean((pa - ex)[keep] ** 2))),
        "gripper_max_paper_minus_exact_Nm": float(np.abs((pa - ex)[keep]).max()),
    }
    metrics["setup"] = {
        "scenarios": ["free", "gripper"],
        "payload": GRIPPER.to_dict(),
        "gains": "static 40 I; K_D = 20 I; K1 = K2 = K3 = 20 I (Table II)",
        "transient_excluded_s": TRANSIENT_S,
        "duration_s": float(L["t"][-1] + L["t"][1]),
        "adaptive_acceleration": "observer estimate (online)",
        "reference": "keys without suffix: exact simulator payload torque (zero when free); *_pclsref: the paper's "
        "reference, PC-LS(without) - PC-LS(with gripper)",
        "bounds": "MO: Theorem 1 with the local Lemma-1 bound (finite set, delta 1e-2); PD-MO: LMI-certificate radius",
        "paper_table1": {k: dict(zip(("std_free", "rms_free", "std_disturbed", "rms_disturbed"), v)) for k, v in PAPER_TABLE1.items()},
        "markdown": table1_markdown(metrics),
    }
    fig, ax = plt.subplots(figsize=(10, 4))
    x = np.arange(len(OBSERVERS))
    for i, (sc, col) in enumerate((("free", "tab:blue"), ("gripper", "tab:red"))):
        ax.bar(x + (i - 0.5) * 0.38, [metrics[n][f"rms_{sc}_Nm"] for n in OBSERVERS], 0.38, color=col, label=f"RMS {sc}")
    ax.set_xticks(x)
    ax.set_xticklabels([LABELS[n] for n in OBSERVERS], rotation=20, fontsize=8)
    ax.set_ylabel("RMS of r − τ_ext [Nm]")
    ax.set_title("simulated iiwa: disturbance estimation errors (Table I)")
    ax.legend()
    fig.tight_layout()
    arrays = {"t": L["t"], "tau_ext_exact": ex, "tau_ext_pcls": pa}
    for (sc, name), r in ob["residuals"].items():
        arrays[f"r_{sc}_{name}"] = r
    return metrics, {"table1_rms": fig}, arrays


def run_fig11(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Fig. 11: estimates of joints 4-7 under the gripper against the reference, ±2σ bands of the
    residual, and the error norm against the bound."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    cfg = IiwaConfig(seed=seed, small=small)
    ob = observer_study(cfg, runner)
    sc = "gripper"
    L = ob["logs"][sc]
    t = L["t"]
    k, cov = ob["cov"][sc]
    sig = np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))  # (len(k), 7)
    bd = _bounds(cfg, ob, sc, runner)
    ex, pa = ob["refs"][sc]["exact"], ob["refs"][sc]["paper"]
    fig, axes = plt.subplots(5, 1, figsize=(11, 12), sharex=True)
    best = "lgp_pdmo_adaptive"
    for i, j in enumerate((3, 4, 5, 6)):
        ax = axes[i]
        ax.plot(t, ex[:, j], "k", lw=1.5, label="τ_ext exact")
        ax.plot(t, pa[:, j], "k:", lw=1.0, label="τ_ext as in the paper (PC-LS difference)")
        ax.plot(t, ob["residuals"][(sc, "nominal_mo")][:, j], color="0.6", lw=0.7, label=LABELS["nominal_mo"])
        rb = ob["residuals"][(sc, best)][:, j]
        ax.plot(t, rb, "b", lw=0.8, label=LABELS[best])
        ax.fill_between(t[k], rb[k] - 2 * sig[:, j], rb[k] + 2 * sig[:, j], color="b", alpha=0.15, label="±2σ (L-GP Σ_τ)")
        ax.set_ylabel(f"joint {j + 1} [Nm]")
    axes[0].legend(fontsize=7, ncol=3)
    ax = axes[4]
    keep = t >= TRANSIENT_S
    for name, col in (("lgp_mo_adaptive", "g"), (best, "b")):
        ax.semilogy(t[keep], np.linalg.norm((ob["residuals"][(sc, name)] - ex)[keep], axis=1), col, lw=0.7, label=f"‖τ_ext − r‖ {LABELS[name]}")
    ax.semilogy(t[keep], bd["lgp_mo_adaptive"][keep], "g--", lw=1.0, label="bound, Σ-adapt. L-GP-MO (Thm 1, local Δ)")
    ax.semilogy(t[keep], bd["model_error"][keep], "k--", lw=0.8, label="model-error bound β√λ_max(Σ_τ)")
    ax.set_ylabel("Nm")
    ax.set_xlabel("t [s] (validation trajectory, gripper mounted)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    err = {n: float(np.sqrt(np.mean((ob["residuals"][(sc, n)] - ex)[keep][:, 3:] ** 2))) for n in OBSERVERS}
    metrics = {n: {"rms_gripper_joints4to7_Nm": v} for n, v in err.items()}
    metrics["setup"] = {"joints": [4, 5, 6, 7], "observer_shown": best, "band": "±2 sqrt(diag Σ_τ(x)) of the L-GP, at 100 Hz"}
    arrays = {"t": t, "tau_ext_exact": ex, "tau_ext_pcls": pa, "r_best": ob["residuals"][(sc, best)], "sigma_t": t[k], "sigma": sig,
              "bound_mo_adaptive": bd["lgp_mo_adaptive"]}
    return metrics, {"fig11_gripper": fig}, arrays
