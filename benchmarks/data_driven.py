# SPDX-License-Identifier: MIT
"""The data-driven case (no URDF): `lgp fit`'s defaults against an SE-GP and a linear regression,
on new motion, with the mechanics of every GP model checked.

Two parts, each scored on motion not used for fitting:

* ``--arms K`` simulated two-link arms (masses 0.5-2 kg, lengths 0.5-1.2 m, rod inertias
  m l²/12, viscous friction 0.1-1 Nm s/rad, drawn from ``--seed``): per arm an 8 s log of q and
  τ (+ 0.05 Nm noise) at 200 Hz of a multi-sine excitation, and a new excitation of the same
  family for testing. Reported per arm and as medians: the torque RMS on the new motion, the
  relative Frobenius error of M̂ against the true M (median over the training and the test
  states) and M̂'s smallest eigenvalue there.
* ``--data FOLDER``: a folder with ``*train*.csv`` and ``*test*.csv`` of a real robot (e.g. a
  Barrett WAM log; no URDF). ``--raw-inputs`` keeps the logged q, q̇, q̈ as given (rows that
  come processed, or are not a time series).

Models: the L-GP through `lgp fit`'s pipeline with its defaults (`workflow.fit_logs`: the
lumped mean, the do-no-harm guard, the positive-inertia check), the same with ``mean="none"``
(the zero mean), with ``--sparse 20`` on the real data, an SE-GP (`--model segp`) and a linear
regression on (1, q, q̇, q̈, sin q, cos q) fitted on every training row, and with ``--delan``
DeLaN (:func:`lagrangian_gp.baselines.fit_delan`) on every training row. All are scored on the
test log as the L-GP's preprocessing gives it (like for like).

Usage: python benchmarks/data_driven.py [--arms 5] [--data FOLDER] [--raw-inputs] [--delan] [--out FILE]
"""

from __future__ import annotations

import glob
import os
import sys
import tempfile
import time
import warnings

import numpy as np
from _common import parser, write_json

from lagrangian_gp.baselines import fit_delan


def _args():
    ap = parser(__doc__, "benchmarks/results/data_driven.json")
    ap.add_argument("--arms", type=int, default=5, help="simulated two-link arms (default 5; 0: none)")
    ap.add_argument("--data", help="a folder with *train*.csv and *test*.csv of a robot without a URDF")
    ap.add_argument("--raw-inputs", action="store_true", help="--data: keep the logged q, dq, ddq as given")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--delan", action="store_true", help="add DeLaN (trained on every training row; needs optax)")
    return ap


def _features(q, dq, ddq):
    return np.column_stack([np.ones(len(q)), q, dq, ddq, np.sin(q), np.cos(q)])


def _linear(train, test):
    A = _features(train.q, train.dq, train.ddq)
    W, *_ = np.linalg.lstsq(A, train.tau, rcond=None)
    return _features(test.q, test.dq, test.ddq) @ W


def _rms(e):
    return float(np.sqrt(np.mean(np.square(e))))


def _mass_stats(model, q, truth=None):
    M = np.asarray(model.mass_matrix(q))
    out = {"min_eig": float(np.linalg.eigvalsh(M)[:, 0].min())}
    if truth is not None:
        Mt = np.asarray(truth(q))
        out["rel_error_median"] = float(np.median(np.linalg.norm(M - Mt, axis=(1, 2)) / np.linalg.norm(Mt, axis=(1, 2))))
    return out


def _score(W, models, train_paths, test_path, truth=None, delan=False):
    """Torque RMS on the test log and M̂'s statistics for each fitted model."""
    ref = models["lgp"]
    test = W.load_log_for_model(ref[1], test_path, ref[0].n_dof)
    train = W.load_log_for_model(ref[1], train_paths[0], ref[0].n_dof)
    rows = {}
    for name, (model, extra, seconds) in models.items():
        row = {"rms_test_Nm": _rms(np.asarray(model.torque_mean(test.q, test.dq, test.ddq)) - test.tau), "fit_s": seconds,
               "samples": extra.get("samples")}
        if hasattr(model, "mass_matrix") and name != "segp":
            rep = extra["fit_report"].get("mass_matrix", {})
            row["mass_matrix_check"] = {k: rep.get(k) for k in ("min_eig", "positive_definite", "scale")}
            row["mass_matrix_train"] = _mass_stats(model, train.q[::10], truth)
            row["mass_matrix_test"] = _mass_stats(model, test.q[::10], truth)
        rows[name] = row
    rows["linear"] = {"rms_test_Nm": _rms(_linear(train, test) - test.tau)}
    if delan:  # every training row as the L-GP's pipeline preprocesses it
        logs = [W.load_log_for_model(ref[1], p, ref[0].n_dof) for p in train_paths]
        t0 = time.perf_counter()
        model = fit_delan(*(np.concatenate([getattr(lg, k) for lg in logs]) for k in ("q", "dq", "ddq", "tau")))
        rows["delan"] = {"rms_test_Nm": _rms(np.asarray(model.torque_mean(test.q, test.dq, test.ddq)) - test.tau),
                         "fit_s": time.perf_counter() - t0, "training": model.info,
                         "mass_matrix_train": _mass_stats(model, train.q[::10], truth),
                         "mass_matrix_test": _mass_stats(model, test.q[::10], truth)}
        print(f"  delan: fitted in {rows['delan']['fit_s']:.1f} s (best epoch {model.info['best_epoch']} of "
              f"{model.info['epochs_run']})", flush=True)
    best = min(rows["segp"]["rms_test_Nm"], rows["linear"]["rms_test_Nm"])
    for name in rows:
        rows[name]["ratio_to_best_baseline"] = rows[name]["rms_test_Nm"] / best
    return rows


