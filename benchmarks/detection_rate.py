# SPDX-License-Identifier: MIT
"""Alarms at a chosen rate on a real Franka Emika Panda log: does the rate-calibrated threshold
hold its false-alarm rate on held-out free motion, and how small a contact does it find there?

DATA_DIR must hold ``franka_excitation.csv`` (free motion, 21 s in five gap-separated segments)
and ``panda_arm.urdf``. Steps:

1. Split at t = 10 s: ``train.csv`` (fit and calibration) and ``val.csv`` (held out), models
   through the CLI (``lgp fit … --model pcls`` and ``--model lgp``, defaults; shared with
   ``detection_real.py``'s work folder, kept between runs, ``--refit`` to redo).
2. Detectors on static-gain observers (nominal MO with the URDF's parameters, PC-LS MO, L-GP
   MO; gain 40/s): ``RateThreshold`` calibrated on the training segments (after each segment's
   start-up) at R = 30/min (split-conformal, 1 s windows) and R = 6/min (the Gumbel fit on
   0.25 s windows: the 9.6 s of calibration motion hold 38 windows, one fewer than the conformal
   level of 6/min needs at that window, and the Gumbel fit needs at least 30), and
   the fixed threshold calibrated on the same data (margin 1.2, the classical practice). Every
   run restarts the observer at each gap.
3. Held-out free motion: alarms (merged within the window) on the validation segments against
   the Poisson 95 % interval of R × minutes.
4. Semi-synthetic contacts (``detection_real.py``'s generator: ``--passes`` copies of the
   validation segments with contacts on links 3-7, 2-40 N, subtracted from the logged torque):
   detection rate, F₉₀ (collisions, all) and delays at each detector's own setting, and the
   false alarms outside the contacts.

Writes ``OUT/detection_rate.json``. Usage: python benchmarks/detection_rate.py DATA_DIR [--passes 20]
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from _common import finite_json, franka_arguments, franka_split_and_fit, write_json


def poisson_interval(mean: float) -> tuple[int, int]:
    """The central 95 % interval of a Poisson count with this mean."""
    from scipy import stats

    return int(stats.poisson.ppf(0.025, mean)), int(stats.poisson.ppf(0.975, mean))


def main():
    args = franka_arguments(__doc__).parse_args()
    t_start = time.perf_counter()
    out = Path(args.out)

    import lagrangian_gp

    lagrangian_gp.configure()
    import pinocchio as pin

    from lagrangian_gp import workflow as W
    from lagrangian_gp.detection import ContactDetector, FixedThreshold, RateThreshold, contact_events, reference_events, score_events
    from lagrangian_gp.observers import MomentumObserver
    from lagrangian_gp.robots import chain_from_urdf
    from lagrangian_gp.studies import detection as SD

    work, urdf, _ = franka_split_and_fit(args.data_dir, out, args.refit)
    _, pcls, _ = W.load_model(work / "pcls.npz")
    _, lgpm, ex_l = W.load_model(work / "lgp.npz")
    train = W.load_log_for_model(ex_l, work / "train.csv", 7, filter_inputs=False)
    val = W.load_log_for_model(ex_l, work / "val.csv", 7, filter_inputs=False)
    Ts = val.sample_time
    cfg = SD.DetectionConfig()
    models = {"nominal_mo": chain_from_urdf(str(urdf)), "param_mo": pcls, "lgp_mo_static": lgpm}
    rates = {"rate_30_per_min": (30.0, "conformal", 1.0), "rate_6_per_min": (6.0, "evt", 0.25)}
    common = dict(sample_time=Ts, debounce=cfg.debounce, release=cfg.release)
    dets = {}
    for name, m in models.items():
        obs = MomentumObserver(m)
        unit = ContactDetector(obs, FixedThreshold(1.0), **common).calibrate(
            train.t, train.q, train.dq, train.tau, train.ddq, margin=cfg.margin, segments=train.segments)
        dets[(name, "fixed")] = ContactDetector(obs, FixedThreshold(np.asarray(unit.scale)), **common)
        for key, (R, method, window) in rates.items():
            dets[(name, key)] = ContactDetector(obs, RateThreshold(R, window, method), **common).calibrate(
                train.t, train.q, train.dq, train.tau, train.ddq, segments=train.segments)
    print(f"calibrated ({time.perf_counter() - t_start:.0f} s)", flush=True)
    scored = np.zeros(len(val), dtype=bool)  # every sample after its segment's start-up
    for a, b in val.segments:
        scored[a:b] = val.t[a:b] >= val.t[a] + cfg.startup_s
    free_min = float(np.sum(scored) * Ts / 60.0)

    def events(det, o, sel):
        merge = det.threshold.window_s if isinstance(det.threshold, RateThreshold) else None
        return contact_events(val.t[sel], np.asarray(o.contact)[sel], np.asarray(o.link)[sel], np.asarray(o.r)[sel], merge_s=merge)

    res = {}
    for key, det in dets.items():  # 3: held-out free motion
        o = det.run(val.t, val.q, val.dq, val.tau, val.ddq, segments=val.segments)
        n_fa = sum(len(events(det, o, np.arange(a, b)[scored[a:b]])) for a, b in val.segments)
        row = {"held_out_alarms": n_fa, "held_out_minutes": free_min, "held_out_alarms_per_min": n_fa / free_min,
               "threshold": det.describe()["threshold"]}
        if isinstance(det.threshold, RateThreshold):
            lo, hi = poisson_interval(det.threshold.rate_per_min * free_min)
            row.update(expected_alarms=det.threshold.rate_per_min * free_min, poisson95=[lo, hi], inside=bool(lo <= n_fa <= hi),
                       calibration=det.threshold.calibration.to_dict())
        res[key] = row
    # 4: semi-synthetic contacts on the validation segments
    model = pin.buildModelFromUrdf(str(urdf))
    rng = np.random.default_rng(args.seed + 7300)
    tv = val.t - val.t[0]
    per = {key: {"detected": [], "delay_s": [], "force": [], "kind": [], "fa": 0, "free_min": 0.0} for key in dets}
    for p in range(args.passes):
        contacts = SD.generate_contacts(rng, tv[-1] - 0.5, model, cfg)
        tau_c, label = SD.contact_torques(model, tv, val.q, contacts)
        for key, det in dets.items():
            o = det.run(val.t, val.q, val.dq, val.tau - tau_c, val.ddq, segments=val.segments)
            for a, b in val.segments:
                sel = np.arange(a, b)[scored[a:b]]
                ref = reference_events(val.t[sel], contact=label[sel], tau_ext=tau_c[sel])
                sc = score_events(val.t[sel], events(det, o, sel), ref, grace_s=cfg.grace_s)
                cs = [min(contacts, key=lambda c: abs(c.onset_s + val.t[0] - ts)) for ts in ref.start_s]
                d = per[key]
                d["detected"] += sc["detected"].tolist()
                d["delay_s"] += sc["delay_s"].tolist()
                d["force"] += [c.peak_N for c in cs]
                d["kind"] += [c.kind for c in cs]
                d["fa"] += sc["false_alarms"]
                d["free_min"] += sc["free_minutes"]
        print(f"pass {p + 1}/{args.passes} ({time.perf_counter() - t_start:.0f} s)", flush=True)
    for key, d in per.items():
        hit, force, kind = np.asarray(d["detected"], bool), np.asarray(d["force"]), np.asarray(d["kind"])
        coll = kind == "collision"
        delays = np.asarray(d["delay_s"])[hit]
        res[key].update(
            n_contacts=int(len(hit)), detected=int(hit.sum()), detection_rate=float(hit.mean()),
            force90_collision_N=SD.force90(force[coll], hit[coll]), force90_all_N=SD.force90(force, hit),
            delay_median_s=float(np.median(delays)) if len(delays) else float("nan"),
            contact_runs_false_alarms_per_min=d["fa"] / max(d["free_min"], 1e-12))
    summary = {}
    for key in rates:
        f_l, f_p = res[("lgp_mo_static", key)]["force90_collision_N"], res[("param_mo", key)]["force90_collision_N"]
        summary[key] = {"force90_collision_ratio_lgp_vs_pcls_1": f_l / f_p if np.isfinite(f_p) else float("nan"),
                        "rate_holds": {name: res[(name, key)]["inside"] for name in models}}
        for name in models:
            r, f = res[(name, key)], res[(name, "fixed")]
            summary[key][f"{name}_vs_fixed"] = {"detected": [r["detected"], f["detected"]],
                                                "held_out_alarms": [r["held_out_alarms"], f["held_out_alarms"]]}
    metrics = {"setup": {"data": "franka_excitation.csv, free motion; train t < 10 s, held out t >= 10 s",
                         "sample_time_s": Ts, "passes": args.passes, "held_out_free_minutes": free_min,
                         "observer": "MO, static gain 40/s, restarted after each gap",
                         "rates": {k: {"rate_per_min": R, "method": m, "window_s": w} for k, (R, m, w) in rates.items()},
                         "config": {k: getattr(cfg, k) for k in ("margin", "debounce", "release", "grace_s", "startup_s")},
                         "run_s": round(time.perf_counter() - t_start, 1)},
               "detectors": {f"{n}/{k}": v for (n, k), v in res.items()}, "summary": summary}
    for (n, k), v in res.items():
        extra = f" expected {v['expected_alarms']:.2f}, 95 % {v['poisson95']}" if "poisson95" in v else ""
        print(f"{n:14s} {k:16s} held-out alarms {v['held_out_alarms']:3d}{extra}; detected {v['detected']}/{v['n_contacts']}, "
              f"F90 collision {v['force90_collision_N']:.1f} N, delay {1e3 * v['delay_median_s']:.0f} ms")
    write_json(finite_json(metrics), out / "detection_rate.json")


if __name__ == "__main__":
    main()
