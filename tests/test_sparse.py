# SPDX-License-Identifier: MIT
"""The sparse L-GP: converges to the exact posterior as the inducing inputs approach the data,
keeps the L-GP's structure (M̂ symmetric PD, Ṁ̂ − 2Ĉ skew), its objective's gradient agrees
with finite differences, it saves/loads, runs the observers unchanged and refuses bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import N_BATCH, TWO_LINK_HP, two_link_data

import lagrangian_gp as lgp
from lagrangian_gp import fitting
from lagrangian_gp.optimize import pack
from lagrangian_gp.posterior import sparse as S
from lagrangian_gp.kernels import param_specs
from lagrangian_gp.observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver


@pytest.fixture(scope="module")
def sparse_model():
    """A sparse L-GP on 400 noisy two-link samples, 8 inducing inputs per block."""
    rng = np.random.default_rng(5)
    data = two_link_data(rng, 400, sigma_tau=0.05, sigma_ddq=0.01)
    model = lgp.fit_sparse(*data, inducing=8, hyperparameters=TWO_LINK_HP, optimize=False,
                           noise_tau=0.05**2, noise_ddq=0.01**2)
    return model, data


def _near_data_inducing(q, dq, M, seed=2):
    """M inducing inputs: the data states first, then copies jittered around them."""
    rng = np.random.default_rng(seed)
    k = -(-M // len(q))
    near = np.arange(len(q) * k)[:, None] >= len(q)  # the first copy is the data itself
    qq = (np.concatenate([q] * k) + 0.05 * rng.standard_normal((len(q) * k, 2)) * near)[:M]
    dd = (np.concatenate([dq] * k) + 0.5 * rng.standard_normal((len(q) * k, 2)) * near)[:M]
    return {"kinetic": np.concatenate([qq, dd], 1), "potential": qq, "friction": dd}


@pytest.mark.parametrize("approximation", ["vfe", "fitc"])
def test_converges_to_the_exact_posterior(query_states, approximation):
    rng = np.random.default_rng(0)
    data = two_link_data(rng, 16, sigma_tau=0.05, sigma_ddq=0.01)
    exact = lgp.fit(*data, noise_tau=0.05**2, noise_ddq=0.01**2, hyperparameters=TWO_LINK_HP, optimize=False)
    g_ex = exact.torque(*query_states)
    mu, cov = np.asarray(g_ex.mean), np.asarray(g_ex.cov)
    errs = []
    for M in (16, 64):
        sp = lgp.fit_sparse(*data, inducing=_near_data_inducing(data[0], data[1], M), prior=lgp.LagrangianPrior.of(exact),
                            approximation=approximation)
        g = sp.torque(*query_states)
        errs.append((np.abs(np.asarray(g.mean) - mu).max() / np.abs(mu).max(),
                     np.abs(np.asarray(g.cov) - cov).max() / np.abs(cov).max()))
    (m16, c16), (m64, c64) = errs
    # measured (VFE): mean 1.3e-2 -> 5e-5, covariance 6e-2 -> 3e-4 of their largest entries
    assert m64 < 0.05 * m16 and c64 < 0.05 * c16
    assert m64 < 1e-3 and c64 < 5e-3


def test_mass_matrix_symmetric_pd_and_skew_identity(sparse_model, query_states):
    model, _ = sparse_model
    q, dq, _ = query_states
    raw = np.asarray(jax.vmap(model._mass_matrix_gp)(jnp.asarray(q)))  # the Hessian, before mirroring
    np.testing.assert_allclose(raw, np.swapaxes(raw, 1, 2), rtol=0, atol=1e-12 * np.abs(raw).max())
    M = np.asarray(model.mass_matrix(q))
    assert np.linalg.eigvalsh(M).min() > 0.05
    h = 1e-5
    dM = (np.asarray(model.mass_matrix(q + h * dq)) - np.asarray(model.mass_matrix(q - h * dq))) / (2 * h)
    N = dM - 2 * np.asarray(model.coriolis_matrix(q, dq))
    assert np.max(np.abs(N + np.swapaxes(N, 1, 2))) < 1e-6 * max(1.0, np.max(np.abs(N)))


def test_learns_the_arm_and_splits_the_torque(sparse_model, robot, query_states):
    model, _ = sparse_model
    q, dq, ddq = query_states
    tau = np.asarray(jax.vmap(robot.torque)(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq)))
    g = model.torque(q, dq, ddq)
    assert np.sqrt(np.mean((np.asarray(g.mean) - tau) ** 2)) < 0.1 * np.sqrt(np.mean(tau**2))
    split = (np.einsum("bij,bj->bi", np.asarray(model.mass_matrix(q)), ddq)
             + np.einsum("bij,bj->bi", np.asarray(model.coriolis_matrix(q, dq)), dq)
             + np.asarray(model.gravity(q)) + np.asarray(model.friction(dq)))
    np.testing.assert_allclose(split, np.asarray(g.mean), atol=1e-8)
    assert np.linalg.eigvalsh(np.asarray(g.cov)).min() > -1e-9  # Σ_τ(x) is a covariance
    assert model.n_inducing == 8 + 2 * 8 + 2 * 4 + 3  # kinetic, potential, friction, virtual


@pytest.fixture(scope="module")
def small_problem():
    """60 two-link samples; the objective runs on 40 of them (the shapes fit_sparse uses)."""
    data = two_link_data(np.random.default_rng(6), 60, sigma_tau=0.05, sigma_ddq=0.01)
    cfg = lgp.KernelConfig(n_dof=2)
    specs = tuple(param_specs(cfg))
    hp0 = {s.name: jnp.full(s.shape, s.init, dtype=jnp.float64) for s in specs}
    Z = {k: jnp.asarray(v) for k, v in S.select_inducing(hp0, cfg, data[0], data[1], S.InducingSizes.from_total(6)).items()}
    sub = np.unique(np.linspace(0, 59, 40).round().astype(int))
    X = tuple(jnp.asarray(a[sub]) for a in data[:3])
    noise = (0.05**2 * jnp.eye(2), 0.01**2 * jnp.eye(2))
    return data, cfg, specs, hp0, Z, X, jnp.asarray(data[3][sub]), noise


# jitter 1e-4 (the virtual observations' noise): at the default 1e-8 the objective's round-off
# (~1e-9 relative) swamps central differences; the gradient is the same code either way
JITTER = 1e-4


@pytest.mark.parametrize("approximation", ["vfe", "fitc"])
def test_objective_gradient_matches_finite_differences(small_problem, approximation):
    _, cfg, specs, hp0, Z, X, tau, noise = small_problem
    hp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in TWO_LINK_HP.items()}
    u = np.asarray(pack(hp, specs))
    args = (cfg, specs, None, Z, X, tau, *noise, JITTER, approximation, S.CHUNK)
    f = lambda v: fitting._sparse_value_and_grad(jnp.asarray(v), *args)  # noqa: E731  (the optimiser's compiled value and gradient)
    g = np.asarray(f(u)[1])
    for d in np.random.default_rng(4).standard_normal((3, u.size)):
        d = d / np.linalg.norm(d)
        h = 1e-4
        fd = (float(f(u + h * d)[0]) - float(f(u - h * d)[0])) / (2 * h)
        assert abs(g @ d - fd) < 1e-6 * max(1.0, abs(fd)), (g @ d, fd)


def test_optimising_the_sparse_objective_lowers_it(small_problem):
    data, cfg, specs, hp0, Z, X, tau, noise = small_problem
    m = lgp.fit_sparse(*data, inducing=6, noise_tau=0.05**2, noise_ddq=0.01**2, max_iter=8, objective_samples=40, jitter=JITTER)
    info = m.info
    assert info["n_iter"] >= 1 and info["objective_samples"] == 40
    start = float(S.sparse_objective(hp0, cfg, None, Z, X, tau, *noise, JITTER))
    assert info["objective"] < start


def test_save_load_roundtrip_and_observer(sparse_model, query_states, tmp_path):
    model, _ = sparse_model
    path = tmp_path / "sparse.npz"
    model.save(path)
    back = lgp.load(path)
    assert isinstance(back, S.SparseLagrangianGP) and back.approximation == model.approximation
    a, b = model.torque(*query_states), back.torque(*query_states)
    np.testing.assert_array_equal(np.asarray(a.mean), np.asarray(b.mean))
    np.testing.assert_array_equal(np.asarray(a.cov), np.asarray(b.cov))
    # the adaptive PD observer runs on the sparse model through the same interface
    t = np.arange(400) / 1000.0
    q = 0.3 * np.sin(2 * t)[:, None] * np.ones((1, 2))
    dq = 0.6 * np.cos(2 * t)[:, None] * np.ones((1, 2))
    ddq = -1.2 * np.sin(2 * t)[:, None] * np.ones((1, 2))
    ext = np.array([1.0, -0.5])
    tau = np.asarray(model.torque(q, dq, ddq).mean) - ext  # τ_m = model torque - τ_ext
    for obs in (MomentumObserver(back, CovarianceAdaptiveGain()), PDMomentumObserver(back, CovarianceAdaptiveGain())):
        out = obs.run(t, q, dq, tau)
        r = np.asarray(out.r)
        assert np.all(np.isfinite(r)) and np.all(np.asarray(out.valid))
    # the MO's adaptive gain K >= K1 = 20/s: after 0.4 s the residual is within e^-8 of τ_ext
    # (the PD-MO's slowest pole is ~1-2/s, docs/theory.md "Observers", so only the MO is checked here)
    out = MomentumObserver(back, CovarianceAdaptiveGain()).run(t, q, dq, tau)
    np.testing.assert_allclose(np.asarray(out.r)[-1], ext, atol=0.01)


def test_one_state_eager_traced_and_streamed_equal_the_batched_query(sparse_model, query_states):
    """The inducing variables have one order however the model is evaluated: at one state
    eagerly, inside jit with the model as an argument (the batched queries), and with the model
    closed over as constants (a jitted streaming step, an exported step). (Dict iteration
    order once differed from JAX's sorted flattening order: the eager and streamed paths then
    mixed up the blocks' columns.)"""
    model, _ = sparse_model
    q, dq, ddq = (np.asarray(a)[:3] for a in query_states)
    batched = model.torque(q, dq, ddq)
    for i in range(3):
        one = model.torque_at(jnp.asarray(q[i]), jnp.asarray(dq[i]), jnp.asarray(ddq[i]))
        np.testing.assert_allclose(np.asarray(one.mean), np.asarray(batched.mean)[i], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(one.cov), np.asarray(batched.cov)[i], rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(np.asarray(model.mass_matrix_at(jnp.asarray(q[i]))), np.asarray(model.mass_matrix(q[i:i + 1]))[0],
                                   rtol=1e-9, atol=1e-12)
    t = np.arange(200) / 1000.0
    qs, dqs = 0.3 * np.sin(2 * t)[:, None] * np.ones((1, 2)), 0.6 * np.cos(2 * t)[:, None] * np.ones((1, 2))
    tau = np.asarray(model.torque_mean(qs, dqs, -1.2 * np.sin(2 * t)[:, None] * np.ones((1, 2)))) + 0.3
    obs = PDMomentumObserver(model, CovarianceAdaptiveGain())
    ref = np.asarray(obs.run(t, qs, dqs, tau).r)
    step = jax.jit(lambda st, *a: obs.step(st, *a))  # the model closed over: constants of the program
    st, rs = obs.init(t[0], qs[0], dqs[0]), [np.zeros(2)]
    for k in range(1, len(t)):
        st, out = step(st, t[k], qs[k], dqs[k], tau[k])
        rs.append(np.asarray(out.r))
    np.testing.assert_allclose(np.asarray(rs), ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


class TestBadInput:
    def test_inducing_shapes_and_blocks(self, sparse_model):
        model, data = sparse_model
        with pytest.raises(ValueError, match=r"block 'kinetic' must have shape \(M, 4\)"):
            lgp.fit_sparse(*data, inducing={"kinetic": np.zeros((3, 2))}, prior=lgp.LagrangianPrior.of(model))
        with pytest.raises(ValueError, match="not part of this kernel"):
            lgp.fit_sparse(*data, inducing={"additive": np.zeros((3, 4))}, prior=lgp.LagrangianPrior.of(model))
        with pytest.raises(ValueError, match="NaN"):
            lgp.fit_sparse(*data, inducing={"potential": np.full((3, 2), np.nan)}, prior=lgp.LagrangianPrior.of(model))
        with pytest.raises(ValueError, match=">= 1"):
            lgp.fit_sparse(*data, inducing=0, prior=lgp.LagrangianPrior.of(model))
        with pytest.raises(ValueError, match="approximation"):
            lgp.fit_sparse(*data, approximation="dtc", prior=lgp.LagrangianPrior.of(model))

    def test_exact_only_bounds_refuse(self, sparse_model):
        from lagrangian_gp import bounds

        with pytest.raises(ValueError, match="SparseLagrangianGP"):
            bounds.inverse_gram_fro(sparse_model[0])

    def test_query_shapes(self, sparse_model):
        with pytest.raises(ValueError):
            sparse_model[0].torque(np.zeros((N_BATCH, 3)), np.zeros((N_BATCH, 3)), np.zeros((N_BATCH, 3)))


@pytest.mark.parametrize("kw", [dict(n_dof=2), dict(n_dof=3, periodic_joints=(1,), kinetic_ard=True),
                                dict(n_dof=2, elastic=True, friction="full", coulomb=True)])
def test_closed_form_inducing_torque_cross_equals_autodiff(kw):
    """The hot path cov(τ(x), u) (closed-form blocks) is the autodiff definition to rounding."""
    cfg = lgp.KernelConfig(**kw)
    n = cfg.n_dof
    rng = np.random.default_rng(8)
    hp = {s.name: jnp.asarray(rng.uniform(0.5, 1.5, s.shape)) for s in param_specs(cfg)}
    q, dq = rng.uniform(-1, 1, (30, n)), rng.uniform(-1, 1, (30, n))
    Z = {k: jnp.asarray(v) for k, v in S.select_inducing(hp, cfg, q, dq, S.InducingSizes.from_total(4)).items()}
    x = tuple(jnp.asarray(rng.uniform(-1, 1, n)) for _ in range(3))
    want = jax.jit(lambda x: S.inducing_cross(hp, cfg, lgp.kernels.torque_functional(*x), Z))(x)
    got = S.inducing_torque_cross(hp, cfg, x, Z)
    assert got.shape == want.shape == (n, S.n_inducing_variables(cfg, Z))
    np.testing.assert_allclose(got, want, atol=1e-13 * np.abs(want).max())


def test_inducing_sizes_parse():
    """``M`` or ``K,P,F,A`` (the CLI's --sparse): from_total, explicit sizes, clear refusals."""
    assert S.InducingSizes.parse(20) == S.InducingSizes.parse(" 20 ") == S.InducingSizes.from_total(20) == S.InducingSizes(20, 20, 10, 20)
    assert S.InducingSizes.parse("20,5,5,5") == S.InducingSizes(20, 5, 5, 5)
    sz = S.InducingSizes(3, 2, 1, 1)
    assert S.InducingSizes.parse(sz) is sz
    for bad in (0, "0", "4,4", "a", "20,5,x,5", "20,0,5,5", "", True):
        with pytest.raises(ValueError, match="inducing"):
            S.InducingSizes.parse(bad)
