# SPDX-License-Identifier: MIT
r"""The planar soft robot study (paper Sec. V-A, Fig. 6-8).

1. FEM ground truth (:class:`~lagrangian_gp.robots.soft_rod.FEMRod`, 100 links): 4 s step
   responses from rest, a = 1 Nm (training) and a ∈ {0.5, 1.5} Nm (validation, Fig. 8).
2. CC coordinates: 4 segments (sums of 25 element angles, rates, accelerations); measured
   generalised torque a(1 + 0.01ε), ε ~ N(0, 1).
3. Training set as in the paper (D = 24): of the 101 samples at t = 0:0.04:4 s, drop the first 8
   and keep every 4th (t = 0.32:0.16:4.0 s).
4. Baseline: the PCC model with (μ, I, k, d) per segment identified by non-negative least squares
   on the same 24 samples (L = 0.25 m fixed).
5. L-GP (N = 4): prior mean = the PCC model with the authors' code defaults (μ = L = 1/4,
   I = μL²/12, k_cc = 0.4·(1.25, 0.75, 1.25, 0.75), d_cc = 0.04: a deliberately perturbed
   stiffness), gravity GP with G(0) = 0, ∇G(0) = 0 (the rod hangs at q = 0), diagonal damping GP,
   an elastic-potential GP for the stiffness error, a kinetic GP with a tiny prior variance
   (``kinetic_prior_scale`` 1e-8: the PCC mass matrix's smallest eigenvalue is 2e-5 kg m², so
   larger kinetic corrections make M̂ indefinite), Σ_τ = (0.01 a)², Σ_q̈ ≈ 0 (q̈ is exact).
   **Hyperparameters by the marginal likelihood** (60 L-BFGS iterations; the paper's authors
   used the re-simulated trajectory error). Measured alternatives: torque least squares on the
   held-out grid samples fits the held-out torques to the noise level but re-simulates at 14°
   RMS without the elastic GP and 219° with it; the marginal likelihood without the elastic GP
   diverges. The paper's mirror-symmetric kernels are not used.
6. Both models re-simulated from rest under the constant torque a (stiff Radau solver, output
   every 10 ms) and compared with
   the FEM bending angles: RMS in degrees (paper: L-GP 1.65°, LS 3.86°).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..fitting import fit
from ..posterior import AbstractPosterior
from ..robots.pcc import PCCSoftArm, pcc_regressor_fit
from .soft_rod import FEMRod, cc_coordinates

__all__ = ["SoftConfig", "soft_study", "run_fig6", "run_fig7", "run_fig8"]


@dataclasses.dataclass(frozen=True)
class SoftConfig:
    seed: int = 0
    small: bool = False
    n_links: int = 100
    method: str = "mll"
    fit_iter: int = 60
    validation_amplitudes: tuple = (0.5, 1.5)
    dt: float = 0.01
    # the PCC mass matrix has λ_min ≈ 2e-5 kg m² against entries up to 0.22: a kinetic GP whose
    # corrections exceed λ_min makes M̂ indefinite, so its prior variance is kept tiny and the
    # stiffness error (the main model error) is left to the elastic-potential GP
    kinetic_prior_scale: float = 1e-8

    def sized(self) -> SoftConfig:
        return dataclasses.replace(self, fit_iter=10, validation_amplitudes=(0.5,)) if self.small else self


def _rollout(robot_or_model, a, T, dt, n):
    """Step response from rest under the constant torque a, by scipy's stiff Radau solver with
    jitted right-hand side and Jacobian (the PCC dynamics are stiff: the smallest mass-matrix
    eigenvalue is ≈ 2e-5 kg m², so d/λ_min ≈ 2·10³ s⁻¹). Output every ``dt`` seconds."""
    from scipy.integrate import solve_ivp

    fd = robot_or_model.forward_dynamics_at if isinstance(robot_or_model, AbstractPosterior) else robot_or_model.forward_dynamics
    tau = jnp.full((n,), float(a))

    def ode(x):
        return jnp.concatenate([x[n:], fd(x[:n], x[n:], tau)])

    f = jax.jit(ode)
    J = jax.jit(jax.jacfwd(ode))
    t_eval = np.arange(int(round(T / dt)) + 1) * dt
    X = np.full((len(t_eval), 2 * n), np.nan)
    X[0] = 0.0
    chunk = 20  # integrate 0.2 s at a time, so that a divergence keeps what came before it
    for k0 in range(0, len(t_eval) - 1, chunk):
        k1 = min(k0 + chunk, len(t_eval) - 1)
        try:
            sol = solve_ivp(lambda _, x: np.asarray(f(jnp.asarray(x))), (t_eval[k0], t_eval[k1]), X[k0], method="Radau",
                            t_eval=t_eval[k0 : k1 + 1], jac=lambda _, x: np.asarray(J(jnp.asarray(x))), rtol=1e-7, atol=1e-9)
        except ValueError:  # NaN/inf in the dynamics
            break
        if not sol.success or sol.y.shape[1] != k1 - k0 + 1:
            break
        X[k0 : k1 + 1] = sol.y.T
    return t_eval, X[:, :n], X[:, n:]


@functools.lru_cache(maxsize=2)
def soft_study(cfg: SoftConfig) -> dict:
    cfg = cfg.sized()
    t0 = time.perf_counter()
    rod = FEMRod(n_links=cfg.n_links)
    fem = {a: rod.simulate(a, T=4.0, n_out=401, progress=True) for a in (1.0, *cfg.validation_amplitudes)}
    cc = {a: {k: cc_coordinates(s[k]) for k in ("q", "dq", "ddq")} | {"t": s["t"]} for a, s in fem.items()}
    rng = np.random.default_rng(cfg.seed)
    tr = cc[1.0]
    grid = np.arange(0, 401, 4)  # t = 0:0.04:4 -> 101 samples
    train = grid[8::4]  # t = 0.32:0.16:4.0, D = 24
    held = np.setdiff1d(grid[8:], train)
    tau_all = 1.0 * (1 + 0.01 * rng.standard_normal((401, 4)))
    X = lambda idx: (tr["q"][idx], tr["dq"][idx], tr["ddq"][idx], tau_all[idx])  # noqa: E731
    ls_arm, ls_rms = pcc_regressor_fit(*X(train))
    prior = PCCSoftArm(stiffness=0.4 * np.array([1.25, 0.75, 1.25, 0.75]), damping=0.04)
    fit_kw = dict(validation=X(held), method="lsq") if cfg.method == "lsq" else dict(method="mll")
    model = fit(*X(train), prior=prior, noise_tau=1e-4, noise_ddq=1e-10, elastic=True,
                    kinetic_prior_scale=cfg.kinetic_prior_scale, max_iter=cfg.fit_iter, progress=True, **fit_kw)
    print(f"  [soft] fitted LS and the L-GP ({time.perf_counter() - t0:.1f} s)", flush=True)
    sims = {}
    for a in fem:
        sims[a] = {
            "lgp": _rollout(model, a, 4.0, cfg.dt, 4),
            "ls": _rollout(ls_arm, a, 4.0, cfg.dt, 4),
            "prior": _rollout(prior, a, 4.0, cfg.dt, 4),
        }
    print(f"  [soft] re-simulated ({time.perf_counter() - t0:.1f} s)", flush=True)
    return {"cfg": cfg, "rod": rod, "fem": fem, "cc": cc, "train": train, "held": held, "ls": ls_arm, "ls_rms": ls_rms,
            "prior": prior, "lgp": model, "sims": sims, "t0": t0}


def _diverged_at(st, a, name):
    """Time at which a re-simulation diverged (NaN from there on), or None."""
    t_s, q_s, _ = st["sims"][a][name]
    bad = ~np.all(np.isfinite(q_s), axis=1)
    return float(t_s[np.argmax(bad)]) if bad.any() else None


def _angle_rms_deg(st, a, name):
    """RMS of the re-simulated bending angles against FEM at the FEM output times [deg]
    (NaN if the re-simulation diverged; see :func:`_diverged_at`)."""
    t_s, q_s, _ = st["sims"][a][name]
    c = st["cc"][a]
    qi = np.stack([np.interp(c["t"], t_s, q_s[:, j]) for j in range(4)], axis=1)
    return float(np.degrees(np.sqrt(np.mean((qi - c["q"]) ** 2)))), qi


def run_fig7(small: bool = False, seed: int = 0):
    """Fig. 7: the four bending angles re-simulated by the L-GP and the LS model against FEM."""
    import matplotlib.pyplot as plt

    st = soft_study(SoftConfig(seed=seed, small=small))
    c = st["cc"][1.0]
    metrics = {}
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    curves = {}
    for name in ("lgp", "ls", "prior"):
        rms, qi = _angle_rms_deg(st, 1.0, name)
        metrics[name] = {"angle_rms_train_deg": rms, "diverged_at_s": _diverged_at(st, 1.0, name)}
        curves[name] = qi
    metrics["lgp"]["fit_objective"] = st["lgp"].info.get("objective")
    metrics["lgp"]["fit_method"] = st["cfg"].method
    metrics["ls"]["torque_rms_fit_Nm"] = st["ls_rms"]
    metrics["ls"]["parameters"] = {k: np.asarray(getattr(st["ls"], k)).tolist() for k in ("mass", "inertia", "stiffness", "damping")}
    metrics["paper"] = {"lgp_angle_rms_deg": 1.65, "ls_angle_rms_deg": 3.86}
    for j, ax in enumerate(axes.ravel()):
        ax.plot(c["t"], np.degrees(c["q"][:, j]), "k", lw=2, label="FEM")
        ax.plot(c["t"], np.degrees(curves["lgp"][:, j]), "b--", label=f"L-GP ({metrics['lgp']['angle_rms_train_deg']:.2f}° RMS)")
        ax.plot(c["t"], np.degrees(curves["ls"][:, j]), "r:", label=f"LS ({metrics['ls']['angle_rms_train_deg']:.2f}° RMS)")
        ax.plot(c["t"][st["train"]], np.degrees(c["q"][st["train"], j]), "ko", ms=3, mfc="none", label="training samples")
        ax.set_title(f"segment {j + 1}")
        ax.set_ylabel("bending angle [deg]")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    metrics["setup"] = {
        "amplitude_Nm": 1.0, "n_train": int(len(st["train"])), "n_lsq": int(len(st["held"])), "dt_resim_s": st["cfg"].dt,
        "n_fem_links": st["cfg"].n_links, "fem_wall_s": st["fem"][1.0]["wall_s"],
        "hyperparameters": f"{st['cfg'].method} ({st['cfg'].fit_iter} L-BFGS iterations); the paper: re-simulation error",
    }
    arrays = {"t": c["t"], "q_fem": c["q"], "q_lgp": curves["lgp"], "q_ls": curves["ls"]}
    return metrics, {"fig7_angles": fig}, arrays


def run_fig6(small: bool = False, seed: int = 0):
    """Fig. 6: the rod's shape over time (L-GP's CC arcs against the FEM chain) and the
    eigenvalues of M̂ along the response."""
    import matplotlib.pyplot as plt

    st = soft_study(SoftConfig(seed=seed, small=small))
    c = st["cc"][1.0]
    _, q_l = _angle_rms_deg(st, 1.0, "lgp")
    times = [0.0, 0.2, 0.5, 1.0, 2.0, 4.0]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    ax = axes[0]
    cmap = plt.get_cmap("viridis")
    tip_err = []
    for k, tt in enumerate(times):
        i = int(np.argmin(np.abs(c["t"] - tt)))
        bb = st["rod"].backbone(st["fem"][1.0]["q"][i])[0]
        arc = np.asarray(st["prior"].tip_curve(jnp.asarray(q_l[i])))
        col = cmap(k / (len(times) - 1))
        ax.plot(bb[:, 1], bb[:, 0], "-", color=col, lw=2, label=f"FEM t = {tt:g} s")
        ax.plot(arc[:, 1], arc[:, 0], "--", color=col, lw=1.2)
        tip_err.append(float(np.linalg.norm(bb[-1] - arc[-1])))
    ax.invert_yaxis()
    ax.set_xlabel("y [m]")
    ax.set_ylabel("x [m] (gravity down)")
    ax.set_title("rod shape: FEM (solid) vs L-GP constant-curvature arcs (dashed)")
    ax.axis("equal")
    ax.legend(fontsize=7)
    M = np.asarray(st["lgp"].mass_matrix(c["q"]))
    ev = np.linalg.eigvalsh(M)
    Mp = np.asarray(jax.vmap(st["prior"].mass_matrix)(jnp.asarray(c["q"])))
    evp = np.linalg.eigvalsh(Mp)
    ax = axes[1]
    for j in range(4):
        ax.semilogy(c["t"], ev[:, j], "b", lw=1)
        ax.semilogy(c["t"], evp[:, j], "k:", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("eigenvalues of M̂ [kg m²]")
    ax.set_title("L-GP M̂ (blue) and the PCC prior's M (dotted) along the FEM response")
    fig.tight_layout()
    metrics = {
        "lgp": {
            "mass_min_eig_response_kgm2": float(ev.min()),
            "mass_symmetry_max_kgm2": float(np.abs(M - np.swapaxes(M, 1, 2)).max()),
            "tip_error_max_m": float(max(tip_err)),
        },
        "setup": {"times_s": times, "note": "CC arcs drawn with the prior's segment lengths (L = 0.25 m)"},
    }
    return metrics, {"fig6_shape_and_eigenvalues": fig}, {"t": c["t"], "eig_lgp": ev, "eig_prior": evp}


def run_fig8(small: bool = False, seed: int = 0):
    """Fig. 8: validation step responses for other amplitudes."""
    import matplotlib.pyplot as plt

    st = soft_study(SoftConfig(seed=seed, small=small))
    amps = st["cfg"].validation_amplitudes
    fig, axes = plt.subplots(len(amps), 1, figsize=(10, 3.5 * len(amps)), squeeze=False)
    metrics = {"lgp": {}, "ls": {}, "prior": {}}
    arrays = {}
    for r, a in enumerate(amps):
        c = st["cc"][a]
        ax = axes[r, 0]
        for name in ("lgp", "ls", "prior"):
            rms, qi = _angle_rms_deg(st, a, name)
            metrics[name][f"angle_rms_a{a:g}_deg"] = rms
            metrics[name][f"diverged_at_a{a:g}_s"] = _diverged_at(st, a, name)
            arrays[f"q_{name}_a{a:g}"] = qi
        for j in range(4):
            ax.plot(c["t"], np.degrees(c["q"][:, j]), "k", lw=1.8)
            ax.plot(c["t"], np.degrees(arrays[f"q_lgp_a{a:g}"][:, j]), "b--", lw=1)
        ax.set_title(f"step a = {a:g} Nm: FEM (solid) vs L-GP (dashed); RMS L-GP {metrics['lgp'][f'angle_rms_a{a:g}_deg']:.2f}°, "
                     f"LS {metrics['ls'][f'angle_rms_a{a:g}_deg']:.2f}°", fontsize=9)
        ax.set_ylabel("bending angles [deg]")
        arrays[f"q_fem_a{a:g}"] = c["q"]
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    metrics["setup"] = {"amplitudes_Nm": list(amps), "trained_on_Nm": 1.0}
    return metrics, {"fig8_validation": fig}, arrays
