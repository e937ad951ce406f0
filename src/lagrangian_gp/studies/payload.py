# SPDX-License-Identifier: MIT
r"""Payload identification on the simulated iiwa (``lgp reproduce payload``).

The Table I gripper turned into an identification. Three payloads at the flange frame
``iiwa_link_ee`` (:data:`PAYLOADS`: the 1.2 kg gripper of Table I, a light 0.5 kg tool and a heavy
3 kg one, both with an offset centre of mass), each simulated once on

* the 30 s validation trajectory of the identification study (the ``motion`` log), and
* 3 s at rest in the trajectory's first pose (the ``rest`` log, for the naive estimate).

Bare-arm models of the identification study (:func:`~lagrangian_gp.studies.iiwa_identification.iiwa_study`):
``vendor`` (CAD), ``pcls`` and ``lgp``. Per model and payload:

* ``mo``, ``pd-mo``: :func:`~lagrangian_gp.payload.identify_payload` from the residual of the MO and
  the PD-MO (Table II's static gains 40 I, K_D = 20 I), the regressor filtered by the same observer;
  both residuals come from one evaluation of the model terms
  (:meth:`~lagrangian_gp.observers.AbstractMomentumObserver.momentum_signal` and
  ``linear_response``, equal to ``run`` for static gains). The L-GP also weighted by Σ_r
  (``mo_weighted``, ``pd-mo_weighted``: :func:`~lagrangian_gp.payload.residual_covariance`).
* ``torques`` (PC-LS, L-GP; the L-GP also ``torques_weighted``): the one-shot variant,
  r = τ̂ − τ_m (:func:`~lagrangian_gp.payload.identify_payload_from_torques`), on every 5th
  sample (200 Hz: no observer filter to run at the log's rate).
* ``mo_auto``: the L-GP's MO with the default ``parameters="auto"`` (what ``lgp payload`` does).
* ``mo_tare``: the MO residual minus the MO residual of the same motion without payload (the
  identification study's validation log): the bare model's error cancels; beyond that, it
  shows how much of the error is the bare model's.
* ``naive_<form>``: :func:`~lagrangian_gp.payload.naive_payload_mass` on the rest log's residual
  (t ≥ 2 s), the mass at the flange from the static gravity torque.

All fits use every sample after 0.5 s (the last 0.1 s of each log, where the zero-phase filter's
end transient corrupts q̇, is dropped) and ``parameters="all"`` so that the inertia error is
reported; ``auto_identified`` says what the default ``"auto"`` would identify on this motion.
Errors against the simulator's payload: mass [%], COM distance [mm], inertia about the COM
(relative Frobenius norm [%]), and the mass's z-score (error / standard error).
"""

from __future__ import annotations

import time

import numpy as np

from ..observers import MomentumObserver, PDMomentumObserver
from ..internal import identify_payload_shared
from ..payload import (
    condition_numbers,
    identify_payload_from_torques,
    naive_payload_mass,
    payload_regressor,
    residual_covariance,
)
from .common import progress
from .iiwa_identification import IiwaConfig, iiwa_study
from .iiwa_sim import (
    GRIPPER,
    Payload,
    SimulatedIiwa,
    prefetch_study_runs,
    study_simulations,
)
from .runner import StudyRunner, runner_or_new

__all__ = ["PAYLOADS", "FRAME", "payload_study", "prefetch_payload_runs", "run_payload", "payload_markdown"]

FRAME = "iiwa_link_ee"
PAYLOADS = {
    "gripper": GRIPPER,
    "light": Payload(mass=0.5, com=(0.0, 0.02, 0.03), inertia=(3e-4, 3e-4, 2e-4)),
    "heavy": Payload(mass=3.0, com=(0.03, -0.02, 0.10), inertia=(0.015, 0.012, 0.008)),
}
MODELS = ("vendor", "pcls", "lgp")
LABELS = {"vendor": "vendor (CAD)", "pcls": "PC-LS", "lgp": "L-GP"}
FORMS = ("mo", "pd-mo")
TRANSIENT_S = 0.5
REST_S = 3.0
TORQUE_STRIDE = 5  # the one-shot (torque-difference) variant uses every 5th sample
EDGE = 100  # samples dropped at a log's end (zero-phase filter transient)
TARGETS = {"mass_err_pct": 2.0, "com_err_mm": 5.0}


def _trim(L):
    n = len(L["t"])
    return {k: (v[:-EDGE] if isinstance(v, np.ndarray) and v.shape[:1] == (n,) else v) for k, v in L.items()}


