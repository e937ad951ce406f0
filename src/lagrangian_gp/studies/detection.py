# SPDX-License-Identifier: MIT
r"""Contact and collision detection on the simulated iiwa (``lgp reproduce detection``).

Set-up (the demo's simulator, validation trajectory and models:
:func:`~lagrangian_gp.studies.iiwa_identification.iiwa_study`):

* **Motion.** The 30 s validation trajectory played at speed factors 1.0, 1.1, 1.2, 1.3
  (q(s·t), velocities ×s, accelerations ×s²) from staggered phases, in 30 s runs at 1 kHz: the
  faster runs leave the states the models were fitted on.
* **Contacts** (:func:`generate_contacts`, seeded): a force F(t)·u at a point of a random link
  3-7 (1-based; on the segment to the next joint, 6 cm off its axis) in a uniformly random
  direction u (fixed in the world), τ_ext = J_link(q)ᵀ F (pinocchio, at the reference
  configuration: the tracking error under the largest push is below 0.01 rad). Two kinds:
  **collisions**, half-sines of 20-100 ms, and **pushes**, ramp (0.1-0.3 s) - hold - ramp
  (0.1 s) of 0.5-3 s; peak forces log-uniform in 2-40 N; 2/3 collisions; the first at 1 s,
  then gaps of 0.6-1.0 s. The log's ``contact`` label is the link (0 = none).
* **Runs.** Calibration: the identification study's validation log (1.0×, contact-free).
  False alarms: a contact-free run of ≥ 5 min (11 runs of 30 s). Detection: 11 contact runs of
  30 s (≥ 200 events). Small (tests): 2 free runs and 3 contact runs of 6 s.
* **Detectors** {``nominal_mo`` (vendor model), ``param_mo`` (PC-LS), ``lgp_mo_static``,
  ``lgp_mo_adaptive``, ``lgp_pdmo_adaptive``} × {``fixed`` (calibrated per joint on the
  calibration log, margin 1.2), ``adaptive`` (κ = 5, floor 0, σ²_n = the sensor's 0.04 Nm²),
  ``adaptive_cal`` (the same with per-joint scales calibrated on the calibration log, margin
  1.2: the information the fixed threshold gets), ``bound`` (Lemma 1, δ = 0.01, one hour of
  states)}; Table II gains; debounce 2 samples, release at 0.8 θ. A parametric model has no covariance: its adaptive threshold is κ·√(g₂σ²_n),
  constant, and it has no bound threshold. Σ_τ is evaluated at the logged (filtered)
  acceleration every 10th sample and interpolated linearly between (the adaptive gains and the
  thresholds share it; the streaming detector evaluates it at every sample).
* **Scores** (:func:`lagrangian_gp.detection.score_events`, grace 0.5 s after a contact's end;
  from 0.5 s to the last 0.1 s of each log): at each detector's setting, and at **zero false
  alarms over the free run** (the threshold scaled by the smallest factor with no alarm there):
  detection rate per force bin (2-4, 4-8, 8-16, 16-40 N), false alarms per minute, delay from
  the contact's onset (median, p95), isolation accuracy, and F₉₀, the smallest peak force F such
  that ≥ 90 % of the collisions (pushes, all) with peak ≥ F are detected (over at least 10
  events); an ROC over the threshold scale.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from typing import NamedTuple
from concurrent.futures import Future

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..detection import (
    AdaptiveThreshold,
    BoundThreshold,
    ContactDetector,
    FixedThreshold,
    RateThreshold,
    contact_events,
    decide_scales,
    reference_events,
    score_events,
)
from ..observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver
from ..internal import calibrate_detector, run_detector, run_observer
from .common import progress
from .iiwa_identification import IiwaConfig, iiwa_study
from .iiwa_sim import FLANGE_OFFSET, n_cores, result_or_here, simulations
from .runner import StudyRunner, runner_or_new

__all__ = [
    "DetectionConfig",
    "Contact",
    "generate_contacts",
    "contact_torques",
    "detection_logs",
    "start_detection_runs",
    "scoring_window",
    "detection_study",
    "run_detection",
    "OBSERVERS",
    "THRESHOLDS",
    "detection_markdown",
    "score_runs",
    "summarize",
    "evaluate_detector",
    "rate_scores",
    "rate_markdown",
    "rate_force_figure",
    "zero_fa_scale",
    "force90",
    "threshold_tracking",
    "roc_figure",
]

OBSERVERS = ("nominal_mo", "param_mo", "lgp_mo_static", "lgp_mo_adaptive", "lgp_pdmo_adaptive")
THRESHOLDS = ("fixed", "adaptive", "adaptive_cal", "bound")
RATE_UNIT = "rate_spread"
"""The detectors whose threshold is the rate threshold's spread σ_j(K_k) alone (level 1): what
:func:`rate_scores` calibrates on free runs."""
RATE_CURVES = ("nominal_mo", "param_mo", "lgp_mo_static", "lgp_mo_adaptive")
"""The observers of the detection-rate-against-force figure at the stated rate."""
LABELS = {
    "nominal_mo": "vendor MO",
    "param_mo": "PC-LS MO",
    "lgp_mo_static": "static L-GP MO",
    "lgp_mo_adaptive": "Σ-adapt. L-GP MO",
    "lgp_pdmo_adaptive": "Σ-adapt. L-GP PD-MO",
}
FORCE_BINS = (2.0, 4.0, 8.0, 16.0, 40.0)
SENSOR_NOISE_TAU = 0.04  # the simulated torque sensor: 0.2 Nm standard deviation


@dataclasses.dataclass(frozen=True)
class DetectionConfig:
    seed: int = 0
    small: bool = False
    run_s: float = 30.0
    n_free: int = 11
    n_contact: int = 11
    speeds: tuple = (1.0, 1.1, 1.2, 1.3)
    collision_frac: float = 2.0 / 3.0
    force_N: tuple = (2.0, 40.0)
    collision_s: tuple = (0.02, 0.1)
    push_s: tuple = (0.5, 3.0)
    gap_s: tuple = (0.6, 1.0)
    first_s: float = 1.0
    cov_stride: int = 10
    kappa: float = 5.0
    margin: float = 1.2
    debounce: int = 2
    release: float = 0.8
    delta: float = 0.01
    grace_s: float = 0.5
    startup_s: float = 0.5
    n_scales: int = 25
    rate_per_min: float = 1.0
    rate_window_s: float = 1.0
    rate_long_per_min: float | None = 0.1

    def sized(self) -> DetectionConfig:
        if not self.small:
            return self
        return dataclasses.replace(self, run_s=6.0, n_free=2, n_contact=3, cov_stride=20, n_scales=13, rate_per_min=30.0,
                                   rate_long_per_min=None)


# ----------------------------------------------------------------------------- contacts
@dataclasses.dataclass(frozen=True)
class Contact:
    """One external force: on link ``link`` (1-based joint whose body it touches) at ``point``
    (3,) in that joint's frame, along the world direction ``direction`` (unit), with profile
    ``kind`` (``"collision"``: half-sine; ``"push"``: ramp-hold-ramp) from ``onset_s`` for
    ``duration_s``, peak ``peak_N``; ``ramp_s`` is a push's rise time."""

    link: int
    point: tuple
    direction: tuple
    kind: str
    onset_s: float
    duration_s: float
    peak_N: float
    ramp_s: float = 0.0

    def force(self, t):
        """|F(t)| [N] at times t (zero outside the contact)."""
        t = np.asarray(t, dtype=np.float64) - self.onset_s
        inside = (t >= 0) & (t <= self.duration_s)
        if self.kind == "collision":
            f = np.sin(np.pi * np.clip(t, 0, self.duration_s) / self.duration_s)
        else:
            down = 0.1
            f = np.minimum(np.clip(t / self.ramp_s, 0, 1), np.clip((self.duration_s - t) / down, 0, 1))
        return np.where(inside, self.peak_N * f, 0.0)


