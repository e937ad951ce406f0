# SPDX-License-Identifier: MIT
r"""The planar soft robot study (paper Sec. V-A, Fig. 6-8).

1. FEM ground truth (:class:`~lagrangian_gp.studies.soft_rod.FEMRod`, 100 links): 4 s step
   responses from rest, a = 1 Nm (training) and a ∈ {0.25, 0.5, 0.75, 1.25, 1.5} Nm
   (validation, Fig. 8).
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
   **Hyperparameters by the re-simulated trajectory error** (``method="trajectory"``,
   :mod:`lagrangian_gp.trajectory_fit`; ``docs/theory.md``, "Trajectory objective"): start from
   the marginal-likelihood fit (60 L-BFGS iterations) with the damping GP's length scales set
   to 1 rad/s (the marginal likelihood puts two of them at 0.01 rad/s, a damping so sharp in q̇
   that a 10 ms implicit step does not resolve it), then a derivative-free Powell search over
   one log-scale factor per block of the potential and damping hyperparameters (grav_std,
   grav_ls, elast_chol, elast_ls, visc_std, visc_ls) of the RMS of the L-GP's own a = 1 step
   response against the 24 training angles (``trajectory_iter`` sweeps). The
   marginal-likelihood L-GP is kept as ``lgp_mll`` for comparison. The paper's
   mirror-symmetric kernels are not used.
6. Every model re-simulated from rest under the constant torque a by the fixed-step Radau IIA
   of :func:`lagrangian_gp.trajectory_fit.simulate` (10 ms steps) and compared with the FEM
   bending angles: RMS in degrees (paper: L-GP 1.65°, LS 3.86°), for a = 1 and the validation
   amplitudes, with how far each response leaves the range of the training angles
   (:func:`range_excursion`) and the structure of M̂ and Ĉ along the L-GP's responses
   (:func:`mechanics_checks`).
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..fitting import fit
from ..posterior import AbstractPosterior
from ..robots.pcc import PCCSoftArm, pcc_regressor_fit
from ..trajectory_fit import Trajectory, simulate
from .runner import StudyRunner, runner_or_new
from .soft_rod import FEMRod, cc_coordinates

__all__ = ["SoftConfig", "TRAJECTORY_PARAMS", "soft_study", "range_excursion", "mechanics_checks", "rollout_scipy",
           "run_fig6", "run_fig7", "run_fig8"]


@dataclasses.dataclass(frozen=True)
class SoftConfig:
    seed: int = 0
    small: bool = False
    n_links: int = 100
    method: str = "trajectory"
    fit_iter: int = 60
    validation_amplitudes: tuple = (0.25, 0.5, 0.75, 1.25, 1.5)
    trajectory_search: str = "powell"
    trajectory_iter: int = 1  # Powell sweeps
    # the marginal likelihood's damping length scales (0.01 rad/s on two segments) are replaced
    # by this at the start of the trajectory search (module docstring, item 5)
    trajectory_start_visc_ls: float = 1.0
    dt: float = 0.01
    # the PCC mass matrix has λ_min ≈ 2e-5 kg m² against entries up to 0.22: a kinetic GP whose
    # corrections exceed λ_min makes M̂ indefinite, so its prior variance is kept tiny and the
    # stiffness error (the main model error) is left to the elastic-potential GP
    kinetic_prior_scale: float = 1e-8

    def sized(self) -> SoftConfig:
        if not self.small:
            return self
        return dataclasses.replace(self, fit_iter=10, validation_amplitudes=(0.5,), trajectory_iter=0)


TRAJECTORY_PARAMS = ("grav_std", "grav_ls", "elast_chol", "elast_ls", "visc_std", "visc_ls")


def _rollout(robot_or_model, a, T, dt, n):
    """Step response from rest under the constant torque a, by the fixed-step Radau IIA of
    :func:`lagrangian_gp.trajectory_fit.simulate` (the PCC dynamics are stiff: the smallest
    mass-matrix eigenvalue is ≈ 2e-5 kg m², so d/λ_min ≈ 2·10³ s⁻¹), one step per output time
    ``dt``. NaN from a failed step on: a last Newton correction above 0.1, a diverging model
    (smaller corrections occur at a few steps of the marginal-likelihood L-GP, whose damping is
    sharp in q̇, without changing its response)."""
    t_out = np.arange(1, int(round(T / dt)) + 1) * dt
    traj = Trajectory(t_out, np.zeros((len(t_out), n)), np.zeros(n), np.zeros(n), float(a))
    tg, q, dq, _ = simulate(robot_or_model, traj, max_step=dt, newton_tol=0.1)
    return tg, q, dq


def rollout_scipy(robot_or_model, a, T, dt, n):
    """The same step response by SciPy's adaptive Radau (rtol 1e-7) with jitted right-hand side
    and Jacobian: the reference for the fixed-step solver of :func:`_rollout` (one compile per
    model; the learned dynamics can need many steps)."""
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


def range_excursion(q, q_train, q0=None, from_index: int = 0) -> dict:
    """How far the bending angles ``q`` (T, n) leave the training data's range [deg].

    The range of segment j is [min, max] of the training angles and the initial state ``q0``
    (the rest state every response starts from). Returns the largest excursion beyond it over
    time and segments (``excursion_deg``), the same as a fraction of that segment's range
    (``excursion_frac``, the largest over segments), the largest distance of a state to the
    nearest training state or q0 (``data_distance_deg``, Euclidean over the segments), and the
    same from ``q[from_index]`` on (``data_distance_late_deg``: the study passes the index of the
    first training time, so that the unsampled transient of every response does not dominate
    it). A response can stay inside every segment's range and still pass through combinations
    of angles far from the data."""
    ref = np.asarray(q_train) if q0 is None else np.vstack([q_train, np.asarray(q0)[None]])
    lo, hi = ref.min(axis=0), ref.max(axis=0)
    q = np.asarray(q)
    late = np.arange(len(q)) >= from_index
    ok = np.all(np.isfinite(q), axis=1)
    q, late = q[ok], late[ok]
    if not len(q):
        return {k: float("nan") for k in ("excursion_deg", "excursion_frac", "data_distance_deg", "data_distance_late_deg")}
    exc = np.maximum(np.maximum(q - hi, lo - q), 0.0)
    dist = np.sqrt(((q[:, None, :] - ref[None, :, :]) ** 2).sum(-1)).min(axis=1)
    return {"excursion_deg": float(np.degrees(exc.max())), "excursion_frac": float((exc / (hi - lo)).max()),
            "data_distance_deg": float(np.degrees(dist.max())),
            "data_distance_late_deg": float(np.degrees(dist[late].max())) if late.any() else float("nan")}


@eqx.filter_jit
def _mechanics_along(model, q, dq):
    def one(qi, dqi):
        M, Mdot = jax.jvp(model.mass_matrix_at, (qi,), (dqi,))
        S = Mdot - 2 * model.coriolis_matrix_at(qi, dqi)
        return jnp.linalg.eigvalsh(M)[0], jnp.max(jnp.abs(M - M.T)), jnp.max(jnp.abs(S + S.T)), jnp.max(jnp.abs(Mdot))

    return jax.vmap(one)(q, dq)


def mechanics_checks(model, q, dq) -> dict:
    """Along the states (T, n) (non-finite rows skipped): the smallest eigenvalue of M̂, its
    largest asymmetry, and the largest entry of (Ṁ − 2Ĉ) + (Ṁ − 2Ĉ)ᵀ (zero when Ṁ − 2Ĉ is
    skew; ``docs/theory.md``, "Posterior"), with Ṁ = dM̂/dq · q̇ by forward-mode autodiff and
    the largest entry of Ṁ for scale."""
    ok = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(dq), axis=1)
    model = dataclasses.replace(model, meta="{}")  # one compile for every fitted model of the structure
    lam, asym, skew, scale = _mechanics_along(model, jnp.asarray(q[ok]), jnp.asarray(dq[ok]))
    return {"mass_min_eig_kgm2": float(lam.min()), "mass_asymmetry_max": float(asym.max()),
            "skew_defect_max": float(skew.max()), "mdot_max": float(scale.max()), "n_states": int(ok.sum())}


def soft_study(cfg: SoftConfig, runner: StudyRunner | None = None) -> dict:
    """The soft-robot study: the FEM runs and the L-GP and LS fits on them. Computed once per ``runner``
    (:class:`~lagrangian_gp.studies.runner.StudyRunner`)."""
    return runner_or_new(runner).shared(_soft_study, cfg)


def _soft_study(runner: StudyRunner, cfg: SoftConfig) -> dict:
    cfg = cfg.sized()
    t0, cpu0 = time.perf_counter(), time.process_time()
    rod = FEMRod(n_links=cfg.n_links)
    fem = {a: rod.simulate(a, T=4.0, n_out=401, progress=True) for a in (1.0, *cfg.validation_amplitudes)}
    fem_timing = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0}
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
    base = dict(prior=prior, noise_tau=1e-4, noise_ddq=1e-10, elastic=True, kinetic_prior_scale=cfg.kinetic_prior_scale,
                progress=True)
    timing = {"fem": fem_timing}
    c0, t1 = time.process_time(), time.perf_counter()
    if cfg.method == "lsq":
        model_mll = fit(*X(train), validation=X(held), method="lsq", max_iter=cfg.fit_iter, **base)
    else:
        model_mll = fit(*X(train), method="mll", max_iter=cfg.fit_iter, **base)
    timing["fit_mll"] = {"wall_s": time.perf_counter() - t1, "cpu_s": time.process_time() - c0}
    model = model_mll
    if cfg.method == "trajectory":
        c0, t1 = time.process_time(), time.perf_counter()
        hp0 = {k: np.asarray(v) for k, v in model_mll.hyperparameters.items()}
        hp0["visc_ls"] = np.full_like(hp0["visc_ls"], cfg.trajectory_start_visc_ls)
        trajectory = (tr["t"][train], tr["q"][train], np.zeros(4), np.zeros(4), 1.0)
        model = fit(*X(train), method="trajectory", hyperparameters=hp0, trajectory=trajectory,
                    trajectory_options={"start": "given", "search": cfg.trajectory_search, "coordinates": "scales",
                                        "params": TRAJECTORY_PARAMS, "max_iter": cfg.trajectory_iter, "max_step": cfg.dt,
                                        "progress": True}, **base)
        timing["fit_trajectory"] = {"wall_s": time.perf_counter() - t1, "cpu_s": time.process_time() - c0}
    print(f"  [soft] fitted LS and the L-GP ({time.perf_counter() - t0:.1f} s)", flush=True)
    c0, t1 = time.process_time(), time.perf_counter()
    sims = {}
    for a in fem:
        sims[a] = {
            "lgp": _rollout(model, a, 4.0, cfg.dt, 4),
            "ls": _rollout(ls_arm, a, 4.0, cfg.dt, 4),
            "prior": _rollout(prior, a, 4.0, cfg.dt, 4),
        }
        if model is not model_mll:
            sims[a]["lgp_mll"] = _rollout(model_mll, a, 4.0, cfg.dt, 4)
    timing["resimulate"] = {"wall_s": time.perf_counter() - t1, "cpu_s": time.process_time() - c0}
    timing["study"] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0}
    print(f"  [soft] re-simulated ({time.perf_counter() - t0:.1f} s)", flush=True)
    return {"cfg": cfg, "rod": rod, "fem": fem, "cc": cc, "train": train, "held": held, "ls": ls_arm, "ls_rms": ls_rms,
            "prior": prior, "lgp": model, "lgp_mll": model_mll, "sims": sims, "t0": t0, "timing": timing}


def _models(st):
    return [m for m in ("lgp", "lgp_mll", "ls", "prior") if m in st["sims"][1.0]]


def _excursions(st, a):
    """:func:`range_excursion` of the FEM response and of each model's at amplitude a."""
    q_train = st["cc"][1.0]["q"][st["train"]]
    k0 = int(st["train"][0])  # the FEM output and the re-simulations share the 10 ms grid
    out = {"fem": range_excursion(st["cc"][a]["q"], q_train, np.zeros(4), k0)}
    for name in _models(st):
        out[name] = range_excursion(st["sims"][a][name][1], q_train, np.zeros(4), k0)
    return out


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


