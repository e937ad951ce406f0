# SPDX-License-Identifier: MIT
"""Operator kernels: hand-derived references, PSD Gram matrices, composition, parametrisation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lagrangian_gp import kernels as K
from lagrangian_gp import mechanics
from lagrangian_gp.posterior.exact import cross_gram
from lagrangian_gp.robots import TwoLinkArm

RNG = np.random.default_rng(3)


def _x(n=2):
    return tuple(jnp.asarray(RNG.uniform(-1.5, 1.5, n)) for _ in range(3))


def test_double_operator_on_degenerate_kernel_gives_hand_derived_torques():
    """For k(u, v) = L(u) L(v), 𝓛_x 𝓛_x' k = τ(x) τ(x')ᵀ with τ the textbook EL torque."""
    r = TwoLinkArm()

    def lagrangian(q, dq):
        return r.kinetic_energy(q, dq) - r.potential_energy(q)

    def k(q, dq, q2, dq2):
        return lagrangian(q, dq) * lagrangian(q2, dq2)

    x1, x2 = _x(), _x()

    @jax.jit
    def both(x1, x2):
        A = lambda f: mechanics.euler_lagrange(f)(*x1)  # noqa: E731
        B = lambda f: mechanics.euler_lagrange(f)(*x2)  # noqa: E731
        return K.apply_operators(A, B, k)

    t1 = r.torque_closed_form(*x1) - r.friction(x1[1])
    t2 = r.torque_closed_form(*x2) - r.friction(x2[1])
    np.testing.assert_allclose(both(x1, x2), jnp.outer(t1, t2), rtol=1e-10, atol=1e-10)


def test_mass_functional_covariance_matches_quadratic_form_derivation():
    """cov(M_ij(q), M_kl(q')) = k_SE(q, q') · ½ S_ij (δ_ik δ_jl + δ_il δ_jk) for kernel (12)."""
    n = 3
    cfg = K.KernelConfig(n_dof=n, gravity=False, friction="none")
    hp = {
        "kin_chol": jnp.asarray(RNG.uniform(0.2, 1.5, n * (n + 1) // 2)),
        "kin_ls": jnp.asarray([0.8]),
    }
    q1, q2 = jnp.asarray(RNG.normal(size=n)), jnp.asarray(RNG.normal(size=n))
    got = jax.jit(lambda a, b: K.cross_covariance(hp, cfg, K.mass_functional(a), K.mass_functional(b)))(q1, q2)
    L = np.asarray(K.tril_from_vector(hp["kin_chol"], n))
    S = L @ L.T
    kse = np.exp(-0.5 * np.sum(((q1 - q2) / 0.8) ** 2))
    d = np.eye(n)
    want = kse * 0.5 * np.einsum("ij,ik,jl->ijkl", S, d, d) + kse * 0.5 * np.einsum("ij,il,jk->ijkl", S, d, d)
    np.testing.assert_allclose(got, want.reshape(n * n, n * n), rtol=1e-10, atol=1e-12)


def test_kinetic_prior_is_exactly_quadratic_in_velocity():
    cfg = K.KernelConfig(n_dof=2, gravity=False, friction="none")
    hp = {"kin_chol": jnp.ones(3), "kin_ls": jnp.asarray([1.0])}
    k = K.kinetic_kernel(hp, cfg)
    q, dq, q2, dq2 = (jnp.asarray(RNG.normal(size=2)) for _ in range(4))
    np.testing.assert_allclose(k(q, 2.5 * dq, q2, dq2), 2.5**2 * k(q, dq, q2, dq2), rtol=1e-12)
    np.testing.assert_allclose(k(q, dq, q2, dq2), k(q2, dq2, q, dq), rtol=1e-12)


CONFIGS = {
    "default": K.KernelConfig(n_dof=2),
    "full-friction-coulomb": K.KernelConfig(n_dof=2, friction="full", coulomb=True),
    "diag-coulomb-elastic-ard": K.KernelConfig(n_dof=2, coulomb=True, elastic=True, kinetic_ard=True),
    "periodic-no-constraints": K.KernelConfig(n_dof=3, periodic_joints=(1,), gravity_constraints=False),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_gram_is_symmetric_psd(name):
    cfg = CONFIGS[name]
    n = cfg.n_dof
    hp = {s.name: jnp.full(s.shape, s.init) for s in K.param_specs(cfg)}
    X = tuple(jnp.asarray(RNG.uniform(-1, 1, (6, n))) for _ in range(3))
    G = np.asarray(jax.jit(lambda hp, X: cross_gram(hp, cfg, X, X))(hp, X))  # not symmetrised by the code
    assert G.shape == (6 * n, 6 * n)
    np.testing.assert_allclose(G, G.T, atol=1e-11 * np.abs(G).max())
    ev = np.linalg.eigvalsh(0.5 * (G + G.T))
    assert ev.min() >= -1e-9 * ev.max(), f"Gram matrix not PSD: min eigenvalue {ev.min()}"


CLOSED_FORM_CONFIGS = dict(CONFIGS, **{
    "7dof-ard": K.KernelConfig(n_dof=7, kinetic_ard=True),
    "no-gravity-no-friction": K.KernelConfig(n_dof=3, gravity=False, friction="none"),
})


@pytest.mark.parametrize("name", list(CLOSED_FORM_CONFIGS))
def test_closed_form_torque_block_equals_autodiff(name):
    """torque_cross_block (closed form, the hot path) is the autodiff definition to rounding,
    for one pair, a pair at the same state and a batch of data; kinetic_data_mass is the
    dq-Hessian of the contracted autodiff kernel."""
    cfg = CLOSED_FORM_CONFIGS[name]
    n = cfg.n_dof
    hp = {s.name: jnp.asarray(RNG.uniform(0.5, 1.5, s.shape)) for s in K.param_specs(cfg)}

    @jax.jit  # eager autodiff of fourth derivatives dispatches thousands of ops
    def ref(xa, xb):
        return K.cross_covariance(hp, cfg, K.torque_functional(*xa), K.torque_functional(*xb))

    xa, xb = _x(n), _x(n)
    for a, b in ((xa, xb), (xa, xa)):
        want = ref(a, b)
        np.testing.assert_allclose(K.torque_cross_block(hp, cfg, a, b), want, atol=1e-13 * np.abs(want).max())
    Xb = tuple(jnp.asarray(RNG.uniform(-1.5, 1.5, (5, n))) for _ in range(3))
    want = jax.jit(jax.vmap(lambda *x: ref(xa, x)))(*Xb)
    np.testing.assert_allclose(K.torque_cross_block(hp, cfg, xa, Xb), want, atol=1e-13 * np.abs(want).max())
    # the static (non-inertial) part is the torque block of the potential/friction/additive latents
    static = K.Functional(T=None, V=lambda f: jax.jacfwd(f)(xa[0]), F=xa[1], E=(xa[0], xa[1]), size=n)
    want = jax.jit(lambda xb: K.cross_covariance(hp, cfg, static, K.torque_functional(*xb)))(xb)
    np.testing.assert_allclose(K.static_torque_block(hp, cfg, xa[:2], xb[:2]), want, atol=1e-13 * max(1.0, np.abs(want).max()))
    # posterior-mean mass matrix from data-side weights
    A = jnp.asarray(RNG.normal(size=(5, n)))

    def T_hat(dq):
        FT = K.Functional(T=lambda f: f(xa[0], dq)[..., None], V=None, F=None, E=None, size=1)
        return jnp.sum(jax.vmap(lambda *x, a: K.cross_covariance(hp, cfg, FT, K.torque_functional(*x))[0] @ a)(*Xb, a=A))

    want = jax.jit(jax.hessian(T_hat))(xa[1])
    np.testing.assert_allclose(K.kinetic_data_mass(hp, cfg, xa[0], Xb, A), want, atol=1e-13 * np.abs(want).max())
    # its momentum terms (M, ∇_q T, Ṁ q̇) are the derivatives of T = ½ q̇ᵀ M(q) q̇
    def T_mass(q, dq):
        return 0.5 * dq @ K.kinetic_data_mass(hp, cfg, q, Xb, A) @ dq

    (dT_dq, _), (_, Mdot_dq) = jax.jit(lambda q, dq: jax.jvp(jax.grad(T_mass, argnums=(0, 1)), (q, dq), (dq, jnp.zeros_like(dq))))(xa[0], xa[1])
    Mdot = jax.jit(jax.jacfwd(lambda q: K.kinetic_data_mass(hp, cfg, q, Xb, A)))(xa[0]) @ xa[1]  # dM/dt along q̇
    for got, ref_ in zip(K.kinetic_data_momentum(hp, cfg, xa[0], xa[1], Xb, A),
                         (K.kinetic_data_mass(hp, cfg, xa[0], Xb, A), dT_dq, Mdot @ xa[1])):
        np.testing.assert_allclose(got, ref_, atol=1e-13 * max(1.0, np.abs(ref_).max()))
    np.testing.assert_allclose(Mdot_dq, Mdot @ xa[1], atol=1e-12 * max(1.0, np.abs(Mdot_dq).max()))
    # the non-inertial blocks contracted with data-side weights
    want = jnp.einsum("dik,dk->i", K.static_torque_block(hp, cfg, xa[:2], Xb[:2]), A)
    np.testing.assert_allclose(K.static_torque_weighted(hp, cfg, xa[:2], Xb[:2], A), want, atol=1e-13 * max(1.0, np.abs(want).max()))
    # the cross-covariance contracted with data-side weights is the blocks' contraction
    want = jnp.einsum("dik,dk->i", K.torque_cross_block(hp, cfg, xa, Xb), A)
    np.testing.assert_allclose(K.torque_cross_weighted(hp, cfg, xa, Xb, A), want, atol=1e-13 * np.abs(want).max())
    # closed_forms=False evaluates the same functions by autodiff
    auto = dataclasses.replace(cfg, closed_forms=False)
    Z = jnp.asarray(RNG.normal(size=(n, n)))
    Z = Z @ Z.T  # an acceleration-noise covariance
    for f, args in ((K.torque_cross_block, (xa, Xb)), (K.static_torque_block, (xa[:2], Xb[:2])),
                    (K.potential_torque_block, (xa[0], Xb[0])), (K.kinetic_energy_cross, (xa, Xb[0], Xb[1])),
                    (K.kinetic_data_mass, (xa[0], Xb, A)), (K.kinetic_data_momentum, (xa[0], xa[1], Xb, A)),
                    (K.static_torque_weighted, (xa[:2], Xb[:2], A)),
                    (K.kinetic_mass_moment, (Xb[0], Z)),
                    (K.kinetic_mass_moment, (xa[0], Z)), (K.torque_cross_weighted, (xa, Xb, A))):
        want = jax.jit(lambda *a, f=f: f(hp, auto, *a))(*args)
        for got, ref_ in zip(jax.tree.leaves(f(hp, cfg, *args)), jax.tree.leaves(want)):
            np.testing.assert_allclose(got, ref_, atol=1e-13 * max(1.0, np.abs(ref_).max()), err_msg=f.__name__)


def test_additive_periodic_gp_acts_on_its_joint_only():
    cfg = K.KernelConfig(n_dof=3, periodic_joints=(1,), gravity=False, friction="none")
    hp = {s.name: jnp.full(s.shape, s.init) for s in K.param_specs(cfg)}
    base = K.KernelConfig(n_dof=3, gravity=False, friction="none")
    x1, x2 = _x(3), _x(3)
    f = lambda c, h: jax.jit(lambda a, b: K.cross_covariance(h, c, K.torque_functional(*a), K.torque_functional(*b)))  # noqa: E731
    hb = {k: v for k, v in hp.items() if not k.startswith("per_")}
    diff = np.asarray(f(cfg, hp)(x1, x2) - f(base, hb)(x1, x2))
    mask = np.zeros((3, 3), bool)
    mask[1, 1] = True
    assert abs(diff[1, 1]) > 1e-6
    np.testing.assert_allclose(diff[~mask], 0.0, atol=1e-14)
    # periodicity in q_j with the period hyperparameter (2π by default)
    x3 = (x2[0].at[1].add(2 * np.pi), x2[1], x2[2])
    Ke = K.additive_kernel(hp, cfg)
    np.testing.assert_allclose(Ke(x1[0], x1[1], x2[0], x2[1]), Ke(x1[0], x1[1], x3[0], x3[1]), atol=1e-12)


def test_param_spec_roundtrip_and_bounds():
    for spec in K.param_specs(K.KernelConfig(n_dof=2, coulomb=True, elastic=True, periodic_joints=(0,))):
        v = np.full(spec.shape, spec.init)
        u = spec.to_unconstrained(v)
        np.testing.assert_allclose(spec.to_constrained(u), v, rtol=1e-7, atol=1e-9)
        big = spec.to_constrained(jnp.full(spec.shape, 60.0))
        small = spec.to_constrained(jnp.full(spec.shape, -60.0))
        assert np.all(big <= spec.hi * (1 + 1e-12)) and np.all(small >= spec.lo * (1 - 1e-12))


def test_kernel_config_rejects_bad_options():
    with pytest.raises(ValueError, match="friction"):
        K.KernelConfig(n_dof=2, friction="viscous")
    with pytest.raises(ValueError, match="periodic_joints"):
        K.KernelConfig(n_dof=2, periodic_joints=(2,))
    with pytest.raises(ValueError, match="coulomb"):
        K.KernelConfig(n_dof=2, friction="none", coulomb=True)
