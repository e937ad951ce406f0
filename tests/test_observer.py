# SPDX-License-Identifier: MIT
"""Observer core: exact discrete error dynamics, Remark 4, PD recursion, gain bounds, bad input."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lagrangian_gp.observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver, StaticGain, adaptive_gain
from lagrangian_gp.internal import run_observer, run_observer_many
from lagrangian_gp.robots import TwoLinkArm

TS = 1e-3


def T(q):
    return np.arange(len(q)) * TS


@pytest.fixture(scope="module")
def log():
    """A smooth two-link motion; τ_m chosen so that p_k − p_{k−1} = Ts(τ_m,k + τ_ext − η_k) exactly."""
    r = TwoLinkArm()
    t = np.arange(1500) * TS
    q = np.stack([0.5 * np.sin(2 * t), 0.3 * np.cos(3 * t)], axis=1)
    dq = np.stack([1.0 * np.cos(2 * t), -0.9 * np.sin(3 * t)], axis=1)
    M = np.asarray(jax.vmap(r.mass_matrix)(q))
    C = np.asarray(jax.vmap(r.coriolis_matrix)(q, dq))
    rest = np.asarray(jax.vmap(r.gravity)(q)) + np.asarray(jax.vmap(r.friction)(dq))
    p = np.einsum("tij,tj->ti", M, dq)
    eta = rest - np.einsum("tji,tj->ti", C, dq)
    tau_ext = np.array([1.5, -0.7])
    tau_m = np.zeros_like(q)
    tau_m[1:] = (p[1:] - p[:-1]) / TS + eta[1:] - tau_ext
    return r, q, dq, tau_m, tau_ext


def test_mo_error_follows_the_discrete_prediction(log):
    r, q, dq, tau_m, tau_ext = log
    K = np.diag([40.0, 25.0])
    out = MomentumObserver(r, StaticGain(K)).run(T(q), q, dq, tau_m)
    e = np.asarray(out.r) - tau_ext
    A = np.eye(2) - TS * K
    pred = np.stack([np.linalg.matrix_power(A, k) @ (-tau_ext) for k in range(len(q))])
    np.testing.assert_allclose(e, pred, atol=1e-9)
    # the decay rate (log-linear slope over 100 ms) matches the continuous exp(−K t) within 3 %
    t = np.arange(100) * TS
    for j in range(2):
        rate = -np.polyfit(t, np.log(np.abs(e[:100, j])), 1)[0]
        assert abs(rate / K[j, j] - 1) < 0.03, rate


def test_remark4_pd_with_zero_kp_is_the_mo(log):
    r, q, dq, tau_m, _ = log
    mo = MomentumObserver(r, StaticGain(30.0)).run(T(q), q, dq, tau_m)
    pd = PDMomentumObserver(r, StaticGain(1e-300), K_D=30.0).run(T(q), q, dq, tau_m)
    np.testing.assert_allclose(pd.r, mo.r, atol=1e-12)


def test_pd_error_follows_its_second_order_recursion(log):
    r, q, dq, tau_m, tau_ext = log
    KP, KD = 40.0, 20.0
    out = PDMomentumObserver(r, StaticGain(KP), K_D=KD).run(T(q), q, dq, tau_m)
    e = np.asarray(out.r) - tau_ext
    # Δe_k = −Ts e_{k−1}: s_k = s_{k−1} − Ts KP e_{k−1}, e_k = e_{k−1} + Ts s_k − Ts KD e_{k−1}
    ek, sk = -tau_ext, np.zeros(2)
    for k in range(1, 200):
        sk = sk - TS * KP * ek
        ek = ek + TS * sk - TS * KD * ek
        np.testing.assert_allclose(e[k], ek, atol=1e-9)
    # the error decays at the rate of the slowest pole of ë + K_D ė + K_P e = 0: 2.25 s⁻¹
    slow = (KD - np.sqrt(KD**2 - 4 * KP)) / 2
    assert abs(slow - 2.254) < 1e-3
    tt = np.arange(500, 1500) * TS
    rate = -np.polyfit(tt, np.log(np.abs(e[500:1500, 0])), 1)[0]
    assert abs(rate / slow - 1) < 0.03, rate


def test_exact_model_without_external_torque_gives_zero_residual(log):
    r, q, dq, tau_m, tau_ext = log
    tau_free = tau_m + tau_ext
    tau_free[0] = 0.0
    out = MomentumObserver(r).run(T(q), q, dq, tau_free)
    assert np.max(np.abs(np.asarray(out.r[1:]))) < 1e-9


def test_adaptive_gain_stays_inside_lemma3_bounds():
    rng = np.random.default_rng(0)
    K1, K2, K3 = 20 * jnp.eye(3), 20 * jnp.eye(3), 20 * jnp.eye(3)
    for _ in range(50):
        A = rng.normal(size=(3, 3)) * rng.uniform(0, 30)
        ev = np.linalg.eigvalsh(np.asarray(adaptive_gain(jnp.asarray(A @ A.T), K1, K2, K3)))
        assert ev.min() > 20 - 1e-9 and ev.max() <= 40 + 1e-9


def test_bad_input(log):
    r, q, dq, tau_m, _ = log
    with pytest.raises(ValueError, match="positive definite"):
        MomentumObserver(r, StaticGain(np.diag([1.0, -1.0])))
    with pytest.raises(ValueError, match="symmetric"):
        MomentumObserver(r, StaticGain(np.array([[1.0, 0.5], [0.0, 1.0]])))
    with pytest.raises(ValueError, match="adaptive gain needs"):
        MomentumObserver(r, CovarianceAdaptiveGain())
    with pytest.raises(ValueError, match="StaticGain or CovarianceAdaptiveGain"):
        MomentumObserver(r, 40.0)
    with pytest.raises(ValueError, match="K_D"):
        PDMomentumObserver(r, K_D=-1.0)
    obs = MomentumObserver(r)
    with pytest.raises(ValueError, match="shape"):
        obs.run(T(q), q, dq[:-1], tau_m)
    bad = q.copy()
    bad[10, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or inf .first at row 10"):
        obs.run(T(q), bad, dq, tau_m)
    t = T(q)
    t[5] = t[4]
    with pytest.raises(ValueError, match="strictly increase"):
        obs.run(t, q, dq, tau_m)


def test_streaming_hold_and_flag(log):
    """A NaN sample or a repeated time stamp in streaming use: state held, output flagged."""
    r, q, dq, tau_m, _ = log
    obs = MomentumObserver(r, StaticGain(40.0))
    step = jax.jit(lambda *a: obs.step(*a))
    st = obs.init(0.0, q[0], dq[0])
    outs = []
    for k in range(1, 30):
        qk = q[k].copy()
        tk = k * TS
        if k == 10:
            qk[0] = np.nan
        if k == 20:
            tk = 19 * TS  # does not increase
        st, o = step(st, tk, qk, dq[k], tau_m[k])
        outs.append(o)
    flags = [bool(o.valid) for o in outs]
    assert flags.count(False) == 2 and not flags[9] and not flags[19]
    np.testing.assert_array_equal(np.asarray(outs[9].r), np.asarray(outs[8].r))
    assert all(np.all(np.isfinite(np.asarray(o.r))) for o in outs)


def test_float32_matches_float64(log):
    import equinox as eqx

    r, q, dq, tau_m, _ = log
    obs = MomentumObserver(r)
    r64 = np.asarray(obs.run(T(q), q, dq, tau_m).r)
    f32 = lambda a: a.astype(jnp.float32) if eqx.is_array(a) and a.dtype == jnp.float64 else a  # noqa: E731
    obs32 = jax.tree.map(f32, obs)
    xs = tuple(jnp.asarray(a[1:], jnp.float32) for a in (T(q), q, dq, tau_m))
    st = jax.tree.map(f32, obs32.init(jnp.float32(0.0), xs[1][0] * 0 + jnp.asarray(q[0], jnp.float32), jnp.asarray(dq[0], jnp.float32)))
    _, out = jax.jit(lambda st, xs: jax.lax.scan(lambda s_, x: obs32.step(s_, *x), st, xs))(st, xs)
    assert out.r.dtype == jnp.float32
    # stated tolerance: 5e-3 Nm (float32 momentum increments at 1 kHz keep ~4 significant digits)
    np.testing.assert_allclose(np.asarray(out.r), r64[1:], atol=5e-3)


def test_adaptive_lgp_observer_runs_with_gain_inside_bounds(two_link_model, log):
    model, _ = two_link_model
    r, q, dq, tau_m, tau_ext = log
    obs = PDMomentumObserver(model, CovarianceAdaptiveGain())
    out = obs.run(T(q[:200]), q[:200], dq[:200], tau_m[:200])
    ev = np.linalg.eigvalsh(np.asarray(out.gain))
    assert ev.min() > 20 - 1e-9 and ev.max() < 40 + 1e-9
    # the learned model is close to the true one: the residual approaches τ_ext
    assert np.all(np.isfinite(np.asarray(out.r)))
    assert np.linalg.norm(np.asarray(out.r[-1]) - tau_ext) < 0.5 * np.linalg.norm(tau_ext)


def test_run_many_equals_run_on_each_log(two_link_model, log):
    """Logs of one length share a batched scan (the adaptive gain per step included), others
    run alone; every output equals run() on its log; bad lists and logs are named."""
    from lagrangian_gp.errors import DataError

    model, _ = two_link_model
    r, q, dq, tau_m, _ = log
    logs = [(T(q[:150]), q[:150], dq[:150], tau_m[:150]), (T(q[:150]), q[150:300], dq[150:300], tau_m[150:300]),
            (T(q[:90]), q[:90], dq[:90], tau_m[:90])]
    for obs in (PDMomentumObserver(model, CovarianceAdaptiveGain()), MomentumObserver(r)):
        many = obs.run_many(logs)
        assert len(many) == 3
        for got, lg in zip(many, logs):
            want = obs.run(*lg)
            for a, b in zip(got, want):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
    obs = MomentumObserver(model)
    terms = [obs.log_terms(lg[1], lg[2]) for lg in logs]
    np.testing.assert_allclose(np.asarray(run_observer_many(obs, logs, terms=terms)[2].r), np.asarray(obs.run(*logs[2]).r), atol=1e-12)
    with pytest.raises(DataError, match="one entry per log"):
        run_observer_many(obs, logs, terms=terms[:2])
    # the documented keywords of run / run_many: one more release, with a warning
    with pytest.warns(DeprecationWarning, match="moved to lagrangian_gp.internal.run_observer_many"):
        old = obs.run_many(logs, terms=terms)
    np.testing.assert_array_equal(np.asarray(old[2].r), np.asarray(run_observer_many(obs, logs, terms=terms)[2].r))
    with pytest.warns(DeprecationWarning, match="moved to lagrangian_gp.internal.run_observer"):
        one = obs.run(*logs[2], terms=terms[2])
    np.testing.assert_array_equal(np.asarray(one.r), np.asarray(run_observer(obs, *logs[2], terms=terms[2]).r))
    with pytest.raises(DataError, match="log 1"):
        obs.run_many([logs[0], (logs[1][0], logs[1][1][:, :1], logs[1][2], logs[1][3])])
    with pytest.raises(DataError, match="log 0 must be"):
        obs.run_many([logs[0][:3]])


def test_run_together_equals_run_for_each_observer_and_log(two_link_model, log):
    """Adaptive MO and PD-MO (different gain parameters) on one model in one scan, over logs of
    two lengths: every output equals the observer's own run on the log; misuse is refused."""
    from lagrangian_gp.errors import DataError, OptionError
    from lagrangian_gp.observers.momentum import run_together

    model, _ = two_link_model
    r, q, dq, tau_m, _ = log
    logs = [(T(q[:150]), q[:150], dq[:150], tau_m[:150]), (T(q[:150]), q[150:300], dq[150:300], tau_m[150:300]),
            (T(q[:90]), q[:90], dq[:90], tau_m[:90])]
    observers = [MomentumObserver(model, CovarianceAdaptiveGain()), PDMomentumObserver(model, CovarianceAdaptiveGain(10.0, 5.0, 30.0))]
    outs = run_together(observers, logs)
    assert [len(o) for o in outs] == [3, 3]
    for obs, per_log in zip(observers, outs):
        for got, lg in zip(per_log, logs):
            for a, b in zip(got, obs.run(*lg)):
                np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-11, atol=1e-11)
    assert not np.allclose(np.asarray(outs[0][0].r), np.asarray(outs[1][0].r))  # two different observers
    with pytest.raises(OptionError, match="same model"):
        other = eqx.tree_at(lambda m: m.alpha, model, model.alpha * 1.0)  # an equal copy is another model object
        run_together([observers[0], MomentumObserver(other, CovarianceAdaptiveGain())], logs)
    with pytest.raises(OptionError, match="covariance-adaptive"):
        run_together([MomentumObserver(model)], logs)
    with pytest.raises(OptionError, match="covariance-adaptive"):
        run_together([MomentumObserver(model, CovarianceAdaptiveGain(measured_acceleration=True))], logs)
    with pytest.raises(DataError, match="log 1"):
        run_together(observers, [logs[0], (logs[1][0], logs[1][1][:, :1], logs[1][2], logs[1][3])])
    with pytest.raises(DataError, match="one entry per log"):
        run_together(observers, logs, terms=[None])


