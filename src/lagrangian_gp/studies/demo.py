# SPDX-License-Identifier: MIT
"""``lgp demo``: the whole iiwa study in one command, written to a report folder.

Stages (each one a reproduction of the registry, sharing one simulation and one set of fits):
simulate the iiwa and identify/fit all models (``fig9``), the L-GP's components (``fig10``),
the bound constants (``table2``), the disturbance observers free and with a gripper
(``table1``), the gripper estimates (``fig11``), the payload identification from the
observers' residuals (``payload``) and contact detection with fixed, uncertainty-adaptive and
certified thresholds on the same models (``detection``). The folder gets ``report.md`` (tables
and every figure), ``demo.json`` (the headline metrics), each reproduction's JSON/PNG/NPZ under
``results/``, and the fitted models under ``models/`` (loadable with ``lgp.load`` and usable by
``lgp predict / evaluate / observe / payload / detect``). A rerun replaces only the demo's own
files.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from ..options import DEFAULT_CUTOFF_HZ
from . import registry
from .detection import DetectionConfig, start_detection_runs
from .iiwa_identification import LABELS, MODELS, IiwaConfig, iiwa_study
from .iiwa_observers import prefetch_gripper_runs
from .payload import prefetch_payload_runs
from .runner import StudyRunner, runner_or_new

__all__ = ["run_demo", "STAGES"]

STAGES = (
    ("fig9", "simulate the iiwa, identify LS / PC-LS, fit SE-GP and L-GP, regression errors and bounds"),
    ("fig10", "the L-GP's inertial, Coriolis, gravity, friction and transmission components"),
    ("table2", "bound constants, Δ, Δ̃ and the observers' radii and rates"),
    ("table1", "six disturbance observers, free and with a gripper"),
    ("fig11", "gripper disturbance estimates, bands and bounds"),
    ("payload", "payload mass, COM and inertia from the observers' residuals"),
    ("detection", "contact detection: fixed, adaptive and certified thresholds, ROC"),
)


def _bar(k, n, label, t0, width=24):
    done = int(width * k / n)
    bar = "█" * done + "░" * (width - done)
    print(f"[lgp demo] {bar} {k}/{n} {label} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)


def _table2_markdown(t2: dict) -> str:
    m, p = t2["lgp"], t2["paper"]
    rows = [
        ("β", "beta"), ("log10 M_d", "log10_M_d"), ("L_τ", "L_tau"), ("L_K", "L_K_tau"), ("‖K_y⁻¹‖_F", "K_y_inv_fro"),
        ("max‖K_τ‖_F", "K_tau_max_fro"), ("Δ [Nm]", "Delta_Nm"), ("ρ (Thm 1) [Nm]", "rho_printed_Nm"),
        ("α (Thm 1, printed) [1/s]", "alpha_printed_1ps"), ("α^PD as printed (not valid) [1/s]", "alpha_PD_printed_1ps"),
    ]
    lines = ["| quantity | simulated iiwa | paper (real iiwa) |", "|---|---|---|"]
    for label, k in rows:
        lines.append(f"| {label} | {m[k]:.4g} | {p[k]:.4g} |")
    lines += [
        f"| α exact, MO [1/s] | {m['alpha_mo_valid_1ps']:.4g} | – |",
        f"| α^PD certified, adaptive K_P ∈ [20, 40] I [1/s] | {m['alpha_PD_valid_adaptive_1ps']:.4g} | – |",
        f"| α^PD certified, static 40 I [1/s] | {m['alpha_PD_valid_static_1ps']:.4g} | – |",
        f"| Δ̃ [Nm/s] | {m['Delta_dot_Nmps']:.4g} | – |",
    ]
    return "\n".join(lines) + "\n"


def _fig9_markdown(f9: dict) -> str:
    lines = ["| model | RMS training [Nm] | RMS validation [Nm] | RMS overall [Nm] |", "|---|---|---|---|"]
    for m in MODELS:
        d = f9[m]
        lines.append(f"| {LABELS[m]} | {d['torque_rms_train_Nm']:.3f} | {d['torque_rms_val_Nm']:.3f} | {d['torque_rms_all_Nm']:.3f} |")
    return "\n".join(lines) + "\n"


LABELS_DET = {"nominal_mo": "vendor MO", "param_mo": "PC-LS MO", "lgp_mo_static": "L-GP MO", "lgp_mo_adaptive": "Σ-adaptive L-GP MO"}


def _detection_text(det: dict) -> str:
    s, c = det["setup"], det["setup"]["config"]
    rate = c["rate_per_min"]
    rows = ", ".join(f"{LABELS_DET[name]} {det[name]['rate']['force90_collision_N']:.3g} N" for name in LABELS_DET)
    return (
        f"{s['n_events']} contacts ({s['n_collisions']} collisions) on links 3-7 during the validation motion at 1.0-1.3× "
        f"speed, {s['free_run_min']:.1f} min of contact-free motion. Each detector's threshold is calibrated on half of "
        f"the contact-free runs to {rate:g} false alarm(s) per minute (the default of `lgp detect`) and its alarms are "
        "counted on the other half. F₉₀, the smallest peak force above which ≥ 90 % of the collisions are detected at "
        f"that rate: {rows}. The second table scales each threshold to zero false alarms over all free runs.\n\n"
        + s["markdown"]
    )


def run_demo(out="demo", *, quick: bool = False, seed: int = 0, runner: StudyRunner | None = None) -> dict:
    """Run the demo into folder ``out``; returns the headline metrics (also in ``demo.json``)."""
    runner = runner_or_new(runner)
    t0 = time.perf_counter()
    out = Path(out)
    res_dir, mdl_dir = out / "results", out / "models"
    res_dir.mkdir(parents=True, exist_ok=True)
    mdl_dir.mkdir(parents=True, exist_ok=True)
    n = len(STAGES) + 1
    metrics = {}
    try:
        for k, (name, label) in enumerate(STAGES):
            _bar(k, n, f"{name}: {label}", t0)
            metrics[name] = registry.run(name, res_dir, small=quick, seed=seed, runner=runner)
            if name == "fig9":  # the simulator exists now: the later stages' runs are simulated in a worker meanwhile
                runner.open_stream()
                cfg = IiwaConfig(seed=seed, small=quick)
                prefetch_gripper_runs(cfg, runner)
                prefetch_payload_runs(cfg, runner)
                start_detection_runs(runner, DetectionConfig(seed=seed, small=quick))
    finally:
        runner.close_stream()
    _bar(len(STAGES), n, "saving the fitted models and the report", t0)
    st = iiwa_study(IiwaConfig(seed=seed, small=quick), runner)
    for fname in ("lgp.npz", "pcls.npz", "ls.npz", "segp.npz"):
        (mdl_dir / fname).unlink(missing_ok=True)
    st.lgp.save(mdl_dir / "lgp.npz", extra={"model": "lgp", "n_dof": 7, "cutoff_hz": DEFAULT_CUTOFF_HZ, "sources": ["simulated iiwa excitation"]})
    st.pcls.save(mdl_dir / "pcls.npz", extra={"model": "pcls", "n_dof": 7, "cutoff_hz": DEFAULT_CUTOFF_HZ})
    st.ls.save(mdl_dir / "ls.npz", extra={"model": "ls", "n_dof": 7, "cutoff_hz": DEFAULT_CUTOFF_HZ})
    st.segp.save(mdl_dir / "segp.npz", extra={"model": "segp", "n_dof": 7, "cutoff_hz": DEFAULT_CUTOFF_HZ})
    t1_md = metrics["table1"]["setup"]["markdown"]
    t2_md = _table2_markdown(metrics["table2"])
    f9_md = _fig9_markdown(metrics["fig9"])
    ref = metrics["table1"]["reference"]
    figs = sorted(p.name for p in res_dir.glob("*.png"))
    pay = metrics["payload"]
    pg, pn = pay["lgp"]["gripper"]["mo"], pay["lgp"]["gripper"]["naive_mo"]
    pay_line = (
        f"Payload identification (`payload`): the {pay['true']['gripper']['mass_kg']:g} kg gripper from the L-GP MO's "
        f"residual: mass {pg['mass_kg']:.3f} ± {pg['mass_se_kg']:.3f} kg ({pg['mass_err_pct']:+.1f} %), COM error "
        f"{pg['com_err_mm']:.1f} mm (PC-LS {pay['pcls']['gripper']['mo']['mass_err_pct']:+.1f} % / "
        f"{pay['pcls']['gripper']['mo']['com_err_mm']:.1f} mm, vendor {pay['vendor']['gripper']['mo']['mass_err_pct']:+.1f} %; "
        f"naive static mass {pn['mass_err_pct']:+.1f} %). All payloads and variants: `results/payload.md`."
    )
    report = [
        "# lagrangian_gp demo: the simulated KUKA LBR iiwa 14",
        "",
        f"Size: {'quick (reduced: 6 s + 6 s logs, D = 24)' if quick else 'full (20 s excitation, 30 s validation, D = 100)'}, seed {seed}, "
        f"run time {time.perf_counter() - t0:.0f} s. Models in `models/` (`lgp predict models/lgp.npz LOG`), "
        "all numbers in `results/*.json`.",
        "",
        "## Identification (Fig. 9): torque RMS against the measured torque",
        "",
        f9_md,
        "## Disturbance observation (Table I): r − τ_ext, exact simulator reference",
        "",
        t1_md,
        f"Gripper reference: RMS of the exact payload torque {ref['gripper_rms_exact_Nm']:.3f} Nm; the paper's "
        f"PC-LS-difference reference deviates from it by {ref['gripper_rms_paper_minus_exact_Nm']:.3f} Nm RMS "
        "(columns `*_pclsref` in `results/table1.json` use it).",
        "",
        pay_line,
        "",
        "## Bounds and observer theory (Table II)",
        "",
        t2_md,
        "## Contact detection (`detection`)",
        "",
        _detection_text(metrics["detection"]),
        "## Figures",
        "",
    ] + [f"![{p}](results/{p})\n" for p in figs]
    (out / "report.md").write_text("\n".join(report))
    head = {
        "runtime_s": round(time.perf_counter() - t0, 1),
        "quick": quick,
        "seed": seed,
        "torque_rms_all_Nm": {m: metrics["fig9"][m]["torque_rms_all_Nm"] for m in ("vendor", "ls", "pcls", "segp", "lgp")},
        "table1": {k: v for k, v in metrics["table1"].items() if k not in ("setup",)},
        "table2": metrics["table2"]["lgp"],
        "payload": metrics["payload"]["targets"],
        "detection": metrics["detection"]["targets"],
        "files": {"report": "report.md", "results": sorted(p.name for p in res_dir.iterdir()), "models": sorted(p.name for p in mdl_dir.iterdir())},
    }
    (out / "demo.json").write_text(json.dumps(registry.jsonable(head), indent=2, sort_keys=True))
    _bar(n, n, f"done: {out / 'report.md'}", t0)
    print("\nTable I (simulated iiwa; STD / RMS of r − τ_ext in Nm):\n" + t1_md)
    print("Table II (simulated iiwa vs paper):\n" + t2_md)
    return head