def _payload_jobs(st):
    """Per payload, the validation motion and a rest at its first pose: ``(simulators, jobs)`` of
    :func:`~lagrangian_gp.studies.iiwa_sim.simulations`, two per payload in ``PAYLOADS`` order."""
    c = st.cfg
    tv = np.arange(int(round(c.validation_s * c.rate_hz))) / c.rate_hz
    ref = st.validation.evaluate(tv)
    tr = np.arange(int(round(REST_S * c.rate_hz))) / c.rate_hz
    q0 = ref[0][0]
    rest_ref = (np.broadcast_to(q0, (len(tr), 7)).copy(), np.zeros((len(tr), 7)), np.zeros((len(tr), 7)))
    sims, jobs = [], []
    for i, pl in enumerate(PAYLOADS.values()):
        sim = SimulatedIiwa(payload=pl)
        sims += [sim, sim]
        jobs += [((tv, *ref), {"seed": c.seed + 10 + i}), ((tr, *rest_ref), {"seed": c.seed + 20 + i})]
    return sims, jobs


def prefetch_payload_runs(cfg: IiwaConfig, runner: StudyRunner) -> None:
    """Submit the payload runs to the runner's simulation stream (``lgp demo``)."""
    st = iiwa_study(cfg, runner)
    prefetch_study_runs(runner.stream, "payload", st, *_payload_jobs(st))


def payload_study(cfg: IiwaConfig, runner: StudyRunner | None = None) -> dict:
    """Simulate the payload logs, run the observers and identify; computed once per ``runner``
    (:class:`~lagrangian_gp.studies.runner.StudyRunner`)."""
    return runner_or_new(runner).shared(_payload_study, cfg)