def _link_segments(model):
    """Per joint k (1-based): the segment from its origin to the next joint (the flange for the
    last), in its own frame."""
    import pinocchio as pin

    segs = {}
    for k in range(1, model.njoints):
        if k + 1 < model.njoints:
            segs[k] = np.asarray(model.jointPlacements[k + 1].translation, dtype=float)
        else:
            fl = [f for f in model.frames if f.parentJoint == k and f.type == pin.FrameType.BODY]
            z = max([abs(float(f.placement.translation[2])) for f in fl] + [FLANGE_OFFSET])
            segs[k] = np.array([0.0, 0.0, z + 0.03])
    return segs


def generate_contacts(rng, t_end: float, model, cfg: DetectionConfig, links=(3, 4, 5, 6, 7)) -> list[Contact]:
    """Contacts one after the other from ``cfg.first_s`` until ``t_end`` (module docstring)."""
    segs = _link_segments(model)
    out, t = [], cfg.first_s
    while True:
        kind = "collision" if rng.uniform() < cfg.collision_frac else "push"
        dur = rng.uniform(*(cfg.collision_s if kind == "collision" else cfg.push_s))
        if t + dur > t_end:
            break
        link = int(rng.choice(links))
        seg = segs[link]
        axis = seg / max(np.linalg.norm(seg), 1e-12)
        radial = rng.standard_normal(3)
        radial -= axis * (radial @ axis)
        radial /= np.linalg.norm(radial)
        point = rng.uniform(0.2, 1.0) * seg + 0.06 * radial
        u = rng.standard_normal(3)
        u /= np.linalg.norm(u)
        peak = float(np.exp(rng.uniform(*np.log(cfg.force_N))))
        ramp = rng.uniform(0.1, 0.3) if kind == "push" else 0.0
        out.append(Contact(link, tuple(point), tuple(u), kind, float(t), float(dur), peak, float(ramp)))
        t += dur + rng.uniform(*cfg.gap_s)
    return out


def contact_torques(model, t, q, contacts) -> tuple[np.ndarray, np.ndarray]:
    """τ_ext (T, n) = Σ J_point(q)ᵀ F(t) of the contacts (pinocchio: the local joint Jacobian,
    J_p = J_v − [p]× J_ω, and the force in the joint frame) and the label (T,): the link of the
    active contact, 0 = none."""
    import pinocchio as pin

    t = np.asarray(t, dtype=np.float64)
    T, n = q.shape
    tau = np.zeros((T, n))
    label = np.zeros(T, dtype=int)
    data = model.createData()
    for c in contacts:
        idx = np.flatnonzero((t >= c.onset_s) & (t <= c.onset_s + c.duration_s))
        f = c.force(t[idx])
        p = np.asarray(c.point)
        px = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
        for i, fi in zip(idx, f):
            pin.forwardKinematics(model, data, q[i])
            J = pin.computeJointJacobian(model, data, q[i], c.link)  # local frame, rows (v, ω)
            Jp = J[:3] - px @ J[3:]
            R = data.oMi[c.link].rotation
            tau[i] += Jp.T @ (R.T @ (fi * np.asarray(c.direction)))
        label[idx] = c.link
    return tau, label


# ----------------------------------------------------------------------------- the runs
def _reference(st, speed: float, phase_s: float, duration_s: float, rate_hz: float):
    t = np.arange(int(round(duration_s * rate_hz))) / rate_hz
    q, dq, ddq = st.validation.evaluate(phase_s + speed * t)
    return t, q, speed * dq, speed**2 * ddq


def _trim(L: dict, edge: int = 100) -> dict:
    """Drop the last 0.1 s: the zero-phase filter's end transient corrupts the derived q̇ there."""
    T = len(L["t"])
    return {k: (v[:-edge] if isinstance(v, np.ndarray) and v.shape[:1] == (T,) else v) for k, v in L.items()}


