# SPDX-License-Identifier: MIT
r"""Fit, predict, evaluate and observe on logged robot data: the Python API behind
``lgp fit / predict / evaluate / observe``.

Model kinds:

* ``lgp``: the L-GP. With a URDF, the robot's physically consistent LS model (LMIs) is
  identified first on all samples and used as the prior mean; without one it is purely
  data-driven (zero prior mean). Hyperparameters by torque least squares on held-out samples
  of the same logs (the paper's method): 3 samples in each gap between the D training samples.
* ``gp``: the standard SE-ARD GP, one per joint (marginal likelihood).
* ``ls`` / ``pcls``: unconstrained / physically consistent least squares on the URDF's
  regressor (needs ``urdf``).

Training samples: D equidistant samples over the concatenated logs. A model file stores the
kind, the source files, the joint count and each log's preprocessing (:mod:`lagrangian_gp.data.logs`);
predicting on new logs preprocesses them with the model's cut-off.
"""

from __future__ import annotations

import numpy as np

from .data.logs import RobotLog, load_logs

__all__ = ["KINDS", "fit_logs", "load_model", "predict_log", "evaluate_log", "observe_log", "training_indices", "load_log_for_model"]

KINDS = ("lgp", "gp", "ls", "pcls")
MAX_ID_SAMPLES = 5000  # samples used by the LS identifications (equidistant)


def _concat(logs: list[RobotLog]):
    cat = lambda k: np.concatenate([getattr(lg, k) for lg in logs])  # noqa: E731
    return cat("q"), cat("dq"), cat("ddq"), cat("tau")


def training_indices(n_total: int, D: int) -> np.ndarray:
    """D equidistant sample indices in [0, n_total)."""
    if D < 2:
        raise ValueError(f"--samples must be at least 2, got {D}")
    if D > n_total:
        raise ValueError(f"--samples {D} exceeds the {n_total} samples in the data; use fewer")
    return np.unique(np.linspace(0, n_total - 1, D).round().astype(int))


def _identify(kind, urdf, q, dq, ddq, tau):
    from .identification import least_squares, physically_consistent_least_squares
    from .robots.rigid_body import PinocchioRobot

    robot = PinocchioRobot.from_urdf(urdf)
    if robot.n_dof != q.shape[1]:
        raise ValueError(f"the URDF {urdf} has {robot.n_dof} joints but the data have {q.shape[1]}")
    idx = np.unique(np.linspace(0, len(q) - 1, min(len(q), MAX_ID_SAMPLES)).round().astype(int))
    fn = least_squares if kind == "ls" else physically_consistent_least_squares
    return fn(robot, q[idx], dq[idx], ddq[idx], tau[idx])