def _payload_study(runner: StudyRunner, cfg: IiwaConfig) -> dict:
    st = iiwa_study(cfg, runner)
    c = st.cfg
    t0 = time.perf_counter()
    runs = [_trim(L) for L in study_simulations("payload", st, *_payload_jobs(st), stream=runner.stream)]
    logs = {name: {"motion": runs[2 * i], "rest": runs[2 * i + 1]} for i, name in enumerate(PAYLOADS)}
    bare = _trim(st.logs["val"])
    progress("payload", f"simulated {len(PAYLOADS)} payloads ({c.validation_s:g} s motion + {REST_S:g} s rest each)", t0)
    robot = st.vendor  # kinematics only: the payload regressor needs no inertial parameters
    models = {"vendor": st.sim.vendor_chain(), "pcls": st.pcls, "lgp": st.lgp}
    observers = {m: {"mo": MomentumObserver(mdl), "pd-mo": PDMomentumObserver(mdl)} for m, mdl in models.items()}

    def residuals(m, L):
        d = observers[m]["mo"].momentum_signal(L["t"], L["q"], L["dq"], L["tau"])
        return {f: observers[m][f].linear_response(L["t"], d) for f in FORMS}

    r_bare = {m: residuals(m, bare)["mo"] for m in MODELS}
    progress("payload", "observers on the bare validation log (tare)", t0)
    est, naive, arrays, kappa = {}, {}, {}, {}
    cov_stride = 5 * c.eval_stride
    for name, pl in PAYLOADS.items():
        L, Lr = logs[name]["motion"], logs[name]["rest"]
        Y = payload_regressor(robot, FRAME, L["q"], L["dq"], L["ddq"])
        fit = dict(transient_s=TRANSIENT_S, parameters="all", regressor=Y)
        # the observers' response to the regressor depends on the form and the (static, equal)
        # gains, not on the model: filtered once per form for all models and variants
        HY = {f: observers["vendor"][f].linear_response(L["t"], Y) for f in FORMS}
        kappa[name] = condition_numbers(Y[L["t"] >= TRANSIENT_S])
        arrays[f"{name}_tau_ext"] = L["tau_ext"]
        for m in MODELS:
            r = residuals(m, L)
            rr = residuals(m, Lr)
            keep = Lr["t"] >= 2.0
            for f in FORMS:
                obs = observers[m][f]
                est[(m, name, f)] = identify_payload_shared(robot, FRAME, L["t"], L["q"], L["dq"], L["ddq"], r[f], observer=obs,
                                                     filtered_regressor=HY[f], **fit)
                if m == "lgp" and f == "mo":  # what the default parameters="auto" identifies
                    est[(m, name, "mo_auto")] = identify_payload_shared(
                        robot, FRAME, L["t"], L["q"], L["dq"], L["ddq"], r[f], observer=obs, filtered_regressor=HY[f],
                        **dict(fit, parameters="auto")
                    )
                naive[(m, name, f)] = naive_payload_mass(robot, FRAME, Lr["q"][keep], Lr["dq"][keep], rr[f][keep])
                arrays[f"{name}_r_{m}_{f}"] = r[f]
            if len(bare["t"]) == len(L["t"]):
                est[(m, name, "mo_tare")] = identify_payload_shared(
                    robot, FRAME, L["t"], L["q"], L["dq"], L["ddq"], r["mo"] - r_bare[m], observer=observers[m]["mo"],
                    filtered_regressor=HY["mo"], **fit
                )
            if m == "lgp":
                for f in FORMS:
                    obs = observers[m][f]
                    Sig = residual_covariance(st.lgp, L["q"], L["dq"], L["ddq"], observer=obs, t=L["t"], stride=cov_stride)
                    est[(m, name, f"{f}_weighted")] = identify_payload_shared(
                        robot, FRAME, L["t"], L["q"], L["dq"], L["ddq"], r[f], Sig, observer=obs, filtered_regressor=HY[f], **fit
                    )
            if m != "vendor":  # the one-shot variant on every TORQUE_STRIDE-th sample (no filter to run)
                k = np.arange(0, len(L["t"]), TORQUE_STRIDE)
                fit_k = dict(fit, regressor=Y[k])
                for v, w in (("torques", False), ("torques_weighted", True)):
                    if w and not models[m].has_covariance:
                        continue
                    est[(m, name, v)] = identify_payload_from_torques(
                        robot, FRAME, L["q"][k], L["dq"][k], L["ddq"][k], L["tau"][k], models[m], t=L["t"][k], weighted=w,
                        stride=max(cov_stride // TORQUE_STRIDE, 1), **fit_k,
                    )
            progress("payload", f"{name}: {m}", t0)
    progress("payload", f"payload study done ({time.perf_counter() - t0:.0f} s)", st.t0)
    return {"est": est, "naive": naive, "kappa": kappa, "logs": logs, "arrays": arrays, "cfg": c,
            "residual_cov_stride": cov_stride, "runtime_s": time.perf_counter() - t0}


def _errors(e, pl: Payload) -> dict:
    truth_I = np.diag(pl.inertia)
    err_I = np.linalg.norm(np.asarray(e.inertia) - truth_I) / np.linalg.norm(truth_I)
    d = {
        "identified": list(e.identified),
        "mass_kg": e.mass,
        "mass_se_kg": e.mass_se,
        "mass_err_pct": 100.0 * (e.mass - pl.mass) / pl.mass,
        "mass_z_1": (e.mass - pl.mass) / e.mass_se if e.mass_se > 0 else float("inf"),
        "com_m": np.asarray(e.com).tolist(),
        "com_se_mm": (1000.0 * np.asarray(e.com_se)).tolist(),
        "com_err_mm": 1000.0 * float(np.linalg.norm(np.asarray(e.com) - np.asarray(pl.com))),
        "inertia_kgm2": np.asarray(e.inertia).tolist(),
        "inertia_se_kgm2": np.asarray(e.inertia_se).tolist(),
        "inertia_err_pct": 100.0 * float(err_I) if np.isfinite(err_I) else None,
        "condition_number_1": e.condition_number,
        "condition_number_mass_com_1": e.condition_number_mass_com,
        "residual_rms_Nm": e.residual_rms,
        "effective_samples_1": e.effective_samples,
        "n_samples_1": e.n_samples,
        "lmi_min_eig_kg": e.lmi_min_eig,
        "weighted": e.weighted,
    }
    return d


def payload_markdown(metrics: dict) -> str:
    """The results table: per payload and model, mass / COM / inertia errors of each variant and
    the naive estimate's mass error."""
    lines = [
        "| payload | model | residual | mass [kg] | mass error | COM error [mm] | inertia error | naive mass error |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in PAYLOADS:
        for m in MODELS:
            sub = metrics[m][name]
            for v in ("mo", "pd-mo", "mo_auto", "mo_weighted", "pd-mo_weighted", "torques", "torques_weighted", "mo_tare"):
                if v not in sub:
                    continue
                d = sub[v]
                nv = sub.get(f"naive_{v}")
                naive = f"{nv['mass_err_pct']:+.1f} %" if isinstance(nv, dict) else "–"
                inertia = "–" if d["inertia_err_pct"] is None else f"{d['inertia_err_pct']:.0f} %"
                lines.append(
                    f"| {name} | {LABELS[m]} | {v} | {d['mass_kg']:.3f} ± {d['mass_se_kg']:.3f} | {d['mass_err_pct']:+.1f} % | "
                    f"{d['com_err_mm']:.1f} | {inertia} | {naive} |"
                )
    return "\n".join(lines) + "\n"


def run_payload(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Payload identification from the bare-arm models' residuals on the simulated iiwa."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    cfg = IiwaConfig(seed=seed, small=small)
    ps = payload_study(cfg, runner)
    metrics = {m: {} for m in MODELS}
    for (m, name, v), e in ps["est"].items():
        metrics[m].setdefault(name, {})[v] = _errors(e, PAYLOADS[name])
    for (m, name, f), mass in ps["naive"].items():
        pl = PAYLOADS[name]
        metrics[m][name][f"naive_{f}"] = {"mass_kg": mass, "mass_err_pct": 100.0 * (mass - pl.mass) / pl.mass}
    metrics["true"] = {name: pl.to_dict() for name, pl in PAYLOADS.items()}
    g = metrics["lgp"]["gripper"]["mo"]
    better = all(
        abs(metrics["lgp"]["gripper"][f]["mass_err_pct"]) < abs(metrics[m]["gripper"][f]["mass_err_pct"])
        and metrics["lgp"]["gripper"][f]["com_err_mm"] < metrics[m]["gripper"][f]["com_err_mm"]
        for m in ("vendor", "pcls") for f in FORMS
    )
    metrics["targets"] = {
        "lgp_gripper_mass_err_pct": g["mass_err_pct"],
        "lgp_gripper_com_err_mm": g["com_err_mm"],
        "mass_target_pct": TARGETS["mass_err_pct"],
        "com_target_mm": TARGETS["com_err_mm"],
        "mass_met": abs(g["mass_err_pct"]) <= TARGETS["mass_err_pct"],
        "com_met": g["com_err_mm"] <= TARGETS["com_err_mm"],
        "lgp_better_than_pcls_and_vendor": better,
    }
    k_all, k_mc = ps["kappa"]["gripper"]
    e0 = ps["est"][("lgp", "gripper", "mo")]
    metrics["setup"] = {
        "frame": FRAME,
        "payloads": {n: p.to_dict() for n, p in PAYLOADS.items()},
        "motion_s": ps["cfg"].validation_s,
        "rest_s": REST_S,
        "naive_window_s": [2.0, REST_S - EDGE / ps["cfg"].rate_hz],
        "transient_excluded_s": TRANSIENT_S,
        "gains": "static 40 I (MO K_O, PD-MO K_P), K_D = 20 I (Table II)",
        "parameters": "all (the inertia error is reported); see auto_identified",
        "condition_number_motion_1": k_all,
        "condition_number_mass_com_motion_1": k_mc,
        "condition_number_filtered_mo_1": e0.condition_number,
        "auto_identified": {n: list(ps["est"][("lgp", n, "mo_auto")].identified) for n in PAYLOADS},
        "auto_message_gripper": ps["est"][("lgp", "gripper", "mo_auto")].message,
        "residual_cov_stride": ps["residual_cov_stride"],
        "variants": {
            "mo / pd-mo": "identify_payload on the observer's residual, regressor filtered by the observer, parameters='all'",
            "mo_auto": "the same with the default parameters='auto' (the L-GP's MO)",
            "*_weighted": "weighted by Sigma_r = Sigma_tau(x) of the L-GP + the sensor noise through the observer",
            "torques": "identify_payload_from_torques: r = model torque - measured torque (no observer)",
            "mo_tare": "MO residual minus the MO residual of the same motion without payload",
            "naive_*": "mass at the flange from the rest log's residual (static gravity torque)",
        },
        "markdown": payload_markdown(metrics),
    }
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    names = list(PAYLOADS)
    x = np.arange(len(names))
    w = 0.13
    series = [(m, f) for m in MODELS for f in FORMS]
    for i, (m, f) in enumerate(series):
        axes[0].bar(x + (i - 2.5) * w, [abs(metrics[m][n][f]["mass_err_pct"]) for n in names], w, label=f"{LABELS[m]} {f}")
        axes[1].bar(x + (i - 2.5) * w, [metrics[m][n][f]["com_err_mm"] for n in names], w, label=f"{LABELS[m]} {f}")
    axes[0].plot(x, [abs(metrics["lgp"][n]["naive_mo"]["mass_err_pct"]) for n in names], "kx", ms=9, label="naive (L-GP MO, at rest)")
    axes[0].axhline(TARGETS["mass_err_pct"], color="k", ls=":", lw=0.8)
    axes[1].axhline(TARGETS["com_err_mm"], color="k", ls=":", lw=0.8)
    for ax, lab in zip(axes, ("|mass error| [%]", "COM error [mm]")):
        ax.set_xticks(x)
        ax.set_xticklabels([f"{n} ({PAYLOADS[n].mass:g} kg)" for n in names])
        ax.set_yscale("log")
        ax.set_ylabel(lab)
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle("simulated iiwa: payload identification from the observers' residuals (dotted: targets)")
    fig.tight_layout()
    arrays = dict(ps["arrays"])
    arrays["t"] = ps["logs"]["gripper"]["motion"]["t"]
    return metrics, {"payload_errors": fig}, arrays
