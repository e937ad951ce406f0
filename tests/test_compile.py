# SPDX-License-Identifier: MIT
"""jit_with_options: filter_jit semantics with per-function XLA compiler options, and the
fallback to XLA's defaults when this jaxlib does not know an option."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lagrangian_gp import fitting
from lagrangian_gp._compile import FAST_COMPILE_CPU, jit_with_options


def _f(x, scale, name, tree):
    out = scale * jnp.sin(x) + tree["b"] @ tree["b"]
    return out if name == "plain" else -out


def test_equals_filter_jit_and_keys_on_the_static_arguments():
    x = jnp.linspace(0.0, 1.0, 5)
    tree = {"b": np.arange(3.0)}
    fast = jit_with_options(_f, FAST_COMPILE_CPU)
    for scale, name in ((2.0, "plain"), (3.0, "plain"), (2.0, "negated")):
        want = eqx.filter_jit(_f)(x, scale, name, tree)
        np.testing.assert_allclose(fast(x, scale, name, tree), want, rtol=1e-15, atol=0)
    # a Python scalar is static (as in filter_jit): another value is another program, not a stale one
    assert float(fast(x, 5.0, "plain", tree)[0]) == 5.0  # 5 sin(0) + b·b


def test_an_unknown_option_falls_back_to_the_defaults():
    g = jit_with_options(lambda x: 2.0 * x, {"xla_cpu_option_that_does_not_exist": True})
    np.testing.assert_array_equal(g(jnp.ones(3)), 2.0 * np.ones(3))
    np.testing.assert_array_equal(g(jnp.arange(3.0)), 2.0 * np.arange(3.0))  # and stays there
    assert not g.options_in_use()


def test_other_errors_are_not_swallowed():
    g = jit_with_options(lambda x: x @ x, FAST_COMPILE_CPU)
    with pytest.raises(TypeError):
        g(jnp.ones((2, 3)))


def test_the_exact_fit_objective_equals_xla_default_code_generation():
    """The fit's value-and-gradient compiled with FAST_COMPILE_CPU (used up to
    FAST_COMPILE_MAX_OBSERVATIONS training observations) against the same function compiled
    with XLA's default code generation."""
    from lagrangian_gp import kernels as K
    from lagrangian_gp.optimize import pack

    cfg = K.KernelConfig(n_dof=2)
    rng = np.random.default_rng(3)
    X = tuple(jnp.asarray(rng.uniform(-1, 1, (3, 2))) for _ in range(3))
    tau = jnp.asarray(rng.normal(size=(3, 2)))
    specs = K.param_specs(cfg)
    u = pack({s.name: jnp.full(s.shape, s.init) for s in specs}, specs)
    args = (u, cfg, specs, "mll", None, X, tau, 0.05 * jnp.eye(2), 0.01 * jnp.eye(2), jnp.asarray(1e-8), None)
    vg = fitting._KeepFactor(args[1:])
    assert vg.value_and_grad is fitting._exact_value_and_grad_fast_compile  # 6 observations
    (v, (L, a, ratio)), g = vg.value_and_grad(*args)
    # the reference: XLA's default code generation, whatever XLA_FLAGS the suite runs with
    default_codegen = jit_with_options(fitting._vg, {"xla_cpu_use_fusion_emitters": True})
    (v0, (L0, a0, _)), g0 = default_codegen(*args)
    assert default_codegen.options_in_use()
    assert np.isfinite(float(v)) and float(ratio) > 0
    if tuple(int(p) for p in jax.__version__.split(".")[:2]) >= (0, 10):  # the JAX it was measured on
        assert vg.value_and_grad.options_in_use(), "this XLA rejected FAST_COMPILE_CPU: the fit compiles with its defaults"
    np.testing.assert_allclose(v, v0, rtol=1e-12)
    np.testing.assert_allclose(g, g0, rtol=1e-9, atol=1e-12 * float(np.abs(g0).max()))
    np.testing.assert_allclose(a, a0, rtol=1e-9, atol=1e-12 * float(np.abs(a0).max()))
    # above the limit (7 joints x 200 samples) the fit keeps XLA's defaults: its evaluations dominate
    big = (jnp.zeros((200, 7)),) * 3
    assert fitting._KeepFactor((cfg, specs, "mll", None, big)).value_and_grad is fitting._exact_value_and_grad
