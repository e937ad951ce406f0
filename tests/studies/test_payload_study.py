# SPDX-License-Identifier: MIT
"""`lgp reproduce payload --small`: the payload identification study on the simulated iiwa (its
files, its structure, and what holds at the small size: the tare variant recovers every payload
with every model, the vendor model's plain estimate is the worst, every estimate is physical)."""

import json

import numpy as np
import pytest

from lagrangian_gp.studies.payload import MODELS, PAYLOADS
from lagrangian_gp.studies.registry import run

# one xdist worker runs every module on the small iiwa study: they share its fit (study_runner)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("iiwa_study")]


@pytest.fixture(scope="module")
def result(tmp_path_factory, study_runner):
    """`lgp reproduce payload --small`'s files, through the registry with the shared runner."""
    out = tmp_path_factory.mktemp("payload")
    run("payload", out, small=True, runner=study_runner)
    return out, json.loads((out / "payload.json").read_text())


def test_payload_reproduction_files_and_structure(result):
    out, m = result
    for f in ("payload.json", "payload.md", "payload.npz", "payload_errors.png"):
        assert (out / f).exists()
    assert (out / "payload.md").read_text() == m["setup"]["markdown"]
    assert set(m) >= {*MODELS, "true", "targets", "setup"}
    for name, pl in PAYLOADS.items():
        assert m["true"][name]["mass_kg"] == pl.mass
        for model in MODELS:
            sub = m[model][name]
            want = {"mo", "pd-mo", "mo_tare", "naive_mo", "naive_pd-mo"} | ({"torques"} if model != "vendor" else set())
            want |= {"mo_weighted", "pd-mo_weighted", "torques_weighted", "mo_auto"} if model == "lgp" else set()
            assert want <= set(sub), (model, name, want - set(sub))
            for v, d in sub.items():
                if v.startswith("naive"):
                    assert np.isfinite(d["mass_err_pct"])
                    continue
                assert d["lmi_min_eig_kg"] >= 0  # physically consistent
                assert d["effective_samples_1"] <= d["n_samples_1"]
    assert m["setup"]["auto_identified"]["gripper"] in (["mass", "com"], ["mass", "com", "inertia"])
    assert set(m["targets"]) >= {"lgp_gripper_mass_err_pct", "lgp_gripper_com_err_mm", "mass_met", "com_met"}
    with np.load(out / "payload.npz") as z:
        arr = dict(z)
    assert arr["gripper_r_lgp_mo"].shape == arr["gripper_tau_ext"].shape


def test_payload_reproduction_small_size_checks(result):
    _, m = result
    for name in PAYLOADS:
        # stated tolerance at the small size (6 s logs): the bare model's error cancels in the
        # tare variant, so every model recovers the payload
        for model in MODELS:
            tare = m[model][name]["mo_tare"]
            assert abs(tare["mass_err_pct"]) < 2.0 and tare["com_err_mm"] < 5.0, (model, name, tare)
        # without the tare, the vendor (CAD) model's estimate is the worst of the three
        err = {model: abs(m[model][name]["mo"]["mass_err_pct"]) for model in MODELS}
        assert err["vendor"] > max(err["pcls"], err["lgp"])
        # the MO and the PD-MO give nearly the same estimate (the regressor is filtered by each)
        for model in MODELS:
            assert abs(m[model][name]["mo"]["mass_kg"] - m[model][name]["pd-mo"]["mass_kg"]) < 0.05 * PAYLOADS[name].mass
