# SPDX-License-Identifier: MIT
"""Property suite over the kernel configurations: jit = eager, vmap = loop, the model as a
pytree through jit, and the objectives' gradients against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from tolerances import assert_same_posterior, prior_torque_cov

from lagrangian_gp import kernels as K
from lagrangian_gp.fitting import objective
from lagrangian_gp.optimize import pack
from lagrangian_gp.posterior import condition

CONFIGS = {
    "default": K.KernelConfig(n_dof=2),
    "full-friction-coulomb-ard": K.KernelConfig(n_dof=2, friction="full", coulomb=True, kinetic_ard=True),
    "elastic-periodic-3dof": K.KernelConfig(n_dof=3, elastic=True, periodic_joints=(1,)),
}


def _problem(cfg, D=5, seed=0):
    rng = np.random.default_rng(seed)
    n = cfg.n_dof
    X = tuple(jnp.asarray(rng.uniform(-1, 1, (D, n))) for _ in range(3))
    tau = jnp.asarray(rng.normal(size=(D, n)))
    specs = K.param_specs(cfg)
    hp = {s.name: jnp.asarray(rng.uniform(0.8, 1.2, s.shape) * s.init) for s in specs}
    return X, tau, specs, hp


@pytest.mark.parametrize("name", list(CONFIGS))
def test_jit_equals_eager_and_vmap_equals_loop(name):
    cfg = CONFIGS[name]
    X, _, _, hp = _problem(cfg)
    xa = tuple(a[0] for a in X)
    batched = K.torque_cross_block(hp, cfg, xa, X)  # eager, batch
    jitted = jax.jit(lambda hp, xa, X: K.torque_cross_block(hp, cfg, xa, X))(hp, xa, X)
    loop = np.stack([np.asarray(K.torque_cross_block(hp, cfg, xa, tuple(a[d] for a in X))) for d in range(X[0].shape[0])])
    scale = float(np.abs(loop).max())
    np.testing.assert_allclose(batched, loop, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(jitted, loop, rtol=0, atol=1e-13 * scale)
    # the covariance functional of one pair agrees with the closed form both ways round
    xb = tuple(a[1] for a in X)
    ab = K.cross_covariance(hp, cfg, K.torque_functional(*xa), K.torque_functional(*xb))
    ba = K.cross_covariance(hp, cfg, K.torque_functional(*xb), K.torque_functional(*xa))
    np.testing.assert_allclose(ab, np.asarray(ba).T, rtol=0, atol=1e-12 * max(1.0, float(np.abs(ab).max())))


@pytest.mark.parametrize("name", list(CONFIGS))
def test_posterior_is_a_pytree_through_jit(name):
    cfg = CONFIGS[name]
    X, tau, _, hp = _problem(cfg)
    n = cfg.n_dof
    model = condition(hp, cfg, X, tau, noise_tau=0.01 * jnp.eye(n), noise_ddq=0.01 * jnp.eye(n), jitter=1e-8)
    leaves, treedef = jax.tree.flatten(model)
    rebuilt = jax.tree.unflatten(treedef, leaves)
    x = tuple(a[2] for a in X)
    eager = model.torque_at(*x)
    through = jax.jit(lambda m, x: m.torque_at(*x))(rebuilt, x)
    assert_same_posterior(through, eager, model, prior_cov=prior_torque_cov(model, *x))


@pytest.mark.parametrize("method", ["mll", "lsq"])
def test_objective_gradient_matches_finite_differences(method):
    """jax.test_util.check_grads on the fit objective in the unconstrained parameters."""
    cfg = CONFIGS["default"]
    X, tau, specs, hp = _problem(cfg, D=4, seed=1)
    val = _problem(cfg, D=3, seed=2)
    validation = (*val[0], val[1]) if method == "lsq" else None
    n = cfg.n_dof
    u0 = pack(hp, specs)

    @jax.jit  # one compile for every evaluation check_grads makes (eager: about 4x slower)
    def f(u):
        return objective(u, cfg, specs, method, None, X, tau, 0.05 * jnp.eye(n), 0.01 * jnp.eye(n), 1e-8, validation)

    check_grads(f, (u0,), order=1, modes=["rev"], atol=1e-5, rtol=1e-5, eps=1e-5)
