# SPDX-License-Identifier: MIT
"""The pre-sliding friction term (a friction with a history state): its law, its passivity, its
identification and rule, model files, and the momentum observers that carry its state."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lagrangian_gp.errors import OptionError
from lagrangian_gp.observers import MomentumObserver, PreslidingObserverState
from lagrangian_gp.robots import PinocchioRobot, chain_from_urdf, urdf_path
from lagrangian_gp.robots.presliding import PreslidingFriction, presliding_state, presliding_step

from tolerances import EPS

TS = 1e-3


def test_the_state_follows_the_dahl_law_and_saturates():
    """h after a step is s + (h − s)e^{−|Δq|/z_max}; a zero step keeps it; |h| ≤ 1; a long move
    saturates it at the sign of the motion, and after a reversal it crosses zero within
    z_max·ln 2 of displacement (h = −1 + 2e^{−x/z_max}) and reaches −1 + 1e-6 within 15 z_max."""
    z = 2e-4
    x = np.concatenate([np.linspace(0, 0.01, 101), 0.01 - np.linspace(0, 0.01, 1001)[1:]])[:, None]  # out, then back in 10 µrad steps
    h = presliding_state(x, z)[:, 0]
    assert h[0] == 0.0 and np.all(np.abs(h) <= 1.0)
    assert h[100] >= 1 - 4 * EPS  # 0.01 rad = 50 z_max out: e^{-50} below rounding
    back = 0.01 - x[100:, 0]  # displacement since the reversal
    exact = -1 + (h[100] + 1) * np.exp(-back / z)
    np.testing.assert_allclose(h[100:], exact, rtol=0, atol=1e-12)  # ~1000 exact steps of O(1) numbers
    assert np.all(h[100:][back > z * np.log(2) + 1e-5] < 0) and np.all(h[100:][back < z * np.log(2) - 1e-5] > 0)
    assert np.all(h[100:][back >= 15 * z] < -1 + 1e-6)
    np.testing.assert_array_equal(np.asarray(presliding_step(jnp.array([0.3]), jnp.array([0.0]), z)), [0.3])
    with pytest.raises(ValueError, match="limit z_max must be positive"):
        presliding_state(x, 0.0)
    with pytest.raises(ValueError, match="forces F >= 0"):
        PreslidingFriction([-1.0], [z])


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(1e-6, 1e-2))
def test_the_term_is_passive_up_to_what_it_stores(seed, scale):
    """Over any motion the work the term absorbs, Σ_k F h_k Δq_k (the torque at each sample times
    the step that led to it), is at least V_N − V_0 with V = ½F z_max h²: the term gives back at
    most what it stored (module docstring). Random walks with steps from far below to far above
    z_max, with reversals."""
    rng = np.random.default_rng(seed)
    steps = scale * rng.standard_normal((300, 3)) * (rng.random((300, 3)) < 0.8)
    q = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    term = PreslidingFriction(rng.uniform(0.1, 2.0, 3), rng.uniform(5e-5, 1e-3, 3))
    h = term.state(q)
    work = float(np.sum(np.asarray(term.torque(h[1:])) * np.diff(q, axis=0)))
    V = np.asarray(term.stored_energy(h))
    # 900 products of O(F·|Δq|) numbers: their rounding is the only slack the inequality has
    assert work >= V[-1] - V[0] - 900 * EPS * float(np.sum(np.abs(np.asarray(term.torque(h[1:])) * np.diff(q, axis=0))) + 1e-300)


def _iiwa_motion(T=6000, seed=0):
    """A smooth 7-joint motion at 1 kHz with many reversals (sums of sines)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * TS
    w, a, ph = rng.uniform(0.5, 2.5, (3, 7)), rng.uniform(0.2, 0.6, (3, 7)), rng.uniform(0, 2 * np.pi, (3, 7))
    arg = w[None] * t[:, None, None] + ph[None]
    q = np.sum(a[None] * np.sin(arg), axis=1)
    dq = np.sum(a[None] * w[None] * np.cos(arg), axis=1)
    ddq = -np.sum(a[None] * w[None] ** 2 * np.sin(arg), axis=1)
    return t, q, dq, ddq


