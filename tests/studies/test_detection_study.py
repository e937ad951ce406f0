# SPDX-License-Identifier: MIT
"""`lgp reproduce detection --small`: the contact generator and the reproduction's files."""

import json

import numpy as np
import pytest

from lagrangian_gp.studies.detection import OBSERVERS, THRESHOLDS, DetectionConfig, detection_logs
from lagrangian_gp.studies.registry import run
from lagrangian_gp.studies.runner import StudyRunner

# one xdist worker runs every module on the small iiwa study: they share its fit (study_runner)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("iiwa_study")]


@pytest.fixture(scope="module")
def result(tmp_path_factory, study_runner):
    """`lgp reproduce detection --small`'s files, through the registry with the shared runner."""
    out = tmp_path_factory.mktemp("detection")
    run("detection", out, small=True, runner=study_runner)
    return out


def test_contact_runs_are_labelled_and_seeded(study_runner):
    logs = detection_logs(DetectionConfig(small=True), study_runner)
    for L in logs["contact"]:
        assert len(L["contacts"]) >= 2
        for c in L["contacts"]:
            sel = L["contact"] == c.link
            assert 3 <= c.link <= 7 and 2.0 <= c.peak_N <= 40.0 and c.kind in ("collision", "push")
            # τ_ext = J_kᵀF: zero on the joints beyond the contact link, labelled where it acts
            k = (L["t"] >= c.onset_s) & (L["t"] <= c.onset_s + c.duration_s)
            assert np.all(L["tau_ext"][k][:, c.link:] == 0) and np.all(sel[k])
    assert all(not np.any(L["tau_ext"]) and not np.any(L["contact"]) for L in logs["free"])


def test_detection_reproduction_files_and_checks(result):
    m = json.loads((result / "detection.json").read_text())
    for f in ("detection_roc.png", "detection_rate_vs_force.png", "detection.npz", "detection.md"):
        assert (result / f).exists()
    assert set(m) >= set(OBSERVERS) | {"setup", "targets"}
    for name in OBSERVERS:
        assert set(m[name]) == set(THRESHOLDS) | {"rate"}  # the small study: no EVT rate (too little free motion)
        r = m[name]["rate"]
        assert r["rate_per_min"] == 30.0 and r["calibration"]["n_windows"] >= r["calibration"]["required_windows"]
        assert r["held_out_poisson95"][0] <= r["held_out_expected"] <= r["held_out_poisson95"][1]
        assert {"force90_collision_N", "detection_rate_bins_1", "delay_median_s", "fixed_same_runs"} <= set(r)
        for thr in THRESHOLDS:
            d = m[name][thr]
            if not d.get("applicable", True):
                assert thr == "bound" and name in ("nominal_mo", "param_mo")
                continue
            assert {"force90_collision_zero_fa_N", "false_alarms_free_per_min", "delay_median_zero_fa_s", "zero_fa_scale_1",
                    "isolation_accuracy_zero_fa_1", "detection_rate_bins_zero_fa_1"} <= set(d)
            assert d["false_alarms_free_zero_fa_per_min"] == 0.0  # by construction of the zero-FA scale
            if thr in ("fixed", "adaptive_cal"):
                assert d["calibration_alarms_1"] == 0  # calibration: no alarm on its own log
    with np.load(result / "detection.npz") as z:
        arr = dict(z)
    assert arr["roc_lgp_mo_adaptive_adaptive"].shape[1] == 4 and len(arr["event_force_N"]) == m["setup"]["n_events"] >= 5
    assert (result / "detection.md").read_text() == m["setup"]["markdown"]


def test_runs_started_ahead_are_the_same_logs(study_runner):
    """`lgp demo` starts the detection runs after its first stage; the study then takes those,
    and they equal the runs it simulates itself. Started runs not taken are cancelled."""
    import lagrangian_gp.studies.detection as D

    cfg = DetectionConfig(small=True)
    ahead_runner = StudyRunner()  # its own: the runs are started here (the path without workers)
    D.start_detection_runs(ahead_runner, cfg)
    D.start_detection_runs(ahead_runner, cfg)  # once per configuration
    assert len(ahead_runner.started) == 1
    ahead = detection_logs(cfg, ahead_runner)
    assert ahead_runner.started == {}
    fresh = detection_logs(cfg, study_runner)
    for kind in ("free", "contact"):
        assert len(ahead[kind]) == len(fresh[kind]) > 0
        for a, b in zip(ahead[kind], fresh[kind]):
            for key in ("t", "q", "dq", "ddq", "tau", "tau_ext", "contact"):
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    D.start_detection_runs(ahead_runner, cfg)
    ahead_runner.close()
    assert ahead_runner.started == {}


def test_logs_and_scores_in_the_worker_are_the_same(monkeypatch, study_runner):
    """With an open simulation stream the study gives logs to its worker whenever that is idle,
    and scores half of the detectors there: the residuals, thresholds and scores are the ones
    this process computes alone."""
    import lagrangian_gp.studies.detection as D
    import lagrangian_gp.studies.iiwa_sim as S

    cfg = DetectionConfig(small=True)
    here = D.detection_study(cfg, study_runner)  # one process alone (shared with the reproduction above)
    monkeypatch.setattr(S.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    submitted = []
    with StudyRunner() as spread_runner:
        stream = spread_runner.open_stream()
        real_submit = stream.submit
        monkeypatch.setattr(stream, "submit", lambda fn, *a: submitted.append(fn.__name__) or real_submit(fn, *a))
        spread = D.detection_study(cfg, spread_runner)
        keys = sorted(spread["res"])
        s_spread = D._evaluate_all(spread, keys, stream)
    s_here = D._evaluate_all(here, keys)  # no stream: all here
    assert "_detect_log" in submitted and "evaluate_detector" in submitted
    for key in keys:
        for kind in ("free", "contact"):
            for (r1, t1), (r2, t2) in zip(here["res"][key][kind], spread["res"][key][kind]):
                np.testing.assert_array_equal(r1, r2)
                np.testing.assert_array_equal(t1, t2)
        np.testing.assert_array_equal(s_here[key][1], s_spread[key][1])  # the ROC rows
        assert json.dumps(s_here[key][0], sort_keys=True, default=str) == json.dumps(s_spread[key][0], sort_keys=True, default=str)