def _fit_all(W, paths, variants, filter_inputs):
    out = {}
    for name, kw in variants.items():
        kw = dict(kw)  # the caller's variants stay as given (kind is taken out below)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model, extra = W.fit_logs(paths, kw.pop("kind", "lgp"), filter_inputs=filter_inputs, **kw)
        out[name] = (model, extra, time.perf_counter() - t0)
        print(f"  {name}: fitted in {out[name][2]:.1f} s", flush=True)
    return out


def _arm_logs(folder, k, rng):
    import jax

    from lagrangian_gp.data.logs import write_log
    from lagrangian_gp.robots import TwoLinkArm

    m1, m2 = rng.uniform(0.5, 2.0, 2)
    l1, l2 = rng.uniform(0.5, 1.2, 2)
    arm = TwoLinkArm(m1=m1, m2=m2, l1=l1, l2=l2, lc1=l1 / 2, lc2=l2 / 2, I1=m1 * l1**2 / 12, I2=m2 * l2**2 / 12,
                     damping=tuple(rng.uniform(0.1, 1.0, 2)))
    paths = {}
    for part in ("train", "test"):
        t = np.arange(1600) / 200.0
        w = 2 * np.pi * rng.uniform(0.15, 1.5, (2, 3))
        a = rng.uniform(0.15, 0.5, (2, 3))
        ph = rng.uniform(0, 2 * np.pi, (2, 3))
        arg = w[None] * t[:, None, None] + ph[None]
        q = np.sum(a * np.sin(arg), -1)
        dq = np.sum(a * w * np.cos(arg), -1)
        ddq = -np.sum(a * w**2 * np.sin(arg), -1)
        tau = np.asarray(jax.vmap(arm.torque)(q, dq, ddq)) + 0.05 * rng.standard_normal(q.shape)
        paths[part] = os.path.join(folder, f"arm{k}_{part}.csv")
        write_log(paths[part], t, q, tau)
    params = {"m": [float(m1), float(m2)], "l": [float(l1), float(l2)]}
    return arm, paths, params


def _arms(W, n_arms, seed, delan=False):
    import jax

    rng = np.random.default_rng(seed)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for k in range(n_arms):
            arm, paths, params = _arm_logs(folder, k, rng)
            print(f"arm {k}: {params}", flush=True)
            models = _fit_all(W, [paths["train"]], {"lgp": {}, "lgp_mean_none": {"mean": "none"}, "segp": {"kind": "segp"}},
                              True)
            truth = jax.jit(jax.vmap(arm.mass_matrix))
            rows.append({"arm": params, **_score(W, models, [paths["train"]], paths["test"], truth, delan)})
            print(f"  new-motion RMS: " + ", ".join(f"{n} {r['rms_test_Nm']:.3g}" for n, r in rows[-1].items() if n != "arm"),
                  flush=True)
    med = {}
    for name in ("lgp", "lgp_mean_none", "segp", "linear") + (("delan",) if delan else ()):
        med[name] = {"rms_test_Nm": float(np.median([r[name]["rms_test_Nm"] for r in rows])),
                     "ratio_to_segp": float(np.median([r[name]["rms_test_Nm"] / r["segp"]["rms_test_Nm"] for r in rows]))}
        if "mass_matrix_train" in rows[0][name]:
            med[name]["M_rel_error_median_train"] = float(np.median([r[name]["mass_matrix_train"]["rel_error_median"] for r in rows]))
            med[name]["M_rel_error_median_test"] = float(np.median([r[name]["mass_matrix_test"]["rel_error_median"] for r in rows]))
            med[name]["M_min_eig_worst"] = float(min(min(r[name]["mass_matrix_train"]["min_eig"], r[name]["mass_matrix_test"]["min_eig"])
                                                     for r in rows))
    return {"arms": rows, "medians": med}


def _real(W, folder, raw, delan=False):
    train = sorted(glob.glob(os.path.join(folder, "*train*.csv")))
    test = sorted(glob.glob(os.path.join(folder, "*test*.csv")))
    if not train or not test:
        raise SystemExit(f"{folder}: needs *train*.csv and *test*.csv")
    models = _fit_all(W, train, {"lgp": {}, "lgp_sparse20": {"sparse": 20}, "lgp_mean_none": {"mean": "none"},
                                 "segp": {"kind": "segp"}}, not raw)
    return {"train": [os.path.basename(p) for p in train], "test": os.path.basename(test[0]), "raw_inputs": raw,
            "models": _score(W, models, train, test[0], delan=delan)}


def main():
    args = _args().parse_args()
    import lagrangian_gp  # noqa: F401
    from lagrangian_gp import workflow as W

    t0 = time.perf_counter()
    res = {"python": sys.version.split()[0], "seed": args.seed}
    if args.arms > 0:
        res["simulated_two_link"] = _arms(W, args.arms, args.seed, args.delan)
        print("medians over the arms:", res["simulated_two_link"]["medians"], flush=True)
    if args.data:
        res["real"] = _real(W, args.data, args.raw_inputs, args.delan)
        for name, r in res["real"]["models"].items():
            print(f"  {name}: test RMS {r['rms_test_Nm']:.4g} Nm ({r['ratio_to_best_baseline']:.3g} x the best baseline)"
                  + (f", M̂ min eig test {r['mass_matrix_test']['min_eig']:.3g}" if "mass_matrix_test" in r else ""), flush=True)
    res["wall_s"] = time.perf_counter() - t0
    write_json(res, args.out)


if __name__ == "__main__":
    main()
