# SPDX-License-Identifier: MIT
"""Contact detection on a real Franka Emika Panda log: false alarms in free motion and
semi-synthetic contacts (the real log is not part of the repository: pass its folder).

DATA_DIR must hold ``franka_excitation.csv`` (t, q1..q7, dq1..dq7, tau1..tau7; free motion, not
uniformly stamped) and ``panda_arm.urdf``. Steps:

1. Split at t = 10 s: ``train.csv`` (t < 10 s) and ``val.csv`` (t ≥ 10 s) under the work folder.
2. Models through the CLI, as a user would: ``lgp fit train.csv --model pcls --urdf …`` and
   ``--model lgp --urdf …`` (D = 100, defaults); kept between runs (``--refit`` to redo).
3. Detectors as in ``lgp reproduce detection`` ({nominal MO (the URDF's parameters), PC-LS MO,
   static L-GP MO, Σ-adaptive L-GP MO, Σ-adaptive L-GP PD-MO} × {fixed, adaptive, adaptive_cal,
   bound}; the fixed and adaptive_cal thresholds calibrated on the training segment; Σ_τ at the
   log's filtered q̈ at every sample, noise σ²_n = the L-GP's noise_tau).
4. False alarms per minute on the validation segment (free motion) at each detector's setting.
5. Semi-synthetic contacts: ``--passes`` copies of the validation segment, each with seeded
   contacts of the simulated study's generator (links 3-7 of the Panda, 2-40 N, collisions and
   pushes) whose torque τ_c = J_link(q)ᵀF(t) (pinocchio, at the logged q) is subtracted from the
   logged torque: the motion is unchanged, so the observer sees exactly τ_c on top of the real
   noise and model error. The observers are linear in τ_m given the state, and the thresholds
   depend on the state only (Σ_τ at the logged q̈): each pass reuses the free segment's model
   terms, gains and thresholds and reruns only the observers' recursion.
6. Scores as the simulated study (zero false alarms over the free validation segment, F₉₀,
   delays, isolation, ROC), and one pass through ``lgp detect`` (written as a CSV with
   ``tau_ext`` and ``contact`` columns) to check the command on such a log.

Writes ``OUT/detection_real.json``, ``OUT/detection_real_roc.png``; work files under
``OUT/detection_real/``. Usage: python benchmarks/detection_real.py DATA_DIR [--passes 20]
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from _common import finite_json, franka_arguments, franka_split_and_fit, lgp_cli, write_json


def main():
    args = franka_arguments(__doc__).parse_args()
    t_start = time.perf_counter()
    out = Path(args.out)

    import jax
    import jax.numpy as jnp
    import pinocchio as pin

    from lagrangian_gp import workflow as W
    from lagrangian_gp.data.logs import write_log
    from lagrangian_gp.detection import AdaptiveThreshold, BoundThreshold, ContactDetector, FixedThreshold, reference_events
    from lagrangian_gp.internal import calibrate_detector, run_detector, run_observer
    from lagrangian_gp.observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver
    from lagrangian_gp.robots import chain_from_urdf
    from lagrangian_gp.studies import detection as SD

    # 1-2: split, fit through the CLI
    work, urdf, fit_s = franka_split_and_fit(args.data_dir, out, args.refit)
    _, pcls, ex = W.load_model(work / "pcls.npz")
    _, lgpm, ex_l = W.load_model(work / "lgp.npz")
    train = W.load_log_for_model(ex_l, work / "train.csv", 7)
    val = W.load_log_for_model(ex_l, work / "val.csv", 7)
    ev_val = {k: W.evaluate_log(m, val)["rms_overall_Nm"] for k, m in (("pcls", pcls), ("lgp", lgpm))}
    lam = np.linalg.eigvalsh(np.asarray(lgpm.mass_matrix(val.q)))[:, 0]  # the L-GP's M̂ along the validation states
    print(f"validation torque RMS: PC-LS {ev_val['pcls']:.3f} Nm, L-GP {ev_val['lgp']:.3f} Nm")
    Ts = val.sample_time
    cfg = SD.DetectionConfig()
    noise = float(np.mean(np.diag(np.asarray(lgpm.noise_tau))))

    observers = {
        "nominal_mo": MomentumObserver(chain_from_urdf(str(urdf))),
        "param_mo": MomentumObserver(pcls),
        "lgp_mo_static": MomentumObserver(lgpm),
        "lgp_mo_adaptive": MomentumObserver(lgpm, CovarianceAdaptiveGain(measured_acceleration=True)),
        "lgp_pdmo_adaptive": PDMomentumObserver(lgpm, CovarianceAdaptiveGain(measured_acceleration=True)),
    }

    def observe(log, tau):
        """Every observer on a log (shared L-GP terms and Σ_τ at the log's q̈); the shared parts."""
        S = np.asarray(lgpm.torque(log.q, log.dq, log.ddq).cov)
        terms = {"lgp": observers["lgp_mo_static"].log_terms(log.q, log.dq)}
        outs, shared = {}, {}
        for name, o in observers.items():
            kw = {}
            if o.model is lgpm:
                kw["terms"] = terms["lgp"]
                if o.gain.needs_covariance:
                    kw["gains"] = jax.vmap(o.gain.matrix_from_covariance)(jnp.asarray(S))
            else:
                kw["terms"] = o.log_terms(log.q, log.dq)
            outs[name] = run_observer(o, log.t, log.q, log.dq, tau, log.ddq, **kw)
            shared[name] = kw
        return outs, S, shared

    common = dict(sample_time=Ts, debounce=cfg.debounce, release=cfg.release)
    outs_tr, S_tr, _ = observe(train, train.tau)
    # calibrated on the samples after the observers' start-up, as the validation segment is scored
    w_tr = slice(int(np.searchsorted(train.t, train.t[0] + cfg.startup_s)), len(train.t))
    dets = {}
    for name, o in observers.items():
        lg = o.model is lgpm
        kw = dict(common, measured_acceleration=True) if lg else common
        dets[(name, "fixed")] = ContactDetector(o, FixedThreshold.from_residual(np.asarray(outs_tr[name].r)[w_tr], margin=cfg.margin,
                                                                                  debounce=cfg.debounce), **kw)
        ad = ContactDetector(o, AdaptiveThreshold(cfg.kappa, 0.0, noise=None if lg else noise), **kw)
        dets[(name, "adaptive")] = ad
        dets[(name, "adaptive_cal")] = calibrate_detector(ad, train.t, train.q, train.dq, train.tau, train.ddq, margin=cfg.margin,
                                                    skip_s=cfg.startup_s, observer_output=outs_tr[name], covariance=S_tr)
        if lg:
            dets[(name, "bound")] = ContactDetector(o, BoundThreshold(cfg.delta), **kw)
    print(f"calibrated on the training segment ({time.perf_counter() - t_start:.0f} s)")
    outs_v, S_v, shared = observe(val, val.tau)
    w = slice(int(np.searchsorted(val.t, val.t[0] + cfg.startup_s)), len(val.t))
    th, r_free = {}, {}
    for key, det in dets.items():
        d = run_detector(det, val.t, val.q, val.dq, val.tau, val.ddq, observer_output=outs_v[key[0]], covariance=S_v)
        th[key], r_free[key] = np.asarray(d.threshold)[w], np.asarray(d.r)[w]
    # 5: semi-synthetic passes
    model = pin.buildModelFromUrdf(str(urdf))
    rng = np.random.default_rng(args.seed + 7300)
    tv = val.t - val.t[0]
    passes = []
    for p in range(args.passes):
        contacts = SD.generate_contacts(rng, tv[-1] - 0.5, model, cfg)
        tau_c, label = SD.contact_torques(model, tv, val.q, contacts)
        shifted = [SD.Contact(c.link, c.point, c.direction, c.kind, c.onset_s + val.t[0], c.duration_s, c.peak_N, c.ramp_s) for c in contacts]
        rs = {name: np.asarray(o.run(val.t, val.q, val.dq, val.tau - tau_c, val.ddq, **shared[name]).r)[w] for name, o in observers.items()}
        ref = reference_events(val.t[w], contact=label[w], tau_ext=tau_c[w])
        passes.append((rs, ref, shifted, tau_c, label))
        if p == 0:
            write_log(work / "semi_synthetic_0.csv", val.t, val.q, val.tau - tau_c, dq=val.dq, ddq=val.ddq, tau_ext=tau_c, contact=label,
                      overwrite=True)
    print(f"{args.passes} semi-synthetic passes, {sum(len(p[1]) for p in passes)} contacts ({time.perf_counter() - t_start:.0f} s)")
    metrics = {"setup": {"data": "franka_excitation.csv (Gaz et al., RA-L 2019), free motion", "train": "t < 10 s",
                         "validation": "t >= 10 s", "sample_time_s": Ts, "passes": args.passes,
                         "validation_torque_rms_Nm": ev_val, "fit_s": fit_s, "noise_var_Nm2": noise,
                         "lgp_mass_matrix_indefinite_frac_val_1": float(np.mean(lam <= 0)), "lgp_mass_matrix_min_eig_val_kgm2": float(lam.min()),
                         "config": {k: getattr(cfg, k) for k in ("kappa", "margin", "debounce", "release", "delta", "grace_s", "startup_s")}}}
    roc = {}
    for name in observers:
        metrics[name] = {}
        for thr in SD.THRESHOLDS:
            key = (name, thr)
            if key not in dets:
                metrics[name][thr] = {"applicable": False}
                continue
            free = [(val.t[w], r_free[key], th[key])]
            contact = [(val.t[w], rs[name], th[key], ref, cs) for rs, ref, cs, _, _ in passes]
            m, rows, _ = SD.evaluate_detector(free, contact, cfg)
            m["threshold"] = dets[key].describe()["threshold"]
            if thr == "adaptive" and dets[key].threshold.needs_covariance:
                m.update(SD.threshold_tracking(free))
            metrics[name][thr] = m
            roc[key] = rows
    # the acceleration for Σ_τ: the observer's estimate lags at a contact's onset (docs/theory.md)
    rs0, ref0, _, tau_c0, label0 = passes[0]
    est = ContactDetector(MomentumObserver(lgpm, CovarianceAdaptiveGain()), AdaptiveThreshold(cfg.kappa), **common)
    d_est = est.run(val.t, val.q, val.dq, val.tau - tau_c0)
    d_mea = dets[("lgp_mo_adaptive", "adaptive")].run(val.t, val.q, val.dq, val.tau - tau_c0, val.ddq)
    on = label0 > 0
    metrics["acceleration_for_sigma"] = {
        mode: {"threshold_mean_in_contact_Nm": float(np.asarray(d.threshold)[on].mean()),
               "threshold_mean_free_Nm": float(np.asarray(d.threshold)[~on].mean())}
        for mode, d in (("estimate", d_est), ("measured", d_mea))
    }
    # 6: the same log through `lgp detect`, which takes one contiguous recording: the longest
    # segment of the first pass and of the training log (the Panda log has gaps in its time stamps)
    def longest(log):
        a, b = max(log.segments, key=lambda ab: ab[1] - ab[0])
        return slice(a, b)

    sv, st_ = longest(val), longest(train)
    write_log(work / "semi_synthetic_0_segment.csv", val.t[sv], val.q[sv], (val.tau - tau_c0)[sv], dq=val.dq[sv], ddq=val.ddq[sv],
              tau_ext=tau_c0[sv], contact=label0[sv], overwrite=True)
    write_log(work / "train_segment.csv", train.t[st_], train.q[st_], train.tau[st_], dq=train.dq[st_], ddq=train.ddq[st_], overwrite=True)
    cli_json = work / "semi_synthetic_0_detect.json"
    lgp_cli("detect", work / "lgp.npz", work / "semi_synthetic_0_segment.csv", "--threshold", "adaptive", "--gain", "adaptive",
         "--calibrate", work / "train_segment.csv", "--margin", cfg.margin, "--debounce", cfg.debounce, "--release", cfg.release,
         "--out", work / "semi_synthetic_0_events.csv", "--json", cli_json, "--overwrite")
    metrics["lgp_detect_pass0"] = json.loads(cli_json.read_text())["scores"]
    ref_fixed = metrics["param_mo"]["fixed"]["force90_collision_zero_fa_N"]
    metrics["targets"] = {"force90_collision_pcls_fixed_zero_fa_N": ref_fixed, "force90_collision_ratio_target_1": 0.8}
    for name in ("lgp_mo_adaptive", "lgp_pdmo_adaptive"):
        for thr in ("adaptive", "adaptive_cal"):
            f = metrics[name][thr]["force90_collision_zero_fa_N"]
            metrics["targets"][f"force90_collision_ratio_{name}_{thr}_vs_pcls_fixed_1"] = f / ref_fixed if np.isfinite(ref_fixed) else float("nan")
    labels = dict(SD.LABELS, nominal_mo="nominal MO (URDF)")
    metrics["setup"]["markdown"] = SD.detection_markdown(metrics, labels=labels)
    metrics["setup"]["run_s"] = round(time.perf_counter() - t_start, 1)
    print(metrics["setup"]["markdown"])
    print(json.dumps(metrics["targets"], indent=1))

    import matplotlib

    matplotlib.use("Agg")

    fig = SD.roc_figure({k: (v[:, 1], v[:, 2]) for k, v in roc.items()}, observers, labels, floor=1e-1,
                        xlabel="false alarms per minute (free validation; 0 plotted at 0.1)",
                        ylabel="detection rate (semi-synthetic contacts)", title="real Franka Panda log: ROC over the threshold scale")
    fig.savefig(out / "detection_real_roc.png", dpi=120)

    write_json(finite_json(metrics, str), out / "detection_real.json")


if __name__ == "__main__":
    main()
