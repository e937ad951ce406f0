# SPDX-License-Identifier: MIT
"""L-GP vs its physically consistent prior on a real robot's log, through the user's path.

usage: python benchmarks/real_robot.py DATA_DIR [--splits A,B | all] [--samples 100] [--sparse 20]

``DATA_DIR`` holds one log file (``*.csv`` or ``*.npz`` in the project's log format) and one
``*.urdf``. For every split the log's raw rows are cut by time into training and validation
files (one file per contiguous piece, so no filter reaches across a split boundary), and
every model is fitted with :func:`lagrangian_gp.workflow.fit_logs` on the training files with
its defaults (what ``lgp fit`` does): PC-LS, LS, the L-GP with the PC-LS prior (the do-no-harm
guard on, ``--guard shrink``, and off), the sparse L-GP on every training sample (``--sparse``),
the SE-GP and PC-LS with an SE-GP on its residual (``pcls-segp``, the semi-parametric peer);
DeLaN (:func:`lagrangian_gp.baselines.fit_delan`) on every training row as PC-LS preprocesses it.
Every model is evaluated on the validation file preprocessed as its model file says
(:func:`~lagrangian_gp.workflow.load_log_for_model`, :func:`~lagrangian_gp.workflow.evaluate_log`):
RMS and SMSE per joint against the raw measured torque, and for the GP models the fraction of
validation samples with |τ − μ| ≤ 2σ (σ² = the posterior variance plus the model's noise).

Observers (free motion, so r should be 0): :func:`~lagrangian_gp.workflow.observe_log` of every
form (MO, PD-MO) and gain (static, adaptive; the paper's Table II values) on every model with a
mass matrix, on the same validation samples as logged (what ``lgp observe`` does).

Floor: the PC-LS validation residual r = τ − τ̂ is split at the cut-off fc on each validation
piece's uniform grid: the part above fc (a model of inputs low-passed at fc cannot follow it)
and the white in-band part (the residual's median PSD over [fc, 4fc], carried down to [0, fc]).
floor = √(above² + white in-band²) is what a perfect in-band model would still leave.

Splits: ``A`` train t < 10 s / validate t ≥ 10 s (times from the log's start); ``B`` the
reverse; ``F1``..``F5`` blocked 5-fold (validate on the k-th fifth of the log's duration, train
on the rest). Results go to ``benchmarks/results/real_robot.json`` (rewritten after every split)
and ``benchmarks/results/real_robot.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from _common import portable

SPLITS = ("A", "B", "F1", "F2", "F3", "F4", "F5")
SPLIT_AT_S = 10.0
FOLDS = 5
GP_KINDS = ("lgp", "lgp_unguarded", "lgp_sparse", "segp", "pcls_segp")
OBSERVERS = (("mo", "static"), ("mo", "adaptive"), ("pd-mo", "static"), ("pd-mo", "adaptive"))
T0 = time.perf_counter()


def say(*a):
    print(f"[{time.perf_counter() - T0:7.1f} s]", *a, flush=True)


def find_data(folder: Path):
    logs = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".csv", ".npz"))
    urdfs = sorted(folder.glob("*.urdf"))
    if len(logs) != 1 or len(urdfs) != 1:
        sys.exit(f"real_robot.py: {folder} must hold exactly one log (*.csv/*.npz) and one *.urdf; "
                 f"found logs {[p.name for p in logs]}, URDFs {[p.name for p in urdfs]}")
    return logs[0], urdfs[0]


def split_masks(t, name):
    """(train pieces, validation pieces): lists of boolean masks over the raw rows, one per contiguous piece."""
    s = t - t[0]
    if name == "A":
        return [s < SPLIT_AT_S], [s >= SPLIT_AT_S]
    if name == "B":
        return [s >= SPLIT_AT_S], [s < SPLIT_AT_S]
    k = int(name[1:]) - 1
    edges = np.linspace(0.0, s[-1] + 1e-9, FOLDS + 1)
    val = (s >= edges[k]) & (s < edges[k + 1])
    return [m for m in (s < edges[k], s >= edges[k + 1]) if m.sum() > 0], [val]


def write_pieces(raw, masks, folder: Path, stem):
    from lagrangian_gp.data.logs import write_log

    paths = []
    for i, m in enumerate(masks):
        p = folder / f"{stem}_{i}.csv"
        write_log(p, raw["t"][m], raw["q"][m], raw["tau"][m], dq=None if "dq" not in raw else raw["dq"][m], overwrite=True)
        paths.append(p)
    return paths


def coverage(model, log):
    """Fraction of validation samples with |τ − μ| ≤ 2σ, σ² = the posterior variance + the noise."""
    from lagrangian_gp import workflow as W

    if hasattr(model, "noise_tau"):  # L-GP (exact or sparse): the fit's noise, M Σ_q̈ Mᵀ included
        tau_h = W.history_torque(model, log)  # its prior's pre-sliding friction: the part the GP was not conditioned on
        c = W.held_out_check(model, model.prior, log.q, log.dq, log.ddq, log.tau if tau_h is None else log.tau - tau_h)
        return {"within_2sigma": c["within_2sigma"], "within_2sigma_joints": c["within_2sigma_joints"]}
    mean, std = W.predict_log(model, log)
    sd = np.sqrt(std**2 + np.asarray(model.noise_std) ** 2)
    z = np.abs(log.tau - mean) / sd
    return {"within_2sigma": float(np.mean(z <= 2)), "within_2sigma_joints": np.mean(z <= 2, 0).tolist()}


def floor(model, val_log, fc):
    """The PC-LS validation residual above fc, in-band, white in-band, and the floor (module docstring)."""
    from scipy.signal import welch

    from lagrangian_gp.data.preprocess import UniformGrid, lowpass
    from lagrangian_gp.workflow import predict_log

    mean, _ = predict_log(model, val_log)
    r_all = val_log.tau - mean
    hi, lo, P_sum, n_sum = [], [], 0.0, 0
    for a, b in val_log.segments:
        g = UniformGrid(val_log.t[a:b])
        r = g.to_grid(r_all[a:b])
        low = lowpass(r, g.Ts, fc)
        hi.append(r - low)
        lo.append(low)
        f, P = welch(r, fs=1.0 / g.Ts, nperseg=min(2048, len(r)), axis=0)
        band = (f >= fc) & (f <= 4 * fc)
        if band.sum() >= 2:  # a piece too short to resolve [fc, 4fc] (a few samples between gaps) adds no estimate
            P_sum = P_sum + np.median(P[band], axis=0) * len(r)
            n_sum += len(r)
    hi, lo = np.concatenate(hi), np.concatenate(lo)
    white = P_sum / n_sum * fc
    rms = lambda x, axis=None: np.sqrt(np.mean(x**2, axis=axis))
    total = float(rms(hi + lo))
    fl = float(np.sqrt(np.mean(hi**2) + np.mean(white)))
    return {"fc_hz": fc, "pcls_rms_grid_Nm": total, "above_fc_rms_Nm": float(rms(hi)), "above_fc_rms_joints_Nm": rms(hi, 0).tolist(),
            "inband_rms_Nm": float(rms(lo)), "inband_rms_joints_Nm": rms(lo, 0).tolist(),
            "white_inband_rms_joints_Nm": np.sqrt(white).tolist(), "floor_rms_Nm": fl,
            "floor_rms_joints_Nm": np.sqrt(np.mean(hi**2, 0) + white).tolist(), "floor_over_pcls": fl / total,
            "target_0.9x_pcls_Nm": 0.9 * total}


def delan_peer(out, models, extras, train, val, name):
    """DeLaN (:func:`lagrangian_gp.baselines.fit_delan`) on every training row, preprocessed as the
    PC-LS model's (the same cut-off and filtering), scored on the same validation samples."""
    from lagrangian_gp import workflow as W
    from lagrangian_gp.baselines import fit_delan

    t0 = time.perf_counter()
    n, pcls_extra = models["pcls"].n_dof, extras["pcls"]
    logs = [W.load_log_for_model(pcls_extra, str(p), n) for p in train]
    X = [np.concatenate([getattr(lg, k) for lg in logs]) for k in ("q", "dq", "ddq", "tau")]
    say(f"{name}: fitting delan on {len(X[0])} training rows")
    model = fit_delan(*X)
    out["fit_s"]["delan"] = time.perf_counter() - t0
    log = W.load_log_for_model(pcls_extra, str(val), n)
    ev = W.evaluate_log(model, log)
    M = np.asarray(model.mass_matrix(log.q[::100]))
    ev.update(training=model.info, mass_matrix_min_eig_validation=float(np.linalg.eigvalsh(M)[:, 0].min()))
    out["models"]["delan"] = ev
    models["delan"], extras["delan"] = model, pcls_extra
    say(f"{name}: delan validation RMS {ev['rms_overall_Nm']:.4f} Nm (best epoch {model.info['best_epoch']} of "
        f"{model.info['epochs_run']}; fit {out['fit_s']['delan']:.0f} s)")


