# SPDX-License-Identifier: MIT
"""The conditioned L-GP: physical structure, identities, recovery, I/O and bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import N_BATCH, TWO_LINK_HP, two_link_data
from tolerances import assert_same_posterior, posterior_tolerance, prior_torque_cov

import lagrangian_gp as lgp
from lagrangian_gp import Gaussian
from lagrangian_gp.robots import TwoLinkArm


def _grid(lim):
    g = np.linspace(-lim, lim, int(np.sqrt(N_BATCH)))
    return np.array([(a, b) for a in g for b in g])


@pytest.mark.parametrize("lim", [1.0, np.pi / 2])
def test_mass_matrix_symmetric_positive_definite_on_grid(two_link_model, lim):
    """M̂ is the Hessian of the posterior kinetic energy: symmetric *before* the code mirrors its
    upper triangle (the closed form and the autodiff Hessian both), and positive definite."""
    import dataclasses

    model, _ = two_link_model
    Q = _grid(lim)
    auto = dataclasses.replace(model, cfg=dataclasses.replace(model.cfg, closed_forms=False))
    for m in (model, auto):
        raw = np.asarray(jax.vmap(m._mass_matrix_gp)(jnp.asarray(Q)))  # before mirroring
        np.testing.assert_allclose(raw, np.swapaxes(raw, 1, 2), rtol=0, atol=1e-12 * np.abs(raw).max())
    M = np.asarray(model.mass_matrix(Q))
    assert M.shape == (N_BATCH, 2, 2)
    assert np.linalg.eigvalsh(M).min() > 0.05


def test_mdot_minus_2c_is_skew(two_link_model, query_states):
    model, _ = two_link_model
    q, dq, _ = query_states
    h = 1e-5
    dM = (np.asarray(model.mass_matrix(q + h * dq)) - np.asarray(model.mass_matrix(q - h * dq))) / (2 * h)
    N = dM - 2 * np.asarray(model.coriolis_matrix(q, dq))
    assert np.max(np.abs(N + np.swapaxes(N, 1, 2))) < 1e-6 * max(1.0, np.max(np.abs(N)))


def test_pinocchio_style_identities(two_link_model, query_states):
    model, _ = two_link_model
    q, dq, ddq = query_states
    z = np.zeros_like(q)
    g = np.asarray(model.gravity(q))
    np.testing.assert_allclose(g, model.torque(q, z, z).mean, atol=1e-9)
    Cdq = np.einsum("bij,bj->bi", np.asarray(model.coriolis_matrix(q, dq)), dq)
    f = np.asarray(model.friction(dq))
    np.testing.assert_allclose(Cdq, np.asarray(model.torque(q, dq, z).mean) - g - f, atol=1e-8)
    # eq. (13): the torque posterior splits exactly into its physical components
    M = np.asarray(model.mass_matrix(q))
    tau = np.asarray(model.torque(q, dq, ddq).mean)
    np.testing.assert_allclose(tau, np.einsum("bij,bj->bi", M, ddq) + Cdq + g + f, atol=1e-8)


def test_energy_structure(two_link_model, query_states):
    model, _ = two_link_model
    q, dq, _ = query_states
    T = np.asarray(model.kinetic_energy(q, dq))
    M = np.asarray(model.mass_matrix(q))
    np.testing.assert_allclose(T, 0.5 * np.einsum("bi,bij,bj->b", dq, M, dq), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(model.kinetic_energy(q, 3.0 * dq)), 9.0 * T, rtol=1e-9)
    # virtual observations G(0) = 0, ∇G(0) = 0 hold (noise-free)
    assert abs(float(model.potential_energy(np.zeros(2)))) < 1e-6
    np.testing.assert_allclose(model.gravity(np.zeros(2)), 0.0, atol=1e-6)


def test_forward_dynamics_inverts_the_posterior_mean(two_link_model, query_states):
    model, _ = two_link_model
    q, dq, ddq = query_states
    tau = np.asarray(model.torque(q, dq, ddq).mean)
    np.testing.assert_allclose(model.forward_dynamics(q, dq, tau), ddq, atol=1e-8)


def test_recovers_true_mass_gravity_friction(two_link_model, robot, query_states):
    """40 noisy samples (σ_τ = 0.05 Nm) of the two-link arm, zero prior: stated tolerances."""
    model, _ = two_link_model
    q, dq, ddq = query_states
    M_err = np.abs(np.asarray(model.mass_matrix(q)) - np.asarray(jax.vmap(robot.mass_matrix)(q)))
    g_err = np.abs(np.asarray(model.gravity(q)) - np.asarray(jax.vmap(robot.gravity)(q)))
    f_err = np.abs(np.asarray(model.friction(dq)) - np.asarray(jax.vmap(robot.friction)(dq)))
    tau_err = np.asarray(model.torque(q, dq, ddq).mean) - np.asarray(jax.vmap(robot.torque)(q, dq, ddq))
    assert M_err.max() < 0.15, M_err.max()  # kg m² (M_11 ranges 2.1-4.2)
    assert g_err.max() < 0.5, g_err.max()  # Nm (|g| up to 17)
    assert f_err.max() < 0.3, f_err.max()  # Nm (|τ_f| up to 1.5)
    assert np.sqrt(np.mean(tau_err**2)) < 0.2  # Nm


def test_posterior_covariance_is_psd_and_shrinks_at_data(two_link_model, query_states):
    model, data = two_link_model
    q, dq, ddq = query_states
    cov = np.asarray(model.torque(q, dq, ddq).cov)
    assert cov.shape == (N_BATCH, 2, 2)
    assert np.linalg.eigvalsh(cov).min() > -1e-9
    # against an independent dense computation: K(x, x) − K(x, X) A⁻¹ K(X, x), A by build_system
    from lagrangian_gp.posterior.exact import build_system, cross_observations

    hp, cfg = model.hyperparameters, model.cfg
    A, y = build_system(hp, cfg, None, (model.q, model.dq, model.ddq), model.tau, model.noise_tau, model.noise_ddq, model.jitter)
    A, y = np.asarray(A), np.asarray(y)
    for i in (0, 7):
        x = tuple(jnp.asarray(a[i : i + 1]) for a in (q, dq, ddq))
        Ks = np.asarray(cross_observations(hp, cfg, x, (model.q, model.dq, model.ddq)))  # (2, N)
        Kxx = np.asarray(lgp.kernels.torque_cross_block(hp, cfg, tuple(a[0] for a in x), tuple(a[0] for a in x)))
        want = Kxx - Ks @ np.linalg.solve(A, Ks.T)
        np.testing.assert_allclose(cov[i], want, rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(np.asarray(model.torque(q[i], dq[i], ddq[i]).mean), Ks @ np.linalg.solve(A, y), rtol=1e-8, atol=1e-9)
    far = model.torque(np.array([6.0, -6.0]), np.array([2.0, 2.0]), np.array([4.0, 4.0])).cov
    near = model.torque(data[0][0], data[1][0], data[2][0]).cov
    assert np.trace(near) < 0.05 * np.trace(far)
    Md = model.mass_matrix_distribution(q[:1].reshape(1, 2))
    assert Md.cov.shape == (1, 4, 4) and Md.mean.shape == (1, 2, 2)
    for dist in (model.gravity_distribution(q[0]), model.friction_distribution(dq[0])):
        assert dist.mean.shape == (2,) and dist.cov.shape == (2, 2)
        assert np.linalg.eigvalsh(np.asarray(dist.cov)).min() > -1e-9


def test_batch_equals_single(two_link_model, query_states):
    model, _ = two_link_model
    q, dq, ddq = query_states
    batched = model.torque(q, dq, ddq)
    prior = prior_torque_cov(model, q, dq, ddq)
    for i in (0, 5):
        one = model.torque(q[i], dq[i], ddq[i])
        assert_same_posterior(one, Gaussian(batched.mean[i], batched.cov[i]), model, prior_cov=prior[i])


def test_noise_free_interpolation_at_the_data():
    rng = np.random.default_rng(5)
    data = two_link_data(rng, 6)
    model = lgp.fit(*data, noise_tau=0.0, noise_ddq=0.0, jitter=1e-10, hyperparameters=TWO_LINK_HP, optimize=False)
    pred = model.torque(*data[:3])
    np.testing.assert_allclose(pred.mean, data[3], atol=1e-5)
    assert np.max(np.abs(np.asarray(pred.cov))) < 1e-5


def test_prior_mean_dominates_far_from_data():
    """With a misspecified rigid-body prior, M̂ → M0 where there are no data (SE decay in q)."""
    rng = np.random.default_rng(6)
    data = two_link_data(rng, 6, sigma_tau=0.05)
    prior = TwoLinkArm(m2=1.5, damping=(0.5, 1.5))
    model = lgp.fit(*data, prior=prior, noise_tau=0.05**2, noise_ddq=1e-4, hyperparameters=TWO_LINK_HP, optimize=False)
    q_far = np.array([40.0, -40.0])
    np.testing.assert_allclose(model.mass_matrix(q_far), prior.mass_matrix(jnp.asarray(q_far)), atol=1e-9)
    near = np.asarray(model.torque(*(d[0] for d in data[:3])).mean)
    assert np.max(np.abs(near - data[3][0])) < np.max(np.abs(np.asarray(prior.torque(*(jnp.asarray(d[0]) for d in data[:3]))) - data[3][0]))


def test_save_load_roundtrip(two_link_model, query_states, tmp_path):
    model, _ = two_link_model
    q, dq, ddq = query_states
    path = tmp_path / "model.npz"
    model.save(path)
    loaded = lgp.load(path)
    a, b = model.torque(q, dq, ddq), loaded.torque(q, dq, ddq)
    np.testing.assert_array_equal(np.asarray(a.mean), np.asarray(b.mean))
    np.testing.assert_array_equal(np.asarray(a.cov), np.asarray(b.cov))
    assert loaded.info == model.info and loaded.cfg == model.cfg
    with pytest.raises(lgp.errors.OutputError, match="overwrite"):
        model.save(path)
    model.save(path, overwrite=True)
    bad = tmp_path / "other.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(lgp.errors.ModelFileError, match="not a lagrangian_gp model"):
        lgp.load(bad)
    with pytest.raises(FileNotFoundError):
        lgp.load(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match=".npz"):
        model.save(tmp_path / "model.pkl")


def test_saved_model_keeps_its_factorisation_and_a_damaged_one_is_recomputed(two_link_model, query_states, tmp_path, monkeypatch):
    """A saved exact L-GP stores α and L⁻¹ with a digest: loading reads them (no Gram matrix is
    built); a file whose factorisation does not match its data warns and is re-conditioned; a
    file without one (older versions) is re-conditioned silently, to the same predictions."""
    import json
    import warnings

    from lagrangian_gp.posterior import exact

    model, _ = two_link_model
    x = query_states
    path = tmp_path / "model.npz"
    model.save(path)
    with np.load(path) as z:
        raw = {k: z[k] for k in z.files if k != "header"}
        header = json.loads(str(z["header"]))
    N = model.alpha.shape[0]
    assert raw["chol_inv_tril"].shape == (N * (N + 1) // 2,) and len(header["factor_digest"]) == 64
    want = model.torque(*x)
    with monkeypatch.context() as mp:
        mp.setattr(exact, "_build_jit", lambda *a: pytest.fail("loading built the Gram matrix"))
        loaded = lgp.load(path)
    np.testing.assert_array_equal(np.asarray(loaded.chol_inv), np.asarray(model.chol_inv))

    def write(name, arrays, hdr):
        p = tmp_path / name
        np.savez(p, header=np.array(json.dumps(hdr)), **arrays)
        return p

    edited = write("edited.npz", {**raw, "alpha": 2.0 * raw["alpha"]}, header)
    with pytest.warns(lgp.errors.ModelFileWarning, match="re-conditioned"):
        fixed = lgp.load(edited)
    old = write("old.npz", {k: v for k, v in raw.items() if k not in ("alpha", "chol_inv_tril")},
                {k: v for k, v in header.items() if k != "factor_digest"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        older = lgp.load(old)
    for m in (fixed, older):  # re-conditioned at load: the same posterior, factorised again
        assert_same_posterior(m.torque(*x), want, m, prior_cov=prior_torque_cov(m, *x))


def test_save_load_with_rigid_body_prior(tmp_path):
    from lagrangian_gp.robots import chain_from_urdf, urdf_path

    chain = chain_from_urdf(urdf_path("two_link"), gravity=(0.0, 0.0, -10.0), viscous=[0.8, 0.8])
    rng = np.random.default_rng(8)
    data = two_link_data(rng, 5, sigma_tau=0.05)
    model = lgp.fit(*data, prior=chain, noise_tau=0.01, noise_ddq=1e-4, hyperparameters=TWO_LINK_HP, optimize=False)
    model.save(tmp_path / "m.npz")
    loaded = lgp.load(tmp_path / "m.npz")
    x = tuple(d[:2] for d in data[:3])
    np.testing.assert_array_equal(np.asarray(model.torque(*x).mean), np.asarray(loaded.torque(*x).mean))


def test_fit_optimises_reproducibly():
    rng = np.random.default_rng(9)
    tr = two_link_data(rng, 8, sigma_tau=0.05, sigma_ddq=0.01)
    va = two_link_data(rng, 8, sigma_tau=0.05, sigma_ddq=0.01)
    kw = dict(noise_tau=0.05**2, noise_ddq=1e-4, max_iter=4, hyperparameters=TWO_LINK_HP)
    m1 = lgp.fit(*tr, method="mll", restarts=1, seed=3, **kw)
    m2 = lgp.fit(*tr, method="mll", restarts=1, seed=3, **kw)
    assert m1.info["method"] == "mll" and np.isfinite(m1.info["objective"])
    for k in m1.hyperparameters:
        np.testing.assert_array_equal(np.asarray(m1.hyperparameters[k]), np.asarray(m2.hyperparameters[k]))
    m0 = lgp.fit(*tr, optimize=False, **kw)
    from lagrangian_gp.fitting import objective
    from lagrangian_gp.kernels import param_specs
    from lagrangian_gp.optimize import pack

    specs = param_specs(m0.cfg)
    X = (m0.q, m0.dq, m0.ddq)
    args = (m0.cfg, specs, "lsq", None, X, m0.tau, m0.noise_tau, m0.noise_ddq, jnp.asarray(1e-8))
    vl = tuple(jnp.asarray(a) for a in va)
    f0 = objective(pack(m0.hyperparameters, specs), *args, vl)
    m3 = lgp.fit(*tr, method="auto", validation=va, **kw)
    assert m3.info["method"] == "lsq" and m3.info["objective"] <= float(f0) + 1e-12
    for s in specs:
        v = np.asarray(m3.hyperparameters[s.name])
        assert np.all(v >= s.lo) and np.all(v <= s.hi)
    # the fitted models are conditioned with the factorisation of the objective's last evaluation
    # at the optimum: the same posterior as conditioning on the fitted hyperparameters afresh
    for m in (m1, m3):
        fresh, x = m.with_data(m.q, m.dq, m.ddq, m.tau), tuple(a[:3] for a in va[:3])
        tol = posterior_tolerance(fresh)  # the objective's factorisation and a fresh one: two orders
        np.testing.assert_allclose(np.asarray(m.alpha), np.asarray(fresh.alpha), rtol=0,
                                   atol=tol * float(np.abs(np.asarray(fresh.alpha)).max()))
        assert_same_posterior(m.torque(*x), fresh.torque(*x), fresh, prior_cov=prior_torque_cov(fresh, *x))


class TestBadInput:
    def test_mismatched_shapes(self):
        q = np.zeros((5, 2))
        with pytest.raises(ValueError, match=r"dq.shape=\(4, 2\)"):
            lgp.fit(q, np.zeros((4, 2)), q, q)

    def test_joint_count_mismatch_at_query(self, two_link_model):
        model, _ = two_link_model
        with pytest.raises(ValueError, match="3 joints.*n_dof=2"):
            model.torque(np.zeros(3), np.zeros(3), np.zeros(3))
        with pytest.raises(ValueError, match="equal shapes"):
            model.torque(np.zeros((2, 2)), np.zeros((3, 2)), np.zeros((2, 2)))

    def test_nan_and_inf(self, two_link_model):
        q = np.zeros((5, 2))
        tau = q.copy()
        tau[2, 1] = np.nan
        with pytest.raises(ValueError, match=r"tau contains NaN or inf \(first at index \(2, 1\)\)"):
            lgp.fit(q, q, q, tau)
        with pytest.raises(ValueError, match="NaN or inf"):
            two_link_model[0].mass_matrix(np.array([0.0, np.inf]))

    def test_negative_noise(self):
        q = np.random.default_rng(0).normal(size=(5, 2))
        with pytest.raises(ValueError, match="positive semi-definite"):
            lgp.fit(q, q, q, q, noise_tau=-0.1)
        with pytest.raises(ValueError, match="noise_ddq"):
            lgp.fit(q, q, q, q, noise_ddq=[0.1, 0.1, 0.1])

    def test_empty_data(self):
        e = np.zeros((0, 2))
        with pytest.raises(ValueError, match="empty"):
            lgp.fit(e, e, e, e)

    def test_bad_options(self):
        q = np.random.default_rng(0).normal(size=(5, 2))
        with pytest.raises(ValueError, match="validation"):
            lgp.fit(q, q, q, q, method="lsq")
        with pytest.raises(ValueError, match="method"):
            lgp.fit(q, q, q, q, method="adam")
        with pytest.raises(ValueError, match="unknown hyperparameter"):
            lgp.fit(q, q, q, q, hyperparameters={"lengthscale": 1.0})
        with pytest.raises(ValueError, match="outside its bounds"):
            lgp.fit(q, q, q, q, hyperparameters={"kin_ls": -1.0})

    def test_cholesky_failure_names_the_fix(self):
        rng = np.random.default_rng(1)
        d = two_link_data(rng, 3)
        dup = tuple(np.vstack([a, a]) for a in d)
        with pytest.raises(ValueError, match="Cholesky.*jitter"):
            lgp.fit(*dup, noise_tau=0.0, noise_ddq=0.0, jitter=0.0, hyperparameters=TWO_LINK_HP, optimize=False)


def test_large_batches_are_chunked_consistently(two_link_model, query_states):
    from lagrangian_gp.protocol import BATCH_CHUNK

    model, _ = two_link_model
    q, dq, ddq = (np.tile(a, (BATCH_CHUNK // N_BATCH + 2, 1)) for a in query_states)  # 288 rows
    assert q.shape[0] > BATCH_CHUNK and q.shape[0] % BATCH_CHUNK
    big = model.torque(q, dq, ddq)
    assert big.mean.shape == (q.shape[0], 2) and big.cov.shape == (q.shape[0], 2, 2)
    small = model.torque(*query_states)
    prior = prior_torque_cov(model, *query_states)
    assert_same_posterior(Gaussian(big.mean[-N_BATCH:], big.cov[:N_BATCH]), small, model, prior_cov=prior)


def test_gram_matrix_in_row_chunks_equals_one_vmap(two_link_model, monkeypatch):
    """Large Gram matrices are built in row chunks (memory); the numbers must not change."""
    from lagrangian_gp.posterior import exact

    model, data = two_link_model
    X = tuple(np.asarray(a)[:37] for a in data[:3])  # 37 rows: chunks of 32 plus a padded one
    G1 = np.asarray(exact.gram_matrix(model.hyperparameters, model.cfg, X))
    monkeypatch.setattr(exact, "GRAM_PAIRS_UNCHUNKED", 0)
    G2 = np.asarray(exact.gram_matrix(model.hyperparameters, model.cfg, X))
    np.testing.assert_allclose(G2, G1, rtol=1e-13, atol=1e-12)


def test_closed_form_posterior_paths_equal_the_autodiff_functionals(two_link_model, query_states):
    """The exact model's hot paths (closed-form kinetic mass, one-pass non-inertial torque,
    closed-form torque cross-covariance, triangle-block covariance product) give the numbers of
    the autodiff definition: the same model with ``KernelConfig(closed_forms=False)``."""
    import dataclasses

    model, _ = two_link_model
    auto = dataclasses.replace(model, cfg=dataclasses.replace(model.cfg, closed_forms=False), cov_blocks=None)
    assert model.cfg.closed_forms and model.cov_blocks is not None
    q, dq, ddq = query_states
    pairs = [
        (model.torque(q, dq, ddq).mean, auto.torque(q, dq, ddq).mean),
        (model.torque(q, dq, ddq).cov, auto.torque(q, dq, ddq).cov),
        (model.mass_matrix(q), auto.mass_matrix(q)),
        (model.coriolis_matrix(q, dq), auto.coriolis_matrix(q, dq)),
        (model.gravity(q), auto.gravity(q)),
        (model.friction(dq), auto.friction(dq)),
        (model.forward_dynamics(q, dq, ddq), auto.forward_dynamics(q, dq, ddq)),
    ]
    for k, (a, b) in enumerate(pairs):
        np.testing.assert_allclose(a, b, atol=1e-11 * max(1.0, float(np.abs(b).max())), err_msg=f"quantity {k}")
    terms = [jax.vmap(m.observer_terms)(jnp.asarray(q), jnp.asarray(dq)) for m in (model, auto)]
    for a, b in zip(*terms):
        np.testing.assert_allclose(a, b, atol=1e-11 * max(1.0, float(np.abs(b).max())))


def test_public_methods_are_plain_callables(two_link_model, query_states):
    """The public queries look up as plain partials (not equinox BoundMethod modules, ≈ 30 µs
    each) and keep their names, docs and signatures for users and the API docs."""
    import functools
    import inspect

    from lagrangian_gp.baselines import SEGP
    from lagrangian_gp.protocol import QueryMethod

    m, _ = two_link_model
    LagrangianGP = lgp.LagrangianGP
    for name in ("torque", "torque_mean", "mass_matrix", "coriolis_matrix", "gravity", "friction",
                 "forward_dynamics", "kinetic_energy", "potential_energy", "mass_matrix_distribution"):
        bound = getattr(m, name)
        assert isinstance(bound, functools.partial) and bound.args == (m,), name
        assert getattr(LagrangianGP, name).__doc__ and getattr(LagrangianGP, name).__name__ == name
        assert "self" not in inspect.signature(bound).parameters
    assert list(inspect.signature(LagrangianGP.torque).parameters) == ["self", "q", "dq", "ddq"]
    assert isinstance(SEGP.__dict__["torque"], QueryMethod)
    q, dq, ddq = (a[0] for a in query_states)
    np.testing.assert_array_equal(m.torque(q, dq, ddq).mean, LagrangianGP.torque(m, q, dq, ddq).mean)
