# SPDX-License-Identifier: MIT
"""A mechanical system through the defaults: the lumped mean of a robot without a URDF, and the
positive-inertia check every `lgp fit` model passes (with its fallback), on logged trajectories
of an analytic arm (q only, noise, one excitation)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import rounding

import lagrangian_gp as lgp
from lagrangian_gp import workflow as W
from lagrangian_gp.consistency import KEEP, check_states, consistent_scale, mass_matrix_check
from lagrangian_gp.data.logs import LogWarning, write_log
from lagrangian_gp.robots import LumpedArm, TwoLinkArm, fit_lumped
from lagrangian_gp.robots.lumped import potential_features

# one worker fits the module's shared log once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("consistency")

ARM = TwoLinkArm(m1=1.5, m2=0.7, l1=0.8, l2=0.6, lc1=0.4, lc2=0.3, I1=0.08, I2=0.021, damping=(0.4, 0.2))


def _excitation(T, rate, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(int(T * rate)) / rate
    w = 2 * np.pi * rng.uniform(0.2, 1.2, (2, 3))
    a = rng.uniform(0.15, 0.45, (2, 3))
    arg = w[None] * t[:, None, None] + rng.uniform(0, 2 * np.pi, (2, 3))[None]
    q, dq, ddq = np.sum(a * np.sin(arg), -1), np.sum(a * w * np.cos(arg), -1), -np.sum(a * w**2 * np.sin(arg), -1)
    tau = np.asarray(jax.vmap(ARM.torque)(q, dq, ddq)) + 0.05 * rng.standard_normal(q.shape)
    return t, q, dq, ddq, tau


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A q-only log of one excitation (4 s at 100 Hz, 0.05 Nm noise) and the L-GP `lgp fit`'s
    pipeline gives it without a URDF (small: 30 samples, 8 iterations)."""
    folder = tmp_path_factory.mktemp("arm")
    t, q, dq, ddq, tau = _excitation(4.0, 100.0, 0)
    path = folder / "train.csv"
    write_log(path, t, q, tau)
    model, extra = W.fit_logs([str(path)], "lgp", samples=30, max_iter=8)
    return (t, q, dq, ddq, tau), path, model, extra


def test_the_lumped_model_is_a_mechanical_system_fitted_by_least_squares():
    _, q, dq, ddq, tau = _excitation(4.0, 100.0, 1)
    fit = fit_lumped(q, dq, ddq, tau)
    robot = fit.robot
    assert isinstance(robot, LumpedArm) and fit.summary()["method"] == "lumped"
    M0 = np.asarray(robot.inertia)
    np.testing.assert_array_equal(M0, M0.T)
    assert np.linalg.eigvalsh(M0).min() >= fit.info["inertia_floor"] * (1 - 1e-6) > 0  # M₀ ⪰ ε I
    assert np.all(np.asarray(robot.viscous) >= 0) and np.all(np.asarray(robot.coulomb) >= 0)  # dissipative
    # the regression and the robot's own autodiff inverse dynamics are one model (a sum of 15 terms)
    x = tuple(jnp.asarray(a[:20]) for a in (q, dq, ddq))
    auto = np.asarray(jax.vmap(robot.torque)(*x))
    np.testing.assert_allclose(auto, fit.torque_mean(q[:20], dq[:20], ddq[:20]), rtol=0,
                               atol=rounding(64) * float(np.abs(auto).max()))
    # its constant inertia is the arm's average one (the true M varies by ±7 % along this motion)
    M_true = np.asarray(jax.vmap(ARM.mass_matrix)(jnp.asarray(q)))
    assert np.linalg.norm(M0 - M_true.mean(0)) / np.linalg.norm(M_true.mean(0)) < 0.1
    assert fit.info["rms_fit_Nm"] < 0.2 * float(np.sqrt(np.mean(tau**2)))
    # V is the features' linear form: g = ∇V by autodiff equals the features' derivative
    g = jax.grad(lambda qq: potential_features(qq, jnp) @ robot.potential)(jnp.asarray(q[3]))
    np.testing.assert_allclose(np.asarray(robot.gravity(jnp.asarray(q[3]))), np.asarray(g), rtol=rounding(16))