def run_split(name, raw, urdf, work: Path, args):
    from lagrangian_gp import workflow as W

    tr_m, va_m = split_masks(raw["t"], name)
    tr = write_pieces(raw, tr_m, work, f"{name}_train")
    (va,) = write_pieces(raw, va_m, work, f"{name}_val")
    out = {"train_rows": int(sum(m.sum() for m in tr_m)), "validation_rows": int(va_m[0].sum()),
           "train_pieces_s": [[float(raw["t"][m][0] - raw["t"][0]), float(raw["t"][m][-1] - raw["t"][0])] for m in tr_m],
           "validation_s": [float(raw["t"][va_m[0]][0] - raw["t"][0]), float(raw["t"][va_m[0]][-1] - raw["t"][0])],
           "models": {}, "observers": {}, "fit_s": {}}
    models, extras = {}, {}
    fits = [("pcls", "pcls", {}), ("ls", "ls", {}), ("lgp", "lgp", {"guard": "shrink"}),
            ("lgp_unguarded", "lgp", {"guard": "off"})]
    if args.sparse:
        fits.append(("lgp_sparse", "lgp", {"guard": "shrink", "sparse": args.sparse}))
    fits.append(("segp", "segp", {}))
    fits.append(("pcls_segp", "pcls-segp", {}))  # the semi-parametric peer: PC-LS + an SE-GP on its residual
    for key, kind, kw in fits:
        if key in args.skip:
            continue
        t0 = time.perf_counter()
        say(f"{name}: fitting {key} ({kind}, {kw or 'defaults'}) on {', '.join(p.name for p in tr)}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model, extra = W.fit_logs([str(p) for p in tr], kind, urdf=str(urdf),
                                      samples=args.samples if kind in ("lgp", "segp", "pcls-segp") else 100, **kw)
        out["fit_s"][key] = time.perf_counter() - t0
        models[key], extras[key] = model, extra
        rep = extra["fit_report"]
        if key in ("lgp", "lgp_unguarded", "lgp_sparse") or key == "pcls":
            out.setdefault("fit_reports", {})[key] = rep
        log = W.load_log_for_model(extra, str(va), model.n_dof)
        ev = W.evaluate_log(model, log)
        if model.has_covariance:
            ev.update(coverage(model, log))
        out["models"][key] = ev
        if key in ("lgp", "lgp_sparse"):
            g = rep.get("sparse" if key == "lgp_sparse" else "guard", {})
            ev["guard_lambda"] = g.get("lambda")
            ev["guard_verdict"] = g.get("verdict")
        say(f"{name}: {key} validation RMS {ev['rms_overall_Nm']:.4f} Nm"
            + (f", 2 sigma {ev['within_2sigma']:.3f}" if "within_2sigma" in ev else "")
            + f" (fit {out['fit_s'][key]:.0f} s)")
        if key == "pcls":
            out["cutoff_hz"] = extra["cutoff_hz"]
            out["floor"] = floor(model, log, extra["cutoff_hz"])
            say(f"{name}: cut-off {extra['cutoff_hz']:.3g} Hz; floor {out['floor']['floor_rms_Nm']:.4f} Nm "
                f"= {out['floor']['floor_over_pcls']:.3f} x PC-LS")
    if "delan" not in args.skip and "pcls" in extras:
        delan_peer(out, models, extras, tr, va, name)
    p = out["models"].get("pcls", {}).get("rms_overall_Nm")
    if p:
        out["ratio_to_pcls"] = {k: v["rms_overall_Nm"] / p for k, v in out["models"].items()}
    if args.observers:
        for key, model in models.items():
            if key in ("segp", "pcls_segp"):
                out["observers"][key] = "n/a: the SE-GP predicts torques only (no mass matrix)"
                continue
            log = W.load_log_for_model(extras[key], str(va), model.n_dof, filter_inputs=False)
            for form, gain in OBSERVERS:
                if gain == "adaptive" and not model.has_covariance:
                    continue
                t0 = time.perf_counter()
                _, _, m = W.observe_log(model, log, observer=form, gain=gain)
                out["observers"].setdefault(key, {})[f"{form}|{gain}"] = {
                    "rms_Nm": m["rms_Nm"], "rms_joints_Nm": m["rms_joints_Nm"], "std_Nm": m["std_Nm"]}
                say(f"{name}: observer {form}/{gain} on {key}: residual RMS {m['rms_Nm']:.4f} Nm ({time.perf_counter() - t0:.0f} s)")
    return out