def _rms_split(st, a, qi):
    """RMS [deg] of interpolated angles ``qi`` against FEM before the first training time (no
    data there: the transient of the rod's fast modes), from it on, and at the training times."""
    c = st["cc"][a]
    k0, train = int(st["train"][0]), st["train"]

    def rms(sl):
        e = qi[sl] - c["q"][sl]
        return float(np.degrees(np.sqrt(np.mean(e**2)))) if e.size else float("nan")

    return {"before_first_sample": rms(slice(0, k0)), "from_first_sample": rms(slice(k0, None)), "at_training_times": rms(train)}


def run_fig7(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Fig. 7: the four bending angles re-simulated by every model against FEM (a = 1 Nm), with
    the error before / after the first training sample, the range excursions and the mechanics
    checks along the L-GP's response."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    st = soft_study(SoftConfig(seed=seed, small=small), runner)
    c = st["cc"][1.0]
    metrics = {}
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    curves = {}
    exc = _excursions(st, 1.0)
    for name in _models(st):
        rms, qi = _angle_rms_deg(st, 1.0, name)
        metrics[name] = {"angle_rms_train_deg": rms, "diverged_at_s": _diverged_at(st, 1.0, name), "range": exc[name],
                         "angle_rms_split_deg": _rms_split(st, 1.0, qi)}
        curves[name] = qi
    metrics["lgp"]["fit_objective"] = st["lgp"].info.get("objective")
    metrics["lgp"]["fit_method"] = st["cfg"].method
    metrics["lgp"]["fit_info"] = st["lgp"].info
    metrics["lgp"]["hyperparameters"] = {k: np.asarray(v).tolist() for k, v in st["lgp"].hyperparameters.items()}
    _, q_l, dq_l = st["sims"][1.0]["lgp"]
    metrics["lgp"]["mechanics_along_response"] = mechanics_checks(st["lgp"], q_l, dq_l)
    metrics["ls"]["torque_rms_fit_Nm"] = st["ls_rms"]
    metrics["ls"]["parameters"] = {k: np.asarray(getattr(st["ls"], k)).tolist() for k in ("mass", "inertia", "stiffness", "damping")}
    metrics["fem"] = {"range": exc["fem"]}
    metrics["paper"] = {"lgp_angle_rms_deg": 1.65, "ls_angle_rms_deg": 3.86}
    for j, ax in enumerate(axes.ravel()):
        ax.plot(c["t"], np.degrees(c["q"][:, j]), "k", lw=2, label="FEM")
        ax.plot(c["t"], np.degrees(curves["lgp"][:, j]), "b--", label=f"L-GP ({metrics['lgp']['angle_rms_train_deg']:.2f}° RMS)")
        if "lgp_mll" in curves:
            ax.plot(c["t"], np.degrees(curves["lgp_mll"][:, j]), "c-.", lw=0.8,
                    label=f"L-GP, marginal likelihood ({metrics['lgp_mll']['angle_rms_train_deg']:.2f}°)")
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
        "n_fem_links": st["cfg"].n_links, "fem_wall_s": st["fem"][1.0]["wall_s"], "timing": st["timing"],
        "hyperparameters": (f"{st['cfg'].method}: " + (f"re-simulated trajectory error ({st['cfg'].trajectory_iter} "
                            f"{st['cfg'].trajectory_search} sweeps over block scale factors) from the marginal likelihood "
                            f"({st['cfg'].fit_iter} L-BFGS iterations)" if st["cfg"].method == "trajectory" else
                            f"{st['cfg'].fit_iter} L-BFGS iterations") + "; the paper: re-simulation error"),
    }
    arrays = {"t": c["t"], "q_fem": c["q"]} | {f"q_{k}": v for k, v in curves.items()}
    return metrics, {"fig7_angles": fig}, arrays


