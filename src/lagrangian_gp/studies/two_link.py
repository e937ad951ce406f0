# SPDX-License-Identifier: MIT
r"""Two-link arm study (paper Sec. V-A, Fig. 4-5; the arm of Spong, Hutchinson, Vidyasagar, p. 164).

The planar elbow arm with gravity and unit damping; D = 34 noisy training samples:
a 5×5 grid q ∈ [−1, 1]² at dq = (−1, 1), ddq = (4, 4), plus a 3×3 grid dq ∈ [−1, 1]² at
q = ddq = 0. Hyperparameters by torque least squares on a 6×6 grid q ∈ [−1.25, 1.25]² at
dq = (1.5, 0), ddq = 0 (the authors' set-up). The L-GP has a zero prior mean (the paper does
not state one), so everything it knows about M, g and friction comes from the 34 samples.
A standard SE-ARD GP on the same data is the black-box baseline.

Deviation from the authors' design (``design="identifiable"``, the default). In the authors'
set the 25 grid samples all share dq = (−1, 1) and ddq = (4, 4). Then M(q)·ddq and g(q) are both
functions of q alone and the data cannot tell them apart: with the correct operator kernel the
posterior trades mass for gravity and M̂ loses positive definiteness (``docs/theory.md``,
"Corrections"). The default keeps the same 34 samples, grids and noise but draws each
grid sample's dq ∈ [−1, 1]² and ddq ∈ [−4, 4]² (and the validation grid's, in [−1.5, 1.5]² and
[−4, 4]²) from the seed. ``design="authors"`` reproduces the printed set.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import mechanics
from ..baselines import fit_segp
from ..fitting import fit
from ..robots.analytic import TwoLinkArm
from .runner import StudyRunner, runner_or_new

__all__ = ["TwoLinkConfig", "make_data", "fitted_models", "run_fig4", "run_fig5"]


@dataclasses.dataclass(frozen=True)
class TwoLinkConfig:
    seed: int = 0
    sigma_tau: float = 0.1  # Nm, torque-noise standard deviation (authors' code)
    sigma_ddq: float = float(np.pi / 180)  # rad/s², acceleration-noise std (authors' code)
    n_test: int = 400  # held-out random states for the torque RMS
    grid: int = 41  # eigenvalue grid per axis over [−π/2, π/2]²
    max_iter: int = 150
    sim_dt: float = 0.01  # s
    sim_T: float = 10.0  # s
    a0: tuple = (0.25, 0.5, 1.0, 1.5)  # rad, initial conditions q(0) = a0·1
    small: bool = False  # CI size: fewer grid points, iterations and steps
    design: str = "identifiable"  # or "authors": the authors' fixed dq, ddq (see module doc)

    def sized(self):
        if not self.small:
            return self
        return dataclasses.replace(self, n_test=100, grid=11, max_iter=15, sim_T=2.0, a0=(0.5, 1.0))


def make_data(cfg: TwoLinkConfig, robot: TwoLinkArm | None = None):
    """Training, hyperparameter-validation and held-out test sets (q, dq, ddq, tau)."""
    robot = robot or TwoLinkArm()
    rng = np.random.default_rng(cfg.seed)
    if cfg.design not in ("identifiable", "authors"):
        raise ValueError(f"design must be 'identifiable' or 'authors', got {cfg.design!r}.")
    g5 = np.linspace(-1, 1, 5)
    q_a = np.array([(a, b) for a in g5 for b in g5])
    if cfg.design == "authors":
        dq_a = np.tile([-1.0, 1.0], (25, 1))
        ddq_a = np.tile([4.0, 4.0], (25, 1))
    else:
        dq_a = rng.uniform(-1.0, 1.0, (25, 2))
        ddq_a = rng.uniform(-4.0, 4.0, (25, 2))
    g3 = np.linspace(-1, 1, 3)
    dq_b = np.array([(a, b) for a in g3 for b in g3])
    q_b = np.zeros((9, 2))
    ddq_b = np.zeros((9, 2))
    train = (np.vstack([q_a, q_b]), np.vstack([dq_a, dq_b]), np.vstack([ddq_a, ddq_b]))
    g6 = np.linspace(-1.25, 1.25, 6)
    q_v = np.array([(a, b) for a in g6 for b in g6])
    if cfg.design == "authors":
        val = (q_v, np.tile([1.5, 0.0], (36, 1)), np.zeros((36, 2)))
    else:
        val = (q_v, rng.uniform(-1.5, 1.5, (36, 2)), rng.uniform(-4.0, 4.0, (36, 2)))
    test = (
        rng.uniform(-1, 1, (cfg.n_test, 2)),
        rng.uniform(-1.5, 1.5, (cfg.n_test, 2)),
        rng.uniform(-4, 4, (cfg.n_test, 2)),
    )
    tq = jax.jit(jax.vmap(robot.torque))

    def noisy(q, dq, ddq):
        tau = np.asarray(tq(q, dq, ddq)) + cfg.sigma_tau * rng.standard_normal(q.shape)
        ddq_m = ddq + cfg.sigma_ddq * rng.standard_normal(q.shape)
        return q, dq, ddq_m, tau

    test_clean = (*test, np.asarray(tq(*test)))
    return noisy(*train), noisy(*val), test_clean


def fitted_models(cfg: TwoLinkConfig, runner: StudyRunner | None = None):
    """Fit the L-GP (torque least squares on the validation grid) and the SE-GP baseline. Computed once per ``runner``
    (:class:`~lagrangian_gp.studies.runner.StudyRunner`)."""
    return runner_or_new(runner).shared(_fitted_models, cfg)


def _fitted_models(runner: StudyRunner, cfg: TwoLinkConfig):
    cfg = cfg.sized()
    robot = TwoLinkArm()
    train, val, test = make_data(cfg, robot)
    model = fit(
        *train,
        noise_tau=cfg.sigma_tau**2,
        noise_ddq=cfg.sigma_ddq**2,
        friction="diagonal",
        method="lsq",
        validation=val,
        max_iter=cfg.max_iter,
        seed=cfg.seed,
        progress=True,
    )
    segp = fit_segp(*train, max_iter=cfg.max_iter * 2)
    return robot, model, segp, train, val, test


def _grid(cfg, lim=np.pi / 2):
    g = np.linspace(-lim, lim, cfg.grid)
    Q1, Q2 = np.meshgrid(g, g, indexing="ij")
    return Q1, Q2, np.stack([Q1.ravel(), Q2.ravel()], axis=1)


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def run_fig4(cfg: TwoLinkConfig, runner: StudyRunner | None = None):
    """Eigenvalues of M̂ against the true M on [−π/2, π/2]², plus structure metrics."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    robot, model, segp, train, val, test = fitted_models(cfg, runner)
    cfg = cfg.sized()
    Q1, Q2, Q = _grid(cfg)
    M_hat = np.asarray(model.mass_matrix(Q))
    M_true = np.asarray(jax.vmap(robot.mass_matrix)(jnp.asarray(Q)))
    e_hat = np.linalg.eigvalsh(0.5 * (M_hat + np.swapaxes(M_hat, 1, 2)))
    e_true = np.linalg.eigvalsh(M_true)
    inside = np.all(np.abs(Q) <= 1.0, axis=1)
    err = np.abs(e_hat - e_true)

    # skew-symmetry of dM̂/dt − 2Ĉ at random states, dM̂/dt by central differences along dq
    rng = np.random.default_rng(cfg.seed + 1)
    qs = rng.uniform(-np.pi / 2, np.pi / 2, (50, 2))
    dqs = rng.uniform(-2, 2, (50, 2))
    h = 1e-5
    dM = (np.asarray(model.mass_matrix(qs + h * dqs)) - np.asarray(model.mass_matrix(qs - h * dqs))) / (2 * h)
    N = dM - 2 * np.asarray(model.coriolis_matrix(qs, dqs))
    skew_res = float(np.max(np.abs(N + np.swapaxes(N, 1, 2))))

    tau_lgp = np.asarray(model.torque(*test[:3]).mean)
    tau_se = np.asarray(segp.torque(*test[:3]).mean)
    metrics = {
        "lgp": {
            "mass_eig_min_grid_kgm2": float(e_hat.min()),
            "mass_eig_abserr_max_inside_kgm2": float(err[inside].max()),
            "mass_eig_abserr_max_outside_kgm2": float(err[~inside].max()),
            "mass_eig_relerr_rms_inside_1": _rms(err[inside] / e_true[inside]),
            "mass_eig_relerr_rms_outside_1": _rms(err[~inside] / e_true[~inside]),
            "mass_asym_max_grid_kgm2": float(np.max(np.abs(M_hat - np.swapaxes(M_hat, 1, 2)))),
            "skew_residual_max_random_kgm2ps": skew_res,
            "torque_rms_test_Nm": _rms(tau_lgp - test[3]),
            "fit_objective_validation_Nm2": model.info.get("objective"),
        },
        "segp": {"torque_rms_test_Nm": _rms(tau_se - test[3])},
        "true": {"mass_eig_min_grid_kgm2": float(e_true.min())},
        "setup": {
            "n_train": int(train[0].shape[0]),
            "n_test": int(test[0].shape[0]),
            "grid_points": int(Q.shape[0]),
            "training_domain_rad": [-1.0, 1.0],
            "grid_domain_rad": [-np.pi / 2, np.pi / 2],
            "hyperparameter_method": model.info.get("method"),
            "seed": cfg.seed,
        },
    }

    fig = plt.figure(figsize=(11, 4.6))
    for k in range(2):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        ax.plot_surface(Q1, Q2, e_hat[:, k].reshape(Q1.shape), cmap="viridis", alpha=0.85)
        ax.plot_wireframe(Q1, Q2, e_true[:, k].reshape(Q1.shape), color="k", linewidth=0.5)
        ax.set_xlabel("q1 [rad]")
        ax.set_ylabel("q2 [rad]")
        ax.set_title(f"eigenvalue {k + 1} of M [kg m²]\nL-GP (surface) vs true (wire)")
    ax = fig.add_subplot(1, 3, 3)
    im = ax.pcolormesh(Q1, Q2, err.max(axis=1).reshape(Q1.shape), shading="auto", cmap="magma")
    ax.add_patch(plt.Rectangle((-1, -1), 2, 2, fill=False, ec="w", ls="--", label="training domain"))
    ax.plot(train[0][:, 0], train[0][:, 1], "c.", ms=4, label="training q")
    ax.set_xlabel("q1 [rad]")
    ax.set_ylabel("q2 [rad]")
    ax.set_title("max |eigenvalue error| [kg m²]")
    ax.legend(loc="lower left", fontsize=7)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    arrays = {"q_grid": Q, "eig_lgp": e_hat, "eig_true": e_true, "M_lgp": M_hat, "M_true": M_true}
    return metrics, {"fig4_mass_eigenvalues": fig}, arrays


