# SPDX-License-Identifier: MIT
"""Noise models beyond white noise: a state-dependent torque noise (StateNoise) conditions the
exact and the sparse posterior, is learned with the hyperparameters (``fit(noise_model="state")``),
reaches the predictive distribution, and travels through model files."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TWO_LINK_HP, two_link_data
from tolerances import assert_same_posterior, prior_torque_cov, rounding

import lagrangian_gp as lgp
from lagrangian_gp.errors import ModelFileError, OptionError
from lagrangian_gp.posterior import ConstantNoise, InducingSizes, LagrangianPrior, StateNoise, select_inducing

SIGMA0, SLOPE = 0.02, 0.3  # torque noise std SIGMA0 + SLOPE |q̇_j| on joint j


def _heteroscedastic(seed, D):
    rng = np.random.default_rng(seed)
    q, dq, ddq, tau = two_link_data(rng, D)
    return q, dq, ddq, tau + (SIGMA0 + SLOPE * np.abs(dq)) * rng.standard_normal(tau.shape)


@pytest.fixture(scope="module")
def fitted_pair():
    """The same 60 heteroscedastic two-link samples fitted with white and with state noise."""
    data = _heteroscedastic(0, 60)
    kw = dict(noise_tau=SIGMA0**2, noise_ddq=1e-6, hyperparameters=TWO_LINK_HP, max_iter=60, inertia="report")
    return data, lgp.fit(*data, **kw), lgp.fit(*data, **kw, noise_model="state")


def _state_noise(model, coefficient):
    floor = ConstantNoise(jnp.asarray(model.noise_tau), jnp.asarray(model.noise_ddq))
    return StateNoise.for_data(floor, model.prior, model.q, model.dq, model.ddq, coefficient=coefficient)


def test_blocks_are_the_white_blocks_plus_the_state_variance(fitted_pair, query_states):
    _, white, _ = fitted_pair
    noise = dataclasses.replace(_state_noise(white, 0.0), velocity=jnp.asarray([0.5, 2.0]), acceleration=jnp.asarray([0.1, 0.0]))
    q, dq, ddq = (jnp.asarray(a) for a in query_states)
    kernel = white.kernel
    v, w = np.asarray(noise.velocity_scale), np.asarray(noise.acceleration_scale)
    # the data's RMS velocity and acceleration per joint are the reference magnitudes
    np.testing.assert_allclose(v, np.sqrt(np.mean(np.asarray(white.dq) ** 2, axis=0)), rtol=rounding(white.q.shape[0]))
    extra = np.diag(np.asarray(white.noise_tau))[None] * (np.array([0.5, 2.0]) * (np.asarray(dq) / v) ** 2
                                                          + np.array([0.1, 0.0]) * (np.asarray(ddq) / w) ** 2)
    want = np.asarray(white.noise.blocks(kernel, None, q, dq, ddq)) + extra[:, :, None] * np.eye(2)[None]
    np.testing.assert_allclose(np.asarray(noise.blocks(kernel, None, q, dq, ddq)), want, rtol=rounding(8))
    np.testing.assert_allclose(np.asarray(noise.torque(None, q, dq, ddq)),
                               np.asarray(white.noise_tau)[None] + extra[:, :, None] * np.eye(2)[None], rtol=rounding(8))
    assert np.all(np.asarray(noise.variance(None, q, dq, ddq)) >= 0)


def test_zero_coefficients_give_the_white_posterior(fitted_pair, query_states):
    (q, dq, ddq, tau), white, _ = fitted_pair
    prior = dataclasses.replace(LagrangianPrior.of(white), noise=_state_noise(white, 0.0))
    model = prior.condition((q, dq, ddq, tau))
    assert isinstance(model.noise, StateNoise)
    x = query_states
    assert_same_posterior(model.torque(*x), white.torque(*x), white, prior_cov=prior_torque_cov(white, *x))
    assert_same_posterior(model.predictive_torque(*x), white.predictive_torque(*x), white, prior_cov=prior_torque_cov(white, *x))


def test_a_learned_state_noise_tracks_the_error_on_new_motion(fitted_pair):
    """On data whose noise grows with |q̇|, the learned coefficients leave their start, and on
    other motion of the same arm the ±2σ band of the predictive distribution covers closer to 95 %
    than white noise does, with σ ordered like |error| and no worse an RMS."""
    _, white, state = fitted_pair
    info = state.info["noise_model"]
    assert info["kind"] == "state" and min(info["velocity"]) > 10 * lgp.fitting.NOISE_COEFFICIENT_START
    q, dq, ddq, tau = _heteroscedastic(7, 400)
    out = {}
    for name, m in (("white", white), ("state", state)):
        p = m.predictive_torque(q, dq, ddq)
        s = np.sqrt(np.diagonal(np.asarray(p.cov), axis1=1, axis2=2))
        e = np.abs(tau - np.asarray(p.mean))
        out[name] = dict(cover=np.mean(e <= 2 * s, axis=0), rms=np.sqrt(np.mean(e**2)))
    assert np.all(np.abs(out["state"]["cover"] - 0.95) < np.abs(out["white"]["cover"] - 0.95)), out
    assert out["state"]["rms"] <= out["white"]["rms"], out
    # the torque part that a momentum observer sees grows with the speed too
    slow, fast = (state.torque_noise(q[i], dq[i], ddq[i]) for i in (np.argmin(np.abs(dq[:, 0])), np.argmax(np.abs(dq[:, 0]))))
    assert fast[0, 0] > slow[0, 0] >= state.noise_tau[0, 0]


def test_a_state_noise_model_travels_through_its_file(fitted_pair, tmp_path, query_states):
    _, white, state = fitted_pair
    state.save(tmp_path / "state.npz")
    again = lgp.load(tmp_path / "state.npz")
    assert isinstance(again.noise, StateNoise)
    x = query_states
    a, b = again.predictive_torque(*x), state.predictive_torque(*x)
    np.testing.assert_array_equal(np.asarray(a.cov), np.asarray(b.cov))
    np.testing.assert_array_equal(np.asarray(a.mean), np.asarray(b.mean))
    with np.load(tmp_path / "state.npz") as z:
        members = {k: z[k] for k in z.files}
    header = json.loads(str(members["header"]))
    # a version-1 reader would take the white floor for the whole noise: the file says version 2
    assert header["noise_model"] == "state" and header["version"] == 2
    white.save(tmp_path / "white.npz")
    with np.load(tmp_path / "white.npz") as z:
        assert json.loads(str(z["header"]))["version"] == 1 and "noise_model" not in json.loads(str(z["header"]))
    for change, match in ((dict(header=dict(header, noise_model="bursty")), "unknown noise model 'bursty'"),
                          (dict(arrays={"noise_velocity": -np.ones(2)}), "finite and non-negative"),
                          (dict(drop=["noise_load"]), "'noise_load' is missing")):
        m = dict(members)
        if "header" in change:
            m["header"] = np.array(json.dumps(change["header"]))
        m.update(change.get("arrays", {}))
        for k in change.get("drop", ()):
            m.pop(k)
        np.savez(tmp_path / "bad.npz", **m)
        with pytest.raises(ModelFileError, match=match):
            lgp.load(tmp_path / "bad.npz")


def test_the_sparse_posterior_takes_a_state_noise(fitted_pair, tmp_path, query_states):
    (q, dq, ddq, tau), _, state = fitted_pair
    prior = LagrangianPrior.of(state)
    assert isinstance(prior.noise, StateNoise)
    Z = select_inducing(prior.hyperparameters, prior.cfg, q, dq, InducingSizes.from_total(8))
    sparse = prior.condition_sparse((q, dq, ddq, tau), Z)
    assert sparse.noise is prior.noise
    white = dataclasses.replace(prior, noise=ConstantNoise(prior.noise.tau, prior.noise.ddq)).condition_sparse((q, dq, ddq, tau), Z)
    x = query_states
    # the state noise widens the predictive band at every moving state (equality would mean no effect)
    assert np.all(np.abs(np.asarray(x[1])[:, 0]) > 0)
    assert np.all(np.asarray(sparse.predictive_torque(*x).cov)[:, 0, 0] > np.asarray(white.predictive_torque(*x).cov)[:, 0, 0])
    sparse.save(tmp_path / "sparse.npz")
    again = lgp.load(tmp_path / "sparse.npz")
    assert isinstance(again.noise, StateNoise)
    np.testing.assert_array_equal(np.asarray(again.predictive_torque(*x).cov), np.asarray(sparse.predictive_torque(*x).cov))


def test_noise_model_options_are_checked(fitted_pair):
    (q, dq, ddq, tau), _, _ = fitted_pair
    with pytest.raises(OptionError, match="noise_model must be 'constant' or 'state', got 'heavy'"):
        lgp.fit(q, dq, ddq, tau, noise_model="heavy", optimize=False)
    with pytest.raises(OptionError, match="method='trajectory' fits white noise only"):
        lgp.fit(q, dq, ddq, tau, noise_model="state", method="trajectory")


def test_lgp_fit_learns_a_state_noise_from_a_log(tmp_path, capsys):
    """``lgp fit --noise-model state``: the model file holds the learned noise model, the fit
    report names it, and the torque noise grows with the speed; a model kind that has no noise
    model refuses the option."""
    from two_link_logs import URDF, multisine_motion

    from lagrangian_gp.cli import main
    from lagrangian_gp.data.logs import write_log

    t, q, _, _, tau, rng = multisine_motion(6, 200.0, 0)
    write_log(tmp_path / "train.csv", t, q, tau + 0.05 * rng.standard_normal(q.shape))
    out = tmp_path / "m.npz"
    assert main(["fit", str(tmp_path / "train.csv"), "--model", "lgp", "--urdf", URDF, "--samples", "30", "--max-iter", "8",
                 "--noise-model", "state", "--out", str(out)]) == 0
    assert "noise model: state" in capsys.readouterr().err
    model = lgp.load(out)
    assert isinstance(model.noise, StateNoise) and np.all(np.asarray(model.noise.velocity) > 0)
    still, moving = (model.torque_noise(q[0], v, np.zeros(2)) for v in (np.zeros(2), 2 * np.asarray(model.noise.velocity_scale)))
    assert np.all(np.diag(moving) > np.diag(still))
    assert main(["fit", str(tmp_path / "train.csv"), "--model", "pcls", "--urdf", URDF, "--noise-model", "state",
                 "--out", str(tmp_path / "p.npz")]) != 0
    assert "--noise-model state needs --model lgp" in capsys.readouterr().err