def run_fig6(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Fig. 6: the rod's shape over time (L-GP's CC arcs against the FEM chain) and the
    eigenvalues of M̂ along the response."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    st = soft_study(SoftConfig(seed=seed, small=small), runner)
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


def run_fig8(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Fig. 8: validation step responses for other amplitudes, and the RMS of every model
    against the amplitude with how far each FEM response leaves the training range."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    st = soft_study(SoftConfig(seed=seed, small=small), runner)
    amps = st["cfg"].validation_amplitudes
    fig, axes = plt.subplots(len(amps), 1, figsize=(10, 3.2 * len(amps)), squeeze=False)
    names = _models(st)
    metrics = {name: {} for name in names} | {"fem": {}}
    arrays = {}
    for r, a in enumerate(amps):
        c = st["cc"][a]
        ax = axes[r, 0]
        exc = _excursions(st, a)
        metrics["fem"][f"range_a{a:g}"] = exc["fem"]
        for name in names:
            rms, qi = _angle_rms_deg(st, a, name)
            metrics[name][f"angle_rms_a{a:g}_deg"] = rms
            metrics[name][f"diverged_at_a{a:g}_s"] = _diverged_at(st, a, name)
            metrics[name][f"range_a{a:g}"] = exc[name]
            arrays[f"q_{name}_a{a:g}"] = qi
        _, q_l, dq_l = st["sims"][a]["lgp"]
        metrics["lgp"][f"mechanics_a{a:g}"] = mechanics_checks(st["lgp"], q_l, dq_l)
        for j in range(4):
            ax.plot(c["t"], np.degrees(c["q"][:, j]), "k", lw=1.8)
            ax.plot(c["t"], np.degrees(arrays[f"q_lgp_a{a:g}"][:, j]), "b--", lw=1)
            ax.plot(c["t"], np.degrees(arrays[f"q_ls_a{a:g}"][:, j]), "r:", lw=1)
        ax.set_title(f"step a = {a:g} Nm: FEM (solid), L-GP (dashed), LS (dotted); RMS L-GP "
                     f"{metrics['lgp'][f'angle_rms_a{a:g}_deg']:.2f}°, LS {metrics['ls'][f'angle_rms_a{a:g}_deg']:.2f}°; "
                     f"FEM leaves the training range by {exc['fem']['excursion_deg']:.1f}°", fontsize=8)
        ax.set_ylabel("bending angles [deg]")
        arrays[f"q_fem_a{a:g}"] = c["q"]
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    # RMS against the amplitude, the training step included
    all_a = sorted({1.0, *amps})
    fig2, ax = plt.subplots(figsize=(7, 4.2))
    style = {"lgp": ("b-o", "L-GP (trajectory error)" if "lgp_mll" in names else "L-GP"),
             "lgp_mll": ("c-.s", "L-GP (marginal likelihood)"), "ls": ("r:^", "LS (PCC)"), "prior": ("k--x", "prior (perturbed PCC)")}
    for name in names:
        v = [_angle_rms_deg(st, a, name)[0] for a in all_a]
        ax.semilogy(all_a, v, style[name][0], label=style[name][1])
        arrays[f"rms_{name}"] = np.asarray(v)
    # "in range": the FEM response leaves the training range by no more than the training
    # response itself does (its unsampled transient before the first training time overshoots)
    own = _excursions(st, 1.0)["fem"]["excursion_frac"]
    in_range = []
    for a in all_a:
        if _excursions(st, a)["fem"]["excursion_frac"] > own + 1e-9:
            ax.axvspan(a - 0.06, a + 0.06, color="orange", alpha=0.25, lw=0)
        else:
            in_range.append(a)
    ax.axvline(1.0, color="gray", lw=0.8)
    ax.set_xlabel("step amplitude a [Nm] (1 = training; shaded: the FEM response leaves\nthe training range by more than the training response does)")
    ax.set_ylabel("RMS of the bending angles vs FEM [deg]")
    ax.legend(fontsize=8)
    fig2.tight_layout()
    arrays["amplitudes"] = np.asarray(all_a)
    metrics["setup"] = {"amplitudes_Nm": list(amps), "trained_on_Nm": 1.0, "in_range_amplitudes_Nm": in_range,
                        "range_note": "training range: [min, max] of the 24 training angles and the rest state q = 0, per segment"}
    return metrics, {"fig8_validation": fig, "fig8_rms_vs_amplitude": fig2}, arrays
