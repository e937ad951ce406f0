# SPDX-License-Identifier: MIT
"""The simulated iiwa with and without the drive effects no kernel models (load-dependent
Coulomb friction, Dahl pre-sliding hysteresis, a friction warm-up, a 2 ms torque delay;
``IiwaEffects.with_drive_effects``): the identification study's models (LS, PC-LS, the L-GP with
the paper's settings, the SE-GP) fitted on the 20 s excitation and evaluated on the other 30 s
validation motion, torque RMS against the logged torque, per model and joint; the static MO's
free-motion residual of PC-LS and the L-GP on it; and the error
model (``lagrangian_gp.error_model``) of PC-LS and of the L-GP with its ±2σ coverage of the
validation motion, per tercile of σ, and its Spearman correlation with the error. With
``--delan``, DeLaN (``baselines.fit_delan`` defaults) on every row of the training log (the 1 kHz
rows between the filter edges, as the study's logs give them), scored on the same validation states.
With ``--each``, also the study with each drive effect alone (``IiwaEffects.only``): what each
costs every model on the validation motion. With ``--terms``, also the study with the rules for
the drive-effect terms on (``IiwaConfig.drive_terms``: PC-LS, and so the L-GP's prior, with the
load-dependent friction and the pre-sliding friction where their held-out checks keep them, the
and once more with the torque aligned by the delay its held-out rule finds, ``--torque-delay
auto``), without and with the effects.

Writes ``OUT`` (default benchmarks/results/drive_effects.json). Usage: python benchmarks/drive_effects.py
[--small] [--delan] [--each] [--terms] (about 4 min on 2 cores at full size; DeLaN adds a few minutes, --each 2,
--terms 4).
"""

from __future__ import annotations

import time

from _common import parser, write_json


def _error_models(st) -> dict:
    """The error model of PC-LS (on its identification samples) and of the L-GP (on the training
    samples between its fit samples, which it was not conditioned on), and how each covers the
    validation motion (``coverage_report``)."""
    import numpy as np

    from lagrangian_gp.error_model import coverage_report, fit_error_model
    from lagrangian_gp.studies.iiwa_identification import study_torque

    tr, out = st.logs["train"], {}
    for name, idx in (("pcls", st.id_idx), ("lgp", st.lsq_idx)):
        dq, ddq, tau = (tr[k][idx] for k in ("dq", "ddq", "tau"))
        mu = study_torque(st, name, "train", idx)
        em = fit_error_model(tau - mu, dq, ddq, mu)
        e = st.eval["val"]
        out[name] = coverage_report(e["tau"] - e[name], em.std(e["dq"], e["ddq"], e[name]))
    return out


def _observer_residual(st) -> dict:
    """The static-gain MO (K = 40) of PC-LS and of the L-GP over the validation log (free motion,
    no external torque): the residual's RMS after the first second, what a contact detector sees."""
    import numpy as np

    from lagrangian_gp.observers import MomentumObserver

    L = st.logs["val"]
    sl = slice(100, len(L["t"]) - 100)
    t, q, dq, tau = (L[k][sl] for k in ("t", "q", "dq", "tau"))
    out = {}
    for name, model in (("pcls", st.pcls.to_robot()), ("lgp", st.lgp)):
        e = np.asarray(MomentumObserver(model).run(t, q, dq, tau).r) - L["tau_ext"][sl]
        out[name] = float(np.sqrt(np.mean(e[t - t[0] >= 1.0] ** 2)))
    return out


def _delan(st) -> dict:
    """DeLaN on every training row between the filter edges, scored on the validation states."""
    import numpy as np

    from lagrangian_gp.baselines import fit_delan

    tr, e = st.logs["train"], st.eval["val"]
    rows = slice(100, len(tr["t"]) - 100)
    t0 = time.perf_counter()
    model = fit_delan(*(tr[k][rows] for k in ("q", "dq", "ddq", "tau")))
    err = np.asarray(model.torque_mean(e["q"], e["dq"], e["ddq"])) - e["tau"]
    M = np.asarray(model.mass_matrix(e["q"][::20]))
    return {"torque_rms_val_Nm": float(np.sqrt(np.mean(err**2))), "torque_rms_joints_val_Nm": np.sqrt(np.mean(err**2, 0)).tolist(),
            "training": model.info, "fit_s": round(time.perf_counter() - t0, 1),
            "mass_matrix_min_eig_val": float(np.linalg.eigvalsh(M)[:, 0].min())}