def test_model_error_residual_stays_inside_theorem1_radius(log):
    """Misspecified model, τ_ext = 0: ‖r(t)‖ ≤ ρ = Δ k̄/k̲ with Δ = max ‖τ − τ̂‖ along the log."""
    from lagrangian_gp.observers.theory import theorem1

    r, q, dq, tau_m, tau_ext = log
    wrong = TwoLinkArm(m2=1.3, damping=(0.7, 1.4))
    tau_true = tau_m + tau_ext
    tau_true[0] = 0.0
    # the model error along the motion (finite-difference accelerations of the log)
    ddq = np.gradient(dq, TS, axis=0)
    err = np.asarray(jax.vmap(r.torque)(q, dq, ddq)) - np.asarray(jax.vmap(wrong.torque)(q, dq, ddq))
    Delta = float(np.max(np.linalg.norm(err[2:-2], axis=1)))
    out = MomentumObserver(wrong, StaticGain(40.0)).run(T(q), q, dq, tau_true)
    rho = theorem1(Delta, 40.0, 40.0)["rho"]
    assert np.max(np.linalg.norm(np.asarray(out.r[1:]), axis=1)) <= rho * 1.01
    assert np.max(np.linalg.norm(np.asarray(out.r[1:]), axis=1)) > 0.1 * rho  # not trivially inside