def test_the_lumped_regression_is_the_robots_own_dynamics_for_more_joints():
    """Four joints (six pairs in the potential): the regression's design and the robot's autodiff
    inverse dynamics order the potential's features alike."""
    rng = np.random.default_rng(4)
    q, dq, ddq = (rng.uniform(-1.5, 1.5, (300, 4)) for _ in range(3))
    tau = np.column_stack([np.cos(q[:, 0] + q[:, 2]) * 3, np.sin(q[:, 1] - q[:, 3]), ddq[:, 2], dq[:, 3]]) + ddq
    fit = fit_lumped(q, dq, ddq, tau)
    auto = np.asarray(jax.vmap(fit.robot.torque)(*(jnp.asarray(a[:30]) for a in (q, dq, ddq))))
    np.testing.assert_allclose(auto, fit.torque_mean(q[:30], dq[:30], ddq[:30]), rtol=0,
                               atol=rounding(256) * float(np.abs(auto).max()))


def test_too_few_samples_for_the_lumped_model_are_refused():
    _, q, dq, ddq, tau = _excitation(0.05, 100.0, 2)
    with pytest.raises(lgp.errors.DataError, match="parameters"):
        fit_lumped(q, dq, ddq, tau)


def test_lgp_fit_without_a_urdf_has_a_lumped_mean_and_positive_inertia(logged, tmp_path):
    (t, q, *_), path, model, extra = logged
    assert isinstance(model.prior, LumpedArm) and extra["prior"]["method"] == "lumped"
    mm = extra["fit_report"]["mass_matrix"]
    assert mm["positive_definite"] and mm["min_eig"] > 0
    assert mm["checked"]["states"] == len(q[::100]) + 1000 and set(mm["checked"]["sets"]) == {"training", "box"}
    assert "mass matrix: smallest eigenvalue" in W.format_fit_report(extra["fit_report"])
    # positive definite away from the data too: 1000 states of another box, 1.2 times as wide
    wide = check_states({"q": 1.2 * q}, seed=5)
    assert mass_matrix_check(model, wide)["positive_definite"]
    # the model file keeps its lumped mean
    W.save_fitted(model, extra, tmp_path / "m.npz")
    back = lgp.load(tmp_path / "m.npz")
    assert isinstance(back.prior, LumpedArm)
    np.testing.assert_array_equal(np.asarray(back.mass_matrix(q[:5])), np.asarray(model.mass_matrix(q[:5])))


def test_a_correction_that_breaks_the_inertia_is_scaled_back(logged):
    """The fallback: a correction made 400 times larger (an over-fitted GP) makes M̂ indefinite;
    the check scales it to the largest scale that keeps 10 % of the prior's inertia, exactly."""
    (t, q, *_), _, model, _ = logged
    bad = dataclasses.replace(model, alpha=400.0 * model.alpha)
    states = check_states({"training": q})
    assert not mass_matrix_check(bad, states)["positive_definite"]
    fixed, report = W._positive_inertia(bad, q)
    assert 0 < report["scale"] < 1 and report["fallback"] == "prior mean"
    assert report["positive_definite"] and report["after"]["min_eig"] > 0
    # the report's after-check (derived as M₀ + s ΔM) is the scaled model's own, to rounding
    assert report["after"]["min_eig"] == pytest.approx(mass_matrix_check(fixed, states)["min_eig"], rel=1e-8, abs=1e-12)
    # at the scale, M₀ + s ΔM ⪰ (1 − KEEP) M₀ holds at every state and is tight at one
    worst = np.inf
    for qs in states.values():
        M0 = np.asarray(jax.vmap(bad.prior.mass_matrix)(jnp.asarray(qs)))
        Ms = np.asarray(fixed.mass_matrix(qs))
        L = np.linalg.cholesky((1 - KEEP) * M0)
        X = np.linalg.solve(L, np.swapaxes(np.linalg.solve(L, Ms), 1, 2))
        worst = min(worst, float(np.linalg.eigvalsh(0.5 * (X + np.swapaxes(X, 1, 2)))[:, 0].min()))
    assert worst == pytest.approx(1.0, abs=1e-6)
    assert consistent_scale(fixed, states) == pytest.approx(1.0, abs=1e-6)