def run_fig5(cfg: TwoLinkConfig, runner: StudyRunner | None = None):
    """Gravity estimate and the unforced learned dynamics from q(0) = a0·1 with its energy."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    robot, model, segp, train, val, test = fitted_models(cfg, runner)
    cfg = cfg.sized()
    Q1, Q2, Q = _grid(cfg)
    g_hat = np.asarray(model.gravity(Q))
    g_true = np.asarray(jax.vmap(robot.gravity)(jnp.asarray(Q)))
    V_hat = np.asarray(model.potential_energy(Q))
    V_true = np.asarray(jax.vmap(robot.potential_energy)(jnp.asarray(Q)))
    inside = np.all(np.abs(Q) <= 1.0, axis=1)

    n_steps = int(round(cfg.sim_T / cfg.sim_dt))
    t = np.arange(n_steps + 1) * cfg.sim_dt
    true_sim = jax.jit(
        lambda q0: mechanics.rk4_rollout(
            robot.forward_dynamics, q0, jnp.zeros(2), cfg.sim_dt, jnp.zeros((n_steps, 2))
        )
    )
    sims, per_a0 = {}, {}
    for a0 in cfg.a0:
        q0 = np.full(2, a0)
        q_l, dq_l = (np.asarray(x) for x in model.simulate(q0, np.zeros(2), dt=cfg.sim_dt, n_steps=n_steps))
        q_t, dq_t = (np.asarray(x) for x in true_sim(jnp.asarray(q0)))
        E_l = np.asarray(model.kinetic_energy(q_l, dq_l)) + np.asarray(model.potential_energy(q_l))
        E_t = np.asarray(jax.vmap(robot.total_energy)(jnp.asarray(q_t), jnp.asarray(dq_t)))
        sims[a0] = (q_l, q_t, E_l, E_t)
        per_a0[f"a0_{a0:g}"] = {
            "q_rms_sim_rad": _rms(q_l - q_t),
            # largest rise of the energy above its running minimum: 0 for a passive system
            "energy_increase_max_sim_J": float(np.max(E_l - np.minimum.accumulate(E_l))),
            "energy_final_sim_J": float(E_l[-1]),
            "energy_initial_sim_J": float(E_l[0]),
        }
    metrics = {
        "lgp": {
            "gravity_err_rms_inside_Nm": _rms(g_hat[inside] - g_true[inside]),
            "gravity_err_rms_outside_Nm": _rms(g_hat[~inside] - g_true[~inside]),
            "potential_min_grid_J": float(V_hat.min()),
            "potential_err_rms_inside_J": _rms(V_hat[inside] - V_true[inside]),
            "energy_increase_max_sim_J": max(v["energy_increase_max_sim_J"] for v in per_a0.values()),
            "simulations": per_a0,
        },
        "true": {"potential_min_grid_J": float(V_true.min())},
        "setup": {"dt_s": cfg.sim_dt, "T_s": cfg.sim_T, "a0_rad": list(cfg.a0), "integrator": "RK4"},
    }

    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    for k in range(2):
        ax = axes[0, k]
        im = ax.pcolormesh(Q1, Q2, g_hat[:, k].reshape(Q1.shape), shading="auto", cmap="coolwarm")
        ax.contour(Q1, Q2, g_true[:, k].reshape(Q1.shape), colors="k", linewidths=0.6)
        ax.add_patch(plt.Rectangle((-1, -1), 2, 2, fill=False, ec="g", ls="--"))
        ax.set_title(f"ĝ{k + 1}(q) [Nm] (colour) vs true (contours)")
        ax.set_xlabel("q1 [rad]")
        ax.set_ylabel("q2 [rad]")
        fig.colorbar(im, ax=ax)
    ax = axes[0, 2]
    im = ax.pcolormesh(Q1, Q2, V_hat.reshape(Q1.shape), shading="auto", cmap="viridis")
    ax.contour(Q1, Q2, V_true.reshape(Q1.shape), colors="w", linewidths=0.6)
    ax.set_title("potential Ĝ(q) [J] vs true (contours)")
    fig.colorbar(im, ax=ax)
    for a0, (q_l, q_t, E_l, E_t) in sims.items():
        (line,) = axes[1, 0].plot(t, q_l[:, 0], label=f"a0={a0:g}")
        axes[1, 0].plot(t, q_t[:, 0], ":", color=line.get_color())
        axes[1, 1].plot(t, q_l[:, 1], color=line.get_color())
        axes[1, 1].plot(t, q_t[:, 1], ":", color=line.get_color())
        axes[1, 2].plot(t, E_l, color=line.get_color())
        axes[1, 2].plot(t, E_t, ":", color=line.get_color())
    axes[1, 0].set_title("q1(t): L-GP (solid) vs true (dotted)")
    axes[1, 1].set_title("q2(t)")
    axes[1, 2].set_title("total energy T̂ + Ĝ [J]")
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    axes[1, 0].legend(fontsize=7)
    fig.tight_layout()
    arrays = {"q_grid": Q, "g_lgp": g_hat, "g_true": g_true, "V_lgp": V_hat, "V_true": V_true, "t": t}
    for a0, (q_l, q_t, E_l, E_t) in sims.items():
        arrays[f"q_lgp_a0_{a0:g}"] = q_l
        arrays[f"q_true_a0_{a0:g}"] = q_t
        arrays[f"E_lgp_a0_{a0:g}"] = E_l
    return metrics, {"fig5_gravity_and_passivity": fig}, arrays