def test_theory_helpers_and_the_pd_correction():
    from lagrangian_gp.observers import theory as th

    assert th.lemma3_bounds(20.0, 20.0, 20.0) == (20.0, 40.0)
    t1 = th.theorem1(21.86, 20.0, 40.0)
    assert abs(t1["rho"] - 43.72) < 1e-9 and t1["alpha"] == 10.0  # Table II
    # exact PD rates: slowest poles −2.25 (K_P = 40) and −1.06 (K_P = 20) for K_D = 20
    assert abs(th.pd_rate_constant(40.0, 20.0) - 2.254) < 1e-3
    assert abs(th.pd_rate_constant(20.0, 20.0) - 1.056) < 1e-3
    cert = th.pd_certificate(20.0, 40.0, 20.0, Delta=1.0, Delta_dot=0.1)
    assert cert["certified"] and 1.0 < cert["alpha"] <= 1.0558
    printed = th.pd_rate_printed(40.0, 20.0)
    assert printed["alpha"] > 4 * cert["alpha"]  # the printed (35b) claims a rate no solution has
    with pytest.raises(ValueError, match="positive definite"):
        th.lemma3_bounds(-1.0, 20.0, 20.0)


def test_pin_to_cpu_pins_every_thread_and_refuses_other_cores():
    """Real-time deployment helper: run in a fresh process (pinning this one would slow the
    rest of the tests), where every thread - XLA's pool included - ends on one core."""
    import os
    import subprocess
    import sys

    from lagrangian_gp.observers import pin_to_cpu

    if not hasattr(os, "sched_setaffinity"):
        pytest.skip("thread affinity is Linux-only")
    with pytest.raises(ValueError, match="not available"):
        pin_to_cpu(10_000)
    code = (
        "import os, jax.numpy as jnp, lagrangian_gp\n"
        "lagrangian_gp.configure(compilation_cache=False)\n"
        "from lagrangian_gp.observers import pin_to_cpu\n"
        "c = pin_to_cpu()\n"
        "float(jnp.ones(3).sum())  # start JAX on the pinned core\n"
        "cores = {frozenset(os.sched_getaffinity(int(t))) for t in os.listdir('/proc/self/task')}\n"
        "assert cores == {frozenset({c})}, cores\n"
        "print('pinned', c)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("pinned")


def test_the_observer_carries_the_drives_torque_dependent_friction():
    """A chain whose Coulomb friction grows with the transmitted torque (μ|τ_m|σ(q̇)): τ_m made so
    that the discrete momentum balance p_k − p_{k−1} = Ts(τ_m + τ_ext − η − μ|τ_m|σ) holds exactly.
    The MO on that chain adds the term at the measured torque: its momentum signal is τ_ext and
    its residual converges to τ_ext; on the same chain without μ the residual keeps the friction."""
    from lagrangian_gp.robots import chain_from_urdf, urdf_path
    from lagrangian_gp.robots.rigid_body import with_load_friction

    base = chain_from_urdf(urdf_path("two_link"), viscous=[0.5, 0.3], coulomb=[1.0, 0.6])
    mu = jnp.array([0.08, 0.05])
    chain = eqx.tree_at(lambda c: c.load_friction, base, mu)
    t = np.arange(2000) * TS
    q = np.stack([0.5 * np.sin(2 * t), 0.3 * np.cos(3 * t)], axis=1)
    dq = np.stack([1.0 * np.cos(2 * t), -0.9 * np.sin(3 * t)], axis=1)
    _, p, eta, _ = (np.asarray(a) for a in jax.vmap(base.observer_terms)(q, dq))
    tau_ext = np.array([1.5, -0.7])
    tau_m = np.zeros_like(q)
    b = (p[1:] - p[:-1]) / TS + eta[1:] - tau_ext  # τ_m − μ|τ_m|σ(q̇) = b, solved as the model's torque is
    tau_m[1:] = np.asarray(with_load_friction(b, dq[1:], mu, base.coulomb_sharpness))
    obs = MomentumObserver(chain)
    d = obs.momentum_signal(t, q, dq, tau_m)
    # d_k = Δp/Ts − (τ_m − η̂ − μ|τ_m|σ): the momenta's rounding amplified by 1/Ts, and the torques' own
    eps = np.finfo(float).eps
    tol = 8 * eps * (np.abs(p).max() / TS + np.abs(tau_m).max() + np.abs(eta).max())
    assert np.max(np.abs(d[1:] - tau_ext)) < tol
    r = np.asarray(obs.run(t, q, dq, tau_m).r)
    r_plain = np.asarray(MomentumObserver(base).run(t, q, dq, tau_m).r)
    late = t > 0.5  # 20 time constants of the K = 40 MO
    assert np.max(np.abs(r[late] - tau_ext)) < 1e-6
    assert np.max(np.abs(r_plain[late] - tau_ext)) > 0.05  # μ|τ_m| of a few Nm torque
