# SPDX-License-Identifier: MIT
"""The unconditioned L-GP as one object (LagrangianPrior): its latents as modules, its noise
model, conditioning (exact, mean-only, sparse), the log marginal likelihood, the fit built on
it, and the predictive distribution of a measured torque."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TWO_LINK_HP, two_link_data
from tolerances import (
    assert_same_posterior,
    posterior_tolerance,
    prior_torque_cov,
    rounding,
)

import lagrangian_gp as lgp
from lagrangian_gp import kernels as K
from lagrangian_gp.errors import NumericalError, OptionError
from lagrangian_gp.fitting import build_prior, objective
from lagrangian_gp.optimize import pack
from lagrangian_gp.posterior import ConstantNoise, LagrangianPrior, noise_blocks


def _prior_of(two_link_model):
    model, data = two_link_model
    return model, data, LagrangianPrior.of(model)


def test_prior_of_a_model_holds_its_parts(two_link_model):
    model, _, prior = _prior_of(two_link_model)
    assert prior.cfg == model.cfg and prior.mean is model.prior and prior.jitter == model.jitter
    assert set(prior.hyperparameters) == set(model.hyperparameters)
    for k, v in model.hyperparameters.items():
        np.testing.assert_array_equal(np.asarray(prior.hyperparameters[k]), np.asarray(v))
    np.testing.assert_array_equal(np.asarray(prior.noise.tau), np.asarray(model.noise_tau))
    assert prior.friction is not None and prior.additive is None  # the default kernel's latents


@pytest.mark.parametrize("cfg", [K.KernelConfig(n_dof=2), K.KernelConfig(n_dof=3, elastic=True, friction="full", coulomb=True,
                                                                         periodic_joints=(1,), kinetic_ard=True)])
def test_latents_are_modules_whose_fields_are_the_hyperparameters(cfg):
    rng = np.random.default_rng(0)
    hp = {s.name: jnp.asarray(rng.uniform(0.5, 1.5, s.shape) * s.init) for s in K.param_specs(cfg)}
    prior = build_prior(hp, cfg)
    assert list(prior.hyperparameters) == [s.name for s in K.param_specs(cfg)]  # every block, in the specs' order
    n = cfg.n_dof
    x, x2 = (rng.uniform(-1, 1, n) for _ in range(2))
    v, v2 = (rng.uniform(-1, 1, n) for _ in range(2))
    # each latent's evaluate is its kernel function at one pair
    np.testing.assert_array_equal(prior.kinetic.evaluate((x, v), (x2, v2)), K.kinetic_kernel(hp, cfg)(x, v, x2, v2))
    np.testing.assert_array_equal(prior.potential.evaluate(x, x2), K.potential_kernel(hp, cfg)(x, x2))
    np.testing.assert_array_equal(prior.friction.evaluate(v, v2), K.friction_kernel(hp, cfg)(v, v2))
    if cfg.periodic_joints:
        np.testing.assert_array_equal(prior.additive.evaluate((x, v), (x2, v2)), K.additive_kernel(hp, cfg)(x, v, x2, v2))
    # a latent is a pytree of its parameters: a traced prior differentiates through its fields
    g = jax.grad(lambda p: p.kinetic.evaluate((x, v), (x2, v2)))(prior)
    assert g.kinetic.chol.shape == hp["kin_chol"].shape and np.any(np.asarray(g.kinetic.chol) != 0)


@pytest.mark.parametrize("cfg", [K.KernelConfig(n_dof=2), K.KernelConfig(n_dof=3, friction="full", coulomb=True, periodic_joints=(1,),
                                                                         kinetic_ard=True)])
def test_the_kernel_object_holds_the_closed_forms_beside_their_definitions(cfg):
    """The prior's kernel (LagrangianKernel) evaluates each hot-path block by the latents' closed
    forms (methods of the latent modules); the same latents with ``closed_forms=False`` give the
    autodiff definition. The flat-dict functions of kernels.closed_forms are these methods."""
    rng = np.random.default_rng(1)
    n, B = cfg.n_dof, 4
    hp = {s.name: jnp.asarray(rng.uniform(0.5, 1.5, s.shape) * s.init) for s in K.param_specs(cfg)}
    kernel = build_prior(hp, cfg).kernel
    auto = K.LagrangianKernel(dataclasses.replace(cfg, closed_forms=False), *kernel.latents())
    xa = tuple(jnp.asarray(rng.uniform(-1, 1, n)) for _ in range(3))
    Xb = tuple(jnp.asarray(rng.uniform(-1, 1, (B, n))) for _ in range(3))
    A = jnp.asarray(rng.normal(size=(B, n)))
    Z = jnp.diag(jnp.asarray(rng.uniform(0.1, 1.0, n)))
    calls = {
        "torque_block": (xa, Xb), "torque_weighted": (xa, Xb, A), "static_block": (xa[:2], Xb[:2]),
        "static_weighted": (xa[:2], Xb[:2], A), "potential_block": (xa[0], Xb[0]), "energy_cross": (xa, Xb[0], Xb[1]),
        "data_mass": (xa[0], Xb, A), "mass_moment": (xa[0], Z),
    }
    for name, args in calls.items():
        got, want = getattr(kernel, name)(*args), eqx.filter_jit(lambda k, *a: getattr(k, name)(*a))(auto, *args)
        # an independent evaluation order (autodiff through fourth derivatives against the closed
        # form): rounding of the B·n² terms of the largest contraction, on the blocks' scale
        assert_allclose_scaled(got, want, rounding(64 * B * n * n), name)
    flat = {"torque_block": K.torque_cross_block, "torque_weighted": K.torque_cross_weighted, "static_block": K.static_torque_block,
            "static_weighted": K.static_torque_weighted, "potential_block": K.potential_torque_block,
            "energy_cross": K.kinetic_energy_cross, "data_mass": K.kinetic_data_mass, "mass_moment": K.kinetic_mass_moment}
    for name, f in flat.items():
        np.testing.assert_array_equal(np.asarray(f(hp, cfg, *calls[name])), np.asarray(getattr(kernel, name)(*calls[name])))
    for got, want in zip(kernel.data_momentum(xa[0], xa[1], Xb, A), eqx.filter_jit(lambda k, *a: k.data_momentum(*a))(auto, xa[0], xa[1], Xb, A)):
        assert_allclose_scaled(got, want, rounding(64 * B * n * n), "data_momentum")


def assert_allclose_scaled(got, want, rel, what):
    got, want = np.asarray(got), np.asarray(want)
    scale = max(float(np.abs(want).max()), np.finfo(float).tiny)
    assert np.abs(got - want).max() <= rel * scale, f"{what}: {np.abs(got - want).max() / scale:.2e} > {rel:.2e}"


def test_condition_is_the_fitted_model(two_link_model, query_states):
    model, data, prior = _prior_of(two_link_model)
    again = prior.condition(data)
    np.testing.assert_array_equal(np.asarray(again.alpha), np.asarray(model.alpha))
    x = query_states
    assert_same_posterior(again.torque(*x), model.torque(*x), model, prior_cov=prior_torque_cov(model, *x))


def test_log_marginal_likelihood_is_the_fit_objective(two_link_model):
    model, data, prior = _prior_of(two_link_model)
    specs = K.param_specs(model.cfg)
    u = pack(model.hyperparameters, specs)
    X = tuple(jnp.asarray(a) for a in data[:3])
    nll_per_obs = objective(u, model.cfg, specs, "mll", None, X, jnp.asarray(data[3]), model.noise_tau, model.noise_ddq,
                            jnp.asarray(model.jitter), None)
    lml = prior.log_marginal_likelihood(data)
    n_obs = data[0].size + model.cfg.n_virtual
    # the same sums in another program: γ_N κ(A) relative to the log-determinant's and the quadratic form's size
    np.testing.assert_allclose(-float(lml) / n_obs, float(nll_per_obs), rtol=posterior_tolerance(model))
    # the objective's prior rebuilt by build_prior from unconstrained values is the same prior
    jitted = jax.jit(lambda p: p.log_marginal_likelihood(data))(prior)
    np.testing.assert_allclose(float(jitted), float(lml), rtol=posterior_tolerance(model))


def test_predictive_torque_is_the_posterior_plus_the_noise_blocks(two_link_model, query_states):
    model, _, prior = _prior_of(two_link_model)
    q, dq, ddq = query_states
    g, p = model.torque(q, dq, ddq), model.predictive_torque(q, dq, ddq)
    np.testing.assert_array_equal(np.asarray(p.mean), np.asarray(g.mean))
    want = noise_blocks(model.hyperparameters, model.cfg, None, jnp.asarray(q), model.noise_tau, model.noise_ddq)
    scale = float(np.abs(prior_torque_cov(model, q, dq, ddq)).max())
    np.testing.assert_allclose(np.asarray(p.cov) - np.asarray(g.cov), np.asarray(want), rtol=0,
                               atol=posterior_tolerance(model) * scale)
    np.testing.assert_allclose(model.observation_noise(q, dq, ddq), np.asarray(want), rtol=rounding(4 * model.n_dof))
    np.testing.assert_allclose(np.asarray(prior.noise_blocks(*(jnp.asarray(a) for a in (q, dq, ddq)))), np.asarray(want),
                               rtol=rounding(4 * model.n_dof))
    one = model.predictive_torque(q[3], dq[3], ddq[3])
    assert one.cov.shape == (2, 2)
    assert_same_posterior(one, lgp.Gaussian(p.mean[3], p.cov[3]), model, prior_cov=prior_torque_cov(model, q[3], dq[3], ddq[3]))
    # the noise model's torque part is the white torque noise at every state
    np.testing.assert_array_equal(model.torque_noise(q, dq, ddq), np.broadcast_to(np.asarray(model.noise_tau), (len(q), 2, 2)))


def test_mean_only_conditioning_refuses_covariances(two_link_model, query_states):
    model, data, prior = _prior_of(two_link_model)
    mean_only = jax.jit(lambda p: p.condition_mean(data))(prior)
    q, dq, ddq = query_states
    np.testing.assert_allclose(np.asarray(mean_only.torque_mean(q, dq, ddq)), np.asarray(model.torque_mean(q, dq, ddq)),
                               rtol=0, atol=posterior_tolerance(model) * float(np.abs(np.asarray(model.torque_mean(q, dq, ddq))).max()))
    with pytest.raises(NumericalError, match="posterior mean only"):
        mean_only.torque(q, dq, ddq)


def test_a_noise_model_that_is_not_white_conditions_the_posterior(two_link_model, query_states, tmp_path):
    """Any noise model conditions the exact posterior (and reaches its predictive distribution):
    twice the noise blocks is the white noise of twice the variances (the blocks are linear in
    Σ_τ and Σ_q̈); a model with a noise model that a file cannot hold refuses to be saved."""
    model, data, prior = _prior_of(two_link_model)

    class _Scaled(lgp.posterior.AbstractNoise):
        base: ConstantNoise
        tau: jax.Array
        ddq: jax.Array

        def blocks(self, kernel, mean, q, dq, ddq):
            return 2.0 * self.base.blocks(kernel, mean, q, dq, ddq)

        def torque(self, mean, q, dq, ddq):
            return 2.0 * self.base.torque(mean, q, dq, ddq)

    scaled = _Scaled(base=prior.noise, tau=prior.noise.tau, ddq=prior.noise.ddq)
    other = dataclasses.replace(prior, noise=scaled)
    assert float(other.log_marginal_likelihood(data)) != pytest.approx(float(prior.log_marginal_likelihood(data)))
    got = other.condition(data)
    want = dataclasses.replace(prior, noise=ConstantNoise(2 * prior.noise.tau, 2 * prior.noise.ddq)).condition(data)
    assert got.noise is scaled
    x = query_states
    assert_same_posterior(got.torque(*x), want.torque(*x), want, prior_cov=prior_torque_cov(want, *x))
    assert_same_posterior(got.predictive_torque(*x), want.predictive_torque(*x), want, prior_cov=prior_torque_cov(want, *x))
    with pytest.raises(lgp.errors.ModelFileError, match="cannot be saved"):
        got.save(tmp_path / "scaled.npz")
    assert not (tmp_path / "scaled.npz").exists()


def test_fit_sparse_takes_the_prior_and_the_model_form_is_deprecated(query_states):
    rng = np.random.default_rng(0)
    data = two_link_data(rng, 12, sigma_tau=0.05, sigma_ddq=0.01)
    exact = lgp.fit(*data, noise_tau=0.05**2, noise_ddq=0.01**2, hyperparameters=TWO_LINK_HP, optimize=False)
    new = lgp.fit_sparse(*data, inducing=6, prior=LagrangianPrior.of(exact))
    with pytest.warns(DeprecationWarning, match="LagrangianPrior.of"):
        old = lgp.fit_sparse(*data, inducing=6, hyperparameters=exact)
    np.testing.assert_array_equal(np.asarray(new.alpha), np.asarray(old.alpha))
    assert new.info["method"] == "sparse" and "objective" not in new.info  # a given prior is not re-optimised
    np.testing.assert_array_equal(np.asarray(new.noise_tau), np.asarray(exact.noise_tau))
    # the prior holds the kernel, the noise and the jitter: the arguments that would set them are refused
    for bad in (dict(noise_tau=0.3), dict(jitter=1e-6), dict(kernel=exact.cfg), dict(friction="full"),
                dict(hyperparameters=TWO_LINK_HP)):
        with pytest.raises(OptionError, match="would be ignored"):
            lgp.fit_sparse(*data, inducing=6, prior=LagrangianPrior.of(exact), **bad)
    with pytest.raises(lgp.errors.DataError, match="joints"):
        lgp.fit_sparse(*(a[:, :1] for a in data), inducing=6, prior=LagrangianPrior.of(exact))


def test_fit_refuses_kernel_options_beside_a_whole_kernel():
    rng = np.random.default_rng(1)
    data = two_link_data(rng, 6, sigma_tau=0.05)
    cfg = K.KernelConfig(n_dof=2, friction="none")
    m = lgp.fit(*data, kernel=cfg, hyperparameters={k: v for k, v in TWO_LINK_HP.items() if not k.startswith("visc")},
                optimize=False)
    assert m.cfg == cfg
    for bad in (dict(friction="full"), dict(coulomb=True), dict(periodic_joints=(0,)), dict(gravity=False)):
        with pytest.raises(OptionError, match="would be ignored"):
            lgp.fit(*data, kernel=cfg, optimize=False, **bad)