def plot(result, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    splits = [s for s in SPLITS if s in result["splits"]]
    _fig, axes = plt.subplots(len(splits), 1, figsize=(9, 2.6 * len(splits)), squeeze=False)
    for ax, s in zip(axes[:, 0], splits):
        ms = result["splits"][s]["models"]
        keys = [k for k in ("pcls", "lgp", "lgp_unguarded", "lgp_sparse", "ls", "segp", "pcls_segp", "delan") if k in ms]
        n = len(ms[keys[0]]["rms_Nm"])
        w = 0.8 / len(keys)
        for i, k in enumerate(keys):
            ax.bar(np.arange(n) + (i - (len(keys) - 1) / 2) * w, ms[k]["rms_Nm"], w,
                   label=f"{k} ({ms[k]['rms_overall_Nm']:.3f})")
        fl = result["splits"][s].get("floor")
        if fl:
            ax.scatter(np.arange(n), fl["floor_rms_joints_Nm"], marker="_", s=300, color="k", zorder=3, label="floor")
        ax.set_yscale("log")
        ax.set_xticks(np.arange(n), [f"joint {j + 1}" for j in range(n)])
        ax.set_ylabel("RMS [Nm]")
        ax.set_title(f"split {s}: validation torque RMS vs raw measured torque (overall in the legend)", fontsize=9)
        ax.legend(fontsize=7, ncol=4)
        ax.grid(True, axis="y", which="both", alpha=0.3)
    plt.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    plt.savefig(path, dpi=90)
    print(f"wrote {path}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data_dir", type=Path, help="folder with one log (*.csv/*.npz) and one *.urdf")
    ap.add_argument("--splits", default="A,B", help="comma list of A, B, F1..F5, or 'all' (default A,B)")
    ap.add_argument("--samples", type=int, default=100, help="D for the L-GP and the SE-GP (default 100, lgp fit's)")
    ap.add_argument("--sparse", default="20", help="inducing inputs per block of the sparse L-GP; 'none' skips it (default 20)")
    ap.add_argument("--skip", default="", help="comma list of models to leave out (pcls ls lgp lgp_unguarded lgp_sparse segp pcls_segp delan)")
    ap.add_argument("--no-observers", dest="observers", action="store_false", help="leave out the observer runs")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/real_robot.json"), help="result JSON")
    ap.add_argument("--png", type=Path, default=None, help="figure (default: the JSON's path with .png)")
    args = ap.parse_args(argv)
    splits = list(SPLITS) if args.splits.strip().lower() == "all" else [s.strip().upper() for s in args.splits.split(",") if s.strip()]
    bad = [s for s in splits if s not in SPLITS]
    if bad or not splits:
        ap.error(f"--splits: unknown split(s) {bad or args.splits!r}; choose from {', '.join(SPLITS)} or 'all'")
    args.sparse = None if args.sparse.strip().lower() == "none" else args.sparse
    args.skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    if not args.data_dir.is_dir():
        ap.error(f"DATA_DIR {args.data_dir} is not a folder")
    log_path, urdf = find_data(args.data_dir)

    import jax

    import lagrangian_gp
    from lagrangian_gp.data.logs import read_log

    raw = read_log(log_path)
    result = json.loads(args.out.read_text()) if args.out.exists() else {}
    result.update({"data": {"log": log_path.name, "urdf": urdf.name, "rows": len(raw["t"]),
                            "duration_s": float(raw["t"][-1] - raw["t"][0])},
                   "library_version": getattr(lagrangian_gp, "__version__", "?"), "jax": jax.__version__,
                   "settings": {"samples": args.samples, "sparse": args.sparse, "observer_gains": "Table II (lgp observe defaults)"}})
    result.setdefault("splits", {})
    with tempfile.TemporaryDirectory() as work:
        for s in splits:
            t0 = time.perf_counter()
            new = run_split(s, raw, urdf, Path(work), args)
            old = result["splits"].get(s, {})
            for part in ("models", "observers", "fit_s", "fit_reports"):  # models skipped in this run keep their results
                new[part] = {**{k: v for k, v in old.get(part, {}).items() if k in args.skip}, **new.get(part, {})}
            if "pcls" in args.skip:
                for part in ("floor", "cutoff_hz"):
                    if part in old:
                        new[part] = old[part]
            p = new["models"].get("pcls", {}).get("rms_overall_Nm")
            if p:
                new["ratio_to_pcls"] = {k: v["rms_overall_Nm"] / p for k, v in new["models"].items()}
            new["wall_s"] = time.perf_counter() - t0 + (old.get("wall_s", 0.0) if args.skip else 0.0)
            result["splits"][s] = new
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(portable(result), indent=1))
            say(f"split {s} done; wrote {args.out}")
    plot(result, args.png or args.out.with_suffix(".png"))


if __name__ == "__main__":
    main()