def test_pcls_identifies_presliding_friction_and_the_rule_keeps_it_only_when_it_helps(tmp_path):
    """Torques of the iiwa14 chain with a pre-sliding friction (z_max = 3e-4 rad, F = 40 % of the
    Coulomb level) along a motion with reversals: PC-LS with the term and the true z_max recovers
    F; the rule keeps the term and picks that z_max from its candidates; on torques without it the
    rule leaves it out. The model predicts with the states it is given, its chains carry the term,
    and the model file keeps it (a file without it loads with None)."""
    from lagrangian_gp.baselines import identification as ident
    from lagrangian_gp.io import load

    robot = PinocchioRobot.from_urdf(urdf_path("iiwa14"))
    fv, fc = np.linspace(0.2, 0.8, 7), np.linspace(0.3, 1.2, 7)
    base = chain_from_urdf(urdf_path("iiwa14"), viscous=fv, coulomb=fc)
    t, q, dq, ddq = _iiwa_motion()
    z, F = 3e-4, 0.4 * fc
    h = presliding_state(q, z)
    rng = np.random.default_rng(1)
    idx = np.arange(0, len(t), 4)  # 1500 samples at 250 Hz
    rigid = np.asarray(jax.vmap(base.torque)(q[idx], dq[idx], ddq[idx]))
    tau = rigid + F * h[idx] + 0.02 * rng.standard_normal(rigid.shape)
    m = ident.physically_consistent_least_squares(robot, q[idx], dq[idx], ddq[idx], tau, presliding_limit=z, history=h[idx])
    np.testing.assert_allclose(np.asarray(m.presliding.force), F, atol=0.03)
    clean = rigid + F * h[idx]
    rms = lambda pred: float(np.sqrt(np.mean((pred - clean) ** 2)))  # noqa: E731
    assert rms(m.torque_mean(q[idx], dq[idx], ddq[idx], history=h[idx])) < 0.02
    assert rms(m.torque_mean(q[idx], dq[idx], ddq[idx])) > 0.1  # without the states the term is left out
    assert m.to_chain().presliding is m.presliding and m.to_robot().presliding is m.presliding

    check = ident.presliding_check(robot, q[idx], dq[idx], ddq[idx], tau, lambda lim: presliding_state(q, lim)[idx])
    assert check["kept"] and check["limit_rad"] == z
    plain = rigid + 0.02 * rng.standard_normal(rigid.shape)
    assert not ident.presliding_check(robot, q[idx], dq[idx], ddq[idx], plain, lambda lim: presliding_state(q, lim)[idx])["kept"]

    m.save(tmp_path / "pre.npz")
    back = load(tmp_path / "pre.npz")
    np.testing.assert_array_equal(np.asarray(back.presliding.force), np.asarray(m.presliding.force))
    np.testing.assert_array_equal(np.asarray(back.presliding.limit), np.asarray(m.presliding.limit))
    ident.physically_consistent_least_squares(robot, q[idx], dq[idx], ddq[idx], plain).save(tmp_path / "plain.npz")
    assert load(tmp_path / "plain.npz").presliding is None
    rows = ident.base_parameter_table(m, q[idx], dq[idx], ddq[idx], tau, history=h[idx])
    assert [r["name"] for r in rows if r["name"].endswith("presliding_force")] == [f"joint{j + 1}.presliding_force" for j in range(7)]
    with pytest.raises(ValueError, match="needs both presliding_limit"):
        ident.physically_consistent_least_squares(robot, q[idx], dq[idx], ddq[idx], tau, history=h[idx])