def test_without_a_mean_an_indefinite_inertia_is_reported_not_hidden(logged):
    (t, q, *_), _, model, _ = logged
    zero_mean = dataclasses.replace(model, prior=None, alpha=400.0 * model.alpha)
    assert consistent_scale(zero_mean, check_states({"training": q})) is None
    with pytest.warns(LogWarning, match="not positive definite"):
        same, report = W._positive_inertia(zero_mean, q)
    assert same is zero_mean and not report["positive_definite"] and report["fallback"] is None


def test_check_states_cover_the_logs_and_their_box():
    q = np.random.default_rng(0).uniform(-1, 2, (450, 3))
    s = check_states({"a": q, "b": q[:120]}, box=64, stride=100)
    assert [len(s[k]) for k in ("a", "b", "box")] == [5, 2, 64]
    assert np.all(s["box"] >= q.min(0)) and np.all(s["box"] <= q.max(0))
    np.testing.assert_array_equal(s["box"], check_states({"a": q, "b": q[:120]}, box=64)["box"])  # seeded


def test_rows_that_are_not_a_time_series_are_detected_and_used_as_given(tmp_path):
    """Independent inverse-dynamics samples (q, q̇, q̈ given, rows in random order) are not
    low-passed: the check sees that the position change between rows does not follow q̇; a true
    log passes. Without q̈ such rows are refused."""
    from lagrangian_gp.data.rules import time_series_check

    t, q, dq, ddq, tau = _excitation(4.0, 100.0, 3)
    true_log = time_series_check(t, q, dq, ddq)
    assert true_log["time_series"] and true_log["mismatch_q"] < 0.05
    perm = np.random.default_rng(0).permutation(len(t))
    shuffled = time_series_check(t, q[perm], dq[perm], ddq[perm])
    assert not shuffled["time_series"] and shuffled["mismatch_q"] > 0.5
    path = tmp_path / "samples.csv"
    write_log(path, t, q[perm], tau[perm], dq=dq[perm], ddq=ddq[perm])
    with pytest.warns(LogWarning, match="not a time series"):
        model, extra = W.fit_logs([str(path)], "segp", samples=30)
    rows = extra["fit_report"]["rows"]
    assert extra["filter_inputs"] is False and not rows["time_series"] and "used as given" in rows["note"]
    # the model's inputs are the logged ones exactly (nothing was filtered)
    log = W.load_log_for_model(extra, str(path), 2)
    np.testing.assert_array_equal(log.q, q[perm])
    np.testing.assert_array_equal(log.ddq, ddq[perm])
    no_ddq = tmp_path / "no_ddq.csv"
    write_log(no_ddq, t, q[perm], tau[perm], dq=dq[perm])
    with pytest.raises(lgp.errors.DataError, match="not a time series"):
        W.fit_logs([str(no_ddq)], "segp", samples=30)


def test_a_log_too_sparse_for_the_models_low_pass_is_used_as_given(logged, tmp_path):
    """A test log whose rows are 0.25 s apart (Nyquist 2 Hz, below the model's 20 Hz cut-off)
    with q̇ and q̈ logged: evaluated on its inputs as given, with a warning, instead of refused."""
    _, _, model, extra = logged
    t, q, dq, ddq, tau = _excitation(40.0, 4.0, 6)
    path = tmp_path / "sparse_rows.csv"
    write_log(path, t, q, tau, dq=dq, ddq=ddq)
    with pytest.warns(LogWarning, match="too far apart"):
        log = W.load_log_for_model(extra, str(path), 2)
    np.testing.assert_array_equal(log.dq, dq)
    assert np.isfinite(W.evaluate_log(model, log)["rms_overall_Nm"])