def detection_logs(cfg: DetectionConfig, runner: StudyRunner | None = None) -> dict:
    """The simulated runs: ``calibration`` (one log), ``free`` and ``contact`` (lists); each log
    has the simulator's signals, ``tau_ext``, the ``contact`` label, its ``speed`` and, for the
    contact runs, its ``contacts``. Computed once per ``runner``
    (:class:`~lagrangian_gp.studies.runner.StudyRunner`)."""
    return runner_or_new(runner).shared(_detection_logs, cfg)


def _detection_logs(runner: StudyRunner, cfg: DetectionConfig) -> dict:
    cal, runs = _detection_runs(runner, cfg, streamed=False)
    logs = {"calibration": cal, "free": [], "contact": []}
    for kind, L in runs:
        logs[kind].append(L)
    return logs


def start_detection_runs(runner: StudyRunner, cfg: DetectionConfig) -> None:
    """Start the detection study's simulations now, in the runner's worker processes, for a later
    :func:`detection_study` (or :func:`detection_logs`) with the same configuration and runner:
    ``lgp demo`` calls it after its first stage, so that the runs are simulated while the other
    stages work. The logs are the same as when the study starts them itself; the runner's
    ``close_stream`` cancels those not taken."""
    cfg = cfg.sized()
    key = ("detection", cfg)
    if key not in runner.started:
        runner.started[key] = _start_runs(runner, cfg)


def _detection_runs(runner: StudyRunner, cfg: DetectionConfig, streamed: bool = True):
    """``(calibration log, iterator of (kind, log))`` of :func:`detection_logs`, the free runs
    first: those of :func:`start_detection_runs` when started, else started now."""
    cfg = cfg.sized()
    return runner.started.pop(("detection", cfg), None) or _start_runs(runner, cfg, streamed)


def _start_runs(runner: StudyRunner, cfg: DetectionConfig, streamed: bool = True):
    """Every run's set-up (the seeded draws), in order, and the simulations started in worker
    processes (:func:`~lagrangian_gp.studies.iiwa_sim.simulations`): the caller works on
    the calibration log and the first runs while the rest are simulated. Not ``streamed`` (a
    caller that waits for all logs) and without an open stream: on every core
    (:func:`~lagrangian_gp.studies.iiwa_sim.simulate_many`)."""
    st = iiwa_study(IiwaConfig(seed=cfg.seed, small=cfg.small), runner)
    rate = st.cfg.rate_hz
    rng = np.random.default_rng(cfg.seed + 7100)
    period = st.validation.period
    cal = dict(_trim(st.logs["val"]))
    cal["contact"] = np.zeros(len(cal["t"]), dtype=int)
    cal["speed"] = 1.0
    runs, jobs = [], []  # every run's set-up first (the seeded draws in order), then all simulations
    for kind, n_runs, seed0 in (("free", cfg.n_free, 300), ("contact", cfg.n_contact, 600)):
        for i in range(n_runs):
            speed = cfg.speeds[i % len(cfg.speeds)]
            phase = float(rng.uniform(0, period))
            t, q, dq, ddq = _reference(st, speed, phase, cfg.run_s, rate)
            contacts = generate_contacts(rng, cfg.run_s - 0.5, st.sim.model, cfg) if kind == "contact" else []
            ext, label = contact_torques(st.sim.model, t, q, contacts)
            runs.append((kind, speed, contacts, label))
            jobs.append(((t, q, dq, ddq), {"tau_ext": ext, "seed": cfg.seed + seed0 + i}))
    sims = simulations("detection", st.sim, jobs, stream=runner.stream, all_cores=not streamed)

    def labelled():
        try:
            for (kind, speed, contacts, label), sim_log in zip(runs, sims):
                L = _trim(sim_log)
                L["contact"], L["speed"], L["contacts"] = label[: len(L["t"])], speed, contacts
                yield kind, L
        finally:
            if hasattr(sims, "close"):
                sims.close()  # the workers stop when the runs are not all taken
        progress("detection", f"simulated {cfg.n_free} free and {cfg.n_contact} contact runs of {cfg.run_s:g} s", st.t0)

    return cal, labelled()


def _interp_cov(model, L, stride):
    """Σ_τ at the logged states every ``stride``-th sample (and the last), linearly interpolated."""
    T = len(L["t"])
    k = np.unique(np.r_[np.arange(0, T, stride), T - 1])
    S = np.asarray(model.torque(L["q"][k], L["dq"][k], L["ddq"][k]).cov)
    w = np.interp(np.arange(T), k, np.arange(len(k)))
    i0 = np.minimum(np.floor(w).astype(int), len(k) - 2)
    a = (w - i0)[:, None, None]
    return (1 - a) * S[i0] + a * S[i0 + 1]


def _observers(st):
    model = st.lgp
    return {
        "nominal_mo": MomentumObserver(st.sim.vendor_chain()),
        "param_mo": MomentumObserver(st.pcls.to_chain()),
        "lgp_mo_static": MomentumObserver(model),
        "lgp_mo_adaptive": MomentumObserver(model, CovarianceAdaptiveGain(measured_acceleration=True)),
        "lgp_pdmo_adaptive": PDMomentumObserver(model, CovarianceAdaptiveGain(measured_acceleration=True)),
    }


def _observe_log(lgp, obs, L, cfg):
    """Every observer's output on one log, sharing the L-GP's terms and one Σ_τ."""
    Sigma = _interp_cov(lgp, L, cfg.cov_stride)
    args = (L["t"], L["q"], L["dq"], L["tau"], L["ddq"])
    terms = obs["lgp_mo_static"].log_terms(L["q"], L["dq"])
    outs = {}
    for name, o in obs.items():
        kw = {}
        if o.model is lgp:
            kw["terms"] = terms
            if o.gain.needs_covariance:
                kw["gains"] = jax.vmap(o.gain.matrix_from_covariance)(jnp.asarray(Sigma))
        outs[name] = run_observer(o, *args, **kw)
    return outs, Sigma


