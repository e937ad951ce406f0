# SPDX-License-Identifier: MIT
r"""Fit, predict, evaluate, observe and detect on logged robot data: the Python API behind
``lgp fit / predict / evaluate / observe / detect`` (``docs/cli.md``).

Model kinds (``fit_logs(kind=...)``, the CLI's ``--model``):

* ``lgp``: the L-GP. With a URDF, the robot's physically consistent LS model (LMIs) is
  identified first on all samples and used as the prior mean; without one it is purely
  data-driven (zero prior mean). Noise variances estimated from the logs, hyperparameters by
  marginal likelihood, and a do-no-harm check on held-out time blocks that shrinks the GP's
  correction toward the prior when it does not help (:func:`fit_logs`); the paper's
  held-out torque least squares is ``method="lsq"``.
* ``segp`` (also ``gp``): the SE-GP, one SE-ARD GP per joint (marginal likelihood).
* ``pcls-segp``: the common semi-parametric model, the PC-LS model of the URDF (identified as
  for ``pcls``) plus an SE-GP on its torque residual (needs ``urdf``).
* ``ls`` / ``pcls``: unconstrained / physically consistent least squares on the URDF's
  regressor (needs ``urdf``).

Training samples: D equidistant samples over the concatenated logs. A model file stores the
kind, the source files, the joint count and each log's preprocessing
(:mod:`lagrangian_gp.data.logs`) and the fit report (:func:`format_fit_report`); predicting
on new logs preprocesses them with the model's cut-off and input filtering. Everything after the fit works on any model through its protocol
(:class:`~lagrangian_gp.protocol.AbstractTorqueModel`): ``torque``, ``has_covariance``,
``observer_model``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings

import jax
import numpy as np

from . import bounds
from ._version import __version__
from .baselines.identification import (
    COULOMB_SHARPNESS,
    IdentifiedModel,
    base_parameter_table,
    delay_confirmation,
    least_squares,
    load_friction_check,
    physically_consistent_least_squares,
    presliding_check,
    ripple_periods,
    stacked_regressor,
)
from .baselines.segp import fit_segp
from .consistency import check_states, make_consistent
from .data.logs import (
    GAP_FACTOR,
    LogSource,
    LogWarning,
    RobotLog,
    as_source,
    gap_segments,
    lag_rows,
    load_log,
    load_logs,
    raw_segments,
    read_log,
    static_joints,
)
from .data.rules import (
    HELD_OUT_BLOCKS,
    HELD_OUT_OF,
    MAX_CUTOFF_FRACTION,
    estimate_noise,
    select_cutoff,
    select_torque_delay,
    selection_blocks,
    time_series_check,
)
from .detection import (
    AdaptiveThreshold,
    BoundThreshold,
    ContactDetector,
    FixedThreshold,
    RateThreshold,
    contact_events,
    reference_events,
    score_events,
)
from .error_model import ErrorModel, coverage_report, fit_error_model
from .errors import DataError, NumericalError, OptionError
from .exported import export_observer_step, load_exported
from .exported_onnx import export_observer_onnx, load_onnx
from .fitting import fit, fit_sparse
from .io import load
from .observers import (
    CovarianceAdaptiveGain,
    MomentumObserver,
    PDMomentumObserver,
    StaticGain,
    presliding_friction,
)
from .observers.theory import theorem1
from .options import (
    AUTO,
    DEFAULT_CUTOFF_HZ,
    GRAM_ENTRIES,
    MODEL_ALIASES,
    SEGP_SAMPLES,
    DetectorOptions,
    FitMethod,
    FitOptions,
    GainKind,
    Guard,
    MeanKind,
    ModelKind,
    ObserverForm,
    ObserverOptions,
    PayloadObserver,
    PayloadOptions,
    Runtime,
    ThresholdKind,
    auto_or,
    integer_at_least,
    nonnegative,
    positive,
)
from .payload import (
    frame_placement,
    identify_payload_shared,
    identify_payload_from_torques,
    payload_regressor,
    residual_covariance,
)
from .posterior.noise import prior_torque
from .posterior.prior import LagrangianPrior
from .posterior.sparse import InducingSizes, SparseLagrangianGP
from .records import read_record
from .robots.lumped import fit_lumped
from .robots.pinocchio_robot import PinocchioRobot, urdf_joint_names
from .robots.presliding import presliding_state

__all__ = [
    "KINDS",
    "KIND_ALIASES",
    "fit_logs",
    "choose_cutoff",
    "held_out_check",
    "guard_scale",
    "selection_blocks",
    "format_fit_report",
    "save_fitted",
    "load_model",
    "load_log_for_model",
    "predict_log",
    "log_torque_mean",
    "history_torque",
    "log_states",
    "choose_torque_delay",
    "with_torque_delay",
    "evaluate_log",
    "observe_log",
    "create_observer",
    "payload_log",
    "model_info",
    "INFO_KEYS",
    "error_model_of",
    "create_detector",
    "detector_options",
    "detect_log",
    "training_indices",
    "auto_samples",
    "load_friction_check",
]

KINDS = ModelKind.values()
KIND_ALIASES = MODEL_ALIASES
MAX_ID_SAMPLES = 5000  # samples used by the LS identifications (equidistant)
METHODS = FitMethod.values()
GUARDS = Guard.values()
GUARD_BLOCKS = HELD_OUT_OF
GUARD_HELD_BLOCKS = HELD_OUT_BLOCKS
"""0-based: blocks 2 and 4 of the 5 contiguous time blocks of the training samples are held out."""
GUARD_CHECK_SAMPLES = 1000


def _concat(logs: list[RobotLog]):
    cat = lambda k: np.concatenate([getattr(lg, k) for lg in logs])  # noqa: E731
    return cat("q"), cat("dq"), cat("ddq"), cat("tau")


def _every_row_note(D: int, T: int, kind: str) -> None:
    """A warning when the training samples are every row of the logs (nothing set aside)."""
    if D >= T:
        held = " (the held-out check then uses blocks of these same rows)" if kind == "lgp" else ""
        warnings.warn(f"--samples {D} takes every one of the logs' {T} rows for training: no row is left out{held}; "
                      "record a longer log, or check the model on another one (lgp evaluate, --validate)", LogWarning, stacklevel=3)


def auto_samples(kind: str, n_dof: int, information_limit: int, rows: int, mean_robot: bool = True) -> int:
    """``--samples auto``: for the L-GP with a mean robot (a URDF's PC-LS prior, or the lumped
    mean) ⌊GRAM_ENTRIES / n⌋ samples (a Gram matrix of at most 700 torque observations: 100
    samples of a 7-joint arm, 350 of a 2-joint one), at most the log's information limit 2·f_c·T
    (samples closer than 1/(2 f_c) carry nothing new); for a GP without a mechanical mean (the
    SE-GP kinds, the L-GP with ``mean="none"``) SEGP_SAMPLES = 100, because on new motion those
    get worse with more samples of one trajectory (docs/benchmarks.md, "data_driven.py"); never
    more than the logs' rows, never fewer than 2."""
    structured = kind == "lgp" and mean_robot
    D = min(GRAM_ENTRIES // max(int(n_dof), 1), max(int(information_limit), 2)) if structured else SEGP_SAMPLES
    return int(max(2, min(D, rows)))


def training_indices(n_total: int, D: int) -> np.ndarray:
    """D equidistant sample indices in [0, n_total)."""
    D = integer_at_least("--samples", D, 2)
    if D > n_total:
        raise OptionError(f"--samples {D} exceeds the {n_total} samples in the data; use fewer")
    return np.unique(np.linspace(0, n_total - 1, D).round().astype(int))


def _robot(urdf, n):
    robot = PinocchioRobot.from_urdf(urdf)
    if robot.n_dof != n:
        raise DataError(f"the URDF {urdf} has {robot.n_dof} joints but the data have {n}")
    return robot


def _id_samples(T: int) -> np.ndarray:
    return np.unique(np.linspace(0, T - 1, min(T, MAX_ID_SAMPLES)).round().astype(int))


def _identify(method, urdf, q, dq, ddq, tau, report=None, states=None):
    """The LS or PC-LS model of the logs; PC-LS with the load-dependent friction where
    :func:`load_friction_check` keeps it (its verdict in ``report["load_friction"]``) and, given
    ``states`` (z_max -> the pre-sliding states of every row, :func:`log_states`), with the
    pre-sliding friction where :func:`presliding_check` keeps it (``report["presliding"]``)."""
    robot = _robot(urdf, q.shape[1])
    idx = _id_samples(len(q))
    if method == "ls":
        return least_squares(robot, q[idx], dq[idx], ddq[idx], tau[idx])
    check = load_friction_check(robot, q[idx], dq[idx], ddq[idx], tau[idx])
    pre = None if states is None else presliding_check(robot, q[idx], dq[idx], ddq[idx], tau[idx], lambda z: states(z)[idx],
                                                       load_friction=check["kept"])
    if report is not None:
        report["load_friction"] = check
        if pre is not None:
            report["presliding"] = pre
    z = pre["limit_rad"] if pre and pre["kept"] else None
    return physically_consistent_least_squares(robot, q[idx], dq[idx], ddq[idx], tau[idx], load_friction=check["kept"],
                                               presliding_limit=z, history=None if z is None else states(z)[idx])


def log_states(logs, limit) -> np.ndarray:
    """The pre-sliding states h of every row of the logs (concatenated; each log from h = 0 at
    its first row, :func:`~lagrangian_gp.robots.presliding.presliding_state`) for a z_max."""
    return np.concatenate([presliding_state(lg.q, limit) for lg in logs])


def history_torque(model, log: RobotLog) -> np.ndarray | None:
    """The pre-sliding friction F h (T, n) of a model (its own, its chain's, or its prior's) along
    a log's positions, or None for a model without that term."""
    pre = presliding_friction(model)
    return None if pre is None else pre.log_torque(log.q)


def log_torque_mean(model, log: RobotLog, mean=None) -> np.ndarray:
    """A model's mean torque along a log (``mean``: the one already computed at the log's states),
    with the pre-sliding friction at the log's states for a model that has it."""
    if isinstance(model, IdentifiedModel) and model.presliding is not None:
        return np.asarray(model.torque_mean(log.q, log.dq, log.ddq, history=model.presliding.state(log.q)))
    mean = np.asarray(model.torque_mean(log.q, log.dq, log.ddq) if mean is None else mean)
    tau_h = history_torque(model, log)
    return mean if tau_h is None else mean + tau_h


def identification_summary(model, q, dq, ddq, tau, joint_names=None, history=None) -> dict:
    """An identified model's summary with its base parameters and their standard errors on the
    identification samples (:func:`~lagrangian_gp.baselines.identification.base_parameter_table`;
    ``history``: the pre-sliding states of every row, for a model with that term)."""
    idx = _id_samples(len(q))
    return model.summary() | {"base_parameters": base_parameter_table(model, q[idx], dq[idx], ddq[idx], tau[idx], joint_names=joint_names,
                                                                      history=None if history is None else history[idx])}


def choose_cutoff(paths, cutoff_hz="auto", *, urdf=None, gap_factor: float = GAP_FACTOR):
    """The low-pass cut-off [Hz] of ``lgp fit`` and how it was chosen: ``(fc, info)``.

    ``"auto"`` with a URDF: :func:`~lagrangian_gp.data.rules.select_cutoff` (blocked CV of the
    URDF's linear regressor with friction and offset columns) on the logs' raw segments; without
    a URDF the rule has no robot model, and the cut-off is :data:`DEFAULT_CUTOFF_HZ` (or 0.4 f_s
    when that is lower). A number is used as given.
    See ``docs/theory.md``, "Preprocessing and noise rules"."""
    cutoff_hz = auto_or("--cutoff-hz", cutoff_hz, positive)
    if cutoff_hz != "auto":
        return cutoff_hz, {"rule": "given", "fc_hz": cutoff_hz}
    segs = [s for p in paths for s in raw_segments(p, gap_factor=gap_factor)]
    if not segs:
        raise DataError(f"{', '.join(map(str, paths))}: no segment long enough to filter")
    if urdf is None:
        Ts = float(np.median(np.concatenate([np.diff(s[0]) for s in segs])))
        fc = min(DEFAULT_CUTOFF_HZ, MAX_CUTOFF_FRACTION / Ts)
        return fc, {"rule": "default", "fc_hz": fc,
                    "note": f"no URDF: the CV rule needs the robot's regressor; {fc:g} Hz (the default, at most 0.4 f_s)"}
    n = segs[0][1].shape[1]
    robot = _robot(urdf, n)
    fc, info = select_cutoff(segs, lambda q, dq, ddq: stacked_regressor(robot, q, dq, ddq).reshape(len(q), n, -1))
    return fc, info


def _segment_residuals(paths, logs, prior_model, gap_factor: float = GAP_FACTOR):
    """The raw segments of every log and, with a prior, its torque residual τ − τ̂_prior on the
    log's (filtered) inputs, paired by their first time stamp."""
    segs, res = [], []
    for p, lg in zip(paths, logs):
        lag = int(lg.preprocessing.get("torque_lag_samples", 0))
        for seg in raw_segments(p, gap_factor=gap_factor):
            seg = _lagged_segment(seg, lag)
            a = int(np.searchsorted(lg.t, seg[0][0]))
            b = a + len(seg[0])
            if b > len(lg) or lg.t[a] != seg[0][0]:
                continue  # a segment load_log kept unfiltered or dropped: not part of the estimate
            segs.append(seg)
            if prior_model is not None:
                res.append(lg.tau[a:b] - np.asarray(prior_model.torque_mean(lg.q[a:b], lg.dq[a:b], lg.ddq[a:b])))
    if not segs:
        raise DataError("no segment of the logs can be used for the noise estimate")
    return segs, (res if prior_model is not None else None)


def _lagged_segment(seg, lag: int):
    """A raw segment ``(t, q, dq, tau)`` with the torque of row k + ``lag`` on row k (as
    :meth:`~lagrangian_gp.data.RobotLog.with_torque_lag` pairs a loaded log's rows)."""
    if lag == 0:
        return seg
    t, q, dq, tau = seg
    rows, torque = lag_rows(len(t), lag)
    return t[rows], q[rows], None if dq is None else dq[rows], tau[torque]


def choose_torque_delay(logs, urdf, delay=0.0, presliding="auto"):
    """The delay [s] by which the logs' torque lags their positions, and how it was chosen:
    ``(delay_s, info)``. ``"auto"`` with a URDF: :func:`~lagrangian_gp.data.rules.select_torque_delay`
    (least squares of the URDF's regressor picks the lag; PC-LS on held-out time blocks, with the
    friction terms their rules keep at no delay, the pre-sliding one unless ``presliding="off"``,
    confirms it: :func:`~lagrangian_gp.baselines.identification.delay_confirmation`); without a
    URDF the rule has no robot model and the delay is 0. A number is used as given (0: none)."""
    delay = auto_or("--torque-delay", delay, nonnegative)
    if delay != "auto":
        return float(delay), {"rule": "given", "delay_s": float(delay)}
    if urdf is None:
        return 0.0, {"rule": "no URDF: the delay rule needs the robot's regressor; no delay", "delay_s": 0.0}
    n = logs[0].n_dof
    robot = _robot(urdf, n)
    segs = [(lg.t[a:b], lg.q[a:b], lg.dq[a:b], lg.ddq[a:b], lg.tau[a:b]) for lg in logs for a, b in lg.segments]
    def confirm(q, dq, ddq, y0, y1, rows):  # PC-LS with the friction terms their rules keep at no delay
        seg_of, k_of = rows
        states = None if presliding == "off" else (
            lambda z: np.concatenate([presliding_state(s[1], z)[k_of[seg_of == i]] for i, s in enumerate(segs)]))
        return delay_confirmation(robot, q, dq, ddq, y0, y1, states)

    d, info = select_torque_delay(segs, lambda q, dq, ddq: stacked_regressor(robot, q, dq, ddq).reshape(len(q), n, -1), confirm=confirm)
    return d, dict(info, delay_s=d)


def _aligned_logs(logs, urdf, delay=0.0, presliding="auto"):
    """``(logs aligned by the torque delay, delay_s, info)`` (:func:`choose_torque_delay`)."""
    d, info = choose_torque_delay(logs, urdf, delay, presliding)
    return [with_torque_delay(lg, d) for lg in logs], d, info


def with_torque_delay(log: RobotLog, delay_s: float) -> RobotLog:
    """The log with its torque aligned to its positions for a delay [s] (the torque of row
    k + round(delay / T_s) on row k; :meth:`~lagrangian_gp.data.RobotLog.with_torque_lag`)."""
    lag = int(round(float(delay_s) / log.sample_time)) if delay_s else 0
    return log.with_torque_lag(lag)


def _rms(e, axis=None):
    return np.sqrt(np.mean(np.asarray(e) ** 2, axis=axis))


def held_out_check(model, prior, q, dq, ddq, tau):
    r"""The do-no-harm check of an L-GP on held-out samples (``docs/theory.md``, "Do no harm").

    With e = τ − τ̂_prior and d = τ̂_GP − τ̂_prior (the GP's correction) on the samples:
    λ* = clip(⟨e, d⟩/⟨d, d⟩, 0, 1), the scale of the correction that minimises the held-out
    MSE. Also the ±2σ coverage, σ² = the predictive variance (the posterior variance plus the
    noise: :meth:`~lagrangian_gp.posterior.AbstractPosterior.predictive_torque`). ``prior``: the
    mean robot the correction is measured from (the model's own, ``model.prior``). Returns a
    dict (RMS in Nm)."""
    pm = np.asarray(jax.vmap(lambda a, b, c: prior_torque(prior, a, b, c))(q, dq, ddq))
    g = model.predictive_torque(q, dq, ddq)
    mu, var = np.asarray(g.mean), np.diagonal(np.asarray(g.cov), axis1=1, axis2=2)
    e, d = tau - pm, mu - pm
    lam = float(np.clip(np.sum(e * d) / np.sum(d * d), 0.0, 1.0)) if np.sum(d * d) > 0 else 0.0
    z = np.abs(tau - mu) / np.sqrt(np.maximum(var, 1e-300))
    return {"samples": int(len(q)), "rms_prior_Nm": float(_rms(e)), "rms_lgp_Nm": float(_rms(e - d)),
            "rms_prior_joints_Nm": _rms(e, 0).tolist(), "rms_lgp_joints_Nm": _rms(e - d, 0).tolist(),
            "lambda_star": lam, "rms_shrunk_Nm": float(_rms(e - lam * d)),
            "within_2sigma": float(np.mean(z <= 2.0)), "within_2sigma_joints": np.mean(z <= 2.0, 0).tolist(),
            "within_2sigma_nominal": 0.9545}


def guard_scale(check: dict, guard: str) -> float:
    """The correction scale the guard applies: ``"shrink"`` λ*; ``"binary"`` 1 if the GP's
    held-out RMS is below the prior's, else 0; ``"off"`` 1."""
    if guard == "off":
        return 1.0
    if guard == "binary":
        return 1.0 if check["rms_lgp_Nm"] < check["rms_prior_Nm"] else 0.0
    return float(check["lambda_star"])


def _interleaved(idx):
    """3 samples in each gap between consecutive training samples (gaps up to 1.5x the median)."""
    a, b = idx[:-1], idx[1:]
    ok = (b - a) <= 1.5 * np.median(b - a)
    a, b = a[ok], b[ok]
    return np.setdiff1d(np.concatenate([a + ((b - a) * k) // 4 for k in (1, 2, 3)]), idx)


def _verdict(lam, check, guard):
    if guard == "off":
        return "no held-out check (--guard off): the GP correction is used as fitted"
    pr, gp = check["rms_prior_Nm"], check["rms_lgp_Nm"]
    if lam >= 1.0 - 1e-9:
        return f"GP correction kept (lambda = 1): held-out RMS L-GP {gp:.4g} Nm < prior {pr:.4g} Nm"
    if lam <= 1e-9:
        return (f"GP correction DROPPED (lambda = 0): the held-out RMS of the L-GP ({gp:.4g} Nm) is not below its prior's "
                f"({pr:.4g} Nm); the model returns the prior's predictions (with the GP's covariance)")
    return (f"GP correction SHRUNK to lambda = {lam:.3g} toward the prior: held-out RMS prior {pr:.4g}, L-GP {gp:.4g}, "
            f"shrunk {check['rms_shrunk_Nm']:.4g} Nm")


MEANS = MeanKind.values()


def _prior_mean(urdf, mean, q, dq, ddq, tau, extra, states=None):
    """The L-GP's parametric mean: the PC-LS model with a URDF (``states``: as :func:`_identify`);
    without one, for ``mean="auto"``, the lumped model fitted to the logs
    (:func:`~lagrangian_gp.robots.fit_lumped`), for ``"none"`` a zero mean. Returns ``(fit,
    robot)`` (both ``None`` for a zero mean)."""
    if urdf is not None:
        pc = _identify("pcls", urdf, q, dq, ddq, tau, extra.get("fit_report"), states)
        extra["prior_parameters"] = {"pi": pc.pi.tolist(), "viscous": pc.viscous.tolist(), "coulomb": pc.coulomb.tolist(),
                                     "offset": pc.offset.tolist(), "sharpness": COULOMB_SHARPNESS}
        if pc.load_friction is not None:
            extra["prior_parameters"]["load_friction"] = np.asarray(pc.load_friction).tolist()
        if pc.presliding is not None:
            extra["prior_parameters"]["presliding"] = pc.presliding.to_dict()
    elif mean == "auto":
        idx = np.unique(np.linspace(0, len(q) - 1, min(len(q), MAX_ID_SAMPLES)).round().astype(int))
        pc = fit_lumped(q[idx], dq[idx], ddq[idx], tau[idx])
    else:
        return None, None
    h = None if urdf is None or pc.presliding is None else states(float(pc.presliding.limit[0]))
    extra["prior"] = identification_summary(pc, q, dq, ddq, tau, extra.get("joint_names"), h) if urdf is not None else pc.summary()
    return pc, pc.to_chain()


def _positive_inertia(model, q, q_validation=None):
    """M̂ ≻ 0 where the model is used (:mod:`lagrangian_gp.consistency`): checked on every 100th
    training row and 1000 states of the logs' bounding box; where the correction makes M̂
    indefinite (or removes more than 90 % of the prior mean's inertia) it is scaled down to the
    largest scale that keeps it, and the report says so. A model without a prior mean cannot fall
    back: it is reported (and warned about) as it is."""
    states = check_states({"training": q} if q_validation is None else {"training": q, "validation": q_validation})
    model, report = make_consistent(model, states)
    final = report.get("after", report["checked"])
    if not final["positive_definite"]:
        warnings.warn(f"the fitted model's mass matrix is not positive definite (smallest eigenvalue {final['min_eig']:.3g} "
                      f"at {final['where']['set']} state {final['where']['index']}) and it has no prior mean to fall back to: "
                      "fit with a URDF or with the default lumped mean (--mean auto)", LogWarning, stacklevel=3)
    return model, report


class Stages:
    """Runs the stages of a fit, records each one's time [s] (``times``) and, with ``progress``,
    prints it with the elapsed time to stderr."""

    def __init__(self, progress: bool = False):
        self.progress, self.times, self.t0 = bool(progress), {}, time.perf_counter()

    def __call__(self, label, fn, *args, **kwargs):
        if self.progress:
            print(f"[lgp fit] {label} ...", file=sys.stderr, flush=True)
        t = time.perf_counter()
        out = fn(*args, **kwargs)
        self.times[label] = round(time.perf_counter() - t, 3)
        if self.progress:
            print(f"[lgp fit] {label}: {self.times[label]:.1f} s (elapsed {time.perf_counter() - self.t0:.1f} s)", file=sys.stderr, flush=True)
        return out


def joint_ordered(paths, urdf=None) -> tuple[list[LogSource], list[str] | None]:
    """The logs as :class:`~lagrangian_gp.data.logs.LogSource` in one joint order, and that
    order: the URDF's movable joints (root to tip) when given, else the first log's joint names
    when its joints are named, else none (numbered columns are taken in the URDF's order)."""
    sources = [as_source(p) for p in paths]
    if urdf is not None:
        order = urdf_joint_names(urdf)
    else:
        order = read_log(sources[0]).get("joint_names") if sources else None
    if order is None:
        return sources, None
    return [s.with_order(order) for s in sources], list(order)


def _joints_report(logs, order) -> dict | None:
    """The fit report's joints: the order and, per log, the joints it had that the order drops."""
    if order is None:
        return None
    dropped = {lg.source: lg.preprocessing.get("joints", {}).get("dropped", []) for lg in logs}
    return {"names": list(order), "dropped": {k: v for k, v in dropped.items() if v}}


def _input_pipeline(paths, filter_inputs: bool, gap_factor: float = GAP_FACTOR):
    """Which preprocessing the logs can take: rows that are not a time series (Δq does not follow
    the logged q̇: independent inverse-dynamics samples, or stamps that are not the rows' own;
    :func:`~lagrangian_gp.data.rules.time_series_check`) must not be low-passed, so their q, q̇, q̈
    are used as given, and they need all three. Returns ``(filter_inputs, report)``."""
    checks = {}
    for p in paths:
        raw = read_log(p)
        chk = time_series_check(raw["t"], raw["q"], raw.get("dq"), raw.get("ddq"), segments=gap_segments(raw["t"], gap_factor))
        chk["has_ddq"] = "ddq" in raw
        checks[str(p)] = chk
    bad = [p for p, c in checks.items() if not c["time_series"]]
    report = {"time_series": not bad, "checks": {p: {k: c[k] for k in ("mismatch_q", "mismatch_dq")} for p, c in checks.items()}}
    if not bad:
        return filter_inputs, report
    missing = [p for p in bad if not checks[p]["has_ddq"]]
    if missing:
        raise DataError(f"{missing[0]}: its rows are not a time series (the position change between rows does not follow the "
                        f"logged velocity: mismatch {checks[missing[0]]['mismatch_q']:.2f}), so q's derivatives cannot be "
                        "computed from it; give dq and ddq columns")
    if filter_inputs:
        warnings.warn(f"{bad[0]}: its rows are not a time series (mismatch of the position change against the logged velocity "
                      f"{checks[bad[0]]['mismatch_q']:.2f}): q, dq and ddq are used as given, without low-pass filtering",
                      LogWarning, stacklevel=3)
    report["note"] = "rows are not a time series: q, dq, ddq used as given (no low-pass)"
    return False, report


def _fit_segp_kind(kind, st, urdf, mean, data, idx, extra):
    """The SE-GP on the training samples ``idx``: on the torque (``segp``) or on the residual of the
    PC-LS model of the URDF (``pcls-segp``, whose identification ``extra`` records as the L-GP's prior)."""
    if kind == "segp":
        return fit_segp(*(a[idx] for a in data))
    _, robot = st("prior mean", _prior_mean, urdf, mean, *data, extra)
    return st("SE-GP on the residual", fit_segp, *(a[idx] for a in data), prior=robot)


def _is_default(value, default) -> bool:
    """Whether a keyword was left at its default (an array given for a number is not)."""
    return value is default or (type(value) is type(default) and value == default)


def _fit_options(kind, urdf, options: FitOptions | None, keywords: dict) -> FitOptions:
    """:func:`fit_logs`' options as one checked :class:`~lagrangian_gp.options.FitOptions`:
    ``options`` whole (then no keyword may differ from its default), or made from the keywords."""
    if options is None:
        if kind is None:
            raise OptionError("fit_logs needs the model kind: one of " + ", ".join(KINDS) + " (or options=FitOptions(kind=...)).")
        options = FitOptions(kind=kind, **keywords)
    elif not isinstance(options, FitOptions):
        raise OptionError(f"options must be a FitOptions, got {type(options).__name__}.")
    else:
        changed = [k for k, v in keywords.items() if not _is_default(v, getattr(FitOptions, k))] + ([] if kind is None else ["kind"])
        if changed:
            raise OptionError(f"fit_logs: options= sets every fit option; the keyword(s) {', '.join(changed)} would be ignored: "
                              "give them in the FitOptions instead.")
    if options.kind in (ModelKind.LS, ModelKind.PCLS, ModelKind.PCLS_SEGP) and urdf is None:
        raise OptionError(f"--model {options.kind} identifies a robot's parameters: give its URDF with --urdf FILE")
    return options


def _mean_name(pc) -> str:
    """How the fit report names the prior mean: the PC-LS model (a URDF) or the lumped model."""
    return "lumped mean" if pc.summary().get("method") == "lumped" else "PC-LS prior"


def _fit_noise(paths, logs, pc, fc, noise_tau, noise_ddq, gap_factor: float = GAP_FACTOR):
    """The noise variances of an L-GP fit, per joint: given, or ``"auto"`` (estimated from the
    logs, :func:`~lagrangian_gp.data.rules.estimate_noise`); ``(Σ_τ, Σ_q̈, report)``."""
    n = logs[0].q.shape[1]
    if "auto" in (noise_tau, noise_ddq):
        segs, res = _segment_residuals(paths, logs, pc, gap_factor)
        s_tau, s_ddq = estimate_noise(segs, fc, residual=res)
    noise_rule = {}
    if noise_tau == "auto":
        noise_tau = s_tau
        noise_rule["tau"] = "estimated: the " + (f"{_mean_name(pc)}'s training residual" if pc is not None else "torque") + \
            " above the cut-off, plus its in-band white share"
    else:
        noise_rule["tau"] = "given"
    if noise_ddq == "auto":
        noise_ddq = s_ddq
        noise_rule["ddq"] = "estimated: the velocity-noise density above the cut-off, differentiated and band-limited at fc"
    else:
        noise_rule["ddq"] = "given"
    noise_tau, noise_ddq = np.broadcast_to(np.asarray(noise_tau, float), (n,)), np.broadcast_to(np.asarray(noise_ddq, float), (n,))
    return noise_tau, noise_ddq, {"rule": noise_rule, "sigma_tau_Nm": np.sqrt(noise_tau).tolist(),
                              "sigma_ddq_rad_s2": np.sqrt(noise_ddq).tolist()}


def _fit_extras(data, idx_fit, method, per, pc, extra) -> dict:
    """The extra keywords of the L-GP fit: ``--method lsq``'s validation samples (between the
    training samples) and, with periodic joints and a prior, the ripple periods of its residual."""
    q, dq, ddq, tau = data
    kw = {}
    if method == "lsq":
        val = _interleaved(idx_fit)
        if len(val) < 2:
            raise OptionError("not enough samples between the training samples for the least-squares fit; use --method mll")
        kw["validation"] = (q[val], dq[val], ddq[val], tau[val])
        extra["lsq_samples"] = int(len(val))
    if per and pc is not None:
        stride = max(1, len(q) // MAX_ID_SAMPLES)
        r = tau[::stride] - pc.torque_mean(q[::stride], dq[::stride], ddq[::stride])
        kw["hyperparameters"] = {"per_period": ripple_periods(q[::stride], r, per)}
    return kw


def held_out_log(logs) -> tuple[np.ndarray, str]:
    """With several training logs, the guard holds out a whole log: the one farthest from the
    others in state space (the distance of its mean (q, q̇, q̈) from theirs, in units of the
    training data's spread), so that its check is on other motion. Returns ``(held mask over the
    concatenated samples, the log's source)``."""
    X = [np.column_stack([lg.q, lg.dq, lg.ddq]) for lg in logs]
    spread = np.std(np.concatenate(X), axis=0)
    spread = np.where(spread > 0, spread, 1.0)
    dist = []
    for i, Xi in enumerate(X):
        rest = np.concatenate([Xj for j, Xj in enumerate(X) if j != i])
        dist.append(float(np.linalg.norm((Xi.mean(0) - rest.mean(0)) / spread)))
    k = int(np.argmax(dist))
    held = np.concatenate([np.full(len(lg), i == k) for i, lg in enumerate(logs)])
    return held, logs[k].source


def _held_out(validate, T: int, guard: str, fc: float, filter_inputs: bool, n: int, data, gap_factor: float = GAP_FACTOR, pre=None,
              delay: float = 0.0):
    """``(held, check_data)``: the training samples held out of the hyperparameter fit (blocks 2
    and 4 of 5, or none with ``--guard off`` or other logs to check on) and the samples the guard
    checks on (``None``: the held-out blocks; else the ``validate`` logs, preprocessed as the
    training logs, and without the pre-sliding friction ``pre`` as the training torques are)."""
    validate = [str(v) for v in (validate or ())]
    if not validate:
        return (selection_blocks(T) if guard != "off" else np.zeros(T, bool)), None
    vlogs = [with_torque_delay(lg, delay) for lg in load_logs(validate, cutoff_hz=fc, filter_inputs=filter_inputs, gap_factor=gap_factor)]
    if vlogs[0].n_dof != n:
        raise DataError(f"{validate[0]}: the validation log has {vlogs[0].n_dof} joints, the training logs {n}")
    return np.zeros(T, bool), _concat(vlogs if pre is None else _without_presliding(vlogs, pre))


def _without_presliding(logs, pre):
    """The logs with the pre-sliding friction F h at their states taken out of the torque: what
    the L-GP is conditioned on (its prior chain carries the term, which predictions add back)."""
    return [dataclasses.replace(lg, tau=lg.tau - pre.log_torque(lg.q)) for lg in logs]


def _held_out_words(validate, check_data) -> str:
    """What the guard checked on, in the fit report's words."""
    if isinstance(validate, str):  # a training log held out whole (several logs given)
        return f"the training log {validate}, held out whole (the farthest in state space)"
    if check_data is not None:
        return f"the validation log(s) {', '.join(str(v) for v in validate)} (other motion)"
    return (f"blocks {', '.join(str(b + 1) for b in GUARD_HELD_BLOCKS)} of {GUARD_BLOCKS} contiguous time blocks of the "
            "training samples")


def _periodic(periodic_joints, n: int) -> tuple:
    """The 0-based joints of ``--periodic-joints`` (1-based), checked."""
    bad = [j for j in periodic_joints if not 1 <= j <= n]
    if bad:
        raise OptionError(f"--periodic-joints are 1-based joint numbers in 1..{n}, got {bad}")
    return tuple(j - 1 for j in periodic_joints)


def _error_model(model, q, dq, ddq, tau, source: str, history=None) -> dict:
    """The model's error model (:mod:`lagrangian_gp.error_model`) from its residuals on these
    samples: for an L-GP the do-no-harm check's held-out samples (the model fitted without them,
    at the guard's λ), for LS and PC-LS their identification samples (their few parameters
    barely fit the noise; ``history``: their pre-sliding states, for a model with that term)."""
    mu = np.asarray(model.torque_mean(q, dq, ddq) if history is None else model.torque_mean(q, dq, ddq, history=history))
    return fit_error_model(tau - mu, dq, ddq, mu, source=source).to_dict()


def _guarded(model, data, idx, held, guard, prior, check_data=None, validate=()):
    """The do-no-harm guard: the model fitted outside the held-out blocks ``held`` checked against
    its prior on (at most GUARD_CHECK_SAMPLES of) them, re-conditioned on all training samples
    ``idx`` and its correction scaled by the guard's λ; with ``check_data`` (other logs), the model
    fitted on every training sample is checked on them instead. ``(model, report, checked samples)``."""
    q, dq, ddq, tau = data if check_data is None else check_data
    lam, check, chk, em = 1.0, None, None, None
    if guard != "off":
        sel = np.flatnonzero(held) if check_data is None else np.arange(len(q))
        chk = sel[np.unique(np.linspace(0, len(sel) - 1, min(len(sel), GUARD_CHECK_SAMPLES)).round().astype(int))]
        check = held_out_check(model, prior, q[chk], dq[chk], ddq[chk], tau[chk])
        lam = guard_scale(check, guard)
        em = _error_model(model.shrink(lam), q[chk], dq[chk], ddq[chk], tau[chk], "held-out samples of the do-no-harm check")
        if check_data is None:
            model = model.with_data(*(a[idx] for a in data))
        model = model.shrink(lam)
    where = _held_out_words(validate, check_data)
    report = {"mode": guard, "lambda": lam, "check": check, "verdict": _verdict(lam, check, guard),
              "held_out": None if guard == "off" else where, "new_motion": check_data is not None or isinstance(validate, str),
              "error_model": em if guard != "off" else None}
    return model, report, chk


def _guarded_sparse(model, data, sizes, sparse, approximation, guard, held, chk, prior, progress, check_data=None):
    """``--sparse``: the sparse L-GP on every sample with the exact fit's hyperparameters, its
    correction scaled by its own guard λ (checked on the held-out samples ``chk`` after a fit
    outside the held-out blocks ``held``); ``(model, report, model-file record)``."""
    q, dq, ddq, tau = data
    sp_kw = dict(inducing=sizes, approximation=approximation, prior=LagrangianPrior.of(model), progress=progress, inertia="report")
    sp_report = {"inducing": str(sparse), "approximation": approximation, "n_data": int(len(q))}
    lam_s = 1.0
    model = fit_sparse(q, dq, ddq, tau, **sp_kw)
    if guard != "off":
        # checked outside the held-out blocks (a fit without them), or on other logs (the final fit itself)
        sm = model if check_data is not None else fit_sparse(*(a[~held] for a in data), **sp_kw)
        cq, cdq, cddq, ctau = data if check_data is None else check_data
        sp_check = held_out_check(sm, prior, cq[chk], cdq[chk], cddq[chk], ctau[chk])
        lam_s = guard_scale(sp_check, guard)
        sp_report.update(check=sp_check, verdict=_verdict(lam_s, sp_check, guard))
        model = model.shrink(lam_s)
    sp_report.update(inducing_sizes=model.info["inducing_sizes"], n_inducing=model.n_inducing, **{"lambda": lam_s})
    record = {"inducing": str(sparse), "inducing_sizes": model.info["inducing_sizes"], "approximation": approximation,
              "n_inducing": model.n_inducing, "n_data": int(len(q))}
    return model, sp_report, record


def _fit_identified(kind, st, urdf, data, report, extra, order, states):
    """LS or PC-LS on the logs' rows (:func:`_identify`), with its summary and error model in ``extra``."""
    q, dq, ddq, tau = data
    model = st(f"{kind} identification", _identify, kind, urdf, q, dq, ddq, tau, report, states)
    h = None if getattr(model, "presliding", None) is None else states(float(model.presliding.limit[0]))
    idx = _id_samples(len(q))
    extra["summary"] = identification_summary(model, q, dq, ddq, tau, order, h)
    extra["error_model"] = report["error_model"] = _error_model(model, q[idx], dq[idx], ddq[idx], tau[idx], "identification samples",
                                                                None if h is None else h[idx])
    return model


def _fit_records(kind, logs, urdf, order, fc, cut_info, filter_inputs, rows, st):
    """The fit report and the model file's metadata a fit starts with (``(report, extra)``); a
    warning for joints that do not move."""
    q, dq = np.concatenate([lg.q for lg in logs]), np.concatenate([lg.dq for lg in logs])
    if still := static_joints(q, dq):
        warnings.warn(f"joint(s) {still} do not move in the training logs (range of q < 1e-3 rad, |dq| < 1e-3 rad/s): "
                      "no model can learn how their torque depends on the motion; excite every joint", LogWarning, stacklevel=3)
    report = {"model": kind, "cutoff": dict(cut_info, fc_hz=float(fc)), "filter_inputs": filter_inputs, "rows": rows,
              "joints": _joints_report(logs, order), "stages_s": st.times}
    extra = {"model": kind, "n_dof": int(q.shape[1]), "sources": [lg.source for lg in logs],
             "preprocessing": [lg.preprocessing for lg in logs], "cutoff_hz": float(fc), "filter_inputs": filter_inputs,
             "urdf": None if urdf is None else str(urdf), "fit_report": report, "joint_names": order}
    return report, extra


def _training_set(samples, kind, n, fc, logs, rows, report, extra, mean_robot):
    """The training samples' indices (``samples`` D, or ``"auto"``: :func:`auto_samples`), with
    the information limit 2·f_c·T and the rule that gave D in the fit report."""
    T_train = float(sum(lg.t[b - 1] - lg.t[a] for lg in logs for a, b in lg.segments))
    limit = report["samples_information_limit"] = int(np.ceil(2 * fc * T_train))
    given = samples != AUTO
    idx = training_indices(rows, samples if given else auto_samples(kind, n, limit, rows, mean_robot))
    _every_row_note(len(idx), rows, kind)
    extra["samples"] = report["samples"] = int(len(idx))
    structured = kind == "lgp" and mean_robot
    report["samples_rule"] = "given (--samples)" if given else (
        f"auto: {GRAM_ENTRIES} // {n} joints, at most 2 fc T" if structured else f"auto: {SEGP_SAMPLES} without a mean robot")
    return idx


_FIT_KEYWORDS = tuple(f.name for f in dataclasses.fields(FitOptions) if f.name != "kind")


def fit_logs(
    paths,
    kind: str | None = None,
    *,
    urdf=None,
    samples: int | str = FitOptions.samples,
    cutoff_hz=FitOptions.cutoff_hz,
    filter_inputs: bool = FitOptions.filter_inputs,
    periodic_joints=FitOptions.periodic_joints,
    coulomb: bool = FitOptions.coulomb,
    noise_tau=FitOptions.noise_tau,
    noise_ddq=FitOptions.noise_ddq,
    max_iter: int = FitOptions.max_iter,
    method: str = FitOptions.method,
    guard: str = FitOptions.guard,
    sparse: int | str | None = FitOptions.sparse,
    approximation: str = FitOptions.approximation,
    progress: bool = False,
    mean: str = FitOptions.mean,
    validate=(),
    gap_factor: float = GAP_FACTOR,
    options: FitOptions | None = None,
    noise_model: str = FitOptions.noise_model,
    presliding: str = FitOptions.presliding,
    torque_delay=FitOptions.torque_delay,
):
    """Fit a model of ``kind`` to the logs at ``paths``; returns ``(model, extra)`` where
    ``extra`` is the metadata the model file keeps (see :func:`save_fitted`), with the fit
    report in ``extra["fit_report"]`` (:func:`format_fit_report` prints it).

    Defaults (``docs/cli.md``, "lgp fit"; ``docs/theory.md``, "Preprocessing and noise rules",
    "Do no harm"): ``cutoff_hz="auto"`` (:func:`choose_cutoff`) with every input low-passed at
    it (``filter_inputs``); for ``lgp``, ``noise_tau="auto"`` / ``noise_ddq="auto"``
    (:func:`~lagrangian_gp.data.rules.estimate_noise` on the prior's residual), ``method="mll"``
    and ``guard="shrink"``: the hyperparameters are fitted on the training samples outside
    blocks 2 and 4 of 5 contiguous time blocks, the GP is checked against its prior on those
    blocks (:func:`held_out_check`), the final model is conditioned on all D samples and its
    correction scaled by the guard's λ (:meth:`~lagrangian_gp.posterior.AbstractPosterior.shrink`;
    ``"binary"``: λ ∈ {0, 1}; ``"off"``: no check, the hyperparameters fitted on all D samples).
    Numbers given for the cut-off or the noises are used as they are (noise as variances).

    ``sparse=M`` (``lgp`` only): after the exact L-GP on ``samples`` training samples has
    given the hyperparameters, a sparse L-GP with M inducing inputs per block, or
    ``sparse="K,P,F,A"`` inputs per block (:meth:`~lagrangian_gp.posterior.sparse.InducingSizes.parse`;
    :func:`lagrangian_gp.fit_sparse`), is conditioned on *every* sample of the logs and
    returned instead; the guard checks it the same way (conditioned on the samples outside the
    held-out blocks) and scales its correction by its own λ.

    ``validate``: logs of *other* motion (``--validate``). Then the guard checks on them instead
    of on held-out time blocks (the hyperparameters are fitted on every training sample), and the
    positive-inertia check covers their states too: the fit report's new-motion estimate.

    ``gap_factor``: a step longer than this many median steps splits a log into segments
    (:func:`~lagrangian_gp.data.logs.gap_segments`), for every log read.

    ``presliding`` (with a URDF): ``"auto"`` lets :func:`presliding_check` add the pre-sliding
    friction (a history state from the logged positions) to PC-LS and the L-GP's prior; the L-GP
    is then conditioned on the torque without it, and predictions on a log add it back
    (:func:`log_torque_mean`); ``"off"`` never adds it.

    ``torque_delay``: the delay [s] by which the logged torque lags the positions (default 0), or
    ``"auto"`` (with a URDF :func:`choose_torque_delay`'s held-out rule, else 0); the logs are
    aligned by it (:func:`with_torque_delay`), and so is every log the model file is used on
    (:func:`load_log_for_model`).

    ``options``: the options above (``kind`` to ``torque_delay``) as one
    :class:`~lagrangian_gp.options.FitOptions` instead of keywords."""
    o = _fit_options(kind, urdf, options, {k: v for k, v in locals().items() if k in _FIT_KEYWORDS})
    kind, sizes = o.kind.value, None if o.sparse is None else InducingSizes.parse(o.sparse)
    samples, cutoff_hz, filter_inputs, periodic_joints, coulomb = o.samples, o.cutoff_hz, o.filter_inputs, o.periodic_joints, o.coulomb
    noise_tau, noise_ddq, max_iter, method, guard, sparse = o.noise_tau, o.noise_ddq, o.max_iter, o.method.value, o.guard.value, o.sparse
    approximation, mean, noise_model = o.approximation.value, o.mean.value, o.noise_model.value
    states = (lambda z: log_states(logs, z)) if urdf is not None and o.presliding.value == "auto" else None  # noqa: E731
    paths, order = joint_ordered(paths, urdf)
    st = Stages(progress)
    filter_inputs, rows = _input_pipeline(paths, filter_inputs, gap_factor)
    fc, cut_info = st("cut-off", choose_cutoff, paths, cutoff_hz, urdf=urdf, gap_factor=gap_factor)
    logs = st("logs", load_logs, paths, cutoff_hz=fc, filter_inputs=filter_inputs, gap_factor=gap_factor)
    logs, delay, delay_info = st("torque delay", _aligned_logs, logs, urdf, o.torque_delay, o.presliding.value)
    q, dq, ddq, tau = _concat(logs)
    n = q.shape[1]
    report, extra = _fit_records(kind, logs, urdf, order, fc, cut_info, filter_inputs, rows, st)
    report["torque_delay"], extra["torque_delay_s"] = delay_info, float(delay)
    if kind in ("ls", "pcls"):
        return _fit_identified(kind, st, urdf, (q, dq, ddq, tau), report, extra, order, states), extra
    idx = _training_set(samples, kind, n, fc, logs, len(q), report, extra, urdf is not None or mean != "none")
    if kind in ("segp", "pcls-segp"):
        return _fit_segp_kind(kind, st, urdf, mean, (q, dq, ddq, tau), idx, extra), extra
    pc, prior = st("prior mean", _prior_mean, urdf, mean, q, dq, ddq, tau, extra, states)
    if (pre := getattr(pc, "presliding", None)) is not None:  # the L-GP learns the torque without the history term
        q, dq, ddq, tau = _concat(logs := _without_presliding(logs, pre))
    per = _periodic(periodic_joints, n)
    noise_tau, noise_ddq, report["noise"] = st("noise", _fit_noise, paths, logs, pc, fc, noise_tau, noise_ddq, gap_factor)
    if len(idx) > report["samples_information_limit"]:
        warnings.warn(f"--samples {len(idx)} exceeds 2 x cut-off x duration = {report['samples_information_limit']}: samples "
                      "closer than 1/(2 fc) carry no new information; use --sparse for more", LogWarning, stacklevel=2)
    # hyperparameters: on the samples outside the held-out blocks (guard), or on all D (guard off, or other logs to check on)
    held, check_data = _held_out(validate, len(q), guard, fc, filter_inputs, n, (q, dq, ddq, tau), gap_factor, pre, delay)
    if check_data is None and guard != "off" and len(logs) > 1:
        held, report["held_out_log"] = held_out_log(logs)
    idx_fit = idx[~held[idx]]
    if len(idx_fit) < 2:
        raise OptionError(f"--samples {len(idx)} leaves {len(idx_fit)} samples outside the held-out blocks; use more samples")
    kw = _fit_extras((q, dq, ddq, tau), idx_fit, method, per, pc, extra)
    model = st(
        "hyperparameters", fit, q[idx_fit], dq[idx_fit], ddq[idx_fit], tau[idx_fit], prior=prior, noise_tau=noise_tau, noise_ddq=noise_ddq,
        coulomb=coulomb, periodic_joints=per, method=method, max_iter=max_iter, progress=progress, inertia="report",
        noise_model=noise_model, **kw,
    )
    report["hyperparameters"] = {"method": method, "fit_samples": int(len(idx_fit)), "objective": model.info.get("objective"),
                                 "n_iter": model.info.get("n_iter"), "noise_model": model.info.get("noise_model", {"kind": "constant"})}
    model, report["guard"], chk = st("do-no-harm check", _guarded, model, (q, dq, ddq, tau), idx, held, guard, prior, check_data,
                                     validate or report.get("held_out_log"))
    extra["error_model"] = report["error_model"] = report["guard"].pop("error_model", None)
    if sizes is not None:
        model, report["sparse"], extra["sparse"] = st("sparse L-GP", _guarded_sparse, model, (q, dq, ddq, tau), sizes, sparse,
                                                      approximation, guard, held, chk, prior, progress, check_data)
    model, report["mass_matrix"] = st("inertia check", _positive_inertia, model, q, None if check_data is None else check_data[0])
    return model, extra


def format_fit_report(report: dict) -> str:
    """The fit report of :func:`fit_logs` as a block of text (what ``lgp fit`` prints to stderr)."""
    f = lambda xs, k=3: "[" + ", ".join(f"{x:.{k}g}" for x in xs) + "]"  # noqa: E731
    c = report["cutoff"]
    how = {"cv": (f"blocked CV of the URDF's linear regressor over {len(c.get('candidates_hz', []))} candidates "
                  f"{min(c.get('candidates_hz', [0])):.3g}-{max(c.get('candidates_hz', [0])):.3g} Hz "
                  f"(motion band edge {c.get('band_edge_hz', 0):.3g} Hz)"),
           "default": c.get("note", "default"), "given": "given"}.get(c.get("rule"), c.get("rule"))
    lines = [f"[lgp] fit report ({report['model']})",
             f"  cut-off: {c['fc_hz']:.4g} Hz, {how}; "
             + ("q, dq and ddq low-passed at it" if report.get("filter_inputs") else "derived signals only")]
    if report.get("rows", {}).get("note"):
        lines.append(f"  rows: {report['rows']['note']}")
    jn = report.get("joints")
    if jn:
        lines.append(f"  joints (by name, in this order): {', '.join(jn['names'])}")
        for src, dropped in jn["dropped"].items():
            lines.append(f"  joints dropped from {src} (not movable joints of the robot description): {', '.join(dropped)}")
    if "load_friction" in report:
        lf = report["load_friction"]
        rms = lf["held_out_rms_Nm"]
        lines.append(f"  load-dependent friction mu|tau|sign(dq): {'kept' if lf['kept'] else 'not kept'}; held-out RMS "
                     f"{f(rms['with'])} Nm with it, {f(rms['without'])} without (blocks 2, 4 of 5); mu {f(lf['mu'], 2)}")
    td = report.get("torque_delay") or {}
    if "kept" in td:  # the held-out rule ran
        lines.append(f"  torque delay: {1e3 * td['delay_s']:.3g} ms"
                     + (f" ({td['lag_samples']} samples; kept: lower on both held-out blocks)" if td["kept"]
                        else f" (best lag {td['best_lag_samples']} samples not kept: not lower on both held-out blocks by more than noise)"))
    elif td.get("rule") == "given":
        lines.append(f"  torque delay: {1e3 * td['delay_s']:.3g} ms (given)")
    if "presliding" in report:
        pr = report["presliding"]
        rms, best = pr["held_out_rms_Nm"], f"{pr['limit_rad']:g}"
        lines.append(f"  pre-sliding friction F h (history state): {'kept' if pr['kept'] else 'not kept'}; held-out RMS "
                     f"{f(rms['with'][best])} Nm with it (best z_max {best} rad), "
                     f"{f(rms['without'])} without; F {f(pr['force_Nm'], 2)} Nm")
    if "noise" in report:
        nz = report["noise"]
        lines.append(f"  noise: sigma_tau {f(nz['sigma_tau_Nm'])} Nm ({nz['rule']['tau']})")
        lines.append(f"         sigma_ddq {f(nz['sigma_ddq_rad_s2'])} rad/s^2 ({nz['rule']['ddq']})")
    if "hyperparameters" in report:
        h = report["hyperparameters"]
        rule = f"; {report['samples_rule']}" if report.get("samples_rule") else ""
        lines.append(f"  hyperparameters: {h['method']} on {h['fit_samples']} of {report['samples']} samples"
                     f" (information limit 2 fc T = {report.get('samples_information_limit')}{rule})")
        nm = h.get("noise_model") or {}
        if nm.get("kind") == "state":
            lines.append(f"  noise model: state; extra variance / sigma_tau^2 at the data's RMS speed {f(nm['velocity'])}, "
                         f"acceleration {f(nm['acceleration'])}, prior torque {f(nm['load'])}")
    g = report.get("guard")
    if g:
        ch = g.get("check")
        if ch:
            lines.append(f"  held-out check ({g['held_out']}, {ch['samples']} samples): RMS prior {ch['rms_prior_Nm']:.4g} Nm, "
                         f"L-GP {ch['rms_lgp_Nm']:.4g} Nm; +-2 sigma coverage {100 * ch['within_2sigma']:.1f} % (nominal 95.4 %)")
        lines.append(f"  do no harm ({g['mode']}): {g['verdict']}")
    sp = report.get("sparse")
    if sp:
        lines.append(f"  sparse L-GP on all {sp['n_data']} samples ({sp['n_inducing']} inducing variables)"
                     + (f": {sp['verdict']}" if "verdict" in sp else ""))
    mm = report.get("mass_matrix")
    if mm:
        w = mm["checked"]["where"]
        lines.append(f"  mass matrix: smallest eigenvalue {mm['min_eig']:.4g} over {mm['checked']['states']} states "
                     f"(every 100th training row, 1000 in the data's box); "
                     + ("positive definite" if mm["positive_definite"] else "NOT positive definite")
                     + (f"; the GP's inertia correction made it {mm['checked']['min_eig']:.3g} at the {w['set']} state "
                        f"{w['index']}, so the correction is scaled by {mm['scale']:.3g} (the prior mean keeps >= "
                        f"{1 - mm['keep']:.0%} of its inertia)" if mm["scale"] < 1 else ""))
    return "\n".join(lines)


def save_fitted(model, extra: dict, path, *, overwrite: bool = False) -> None:
    """Write a model returned by :func:`fit_logs` with its metadata."""
    model.save(path, overwrite=overwrite, extra=extra)


def load_model(path):
    """``(kind, model, extra)`` of a model file written by ``lgp fit`` or any ``model.save``;
    ``kind`` is the model's short name (:attr:`~lagrangian_gp.protocol.AbstractTorqueModel.kind`)."""
    model = load(path)
    return model.kind, model, read_record(path).extra


INFO_KEYS = ("model_file", "kind", "n_dof", "joint_names", "sources", "urdf", "cutoff_hz", "filter_inputs", "samples", "noise",
             "guard", "mass_matrix", "sparse", "prior", "identified", "stages_s", "version", "error_model", "torque_delay_s")
"""The keys of :func:`model_info` (``lgp info``, ``lgp fit --json``): a contract, extended, never renamed."""


def model_info(model, extra: dict, path=None) -> dict:
    """What a fitted model is, from its file's record (``lgp info MODEL``): kind, joints, data,
    preprocessing, noise, the do-no-harm check (held-out RMS of the prior and the model, its λ),
    the inertia check (M̂'s smallest eigenvalue over the checked states), the sparse set-up, the
    prior mean and, for LS/PC-LS, the identification summary. Keys: :data:`INFO_KEYS`."""
    rep = extra.get("fit_report") or {}
    g, mm = rep.get("guard") or {}, rep.get("mass_matrix") or {}
    ch, final = g.get("check") or {}, mm.get("after", mm.get("checked")) or {}
    nz = rep.get("noise")
    guard = None if not g else {
        "mode": g.get("mode"), "lambda": g.get("lambda"), "verdict": g.get("verdict"), "held_out": g.get("held_out"),
        "new_motion": g.get("new_motion"), "held_out_rms_prior_Nm": ch.get("rms_prior_Nm"),
        "held_out_rms_model_Nm": ch.get("rms_shrunk_Nm", ch.get("rms_lgp_Nm")), "within_2sigma": ch.get("within_2sigma")}
    inertia = None if not mm else {"min_eig_kgm2": final.get("min_eig"), "positive_definite": final.get("positive_definite"),
                                   "states": final.get("states"), "correction_scale": mm.get("scale")}
    info = {"model_file": None if path is None else str(path), "kind": extra.get("model", model.kind), "n_dof": int(model.n_dof),
            "joint_names": extra.get("joint_names"), "sources": extra.get("sources", []), "urdf": extra.get("urdf"),
            "cutoff_hz": extra.get("cutoff_hz"), "filter_inputs": extra.get("filter_inputs"), "samples": extra.get("samples"),
            "noise": None if nz is None else {k: nz.get(k) for k in ("sigma_tau_Nm", "sigma_ddq_rad_s2", "rule")},
            "guard": guard, "mass_matrix": inertia, "sparse": extra.get("sparse"), "prior": extra.get("prior"),
            "identified": extra.get("summary"), "stages_s": rep.get("stages_s"), "version": __version__,
            "error_model": extra.get("error_model"), "torque_delay_s": float(extra.get("torque_delay_s") or 0.0)}
    return {k: info[k] for k in INFO_KEYS}


def load_log_for_model(model_extra, data, n_dof, *, cutoff_hz: float | None = None, filter_inputs: bool | None = None,
                       gap_factor: float = GAP_FACTOR):
    """Load a log with the preprocessing a model file recorded (its cut-off, whether every input
    was low-passed at it, and its torque delay: the torque aligned to the positions), unless
    ``cutoff_hz`` or ``filter_inputs`` override them; check the joints. Files written before ``filter_inputs`` existed filter derived signals only."""
    fc = float(model_extra.get("cutoff_hz", DEFAULT_CUTOFF_HZ) if cutoff_hz is None else cutoff_hz)
    fi = bool(model_extra.get("filter_inputs", False)) if filter_inputs is None else bool(filter_inputs)
    if model_extra.get("joint_names"):
        data = as_source(data).with_order(model_extra["joint_names"])
    if fi and filter_inputs is None:
        fi = _as_given_if_needed(data, fc, gap_factor)
    log = load_log(data, cutoff_hz=fc, filter_inputs=fi, gap_factor=gap_factor)
    if log.n_dof != n_dof:
        raise DataError(f"{data}: the model has {n_dof} joints but the log has {log.n_dof}")
    return with_torque_delay(log, float(model_extra.get("torque_delay_s") or 0.0))


def _as_given_if_needed(path, fc: float, gap_factor: float = GAP_FACTOR) -> bool:
    """Whether a log can take the model's low-pass of every input (``True``), or must be used as
    given (``False``, with a warning): its rows are not a time series, or they are too far apart
    for the cut-off (the model's fc at or above the log's Nyquist frequency), and it logs q̇ and
    q̈ itself. A log without them keeps the model's preprocessing (and its errors)."""
    raw = read_log(path)
    if "dq" not in raw or "ddq" not in raw:
        return True
    t = raw["t"]
    segs = gap_segments(t, gap_factor)
    chk = time_series_check(t, raw["q"], raw["dq"], raw["ddq"], segments=segs)
    steps = np.concatenate([np.diff(t[a:b]) for a, b in segs if b - a > 1] or [np.diff(t)])
    nyquist = 0.5 / float(np.median(steps))
    if chk["time_series"] and fc < nyquist:
        return True
    why = ("its rows are not a time series" if not chk["time_series"]
           else f"its rows are too far apart for the model's {fc:g} Hz low-pass (Nyquist {nyquist:g} Hz)")
    warnings.warn(f"{path}: {why}: its logged q, dq and ddq are used as given", LogWarning, stacklevel=3)
    return False


def predict_log(model, log: RobotLog):
    """``(mean (T, n), std (T, n) or None)``: torque prediction on a log (std when the model has
    a covariance)."""
    g = model.torque(log.q, log.dq, log.ddq)
    mean = _finite("the predicted torque", log_torque_mean(model, log, g.mean), log)
    if not model.has_covariance:
        return mean, None
    return mean, _finite("the predicted standard deviation", np.sqrt(np.maximum(np.diagonal(np.asarray(g.cov), axis1=1, axis2=2), 0.0)), log)


def error_model_of(extra: dict) -> ErrorModel | None:
    """The error model a model file stores (``lgp fit`` fits one), or ``None``."""
    d = extra.get("error_model")
    return None if not d else ErrorModel.from_dict(d)


def predict_columns(model, log: RobotLog, error_model: ErrorModel | None = None) -> dict:
    """The columns of ``lgp predict``: ``mean`` (T, n) and, for a model with a covariance,
    ``std`` (the posterior standard deviation of the latent torque, :meth:`torque`) and
    ``pred_std`` (the predictive one of a measured torque, noise included:
    ``predictive_torque``), else ``None`` for both; with an ``error_model`` (any model;
    :mod:`lagrangian_gp.error_model`), ``err_std``: its σ(x), the standard deviation of the
    model's error learned on samples it was not fitted on (else ``None``)."""
    mean, std = predict_log(model, log)
    pred = None
    err = None if error_model is None else _finite("the error model's standard deviation", error_model.std(log.dq, log.ddq, mean), log)
    if std is not None and hasattr(model, "observation_noise"):
        noise = np.diagonal(np.asarray(model.observation_noise(log.q, log.dq, log.ddq)), axis1=1, axis2=2)
        pred = _finite("the predictive standard deviation", np.sqrt(np.maximum(std**2 + noise, 0.0)), log)
    return {"mean": mean, "std": std, "pred_std": pred, "err_std": err}


def _finite(what, a, log):
    """``a`` if every entry is finite, else a NumericalError naming the first bad sample."""
    bad = ~np.isfinite(a)
    if bad.any():
        i = int(np.argwhere(bad)[0][0])
        raise NumericalError(f"{log.source}: {what} is not finite at t = {log.t[i]:g} s (row {int(log.rows[i]) + 2}); "
                             "the state there is far outside what the model can evaluate; check the log")
    return a


def evaluate_log(model, log: RobotLog, error_model: ErrorModel | None = None) -> dict:
    """RMS and SMSE (MSE / variance of the measured torque) per joint and overall, from the
    posterior-mean torque alone (``model.torque_mean``: no covariance is computed); with an
    ``error_model``, ``calibration``: how its σ(x) tracks the error (±2σ coverage overall, per
    joint and per tercile of σ, Spearman of σ with |error|; :func:`~lagrangian_gp.error_model.coverage_report`)."""
    mean = _finite("the predicted torque", log_torque_mean(model, log), log)
    err = mean - log.tau
    mse = np.mean(err**2, axis=0)
    var = np.var(log.tau, axis=0)
    # a variance at rounding level (a constant torque) leaves the SMSE undefined, not huge
    floor = (64.0 * np.finfo(float).eps * np.maximum(np.max(np.abs(log.tau), axis=0), 1e-300)) ** 2
    const = var <= floor
    if np.any(const):
        warnings.warn(f"{log.source}: the measured torque of joint(s) {(np.flatnonzero(const) + 1).tolist()} is constant "
                      "(its variance is rounding residue): their SMSE is undefined (null); compare the RMS instead",
                      LogWarning, stacklevel=2)
    smse = [None if c else float(m / v) for m, v, c in zip(mse, var, const)]
    out = {
        "rms_Nm": np.sqrt(mse).tolist(),
        "smse": smse,
        "rms_overall_Nm": float(np.sqrt(np.mean(err**2))),
        "smse_overall": None if np.all(const) else float(np.mean(err[:, ~const] ** 2) / np.mean(var[~const])),
        "n_samples": int(len(log)),
    }
    if error_model is not None:
        out["calibration"] = coverage_report(err, error_model.std(log.dq, log.ddq, mean))
    return out


OBSERVER_FORMS = ObserverForm.values()
GAINS = GainKind.values()


def _options(cls, options, keywords: dict, who: str, observer_field: str | None = None, **observer_defaults):
    """``options`` (an instance of the option class ``cls``) or one made from the keywords; not
    both. ``observer_field``: the field of ``cls`` that holds an :class:`ObserverOptions`, made from
    the keywords that are not ``cls``'s own (over ``observer_defaults``)."""
    if options is None:
        if observer_field is not None:
            own = {f.name for f in dataclasses.fields(cls)} - {observer_field}
            mine = {k: keywords.pop(k) for k in list(keywords) if k in own}
            keywords = mine | {observer_field: ObserverOptions(**(observer_defaults | keywords))}
        return cls(**keywords)
    if not isinstance(options, cls):
        raise OptionError(f"{who}: options must be a {cls.__name__}, got {type(options).__name__}.")
    if keywords:
        raise OptionError(f"{who}: options= sets every option; the keyword(s) {', '.join(keywords)} would be ignored: "
                          f"give them in the {cls.__name__} instead.")
    return options


def create_observer(model, options: ObserverOptions | None = None, **keywords):
    """The observer an :class:`~lagrangian_gp.options.ObserverOptions` names (or its keywords:
    ``observer`` ``"mo"`` (:class:`MomentumObserver`) or ``"pd-mo"`` (:class:`PDMomentumObserver`,
    ``K_D``), ``gain`` ``"static"`` (:class:`StaticGain` ``K``) or ``"adaptive"``
    (:class:`CovarianceAdaptiveGain` ``K1``, ``K2``, ``K3``; ``acceleration`` ``"estimate"`` or
    ``"measured"``)). Defaults: the paper's Table II gains."""
    o = _options(ObserverOptions, options, keywords, "create_observer")
    if o.gain == GainKind.STATIC:
        g = StaticGain(o.K)
    else:
        g = CovarianceAdaptiveGain(o.K1, o.K2, o.K3, measured_acceleration=o.acceleration == "measured")
    if o.observer == ObserverForm.MO:
        return MomentumObserver(model, g)
    return PDMomentumObserver(model, g, K_D=o.K_D)


RUNTIMES = Runtime.values()


def observe_log(model, log: RobotLog, options: ObserverOptions | None = None, *, delta: float = 0.01, runtime: str = "jax",
                **observer_keywords):
    """Run a momentum observer over a log.

    Returns ``(r (T, n), bound (T,) or None, metrics)``. ``bound`` is Theorem 1's steady-state
    radius with the local model-error bound: (k̄/k̲)·β·√λ_max(Σ_τ(x_k)), β from Lemma 1 on the
    log's finite set of states at probability 1 − ``delta`` (the estimate error ‖r − τ_ext‖ stays
    below it after the transient, up to sensor noise); ``None`` for models without a covariance.
    The observer restarts (r = 0) at the start of every segment of the log (after every gap).
    Metrics: RMS and STD of r − τ_ext (or of r, when the log has no τ_ext).

    ``runtime="stablehlo"`` or ``"onnx"``: the observer step is exported (:mod:`lagrangian_gp.exported`,
    :mod:`lagrangian_gp.exported_onnx`), loaded back from its file and run alone over the log (the
    ONNX graph in onnxruntime, one call per sample), and ``exported_vs_jax_max_abs_Nm`` says how far
    it is from the JAX observer (a check of the export on the user's own log).

    The observer: ``options`` (:class:`~lagrangian_gp.options.ObserverOptions`) or its keywords
    (``observer``, ``gain``, ``K``, ``K1``, ``K2``, ``K3``, ``K_D``; :func:`create_observer`).
    """
    runtime = Runtime.parse(runtime, "runtime").value
    o = _options(ObserverOptions, options, observer_keywords, "observe_log")
    obs = create_observer(model, o)
    observer, gain = o.observer.value, o.gain.value
    exported = _exported(obs, observer, gain, runtime) if runtime != "jax" else None
    r = np.zeros_like(log.q)
    invalid, dev = 0, 0.0
    for a, b in log.segments:  # the observer restarts after every gap: it never integrates across one
        if b - a < 2:
            invalid += b - a  # a lone sample between gaps: no momentum increment, no estimate
            continue
        out = obs.run(log.t[a:b], log.q[a:b], log.dq[a:b], log.tau[a:b])
        r[a:b] = np.asarray(out.r)
        invalid += int(np.sum(~np.asarray(out.valid)))
        if exported is not None:
            r_x, _ = exported.run(log.t[a:b], log.q[a:b], log.dq[a:b], log.tau[a:b])
            dev = max(dev, float(np.max(np.abs(r_x - r[a:b]))))
            r[a:b] = r_x
    r = _finite("the observer's residual", r, log)
    if model.has_covariance:
        cov = np.asarray(model.torque(log.q, log.dq, log.ddq).cov)
        beta = bounds.beta_finite(delta, len(log), log.n_dof)
        bound = _finite("the bound", theorem1(bounds.bound_radius(cov, beta, "lambda_max"), *obs.gain_bounds())["rho"], log)
    else:
        bound = None
    ref = log.tau_ext if log.tau_ext is not None else np.zeros_like(r)
    err = r - ref
    metrics = {
        "observer": observer,
        "gain": gain,
        "model": model.kind,
        "reference": "tau_ext" if log.tau_ext is not None else "zero (the log has no tau_ext)",
        "rms_Nm": float(np.sqrt(np.mean(err**2))),
        "std_Nm": float(np.mean(np.std(err, axis=0))),
        "rms_joints_Nm": np.sqrt(np.mean(err**2, axis=0)).tolist(),
        "sample_time_s": log.sample_time,
        "invalid_samples": invalid,
        "segments": len(log.segments),
        "runtime": runtime,
    }
    if exported is not None:
        metrics["exported_vs_jax_max_abs_Nm"] = dev
    if model.has_covariance:
        if isinstance(model, SparseLagrangianGP):
            metrics["bound_note"] = ("sparse L-GP: the bound uses its approximate posterior covariance; Lemma 1's "
                                     "probability statement holds for the exact posterior only")
        metrics["bound_mean"] = float(np.mean(bound))
        metrics["within_bound_frac"] = float(np.mean(np.linalg.norm(err, axis=1) <= bound))
    return r, bound, metrics


def _exported(obs, observer, gain, runtime="stablehlo"):
    """The observer step exported (``runtime``: stablehlo or onnx) to a temporary file and loaded back from it."""
    import tempfile
    from pathlib import Path

    write, load = (export_observer_onnx, load_onnx) if runtime == "onnx" else (export_observer_step, load_exported)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"step.{runtime}"
        write(obs, path, description={"observer": observer, "gain": gain})
        return load(path)


PAYLOAD_OBSERVERS = PayloadObserver.values()
def payload_log(model, log: RobotLog, urdf, frame: str, options: PayloadOptions | None = None, *, per_segment: bool = False,
                **keywords):
    """Identify the payload at ``frame`` from a log recorded with it and a model of the bare arm
    (``lgp payload``): a :class:`~lagrangian_gp.payload.PayloadEstimate`.

    ``observer`` ``"mo"`` or ``"pd-mo"``: the observer of :func:`create_observer` runs over the log and
    :func:`~lagrangian_gp.payload.identify_payload` fits its residual (regressor filtered by the
    same observer; weighted by :func:`~lagrangian_gp.payload.residual_covariance` when the model has
    a covariance and ``weighted``, Σ_τ evaluated at every ``stride``-th sample). ``"none"``: the
    one-shot :func:`~lagrangian_gp.payload.identify_payload_from_torques` (model torque minus
    measured torque). The first ``transient_s`` seconds are left out of the fit.

    A log with gaps is observed segment by segment (the observer restarted at each, its first
    ``transient_s`` left out) and fitted once over all segments. ``per_segment``: return
    ``(estimate, per-segment estimates)``, each segment also fitted on its own (the error
    message in its place when it cannot identify the payload alone).

    Raises:
        DataError: the URDF's joints do not match the log, or the log cannot identify the payload.
        OptionError: an unknown frame (the message lists them), observer, gain or parameter set.

    The options: ``options`` (:class:`~lagrangian_gp.options.PayloadOptions`) or its keywords
    (``observer``, ``weighted``, ``parameters``, ``transient_s``, ``stride``, ``max_condition``, and
    the gains of :func:`create_observer`: ``gain``, ``K``, ``K1``, ``K2``, ``K3``, ``K_D``).
    """
    o = _options(PayloadOptions, options, keywords, "payload_log", "gains")
    observer, parameters, weighted, stride = o.observer.value, o.parameters.value, o.weighted, o.stride
    transient_s, max_condition = o.transient_s, o.max_condition
    if urdf is None:
        raise OptionError("payload identification needs the robot's kinematics: give its URDF with --urdf FILE")
    robot = PinocchioRobot.from_urdf(urdf)
    if robot.n_dof != log.n_dof:
        raise DataError(f"the URDF {urdf} has {robot.n_dof} joints but the log has {log.n_dof}")
    if model.n_dof != log.n_dof:
        raise DataError(f"the model has {model.n_dof} joints but the log has {log.n_dof}")
    frame_placement(robot, frame)  # an unknown frame fails before the observer runs
    fit = dict(parameters=parameters, transient_s=transient_s, max_condition=max_condition)
    if observer == "none":
        tau_h = history_torque(model, log)  # a model's friction with a history: its part at the log's states
        est = identify_payload_from_torques(robot, frame, log.q, log.dq, log.ddq, log.tau if tau_h is None else log.tau - tau_h, model,
                                            t=log.t, weighted=weighted, stride=stride, **fit)
        return (est, []) if per_segment else est
    obs = create_observer(model, o.gains)
    segs = [(a, b) for a, b in log.segments if b - a >= 2]  # the observer restarts at every gap
    Y = payload_regressor(robot, frame, log.q, log.dq, log.ddq)
    parts = []
    for a, b in segs:
        out = obs.run(log.t[a:b], log.q[a:b], log.dq[a:b], log.tau[a:b])
        g = np.asarray(out.gain) if obs.gain.needs_covariance else None
        Sig = None
        if weighted and model.has_covariance:
            Sig = residual_covariance(model, log.q[a:b], log.dq[a:b], log.ddq[a:b], observer=obs, gains=g, t=log.t[a:b], stride=stride)
        parts.append((np.asarray(out.r), g, Sig, np.asarray(obs.linear_response(log.t[a:b], Y[a:b], g))))
    idx = np.concatenate([np.arange(a, b) for a, b in segs])
    cat = lambda k: None if parts[0][k] is None else np.concatenate([p[k] for p in parts])  # noqa: E731
    bounds_ = np.cumsum([0] + [b - a for a, b in segs])
    est = identify_payload_shared(robot, frame, log.t[idx], log.q[idx], log.dq[idx], log.ddq[idx], cat(0), cat(2), observer=obs,
                           gains=cat(1), filtered_regressor=cat(3), segments=list(zip(bounds_[:-1], bounds_[1:])), **fit)
    if not per_segment or len(segs) == 1:
        return (est, [est]) if per_segment else est
    each = []
    for (a, b), (r, g, Sig, Yf) in zip(segs, parts):
        try:
            each.append(identify_payload_shared(robot, frame, log.t[a:b], log.q[a:b], log.dq[a:b], log.ddq[a:b], r, Sig, observer=obs,
                                         gains=g, filtered_regressor=Yf, **fit))
        except DataError as exc:  # a segment too short or too poorly excited on its own
            each.append(str(exc))
    return est, each


THRESHOLDS = ThresholdKind.values()

NO_CALIBRATION = (
    "contact detection needs contact-free motion to calibrate its threshold to the false-alarm rate you choose: give a "
    "contact-free log (lgp detect --calibrate FREE_LOG; calibration= in Python) or the length of contact-free motion at "
    "the log's start (--calibrate-first SECONDS; calibrate_first_s=), or use fixed limits (--levels L1,..,LN) or the "
    "certified bound (--threshold bound), which need none.")


def detector_options(options: DetectorOptions | None = None, **keywords) -> DetectorOptions:
    """``options``, or the :class:`~lagrangian_gp.options.DetectorOptions` of the keywords of
    :func:`create_detector`: its own fields and, for its observer, ``acceleration`` (default
    ``"measured"``) and the keywords of :func:`create_observer`."""
    return _options(DetectorOptions, options, keywords, "create_detector", "observer",
                    acceleration=DetectorOptions.observer.acceleration)


def create_detector(model, options: DetectorOptions | None = None, *, calibration: RobotLog | None = None,
                    sample_time: float = 1e-3, **keywords):
    """The contact detector a :class:`~lagrangian_gp.options.DetectorOptions` names
    (``lagrangian_gp.detection``), or its keywords (:func:`detector_options`), on the observer of
    :func:`create_observer`; ``calibration``: a contact-free log to calibrate on. ``threshold``:

    * ``"rate"`` (the default unless ``levels`` are given): :class:`RateThreshold` calibrated on
      the contact-free ``calibration`` log to ``false_alarm_rate`` alarms per minute
      (``window_s``, ``rate_method``; ``recalibrate``: its level follows slow drift online,
      :class:`RateThreshold`); without calibration data an OptionError says how to give it;
    * ``"fixed"``: :class:`FixedThreshold` with ``levels`` [Nm] (vendor-style limits, the default
      when given), or calibrated on ``calibration`` with ``margin``;
    * ``"bound"``: :class:`BoundThreshold` (``delta``), certified, needs no calibration;
    * ``"adaptive"``: :class:`AdaptiveThreshold` (κ = ``kappa``, ``floor``, ``noise``); with a
      ``calibration`` log, per-joint scales ``margin`` above its largest free-motion level;
      without one it has no stated false-alarm rate (deprecated: a DeprecationWarning).

    ``acceleration``: where Σ_τ is evaluated, for the adaptive gain and the threshold alike:
    ``"estimate"`` (the observer's, online) or ``"measured"`` (the log's q̈). A calibration log
    with gaps is calibrated per segment."""
    o = detector_options(options, **keywords)
    threshold, levels, noise, margin = o.threshold.value, o.levels, o.noise, o.margin
    obs = create_observer(model, o.observer)
    if threshold == "rate" and calibration is None:
        raise OptionError(NO_CALIBRATION)
    measured = o.observer.acceleration == "measured"
    if calibration is not None and calibration.contact is not None and np.any(calibration.contact > 0):
        raise DataError(f"{calibration.source}: the calibration log must be contact-free, but its contact column marks "
                        f"{int(np.sum(calibration.contact > 0))} samples.")
    if calibration is not None and calibration.n_dof != obs.n_dof:
        raise DataError(f"{calibration.source}: the calibration log has {calibration.n_dof} joints but the model has {obs.n_dof}.")
    kw = dict(sample_time=sample_time, debounce=o.debounce, release=o.release, measured_acceleration=measured)
    cal_args = () if calibration is None else (calibration.t, calibration.q, calibration.dq, calibration.tau, calibration.ddq)
    cal_segments = None if calibration is None else calibration.segments
    if threshold == "fixed":
        if levels is None and calibration is None:
            raise OptionError("the fixed threshold needs its levels (--levels L1,..,LN [Nm]) or a contact-free log to calibrate them on (--calibrate FREE_LOG).")
        if calibration is None:
            return ContactDetector(obs, FixedThreshold(levels), **kw)
        unit = ContactDetector(obs, FixedThreshold(1.0), **kw).calibrate(*cal_args, margin=margin, segments=cal_segments)
        return ContactDetector(obs, FixedThreshold(np.asarray(unit.scale)), **kw)
    if threshold == "rate":
        thr = RateThreshold(o.false_alarm_rate, o.window_s, o.rate_method.value, noise=noise, recalibrate=o.recalibrate)
    elif threshold == "adaptive":
        thr = AdaptiveThreshold(o.kappa, o.floor, noise=noise)
    else:
        thr = BoundThreshold(o.delta, noise=noise, floor=o.floor)
    det = ContactDetector(obs, thr, **kw)
    if threshold == "adaptive" and calibration is None:
        warnings.warn("an uncalibrated adaptive threshold has no stated false-alarm rate (on real arms it raised hundreds "
                      "of alarms per minute); it is deprecated and goes in the next release: calibrate it on "
                      "contact-free motion, or use the default rate-calibrated threshold.", DeprecationWarning, stacklevel=3)
    if calibration is not None:
        det = det.calibrate(*cal_args, margin=margin, segments=cal_segments)
    return det


def split_calibration(log: RobotLog, first_s: float) -> tuple[RobotLog, RobotLog]:
    """``(calibration, rest)``: the samples of the log's first ``first_s`` seconds (contact-free
    motion to calibrate on) and the samples after them (what is scored). DataError when either
    part is empty or the first part has contact labels."""
    try:
        first = float(first_s)
    except (TypeError, ValueError):
        first = float("nan")
    if not (np.isfinite(first) and first > 0):
        raise OptionError(f"--calibrate-first must be a positive number of seconds, got {first_s!r}.")
    cut = int(np.searchsorted(log.t, log.t[0] + first, side="left"))
    if cut < 2 or cut > len(log) - 2:
        raise DataError(f"{log.source}: --calibrate-first {first:g} s leaves {'no calibration' if cut < 2 else 'nothing to score'}: "
                        f"the log spans {log.t[-1] - log.t[0]:.3g} s; give a length between its first samples and its end.")
    cal, rest = log.take(np.arange(cut)), log.take(np.arange(cut, len(log)))
    if cal.contact is not None and np.any(cal.contact > 0):
        raise DataError(f"{log.source}: the first {first:g} s must be contact-free to calibrate on, but the contact column marks "
                        f"{int(np.sum(cal.contact > 0))} samples there.")
    return cal, rest


def detect_log(model, log: RobotLog, options: DetectorOptions | None = None, *, grace_s: float = 0.5,
               reference_level: float = 0.1, calibrate_first_s: float | None = None, calibration: RobotLog | None = None,
               **keywords):
    """Run a contact detector (:func:`create_detector`) over a log, restarted at every gap (each
    contiguous segment from the observer's initial state).

    The detector: ``options`` (:class:`~lagrangian_gp.options.DetectorOptions`) or its keywords
    (:func:`detector_options`). ``calibration``: a contact-free log to calibrate on;
    ``calibrate_first_s``: the log's first seconds are the contact-free calibration data and only
    the rest is scored (instead of a ``calibration`` log).

    Returns ``(events, output, metrics)``: the detected :class:`~lagrangian_gp.detection.Events`
    (a rate threshold's alarms starting within its window of the previous one merged into it),
    the per-sample :class:`~lagrangian_gp.detection.DetectorOutput` of the scored samples, and the
    metrics: event counts and rates, per segment and combined, what the threshold was calibrated
    on and, when the log has a ``contact`` label or ``tau_ext`` columns, the scores of
    :func:`~lagrangian_gp.detection.score_events` against them (grace ``grace_s`` after each
    contact; a ``tau_ext`` reference marks contact where ‖τ_ext‖ > ``reference_level`` Nm).
    The scored log is ``metrics["scored_log"]``'s samples of ``log`` (all of it without
    ``calibrate_first_s``).
    """
    cal_info = None
    if calibrate_first_s is not None:
        if calibration is not None:
            raise OptionError("give one source of calibration data: a calibration log or the log's first seconds, not both.")
        calibration, log = split_calibration(log, calibrate_first_s)
        cal_info = {"source": "first seconds of the log", "first_s": float(calibrate_first_s)}
    elif calibration is not None:
        cal_info = {"source": calibration.source}
    sample_time = keywords.pop("sample_time", log.sample_time)
    det = create_detector(model, options, calibration=calibration, sample_time=sample_time, **keywords)
    out = det.run(log.t, log.q, log.dq, log.tau, log.ddq, segments=log.segments)
    merge = det.threshold.window_s if isinstance(det.threshold, RateThreshold) else None
    events = contact_events(log.t, out.contact, out.link, out.r, merge_s=merge)
    metrics = _detection_metrics(model, det, log, out, events, cal_info)
    if log.contact is not None or log.tau_ext is not None:
        ref = reference_events(log.t, contact=log.contact, tau_ext=log.tau_ext, level=reference_level)
        sc = score_events(log.t, events, ref, grace_s=grace_s)
        metrics["reference"] = "contact column" if log.contact is not None else f"tau_ext (contact where |tau_ext| > {reference_level:g} Nm)"
        metrics["scores"] = {k: v for k, v in sc.items() if not isinstance(v, np.ndarray)}
    return events, out, metrics


def event_segments(log: RobotLog, events) -> np.ndarray:
    """The 0-based segment of the log each event starts in."""
    starts = np.array([a for a, _ in log.segments])
    return np.searchsorted(starts, np.asarray(events.start), side="right") - 1


def _detection_metrics(model, det, log, out, events, cal_info) -> dict:
    seg_of = event_segments(log, events)
    per_seg = []
    for k, (a, b) in enumerate(log.segments):
        dur = float(log.t[b - 1] - log.t[a])
        n_ev = int(np.sum(seg_of == k))
        per_seg.append({"start_s": float(log.t[a]), "end_s": float(log.t[b - 1]), "n_samples": int(b - a), "n_events": n_ev,
                        "events_per_min": n_ev / (dur / 60.0) if dur > 0 else float("nan")})
    minutes = sum(float(log.t[b - 1] - log.t[a]) for a, b in log.segments) / 60.0
    metrics = {
        "model": getattr(model, "kind", type(model).__name__),
        "detector": det.describe(),
        "n_samples": int(len(log)),
        "duration_s": 60.0 * minutes,
        "n_events": int(len(events)),
        "events_per_min": len(events) / minutes if minutes > 0 else float("nan"),
        "invalid_samples": int(np.sum(~np.asarray(out.valid))),
        "segments": per_seg,
        "scored_from_s": float(log.t[0]),
    }
    thr = det.threshold
    if isinstance(thr, RateThreshold):
        metrics["false_alarm_rate_per_min"] = thr.rate_per_min
        metrics["level"] = thr.level
    if cal_info is not None:
        if isinstance(thr, RateThreshold):
            cal_info = cal_info | {"free_minutes": thr.calibration.free_minutes, "windows": thr.calibration.n_windows}
        metrics["calibration"] = cal_info
    return metrics
