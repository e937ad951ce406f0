# SPDX-License-Identifier: MIT
"""Hyperparameters by the re-simulated trajectory error (lagrangian_gp.trajectory_fit).

A 2-segment PCC arm is the "truth" (small and fast); the L-GP's prior is the same arm with a
perturbed stiffness, trained on 5 samples of one step response and fitted to 5 observed
positions of it (10 Radau steps). One structure and one grid length throughout: the value, the
gradient and the rollout of the fitted model compile once each for the whole module.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lagrangian_gp as lgp
from lagrangian_gp import trajectory_fit as tf
from lagrangian_gp.errors import DataError, NumericalError, OptionError
from lagrangian_gp.fitting import initial_hyperparameters
from lagrangian_gp.kernels import KernelConfig, param_specs
from lagrangian_gp.robots.pcc import PCCSoftArm

N = 2
TRUTH = PCCSoftArm(stiffness=[0.5, 0.3], damping=0.05, n_dof=N, mass=0.5, length=0.5)
PRIOR = PCCSoftArm(stiffness=[0.6, 0.25], damping=0.05, n_dof=N, mass=0.5, length=0.5)
PARAMS = ("elast_chol", "elast_ls", "visc_std")
START = {"elast_chol": 0.05, "elast_ls": 2.0, "visc_std": 0.05}
STEP = 0.025
TAU = 0.2


@pytest.fixture(scope="module")
def data():
    t_obs = np.arange(1, 6) * 0.1  # 0.5 s, 5 observations, 20 steps of 0.025 s
    g, q, dq, res = tf.simulate(TRUTH, tf.Trajectory(t_obs, np.zeros((5, N)), np.zeros(N), np.zeros(N), TAU),
                                max_step=STEP / 4)
    assert res.max() < 1e-8
    ddq = np.asarray(jax.jit(jax.vmap(TRUTH.forward_dynamics))(jnp.asarray(q), jnp.asarray(dq), jnp.full((len(q), N), TAU)))
    idx = np.searchsorted(g, t_obs - 0.05)  # 5 training samples between the observations
    tau = np.full((len(idx), N), TAU) + 1e-3 * np.random.default_rng(0).standard_normal((len(idx), N))
    traj = (t_obs, q[np.searchsorted(g, t_obs)], np.zeros(N), np.zeros(N), TAU)
    return {"traj": traj, "X": (q[idx], dq[idx], ddq[idx], tau)}


def _kw():
    return dict(prior=PRIOR, noise_tau=1e-6, noise_ddq=1e-10, elastic=True, gravity=False, kinetic_prior_scale=1e-8)


def _opts(**kw):
    return {"start": "given", "params": PARAMS, "max_step": STEP} | kw


def _problem(data):
    q, dq, ddq, tau = data["X"]
    cfg = KernelConfig(n_dof=N, elastic=True, gravity=False)
    specs = param_specs(cfg)
    _, hp0 = initial_hyperparameters(cfg, START, prior=PRIOR, q=q, kinetic_prior_scale=1e-8)
    return tf.TrajectoryProblem.build(data["traj"], hp0, specs, cfg, PRIOR, (q, dq, ddq), tau, 1e-6 * np.eye(N),
                                      1e-10 * np.eye(N), 1e-8, PARAMS, "scales", STEP)


def _fd(prob, w, eps=1e-5):
    return np.array([(prob.value(w + eps * e)[0] - prob.value(w - eps * e)[0]) / (2 * eps) for e in np.eye(len(w))])


def test_radau_matches_a_linear_oscillator():
    # q'' = -w² q - 2ζw q' + u: the exact solution is known
    w, zeta, u = 3.0, 0.2, 1.0

    def fwd(q, dq, tau):
        return tau - w**2 * q - 2 * zeta * w * dq

    prep = tf.prepare(tf.Trajectory(np.linspace(0.1, 2.0, 20), np.zeros((20, 1)), [0.0], [0.0], u), 1, 0.05)
    X, res = jax.jit(lambda *a: tf.radau_rollout(fwd, *a))(jnp.asarray(prep.x0), jnp.asarray(prep.h), jnp.asarray(prep.tau_stages))
    t = prep.grid
    wd = w * np.sqrt(1 - zeta**2)
    exact = u / w**2 * (1 - np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t)))
    np.testing.assert_allclose(np.asarray(X)[:, 0], exact, atol=1e-7)  # order 5 at h = 0.05
    assert float(res.max()) < 1e-10


def test_powell_search_lowers_the_error_to_a_coordinate_minimum(data, tmp_path):
    m = lgp.fit(*data["X"], method="trajectory", trajectory=data["traj"], trajectory_options=_opts(), hyperparameters=START,
                **_kw())
    info = m.info
    assert info["method"] == "trajectory" and info["trajectory_search"] == "powell"
    assert info["trajectory_rms"] < 0.8 * info["trajectory_rms_start"]
    # resolved by the step: halving every step leaves the objective where it was
    assert abs(info["trajectory_rms_half_step"] - info["trajectory_rms"]) <= 0.05 * info["trajectory_rms"]
    # the search's result against finite differences of the objective: no coordinate step
    # inside the box lowers it (a minimum along every search coordinate)
    prob = _problem(data)
    w = np.asarray(info["trajectory_w"])
    v = prob.value(w)[0]
    assert v == pytest.approx(info["trajectory_rms"], rel=1e-12)
    lo, hi = np.array(prob.bounds).T
    for i, e in enumerate(np.eye(len(w))):
        for d in (-0.02, 0.02):
            if lo[i] <= w[i] + d <= hi[i]:
                assert prob.value(w + d * e)[0] >= v * (1 - 1e-3), (i, d)
    # the fitted model is the conditioned L-GP at the selected hyperparameters
    for k, val in prob.hyperparameters(w).items():
        np.testing.assert_allclose(np.asarray(m.hyperparameters[k]), val, rtol=1e-12)
    # a model file keeps the fit's record and loads within the bounds
    m.save(tmp_path / "traj.npz")
    assert lgp.load(tmp_path / "traj.npz").info["trajectory_rms"] == info["trajectory_rms"]
    # the fitted model re-simulates as the objective did, M̂ stays SPD along that response and
    # Ṁ − 2Ĉ is skew there
    _, q, dq, res = tf.simulate(m, data["traj"], max_step=STEP)
    np.testing.assert_allclose(np.concatenate([q, dq], axis=1), prob.states(w), rtol=1e-8, atol=1e-12)
    assert res.max() < 1e-3
    M = np.asarray(m.mass_matrix(q))
    assert np.linalg.eigvalsh(M).min() > 0 and np.array_equal(M, np.swapaxes(M, 1, 2))
    skew, mdot = _skew_defect(m, jnp.asarray(q), jnp.asarray(dq))
    assert float(skew.max()) < 1e-12 * max(1.0, float(mdot.max()))


@jax.jit
def _skew_defect(m, q, dq):
    """max |(Ṁ − 2Ĉ) + (Ṁ − 2Ĉ)ᵀ| and max |Ṁ| at each state, Ṁ = dM̂/dq · q̇ by forward mode."""

    def one(q, dq):
        _, Mdot = jax.jvp(m.mass_matrix_at, (q,), (dq,))
        S = Mdot - 2 * m.coriolis_matrix_at(q, dq)
        return jnp.max(jnp.abs(S + S.T)), jnp.max(jnp.abs(Mdot))

    return jax.vmap(one)(q, dq)


def test_objective_gradient_matches_finite_differences_and_lbfgs_uses_it(data):
    prob = _problem(data)
    w0 = prob.w0 + np.array([0.3, -0.2, 0.1])  # away from the start, all three directions active
    v, g, res = prob.value_and_grad(w0)
    assert v == pytest.approx(prob.value(w0)[0], rel=1e-12) and res < 1e-6
    fd = _fd(prob, w0)
    assert np.abs(fd).min() > 1e-6  # every direction moves the simulation
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())
    # the gradient search: lower than the start, and a stationary point of the box problem
    m = lgp.fit(*data["X"], method="trajectory", trajectory=data["traj"], hyperparameters=START, **_kw(),
                trajectory_options=_opts(search="lbfgs", max_iter=30))
    info = m.info
    assert info["trajectory_search"] == "lbfgs" and info["trajectory_rms"] < 0.8 * info["trajectory_rms_start"]
    w = np.asarray(info["trajectory_w"])
    _, g, _ = prob.value_and_grad(w)
    lo, hi = np.array(prob.bounds).T
    free = (w > lo + 1e-6) & (w < hi - 1e-6)
    assert "PROJECTED GRADIENT" in info["trajectory_message"]
    assert np.abs(g[free]).max(initial=0.0) <= 1e-5  # L-BFGS-B's default pgtol: it stopped on this gradient


def test_nelder_mead_and_no_search(data):
    kw = dict(method="trajectory", trajectory=data["traj"], hyperparameters=START, **_kw())
    nm = lgp.fit(*data["X"], trajectory_options=_opts(search="nelder-mead", max_iter=40), **kw).info
    assert nm["trajectory_search"] == "nelder-mead" and nm["trajectory_rms"] < nm["trajectory_rms_start"]
    none = lgp.fit(*data["X"], trajectory_options=_opts(max_iter=0), **kw).info
    assert none["trajectory_rms"] == none["trajectory_rms_start"] and none["trajectory_evaluations"] == 1
    assert none["trajectory_message"].startswith("no search")


def test_bad_inputs_raise_clear_errors(data):
    X, (t, qo, z, _, _) = data["X"], data["traj"]
    good = (t, qo, z, z, TAU)

    def fit(**kw):
        return lgp.fit(*X, method="trajectory", hyperparameters=START, **_kw(), **kw)

    with pytest.raises(OptionError, match="needs trajectory"):
        fit()
    with pytest.raises(DataError, match="initial state"):
        fit(trajectory=(t, qo, None, z, TAU), trajectory_options=_opts())
    with pytest.raises(DataError, match="tau contains NaN"):
        fit(trajectory=(t, qo, z, z, [TAU, np.nan]), trajectory_options=_opts())
    with pytest.raises(DataError, match="q_observed contains NaN"):
        fit(trajectory=(t, np.where(qo > 0, np.nan, qo), z, z, TAU), trajectory_options=_opts())
    with pytest.raises(DataError, match="q0 contains NaN"):
        tf.prepare(tf.Trajectory(t, qo, [np.inf, 0.0], z, TAU), N)
    with pytest.raises(DataError, match="shape"):
        tf.prepare(tf.Trajectory(t, qo[:-1], z, z, TAU), N)
    with pytest.raises(DataError, match="strictly increasing"):
        tf.prepare(tf.Trajectory(t[::-1], qo, z, z, TAU), N)
    with pytest.raises(DataError, match=r"tau\(t\) failed"):
        tf.prepare(tf.Trajectory(t, qo, z, z, lambda s: [1.0, 2.0, 3.0]), N)
    with pytest.raises(OptionError, match="tuple"):
        tf.Trajectory.coerce((t, qo))
    with pytest.raises(OptionError, match="max_step"):
        tf.prepare(tf.Trajectory(*good), N, -1.0)
    with pytest.raises(OptionError, match="unknown trajectory_options"):
        fit(trajectory=good, trajectory_options={"bogus": 1})
    with pytest.raises(OptionError, match="search must be"):
        fit(trajectory=good, trajectory_options=_opts(search="adam"))
    with pytest.raises(OptionError, match="start must be"):
        fit(trajectory=good, trajectory_options=_opts(start="best"))
    with pytest.raises(OptionError, match="not hyperparameters"):
        fit(trajectory=good, trajectory_options=_opts(params=["grav_std"]))
    with pytest.raises(OptionError, match="expected an L-GP posterior or a robot"):
        tf.simulate(object(), good)
    # a solver failure is named (forced by a Newton tolerance no step can meet; same structure
    # and shapes as the fits above, so no new compile)
    with pytest.raises(NumericalError, match="simulation of the starting model failed.*Newton correction"):
        fit(trajectory=good, trajectory_options=_opts(newton_tol=1e-30))
    # every error is a ValueError
    assert issubclass(NumericalError, ValueError) and issubclass(DataError, ValueError)


def test_tau_forms_agree_and_the_half_step_grid_keeps_the_observations():
    n = 2
    t = np.array([0.1, 0.2])
    mk = lambda tau: tf.prepare(tf.Trajectory(t, np.zeros((2, n)), np.zeros(n), np.zeros(n), tau), n, 0.05)  # noqa: E731
    c = mk([0.3, 0.4])
    f = mk(lambda s: np.array([0.3, 0.4]))
    s = mk(([0.0, 1.0], [[0.3, 0.4], [0.3, 0.4]]))
    np.testing.assert_array_equal(c.tau_stages, f.tau_stages)
    np.testing.assert_allclose(c.tau_stages, s.tau_stages)
    assert c.tau_stages.shape == (4, 3, n) and list(c.obs_idx) == [2, 4]
    ramp = tf.Trajectory(t, np.zeros((2, n)), np.zeros(n), np.zeros(n), lambda s: np.array([s, 2 * s]))
    p = tf.prepare(ramp, n, 0.05)
    b = tf.bisected(p, ramp)
    assert len(b.h) == 2 * len(p.h) and np.allclose(b.grid[b.obs_idx], t)
    stage_t = b.grid[:-1, None] + b.h[:, None] * tf.RADAU_C[None, :]
    np.testing.assert_allclose(b.tau_stages[..., 1], 2 * stage_t)


def test_options_are_checked_when_built():
    assert tf.TrajectorySearch().iterations == 3
    assert tf.TrajectorySearch(search="lbfgs").iterations == 50
    assert dataclasses.replace(tf.TrajectorySearch(), max_iter=0).iterations == 0
    with pytest.raises(OptionError, match="newton_iter"):
        tf.TrajectorySearch(newton_iter=0)
    with pytest.raises(OptionError, match="coordinates"):
        tf.TrajectorySearch.coerce({"coordinates": "polar"})