@eqx.filter_jit
def _error_bounds(threshold, Sigma):
    return threshold.error_bounds(Sigma)


def _detect_log(lgp, obs, dets, L, cfg, outs=None, Sigma=None) -> dict:
    """Every detector's ``(r, θ)`` inside the scoring window of one log (float32), from the
    observers' outputs (computed here unless given). A module-level function of its arguments
    alone, so that a worker process can run it (the arguments are pickled together: the
    observers' models stay the L-GP ``lgp`` itself)."""
    if outs is None:
        outs, Sigma = _observe_log(lgp, obs, L, cfg)
    w = scoring_window(L, cfg)
    shared = []  # (threshold, Δ along the log): the bound detectors on the L-GP share one Δ
    items = {}
    for key, det in dets.items():
        kw = {}
        if isinstance(det.threshold, BoundThreshold):
            hit = [d for th, d in shared if th.same_error_bound(det.threshold)]
            if not hit:
                hit = [np.asarray(_error_bounds(det.threshold, jnp.asarray(Sigma)))]
                shared.append((det.threshold, hit[0]))
            kw["error_bound"] = hit[0]
        d = run_detector(det, L["t"], L["q"], L["dq"], L["tau"], L["ddq"], observer_output=outs[key[0]], covariance=Sigma, **kw)
        items[key] = (np.asarray(d.r)[w].astype(np.float32), np.asarray(d.threshold)[w].astype(np.float32))
    return items


def scoring_window(L, cfg):
    """The samples of a run that are scored: from ``cfg.startup_s`` on (after the observers'
    start-up transient)."""
    t = L["t"]
    return slice(int(np.searchsorted(t, cfg.startup_s)), len(t))


def detection_study(cfg: DetectionConfig, runner: StudyRunner | None = None) -> dict:
    """Run every detector over every log; returns per detector and log the residual and the
    threshold inside the scoring window (float32), plus the logs' references. Computed once per ``runner``
    (:class:`~lagrangian_gp.studies.runner.StudyRunner`)."""
    return runner_or_new(runner).shared(_detection_study, cfg)


def _detection_study(runner: StudyRunner, cfg: DetectionConfig) -> dict:
    cfg = cfg.sized()
    st = iiwa_study(IiwaConfig(seed=cfg.seed, small=cfg.small), runner)
    cal, runs = _detection_runs(runner, cfg)  # the runs are simulated in worker processes while this one works
    logs = {"calibration": cal, "free": [], "contact": []}
    obs = _observers(st)
    Ts = 1.0 / st.cfg.rate_hz
    common = dict(sample_time=Ts, debounce=cfg.debounce, release=cfg.release)
    # calibration: the fixed thresholds, and the per-joint scale of the adaptive ones
    outs, Sigma = _observe_log(st.lgp, obs, cal, cfg)
    dets = {}
    for name, o in obs.items():
        lgp = o.model is st.lgp
        kw = dict(common, measured_acceleration=True) if lgp else common
        # calibrated on the samples that are scored (after the observers' start-up, cfg.startup_s)
        fixed = FixedThreshold.from_residual(np.asarray(outs[name].r)[scoring_window(cal, cfg)], margin=cfg.margin, debounce=cfg.debounce)
        dets[(name, "fixed")] = ContactDetector(o, fixed, **kw)
        adaptive = ContactDetector(o, AdaptiveThreshold(cfg.kappa, 0.0, noise=SENSOR_NOISE_TAU), **kw)
        dets[(name, "adaptive")] = adaptive
        dets[(name, "adaptive_cal")] = calibrate_detector(adaptive, cal["t"], cal["q"], cal["dq"], cal["tau"], cal["ddq"], margin=cfg.margin,
                                                          skip_s=cfg.startup_s, observer_output=outs[name], covariance=Sigma)
        if lgp:
            dets[(name, "bound")] = ContactDetector(o, BoundThreshold(cfg.delta, noise=SENSOR_NOISE_TAU), **kw)
        # the rate threshold's spread σ_j(K_k) (level 1, unit scales): calibrated on free runs in rate_scores
        unit = RateThreshold(cfg.rate_per_min, cfg.rate_window_s, noise=SENSOR_NOISE_TAU, level=1.0, joint_scale=np.ones(o.n_dof))
        dets[(name, RATE_UNIT)] = ContactDetector(o, unit, **kw)
    progress("detection", "calibrated the fixed thresholds on the calibration log", st.t0)
    res = {key: {"free": [], "contact": [], "calibration": None} for key in dets}
    refs = {"free": [], "contact": []}
    # one log at a time, each as soon as it is simulated; with an open simulation stream, a log
    # goes to its worker whenever that is idle (observing groups of logs in batched scans,
    # run_many, was not faster here: the scans are cheap per step when Σ_τ is given; it held
    # 0.5 GB more)
    stream = runner.stream
    todo = itertools.chain([("calibration", cal, outs, Sigma)], ((kind, L, None, None) for kind, L in runs))
    pending = []

    def record(block):
        """Store the finished logs' items in log order (``block``: wait for the worker's)."""
        while pending and (block or not isinstance(pending[0][3], Future) or pending[0][3].done()):
            i, kind, L, items = pending.pop(0)
            if isinstance(items, Future):  # the worker's (this process's if it failed)
                items = result_or_here(items, _detect_log, st.lgp, obs, dets, L, cfg)
            for key, item in items.items():
                if kind == "calibration":
                    res[key]["calibration"] = item
                else:
                    res[key][kind].append(item)
            progress("detection", f"{kind} log {i}: {len(dets)} detectors", st.t0)

    for i, (kind, L, outs, Sigma) in enumerate(todo):
        job = None
        if kind != "calibration":
            logs[kind].append(L)
            w = scoring_window(L, cfg)
            refs[kind].append(reference_events(L["t"][w], contact=L["contact"][w], tau_ext=L["tau_ext"][w]))
            if stream is not None and stream.idle():  # the worker has finished its runs and logs
                job = stream.submit(_detect_log, st.lgp, obs, dets, {k: L[k] for k in ("t", "q", "dq", "tau", "ddq")}, cfg)
        pending.append((i, kind, L, job if job is not None else _detect_log(st.lgp, obs, dets, L, cfg, outs, Sigma)))
        record(block=False)
    record(block=True)
    return {"cfg": cfg, "logs": logs, "res": res, "refs": refs, "describe": {k: d.describe() for k, d in dets.items()}, "dt": Ts}