def test_validate_checks_on_other_motion(logged, tmp_path):
    """`--validate`: the guard's check is the new-motion estimate on another log, the fit uses
    every training sample, and the inertia check covers the other log's states too."""
    _, path, _, _ = logged
    t, q, dq, ddq, tau = _excitation(3.0, 100.0, 9)
    other = tmp_path / "other.csv"
    write_log(other, t, q, tau)
    model, extra = W.fit_logs([str(path)], "lgp", samples=30, max_iter=3, validate=[str(other)])
    rep = extra["fit_report"]
    assert rep["guard"]["new_motion"] and "other.csv" in rep["guard"]["held_out"]
    assert rep["hyperparameters"]["fit_samples"] == 30  # nothing held out of the training samples
    assert rep["guard"]["check"]["samples"] == len(q)
    assert set(rep["mass_matrix"]["checked"]["sets"]) == {"training", "validation", "box"}
    assert rep["mass_matrix"]["positive_definite"]
    with pytest.raises(lgp.errors.DataError, match="joints"):
        bad = tmp_path / "three.csv"
        write_log(bad, t, np.column_stack([q, q[:, :1]]), np.column_stack([tau, tau[:, :1]]))
        W.fit_logs([str(path)], "lgp", samples=30, max_iter=2, validate=[str(bad)])


def test_passive_along_a_simulated_free_motion(logged):
    """The fitted model is passive: without input its energy T̂ + V̂ never rises along its own
    simulated motion, and its friction takes power at every state of the logs' velocity box."""
    (t, q, dq, *_), _, model, _ = logged
    for k in (0, 150):
        qs, dqs = (np.asarray(a) for a in model.simulate(q[k], dq[k], dt=1e-3, n_steps=1000))
        E = np.asarray(model.kinetic_energy(qs, dqs)) + np.asarray(model.potential_energy(qs))
        # RK4's energy error per step is O(dt^5) relative to the energy's scale: far below 1e-9 of it
        assert np.max(np.diff(E)) <= 1e-9 * float(np.max(np.abs(E)))
        assert E[-1] < E[0]  # the friction dissipated energy
    v = check_states({"dq": dq})["box"]
    assert np.min(np.sum(v * np.asarray(model.friction(v)), axis=1)) >= 0.0


def test_several_logs_hold_out_the_one_farthest_in_state_space(tmp_path):
    """With two training logs the guard holds out the one whose motion is farthest from the other's."""
    t, q, dq, ddq, tau = _excitation(3.0, 100.0, 11)
    near, far = tmp_path / "near.csv", tmp_path / "far.csv"
    write_log(near, t, q, tau)
    t2, q2, dq2, ddq2, tau2 = _excitation(3.0, 100.0, 12)
    q2 = q2 + 0.6  # another part of the workspace
    tau2 = np.asarray(jax.vmap(ARM.torque)(q2, dq2, ddq2))
    write_log(far, t2, q2, tau2)
    held, source = W.held_out_log([W.load_log_for_model({"cutoff_hz": 20.0}, str(p), 2) for p in (near, near, far)])
    assert source.endswith("far.csv") and held.sum() == len(q2)
    model, extra = W.fit_logs([str(near), str(far)], "lgp", samples=30, max_iter=2)
    g = extra["fit_report"]["guard"]
    assert g["new_motion"] and "held out whole" in g["held_out"] and extra["fit_report"]["held_out_log"].endswith(".csv")


