# SPDX-License-Identifier: MIT
r"""The simulated KUKA LBR iiwa 14 identification study (paper Sec. V-B: Fig. 9, Fig. 10, Table II).

Pipeline (:func:`iiwa_study`, cached per configuration so that ``fig9``, ``fig10`` and
``table2`` share one run):

1. **Data.** A 20 s excitation (Fourier series, period 20 s, 5 harmonics, the best-conditioned
   of 24 candidates within 75 % of the joint, velocity and torque limits) and a distinct 30 s
   validation trajectory (period 30 s, other seed), tracked on the simulated iiwa
   (:class:`~lagrangian_gp.studies.iiwa_sim.SimulatedIiwa`) at 1 kHz; velocities and accelerations
   from the quantised positions by zero-phase filtering and differentiation.
2. **Models.** The vendor model (CAD masses, no friction); unconstrained LS and physically
   consistent LS (pseudo-inertia LMIs, cvxpy + Clarabel) on every 10th excitation sample; a
   standard SE-ARD GP per joint and the L-GP, both on D = 100 equidistant excitation samples.
   The L-GP has the PC-LS model as prior mean, the kinetic, gravity and friction GPs (Coulomb
   feature on), composite periodic GPs on joints 2-4 (0-based 1-3), Σ_τ = Σ_q̈ = 0.1 I, and
   hyperparameters by torque least squares on 3D other excitation samples. The periodic GPs'
   initial periods come from a Lomb-Scargle periodogram of the PC-LS residual against each
   joint angle (a data-driven start: the period is not otherwise identifiable by a local
   optimiser).
3. **Evaluation** at 100 Hz over the 50 s (training segment = the excitation, validation
   segment = the validation trajectory): errors against the measured torque (as the paper) and
   against the noise-free true torque function at the same states (the *model error* that the
   bounds bound), Lemma 2's bound (λ_max form, valid) and as printed (λ_min, not valid) for
   the L-GP and the standard GP, and the [30]/[38] per-dimension bound for the standard GP.

Small size (tests): 6 s + 6 s, D = 24, 4 L-BFGS iterations.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import bounds as B
from ..baselines import (
    delay_confirmation,
    fit_segp,
    least_squares,
    load_friction_check,
    stacked_regressor,
    physically_consistent_least_squares,
    presliding_check,
    ripple_periods,
)
from ..data import design_excitation
from ..data.rules import select_torque_delay
from ..fitting import fit
from ..observers import theory as th
from ..options import ADAPTIVE_GAIN, DERIVATIVE_GAIN, STATIC_GAIN
from ..robots.presliding import presliding_state
from .common import progress
from .iiwa_sim import IiwaEffects, SimulatedIiwa
from .runner import StudyRunner, runner_or_new

__all__ = ["IiwaConfig", "iiwa_study", "errors_table", "study_torque", "MODELS", "run_fig9", "run_fig10", "run_table2"]

MODELS = ("vendor", "ls", "pcls", "segp", "lgp")
LABELS = {"vendor": "vendor (CAD)", "ls": "LS", "pcls": "PC-LS (LMI)", "segp": "SE-GP", "lgp": "L-GP"}


@dataclasses.dataclass(frozen=True)
class IiwaConfig:
    seed: int = 0
    small: bool = False
    excitation_s: float = 20.0
    validation_s: float = 30.0
    n_train: int = 100  # D
    lsq_iter: int = 30
    eval_stride: int = 10  # 1 kHz -> 100 Hz
    id_stride: int = 10
    delta: float = 1e-10
    d: float = 1e-15
    rate_hz: float = 1000.0
    drive_effects: bool = False
    """Simulate the drive effects no kernel models (:meth:`~lagrangian_gp.studies.iiwa_sim.IiwaEffects.with_drive_effects`)."""
    only_effect: str | None = None
    """With ``drive_effects``: only this one of them (:meth:`~lagrangian_gp.studies.iiwa_sim.IiwaEffects.only`)."""
    drive_terms: bool = False
    """Let the rules switch on the terms for drive effects: PC-LS (and so the L-GP's prior) with the
    load-dependent friction where :func:`~lagrangian_gp.baselines.identification.load_friction_check` keeps it,
    and with the pre-sliding friction (a history state from the logged positions) where
    :func:`~lagrangian_gp.baselines.identification.presliding_check` keeps it; the L-GP is then
    conditioned on the torque without the pre-sliding part, which every prediction adds back at
    the log's states."""

    delay_rule: bool = False
    """Align the logs' torque to their positions by the delay
    :func:`~lagrangian_gp.data.rules.select_torque_delay` finds (if it keeps one; ``lgp fit
    --torque-delay auto``)."""

    def sized(self) -> IiwaConfig:
        if not self.small:
            return self
        return dataclasses.replace(self, excitation_s=6.0, validation_s=6.0, n_train=24, lsq_iter=4, eval_stride=40, id_stride=20)


@dataclasses.dataclass(frozen=True)
class IiwaStudy:
    """Everything the identification study made (see the module docstring)."""

    cfg: IiwaConfig
    """The sized configuration."""
    sim: SimulatedIiwa
    vendor: object
    """The vendor model (a PinocchioRobot)."""
    logs: dict
    """``"train"`` / ``"val"``: the simulator's logs (measured and true signals)."""
    ls: object
    pcls: object
    lgp: object
    segp: object
    eval: dict
    """``"train"`` / ``"val"``: the evaluation states at 100 Hz with every model's prediction."""
    excitation: object
    excitation_info: dict
    validation: object
    validation_info: dict
    periods_init: np.ndarray
    train_idx: np.ndarray
    lsq_idx: np.ndarray
    id_idx: np.ndarray
    t0: float
    """perf_counter at the start of the study (for progress messages)."""
    load_friction_check: dict | None = None
    """The verdict of the load-friction rule (``cfg.drive_terms``), else None."""
    presliding_check: dict | None = None
    """The verdict of the pre-sliding rule (``cfg.drive_terms``), else None."""
    torque_delay: dict | None = None
    """The verdict of the torque-delay rule (``cfg.delay_rule``), else None; when it kept a lag,
    ``logs[...]["tau"]`` is the aligned torque (row k holds the logged torque of row k + lag)."""
    history: dict | None = None
    """``"train"`` / ``"val"``: the pre-sliding states h of every log row (T, 7) when PC-LS carries
    the term, else None."""


def iiwa_study(cfg: IiwaConfig, runner: StudyRunner | None = None) -> IiwaStudy:
    """Run the whole identification study once (cached per configuration). Computed once per ``runner``
    (:class:`~lagrangian_gp.studies.runner.StudyRunner`)."""
    return runner_or_new(runner).shared(_iiwa_study, cfg)


def _iiwa_study(runner: StudyRunner, cfg: IiwaConfig) -> IiwaStudy:
    cfg = cfg.sized()
    t0 = time.perf_counter()
    effects = (IiwaEffects.only(cfg.only_effect) if cfg.only_effect else IiwaEffects.with_drive_effects()) if cfg.drive_effects else None
    sim = SimulatedIiwa(effects)
    vendor = sim.vendor()
    lim = dict(position_limit=sim.position_limit, velocity_limit=sim.velocity_limit, effort_limit=sim.effort_limit)
    exc, exc_info = design_excitation(vendor, period=20.0, seed=cfg.seed, **lim)
    val, val_info = design_excitation(vendor, period=30.0, seed=cfg.seed + 1000, **lim)
    logs = {}
    for name, traj, T, s in (("train", exc, cfg.excitation_s, cfg.seed), ("val", val, cfg.validation_s, cfg.seed + 1)):
        t = np.arange(int(round(T * cfg.rate_hz))) / cfg.rate_hz
        logs[name] = sim.simulate(t, *traj.evaluate(t), seed=s)
    progress("iiwa", f"simulated {cfg.excitation_s:g} s + {cfg.validation_s:g} s", t0)

    edge = 100  # filter edge effects
    delay = _torque_delay(vendor, logs["train"], edge) if cfg.delay_rule else None
    if delay and delay["kept"]:
        logs = {name: _aligned(L, delay["lag_samples"]) for name, L in logs.items()}
    tr = logs["train"]
    N = len(tr["t"])
    get = lambda L, idx: tuple(L[k][idx] for k in ("q", "dq", "ddq", "tau"))  # noqa: E731
    id_idx = np.arange(edge, N - edge, cfg.id_stride)
    ls = least_squares(vendor, *get(tr, id_idx))
    terms = load_friction_check(vendor, *get(tr, id_idx)) if cfg.drive_terms else None
    lf = bool(terms and terms["kept"])
    pre = (presliding_check(vendor, *get(tr, id_idx), lambda z: presliding_state(tr["q"], z)[id_idx], load_friction=lf)
           if cfg.drive_terms else None)
    history = {name: presliding_state(L["q"], pre["limit_rad"]) for name, L in logs.items()} if pre and pre["kept"] else None
    hist = (lambda seg, idx: None) if history is None else (lambda seg, idx: history[seg][idx])  # noqa: E731
    pcls = physically_consistent_least_squares(vendor, *get(tr, id_idx), load_friction=lf,
                                               presliding_limit=None if history is None else pre["limit_rad"], history=hist("train", id_idx))
    # the L-GP is conditioned on the torque without the pre-sliding part (a history, not a state)
    pre_tau = (lambda seg, idx: 0.0) if history is None else (lambda seg, idx: np.asarray(pcls.presliding.torque(history[seg][idx])))  # noqa: E731
    got = lambda L, idx, seg="train": get(L, idx)[:3] + (L["tau"][idx] - pre_tau(seg, idx),)  # noqa: E731
    progress("iiwa", f"identified LS and PC-LS ({pcls.n_base} base inertial parameters)", t0)

    D = cfg.n_train
    train_idx = np.linspace(edge, N - edge - 1, D).astype(int)
    # 3 held-out samples inside each gap between training samples: 3(D - 1) for the LSQ fit
    a, b = train_idx[:-1], train_idx[1:]
    lsq_idx = np.sort(np.concatenate([a + ((b - a) * k) // 4 for k in (1, 2, 3)]))
    prior = pcls.to_chain()
    res = tr["tau"][id_idx] - pcls.torque_mean(*get(tr, id_idx)[:3], history=hist("train", id_idx))
    periodic = (1, 2, 3)
    periods = ripple_periods(tr["q"][id_idx], res, periodic)
    model = fit(
        *got(tr, train_idx), prior=prior, noise_tau=0.1, noise_ddq=0.1, coulomb=True, periodic_joints=periodic,
        validation=got(tr, lsq_idx), method="lsq", max_iter=cfg.lsq_iter, hyperparameters={"per_period": periods},
        progress=True,
    )
    progress("iiwa", f"fitted the L-GP (D = {D}, {model.info['n_iter']} L-BFGS iterations)", t0)
    segp = fit_segp(*get(tr, train_idx))
    progress("iiwa", "fitted the SE-GP", t0)

    # evaluation set: both segments at 100 Hz
    true_fn = jax.jit(jax.vmap(sim.true_torque_fn()))
    ev = {}
    for seg in ("train", "val"):
        L = logs[seg]
        idx = np.arange(edge, len(L["t"]) - edge, cfg.eval_stride)
        q, dq, ddq, tau = get(L, idx)
        e = {"t": L["t"][idx], "q": q, "dq": dq, "ddq": ddq, "tau": tau}
        e["true"] = np.asarray(true_fn(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq))) + np.asarray(sim.effects.sensor_offset)
        e["vendor"] = vendor.torque(q, dq, ddq)
        e["ls"] = ls.torque_mean(q, dq, ddq)
        e["pcls"] = pcls.torque_mean(q, dq, ddq, history=hist(seg, idx))
        e["history"] = hist(seg, idx)
        g = segp.torque(q, dq, ddq)
        e["segp"], e["segp_cov"] = np.asarray(g.mean), np.asarray(g.cov)
        g = model.torque(q, dq, ddq)
        e["lgp"], e["lgp_cov"] = np.asarray(g.mean) + pre_tau(seg, idx), np.asarray(g.cov)
        ev[seg] = e
    progress("iiwa", "evaluated all models on both segments", t0)
    return IiwaStudy(
        cfg=cfg, sim=sim, vendor=vendor, logs=logs, ls=ls, pcls=pcls, lgp=model, segp=segp,
        eval=ev, excitation=exc, excitation_info=exc_info, validation=val, validation_info=val_info,
        periods_init=periods, train_idx=train_idx, lsq_idx=lsq_idx, id_idx=id_idx, t0=t0, load_friction_check=terms,
        presliding_check=pre, history=history, torque_delay=delay,
    )


def _torque_delay(vendor, L, edge: int) -> dict:
    """The torque-delay rule on the training log's rows between the filter edges (the vendor
    model's regressor)."""
    n = L["q"].shape[1]
    rows = slice(edge, len(L["t"]) - edge)
    seg = tuple(L[k][rows] for k in ("t", "q", "dq", "ddq", "tau"))
    def confirm(q, dq, ddq, y0, y1, rows):  # PC-LS with the friction terms their rules keep at no delay
        return delay_confirmation(vendor, q, dq, ddq, y0, y1, lambda z: presliding_state(seg[1], z)[rows[1]])

    _, info = select_torque_delay([seg], lambda q, dq, ddq: stacked_regressor(vendor, q, dq, ddq).reshape(len(q), n, -1), confirm=confirm)
    return info


def _aligned(L: dict, lag: int) -> dict:
    """A study log with the logged torque of row k + ``lag`` on row k (the last rows repeat the
    last torque; they lie in the filter edge the study never uses)."""
    tau = L["tau"]
    moved = np.concatenate([tau[lag:], np.repeat(tau[-1:], lag, axis=0)]) if lag > 0 else np.concatenate([np.repeat(tau[:1], -lag, axis=0), tau[:lag]])
    return dict(L, tau=moved)


def study_torque(st: IiwaStudy, name: str, seg: str, idx) -> np.ndarray:
    """The predicted torque (S, 7) of the study's PC-LS (``"pcls"``) or L-GP (``"lgp"``) at rows
    ``idx`` of log ``seg``, with the pre-sliding friction at those rows' states when PC-LS carries it."""
    L = st.logs[seg]
    q, dq, ddq = (L[k][idx] for k in ("q", "dq", "ddq"))
    h = None if st.history is None else st.history[seg][idx]
    if name == "pcls":
        return np.asarray(st.pcls.torque_mean(q, dq, ddq, history=h))
    tau_h = 0.0 if h is None else np.asarray(st.pcls.presliding.torque(h))
    return np.asarray(st.lgp.torque_mean(q, dq, ddq)) + tau_h


def _rms(x):
    return float(np.sqrt(np.mean(np.asarray(x) ** 2)))


def _bound_constants(cfg: IiwaConfig, runner: StudyRunner | None = None):
    """Lemma 2 constants of the iiwa L-GP on the box spanned by both trajectories (Table II). Computed once per ``runner``
    (:class:`~lagrangian_gp.studies.runner.StudyRunner`)."""
    return runner_or_new(runner).shared(_bound_constants_computed, cfg)


def _bound_constants_computed(runner: StudyRunner, cfg: IiwaConfig):
    st = iiwa_study(cfg, runner)
    cfg = cfg.sized()
    X = np.concatenate([np.concatenate([st.eval[s][k] for k in ("q", "dq", "ddq")], axis=1) for s in ("train", "val")])
    rng = np.random.default_rng(cfg.seed + 5)
    Xd = X[rng.choice(len(X), size=min(len(X), 64 if cfg.small else 256), replace=False)]
    lo, hi = X.min(axis=0), X.max(axis=0)
    sides = np.maximum(hi - lo, 1e-6)
    log_M = B.log_covering_box(sides, cfg.d)
    L_tau = B.torque_lipschitz(st.sim.true_torque_fn(), Xd, 7)
    consts = B.model_bound_constants(
        st.lgp, Xd, delta=cfg.delta, d=cfg.d, log_M=log_M, L_f=L_tau,
        domain="box spanned by the excitation and validation states in R^21 (grid cover)",
    )
    return consts, Xd


def _model_bounds(cfg: IiwaConfig, runner: StudyRunner) -> dict:
    """Model-error norms and bounds along both segments for the L-GP and the SE-GP."""
    st = iiwa_study(cfg, runner)
    consts, _ = _bound_constants(cfg, runner)
    c = consts
    lederer = B.lederer_beta(c.delta / 7, c.log_M)  # per dimension, union over the 7 joints
    out = {}
    for seg in ("train", "val"):
        e = st.eval[seg]
        r = {}
        for m in ("lgp", "segp"):
            err = np.linalg.norm(e[m] - e["true"], axis=1)
            cov = e[f"{m}_cov"]
            r[f"{m}_error"] = err
            if m == "lgp":
                r[f"{m}_bound"] = B.lemma2_bound(cov, c.beta, c.s_d, c.L_f, c.L_mu, c.d, "lambda_max")
                r[f"{m}_bound_printed"] = B.lemma2_bound(cov, c.beta, c.s_d, c.L_f, c.L_mu, c.d, "printed")
            else:
                # Lemma 1's part for the SE-GP (β·√λ(Σ), same β); its discretisation terms are
                # omitted (they vanish at d = 1e-15 up to s(d), which needs the SE-GP's constants)
                r[f"{m}_bound"] = B.bound_radius(cov, c.beta, "lambda_max")
                r[f"{m}_bound_printed"] = B.bound_radius(cov, c.beta, "printed")
                std = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
                r["segp_bound30"] = B.per_dimension_bound(std, lederer, 0.0)
        out[seg] = r
    return out


def errors_table(st) -> dict:
    """Torque RMS (against the logged torque) and model-error RMS (against the true one) of every
    model on the training and validation segments, per joint and overall."""
    metrics = {}
    for m in MODELS:
        d = {}
        for seg in ("train", "val"):
            e = st.eval[seg]
            d[f"torque_rms_{seg}_Nm"] = _rms(e[m] - e["tau"])
            d[f"model_error_rms_{seg}_Nm"] = _rms(e[m] - e["true"])
            d[f"torque_rms_joints_{seg}_Nm"] = np.sqrt(np.mean((e[m] - e["tau"]) ** 2, axis=0)).tolist()
        both = np.concatenate([st.eval[s][m] - st.eval[s]["tau"] for s in ("train", "val")])
        d["torque_rms_all_Nm"] = _rms(both)
        metrics[m] = d
    return metrics


def run_fig9(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Fig. 9: regression errors of all models on the training and validation segments, and
    the model-error norms with the probabilistic bounds."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    cfg = IiwaConfig(seed=seed, small=small)
    st = iiwa_study(cfg, runner)
    metrics = errors_table(st)
    bd = _model_bounds(cfg, runner)
    for m in ("lgp", "segp"):
        for seg in ("train", "val"):
            r = bd[seg]
            err, bnd, bpr = r[f"{m}_error"], r[f"{m}_bound"], r[f"{m}_bound_printed"]
            metrics[m].update(
                {
                    f"model_error_max_{seg}_Nm": float(err.max()),
                    f"bound_mean_{seg}_Nm": float(bnd.mean()),
                    f"bound_printed_mean_{seg}_Nm": float(bpr.mean()),
                    f"violation_frac_{seg}_1": float(np.mean(err > bnd)),
                    f"violation_printed_frac_{seg}_1": float(np.mean(err > bpr)),
                }
            )
            if m == "segp":
                metrics[m][f"bound30_mean_{seg}_Nm"] = float(r["segp_bound30"].mean())
                metrics[m][f"violation30_frac_{seg}_1"] = float(np.mean(err > r["segp_bound30"]))
    c = st.cfg
    metrics["pcls"].update({k: v for k, v in st.pcls.summary().items() if k != "method"})
    metrics["ls"].update({"n_base_inertial": st.ls.n_base, "physically_consistent": st.ls.physically_consistent})
    metrics["lgp"]["hyperparameter_info"] = {k: v for k, v in st.lgp.info.items()}
    metrics["setup"] = {
        "excitation_s": c.excitation_s,
        "validation_s": c.validation_s,
        "rate_hz": c.rate_hz,
        "eval_rate_hz": c.rate_hz / c.eval_stride,
        "n_train": c.n_train,
        "n_lsq": int(len(st.lsq_idx)),
        "lsq_iterations": c.lsq_iter,
        "id_samples": int(len(st.id_idx)),
        "delta": c.delta,
        "d": c.d,
        "excitation": st.excitation_info,
        "validation": st.validation_info,
        "periods_init_rad": st.periods_init.tolist(),
        "true_ripple_periods_rad": (2 * np.pi / np.asarray(st.sim.effects.ripple_frequency)).tolist(),
        "effects": st.sim.effects.to_dict(),
        "saturation_train": st.logs["train"]["saturation"],
        "saturation_val": st.logs["val"]["saturation"],
        "note": "torque_rms_*: against the measured torque (noise 0.2 Nm, as the paper); model_error_*: against the "
        "noise-free true torque function at the same states (what the bounds bound); 'printed' bounds use lambda_min "
        "as printed and are not valid; the SE-GP's Lemma-2 bound omits its discretisation terms",
    }
    ev = st.eval
    t_tr, t_va = ev["train"]["t"], ev["val"]["t"] + ev["train"]["t"][-1] + 0.2
    fig, axes = plt.subplots(2, 1, figsize=(12, 8), sharex=True)
    for m in MODELS[1:]:
        err = np.concatenate([np.linalg.norm(ev[s][m] - ev[s]["tau"], axis=1) for s in ("train", "val")])
        axes[0].plot(np.concatenate([t_tr, t_va]), err, lw=0.7, label=f"{LABELS[m]} (RMS {metrics[m]['torque_rms_all_Nm']:.2f} Nm)")
    axes[0].set_ylabel("‖τ − τ̂‖ [Nm] (measured τ)")
    axes[0].set_title("simulated iiwa: regression errors after identification (training | validation)")
    axes[0].legend(fontsize=8)
    tt = np.concatenate([t_tr, t_va])
    cat = lambda k: np.concatenate([bd[s][k] for s in ("train", "val")])  # noqa: E731
    ax = axes[1]
    ax.semilogy(tt, cat("lgp_error"), "b", lw=0.7, label="L-GP model error")
    ax.semilogy(tt, cat("lgp_bound"), "b--", lw=0.8, label="L-GP Lemma 2 (λ_max, valid)")
    ax.semilogy(tt, cat("lgp_bound_printed"), "b:", lw=0.8, label="L-GP Lemma 2 as printed (λ_min, not valid)")
    ax.semilogy(tt, cat("segp_error"), "g", lw=0.7, label="SE-GP model error")
    ax.semilogy(tt, cat("segp_bound"), "g--", lw=0.8, label="SE-GP β√λ_max")
    ax.semilogy(tt, cat("segp_bound30"), "g-.", lw=0.8, label="SE-GP [30]/[38] per dimension")
    for a in axes:
        a.axvspan(t_tr[0], t_tr[-1], color="r", alpha=0.06)
        a.axvspan(t_va[0], t_va[-1], color="g", alpha=0.06)
    ax.set_xlabel("t [s] (training segment, then validation)")
    ax.set_ylabel("Nm")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    arrays = {"t": tt}
    for m in MODELS:
        arrays[f"error_{m}"] = np.concatenate([ev[s][m] - ev[s]["tau"] for s in ("train", "val")])
    for k in ("lgp_error", "lgp_bound", "lgp_bound_printed", "segp_error", "segp_bound", "segp_bound_printed", "segp_bound30"):
        arrays[k] = cat(k)
    return metrics, {"fig9_errors_and_bounds": fig}, arrays


def run_fig10(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Fig. 10: the L-GP's inertial, Coriolis, gravitational, friction and transmission torques
    over the validation trajectory, against the simulator's true components."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    cfg = IiwaConfig(seed=seed, small=small)
    st = iiwa_study(cfg, runner)
    e = st.eval["val"]
    m, sim = st.lgp, st.sim
    q, dq, ddq = e["q"], e["dq"], e["ddq"]
    Mh = np.asarray(m.mass_matrix(q))
    Ch = np.asarray(m.coriolis_matrix(q, dq))
    est = {
        "inertial": np.einsum("tij,tj->ti", Mh, ddq),
        "coriolis": np.einsum("tij,tj->ti", Ch, dq),
        "gravity": np.asarray(m.gravity(q)),
        "friction": np.asarray(m.friction(dq)),
        "transmission": np.asarray(m.additive_distribution(q, dq).mean),
    }
    tru = sim.components(q, dq, ddq)
    tru["gravity"] = tru["gravity"] + np.asarray(sim.effects.sensor_offset)  # ĝ carries the identified offset
    tru["transmission"] = tru.pop("ripple")
    metrics = {"lgp": {}, "true": {}}
    for k in est:
        metrics["lgp"][f"{k}_rms_val_Nm"] = _rms(est[k] - tru[k])
        metrics["true"][f"{k}_rms_val_Nm"] = _rms(tru[k])
    metrics["lgp"]["mass_matrix_min_eig_val_kgm2"] = float(np.linalg.eigvalsh(Mh).min())
    metrics["lgp"]["mass_symmetry_max_val_kgm2"] = float(np.abs(Mh - np.swapaxes(Mh, 1, 2)).max())
    metrics["setup"] = {
        "segment": "validation",
        "eval_rate_hz": st.cfg.rate_hz / st.cfg.eval_stride,
        "note": "*_rms_val_Nm of lgp: RMS of (L-GP component - true component); of true: RMS of the true component. "
        "gravity includes the torque-sensor offset (the L-GP's prior carries the identified offset as a linear "
        "potential); transmission = the additive periodic GPs on joints 2-4 vs the true ripple",
    }
    names = list(est)
    fig, axes = plt.subplots(len(names), 3, figsize=(13, 11), sharex=True)
    for i, k in enumerate(names):
        for c, j in enumerate((1, 2, 3)):  # joints 2-4: the ones with a transmission GP
            ax = axes[i, c]
            ax.plot(e["t"], tru[k][:, j], "k", lw=1.2, label="true")
            ax.plot(e["t"], est[k][:, j], "b--", lw=0.9, label="L-GP")
            if i == 0:
                ax.set_title(f"joint {j + 1}")
            if c == 0:
                ax.set_ylabel(f"{k} [Nm]")
    for ax in axes[-1]:
        ax.set_xlabel("t [s] (validation)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    arrays = {"t": e["t"]}
    for k in est:
        arrays[f"lgp_{k}"] = est[k]
        arrays[f"true_{k}"] = tru[k]
    return metrics, {"fig10_components": fig}, arrays


def derivative_bounds(cfg: IiwaConfig, runner: StudyRunner | None = None):
    """Δ̃ (App. C) at a finite subset of the validation states: (indices, ϱ(x)‖ẋ‖ per state). Computed once per ``runner``
    (:class:`~lagrangian_gp.studies.runner.StudyRunner`)."""
    return runner_or_new(runner).shared(_derivative_bounds, cfg)


def _derivative_bounds(runner: StudyRunner, cfg: IiwaConfig):
    st = iiwa_study(cfg, runner)
    e = st.eval["val"]
    k_idx = np.linspace(0, len(e["t"]) - 2, 8 if st.cfg.small else 40).astype(int)
    rates = B.derivative_bound_along(st.lgp, e["t"], e["q"], e["dq"], e["ddq"], k_idx, cfg.delta)
    return k_idx, rates


def run_table2(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Table II: bound constants, Δ, and the observers' ρ and α, as printed and valid."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    cfg = IiwaConfig(seed=seed, small=small)
    st = iiwa_study(cfg, runner)
    consts, _ = _bound_constants(cfg, runner)
    bd = _model_bounds(cfg, runner)
    Delta = float(max(bd[s]["lgp_bound"].max() for s in ("train", "val")))
    e = st.eval["val"]
    k_idx, rates = derivative_bounds(cfg, runner)  # Δ̃ on a finite subset of the validation states
    Delta_dot = float(max(rates))
    k_low, k_high = th.lemma3_bounds(ADAPTIVE_GAIN, ADAPTIVE_GAIN, ADAPTIVE_GAIN)
    t1 = th.theorem1(Delta, k_low, k_high)
    printed = th.pd_rate_printed(STATIC_GAIN, DERIVATIVE_GAIN, Delta=Delta, Delta_dot=Delta_dot)
    cert = th.pd_certificate(k_low, k_high, DERIVATIVE_GAIN, Delta=Delta, Delta_dot=Delta_dot)
    cert_static = th.pd_certificate(STATIC_GAIN, STATIC_GAIN, DERIVATIVE_GAIN, Delta=Delta, Delta_dot=Delta_dot)
    c = consts
    table = {
        "delta": c.delta,
        "d": c.d,
        "beta": c.beta,
        "log10_M_d": c.log10_M,
        "L_tau": c.L_f,
        "L_K_tau": c.L_K,
        "K_y_inv_fro": c.Ky_inv_fro,
        "K_tau_max_fro": c.K_max_fro,
        "Delta_Nm": Delta,
        "Delta_dot_Nmps": Delta_dot,
        "K_OP_static": "40 I",
        "K_D_and_K1_3": "20 I",
        "rho_printed_Nm": t1["rho"],
        "alpha_printed_1ps": t1["alpha"],
        "rho_PD_printed": printed["rho"],
        "alpha_PD_printed_1ps": printed["alpha"],
        "alpha_mo_valid_1ps": k_low,
        "rho_mo_valid_Nm": t1["rho"],
        "alpha_PD_valid_adaptive_1ps": cert["alpha"],
        "rho_PD_valid_adaptive": cert["rho"],
        "alpha_PD_valid_static_1ps": cert_static["alpha"],
        "rho_PD_valid_static": cert_static["rho"],
    }
    paper = {"beta": 40.32, "log10_M_d": 335, "L_tau": 1.63e3, "L_K_tau": 6.24e3, "K_y_inv_fro": 64.7289,
             "K_tau_max_fro": 3.3730e4, "Delta_Nm": 21.86, "rho_printed_Nm": 43.71, "alpha_printed_1ps": 10,
             "rho_PD_printed": 39.45, "alpha_PD_printed_1ps": 10.08}
    metrics = {
        "lgp": table,
        "paper": paper,
        "setup": {
            "domain": c.domain,
            "s_d": c.s_d,
            "L_mu": c.L_mu,
            "n_data": c.n_data,
            "delta_dot_samples": int(len(k_idx)),
            "note": "rho/alpha 'printed': Theorem 1 (valid; alpha conservative by 2: the exact MO rate is k_low) and "
            "Theorem 2's (35)-(36) as printed (NOT valid: above the slowest pole of (37)); 'valid' PD: common "
            "quadratic Lyapunov certificate over K_P in [20, 40] I (adaptive) or at 40 I (static), K_D = 20 I; "
            "the PD radius bounds the per-joint (e, de/dt)",
        },
    }
    fig, ax = plt.subplots(figsize=(11, 3.2))
    ax.axis("off")
    keys = ["beta", "log10_M_d", "L_tau", "L_K_tau", "K_y_inv_fro", "K_tau_max_fro", "Delta_Nm", "rho_printed_Nm", "alpha_printed_1ps", "rho_PD_printed", "alpha_PD_printed_1ps"]
    cells = [[f"{table[k]:.4g}" for k in keys], [f"{paper[k]:.4g}" for k in keys]]
    tb = ax.table(cellText=cells, rowLabels=["simulated iiwa", "paper (real iiwa)"], colLabels=keys, loc="center")
    tb.auto_set_font_size(False)
    tb.set_fontsize(7)
    ax.set_title(
        f"Table II. valid: α_MO = {k_low:.3g} 1/s, α_PD = {cert['alpha']:.3g} 1/s (adaptive), "
        f"ρ_PD = {cert['rho']:.3g}; printed α_PD = {printed['alpha']:.3g} is not valid", fontsize=9
    )
    fig.tight_layout()
    arrays = {"delta_dot_t": e["t"][k_idx], "delta_dot_bound": np.asarray(rates)}
    return metrics, {"table2_values": fig}, arrays