# ----------------------------------------------------------------------------- scoring
class _Sweep(NamedTuple):
    """A log's decisions at every scale of a sweep (:func:`~lagrangian_gp.detection.decide_scales`,
    one vmapped scan), computed once per log, and ‖r‖."""

    th: np.ndarray
    decisions: dict  # scale -> (contact (T,), link (T,))
    r_norm: np.ndarray


def _sweep_inputs(r, th, cfg, scales=(1.0,)):
    """The decisions at ``scales`` of one log (:class:`_Sweep`)."""
    scales = tuple(float(s) for s in scales)
    c, lk = decide_scales(r, th, scales, debounce=cfg.debounce, release=cfg.release)
    return _Sweep(th, {s: (c[i], lk[i]) for i, s in enumerate(scales)}, np.linalg.norm(np.asarray(r), axis=-1))


def _events(t, r, th, scale, cfg, merge_s=None):
    """Events with the threshold × ``scale``; ``th`` may be the precomputed :func:`_sweep_inputs`
    (at this scale); ``merge_s``: alarms starting within it of the previous one's start are one
    (a rate threshold)."""
    sweep = th if isinstance(th, _Sweep) and float(scale) in th.decisions else _sweep_inputs(r, getattr(th, "th", th), cfg, (scale,))
    c, lk = sweep.decisions[float(scale)]
    return contact_events(t, c, lk, r, r_norm=sweep.r_norm, merge_s=merge_s)


def zero_fa_scale(items, debounce: int) -> float:
    """The smallest threshold factor with no alarm on the given ``(r, θ)`` logs: the largest
    ratio |r_j|/θ_j that holds for ``debounce`` consecutive samples on any joint."""
    s = 0.0
    for r, th in items:
        ratio = np.abs(r.astype(np.float64)) / th.astype(np.float64)
        win = ratio.copy()
        for m in range(1, debounce):
            win[m:] = np.minimum(win[m:], ratio[:-m])
        s = max(s, float(win[debounce - 1 :].max()))
    return s


def score_runs(free, contact, scale: float, cfg: DetectionConfig, merge_s=None) -> dict:
    """Scores with every threshold × ``scale``: false alarms on the ``free`` runs, a list of
    ``(t, r, θ)``, and the per-contact outcomes on the ``contact`` runs, a list of
    ``(t, r, θ, reference Events, contacts)``; θ may be given as its :func:`_sweep_inputs`
    (computed once per log for a sweep of scales)."""
    fa, minutes = 0, 0.0
    for t, r, th in free:
        fa += len(_events(t, r, th, scale, cfg, merge_s))
        minutes += (t[-1] - t[0]) / 60.0
    per = {"detected": [], "delay_s": [], "link": [], "ref_link": [], "force": [], "kind": []}
    fa_c, min_c = 0, 0.0
    for t, r, th, ref, contacts in contact:
        sc = score_events(t, _events(t, r, th, scale, cfg, merge_s), ref, grace_s=cfg.grace_s)
        cs = [min(contacts, key=lambda c: abs(c.onset_s - ts)) for ts in ref.start_s]
        per["detected"] += sc["detected"].tolist()
        per["delay_s"] += sc["delay_s"].tolist()
        per["link"] += sc["link"].tolist()
        per["ref_link"] += ref.link.tolist()
        per["force"] += [c.peak_N for c in cs]
        per["kind"] += [c.kind for c in cs]
        fa_c += sc["false_alarms"]
        min_c += sc["free_minutes"]
    per = {k: np.asarray(v) for k, v in per.items()}
    return {"fa_free": fa, "free_min": minutes, "fa_contact": fa_c, "contact_free_min": min_c, "per": per}


def _runs(study, key):
    cfg, logs, res = study["cfg"], study["logs"], study["res"][key]
    free = [(L["t"][scoring_window(L, cfg)], r, th) for L, (r, th) in zip(logs["free"], res["free"])]
    contact = [(L["t"][scoring_window(L, cfg)], r, th, ref, L["contacts"])
               for L, (r, th), ref in zip(logs["contact"], res["contact"], study["refs"]["contact"])]
    return free, contact


