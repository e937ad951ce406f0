# SPDX-License-Identifier: MIT
"""The simulated iiwa (a study's simulator) and the identification study on its logs."""

import numpy as np
import pytest

from lagrangian_gp.studies.iiwa_identification import IiwaConfig, iiwa_study
from lagrangian_gp.studies.runner import StudyRunner
from lagrangian_gp.studies.iiwa_sim import (
    IiwaEffects,
    SimulatedIiwa,
    _monotone_friction,
    _stribeck_excess,
    friction_torque,
    ripple_torque,
)


# one xdist worker runs every module on the small iiwa study: they share its fit (study_runner)
pytestmark = pytest.mark.xdist_group("iiwa_study")


@pytest.fixture(scope="session")
def study(study_runner):
    """The small iiwa study (shared with the other study tests through their runner)."""
    return iiwa_study(IiwaConfig(small=True, seed=0), study_runner)


@pytest.fixture(scope="module")
def sim():
    return SimulatedIiwa()


@pytest.mark.slow
def test_simulator_satisfies_rigid_body_identity_plus_documented_effects(study):
    sim, log = study.sim, study.logs["train"]
    fx = sim.effects
    k = np.arange(0, len(log["t"]), 37)
    rb = sim.true_rigid_body()
    q, dq, ddq, dqn = (log[x][k] for x in ("q_true", "dq_true", "ddq_true", "dq_next_true"))
    rhs = rb.torque(q, dq, ddq) + _monotone_friction(dqn, fx)[0] + _stribeck_excess(dq, fx) + ripple_torque(q, dq, fx)
    np.testing.assert_allclose(log["tau_motor"][k] + log["tau_ext"][k], rhs, atol=1e-6)
    # the documented friction = monotone + Stribeck parts; ripple only on joints 2-4
    v = np.linspace(-1, 1, 41)[:, None] * np.ones(7)
    dv, fc, fs = (np.asarray(a) for a in (fx.viscous, fx.coulomb, fx.stribeck))
    documented = dv * v + (fc + (fs - fc) * np.exp(-((v / fx.stribeck_velocity) ** 2))) * np.tanh(v / fx.sign_smoothing)
    np.testing.assert_allclose(friction_torque(v, fx), documented, atol=1e-12)
    np.testing.assert_allclose(_monotone_friction(v, fx)[0] + _stribeck_excess(v, fx), documented, atol=1e-12)
    # the implicit step's ingredients: slope = d value / dq̇ and potential' = value
    h = 1e-7
    val, slope, psi = _monotone_friction(v, fx)
    np.testing.assert_allclose((_monotone_friction(v + h, fx)[0] - _monotone_friction(v - h, fx)[0]) / (2 * h), slope, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose((_monotone_friction(v + h, fx)[2] - _monotone_friction(v - h, fx)[2]) / (2 * h), val, atol=1e-6)
    r = ripple_torque(q, dq, fx)
    assert np.all(r[:, [0, 4, 5, 6]] == 0) and np.all(np.abs(r[:, 1:4]).max(axis=0) > 0.1)
    # integration: q_{k+1} = q_k + Ts dq_{k+1}
    Ts = log["t"][1] - log["t"][0]
    np.testing.assert_allclose(log["q_true"][1:], log["q_true"][:-1] + Ts * log["dq_next_true"][:-1], atol=1e-12)
    # the logged signals are measured: quantised q, noisy torque with offset, derived dq and ddq
    res = fx.encoder_resolution
    assert np.allclose(log["q"] / res, np.round(log["q"] / res))
    noise = log["tau"] - log["tau_motor"] - np.asarray(fx.sensor_offset)
    assert abs(np.std(noise) - fx.sensor_noise_std) < 0.02
    inner = slice(100, -100)
    assert np.sqrt(np.mean((log["dq"] - log["dq_true"])[inner] ** 2)) < 0.02
    assert log["saturation"] < 1.0


def test_simulator_is_seeded_and_rejects_bad_input(sim):
    t = np.arange(50) * 1e-3
    ref = [np.zeros((50, 7))] * 3
    a, b = sim.simulate(t, *ref, seed=3), sim.simulate(t, *ref, seed=3)
    np.testing.assert_array_equal(a["tau"], b["tau"])
    with pytest.raises(ValueError, match="shape"):
        sim.simulate(t, np.zeros((49, 7)), *ref[1:])
    with pytest.raises(ValueError, match="uniformly"):
        sim.simulate(np.r_[t[:-1], 1.0], *ref)


def test_effects_are_documented_values():
    fx = IiwaEffects()
    d = fx.to_dict()
    assert d["ripple_joints"] == [1, 2, 3] and len(d["viscous"]) == 7
    assert all(s >= c for s, c in zip(fx.stribeck, fx.coulomb))


@pytest.mark.slow
def test_pcls_beats_the_vendor_model_on_the_study(study):
    ev = study.eval["val"]
    rms = lambda m: np.sqrt(np.mean((ev[m] - ev["tau"]) ** 2))  # noqa: E731
    assert rms("pcls") < 0.5 * rms("vendor")
    assert study.pcls.physically_consistent


def test_simulate_many_in_worker_processes_gives_the_same_logs(sim, monkeypatch):
    """Runs spread over spawned workers equal the same runs simulated here, bit for bit."""
    import lagrangian_gp.studies.iiwa_sim as S

    t = np.arange(400) * 1e-3
    jobs = []
    for k in range(3):
        q = 0.3 * np.sin(np.outer(t, np.arange(1, 8)) + k)
        dq = 0.3 * np.cos(np.outer(t, np.arange(1, 8)) + k) * np.arange(1, 8)
        ddq = -0.3 * np.sin(np.outer(t, np.arange(1, 8)) + k) * np.arange(1, 8) ** 2
        jobs.append(((t, q, dq, ddq), {"seed": k, "tau_ext": np.full((400, 7), 0.1 * k)}))
    here = S.simulate_many(sim, jobs)  # 1,200 samples: below PARALLEL_MIN_STEPS, in this process
    monkeypatch.setattr(S, "PARALLEL_MIN_STEPS", 0)
    monkeypatch.setattr(S.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)  # two cores, whatever this machine has

    def not_here(*args, **kwargs):
        raise AssertionError("simulated in this process, not in the workers")

    monkeypatch.setattr(S.SimulatedIiwa, "simulate", not_here)  # the spawned workers import the real one
    spread = S.simulate_many(sim, jobs, workers=2)
    streamed = S.iter_simulate_many(sim, jobs)  # one worker: the other core is this process's
    assert not isinstance(streamed, list)
    streamed = list(streamed)
    for logs in (spread, streamed):
        assert len(logs) == 3
        for a, b in zip(here, logs):
            assert set(a) == set(b)
            for key in a:
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_iter_simulate_many_without_workers_simulates_here(sim, monkeypatch, capsys):
    """No worker processes (a sandbox): the runs are simulated in this process, the same logs;
    with one core the iterator simulates each run when it reaches it."""
    import concurrent.futures

    import lagrangian_gp.studies.iiwa_sim as S

    t = np.arange(300) * 1e-3
    q = 0.2 * np.sin(np.outer(t, np.arange(1, 8)))
    dq = 0.2 * np.cos(np.outer(t, np.arange(1, 8))) * np.arange(1, 8)
    ddq = -0.2 * np.sin(np.outer(t, np.arange(1, 8))) * np.arange(1, 8) ** 2
    jobs = [((t, q, dq, ddq), {"seed": k}) for k in range(2)]
    ref = [sim.simulate(*a, **k) for a, k in jobs]
    monkeypatch.setattr(S, "PARALLEL_MIN_STEPS", 0)
    monkeypatch.setattr(S.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)

    def no_pool(*args, **kwargs):
        raise OSError("no /dev/shm")

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", no_pool)
    got = list(S.iter_simulate_many(sim, jobs))
    assert "worker processes unavailable" in capsys.readouterr().out
    monkeypatch.setattr(S.os, "sched_getaffinity", lambda pid: {0}, raising=False)
    calls = []
    real = S.SimulatedIiwa.simulate
    monkeypatch.setattr(S.SimulatedIiwa, "simulate", lambda self, *a, **k: calls.append(1) or real(self, *a, **k))
    lazy = S.iter_simulate_many(sim, jobs)
    assert calls == []  # nothing simulated before the iterator is read
    first = next(lazy)
    assert len(calls) == 1
    for logs in (got, [first, *lazy]):
        for a, b in zip(ref, logs):
            for key in a:
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_simulation_stream_gives_the_same_logs(sim, monkeypatch):
    """Runs prefetched into the open stream (one per simulator, two payloads) are the logs the
    simulators give here; a group not prefetched is submitted when asked for; closing cancels
    the groups not taken."""
    import lagrangian_gp.studies.iiwa_sim as S

    t = np.arange(300) * 1e-3
    q = 0.2 * np.sin(np.outer(t, np.arange(1, 8)))
    dq = 0.2 * np.cos(np.outer(t, np.arange(1, 8))) * np.arange(1, 8)
    ddq = -0.2 * np.sin(np.outer(t, np.arange(1, 8))) * np.arange(1, 8) ** 2
    sims = [S.SimulatedIiwa(payload=S.GRIPPER), sim]
    jobs = [((t, q, dq, ddq), {"seed": 1}), ((t, q, dq, ddq), {"seed": 2, "tau_ext": np.full((300, 7), 0.2)})]
    ref = [s.simulate(*a, **k) for s, (a, k) in zip(sims, jobs)]
    monkeypatch.setattr(S.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)

    def not_here(*args, **kwargs):
        raise AssertionError("simulated in this process, not in the worker")

    monkeypatch.setattr(S.SimulatedIiwa, "simulate", not_here)
    runner = StudyRunner()
    stream = runner.open_stream()
    try:
        assert stream.workers == 1
        S.prefetch(stream, "a", sims, jobs)
        S.prefetch(stream, "unused", sim, jobs[:1])
        got = list(S.simulations("a", sims, jobs, stream=stream))
        asked = list(S.simulations("b", sims[1], jobs[1:], stream=stream))  # not prefetched: submitted now
        assert "a" not in stream and "unused" in stream
    finally:
        runner.close()
    assert runner.stream is None and "unused" not in stream
    for a, b in zip(ref + ref[1:], got + asked):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    with pytest.raises(ValueError, match="2 simulators for 1 jobs"):
        S.simulate_many(sims, jobs[:1])


def test_result_or_here_falls_back_to_this_process():
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    from lagrangian_gp.studies.iiwa_sim import result_or_here

    done, broken = Future(), Future()
    done.set_result("worker")
    broken.set_exception(BrokenProcessPool("killed"))
    assert result_or_here(done, lambda: "here") == "worker"
    assert result_or_here(broken, lambda x: f"here {x}", 1) == "here 1"
    assert result_or_here(None, lambda: "here") == "here"  # no worker processes
    failed = Future()
    failed.set_exception(ValueError("a bug in the work itself"))
    with pytest.raises(ValueError):  # not hidden by a rerun
        result_or_here(failed, lambda: "here")


def test_drive_effects_satisfy_their_identity_and_dissipate():
    """With the drive effects on, the simulator's identity gains the step's friction coefficients
    (warm-up scale, load-dependent Coulomb on |τ_m|) and the Dahl pre-sliding torque; the load
    friction dissipates, the pre-sliding part stores at most ½ k_z z_max² per joint, the logged
    torque lags by the stated delay, and with the effects off nothing changes."""
    from lagrangian_gp.data import FourierTrajectory

    fx = IiwaEffects.with_drive_effects(thermal_time_s=2.0)
    sim = SimulatedIiwa(fx)
    rng = np.random.default_rng(4)
    traj = FourierTrajectory(rng.uniform(-0.4, 0.4, 7), 0.6 * rng.standard_normal((7, 3)), 0.6 * rng.standard_normal((7, 3)), 2.0)
    t = np.arange(3000) * 1e-3
    ref = traj.evaluate(t)
    log = sim.simulate(t, *ref, seed=1)
    k = np.arange(0, len(t), 13)
    q, dq, ddq, dqn = (log[x][k] for x in ("q_true", "dq_true", "ddq_true", "dq_next_true"))
    s = log["friction_scale"][k][:, None]
    from lagrangian_gp.studies.iiwa_sim import _monotone_friction_slope

    mono = _monotone_friction_slope(dqn, fx, s * np.asarray(fx.viscous), log["coulomb_effective"][k])[0]
    rhs = sim.true_rigid_body().torque(q, dq, ddq) + mono + _stribeck_excess(dq, fx) + ripple_torque(q, dq, fx) + log["presliding"][k]
    np.testing.assert_allclose(log["tau_motor"][k] + log["tau_ext"][k], rhs, atol=1e-6)
    # the warm-up: friction falls by the stated fraction with the stated time constant
    np.testing.assert_allclose(log["friction_scale"][[0, -1]], [1.0, 1 - 0.25 * (1 - np.exp(-t[-1] / 2.0))], rtol=1e-12)
    # the load friction's power is dissipated: (f_c,eff − s f_c)·tanh(q̇/ε)·q̇ ≥ 0
    extra = (log["coulomb_effective"] - log["friction_scale"][:, None] * np.asarray(fx.coulomb)) * np.tanh(log["dq_next_true"] / fx.sign_smoothing)
    assert np.all(extra * log["dq_next_true"] >= -1e-12) and np.all(log["coulomb_effective"] >= log["friction_scale"][:, None] * np.asarray(fx.coulomb))
    # pre-sliding: bounded by its saturation torque; the work done on it never below −½ k z_max²
    F = log["presliding"]
    assert np.all(np.abs(F) <= np.asarray(fx.presliding_torque) * (1 + 1e-12))
    work = np.cumsum(F[:-1] * np.diff(log["q_true"], axis=0), axis=0)  # F_k acts over the step q_k → q_k+1
    storage = 0.5 * np.asarray(fx.presliding_torque) * np.asarray(fx.presliding_limit)
    assert np.all(work.min(axis=0) >= -storage - 1e-9)
    # the delay: the logged torque is the motor torque 2 samples earlier (noise and offset aside)
    lag = log["tau"] - np.asarray(fx.sensor_offset)
    assert np.std(lag[10:] - log["tau_motor"][8:-2]) < np.std(lag[10:] - log["tau_motor"][10:])
    assert not IiwaEffects().has_drive_effects and fx.has_drive_effects
    # one effect at a time: that one as with_drive_effects sets it, every other off
    full = IiwaEffects.with_drive_effects()
    fields = {"load_friction": ("load_friction",), "presliding": ("presliding_limit", "presliding_torque"),
              "thermal": ("thermal_drift",), "delay": ("torque_delay_s",)}
    assert set(fields) == set(IiwaEffects.DRIVE_EFFECTS)
    for name in IiwaEffects.DRIVE_EFFECTS:
        one = IiwaEffects.only(name)
        for other, names in fields.items():
            for f in names:
                want = getattr(full, f) if other == name else (0.0 if f == "thermal_drift" or f == "torque_delay_s" else (0.0,) * 7)
                assert getattr(one, f) == want, (name, f)
    with pytest.raises(ValueError, match="unknown drive effect"):
        IiwaEffects.only("backlash")


def test_a_runner_computes_a_study_once_and_runners_are_apart():
    """StudyRunner.shared: one computation per runner and configuration; another runner (or
    another configuration) computes its own."""
    calls = []

    def study(runner, cfg):
        calls.append((id(runner), cfg))
        return {"cfg": cfg}

    with StudyRunner() as a, StudyRunner() as b:
        assert a.shared(study, 1) is a.shared(study, 1)
        assert a.shared(study, 2) is not a.shared(study, 1)
        assert b.shared(study, 1) is not a.shared(study, 1)
    assert calls == [(id(a), 1), (id(a), 2), (id(b), 1)]
    a.close()
    assert a.shared(study, 1) == {"cfg": 1} and len(calls) == 4  # closed: its results dropped
