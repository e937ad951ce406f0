# SPDX-License-Identifier: MIT
"""End-to-end: `lgp reproduce fig4 fig5 ... --small` writes its files with the JSON convention."""

import json

import numpy as np
import pytest

from lagrangian_gp.cli import main


@pytest.mark.slow
def test_reproduce_two_link_small(tmp_path, capsys):
    out = tmp_path / "res"
    names = ["fig4", "fig5", "fig1", "bounds-two-link", "coverage", "observer-two-link"]  # iiwa ones: test_demo
    assert main(["reproduce", *names, "--small", "--out", str(out)]) == 0
    for name in names:
        data = json.loads((out / f"{name}.json").read_text())
        assert "setup" in data and len(data) >= 2
        for f in data["setup"]["files"]:
            assert (out / f).exists(), f
        assert list(out.glob(f"{name}_*.png"))
        assert (out / f"{name}.npz").exists()
    f4 = json.loads((out / "fig4.json").read_text())
    assert f4["lgp"]["skew_residual_max_random_kgm2ps"] < 1e-5
    assert f4["lgp"]["mass_eig_min_grid_kgm2"] > 0
    # the paper's Fig. 4 claim: the L-GP predicts held-out torques far better than the SE-GP
    assert f4["lgp"]["torque_rms_test_Nm"] < 0.5 * f4["segp"]["torque_rms_test_Nm"]
    f5 = json.loads((out / "fig5.json").read_text())
    # passivity of the learned, damped, unforced dynamics: the energy never rises
    assert f5["lgp"]["energy_increase_max_sim_J"] < 1e-6
    f1 = json.loads((out / "fig1.json").read_text())
    assert 38 < f1["ratio"]["printed_max_d1e-15_1"] < 41 and 0.95 < f1["ratio"]["sqrt_max_d1e-15_1"] < 1.05
    assert abs(f1["beta"]["beta_value_tableII_log10M335_1"] - 40.2476) < 1e-4
    bt = json.loads((out / "bounds-two-link.json").read_text())
    assert bt["lgp"]["violation_frac_test_1"] == 0.0 and bt["lgp"]["bound_max_test_Nm"] > bt["lgp"]["error_max_test_Nm"]
    cv = json.loads((out / "coverage.json").read_text())
    p, se = cv["ellipsoid"]["violation_frac_S1_delta0.3_1"], cv["ellipsoid"]["violation_se_S1_delta0.3_1"]
    assert abs(p - 0.3) < 4 * se
    assert cv["lambda_max"]["violation_frac_S10_delta0.05_1"] <= 0.05
    ob = json.loads((out / "observer-two-link.json").read_text())
    for name in ("true", "nominal_mo", "lgp_mo_static", "lgp_mo_adaptive", "lgp_pdmo_static", "lgp_pdmo_adaptive"):
        assert set(ob[name]) >= {f"{s}_{sc}_Nm" for s in ("rms", "std") for sc in ("free", "step", "sine")}
    assert ob["true"]["rms_step_Nm"] < ob["nominal_mo"]["rms_step_Nm"]
    assert 20 <= ob["lgp_pdmo_adaptive"]["gain_min_sine_1"] and ob["lgp_pdmo_adaptive"]["gain_max_sine_1"] <= 40
    for sc in ("free", "step", "sine"):
        b = ob["bounds"][sc]
        # Δ and Δ̃ from the bounds module cover the true model errors, and Theorem 1's ρ the residual
        assert b["Delta_Nm"] > b["error_max_Nm"] > 0 and b["Delta_dot_Nmps"] > b["error_dot_max_Nmps"] > 0
        assert b["within_rho_lgp_mo_static_1"] and b["within_rho_lgp_mo_adaptive_1"]
        assert b["rho_mo_adaptive_Nm"] == 2 * b["rho_mo_static_Nm"]  # k̄/k̲ = 40/20 for K1=K2=K3=20 I
        assert b["rho_pdmo_adaptive_1"] > b["rho_pdmo_static_1"] > 0
    with np.load(out / "fig4.npz") as z:
        arr = dict(z)
    assert arr["eig_lgp"].shape == arr["eig_true"].shape
    # a rerun replaces its own files, nothing else
    (out / "keep.txt").write_text("user file")
    assert main(["reproduce", "fig5", "--small", "--out", str(out)]) == 0
    assert (out / "keep.txt").read_text() == "user file"