def test_the_observer_carries_the_presliding_state(tmp_path):
    """A two-link chain with a pre-sliding friction; τ_m made so that the discrete momentum
    balance p_k − p_{k−1} = Ts(τ_m + τ_ext − η − F h_k) holds exactly, h from the positions. The
    MO on that chain carries h in its state: its residual converges to τ_ext, streaming step by
    step equals the whole-log run, a rejected sample holds h, and the same chain without the term
    keeps the friction in its residual. The exported steps (StableHLO, ONNX) carry h in their
    state and give the same residual."""
    from lagrangian_gp.exported import export_observer_step

    base = chain_from_urdf(urdf_path("two_link"), viscous=[0.5, 0.3], coulomb=[1.0, 0.6])
    term = PreslidingFriction([0.4, 0.25], [2e-4, 3e-4])
    chain = eqx.tree_at(lambda c: c.presliding, base, term, is_leaf=lambda x: x is None)
    t = np.arange(2000) * TS
    q = np.stack([0.5 * np.sin(2 * t), 0.3 * np.cos(3 * t)], axis=1)
    dq = np.stack([1.0 * np.cos(2 * t), -0.9 * np.sin(3 * t)], axis=1)
    _, p, eta, _ = (np.asarray(a) for a in jax.vmap(base.observer_terms)(q, dq))
    tau_ext = np.array([1.5, -0.7])
    h = presliding_state(q, np.asarray(term.limit))
    tau_m = np.zeros_like(q)
    tau_m[1:] = (p[1:] - p[:-1]) / TS + eta[1:] + np.asarray(term.torque(h[1:])) - tau_ext
    obs = MomentumObserver(chain)
    r = np.asarray(obs.run(t, q, dq, tau_m).r)
    late = t > 0.5  # 20 time constants of the K = 40 MO
    assert np.max(np.abs(r[late] - tau_ext)) < 1e-6
    r_plain = np.asarray(MomentumObserver(base).run(t, q, dq, tau_m).r)
    assert np.max(np.abs(r_plain[late] - tau_ext)) > 0.2  # F of 0.25-0.4 Nm left in the residual

    step = jax.jit(lambda *a: obs.step(*a))
    state = obs.init(t[0], q[0], dq[0])
    assert isinstance(state, PreslidingObserverState)
    rs = [np.zeros(2)]
    for k in range(1, 400):
        state, out = step(state, t[k], q[k], dq[k], tau_m[k])
        rs.append(np.asarray(out.r))
        if k == 200:  # a NaN sample: rejected, the history held
            held, out = step(state, t[k] + 0.5 * TS, np.full(2, np.nan), dq[k], tau_m[k])
            assert not bool(out.valid)
            np.testing.assert_array_equal(np.asarray(held.h), np.asarray(state.h))
            np.testing.assert_array_equal(np.asarray(held.q_prev), np.asarray(state.q_prev))
    # the same recursion in another evaluation order (batched terms against one sample's): the
    # momenta's rounding amplified by 1/Ts and K, over the 400 steps
    np.testing.assert_allclose(np.array(rs), r[:400], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(state.h), h[399], rtol=0, atol=1e-12)
    with pytest.raises(OptionError, match="whose history the observer carries"):
        obs.step(MomentumObserver(base).init(t[0], q[0], dq[0]), t[1], q[1], dq[1], tau_m[1])  # a state without h

    # the exported steps carry (q_prev, h) in their state: the same residual from the files alone
    from lagrangian_gp.exported import load_exported
    from lagrangian_gp.exported_onnx import export_observer_onnx, load_onnx

    export_observer_step(obs, tmp_path / "step.stablehlo", description={})
    export_observer_onnx(obs, tmp_path / "step.onnx", description={})
    for runner in (load_exported(tmp_path / "step.stablehlo"), load_onnx(tmp_path / "step.onnx")):
        r_x, valid = runner.run(t[:400], q[:400], dq[:400], tau_m[:400])
        assert np.all(valid)
        np.testing.assert_allclose(r_x, r[:400], rtol=0, atol=1e-9)  # one step per sample against the batched run, as above
    assert [row.split()[0] for row in load_exported(tmp_path / "step.stablehlo").manifest["functions"]["init"]["outputs"]] == [
        "t_prev", "p_prev", "r", "s", "q_prev", "h"]
    # the detector's exported state carries them too (ONNX here; StableHLO in test_fit_report)
    from lagrangian_gp.detection import ContactDetector, FixedThreshold
    from lagrangian_gp.exported_onnx import export_detector_onnx

    det = ContactDetector(obs, FixedThreshold(1.0), sample_time=TS)  # τ_ext = (1.5, -0.7): joint 1 is a contact
    export_detector_onnx(det, tmp_path / "det.onnx", description={})
    d = load_onnx(tmp_path / "det.onnx")
    assert d.state_names[:6] == ["t_prev", "p_prev", "r", "s", "q_prev", "h"]
    r_d, valid, contact, _, _ = d.run(t[:400], q[:400], dq[:400], tau_m[:400])
    ref = det.run(t[:400], q[:400], dq[:400], tau_m[:400])
    assert np.all(valid) and np.array_equal(contact, np.asarray(ref.contact))
    np.testing.assert_allclose(r_d, np.asarray(ref.r), rtol=0, atol=1e-9)