def rate_scores(study, name: str, rate_per_min: float, method: str = "conformal") -> tuple[dict, dict]:
    """The rate threshold on observer ``name``: calibrated on the first half of the free runs
    (:meth:`~lagrangian_gp.detection.RateThreshold.calibrate_scores` on |r|/σ(K) of the
    :data:`RATE_UNIT` detector), its alarms on the other half against the Poisson 95 % interval of
    R × minutes, and the contacts' scores at that level (alarms merged within the window).
    Returns ``(metrics, per-contact outcomes)``."""
    from scipy import stats

    cfg = study["cfg"]
    free, contact = _runs(study, (name, RATE_UNIT))
    n_cal = max(len(free) // 2, 1)
    ratios = [np.abs(r.astype(np.float64)) / th.astype(np.float64) for _, r, th in free[:n_cal]]
    thr = RateThreshold(rate_per_min, cfg.rate_window_s, method).calibrate_scores(ratios, study["dt"], debounce=cfg.debounce)
    s = thr.level * np.asarray(thr.joint_scale)
    held_out = [(t, r, th * s) for t, r, th in free[n_cal:]] or [(t, r, th * s) for t, r, th in free]
    scaled = [(t, r, th * s, ref, cs) for t, r, th, ref, cs in contact]
    sc = score_runs(held_out, scaled, 1.0, cfg, merge_s=cfg.rate_window_s)
    m = summarize(sc)
    minutes = sc["free_min"]
    lo, hi = (int(stats.poisson.ppf(q, rate_per_min * minutes)) for q in (0.025, 0.975))
    m.update(detected=int(sc["per"]["detected"].sum()), n_contacts=int(len(sc["per"]["detected"])),
             contact_false_alarms=int(sc["fa_contact"]), rate_per_min=rate_per_min, method=method, window_s=cfg.rate_window_s, level=thr.level,
             joint_scale=np.asarray(thr.joint_scale).tolist(), calibration=thr.calibration.to_dict(),
             calibration_runs=n_cal, held_out_alarms=int(sc["fa_free"]), held_out_minutes=minutes,
             held_out_expected=rate_per_min * minutes, held_out_poisson95=[lo, hi],
             rate_held=bool(lo <= sc["fa_free"] <= hi), held_out_is_calibration=len(free) == n_cal)
    return m, sc["per"]


def force90(force, detected, min_tail: int = 10) -> float:
    """The smallest F such that ≥ 90 % of the events with peak ≥ F are detected (tails of at
    least ``min_tail`` events); inf when no such tail."""
    order = np.argsort(force)
    f, d = np.asarray(force)[order], np.asarray(detected)[order].astype(float)
    tail_rate = np.cumsum(d[::-1])[::-1] / np.arange(len(d), 0, -1)
    ok = (tail_rate >= 0.9) & (np.arange(len(d), 0, -1) >= min_tail)
    return float(f[np.argmax(ok)]) if ok.any() else float("inf")


def summarize(sc, prefix="") -> dict:
    """The reported metrics of one :func:`score_runs` result (keys with ``prefix``)."""
    per = sc["per"]
    hit = per["detected"].astype(bool)
    out = {}
    bins = np.digitize(per["force"], FORCE_BINS[1:-1])
    out[f"detection_rate_bins{prefix}_1"] = [float(hit[bins == b].mean()) if np.any(bins == b) else float("nan") for b in range(len(FORCE_BINS) - 1)]
    for kind in ("collision", "push"):
        sel = per["kind"] == kind
        out[f"detection_rate_{kind}{prefix}_1"] = float(hit[sel].mean()) if sel.any() else float("nan")
        out[f"force90_{kind}{prefix}_N"] = force90(per["force"][sel], hit[sel])
    out[f"detection_rate_all{prefix}_1"] = float(hit.mean()) if len(hit) else float("nan")
    out[f"force90_all{prefix}_N"] = force90(per["force"], hit)
    d = per["delay_s"][hit]
    out[f"delay_median{prefix}_s"] = float(np.median(d)) if len(d) else float("nan")
    out[f"delay_p95{prefix}_s"] = float(np.percentile(d, 95)) if len(d) else float("nan")
    dc = per["delay_s"][hit & (per["kind"] == "collision")]
    out[f"delay_median_collision{prefix}_s"] = float(np.median(dc)) if len(dc) else float("nan")
    lk, rl = per["link"][hit], per["ref_link"][hit]
    out[f"isolation_accuracy{prefix}_1"] = float(np.mean(lk == rl)) if hit.any() else float("nan")
    out[f"isolation_within_one{prefix}_1"] = float(np.mean(np.abs(lk - rl) <= 1)) if hit.any() else float("nan")
    out[f"isolation_above_true{prefix}_1"] = float(np.mean(lk > rl)) if hit.any() else float("nan")
    out[f"false_alarms_free{prefix}_per_min"] = sc["fa_free"] / sc["free_min"]
    out[f"false_alarms_contact{prefix}_per_min"] = sc["fa_contact"] / max(sc["contact_free_min"], 1e-12)
    return out


def evaluate_detector(free, contact, cfg: DetectionConfig) -> tuple[dict, np.ndarray, dict]:
    """Every reported metric of one detector: at its setting and at zero false alarms over the
    free runs (keys ``*_zero_fa_*``), its ROC (rows: scale, false alarms per minute, detection
    rate of all contacts and of the collisions) and the per-event outcomes at zero false alarms."""
    mean_th = np.mean([th.mean(axis=0) for _, _, th in free], axis=0).tolist()
    s0 = zero_fa_scale([(r, th) for _, r, th in free], cfg.debounce)
    roc = s0 * np.logspace(-0.6, 0.4, cfg.n_scales)
    scales = (1.0, s0 * (1 + 1e-9), *roc)
    pre = lambda r, th: (r, _sweep_inputs(r, th, cfg, scales))  # noqa: E731 - once per log: every scale in one scan
    free = [(t, *pre(r, th)) for t, r, th in free]
    contact = [(t, *pre(r, th), ref, cs) for t, r, th, ref, cs in contact]
    m = summarize(score_runs(free, contact, 1.0, cfg))
    at0 = score_runs(free, contact, s0 * (1 + 1e-9), cfg)
    m.update(summarize(at0, "_zero_fa"))
    m["zero_fa_scale_1"] = s0
    m["threshold_mean_free_Nm"] = mean_th
    rows = []
    for s in roc:
        p = score_runs(free, contact, s, cfg)
        coll = p["per"]["kind"] == "collision"
        rows.append([s, p["fa_free"] / p["free_min"], p["per"]["detected"].mean(), p["per"]["detected"][coll].mean() if coll.any() else np.nan])
    return m, np.asarray(rows), at0["per"]


def _evaluate_all(study, keys, stream=None) -> dict:
    """:func:`evaluate_detector` of every detector in ``keys``. With a simulation ``stream``,
    every other one is scored in its worker while this process scores the rest; the scores are
    the same."""
    c = study["cfg"]
    futures = {key: stream.submit(evaluate_detector, *_runs(study, key), c) for key in keys[::2]} if stream else {}
    out = {key: evaluate_detector(*_runs(study, key), c) for key in keys if key not in futures}
    for key, f in futures.items():  # a failed worker's (or, f None, without workers) are scored here
        out[key] = result_or_here(f, evaluate_detector, *_runs(study, key), c)
    return out


def threshold_tracking(free) -> dict:
    """How a state-dependent threshold follows the free-motion residual: per joint, the
    correlation of θ_j with |r_j| and θ_j's relative variation (std / mean), every 10th sample."""
    r = np.concatenate([np.abs(r[::10]) for _, r, _ in free]).astype(np.float64)
    th = np.concatenate([th[::10] for _, _, th in free]).astype(np.float64)
    corr = [float(np.corrcoef(th[:, j], r[:, j])[0, 1]) if th[:, j].std() > 0 and r[:, j].std() > 0 else float("nan")
            for j in range(r.shape[1])]
    return {"threshold_residual_corr_free_1": corr, "threshold_variation_free_1": (th.std(axis=0) / th.mean(axis=0)).tolist(),
            "residual_to_threshold_max_free_1": (r / th).max(axis=0).tolist()}


def rate_markdown(metrics: dict, observers=OBSERVERS, labels=None) -> str:
    """The table at the stated false-alarm rate: per observer, the held-out alarms against their
    Poisson interval, F₉₀ and the delay; beside it the calibrated fixed threshold on the same runs."""
    labels = labels or LABELS
    lines = ["| detector | rate [1/min] (method) | held-out alarms (95 % interval) | F₉₀ collisions / all [N] | "
             "detected | delay median [ms] | fixed, same runs: alarms / detected |", "|---|---|---|---|---|---|---|"]
    for name in observers:
        for key in ("rate", "rate_long"):
            m = metrics[name].get(key)
            if m is None:
                continue
            f = m.get("fixed_same_runs", {})
            lines.append(
                f"| {labels[name]} | {m['rate_per_min']:g} ({m['method']}) | {m['held_out_alarms']} in {m['held_out_minutes']:.1f} min "
                f"({m['held_out_poisson95'][0]}-{m['held_out_poisson95'][1]}) | {m['force90_collision_N']:.3g} / {m['force90_all_N']:.3g} | "
                f"{m['detected']}/{m['n_contacts']} | {1e3 * m['delay_median_s']:.0f} | "
                f"{f.get('held_out_alarms', '-')} / {f.get('detected', '-')} |")
    return "\n".join(lines) + "\n"


def detection_markdown(metrics: dict, observers=OBSERVERS, labels=None) -> str:
    """The results table: per detector, at zero false alarms over the free run and at its setting."""
    labels = labels or LABELS
    lines = [
        "| detector | F₉₀ collisions [N] | F₉₀ all [N] | rate 2-4 / 4-8 / 8-16 / 16-40 N | delay median / p95 [ms] | "
        "isolation exact / ±1 | false alarms/min at setting | F₉₀ coll. at setting [N] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in observers:
        for thr in THRESHOLDS:
            m = metrics[name].get(thr, {"applicable": False})
            if not m.get("applicable", True):
                continue
            rates = " / ".join(f"{x:.2f}" for x in m["detection_rate_bins_zero_fa_1"])
            lines.append(
                f"| {labels[name]}, {thr} | {m['force90_collision_zero_fa_N']:.3g} | {m['force90_all_zero_fa_N']:.3g} | {rates} | "
                f"{1e3 * m['delay_median_zero_fa_s']:.0f} / {1e3 * m['delay_p95_zero_fa_s']:.0f} | "
                f"{m['isolation_accuracy_zero_fa_1']:.2f} / {m['isolation_within_one_zero_fa_1']:.2f} | "
                f"{m['false_alarms_free_per_min']:.2f} | {m['force90_collision_N']:.3g} |"
            )
    return "\n".join(lines) + "\n"


def roc_figure(roc, observers, labels, *, floor, xlabel, ylabel, title):
    """One panel per threshold kind: detection rate against false alarms per minute (log axis,
    0 drawn at ``floor``) for every observer in ``roc[(observer, threshold)] = (fpm, rate)``."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(THRESHOLDS), figsize=(18, 4.5), sharey=True)
    for ax, thr in zip(axes, THRESHOLDS):
        for name in observers:
            if (name, thr) in roc:
                fpm, rate = roc[(name, thr)]
                ax.plot(np.maximum(fpm, floor), rate, ".-", label=labels[name])
        ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_title(f"{thr} threshold")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(ylabel)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def rate_force_figure(metrics, cfg):
    """Detection rate against peak force at the stated false-alarm rate: one curve per observer
    of :data:`RATE_CURVES`, the contacts in the force bins, both kinds together."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    centers = np.sqrt(np.asarray(FORCE_BINS[:-1]) * np.asarray(FORCE_BINS[1:]))
    for name in RATE_CURVES:
        m = metrics[name]["rate"]
        f = m["force90_collision_N"]
        f90 = f"{f:.3g} N" if np.isfinite(f) else f"> {FORCE_BINS[-1]:g} N"
        ax.semilogx(centers, m["detection_rate_bins_1"], marker="o", label=f"{LABELS[name]} (collisions: F₉₀ {f90})")
    ax.set_xticks(FORCE_BINS, [f"{b:g}" for b in FORCE_BINS])
    ax.set_xticks([], minor=True)
    ax.set_xlabel("peak contact force [N] (bins 2-4, 4-8, 8-16, 16-40 N)")
    ax.set_ylabel("fraction of contacts detected")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"detection at {cfg.rate_per_min:g} false alarm{'' if cfg.rate_per_min == 1 else 's'} per minute of free motion")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def run_detection(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """``lgp reproduce detection``: every detector at its setting and at zero false alarms over the
    free run, ROC curves over the threshold scale, and the detection rate against the force."""
    runner = runner_or_new(runner)
    t0 = time.perf_counter()
    cfg = DetectionConfig(seed=seed, small=small)
    # at full size, a worker simulates the runs and takes half of the logs and of the scoring
    own = runner.stream is None and not small and n_cores() > 1
    if own:
        runner.open_stream()
    try:
        study = detection_study(cfg, runner)
        scores = _evaluate_all(study, [(name, thr) for name in OBSERVERS for thr in THRESHOLDS if (name, thr) in study["res"]],
                               runner.stream)
    finally:
        if own:
            runner.close_stream()
    c = study["cfg"]
    metrics, roc, arrays = {}, {}, {}
    for name in OBSERVERS:
        metrics[name] = {}
        for thr in THRESHOLDS:
            key = (name, thr)
            if key not in study["res"]:
                metrics[name][thr] = {"applicable": False, "note": "no posterior covariance: the bound needs an L-GP"}
                continue
            free, contact = _runs(study, key)
            m, roc_rows, per = scores[key]
            cal = study["res"][key]["calibration"]
            m["calibration_alarms_1"] = len(_events(np.arange(len(cal[0])) * study["dt"], *cal, 1.0, c))
            m["threshold"] = study["describe"][key]["threshold"]
            m["scale"] = study["describe"][key]["scale"]
            if thr == "adaptive" and study["describe"][key]["threshold"].get("hinf2"):
                m.update(threshold_tracking(free))
            roc[key] = (roc_rows[:, 1], roc_rows[:, 2], roc_rows[:, 3])
            arrays[f"roc_{name}_{thr}"] = roc_rows
            arrays[f"events_{name}_{thr}"] = np.stack([per["force"], per["detected"], per["delay_s"], per["link"], per["ref_link"]], axis=1)
            metrics[name][thr] = m
    for name in OBSERVERS:  # at the stated false-alarm rate, and the fixed threshold on the same runs
        metrics[name]["rate"], per = rate_scores(study, name, c.rate_per_min)
        arrays[f"events_{name}_rate"] = np.stack([per["force"], per["detected"], per["delay_s"], per["link"], per["ref_link"]], axis=1)
        if c.rate_long_per_min is not None:
            metrics[name]["rate_long"], _ = rate_scores(study, name, c.rate_long_per_min, "evt")
        free, contact = _runs(study, (name, "fixed"))
        sc_f = score_runs(free[max(len(free) // 2, 1):] or free, contact, 1.0, c)
        metrics[name]["rate"]["fixed_same_runs"] = {"held_out_alarms": int(sc_f["fa_free"]), "detected": int(sc_f["per"]["detected"].sum()),
                                                    "contact_false_alarms": int(sc_f["fa_contact"])}
    ev = score_runs(*_runs(study, (OBSERVERS[0], "fixed")), 1.0, c)["per"]
    arrays["event_force_N"], arrays["event_link"] = ev["force"], ev["ref_link"]
    arrays["event_is_collision"] = (ev["kind"] == "collision").astype(int)
    ref = metrics["param_mo"]["fixed"]["force90_collision_zero_fa_N"]
    free_min = sum((L["t"][-1] - L["t"][scoring_window(L, c)][0]) / 60.0 for L in study["logs"]["free"])
    targets = {"force90_collision_pcls_fixed_zero_fa_N": ref, "force90_collision_ratio_target_1": 0.5, "delay_median_target_s": 0.02}
    for name in ("lgp_mo_adaptive", "lgp_pdmo_adaptive"):
        for thr in ("adaptive", "adaptive_cal"):
            f = metrics[name][thr]["force90_collision_zero_fa_N"]
            targets[f"force90_collision_ratio_{name}_{thr}_vs_pcls_fixed_1"] = f / ref if np.isfinite(ref) and ref > 0 else float("nan")
            targets[f"delay_median_{name}_{thr}_zero_fa_s"] = metrics[name][thr]["delay_median_zero_fa_s"]
    f_p = metrics["param_mo"]["rate"]["force90_collision_N"]
    for name in ("lgp_mo_static", "lgp_mo_adaptive", "lgp_pdmo_adaptive"):
        f = metrics[name]["rate"]["force90_collision_N"]
        targets[f"force90_collision_ratio_{name}_vs_pcls_at_rate_1"] = f / f_p if np.isfinite(f_p) and f_p > 0 else float("nan")
    targets["force90_collision_ratio_at_rate_target_1"] = 0.8
    targets["rate_held"] = {name: metrics[name]["rate"]["rate_held"] for name in OBSERVERS}
    metrics["targets"] = targets
    metrics["setup"] = {
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(c).items()},
        "n_events": int(len(ev["force"])),
        "n_collisions": int(np.sum(ev["kind"] == "collision")),
        "free_run_min": free_min,
        "contact_run_min": sum((L["t"][-1] - L["t"][scoring_window(L, c)][0]) / 60.0 for L in study["logs"]["contact"]),
        "force_bins_N": list(FORCE_BINS),
        "note": "fixed: calibrated per joint on the contact-free calibration log (1.0x speed, margin); adaptive: "
        "kappa sqrt(g_inf Sigma_jj + g_2 sigma_n^2) + floor; bound: Lemma 1 + discrete Theorem 1 / PD certificate; "
        "*_zero_fa_*: threshold scaled to the smallest factor with no alarm over the free run (zero_fa_scale_1); "
        "force90_*: smallest F with >= 90 % of the events of peak >= F detected (tails of >= 10 events)",
        "markdown": rate_markdown(metrics) + "\n" + detection_markdown(metrics),
        "study_s": round(time.perf_counter() - t0, 1),
    }
    figs = {}
    fig = roc_figure({k: (v[0], v[1]) for k, v in roc.items()}, OBSERVERS, LABELS, floor=1e-2,
                     xlabel="false alarms per minute (free run; 0 plotted at 0.01)",
                     ylabel="detection rate (all contacts)", title="simulated iiwa: ROC over the threshold scale")
    figs["detection_roc"] = fig
    figs["detection_rate_vs_force"] = rate_force_figure(metrics, c)
    return metrics, figs, arrays