def _negative_inertia_data(D=30, seed=3):
    """Samples of an arm whose torques are those of a *negative* inertia (τ = −3 M(q) q̈ + g): an
    L-GP conditioned on them learns an indefinite M̂, whatever its hyperparameters."""
    _, q, dq, ddq, _ = _excitation(4.0, 100.0, seed)
    k = np.linspace(0, len(q) - 1, D).round().astype(int)
    q, dq, ddq = q[k], dq[k], ddq[k]
    M = np.asarray(jax.vmap(ARM.mass_matrix)(q))
    tau = -3.0 * np.einsum("bij,bj->bi", M, ddq) + np.asarray(jax.vmap(ARM.gravity)(q))
    return q, dq, ddq, tau


def test_every_api_fit_checks_its_inertia_and_falls_back_to_its_prior_mean():
    """lgp.fit ends with the positive-inertia check on the training states and 1000 box states:
    recorded in model.info; with a positive definite prior mean an indefinite M̂ falls back toward
    it (the correction scaled, then positive definite at every checked state); without one the
    fit says so; inertia="report" only records."""
    from lagrangian_gp.errors import InertiaWarning, OptionError

    q, dq, ddq, tau = _negative_inertia_data()
    kw = dict(noise_tau=0.05**2, noise_ddq=1e-4, optimize=False, hyperparameters={"kin_ls": np.array([1.0])})
    with pytest.warns(InertiaWarning, match="not positive definite.*not a mechanical system"):
        bare = lgp.fit(q, dq, ddq, tau, **kw)
    mm = bare.info["mass_matrix"]
    assert not mm["positive_definite"] and mm["fallback"] is None and mm["checked"]["states"] == len(q) + 1000
    assert mm["min_eig"] == pytest.approx(float(np.linalg.eigvalsh(np.asarray(bare.mass_matrix(np.asarray(mm["checked"]["where"]["q"]))))[0]),
                                          rel=1e-9)
    with pytest.warns(InertiaWarning, match="scaled by"):
        scaled = lgp.fit(q, dq, ddq, tau, prior=ARM, **kw)
    mm = scaled.info["mass_matrix"]
    assert mm["fallback"] == "prior mean" and 0.0 <= mm["scale"] < 1.0 and mm["positive_definite"]
    states = check_states({"training": q}, stride=1)  # the states the fit checked
    after = mass_matrix_check(scaled, states)
    assert after["positive_definite"] and after["min_eig"] == pytest.approx(mm["min_eig"], rel=1e-6, abs=1e-9)
    assert scaled.correction_scale == pytest.approx(mm["scale"], rel=1e-12)
    report = lgp.fit(q, dq, ddq, tau, prior=ARM, inertia="report", **kw)  # no warning, nothing scaled
    assert report.correction_scale == 1.0 and not report.info["mass_matrix"]["positive_definite"]
    with pytest.raises(OptionError, match="inertia must be one of scale, report"):
        lgp.fit(q, dq, ddq, tau, inertia="off", **kw)
    # the sparse L-GP ends with the same check
    with pytest.warns(InertiaWarning, match="scaled by"):
        sparse = lgp.fit_sparse(q, dq, ddq, tau, inducing=6, prior=ARM, optimize=False, noise_tau=0.05**2, noise_ddq=1e-4,
                                hyperparameters={"kin_ls": np.array([1.0])})
    assert sparse.info["mass_matrix"]["positive_definite"] and sparse.info["mass_matrix"]["scale"] < 1.0


def test_a_positive_definite_fit_is_left_as_it_is():
    """A fit whose M̂ is positive definite everywhere checked is not touched (its report says so)."""
    _, q, dq, ddq, tau = _excitation(4.0, 100.0, 1)
    k = np.linspace(0, len(q) - 1, 30).round().astype(int)
    model = lgp.fit(q[k], dq[k], ddq[k], tau[k], prior=ARM, noise_tau=0.05**2, noise_ddq=1e-4, optimize=False)
    mm = model.info["mass_matrix"]
    assert mm["positive_definite"] and mm["scale"] == 1.0 and model.correction_scale == 1.0 and mm["mode"] == "scale"
