# SPDX-License-Identifier: MIT
"""The main job `lgp demo --quick` end to end (the simulated-iiwa study: fig9, fig10, table2,
table1, fig11, payload), its report folder, and the checks of the observer study."""

import json

import numpy as np
import pytest

from lagrangian_gp.cli import main
from lagrangian_gp.studies.demo import run_demo
from lagrangian_gp.studies.iiwa_observers import OBSERVERS


# one xdist worker runs every module on the small iiwa study: they share its fit (study_runner)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("iiwa_study")]


@pytest.fixture(scope="module")
def demo(tmp_path_factory, study_runner):
    """`lgp demo --quick` (its runner the session's: the other study tests share its fits)."""
    out = tmp_path_factory.mktemp("demo") / "report"
    (out / "results").mkdir(parents=True)
    (out / "results" / "notes.txt").write_text("user file")  # must survive a (re)run
    run_demo(out, quick=True, runner=study_runner)
    return out


def test_demo_writes_the_report_folder(demo, capsys):
    report = (demo / "report.md").read_text()
    for heading in ("Identification (Fig. 9)", "Table I", "Table II", "Contact detection", "Figures", "Payload identification (`payload`)"):
        assert heading in report
    for png in ("fig9_errors_and_bounds.png", "fig10_components.png", "table1_rms.png", "fig11_gripper.png", "table2_values.png",
                "payload_errors.png", "detection_roc.png"):
        assert (demo / "results" / png).exists() and f"results/{png}" in report
    for name in ("fig9", "fig10", "table2", "table1", "fig11", "payload", "detection"):
        assert (demo / "results" / f"{name}.json").exists() and (demo / "results" / f"{name}.npz").exists()
    assert sorted(p.name for p in (demo / "models").iterdir()) == ["lgp.npz", "ls.npz", "pcls.npz", "segp.npz"]
    head = json.loads((demo / "demo.json").read_text())
    assert head["quick"] and set(head["torque_rms_all_Nm"]) == {"vendor", "ls", "pcls", "segp", "lgp"}
    assert {"lgp_gripper_mass_err_pct", "lgp_gripper_com_err_mm"} <= set(head["payload"])
    assert "force90_collision_ratio_target_1" in head["detection"]
    assert (demo / "results" / "notes.txt").read_text() == "user file"


def test_demo_models_work_with_the_cli(demo, tmp_path, study_runner):
    import lagrangian_gp as lgp
    from lagrangian_gp.data.logs import write_log
    from lagrangian_gp.studies.iiwa_identification import IiwaConfig, iiwa_study

    m = lgp.load(demo / "models" / "lgp.npz")
    assert m.n_dof == 7
    L = iiwa_study(IiwaConfig(small=True), study_runner).logs["val"]
    k = slice(0, 400)
    write_log(tmp_path / "val.npz", L["t"][k], L["q"][k], L["tau"][k], dq=L["dq"][k], ddq=L["ddq"][k])
    assert main(["evaluate", str(demo / "models" / "pcls.npz"), str(tmp_path / "val.npz"), "--json", str(tmp_path / "e.json")]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["rms_overall_Nm"] < 3.0


def test_table1_structure_and_observer_checks(demo):
    t1 = json.loads((demo / "results" / "table1.json").read_text())
    for name in OBSERVERS:
        assert {f"{s}_{sc}_Nm" for s in ("rms", "std") for sc in ("free", "gripper")} <= set(t1[name])
        assert {f"rms_{sc}_pclsref_Nm" for sc in ("free", "gripper")} <= set(t1[name])
    md = (demo / "results" / "table1.md").read_text()
    assert md == t1["setup"]["markdown"] and "| Σ-adapt. L-GP-PD-MO |" in md
    # the paper's reference (PC-LS with minus without gripper) tracks the exact payload torque:
    # stated tolerance, quick size (6 s excitation): RMS deviation below 20 % of the payload torque's RMS
    ref = t1["reference"]
    assert ref["gripper_rms_paper_minus_exact_Nm"] < 0.2 * ref["gripper_rms_exact_Nm"]
    # without payload every L-GP observer's residual stays within its bound
    for name in ("lgp_mo_static", "lgp_mo_adaptive", "lgp_pdmo_static", "lgp_pdmo_adaptive"):
        assert t1[name]["within_bound_free_frac_1"] == 1.0
    # the adaptive gains stay inside Lemma 3's range (20, 40)
    assert 20 <= t1["lgp_pdmo_adaptive"]["gain_min_gripper_1"] <= t1["lgp_pdmo_adaptive"]["gain_max_gripper_1"] <= 40
    # every model-based observer beats the vendor-model one under the gripper
    for name in OBSERVERS[1:]:
        assert t1[name]["rms_gripper_Nm"] < t1["nominal_mo"]["rms_gripper_Nm"]
    with np.load(demo / "results" / "table1.npz") as z:
        arr = dict(z)
    assert arr["tau_ext_exact"].shape == arr["r_gripper_lgp_pdmo_adaptive"].shape


def test_identification_reproductions(demo):
    out = demo / "results"
    f9 = json.loads((out / "fig9.json").read_text())
    assert set(f9) >= {"vendor", "ls", "pcls", "segp", "lgp", "setup"}
    assert f9["pcls"]["physically_consistent"] and f9["pcls"]["torque_rms_val_Nm"] < f9["vendor"]["torque_rms_val_Nm"]
    assert f9["lgp"]["violation_frac_val_1"] == 0.0  # the valid bound holds along the log
    f10 = json.loads((out / "fig10.json").read_text())
    assert f10["lgp"]["mass_symmetry_max_val_kgm2"] < 1e-12
    assert f10["lgp"]["coriolis_rms_val_Nm"] < f10["true"]["coriolis_rms_val_Nm"] + 0.5
    t2 = json.loads((out / "table2.json").read_text())["lgp"]
    assert t2["alpha_PD_printed_1ps"] > t2["alpha_PD_valid_static_1ps"]  # printed rate exceeds the slowest pole
    assert abs(t2["rho_printed_Nm"] - 2 * t2["Delta_Nm"]) < 1e-9 * t2["Delta_Nm"]
    assert {p.name for p in out.glob("fig9*")} >= {"fig9.json", "fig9.npz", "fig9_errors_and_bounds.png"}
