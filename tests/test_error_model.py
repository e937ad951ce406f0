# SPDX-License-Identifier: MIT
"""The state-dependent error model (`lagrangian_gp.error_model`): it recovers a known
log-linear variance within its sampling error, its ±2σ band covers at the nominal rate within
the binomial bound on new samples of the same law (overall and per tercile of σ), and `lgp fit`
stores one that `lgp predict` and `lgp evaluate` use."""

import json

import numpy as np
import pytest
from scipy import stats
from two_link_logs import URDF, multisine_motion

from lagrangian_gp import workflow as W
from lagrangian_gp.cli import main
from lagrangian_gp.data.logs import write_log
from lagrangian_gp.error_model import ErrorModel, coverage_report, fit_error_model
from lagrangian_gp.errors import DataError


def _data(rng, S, w_true):
    dq, ddq, tau = rng.normal(size=(3, S, 2)) * [[1.0, 2.0]]
    em = ErrorModel(np.asarray(w_true), np.ones((2, 3)), S)
    return dq, ddq, tau, rng.standard_normal((S, 2)) * em.std(dq, ddq, tau)


def test_recovers_a_known_variance_law_and_covers_new_samples():
    rng = np.random.default_rng(0)
    w_true = [[-1.0, 0.8, 0.0, 0.3], [0.5, 0.0, 0.4, 0.0]]
    dq, ddq, tau, r = _data(rng, 20_000, w_true)
    em = fit_error_model(r, dq, ddq, tau, ridge=0.0)
    # features are scaled by their spread: compare the variances, not the raw weights
    dq2, ddq2, tau2, r2 = _data(rng, 20_000, w_true)
    truth = ErrorModel(np.asarray(w_true), np.ones((2, 3)), 0).variance(dq2, ddq2, tau2)
    ratio = em.variance(dq2, ddq2, tau2) / truth
    assert np.all(np.abs(np.median(ratio, axis=0) - 1.0) < 0.05)  # 20 000 samples: a few % sampling error
    rep = coverage_report(r2, em.std(dq2, ddq2, tau2))
    n = r2.size
    lo, hi = stats.binom.ppf([5e-4, 1 - 5e-4], n, 0.9545) / n
    assert lo - 0.01 <= rep["coverage_2sigma"] <= hi + 0.01  # the fit's own error adds ~1 %
    assert all(0.93 <= c <= 0.98 for c in rep["coverage_2sigma_terciles"])
    assert rep["spearman_median"] > 0.2  # σ tracks |error| (the law makes it vary)
    with pytest.raises(DataError, match="at least 20"):
        fit_error_model(r[:5], dq[:5], ddq[:5], tau[:5])
    with pytest.raises(DataError, match="finite"):
        fit_error_model(np.full((30, 2), np.nan), dq[:30], ddq[:30], tau[:30])
    assert ErrorModel.from_dict(em.to_dict()).weights.tolist() == em.weights.tolist()


def test_fit_stores_an_error_model_that_predict_and_evaluate_use(tmp_path, capsys):
    for name, T, seed in (("train.csv", 8, 0), ("val.csv", 4, 1)):
        t, q, dq, ddq, tau, rng = multisine_motion(T, 500.0, seed)
        write_log(tmp_path / name, t, q, tau + 0.05 * rng.standard_normal(tau.shape), dq=dq)
    assert main(["fit", str(tmp_path / "train.csv"), "--model", "pcls", "--urdf", URDF, "--out", str(tmp_path / "p.npz")]) == 0
    _, model, extra = W.load_model(tmp_path / "p.npz")
    em = W.error_model_of(extra)
    assert em is not None and em.n_samples > 100 and extra["error_model"]["source"] == "identification samples"
    assert main(["predict", str(tmp_path / "p.npz"), str(tmp_path / "val.csv"), "--out", str(tmp_path / "pred.csv")]) == 0
    header = (tmp_path / "pred.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", "tau_hat1", "tau_hat2", "tau_err_std1", "tau_err_std2"]  # a PC-LS model has its error's σ now
    pred = np.loadtxt(tmp_path / "pred.csv", delimiter=",", skiprows=1)
    assert np.all(pred[:, 3:] > 0.02) and np.all(pred[:, 3:] < 0.2)  # about the 0.05 Nm noise
    assert main(["evaluate", str(tmp_path / "p.npz"), str(tmp_path / "val.csv"), "--json", str(tmp_path / "e.json")]) == 0
    cal = json.loads((tmp_path / "e.json").read_text())["calibration"]
    assert 0.9 <= cal["coverage_2sigma"] <= 0.99 and len(cal["coverage_2sigma_terciles"]) == 3
    capsys.readouterr()
