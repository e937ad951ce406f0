# SPDX-License-Identifier: MIT
"""DeLaN, the neural-network peer: a mechanical system by construction (M ≻ 0 everywhere, the
Euler-Lagrange torque of its energies, dissipative friction), trained to the best held-out epoch,
and saved and loaded like every model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from two_link_logs import multisine_motion

import lagrangian_gp as lgp
from lagrangian_gp.baselines import DeLaN, fit_delan
from lagrangian_gp.baselines.delan import held_out_rows
from lagrangian_gp.errors import ModelFileError, OptionError
from lagrangian_gp.records import read_record, write_record

EPS = np.finfo(np.float64).eps


@pytest.fixture(scope="module")
def trained():
    t, q, dq, ddq, tau, rng = multisine_motion(8, 200.0, 0)
    model = fit_delan(q, dq, ddq, tau + 0.05 * rng.standard_normal(q.shape), epochs=150, patience=150, batch=64)
    return model, multisine_motion(8, 200.0, 1)


def test_the_mass_matrix_is_positive_definite_everywhere(trained):
    """M = m (L Lᵀ + ε I) with a positive diagonal of L: positive definite at states far outside
    the training motion too (q up to 10 rad, the data within about 1)."""
    model, _ = trained
    q = np.random.default_rng(0).uniform(-10, 10, (200, 2))
    M = np.asarray(model.mass_matrix(q))
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), rtol=0, atol=10 * EPS * np.abs(M).max())
    assert np.linalg.eigvalsh(M)[:, 0].min() > 0


def test_the_torque_is_the_euler_lagrange_operator_of_its_energies(trained):
    """τ = M q̈ + Ṁ q̇ − ∂T/∂q + ∂V/∂q + τ_f, each term written out here by autodiff, against the
    robot's torque (the package's mechanics); q̇ᵀτ_f ≥ 0 (dissipative friction)."""
    model, _ = trained
    robot = model.robot
    rng = np.random.default_rng(1)
    q, dq, ddq = (jnp.asarray(rng.uniform(-2, 2, 2)) for _ in range(3))
    M = jax.hessian(robot.kinetic_energy, argnums=1)(q, dq)
    Mdot = jax.jvp(lambda x: jax.hessian(robot.kinetic_energy, argnums=1)(x, dq), (q,), (dq,))[1]
    want = M @ ddq + Mdot @ dq - jax.grad(robot.kinetic_energy)(q, dq) + jax.grad(robot.potential_energy)(q) + robot.friction(dq)
    got = robot.torque(q, dq, ddq)
    # the same derivatives in another order: rounding of a few dozen products of O(|τ|) terms
    np.testing.assert_allclose(got, want, rtol=0, atol=1e3 * EPS * float(jnp.abs(want).max() + 1))
    v = jnp.asarray(rng.uniform(-3, 3, (500, 2)))
    assert float(jnp.min(jnp.sum(v * jax.vmap(robot.friction)(v), axis=1))) >= 0


def test_unforced_motion_never_gains_energy(trained):
    """Released from rest away from equilibrium with τ = 0, the total energy T + V never rises
    (RK4, 1 ms, 1 s): passivity of the learned system, up to the integrator's error."""
    model, _ = trained
    robot = model.robot

    def f(x):
        q, dq = x[:2], x[2:]
        return jnp.concatenate([dq, robot.forward_dynamics(q, dq, jnp.zeros(2))])

    def rk4(x, _):
        h = 1e-3
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, robot.total_energy(x[:2], x[2:])

    x0 = jnp.array([0.8, -0.5, 0.0, 0.0])
    _, E = jax.lax.scan(rk4, x0, None, length=1000)
    E0 = float(robot.total_energy(x0[:2], x0[2:]))
    assert np.all(np.isfinite(np.asarray(E)))
    assert float(np.max(np.diff(np.concatenate([[E0], np.asarray(E)])))) <= 1e-6 * max(abs(E0), 1.0)


def test_it_learns_a_two_link_arm_on_new_motion(trained):
    """Trained on 8 s of one excitation, it predicts another excitation of the same arm to a
    small fraction of the torque, and reports its epochs (the best held-out one is kept)."""
    model, (t, q, dq, ddq, tau, _) = trained
    rms = np.sqrt(np.mean((np.asarray(model.torque_mean(q, dq, ddq)) - tau) ** 2))
    assert rms < 0.1 * np.sqrt(np.mean(tau**2))
    info = model.info
    assert 1 <= info["best_epoch"] <= info["epochs_run"] <= 150 and info["held_out_rows"] == int(held_out_rows(1600).sum())
    assert np.isfinite(info["held_out_rms_Nm"])


def test_a_delan_travels_through_its_file(trained, tmp_path):
    model, (t, q, dq, ddq, tau, _) = trained
    model.save(tmp_path / "d.npz")
    back = lgp.load(tmp_path / "d.npz")
    assert isinstance(back, DeLaN) and back.kind == "delan" and back.info == model.info
    np.testing.assert_array_equal(np.asarray(back.torque_mean(q, dq, ddq)), np.asarray(model.torque_mean(q, dq, ddq)))
    rec = read_record(tmp_path / "d.npz")
    rec.header["depth"] = 3  # a file whose arrays do not match its architecture
    write_record(tmp_path / "bad.npz", rec)
    with pytest.raises(ModelFileError, match="DeLaN"):
        lgp.load(tmp_path / "bad.npz")


def test_bad_training_input_is_refused():
    t, q, dq, ddq, tau, _ = multisine_motion(1, 10.0, 0)
    with pytest.raises(OptionError, match="at least 20 rows"):
        fit_delan(q, dq, ddq, tau)
    t, q, dq, ddq, tau, _ = multisine_motion(2, 50.0, 0)
    with pytest.raises(OptionError, match="epochs, patience, batch, width and depth >= 1"):
        fit_delan(q, dq, ddq, tau, epochs=0)
