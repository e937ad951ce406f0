# SPDX-License-Identifier: MIT
r"""Momentum observers on the two-link arm (a small Table I before the iiwa exists).

The true arm (:class:`~lagrangian_gp.robots.TwoLinkArm`, unit damping) tracks
q_d(t) = 0.6·sin(2π·0.4 t + φ) (inside the L-GP's training domain) with a computed-torque
controller on the true model, simulated with RK4 at 1 kHz. The logged motor torque has
N(0, 0.05²) Nm sensor noise and the logged velocities N(0, 1e-3²) rad/s noise. Three external
torques act on the arm: none (``free``), a step of (2, −1) Nm at t = 1 s (``step``) and a
sinusoid (1.5 sin 2πt, cos 2πt) Nm (``sine``). Observers (Table II gains: static 40 I,
K_D = 20 I, K₁ = K₂ = K₃ = 20 I):

* ``true``: classical MO on the exact model;
* ``nominal_mo``: classical MO on a misspecified parametric model (masses (1.5, 0.5) kg,
  lengths (1.5, 0.5) m, damping (0.5, 1.5): the authors' misspecified prior);
* ``lgp_mo_static``, ``lgp_mo_adaptive``, ``lgp_pdmo_static``, ``lgp_pdmo_adaptive``: on the
  two-link L-GP of ``fig4`` (34 samples, zero prior mean), the adaptive ones with Σ_τ at the
  observer's own acceleration estimate.

Errors r − τ_ext are evaluated after a 0.2 s start-up transient: RMS over joints and time,
STD per joint averaged over joints.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import bounds as B
from ..observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver
from ..observers import theory as th
from ..options import ADAPTIVE_GAIN, DERIVATIVE_GAIN, STATIC_GAIN
from ..robots.analytic import TwoLinkArm
from .bounds_study import two_link_bound_constants
from .runner import StudyRunner, runner_or_new
from .two_link import TwoLinkConfig, fitted_models

__all__ = ["simulate_two_link_log", "run_observer_two_link", "model_error_bounds"]

SCENARIOS = ("free", "step", "sine")


def _tau_ext(name, t):
    if name == "free":
        return np.zeros((len(t), 2))
    if name == "step":
        return np.where(t[:, None] >= 1.0, np.array([2.0, -1.0])[None], 0.0)
    return np.stack([1.5 * np.sin(2 * np.pi * t), np.cos(2 * np.pi * t)], axis=1)


def simulate_two_link_log(T: float, scenario: str, seed: int = 0, dt: float = 1e-3):
    """Closed-loop computed-torque tracking of the true arm; returns a dict of logged arrays.

    ``q``, ``dq`` (with noise) and ``tau_m`` (with noise) are what an observer sees; ``dq_true``
    and ``ddq_true`` (the simulator's own) are kept for the model-error bounds Δ and Δ̃.
    """
    robot = TwoLinkArm()
    n_steps = int(round(T / dt))
    t = np.arange(n_steps + 1) * dt
    w, phase = 2 * np.pi * 0.4, np.array([0.0, 1.0])
    tau_ext = _tau_ext(scenario, t)

    def ref(tk):
        qd = 0.6 * jnp.sin(w * tk + phase)
        return qd, 0.6 * w * jnp.cos(w * tk + phase), -0.6 * w**2 * jnp.sin(w * tk + phase)

    def control(tk, q, dq):
        qd, dqd, ddqd = ref(tk)
        a = ddqd + 100.0 * (qd - q) + 20.0 * (dqd - dq)
        return robot.torque(q, dq, a)

    def step(state, x):
        tk, te = x
        q, dq = state
        tau_m = control(tk, q, dq)
        f = lambda q_, dq_: (dq_, robot.forward_dynamics(q_, dq_, tau_m + te))  # noqa: E731
        k1 = f(q, dq)
        k2 = f(q + 0.5 * dt * k1[0], dq + 0.5 * dt * k1[1])
        k3 = f(q + 0.5 * dt * k2[0], dq + 0.5 * dt * k2[1])
        k4 = f(q + dt * k3[0], dq + dt * k3[1])
        qn = q + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        dqn = dq + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        return (qn, dqn), (q, dq, tau_m, robot.forward_dynamics(q, dq, tau_m + te))

    q0, dq0, _ = ref(0.0)
    _, (q, dq, tau_m, ddq) = jax.jit(lambda xs: jax.lax.scan(step, (q0, dq0), xs))((jnp.asarray(t), jnp.asarray(tau_ext)))
    rng = np.random.default_rng(seed)
    return {
        "t": t,
        "q": np.asarray(q),
        "dq": np.asarray(dq) + 1e-3 * rng.standard_normal((len(t), 2)),
        "tau_m": np.asarray(tau_m) + 0.05 * rng.standard_normal((len(t), 2)),
        "tau_ext": tau_ext,
        "dq_true": np.asarray(dq),
        "ddq_true": np.asarray(ddq),
    }


def model_error_bounds(robot, model, log, consts, *, every: int = 20) -> dict:
    r"""Δ and Δ̃ of Theorems 1-2 for one log, from the bounds module.

    * Δ = max_t Δ(x(t)) of Lemma 2 (λ_max form, the domain's covering constants ``consts``) at
      the simulator's true states x = (q, dq, ddq);
    * Δ̃ = max_t ϱ(x(t))·‖ẋ(t)‖ of the derivative bound (App. C), on the finite set of every
      ``every``-th sample (β for the finite set, output dimension n·3n), ẋ = (dq, ddq, d³q) with
      d³q by central differences of the true ddq.

    Also returns the true model errors ‖τ̃‖ and ‖dτ̃/dt‖ (max over the log) for comparison.
    """
    q, dq, ddq = log["q"], log["dq_true"], log["ddq_true"]
    Delta_t, mean, _ = B.trajectory_bound(model, q, dq, ddq, consts)
    tau_true = np.asarray(jax.vmap(robot.torque)(q, dq, ddq))
    err = tau_true - mean
    dt = float(log["t"][1] - log["t"][0])
    rates = B.derivative_bound_along(model, log["t"], q, dq, ddq, np.arange(0, len(q), every), consts.delta)
    derr = np.gradient(err, dt, axis=0)
    return {
        "Delta_Nm": float(Delta_t.max()),
        "Delta_dot_Nmps": float(rates.max()),
        "error_max_Nm": float(np.linalg.norm(err, axis=1).max()),
        "error_dot_max_Nmps": float(np.linalg.norm(derr, axis=1)[1:-1].max()),
    }


def run_observer_two_link(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    cfg = TwoLinkConfig(seed=seed, small=small)
    robot, model, *_ = fitted_models(cfg, runner)
    T = 2.0 if small else 6.0
    nominal = TwoLinkArm(m1=1.5, m2=0.5, l1=1.5, l2=0.5, lc1=0.75, lc2=0.25, I1=1.5 * 1.5**2 / 3, I2=0.5 * 0.5**2 / 3, damping=(0.5, 1.5))
    observers = {
        "true": MomentumObserver(TwoLinkArm()),
        "nominal_mo": MomentumObserver(nominal),
        "lgp_mo_static": MomentumObserver(model),
        "lgp_mo_adaptive": MomentumObserver(model, CovarianceAdaptiveGain()),
        "lgp_pdmo_static": PDMomentumObserver(model),
        "lgp_pdmo_adaptive": PDMomentumObserver(model, CovarianceAdaptiveGain()),
    }
    metrics = {k: {} for k in observers}
    logs, res = {}, {}
    for sc in SCENARIOS:
        log = simulate_two_link_log(T, sc, seed=seed)
        logs[sc] = log
        keep = log["t"] >= 0.2
        for name, obs in observers.items():
            out = obs.run(log["t"], log["q"], log["dq"], log["tau_m"])
            r = np.asarray(out.r)
            err = (r - log["tau_ext"])[keep]
            metrics[name][f"rms_{sc}_Nm"] = float(np.sqrt(np.mean(err**2)))
            metrics[name][f"std_{sc}_Nm"] = float(np.mean(np.std(err, axis=0)))
            if obs.gain.needs_covariance:
                ev = np.linalg.eigvalsh(np.asarray(out.gain))
                metrics[name][f"gain_min_{sc}_1"] = float(ev.min())
                metrics[name][f"gain_max_{sc}_1"] = float(ev.max())
            res[(sc, name)] = r
    consts, _ = two_link_bound_constants(robot, model, small=small, seed=seed)
    k_low, k_high = th.lemma3_bounds(ADAPTIVE_GAIN, ADAPTIVE_GAIN, ADAPTIVE_GAIN)
    radii = {}
    for sc in SCENARIOS:
        eb = model_error_bounds(robot, model, logs[sc], consts, every=50 if small else 20)
        D, Dd = eb["Delta_Nm"], eb["Delta_dot_Nmps"]
        eb["rho_mo_static_Nm"] = th.theorem1(D, STATIC_GAIN, STATIC_GAIN)["rho"]
        eb["rho_mo_adaptive_Nm"] = th.theorem1(D, k_low, k_high)["rho"]
        eb["rho_pdmo_static_1"] = th.pd_certificate(STATIC_GAIN, STATIC_GAIN, DERIVATIVE_GAIN, Delta=D, Delta_dot=Dd)["rho"]
        eb["rho_pdmo_adaptive_1"] = th.pd_certificate(k_low, k_high, DERIVATIVE_GAIN, Delta=D, Delta_dot=Dd)["rho"]
        tt = logs[sc]["t"]
        # the ultimate bound ρ holds after the transient: skip 0.2 s after the start and the step
        keep = (tt >= 0.2) & ~((sc == "step") & (tt >= 1.0) & (tt < 1.2))
        for name in ("lgp_mo_static", "lgp_mo_adaptive"):
            e = np.linalg.norm((res[(sc, name)] - logs[sc]["tau_ext"])[keep], axis=1)
            eb[f"residual_error_max_{name}_Nm"] = float(e.max())
            rho = eb["rho_mo_static_Nm" if name.endswith("static") else "rho_mo_adaptive_Nm"]
            eb[f"within_rho_{name}_1"] = bool(e.max() <= rho)
        radii[sc] = eb
    metrics["bounds"] = radii
    printed = th.pd_rate_printed(STATIC_GAIN, DERIVATIVE_GAIN)
    cert = th.pd_certificate(k_low, k_high, DERIVATIVE_GAIN)
    metrics["theory"] = {
        # Theorem 1: printed α = k̲/2 (valid, conservative) vs the exact rate k̲ of ė = −K e
        "alpha_printed_mo_1ps": th.theorem1(1.0, k_low, k_high)["alpha"],
        "alpha_exact_mo_1ps": k_low,
        # Theorem 2: (35b) as printed (NOT valid) vs the slowest poles and the LMI certificate
        "alpha_printed_pdmo_1ps": printed["alpha"],
        "alpha_poles_pdmo_static40_1ps": th.pd_rate_constant(STATIC_GAIN, DERIVATIVE_GAIN),
        "alpha_poles_pdmo_kp20_1ps": th.pd_rate_constant(k_low, DERIVATIVE_GAIN),
        "alpha_lmi_pdmo_adaptive_1ps": cert["alpha"],
    }
    metrics["setup"] = {
        "duration_s": T,
        "dt_s": 1e-3,
        "transient_excluded_s": 0.2,
        "gains": "static 40 I; K_D = 20 I; K1 = K2 = K3 = 20 I",
        "adaptive_acceleration": "observer estimate (online)",
        "scenarios": list(SCENARIOS),
        "bounds": "Delta: Lemma 2 (lambda_max, delta=%g, d=%g, box cover) at the true states; "
        "Delta_dot: App. C derivative bound on every 20th (small: 50th) sample; rho_mo: Theorem 1 "
        "(static: kbar/klow = 1); rho_pdmo: the LMI certificate's radius for the stacked (e, de/dt) "
        "per joint (observer_theory.pd_certificate); residual errors include the 0.05 Nm torque and "
        "1e-3 rad/s velocity noise, which Delta does not cover" % (consts.delta, consts.d),
    }
    fig, axes = plt.subplots(len(SCENARIOS), 2, figsize=(12, 8), sharex=True)
    for i, sc in enumerate(SCENARIOS):
        t = logs[sc]["t"]
        for j in range(2):
            ax = axes[i, j]
            ax.plot(t, logs[sc]["tau_ext"][:, j], "k", lw=2, label="τ_ext")
            for name in observers:
                ax.plot(t, res[(sc, name)][:, j], lw=0.8, label=name)
            ax.set_title(f"{sc}: joint {j + 1}")
            ax.set_ylabel("Nm")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    arrays = {f"r_{sc}_{name}": r for (sc, name), r in res.items()}
    arrays.update({f"tau_ext_{sc}": logs[sc]["tau_ext"] for sc in SCENARIOS})
    arrays["t"] = logs["free"]["t"]
    return metrics, {"observer-two-link_residuals": fig}, arrays
