# SPDX-License-Identifier: MIT
"""The L-GP's torque-noise models on motion not used for fitting: white noise against the
state-dependent noise learned with the hyperparameters, on a real robot's log.

usage: python benchmarks/noise_models.py DATA_DIR [--splits A,B] [--samples 100] [--raw-inputs] [--out FILE]

``DATA_DIR`` is either a folder with one log and one ``*.urdf`` (e.g. the Franka Panda folder;
the log's raw rows are cut by time as in ``real_robot.py``: split ``A`` trains on t < 10 s and
validates on the rest, ``B`` the reverse) or a folder with ``*train*.csv`` and ``*test*.csv``
and no URDF (e.g. a Barrett WAM log; ``--raw-inputs`` keeps the logged q, q̇, q̈ as given).

For each split the L-GP is fitted twice through ``lgp fit``'s pipeline with its defaults
(:func:`lagrangian_gp.workflow.fit_logs`), once with ``noise_model="constant"`` and once with
``noise_model="state"``, everything else equal. Both are scored on the validation motion as the
model file's preprocessing gives it: torque RMS, and for three standard deviations, the
predictive one (posterior plus the model's noise, ``tau_pred_std``), the posterior one alone
(``tau_std``) and the error model's (``tau_err_std``, fitted after the L-GP on its held-out
blocks): the ±2σ coverage overall, per joint and per tercile of σ, with a 95 % interval from a
bootstrap over 1 s blocks of the validation motion (the unit of the sampling error: errors
within a second are correlated), and Spearman(σ, |error|) per joint.
Results: ``benchmarks/results/noise_models.json`` (rewritten after every fit).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from _common import parser, write_json
from real_robot import split_masks, write_pieces

from lagrangian_gp import workflow as W
from lagrangian_gp.data.logs import read_log
from lagrangian_gp.error_model import coverage_report

NOISE_MODELS = ("constant", "state")
BLOCK_S = 1.0
DRAWS = 1000
T0 = time.perf_counter()


def say(*a):
    print(f"[{time.perf_counter() - T0:7.1f} s]", *a, flush=True)


def block_interval(t, inside, rng):
    """95 % bootstrap interval of the coverage (fraction of ``inside``, (S, n)) over blocks of
    ``BLOCK_S`` seconds of the samples' times ``t``."""
    block = np.floor((t - t[0]) / BLOCK_S).astype(int)
    ids = np.unique(block)
    per = np.array([inside[block == b].sum() for b in ids], dtype=np.float64)
    cnt = np.array([inside[block == b].size for b in ids], dtype=np.float64)
    draw = rng.integers(0, len(ids), (DRAWS, len(ids)))
    cov = per[draw].sum(1) / cnt[draw].sum(1)
    return [float(np.quantile(cov, 0.025)), float(np.quantile(cov, 0.975))], int(len(ids))


def score(model, extra, val_path, rng):
    """RMS and the coverage of every standard deviation the model gives on the validation log."""
    log = W.load_log_for_model(extra, str(val_path), model.n_dof)
    pred = W.predict_columns(model, log, W.error_model_of(extra))
    err = log.tau - pred["mean"]
    out = {"samples": len(log), "rms_Nm": float(np.sqrt(np.mean(err**2))), "rms_joints_Nm": np.sqrt(np.mean(err**2, 0)).tolist()}
    for key, col in (("pred_std", "tau_pred_std"), ("std", "tau_std"), ("err_std", "tau_err_std")):
        s = pred[key]
        if s is None:
            continue
        rep = coverage_report(err, s)
        rep["coverage_2sigma_interval"], rep["blocks"] = block_interval(log.t, np.abs(err) <= 2 * s, rng)
        rep["std_median_Nm"] = np.median(s, 0).tolist()
        out[col] = rep
    return out


def fit_one(train, kw, noise_model):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        model, extra = W.fit_logs([str(p) for p in train], "lgp", noise_model=noise_model, **kw)
    nm = extra["fit_report"]["hyperparameters"].get("noise_model")
    return model, extra, {"fit_s": time.perf_counter() - t0, "noise_model": nm, "guard": {
        k: extra["fit_report"].get("guard", {}).get(k) for k in ("lambda", "verdict")}}


def splits_of(folder: Path, names, work: Path):
    """``[(name, train paths, validation path, fit keywords)]`` for the folder's layout."""
    urdfs = sorted(folder.glob("*.urdf"))
    logs = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".csv", ".npz"))
    if urdfs:
        if len(urdfs) != 1 or len(logs) != 1:
            sys.exit(f"noise_models.py: a folder with a URDF must hold one log and one URDF; found {[p.name for p in logs + urdfs]}")
        raw = read_log(logs[0])
        out = []
        for name in names:
            tr_m, va_m = split_masks(raw["t"], name)
            out.append((name, write_pieces(raw, tr_m, work, f"{name}_train"), write_pieces(raw, va_m, work, f"{name}_val")[0],
                        {"urdf": str(urdfs[0])}))
        return out
    train, test = [p for p in logs if "train" in p.name], [p for p in logs if "test" in p.name]
    if not train or len(test) != 1:
        sys.exit(f"noise_models.py: {folder} holds no URDF, so it needs *train*.csv files and one *test*.csv; found {[p.name for p in logs]}")
    return [("test", train, test[0], {})]


def main(argv=None):
    ap = parser(__doc__, "benchmarks/results/noise_models.json")
    ap.add_argument("data", type=Path)
    ap.add_argument("--splits", default="A,B", help="time splits of a one-log folder (A, B, F1..F5)")
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--raw-inputs", action="store_true", help="keep the logged q, dq, ddq as given")
    ap.add_argument("--seed", type=int, default=0, help="seed of the block bootstrap")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    result = {"data": args.data.name, "samples": args.samples, "raw_inputs": args.raw_inputs, "block_s": BLOCK_S, "draws": DRAWS,
              "splits": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, train, val, kw in splits_of(args.data, args.splits.split(","), Path(tmp)):
            kw.update(samples=args.samples, filter_inputs=not args.raw_inputs)
            res = result["splits"].setdefault(name, {"train": [p.name for p in train], "validation": val.name})
            for nm in NOISE_MODELS:
                say(f"{name}: fitting the L-GP with noise model {nm}")
                model, extra, info = fit_one(train, kw, nm)
                info.update(score(model, extra, val, rng))
                res[nm] = info
                p = info.get("tau_pred_std", {})
                say(f"{name}/{nm}: RMS {info['rms_Nm']:.4f} Nm, predictive ±2σ coverage {p.get('coverage_2sigma', float('nan')):.3f} "
                    f"{p.get('coverage_2sigma_interval')}, terciles {np.round(p.get('coverage_2sigma_terciles', []), 3).tolist()}, "
                    f"Spearman median {p.get('spearman_median', float('nan')):.3f} (fit {info['fit_s']:.0f} s)")
                write_json(result, args.out)
    print(json.dumps({k: {nm: {"rms_Nm": v[nm]["rms_Nm"], "coverage": v[nm].get("tau_pred_std", {}).get("coverage_2sigma"),
                               "spearman": v[nm].get("tau_pred_std", {}).get("spearman_median")} for nm in NOISE_MODELS}
                      for k, v in result["splits"].items()}, indent=1))


if __name__ == "__main__":
    main()