def main():
    ap = parser(__doc__, "benchmarks/results/drive_effects.json")
    ap.add_argument("--small", action="store_true", help="the reduced study (6 s logs, D = 24)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--delan", action="store_true", help="add DeLaN trained on every training row (needs optax)")
    ap.add_argument("--each", action="store_true", help="also each drive effect alone (IiwaEffects.only)")
    ap.add_argument("--terms", action="store_true", help="also with the rules for the drive-effect terms on (IiwaConfig.drive_terms)")
    args = ap.parse_args()
    import lagrangian_gp

    lagrangian_gp.configure()
    from lagrangian_gp.studies.iiwa_identification import MODELS, IiwaConfig, errors_table, iiwa_study
    from lagrangian_gp.studies.iiwa_sim import IiwaEffects

    out = {"setup": {"small": args.small, "seed": args.seed, "train": "20 s excitation", "validation": "30 s other motion",
                     "metric": "torque RMS against the logged torque [Nm]"}}
    for effects in (False, True):
        t0 = time.perf_counter()
        st = iiwa_study(IiwaConfig(seed=args.seed, small=args.small, drive_effects=effects))  # a new runner: not shared
        table = errors_table(st)
        key = "with_drive_effects" if effects else "without"
        out[key] = {m: {k: table[m][k] for k in ("torque_rms_train_Nm", "torque_rms_val_Nm", "torque_rms_joints_val_Nm")} for m in MODELS}
        out[key]["ratio_lgp_vs_pcls_val_1"] = table["lgp"]["torque_rms_val_Nm"] / table["pcls"]["torque_rms_val_Nm"]
        out[key]["error_model"] = _error_models(st)
        out[key]["mo_residual_rms_val_Nm"] = _observer_residual(st)
        if args.delan:
            d = out[key]["delan"] = _delan(st)
            print(f"{key}: delan {d['torque_rms_val_Nm']:.3f} Nm on the validation motion (best epoch "
                  f"{d['training']['best_epoch']} of {d['training']['epochs_run']}, {d['fit_s']:.0f} s)", flush=True)
        out[key]["study_s"] = round(time.perf_counter() - t0, 1)
        print(f"{key}: " + ", ".join(f"{m} {table[m]['torque_rms_val_Nm']:.3f}" for m in MODELS)
              + f" Nm on the validation motion; L-GP / PC-LS {out[key]['ratio_lgp_vs_pcls_val_1']:.3f}", flush=True)
        for m, c in out[key]["error_model"].items():
            print(f"  {m} error model on the validation motion: +-2 sigma {c['coverage_2sigma']:.3f}, terciles "
                  f"{[round(x, 3) for x in c['coverage_2sigma_terciles']]}, Spearman median {c['spearman_median']:.2f}", flush=True)
    if args.each:
        out["each_effect_alone"] = {}
        for name in IiwaEffects.DRIVE_EFFECTS:
            table = errors_table(iiwa_study(IiwaConfig(seed=args.seed, small=args.small, drive_effects=True, only_effect=name)))
            row = out["each_effect_alone"][name] = {m: table[m]["torque_rms_val_Nm"] for m in MODELS}
            row["ratio_lgp_vs_pcls_val_1"] = row["lgp"] / row["pcls"]
            print(f"only {name}: " + ", ".join(f"{m} {row[m]:.3f}" for m in MODELS) + f" Nm; L-GP / PC-LS {row['ratio_lgp_vs_pcls_val_1']:.3f}",
                  flush=True)
    if args.terms:
        out["with_terms"], out["with_terms_and_delay_rule"] = {}, {}
        for effects in (False, True):
            for delay_rule in (False, True):
                st = iiwa_study(IiwaConfig(seed=args.seed, small=args.small, drive_effects=effects, drive_terms=True,
                                           delay_rule=delay_rule))
                table = errors_table(st)
                key = "with_drive_effects" if effects else "without"
                row = out["with_terms_and_delay_rule" if delay_rule else "with_terms"][key] = {m: table[m]["torque_rms_val_Nm"] for m in MODELS}
                row["ratio_lgp_vs_pcls_val_1"] = row["lgp"] / row["pcls"]
                row["load_friction_check"], row["presliding_check"] = st.load_friction_check, st.presliding_check
                row["torque_delay"] = st.torque_delay
                if not delay_rule:
                    row["error_model"] = _error_models(st)
                    row["mo_residual_rms_val_Nm"] = _observer_residual(st)
                delay = "" if st.torque_delay is None else (
                    f"; torque delay {st.torque_delay['lag_samples'] if st.torque_delay['kept'] else 'not kept'} "
                    f"(best lag {st.torque_delay['best_lag_samples']} samples)")
                print(f"terms on{' with the delay rule' if delay_rule else ''}, {key}: " + ", ".join(f"{m} {row[m]:.3f}" for m in MODELS)
                      + f" Nm; L-GP / PC-LS {row['ratio_lgp_vs_pcls_val_1']:.3f}; load friction "
                      f"{'kept' if st.load_friction_check['kept'] else 'not kept'} (mu {[round(x, 3) for x in st.load_friction_check['mu']]}); "
                      f"pre-sliding {'kept' if st.presliding_check['kept'] else 'not kept'} (z_max {st.presliding_check['limit_rad']:g} rad, "
                      f"F {[round(x, 3) for x in st.presliding_check['force_Nm']]}){delay}", flush=True)
    write_json(out, args.out)


if __name__ == "__main__":
    main()