def fit_logs(
    paths,
    kind: str,
    *,
    urdf=None,
    samples: int = 100,
    cutoff_hz: float = 20.0,
    periodic_joints=(),
    coulomb: bool = True,
    noise_tau: float = 0.1,
    noise_ddq: float = 0.1,
    max_iter: int = 50,
    method: str = "lsq",
    sparse: int | str | None = None,
    approximation: str = "vfe",
    progress: bool = False,
):
    """Fit a model of ``kind`` to the logs at ``paths``; returns ``(model, extra)`` where
    ``extra`` is the metadata the model file keeps (see :func:`save_fitted`).

    ``sparse=M`` (``lgp`` only): after the exact L-GP on ``samples`` training samples has
    given the hyperparameters, a sparse L-GP with M inducing inputs per block, or
    ``sparse="K,P,F,A"`` inputs per block (:meth:`lagrangian_gp.sparse.InducingSizes.parse`;
    :func:`lagrangian_gp.sparse.fit_sparse`), is conditioned on *every* sample of the logs
    and returned instead."""
    if kind not in KINDS:
        raise ValueError(f"unknown model kind {kind!r}; choose one of {', '.join(KINDS)}")
    if sparse is not None and kind != "lgp":
        raise ValueError(f"--sparse needs --model lgp (got --model {kind})")
    if sparse is not None:
        from .sparse import InducingSizes

        try:
            sizes = InducingSizes.parse(sparse)
        except ValueError as exc:
            raise ValueError(f"--sparse: {exc}") from None
    if kind in ("ls", "pcls") and urdf is None:
        raise ValueError(f"--model {kind} identifies a robot's parameters: give its URDF with --urdf FILE")
    logs = load_logs(paths, cutoff_hz=cutoff_hz)
    q, dq, ddq, tau = _concat(logs)
    extra = {
        "model": kind,
        "n_dof": int(q.shape[1]),
        "sources": [lg.source for lg in logs],
        "preprocessing": [lg.preprocessing for lg in logs],
        "cutoff_hz": float(cutoff_hz),
        "urdf": None if urdf is None else str(urdf),
    }
    if kind in ("ls", "pcls"):
        model = _identify(kind, urdf, q, dq, ddq, tau)
        extra["summary"] = model.summary()
        return model, extra
    idx = training_indices(len(q), samples)
    extra["samples"] = int(len(idx))
    if kind == "gp":
        from .segp import fit_standard_gp

        return fit_standard_gp(q[idx], dq[idx], ddq[idx], tau[idx]), extra
    import lagrangian_gp as lgp

    prior = None
    if urdf is not None:
        pc = _identify("pcls", urdf, q, dq, ddq, tau)
        prior = pc.to_chain()
        extra["prior"] = pc.summary()
    n = q.shape[1]
    bad = [j for j in periodic_joints if not 1 <= j <= n]
    if bad:
        raise ValueError(f"--periodic-joints are 1-based joint numbers in 1..{n}, got {bad}")
    per = tuple(j - 1 for j in periodic_joints)
    kw = {}
    if method == "lsq":
        a, b = idx[:-1], idx[1:]
        val = np.setdiff1d(np.concatenate([a + ((b - a) * k) // 4 for k in (1, 2, 3)]), idx)
        if len(val) < 2:
            raise ValueError("not enough samples between the training samples for the least-squares fit; use --method mll")
        kw["validation"] = (q[val], dq[val], ddq[val], tau[val])
        extra["lsq_samples"] = int(len(val))
    if per and prior is not None:
        from .identification import ripple_periods

        stride = max(1, len(q) // MAX_ID_SAMPLES)
        res = tau[::stride] - pc.torque(q[::stride], dq[::stride], ddq[::stride])
        kw["hyperparameters"] = {"per_period": ripple_periods(q[::stride], res, per)}
    model = lgp.fit(
        q[idx], dq[idx], ddq[idx], tau[idx], prior=prior, noise_tau=noise_tau, noise_ddq=noise_ddq,
        coulomb=coulomb, periodic_joints=per, method=method, max_iter=max_iter, progress=progress, **kw,
    )
    if sparse is not None:
        from .sparse import fit_sparse

        model = fit_sparse(q, dq, ddq, tau, inducing=sizes, approximation=approximation, hyperparameters=model, progress=progress)
        extra["sparse"] = {"inducing": str(sparse), "inducing_sizes": model.info["inducing_sizes"], "approximation": approximation,
                           "n_inducing": model.n_inducing, "n_data": int(len(q))}
    return model, extra


def save_fitted(model, extra: dict, path, *, overwrite: bool = False) -> None:
    """Write a model returned by :func:`fit_logs` with its metadata."""
    model.save(path, overwrite=overwrite, extra=extra)


def load_model(path):
    """``(kind, model, extra)`` of a model file written by ``lgp fit`` or any ``model.save``."""
    from ._io import load, read_header

    header = read_header(path)
    model = load(path)
    extra = header.get("extra") or {}
    kind = extra.get("model") or {"LagrangianGP": "lgp", "SparseLagrangianGP": "lgp", "StandardGP": "gp"}.get(header.get("kind"))
    if kind is None:  # an identified model saved from Python
        kind = "ls" if header.get("method") == "ls" else "pcls"
    return kind, model, extra


def load_log_for_model(model_extra, data, n_dof):
    """Load a log with the preprocessing a model file recorded (its cut-off); check the joints."""
    from .data.logs import load_log

    log = load_log(data, cutoff_hz=float(model_extra.get("cutoff_hz", 20.0)))
    if log.n_dof != n_dof:
        raise ValueError(f"{data}: the model has {n_dof} joints but the log has {log.n_dof}")
    return log


def predict_log(kind, model, log: RobotLog):
    """``(mean (T, n), std (T, n) or None)``: torque prediction on a log (std for GP kinds)."""
    if kind in ("lgp", "gp"):
        g = model.torque(log.q, log.dq, log.ddq)
        return np.asarray(g.mean), np.sqrt(np.maximum(np.diagonal(np.asarray(g.cov), axis1=1, axis2=2), 0.0))
    return np.asarray(model.torque(log.q, log.dq, log.ddq)), None


def evaluate_log(kind, model, log: RobotLog) -> dict:
    """RMS and SMSE (MSE / variance of the measured torque) per joint and overall."""
    mean, _ = predict_log(kind, model, log)
    err = mean - log.tau
    mse = np.mean(err**2, axis=0)
    var = np.var(log.tau, axis=0)
    return {
        "rms_Nm": np.sqrt(mse).tolist(),
        "smse": (mse / np.maximum(var, 1e-300)).tolist(),
        "rms_overall_Nm": float(np.sqrt(np.mean(err**2))),
        "smse_overall": float(np.mean(err**2) / np.maximum(np.mean(var), 1e-300)),
        "n_samples": int(len(log)),
    }


def observe_log(kind, model, log: RobotLog, *, observer="mo", gain="static", K=40.0, K1=20.0, K2=20.0, K3=20.0,
                K_D=20.0, delta: float = 0.01):
    """Run a momentum observer over a log.

    Returns ``(r (T, n), bound (T,), metrics)``. ``bound`` is Theorem 1's steady-state radius
    with the local model-error bound: (k̄/k̲)·β·√λ_max(Σ_τ(x_k)), β from Lemma 1 on the log's
    finite set of states at probability 1 − ``delta`` (the estimate error ‖r − τ_ext‖ stays
    below it after the transient, up to sensor noise). NaN for parametric models (no
    covariance). Metrics: RMS and STD of r − τ_ext (or of r, when the log has no τ_ext).
    """
    from . import bounds as B
    from . import observer_theory as th
    from .observer import MomentumObserver

    if kind == "gp":
        raise ValueError("a 'gp' model has no mass matrix, so no momentum observer can run on it: fit an lgp, ls or pcls model")
    if gain == "adaptive" and kind != "lgp":
        raise ValueError(f"the adaptive gain needs a posterior covariance: use an lgp model (got {kind})")
    robot = model if kind == "lgp" else model.to_robot()
    obs = MomentumObserver.create(robot, observer=observer, gain=gain, K=K, K1=K1, K2=K2, K3=K3, K_D=K_D)
    out = obs.run(log.t, log.q, log.dq, log.tau)
    r = np.asarray(out.r)
    if kind == "lgp":
        cov = np.asarray(model.torque(log.q, log.dq, log.ddq).cov)
        beta = B.beta_finite(delta, len(log), log.n_dof)
        bound = th.theorem1(B.bound_radius(cov, beta, "lambda_max"), *obs.gain_bounds())["rho"]
    else:
        bound = np.full(len(log), np.nan)
    ref = log.tau_ext if log.tau_ext is not None else np.zeros_like(r)
    err = r - ref
    metrics = {
        "observer": observer,
        "gain": gain,
        "model": kind,
        "reference": "tau_ext" if log.tau_ext is not None else "zero (the log has no tau_ext)",
        "rms_Nm": float(np.sqrt(np.mean(err**2))),
        "std_Nm": float(np.mean(np.std(err, axis=0))),
        "rms_joints_Nm": np.sqrt(np.mean(err**2, axis=0)).tolist(),
        "sample_time_s": log.sample_time,
        "invalid_samples": int(np.sum(~np.asarray(out.valid))),
    }
    if kind == "lgp":
        from .sparse import SparseLagrangianGP

        if isinstance(model, SparseLagrangianGP):
            metrics["bound_note"] = ("sparse L-GP: the bound uses its approximate posterior covariance; Lemma 1's "
                                     "probability statement holds for the exact posterior only")
        metrics["bound_mean"] = float(np.mean(bound))
        metrics["within_bound_frac"] = float(np.mean(np.linalg.norm(err, axis=1) <= bound))
    return r, bound, metrics
