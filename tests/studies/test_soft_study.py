# SPDX-License-Identifier: MIT
"""The soft-robot study: the FEM rod ground truth, the CC mapping, and the reproductions."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from lagrangian_gp.robots.pcc import PCCSoftArm
from lagrangian_gp.studies.soft_rod import FEMRod, cc_coordinates


def test_fem_rod_conserves_energy_without_damping_and_torque():
    rod = FEMRod(n_links=10)
    q0 = np.linspace(0.05, 0.2, 10)
    s = rod.simulate(0.0, T=0.5, n_out=51, damping=0.0, q0=q0, rtol=1e-10, atol=1e-12)
    E = rod.energy(s["q"], s["dq"])
    assert np.ptp(E) < 1e-6 * max(1.0, abs(E[0])) + 1e-7


def test_fem_rod_settles_at_the_static_equilibrium():
    rod = FEMRod(n_links=10, damping=1.0)
    s = rod.simulate(1.0, T=30.0, n_out=31)
    q = s["q"][-1]
    # k q + g(q) = a at rest (gravity along +x pulls the rod back toward q = 0)
    np.testing.assert_allclose(rod.stiffness * q + rod.gravity_torque(q)[0], 1.0, atol=1e-4)
    assert np.abs(s["dq"][-1]).max() < 1e-4


def test_cc_mapping_sums_element_angles():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(3, 100))
    Q = cc_coordinates(q)
    np.testing.assert_allclose(Q[:, 1], q[:, 25:50].sum(axis=1))
    assert Q.shape == (3, 4)
    with pytest.raises(ValueError, match="equal segments"):
        cc_coordinates(np.zeros((2, 10)), 4)
    # the CC angles of a constant-curvature FEM shape reproduce its tip (same arc)
    rod = FEMRod()
    q_el = np.full(100, 0.02)
    tip_fem = rod.backbone(q_el)[0, -1]
    tip_cc = np.asarray(PCCSoftArm().tip_curve(jnp.asarray(cc_coordinates(q_el[None])[0]), 50))[-1]
    np.testing.assert_allclose(tip_cc, tip_fem, atol=rod.length / rod.n_links)  # within one element length


@pytest.mark.slow
def test_soft_reproductions_small(tmp_path):
    from lagrangian_gp.cli import main

    out = tmp_path / "soft"
    assert main(["reproduce", "fig7", "fig6", "fig8", "--small", "--out", str(out)]) == 0
    f7 = json.loads((out / "fig7.json").read_text())
    assert f7["ls"]["diverged_at_s"] is None and np.isfinite(f7["ls"]["angle_rms_train_deg"])
    assert f7["ls"]["angle_rms_train_deg"] < f7["prior"]["angle_rms_train_deg"]  # LS corrects the perturbed stiffness
    assert f7["lgp"]["diverged_at_s"] is None and f7["lgp"]["angle_rms_train_deg"] < f7["prior"]["angle_rms_train_deg"]
    # the trajectory-error L-GP (its search path: --small runs no sweep) and the
    # marginal-likelihood L-GP it starts from, both re-simulated
    assert f7["lgp"]["fit_method"] == "trajectory" and f7["lgp"]["fit_info"]["trajectory_start"] == "given"
    assert np.isfinite(f7["lgp_mll"]["angle_rms_train_deg"])
    mech = f7["lgp"]["mechanics_along_response"]
    assert mech["mass_min_eig_kgm2"] > 0 and mech["mass_asymmetry_max"] == 0
    assert mech["skew_defect_max"] < 1e-12 * max(1.0, mech["mdot_max"])
    assert f7["fem"]["range"]["excursion_frac"] >= 0 and "before_first_sample" in f7["lgp"]["angle_rms_split_deg"]
    f6 = json.loads((out / "fig6.json").read_text())
    assert f6["lgp"]["mass_min_eig_response_kgm2"] > 0
    f8 = json.loads((out / "fig8.json").read_text())
    assert f8["setup"]["amplitudes_Nm"] == [0.5] and "range_a0.5" in f8["fem"] and "mechanics_a0.5" in f8["lgp"]
    assert (out / "fig8_rms_vs_amplitude.png").exists()
    for name in ("fig6", "fig7", "fig8"):
        assert list(out.glob(f"{name}_*.png")) and (out / f"{name}.npz").exists()
